#!/usr/bin/python3
"""Plots error against wall time from scripts/bench_quality.sh's quality.csv, makes an image of
crops side by side, and writes the scene's table into docs/RESULTS.md (between markers).

Usage: plot_error_vs_time.py OUT NAME WIDTH HEIGHT SPP REFSPP"""
import csv
import math
import os
import sys

from plot_common import crop_grid, load, plt, replace_section

out, name, width, height, spp, refspp = sys.argv[1:7]
# The table's tag (its markers in RESULTS.md and its images' names): the scene, "-sSPP" beyond 4
# spp per pass, "-WxH" beyond the tables' 160x120, so a run at another size adds its own table.
tag = name + ("" if spp == "4" else f"-s{spp}") + (
    "" if (width, height) == ("160", "120") else f"-{width}x{height}")
root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
docs = os.path.join(root, "docs")
rows = list(csv.DictReader(open(os.path.join(out, "quality.csv"))))
for r in rows:
    for k in ("passes", "run"):
        r[k] = int(r[k])
    for k in ("render_s", "filter_s", "wall_s", "relmse", "ssim", "edge_relmse", "edge_ssim",
              "ref_noise_relmse"):
        r[k] = float(r[k])
    r["ref_bias_relmse"] = float(r.get("ref_bias_relmse") or -1)  # older CSVs lack it
    r["dssim"] = 1.0 - r["ssim"]  # SSIM as an error, to interpolate like the others

LABEL = {"average": "plain average", "progressive": "shiftstack default (adaptive weights)",
         "paper": "paper's filter and constants (progressive)",
         "paper_full": "paper's constants, full mode",
         "full": "shiftstack --mode full (adaptive, no previews)",
         "noshift": "shiftstack noshift (sec. 6)",
         "bilateral_1image": "cross-bilateral, 1 image", "opencv_bilateral": "OpenCV bilateral",
         "opencv_nlmeans": "OpenCV NL-means", "nfor": "NFOR (numpy, scripts/nfor_baseline.py), unshifted passes",
         "adaptive_unshifted": "shiftstack --mode full on unshifted passes (--shift none)"}


def series(method, run=None):
    pts = [r for r in rows if r["method"] == method and (run is None or r["run"] == run)]
    return sorted(pts, key=lambda r: r["wall_s"])


fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
for ax, key, title in ((axes[0], "relmse", "relMSE (LDR)"), (axes[1], "edge_relmse", "relMSE on edges")):
    for method in ("average", "progressive"):
        for run, style in ((16, "-o"), (4, "--x")):
            if not series(method, run):
                continue
            pts = series(method, run)
            ax.plot([p["wall_s"] for p in pts], [p[key] for p in pts], style, ms=3,
                    label=f"{LABEL[method]}, N={run} run")
    for method in ("paper", "paper_full", "full", "noshift", "bilateral_1image",
                   "opencv_bilateral", "opencv_nlmeans", "nfor", "adaptive_unshifted"):
        pts = series(method)
        if not pts:
            continue
        ax.plot([p["wall_s"] for p in pts], [p[key] for p in pts], "-s", ms=4, label=LABEL[method])
    noise = rows[0]["ref_noise_relmse"]
    if noise > 0 and key == "relmse":
        ax.axhline(noise, color="gray", lw=0.8, ls=":", label="reference noise")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time, render + filter (s)")
    ax.set_ylabel(title)
    ax.grid(True, which="both", alpha=0.3)
axes[1].legend(fontsize=7, loc="upper right")
fig.suptitle(f"builtin:{name}, {width}x{height}, {spp} spp per pass")
fig.tight_layout()
plot_path = os.path.join(docs, f"quality_{tag}.png")
fig.savefig(plot_path, dpi=110)

# Crops: tone-mapped images around an edge and a caustic.
ref = 0.5 * (load(f"{out}/ref/pass_0000.exr") + load(f"{out}/ref/pass_0001.exr"))
images = [("reference", ref), ("plain average", load(f"{out}/run16/average.exr")),
          ("shiftstack (adaptive)", load(f"{out}/run16/preview.exr")),
          ("paper's constants", load(f"{out}/run16/modes/paper/preview.exr")),
          ("noshift", load(f"{out}/run16/modes/noshift/preview.exr")),
          ("bilateral 1 image", load(f"{out}/bilateral16/preview.exr")),
          ("OpenCV bilateral", load(f"{out}/cv16/opencv_bilateral.exr")),
          ("OpenCV NL-means", load(f"{out}/cv16/opencv_nlmeans.exr")),
          ("NFOR (numpy)", load(f"{out}/nfor16/nfor.exr"))]
boxes = [("sphere edge", (0.18, 0.55, 0.45, 0.85)), ("caustic", (0.55, 0.68, 0.85, 0.98))]
crop_grid(images, boxes, os.path.join(docs, f"crops_{tag}.png"),
          size=(2.0, 2.2))

# Table at equal time: each method's point against the plain average and against the default
# (its progressive previews, one per pass), interpolated (log-log) to the same wall time.
def curve_at(curve, t, key, average=True):
    """The curve's error at time t, log-log interpolated. Before its first point it is held (the
    default) or extrapolated as ~1/time (the average); after its last point the average is
    extrapolated as ~1/time and the default held at its last value (a bound: more time would
    only help it)."""
    ts = [p["wall_s"] for p in curve]
    es = [p[key] for p in curve]
    if t <= ts[0]:
        return es[0] * ts[0] / t if average else es[0]
    if t >= ts[-1]:
        return es[-1] * ts[-1] / t if average else es[-1]
    for k in range(1, len(ts)):
        if ts[k] >= t:
            f = (math.log(t) - math.log(ts[k - 1])) / (math.log(ts[k]) - math.log(ts[k - 1]))
            return math.exp(math.log(es[k - 1]) + f * (math.log(es[k]) - math.log(es[k - 1])))
    return es[-1]


avg = series("average", 16)
average_at = lambda t, key: curve_at(avg, t, key)  # noqa: E731


def default_at(t, key):
    """The better of the default's two runs (N = 4 and 16: one preview per pass) at time t."""
    return min(curve_at(series("progressive", n), t, key, False) for n in (4, 16))



lines = [f"<!-- quality:{tag} begin -->",
         f"### builtin:{name}, {width}x{height}, {spp} spp per pass",
         "",
         f"Command: `scripts/bench_quality.sh builtin:{name} {width} {height} {spp} {refspp}` "
         "(this section, the plot and the crops are written by `scripts/plot_error_vs_time.py`). "
         f"Reference: 2 unshifted halves of {refspp} spp; its own remaining noise, estimated from "
         f"the halves, is relMSE {rows[0]['ref_noise_relmse']:.2g} (LDR): smaller differences are not "
         "measurable" + (
             f"; its tone-mapped bias (the clamp's, a lower estimate from the halves) is relMSE "
             f"{rows[0]['ref_bias_relmse']:.2g}" if rows[0]["ref_bias_relmse"] >= 0 else "") +
         ". Errors are on the tone-mapped (LDR) images; 'edges' is the edge mask of "
         "`shiftstack eval`. Time is wall time of render + filter on this machine (2 cores): "
         "the default's previews at their times in its run (`shiftstack run`, whose previews "
         "share the cores with the render); every other row, the plain average included, "
         "charged the render time of the same passes rendered alone (`shiftstack render`) "
         "plus its own filter's.",
         "",
         "'default at equal time' is the default's relMSE (and edge relMSE) at that method's time, "
         "the better of its two runs (their previews after every sweep), held at its last value "
         "beyond the run: where it is lower, the default wins at equal time.",
         "",
         "| N | method | time s | relMSE | SSIM | edge relMSE | edge SSIM | plain average at equal "
         "time: relMSE | default at equal time: relMSE / edge relMSE / SSIM |",
         "|---|---|---|---|---|---|---|---|---|"]
for n in (4, 16):
    for method in ("average", "progressive", "paper", "paper_full", "full", "noshift",
                   "bilateral_1image", "opencv_bilateral", "opencv_nlmeans", "nfor",
                   "adaptive_unshifted"):
        pts = [r for r in rows if r["run"] == n and r["method"] == method and r["passes"] == n]
        if not pts:
            continue
        p = pts[-1]
        lines.append(f"| {n} | {LABEL[method]} | {p['wall_s']:.2f} | {p['relmse']:.5f} | "
                     f"{p['ssim']:.4f} | {p['edge_relmse']:.5f} | {p['edge_ssim']:.4f} | "
                     f"{average_at(p['wall_s'], 'relmse'):.5f} | "
                     f"{default_at(p['wall_s'], 'relmse'):.5f} / "
                     f"{default_at(p['wall_s'], 'edge_relmse'):.5f} / "
                     f"{1 - default_at(p['wall_s'], 'dssim'):.4f} |")
lines += ["", f"![error against time](quality_{tag}.png)", "", f"![crops](crops_{tag}.png)",
          f"<!-- quality:{tag} end -->"]
block = "\n".join(lines) + "\n"
replace_section(os.path.join(docs, "RESULTS.md"), f"<!-- quality:{tag} begin -->",
                f"<!-- quality:{tag} end -->", block, "## Error against run time")
print(block)
