"""``safegen new`` on robots the catalogue does not use, with no edit: does the written declaration build,
run its generated scenario without a violation and pass ``safegen check``?  A Markdown page.

    python -m safegen.benchmarks.own_robots_table [--case METHOD:ROBOT[:EE] ...] [--installed]
        [--check-duration S] [--duration S] [--work DIR] [--out docs/own-robots-table.md]

Each case runs the ``safegen`` command as a user would, in a scratch folder: ``new METHOD --urdf ROBOT
[--ee EE]`` (the declaration and its defaults: 60 s of scenario at 1 kHz), ``--models . run NAME`` (the
whole generated scenario, C harness), ``--models . check NAME --set duration=S`` (every generated
function against its CasADi Function, then the closed loop C against Python over the first S seconds).
A row gives the status and steps of the run, every monitor's violation count, the largest error the
performance monitor saw, the check's verdict and the wall time of each command.  ``--installed`` first
installs this source tree with ``pip install`` (not editable) into a fresh virtual environment and runs
that environment's ``safegen``, from a folder outside the source tree: the path a user without a
checkout takes.  The page is this script's output, never edited.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: (method, example-robot-data robot, end-effector frame for the task-space method)
DEFAULT_CASES = ("cl_blf:xarm7", "cl_blf:kinova",
                 "iss_blf:xarm7:link_eef", "iss_blf:kinova:j2s6s200_end_effector",
                 "iadp_track:xarm7", "iadp_track:kinova")
#: the closed-loop part of ``check`` is a Python reference run, so it covers the scenario's first seconds
CHECK_DURATION_S = 1.0
#: a command's output kept in the page when it fails (its last lines)
TAIL_LINES = 6


def _run(cmd: list[str], cwd: Path, env: dict) -> tuple[int, str, float]:
    t0 = time.perf_counter()
    res = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    return res.returncode, (res.stdout + res.stderr), time.perf_counter() - t0


def install(venv: Path) -> list[str]:
    """A fresh virtual environment with this source tree installed (not editable); its ``safegen``."""
    root = Path(__file__).resolve().parents[2]
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py = venv / "bin" / "python"
    res = subprocess.run([str(py), "-m", "pip", "install", "-q", str(root)], capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"error: pip install {root} failed:\n{res.stderr[-2000:]}")
    return [str(venv / "bin" / "safegen")]


def one(case: str, safegen: list[str], work: Path, check_duration: float, duration: float | None = None) -> dict:
    """new, run and check of one case in its own folder under ``work``; the record of its row.  ROBOT is an
    example-robot-data name or a URDF file; ``duration``: the scenario length ``new`` writes (its default
    if None)."""
    method, robot, *ee = case.split(":")
    robot = str(Path(robot).resolve()) if Path(robot).suffix == ".urdf" else robot
    name = f"{method}_{Path(robot).stem}".replace("-", "_")
    folder = work / name
    folder.mkdir(parents=True, exist_ok=True)
    env = {k: v for k, v in os.environ.items() if not k.startswith("SAFEGEN_")}
    rec: dict = dict(case=case, method=method, robot=Path(robot).name, ee=ee[0] if ee else None, name=name)
    new = [*safegen, "new", method, "--urdf", robot, "--name", name, "--out", ".", "--force"]
    if ee:
        new += ["--ee", ee[0]]
    if duration is not None:
        new += ["--duration", f"{duration:g}"]
    for step, cmd in (("new", new),
                      ("run", [*safegen, "--models", ".", "run", name, "--out", "run"]),
                      ("check", [*safegen, "--models", ".", "check", name, "--set", f"duration={check_duration:g}"])):
        rc, out, wall = _run(cmd, folder, env)
        rec[f"{step}_rc"], rec[f"{step}_s"] = rc, round(wall, 1)
        if rc != 0:
            rec[f"{step}_tail"] = out.strip().splitlines()[-TAIL_LINES:]
            if step != "check":
                break
        if step == "run":
            s = json.loads((folder / "run" / "summary.json").read_text())
            mon = s["metrics"].get("monitors", {})
            rec.update(status=s["status"], steps=s["steps"], planned=s["steps_planned"],
                       duration=s["duration"],
                       violations={k: v["violations"] for k, v in mon.items()},
                       tracking=next(((k, max(abs(x) for x in v["max_abs"])) for k, v in mon.items()
                                      if "max_abs" in v), None))
    return rec


def page(records: list[dict], cmd: str, installed: bool) -> list[str]:
    where = ("a fresh virtual environment with the package installed by `pip install` (not editable), run "
             "from a folder outside the source tree" if installed else "this source tree's environment")
    lines = ["# Your own robot: `safegen new`, then run and check, with no edit", "",
             f"Generated by `{cmd}`; do not edit ([own-robots.md](own-robots.md) says what `new` writes).", "",
             f"Each row: `safegen new METHOD --urdf ROBOT`, the whole generated scenario with `safegen run` and "
             f"`safegen check` (generated C against CasADi, then C against Python over the first "
             f"{records[0]['check_duration'] if records else CHECK_DURATION_S:g} s), in {where}. "
             "Violations: per monitor of the model; tracking: the largest error the first (performance) monitor saw, "
             "in its unit (rad in joint space, m in task space).", "",
             "| method | robot | status | steps | violations | tracking: max abs | check | new s | run s | check s |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in records:
        if r.get("new_rc"):
            lines.append(f"| `{r['method']}` | {r['robot']} | new failed | - | - | - | - | {r['new_s']} | - | - |")
            continue
        viol = ", ".join(f"{k} {v}" for k, v in r.get("violations", {}).items()) or "-"
        mx = f"{r['tracking'][0]} {r['tracking'][1]:.3g}" if r.get("tracking") else "-"
        status = r.get("status", "run failed")
        chk = "pass" if r.get("check_rc") == 0 else ("FAIL" if "check_rc" in r else "-")
        lines.append(f"| `{r['method']}` | {r['robot']} | {status} | {r.get('steps', '-')} of {r.get('planned', '-')} "
                     f"| {viol} | {mx} | {chk} | {r['new_s']} | {r.get('run_s', '-')} | {r.get('check_s', '-')} |")
    bad = [r for r in records if any(r.get(f"{s}_tail") for s in ("new", "run", "check"))]
    for r in bad:
        for s in ("new", "run", "check"):
            if r.get(f"{s}_tail"):
                lines += ["", f"`{r['case']}`: `safegen {s}` exited {r[f'{s}_rc']}:", "", "```",
                          *r[f"{s}_tail"], "```"]
    ok = sum(1 for r in records if r.get("status") == "ok" and r.get("check_rc") == 0
             and not any(r.get("violations", {}).values()))
    lines += ["", f"{ok} of {len(records)} cases: status ok, 0 violations, check passing.", ""]
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m safegen.benchmarks.own_robots_table",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--case", action="append", metavar="METHOD:ROBOT[:EE]",
                    help="a method on an example-robot-data robot (repeatable; default: "
                         + ", ".join(DEFAULT_CASES) + ")")
    ap.add_argument("--installed", action="store_true",
                    help="run a non-editable install of this tree in a fresh virtual environment")
    ap.add_argument("--check-duration", type=float, default=CHECK_DURATION_S, metavar="S",
                    help=f"seconds of the C-vs-Python closed-loop check (default {CHECK_DURATION_S:g})")
    ap.add_argument("--duration", type=float, metavar="S", help="scenario length `new` writes (default: its own, 60 s)")
    ap.add_argument("--work", metavar="DIR", help="scratch folder kept after the run (default: a temporary one)")
    ap.add_argument("--out", metavar="FILE", help="write the page here (default: stdout)")
    args = ap.parse_args(argv)
    cases = args.case or list(DEFAULT_CASES)
    for c in cases:
        if len(c.split(":")) not in (2, 3):
            ap.error(f"--case {c}: expected METHOD:ROBOT or METHOD:ROBOT:EE")
    with tempfile.TemporaryDirectory(prefix="safegen-own-") as tmp:
        work = Path(args.work) if args.work else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        safegen = install(work / "venv") if args.installed else [sys.executable, "-m", "safegen.cli"]
        records = []
        for i, c in enumerate(cases, 1):
            print(f"[{i}/{len(cases)}] {c}: new, run, check ...", file=sys.stderr, flush=True)
            rec = one(c, safegen, work / "cases", args.check_duration, args.duration)
            rec["check_duration"] = args.check_duration
            records.append(rec)
            print(f"  {rec.get('status', 'failed')}, check {'pass' if rec.get('check_rc') == 0 else 'FAIL'}",
                  file=sys.stderr, flush=True)
    cmd = "python -m safegen.benchmarks.own_robots_table" + (" --installed" if args.installed else "") + \
        ("" if args.check_duration == CHECK_DURATION_S else f" --check-duration {args.check_duration:g}") + \
        ("" if args.duration is None else f" --duration {args.duration:g}") + \
        "".join(f" --case {c}" for c in args.case or [])
    from .mujoco_table import write_page

    write_page("\n".join(page(records, cmd, args.installed)) + "\n", args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
