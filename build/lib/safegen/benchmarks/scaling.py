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

The same three regressors are also built in an *RNEA-based* form (:func:`rnea_regressors`, local
to this benchmark) that avoids differentiating the CRBA mass matrix twice -- the identities

    M v = RNEA(q, 0, v; g = 0),   Mdot v = d/dq[RNEA(q, 0, v; g = 0)] qd,   C qd + G = RNEA(q, qd, 0),

give Y1, Y2 and X as theta-Jacobians of a handful of RNEA passes.  They are checked equal to the
model's regressors and timed next to them (second table).

The generated kernels are checked against CasADi's own evaluation before timing.  The tables are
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
CASES = ("Y1Y2", "X", "Y1Y2+X", "Y1Y2/rnea", "X/rnea", "Y1Y2+X/rnea")
#: Symbolic build steps that make up the reported build time (the rest is reported separately).
BUILD_STEPS = ("model", "RNEA", "M", "C", "G", "Y1Y2", "X")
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
    mdot: str = ""

    @property
    def n(self) -> int:
        return self.model.nv

    @property
    def kernels(self) -> list[ca.Function]:
        """The controller's regressor kernels as the chapter-2 model derives them."""
        return [self.functions["Y1Y2"], self.functions["X"]]

    @property
    def rnea_kernels(self) -> list[ca.Function]:
        """The same kernels in the RNEA-based form (:func:`rnea_regressors`)."""
        return [self.functions["Y1Y2/rnea"], self.functions["X/rnea"]]


@contextmanager
def _timed(into: dict[str, float], name: str):
    """Store the wall-clock duration of the ``with`` block as ``into[name]`` (seconds)."""
    t0 = time.perf_counter()
    yield
    into[name] = time.perf_counter() - t0


def rnea_regressors(tree: SymbolicTree, pi: ca.SX, friction: ca.SX, theta: ca.SX, qd: ca.SX,
                    alpha: ca.SX, alpha_dot: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
    """Y1, Y2 and X of (2.12)/(2.39) as theta-Jacobians of RNEA passes (pi = body parameters as
    an expression in theta, friction = F(qd, theta)):

        Y1 theta = M qd                          = RNEA(q, 0, qd; g = 0)
        Y2 theta = -Mdot qd + C qd + G + F       = RNEA(q, qd, 0) + F - d/dq[RNEA(q, 0, qd; g = 0)] qd
        X theta  = M ad + C qd + G + F - Mdot e2 / 2
                                                 = RNEA(q, qd, ad) + F - d/dq[RNEA(q, 0, e2; g = 0)] qd / 2

    with e2 = qd - alpha held constant in the directional derivative (``ca.jtimes``)."""
    q = tree.q
    zero = ca.SX.zeros(tree.n)
    h = tree.rnea(zero, qd, pi, gravity=False)
    g2 = tree.rnea(qd, zero, pi) + friction - ca.jtimes(h, q, qd)
    e2 = qd - alpha
    x = tree.rnea(qd, alpha_dot, pi) + friction - 0.5 * ca.jtimes(tree.rnea(zero, e2, pi, gravity=False), q, qd)
    return tuple(ca.densify(ca.jacobian(e, theta)) for e in (h, g2, x))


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
    with _timed(times, "rnea_based_Y1Y2X"):
        y1, y2, x = rnea_regressors(tree, theta_full[: 10 * n], manip.friction, th, qd, alpha, alpha_dot)
        fns["Y1Y2/rnea"] = ca.Function(f"{ident}_regressors_rnea", [q, qd], [y1, y2], ["q", "qd"], ["Y1", "Y2"])
        fns["X/rnea"] = ca.Function(f"{ident}_X_rnea", [q, qd, alpha, alpha_dot], [x],
                                    ["q", "qd", "alpha", "alpha_dot"], ["X"])
    return ScalingRobot(name, model, ident, params, manip.m, fns, times, mdot_formulation(manip))


def mdot_formulation(manip) -> str:
    """How this version of :class:`ManipulatorModel` forms dM/dt inside Y2 and X."""
    if getattr(manip, "christoffel", False):
        return "Mdot = C + C^T (Christoffel C)"
    return "Mdot = sum_k dM/dq_k qd_k (symbolic differentiation of M)"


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


def generate_and_compile(robot: ScalingRobot, folder: Path, c_opt: str) -> tuple[list[Path], dict]:
    """Generate and compile (gcc ``c_opt``, timed) ``<ident>_all.c`` -- RNEA, M, C, G, regressors
    (Y1, Y2) and X as the chapter-2 model derives them -- and ``<ident>_rnea_kernels.c`` (the
    RNEA-based regressors).  The size of the model's kernels alone (regressors + X) is measured
    on their generated text, not compiled separately (they are ~95 % of the ``all`` file).
    Returns the two objects and the facts."""
    from ..export import casadi_source

    gcc = cb.require_tool("gcc", "install gcc to compile the generated C")
    order = ("RNEA", "M", "C", "G", "Y1Y2", "X")
    all_c, _ = cb.casadi_c_file([robot.functions[k] for k in order], f"{robot.ident}_all", folder)
    rnea_c, _ = cb.casadi_c_file(robot.rnea_kernels, f"{robot.ident}_rnea_kernels", folder)
    kernels_text, _ = casadi_source(robot.kernels, f"{robot.ident}_kernels", f"{robot.ident}_kernels_")
    facts = {"all": c_facts(all_c), "kernels": {"lines": kernels_text.count("\n"),
                                                "bytes": len(kernels_text.encode())},
             "rnea_kernels": c_facts(rnea_c)}
    objects = []
    for key, src in (("all", all_c), ("rnea_kernels", rnea_c)):
        obj = src.with_suffix(".o")
        facts[key]["gcc_seconds"] = cb.run_compiler([gcc, *cb.c_flags(c_opt), "-c", str(src), "-o", str(obj)])
        facts[key]["object_text_bytes"] = _text_size(obj)
        objects.append(obj)
    facts["casadi_instructions"] = {k: int(f.n_instructions()) for k, f in robot.functions.items()}
    return objects, facts


def _text_size(obj: Path) -> int | None:
    """Machine-code bytes (.text) of an object file, from ``size`` when available."""
    exe = shutil.which("size")
    if exe is None:
        return None
    out = subprocess.run([exe, str(obj)], capture_output=True, text=True, check=False).stdout.splitlines()
    return int(out[1].split()[0]) if len(out) > 1 else None


def robot_cases(robot: ScalingRobot) -> list[cb.CCase]:
    """The timed cases :data:`CASES`: each formulation's regressors, X, and both in sequence."""
    args = {k: f"{robot.ident}_{k}" for k in ("q", "qd", "alpha", "alpha_dot")}
    cases = []
    for suffix in ("", "/rnea"):
        reg = cb.CasadiCall(robot.functions["Y1Y2" + suffix], (args["q"], args["qd"]))
        x = cb.CasadiCall(robot.functions["X" + suffix], tuple(args[k] for k in ("q", "qd", "alpha", "alpha_dot")))
        cases += [cb.CCase("Y1Y2" + suffix, (reg,)), cb.CCase("X" + suffix, (x,)),
                  cb.CCase("Y1Y2+X" + suffix, (reg, x))]
    return cases


def build_program(robots: list[ScalingRobot], inputs: dict[str, dict], objects: list[Path], folder: Path,
                  c_opt: str) -> Path:
    """The C timing program of all robots' regressor kernels."""
    gcc = cb.require_tool("gcc", "install gcc to compile the generated C")
    cb.write_if_changed(folder / "sgb_harness.h", cb.HARNESS_H)
    includes, blocks, table, all_cases = [], [], [], []
    for rb in robots:
        cb.write_if_changed(folder / f"{rb.ident}_inputs.h", cb.inputs_header(rb.ident, inputs[rb.name]))
        includes += [f"{rb.ident}_all.h", f"{rb.ident}_rnea_kernels.h", f"{rb.ident}_inputs.h"]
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
    """Generated C vs CasADi's evaluation of the same Functions on the first samples, and the
    RNEA-based regressors vs the model's (key ``rnea_vs_model``); raises beyond ``rtol``."""
    out = cb.parse_check(cb.run_program([str(exe), "check", robot.ident, str(NCHECK)]))
    errors = {}
    for case in robot_cases(robot):
        ref = []
        for s in range(NCHECK):
            vals = []
            for call in case.calls:
                args = [inputs[name[len(robot.ident) + 1:]][s] for name in call.inputs]
                res = call.function.call([ca.DM(a) for a in args])
                vals += [np.asarray(ca.DM(r).nonzeros()) for r in res]
            ref.append(np.concatenate(vals))
        errors[case.name] = cb.rel_error(out[case.name], np.array(ref))
    errors["rnea_vs_model"] = cb.rel_error(out["Y1Y2+X/rnea"], out["Y1Y2+X"])
    bad = {k: v for k, v in errors.items() if not v <= rtol}
    if bad:
        raise cb.BenchmarkError(f"{robot.name}: generated C, CasADi and the two formulations disagree: {bad}")
    return errors


def markdown(records: list[dict], meta: dict) -> str:
    """The Markdown report of the scaling study: the pipeline as is, then the RNEA-based kernels."""
    s, m = meta["settings"], meta["machine"]
    with_ir = any(r.get("instructions") for r in records)
    head1 = ["robot", "n", f"theta ({s['params']})", "symbolic build s (of which Y1, Y2, X)", "C lines, all 7",
             "C KiB, all 7", "machine code KiB, all 7", "gcc -O2 s, all 7", "C lines, kernels", "kernel ops (CasADi)",
             "Y1+Y2+X ns/call, median (min)"] + (["Y1+Y2+X instructions/call"] if with_ir else [])
    head2 = ["robot", "n", "kernel ops (CasADi)", "ops vs model", "C lines", "machine code KiB", "gcc -O2 s",
             "Y1+Y2+X ns/call, median (min)", "speed-up vs model"] + (["instructions/call"] if with_ir else [])
    rows1, rows2 = [], []
    for r in records:
        f, b, ops = r["generated_c"], r["build_s"], r["generated_c"]["casadi_instructions"]
        model_ops, rnea_ops = ops["Y1Y2"] + ops["X"], ops["Y1Y2/rnea"] + ops["X/rnea"]
        t_model, t_rnea = r["timing"]["Y1Y2+X"], r["timing"]["Y1Y2+X/rnea"]
        ir = r.get("instructions") or {}
        rows1.append([r["robot"], r["n"], r["nparams"], f"{r['build_total_s']:.2f} ({b['Y1Y2'] + b['X']:.2f})",
                      f["all"]["lines"], f"{f['all']['bytes'] / 1024:.0f}", _kib(f["all"]["object_text_bytes"]),
                      f"{f['all']['gcc_seconds']:.1f}",
                      f["kernels"]["lines"], model_ops, cb.fmt_ns(t_model)]
                     + ([f"{ir['Y1Y2+X']:.0f}"] if with_ir else []))
        rows2.append([r["robot"], r["n"], rnea_ops, f"{rnea_ops / model_ops:.2f}", f["rnea_kernels"]["lines"],
                      _kib(f["rnea_kernels"]["object_text_bytes"]), f"{f['rnea_kernels']['gcc_seconds']:.1f}",
                      cb.fmt_ns(t_rnea),
                      f"{t_model['median_ns'] / t_rnea['median_ns']:.1f}x"]
                     + ([f"{ir['Y1Y2+X/rnea']:.0f}"] if with_ir else []))
    src = m.get("source") or {}
    forms = sorted({r["mdot"] for r in records})
    notes = [
        "",
        "- robots: " + "; ".join(f"{r['robot']}: {r['description']}" for r in records),
        f"- Y1, Y2, X as `ManipulatorModel` derives them at commit {src.get('commit')}"
        + (f" + uncommitted {', '.join(src['uncommitted'])}" if src.get("uncommitted") else "")
        + f"; inside Y2 and X: {'; '.join(forms)}",
        f"- theta: {s['params']} parameters with viscous friction.  Symbolic build = chapter-2 model (CRBA, "
        "Coriolis, G, friction, linearity checks) + the CasADi Functions RNEA, M, C, G, Y1+Y2, X"
        + ("; the base-parameter QR is not included (JSON: build_s.base_parameter_qr)" if s["params"] == "base"
           else ""),
        "- all 7 = one C file with RNEA, M, C, G, regressors (Y1, Y2) and X (the timing program links it); kernels "
        f"= regressors + X only, generated but not compiled separately; `gcc {' '.join(cb.c_flags(s['c_opt']))} -c`, "
        "one compile each (wall time on a loaded machine); machine code = .text of the object (`size`)",
        f"- timing: Y1+Y2+X = regressors(q, qd) then X(q, qd, alpha, alpha_dot), {s['samples']} random inputs "
        f"cycled; {s['batches']} batches of ~{s['batch_ms']:g} ms x {s['rounds']} rounds; median (min) over batches"
        + ("; instructions: callgrind Ir per call (incl. libm)" if with_ir else ""),
        f"- machine: {m['cpu']}, {m['cores']} cores shared with other jobs (load average "
        f"{_load(m.get('loadavg_start'))} at start, {_load(m.get('loadavg_end'))} at end); casadi {m['casadi']}, "
        f"{m['gcc']}",
    ]
    alt = ["", "## Same kernels, RNEA-based formulation (benchmark-local, not yet in the pipeline)", "",
           "Y1 theta = RNEA(q, 0, qd; g=0); Y2 theta = RNEA(q, qd, 0) + F - d/dq[RNEA(q, 0, qd; g=0)] qd; "
           "X theta = RNEA(q, qd, ad) + F - d/dq[RNEA(q, 0, qd - alpha; g=0)] qd / 2 (equal to the model's "
           "regressors, checked to the tolerance in the JSON).", "", cb.markdown_table(head2, rows2)]
    return ("# Scaling of the symbolic rigid-body pipeline\n\n" + cb.markdown_table(head1, rows1)
            + "\n".join(notes) + "\n" + "\n".join(alt))


def _kib(nbytes: int | None) -> str:
    return "-" if nbytes is None else f"{nbytes / 1024:.0f}"


def _load(avg) -> str:
    return "/".join(f"{x:.2f}" for x in avg) if avg else "?"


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
        build_total = sum(rb.build_s[k] for k in BUILD_STEPS)
        log(f"{name}: n={rb.n}, {rb.nparams} parameters, built in {build_total:.2f} s; generating and compiling C "
            "(large kernels take minutes)")
        objs, facts = generate_and_compile(rb, build, args.c_opt)
        log(f"{name}: gcc {args.c_opt}: all 7 {facts['all']['gcc_seconds']:.1f} s ({facts['all']['lines']} lines), "
            f"RNEA-based kernels {facts['rnea_kernels']['gcc_seconds']:.1f} s")
        robots.append(rb)
        inputs[name] = sample_inputs(rb, args.samples, args.seed)
        objects += objs
        records.append({"robot": name, "description": describe(name, rb.model), "n": rb.n, "nparams": rb.nparams,
                        "mdot": rb.mdot, "build_s": rb.build_s, "build_total_s": build_total, "generated_c": facts})
    exe = build_program(robots, inputs, objects, build, args.c_opt)
    for rb, rec in zip(robots, records):
        rec["verification"] = verify(rb, inputs[rb.name], exe, args.rtol)
        log(f"{rb.name}: verified (max rel. error {max(rec['verification'].values()):.1e})")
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
            rec["instructions"] = {c: cb.callgrind_instructions(exe, rb.ident, c, args.callgrind_calls)
                                   for c in ("Y1Y2+X", "Y1Y2+X/rnea")}
            log(f"  callgrind {rb.name}: {rec['instructions']}")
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
