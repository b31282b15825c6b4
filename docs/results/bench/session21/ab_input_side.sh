#!/bin/bash
# interleaved A/B, sweeps paused: old = /tmp/trainer_confirm (76f34d5's training code), new = /tmp/trainer_fbbf449
P=$(pgrep -f "trainer_confirm sweep|trainer_confirm.*task" | tr '\n' ' ')
PS=$(pgrep -f "chain21" | tr '\n' ' ')
kill -STOP $PS $P 2>/dev/null
sleep 1; ps -o pid=,stat=,comm= -p $(echo $P | tr " " ",") >&2
lscpu | grep -E "Model name|CPU family" >&2
echo "# trainer bench (B 32, T 60, n 5, 2 threads), 30 updates"
echo "# round binary algo update_ms_median update_ms_min"
for r in 1 2 3 4 5 6; do for bin in old new; do for a in qmix aps; do
  B=/tmp/trainer_confirm; [ $bin = new ] && B=/tmp/trainer_fbbf449
  $B bench --algo $a --iters 30 2>/dev/null | python3 -c "import json,sys; d=json.load(sys.stdin); print($r,'$bin','$a', round(d['update_ms_median'],2), round(d['update_ms_min'],2))"
done; done; done
echo "# trainer bench --loop --map 5m_vs_6m --seconds 10 (batch 32, 8 envs, 2 learner threads)"
echo "# round binary algo env_steps_per_s learn_ms_per_update"
for r in 1 2 3 4; do for bin in old new; do for a in qmix aps; do
  B=/tmp/trainer_confirm; [ $bin = new ] && B=/tmp/trainer_fbbf449
  $B bench --loop --map 5m_vs_6m --algo $a --seconds 10 2>/dev/null | python3 -c "import json,sys; d=json.load(sys.stdin); print($r,'$bin','$a', round(d['env_steps_per_s']), round(d['learn_ms_per_update'],2))"
done; done; done
kill -CONT $P $PS 2>/dev/null
