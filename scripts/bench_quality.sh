#!/usr/bin/env bash
# Error against run time on one scene: the progressive preview (adaptive weights, the default),
# the plain average, the paper's weights (progressive and full), the noshift mode, and baselines
# (single-image cross-bilateral on the average, OpenCV bilateral and NL-means on the tone-mapped
# average, a numpy NFOR on the passes), at N = 4 and 16 passes; then plots, crops, and the table
# in docs/RESULTS.md (written by scripts/plot_error_vs_time.py, not by hand).
# Usage: scripts/bench_quality.sh [SCENE] [WIDTH] [HEIGHT] [SPP_PER_PASS] [REF_SPP_PER_HALF]
#   env: BIN (default build/shiftstack), OUT (default /tmp/shiftstack_quality_SCENE_sSPP, with
#   _WxH after it beyond 160x120, whose table is a section of its own),
#   RUN_FLAGS (more options for the default's `shiftstack run`, e.g. --preview-share 0.5)
#   REF (a reference folder rendered before with this script's command for it, copied in; the
#   render below then resumes it, so one whose settings differ is refused: the three spp tables
#   of a scene can share one reference of many samples)
set -euo pipefail
SCENE=${1:-builtin:cornell}
W=${2:-160}
H=${3:-120}
SPP=${4:-4}
REFSPP=${5:-1024}
BIN=${BIN:-build/shiftstack}
NAME=${SCENE#builtin:}
SIZE=$([ "${W}x$H" = 160x120 ] || echo "_${W}x$H")
OUT=${OUT:-/tmp/shiftstack_quality_${NAME}_s$SPP$SIZE}
rm -rf "$OUT"
mkdir -p "$OUT"
COMMON="--width $W --height $H --quiet"

echo "reference: 2 unshifted halves of $REFSPP spp ..." >&2
if [ -n "${REF:-}" ]; then cp -r "$REF" "$OUT/ref"; fi
"$BIN" render "$SCENE" --out "$OUT/ref" --passes 2 --spp "$REFSPP" --shift none --seed 4242 $COMMON
"$BIN" eval "$OUT/ref/pass_0000.exr" --ref "$OUT/ref" --ldr | sed -n 2p >&2

CSV="$OUT/quality.csv"
COLUMNS="method,passes,render_s,filter_s,wall_s,relmse,smape,psnr,ssim,edge_relmse,edge_smape,edge_psnr,edge_ssim,ref_noise_relmse,ref_bias_relmse"
# eval_row IMAGE METHOD: one row of quality.csv for an image filtered outside the run, in the
# columns of the run's errors.csv (uses N, RENDER_S and FS, the filter's seconds)
eval_row() {
  "$BIN" eval "$1" --ref "$OUT/ref" --ldr --json | /usr/bin/python3 -c "
import json, sys
e = json.load(sys.stdin)
f = [e['relmse'], e['smape'], e['psnr'], e['ssim']] + [e.get(k, 0) for k in
     ('edge_relmse', 'edge_smape', 'edge_psnr', 'edge_ssim')] + [e.get(k, -1) for k in
     ('ref_noise_relmse', 'ref_bias_relmse')]
print(','.join(['$N', '$2', '$N', '$RENDER_S', '$FS', str($RENDER_S + $FS)] + [str(v) for v in f]))
" >> "$CSV.body"
}
# render_s DIR ARGS...: renders (shiftstack render, the same passes as the run's: the same seed)
# and prints its own figure for the passes' time, timed as `run` times its passes (the scene's
# build before them not counted)
render_s() {
  local dir=$1
  shift
  "$BIN" render "$SCENE" --out "$dir" --width "$W" --height "$H" "$@" 2>&1 >/dev/null |
    sed -n 's/^render: done, .* in \([0-9.]*\) s .*/\1/p'
}
for N in 4 16; do
  # The baselines' render time is that of the passes rendered alone: in the run, the default's
  # previews and the pass checks share the cores with the render and slow it (1.0-1.8x at these
  # sizes), a cost of the default that a baseline does not pay.
  echo "N=$N: the passes rendered alone (the baselines' render time) ..." >&2
  RENDER_S=$(render_s "$OUT/alone$N" --passes "$N" --spp "$SPP")
  [ -n "$RENDER_S" ] || { echo "bench_quality.sh: no render time from shiftstack render" >&2; exit 1; }
  rm -rf "$OUT/alone$N"
  echo "N=$N: run with --ref ..." >&2
  "$BIN" run "$SCENE" --out "$OUT/run$N" --passes "$N" --spp "$SPP" --ref "$OUT/ref" \
    --log "$OUT/run$N/log.jsonl" $COMMON ${RUN_FLAGS:-}
  # every row of the run, tagged with its N; all but the default's previews (the plain average
  # after every sweep, the final modes after the run) charged the render alone's time: render_s
  # scaled by its ratio to the run's (wall_s = render_s + filter_s)
  [ "$(head -1 "$OUT/run$N/errors.csv")" = "$COLUMNS" ] ||
    { echo "$OUT/run$N/errors.csv: columns are not $COLUMNS" >&2; exit 1; }
  RUN_RENDER_S=$(awk -F, '$1=="average"{r=$3} END{print r}' "$OUT/run$N/errors.csv")
  tail -n +2 "$OUT/run$N/errors.csv" | awk -F, -v OFS=, -v n="$N" -v a="$RENDER_S" -v b="$RUN_RENDER_S" \
    'BEGIN { s = a / b }
     { if ($1 != "progressive") { $3 = sprintf("%.4f", $3 * s); $5 = sprintf("%.4f", $3 + $4) }
       print n, $0 }' >> "$CSV.body"
  echo "N=$N: render alone $RENDER_S s, in the run $RUN_RENDER_S s" >&2

  echo "N=$N: single-image cross-bilateral on the average ..." >&2
  T0=$(date +%s.%N)
  "$BIN" filter "$OUT/run$N/passes" --mode noshift --ks 1e30 --out "$OUT/bilateral$N" --quiet
  T1=$(date +%s.%N)
  FS=$(echo "$T1 - $T0" | bc -l)
  eval_row "$OUT/bilateral$N/preview.exr" bilateral_1image

  echo "N=$N: OpenCV baselines on the tone-mapped average ..." >&2
  OPENCV_IO_ENABLE_OPENEXR=1 /usr/bin/python3 - "$OUT/run$N/average.exr" "$OUT/cv$N" <<'PY' > "$OUT/cv$N.times"
import os, sys, time
import cv2, numpy as np
src, out = sys.argv[1], sys.argv[2]
os.makedirs(out, exist_ok=True)
hdr = cv2.imread(src, cv2.IMREAD_UNCHANGED)  # BGR float
ldr = np.clip(hdr, 0, 1).astype(np.float32)
def to8(x):
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.clip(np.round(s * 255), 0, 255).astype(np.uint8)
def from8(x):
    s = x.astype(np.float32) / 255
    return np.where(s <= 0.04045, s / 12.92, np.power((s + 0.055) / 1.055, 2.4)).astype(np.float32)
t = time.perf_counter(); b = cv2.bilateralFilter(ldr, 7, 0.1, 7 / 4); tb = time.perf_counter() - t
cv2.imwrite(f"{out}/opencv_bilateral.exr", b)
t = time.perf_counter(); nl = cv2.fastNlMeansDenoisingColored(to8(ldr), None, 10, 10, 7, 21); tn = time.perf_counter() - t
cv2.imwrite(f"{out}/opencv_nlmeans.exr", from8(nl))
print("opencv_bilateral", tb)
print("opencv_nlmeans", tn)
PY
  # NFOR does not know sub-pixel shifts (a shifted pass's border rows see beyond the frame): it
  # gets N unshifted passes of the same samples per pass, and their render time.
  echo "N=$N: NFOR baseline (numpy, scripts/nfor_baseline.py) on unshifted passes ..." >&2
  mkdir -p "$OUT/nfor$N"
  UNSHIFTED_S=$(render_s "$OUT/nfor$N/passes" --passes "$N" --spp "$SPP" --shift none)
  [ -n "$UNSHIFTED_S" ] || { echo "bench_quality.sh: no render time from shiftstack render" >&2; exit 1; }
  NFOR_S=$(/usr/bin/python3 scripts/nfor_baseline.py "$OUT/nfor$N/passes" "$OUT/nfor$N/nfor.exr")
  # the time column adds the shifted passes' render time: charge the difference of the two here
  echo "nfor $(echo "$NFOR_S + $UNSHIFTED_S - $RENDER_S" | bc -l)" >> "$OUT/cv$N.times"
  # and shiftstack's own filter on those unshifted passes (against an unshifted reference a
  # shift widens every pixel's footprint: this row shows what the shifts cost or gain)
  T2=$(date +%s.%N)
  "$BIN" filter "$OUT/nfor$N/passes" --mode full --out "$OUT/unshifted$N" --quiet
  T3=$(date +%s.%N)
  echo "adaptive_unshifted $(echo "($T3 - $T2) + $UNSHIFTED_S - $RENDER_S" | bc -l)" >> "$OUT/cv$N.times"
  while read -r METHOD FS; do
    IMG="$OUT/cv$N/$METHOD.exr"
    [ "$METHOD" = nfor ] && IMG="$OUT/nfor$N/nfor.exr"
    [ "$METHOD" = adaptive_unshifted ] && IMG="$OUT/unshifted$N/preview.exr"
    eval_row "$IMG" "$METHOD"
  done < "$OUT/cv$N.times"
done
{ echo "run,$COLUMNS"; cat "$CSV.body"; } > "$CSV"
rm "$CSV.body"
/usr/bin/python3 scripts/plot_error_vs_time.py "$OUT" "$NAME" "$W" "$H" "$SPP" "$REFSPP"
