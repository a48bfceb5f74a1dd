#!/usr/bin/env bash
# End to end against in memory, for the same work: N passes of builtin:cornell at SIZE x SIZE,
# 1 spp, filtered in one sweep (`shiftstack filter --mode full`, from disk, --mem-mb MEM), and the
# same sweep's kernels over the same passes held whole in memory (build/bench_sweep_kernel, decode
# not timed). Prints both and their ratio (the performance issue asks for at most 1.15), REPS
# times (default 3), the two alternating so that a busy spell of a shared machine falls on both
# sides; the median ratio is the figure.
# Usage: [REPS=3] scripts/bench_e2e.sh [build-dir] [SIZE] [N] [MEM_MB] [COMPRESSION]
set -euo pipefail
BUILD=${1:-build}
SIZE=${2:-2048}
N=${3:-4}
MEM=${4:-256}
COMP=${5:-zip}
OUT=$(mktemp -d /tmp/shiftstack_e2e_XXXXXX)
trap 'rm -rf "$OUT"' EXIT
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"
echo "rendering $N passes of ${SIZE}x${SIZE} at 1 spp ($COMP) ..." >&2
"$BUILD/shiftstack" render builtin:cornell --out "$OUT/p" --passes "$N" --spp 1 --width "$SIZE" \
  --height "$SIZE" --compression "$COMP" --quiet
REPS=${REPS:-3}
echo
echo "| rep | from disk s | peak RSS MB | in memory s (bench_sweep_kernel, mean of 3) | ratio | the sweep's own account |"
echo "|---|---|---|---|---|---|"
RATIOS=()
for ((r = 1; r <= REPS; r++)); do
  rm -rf "$OUT/f"
  /usr/bin/time -f "%e %M" -o "$OUT/time.txt" "$BUILD/shiftstack" filter "$OUT/p" --out "$OUT/f" \
    --mode full --mem-mb "$MEM" 2> "$OUT/log.txt"
  read -r E2E KB < "$OUT/time.txt"
  KERNEL=$("$BUILD/bench_sweep_kernel" "$OUT/p" --benchmark_format=csv 2>/dev/null |
    awk -F, '/BM_SweepKernels/{print $3}')
  KERNEL_S=$(echo "$KERNEL / 1" | bc -l)
  RATIO=$(echo "$E2E / $KERNEL_S" | bc -l)
  RATIOS+=("$RATIO")
  printf "| %d | %s | %d | %.2f | %.2f | %s |\n" "$r" "$E2E" $((KB / 1024)) "$KERNEL_S" "$RATIO" \
    "$(sed 's/.*agree; //' "$OUT/log.txt" | tail -1)"
done
MEDIAN=$(printf "%s\n" "${RATIOS[@]}" | sort -g | awk '{v[NR] = $1} END {print v[int((NR + 1) / 2)]}')
printf "\nshiftstack filter --mode full, %dx%d, N=%d, from disk (%s), --mem-mb %d\n" \
  "$SIZE" "$SIZE" "$N" "$COMP" "$MEM"
printf "end to end / in memory, median of %d: %.2f\n" "$REPS" "$MEDIAN"
