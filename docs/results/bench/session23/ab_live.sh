#!/bin/bash
# interleaved A/B of the whole loop, sweeps paused: old = /tmp/trainer_head (0141c95, session 22's
# head), new = /tmp/trainer_new (this tree: episodes longest first, padding rows skipped);
# OLD_BIN / NEW_BIN override them (ab_pool.txt: OLD_BIN=/tmp/trainer_new NEW_BIN=/tmp/trainer_pool,
# the helper threads kept for the process)
# usage: ROUNDS=4 SECS=10 ab_live.sh x x [MAP...]   (the first two arguments are ignored; the
# header line of ab_live.txt printed the first map as the seconds: they were 10)
P=$(pgrep -f "trainer_mmm2" | tr '\n' ' ')
kill -STOP $P 2>/dev/null
trap 'kill -CONT $P 2>/dev/null' EXIT
sleep 1
lscpu | grep -E "Model name|CPU family" >&2
shift 2 2>/dev/null; MAPS=${@:-5m_vs_6m}
echo "# trainer bench --loop --seconds ${2:-10} (batch 32, 8 envs, 2 learner threads)"
echo "# round map binary algo env_steps_per_s learn_ms_per_update padded_share"
for r in $(seq 1 ${ROUNDS:-3}); do for m in $MAPS; do for bin in old new; do for a in qmix aps; do
  B=${OLD_BIN:-/tmp/trainer_head}; [ $bin = new ] && B=${NEW_BIN:-/tmp/trainer_new}
  $B bench --loop --map $m --algo $a --seconds ${SECS:-10} 2>/dev/null | python3 -c "import json,sys; d=json.load(sys.stdin); print($r,'$m','$bin','$a', round(d['env_steps_per_s']), round(d['learn_ms_per_update'],2), d.get('padded_share'))"
done; done; done; done
