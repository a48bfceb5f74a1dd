#!/usr/bin/python3
"""Where two filtered images differ in SSIM and in which band of the error: for A and B against a
reference (LDR: clamped to [0, 1]; 8-bit sRGB, SSIM with a Gaussian window of sigma 1.5 px and
the usual constants, borders reflected, so within ~0.001 of `shiftstack eval`'s, which pads), the
mean SSIM over the regions where the reference is darker than --dark (sRGB, mean of RGB) and
over the rest, and the RMS of the 8-bit error (mean of RGB) split into bands: fine (the error less
its Gaussian blur of sigma 1.5 px), mid (1.5 to 6 px) and coarse (the blur of sigma 6 px).

Usage: scripts/ssim_regions.py A.exr B.exr REF.exr [--dark 0.4]
  A, B: preview.exr files (or any EXR of the same size); REF: the reference's plain average
  (`shiftstack filter REF_PASSES --out R --mode average`, R/preview.exr)."""
import argparse

import cv2
import numpy as np

from exr_ldr import read, srgb

ap = argparse.ArgumentParser()
ap.add_argument("a")
ap.add_argument("b")
ap.add_argument("ref")
ap.add_argument("--dark", type=float, default=0.4)
args = ap.parse_args()


def blur(v, sigma):
    return cv2.GaussianBlur(v, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)


def ssim_map(a, b):
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2
    ma, mb = blur(a, 1.5), blur(b, 1.5)
    va, vb, cab = blur(a * a, 1.5) - ma * ma, blur(b * b, 1.5) - mb * mb, blur(a * b, 1.5) - ma * mb
    return ((2 * ma * mb + c1) * (2 * cab + c2)) / ((ma * ma + mb * mb + c1) * (va + vb + c2))


ref = read(args.ref)
r8 = np.round(255 * srgb(ref))
dark = srgb(ref).mean(axis=2) < args.dark
print(f"reference darker than {args.dark} (sRGB): {dark.mean():.3f} of the image")
print("| image | relMSE | SSIM | SSIM dark | SSIM rest | fine dark / rest | mid dark / rest | "
      "coarse dark / rest |")
print("|---|---|---|---|---|---|---|---|")
for path in (args.a, args.b):
    x = read(path)
    if x.shape != ref.shape:
        raise SystemExit(f"{path}: {x.shape[1]}x{x.shape[0]}, the reference "
                         f"{ref.shape[1]}x{ref.shape[0]}")
    x8 = np.round(255 * srgb(x))
    s = np.mean([ssim_map(x8[..., c], r8[..., c]) for c in range(3)], axis=0)
    rel = np.mean((x - ref) ** 2 / (ref ** 2 + 0.01))
    e = (x8 - r8).mean(axis=2)
    b15, b6 = blur(e, 1.5), blur(e, 6.0)
    bands = [e - b15, b15 - b6, b6]

    def rms(v, m):
        return np.sqrt(np.mean(v[m] ** 2)) if m.any() else float("nan")

    cells = " | ".join(f"{rms(v, dark):.3f} / {rms(v, ~dark):.3f}" for v in bands)
    print(f"| {path} | {rel:.6f} | {s.mean():.4f} | {s[dark].mean() if dark.any() else float('nan'):.4f} | "
          f"{s[~dark].mean():.4f} | {cells} |")
