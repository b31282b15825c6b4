#!/bin/bash
# 3m QMIX 300k, seeds 0-2, old (88f1f4f) and new binaries; md5 of metrics without timing keys
for s in 0 1 2; do for b in trainer_88f trainer_fastact; do
  d=/tmp/lc/$b/seed$s; rm -rf $d; mkdir -p $d
  /tmp/$b run --map 3m --algo qmix --seed $s --t-max 300000 --runs-dir $d --no-progress > $d.log 2>&1
  f=$(ls -d $d/*/ | head -1)metrics.jsonl
  python3 - "$f" $b $s <<'PY'
import json,sys,hashlib
out=[];fin=None
for l in open(sys.argv[1]):
    d=json.loads(l)
    if 'final_test_battle_won_mean' in d: fin=d['final_test_battle_won_mean']
    for k in list(d):
        if any(x in k for x in ('time','wall','per_s','_ms','_s"')) or k.endswith('_s'): d.pop(k)
    out.append(json.dumps(d,sort_keys=True))
print(sys.argv[2], 'seed', sys.argv[3], hashlib.md5('\n'.join(out).encode()).hexdigest(), len(out), 'final', fin, flush=True)
PY
done; done
