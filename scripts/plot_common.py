"""Helpers shared by the bench plotting scripts: EXR loading, sRGB, crop grids, and replacing a
marked section of docs/RESULTS.md."""
import os

os.environ["OPENCV_IO_ENABLE_OPENEXR"] = "1"
import cv2  # noqa: E402
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def load(path):
    """An EXR's colour as RGB float, clamped to [0, 1] (LDR)."""
    return np.clip(cv2.imread(path, cv2.IMREAD_UNCHANGED)[:, :, ::-1], 0, 1)


def srgb(x):
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def crop_grid(images, boxes, path, title=None, size=(2.1, 2.1)):
    """images: [(label, HxWx3)], boxes: [(label, (x0, y0, x1, y1) as fractions)]; one row of
    crops per box, one column per image, written to path."""
    h, w = images[0][1].shape[:2]
    fig, axes = plt.subplots(len(boxes), len(images),
                             figsize=(size[0] * len(images), size[1] * len(boxes)))
    for i, (bname, (x0, y0, x1, y1)) in enumerate(boxes):
        for j, (iname, img) in enumerate(images):
            ax = axes[i][j]
            ax.imshow(srgb(img[int(y0 * h):int(y1 * h), int(x0 * w):int(x1 * w)]),
                      interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(iname, fontsize=7)
            if j == 0:
                ax.set_ylabel(bname, fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def replace_section(results, begin, end, block, heading):
    """Puts block (which starts with begin and ends with end) into the file, replacing the old
    one, or else at the end of the section under heading (made at the end of the file if there
    is none)."""
    text = open(results).read() if os.path.exists(results) else "# Results\n"
    if begin in text and end in text:
        text = text[:text.index(begin)] + block + text[text.index(end) + len(end) + 1:]
    elif f"\n{heading}\n" in text:
        at = text.index(f"\n{heading}\n") + len(heading) + 2
        nxt = text.find("\n## ", at)
        if nxt < 0:
            text = text.rstrip("\n") + "\n\n" + block
        else:
            text = text[:nxt + 1] + block + "\n" + text[nxt + 1:]
    else:
        text = text.rstrip("\n") + f"\n\n{heading}\n\n" + block
    open(results, "w").write(text)
