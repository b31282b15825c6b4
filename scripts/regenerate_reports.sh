#!/usr/bin/env bash
# Regenerates every committed comparison report from the runs beside it: for each family
# docs/results/comparison/<family>/ that has a report/, `trainer report <family> --out
# <family>/report` (report.md, report_auc.md, runs.md, report.json and the SVG figures).
# Then the tables docs/results.md marks (`trainer report --doc docs/results.md`).
# `cargo test -p aps-trainer --test committed_reports` checks the tables are what this writes.
#   scripts/regenerate_reports.sh                 # uses the release trainer (builds it)
#   TRAINER=/path/to/trainer scripts/regenerate_reports.sh
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -z "${TRAINER:-}" ]; then
    cargo build --release -q -p aps-trainer --bin trainer
    TRAINER=${CARGO_TARGET_DIR:-target}/release/trainer
fi
n=0
for family in docs/results/comparison/*/; do
    family=${family%/}
    [ -d "$family/report" ] || continue
    "$TRAINER" report "$family" --out "$family/report" > /dev/null
    echo "regenerated $family/report"
    n=$((n + 1))
done
echo "regenerate_reports: $n families"
"$TRAINER" report --doc docs/results.md
