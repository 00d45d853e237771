#!/usr/bin/env bash
# Runs a sharded Table I sweep on a real one-node Slurm cluster started here, and checks that the
# merged result equals an unsharded run. Needs root (it installs Debian's slurmctld, slurmd,
# slurm-client and munge when missing, and runs the daemons as root). Called by .ci/run.
#
#   scripts/slurm/local-cluster-test.sh [pgo binary]      (from the repository root)
#
# The cluster's configuration, state and logs live in a temporary folder (SLURM_CONF points there;
# nothing under /etc/slurm is touched); the daemons it started are stopped by their PIDs on exit,
# and the folder is removed unless the test failed.
set -euo pipefail
pgo=$(realpath "${1:-target/release/pgo}")
data=$(realpath ../shared/datasets/planar_pgo)
tmp=$(mktemp -d /tmp/pgo-slurm.XXXXXX)
echo "slurm test in $tmp"

if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null || ! command -v sbatch >/dev/null; then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq slurmctld slurmd slurm-client munge >/dev/null
fi

host=$(hostname -s)
mkdir -p "$tmp/state" "$tmp/spool" "$tmp/out"
cat > "$tmp/slurm.conf" <<CONF
ClusterName=local
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$tmp/state
SlurmdSpoolDir=$tmp/spool
SlurmctldPidFile=$tmp/slurmctld.pid
SlurmdPidFile=$tmp/slurmd.pid
SlurmctldLogFile=$tmp/slurmctld.log
SlurmdLogFile=$tmp/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
NodeName=$host CPUs=$(nproc) RealMemory=2000 State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
export SLURM_CONF=$tmp/slurm.conf

pids=()
stop() {
  local rc=$?
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  sleep 1
  for p in "${pids[@]}"; do kill -9 "$p" 2>/dev/null || true; done
  # The folder is kept only when the test failed, for its logs.
  if [ "$rc" -eq 0 ]; then rm -rf "$tmp"; else echo "slurm test folder kept: $tmp" >&2; fi
}
trap stop EXIT

# munge: its key (the package makes one), a run folder, and the daemon with its own pid file.
[ -f /etc/munge/munge.key ] || mungekey -c
mkdir -p /run/munge
munged --force --pid-file="$tmp/munged.pid" 2>/dev/null
for _ in $(seq 50); do [ -s "$tmp/munged.pid" ] && break; sleep 0.1; done
pids+=("$(cat "$tmp/munged.pid")")
slurmctld -f "$SLURM_CONF"
for _ in $(seq 50); do [ -s "$tmp/slurmctld.pid" ] && break; sleep 0.1; done
pids+=("$(cat "$tmp/slurmctld.pid")")
slurmd -f "$SLURM_CONF"
for _ in $(seq 50); do [ -s "$tmp/slurmd.pid" ] && break; sleep 0.1; done
pids+=("$(cat "$tmp/slurmd.pid")")
for _ in $(seq 60); do
  sinfo -h -o %T 2>/dev/null | grep -q idle && break
  sleep 1
done
sinfo

# Four shards of `table1 --quick` on the published Grid1000 trials, then the merge.
args="--quick --data-dir $data --solvers pudq-rtr,sesync,cpl-sync,lm-se2"
ids=$(cd "$tmp" && PGO="$pgo" PGO_OUT="$tmp/out" "$OLDPWD/scripts/slurm/submit.sh" 4 $args)
echo "$ids"
merge_id=$(echo "$ids" | sed -n 's/.*merge job \([0-9]*\).*/\1/p')
deadline=$((SECONDS + 300))
while squeue -h -j "$merge_id" 2>/dev/null | grep -q .; do
  if [ "$SECONDS" -gt "$deadline" ]; then
    echo "slurm jobs did not finish within 300 s" >&2
    squeue; cat "$tmp"/slurm-*.out 2>/dev/null | tail -20; exit 1
  fi
  sleep 1
done
test -s "$tmp/out/merged/table1.csv" || { echo "no merged table" >&2; cat "$tmp"/slurm-*.out; exit 1; }
for k in 1 2 3 4; do test -s "$tmp/out/shard-$k/table1.csv" || { echo "shard $k wrote nothing" >&2; exit 1; }; done

# The same sweep unsharded; the tables must agree up to row order and timing columns.
"$pgo" table1 $args --out "$tmp/whole" > /dev/null
python3 - "$tmp/out/merged/table1.csv" "$tmp/whole/table1.csv" <<'PY'
import csv, sys
def canon(p):
    rows = list(csv.DictReader(open(p)))
    drop = {"time_s", "init_time_s", "code_version"}
    return sorted(tuple((k, v) for k, v in r.items() if k not in drop) for r in rows)
a, b = canon(sys.argv[1]), canon(sys.argv[2])
if a != b or len(a) != 20:
    sys.exit(f"merged ({len(a)} rows) and unsharded ({len(b)} rows) tables differ")
print(f"slurm: 4 shards merged into {len(a)} rows, equal to the unsharded run")
PY
