"""Medians of ab_cpu.sh's output: per case, the median wall and CPU seconds of each binary and
new/old speed ratios (old time / new time).  python3 summarise_cpu.py ab_cpu_X.txt"""
import statistics as st, sys, collections
runs = collections.defaultdict(lambda: collections.defaultdict(list))
for line in open(sys.argv[1]):
    if line.startswith("#") or len(line.split()) != 5:
        continue
    p, case, b, wall, cpu = line.split()
    runs[case][b].append((float(wall), float(cpu)))
print("| case | pairs | old wall | new wall | speed-up (wall) | old CPU | new CPU | speed-up (CPU) |")
print("|---|---|---|---|---|---|---|---|")
for case, by in runs.items():
    med = {b: (st.median(w for w, _ in v), st.median(c for _, c in v)) for b, v in by.items()}
    (ow, oc), (nw, nc) = med["old"], med["new"]
    print(f"| {case} | {len(by['new'])} | {ow:.2f} | {nw:.2f} | {ow/nw:.3f}× | {oc:.2f} | {nc:.2f} | {oc/nc:.3f}× |")
