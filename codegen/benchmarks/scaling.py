"""Scaling of the symbolic rigid-body pipeline with the number of joints.

    python -m safegen.benchmarks.scaling [--robots double_pendulum lsr_3dof ur5 panda chain12] [--out DIR]

For serial robots of 2, 3, 6, 7 and 12 DoF (``double_pendulum``, the project's ``lsr_3dof``,
``ur5``, ``panda`` arm with the fingers locked, and ``chain12``: a synthetic 12-DoF serial chain
built with Pinocchio's model-building API, :func:`safegen.benchmarks._cbench.synthetic_chain`),
the script measures

* symbolic build time: the chapter-2 :class:`~safegen.symbolic.manipulator.ManipulatorModel`
  (base parameters by default, viscous friction; CRBA, Coriolis, G, friction and the linearity
  checks) and the CasADi Functions RNEA, M, C, G, Y1+Y2 (one Function, as the controller's
  ``regressors`` kernel) and X; with base parameters the pivoted-QR identification is timed
  separately;
* generated C size (lines, bytes) and gcc -O2 compile time, for the file holding all seven
  quantities and for the controller's regressor kernels alone (``regressors`` + ``X``);
* the per-call time of ``regressors(q, qd) -> (Y1, Y2)`` followed by ``X(q, qd, alpha,
  alpha_dot)`` -- a proxy for the regressor cost of the chapter-2 controller step (in the
  controller, alpha comes from the BLF terms; here alpha and its derivative are free inputs);
  optionally instructions per call with callgrind.

The generated kernels are checked against CasADi's own evaluation before timing.  The table is
printed and written to ``--out`` as ``scaling.md`` / ``scaling.json``.
"""
from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin

from ..errors import SafegenError
from ..rigidbody.base_params import base_manipulator_from_pinocchio, base_parameters
from ..rigidbody.robots import random_configuration
from ..rigidbody.symbolic import SymbolicTree, manipulator_from_pinocchio
from . import _cbench as cb

DEFAULT_ROBOTS = ("double_pendulum", "lsr_3dof", "ur5", "panda", "chain12")
#: The timed cases of every robot.
CASES = ("Y1Y2", "X", "Y1Y2+X")
NCHECK = 4


@dataclass
class ScalingRobot:
    """Symbolic functions of one robot and how long they took to build."""

    name: str
    model: pin.Model
    ident: str
    params: str
    nparams: int
    functions: dict[str, ca.Function] = field(default_factory=dict)
    build_s: dict[str, float] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return self.model.nv

    @property
    def kernels(self) -> list[ca.Function]:
        return [self.functions["Y1Y2"], self.functions["X"]]


@contextmanager
def _timed(into: dict[str, float], name: str):
    """Store the wall-clock duration of the ``with`` block as ``into[name]`` (seconds)."""
    t0 = time.perf_counter()
    yield
    into[name] = time.perf_counter() - t0


def build_symbolic(name: str, params: str = "base") -> ScalingRobot:
    """Build the chapter-2 model and the seven CasADi Functions of ``name``, timing each step.

    params: "base" (theta = base parameters, :func:`base_manipulator_from_pinocchio`) or "full"
    (10 inertial parameters per body).  Viscous friction in both; forward dynamics not built.
    """
    if params not in ("base", "full"):
        raise cb.BenchmarkError(f"params must be 'base' or 'full', got '{params}'")
    model = cb.benchmark_robot(name)
    ident = cb.c_ident(name)
    times: dict[str, float] = {}
    if params == "base":
        with _timed(times, "base_parameter_qr"):
            base = base_parameters(model)
        with _timed(times, "model"):
            manip, _ = base_manipulator_from_pinocchio(model, name=ident, base=base, forward_dynamics="solve")
        theta_full = ca.mtimes(ca.DM(base.E), manip.theta)
    else:
        with _timed(times, "model"):
            manip = manipulator_from_pinocchio(model, name=ident, forward_dynamics="solve")
        theta_full = manip.theta
    n, q, qd, th = manip.n, manip.q, manip.qd, manip.theta
    qdd, alpha, alpha_dot = ca.SX.sym("qdd", n), ca.SX.sym("alpha", n), ca.SX.sym("alpha_dot", n)
    fns: dict[str, ca.Function] = {}
    with _timed(times, "RNEA"):
        tree = SymbolicTree.from_model(model, q=q)
        fns["RNEA"] = ca.Function(f"{ident}_rnea", [q, qd, qdd, th], [tree.rnea(qd, qdd, theta_full[: 10 * n])],
                                  ["q", "qd", "qdd", "theta"], ["tau"])
    with _timed(times, "M"):
        fns["M"] = ca.Function(f"{ident}_M", [q, th], [ca.densify(manip.M)], ["q", "theta"], ["M"])
    with _timed(times, "C"):
        fns["C"] = ca.Function(f"{ident}_C", [q, qd, th], [ca.densify(manip.C)], ["q", "qd", "theta"], ["C"])
    with _timed(times, "G"):
        fns["G"] = ca.Function(f"{ident}_G", [q, th], [ca.densify(manip.G)], ["q", "theta"], ["G"])
    with _timed(times, "Y1Y2"):
        fns["Y1Y2"] = ca.Function(f"{ident}_regressors", [q, qd], [manip.Y1(), manip.Y2()], ["q", "qd"],
                                  ["Y1", "Y2"])
    with _timed(times, "X"):
        fns["X"] = ca.Function(f"{ident}_X", [q, qd, alpha, alpha_dot], [manip.X(alpha, alpha_dot)],
                               ["q", "qd", "alpha", "alpha_dot"], ["X"])
    return ScalingRobot(name, model, ident, params, manip.m, fns, times)


def sample_inputs(robot: ScalingRobot, nsamples: int, seed: int) -> dict[str, np.ndarray]:
    """q in the joint limits, qd in [-2, 2], alpha = qd + U[-0.5, 0.5], alpha_dot in [-5, 5]."""
    rng = np.random.default_rng(seed)
    n = robot.n
    qd = rng.uniform(-2.0, 2.0, (nsamples, n))
    return {"q": random_configuration(robot.model, rng, nsamples), "qd": qd,
            "alpha": qd + rng.uniform(-0.5, 0.5, (nsamples, n)), "alpha_dot": rng.uniform(-5.0, 5.0, (nsamples, n))}


def c_facts(path: Path) -> dict:
    text = path.read_text()
    return {"file": path.name, "lines": text.count("\n"), "bytes": len(text.encode())}


def generate_and_compile(robot: ScalingRobot, folder: Path, c_opt: str) -> tuple[Path, dict]:
    """Write ``<ident>_all.c`` (all seven quantities) and ``<ident>_kernels.c`` (Y1Y2 + X), compile
    both with gcc ``c_opt`` (timed); returns the kernels object and the size/compile facts."""
    gcc = cb.require_tool("gcc", "install gcc to compile the generated C")
    order = ("RNEA", "M", "C", "G", "Y1Y2", "X")
    all_c, _ = cb.casadi_c_file([robot.functions[k] for k in order], f"{robot.ident}_all", folder)
    ker_c, _ = cb.casadi_c_file(robot.kernels, f"{robot.ident}_kernels", folder)
    facts = {"all": c_facts(all_c), "kernels": c_facts(ker_c)}
    for key, src in (("all", all_c), ("kernels", ker_c)):
        obj = src.with_suffix(".o")
        facts[key]["gcc_seconds"] = cb.run_compiler([gcc, *cb.c_flags(c_opt), "-c", str(src), "-o", str(obj)])
        facts[key]["object_text_bytes"] = _text_size(obj)
    facts["casadi_instructions"] = {k: int(robot.functions[k].n_instructions()) for k in order}
    return ker_c.with_suffix(".o"), facts


def _text_size(obj: Path) -> int | None:
    """Machine-code bytes (.text) of an object file, from ``size`` when available."""
    exe = shutil.which("size")
    if exe is None:
        return None
    out = subprocess.run([exe, str(obj)], capture_output=True, text=True, check=False).stdout.splitlines()
    return int(out[1].split()[0]) if len(out) > 1 else None


def robot_cases(robot: ScalingRobot) -> list[cb.CCase]:
    args = {k: f"{robot.ident}_{k}" for k in ("q", "qd", "alpha", "alpha_dot")}
    reg = cb.CasadiCall(robot.functions["Y1Y2"], (args["q"], args["qd"]))
    x = cb.CasadiCall(robot.functions["X"], tuple(args[k] for k in ("q", "qd", "alpha", "alpha_dot")))
    return [cb.CCase("Y1Y2", (reg,)), cb.CCase("X", (x,)), cb.CCase("Y1Y2+X", (reg, x))]


def build_program(robots: list[ScalingRobot], inputs: dict[str, dict], objects: list[Path], folder: Path,
                  c_opt: str) -> Path:
    """The C timing program of all robots' regressor kernels."""
    gcc = cb.require_tool("gcc", "install gcc to compile the generated C")
    cb.write_if_changed(folder / "sgb_harness.h", cb.HARNESS_H)
    includes, blocks, table, all_cases = [], [], [], []
    for rb in robots:
        cb.write_if_changed(folder / f"{rb.ident}_inputs.h", cb.inputs_header(rb.ident, inputs[rb.name]))
        includes += [f"{rb.ident}_kernels.h", f"{rb.ident}_inputs.h"]
        cases = robot_cases(rb)
        all_cases += cases
        blocks.append(cb.c_robot_block(rb.ident, cases, f"{rb.ident.upper()}_NS"))
        table.append((rb.ident, f"{rb.ident.upper()}_NS", len(cases)))
    driver = cb.write_if_changed(folder / "bench_scaling.c",
                                 cb.c_driver(includes, blocks, table, cb.casadi_work_sizes(all_cases)))
    exe = folder / "bench_scaling"
    cb.run_compiler([gcc, *cb.c_flags(c_opt), str(driver), *map(str, objects), "-lm", "-o", str(exe)])
    return exe


def verify(robot: ScalingRobot, inputs: dict[str, np.ndarray], exe: Path, rtol: float) -> dict[str, float]:
    """Generated C vs CasADi's evaluation of the same Functions on the first samples."""
    out = cb.parse_check(cb.run_program([str(exe), "check", robot.ident, str(NCHECK)]))
    errors = {}
    for case in robot_cases(robot):
        ref = []
        for s in range(NCHECK):
            vals = []
            for call in case.calls:
                f = call.function
                args = [inputs[name[len(robot.ident) + 1:]][s] for name in call.inputs]
                res = f(*args)
                res = res if isinstance(res, (list, tuple)) else [res]
                vals += [np.asarray(ca.DM(r).nonzeros()) for r in res]
            ref.append(np.concatenate(vals))
        errors[case.name] = cb.rel_error(out[case.name], np.array(ref))
    bad = {k: v for k, v in errors.items() if not v <= rtol}
    if bad:
        raise cb.BenchmarkError(f"{robot.name}: generated C and CasADi disagree: {bad}")
    return errors


def markdown(records: list[dict], meta: dict) -> str:
    """The Markdown report of the scaling study."""
    with_ir = any(r.get("instructions_per_call") for r in records)
    header = ["robot", "n", f"theta ({meta['settings']['params']})", "symbolic build s (of which Y1,Y2,X)",
              "C lines, all 7", "C KiB, all 7", "gcc -O2 s, all 7", "C lines, kernels", "gcc -O2 s, kernels",
              "kernel ops (CasADi)", "Y1+Y2+X ns/call, median (min)"]
    if with_ir:
        header.append("Y1+Y2+X instructions/call")
    rows = []
    for r in records:
        f, b = r["generated_c"], r["build_s"]
        line = [r["robot"], r["n"], r["nparams"], f"{r['build_total_s']:.2f} ({b['Y1Y2'] + b['X']:.2f})",
                f["all"]["lines"], f"{f['all']['bytes'] / 1024:.0f}", f"{f['all']['gcc_seconds']:.1f}",
                f["kernels"]["lines"], f"{f['kernels']['gcc_seconds']:.1f}",
                f["casadi_instructions"]["Y1Y2"] + f["casadi_instructions"]["X"], cb.fmt_ns(r["timing"]["Y1Y2+X"])]
        if with_ir:
            line.append(f"{r['instructions_per_call']:.0f}" if r.get("instructions_per_call") else "-")
        rows.append(line)
    s, m = meta["settings"], meta["machine"]
    notes = [
        "",
        "- robots: " + "; ".join(f"{r['robot']}: {r['description']}" for r in records),
        f"- theta: {s['params']} parameters with viscous friction; symbolic build = chapter-2 model (CRBA, "
        "Coriolis, G, friction, linearity checks) + the CasADi Functions RNEA, M, C, G, Y1+Y2, X"
        + ("; the base-parameter QR is not included (JSON: base_parameter_qr)" if s["params"] == "base" else ""),
        "- all 7 = one C file with RNEA, M, C, G, regressors (Y1, Y2) and X; kernels = regressors + X only "
        f"(what the timing program links); `gcc {' '.join(cb.c_flags(s['c_opt']))} -c`, one compile each",
        f"- timing: Y1+Y2+X = regressors(q, qd) then X(q, qd, alpha, alpha_dot), {s['samples']} random inputs "
        f"cycled; {s['batches']} batches of ~{s['batch_ms']:g} ms x {s['rounds']} rounds; median (min) over batches",
        f"- machine: {m['cpu']}, {m['cores']} cores shared with other jobs; casadi {m['casadi']}, {m['gcc']}",
    ]
    return ("# Scaling of the symbolic rigid-body pipeline\n\n" + cb.markdown_table(header, rows)
            + "\n".join(notes) + "\n")


def describe(name: str, model: pin.Model) -> str:
    if name.startswith("chain"):
        return f"synthetic {model.nv}-DoF serial chain (Pinocchio model-building API, z/y axes alternating)"
    if name == "panda":
        return "Franka Panda arm, finger joints locked"
    return f"example-robot-data/project URDF '{name}'"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m safegen.benchmarks.scaling", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", nargs="+", default=list(DEFAULT_ROBOTS),
                    help="robot names (panda = arm only; chainN = synthetic N-DoF serial chain)")
    ap.add_argument("--params", choices=("base", "full"), default="base", help="parameter vector (default base)")
    ap.add_argument("--out", type=Path, default=cb.DEFAULT_OUT, help="report folder (default runs/benchmarks)")
    ap.add_argument("--build", type=Path, help="build folder (default OUT/build/scaling)")
    ap.add_argument("--samples", type=int, default=32, help="random inputs, cycled through (default 32)")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--rounds", type=int, default=5, help="program runs per robot (default 5)")
    ap.add_argument("--batches", type=int, default=21, help="batches per case and round (default 21)")
    ap.add_argument("--batch-ms", type=float, default=4.0, help="target batch duration in ms (default 4)")
    ap.add_argument("--c-opt", default="-O2", help="optimisation flag for the generated C (default -O2)")
    ap.add_argument("--rtol", type=float, default=1e-9, help="verification tolerance (default 1e-9)")
    ap.add_argument("--no-callgrind", action="store_true", help="skip the callgrind instruction counts")
    ap.add_argument("--callgrind-calls", type=int, default=200, help="calls per callgrind count (default 200)")
    return ap.parse_args(argv)


def run(args: argparse.Namespace, log=print) -> dict:
    """The whole study; returns the JSON report (also written to ``args.out``)."""
    build = args.build or args.out / "build" / "scaling"
    build.mkdir(parents=True, exist_ok=True)
    meta = {"machine": cb.machine_info(),
            "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}}
    robots, inputs, objects, records = [], {}, [], []
    for name in args.robots:
        log(f"{name}: symbolic build ({args.params} parameters)")
        rb = build_symbolic(name, args.params)
        log(f"{name}: n={rb.n}, {rb.nparams} parameters, built in {sum(rb.build_s.values()):.2f} s; generating C")
        obj, facts = generate_and_compile(rb, build, args.c_opt)
        log(f"{name}: gcc {args.c_opt}: all 7 {facts['all']['gcc_seconds']:.1f} s, kernels "
            f"{facts['kernels']['gcc_seconds']:.1f} s")
        robots.append(rb)
        inputs[name] = sample_inputs(rb, args.samples, args.seed)
        objects.append(obj)
        build_total = sum(v for k, v in rb.build_s.items() if k != "base_parameter_qr")
        records.append({"robot": name, "description": describe(name, rb.model), "n": rb.n, "nparams": rb.nparams,
                        "build_s": rb.build_s, "build_total_s": build_total, "generated_c": facts})
    exe = build_program(robots, inputs, objects, build, args.c_opt)
    for rb, rec in zip(robots, records):
        rec["verification"] = verify(rb, inputs[rb.name], exe, args.rtol)
        log(f"{rb.name}: generated C vs CasADi max rel. error {max(rec['verification'].values()):.1e}")
    log(f"timing: {args.rounds} rounds x {args.batches} batches of ~{args.batch_ms:g} ms")
    raw: dict[str, dict[str, list[float]]] = {rb.name: {} for rb in robots}
    for r in range(args.rounds):
        for rb in robots:
            for case, values in cb.time_cases(exe, rb.ident, args.batches, args.batch_ms * 1e6).items():
                raw[rb.name].setdefault(case, []).extend(values)
        log(f"  round {r + 1}/{args.rounds} done")
    for rb, rec in zip(robots, records):
        rec["timing"] = {c: cb.summarize(v) for c, v in raw[rb.name].items()}
        if not args.no_callgrind:
            rec["instructions_per_call"] = cb.callgrind_instructions(exe, rb.ident, "Y1Y2+X", args.callgrind_calls)
            log(f"  callgrind {rb.name}: {rec['instructions_per_call']:.0f} instructions/call")
    meta["machine"]["loadavg_end"] = cb.load_average()
    report = {"meta": meta, "robots": records, "raw_ns_per_call": raw}
    md = markdown(records, meta)
    cb.write_report(args.out, "scaling", md, report)
    log("")
    log(md)
    log(f"wrote {args.out / 'scaling.md'} and {args.out / 'scaling.json'}")
    return report


def main(argv: list[str] | None = None) -> int:
    try:
        run(parse_args(argv))
    except SafegenError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
