#!/usr/bin/env bash
# Slurm end to end: a real single-node cluster (munge, slurmctld, slurmd) started by this test,
# a 4-pass job array plus a watching filter job from scripts/slurm/submit.sh, one task killed
# mid-pass and requeued; the final previews must be bit-identical to a single-machine run.
# Exits 77 (CTest: skipped) where Slurm cannot start (not root, packages missing).
# Usage: test_slurm.sh SHIFTSTACK_BIN SOURCE_DIR
set -euo pipefail
BIN=$(realpath "$1")
SRC=$(realpath "$2")
T=$(mktemp -d /tmp/shiftstack_slurm_XXXXXX)
chmod 0755 "$T"
cleanup() { "$SRC/scripts/slurm/local_cluster.sh" stop "$T/cluster" >/dev/null 2>&1 || true; rm -rf "$T"; }
trap cleanup EXIT
if ! "$SRC/scripts/slurm/local_cluster.sh" start "$T/cluster"; then
  echo "SKIPPED: Slurm could not start here (needs root and the slurm-wlm and munge packages)"
  exit 77
fi
export SLURM_CONF=$T/cluster/slurm.conf
SET=(--spp 256 --width 96 --height 72 --seed 5)
OUT=$("$SRC/scripts/slurm/submit.sh" builtin:cornell "$T/out" --passes 4 --limit 1 --bin "$BIN" \
  --timeout 300 "${SET[@]}")
echo "$OUT"
ARRAY=$(echo "$OUT" | sed -n 's/^render job \([0-9]*\):.*/\1/p')
FILTER=$(echo "$OUT" | sed -n 's/^filter job \([0-9]*\):.*/\1/p')
if [ -z "$ARRAY" ] || [ -z "$FILTER" ]; then
  echo "FAIL: could not read the job ids"
  exit 1
fi

# Kill one task once, mid-pass: requeue the first task seen running, then let it start again at
# once (Slurm delays requeued jobs by two minutes).
VICTIM=""
for _ in $(seq 1 600); do
  VICTIM=$(squeue -h -j "$ARRAY" -t RUNNING -o %i | head -n 1)
  [ -n "$VICTIM" ] && break
  sleep 0.05
done
[ -n "$VICTIM" ] || { echo "FAIL: no array task was ever seen running"; exit 1; }
scontrol requeue "$VICTIM"
# Once it is pending for its begin time, set that to now; again while it still waits for it (an
# update made before the requeue is through does not hold, and then the task waited 2 minutes).
pending=""
for _ in $(seq 1 200); do
  state=$(squeue -h -j "$VICTIM" -o "%T %r" 2>/dev/null || true)
  case "$state" in
    PENDING*BeginTime*) pending=1; scontrol update JobId="$VICTIM" StartTime=now 2>/dev/null || true ;;
    PENDING*) pending=1 ;;
    *) [ -n "$pending" ] && break ;;  # running again (or done)
  esac
  sleep 0.1
done
echo "requeued $VICTIM mid-pass"

for _ in $(seq 1 300); do
  [ -z "$(squeue -h -j "$ARRAY,$FILTER" 2>/dev/null)" ] && break
  sleep 1
done
[ -z "$(squeue -h -j "$ARRAY,$FILTER" 2>/dev/null)" ] || { echo "FAIL: jobs still queued after 300 s"; squeue; exit 1; }
scontrol show job "$VICTIM" | grep -q "Restarts=1" || { echo "FAIL: $VICTIM was not restarted"; scontrol show job "$VICTIM"; exit 1; }
grep -q "preview of 4/4 passes" "$T/out/slurm/filter_$FILTER.log" || { echo "FAIL: the filter job did not fold 4 passes"; cat "$T/out/slurm/filter_$FILTER.log"; exit 1; }
for f in "$T"/out/passes/*; do
  case "$(basename "$f")" in pass_000[0-3].exr) ;; *) echo "FAIL: unexpected file $f"; exit 1 ;; esac
done

"$BIN" run --out "$T/ref" --passes 4 "${SET[@]}" --quiet
for f in preview.exr preview.png average.exr average.png; do
  cmp "$T/out/$f" "$T/ref/$f" || { echo "FAIL: $f differs from the single-machine run"; exit 1; }
done
echo "PASS: Slurm array + watching filter, one task requeued mid-pass, previews bit-identical to shiftstack run"
