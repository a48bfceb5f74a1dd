#!/usr/bin/env bash
# Filter benchmark: shiftstack filter (progressive, from disk) at SIZE x SIZE with N passes,
# taps/s and Mpixel/s, peak RSS against --mem-mb, and in the same run OpenCV's cv2.bilateralFilter
# (same 7x7 window, float RGB, same size, in memory) as a peer. Also the in-memory kernel
# microbenchmark (fast vs reference).
# Usage: scripts/bench_filter.sh [build-dir] [SIZE] [N] [MEM_MB] [COMPRESSION (of the passes)]
set -euo pipefail
BUILD=${1:-build}
SIZE=${2:-4096}
N=${3:-8}
MEM=${4:-256}
COMP=${5:-zip}
BIN=$BUILD/shiftstack
OUT=$(mktemp -d /tmp/shiftstack_benchf_XXXXXX)
trap 'rm -rf "$OUT"' EXIT
R=${R:-3}  # the 7x7 window of the OpenCV peer; R=5 for the adaptive weights' default
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"
echo "rendering $N passes of ${SIZE}x${SIZE} at 1 spp ($COMP) ..." >&2
"$BIN" render builtin:cornell --out "$OUT/passes" --passes "$N" --spp 1 --width "$SIZE" --height "$SIZE" \
  --compression "$COMP" --quiet

/usr/bin/time -f "%e %M" -o "$OUT/time.txt" "$BIN" filter "$OUT/passes" --out "$OUT/f" --radius $R \
  --mem-mb "$MEM" 2> "$OUT/log.txt"
read -r S KB < "$OUT/time.txt"
# progressive: sweep k filters one pass against k passes
TAPS=$(echo "$SIZE * $SIZE * ($N * ($N + 1) / 2) * (2 * $R + 1)^2" | bc)
MPIX=$(echo "$SIZE * $SIZE * $N / 1000000" | bc -l)
OURS=$(echo "$TAPS / $S" | bc -l)

CV=$(/usr/bin/python3 - "$SIZE" "$R" <<'PY'
import os, sys, time
import numpy as np, cv2
size, r = int(sys.argv[1]), int(sys.argv[2])
# every core, as shiftstack uses (setNumThreads(0), used here before, runs OpenCV on one thread)
cv2.setNumThreads(os.cpu_count())
img = (np.random.default_rng(1).random((size, size, 3), dtype=np.float32) * 0.5).astype(np.float32)
d = 2 * r + 1
cv2.bilateralFilter(img, d, 0.3, (2 * r + 1) / 4)  # warm up (its thread pool)
ts = []
for _ in range(3):
    t = time.perf_counter()
    cv2.bilateralFilter(img, d, 0.3, (2 * r + 1) / 4)
    ts.append(time.perf_counter() - t)
dt = sorted(ts)[1]  # the median of three
print(size * size * d * d / dt, dt)
PY
)
read -r CVTAPS CVS <<< "$CV"
echo
echo "| what | seconds | Gtaps/s | Mpixel-passes/s | peak RSS MB | --mem-mb |"
echo "|---|---|---|---|---|---|"
printf "| shiftstack filter, progressive, %dx%d, N=%d, r=%d, from disk (%s) | %s | %.3f | %.2f | %d | %d |\n" \
  "$SIZE" "$SIZE" "$N" "$R" "$COMP" "$S" "$(echo "$OURS / 1000000000" | bc -l)" "$(echo "$MPIX / $S" | bc -l)" $((KB / 1024)) "$MEM"
printf "| cv2.bilateralFilter, %dx%d float RGB, d=%d, in memory | %.2f | %.3f | | | |\n" \
  "$SIZE" "$SIZE" $((2 * R + 1)) "$CVS" "$(echo "$CVTAPS / 1000000000" | bc -l)"
printf "\nratio shiftstack / OpenCV taps per second: %.2f\n" "$(echo "$OURS / $CVTAPS" | bc -l)"
echo
echo "last sweeps:"; tail -3 "$OUT/log.txt"
echo
"$BUILD/bench_filter_kernel" --benchmark_min_time=0.5 2>/dev/null | tail -5
