#!/usr/bin/env python3
"""Noise per sample of shiftstack's renderer: renders one unshifted pass twice with different
seeds and prints the relMSE of one render (half the mean of (a - b)^2 / (((a + b) / 2)^2 + 0.01)),
HDR and tone-mapped (clamped to [0, 1]), and the mean radiance (which must not move).
Usage: OPENCV_IO_ENABLE_OPENEXR=1 /usr/bin/python3 scripts/render_noise.py BINARY SCENE SPP W H
Compare two builds (say a worktree of an older commit) by running it with each, alternating.
With --pair A.exr B.exr it measures two renders made elsewhere (RGB taken from each; what
scripts/bench_render_vs_cycles.sh does for both renderers): prints "HDR_RELMSE MEAN"."""
import os
import subprocess
import sys
import tempfile

os.environ.setdefault("OPENCV_IO_ENABLE_OPENEXR", "1")
import cv2  # noqa: E402
import numpy as np  # noqa: E402



def rgb(path):
    return cv2.imread(path, cv2.IMREAD_UNCHANGED)[..., :3].astype(np.float64)


def noise(a, b):
    m = 0.5 * (a + b)
    return float(np.mean((a - b) ** 2 / (m * m + 1e-2))) / 2


if sys.argv[1] == "--pair":
    a, b = rgb(sys.argv[2]), rgb(sys.argv[3])
    print(f"{noise(a, b):.9f} {0.5 * (a + b).mean():.9f}")
    sys.exit(0)

binary, scene, spp, width, height = sys.argv[1:6]
imgs = []
with tempfile.TemporaryDirectory() as tmp:
    for seed in (1, 2):
        d = f"{tmp}/s{seed}"
        subprocess.run([binary, "render", scene, "--out", d, "--passes", "1", "--spp", spp,
                        "--width", width, "--height", height, "--seed", str(seed), "--shift",
                        "none", "--quiet"], check=True)
        subprocess.run(["oiiotool", f"{d}/pass_0000.exr", "--ch", "R,G,B", "-o", f"{d}/rgb.exr"],
                       check=True)
        imgs.append(rgb(f"{d}/rgb.exr"))

a, b = imgs
print(f"{scene} {width}x{height} {spp} spp: relMSE HDR {noise(a, b):.5f} "
      f"LDR {noise(np.clip(a, 0, 1), np.clip(b, 0, 1)):.5f} mean {0.5 * (a + b).mean():.5f}")
