#!/usr/bin/env bash
# Out of core at gigapixel size: renders N passes of builtin:cornell at SIZE x SIZE (1 spp) and
# filters them progressively with --mem-mb MEM, each process under /usr/bin/time -v: wall time
# and peak RSS against the size of one pass held whole (SIZE^2 x 11 channels x 4 bytes).
# Usage: scripts/bench_gigapixel.sh [SIZE] [N] [MEM_MB] [OUT]
set -euo pipefail
SIZE=${1:-16384}
N=${2:-4}
MEM=${3:-256}
OUT=${4:-/tmp/shiftstack_gigapixel}
BIN=${BIN:-build/shiftstack}
rm -rf "$OUT"
mkdir -p "$OUT"
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"
/usr/bin/time -v -o "$OUT/render.time" "$BIN" render builtin:cornell --out "$OUT/passes" \
  --passes "$N" --spp 1 --width "$SIZE" --height "$SIZE" --quiet
/usr/bin/time -v -o "$OUT/filter.time" "$BIN" filter "$OUT/passes" --out "$OUT/f" \
  --mem-mb "$MEM" 2> "$OUT/filter.log"
field() { grep "$2" "$1" | sed 's/.*: //'; }
PASS_MB=$(echo "$SIZE * $SIZE * 11 * 4 / 1048576" | bc)
FILE_MB=$(du -cm "$OUT"/passes/pass_*.exr | tail -1 | cut -f1)
for step in render filter; do
  RSS_MB=$(( $(field "$OUT/$step.time" "Maximum resident set size") / 1024 ))
  echo "| $step | ${SIZE}x${SIZE}, $N passes | $(field "$OUT/$step.time" "Elapsed (wall clock)") | $RSS_MB | $MEM | $PASS_MB |"
done
echo "pass files on disk: $FILE_MB MB (ZIP); last filter status: $(tail -1 "$OUT/filter.log")"
