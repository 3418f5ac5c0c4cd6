"""Throughput of ``safegen sweep``: runs per second, and its overhead per run against a bare run.

    python -m safegen.benchmarks.campaign_throughput [--runs N] [--duration S] [--model M]

Measures, for ``--runs`` runs of MODEL (default blf_cl_2dof) lasting ``--duration`` seconds of
simulated time each (default 10 s): a bare ``safegen run`` repeated N times in sequence (the baseline),
``safegen sweep`` with 1 and with 2 local workers, and ``safegen sweep`` on a 2-worker Dask
LocalCluster.  The overhead per run is the sweep's wall time per run with 1 worker over the bare run's,
minus one.  Run it on an otherwise idle machine: every number is wall-clock time.
"""
from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _bare(model: str, duration: float, runs: int, tmp: Path) -> float:
    t0 = time.perf_counter()
    for i in range(runs):
        subprocess.run([sys.executable, "-m", "safegen.cli", "run", model, "--set", f"duration={duration}",
                        "--set", f"kt={200 + i}", "--out", str(tmp / f"bare{i}")], check=True, capture_output=True)
    return time.perf_counter() - t0


def _sweep(model: str, duration: float, runs: int, out: Path, extra: list[str]) -> float:
    grid = ",".join(str(200 + i) for i in range(runs))
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "safegen.cli", "sweep", model, "--grid", f"kt={grid}", "--set",
                    f"duration={duration}", "--out", str(out), *extra], check=True, capture_output=True)
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m safegen.benchmarks.campaign_throughput",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="blf_cl_2dof")
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--duration", type=float, default=10.0)
    args = ap.parse_args(argv)
    from distributed import LocalCluster

    tmp = Path(tempfile.mkdtemp(prefix="sgbench-"))
    try:
        subprocess.run([sys.executable, "-m", "safegen.cli", "build", args.model], check=True, capture_output=True)
        bare = _bare(args.model, args.duration, args.runs, tmp)
        rows = [("bare `safegen run`, sequential", bare)]
        rows.append(("sweep, 1 local worker", _sweep(args.model, args.duration, args.runs, tmp / "w1", ["--workers", "1"])))
        rows.append(("sweep, 2 local workers", _sweep(args.model, args.duration, args.runs, tmp / "w2", ["--workers", "2"])))
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
            rows.append(("sweep, Dask LocalCluster (2 workers)",
                         _sweep(args.model, args.duration, args.runs, tmp / "dask", ["--scheduler", cluster.scheduler_address])))
        print(f"{args.runs} runs of {args.model}, {args.duration:g} s each")
        print(f"{'configuration':<40} {'wall [s]':>9} {'runs/s':>8}")
        for label, wall in rows:
            print(f"{label:<40} {wall:>9.2f} {args.runs / wall:>8.3f}")
        print(f"sweep overhead per run (1 worker vs bare): {100 * (rows[1][1] / bare - 1):+.1f} %")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
