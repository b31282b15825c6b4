#!/usr/bin/env python3
"""Whether two runs' `metrics.jsonl` are the same run, line by line.

    python3 scripts/compare_metrics.py A/metrics.jsonl B/metrics.jsonl [--ignore KEY ...]

Compares the files' lines in order as JSON objects and prints one JSON line: how many lines
each has, how many were compared, the keys that differ anywhere with their largest relative
difference, and the first line (by `t_env`) where a key outside `--ignore` differs. Exit 0 when
the files have the same lines and no key outside `--ignore` differs, else 1. Used to check that
a run replays on another machine or binary (docs/results.md, session 27).
"""

import json
import sys


def main(argv):
    if len(argv) < 2:
        sys.exit(__doc__)
    a_path, b_path, rest = argv[0], argv[1], argv[2:]
    ignore = set()
    while rest:
        if rest[0] != "--ignore" or len(rest) < 2:
            sys.exit(f"unknown arguments {rest}\n{__doc__}")
        ignore.add(rest[1])
        rest = rest[2:]
    with open(a_path) as f:
        a = [json.loads(line) for line in f if line.strip()]
    with open(b_path) as f:
        b = [json.loads(line) for line in f if line.strip()]
    worst, first = {}, None
    for x, y in zip(a, b):
        for key in sorted(set(x) | set(y)):
            u, v = x.get(key), y.get(key)
            if u == v:
                continue
            rel = (abs(u - v) / max(abs(u), abs(v))
                   if isinstance(u, (int, float)) and isinstance(v, (int, float)) else None)
            worst[key] = max(worst.get(key) or 0.0, rel) if rel is not None else None
            if key not in ignore and first is None:
                first = {"t_env": x.get("t_env"), "key": key, "a": u, "b": v}
    same = len(a) == len(b) and first is None
    print(json.dumps({"lines": [len(a), len(b)], "compared": min(len(a), len(b)),
                      "differing_keys": worst, "ignored": sorted(ignore),
                      "first_difference": first, "same_run": same}))
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
