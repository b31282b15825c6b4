#!/usr/bin/env python3
"""Instruction profile of the firmware under QEMU: executed instructions per function.

    firmware/run-qemu.sh int8          # builds the ELF (and checks it)
    python3 firmware/profile-qemu.py [--elf PATH] [--decisions 45] [--top 15]

Runs the ELF once more with `-d in_asm,exec,nochain` (every translated block's instructions,
every block execution), weights each block by its instruction count, and sums per symbol; the
hottest blocks are listed with how often they ran per decision. No QEMU plugins needed.
"""

import argparse
import collections
import re
import subprocess
import tempfile
from pathlib import Path


def main():
    here = Path(__file__).resolve().parent
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    # The ELF run-qemu.sh built last: `release` (f32) or `release-size` (the integer variants).
    built = [here / f"target/thumbv7em-none-eabihf/{prof}/aps-firmware-demo" for prof in ("release", "release-size")]
    newest = max((e for e in built if e.exists()), key=lambda e: e.stat().st_mtime, default=built[0])
    p.add_argument("--elf", default=str(newest))
    p.add_argument("--decisions", type=int, default=45)
    p.add_argument("--top", type=int, default=15)
    a = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "qemu.log"
        subprocess.run(["qemu-system-arm", "-machine", "mps2-an386", "-cpu", "cortex-m4", "-nographic",
                        "-icount", "shift=5", "-semihosting-config", "enable=on,target=native",
                        "-kernel", a.elf, "-d", "in_asm,exec,nochain", "-D", str(log)],
                       stdout=subprocess.DEVNULL, timeout=600, check=False)
        size, runs, sym = {}, collections.Counter(), {}
        block, name = None, "?"
        with open(log) as f:
            for line in f:
                if line.startswith("IN:"):
                    name, block = line[3:].strip(), None
                    continue
                m = re.match(r"^0x([0-9a-f]{8}):", line)
                if m:
                    pc = int(m.group(1), 16)
                    if block is None:
                        block, sym[pc], size[pc] = pc, name, 0
                    size[block] += 1
                    continue
                if line.startswith("Trace"):
                    block = None
                    m = re.search(r"\[[0-9a-f]+/([0-9a-f]+)/", line)
                    runs[int(m.group(1), 16)] += 1
    per_sym = collections.Counter()
    for pc, n in runs.items():
        per_sym[sym.get(pc, "?")] += n * size.get(pc, 0)
    total = sum(per_sym.values())
    print(f"{total} instructions executed ({total / a.decisions:.0f} per decision incl. the harness)")
    for s, n in per_sym.most_common(a.top):
        print(f"{n / a.decisions:10.0f}/decision {100 * n / total:5.1f}%  {s[:100]}")
    print("hottest blocks (start, instructions, runs per decision, symbol):")
    blocks = sorted(runs, key=lambda pc: -runs[pc] * size.get(pc, 0))[: a.top]
    for pc in blocks:
        print(f"  {pc:08x} {size.get(pc, 0):4d} {runs[pc] / a.decisions:9.1f}  {sym.get(pc, '?')[:80]}")


if __name__ == "__main__":
    main()
