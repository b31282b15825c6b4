#!/bin/bash
# Issue 13's baseline (6fa14d0), session 23's head (191bbb5) and this tree, interleaved in one
# script (rotating order per round): `trainer run` 5m_vs_6m, seed 3, T_MAX env steps, batch 32,
# tests and checkpoints off, as bench/loop_compare.sh runs them. Prints round, binary, algo,
# wall s and env steps/s.
#   B6FA=... B191=... BNEW=... ROUNDS=3 T_MAX=100000 three_way.sh [ALGO ...]
ALGOS=${@:-qmix}
work=$(mktemp -d); trap 'rm -rf "$work"' EXIT
lscpu | grep -E "Model name|CPU family" | tr -s ' ' >&2
names=(6fa14d0 191bbb5 new); bins=("$B6FA" "$B191" "$BNEW")
for r in $(seq 1 ${ROUNDS:-3}); do for a in $ALGOS; do for k in 0 1 2; do
  i=$(( (k + r) % 3 ))
  rm -rf "$work/runs"
  out=$("${bins[$i]}" run --map 5m_vs_6m --algo $a --seed 3 --t-max ${T_MAX:-100000} --set batch_size=32 \
        --set test_interval=100000000 --set save_model_interval=0 --runs-dir "$work/runs" --no-progress 2>/dev/null)
  python3 -c "
import json,sys; s=json.loads(sys.argv[1][sys.argv[1].index('{'):])
print($r, '${names[$i]}', '$a', round(s['wall_s'],2), round(s['t_env']/s['wall_s']))" "$out"
done; done; done
