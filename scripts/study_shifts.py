#!/usr/bin/python3
"""The shift schemes against each other through the filter: renders every scene at N passes and S
samples per pass with each scheme (`shiftstack render --shift SCHEME`), filters each set with
`shiftstack filter --mode full` (the default weights, plus any FLAGS given with the scheme) and
measures the result (and the passes' plain mean, `average.exr`) against 2 unshifted halves of
REFSPP spp, LDR relMSE, edge relMSE and SSIM (`shiftstack eval`). Prints a markdown table per
case and the geometric means per scheme.

Usage: scripts/study_shifts.py [--bin build/shiftstack] [--out /tmp/shiftstack_shifts]
                               [--scenes cornell,stiff,clay,blinds,wires] [--passes 4,16]
                               [--spps 4,16] [--size 160x120] [--refspp 1024]
                               [SCHEME[:FLAGS] ...]   (default: strata hammersley-centred none)"""
import argparse
import json
import math
import os
import subprocess
import sys

ap = argparse.ArgumentParser()
ap.add_argument("--bin", default=os.environ.get("BIN", "build/shiftstack"))
ap.add_argument("--out", default="/tmp/shiftstack_shifts")
ap.add_argument("--scenes", default="cornell,stiff,clay,blinds,wires")
ap.add_argument("--passes", default="4,16")
ap.add_argument("--spps", default="4,16")
ap.add_argument("--size", default="160x120")
ap.add_argument("--refspp", type=int, default=1024)
ap.add_argument("configs", nargs="*", default=["strata", "hammersley-centred", "none"])
args = ap.parse_args()
W, H = args.size.split("x")
common = ["--width", W, "--height", H, "--quiet"]
configs = [(c.split(":", 1) + [""])[:2] for c in args.configs]


def sh(cmd):
    return subprocess.run(cmd, check=True, capture_output=True, text=True).stdout


def render(scene, out, passes, spp, extra):
    if not os.path.exists(os.path.join(out, "pass_%04d.exr" % (passes - 1))):
        sh([args.bin, "render", "builtin:" + scene, "--out", out, "--passes", str(passes),
            "--spp", str(spp), *extra, *common])


def evaluate(image, ref):
    e = json.loads(sh([args.bin, "eval", image, "--ref", ref, "--ldr", "--json"]))
    return e["relmse"], e.get("edge_relmse", 0.0), e["ssim"]


results = {}  # (scheme, flags, "filter" | "mean") -> [(relmse, edge, ssim)]
print("| scene | N | spp | " + " | ".join(f"{s} {f}".strip() + ": relMSE / edge / SSIM"
                                          for s, f in configs) + " |")
print("|---|---|---|" + "---|" * len(configs))
out = os.path.join(args.out, "o")
for scene in args.scenes.split(","):
    ref = os.path.join(args.out, scene, "ref")
    render(scene, ref, 2, args.refspp, ["--shift", "none", "--seed", "4242"])
    for n in (int(v) for v in args.passes.split(",")):
        for spp in (int(v) for v in args.spps.split(",")):
            cells = []
            for scheme, flags in configs:
                d = os.path.join(args.out, scene, scheme, f"n{n}_s{spp}_{W}x{H}")
                render(scene, d, n, spp, ["--shift", scheme])
                sh([args.bin, "filter", d, "--out", out, "--mode", "full", "--quiet",
                    *flags.split()])
                r = evaluate(os.path.join(out, "preview.exr"), ref)
                m = evaluate(os.path.join(out, "average.exr"), ref)
                results.setdefault((scheme, flags, "filter"), []).append(r)
                results.setdefault((scheme, flags, "mean"), []).append(m)
                cells.append(f"{r[0]:.5f} / {r[1]:.5f} / {r[2]:.4f}")
            print(f"| {scene} | {n} | {spp} | " + " | ".join(cells) + " |", flush=True)


def geo(v, i):
    return math.exp(sum(math.log(max(x[i], 1e-9)) for x in v) / len(v))


print()
print("| scheme | output | geometric mean relMSE | edge relMSE | mean SSIM | cases |")
print("|---|---|---|---|---|---|")
for (scheme, flags, what), v in results.items():
    name = f"{scheme} {flags}".strip()
    label = "filtered (--mode full)" if what == "filter" else "plain mean of the passes"
    print(f"| {name} | {label} | {geo(v, 0):.5f} | {geo(v, 1):.5f} | "
          f"{sum(x[2] for x in v) / len(v):.4f} | {len(v)} |")
