#!/usr/bin/python3
"""Where two filtered images differ in error: the per-pixel relMSE of A and of B against a
reference (LDR: clamped to [0, 1], relMSE = (x - r)^2 / (r^2 + 0.01) averaged over RGB, as
`shiftstack eval --ldr`), summed in BLOCK x BLOCK blocks; prints both totals, the blocks where A
loses most to B (with their share of A's whole excess) and each block's mean colours.

Usage: scripts/error_blocks.py A.exr B.exr REF.exr [--block 8] [--top 8]
  A, B: preview.exr files of `shiftstack filter`; REF: the reference's plain average
  (`shiftstack filter REF_PASSES --out R --mode average`, R/preview.exr)."""
import argparse

import numpy as np

from exr_ldr import read

ap = argparse.ArgumentParser()
ap.add_argument("a")
ap.add_argument("b")
ap.add_argument("ref")
ap.add_argument("--block", type=int, default=8)
ap.add_argument("--top", type=int, default=8)
args = ap.parse_args()


a, b, r = read(args.a), read(args.b), read(args.ref)
if not (a.shape == b.shape == r.shape):
    raise SystemExit(f"sizes differ: {a.shape} {b.shape} {r.shape}")
rel = lambda x: ((x - r) ** 2 / (r ** 2 + 0.01)).mean(axis=2)  # noqa: E731
ea, eb = rel(a), rel(b)
H, W = ea.shape
k = args.block
bh, bw = H // k, W // k
blocks = lambda e: e[:bh * k, :bw * k].reshape(bh, k, bw, k).sum(axis=(1, 3))  # noqa: E731
ba, bb = blocks(ea), blocks(eb)
excess = ba - bb
total = ea.sum() - eb.sum()
print(f"relMSE A {ea.mean():.6f}  B {eb.mean():.6f}  (A - B summed over pixels: {total:.4f})")
order = np.argsort(excess, axis=None)[::-1][:args.top]
cum = 0.0
print("block (x0, y0) | A - B | share of A's excess | mean RGB: ref / A / B")
for i in order:
    y, x = divmod(int(i), bw)
    cum += excess[y, x]
    sl = (slice(y * k, (y + 1) * k), slice(x * k, (x + 1) * k))
    fmt = lambda im: "(" + ", ".join(f"{v:.2f}" for v in im[sl].mean(axis=(0, 1))) + ")"  # noqa
    share = excess[y, x] / total if total > 0 else float("nan")
    print(f"({x * k}, {y * k}) | {excess[y, x]:.4f} | {share:.0%} | {fmt(r)} / {fmt(a)} / {fmt(b)}")
if total > 0:
    print(f"the top {len(order)} blocks hold {cum / total:.0%} of A's excess over B")
