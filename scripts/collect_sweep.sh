#!/usr/bin/env bash
# Copies the finished runs of a sweep (those with done.json) into a directory that can be
# committed: each run's config.toml, metrics.jsonl and done.json, under its sweep name, which
# `trainer report` reads (checkpoints stay behind). Already-copied runs are refreshed.
#   scripts/collect_sweep.sh runs/sweeps/football_comparison docs/results/comparison/football
set -euo pipefail
[ $# -eq 2 ] || { echo "usage: $0 SWEEP_OUT DEST" >&2; exit 2; }
src=$1 dest=$2
n=0
for run in "$src"/*/; do
    run=${run%/}
    [ -f "$run/done.json" ] || continue
    name=$(basename "$run")
    mkdir -p "$dest/$name"
    cp "$run/config.toml" "$run/metrics.jsonl" "$run/done.json" "$dest/$name/"
    n=$((n + 1))
done
echo "collect_sweep: $n finished runs from $src into $dest"
