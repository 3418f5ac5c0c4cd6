"""The quadrotor models on MuJoCo, with and without model mismatch, next to the C harness: a Markdown page.

    python -m safegen.benchmarks.mujoco_quadrotor_table [--out docs/mujoco-quadrotor-table.md]
        [--seeds 1-6] [--jobs 2] [--set NAME=VALUE ...]

``issblf_quadrotor``: for each seed (the column field and its planned reference; no measurement noise by
default) the compiled C harness on the declared plant and the generated C controller on the MuJoCo free
body (``safegen run --plant mujoco``) without mismatch, with linear drag :data:`DRAG`, with a rotor lag
:data:`LAG` and with both (the ``realistic`` preset).  Each row: goal reached, the declared monitors, the
declared clearance and MuJoCo's own distance of the rotor disc to the columns and the ground
(``mj_min_distance``, ``mj_collisions``: sub-steps at a distance <= 0).

``iadp_track_quadrotor`` (the spiral): the same plants; RMS position error and its ratio to the harness run.

The rotor lag against the INDI attitude loop: the spectral radius of the sampled, linearised loop
(:func:`indi_lag_radius`) and the lag at which it reaches 1, next to a sweep of short runs with a rotor lag
alone (:data:`SWEEP_LAGS`, the first :data:`SWEEP_S` s of both models).

Runs go through a pool of ``--jobs`` processes; each row's wall time is its own.  The page is this
script's output, never edited.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from ..errors import SafegenError
from ..params import parse_assignments
from . import mujoco_table
from .mujoco_table import write_page

DRAG = 0.1          # N s/m
LAG = 0.02          # s
#: (label, plant, mj_* settings, preset) of the runs per scenario
RUNS = (("C harness", "generated", {}, None),
        ("MuJoCo", "mujoco", {}, None),
        (f"MuJoCo, drag {DRAG:g} N s/m", "mujoco", {"mj_drag": DRAG}, None),
        (f"MuJoCo, rotor lag {LAG * 1e3:g} ms", "mujoco", {"mj_rotor_lag": LAG}, None),
        ("MuJoCo, realistic (drag + lag)", "mujoco", {}, "realistic"))
#: the rotor lags [s] of the sweep (each model: the first of --seeds, the first SWEEP_S seconds; a lag the
#: attitude loop cannot take diverges within that)
SWEEP_LAGS = (0.5e-3, 1e-3, 2e-3, 3e-3, 5e-3)
SWEEP_S = 3.0
#: the RMS error of a MuJoCo run of the spiral may be at most this multiple of the harness run's
RMS_FACTOR = 2.0


def run_once(job):
    """(job, summary metrics, status, steps, wall s) of one run; ``job`` = (model, label, plant, sets, preset)."""
    import safegen.models as catalogue

    name, _, kind, sets, preset = job
    return (job, *mujoco_table.run_once(catalogue.load(name), kind, preset, sets))


def _fmt(v, digits=4) -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "NO"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


#: the order the runs are started in: the acceptance runs first (harness, nominal, drag + lag, the spiral
#: with drag), then drag and lag alone
ORDER = (0, 1, 4, 2, 3)


def sweep_label(lag: float) -> str:
    return f"MuJoCo, rotor lag {lag * 1e3:g} ms, first {SWEEP_S:g} s"


def jobs(seeds, sets: dict) -> list:
    out = []
    for r in ORDER:
        label, kind, mj, preset = RUNS[r]
        out.append(("iadp_track_quadrotor", label, kind, {**sets, **mj}, preset))
        for seed in seeds:
            out.append(("issblf_quadrotor", label, kind, {**sets, "seed": seed, **mj}, preset))
    window = min(SWEEP_S, float(sets.get("duration", SWEEP_S)))
    for lag in SWEEP_LAGS:
        short = {**sets, "duration": window, "mj_rotor_lag": lag}
        out.append(("iadp_track_quadrotor", sweep_label(lag), "mujoco", short, None))
        out.append(("issblf_quadrotor", sweep_label(lag), "mujoco", {**short, "seed": seeds[0]}, None))
    return out


def job_key(job) -> str:
    return json.dumps([job[0], job[1], job[3], job[4]], sort_keys=True)


def pages(results, seeds) -> list[str]:
    by = {(j[0], j[1], j[3].get("seed")): (met, status, steps, wall) for j, met, status, steps, wall in results}
    missing = ({}, "not run", 0, float("nan"))
    lines = ["## `issblf_quadrotor`: seeds " + ", ".join(map(str, seeds)), "",
             "seed: the column field (and the planned reference through it). goal: |p(T) - goal| <= "
             "goal_tolerance; clearance: the declared monitor's min (rotor sphere of radius d_q vs the columns "
             "and the ground); MuJoCo distance: min over every sub-step of mj_geomDistance(rotor disc, "
             "columns + ground); collisions: sub-steps with that distance <= 0.", "",
             "| seed | plant | status | steps | goal | final dist [m] | perf. viol. | safety viol. | clearance [m] | "
             "MuJoCo distance [m] | collisions | max abs e1 [m] | wall s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for seed in seeds:
        for label, *_ in RUNS:
            met, status, steps, wall = by.get(("issblf_quadrotor", label, seed), missing)
            e1 = met.get("max_abs_tracking_error")
            lines.append(f"| {seed} | {label} | {status} | {steps} | {_fmt(met.get('goal_reached'))} | "
                         f"{_fmt(met.get('final_distance_to_goal'), 3)} | {_fmt(met.get('performance_violations'))} | "
                         f"{_fmt(met.get('safety_violations'))} | {_fmt(met.get('min_clearance'), 4)} | "
                         f"{_fmt(met.get('mj_min_distance'), 4)} | {_fmt(met.get('mj_collisions'))} | "
                         f"{_fmt(max(e1) if e1 else None, 3)} | {wall:.1f} |")
    lines += ["", "## `iadp_track_quadrotor`: the spiral", "",
              f"RMS position error over the run (position_rms_error) and its ratio to the C harness run "
              f"(acceptance: <= {RMS_FACTOR:g}).", "",
              "| plant | status | steps | RMS error [m] | ratio to harness | RMS error, 2nd half [m] | max error [m] | "
              "wall s |", "|---|---|---|---|---|---|---|---|"]
    base = by.get(("iadp_track_quadrotor", RUNS[0][0], None), missing)[0].get("position_rms_error")
    for label, *_ in RUNS:
        met, status, steps, wall = by.get(("iadp_track_quadrotor", label, None), missing)
        rms = met.get("position_rms_error")
        ratio = rms / base if rms is not None and base else None
        lines.append(f"| {label} | {status} | {steps} | {_fmt(rms)} | {_fmt(ratio, 3)} | "
                     f"{_fmt(met.get('position_rms_error_second_half'))} | {_fmt(met.get('position_max_error'))} | "
                     f"{wall:.1f} |")
    return lines + [""]


def indi_lag_radius(control_period: float, kp: float, kd: float, gain_ratio: float, lag: float) -> float:
    """Spectral radius of one axis of the INDI attitude loop of ``issblf_quadrotor`` near hover with a first-
    order rotor lag, sampled at ``control_period``: eta'' = b, b' = (g tau - b) / lag (tau held over a period,
    the lag discretised exactly), tau_k = tau_(k-1) + g_bar^-1 (-kp eta_k - kd eta'_k - eta''_k) (the module
    ``methods.iss_blf_quadrotor``, step 3, with tau_0 = tau_(k-1) the command) and ``gain_ratio`` = g / g_bar.
    Above 1 the loop diverges; lag -> 0 is the declared plant."""
    from scipy.linalg import expm

    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0 / lag]])
    B = np.array([[0.0], [0.0], [1.0 / lag]])
    M = expm(np.block([[A, B], [np.zeros((1, 4))]]) * control_period)
    Ad, Bd = M[:3, :3], M[:3, 3:]
    # state [eta, eta', b, v = g tau_(k-1)]: v_k = v_(k-1) + ratio (-kp eta - kd eta' - b)
    K = gain_ratio * np.array([[-kp, -kd, -1.0]])
    F = np.block([[Ad + Bd @ K, Bd], [K, np.ones((1, 1))]])
    return float(np.max(np.abs(np.linalg.eigvals(F))))


def critical_lag(control_period: float, kp: float, kd: float, gain_ratio: float, hi: float = 1.0) -> float:
    """The smallest rotor lag [s] at which :func:`indi_lag_radius` reaches 1 (bisection to 1e-7 s)."""
    lo = 1e-7
    while hi - lo > 1e-7:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if indi_lag_radius(control_period, kp, kd, gain_ratio, mid) < 1.0 else (lo, mid)
    return lo


def indi_lag_lines(results, seeds, sets: dict) -> list[str]:
    """The page's account of the rotor lag on the INDI attitude loop (:func:`indi_lag_radius`), per axis, and
    the lag sweep's runs next to it."""
    import safegen.models as catalogue

    m = catalogue.load("issblf_quadrotor")
    v = m.resolve({k: x for k, x in sets.items() if not k.startswith("mj_")})
    h = float(v["control_period"][0])
    g_true = np.diag(np.linalg.inv(np.reshape(m.mujoco.inertia, (3, 3))))
    g_bar = np.diag(np.reshape(v["gbar_att"], (3, 3)))
    lines = ["## The rotor lag and the INDI attitude loop", "",
             "The attitude law of `issblf_quadrotor` (INDI) takes the last command as the torque acting now "
             "(tau_0 = tau_(k-1)). With a first-order rotor lag it acts later, and the increments integrate "
             "against the lag. Linearised at hover, one axis sampled at the control period "
             "(`indi_lag_radius` in this script), the spectral radius of the closed loop is:", "",
             "| axis | kp_att [1/s^2] | kd_att [1/s] | g / g_bar | radius, no lag | radius, lag "
             f"{LAG * 1e3:g} ms | lag at radius 1 [ms] |", "|---|---|---|---|---|---|---|"]
    for i, axis in enumerate(("roll", "pitch", "yaw")):
        kp, kd, r = float(v["kp_att"][i]), float(v["kd_att"][i]), float(g_true[i] / g_bar[i])
        lines.append(f"| {axis} | {kp:g} | {kd:g} | {r:.3g} | {indi_lag_radius(h, kp, kd, r, 1e-9):.4f} | "
                     f"{indi_lag_radius(h, kp, kd, r, LAG):.4f} | {critical_lag(h, kp, kd, r) * 1e3:.3g} |")
    by = {(j[0], j[1]): (status, steps) for j, _, status, steps, _ in results}
    lines += ["", f"The sweep: the first {SWEEP_S:g} s on MuJoCo with a rotor lag alone (`issblf_quadrotor` seed "
              f"{seeds[0]}; `iadp_track_quadrotor`, whose incremental laws take the last command as applied as "
              "well), status and the steps run; radius: the roll axis above.", "",
              "| lag [ms] | radius | issblf_quadrotor | steps | iadp_track_quadrotor | steps |", "|---|---|---|---|---|---|"]
    kp, kd, r = float(v["kp_att"][0]), float(v["kd_att"][0]), float(g_true[0] / g_bar[0])
    for lag in SWEEP_LAGS:
        a = by.get(("issblf_quadrotor", sweep_label(lag)), ("not run", 0))
        b = by.get(("iadp_track_quadrotor", sweep_label(lag)), ("not run", 0))
        lines.append(f"| {lag * 1e3:g} | {indi_lag_radius(h, kp, kd, r, lag):.4f} | {a[0]} | {a[1]} | {b[0]} | {b[1]} |")
    return lines + [""]


def parse_seeds(text: str) -> list[int]:
    out = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        out += list(range(int(lo), int(hi or lo) + 1))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m safegen.benchmarks.mujoco_quadrotor_table",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="1-6", help="issblf_quadrotor seeds, e.g. 1-6 or 1,3 (default 1-6)")
    ap.add_argument("--jobs", type=int, default=2, help="runs in parallel (default 2)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="applies to every run")
    ap.add_argument("--out", metavar="FILE", help="write the page here (default: stdout)")
    ap.add_argument("--log", metavar="FILE", help="append each finished run to this JSON-lines file and skip the "
                    "runs it already holds (an interrupted table resumes; --page-only writes what it holds)")
    ap.add_argument("--page-only", action="store_true", help="run nothing: write the page from --log")
    args = ap.parse_args(argv)
    try:
        seeds = parse_seeds(args.seeds)
        sets = parse_assignments(args.set)
        todo = jobs(seeds, sets)
        done = {}
        if args.log and Path(args.log).exists():
            for line in Path(args.log).read_text().splitlines():
                rec = json.loads(line)
                done[rec["key"]] = rec
        t0 = time.perf_counter()
        pending = [j for j in todo if job_key(j) not in done] if not args.page_only else []
        with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
            futures = [pool.submit(run_once, j) for j in pending]
            for fut in as_completed(futures):
                job, met, status, steps, wall = fut.result()
                print(f"{job[0]} {job[3].get('seed', '')} {job[1]}: {status} ({wall:.1f} s)", file=sys.stderr,
                      flush=True)
                rec = {"key": job_key(job), "metrics": met, "status": status, "steps": steps, "wall": wall}
                done[rec["key"]] = rec
                if args.log:
                    with open(args.log, "a") as fh:
                        fh.write(json.dumps(rec) + "\n")
        total = time.perf_counter() - t0
        results = [(j, done[k]["metrics"], done[k]["status"], done[k]["steps"], done[k]["wall"])
                   for j in todo if (k := job_key(j)) in done]
        cmd = "python -m safegen.benchmarks.mujoco_quadrotor_table" + f" --seeds {args.seeds} --jobs {args.jobs}" + \
            "".join(f" --set {s}" for s in args.set)
        from ..plants.mujoco_quadrotor import PRESETS
        del total
        page = ["# The quadrotor models on MuJoCo", "",
                f"Generated by `{cmd}`; do not edit ([mujoco.md](mujoco.md) says how the plant is built).", "",
                "Per scenario: the C harness on the declared plant; the generated C controller on the MuJoCo "
                f"free body without mismatch, with linear drag {DRAG:g} N s/m, with a first-order rotor lag of "
                f"{LAG * 1e3:g} ms on thrust and torques, and with the realistic preset ({PRESETS['realistic']}).",
                "", f"{len(results)} of {len(todo)} runs, {args.jobs} in parallel on a 2-core machine shared with other "
                "work (wall times are the machine's load as much as the runs'; each row: its own wall time).", "",
                *pages(results, seeds), *indi_lag_lines(results, seeds, sets)]
    except SafegenError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    write_page("\n".join(page) + "\n", args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
