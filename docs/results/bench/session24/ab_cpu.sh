#!/bin/bash
# Fixed-work A/B of two trainers: `trainer run` on the same map, seed and budget (tests and
# checkpoints off), interleaved (the order alternates per pair), printing wall and CPU
# (user + sys) seconds of each run. The two binaries' runs are bit-identical, so both do the
# same work and the CPU-time ratio is the speed ratio with less of the shared host's noise.
#   OLD_BIN=/tmp/trainer_head NEW_BIN=/tmp/trainer_new PAIRS=5 T_MAX=40000 ab_cpu.sh [MAP:ALGO ...]
OLD=${OLD_BIN:?} NEW=${NEW_BIN:?}
CASES=${@:-5m_vs_6m:qmix 5m_vs_6m:aps}
work=$(mktemp -d); trap 'rm -rf "$work"' EXIT
lscpu | grep -E "Model name|CPU family" | tr -s ' ' >&2
echo "# pair case binary wall_s cpu_s"
for p in $(seq 1 ${PAIRS:-5}); do
  order="old new"; [ $((p % 2)) -eq 0 ] && order="new old"
  for c in $CASES; do for b in $order; do
    bin=$OLD; [ $b = new ] && bin=$NEW
    rm -rf "$work/runs"
    /usr/bin/time -f "%e %U %S" -o "$work/t" "$bin" run --map "${c%%:*}" --algo "${c##*:}" --seed 3 \
      --t-max ${T_MAX:-40000} --set batch_size=32 --set test_interval=100000000 \
      --set save_model_interval=0 --runs-dir "$work/runs" --no-progress > /dev/null 2>&1
    read wall user sys < "$work/t"
    echo "$p $c $b $wall $(python3 -c "print(round($user+$sys,2))")"
  done; done
done
