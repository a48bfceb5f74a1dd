#!/usr/bin/env bash
# `filter --watch` beside a render on the same cores, at several --preview-share values: the
# render's wall time, when the watch wrote its final preview, and how many previews it wrote
# (and the render alone, for the ratio). For the share's default with --watch.
# Usage: scripts/bench_watch_share.sh [BIN] [ROUNDS] ["SHARES"]
#   e.g. scripts/bench_watch_share.sh build/shiftstack 2 "1 0.5 0.3"
set -euo pipefail
BIN=$(realpath "${1:-build/shiftstack}")
ROUNDS=${2:-2}
SHARES=${3:-"1 0.5 0.3"}
SET=(--passes 16 --spp 2 --width 640 --height 480 --quiet)
T=$(mktemp -d /tmp/shiftstack_watch_share.XXXXXX)
trap 'rm -rf "$T"' EXIT
now() { date +%s.%N; }
echo "| beside the render | render s | final preview s | previews |"
echo "|---|---|---|---|"
for ((r = 0; r < ROUNDS; r++)); do
  for S in none $SHARES; do
    rm -rf "$T/p" "$T/o" "$T/log"
    mkdir -p "$T/p"
    t0=$(now)
    if [ "$S" != none ]; then
      "$BIN" filter "$T/p" --watch --passes 16 --timeout 300 --preview-share "$S" --out "$T/o" \
        > "$T/log" 2>&1 &
      W=$!
    fi
    "$BIN" render builtin:cornell --out "$T/p" "${SET[@]}"
    t1=$(now)
    if [ "$S" = none ]; then
      echo "| nothing | $(echo "$t1 - $t0" | bc) | | |"
      continue
    fi
    wait "$W"
    t2=$(now)
    n=$(tr '\r' '\n' < "$T/log" | grep -o "preview of [0-9]*/16 passes in" | sort -u | wc -l)
    echo "| watch, S = $S | $(echo "$t1 - $t0" | bc) | $(echo "$t2 - $t0" | bc) | $n |"
  done
done
