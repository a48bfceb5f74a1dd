#!/usr/bin/env bash
# Renders for scripts/study_previews.sh at a size the quality tables do not use: for each scene,
# N strata passes (the run's default shifts) and a reference of 2 unshifted halves of REFSPP spp
# with another seed (4242, as scripts/bench_quality.sh: a reference that shares the passes' seed
# shares their random numbers too), in the layout study_previews.sh reads
# (QROOT/SCENE_sSPP/run$N/passes, QROOT/SCENE_sSPP/ref). Reruns resume (render skips what is
# there only with the same command; the folders are per size, spp and N).
# Usage: scripts/study_renders.sh [WIDTH] [HEIGHT] [SPP] [N] [REFSPP] ["SCENES"]
#   env: BIN (default build/shiftstack), QROOT (default /tmp/shiftstack_study_WxH_), REFPASSES
#   (default 2: the reference's unshifted passes of REFSPP spp each; `eval` takes its halves by
#   parity, so 16 x 1024 is a 16384 spp reference with 8192 spp halves, what builtin:stiff's
#   caustic needs at 640x480: docs/RESULTS.md, "A 16384 spp reference for builtin:stiff"),
#   REFSEED (default 4242)
# Then: QROOT=... N=16 KS="2 3 ... 16" BIN=... scripts/study_previews.sh OUT.csv [BASE.csv]
set -euo pipefail
W=${1:-640}
H=${2:-480}
SPP=${3:-16}
N=${4:-16}
REFSPP=${5:-512}
SCENES=${6:-"stiff cornell clay blinds"}
REFPASSES=${REFPASSES:-2}
REFSEED=${REFSEED:-4242}
BIN=${BIN:-build/shiftstack}
QROOT=${QROOT:-/tmp/shiftstack_study_${W}x${H}_}
for s in $SCENES; do
  d="${QROOT}${s}_s$SPP"
  mkdir -p "$d"
  echo "$s: $N passes of $SPP spp, ${W}x$H -> $d/run$N/passes" >&2
  "$BIN" render "builtin:$s" --width "$W" --height "$H" --passes "$N" --spp "$SPP" \
    --out "$d/run$N/passes" --quiet
  echo "$s: reference, $REFPASSES unshifted passes of $REFSPP spp, seed $REFSEED -> $d/ref" >&2
  "$BIN" render "builtin:$s" --width "$W" --height "$H" --passes "$REFPASSES" --spp "$REFSPP" \
    --shift none --seed "$REFSEED" --out "$d/ref" --quiet
done
