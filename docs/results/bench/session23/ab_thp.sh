#!/bin/bash
# mimalloc's transparent huge pages on (its default) vs off (MIMALLOC_ALLOW_THP=0), interleaved,
# sweeps paused: `trainer bench --loop` early in a run (after the first updates) and in the
# steady state (--fill-buffer), 5m_vs_6m, batch 32, 8 envs, 2 learner threads; page faults by
# perf stat. usage: ab_thp.sh [ROUNDS] [SECONDS] [ALGO...]
P=$(pgrep -f "trainer_mmm2" | tr '\n' ' ')
kill -STOP $P 2>/dev/null
trap 'kill -CONT $P 2>/dev/null' EXIT
B=${TRAINER:-/tmp/trainer_new}
echo "# round warmup algo allow_thp env_steps_per_s learn_ms_per_update page_faults"
for r in $(seq 1 ${1:-3}); do for w in early full; do for a in ${3:-qmix}; do for thp in 1 0; do
  F=""; [ $w = full ] && F=--fill-buffer
  MIMALLOC_ALLOW_THP=$thp perf stat -e page-faults -x, -o /tmp/pf.$$ -- $B bench --loop --map 5m_vs_6m --algo $a --seconds ${2:-8} $F 2>/dev/null \
    | python3 -c "import json,sys; d=json.load(sys.stdin); pf=open('/tmp/pf.$$').read().strip().split('\n')[-1].split(',')[0]; print($r,'$w','$a',$thp, round(d['env_steps_per_s']), round(d['learn_ms_per_update'],2), pf)"
done; done; done; done
