#!/usr/bin/python3
"""A plain numpy reading of NFOR (Bitterli et al. 2016, "Nonlinearly Weighted First-order
Regression for Denoising Monte Carlo Renderings") as a baseline for docs/RESULTS.md; not part of
shiftstack. The passes are split into two halves (even and odd passes); each half's colour is
regressed, per pixel, on the features (albedo, normal, depth, pixel position; first order, over
a (2r+1)^2 window) with robust NL-means weights computed from the *other* half's colour and the
variance the two halves measure; candidate filters (NL-means k and patch radius) are blended per
pixel by their error estimated from the halves (the squared difference of the two filtered halves
plus the squared difference between the filtered and the unfiltered mean beyond its noise, both
box-smoothed); each filtered half is kept within the range its colours span over 5x5 pixels
(a first-order fit can overshoot). Depth is compared on a log scale. Left out of the paper's method: the prefiltering of the features and the
collaborative (overlapping-window) reconstruction.

Usage: nfor_baseline.py PASSES_DIR OUT.exr [--radius 10] [--exposure 1]
Prints the seconds the filtering took (numpy, 1 thread) on stdout."""
import argparse
import glob
import os
import subprocess
import sys
import tempfile
import time

os.environ["OPENCV_IO_ENABLE_OPENEXR"] = "1"
import cv2  # noqa: E402
import numpy as np  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("passes")
ap.add_argument("out")
ap.add_argument("--radius", type=int, default=10)
ap.add_argument("--exposure", type=float, default=1.0)
args = ap.parse_args()

GROUPS = {"colour": ["R", "G", "B"], "albedo": ["albedo.R", "albedo.G", "albedo.B"],
          "normal": ["N.X", "N.Y", "N.Z"], "depth": ["Z"]}


def channels_of(path):
    out = subprocess.run(["oiiotool", "--info", "-v", path], capture_output=True, text=True,
                         check=True).stdout
    for line in out.splitlines():
        line = line.strip()
        if line.startswith("channel list:"):
            return [c.strip() for c in line.split(":", 1)[1].split(",")]
    raise SystemExit(f"{path}: no channel list")


def read_group(path, names, tmp):
    """Channels of a group as HxWxC float32 (through oiiotool, since cv2 reads only RGB(A))."""
    dst = os.path.join(tmp, "g.exr")
    subprocess.run(["oiiotool", path, "--ch", ",".join(names), "--chnames",
                    ",".join("RGB"[:len(names)]) if len(names) > 1 else "Y", "-d", "float",
                    "-o", dst], check=True, capture_output=True)
    a = cv2.imread(dst, cv2.IMREAD_UNCHANGED)
    if a.ndim == 2:
        return a[:, :, None].astype(np.float32)
    return a[:, :, ::-1].astype(np.float32)  # BGR -> RGB


files = sorted(glob.glob(os.path.join(args.passes, "pass_*.exr")))
if len(files) < 2:
    raise SystemExit(f"{args.passes}: need at least 2 passes")
have = channels_of(files[0])
groups = [g for g, names in GROUPS.items() if all(n in have for n in names)]
passes = {g: [] for g in groups}
with tempfile.TemporaryDirectory() as tmp:
    for f in files:
        for g in groups:
            passes[g].append(read_group(f, GROUPS[g], tmp))
t0 = time.perf_counter()
for g in groups:
    a = np.stack(passes[g]).astype(np.float64)
    if g == "depth":  # sky is +inf or huge: compare depths on a log scale, sky at the far end
        finite = np.isfinite(a) & (np.abs(a) < 1e20)
        far = np.abs(a[finite]).max() * 10 if finite.any() else 1.0
        a = np.log1p(np.where(finite, np.abs(a), far))
    a[~np.isfinite(a)] = 0.0
    passes[g] = a
col = passes["colour"]
K, H, W, _ = col.shape
A, B = col[0::2].mean(0).astype(np.float32), col[1::2].mean(0).astype(np.float32)


def box(x, r):
    """Mean over a (2r+1)^2 box, clipped at the image border, per channel."""
    if r == 0:
        return x
    k = 2 * r + 1
    return cv2.blur(x, (k, k), borderType=cv2.BORDER_REFLECT)


# Variance of one half's mean, from the two halves, smoothed.
var_half = box(((A - B) ** 2 / 2).astype(np.float32), 1)

# Features: the mean over all passes, each channel scaled to unit spread; pixel position too.
feats = []
for g in groups:
    if g == "colour":
        continue
    m = passes[g].mean(0)
    for c in range(m.shape[2]):
        x = m[:, :, c]
        s = x.std()
        if s > 1e-8:
            feats.append((x - x.mean()) / s)
yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
feats += [xx / W, yy / H]
F = np.stack(feats, -1).astype(np.float32)  # H x W x P
P = F.shape[2] + 1
R = args.radius


def shifted(x, dy, dx):
    """x at (y + dy, x + dx), edge-replicated, and a mask of where that lies inside."""
    ys = np.clip(np.arange(H) + dy, 0, H - 1)
    xs = np.clip(np.arange(W) + dx, 0, W - 1)
    inside = ((np.arange(H) + dy >= 0) & (np.arange(H) + dy < H))[:, None] & \
        ((np.arange(W) + dx >= 0) & (np.arange(W) + dx < W))[None, :]
    return x[ys][:, xs], inside


def regress(target, guide, vguide, k, f):
    """First-order weighted regression of `target` on the features, weights from `guide`."""
    XtWX = np.zeros((H, W, P, P), np.float64)
    XtWy = np.zeros((H, W, P, 3), np.float64)
    for dy in range(-R, R + 1):
        for dx in range(-R, R + 1):
            gq, inside = shifted(guide, dy, dx)
            vq, _ = shifted(vguide, dy, dx)
            d = ((guide - gq) ** 2 - (vguide + np.minimum(vguide, vq))) / (1e-10 + k * k * (vguide + vq))
            d = box(d.mean(2).astype(np.float32), f)
            w = np.exp(-np.maximum(d, 0.0)) * inside
            fq, _ = shifted(F, dy, dx)
            X = np.concatenate([np.ones((H, W, 1), np.float32), fq - F], -1)
            tq, _ = shifted(target, dy, dx)
            wX = w[:, :, None] * X
            XtWX += wX[:, :, :, None] * X[:, :, None, :]
            XtWy += wX[:, :, :, None] * tq[:, :, None, :]
    XtWX += 1e-4 * np.eye(P)[None, None]
    beta = np.linalg.solve(XtWX.reshape(-1, P, P), XtWy.reshape(-1, P, 3))
    return beta[:, 0, :].reshape(H, W, 3).astype(np.float32)


candidates = []
for k, f in ((0.5, 1), (0.5, 3), (1.0, 1), (1.0, 3)):
    FA = regress(A, B, var_half, k, f)  # half A, weighted by half B's colour
    FB = regress(B, A, var_half, k, f)
    # a first-order fit can overshoot where the window is poorly conditioned: keep each half
    # within the range its own colours span over the 5x5 pixels around
    for F_, T_ in ((FA, A), (FB, B)):
        lo = cv2.erode(T_.astype(np.float32), np.ones((5, 5), np.uint8))
        hi = cv2.dilate(T_.astype(np.float32), np.ones((5, 5), np.uint8))
        np.clip(F_, lo, hi, out=F_)
    Fm = 0.5 * (FA + FB)
    # error: the halves' disagreement (variance of the mean of two) and the part of the distance
    # to the unfiltered mean that its own noise (var_half / 2) does not explain (bias)
    var_est = (FA - FB) ** 2 / 4
    bias2 = np.maximum(0.0, (Fm - 0.5 * (A + B)) ** 2 - var_half / 2)
    err = box((var_est + bias2).mean(2).astype(np.float32), 3)
    candidates.append((Fm, err))
errs = np.stack([e for _, e in candidates])
wsel = 1.0 / (errs + 1e-10)
wsel /= wsel.sum(0, keepdims=True)
out = sum(wsel[i][:, :, None] * candidates[i][0] for i in range(len(candidates)))
seconds = time.perf_counter() - t0
cv2.imwrite(args.out, out[:, :, ::-1].astype(np.float32))
print(f"{seconds:.3f}")
