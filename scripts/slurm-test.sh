#!/usr/bin/env bash
# The quick profile of every experiment through a real one-node Slurm (issue 14): installs
# Debian's slurmctld, slurmd, slurm-client and munge if needed, configures and starts them as
# root (proctrack/linuxproc, task/none), submits each experiment's `softq plan --emit slurm`
# script, waits, and compares every stage digest with a local run. Stops the daemons it started.
#
# Usage: scripts/slurm-test.sh [path/to/softq]   (default target/release/softq, or
#        $CARGO_TARGET_DIR/release/softq). Exit 0: passed or skipped (the reason is printed);
#        exit 1: the cluster ran but a digest differs or a job failed.
set -euo pipefail
cd "$(dirname "$0")/.."
SOFTQ=${1:-${CARGO_TARGET_DIR:-target}/release/softq}
SOFTQ=$(readlink -f "$SOFTQ" || echo "$SOFTQ")

# SOFTQ_STRICT=1 (set by .ci/run): a skip is a failure, so CI cannot pass without the check.
skip() {
  if [ "${SOFTQ_STRICT:-0}" = 1 ]; then echo "slurm-test: FAILED (strict mode, would skip): $*"; exit 1; fi
  echo "slurm-test: skipped: $*"; exit 0
}
[ "$(id -u)" = 0 ] || skip "needs root to run slurmctld and slurmd"
[ -x "$SOFTQ" ] || skip "no softq binary at $SOFTQ"
if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null || ! command -v sbatch >/dev/null || ! command -v munged >/dev/null; then
  command -v apt-get >/dev/null || skip "Slurm is not installed and there is no apt-get"
  echo "slurm-test: installing slurmctld slurmd slurm-client munge"
  DEBIAN_FRONTEND=noninteractive timeout 600 apt-get install -y --no-install-recommends \
    slurmctld slurmd slurm-client munge >/tmp/softq-slurm-apt.log 2>&1 \
    || skip "apt-get install failed (see /tmp/softq-slurm-apt.log)"
fi
if pgrep -x slurmctld >/dev/null || pgrep -x slurmd >/dev/null; then
  skip "a Slurm is already running here; not touching it"
fi

host=$(hostname -s)
cpus=$(nproc)
mem=$(awk '/MemTotal/ { print int($2 / 1024 * 0.9) }' /proc/meminfo)
rm -rf /var/spool/slurmctld /var/spool/slurmd
mkdir -p /etc/slurm /var/spool/slurmctld /var/spool/slurmd /var/log/slurm /run/munge /var/lib/munge /var/log/munge /etc/munge
cat >/etc/slurm/slurm.conf <<EOF
ClusterName=softq
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
StateSaveLocation=/var/spool/slurmctld
SlurmdSpoolDir=/var/spool/slurmd
SlurmctldPidFile=/run/slurmctld.pid
SlurmdPidFile=/run/slurmd.pid
SlurmctldLogFile=/var/log/slurm/slurmctld.log
SlurmdLogFile=/var/log/slurm/slurmd.log
NodeName=$host CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=softq Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF

started=()
stop() {
  for d in "${started[@]}"; do pkill -x "$d" || true; done
  sleep 1
}
trap stop EXIT

[ -s /etc/munge/munge.key ] || mungekey --create --force >/dev/null 2>&1 || skip "mungekey failed"
chmod 400 /etc/munge/munge.key
if ! pgrep -x munged >/dev/null; then
  munged --force || skip "munged did not start"
  started+=(munged)
fi
slurmctld -c || skip "slurmctld did not start (see /var/log/slurm/slurmctld.log)"
started+=(slurmctld)
slurmd || skip "slurmd did not start (see /var/log/slurm/slurmd.log)"
started+=(slurmd)
for _ in $(seq 60); do
  state=$(sinfo -h -o %T 2>/dev/null | head -1 || true)
  [ "$state" = idle ] && break
  sleep 1
done
[ "$state" = idle ] || skip "the node did not become idle (state: ${state:-none})"
echo "slurm-test: one-node cluster up ($host, $cpus CPUs)"

work=$(mktemp -d /tmp/softq-slurm-XXXX)
digests() {
  find "$1/cache" -name manifest.toml -not -path '*/.tmp-*' -exec awk -F' = ' \
    '$1 == "hash" || $1 == "digest" { gsub(/"/, "", $2); printf "%s ", $2 } END { print "" }' {} \; | sort
}

# Submits $work/$1.sh (logs in $work/logs/$1) and waits for its jobs: waves chain with afterok,
# and the next experiment reads what this one computed.
submit_and_wait() {
  mkdir -p "$work/logs/$1"
  SOFTQ="$SOFTQ" CPUS=1 LOGS="$work/logs/$1" bash "$work/$1.sh" >"$work/$1.jobs"
  for _ in $(seq 1800); do
    [ -z "$(squeue -h -o %i 2>/dev/null)" ] && break
    if squeue -h -o %r 2>/dev/null | grep -q DependencyNeverSatisfied; then
      echo "slurm-test: FAILED: a job of $1 failed, its dependants cannot run"
      tail -n 3 "$work/logs/$1"/*.log
      scancel --user=root || true
      exit 1
    fi
    sleep 1
  done
  echo "slurm-test: $1: $(grep -c '^# wave' "$work/$1.sh") job array(s) and a render job"
}

start=$(date +%s)
for spec in experiments/*.toml; do
  name=$(basename "$spec" .toml)
  "$SOFTQ" --results "$work/results" --figures "$work/figures" plan "$spec" --profile quick --emit slurm >"$work/$name.sh"
  submit_and_wait "$name"
done

# A collection of 3 parts (blocks of 100 sequences), run as a job array of its own before the
# collection's wave, gives the bits of one process.
sets=(--set stage.data.sequences=201 --set stage.data.steps=10)
"$SOFTQ" --results "$work/parts" --figures "$work/parts-figures" plan experiments/gait_training.toml --profile quick "${sets[@]}" --emit slurm >"$work/parts.sh"
grep -q "parts first: 3 part(s)" "$work/parts.sh" || { echo "slurm-test: FAILED: the script has no array of the collection's parts"; exit 1; }
submit_and_wait parts
echo "slurm-test: every job ended after $(( $(date +%s) - start )) s"
if grep -l "^error" "$work"/logs/*/*.log 2>/dev/null; then
  echo "slurm-test: FAILED: a job reported an error"
  exit 1
fi

"$SOFTQ" --results "$work/local" --figures "$work/local-figures" reproduce --profile quick --jobs 2 >"$work/local.log" 2>&1
a=$(digests "$work/results")
b=$(digests "$work/local")
if [ "$a" != "$b" ]; then
  echo "slurm-test: FAILED: digests through Slurm differ from the local run"
  diff <(echo "$a" | tr ' ' '\n') <(echo "$b" | tr ' ' '\n') | head -20
  exit 1
fi
"$SOFTQ" --results "$work/parts-local" --figures "$work/parts-local-figures" run experiments/gait_training.toml --profile quick "${sets[@]}" --jobs 2 >"$work/parts-local.log" 2>&1
if [ "$(digests "$work/parts")" != "$(digests "$work/parts-local")" ]; then
  echo "slurm-test: FAILED: a collection run in parts through Slurm differs from the local run"
  exit 1
fi
echo "slurm-test: passed: $(echo "$a" | wc -l) stage digests through Slurm equal the local run's, and a collection in 3 parts"
rm -rf "$work"
