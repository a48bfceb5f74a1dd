#!/usr/bin/env bash
# Blender Cycles passes into shiftstack, for those who render with other tools: builtin:cornell
# rebuilt in Blender (scripts/cycles_cornell.py) and rendered by Cycles (CPU) as N passes, each
# with the Hammersley camera shifts (hammersley-centred; strata cells, the default of shiftstack's
# renderer, would need Cycles' box pixel filter narrowed to each cell: not done here) and Cycles' own Depth, Denoising
# Normal and Denoising Albedo passes, in multilayer EXR as Blender writes them, listed with their
# shifts in a passes.json; a reference of 2 unshifted Cycles renders of REFSPP samples (also a passes.json).
# Then `shiftstack filter passes.json --mode full` with the default weights and with the paper's,
# the plain average, and the default on N unshifted Cycles passes of the same seeds, each against
# the reference (`shiftstack eval --ldr`), with Cycles' render time (the render calls, not
# Blender's start-up) and the filter's wall time.
# Needs Debian's `blender` (installed here if missing and run as root; only the benchmarks use it).
# Usage: scripts/bench_cycles_passes.sh [build-dir] [WIDTH] [HEIGHT] [SPP] ["4 16"] [REFSPP]
set -euo pipefail
BUILD=${1:-build}
W=${2:-160}
H=${3:-120}
SPP=${4:-4}
NS=${5:-"4 16"}
REFSPP=${6:-1024}
BIN=$BUILD/shiftstack
HERE=$(cd "$(dirname "$0")" && pwd)
# shellcheck source=need_blender.sh
source "$HERE/need_blender.sh"
OUT=${OUT:-$(mktemp -d /tmp/shiftstack_cycles_passes_XXXXXX)}
mkdir -p "$OUT"
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"
echo "$(blender --version 2> /dev/null | head -1), shiftstack at $(git -C "$HERE" rev-parse --short HEAD 2> /dev/null || echo unknown); files in $OUT"

cycles() {  # DIR N SHIFT SPP SEED: renders the passes, prints the render calls' seconds
  if [ ! -f "$1/passes.json" ]; then
    blender -b --factory-startup --python "$HERE/cycles_cornell.py" -- --width "$W" \
      --height "$H" --spp "$4" --seed "$5" --passes "$2" --shift "$3" --out "$1" 2> /dev/null |
      sed -n 's/^cycles_render_s //p' > "$1.render_s"
  fi
  cat "$1.render_s"
}
filt() {  # INPUT OUTDIR [filter options]: prints the filter's wall seconds
  local in=$1 out=$2
  shift 2
  rm -rf "$out"
  /usr/bin/time -f "%e" -o "$out.t" "$BIN" filter "$in" --out "$out" --mode full --quiet "$@"
  cat "$out.t"
}
row() {  # N METHOD RENDER_S FILTER_S IMAGE
  local e
  e=$("$BIN" eval "$5" --ref "$OUT/ref/passes.json" --ldr --json)
  python3 - "$1" "$2" "$3" "$4" "$e" << 'PY'
import json, sys
n, method, r, f, e = sys.argv[1:6]
e = json.loads(e)
print(f"| {n} | {method} | {float(r):.2f} | {float(f):.2f} | {e['relmse']:.5f} | {e['ssim']:.4f} | "
      f"{e['edge_relmse']:.5f} | {e['edge_ssim']:.4f} |")
PY
}

echo "reference: 2 unshifted Cycles renders of $REFSPP spp ..." >&2
cycles "$OUT/ref" 2 none "$REFSPP" 4242 > /dev/null
NOISE=$("$BIN" eval "$OUT/ref/pass_0000.exr" --ref "$OUT/ref/passes.json" --ldr --json |
  python3 -c 'import json, sys; print("%.2g" % json.load(sys.stdin)["ref_noise_relmse"])')
echo
echo "builtin:cornell in Cycles, ${W}x${H}, $SPP spp per pass; reference 2 x $REFSPP spp (its own noise, from its halves: relMSE $NOISE, LDR)"
echo
echo "| N | method | Cycles render s | filter s | relMSE | SSIM | edge relMSE | edge SSIM |"
echo "|---|---|---|---|---|---|---|---|"
for N in $NS; do
  echo "N = $N: Cycles passes ..." >&2
  RS=$(cycles "$OUT/s$N" "$N" hammersley-centred "$SPP" 0)
  RU=$(cycles "$OUT/u$N" "$N" none "$SPP" 0)
  F=$(filt "$OUT/s$N/passes.json" "$OUT/f$N")
  row "$N" "plain average (shifted passes)" "$RS" 0 "$OUT/f$N/average.exr"
  row "$N" "shiftstack default (adaptive)" "$RS" "$F" "$OUT/f$N/preview.exr"
  F=$(filt "$OUT/s$N/passes.json" "$OUT/p$N" --weights paper)
  row "$N" "paper's weights, full mode" "$RS" "$F" "$OUT/p$N/preview.exr"
  F=$(filt "$OUT/u$N/passes.json" "$OUT/g$N")
  row "$N" "plain average (unshifted passes)" "$RU" 0 "$OUT/g$N/average.exr"
  row "$N" "shiftstack default on unshifted passes" "$RU" "$F" "$OUT/g$N/preview.exr"
done
