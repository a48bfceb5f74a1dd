#!/usr/bin/env bash
# When `shiftstack run` writes its final preview, two binaries alternating: the last record's
# elapsed_s in the run's JSONL log, its median over the repeats, and the means of the sweeps that
# completed and the records that skipped or abandoned one, and the process's minor page faults and
# peak RSS (`/usr/bin/time`, means). For a change to the run's scheduling or its memory.
# Usage: scripts/bench_time_to_final.sh OLD_BIN NEW_BIN [REPEATS] ["SCENE:W:H:N:SPP" ...]
set -euo pipefail
OLD=$1
NEW=$2
REPS=${3:-8}
shift 3 || shift $#
CASES=("$@")
[ ${#CASES[@]} -gt 0 ] || CASES=(builtin:wires:160:120:4:4 builtin:wires:160:120:16:4
  builtin:stiff:160:120:4:4 builtin:stiff:160:120:16:4 builtin:cornell:160:120:16:4
  builtin:cornell:640:480:16:2)
T=$(mktemp -d /tmp/shiftstack_ttf.XXXXXX)
trap 'rm -rf "$T"' EXIT
echo "| case | binary | final preview s (median) | runs | completed sweeps | skipped | abandoned | page faults | peak RSS MB |"
echo "|---|---|---|---|---|---|---|---|---|"
for c in "${CASES[@]}"; do
  IFS=: read -r S1 S2 W H N SPP <<<"$c"
  : > "$T/res"
  for ((r = 0; r < REPS; r++)); do
    for b in old new; do
      bin=$OLD
      [ $b = new ] && bin=$NEW
      rm -rf "$T/out" "$T/log.jsonl"
      /usr/bin/time -f "%R %M" -o "$T/time" "$bin" run "$S1:$S2" --out "$T/out" --passes "$N" --spp "$SPP" --width "$W" --height "$H" \
        --quiet --log "$T/log.jsonl" > /dev/null 2>&1
      /usr/bin/python3 -c "
import json, sys
L = [json.loads(l) for l in open('$T/log.jsonl')]
print('$b', L[-1]['elapsed_s'], sum(1 for j in L if j['swept']),
      sum(1 for j in L if j.get('skipped')), sum(1 for j in L if j.get('abandoned')),
      *open('$T/time').read().split())" >> "$T/res"
    done
  done
  /usr/bin/python3 - "$T/res" "$c" "$OLD" "$NEW" <<'PY'
import sys
import numpy as np
rows = [l.split() for l in open(sys.argv[1])]
for b, name in (("old", sys.argv[3]), ("new", sys.argv[4])):
    r = np.array([[float(x) for x in l[1:]] for l in rows if l[0] == b])
    print(f"| {sys.argv[2]} | {name} | {np.median(r[:, 0]):.4f} | {len(r)} | {r[:, 1].mean():.1f} |"
          f" {r[:, 2].mean():.1f} | {r[:, 3].mean():.1f} | {r[:, 4].mean():.0f} |"
          f" {r[:, 5].mean() / 1024:.1f} |")
PY
done
