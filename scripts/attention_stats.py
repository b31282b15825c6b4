#!/usr/bin/env python3
"""How far the teacher's intention matrix e is from uniform attention over partners.

    python3 scripts/attention_stats.py att.jsonl [more.jsonl ...]

Input: the JSONL of `trainer eval --record-attention` (one step per line, `attention` = e,
n × n with a zero diagonal). Per file: steps, the mean normalised entropy of the rows over the
n − 1 partners (1.0 = uniform, 0 = one partner), the mean largest weight in a row (uniform:
1 / (n − 1)) and the share of rows whose largest weight exceeds twice the uniform one.
"""
import json
import math
import sys


def stats(path):
    rows = []
    for line in open(path):
        if line.strip():
            e = json.loads(line)["attention"]
            n = len(e)
            for i, row in enumerate(e):
                rows.append([w for j, w in enumerate(row) if j != i])
    n1 = len(rows[0])
    ent = [-sum(w * math.log(w) for w in r if w > 0) / math.log(n1) for r in rows]
    top = [max(r) for r in rows]
    return dict(file=path, rows=len(rows), partners=n1,
                mean_norm_entropy=sum(ent) / len(ent), mean_max_weight=sum(top) / len(top),
                uniform_weight=1 / n1, share_rows_max_over_2x_uniform=sum(t > 2 / n1 for t in top) / len(top))


if __name__ == "__main__":
    for p in sys.argv[1:]:
        print(json.dumps(stats(p)))
