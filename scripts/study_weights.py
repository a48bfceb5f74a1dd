#!/usr/bin/python3
"""Parameter study of the adaptive weights (`filter --weights adaptive`): renders the study scenes
at N = 4 and 16 passes and several samples per pass, then searches the parameters one at a time
(coordinate descent, two rounds, from two starts) for the lowest geometric mean of relMSE (LDR) over every case,
overall and on the edge mask (equal weight). The held-out scene is not part of the search; it is
only evaluated with the chosen parameters. Writes OUT/study.csv and the section
"Adaptive weights: parameter study" of docs/RESULTS.md.

Usage: scripts/study_weights.py [--scenes cornell,stiff,clay,blinds] [--held-out wires] [--size 160x120]
                                [--spps 4,16] [--refspp 1024] [--shift strata] [--out /tmp/shiftstack_study]
                                [--fix radius=3] [--score "FLAGS" [--cases]]"""
import argparse
import csv
import itertools
import json
import math
import os
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from plot_common import replace_section  # noqa: E402

ap = argparse.ArgumentParser()
ap.add_argument("--scenes", default="cornell,stiff,clay,blinds")
ap.add_argument("--held-out", default="wires")
ap.add_argument("--size", default="160x120")
ap.add_argument("--spps", default="4,16")
ap.add_argument("--passes", default="4,16")
ap.add_argument("--refspp", type=int, default=1024)
ap.add_argument("--shift", default="strata", help="the passes' shift scheme (render --shift)")
ap.add_argument("--out", default="/tmp/shiftstack_study")
ap.add_argument("--bin", default=os.environ.get("BIN", "build/shiftstack"))
ap.add_argument("--fix", default="", metavar="K=V,...",
                help="hold parameters at these values (left out of the search), e.g. radius=3")
ap.add_argument("--score", metavar="FLAGS", default=None,
                help="no search: print the score of the binary's defaults plus these filter "
                     "flags (e.g. \"--blend-gamma 1.0\") on the study and the held-out cases")
ap.add_argument("--cases", action="store_true",
                help="with --score: also print every case's relMSE, edge relMSE and SSIM")
args = ap.parse_args()
W, H = (int(v) for v in args.size.split("x"))
root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
os.makedirs(args.out, exist_ok=True)
common = ["--width", str(W), "--height", str(H), "--quiet"]


def sh(cmd):
    return subprocess.run(cmd, check=True, capture_output=True, text=True).stdout


def render(scene, out, passes, spp, extra=()):
    if os.path.exists(os.path.join(out, "pass_%04d.exr" % (passes - 1))):
        return
    sh([args.bin, "render", "builtin:" + scene, "--out", out, "--passes", str(passes), "--spp",
        str(spp), *extra, *common])


cases = []  # (scene, N, spp, passes folder, reference folder)
scenes = args.scenes.split(",")
for scene in scenes + [args.held_out]:
    ref = os.path.join(args.out, scene, "ref")
    print(f"{scene}: reference, 2 x {args.refspp} spp ...", file=sys.stderr)
    render(scene, ref, 2, args.refspp, ["--shift", "none", "--seed", "4242"])
    for spp in (int(s) for s in args.spps.split(",")):
        for n in (int(v) for v in args.passes.split(",")):
            d = os.path.join(args.out, scene, f"n{n}_s{spp}" +
                             ("" if args.shift == "hammersley-centred" else "_" + args.shift))
            render(scene, d, n, spp, ["--shift", args.shift])
            cases.append((scene, n, spp, d, ref))

# The first start: the values of Rousselle et al. (colour k 0.45, features k 0.6).
# The shift-aware resampling starts off (0).
# B's fit starts as the weighted mean (order 0) and the blend at its previous default; the wide
# window off (wide-radius 0; its k-var as the small window's); the energy put back off
# (restore-sigma 0), and the stages added after the first study off: the plane fit (plane 0), the
# coarse level (coarse 0) and the feature-led candidate (select 0).
DEFAULTS = {"k-colour": 0.45, "k-feature": 0.6, "k-var": 1.0, "patch": 1, "radius": 3,
            "resample": 0.0, "resample-order": 0, "blend-gamma": 0.7, "wide-radius": 0,
            "wide-noise": 0.2, "wide-k-var": 1.0, "restore-sigma": 0.0, "plane": 0.0,
            "coarse": 0.0, "select": 0.0}
GRID = {"k-colour": [0.3, 0.45, 0.7, 1.0, 1.5], "k-feature": [0.3, 0.6, 1.0, 2.0],
        "k-var": [0.0, 0.5, 1.0, 2.0, 4.0], "patch": [0, 1, 2], "radius": [3, 4, 5],
        "resample": [0.0, 0.2, 0.25, 0.3, 0.35, 0.5], "resample-order": [0, 1, 2],
        "blend-gamma": [0.5, 0.7, 1.0], "wide-radius": [0, 5, 8, 10],
        "wide-noise": [0.1, 0.15, 0.2, 0.3, 0.5, 0.6], "wide-k-var": [0.0, 0.25, 0.5, 1.0],
        "restore-sigma": [0.0, 4.0, 8.0, 12.0], "plane": [0.0, 1.5, 3.0, 6.0],
        "coarse": [0.0, 2.0, 4.0, 8.0, 16.0], "select": [0.0, 0.6, 0.8, 1.0]}
# The second start: the binary's defaults before this study, as `filter --help` prints them.
PREVIOUS = {}
for line in sh([args.bin, "filter", "--help"]).splitlines():
    f = line.split()
    if f and f[0].startswith("--") and f[0][2:] in GRID and "=" in f[1]:
        PREVIOUS[f[0][2:]] = type(GRID[f[0][2:]][0])(f[1].split("=")[1])
    elif f and f[0] == "--radius" and "radius" in GRID:  # "(default: 5 with the adaptive ...)"
        PREVIOUS["radius"] = int(line.split("(default: ")[1].split()[0])
if set(PREVIOUS) != set(GRID):
    sys.exit(f"{args.bin} filter --help: no default for {', '.join(set(GRID) - set(PREVIOUS))}")
FIXED = {}
for kv in filter(None, args.fix.split(",")):
    k, v = kv.split("=")
    if k not in GRID:
        sys.exit(f"--fix: unknown parameter {k} (known: {', '.join(GRID)})")
    FIXED[k] = type(GRID[k][0])(v)
    del GRID[k]
DEFAULTS.update(FIXED)
PREVIOUS.update(FIXED)
memo = {}
rows = []


def evaluate(params, case):
    key = (tuple(sorted(params.items())), case[3])
    if key in memo:
        return memo[key]
    out = os.path.join(args.out, "o")
    flags = [x for k, v in sorted(params.items()) for x in (f"--{k}", str(v))]
    t0 = time.perf_counter()
    sh([args.bin, "filter", case[3], "--out", out, "--mode", "full", "--quiet", *flags])
    t = time.perf_counter() - t0
    e = json.loads(sh([args.bin, "eval", os.path.join(out, "preview.exr"), "--ref", case[4],
                       "--ldr", "--json"]))
    r = {"scene": case[0], "passes": case[1], "spp": case[2], **params, "filter_s": t,
         "relmse": e["relmse"], "ssim": e["ssim"], "edge_relmse": e.get("edge_relmse", 0)}
    rows.append(r)
    memo[key] = r
    return r


def score(params, study_cases):
    """Geometric mean over the cases of relMSE and edge relMSE (lower is better)."""
    logs = []
    for c in study_cases:
        r = evaluate(params, c)
        logs.append(math.log(r["relmse"]))
        if r["edge_relmse"] > 0:
            logs.append(math.log(r["edge_relmse"]))
    return math.exp(sum(logs) / len(logs))


study = [c for c in cases if c[0] in scenes]
held = [c for c in cases if c[0] == args.held_out]
if args.score is not None:
    flags = args.score.split()
    given = {flags[i].lstrip("-"): flags[i + 1] for i in range(0, len(flags) - 1, 2)}
    print(f"{args.score or '(defaults)'}: study score {score(given, study):.6f}, "
          f"held-out ({args.held_out}) score {score(given, held):.6f}")
    if args.cases:
        for c in study + held:
            r = evaluate(given, c)
            print(f"{c[0]} N={c[1]} spp={c[2]} relmse {r['relmse']:.5f} "
                  f"edge_relmse {r['edge_relmse']:.5f} ssim {r['ssim']:.4f}")
    sys.exit(0)
def descend(start, label):
    """Coordinate descent from `start`, two rounds: (best parameters, score, trace)."""
    best = dict(start)
    best_score = score(best, study)
    trace = [(f"start ({label})", dict(best), best_score)]
    for rnd in range(2):
        for k, values in GRID.items():
            for v in values:
                cand = dict(best)
                cand[k] = v
                s = score(cand, study)
                if s < best_score * (1 - 1e-3):
                    best, best_score = cand, s
            trace.append((f"round {rnd + 1}, {k}", dict(best), best_score))
            print(f"{label}: round {rnd + 1} {k}: {best} -> {best_score:.6f}", file=sys.stderr)
    return best, best_score, trace


# One parameter at a time finds a local optimum: the search runs from Rousselle's values and from
# the previous defaults, and keeps the better end.
runs = [descend(DEFAULTS, "Rousselle et al."), descend(PREVIOUS, "the previous defaults")]
best, best_score, trace = min(runs, key=lambda r: r[1])
other = max(runs, key=lambda r: r[1])

paper = {}  # the paper's weights, for the comparison in the table
def paper_eval(case):
    key = ("paper", case[3])
    if key in memo:
        return memo[key]
    out = os.path.join(args.out, "o")
    sh([args.bin, "filter", case[3], "--out", out, "--mode", "full", "--weights", "paper",
        "--quiet"])
    e = json.loads(sh([args.bin, "eval", os.path.join(out, "preview.exr"), "--ref", case[4],
                       "--ldr", "--json"]))
    memo[key] = e
    return e


with open(os.path.join(args.out, "study.csv"), "w", newline="") as f:
    wr = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
    wr.writeheader()
    wr.writerows(rows)

fmt = lambda p: ", ".join(f"--{k} {v}" for k, v in p.items())  # noqa: E731
lines = ["<!-- study:weights begin -->",
         f"Command: `scripts/study_weights.py --scenes {args.scenes} --held-out {args.held_out} "
         f"--size {args.size} --spps {args.spps} --passes {args.passes} --refspp {args.refspp}"
         f"{' --fix ' + args.fix if args.fix else ''}` "
         "(writes this section). Each case is `shiftstack filter --mode full` over the passes "
         "of one scene at N passes and S samples per pass (rendered with "
         f"`--shift {args.shift}`), measured against 2 unshifted halves "
         f"of {args.refspp} spp; the score is the geometric mean of relMSE and edge relMSE (LDR) "
         f"over the {len(study)} study cases. One parameter at a time over its grid "
         f"({'; '.join(k + ' ' + str(v) for k, v in GRID.items())}"
         f"{'; held: ' + ', '.join(f'{k} {v}' for k, v in FIXED.items()) if FIXED else ''}), "
         "two rounds, a change kept "
         "where it lowers the score by more than 0.1 %; from two starts, Rousselle et al.'s "
         "values and the previous defaults, the better end kept (the other: "
         f"{fmt(other[0])}, {other[1]:.5f}). The held-out "
         f"scene ({args.held_out}) took no part in the search.", "",
         "| step | parameters | score |", "|---|---|---|"]
for name, p, s in trace:
    lines.append(f"| {name} | {fmt(p)} | {s:.5f} |")
lines += ["", f"Chosen: {fmt(best)}. Per case, against the paper's weights (`--weights paper`, "
          "same passes, same mode):", "",
          "| scene | N | spp/pass | paper relMSE | adaptive relMSE | paper edge | adaptive edge "
          "| paper SSIM | adaptive SSIM | adaptive, --resample 0: relMSE / edge / SSIM |",
          "|---|---|---|---|---|---|---|---|---|---|"]
for c in study + held:
    a = evaluate(best, c)
    a0 = evaluate({**best, "resample": 0.0}, c)
    p = paper_eval(c)
    tag = " (held out)" if c in held else ""
    lines.append(f"| {c[0]}{tag} | {c[1]} | {c[2]} | {p['relmse']:.5f} | {a['relmse']:.5f} | "
                 f"{p.get('edge_relmse', 0):.5f} | {a['edge_relmse']:.5f} | {p['ssim']:.4f} | "
                 f"{a['ssim']:.4f} | {a0['relmse']:.5f} / {a0['edge_relmse']:.5f} / "
                 f"{a0['ssim']:.4f} |")
lines.append("<!-- study:weights end -->")
block = "\n".join(lines) + "\n"
replace_section(os.path.join(root, "docs", "RESULTS.md"), "<!-- study:weights begin -->",
                "<!-- study:weights end -->", block, "## Adaptive weights: parameter study")
print(block)
print("chosen:", json.dumps(best))
