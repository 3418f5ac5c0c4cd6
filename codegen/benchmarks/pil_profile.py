"""Where a controller step's instructions go on the emulated Cortex-M: instructions per function, per step.

    python -m safegen.benchmarks.pil_profile MODEL [--target cortex-m7] [--set duration=0.03] [--steps K ...]

A short PIL run (``safegen pil``, :func:`safegen.pil.run_pil`) with the firmware built with line
information (the same code, ``-g``) and QEMU logging every translated block and every execution of one
(``-d in_asm,exec,nochain``).  Each executed instruction is attributed, through ``addr2line -i`` (which
resolves inlined functions), to the function the step function called it from -- e.g. the Woodbury solve,
a regressor kernel, ``memcpy`` -- or to the step function's own lines; a step's window runs from the
entry of ``MODEL_step`` to the first instruction of the firmware's own code (pil_main, the port).  Prints
one Markdown row per selected step (default: the first one, the median and the worst step of the run as
``safegen pil`` counts them) and its total, which agrees with ``safegen pil``'s count of that step to a
few hundred instructions (its resolution is one SysTick tick, 40 instructions, and the window differs by
the call and the timer reads).  The log grows by about 20 bytes per executed block: keep runs short.
"""
from __future__ import annotations

import argparse
import collections
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from .. import pil, targets
from ..errors import SafegenError
from ..params import parse_assignments

DEFAULT_SETS = ("duration=0.03",)
_INSN = re.compile(r"0x([0-9a-f]{8}):")
_EXEC = re.compile(r"Trace \d+: 0x[0-9a-f]+ \[[0-9a-f]+/([0-9a-f]+)/")


def read_log(path: Path) -> tuple[dict[int, list[int]], list[int]]:
    """(translated blocks: first pc -> the pcs of its instructions, the executed blocks' first pcs in order)."""
    blocks, order, cur = {}, [], None
    with open(path, errors="replace") as f:
        for line in f:
            if line.startswith("IN:"):
                cur = []
                continue
            if cur is not None:
                m = _INSN.match(line)
                if m:
                    cur.append(int(m.group(1), 16))
                    continue
                if not line.strip():
                    if cur:
                        blocks.setdefault(cur[0], cur)
                    cur = None
                    continue
            m = _EXEC.search(line)
            if m:
                order.append(int(m.group(1), 16))
    if cur:
        blocks.setdefault(cur[0], cur)
    return blocks, order


def inline_chains(elf: Path, pcs, addr2line: str) -> dict[int, list[tuple[str, str]]]:
    """pc -> [(function, file:line), ...] innermost first (``addr2line -f -i``)."""
    pcs = sorted(pcs)
    chains: dict[int, list[tuple[str, str]]] = {}
    for k in range(0, len(pcs), 4000):      # bounded command lines
        out = subprocess.run([addr2line, "-e", str(elf), "-f", "-i", "-a", *(hex(p) for p in pcs[k:k + 4000])],
                             capture_output=True, text=True, check=True).stdout.splitlines()
        i, cur = 0, None
        while i < len(out):
            if out[i].startswith("0x"):
                cur = int(out[i], 16)
                chains[cur] = []
                i += 1
            elif cur is not None and i + 1 < len(out):
                chains[cur].append((out[i], out[i + 1].split(" ")[0].rsplit("/", 1)[-1]))
                i += 2
            else:
                i += 1
    return chains


def per_step(blocks, order, chains, model_name: str, step_pc: int) -> list[collections.Counter]:
    """Instructions per step, by the function ``MODEL_step`` called (``"step"``: its own lines)."""
    def label(pc):
        chain = chains.get(pc) or [("?", "?")]
        if chain[0][1].startswith("pil_"):
            return None                          # the firmware's own code: the step has returned
        names = [c[0] for c in chain]
        k = next((j for j, n in enumerate(names) if n == f"{model_name}_step"), None)
        if k is None:
            return names[0]                      # a library function or a non-inlined callee
        return names[k - 1] if k > 0 else "step"

    labels: dict[int, str | None] = {}
    steps, acc = [], None
    for first in order:
        if first == step_pc:
            acc = collections.Counter()
            steps.append(acc)
        if acc is None:
            continue
        for pc in blocks.get(first, [first]):
            lab = labels[pc] if pc in labels else labels.setdefault(pc, label(pc))
            if lab is None:
                acc = None
                break
            acc[lab] += 1
    return steps


def profile(name: str, target: str, sets) -> tuple[list[collections.Counter], np.ndarray]:
    """(per-step counters of the profile, ``safegen pil``'s instructions per step of the same run)."""
    import safegen.models as catalogue

    m = catalogue.load(name)
    values = m.resolve(parse_assignments(list(sets)))
    elf, _ = pil.build_firmware(m, target, debug=True)
    t = targets.get(target)
    with tempfile.TemporaryDirectory(prefix="sg-prof-") as tmp:
        log = Path(tmp) / "exec.log"
        res = pil.run_pil(m, values, target, out_dir=Path(tmp) / "run", debug=True,
                          qemu_args=("-d", "in_asm,exec,nochain", "-D", str(log)))
        blocks, order = read_log(log)
    syms = subprocess.run([t.tool("nm"), str(elf)], capture_output=True, text=True, check=True).stdout
    step_pc = next(int(line.split()[0], 16) & ~1 for line in syms.splitlines() if line.endswith(f" {name}_step"))
    chains = inline_chains(elf, {pc for first in set(order) for pc in blocks.get(first, [first])},
                           t.tool("addr2line"))
    counted = np.asarray(res.extra["pil_steps"]["instructions"], dtype=np.int64)
    return per_step(blocks, order, chains, name, step_pc), counted


def table(name: str, target: str, sets, steps=None, top: int = 8) -> list[str]:
    prof, counted = profile(name, target, sets)
    n = min(len(prof), len(counted))
    if steps is None:
        order = np.argsort(counted[:n], kind="stable")
        steps = sorted({0, int(order[n // 2]), int(order[-1])})
    rows = []
    for k in steps:
        c = prof[k]
        parts = ", ".join(f"{f} {v}" for f, v in c.most_common(top))
        rows.append(f"| {k} | {counted[k]} | {sum(c.values())} | {parts} |")
    return [f"`python -m safegen.benchmarks.pil_profile {name} --target {target} "
            f"{' '.join('--set ' + s for s in sets)}`:", "",
            "| step | safegen pil instr | profiled instr | largest parts (instructions) |",
            "|---|---|---|---|", *rows]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model")
    ap.add_argument("--target", choices=sorted(pil.MACHINES), default="cortex-m7")
    ap.add_argument("--set", action="append", default=None, metavar="NAME=VALUE")
    ap.add_argument("--steps", type=int, nargs="*", default=None, help="steps to show (default: first, median, worst)")
    ap.add_argument("--top", type=int, default=8, help="functions per step")
    args = ap.parse_args(argv)
    try:
        print("\n".join(table(args.model, args.target, args.set or list(DEFAULT_SETS), args.steps, args.top)))
    except SafegenError as exc:
        print(f"pil_profile: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
