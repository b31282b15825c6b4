#!/usr/bin/env bash
# The global rayon pool at 1 thread (what trainer and now the Python extension set) vs 2 (rayon's
# default on 2 cores, what the Python extension used before), interleaved, same binary.
set -euo pipefail
bin=${BIN:-/work/main/target/release/trainer}
for pair in 1 2 3; do
  for algo in qmix aps; do
    for n in 1 2; do
      [ $((pair % 2)) -eq 0 ] && n=$((3 - n))
      out=$(RAYON_NUM_THREADS=$n "$bin" bench --loop --map 5m_vs_6m --algo $algo --seconds 30 2>/dev/null)
      python3 -c "import json,sys; d=json.loads(sys.argv[1]); print(json.dumps({'pair':$pair,'algo':'$algo','rayon_threads':$n,'env_steps_per_s':d.get('env_steps_per_s'),'updates_per_s':d.get('updates_per_s'),'learn_ms_per_update':d.get('learn_ms_per_update')}))" "$out"
    done
  done
done
