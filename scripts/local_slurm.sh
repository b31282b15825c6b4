#!/usr/bin/env bash
# A real single-node SLURM on localhost (Debian's slurmctld + slurmd + munge), for testing
# `trainer sweep --executor slurm` on a laptop or in CI.
#
#   scripts/local_slurm.sh start    # installs the packages if missing (apt-get, needs root),
#                                   # writes $APS_SLURM_DIR/slurm.conf, starts munged,
#                                   # slurmctld and slurmd, waits until the node is idle
#   export SLURM_CONF=${APS_SLURM_DIR:-/tmp/aps-slurm}/slurm.conf
#   sinfo; sbatch ...; squeue
#   scripts/local_slurm.sh stop     # stops the daemons (the directory stays, for its logs)
#
# Everything lives in $APS_SLURM_DIR (default /tmp/aps-slurm): config, state, spool, logs.
# /etc/slurm is not touched; commands find the cluster through SLURM_CONF.
set -euo pipefail

DIR=${APS_SLURM_DIR:-/tmp/aps-slurm}
CONF=$DIR/slurm.conf
export SLURM_CONF=$CONF

die() { echo "local_slurm: $*" >&2; exit 1; }

install_packages() {
    if command -v slurmctld >/dev/null && command -v slurmd >/dev/null \
        && command -v munged >/dev/null && command -v sbatch >/dev/null; then
        return
    fi
    [ "$(id -u)" = 0 ] || die "slurmctld/slurmd/munge are missing and installing them needs root"
    echo "local_slurm: installing slurmctld slurmd slurm-client munge (apt-get)"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq >/dev/null 2>&1 || true
    apt-get install -y -qq slurmctld slurmd slurm-client munge >/dev/null \
        || die "apt-get install slurmctld slurmd slurm-client munge failed"
}

start_munge() {
    if pgrep -x munged >/dev/null; then return; fi
    mkdir -p /etc/munge /var/lib/munge /var/log/munge /run/munge
    if [ ! -s /etc/munge/munge.key ]; then
        dd if=/dev/urandom of=/etc/munge/munge.key bs=1 count=1024 status=none
    fi
    # munged refuses keys and directories that others can write; as root, --force accepts
    # running as root.
    chmod 0400 /etc/munge/munge.key
    chmod 0700 /etc/munge /var/lib/munge /var/log/munge
    chmod 0755 /run/munge
    munged --force || die "munged did not start"
    munge -n | unmunge >/dev/null || die "munge round trip failed"
}

write_conf() {
    local host cpus mem_mb
    host=$(hostname -s)
    cpus=$(nproc)
    mem_mb=$(awk '/MemTotal/ {print int($2 / 1024 * 0.9)}' /proc/meminfo)
    mkdir -p "$DIR/state" "$DIR/spool"
    cat >"$CONF" <<EOF
# Written by scripts/local_slurm.sh: one node, this machine.
ClusterName=aps-local
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
StateSaveLocation=$DIR/state
SlurmdSpoolDir=$DIR/spool
SlurmctldPidFile=$DIR/slurmctld.pid
SlurmdPidFile=$DIR/slurmd.pid
SlurmctldLogFile=$DIR/slurmctld.log
SlurmdLogFile=$DIR/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SwitchType=switch/none
MpiDefault=none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
ReturnToService=2
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
SlurmctldTimeout=30
SlurmdTimeout=30
MinJobAge=600
NodeName=$host CPUs=$cpus RealMemory=$mem_mb State=UNKNOWN
PartitionName=local Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
    # slurmd loads a cgroup plugin even with proctrack/linuxproc and task/none (Slurm 22.05
    # has no "disabled"); autodetect picks v1 or v2, IgnoreSystemd lets v2 work without systemd.
    printf 'CgroupPlugin=autodetect\nIgnoreSystemd=yes\n' >"$DIR/cgroup.conf"
}

running() {
    [ -s "$DIR/slurmctld.pid" ] && kill -0 "$(cat "$DIR/slurmctld.pid")" 2>/dev/null \
        && [ -s "$DIR/slurmd.pid" ] && kill -0 "$(cat "$DIR/slurmd.pid")" 2>/dev/null \
        && sinfo -h >/dev/null 2>&1
}

start() {
    install_packages
    start_munge
    if running; then
        echo "local_slurm: already up; export SLURM_CONF=$CONF"
        return
    fi
    stop_daemons quiet
    write_conf
    slurmctld -c -f "$CONF" || die "slurmctld did not start (see $DIR/slurmctld.log)"
    slurmd -c -f "$CONF" || die "slurmd did not start (see $DIR/slurmd.log)"
    for _ in $(seq 1 60); do
        if sinfo -h -o '%t' 2>/dev/null | grep -qE '^(idle|mix|alloc)'; then
            echo "local_slurm: up ($(sinfo -h -o '%P %D %t %c CPUs')); export SLURM_CONF=$CONF"
            return
        fi
        sleep 1
    done
    tail -20 "$DIR/slurmctld.log" "$DIR/slurmd.log" >&2 || true
    die "the node did not become idle within 60 s"
}

stop_daemons() {
    # Jobs first: a job step outlives its slurmd and would hold on to its run directory.
    if running; then
        scancel --full --quiet --user "$(id -un)" 2>/dev/null || true
        for _ in $(seq 1 20); do
            [ -z "$(squeue -h 2>/dev/null)" ] && break
            sleep 0.5
        done
    fi
    for pidfile in "$DIR/slurmd.pid" "$DIR/slurmctld.pid"; do
        local pid
        pid=$(cat "$pidfile" 2>/dev/null || true)
        if [ -n "$pid" ] && kill "$pid" 2>/dev/null; then
            for _ in $(seq 1 20); do
                kill -0 "$pid" 2>/dev/null || break
                sleep 0.5
            done
        fi
        rm -f "$pidfile"
    done
    [ "${1:-}" = quiet ] || echo "local_slurm: stopped"
}

case "${1:-}" in
start) start ;;
stop) stop_daemons ;;
*) die "usage: $0 start|stop" ;;
esac
