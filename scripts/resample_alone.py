#!/usr/bin/python3
"""Candidate B alone, outside the filter: the passes resampled where they were taken (a Gaussian
of sigma over the sample positions q + s_j - p within 2 px, the pass shifts read from the pass
headers; order 0 the weighted mean, 2 a weighted quadratic fit's value at p), against the
reference, beside the plain average. A diagnostic for the blend (docs/RESULTS.md, "The variance
across edges"): where B alone is lower than the filter's output, the blend takes too little of it.
Constant per-pass shifts only (the default schemes; not --shift sobol).

Usage: scripts/resample_alone.py PASSES_DIR REFERENCE_DIR [--sigma 0.21,0.35] [--order 0,2]"""
import argparse
import os
import subprocess
import sys

os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")
import cv2  # noqa: E402
import numpy as np  # noqa: E402
from scipy.ndimage import correlate  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("passes")
ap.add_argument("ref")
ap.add_argument("--sigma", default="0.21,0.35")
ap.add_argument("--order", default="0,2")
args = ap.parse_args()


def read(path):
    img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        sys.exit(f"{path}: cannot read")
    return img[:, :, :3].astype(np.float64)


def shift_of(path):
    out = subprocess.run(["oiiotool", "--info", "-v", path], capture_output=True, text=True).stdout
    for line in out.splitlines():
        if "shiftstack/shift:" in line:
            return [float(v) for v in line.split(":", 1)[1].split(",")]
    sys.exit(f"{path}: no shiftstack/shift attribute (a constant per-pass shift is needed)")


def rel_mse(x, r):
    x = np.clip(np.nan_to_num(x), 0, 1)
    return float(((x - r) ** 2 / (r ** 2 + 0.01)).mean())


names = sorted(f for f in os.listdir(args.passes) if f.startswith("pass_") and f.endswith(".exr"))
refs = sorted(f for f in os.listdir(args.ref) if f.startswith("pass_") and f.endswith(".exr"))
P = [read(os.path.join(args.passes, f)) for f in names]
S = [shift_of(os.path.join(args.passes, f)) for f in names]
ref = np.clip(sum(read(os.path.join(args.ref, f)) for f in refs) / len(refs), 0, 1)
print(f"{args.passes}: {len(P)} passes; plain average relMSE {rel_mse(sum(P) / len(P), ref):.5f}")
R = 2
for order in (int(v) for v in args.order.split(",")):
    for sigma in (float(v) for v in args.sigma.split(",")):
        rows, wts, where = [], [], []
        for j, (sx, sy) in enumerate(S):
            for dy in range(-R, R + 1):
                for dx in range(-R, R + 1):
                    ex, ey = dx + sx, dy + sy
                    f = [1.0] + ([ex, ey, ex * ex, ex * ey, ey * ey] if order == 2 else [])
                    rows.append(f)
                    wts.append(np.exp(-(ex * ex + ey * ey) / (2 * sigma * sigma)))
                    where.append((j, dy, dx))
        X, W = np.array(rows), np.diag(wts)
        coef = np.linalg.solve(X.T @ W @ X, X.T @ W)[0]  # the fit's value at p, per sample
        out = np.zeros_like(P[0])
        for j in range(len(P)):
            k = np.zeros((2 * R + 1, 2 * R + 1))
            for c, (jj, dy, dx) in zip(coef, where):
                if jj == j:
                    k[dy + R, dx + R] += c
            for ch in range(3):
                out[..., ch] += correlate(P[j][..., ch], k, mode="nearest")
        print(f"  order {order}, sigma {sigma:.2f}: relMSE {rel_mse(out, ref):.5f} "
              f"(noise gain against one pass {float((coef ** 2).sum()):.3f})")
