"""A long fuzzing campaign over the catalogue: `safegen fuzz` on every model, one table at the end.

    python -m safegen.benchmarks.fuzz_campaign [--steps 100000] [--seed 1] [--models M ...]
                                               [--jobs 2] [--out runs/fuzz_campaign] [--fast-math]
                                               [--libfuzzer SECONDS]

Per model (sanitizer build; ``--fast-math``: -O3 -ffast-math, no sanitizers) it prints steps, episodes,
init trials, violating episodes, sanitizer reports, the distinct violations and the wall time, and writes
``OUT/campaign.json`` plus each model's reproducers and ``summary.json`` under ``OUT/MODEL/``.  ``--jobs``
models are fuzzed at a time (each driver is one process).  Exit status 1 if anything violated the
contract.

``--libfuzzer SECONDS`` additionally builds the driver's ``LLVMFuzzerTestOneInput`` entry
(``harness/sg_fuzz.c`` with ``-DSG_LIBFUZZER``) with clang's ``-fsanitize=fuzzer,address,undefined``
and runs libFuzzer for that long per model (coverage-guided: the input bytes drive the case generator);
skipped with a note when clang is not installed.  A crash leaves libFuzzer's ``crash-*`` input in
``OUT/MODEL/libfuzzer/``.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from .. import build, export, fuzz
from ..results import atomic_write


def libfuzzer(model, values, out: Path, seconds: float) -> dict:
    """Build the libFuzzer target of ``model`` with clang and run it for ``seconds``."""
    clang = shutil.which("clang")
    if clang is None:
        return {"status": "skipped (clang not installed)"}
    src = build.model_dir(model)
    d = out / "libfuzzer"
    d.mkdir(parents=True, exist_ok=True)
    exe = d / "fuzz_libfuzzer"
    units = [src / f"{model.name}_{u}.c" for u in
             ("controller", "controller_kernels", "plant", "plant_kernels", "scenario_kernels")]
    san = "-fsanitize=address,undefined"
    objs = []
    for u in units:               # the model's code instrumented for coverage, linked into the target below
        obj = d / (u.stem + ".o")
        proc = subprocess.run([clang, "-std=c99", "-g", "-O1", f"{san},fuzzer-no-link", "-fno-sanitize-recover=all",
                               f"-I{src}", "-c", str(u), "-o", str(obj)], capture_output=True, text=True)
        if proc.returncode != 0:
            return {"status": "build failed", "log": proc.stderr[-2000:]}
        objs.append(str(obj))
    proc = subprocess.run([clang, *fuzz.STRICT, "-g", "-O1", f"{san},fuzzer", "-fno-sanitize-recover=all",
                           "-DSG_LIBFUZZER", f"-I{src}", str(Path(export.HARNESS) / fuzz.DRIVER), *objs, "-lm", "-o",
                           str(exe)], capture_output=True, text=True)
    if proc.returncode != 0:
        return {"status": "build failed", "log": proc.stderr[-2000:]}
    pfile = d / "params.txt"
    build.write_params_file(pfile, model, values)
    t0 = time.perf_counter()
    run = subprocess.run([str(exe), f"-max_total_time={int(seconds)}", f"-artifact_prefix={d}/"], cwd=d,
                         capture_output=True, text=True, env=dict(os.environ, SG_FUZZ_PARAMS=str(pfile)))
    crashes = sorted(p.name for p in d.glob("crash-*"))
    return {"status": "crash" if crashes or run.returncode != 0 else "ok", "crashes": crashes,
            "seconds": round(time.perf_counter() - t0, 1), "log_tail": run.stderr[-1500:]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=100000, help="controller steps per model (default 100000)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--models", nargs="*", help="default: the whole catalogue")
    ap.add_argument("--jobs", type=int, default=2, help="models fuzzed at a time (default 2)")
    ap.add_argument("--out", default="runs/fuzz_campaign")
    ap.add_argument("--fast-math", action="store_true")
    ap.add_argument("--precision", choices=("double", "single"), default="double",
                    help="the controller's real type (single: generated and checked for staleness first)")
    ap.add_argument("--max-violations", type=int, default=50, help="stop a model after this many (default 50)")
    ap.add_argument("--libfuzzer", type=float, metavar="SECONDS", help="also run libFuzzer this long per model")
    args = ap.parse_args(argv)
    import safegen.models as catalogue

    names = args.models or catalogue.names()
    models = [catalogue.load(n) for n in names]
    out = Path(args.out)
    t0 = time.perf_counter()
    print(f"building {len(models)} fuzz drivers ...", file=sys.stderr, flush=True)
    root = None
    if args.precision != "double":
        from .. import export

        root = export.root_for(args.precision)
        for m in models:
            export.write(m, precision=args.precision)
    fuzz.build_drivers(models, fast_math=args.fast_math, root=root)
    print(f"  built in {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)

    def one(m):
        res = fuzz.fuzz(m, m.resolve(None, args.precision), steps=args.steps, seed=args.seed, out=out / m.name,
                        fast_math=args.fast_math, root=root, check_stale=False, max_violations=args.max_violations)
        print(res.summary_line(), file=sys.stderr, flush=True)
        return res

    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        results = list(pool.map(one, models))
    lf = {}
    if args.libfuzzer:
        for m in models:
            lf[m.name] = libfuzzer(m, m.resolve(), out / m.name, args.libfuzzer)

    head = f"{'model':<26} {'steps':>8} {'episodes':>8} {'inits':>7} {'viol.':>6} {'sanit.':>6} {'seconds':>8}  distinct"
    print(head)
    print("-" * len(head))
    for r in results:
        kinds = "; ".join(f"{v.signature} x{v.occurrences}" for v in r.distinct) or "-"
        print(f"{r.model:<26} {r.steps:>8} {r.episodes:>8} {r.init_trials:>7} {r.violations:>6} "
              f"{r.sanitizer_reports:>6} {r.seconds:>8.1f}  {kinds}")
    print(f"total: {sum(r.steps for r in results)} steps, {sum(r.violations for r in results)} violations in "
          f"{sum(1 for r in results if r.violations)} of {len(results)} models, {time.perf_counter() - t0:.0f} s wall"
          f" ({'-O3 -ffast-math' if args.fast_math else 'ASan + UBSan -O1'}, {args.precision} precision, seed {args.seed})")
    for name, info in lf.items():
        print(f"libFuzzer {name}: {info['status']}{' ' + ', '.join(info['crashes']) if info.get('crashes') else ''}")
    atomic_write(out / "campaign.json", json.dumps({"seed": args.seed, "steps": args.steps, "fast_math": args.fast_math,
                                                    "precision": args.precision,
                                                    "models": [r.as_dict() for r in results], "libfuzzer": lf},
                                                   indent=2) + "\n")
    return 1 if any(r.violations for r in results) or any(i.get("status") == "crash" for i in lf.values()) else 0


if __name__ == "__main__":
    sys.exit(main())
