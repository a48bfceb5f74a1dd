#!/usr/bin/env bash
# Render benchmark: samples per second on builtin:cornell, and peak RSS of one 8192x8192 pass at
# 1 spp (must stay far below the 2.7 GB that the whole pass would take in memory).
# Usage: scripts/bench_render.sh [build-dir]   (prints a Markdown table)
set -euo pipefail
BUILD=${1:-build}
BIN=$BUILD/shiftstack
OUT=$(mktemp -d /tmp/shiftstack_bench_XXXXXX)
trap 'rm -rf "$OUT"' EXIT

measure() {  # args...: prints "seconds peak_kb"
  /usr/bin/time -f "%e %M" -o "$OUT/time.txt" "$@" >/dev/null 2>&1
  cat "$OUT/time.txt"
}

echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"
echo
echo "| case | threads | samples | seconds | Msamples/s | peak RSS MB |"
echo "|---|---|---|---|---|---|"
for T in 1 2; do
  W=320; H=240; SPP=64
  rm -rf "$OUT/c"
  read -r S KB < <(measure "$BIN" render builtin:cornell --out "$OUT/c" --passes 1 --spp $SPP \
    --width $W --height $H --threads $T --quiet)
  N=$((W * H * SPP))
  echo "| cornell ${W}x${H}, ${SPP} spp | $T | $N | $S | $(echo "$N / $S / 1000000" | bc -l | xargs printf '%.2f') | $((KB / 1024)) |"
done
W=8192; H=8192
rm -rf "$OUT/big"
read -r S KB < <(measure "$BIN" render builtin:cornell --out "$OUT/big" --passes 1 --spp 1 \
  --width $W --height $H --quiet)
N=$((W * H))
FULL_MB=$((W * H * 10 * 4 / 1024 / 1024))
echo "| cornell ${W}x${H}, 1 spp | all | $N | $S | $(echo "$N / $S / 1000000" | bc -l | xargs printf '%.2f') | $((KB / 1024)) (whole pass in RAM would be $FULL_MB) |"
echo
echo "pass file size at ${W}x${H}: $(du -m "$OUT/big/pass_0000.exr" | cut -f1) MB (zip)"
