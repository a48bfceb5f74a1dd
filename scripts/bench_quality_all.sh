#!/usr/bin/env bash
# The fifteen error-against-run-time tables of docs/RESULTS.md ("Error against run time"): the five
# builtin scenes at 4, 16 and 64 spp per pass, 160x120, each one run of scripts/bench_quality.sh
# (which writes its section, plot and crops). Each scene's reference, 2 unshifted halves of REFSPP
# spp with seed 4242, is rendered once with bench_quality.sh's own command and shared by the
# scene's three tables through its REF (copied in and resumed: the same bits it would render).
# Nothing else should run on the machine meanwhile: the tables compare wall times. Then
# scripts/quality_losses.py lists the rows where the default is behind at equal time.
# Usage: scripts/bench_quality_all.sh [REFSPP (16384)]
#   env: BIN (default build/shiftstack), SCENES ("cornell stiff clay wires blinds"), SPPS
#   ("4 16 64"), W (160), H (120), REFROOT (default /tmp/shiftstack_refs_WxH_sREFSPP), LOGS
#   (folder for each table's log, default /tmp/shiftstack_quality_logs)
set -euo pipefail
cd "$(dirname "$0")/.."
REFSPP=${1:-16384}
BIN=${BIN:-build/shiftstack}
SCENES=${SCENES:-"cornell stiff clay wires blinds"}
SPPS=${SPPS:-"4 16 64"}
W=${W:-160}
H=${H:-120}
REFROOT=${REFROOT:-/tmp/shiftstack_refs_${W}x${H}_s$REFSPP}
LOGS=${LOGS:-/tmp/shiftstack_quality_logs}
mkdir -p "$REFROOT" "$LOGS"
for s in $SCENES; do
  echo "reference of $s: 2 x $REFSPP spp ($(date +%T))" >&2
  "$BIN" render "builtin:$s" --out "$REFROOT/$s" --passes 2 --spp "$REFSPP" --shift none \
    --seed 4242 --width "$W" --height "$H" --quiet
done
for spp in $SPPS; do
  for s in $SCENES; do
    echo "table $s, $spp spp ($(date +%T)), log $LOGS/${s}_$spp.log" >&2
    REF="$REFROOT/$s" BIN="$BIN" scripts/bench_quality.sh "builtin:$s" "$W" "$H" "$spp" "$REFSPP" \
      > "$LOGS/${s}_$spp.log" 2>&1 || { echo "bench_quality_all.sh: $s $spp spp failed, see $LOGS/${s}_$spp.log" >&2; exit 1; }
  done
done
echo "done ($(date +%T))" >&2
/usr/bin/python3 scripts/quality_losses.py | grep -E "^(of them|by size|rows where)"
