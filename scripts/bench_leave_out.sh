#!/usr/bin/env bash
# What leaving out pays: bytes per pass and filter time with the constant channels left out of the
# files and the kernel's exact shortcuts on (the default), against every channel stored
# (--keep-constant-aovs) and every weight evaluated (--no-shortcuts), on a textured scene
# (builtin:cornell), an untextured one of one albedo (builtin:clay) and one with a large empty sky
# (builtin:wires). Same machine, same run; the filter time is the best of REPS runs of
# `filter --mode full` (one sweep over all passes). Writes docs/RESULTS.md's section.
# Usage: scripts/bench_leave_out.sh [WIDTH] [HEIGHT] [PASSES] [REPS]
set -euo pipefail
W=${1:-960}
H=${2:-720}
N=${3:-4}
REPS=${4:-3}
BIN=${BIN:-build/shiftstack}
OUT=${OUT:-/tmp/shiftstack_leave_out}
rm -rf "$OUT"
mkdir -p "$OUT"
best() {  # best wall time of REPS runs of "$@", seconds
  local b=""
  for _ in $(seq "$REPS"); do
    local t0 t1 t
    t0=$(date +%s.%N)
    "$@" > /dev/null 2>&1
    t1=$(date +%s.%N)
    t=$(echo "$t1 - $t0" | bc -l)
    if [ -z "$b" ] || [ "$(echo "$t < $b" | bc -l)" = 1 ]; then b=$t; fi
  done
  printf "%.3f" "$b"
}
bytes() { du -cb "$1"/pass_*.exr | tail -1 | cut -f1; }
ROWS="$OUT/rows.md"
: > "$ROWS"
for SCENE in cornell clay wires; do
  echo "builtin:$SCENE ..." >&2
  COMMON="--passes $N --spp 1 --width $W --height $H --quiet"
  "$BIN" render "builtin:$SCENE" --out "$OUT/$SCENE/lean" $COMMON
  "$BIN" render "builtin:$SCENE" --out "$OUT/$SCENE/full" $COMMON --keep-constant-aovs
  LEFT=$(exrheader "$OUT/$SCENE/lean/pass_0000.exr" | sed -n 's/^shiftstack\/constants (type string): "\(.*\)"/\1/p')
  BL=$(bytes "$OUT/$SCENE/lean")
  BF=$(bytes "$OUT/$SCENE/full")
  F="filter --mode full --quiet --out"
  T_DEFAULT=$(best "$BIN" $F "$OUT/$SCENE/o1" "$OUT/$SCENE/lean")
  T_STORED=$(best "$BIN" $F "$OUT/$SCENE/o2" "$OUT/$SCENE/full")
  T_FULLPATH=$(best "$BIN" $F "$OUT/$SCENE/o3" "$OUT/$SCENE/full" --no-shortcuts)
  STATUS=$("$BIN" filter --mode full --out "$OUT/$SCENE/o4" "$OUT/$SCENE/lean" 2>&1 | tail -1 |
    sed 's/.*MB; //; s/ ([0-9.]*s)$//')
  cmp -s "$OUT/$SCENE/o1/preview.png" "$OUT/$SCENE/o3/preview.png" && SAME=yes || SAME=NO
  echo "| builtin:$SCENE | ${LEFT:-none} | $((BL / N)) | $((BF / N)) | $(echo "scale=3; $BL / $BF" | bc -l) | $T_DEFAULT | $T_STORED | $T_FULLPATH | $(echo "scale=2; $T_DEFAULT / $T_FULLPATH" | bc -l) | $SAME | $STATUS |" >> "$ROWS"
done
BLOCK="$OUT/block.md"
{
  echo "<!-- leave-out begin -->"
  echo "Command: \`scripts/bench_leave_out.sh $W $H $N $REPS\` (this section is written by it), $N passes"
  echo "of 1 spp at ${W}x${H}, ZIP; time: best of $REPS runs of \`filter --mode full\` (one sweep"
  echo "over all passes, r = 3), this machine (2 cores). 'default' = constant channels left out"
  echo "and shortcuts on; 'stored' = every channel stored (\`--keep-constant-aovs\`), shortcuts on;"
  echo "'full path' = every channel stored and every weight evaluated (\`--no-shortcuts\`)."
  echo
  echo "| scene | left out of the files | bytes/pass default | bytes/pass stored | ratio | filter s default | filter s stored | filter s full path | default / full path | same preview | what the kernel left out (last sweep) |"
  echo "|---|---|---|---|---|---|---|---|---|---|---|"
  cat "$ROWS"
  echo "<!-- leave-out end -->"
} > "$BLOCK"
cat "$BLOCK"
/usr/bin/python3 - "$BLOCK" <<'PY'
import os, sys
sys.path.insert(0, os.path.join(os.getcwd(), "scripts"))
from plot_common import replace_section
replace_section("docs/RESULTS.md", "<!-- leave-out begin -->", "<!-- leave-out end -->",
                open(sys.argv[1]).read(), "## Leaving out what a scene does not need")
PY
