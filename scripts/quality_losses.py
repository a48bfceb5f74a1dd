#!/usr/bin/python3
"""Where the default is behind at equal time: reads the error-against-time tables of
docs/RESULTS.md (written by scripts/bench_quality.sh) and lists every row whose method beats the
default at that method's own wall time (the tables' last column) in relMSE, edge relMSE or SSIM.
shiftstack's own rows (the default, `--mode full`, the unshifted run) and NFOR are left out: the
quality issue (#11) asks for a win against the baselines. Prints one line per such row and their count.
Each row is also marked by what the default's final (its last preview, the same N) does against
it on the measures where it is behind: "final ahead" where it wins on all of them (so the row is
lost to time alone: the default's filter costs more than the baseline's and its better image comes
later), "final behind" where it loses on one at least (a loss of quality, not of time), "final
level" where it is neither (equal on one at least to the tables' digits), with the final's
figures; the closing lines count the three.

Usage: scripts/quality_losses.py [--rev GIT_REV] [RESULTS.md]"""
import argparse
import collections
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
by_size = collections.Counter()  # rows behind per image size (the tag's -WxH; none: 160x120)
quality = 0  # rows where the default's final is behind too
levels = 0  # ... level with the baseline (to the tables' digits), behind on nothing
for m in re.finditer(r"<!-- quality:(\S+) begin -->(.*?)<!-- quality:\S+ end -->", text, re.S):
    table = [[x.strip() for x in line.strip("|").split("|")] for line in m.group(2).splitlines()
             if re.match(r"\| \d+ \|", line)]
    final = {c[0]: c for c in table if c[1].startswith("shiftstack default")}
    for c in table:
        n, method = c[0], c[1]
        if method.startswith(SKIP):
            continue
        d = [float(x) for x in c[8].split("/")]  # the default at this method's time
        f = final[n]  # the default's final: time, relMSE, SSIM, edge relMSE
        behind, worse, level = [], [], []
        # (name, the method's, the default's at its time, the default's final, digits, sign):
        # sign 1 where lower is better, -1 where higher is
        for name, base, at, fin, digits, sign in (
                ("relMSE", float(c[3]), d[0], float(f[3]), 5, 1),
                ("edges", float(c[5]), d[1], float(f[5]), 5, 1),
                ("SSIM", float(c[4]), d[2], float(f[4]), 4, -1)):
            if sign * at > sign * base:
                op = ">" if sign > 0 else "<"
                behind.append(f"{name} {at:.{digits}f} {op} {base:.{digits}f}")
                if sign * fin > sign * base:
                    worse.append(f"{name} {fin:.{digits}f}")
                elif fin == base:
                    level.append(f"{name} {fin:.{digits}f}")
        if behind:
            total += 1
            size = re.search(r"-(\d+x\d+)$", m.group(1))
            by_size[size.group(1) if size else "160x120"] += 1
            quality += bool(worse)
            levels += bool(level) and not worse
            mark = (f"final behind at {f[2]} s: " + ", ".join(worse) if worse else
                    f"final level at {f[2]} s: " + ", ".join(level) if level else
                    f"final ahead at {f[2]} s")
            print(f"{m.group(1)} N={n} {method} at {c[2]} s: " + ", ".join(behind) + f" [{mark}]")
print(f"of them, the default's final behind too (quality): {quality}; level: {levels}; final "
      f"ahead (time): {total - quality - levels}")
if len(by_size) > 1:
    print("by size: " + ", ".join(f"{k} {v}" for k, v in sorted(by_size.items())))
print(f"rows where the default is behind at equal time: {total}")
sys.exit(0)
