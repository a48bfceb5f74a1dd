#!/usr/bin/python3
"""The candidates for putting back the energy the filter took out (docs/RESULTS.md, "Putting back
the energy the filter took out"): over the study's passes (scripts/study_weights.py --out DIR),
the default's output without it (--restore-sigma 0) is post-processed in numpy by each candidate,
written as EXR and scored by `shiftstack eval --ldr`; prints every case (with the image mean of
the output without it and with the default against the reference's) and the summary over all
of them (geometric mean relMSE and edge relMSE, mean SSIM, the worst SSIM change).

Usage: scripts/restore_candidates.py [--study /tmp/ss3] [--bin build/shiftstack]"""
import argparse
import glob
import json
import os
import subprocess
import tempfile

os.environ["OPENCV_IO_ENABLE_OPENEXR"] = "1"
import cv2  # noqa: E402
import numpy as np  # noqa: E402
from scipy.ndimage import correlate1d, maximum_filter  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--study", default="/tmp/shiftstack_study")
ap.add_argument("--bin", default="build/shiftstack")
ap.add_argument("--scenes", default="cornell,stiff,clay,blinds,wires")
a = ap.parse_args()
tmp = tempfile.mkdtemp()


def rd(p):
    return cv2.imread(p, cv2.IMREAD_UNCHANGED)[:, :, ::-1].astype(np.float64)


def spread(e, s):
    """Gaussian of sigma s over 2 s, weights normalised over the pixels inside the image."""
    R = int(np.ceil(2 * s))
    g = np.exp(-np.arange(-R, R + 1) ** 2 / (2 * s * s))
    blur = lambda v: correlate1d(correlate1d(v, g, axis=0, mode="constant"), g, axis=1,
                                 mode="constant")
    return blur(e) / blur(np.ones(e.shape[:2]))[:, :, None]


def added(off, e, s=8):
    return np.minimum(1, off + spread(e, s))


def shared(off, e, s=8, lum=False):
    if lum:
        r = spread(e.sum(2, keepdims=True), s) / np.maximum(spread(off.sum(2, keepdims=True), s),
                                                              3e-4)
    else:
        r = spread(e, s) / np.maximum(spread(off, s), 1e-4)
    return np.minimum(1, off + off * r)


def excess(m, off, ratio=3):
    return np.where(m > ratio * off + 0.02, m - off, 0)


def score(img, ref):
    path = os.path.join(tmp, "c.exr")
    cv2.imwrite(path, img[:, :, ::-1].astype(np.float32))
    out = subprocess.run([a.bin, "eval", path, "--ref", ref, "--ldr", "--json"], check=True,
                         capture_output=True, text=True).stdout
    e = json.loads(out)
    return e["relmse"], e.get("edge_relmse", 0), e["ssim"]


totals = {}
for scene in a.scenes.split(","):
    for case in ["n4_s4", "n16_s4", "n4_s16", "n16_s16"]:
        d = os.path.join(a.study, scene, case)
        ref = os.path.join(a.study, scene, "ref")
        o = os.path.join(tmp, "off")
        subprocess.run([a.bin, "filter", d, "--out", o, "--mode", "full", "--quiet",
                        "--restore-sigma", "0"], check=True)
        off = rd(os.path.join(o, "preview.exr"))
        hdr_mean = np.clip(rd(os.path.join(o, "average.exr")), 0, 1)
        passes = np.stack([rd(f) for f in sorted(glob.glob(os.path.join(d, "pass_*.exr")))])
        ldr_mean = np.clip(passes, 0, 1).mean(0)
        cands = {
            "none": off,
            "clamped HDR mean, added": added(off, excess(hdr_mean, off)),
            "clamped HDR mean, shared per channel": shared(off, excess(hdr_mean, off)),
            "clamped HDR mean, added, none within 2 px of a saturated output": added(
                off, np.where((maximum_filter(off.max(2), size=5) >= 0.95)[:, :, None], 0,
                              excess(hdr_mean, off))),
            "LDR mean, added": added(off, excess(ldr_mean, off)),
            "LDR mean, added, sigma 4": added(off, excess(ldr_mean, off), 4),
            "LDR mean, shared per channel": shared(off, excess(ldr_mean, off)),
            "LDR mean, shared over RGB (the default)": shared(off, excess(ldr_mean, off), lum=True),
            "LDR mean, shared over RGB, threshold 2": shared(off, excess(ldr_mean, off, 2),
                                                             lum=True),
        }
        refimg = np.clip(sum(rd(f) for f in sorted(glob.glob(os.path.join(ref, "pass_*.exr"))))
                         / 2, 0, 1)
        dflt = cands["LDR mean, shared over RGB (the default)"]
        line = (f"{scene} {case} mean against the reference's: none "
                f"{100 * (off.mean() / refimg.mean() - 1):+.1f} %, the default "
                f"{100 * (dflt.mean() / refimg.mean() - 1):+.1f} %")
        for k, v in cands.items():
            r = score(v, ref)
            totals.setdefault(k, []).append(r)
            line += f" | {k}: {r[0]:.5f} {r[1]:.5f} {r[2]:.4f}"
        print(line, flush=True)
base = np.array(totals["none"])
for k, v in totals.items():
    v = np.array(v)
    print(f"{k}: geo relMSE {np.exp(np.log(v[:, 0]).mean()):.6f}, geo edges "
          f"{np.exp(np.log(v[:, 1]).mean()):.6f}, mean SSIM {v[:, 2].mean():.5f}, worst SSIM "
          f"change {(v[:, 2] - base[:, 2]).min():+.4f}")
