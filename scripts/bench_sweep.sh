#!/usr/bin/env bash
# Where a progressive filter's time goes, and the previews' compression chosen by measurement:
# renders N passes of builtin:cornell at SIZE x SIZE (1 spp), then runs `shiftstack filter` from
# disk once per preview compression, and prints per sweep the wall time, the bands' filtering
# (wall) and, on background tasks beside it, the decoding of pass rows and the preview writers'
# encoding (task seconds summed), plus the preview files' sizes.
# Usage: scripts/bench_sweep.sh [build-dir] [SIZE] [N] [MEM_MB] [COMPRESSIONS...]
set -euo pipefail
BUILD=${1:-build}
SIZE=${2:-2048}
N=${3:-4}
MEM=${4:-256}
shift $(($# < 4 ? $# : 4))
COMPS=("$@")
[ ${#COMPS[@]} -gt 0 ] || COMPS=(rle zip)
BIN=$BUILD/shiftstack
. "$(dirname "$0")/sweep_log.sh"
OUT=$(mktemp -d /tmp/shiftstack_benchs_XXXXXX)
trap 'rm -rf "$OUT"' EXIT
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"
echo "rendering $N passes of ${SIZE}x${SIZE} at 1 spp ..." >&2
"$BIN" render builtin:cornell --out "$OUT/passes" --passes "$N" --spp 1 --width "$SIZE" \
  --height "$SIZE" --quiet
echo
echo "| previews | sweep | wall s | filtering s | decoding s (beside) | writing s (beside) |"
echo "|---|---|---|---|---|---|"
for C in "${COMPS[@]}"; do
  rm -rf "$OUT/f"
  /usr/bin/time -f "%e %U %M" -o "$OUT/time.txt" "$BIN" filter "$OUT/passes" --out "$OUT/f" \
    --mem-mb "$MEM" --preview-compression "$C" 2> "$OUT/log.txt"
  sweep_rows "$OUT/log.txt" | while read -r K S F D W; do
    echo "| $C | $K | $S | $F | $D | $W |"
  done
  read -r S U KB < "$OUT/time.txt"
  echo "| $C | all | $S (user $U) | | | |"
  printf "| %s | %.1f | %.1f | %d |\n" "$C" "$(($(stat -c %s "$OUT/f/preview.exr") / 100000))e-1" \
    "$(($(stat -c %s "$OUT/f/average.exr") / 100000))e-1" $((KB / 1024)) >> "$OUT/sizes.md"
done
echo
echo "| previews | preview.exr MB | average.exr MB | peak RSS MB |"
echo "|---|---|---|---|"
cat "$OUT/sizes.md"
