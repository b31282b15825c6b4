#!/usr/bin/env python3
"""Per-run summary of the 5m_vs_6m recipe screen (session 26): final evaluation (256 greedy
episodes), the 32-episode test nearest 1M (return, win), the test-win AUC, the first test won
>= 0.5, the largest q_taken_mean, and each arm's median final win.
    python3 docs/results/comparison/recipes_5m_vs_6m/summarise.py docs/results/comparison/recipes_5m_vs_6m"""
import json, pathlib, statistics, sys
from collections import defaultdict

root = pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else "runs/sweeps/recipes_5m_vs_6m")
arms = defaultdict(list)
ret_1m = defaultdict(list)
print("| run | final win | final return | test return at 1M | test win at 1M | test-win AUC | first test win >= 0.5 | max q_taken_mean |")
print("|---|---|---|---|---|---|---|---|")
for run in sorted(p for p in root.iterdir() if (p / "done.json").exists()):
    tests, final, qmax = [], None, float("-inf")
    for line in open(run / "metrics.jsonl"):
        d = json.loads(line)
        if "test_battle_won_mean" in d:
            tests.append((d["t_env"], d["test_battle_won_mean"], d["test_return_mean"]))
        if "final_test_battle_won_mean" in d:
            final = (d["final_test_battle_won_mean"], d["final_test_return_mean"])
        if "q_taken_mean" in d:
            qmax = max(qmax, d["q_taken_mean"])
    at_1m = min(tests, key=lambda t: abs(t[0] - 1_000_000))
    auc = statistics.fmean(w for _, w, _ in tests)
    first = next((t for t, w, _ in tests if w >= 0.5), None)
    _, algo, arm, seed = run.name.split("__")
    arms[f"{algo}/{arm}"].append(final[0])
    ret_1m[f"{algo}/{arm}"].append(at_1m[2])
    first_s = f"{first / 1e6:.2f}M" if first else "-"
    print(f"| {algo}/{arm} {seed} | {final[0]:.3f} | {final[1]:.3f} | {at_1m[2]:.3f} | {at_1m[1]:.3f} | {auc:.3f} | {first_s} | {qmax:.2f} |")
print()
print("| arm | runs | median final win | median test return at 1M |")
print("|---|---|---|---|")
for arm, wins in sorted(arms.items()):
    print(f"| {arm} | {len(wins)} | {statistics.median(wins):.3f} | {statistics.median(ret_1m[arm]):.3f} |")
