#!/usr/bin/python3
"""Table, plot and crops of scripts/bench_shifts.sh's results: Hammersley against Sobol against no
shift. Writes docs/RESULTS.md's section between markers, docs/shifts_NAME.png and
docs/crops_shifts_NAME.png.

Usage: plot_shifts.py OUT NAME WIDTH HEIGHT "SPP ..." REFSPP"""
import csv
import os
import sys

from plot_common import crop_grid, load, plt, replace_section

out, name, width, height, spps, refspp = sys.argv[1:7]
spps = [int(s) for s in spps.split()]
root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
docs = os.path.join(root, "docs")


def read(path):
    rows = list(csv.DictReader(open(path)))
    for r in rows:
        for k in r:
            if k in ("spp", "run", "passes"):
                r[k] = int(r[k])
            elif k not in ("shift", "method"):
                r[k] = float(r[k])
    return rows


rows = read(os.path.join(out, "shifts.csv"))  # every pass, against the unshifted reference
foot = {(r["spp"], r["shift"], r["run"], r["method"]): r
        for r in read(os.path.join(out, "footprint.csv"))}
SHIFTS = ("strata", "hammersley-centred", "hammersley", "sobol", "none")
MARK = {"strata": "v", "hammersley-centred": "D", "hammersley": "o", "sobol": "s", "none": "^"}

fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
for ax, key, title in ((axes[0], "relmse", "relMSE (LDR), unshifted reference"),
                       (axes[1], "edge_relmse", "relMSE on edges, unshifted reference")):
    for spp, ls in zip(spps, ("-", "--", ":")):
        for shift in SHIFTS:
            pts = sorted([r for r in rows if r["spp"] == spp and r["shift"] == shift and
                          r["run"] == 16 and r["method"] == "progressive"],
                         key=lambda r: r["wall_s"])
            ax.plot([p["wall_s"] for p in pts], [p[key] for p in pts], ls + MARK[shift], ms=3,
                    label=f"{shift}, {spp} spp/pass")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time, render + filter (s)")
    ax.set_ylabel(title)
    ax.grid(True, which="both", alpha=0.3)
axes[1].legend(fontsize=7)
fig.suptitle(f"builtin:{name}, {width}x{height}, progressive preview of the N=16 runs")
fig.tight_layout()
fig.savefig(os.path.join(docs, f"shifts_{name}.png"), dpi=110)


top = spps[-1]  # the most samples per pass: the shifts' structure shows above the noise
images = [("reference (unshifted)", 0.5 * (load(f"{out}/ref/pass_0000.exr") +
                                            load(f"{out}/ref/pass_0001.exr"))),
          ("footprint reference", load(f"{out}/footref/average.exr"))]
for n in (4, 16):
    for shift in SHIFTS:
        images.append((f"{shift} N={n}", load(f"{out}/s{top}/{shift}{n}/preview.exr")))
boxes = [("fence, lines, sky", (0.02, 0.24, 0.20, 0.40)), ("lattice", (0.30, 0.38, 0.48, 0.54)),
         ("fence on ground", (0.60, 0.62, 0.78, 0.78))]
crop_grid(images, boxes, os.path.join(docs, f"crops_shifts_{name}.png"),
          title=f"progressive previews, {top} spp per pass")

begin, end = f"<!-- shifts:{name} begin -->", f"<!-- shifts:{name} end -->"
noise = rows[0]["ref_noise_relmse"]
lines = [begin, f"### builtin:{name}, {width}x{height}", "",
         f"Command: `scripts/bench_shifts.sh builtin:{name} {width} {height} \"{' '.join(map(str, spps))}\" "
         f"{refspp}` (this section, the plot and the crops are written by "
         "`scripts/plot_shifts.py`). Two references: the unshifted one (2 halves of "
         f"{refspp} spp, own noise relMSE {noise:.2g}) and the footprint one (64 passes of "
         f"{int(refspp) // 16} spp with per-pixel Sobol shifts, averaged: the box pixel widened by "
         "the shifts, which every shifted run converges to). Errors are LDR, of the final image "
         "of each run; 'edges' is the edge mask of the unshifted reference's AOVs; time is render "
         "+ filter wall time on this machine (2 cores).", "",
         "| spp/pass | N | method | shift | time s | relMSE | edge relMSE | SSIM | "
         "footprint: relMSE | edge relMSE | SSIM |",
         "|---|---|---|---|---|---|---|---|---|---|---|"]
for spp in spps:
    for n in (4, 16):
        for method in ("progressive", "full", "average"):
            for shift in SHIFTS:
                pts = [r for r in rows if r["spp"] == spp and r["shift"] == shift and
                       r["run"] == n and r["method"] == method and r["passes"] == n]
                f = foot.get((spp, shift, n, method))
                if not pts or not f:
                    continue
                p = pts[-1]
                lines.append(
                    f"| {spp} | {n} | {method} | {shift} | {p['wall_s']:.2f} | {p['relmse']:.5f} | "
                    f"{p['edge_relmse']:.5f} | {p['ssim']:.4f} | {f['relmse']:.5f} | "
                    f"{f['edge_relmse']:.5f} | {f['ssim']:.4f} |")
lines += ["", f"![error against time by shift](shifts_{name}.png)", "",
          f"![crops by shift](crops_shifts_{name}.png)", end]
block = "\n".join(lines) + "\n"
replace_section(os.path.join(docs, "RESULTS.md"), begin, end, block,
                "## Shifts: Hammersley, Sobol, none")
print(block)
