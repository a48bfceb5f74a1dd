#!/usr/bin/env bash
# A throwaway single-node Slurm cluster (munge + slurmctld + slurmd) for tests and trials, run as
# root, with all state in DIR. Usage: local_cluster.sh start DIR | stop DIR
# After start, use the cluster with: export SLURM_CONF=DIR/slurm.conf
set -euo pipefail
CMD=${1:?start|stop}
DIR=$(realpath -m "${2:?state folder}")
case "$CMD" in
start)
  for b in munged slurmctld slurmd sbatch; do
    command -v "$b" >/dev/null || { echo "local_cluster: $b not found (apt-get install slurm-wlm munge)" >&2; exit 77; }
  done
  [ "$(id -u)" -eq 0 ] || { echo "local_cluster: needs root" >&2; exit 77; }
  mkdir -p "$DIR"/{state,spool,log}
  chmod 0755 "$DIR"  # munged runs as the munge user and must reach its folder
  NODE=$(hostname -s)
  CPUS=$(nproc)
  # munge: its own socket and pid file in DIR, the system key
  install -d -o munge -g munge -m 0755 "$DIR/munge"
  [ -f /etc/munge/munge.key ] || { mungekey --create >/dev/null 2>&1 || true; }
  su -s /bin/sh munge -c "munged --socket=$DIR/munge/munge.socket --pid-file=$DIR/munge/munged.pid --log-file=$DIR/munge/munged.log --seed-file=$DIR/munge/munged.seed" ||
    { echo "local_cluster: munged did not start" >&2; exit 77; }
  PORT=$(( 20000 + (RANDOM % 20000) ))
  cat > "$DIR/slurm.conf" <<CONF
ClusterName=shiftstack
SlurmctldHost=$NODE
SlurmUser=root
AuthType=auth/munge
AuthInfo=socket=$DIR/munge/munge.socket
CredType=cred/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/backfill
StateSaveLocation=$DIR/state
SlurmdSpoolDir=$DIR/spool
SlurmctldPidFile=$DIR/slurmctld.pid
SlurmdPidFile=$DIR/slurmd.pid
SlurmctldLogFile=$DIR/log/slurmctld.log
SlurmdLogFile=$DIR/log/slurmd.log
SlurmctldPort=$PORT
SlurmdPort=$((PORT + 1))
ReturnToService=2
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SlurmdTimeout=30
InactiveLimit=0
MinJobAge=300
NodeName=$NODE CPUs=$CPUS State=UNKNOWN
PartitionName=local Nodes=ALL Default=YES MaxTime=INFINITE State=UP
CONF
  export SLURM_CONF=$DIR/slurm.conf
  slurmctld -f "$SLURM_CONF" || { echo "local_cluster: slurmctld did not start" >&2; exit 77; }
  slurmd -f "$SLURM_CONF" || { echo "local_cluster: slurmd did not start" >&2; exit 77; }
  for _ in $(seq 1 100); do
    if sinfo -h -o %T 2>/dev/null | grep -qE "^idle"; then echo "local_cluster: up ($NODE, $CPUS CPUs)"; exit 0; fi
    sleep 0.2
  done
  echo "local_cluster: the node did not become idle; see $DIR/log" >&2
  exit 77
  ;;
stop)
  for f in slurmd.pid slurmctld.pid munge/munged.pid; do
    if [ -f "$DIR/$f" ]; then kill "$(cat "$DIR/$f")" 2>/dev/null || true; fi
  done
  sleep 0.5
  for f in slurmd.pid slurmctld.pid munge/munged.pid; do
    if [ -f "$DIR/$f" ]; then kill -9 "$(cat "$DIR/$f")" 2>/dev/null || true; fi
  done
  ;;
*) echo "usage: local_cluster.sh start|stop DIR" >&2; exit 2 ;;
esac
