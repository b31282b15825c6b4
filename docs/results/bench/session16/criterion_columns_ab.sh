#!/bin/bash
# Criterion's column benchmarks of two builds of `runtime/benches/decision.rs`, alternating,
# three rounds: OLD=<bench binary> NEW=<bench binary> docs/results/bench/session16/criterion_columns_ab.sh
# (build each with `cargo bench -p aps-runtime --bench decision --no-run` and copy
# target/release/deps/decision-*). Prints "<round> <old|new> <benchmark> <median ns>".
set -euo pipefail
filter='^decision_columns/3m|^decision_batch64_columns/3m|^decision_batch1024_columns/3m'
for round in 1 2 3; do
  for which in old new; do
    bin=$([ $which = old ] && echo "$OLD" || echo "$NEW")
    "$bin" --bench "$filter" --warm-up-time 1 --measurement-time 4 --noplot 2>/dev/null |
      awk -v r=$round -v w=$which '/^decision/ {name=$1} /time:/ && !/%/ {gsub(/\[|\]/,""); print r, w, name, $4, $5}'
  done
done
