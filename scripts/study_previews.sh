#!/usr/bin/env bash
# The previews of a run at every pass count, not only those `run` sweeps at: for each table run of
# scripts/bench_quality.sh (its folders /tmp/shiftstack_quality_SCENE_sSPP, or QROOT), the first k
# passes of its N-pass run linked into a folder, `shiftstack filter --mode full`, then `shiftstack
# eval --ldr` against that table's reference. One line per case: scene_sSPP k relMSE SSIM
# edge_relMSE. With a second CSV from another binary (or other FLAGS), per scene the geometric
# mean of this CSV's relMSE over that one's.
# Usage: scripts/study_previews.sh OUT.csv [BASELINE.csv]
#   env: BIN (default build/shiftstack), N (16: the tables' N = 16 runs; 4), KS (pass counts,
#   default 2 .. N-1), FLAGS (more options for filter), QROOT (default /tmp/shiftstack_quality_)
set -euo pipefail
OUTCSV=${1:?usage: study_previews.sh OUT.csv [BASELINE.csv]}
BASE=${2:-}
BIN=${BIN:-build/shiftstack}
FLAGS=${FLAGS:-}
N=${N:-16}
KS=${KS:-$(seq -s ' ' 2 $((N - 1)))}
QROOT=${QROOT:-/tmp/shiftstack_quality_}
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
shopt -s nullglob
dirs=("$QROOT"*)
[ ${#dirs[@]} -gt 0 ] || { echo "study_previews.sh: no table runs at ${QROOT}* (run scripts/bench_quality.sh first)" >&2; exit 1; }
: > "$OUTCSV"
for d in "${dirs[@]}"; do
  [ -d "$d/run$N/passes" ] || continue
  case_name=${d#"$QROOT"}
  for k in $KS; do
    s="$TMP/$case_name-$k"
    mkdir -p "$s/p"
    for ((j = 0; j < k; j++)); do ln -s "$d/run$N/passes/$(printf pass_%04d.exr $j)" "$s/p/"; done
    # shellcheck disable=SC2086
    "$BIN" filter "$s/p" --mode full --out "$s/o" --quiet $FLAGS 2> "$s/log" ||
      { cat "$s/log" >&2; exit 1; }  # its warnings (a preview's cells off centre) left out
    "$BIN" eval "$s/o/preview.exr" --ref "$d/ref" --ldr --json | /usr/bin/python3 -c "
import json, sys
e = json.load(sys.stdin)
print('$case_name', $k, e['relmse'], e['ssim'], e['edge_relmse'])" >> "$OUTCSV"
    rm -rf "$s"
  done
done
cat "$OUTCSV"
if [ -n "$BASE" ]; then
  /usr/bin/python3 - "$OUTCSV" "$BASE" <<'EOF'
import collections, math, sys
def read(p):
    return {(l.split()[0], l.split()[1]): [float(v) for v in l.split()[2:]] for l in open(p)}
new, old = read(sys.argv[1]), read(sys.argv[2])
per = collections.defaultdict(list)
for k in new:
    if k in old:
        per[k[0].split("_s")[0]].append(new[k][0] / old[k][0])
gm = lambda v: math.exp(sum(map(math.log, v)) / len(v))
for s, v in sorted(per.items()):
    print(f"{s}: relMSE new / old, geometric mean {gm(v):.3f} over {len(v)} (worst {max(v):.3f})")
allv = [x for v in per.values() for x in v]
print(f"all: {gm(allv):.3f} over {len(allv)}")
EOF
fi
