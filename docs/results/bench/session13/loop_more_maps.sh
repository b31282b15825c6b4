#!/usr/bin/env bash
# Whole-loop bench of two trainer binaries, interleaved (session 13):
#   OLD=/path/trainer-f548655 NEW=target/release/trainer docs/results/bench/session13/loop_more_maps.sh OUT.jsonl
old_bin=${OLD:?OLD=path of the old trainer}; new_bin=${NEW:?NEW=path of the new trainer}; out=$1
: > "$out"
for r in 1 2; do
  for c in "5m_vs_6m:qmix:128" "5m_vs_6m:aps:128" "2s3z:qmix:32" "2s3z:aps:32" "academy_3_vs_1_with_keeper:qmix:32" "academy_3_vs_1_with_keeper:aps:32"; do
    IFS=: read map algo bs <<< "$c"
    for b in old new; do
      bin=$old_bin; [ $b = new ] && bin=$new_bin
      $bin bench --loop --map $map --algo $algo --seconds 15 --set batch_size=$bs 2>/dev/null | python3 -c "import json,sys; d=json.load(sys.stdin); print(json.dumps({'binary':'$b','round':$r,'map':'$map','algo':'$algo','batch_size':$bs,'env_steps_per_s':round(d['env_steps_per_s'],1),'learn_ms_per_update':round(d['learn_ms_per_update'],2)}))" >> "$out"
    done
  done
done
