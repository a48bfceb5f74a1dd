"""An EXR read as LDR for the analysis scripts (scripts/error_blocks.py, scripts/ssim_regions.py):
its colour as RGB float64 clamped to [0, 1], as `shiftstack eval --ldr` compares; and sRGB."""
import os

os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")
import cv2  # noqa: E402
import numpy as np  # noqa: E402


def read(path):
    im = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if im is None:
        raise SystemExit(f"{path}: cannot read")
    return np.clip(im[..., 2::-1].astype(np.float64), 0.0, 1.0)  # BGR(A) -> RGB, LDR


def srgb(x):
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
