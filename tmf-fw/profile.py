#!/usr/bin/env python3
"""Instructions per source function of one firmware run, from qemu's execution trace.

Reads qemu's `-d in_asm,exec,nochain` log on stdin (every translated block's instructions once,
then one `Trace` line per executed block) and attributes each executed instruction to the
innermost frame of its inline chain that lies in this repository (`llvm-addr2line -i`), named
`file::function` by the enclosing `fn` in the source. Prints the total and the top functions.

    profile.py ELF [TOP] < qemu.log        (tmf-fw/profile.sh runs it)
"""
import bisect
import collections
import os
import re
import subprocess
import sys

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))


def enclosing_fn(path, line, cache={}):
    if path not in cache:
        fns = []
        try:
            for i, text in enumerate(open(path), 1):
                m = re.match(r"\s*(pub(\([^)]*\))? )?(const )?fn (\w+)", text)
                if m:
                    fns.append((i, m.group(4)))
        except OSError:
            pass
        cache[path] = fns
    fns = cache[path]
    i = bisect.bisect_right([f[0] for f in fns], line) - 1
    return fns[i][1] if i >= 0 else "?"


def main():
    elf, top = sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 30
    blocks, runs = {}, collections.Counter()
    first = None
    trace = re.compile(r"Trace \d+: 0x[0-9a-f]+ \[[0-9a-f]+/([0-9a-f]+)/")
    for line in sys.stdin:
        if line.startswith("IN:"):
            first = None
        elif line.startswith("0x") and ":" in line[:12]:
            pc = int(line[:10], 16)
            if first is None:
                first = pc
                blocks[first] = []
            blocks[first].append(pc)
        else:
            m = trace.match(line)
            if m:
                runs[int(m.group(1), 16)] += 1
    addrs = sorted({a for pc in runs for a in blocks.get(pc, [])})
    out = subprocess.run(["llvm-addr2line", "-a", "-i", "-e", elf], input="\n".join(map(hex, addrs)) + "\n",
                         capture_output=True, text=True, check=True).stdout
    chains = re.split(r"^0x[0-9a-f]+$", out, flags=re.M)[1:]
    where = {}
    for a, chain in zip(addrs, chains):
        frames = [f.split(" (discriminator")[0] for f in chain.strip().splitlines() if f.strip()]
        own = next((f for f in frames if f.startswith(ROOT)), frames[0] if frames else "?:0")
        path, _, line = own.rpartition(":")
        if path.startswith(ROOT) and line.isdigit():
            where[a] = f"{os.path.relpath(path, ROOT)}::{enclosing_fn(path, int(line))}"
        else:
            where[a] = os.path.basename(path) or "?"
    per_fn, total = collections.Counter(), 0
    for pc, n in runs.items():
        for a in blocks.get(pc, []):
            per_fn[where[a]] += n
            total += n
    print(f"{total:>14,}  instructions in all (boot, blob check, inference, harness)")
    for name, n in per_fn.most_common(top):
        print(f"{n:>14,}  {100 * n / total:5.1f} %  {name}")


if __name__ == "__main__":
    main()
