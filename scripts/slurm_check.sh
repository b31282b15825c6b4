#!/usr/bin/env bash
# `trainer sweep --executor slurm` against a real single-node SLURM (scripts/local_slurm.sh):
# a two-task job array of short runs is submitted; task 0 is requeued (as a preempted task is)
# once it has a checkpoint; both tasks must finish, `sweep status` must show them done, the
# requeued run must have resumed from its checkpoint, and its metrics.jsonl must equal an
# uninterrupted run's.
#
#   scripts/slurm_check.sh [TRAINER_BINARY]     (default target/release/trainer; needs root to
#                                               install and start SLURM when it is not up)
set -euo pipefail

ROOT=$(cd "$(dirname "$0")/.." && pwd)
TRAINER=$(realpath "${1:-$ROOT/target/release/trainer}")
export APS_SLURM_DIR=${APS_SLURM_DIR:-/tmp/aps-slurm}
export SLURM_CONF=$APS_SLURM_DIR/slurm.conf
WORK=$(mktemp -d /tmp/aps-slurm-check.XXXXXX)

fail() {
    echo "slurm_check: FAIL: $*" >&2
    for f in "$WORK"/out/slurm/*.out; do
        [ -f "$f" ] && { echo "--- $f" >&2; tail -20 "$f" >&2; }
    done
    exit 1
}

"$ROOT/scripts/local_slurm.sh" start

spec() { # out-dir
    cat <<EOF
out = "$1"
maps = ["two_step"]
algos = ["qmix", "vdn"]
seeds = [0]
t_max = 40000

[base]
batch_size = 32
buffer_size = 500
epsilon_anneal_time = 2000
test_interval = 2000
log_interval = 2000
test_nepisode = 8
final_test_nepisode = 8
target_update_interval = 50
save_model_interval = 1000
checkpoint_buffer = true

[slurm]
job_name = "aps-slurm-check"
cpus_per_task = 1
mem = "1G"
time = "15:00"
EOF
}
spec "$WORK/out" >"$WORK/spec.toml"
spec "$WORK/reference" >"$WORK/reference.toml"

cd "$WORK"
JOB=$("$TRAINER" sweep spec.toml --executor slurm --submit)
echo "slurm_check: submitted job array $JOB"
RUN0=$WORK/out/two_step__qmix__base__seed0

# Requeue task 0 once it is running and has a checkpoint.
task0() { "$TRAINER" sweep status spec.toml 2>/dev/null | sed -n 1p; }
for _ in $(seq 1 480); do
    case $(task0) in *'"running","t_env":'[1-9]*) break ;; esac
    [ -f "$RUN0/done.json" ] && fail "task 0 finished before it could be requeued"
    sleep 0.25
done
case $(task0) in *'"running"'*) ;; *) fail "task 0 never ran with a checkpoint: $(task0)" ;; esac
scontrol requeue "${JOB}_0" || fail "scontrol requeue ${JOB}_0"
requeued_at=$(date +%s)
echo "slurm_check: requeued task ${JOB}_0"
# A requeued job waits for a begin time (about two minutes); once it is pending again, let it
# start sooner, but not within the requeue's own second and the next: slurmd revokes the old
# instance's credential with a one-second timestamp and refuses ("Job credential revoked", the
# task then fails for good) a new one stamped no later, which happened once in session 17 when
# the task was pending and allocated again 0.6 s after the requeue.
for _ in $(seq 1 240); do
    if [ "$(squeue -h -j "${JOB}_0" -o %t 2>/dev/null)" = PD ] \
        && [ "$(date +%s)" -ge $((requeued_at + 3)) ]; then
        scontrol update JobId="${JOB}_0" StartTime=now >/dev/null 2>&1 && break
    fi
    sleep 0.5
done

for _ in $(seq 1 600); do
    [ -z "$(squeue -h -j "$JOB" 2>/dev/null)" ] && break
    sleep 1
done
[ -z "$(squeue -h -j "$JOB")" ] || fail "job array $JOB still queued after 10 minutes"

"$TRAINER" sweep status spec.toml
STATUS=$("$TRAINER" sweep status spec.toml 2>/dev/null)
DONE=$(grep -c '"state":"done"' <<<"$STATUS" || true)
[ "$DONE" = 2 ] || fail "sweep status shows $DONE of 2 runs done"
grep -q "resumed from" "$RUN0/log.txt" || fail "the requeued run did not resume from a checkpoint"

# The same run without interruption, locally: identical metrics.
"$TRAINER" sweep task reference.toml --index 0 2>/dev/null
cmp "$RUN0/metrics.jsonl" "$WORK/reference/two_step__qmix__base__seed0/metrics.jsonl" \
    || fail "the requeued run's metrics differ from an uninterrupted run's"

echo "slurm_check: PASS (2-task array on SLURM $(sinfo --version | cut -d' ' -f2), task 0 requeued and resumed, metrics equal to an uninterrupted run)"
rm -rf "$WORK"
