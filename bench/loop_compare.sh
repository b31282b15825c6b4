#!/usr/bin/env bash
# Whole-loop speed of this tree's trainer against an older commit's, measured interleaved in
# one script (these machines are shared and their speed drifts, so only ratios taken side by
# side mean anything).
#
#   bench/loop_compare.sh OLD_COMMIT [PAIRS] [T_MAX] [MAP:ALGO ...]
#
# Builds OLD_COMMIT in a git worktree with its own target dir (target/loop-compare-old, kept
# between runs: sharing this tree's would let cargo take one tree's workspace crates for the
# other's, since their artifacts have the same names) and this tree's trainer, then for each
# pair and each MAP:ALGO runs
# `trainer run` with both binaries back to back (old first in odd pairs, new first in even
# ones): same seed, T_MAX env steps, tests and periodic checkpoints off. Prints one JSON line
# per run and a summary with the median env steps/s of each binary and their ratio.
# Defaults: 3 pairs, 100000 env steps, 5m_vs_6m:qmix 5m_vs_6m:aps, batch 32, 8 envs.
# LOOP_COMPARE_OLD_BIN=PATH uses an already built trainer of OLD_COMMIT instead of building it
# (the commit is then only the label of the summary).
set -euo pipefail
cd "$(dirname "$0")/.."
old=${1:?usage: bench/loop_compare.sh OLD_COMMIT [PAIRS] [T_MAX] [MAP:ALGO ...]}
pairs=${2:-3}
t_max=${3:-100000}
shift $(( $# < 3 ? $# : 3 ))
cases=("$@")
[ ${#cases[@]} -gt 0 ] || cases=(5m_vs_6m:qmix 5m_vs_6m:aps)
extra=(${LOOP_SET:-})   # e.g. LOOP_SET="--set batch_size=128"
target=${CARGO_TARGET_DIR:-$PWD/target}
work=$(mktemp -d)
if [ -n "${LOOP_COMPARE_OLD_BIN:-}" ]; then
  trap 'rm -rf "$work"' EXIT
  cp "$LOOP_COMPARE_OLD_BIN" "$work/trainer-old"
else
  tree=$work/old-tree
  git worktree add --detach "$tree" "$old" >&2
  trap 'git worktree remove --force "$tree" >/dev/null 2>&1 || true; rm -rf "$work"' EXIT
  old_target=${LOOP_COMPARE_OLD_TARGET:-$target/loop-compare-old}
  (cd "$tree" && CARGO_TARGET_DIR="$old_target" cargo build --release -p aps-trainer --bin trainer >&2)
  cp "$old_target/release/trainer" "$work/trainer-old"
fi
cargo build --release -p aps-trainer --bin trainer >&2
cp "$target/release/trainer" "$work/trainer-new"
echo "cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ //'), $(nproc) cores" >&2

one() { # binary label map algo pair
  local bin=$1 label=$2 map=$3 algo=$4 pair=$5 out
  out=$("$work/trainer-$bin" run --map "$map" --algo "$algo" --seed 3 --t-max "$t_max" \
        --set batch_size=32 --set test_interval=100000000 --set save_model_interval=0 \
        "${extra[@]}" --runs-dir "$work/runs" --no-progress 2>/dev/null)
  python3 - "$label" "$map" "$algo" "$pair" "$out" <<'PY'
import json, sys
label, m, a, p, out = sys.argv[1:]
s = json.loads(out[out.index("{"):])
print(json.dumps({"binary": label, "map": m, "algo": a, "pair": int(p), "t_env": s["t_env"],
                  "wall_s": s["wall_s"], "env_steps_per_s": s["t_env"] / s["wall_s"]}))
PY
}

results=$work/results.jsonl
for pair in $(seq 1 "$pairs"); do
  for c in "${cases[@]}"; do
    map=${c%%:*}; algo=${c##*:}
    if [ $((pair % 2)) -eq 1 ]; then order=(old new); else order=(new old); fi
    for b in "${order[@]}"; do one "$b" "$b" "$map" "$algo" "$pair" | tee -a "$results"; done
  done
done
python3 - "$results" "$old" <<'PY'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
out = {"old_commit": sys.argv[2], "cases": []}
for key in sorted({(r["map"], r["algo"]) for r in rows}):
    med = {b: statistics.median(r["env_steps_per_s"] for r in rows
                                if (r["map"], r["algo"]) == key and r["binary"] == b)
           for b in ("old", "new")}
    out["cases"].append({"map": key[0], "algo": key[1], "old_steps_per_s": round(med["old"], 1),
                         "new_steps_per_s": round(med["new"], 1),
                         "ratio_new_over_old": round(med["new"] / med["old"], 3)})
print(json.dumps(out, indent=2))
PY
