#!/usr/bin/env bash
# A single-node Slurm cluster on this machine, for the sweep tests (root, no systemd).
#   scripts/slurm_cluster.sh start DIR   -> starts munged, slurmctld, slurmd with config and state in DIR;
#                                            prints the SLURM_CONF to export
#   scripts/slurm_cluster.sh stop DIR    -> stops exactly the daemons it started (by their PID files)
set -euo pipefail
cmd="${1:?usage: slurm_cluster.sh start|stop DIR}"
dir="$(mkdir -p "${2:?usage: slurm_cluster.sh start|stop DIR}" && cd "$2" && pwd)"
conf="$dir/slurm.conf"

stop_pid() {  # stop the daemon whose PID file is given, if it is still running
  local f="$1"
  [ -f "$f" ] || return 0
  local pid; pid="$(cat "$f")"
  if [ -n "$pid" ] && kill -0 "$pid" 2>/dev/null; then
    kill "$pid" 2>/dev/null || true
    for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
    kill -9 "$pid" 2>/dev/null || true
  fi
  rm -f "$f"
}

case "$cmd" in
start)
  for b in munged slurmctld slurmd sbatch; do
    command -v "$b" >/dev/null || { echo "slurm_cluster: $b missing: apt-get install --no-install-recommends slurmctld slurmd slurm-client munge" >&2; exit 1; }
  done
  # munged wants its key folder private but its socket folder reachable: two folders
  mkdir -p "$dir/munge-key" "$dir/munge-run" "$dir/state" "$dir/spool" "$dir/log"
  chmod 0700 "$dir/munge-key"; chmod 0755 "$dir/munge-run" "$dir"
  [ -f "$dir/munge-key/munge.key" ] || { dd if=/dev/urandom of="$dir/munge-key/munge.key" bs=1024 count=1 status=none; chmod 0400 "$dir/munge-key/munge.key"; }
  socket="$dir/munge-run/munge.socket"
  munged --key-file="$dir/munge-key/munge.key" --socket="$socket" --pid-file="$dir/munged.pid" \
         --log-file="$dir/log/munged.log" --seed-file="$dir/munge-key/munge.seed" --force
  host="$(hostname -s)"
  cpus="$(nproc)"
  mem=$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) * 85 / 100 / 1024 ))
  cat > "$conf" <<CONF
ClusterName=pwf
SlurmctldHost=$host(127.0.0.1)
AuthType=auth/munge
AuthInfo=socket=$socket
CryptoType=crypto/munge
SlurmUser=root
SlurmdUser=root
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
SlurmctldPort=16817
SlurmdPort=16818
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
DependencyParameters=kill_invalid_depend
JobCompType=jobcomp/filetxt
JobCompLoc=$dir/log/jobcomp.txt
MinJobAge=3600
DefMemPerCPU=$(( mem / cpus ))
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
  export SLURM_CONF="$conf"
  slurmctld -f "$conf"
  slurmd -f "$conf"
  for _ in $(seq 100); do
    if sinfo -h -o %T 2>/dev/null | grep -qE "idle|mix|alloc"; then echo "$conf"; exit 0; fi
    sleep 0.2
  done
  echo "slurm_cluster: the node did not come up; see $dir/log" >&2; exit 1
  ;;
stop)
  stop_pid "$dir/slurmd.pid"
  stop_pid "$dir/slurmctld.pid"
  stop_pid "$dir/munged.pid"   # munged last: the others authenticate through it
  ;;
*) echo "usage: slurm_cluster.sh start|stop DIR" >&2; exit 2 ;;
esac
