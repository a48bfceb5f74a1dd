#!/usr/bin/env bash
# Renders the passes of one run as a Slurm job array (one pass per task) and starts a watching
# filter job that folds passes into OUTDIR's previews as they land.
#
# Usage: submit.sh SCENE OUTDIR --passes N [--limit L] [--cpus C] [--bin PATH] [--timeout S]
#                  [--filter "FILTER OPTIONS"] [--sbatch "SBATCH OPTIONS"] [RENDER OPTIONS...]
#   --limit L    at most L array tasks run at once (default 8)
#   --cpus C     CPUs per render task, also its --threads (default 1)
#   --bin PATH   the shiftstack binary, on a path every node sees (default: build/shiftstack)
#   --timeout S  how long the filter job waits for all passes (default 86400)
# Passes whose file already exists under its final name are complete (files are renamed into
# place only when whole) and are not submitted again. Each task renders --pass-range K:K+1, so
# a task that is killed and requeued produces the same, bit-identical pass.
set -euo pipefail
[ $# -ge 2 ] || { sed -n '2,14p' "$0" >&2; exit 2; }
SCENE=$1
OUT=$(realpath -m "$2")
shift 2
N="" LIMIT=8 CPUS=1 TIMEOUT=86400 FILTER_ARGS="" SBATCH_ARGS=""
HERE=$(cd "$(dirname "$0")/../.." && pwd)
BIN=$HERE/build/shiftstack
RENDER_ARGS=()
while [ $# -gt 0 ]; do
  case "$1" in
    --passes) N=$2; shift 2 ;;
    --limit) LIMIT=$2; shift 2 ;;
    --cpus) CPUS=$2; shift 2 ;;
    --bin) BIN=$(realpath "$2"); shift 2 ;;
    --timeout) TIMEOUT=$2; shift 2 ;;
    --filter) FILTER_ARGS=$2; shift 2 ;;
    --sbatch) SBATCH_ARGS=$2; shift 2 ;;
    *) RENDER_ARGS+=("$1"); shift ;;
  esac
done
[ -n "$N" ] || { echo "submit.sh: --passes N is required" >&2; exit 2; }
[ -x "$BIN" ] || { echo "submit.sh: $BIN: not an executable (build first, or give --bin)" >&2; exit 2; }
command -v sbatch >/dev/null || { echo "submit.sh: sbatch not found" >&2; exit 2; }
mkdir -p "$OUT/passes" "$OUT/slurm"

# Check the options once, here, rather than in every task.
"$BIN" render "$SCENE" --out "$OUT/passes" --passes "$N" --pass-range 0:1 --help >/dev/null

TODO=()
for ((k = 0; k < N; k++)); do
  f=$(printf "%s/passes/pass_%04d.exr" "$OUT" "$k")
  [ -f "$f" ] || TODO+=("$k")
done

q() { printf '%q ' "$@"; }
cat > "$OUT/slurm/render.sbatch" <<SB
#!/bin/bash
#SBATCH --job-name=shiftstack-render
#SBATCH --output=$OUT/slurm/render_%A_%a.log
#SBATCH --requeue
#SBATCH --cpus-per-task=$CPUS
K=\$SLURM_ARRAY_TASK_ID
exec $(q "$BIN") render $(q "$SCENE") --out $(q "$OUT/passes") --passes $N --pass-range \$K:\$((K + 1)) --threads $CPUS --quiet $(q "${RENDER_ARGS[@]+"${RENDER_ARGS[@]}"}")
SB
cat > "$OUT/slurm/filter.sbatch" <<SB
#!/bin/bash
#SBATCH --job-name=shiftstack-filter
#SBATCH --output=$OUT/slurm/filter_%j.log
#SBATCH --cpus-per-task=1
exec $(q "$BIN") filter $(q "$OUT/passes") --watch --passes $N --timeout $TIMEOUT --out $(q "$OUT") --threads 1 $FILTER_ARGS
SB

if [ ${#TODO[@]} -gt 0 ]; then
  LIST=$(IFS=,; echo "${TODO[*]}")
  # shellcheck disable=SC2086
  RJOB=$(sbatch --parsable $SBATCH_ARGS --array="$LIST%$LIMIT" "$OUT/slurm/render.sbatch")
  echo "render job $RJOB: passes $LIST"
else
  echo "render: all $N passes are already there"
fi
# shellcheck disable=SC2086
FJOB=$(sbatch --parsable $SBATCH_ARGS "$OUT/slurm/filter.sbatch")
echo "filter job $FJOB: previews in $OUT"
