#!/usr/bin/env bash
# Hammersley (one shift per pass: the default, moved to a zero mean, and the paper's formula)
# against Sobol (a shift per pass and pixel) against no shift, on a
# scene with thin and distant objects (the paper's known weakness), at N = 4 and 16 passes: error
# against run time overall and on the edge mask, for every filter mode; then a table in
# docs/RESULTS.md, a plot and crops side by side (written by scripts/plot_shifts.py).
# Usage: scripts/bench_shifts.sh [SCENE] [WIDTH] [HEIGHT] ["SPP_PER_PASS ..."] [REF_SPP_PER_HALF]
set -euo pipefail
SCENE=${1:-builtin:wires}
W=${2:-320}
H=${3:-240}
SPPS=${4:-4 64}
REFSPP=${5:-1024}
BIN=${BIN:-build/shiftstack}
NAME=${SCENE#builtin:}
OUT=${OUT:-/tmp/shiftstack_shifts_$NAME}
rm -rf "$OUT"
mkdir -p "$OUT"
COMMON="--width $W --height $H --quiet"

echo "reference: 2 unshifted halves of $REFSPP spp ..." >&2
"$BIN" render "$SCENE" --out "$OUT/ref" --passes 2 --spp "$REFSPP" --shift none --seed 4242 $COMMON

# Against an unshifted reference every shift widens the pixel footprint (box convolved with the
# shift distribution); this second reference has that footprint (64 passes of per-pixel Sobol
# shifts, averaged), so what is left against it is noise and the shifts' artifacts, not the blur.
echo "footprint reference: 64 Sobol-shifted passes of $((REFSPP / 16)) spp, averaged ..." >&2
"$BIN" run "$SCENE" --out "$OUT/footref" --passes 64 --spp $((REFSPP / 16)) --shift sobol \
  --seed 4243 --mode average $COMMON 2>/dev/null

CSV="$OUT/shifts.csv"
echo "spp,shift,run,method,passes,render_s,filter_s,wall_s,relmse,smape,psnr,ssim,edge_relmse,edge_smape,edge_psnr,edge_ssim,ref_noise_relmse,ref_bias_relmse" > "$CSV"
for SPP in $SPPS; do
  for SHIFT in strata hammersley-centred hammersley sobol none; do
    for N in 4 16; do
      echo "$SPP spp per pass, $SHIFT, N=$N ..." >&2
      D="$OUT/s$SPP/$SHIFT$N"
      "$BIN" run "$SCENE" --out "$D" --passes "$N" --spp "$SPP" --shift "$SHIFT" \
        --ref "$OUT/ref" $COMMON 2>/dev/null
      tail -n +2 "$D/errors.csv" | sed "s/^/$SPP,$SHIFT,$N,/" >> "$CSV"
      for M in progressive full noshift average; do
        case $M in
          progressive) F="$D/preview.exr" ;;
          average) F="$D/average.exr" ;;
          *) F="$D/modes/$M/preview.exr" ;;
        esac
        "$BIN" eval "$F" --ref "$OUT/footref/average.exr" \
          --edges "$OUT/ref/pass_0000.exr" --ldr --json |
          /usr/bin/python3 -c "import json,sys; e=json.load(sys.stdin); print(f\"$SPP,$SHIFT,$N,$M,{e['relmse']},{e['ssim']},{e['edge_relmse']},{e['edge_ssim']}\")" \
            >> "$OUT/footprint.csv.body"
      done
    done
  done
done
{ echo "spp,shift,run,method,relmse,ssim,edge_relmse,edge_ssim"; cat "$OUT/footprint.csv.body"; } > "$OUT/footprint.csv"
rm "$OUT/footprint.csv.body"
/usr/bin/python3 scripts/plot_shifts.py "$OUT" "$NAME" "$W" "$H" "$SPPS" "$REFSPP"
