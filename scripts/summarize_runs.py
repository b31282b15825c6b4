#!/usr/bin/env python3
"""Summarise trainer run directories: test win rate at checkpoints of t_env, first t_env reaching
a win-rate threshold, and the medians over seeds.

    python3 scripts/summarize_runs.py runs/3m__qmix__seed*__* [--threshold 0.9] [--at 100000 200000 300000] [--markdown]

Each line also gives the test return at the same points, the run's largest training
`q_taken_mean` and `loss_td` (a Q divergence shows as both growing far beyond the return scale)
and the wall-clock from `log.txt`. `--markdown` prints the same as table rows, with a median
row per (map, algorithm) group, for docs/results.md.
"""
import re
import argparse
import json
import statistics
from pathlib import Path


def load(run):
    return [json.loads(l) for l in (Path(run) / "metrics.jsonl").read_text().splitlines() if l]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--threshold", type=float, default=0.9)
    ap.add_argument("--at", type=int, nargs="*", default=[100_000, 200_000, 300_000])
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args()
    rows = []
    for run in args.runs:
        m = [r for r in load(run) if "test_battle_won_mean" in r]
        first = next((r["t_env"] for r in m if r["test_battle_won_mean"] >= args.threshold), None)
        at, ret = {}, {}
        for t in args.at:
            before = [r for r in m if r["t_env"] <= t]
            at[t] = before[-1]["test_battle_won_mean"] if before else None
            ret[t] = before[-1]["test_return_mean"] if before else None
        train = [r for r in load(run) if r.get("q_taken_mean") is not None and r.get("loss_td") is not None]
        log = (Path(run) / "log.txt").read_text() if (Path(run) / "log.txt").exists() else ""
        wall = re.findall(r"finished at t_env \d+ in ([0-9.]+) s", log)
        rows.append(dict(run=Path(run).name, first=first, best=max(r["test_battle_won_mean"] for r in m),
                         final=m[-1]["test_battle_won_mean"], final_t=m[-1]["t_env"],
                         final_return=m[-1]["test_return_mean"], at=at, ret=ret,
                         q_max=max((r["q_taken_mean"] for r in train), default=float("nan")),
                         loss_max=max((r["loss_td"] for r in train), default=float("nan")),
                         wall=float(wall[-1]) if wall else None))
    if args.markdown:
        print_markdown(rows, args.at)
        return
    for r in rows:
        ats = " ".join(f"{t // 1000}k:{v:.2f}" if v is not None else f"{t // 1000}k:-" for t, v in r["at"].items())
        print(f"{r['run']}: test win {ats} | final {r['final']:.2f} @ {r['final_t']} (return {r['final_return']:.3f})"
              f" | best {r['best']:.2f} | first >= {args.threshold}: {r['first']}")
        rets = " ".join(f"{t // 1000}k:{v:.2f}" if v is not None else f"{t // 1000}k:-" for t, v in r["ret"].items())
        wall = f"{r['wall']:.0f} s" if r["wall"] is not None else "unfinished"
        print(f"    test return {rets} | max q_taken_mean {r['q_max']:.2f} | max loss_td {r['loss_max']:.3g} | wall {wall}")
    if len(rows) > 1:
        med = {t: statistics.median([r["at"][t] for r in rows if r["at"][t] is not None]) for t in args.at}
        print("median test win:", " ".join(f"{t // 1000}k:{v:.2f}" for t, v in med.items()),
              "| median final:", statistics.median(r["final"] for r in rows))


def fmt(v, digits=2):
    return "-" if v is None else f"{v:.{digits}f}"


def print_markdown(rows, ats):
    cols = " / ".join(f"{t // 1000}k" if t < 1_000_000 else f"{t // 1_000_000}M" for t in ats)
    print(f"| run | test win {cols} | test return {cols} | max `q_taken_mean` / `loss_td` | wall |")
    print("|---|---|---|---|---|")
    groups = {}
    for r in rows:
        name = r["run"].split("__")
        label = f"{name[0]} {name[1]} {name[2].replace('seed', 'seed ')}"
        groups.setdefault((name[0], name[1]), []).append(r)
        wins = " / ".join(fmt(r["at"][t]) for t in ats)
        rets = " / ".join(fmt(r["ret"][t]) for t in ats)
        wall = f"{r['wall']:.0f} s" if r["wall"] is not None else "unfinished"
        print(f"| {label} | {wins} | {rets} | {r['q_max']:.2f} / {r['loss_max']:.3g} | {wall} |")
    for (m, algo), rs in groups.items():
        if len(rs) < 2:
            continue
        med = lambda key, t: statistics.median([r[key][t] for r in rs if r[key][t] is not None])
        wins = " / ".join(fmt(med("at", t)) for t in ats)
        rets = " / ".join(fmt(med("ret", t)) for t in ats)
        walls = [r["wall"] for r in rs if r["wall"] is not None]
        wall = f"{statistics.median(walls):.0f} s" if walls else "-"
        print(f"| **{m} {algo} median ({len(rs)})** | **{wins}** | {rets} | | {wall} |")


if __name__ == "__main__":
    main()
