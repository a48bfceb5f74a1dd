#!/usr/bin/python3
"""Would the plane fit's correction gain from being smoothed over its neighbours? An offline
probe on a quality table's passes (scripts/bench_quality.sh's run folders): the final image with
the plane fit (`filter --mode full`) less the one without (`--plane 0`) is the correction; it is
averaged over the (2S+1)^2 pixels around (or 2S+1 along x or y) whose mean normal (over the
passes) is within 0.1, relative mean depth within 2 %, the passes' normals agree (variance
< 0.01) and the image without the correction within a relative colour tolerance CT (keeps lights
and bright edges apart), then added back; prints relMSE / SSIM / edge relMSE (`shiftstack eval
--ldr` against the table's reference) of the default, of `--plane 0` and of the smoothed
correction. docs/RESULTS.md, "Tried offline: the plane fit's correction smoothed".

Usage: scripts/plane_smooth_probe.py TABLE_DIR N [S=1] [CT=0.3] [xy|x|y] [--bin build/shiftstack]
  TABLE_DIR: e.g. /tmp/shiftstack_quality_clay_s4 (holds runN/passes and ref)"""
import argparse
import json
import os
import shutil
import subprocess
import tempfile

os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")
import cv2  # noqa: E402
import numpy as np  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("table")
ap.add_argument("n")
ap.add_argument("s", nargs="?", type=int, default=1)
ap.add_argument("ct", nargs="?", type=float, default=0.3)
ap.add_argument("mode", nargs="?", default="xy", choices=("xy", "x", "y"))
ap.add_argument("--bin", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "..",
                                              "build", "shiftstack"))
a = ap.parse_args()
passes = os.path.join(a.table, f"run{a.n}", "passes")
tmp = tempfile.mkdtemp(prefix="plane_probe_")


def filtered(name, *opts):
    out = os.path.join(tmp, name)
    subprocess.run([a.bin, "filter", passes, "--out", out, "--mode", "full", "--quiet", *opts],
                   check=True)
    return os.path.join(out, "preview.exr")


def read(path):
    return cv2.imread(path, cv2.IMREAD_UNCHANGED)[..., 2::-1].astype(np.float64)


def channels(path, names):
    """The pass's channels `names` (three), through oiiotool (OpenCV reads R, G, B only)."""
    out = os.path.join(tmp, "ch.exr")
    subprocess.run(["oiiotool", path, "--ch", f"R={names[0]},G={names[1]},B={names[2]}", "-o",
                    out], check=True)
    return read(out)


with_plane, without = filtered("plane"), filtered("noplane", "--plane", "0")
a3, a0 = read(with_plane), read(without)
files = sorted(f for f in os.listdir(passes) if f.endswith(".exr"))
normals = [channels(os.path.join(passes, f), ("N.X", "N.Y", "N.Z")) for f in files]
depths = [channels(os.path.join(passes, f), ("Z", "Z", "Z"))[..., 0] for f in files]
n = np.mean(normals, axis=0)
z = np.mean(depths, axis=0)
nvar = np.mean([((v - n) ** 2).sum(-1) for v in normals], axis=0)
corr = a3 - a0
H, W = z.shape
acc = np.zeros_like(corr)
wsum = np.zeros((H, W))
dys = range(-a.s, a.s + 1) if a.mode != "x" else [0]
dxs = range(-a.s, a.s + 1) if a.mode != "y" else [0]
with np.errstate(invalid="ignore", divide="ignore"):
    for dy in dys:
        for dx in dxs:
            # centre p at [ys, xs], neighbour q at [yd, xd] = p + (dy, dx)
            ys, yd = slice(max(0, -dy), H - max(0, dy)), slice(max(0, dy), H - max(0, -dy))
            xs, xd = slice(max(0, -dx), W - max(0, dx)), slice(max(0, dx), W - max(0, -dx))
            nd = ((n[ys, xs] - n[yd, xd]) ** 2).sum(-1)
            zd = np.abs(z[ys, xs] - z[yd, xd]) / np.maximum(np.abs(z[ys, xs]), 1e-6)
            cd = (np.abs(a0[ys, xs] - a0[yd, xd]) / (np.abs(a0[ys, xs]) + 0.02)).max(-1)
            ok = (cd < a.ct) & (nd < 0.01) & (zd < 0.02) & (nvar[yd, xd] < 0.01)
            acc[ys, xs] += ok[..., None] * corr[yd, xd]
            wsum[ys, xs] += ok
smoothed = a0 + np.where(wsum[..., None] > 0, acc / np.maximum(wsum, 1)[..., None], corr)
probe = os.path.join(tmp, "smoothed.exr")
cv2.imwrite(probe, smoothed[..., ::-1].astype(np.float32))


def ev(path):
    r = subprocess.run([a.bin, "eval", path, "--ref", os.path.join(a.table, "ref"), "--ldr",
                        "--json"], capture_output=True, text=True, check=True)
    d = json.loads(r.stdout)
    return d["relmse"], d["ssim"], d["edge_relmse"]


res = {name: ev(p) for name, p in (("default", with_plane), ("--plane 0", without),
                                   (f"smoothed S={a.s} {a.mode} CT={a.ct}", probe))}
base = res["default"]
for name, (rel, ssim, edge) in res.items():
    print(f"{os.path.basename(a.table)} N={a.n} {name:24s} relMSE {rel:.6f} SSIM {ssim:.4f} "
          f"edges {edge:.6f}  (x{rel / base[0]:.3f}, edges x{edge / base[2]:.3f})")
shutil.rmtree(tmp)
