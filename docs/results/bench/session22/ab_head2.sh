#!/bin/bash
# interleaved A/B, sweeps paused: old = /tmp/trainer_base (a8d81b6), new = /tmp/trainer_head (session 22's
# head, aux pieces dispatched for AVX-512, branch-free ReLU backward, inputs built once)
# usage: ab_head2.sh [BENCH_ROUNDS] [LOOP_ROUNDS] [LOOP_SECONDS]
P=$(pgrep -f "trainer_confirm sweep|trainer_confirm.*task" | tr '\n' ' ')
kill -STOP $P 2>/dev/null
sleep 1
lscpu | grep -E "Model name|CPU family" >&2
echo "# trainer bench (B 32, T 60, n 5, 2 threads), 40 updates"
echo "# round binary algo update_ms_median update_ms_min"
for r in $(seq 1 ${1:-5}); do for bin in old new; do for a in qmix aps; do
  B=/tmp/trainer_base; [ $bin = new ] && B=/tmp/trainer_head
  $B bench --algo $a --iters 40 2>/dev/null | python3 -c "import json,sys; d=json.load(sys.stdin); print($r,'$bin','$a', round(d['update_ms_median'],2), round(d['update_ms_min'],2))"
done; done; done
echo "# trainer bench --loop --map 5m_vs_6m --seconds ${3:-10} (batch 32, 8 envs, 2 learner threads)"
echo "# round binary algo env_steps_per_s learn_ms_per_update"
for r in $(seq 1 ${2:-0}); do for bin in old new; do for a in qmix aps; do
  B=/tmp/trainer_base; [ $bin = new ] && B=/tmp/trainer_head
  $B bench --loop --map 5m_vs_6m --algo $a --seconds ${3:-10} 2>/dev/null | python3 -c "import json,sys; d=json.load(sys.stdin); print($r,'$bin','$a', round(d['env_steps_per_s']), round(d['learn_ms_per_update'],2))"
done; done; done
kill -CONT $P 2>/dev/null
