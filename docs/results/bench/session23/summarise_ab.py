#!/usr/bin/env python3
"""Medians of ab_live.txt (interleaved old/new `trainer bench --loop` rounds): env steps/s and
learner ms per update per map, algo and binary, the new/old ratios and APS/QMIX."""
import statistics as st
import sys
from collections import defaultdict

rows = defaultdict(list)
for line in open(sys.argv[1] if len(sys.argv) > 1 else "ab_live.txt"):
    p = line.split()
    if len(p) != 7 or not p[0].isdigit():
        continue
    _, m, b, a, sps, ms, pad = p
    rows[(m, a, b)].append((float(sps), float(ms), float(pad)))
maps = sorted({k[0] for k in rows}, key=lambda m: list(rows).index(next(k for k in rows if k[0] == m)))
print("| map | algo | env steps/s old → new | ratio | learner ms/update old → new | padded share (new) |")
print("|---|---|---|---|---|---|")
for m in maps:
    for a in ("qmix", "aps"):
        o, n = rows[(m, a, "old")], rows[(m, a, "new")]
        if not o or not n:
            continue
        so, sn = st.median(x[0] for x in o), st.median(x[0] for x in n)
        mo, mn = st.median(x[1] for x in o), st.median(x[1] for x in n)
        pad = st.median(x[2] for x in n)
        print(f"| {m} | {a} | {so:.0f} → {sn:.0f} | {sn / so:.2f}× | {mo:.1f} → {mn:.1f} | {pad:.2f} |")
for m in maps:
    for b in ("old", "new"):
        q, p = rows[(m, "qmix", b)], rows[(m, "aps", b)]
        if q and p:
            ratio = st.median(x[0] for x in q) / st.median(x[0] for x in p)
            print(f"{m} {b}: APS/QMIX wall per env step {ratio:.2f}")
