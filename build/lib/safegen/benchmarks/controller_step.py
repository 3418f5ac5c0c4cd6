"""Controller-step scaling of the chapter-2 controller (the controller column of the scaling table in docs/rigid-body.md).

    python -m safegen.benchmarks.controller_step [--out runs/benchmarks] [--duration 10] [--repeat 3]
        [--only NAME[,NAME]] [--stack-evals K[,K...]]

For the catalogue's blf_cl_2dof (2 DoF), blf_cl_3dof (3), blf_cl_ur5 (6), blf_cl_panda (7) and an
ad-hoc 12-DoF synthetic chain (``_cbench.synthetic_chain``, same scenario recipe as the UR5/Panda
models): symbolic build time, generated C size, compile time (gcc -O2, the generated Makefile), and
the C controller step time from the harness: median, p99 and the worst step estimated as the maximum
over steps of the per-step minimum over ``--repeat`` identical runs (removes preemption noise; an
estimate on this machine, not a certified bound).  History-stack work included.
"""
from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np

from .. import build, export
from ._cbench import synthetic_chain


def _models(only=None):
    import safegen.models as catalogue
    from safegen.models.blf_cl_robots import chapter2_model

    out = []
    for name in ("blf_cl_2dof", "blf_cl_3dof", "blf_cl_ur5", "blf_cl_panda"):
        if only is not None and name not in only:
            continue
        t0 = time.perf_counter()
        m = catalogue.load(name)
        out.append((m, time.perf_counter() - t0))
    if only is not None and "bench_chain12" not in only:
        return out
    n = 12
    t0 = time.perf_counter()
    m = chapter2_model("bench_chain12", "chain12", q_mid=np.zeros(n), amp=np.full(n, 0.3),
                       omega=0.5 + 0.07 * np.arange(n), duration=10.0, pin_model=synthetic_chain(n))
    out.append((m, time.perf_counter() - t0))
    return out


def measure(model, root: Path, duration: float, repeat: int, decl_s: float, stack_evals: int | None = None) -> dict:
    t0 = time.perf_counter()
    files = export.generate(model)
    gen_s = time.perf_counter() - t0
    export.write(model, root)
    d = root / model.name
    shutil.rmtree(d / "build", ignore_errors=True)  # time a clean compile
    t0 = time.perf_counter()
    build.make(model, "all", root)
    compile_s = time.perf_counter() - t0
    over = {"duration": min(duration, float(model.param_set["duration"].default))}
    if stack_evals is not None:
        over["stack_evals"] = stack_evals
    values = model.resolve(over)
    runs = []
    for r in range(repeat):
        tf = d / "build" / f"times{r}.bin"
        res = build.run_c(model, values, out_dir=d / "build" / f"run{r}", times_file=tf, root=root)
        runs.append(res.step_time_ns)
    n = min(len(t) for t in runs)
    per = np.min(np.stack([t[:n] for t in runs]), axis=0)
    size = sum(len(t.encode()) for fn, t in files.items() if fn.endswith(".c"))
    return {"model": model.name, "n": model.controller.n, "m": model.controller.m, "P": int(values["P"][0]),
            "stack_evals": int(values["stack_evals"][0]),
            "symbolic_s": round(decl_s + gen_s, 3), "c_kib": round(size / 1024, 1), "compile_s": round(compile_s, 1),
            "median_us": round(float(np.median(runs[0])) / 1e3, 1), "p99_us": round(float(np.percentile(runs[0], 99)) / 1e3, 1),
            "worst_us": round(float(per.max()) / 1e3, 1), "steps": int(n), "status": res.status}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m safegen.benchmarks.controller_step", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="runs/benchmarks")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run (default 10)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--only", help="comma-separated model names (default: all five)")
    ap.add_argument("--stack-evals", help="comma-separated stack_evals values to time (default: each model's own)")
    args = ap.parse_args(argv)
    only = set(args.only.split(",")) if args.only else None
    evals = [int(k) for k in args.stack_evals.split(",")] if args.stack_evals else [None]
    out = Path(args.out)
    root = out / "controller_gen"
    rows = []
    for model, decl_s in _models(only):
        for k in evals:
            print(f"{model.name}: generating, compiling, timing{'' if k is None else f' (stack_evals {k})'} ...",
                  flush=True)
            rows.append(measure(model, root, args.duration, args.repeat, decl_s, k))
            print(f"  {rows[-1]}", flush=True)
    lines = ["| model | n | theta | P | stack_evals | symbolic build s | generated C KiB | gcc -O2 s | step median us | "
             "p99 us | worst us (min of repeats) |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['model']} | {r['n']} | {r['m']} | {r['P']} | {r['stack_evals']} | {r['symbolic_s']} | "
                     f"{r['c_kib']} | {r['compile_s']} | {r['median_us']} | {r['p99_us']} | {r['worst_us']} |")
    out.mkdir(parents=True, exist_ok=True)
    (out / "controller_step.md").write_text("\n".join(lines) + "\n")
    (out / "controller_step.json").write_text(json.dumps(rows, indent=2) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
