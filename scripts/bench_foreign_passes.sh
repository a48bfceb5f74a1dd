#!/usr/bin/env bash
# Passes as other tools write them, against shiftstack's own: N passes of builtin:cornell at
# SIZE x SIZE, 1 spp (ZIP, FLOAT, scanline: the peer), converted by oiiotool to HALF AOVs beside
# FLOAT colour (as Blender's and compositors' AOVs), all HALF (Blender's "Float (Half)"), tiled
# 64x64 FLOAT and tiled 64x64 all HALF (as many renderers write), each ZIP; each folder filtered
# with `shiftstack filter DIR --out F --mode MODE --mem-mb MEM`, REPS times (default 3), the
# variants alternating within each repetition so a busy spell of a shared machine falls on all.
# Prints the bytes of a pass, the smallest --mem-mb the filter takes for it (its refusal's "at
# least ... MB needed"), the band rows (and "rows alone" where the rings hold the rows needed
# alone, not whole chunks) and planned MB at MEM, the median wall time, peak RSS and the time
# against the peer's.
# Usage: [REPS=3] [MODE=full] scripts/bench_foreign_passes.sh [build-dir] [SIZE] [N] [MEM_MB]
set -euo pipefail
BUILD=${1:-build}
SIZE=${2:-2048}
N=${3:-4}
MEM=${4:-256}
REPS=${REPS:-3}
MODE=${MODE:-full}
OUT=$(mktemp -d /tmp/shiftstack_foreign_XXXXXX)
trap 'rm -rf "$OUT"' EXIT
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"
echo "rendering $N passes of ${SIZE}x${SIZE} at 1 spp ..." >&2
"$BUILD/shiftstack" render builtin:cornell --out "$OUT/float" --passes "$N" --spp 1 \
  --width "$SIZE" --height "$SIZE" --quiet
VARIANTS=(float half_aovs all_half tiled tiled_half)
declare -A CONV=(
  [half_aovs]="-d half -d R=float -d G=float -d B=float"
  [all_half]="-d half"
  [tiled]="--tile 64 64"
  [tiled_half]="-d half --tile 64 64"
)
for v in "${VARIANTS[@]:1}"; do
  mkdir -p "$OUT/$v"
  for f in "$OUT"/float/pass_*.exr; do
    # shellcheck disable=SC2086
    oiiotool "$f" ${CONV[$v]} --compression zip -o "$OUT/$v/$(basename "$f")"
  done
done
declare -A TIMES RSS MINMB BANDS
for v in "${VARIANTS[@]}"; do
  # (the refusal exits non-zero, as it must)
  MINMB[$v]=$({ "$BUILD/shiftstack" filter "$OUT/$v" --out "$OUT/m" --mode "$MODE" --mem-mb 1 2>&1 ||
    true; } | sed -n 's/.*at least \([0-9.]*\) MB needed.*/\1/p' | head -1)
done
for ((r = 1; r <= REPS; r++)); do
  for v in "${VARIANTS[@]}"; do
    # a budget under the variant's least is refused up front: nothing to time
    if awk -v m="${MINMB[$v]:-0}" -v b="$MEM" 'BEGIN { exit !(m > b) }'; then continue; fi
    rm -rf "$OUT/f"
    /usr/bin/time -f "%e %M" -o "$OUT/time.txt" "$BUILD/shiftstack" filter "$OUT/$v" --out "$OUT/f" \
      --mode "$MODE" --mem-mb "$MEM" 2> "$OUT/log.txt"
    read -r T KB < "$OUT/time.txt"
    TIMES[$v]="${TIMES[$v]:-} $T"
    RSS[$v]=$((KB / 1024))
    # "N-row bands[ (rings of the rows needed: ...)], X of Y MB" -> "N[ rows alone], X"
    BANDS[$v]=$(grep -o '[0-9]*-row bands[^,]*, [0-9.]* of' "$OUT/log.txt" | tail -1 |
      sed 's/-row bands (rings[^)]*)/ rows alone/; s/-row bands//; s/ of$//')
  done
done
median() { printf "%s\n" "$@" | sort -g | awk '{v[NR] = $1} END {print v[int((NR + 1) / 2)]}'; }
# the peer's median (none where its budget was refused: no ratios then)
PEER=""
# shellcheck disable=SC2086
[ -n "${TIMES[float]:-}" ] && PEER=$(median ${TIMES[float]})
printf "\nshiftstack filter --mode %s, %dx%d, N=%d, --mem-mb %d, ZIP passes, %d reps\n" \
  "$MODE" "$SIZE" "$SIZE" "$N" "$MEM" "$REPS"
echo
echo "| passes | MB a pass | least --mem-mb | band rows, planned MB | wall s (each rep) | median s | peak RSS MB | against FLOAT scanline |"
echo "|---|---|---|---|---|---|---|---|"
for v in "${VARIANTS[@]}"; do
  MB=$(stat -c %s "$OUT/$v/pass_0000.exr" | awk '{printf "%.1f", $1 / 1e6}')
  if [ -z "${TIMES[$v]:-}" ]; then
    printf "| %s | %s | %s | refused | | | | |\n" "$v" "$MB" "${MINMB[$v]}"
    continue
  fi
  # shellcheck disable=SC2086
  M=$(median ${TIMES[$v]})
  RATIO=-
  [ -n "$PEER" ] && RATIO=$(printf "%.2f" "$(echo "$M / $PEER" | bc -l)")
  printf "| %s | %s | %s | %s | %s | %s | %d | %s |\n" "$v" "$MB" "${MINMB[$v]}" "${BANDS[$v]}" \
    "$(echo "${TIMES[$v]}" | xargs | tr ' ' ',')" "$M" "${RSS[$v]}" "$RATIO"
done
