#!/usr/bin/python3
"""Where the default is behind at equal time: reads the error-against-time tables of
docs/RESULTS.md (written by scripts/bench_quality.sh) and lists every row whose method beats the
default at that method's own wall time (the tables' last column) in relMSE, edge relMSE or SSIM.
shiftstack's own rows (the default, `--mode full`, the unshifted run) and NFOR are left out: the
quality issue (#11) asks for a win against the baselines. Prints one line per such row and their count.

Usage: scripts/quality_losses.py [--rev GIT_REV] [RESULTS.md]"""
import argparse
import os
import re
import subprocess
import sys

ap = argparse.ArgumentParser()
ap.add_argument("results", nargs="?",
                default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "docs",
                                     "RESULTS.md"))
ap.add_argument("--rev", help="read the file as of this git revision instead")
a = ap.parse_args()
if a.rev:
    root = os.path.dirname(os.path.abspath(a.results))
    text = subprocess.run(["git", "show", f"{a.rev}:docs/RESULTS.md"], cwd=root, check=True,
                          capture_output=True, text=True).stdout
else:
    text = open(a.results).read()

SKIP = ("shiftstack default", "shiftstack --mode full", "NFOR")
total = 0
for m in re.finditer(r"<!-- quality:(\S+) begin -->(.*?)<!-- quality:\S+ end -->", text, re.S):
    for line in m.group(2).splitlines():
        if not re.match(r"\| \d+ \|", line):
            continue
        c = [x.strip() for x in line.strip("|").split("|")]
        n, method = c[0], c[1]
        if method.startswith(SKIP):
            continue
        rel, ssim, edge = float(c[3]), float(c[4]), float(c[5])
        d = [float(x) for x in c[8].split("/")]  # the default at this method's time
        behind = []
        if d[0] > rel:
            behind.append(f"relMSE {d[0]:.5f} > {rel:.5f}")
        if d[1] > edge:
            behind.append(f"edges {d[1]:.5f} > {edge:.5f}")
        if d[2] < ssim:
            behind.append(f"SSIM {d[2]:.4f} < {ssim:.4f}")
        if behind:
            total += 1
            print(f"{m.group(1)} N={n} {method} at {c[2]} s: " + ", ".join(behind))
print(f"rows where the default is behind at equal time: {total}")
sys.exit(0)
