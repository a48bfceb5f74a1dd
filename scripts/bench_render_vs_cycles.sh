#!/usr/bin/env bash
# shiftstack's renderer against Blender Cycles (CPU) on builtin:cornell: samples per second at the
# same resolution, samples per pixel, bounce limit and light setup (scripts/cycles_cornell.py
# rebuilds the scene in Blender), on 1 and 2 threads, alternating, the faster of two runs each;
# then the noise each leaves per sample (relMSE between two renders of different seeds, halved),
# so that the time each needs for the same noise can be compared too.
# Needs Debian's `blender` (installed here if missing and run as root; only this benchmark uses it).
# Usage: scripts/bench_render_vs_cycles.sh [build-dir] [WIDTH] [HEIGHT] [SPP]
set -euo pipefail
BUILD=${1:-build}
W=${2:-320}
H=${3:-240}
SPP=${4:-64}
BIN=$BUILD/shiftstack
HERE=$(cd "$(dirname "$0")" && pwd)
# shellcheck source=need_blender.sh
source "$HERE/need_blender.sh"
OUT=$(mktemp -d /tmp/shiftstack_cycles_XXXXXX)
trap 'rm -rf "$OUT"' EXIT
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"
echo "$(blender --version 2> /dev/null | head -1), shiftstack at $(git -C "$HERE" rev-parse --short HEAD 2> /dev/null || echo unknown)"

ours() {  # THREADS SEED DIR: prints wall seconds of the whole process
  rm -rf "$3"
  /usr/bin/time -f "%e" -o "$OUT/t.txt" "$BIN" render builtin:cornell --out "$3" --passes 1 \
    --spp "$SPP" --width "$W" --height "$H" --threads "$1" --seed "$2" --shift none --quiet
  cat "$OUT/t.txt"
}
cycles() {  # THREADS SEED FILE: prints seconds of the render call (Blender's start-up not counted)
  blender -b --factory-startup --python "$HERE/cycles_cornell.py" -- --width "$W" --height "$H" \
    --spp "$SPP" --threads "$1" --seed "$2" --out "$3" 2> /dev/null |
    sed -n 's/^cycles_render_s //p'
}
min() { printf '%s\n' "$@" | sort -g | head -1; }

N=$((W * H * SPP))
echo
echo "| renderer | threads | samples | seconds (best of 2) | Msamples/s |"
echo "|---|---|---|---|---|"
declare -A BEST
for T in 1 2; do
  a1=$(ours "$T" 1 "$OUT/o"); c1=$(cycles "$T" 1 "$OUT/c.exr")
  a2=$(ours "$T" 1 "$OUT/o"); c2=$(cycles "$T" 1 "$OUT/c.exr")
  BEST[ours$T]=$(min "$a1" "$a2")
  BEST[cycles$T]=$(min "$c1" "$c2")
  for r in ours cycles; do
    s=${BEST[$r$T]}
    printf "| %s | %d | %d | %s | %.2f |\n" "$([ $r = ours ] && echo shiftstack || echo 'Cycles (CPU)')" \
      "$T" "$N" "$s" "$(echo "$N / $s / 1000000" | bc -l)"
  done
done
echo
for T in 1 2; do
  printf "samples/s, shiftstack / Cycles, %d thread(s): %.2f\n" "$T" \
    "$(echo "${BEST[cycles$T]} / ${BEST[ours$T]}" | bc -l)"
done
printf "thread scaling 1 -> 2: shiftstack %.2fx, Cycles %.2fx\n" \
  "$(echo "${BEST[ours1]} / ${BEST[ours2]}" | bc -l)" \
  "$(echo "${BEST[cycles1]} / ${BEST[cycles2]}" | bc -l)"

# Noise per sample: two renders of different seeds each (2 threads), RGB only.
ours 2 1 "$OUT/n1" > /dev/null
ours 2 2 "$OUT/n2" > /dev/null
cycles 2 1 "$OUT/c1.exr" > /dev/null
cycles 2 2 "$OUT/c2.exr" > /dev/null
for k in 1 2; do oiiotool "$OUT/n$k/pass_0000.exr" --ch R,G,B -o "$OUT/o$k.exr"; done
read -r N_OURS MEAN_OURS < <(/usr/bin/python3 "$HERE/render_noise.py" --pair "$OUT/o1.exr" "$OUT/o2.exr")
read -r N_CYC MEAN_CYC < <(/usr/bin/python3 "$HERE/render_noise.py" --pair "$OUT/c1.exr" "$OUT/c2.exr")
printf "noise per render (relMSE, HDR), same samples: shiftstack %.4g, Cycles %.4g\n" "$N_OURS" "$N_CYC"
# Noise falls as 1/samples, so the time for the same noise scales with time x noise.
printf "time for the same noise, Cycles / shiftstack (2 threads): %.2f\n" \
  "$(echo "(${BEST[cycles2]} * $N_CYC) / (${BEST[ours2]} * $N_OURS)" | bc -l)"
printf "mean radiance: shiftstack %.4f, Cycles %.4f (the same scene: close)\n" "$MEAN_OURS" "$MEAN_CYC"
