#!/usr/bin/env bash
# Scale curves of `shiftstack filter` from disk: wall time and peak RSS against the resolution,
# the number of passes N and the radius, all with --mem-mb MEM and the default (adaptive) weights,
# on builtin:cornell at 1 spp per pass. --mode full is one sweep over all N passes (the unit of
# work); the progressive curve gives the time of each sweep k (one preview per pass), which should
# grow linearly in k.
# The resolution, passes and progressive curves run at radius R (environment; default 5, the
# filter's default with the adaptive weights).
# Usage: [R=5] scripts/bench_scale.sh [build-dir] [MEM_MB] [SIZES] [NS] [RADII] [PROGRESSIVE_N]
#   defaults: build 256 "1024 2048 4096 8192" "1 2 4 8 16 32 64" "0 1 2 3 4 5 6 8" 16
set -euo pipefail
BUILD=${1:-build}
MEM=${2:-256}
SIZES=${3:-1024 2048 4096 8192}
NS=${4:-1 2 4 8 16 32 64}
RADII=${5:-0 1 2 3 4 5 6 8}
R=${R:-5}
PN=${6:-16}
BIN=$BUILD/shiftstack
. "$(dirname "$0")/sweep_log.sh"
OUT=$(mktemp -d /tmp/shiftstack_scale_XXXXXX)
trap 'rm -rf "$OUT"' EXIT
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"
echo "commit: $(git -C "$(dirname "$0")" rev-parse --short HEAD 2>/dev/null || echo unknown)"

render() {  # DIR SIZE N
  "$BIN" render builtin:cornell --out "$1" --passes "$3" --spp 1 --width "$2" --height "$2" --quiet
}
# filter PASSES R [extra args]: prints "seconds peakMB bandrows"
filt() {
  local in=$1 r=$2
  shift 2
  rm -rf "$OUT/f"
  /usr/bin/time -f "%e %M" -o "$OUT/time.txt" "$BIN" filter "$in" --out "$OUT/f" --radius "$r" \
    --mem-mb "$MEM" "$@" 2> "$OUT/log.txt"
  local s kb rows
  read -r s kb < "$OUT/time.txt"
  rows=$(sed -n 's/.*, \([0-9]*\)-row bands.*/\1/p' "$OUT/log.txt" | tail -1)
  echo "$s $((kb / 1024)) $rows"
}

echo
echo "Resolution (N = 4, r = $R, --mode full):"
echo
echo "| size | pass file MB | render s | filter s | Mpixel-passes/s | filter peak RSS MB | band rows |"
echo "|---|---|---|---|---|---|---|"
for S in $SIZES; do
  rm -rf "$OUT/p"
  T0=$(date +%s.%N)
  render "$OUT/p" "$S" 4
  RS=$(echo "$(date +%s.%N) - $T0" | bc)
  MB=$(($(stat -c %s "$OUT/p/pass_0000.exr") / 1000000))
  read -r FS KB ROWS <<< "$(filt "$OUT/p" "$R" --mode full)"
  printf "| %d^2 | %d | %.1f | %s | %.2f | %d | %s |\n" "$S" "$MB" "$RS" "$FS" \
    "$(echo "$S * $S * 4 / 1000000 / $FS" | bc -l)" "$KB" "$ROWS"
done
rm -rf "$OUT/p"

# passes N: a render of N passes of 1024x1024 (not the first N of a larger render: strata passes
# are cells of the pixel laid out for their N, so the first 16 of 64 are one pass in each of 16
# cells of 32, which the filter treats as the first round of a larger run)
passes() {
  [ -d "$OUT/n$1" ] || { echo "rendering $1 passes of 1024x1024 ..." >&2; render "$OUT/n$1" 1024 "$1"; }
}

echo
echo "Passes (1024^2, r = $R, --mode full):"
echo
echo "| N | filter s | s per pass | Mpixel-passes/s | peak RSS MB | band rows |"
echo "|---|---|---|---|---|---|"
for N in $NS; do
  passes "$N"
  read -r FS KB ROWS <<< "$(filt "$OUT/n$N" "$R" --mode full)"
  printf "| %d | %s | %.3f | %.2f | %d | %s |\n" "$N" "$FS" "$(echo "$FS / $N" | bc -l)" \
    "$(echo "1024 * 1024 * $N / 1000000 / $FS" | bc -l)" "$KB" "$ROWS"
done

echo
echo "Radius (1024^2, N = 8, --mode full):"
echo
echo "| r | window | filter s | Mtaps/s | peak RSS MB | band rows |"
echo "|---|---|---|---|---|---|"
passes 8
for RR in $RADII; do
  read -r FS KB ROWS <<< "$(filt "$OUT/n8" "$RR" --mode full)"
  D=$((2 * RR + 1))
  printf "| %d | %dx%d | %s | %.1f | %d | %s |\n" "$RR" "$D" "$D" "$FS" \
    "$(echo "1024 * 1024 * 8 * $D * $D / 1000000 / $FS" | bc -l)" "$KB" "$ROWS"
done

echo
echo "Progressive (1024^2, N = $PN, r = $R): sweep k filters all k passes"
echo
passes "$PN"
read -r FS KB ROWS <<< "$(filt "$OUT/n$PN" "$R")"
echo "| sweep k | wall s | filtering s | decoding s (beside) | writing s (beside) |"
echo "|---|---|---|---|---|"
sweep_rows "$OUT/log.txt" | while read -r K S F D W; do echo "| $K | $S | $F | $D | $W |"; done
echo
echo "progressive total: $FS s, peak RSS $KB MB"
/usr/bin/python3 - "$OUT/log.txt" <<'PY'
import re, sys
import numpy as np
k, t = [], []
for line in open(sys.argv[1]):
    m = re.search(r"pass (\d+)/\d+ in ([0-9.]+)s", line)
    if m and int(m.group(1)) >= 2:  # sweep 1 uses the paper's weights (no variance yet)
        k.append(int(m.group(1)))
        t.append(float(m.group(2)))
if len(k) >= 3:
    a, b = np.polyfit(k, t, 1)
    r = np.corrcoef(k, t)[0, 1]
    print(f"least squares over sweeps 2..{k[-1]}: t(k) = {b:.3f} + {a:.3f} k s, r^2 = {r * r:.4f}")
PY
