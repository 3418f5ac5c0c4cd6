"""The ``safegen`` command: list, show, build, run, pil, check, bench, fuzz.

Exit status: 0 success, 1 a check or acceptance failed, 2 invalid input (bad model, bad ``--set``,
invalid declaration) or a build/run error; the message on stderr says what to change.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from . import __version__
from .errors import ParameterError, SafegenError

EPILOG = """\
examples:
  safegen list
  safegen show blf_cl_2dof
  safegen build                         # all models: generate C into generated/, compile the harness
  safegen run blf_cl_2dof --set k1=[40,30] --set duration=20
  safegen run blf_cl_2dof --backend python --out /tmp/py
  safegen plot blf_cl_2dof                # figures of runs/blf_cl_2dof/c into runs/blf_cl_2dof/c/figures
  safegen check blf_cl_2dof --set duration=5
  safegen bench blf_cl_2dof
  safegen build blf_cl_2dof --target cortex-m4f    # cross-compile the controller library, print its footprint
  safegen bench blf_cl_2dof --target cortex-m7     # flash, RAM and stack bound on the target (JSON)
  safegen fuzz blf_cl_2dof --steps 20000 --seed 3   # sanitizer build, injected faults, step contract
  safegen fuzz blf_cl_2dof --replay runs/fuzz/blf_cl_2dof/repro-1.txt
  safegen pil blf_cl_2dof --target cortex-m7 --set duration=1   # controller on an emulated Cortex-M (QEMU)
"""


def _models():
    from . import models  # noqa: F401  (safegen.models is the catalogue package)

    return models


def _load(name: str):
    return _models().load(name)


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# ------------------------------------------------------------------ commands
def cmd_list(args) -> int:
    cat = _models()
    for name in cat.names():
        m = cat.load(name)
        print(f"{name:<24} {m.section:<12} {m.title}")
    return 0


SHOW_WIDTH = 48   # longer defaults are shortened in the table (--full prints them)


def cmd_show(args) -> int:
    from .params import format_value

    m = _load(args.model)
    c, p, s = m.controller, m.plant, m.scenario
    print(f"{m.name}: {m.title}")
    print(f"  reproduces:  {m.section} of Cong Li's dissertation")
    print(f"  controller:  {c.describe()}  [{type(c).__module__}]")
    print(f"  plant:       {p.description or p.name}; state [{', '.join(p.state_names)}], "
          f"input [{', '.join(p.input_names)}]")
    print(f"  reference:   {s.ny} outputs and {s.ref_order} derivative(s) (derived by CasADi)")
    if s.events:
        print("  events:      " + "; ".join(f"at t >= {e.time}: {e.target} := {e.value}" for e in s.events))
    if s.monitors:
        print("  monitors:    " + "; ".join(f"{mo.name} ({mo.doc})" for mo in s.monitors))
    for line in c.describe_symbolic():
        print("  " + line)
    for line in c.describe_model(m, m.resolve()):
        print("  " + line)
    for c in m.all_claims():
        print(f"  claim:       {c.text} ({c.metric} {c.op} {c.value:g}; {c.source})")
    for d in m.departures:
        print(f"  departure:   {d.text}; the print: `safegen run {m.name} {d.restore}`")
    from .campaign import shipped_sweeps

    for name, path in shipped_sweeps(m.name).items():
        print(f"  sweep:       `safegen sweep {m.name} --file {name}` ({path.name})")
    if m.falsification is not None:
        f = m.falsification
        fixed = " ".join(f"--set {k}={v}" for k, v in f.fixed)
        print(f"  falsify:     minimise {f.objective} (guarantee >= {f.threshold:g}){'; ' + fixed if fixed else ''}; "
              f"{f.doc}")
        for r in f.ranges:
            print(f"    {r.param:<22} [{r.lo:g}, {r.hi:g}]  {r.doc}")
    if m.notes:
        print("  notes:       " + m.notes)
    print("\nparameters (override with --set NAME=VALUE; vectors as [a,b,...]):")
    def shown(pr) -> str:
        text = format_value(pr.default_array(), pr.integer)
        if args.full or len(text) <= SHOW_WIDTH:
            return text
        return text[:SHOW_WIDTH - 12].rsplit(",", 1)[0] + f", ...] ({pr.size})"

    rows = [(pr.name, shown(pr), pr.unit, pr.eq, pr.role, pr.domain_text(), pr.doc) for pr in m.param_set]
    head = ("name", "default", "unit", "eq.", "role", "domain")
    w = [max(len(r[i]) for r in rows + [head + ("",)]) for i in range(len(head))]
    print("  " + "  ".join(f"{h:<{w[i]}}" for i, h in enumerate(head)) + "  meaning")
    for r in rows:
        print("  " + "  ".join(f"{r[i]:<{w[i]}}" for i in range(len(head))) + f"  {r[-1]}")
    print("  (domain: what --set accepts and what the generated <model>_init checks; "
          "outside it init returns bad_params and <model>_param_check names the parameter)")
    if any(r[1].endswith(")") and ", ...]" in r[1] for r in rows):
        print("  (long vectors shortened; `safegen show MODEL --full` prints every value)")
    if m.mujoco is not None:
        from .plants import mujoco_backend

        mj = mujoco_backend(m).mismatch_params(m.mujoco)
        print(f"\nMuJoCo plant (--plant mujoco: {m.mujoco.source}; model mismatch the controller does not "
              "know, --set NAME=VALUE):")
        rows = [(pr.name, shown(pr), pr.unit, pr.domain_text(), pr.doc) for pr in mj]
        head = ("name", "default", "unit", "domain")
        w = [max(len(r[i]) for r in rows + [head + ("",)]) for i in range(len(head))]
        print("  " + "  ".join(f"{h:<{w[i]}}" for i, h in enumerate(head)) + "  meaning")
        for r in rows:
            print("  " + "  ".join(f"{r[i]:<{w[i]}}" for i in range(len(head))) + f"  {r[-1]}")
        roles = "; ".join(f"{nm}: {role}" for nm, role in m.mujoco.param_roles)
        print(f"  (the declared plant parameters on MuJoCo: {roles})")
    tolerances = [pr for pr in m.param_set if pr.tolerance]
    if tolerances:
        from .precision import carry_tolerance

        print("  (numerical tolerances; a controller built with --precision single defaults to: " + ", ".join(
            f"{pr.name} = {format_value(carry_tolerance(pr.default_array(), 'single'), False)}" for pr in tolerances) + ")")
    return 0


def _target(args):
    """The --target profile (None when not given), its toolchain checked, its emulation warning printed."""
    from . import targets

    if args.target is None:
        return None
    t = targets.get(args.target)
    if t.cross:
        t.require_toolchain()
    warning = targets.emulation_warning(t, args.precision)
    if warning:
        _say(f"safegen: warning: {warning}")
    return t


def cmd_build(args) -> int:
    from . import build, export, footprint

    if args.target is not None and (args.no_compile or args.check):
        flag = "--no-compile" if args.no_compile else "--check"
        raise ParameterError(f"--target compiles the controller library for the target, {flag} compiles nothing: "
                             f"use one of them (generate with `safegen build --no-compile`, then "
                             f"`safegen build MODEL --target {args.target}`)")
    names = args.models or _models().names()
    for name in names:
        _load(name)  # unknown names fail before anything is written
    target = _target(args)
    cross = target is not None and target.cross
    stale_any = False
    for i, name in enumerate(names, 1):
        t0 = time.perf_counter()
        _say(f"[{i}/{len(names)}] {name}: deriving symbolic kernels and rendering C ...")
        m = _load(name)
        if args.check:
            stale = export.stale_files(m, precision=args.precision)
            if stale:
                stale_any = True
                _say(f"  stale: {', '.join(stale)}")
            else:
                _say("  up to date")
            continue
        out = export.write(m, precision=args.precision)
        t1 = time.perf_counter()
        _say(f"  wrote {out.relative_to(export.PROJECT_ROOT) if out.is_relative_to(export.PROJECT_ROOT) else out} "
             f"({t1 - t0:.1f} s)")
        if cross:
            _say(f"  compiling the controller library for {target.name} ({target.cc} "
                 f"{' '.join(target.cflags(args.precision))}) ...")
            lib, fp = build.build_for_target(m, target, precision=args.precision)
            shown = lib.relative_to(export.PROJECT_ROOT) if lib.is_relative_to(export.PROJECT_ROOT) else lib
            print(f"{name}: built {shown} for {target.name}, {args.precision} precision "
                  f"({time.perf_counter() - t1:.1f} s)")
            for line in footprint.summary_lines(fp):
                print("  " + line)
        elif not args.no_compile:
            _say("  compiling controller, plant and harness (-std=c99 -Wall -Wextra -Wpedantic -Werror) ...")
            build.make(m, root=export.root_for(args.precision, m))
            _say(f"  built {build.harness_path(m, export.root_for(args.precision, m)).name} "
                 f"({time.perf_counter() - t1:.1f} s)")
    return 1 if stale_any else 0


def _values(m, sets, precision: str = "double"):
    from .params import parse_assignments

    return m.resolve(parse_assignments(sets or []), precision)


def _progress(label):
    """A progress callback that prints every 10 % on a terminal and nothing into a pipe or file."""
    if not sys.stderr.isatty():
        return None
    last = [-1]

    def cb(frac):
        pct = int(frac * 10) * 10
        if pct != last[0]:
            last[0] = pct
            _say(f"  {label}: {pct:3d} %")
    return cb


def cmd_run(args) -> int:
    from . import build, plants
    from .params import parse_assignments
    from .results import build_summary, write_csv, write_summary
    from .simulate import CompiledController, PythonController, run_loop, run_python

    m = _load(args.model)
    if args.precision != "double" and args.backend != "c":
        raise ParameterError(f"--precision {args.precision} is a property of the generated C controller; the "
                             "Python reference computes in double (use --backend c)")
    if args.mismatch and args.plant != "mujoco":
        raise ParameterError("--mismatch is a MuJoCo plant preset: add --plant mujoco")
    if args.plant == "mujoco" and args.mismatch:
        _say(f"{m.name}: the {args.mismatch} mismatch preset needs the nominal run's peak torques (C harness) ...")
    values, plant, plant_info = plants.make(m, args.plant, parse_assignments(args.set or []), args.precision,
                                            args.mismatch)
    label = args.backend if args.plant == "generated" else f"{args.backend}+{args.plant}"
    out = Path(args.out) if args.out else Path("runs") / m.name / label
    _say(f"{m.name}: {m.scenario.steps(values)} steps at {values['control_period'][0]:g} s, backend {args.backend}"
         + ("" if args.plant == "generated" else f", plant {args.plant}"))
    t0 = time.perf_counter()
    if args.plant == "generated" and args.backend == "c":
        res = build.run_c(m, values, out_dir=out, precision=args.precision)
    elif args.plant == "generated":
        res = run_python(m, values, progress=_progress("python reference"))
        write_csv(out / "trajectory.csv", res.columns, res.data)
    else:
        ctrl = CompiledController(m, values, args.precision) if args.backend == "c" else PythonController(m, values)
        res = run_loop(m, values, ctrl, plant, label, progress=_progress(f"{label} loop"))
        write_csv(out / "trajectory.csv", res.columns, res.data)
    summary = build_summary(m, values, res)
    summary["plant"] = plant_info
    if hasattr(plant, "metrics"):       # a plant's own monitors (MuJoCo's distance to the obstacles)
        summary["metrics"].update(plant.metrics())
    if args.plant == "generated" and args.backend == "c":
        from .export import manifest_digest, root_for

        summary["code"] = manifest_digest(m.name, root_for(args.precision, m))   # lets `safegen report` reuse the run
    summary["wall_time_s"] = round(time.perf_counter() - t0, 3)
    write_summary(out / "summary.json", summary)
    if args.json:
        print(json.dumps({"status": summary["status"], "steps": summary["steps"], "metrics": {
            k: v for k, v in summary["metrics"].items() if k != "monitors"}}, indent=2))
    else:
        from .report import run_table

        print("\n".join(run_table(m, summary, out)))
    return 0 if res.status == "ok" else 1


def cmd_pil(args) -> int:
    """`safegen pil`: the controller on an emulated Cortex-M (QEMU), the plant in the host's C harness."""
    from . import pil, targets
    from .results import build_summary, write_summary

    m = _load(args.model)
    values = _values(m, args.set, args.precision)
    warning = targets.emulation_warning(args.target, args.precision)
    if warning:
        _say(f"safegen: warning: {warning}")
    out = Path(args.out) if args.out else Path("runs") / m.name / f"pil-{args.target}-{args.precision}"
    machine = pil.machine_for(args.target)
    _say(f"{m.name}: {m.scenario.steps(values)} steps at {values['control_period'][0]:g} s, controller on "
         f"{args.target} (QEMU {machine.name}, {args.precision} precision)")
    t0 = time.perf_counter()
    res = pil.run_pil(m, values, args.target, args.precision, out_dir=out, reply_timeout_s=args.timeout)
    summary = build_summary(m, values, res)
    summary["wall_time_s"] = round(time.perf_counter() - t0, 3)
    summary["target"] = res.extra["target"]
    write_summary(out / "summary.json", summary)
    if args.json:
        print(json.dumps({"status": summary["status"], "steps": summary["steps"], "target": summary["target"]},
                         indent=2))
    else:
        from .report import run_table

        print("\n".join(run_table(m, summary, out)))
        print("\n".join(pil.target_table(summary["target"])))
    return 0 if res.status == "ok" else 1


def cmd_report(args) -> int:
    from . import site

    cat = _models()
    names = args.models or cat.names()
    for n in names:
        _load(n)                                   # unknown names: a clear error before anything runs
    out = Path(args.out)
    _say(f"report of {len(names)} model(s) into {out}/ (runs in {args.runs}/)")
    t0 = time.perf_counter()
    index = site.build_site(names, out, runs=Path(args.runs), rerun=args.rerun, say=_say)
    _say(f"  done in {time.perf_counter() - t0:.1f} s")
    print(index)
    return 0


def cmd_plot(args) -> int:
    from . import plots

    m = _load(args.model)
    run_dir = Path(args.run) if args.run else plots.find_run(m.name)
    out = Path(args.out) if args.out else run_dir / "figures"
    _say(f"{m.name}: drawing the figures of the run in {run_dir} ...")
    t0 = time.perf_counter()
    written = plots.plot_run(m, run_dir, out, args.format)
    _say(f"  {len(written)} figures in {time.perf_counter() - t0:.1f} s")
    for path in written:
        print(path)
    return 0


def cmd_check(args) -> int:
    from . import check

    m = _load(args.model)
    if args.pil and args.plant != "generated":
        raise ParameterError("--pil checks the controller on the target against the host harness on the generated "
                             "plant: drop --plant")
    if args.pil:
        return _check_pil(m, args)
    if args.plant == "mujoco":
        return _check_mujoco(m, args)
    values = _values(m, args.set)
    if args.precision == "single":
        return _check_single(m, values, _values(m, args.set, "single"), args)
    ok = True
    _say(f"{m.name}: per-function check, generated C vs CasADi ({args.samples} random inputs each)")
    for fc in check.check_functions(m, samples=args.samples):
        flag = "ok " if fc.ok else "BAD"
        print(f"  {flag} {fc.name:<36} worst abs {fc.worst_abs:.3e}  rel {fc.worst_rel:.3e}")
        ok &= fc.ok
    _say(f"{m.name}: closed loop, C harness vs Python reference ({m.scenario.steps(values)} steps)")
    lc, rc, rp = check.check_loop(m, values, rtol=args.rtol, atol=args.atol, progress=_progress("python reference"))
    print(f"  status c={lc.status_c} python={lc.status_py}; steps c={lc.steps_c} python={lc.steps_py}; "
          f"monitor counts equal: {lc.monitors_equal}")
    print(f"  tolerance per signal: max({args.atol:g}, {args.rtol:g} * max|py|, floor); floor = {check.FLOOR_FACTOR:g} x the "
          f"deviation of C runs from x(0) scaled by 1 +- {check.PERTURBATION:g} (the loop's own sensitivity)")
    _print_loop_table(lc, "worst |c - py|", "max|py|", "  <-- exceeds")
    rel = max((dev / scale for _, dev, _, scale in lc.worst if scale > 0), default=0.0)
    frel = max((lc.floor.get(col, 0.0) / scale for col, _, _, scale in lc.worst if scale > 0), default=0.0)
    print(f"  worst relative deviation (|c - py| / max|py|): {rel:.3e}; "
          f"loop sensitivity floor (relative): {frel:.3e}")
    ok &= lc.ok
    print("check: " + ("passed" if ok else "FAILED"))
    return 0 if ok else 1


def _check_pil(m, args) -> int:
    """`safegen check MODEL --pil TARGET`: the PIL run against the host C run of the same scenario."""
    from . import check, pil, targets

    values = _values(m, args.set, args.precision)
    warning = targets.emulation_warning(args.pil, args.precision)
    if warning:
        _say(f"safegen: warning: {warning}")
    machine = pil.machine_for(args.pil)
    _say(f"{m.name}: closed loop, controller on {args.pil} (QEMU {machine.name}, {args.precision}) vs the host C "
         f"harness ({m.scenario.steps(values)} steps; then host runs from a perturbed x(0) for the floor)")
    lc, rt, _ = check.check_pil(m, values, args.pil, args.precision, rtol=args.rtol, atol=args.atol)
    print(f"  status pil={lc.status_c} host={lc.status_py}; steps pil={lc.steps_c} host={lc.steps_py}; "
          f"monitor counts equal: {lc.monitors_equal}")
    print(f"  tolerance per signal: max({args.atol:g}, {args.rtol:g} * max|host|, floor); floor = "
          f"{check.FLOOR_FACTOR:g} x the deviation of host runs from x(0) scaled by 1 +- "
          f"{check.pil_perturbation(args.precision):g} (the loop's own sensitivity)")
    _print_loop_table(lc, "worst |pil - host|", "max|host|", "  <-- exceeds")
    ips = rt.extra["target"]["instructions_per_step"]
    print(f"  instructions per step on {args.pil}: median {ips.get('median', '-')}, max {ips.get('max', '-')}")
    print("check: " + ("passed" if lc.ok else "FAILED"))
    return 0 if lc.ok else 1


def _check_mujoco(m, args) -> int:
    """`safegen check MODEL --plant mujoco`: MuJoCo's dynamics against the generated plant's at random states,
    then the generated C controller on MuJoCo against the C harness over a short window."""
    from . import check
    from .params import parse_assignments
    from .plants import mujoco_backend

    if args.precision != "double":
        raise ParameterError("--plant mujoco is checked with the double controller")
    backend = mujoco_backend(m)
    rest, mine = backend.split_overrides(m, parse_assignments(args.set or []))
    if mine:
        raise ParameterError(f"{', '.join(sorted(mine))}: the MuJoCo check compares the plants without mismatch; "
                             "run a mismatched plant with `safegen run --plant mujoco`")
    values = m.resolve(rest)
    mj = backend.resolve(m, values, {})
    _say(f"{m.name}: MuJoCo ({m.mujoco.source}) vs the generated plant's dynamics, {args.samples} random "
         "states and inputs")
    dc = check.check_mujoco_dynamics(m, values, mj, samples=args.samples)
    print(f"  {'ok ' if dc.ok else 'BAD'} xdot  worst abs {dc.worst_abs:.3e}  rel {dc.worst_rel:.3e}  "
          f"(tolerance {check.MUJOCO_DYNAMICS_RTOL:g} relative)")
    ok = dc.ok
    if hasattr(backend, "check_sensor"):     # a MuJoCo model that also measures: distances, ray-cast lidar
        _say(f"{m.name}: MuJoCo's geometry vs the declared scene and sensor, {args.samples} random positions")
        sc = backend.check_sensor(m, values, mj, samples=args.samples)
        print("\n".join("  " + line for line in sc.lines()))
        ok &= sc.ok
    window = min(check.MUJOCO_WINDOW_S, float(values["duration"][0]))
    refine = getattr(backend, "LOOP_CHECK_SUBSTEPS", 0)
    at = f", both at {refine} sub-steps per period" if refine > int(values["substeps"][0]) else ""
    _say(f"{m.name}: closed loop over the first {window:g} s, generated C controller on MuJoCo vs the C harness{at}")
    lc, _, _ = check.check_mujoco_loop(m, values, mj, rtol=args.rtol, atol=args.atol)
    print(f"  status mujoco={lc.status_c} harness={lc.status_py}; steps mujoco={lc.steps_c} harness={lc.steps_py}; "
          f"monitor counts equal: {lc.monitors_equal}")
    _print_loop_table(lc, "|mujoco - c|", "max|c|", "  <-- exceeds")
    ok &= lc.ok
    print("check: " + ("passed" if ok else "FAILED"))
    return 0 if ok else 1


def _print_loop_table(lc, dev_head: str, scale_head: str, flag_text: str) -> int:
    """The per-signal table of a closed-loop check, worst ratio first; returns how many exceed their tolerance."""
    print(f"  {'signal':<32} {dev_head:>15} {'floor':>11} {'tolerance':>11} {scale_head:>11}")
    beyond = 0
    for col, dev, tol, scale in sorted(lc.worst, key=lambda r: -(r[1] / r[2] if r[2] > 0 else np.inf)):
        beyond += dev > tol
        flag = "" if dev <= tol else flag_text
        print(f"  {col:<32} {dev:15.3e} {lc.floor.get(col, 0.0):11.1e} {tol:11.1e} {scale:11.3e}{flag}")
    return beyond


def _check_single(m, values, values_single, args) -> int:
    """`safegen check --precision single`: float kernels vs their double Functions, then the float
    controller vs the double one in closed loop."""
    from . import check

    ok = True
    _say(f"{m.name}: per-function check, single-precision C vs the double CasADi Function "
         f"({args.samples} random inputs each; tolerance {check.KERNEL_FACTOR:g} x (the kernel's sensitivity to "
         "relative input changes of float's epsilon + epsilon))")
    for fc in check.check_functions_single(m, samples=args.samples):
        flag = "ok " if fc.ok else "BAD"
        print(f"  {flag} {fc.name:<36} worst rel {fc.worst_rel:.3e}  deviation/tolerance {fc.worst_ratio:.2f}"
              + (f"  ({fc.failures} failed calls)" if fc.failures else ""))
        ok &= fc.ok
    _say(f"{m.name}: closed loop, single- vs double-precision controller in the C harness "
         f"({m.scenario.steps(values)} steps; tolerance parameters at each precision's default)")
    lc, rs, rd = check.check_loop_single(m, values, values_single, rtol=args.rtol, atol=args.atol)
    print(f"  status single={lc.status_c} double={lc.status_py}; steps single={lc.steps_c} double={lc.steps_py}; "
          f"monitor counts equal: {lc.monitors_equal}")
    print(f"  tolerance per signal: max({args.atol:g}, {args.rtol:g} * max|double|, floor); floor = "
          f"{check.FLOOR_FACTOR:g} x the deviation of single runs from x(0) scaled by 1 +- float's epsilon "
          "(the float loop's own sensitivity)")
    beyond = _print_loop_table(lc, "worst |s - d|", "max|d|", "  <-- beyond the floor")
    same = check.same_outcome(lc)
    print(f"  outcome (status, steps, monitor violation counts): {'same' if same else 'DIFFERENT'}; "
          f"{beyond} of {len(lc.worst)} signals beyond the float loop's sensitivity floor"
          + (" (a float controller may take other discrete decisions -- history-stack or buffer replacement, "
             "QP active sets -- than the double one: its trajectory is its own)" if beyond else ""))
    ok &= same
    print("check: " + ("passed" if ok else "FAILED"))
    return 0 if ok else 1


def cmd_bench(args) -> int:
    import tempfile

    from . import build
    from .results import timing_summary
    from .simulate import run_python

    m = _load(args.model)
    values = _values(m, args.set, args.precision)
    target = _target(args)
    if target is not None and target.cross:
        from .footprint import controller_footprint

        build.require_current(m, precision=args.precision)   # the numbers would be those of old code

        _say(f"{m.name}: controller footprint for {target.name} (flash, RAM, stack; no step times: the "
             "controller cannot run on this machine)")
        print(json.dumps({"model": m.name, "target": target.name, "precision": args.precision,
                          "memory": controller_footprint(m, target=target, precision=args.precision)}, indent=2))
        return 0
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeat):
            tfile = Path(tmp) / f"times{r}.bin"
            _say(f"{m.name}: C harness run {r + 1}/{args.repeat}, {m.scenario.steps(values)} timed controller steps")
            runs.append(build.run_c(m, values, out_dir=Path(tmp) / f"c{r}", times_file=tfile).step_time_ns)
    c = timing_summary(runs[0])
    # Every run takes the same path through the controller (same inputs), so the per-step minimum over
    # the runs removes most of the machine's noise (preemption, interrupts); its maximum over the steps
    # estimates the worst-case step cost on this machine (an estimate, not a certified bound).
    n = min(len(t) for t in runs)
    per_step_min = np.min(np.stack([t[:n] for t in runs]), axis=0)
    c["worst_step_min_of_repeats_us"] = float(per_step_min.max() / 1e3)
    c["p999_min_of_repeats_us"] = float(np.percentile(per_step_min, 99.9) / 1e3)
    nsteps = min(args.python_steps, m.scenario.steps(values))
    _say(f"{m.name}: Python reference, first {nsteps} steps")
    rp = run_python(m, values, max_steps=nsteps)
    py = timing_summary(rp.step_time_ns)
    ratio = py["median_us"] / c["median_us"] if c.get("median_us") else float("nan")
    from .footprint import controller_footprint

    _say(f"{m.name}: controller footprint (RAM, code, stack)")
    out = {"model": m.name, "c_step_us": c, "python_step_us": py, "python_over_c_median": ratio,
           "control_period_us": float(values["control_period"][0]) * 1e6,
           "c_worst_fraction_of_period": c["worst_step_min_of_repeats_us"] / (float(values["control_period"][0]) * 1e6),
           "memory": controller_footprint(m)}
    print(json.dumps(out, indent=2))
    return 0


def _campaign_progress(label: str):
    """Progress on a terminal (stderr), one line per run; silent in pipes."""
    if not sys.stderr.isatty():
        return None
    t0 = time.perf_counter()

    def cb(done: int, total: int, rec: dict) -> None:
        rate = done / max(time.perf_counter() - t0, 1e-9)
        what = rec.get("status") or rec.get("outcome")
        print(f"\r  {label}: {done}/{total} runs ({rate:.2f}/s), last {rec.get('id')}: {what}   ",
              end="" if done < total else "\n", file=sys.stderr, flush=True)
    return cb


def _design(args, m):
    from . import campaign

    fixed = tuple(_parse_sets(args.set).items())
    if args.file:
        design, opts = campaign.design_from_file(campaign.find_sweep_file(args.file, m.name), m.name)
        if fixed:
            design = campaign.Design(**{**design.__dict__, "fixed": design.fixed + fixed})
        return design, opts
    design = campaign.Design(
        model=m.name, grid=tuple(campaign.parse_grid(g) for g in args.grid),
        random=tuple((n.strip(), campaign.parse_distribution(t)) for n, t in (_split_eq(r, "--random") for r in args.random)),
        samples=args.samples, seeds=campaign.parse_seeds(args.seeds) if args.seeds else (),
        seed_param=args.seed_param, design_seed=args.design_seed, fixed=fixed)
    return design, {}


def _split_eq(item: str, flag: str) -> tuple[str, str]:
    if "=" not in item:
        raise ParameterError(f"{flag} expects NAME=..., got {item!r}")
    return tuple(item.split("=", 1))


def _parse_sets(sets):
    from .params import parse_assignments

    return parse_assignments(sets or [])


def cmd_sweep(args) -> int:
    from . import build, campaign

    m = _load(args.model)
    design, opts = _design(args, m)
    backend = opts.get("backend", args.backend)
    timeout = float(opts.get("timeout", args.timeout))
    specs = design.runs()
    for spec in specs:   # every run's parameters are valid before anything starts
        m.resolve(dict(spec.overrides))
    out = Path(args.out) if args.out else Path("campaigns") / m.name
    campaign.prepare(out, {**design.to_json(), "backend": backend}, args.resume)
    if backend == "c" and not args.scheduler:
        build.ensure_built(m)   # once, before the parallel runs
    camp = campaign.Campaign(out, m.name, backend, timeout)
    if opts.get("description"):
        _say(f"{m.name}: {opts['description']}")
    _say(f"{m.name}: {len(specs)} runs ({len(camp.done())} already recorded), backend {backend}, "
         f"{'scheduler ' + args.scheduler if args.scheduler else str(args.workers) + ' local worker(s)'}")
    t0 = time.perf_counter()
    campaign.execute(camp, specs, workers=args.workers, scheduler=args.scheduler,
                     progress=_campaign_progress("sweep"))
    pq, csv_ = campaign.write_table(camp)
    summary = campaign.summarise(camp, campaign.default_criteria(m, opts.get("criteria", ())))
    summary["wall_time_s"] = round(time.perf_counter() - t0, 3)
    from .results import write_summary

    write_summary(out / "summary.json", summary)
    print(f"{m.name}: {summary['runs']} runs, outcomes {summary['outcomes']}, statuses {summary['statuses']}")
    for name, rate in summary["pass_rate"].items():
        print(f"  {name:<36} pass rate {rate:.3f} ({summary['passed'][name]}/{summary['runs']})")
    for f in summary["not_finished"][:5]:
        print(f"  {f['id']}: {f['outcome']}: {f['error']}")
    print(f"  table: {pq} and {csv_}; summary: {out / 'summary.json'}")
    columns = tuple(c.strip() for c in args.table.split(",") if c.strip()) if args.table else opts.get("table", ())
    if columns:
        from .results import atomic_write

        text = campaign.markdown_table(camp, columns)
        atomic_write(out / "table.md", text)
        print(f"\n{text}", end="")
    if not args.no_figures:
        from .plots.campaigns import sweep_figures

        figs = sweep_figures(camp)
        if figs:
            print(f"  figures: {len(figs)} in {out / 'figures'} (margins against the swept parameters, histograms)")
    return 0


def cmd_falsify(args) -> int:
    from . import build, campaign

    m = _load(args.model)
    decl = m.falsification
    if not args.vary and decl is None:
        raise ParameterError(f"{m.name} declares no falsification ranges: give --vary NAME=[lo,hi] (and --objective)")
    vary = args.vary or [r.vary for r in decl.ranges]
    if args.objective is None:
        if decl is None:
            raise ParameterError(f"{m.name} declares no margin metric: give --objective METRIC")
        args.objective = decl.objective
    if args.threshold is None:
        args.threshold = decl.threshold if decl is not None and args.objective == decl.objective else 0.0
    variables = [campaign.parse_vary(v, m) for v in vary]
    fixed = {**(dict(decl.fixed) if decl is not None and not args.no_declared_set else {}), **_parse_sets(args.set)}
    m.resolve(fixed)
    out = Path(args.out) if args.out else Path("campaigns") / f"{m.name}-falsify-{args.method}"
    if not 0.0 <= args.explore < 1.0:
        raise ParameterError(f"--explore {args.explore}: a fraction of the budget in [0, 1)")
    design = {"falsify": m.name, "vary": vary, "objective": args.objective, "budget": args.budget,
              "method": args.method, "seed": args.seed, **({"explore": args.explore} if args.method == "cmaes" else {}),
              "set": [f"{k}={campaign.format_override(v)}" for k, v in fixed.items()], "backend": args.backend}
    campaign.prepare(out, design, args.resume)
    if args.backend == "c" and not args.scheduler:
        build.ensure_built(m)
    camp = campaign.Campaign(out, m.name, args.backend, args.timeout)
    _say(f"{m.name}: falsification of {args.objective} by {args.method}, budget {args.budget} runs")
    res = campaign.falsify(camp, m, variables, args.objective, args.budget, fixed=fixed, method=args.method,
                           seed=args.seed, explore=args.explore, workers=args.workers, scheduler=args.scheduler,
                           progress=_campaign_progress(args.method))
    from .results import write_summary

    write_summary(out / "falsification.json", res)
    if not args.no_figures:
        from .plots.campaigns import falsification_figure

        falsification_figure(res, out / "figures")
    w = res["worst"]
    if w is None:
        print(f"{m.name}: no run produced the metric {args.objective!r}; see {out}/records")
        return 1
    violated = w["value"] < args.threshold
    print(f"{m.name}: smallest {args.objective} found: {w['value']:.6g} (run {w['id']}, {w['status']}) after "
          f"{res['runs']} runs by {args.method}")
    print(f"  reproduce: {campaign.run_line(m.name, w['params'])}")
    print(f"  guarantee {'VIOLATED' if violated else 'held'}: {args.objective} "
          f"{'<' if violated else '>='} {args.threshold:g}")
    if res["unscored"]:
        print(f"  {len(res['unscored'])} run(s) without the metric (crash, timeout, invalid input): see {out}/records")
    print(f"  history: {out / 'falsification.json'} (best_so_far per run)")
    return 1 if violated else 0


def cmd_new(args) -> int:
    from . import new_model

    _say(f"checking {args.urdf} and deriving {args.method} for it (the symbolic dynamics take a moment) ...")
    path, m = new_model.write_declaration(args.method, args.urdf, name=args.name, ee=args.ee, lock=args.lock,
                                          out=Path(args.out), rate=args.rate, duration=args.duration,
                                          force=args.force, friction=args.friction)
    print(f"wrote {path}: model {m.name}, {m.title}")
    print(f"  {m.plant.nu} controlled joints; every choice is commented in the file")
    print(f"  notes: {m.notes}")
    print(f"  next: safegen --models {path} build {m.name}    (then run, check, show)")
    return 0


def cmd_fuzz(args) -> int:
    from . import fuzz

    root = Path(args.generated) if args.generated else None
    if args.precision != "double":
        from . import export

        if root is not None:
            raise ParameterError("--precision and --generated both choose the sources: use one of them")
        root = export.root_for(args.precision, args.models[0] if len(args.models) == 1 else None)
        from . import build

        for name in (args.models or _models().names()):
            build.require_current(_load(name), precision=args.precision)
    if args.replay:
        rep = fuzz.read_reproducer(Path(args.replay))
        if len(args.models) > 1:
            raise ParameterError("--replay takes at most one MODEL (the reproducer names its model)")
        m = _load(args.models[0] if args.models else rep.model)
        _say(f"{m.name}: replaying {args.replay} ({rep.signature or 'no violation recorded'})")
        r = fuzz.replay(m, Path(args.replay), root=root, fast_math=True if args.fast_math else None)
        if r.reproduced:
            print(f"{m.name}: reproduced: {r.found}")
        elif r.found:
            print(f"{m.name}: a different violation: {r.found} (the reproducer recorded {r.expected})")
        else:
            print(f"{m.name}: passes: the case no longer violates the contract (recorded: {r.expected})")
        for b in r.outcome.blocks[:1]:
            print(f"  {b['detail']}")
        if r.outcome.crash:
            print(f"  {r.outcome.crash['detail']}")
        return 1 if r.found else 0
    names = args.models or _models().names()
    models = [_load(n) for n in names]         # unknown names fail before anything is built
    if args.set and len(models) > 1:
        raise ParameterError("--set applies to one model; give exactly one MODEL")
    values = {m.name: _values(m, args.set) for m in models}
    out = Path(args.out) if args.out else Path("runs") / "fuzz"
    _say(f"building the fuzz driver of {len(models)} model{'s' if len(models) > 1 else ''} "
         f"({'-O3 -ffast-math' if args.fast_math else 'ASan + UBSan, -O1'}; each source once) ...")
    fuzz.build_drivers(models, fast_math=args.fast_math, root=root)
    bad = 0
    for m in models:
        _say(f"{m.name}: fuzzing ({args.steps} steps{f', at most {args.seconds:g} s' if args.seconds else ''}, "
             f"seed {args.seed}) ...")
        res = fuzz.fuzz(m, values[m.name], steps=args.steps, seconds=args.seconds, seed=args.seed, out=out / m.name,
                        max_len=args.max_len, fast_math=args.fast_math, root=root, check_stale=False,
                        max_violations=args.max_violations, log=_say)
        for v in res.distinct:
            print(fuzz.format_reproducer(v))
        print(res.summary_line(), flush=True)
        bad += res.violations > 0
    return 1 if bad else 0


def _bounded(convert, ok, need):
    """An argparse type: ``convert(text)``, refused with ``need`` unless ``ok`` accepts it."""
    def parse(text: str):
        try:
            v = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {'an integer' if convert is int else 'a number'}") \
                from None
        if not ok(v):
            raise argparse.ArgumentTypeError(f"{need}, got {text}")
        return v
    return parse


_positive_int = _bounded(int, lambda v: v >= 1, "must be at least 1")
_positive_float = _bounded(float, lambda v: 0 < v < float("inf"), "must be a positive number of seconds")
_seed = _bounded(int, lambda v: 0 <= v < 2 ** 63, "must be in 0 .. 2^63 - 1")


# ---------------------------------------------------------------------- main
def add_campaign_options(sp, default_out: str) -> None:
    """How a campaign's runs execute (shared by sweep and falsify)."""
    from .campaign import DEFAULT_TIMEOUT

    sp.add_argument("--backend", choices=("c", "python"), default="c")
    sp.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="local parallel runs (default: cores)")
    sp.add_argument("--scheduler", metavar="ADDRESS", help="a Dask scheduler (tcp://host:8786) instead of the local pool")
    sp.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT,
                    help=f"seconds a run may take (default {DEFAULT_TIMEOUT:g})")
    sp.add_argument("--out", metavar="DIR", help=f"campaign folder (default {default_out})")
    sp.add_argument("--resume", action="store_true", help="continue the campaign in --out, skipping finished runs")
    sp.add_argument("--no-figures", action="store_true", help="do not draw the campaign's figures (OUT/figures)")


def add_target(sp, what: str) -> None:
    """The --target option (build and bench): the profiles of safegen.targets."""
    from .targets import TARGETS

    listing = "; ".join(f"{t.name}: {t.description}" for t in TARGETS)
    sp.add_argument("--target", choices=[t.name for t in TARGETS], metavar="TARGET",
                    help=f"{what}. {listing}. Double precision on a single-precision FPU is emulated in software "
                         "(a warning says so). The Cortex-M targets need arm-none-eabi-gcc and newlib "
                         "(`bash .ci/install-os-packages`)")


def add_precision(sp, what: str) -> None:
    """The --precision option: the real type of the generated controller (safegen.precision)."""
    sp.add_argument("--precision", choices=("double", "single"), default="double",
                    help=f"{what}: double (default; generated/MODEL/) or single (float throughout the controller: "
                         "kernels, structs, API, tolerances derived from float's epsilon; generated/single/MODEL/, "
                         "not committed). The plant and the scenario are simulated in double either way")


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="safegen", formatter_class=argparse.RawDescriptionHelpFormatter, epilog=EPILOG,
        description="Safe-learning controllers from Cong Li's dissertation: declared in CasADi, "
                    "generated to embedded C99, run in a fixed-step C harness and cross-checked "
                    "against a Python reference.")
    ap.add_argument("--version", action="version", version=f"safegen {__version__}")
    ap.add_argument("--models", dest="model_paths", action="append", default=[], metavar="PATH",
                    help="also find models in PATH: a Python file defining MODELS = {name: factory} or a folder of "
                         "them, e.g. what `safegen new` writes (repeatable; also $SAFEGEN_MODELS, os.pathsep-separated, "
                         "and the entry points `safegen.models` of installed packages)")
    ap.add_argument("--generated", dest="generated_root", metavar="DIR",
                    help="where your models' generated code goes (default $SAFEGEN_GENERATED, else ./generated); the "
                         "catalogue's is the package's generated/")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", required=True)

    sp = sub.add_parser("list", help="the model catalogue and your models, one line each")
    sp.set_defaults(fn=cmd_list)

    from .new_model import METHODS, NOT_YET

    sp = sub.add_parser(
        "new", help="write a declaration of a method on your own robot (from its URDF) to edit and use",
        description="Check the URDF (floating base, closed chains, mimic joints, masses and inertias, limits), load "
                    "it through Pinocchio and write OUT/NAME.py: the method on this robot with a persistently "
                    "exciting reference inside the joint limits, sets derived from the limits and gains derived "
                    "for the sampling rate, every choice commented. The file is written only once its model "
                    "builds and validates. Then: safegen --models OUT/NAME.py build|run|check NAME. Methods: "
                    + "; ".join(f"{k}: {v}" for k, v in METHODS.items())
                    + (" (not yet: " + ", ".join(NOT_YET) + ")." if NOT_YET else "."))
    sp.add_argument("method", choices=sorted(METHODS) + sorted(NOT_YET), metavar="METHOD",
                    help=f"one of {', '.join(METHODS)}")
    sp.add_argument("--urdf", required=True, metavar="FILE",
                    help="the robot's URDF (or the name of an example-robot-data robot, e.g. xarm7)")
    sp.add_argument("--name", help="model name (default METHOD_ROBOT)")
    sp.add_argument("--ee", metavar="FRAME", help="end-effector frame (checked to exist)")
    sp.add_argument("--lock", action="append", default=[], metavar="JOINT",
                    help="hold a joint fixed (repeatable): grippers, mimic joints")
    sp.add_argument("--out", default="models", metavar="DIR", help="folder of the declaration (default models/)")
    sp.add_argument("--rate", type=float, default=1000.0, help="controller rate [Hz] the gains are derived for "
                                                                 "(default 1000)")
    sp.add_argument("--duration", type=float, default=60.0, help="scenario length [s] (default 60)")
    sp.add_argument("--force", action="store_true", help="replace an existing file")
    sp.add_argument("--friction", choices=("viscous", "viscous+coulomb"), default="viscous",
                    help="cl_blf: the friction the regressor learns; viscous (default) or viscous+coulomb, which "
                         "adds a smoothed Coulomb column fc tanh(q'/v) per joint (real drives have dry friction: "
                         "without the column it biases the other estimates)")
    sp.set_defaults(fn=cmd_new)

    sp = sub.add_parser("show", help="a model's parameters (default, unit, meaning, equation)")
    sp.add_argument("model")
    sp.add_argument("--full", action="store_true", help="print long vector defaults in full")
    sp.set_defaults(fn=cmd_show)

    sp = sub.add_parser(
        "build", help="generate C into generated/MODEL/ and compile the harness (or, with --target, the "
                      "controller library for a Cortex-M)",
        description="Generate generated/MODEL/ and compile the controller, plant and harness for this machine. "
                    "With --target cortex-m7|cortex-m4f|cortex-m33 the controller library alone is cross-compiled "
                    "(arm-none-eabi-gcc, the target's flags, -Werror) into generated/MODEL/build-TARGET/ and its "
                    "flash, RAM and stack are printed.")
    sp.add_argument("models", nargs="*", metavar="MODEL", help="models to build (default: all)")
    sp.add_argument("--no-compile", action="store_true", help="only generate sources")
    sp.add_argument("--check", action="store_true",
                    help="write nothing; exit 1 if generated/ differs from what would be generated")
    add_target(sp, "cross-compile libMODEL_controller.a for TARGET into generated/MODEL/build-TARGET/ and print "
                   "its footprint instead of the host build")
    add_precision(sp, "real type of the generated controller")
    sp.set_defaults(fn=cmd_build)

    def add_plant(p):
        from .plants import mujoco_presets

        PRESETS = mujoco_presets()

        p.add_argument("--plant", choices=("generated", "mujoco"), default="generated",
                       help="generated: the declaration's own dynamics (default; with --backend c the compiled "
                            "harness); mujoco: a MuJoCo model of the robot (an arm from its URDF, a quadrotor as a "
                            "free body), driven by the generated C controller through its Python binding (its "
                            "mj_* parameters are listed by `safegen show MODEL`)")
        p.add_argument("--mismatch", choices=sorted(PRESETS), default=None,
                       help="a MuJoCo model-mismatch preset applied before the --set values: " +
                            "; ".join(f"{k}: {v}" for k, v in PRESETS.items()).replace("%", "%%"))

    def add_set(p):
        p.add_argument("--set", action="append", metavar="NAME=VALUE", default=[],
                       help="override a parameter listed by `safegen show` (repeatable); "
                            "numbers, pi-expressions or vectors [a,b]")

    sp = sub.add_parser(
        "run", help="run the model's scenario; writes trajectory.csv and summary.json",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Run the model's scenario in the compiled C harness (or the Python reference) and write "
                    "DIR/trajectory.csv and DIR/summary.json. Prints a short table: status (and why a run "
                    "stopped), the monitors' violation counts, the model's key metrics with units, the files; "
                    "--json prints status, steps and every metric as JSON. Exit status 1 if the run ended "
                    "with a status other than ok.",
        epilog="examples:\n"
               "  safegen run blf_cl_2dof --set duration=20\n"
               "  safegen run cbf_reach_avoid --set alpha_mode=0 --set alpha=[4,1] --json\n"
               "  safegen run iadp_pendulum --backend python --out /tmp/py\n"
               "  safegen run blf_cl_ur5 --plant mujoco --mismatch realistic --set duration=20")
    sp.add_argument("model")
    sp.add_argument("--backend", choices=("c", "python"), default="c",
                    help="c: the generated C controller (default); python: the CasADi/numpy reference")
    add_plant(sp)
    add_set(sp)
    sp.add_argument("--out", metavar="DIR", help="output folder (default runs/MODEL/BACKEND[+PLANT])")
    sp.add_argument("--json", action="store_true",
                    help="print status, steps and metrics as JSON instead of the short table")
    add_precision(sp, "the C backend's controller")
    sp.set_defaults(fn=cmd_run)

    from .pil import MACHINES, REPLY_TIMEOUT_S

    sp = sub.add_parser(
        "pil", help="processor-in-the-loop: the controller on an emulated Cortex-M (QEMU), the plant on the host",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Build the controller into a firmware for the target (generated/[single/]MODEL/build-pil-TARGET/), "
                    "start QEMU (" + ", ".join(f"{t}: {mach.name}" for t, mach in MACHINES.items()) + ", -icount "
                    "shift=0) and run the model's scenario in the C harness with the controller on the emulated core: "
                    "each control step sends the measurement and reference over the board's UART and receives the "
                    "command, its status and the step's instruction count (docs/pil.md). Writes trajectory.csv, "
                    "pil_steps.csv and summary.json (with a target section: instructions per step, stack high-water "
                    "mark, flash and RAM of the image, whether the worst step fits the control period). Needs "
                    "qemu-system-arm and arm-none-eabi-gcc (`bash .ci/install-os-packages`). Any protocol failure "
                    "(bad CRC, sequence, timeout, QEMU exiting) ends the run with an error.",
        epilog="examples:\n"
               "  safegen pil blf_cl_2dof --target cortex-m7 --set duration=1\n"
               "  safegen pil blf_cl_2dof --target cortex-m4f --precision single --json")
    sp.add_argument("model")
    sp.add_argument("--target", choices=sorted(MACHINES), default="cortex-m7",
                    help="the core (and its QEMU board); default cortex-m7")
    add_set(sp)
    sp.add_argument("--out", metavar="DIR", help="output folder (default runs/MODEL/pil-TARGET-PRECISION)")
    sp.add_argument("--timeout", type=float, default=REPLY_TIMEOUT_S, metavar="S",
                    help=f"seconds one reply of the firmware may take (default {REPLY_TIMEOUT_S:g})")
    sp.add_argument("--json", action="store_true", help="print status, steps and the target section as JSON")
    add_precision(sp, "the controller's real type on the target")
    sp.set_defaults(fn=cmd_pil)

    sp = sub.add_parser(
        "plot", help="figures of a run, each mirroring a figure of the dissertation (PNG, SVG or PDF)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Draw the figures of a finished run (trajectory.csv + summary.json of `safegen run`): per "
                    "model family the figures of its chapter (tracking errors against the performance bounds, "
                    "paths with obstacles and safe sets, barrier values, learned weights, ...), each titled "
                    "with the dissertation figure it mirrors; docs/figures.md lists them. One file per figure "
                    "with a stable name (fig-2-4-tracking-errors.png), written atomically; the list of files "
                    "is printed.",
        epilog="examples:\n"
               "  safegen run blf_cl_2dof --set duration=20 && safegen plot blf_cl_2dof\n"
               "  safegen plot cbf_reach_avoid --format svg --out /tmp/figs\n"
               "  safegen plot iadp_pendulum --run runs/iadp_pendulum/python")
    sp.add_argument("model")
    sp.add_argument("--run", metavar="DIR",
                    help="folder of the run (default runs/MODEL/c, else runs/MODEL/python)")
    sp.add_argument("--out", metavar="DIR", help="folder of the figure files (default RUN/figures)")
    sp.add_argument("--format", choices=("png", "svg", "pdf"), default="png", help="file format (default png)")
    sp.set_defaults(fn=cmd_plot)

    sp = sub.add_parser(
        "sweep", help="a campaign of runs over a grid, random samples and seeds (local pool or Dask)",
        description="Run MODEL many times, each run exactly `safegen run MODEL --set ...` in its own process. "
                    "Runs = cases x grid x random samples x seeds. Records stream to OUT/records (atomic; --resume "
                    "skips finished runs); the table goes to OUT/results.parquet and OUT/results.csv, the pass rate "
                    "of every claim of the model (and of the sweep file's criteria) and the extremes of every metric "
                    "to OUT/summary.json.")
    sp.add_argument("model")
    sp.add_argument("--file", metavar="SWEEP",
                    help="a sweep file (TOML; keys: model, grid, random, samples, seeds, set, cases, criteria, table, "
                         "backend, timeout, description), or the name of one shipped with the model "
                         "(`safegen show MODEL`)")
    sp.add_argument("--table", metavar="COL,COL,...",
                    help="print (and write OUT/table.md) a Markdown table of the runs with these columns: status, "
                         "swept parameters, metrics (default: the sweep file's `table`)")
    sp.add_argument("--grid", action="append", default=[], metavar="NAME=v1,v2,...", help="cartesian grid (repeatable)")
    sp.add_argument("--random", action="append", default=[], metavar="NAME=uniform(a,b)|normal(m,s)|choice(...)",
                    help="random design variable (repeatable; needs --samples)")
    sp.add_argument("--samples", type=int, default=0, help="random samples (default 0)")
    sp.add_argument("--seeds", metavar="A..B", help="noise seeds A to B (the parameter --seed-param, default seed)")
    sp.add_argument("--seed-param", default="seed", help="parameter the seeds set (default seed)")
    sp.add_argument("--design-seed", type=int, default=0, help="seed of the random design (default 0)")
    add_set(sp)
    add_campaign_options(sp, "campaigns/MODEL")
    sp.set_defaults(fn=cmd_sweep)

    sp = sub.add_parser(
        "falsify", help="search declared ranges for the run that minimises a margin metric (CMA-ES)",
        description="Search-based testing: CMA-ES (or uniform random sampling, the baseline) over the box of "
                    "the --vary ranges for the run that minimises --objective (a metric of summary.json). Prints "
                    "the worst case as a ready `safegen run` line; exit 1 when it is below --threshold.")
    sp.add_argument("model")
    sp.add_argument("--vary", action="append", default=[], metavar="NAME=[lo,hi]",
                    help="searched parameter or entry NAME[i] (repeatable; default: the ranges the model declares, "
                         "listed by `safegen show MODEL`)")
    sp.add_argument("--objective", metavar="METRIC",
                    help="metric to minimise, e.g. min_barrier or safety_margin (default: the model's declared one)")
    sp.add_argument("--threshold", type=float,
                    help="the guarantee: objective >= threshold (default: the model's declared one, else 0)")
    sp.add_argument("--budget", type=int, default=200, help="runs (default 200)")
    sp.add_argument("--method", choices=("cmaes", "random"), default="cmaes",
                    help="cmaes (default): uniform exploration, then CMA-ES from its best point; random: uniform "
                         "sampling, the baseline")
    sp.add_argument("--explore", type=float, default=0.25,
                    help="fraction of the budget cmaes spends on uniform exploration first (default 0.25)")
    sp.add_argument("--seed", type=int, default=0, help="seed of the search (default 0)")
    sp.add_argument("--no-declared-set", action="store_true",
                    help="do not apply the --set values the model's falsification declares (e.g. its duration)")
    add_set(sp)
    add_campaign_options(sp, "campaigns/MODEL-falsify-METHOD")
    sp.set_defaults(fn=cmd_falsify)

    sp = sub.add_parser(
        "report", help="an HTML site of the catalogue: per model its run, figures, metrics and claims",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Write a static HTML site into DIR: an index of the models with a verdict each, and a page per "
                    "model with its default scenario's C run (reused from RUNS/MODEL/c/ when its parameters and "
                    "generated code are the current ones, else run there), the figures of `safegen plot`, the "
                    "metrics, and every claim (the monitors and what the dissertation states) next to the measured "
                    "value with a verdict. The chapter narratives of docs/ are copied in and linked.",
        epilog="examples:\n  safegen report\n  safegen report blf_cl_2dof cbf_reach_avoid --out /tmp/site")
    sp.add_argument("models", nargs="*", metavar="MODEL", help="models to include (default: all)")
    sp.add_argument("--out", metavar="DIR", default="report", help="site folder (default report/; replaced)")
    sp.add_argument("--runs", metavar="DIR", default="runs", help="where runs are found and written (default runs/)")
    sp.add_argument("--rerun", action="store_true", help="run every scenario again instead of reusing runs")
    sp.set_defaults(fn=cmd_report)

    sp = sub.add_parser("check", help="generated C vs CasADi per function, then C vs Python closed loop",
                        description="Every generated C function against its CasADi Function at random inputs, then "
                                    "the closed loop of the C harness against the Python reference (per signal, "
                                    "against the loop's own sensitivity floor). With --plant mujoco instead: the "
                                    "MuJoCo model of the robot against the generated plant's dynamics at random "
                                    "states, and the generated controller on MuJoCo against the C harness over the "
                                    "first second.")
    sp.add_argument("model")
    sp.add_argument("--plant", choices=("generated", "mujoco"), default="generated",
                    help="mujoco: check the model's MuJoCo plant (no mismatch) instead")
    sp.add_argument("--pil", choices=sorted(MACHINES), metavar="TARGET",
                    help="instead: the controller on the emulated TARGET (" + ", ".join(sorted(MACHINES)) +
                         "; `safegen pil`) against the host C harness over the same scenario, per signal against "
                         "the loop's sensitivity floor (host runs from a perturbed x(0), as the C-vs-Python check; "
                         "perturbed by float's epsilon with --precision single); shorten long scenarios with "
                         "--set duration=S")
    add_set(sp)
    sp.add_argument("--rtol", type=float, default=1e-9, help="closed-loop relative tolerance (default 1e-9)")
    sp.add_argument("--atol", type=float, default=1e-12, help="closed-loop absolute tolerance (default 1e-12)")
    sp.add_argument("--samples", type=int, default=200, help="random inputs per function (default 200)")
    add_precision(sp, "the controller checked (single: float kernels against the double Functions, and the float "
                      "controller against the double one in closed loop)")
    sp.set_defaults(fn=cmd_check)

    sp = sub.add_parser("bench", help="controller step time in C and in the Python reference; RAM, code and "
                                      "stack of the generated controller",
                        description="On this machine: step times of the C harness and the Python reference, "
                                    "and the controller's memory. With --target cortex-m7|cortex-m4f|cortex-m33: "
                                    "only the memory of the controller built for that target (flash = text + "
                                    "data, RAM = params + state + data + bss, stack bound = worst call chain; "
                                    "docs/targets.md), as JSON.")
    sp.add_argument("model")
    add_set(sp)
    add_target(sp, "report the footprint of the controller built for TARGET (no timing: it cannot run here)")
    add_precision(sp, "real type of the measured controller")
    sp.add_argument("--python-steps", type=int, default=3000, help="Python reference steps to time (default 3000)")
    sp.add_argument("--repeat", type=int, default=3,
                    help="C runs; the worst step is the max over steps of the per-step minimum (default 3)")
    sp.set_defaults(fn=cmd_bench)

    sp = sub.add_parser("fuzz", help="drive the generated controller with injected faults under ASan/UBSan and "
                                     "check the step contract; minimal reproducers for what fails",
                        description="Builds the model's controller, plant and the fuzz driver with "
                                    "-fsanitize=address,undefined and runs closed-loop episodes with hostile "
                                    "measurements, references and init parameters; checks the status codes, the "
                                    "held command and the untouched state of every failed step.  Exit status 1 if "
                                    "anything violates the contract (a shrunk reproducer is printed and written to "
                                    "--out), 2 on invalid input or a build error.")
    sp.add_argument("models", nargs="*", metavar="MODEL", help="models to fuzz (default: all)")
    sp.add_argument("--steps", type=_positive_int, default=20000, help="controller steps per model (default 20000)")
    sp.add_argument("--seconds", type=_positive_float, help="stop each model after this wall time")
    sp.add_argument("--seed", type=_seed, default=1, help="seed of the fault generator (default 1)")
    sp.add_argument("--out", metavar="DIR", help="reproducers and summary.json go to DIR/MODEL/ (default runs/fuzz)")
    sp.add_argument("--replay", metavar="FILE", help="run a written reproducer again; exit 1 if it still fails")
    sp.add_argument("--fast-math", action="store_true",
                    help="compile the controller with -O3 -ffast-math instead (same checks, no sanitizers)")
    sp.add_argument("--max-len", type=_positive_int, default=1000, help="longest episode in steps (default 1000)")
    sp.add_argument("--max-violations", type=_positive_int, default=20,
                    help="stop a model after this many violating episodes (default 20)")
    sp.add_argument("--generated", metavar="DIR",
                    help="take the sources from DIR/MODEL/ instead of generated/ (not checked for staleness)")
    add_precision(sp, "the controller fuzzed (single: generated/single/MODEL/, which must be current)")
    add_set(sp)
    sp.set_defaults(fn=cmd_fuzz)
    for name, command in sub.choices.items():   # `safegen COMMAND ... --models PATH` works too
        if name != "new":
            command.add_argument("--models", dest="model_paths", action="append", default=argparse.SUPPRESS,
                                 metavar="PATH", help="also find models in PATH (as `safegen --models PATH`)")
    return ap


def _user_models(args) -> None:
    """Apply --models and --generated, and pass them on to child processes (campaign runs)."""
    from . import export

    cat = _models()
    for p in args.model_paths:
        cat.add_path(p)
    if args.model_paths:
        old = [x for x in os.environ.get(cat.MODELS_ENV, "").split(os.pathsep) if x]
        os.environ[cat.MODELS_ENV] = os.pathsep.join(dict.fromkeys(
            [str(Path(p).expanduser().resolve()) for p in args.model_paths] + old))
    if args.generated_root:
        export.set_user_root(args.generated_root)
        os.environ[export.GENERATED_ENV] = str(export.user_root())


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    try:
        _user_models(args)
        return args.fn(args)
    except SafegenError as exc:
        print(f"safegen: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:          # output piped into `head` and closed: not an error
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except KeyboardInterrupt:
        print("safegen: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
