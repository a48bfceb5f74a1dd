#!/usr/bin/env bash
# `shiftstack run` with its default sweeps (each takes every pass in by the time it starts)
# against `--every-pass` (one sweep per pass), alternating, on a few sizes: wall time, user time,
# sweeps, the render seconds summed over the passes, and when the last preview was written.
# Usage: scripts/bench_run.sh [BUILD_DIR] [REPEATS] ["SCENE:W:H:N:SPP" ...]
set -euo pipefail
BUILD=${1:-build}
REPS=${2:-2}
shift 2 || true
CASES=("$@")
[ ${#CASES[@]} -gt 0 ] || CASES=(builtin:clay:160:120:16:4 builtin:cornell:640:480:16:2
  builtin:cornell:1024:768:32:1)
BIN="$BUILD/shiftstack"
T=$(mktemp -d /tmp/shiftstack_bench_run.XXXXXX)
trap 'rm -rf "$T"' EXIT

echo "| case | mode | wall s | user s | render s (sum) | last preview at s | sweeps run |"
echo "|---|---|---|---|---|---|---|"
for c in "${CASES[@]}"; do
  IFS=: read -r S1 S2 W H N SPP <<<"$c"
  SCENE="$S1:$S2"
  for _ in $(seq "$REPS"); do
    for mode in default every-pass; do
      EXTRA=""
      [ "$mode" = every-pass ] && EXTRA="--every-pass"
      rm -rf "$T/out"
      /usr/bin/time -f "%e %U" -o "$T/time" "$BIN" run "$SCENE" --out "$T/out" --width "$W" \
        --height "$H" --passes "$N" --spp "$SPP" --quiet --log "$T/log.jsonl" $EXTRA 2>/dev/null
      read -r WALL USER <"$T/time"
      /usr/bin/python3 - "$T/log.jsonl" "$SCENE ${W}x$H N=$N spp=$SPP" "$mode" "$WALL" "$USER" <<'PY'
import json, sys
log, case, mode, wall, user = sys.argv[1:]
r = [json.loads(l) for l in open(log)]
swept = [x for x in r if x["swept"]]
print(f"| {case} | {mode} | {float(wall):.2f} | {float(user):.2f} | "
      f"{sum(x['render_s'] for x in r):.2f} | {max(x['elapsed_s'] for x in swept):.2f} | "
      f"{len(swept)} |")
PY
      rm -f "$T/log.jsonl"
    done
  done
done
