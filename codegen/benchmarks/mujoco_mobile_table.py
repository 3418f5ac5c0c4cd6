"""The chapter-4 mobile robot on MuJoCo, seed by seed, next to the C harness: a Markdown page.

    python -m safegen.benchmarks.mujoco_mobile_table [--seeds 1-10] [--jobs 2] [--log FILE] [--out FILE]
                                                     [--mismatch realistic] [--set NAME=VALUE ...] [MODEL ...]

Per run one ``safegen run MODEL --set seed=K`` on each of two plants: the compiled C harness on the
declared plant with the built-in lidar (``lidar.sensor_function``), and the generated C controller on
MuJoCo (``--plant mujoco``, no mismatch) whose lidar is MuJoCo's ray casting with the scenario's noise
(``plants.mujoco_planar``); with ``--mismatch PRESET`` also on MuJoCo with that mismatch preset.  The
seeded models (a ``seed`` parameter: the obstacle field and the sensor noise) run every seed of
``--seeds``; the others (``cbf_reach_avoid``) their default scenario once.

Each row: status, the built-in collision monitor (``collisions``, ``min_barrier``: the scene's signed
distance on every sub-step of the run's own trajectory), on MuJoCo also MuJoCo's own distance monitor
(``mj_collisions``, ``mj_min_distance``: ``mj_geomDistance`` on every sub-step), goal reached, time to
goal and the run's wall time.  ``--log`` keeps one JSON line per finished run and skips the runs it
already holds, so an interrupted benchmark resumes where it stopped; the page is written from the log.
The page is this script's output, never edited.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from ..errors import SafegenError
from ..params import parse_assignments
from .mujoco_table import write_page

#: the models of the page by default
MODELS = ("ilcbf_outdoor", "ilcbf_maze", "cbf_reach_avoid")
#: the scenario of a model's acceptance where it is not the default one: the maze runs 400 s (three of the
#: ten noise seeds reach the goal after the default 200 s, [chapter4.md](docs/chapter4.md)); ``--set``
#: comes after these
MODEL_SETS = {"ilcbf_maze": ("duration=400",)}
#: (label, extra ``safegen run`` arguments) of the two plants of every seed
PLANTS = (("C harness", ()), ("MuJoCo", ("--plant", "mujoco")))


def plants_of(mismatch: str | None) -> tuple:
    """:data:`PLANTS`, plus MuJoCo with the named mismatch preset (``--mismatch``)."""
    from ..plants.mujoco_planar import PRESETS

    if mismatch is None:
        return PLANTS
    if mismatch not in PRESETS:
        raise SafegenError(f"--mismatch {mismatch}: expected one of {', '.join(PRESETS)}")
    return PLANTS + ((f"MuJoCo, {mismatch} mismatch", ("--plant", "mujoco", "--mismatch", mismatch)),)
#: the summary metrics a row shows (``None``: not measured on that plant)
FIELDS = ("collisions", "min_barrier", "mj_collisions", "mj_min_distance", "goal_reached", "time_to_goal")


def parse_seeds(text: str) -> list[int]:
    """``"1-10"``, ``"3"`` or ``"1,4,7-9"`` -> the list of seeds."""
    out: list[int] = []
    try:
        for part in text.split(","):
            lo, _, hi = part.partition("-")
            out += list(range(int(lo), int(hi or lo) + 1))
    except ValueError:
        raise SafegenError(f"--seeds {text}: expected e.g. 1-10 or 1,4,7-9") from None
    if not out or min(out) < 1:
        raise SafegenError(f"--seeds {text}: expected seeds >= 1")
    return out


def is_seeded(model) -> bool:
    return "seed" in model.param_set and model.mujoco is not None and model.sensor is not None


def command(name: str, seed: int | None, plant_args, sets: list[str], out: str) -> list[str]:
    cmd = ["safegen", "run", name, *plant_args]
    if seed is not None:
        cmd += ["--set", f"seed={seed}"]
    for s in sets:
        cmd += ["--set", s]
    return cmd + ["--out", out, "--json"]


def run_one(name: str, seed: int | None, label: str, plant_args, sets: list[str]) -> dict:
    """One ``safegen run`` in a subprocess: the record of the log."""
    with tempfile.TemporaryDirectory(prefix="sg-mjmobile-") as tmp:
        cmd = command(name, seed, plant_args, sets, tmp)
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "safegen.cli", *cmd[1:]], capture_output=True, text=True)
        wall = time.perf_counter() - t0
        summ = Path(tmp) / "summary.json"
        if not summ.exists():
            raise SafegenError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr.strip()[-400:]}")
        s = json.loads(summ.read_text())
    met = s["metrics"]
    return {"model": name, "seed": seed, "plant": label, "status": s["status"], "steps": s["steps"],
            **{k: met.get(k) for k in FIELDS}, "wall_s": round(wall, 2),
            "sets": list(sets), "command": " ".join(c for c in cmd if c not in ("--out", tmp, "--json"))}


def sets_of(name: str, sets: list[str]) -> list[str]:
    """The ``--set`` assignments of ``name``'s runs: :data:`MODEL_SETS`, then the command line's."""
    return [*MODEL_SETS.get(name, ()), *sets]


def key(rec: dict) -> tuple:
    """A run of the log: model, seed, plant and its assignments (a run of another scenario is another run)."""
    return rec["model"], rec["seed"], rec["plant"], tuple(rec.get("sets", ()))


def read_log(path: Path | None) -> list[dict]:
    if path is None or not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def page(names, seeds, records: list[dict], cmd: str, total_wall: float | None, jobs: int,
         plant_runs=PLANTS, sets: list[str] = ()) -> list[str]:
    import safegen.models as catalogue
    from ..report import value_text as cell

    by = {key(r): r for r in records}
    lines = ["# The mobile robot on MuJoCo", "",
             f"Generated by `{cmd}`; do not edit ([mujoco.md](mujoco.md) says how the plant is built).", "",
             "Per seed two runs of the default scenario: the C harness on the declared double integrator with "
             "the built-in lidar, and the generated C controller on MuJoCo (no mismatch) measuring with "
             "MuJoCo's ray-cast lidar plus the scenario's noise and outliers. `collisions` / `min_barrier`: "
             "the built-in monitor (the scene's signed distance on every sub-step of that run); `mj_collisions`"
             " / `mj_min_distance`: MuJoCo's `mj_geomDistance` on every sub-step of the MuJoCo run. Wall "
             f"times per run on a shared, loaded 2-core machine, {jobs} run(s) in parallel.", ""]
    for label, pa in plant_runs[len(PLANTS):]:
        from ..plants.mujoco_planar import PRESETS

        lines += [f"{label}: {PRESETS[pa[-1]]}.", ""]
    for name in names:
        m = catalogue.load(name)
        model_seeds = seeds if is_seeded(m) else [None]
        sensing = ("the lidar: built-in on the harness, MuJoCo's ray casting on MuJoCo" if m.sensor is not None
                   else "no lidar (the controller knows the obstacle)")
        barrier = ("`min_barrier` is the scene's signed distance [m]" if m.sensor is not None
                   else "`min_barrier` is the declared barrier h, not a distance")
        scen = "".join(f"; every run with `--set {a}`" for a in MODEL_SETS.get(name, ()))
        lines += [f"## `{name}`", "", f"{m.title}; {sensing}; {barrier}{scen}.", "",
                  "| seed | plant | status | steps | collisions | min_barrier | mj_collisions | "
                  "mj_min_distance [m] | goal reached | time to goal [s] | wall s |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        done = {label: [] for label, _ in plant_runs}
        for seed in model_seeds:
            for label, _ in plant_runs:
                r = by.get((name, seed, label, tuple(sets_of(name, list(sets)))))
                if r is None:
                    lines.append(f"| {cell(seed)} | {label} | not run | | | | | | | | |")
                    continue
                done[label].append(r)
                lines.append(f"| {cell(seed)} | {label} | {r['status']} | {r['steps']} | {cell(r['collisions'])} | "
                             f"{cell(r['min_barrier'])} | {cell(r['mj_collisions'])} | {cell(r['mj_min_distance'])} "
                             f"| {cell(r['goal_reached'])} | {cell(r['time_to_goal'])} | "
                             f"{r['wall_s']:.1f} |")
        lines.append("")
        for label, rs in done.items():
            if not rs:
                continue
            mjc = [r["mj_collisions"] for r in rs if r["mj_collisions"] is not None]
            lines.append(f"- {label}: {len(rs)} of {len(model_seeds)} run(s); "
                         f"{sum(r['status'] == 'ok' for r in rs)} ok; goal reached in "
                         f"{sum(bool(r['goal_reached']) for r in rs)}; runs with built-in collisions: "
                         f"{sum((r['collisions'] or 0) > 0 for r in rs)}"
                         + (f"; runs with MuJoCo collisions: {sum(c > 0 for c in mjc)}; smallest MuJoCo distance "
                            f"{cell(min(r['mj_min_distance'] for r in rs))} m" if mjc else "")
                         + f"; wall {sum(r['wall_s'] for r in rs):.0f} s in all")
        lines.append("")
    if total_wall is not None:
        lines += [f"Wall time of the last invocation: {total_wall:.0f} s.", ""]
    return lines


def main(argv=None) -> int:
    import safegen.models as catalogue

    ap = argparse.ArgumentParser(prog="python -m safegen.benchmarks.mujoco_mobile_table",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("models", nargs="*", metavar="MODEL", help=f"default: {' '.join(MODELS)}")
    ap.add_argument("--seeds", default="1-10", help="seeds of the seeded models, e.g. 1-10 or 1,4 (default 1-10)")
    ap.add_argument("--jobs", type=int, default=1, help="runs in parallel (default 1)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="applies to every run")
    ap.add_argument("--log", metavar="FILE", help="one JSON line per finished run; runs already in it are skipped")
    ap.add_argument("--out", metavar="FILE", help="write the page here (default: stdout)")
    ap.add_argument("--mismatch", metavar="PRESET", help="also run MuJoCo with this mismatch preset (realistic)")
    ap.add_argument("--page-only", action="store_true", help="write the page from --log without running anything")
    args = ap.parse_args(argv)
    try:
        names = args.models or list(MODELS)
        for n in names:
            if getattr(catalogue.load(n).mujoco, "backend", None) != "mujoco_planar":
                raise SafegenError(f"{n} has no planar MuJoCo plant (the arm models: mujoco_table)")
        seeds = parse_seeds(args.seeds)
        plant_runs = plants_of(args.mismatch)
        parse_assignments(args.set)                      # refuse a bad --set before the first run
        if args.jobs < 1:
            raise SafegenError(f"--jobs {args.jobs}: expected >= 1")
        log = Path(args.log) if args.log else None
        if args.page_only and log is None:
            raise SafegenError("--page-only writes the page from --log: give --log FILE")
        records = read_log(log)
        have = {key(r) for r in records}
        todo = [(n, s, label, pa) for n in names for s in (seeds if is_seeded(catalogue.load(n)) else [None])
                for label, pa in plant_runs if (n, s, label, tuple(sets_of(n, args.set))) not in have]
        t0 = time.perf_counter()
        if not args.page_only:
            def job(item):
                n, s, label, pa = item
                print(f"{n} seed {s}: {label} ...", file=sys.stderr, flush=True)
                rec = run_one(n, s, label, pa, sets_of(n, args.set))
                if log is not None:
                    with open(log, "a") as fh:
                        fh.write(json.dumps(rec) + "\n")
                print(f"{n} seed {s}: {label}: {rec['status']}, mj_collisions {rec['mj_collisions']}, "
                      f"goal {rec['goal_reached']}, {rec['wall_s']:.1f} s", file=sys.stderr, flush=True)
                return rec

            with ThreadPoolExecutor(max_workers=args.jobs) as pool:
                records += list(pool.map(job, todo))
        cmd = ("python -m safegen.benchmarks.mujoco_mobile_table --seeds " + args.seeds + f" --jobs {args.jobs}"
               + (f" --mismatch {args.mismatch}" if args.mismatch else "")
               + "".join(f" --set {s}" for s in args.set) + ("" if not args.models else " " + " ".join(args.models)))
        text = "\n".join(page(names, seeds, records, cmd, None if args.page_only else time.perf_counter() - t0,
                              args.jobs, plant_runs, args.set)) + "\n"
    except SafegenError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    write_page(text, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
