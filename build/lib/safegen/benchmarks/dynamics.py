"""Generated C (CasADi) vs Pinocchio: RNEA, mass matrix, gravity and joint-torque regressor.

    python -m safegen.benchmarks.dynamics [--robots ur5 panda] [--out DIR]

For each robot (``panda`` = arm only, the two finger joints locked: 7 DoF) the script

1. builds with :class:`safegen.rigidbody.symbolic.SymbolicTree`, as CasADi SX Functions,
   ``rnea(q, qd, qdd) -> tau`` with the robot's true inertial parameters substituted as numeric
   constants (comparable to ``pinocchio::rnea`` on a fixed model), ``M(q)`` (symbolic CRBA, full
   n x n), ``Mtri(q)`` (its lower triangle only), ``G(q)`` and the joint-torque regressor
   ``Y(q, qd, qdd)`` (n x 10n, full parameter vector, Pinocchio's column order);
2. generates C with :func:`safegen.export.casadi_source`, compiles it with gcc (C99, -O2 by
   default) into a timing program, and a C++ program (g++ -O2 -DNDEBUG, against the ``pin``
   wheel's headers and ``libpinocchio_default.so``, rpath set) that builds the *same*
   ``pinocchio::Model`` from exact constants and times ``rnea``, ``crba`` (LOCAL and WORLD
   conventions, upper triangle as Pinocchio returns it; a WORLD variant also fills the lower
   triangle), ``computeGeneralizedGravity`` and ``computeJointTorqueRegressor``;
3. checks once, on the benchmark inputs, that generated C, C++ Pinocchio and Python Pinocchio
   agree (relative 1e-9) -- and refuses to time otherwise;
4. times both programs on identical random inputs (see :mod:`safegen.benchmarks._cbench` for the
   batch/round methodology), optionally counts instructions with callgrind, and writes
   ``dynamics.md`` / ``dynamics.json`` to ``--out`` (default ``runs/benchmarks/``).

Pinocchio's M time is that of the faster crba convention *without* the symmetric fill (the
most favourable reading for Pinocchio); the generated M is compared both as a full matrix and
as the lower triangle.  ``--pin-header-only`` adds a third program in which Pinocchio's
algorithms are compiled from the headers at the same -O2 instead of taken from the wheel's
library (template instantiation off), to show how much the comparison depends on that build.
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin

from ..errors import SafegenError
from ..rigidbody.robots import random_configuration
from ..rigidbody.symbolic import SymbolicTree, joint_torque_regressor, true_parameters
from . import _cbench as cb

DEFAULT_ROBOTS = ("ur5", "panda")
#: Generated-C cases of every robot, in order.
GEN_CASES = ("rnea", "M", "Mtri", "G", "Y")
#: Pinocchio cases of every robot, in order.
PIN_CASES = ("rnea", "crba", "crba_world", "crba_world_sym", "gravity", "regressor")
#: Table rows: (quantity, generated case, Pinocchio case; None = the faster crba convention).
COMPARISONS = (
    ("RNEA tau(q, qd, qdd)", "rnea", "rnea"),
    ("M(q), full n x n", "M", None),
    ("M(q), lower triangle", "Mtri", None),
    ("G(q)", "G", "gravity"),
    ("Y(q, qd, qdd), n x 10n", "Y", "regressor"),
)
PIN_LABELS = {"rnea": "rnea", "crba": "crba (LOCAL)", "crba_world": "crba (WORLD)",
              "crba_world_sym": "crba (WORLD) + fill", "gravity": "computeGeneralizedGravity",
              "regressor": "computeJointTorqueRegressor"}
TARGET_RNEA_SPEEDUP = 4.0
NCHECK = 16


# =========================================================================== robots and inputs
@dataclass
class RobotSetup:
    """One benchmarked robot: its model, C identifier, random inputs and CasADi functions."""

    name: str
    model: pin.Model
    ident: str
    inputs: dict[str, np.ndarray]
    functions: dict[str, ca.Function] = field(default_factory=dict)
    build_s: float = 0.0

    @property
    def n(self) -> int:
        return self.model.nv


def sample_inputs(model: pin.Model, nsamples: int, seed: int) -> dict[str, np.ndarray]:
    """q uniform in the joint limits (else [-pi, pi]), qd in [-2, 2], qdd in [-5, 5] rad/s(^2)."""
    rng = np.random.default_rng(seed)
    n = model.nv
    return {"q": random_configuration(model, rng, nsamples), "qd": rng.uniform(-2.0, 2.0, (nsamples, n)),
            "qdd": rng.uniform(-5.0, 5.0, (nsamples, n))}


def dynamics_functions(model: pin.Model, ident: str) -> dict[str, ca.Function]:
    """CasADi Functions rnea, M, Mtri, G (true parameters as constants) and Y, named ``<ident>_<case>``."""
    tree = SymbolicTree.from_model(model)
    n, q = tree.n, tree.q
    qd, qdd = ca.SX.sym("qd", n), ca.SX.sym("qdd", n)
    pi = ca.SX(ca.DM(true_parameters(model, friction="none")))  # numeric: CasADi folds the constants
    M = ca.densify(tree.crba(pi))
    Yf = joint_torque_regressor(model)
    return {
        "rnea": ca.Function(f"{ident}_rnea", [q, qd, qdd], [tree.rnea(qd, qdd, pi)], ["q", "qd", "qdd"], ["tau"]),
        "M": ca.Function(f"{ident}_M", [q], [M], ["q"], ["M"]),
        "Mtri": ca.Function(f"{ident}_Mtri", [q], [ca.tril(M)], ["q"], ["Mtri"]),
        "G": ca.Function(f"{ident}_G", [q], [ca.densify(tree.gravity_torque(pi))], ["q"], ["G"]),
        "Y": ca.Function(f"{ident}_Y", Yf.sx_in(), Yf.call(Yf.sx_in()), ["q", "qd", "qdd"], ["Y"]),
    }


def prepare_robot(name: str, nsamples: int = 64, seed: int = 2024) -> RobotSetup:
    """Load ``name`` (see :func:`_cbench.benchmark_robot`) and build its symbolic functions."""
    model = cb.benchmark_robot(name)
    _check_plain_model(model)
    setup = RobotSetup(name, model, cb.c_ident(name), sample_inputs(model, nsamples, seed))
    t0 = time.perf_counter()
    setup.functions = dynamics_functions(model, setup.ident)
    setup.build_s = time.perf_counter() - t0
    return setup


def _check_plain_model(model: pin.Model) -> None:
    """The symbolic RNEA/CRBA have no armature (rotor inertia); Pinocchio would add it."""
    if np.any(np.asarray(model.armature) != 0.0):
        raise cb.BenchmarkError(f"model '{model.name}' has non-zero armature {list(model.armature)}; the symbolic "
                                "dynamics do not model it, so Pinocchio's results would differ")


# =========================================================================== Python reference
def pinocchio_reference(setup: RobotSetup, nsamples: int) -> dict[str, np.ndarray]:
    """Python Pinocchio on the first ``nsamples`` inputs: tau, M (symmetric), G, Y (per sample)."""
    model, data = setup.model, setup.model.createData()
    out: dict[str, list] = {"tau": [], "M": [], "G": [], "Y": []}
    for s in range(nsamples):
        q, qd, qdd = (setup.inputs[k][s] for k in ("q", "qd", "qdd"))
        out["tau"].append(pin.rnea(model, data, q, qd, qdd).copy())
        M = pin.crba(model, data, q).copy()
        out["M"].append(np.triu(M) + np.triu(M, 1).T)
        out["G"].append(pin.computeGeneralizedGravity(model, data, q).copy())
        out["Y"].append(pin.computeJointTorqueRegressor(model, data, q, qd, qdd).copy())
    return {k: np.array(v) for k, v in out.items()}


def _from_upper(flat: np.ndarray, n: int) -> np.ndarray:
    """Column-major n x n matrices (rows of ``flat``) whose upper triangle is valid -> symmetric."""
    M = flat.reshape(-1, n, n).transpose(0, 2, 1)  # column-major storage
    upper = np.triu(M)
    return upper + np.transpose(np.triu(M, 1), (0, 2, 1))


def _from_lower_nonzeros(flat: np.ndarray, n: int) -> np.ndarray:
    """CasADi nonzeros of a lower-triangular n x n matrix (column-major) -> symmetric matrices."""
    rows, cols = zip(*[(i, j) for j in range(n) for i in range(j, n)])
    M = np.zeros((flat.shape[0], n, n))
    M[:, rows, cols] = flat
    M[:, cols, rows] = flat
    return M


def generated_as_reference(out: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    """Generated-C check outputs in the layout of :func:`pinocchio_reference` (M twice: full, tri)."""
    return {"tau": out["rnea"], "M": out["M"].reshape(-1, n, n).transpose(0, 2, 1),
            "Mtri": _from_lower_nonzeros(out["Mtri"], n), "G": out["G"],
            "Y": out["Y"].reshape(-1, 10 * n, n).transpose(0, 2, 1)}


def pinocchio_as_reference(out: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    """C++ Pinocchio check outputs in the layout of :func:`pinocchio_reference`."""
    return {"tau": out["rnea"], "M_local": _from_upper(out["crba"], n), "M_world": _from_upper(out["crba_world"], n),
            "M_world_sym": out["crba_world_sym"].reshape(-1, n, n).transpose(0, 2, 1), "G": out["gravity"],
            "Y": out["regressor"].reshape(-1, 10 * n, n).transpose(0, 2, 1)}


_REF_KEY = {"tau": "tau", "M": "M", "Mtri": "M", "M_local": "M", "M_world": "M", "M_world_sym": "M", "G": "G",
            "Y": "Y"}


def compare(values: dict[str, np.ndarray], reference: dict[str, np.ndarray]) -> dict[str, float]:
    """Relative error (:func:`_cbench.rel_error`) of every entry of ``values`` against ``reference``."""
    return {k: cb.rel_error(v, reference[_REF_KEY[k]]) for k, v in values.items()}


def assert_agree(errors: dict[str, float], rtol: float, what: str) -> None:
    bad = {k: v for k, v in errors.items() if not v <= rtol}
    if bad:
        raise cb.BenchmarkError(f"{what} disagree beyond rtol={rtol:g}: "
                                + ", ".join(f"{k}: {v:.3g}" for k, v in bad.items()))


# =========================================================================== generated C program
def generated_cases(setup: RobotSetup, prefix: str = "") -> list[cb.CCase]:
    """The :data:`GEN_CASES` of ``setup`` as harness cases named ``<prefix><case>``."""
    args = {"q": f"{setup.ident}_q", "qd": f"{setup.ident}_qd", "qdd": f"{setup.ident}_qdd"}
    out = []
    for case in GEN_CASES:
        f = setup.functions[case]
        out.append(cb.CCase(prefix + case, (cb.CasadiCall(f, tuple(args[n] for n in f.name_in())),)))
    return out


def build_generated_program(setups: list[RobotSetup], folder: Path, c_opt: str = "-O2") -> tuple[Path, dict]:
    """Write the CasADi C of every robot plus the C driver into ``folder`` and compile them.

    Returns the executable and per robot the generated-C facts (lines, bytes, instructions,
    compile seconds); the objects ``<ident>_dyn.o`` are reused by the C++ program.
    """
    gcc = cb.require_tool("gcc", "install gcc to compile the generated C")
    folder.mkdir(parents=True, exist_ok=True)
    cb.write_if_changed(folder / "sgb_harness.h", cb.HARNESS_H)
    objects, includes, blocks, table, facts = [], [], [], [], {}
    all_cases: list[cb.CCase] = []
    for st in setups:
        fns = [st.functions[c] for c in GEN_CASES]
        c_path, _ = cb.casadi_c_file(fns, f"{st.ident}_dyn", folder)
        cb.write_if_changed(folder / f"{st.ident}_inputs.h", cb.inputs_header(st.ident, st.inputs))
        obj = folder / f"{st.ident}_dyn.o"
        seconds = cb.run_compiler([gcc, *cb.c_flags(c_opt), "-c", str(c_path), "-o", str(obj)])
        text = c_path.read_text()
        facts[st.name] = {"c_file": c_path.name, "c_lines": text.count("\n"), "c_bytes": len(text.encode()),
                          "gcc_seconds": seconds, "symbolic_build_s": st.build_s,
                          "casadi_instructions": {c: int(st.functions[c].n_instructions()) for c in GEN_CASES}}
        objects.append(obj)
        includes += [f"{st.ident}_dyn.h", f"{st.ident}_inputs.h"]
        cases = generated_cases(st)
        all_cases += cases
        blocks.append(cb.c_robot_block(st.ident, cases, f"{st.ident.upper()}_NS"))
        table.append((st.ident, f"{st.ident.upper()}_NS", len(cases)))
    driver = cb.write_if_changed(folder / "bench_gen.c",
                                 cb.c_driver(includes, blocks, table, cb.casadi_work_sizes(all_cases)))
    exe = folder / "bench_gen"
    cb.run_compiler([gcc, *cb.c_flags(c_opt), str(driver), *map(str, objects), "-lm", "-o", str(exe)])
    return exe, facts


def check_generated(setup: RobotSetup, exe: Path, ncheck: int = NCHECK) -> dict[str, np.ndarray]:
    """Generated-C outputs on the first ``ncheck`` samples, in the reference layout."""
    out = cb.parse_check(cb.run_program([str(exe), "check", setup.ident, str(ncheck)]))
    missing = [c for c in GEN_CASES if c not in out]
    if missing:
        raise cb.BenchmarkError(f"{exe.name} printed no check output for {missing}")
    return generated_as_reference(out, setup.n)


def verify_generated_against_python(setup: RobotSetup, exe: Path, rtol: float = 1e-9,
                                    ncheck: int = NCHECK) -> dict[str, float]:
    """Relative errors of the generated C against Python Pinocchio; raises beyond ``rtol``."""
    errors = compare(check_generated(setup, exe, ncheck), pinocchio_reference(setup, ncheck))
    assert_agree(errors, rtol, f"{setup.name}: generated C and Python Pinocchio")
    return errors


# =========================================================================== Pinocchio C++ program
_JOINTS = {"JointModelRX": "pinocchio::JointModelRX()", "JointModelRY": "pinocchio::JointModelRY()",
           "JointModelRZ": "pinocchio::JointModelRZ()", "JointModelPX": "pinocchio::JointModelPX()",
           "JointModelPY": "pinocchio::JointModelPY()", "JointModelPZ": "pinocchio::JointModelPZ()"}
_UNALIGNED = {"JointModelRevoluteUnaligned": "pinocchio::JointModelRevoluteUnaligned",
              "JointModelPrismaticUnaligned": "pinocchio::JointModelPrismaticUnaligned"}


def _cxx_joint(jmodel) -> str:
    short = jmodel.shortname()
    if short in _JOINTS:
        return _JOINTS[short]
    if short in _UNALIGNED:
        axis = np.asarray(jmodel.extract().axis, dtype=float)
        return f"{_UNALIGNED[short]}({', '.join(cb.c_double(a) for a in axis)})"
    raise cb.BenchmarkError(f"joint type {short} is not supported by the C++ model emitter")


def _cxx_matrix3(values: np.ndarray) -> str:
    return ", ".join(cb.c_double(x) for x in np.asarray(values, float).ravel())  # row-major for <<


def pinocchio_model_cxx(model: pin.Model, fname: str) -> str:
    """C++ function ``void fname(pinocchio::Model&)`` rebuilding ``model``'s kinematic tree and
    inertias from exact constants (joint types, placements, inertias, gravity)."""
    lines = [f"static void {fname}(pinocchio::Model& model) {{",
             "  Eigen::Matrix3d R, I;",
             f"  model.gravity.linear(Eigen::Vector3d({_cxx_matrix3(model.gravity.linear)}));"]
    for jid in range(1, model.njoints):
        place, inertia = model.jointPlacements[jid], model.inertias[jid]
        lines += [
            f"  R << {_cxx_matrix3(place.rotation)};",
            f"  I << {_cxx_matrix3(inertia.inertia)};",
            f"  model.appendBodyToJoint(model.addJoint({int(model.parents[jid])}, {_cxx_joint(model.joints[jid])}, "
            f"pinocchio::SE3(R, Eigen::Vector3d({_cxx_matrix3(place.translation)})), \"{model.names[jid]}\"), "
            f"pinocchio::Inertia({cb.c_double(inertia.mass)}, Eigen::Vector3d({_cxx_matrix3(inertia.lever)}), "
            "pinocchio::Symmetric3(I)), pinocchio::SE3::Identity());",
        ]
    lines.append("}")
    return "\n".join(lines) + "\n"


def cxx_robot_block(setup: RobotSetup) -> str:
    """Namespace ``sgb_<ident>``: the model, inputs as Eigen vectors, one Data and run function per
    Pinocchio case, plus the generated-C cases again as ``gen_<case>`` (same gcc objects) so that
    every Pinocchio batch has a generated-C batch next to it in time (paired measurement)."""
    ident, n = setup.ident, setup.n
    ns = f"{ident.upper()}_NS"
    run = {
        "rnea": "pinocchio::rnea(model, *d[{k}], Q[s], V[s], A[s]);",
        "crba": "pinocchio::crba(model, *d[{k}], Q[s], pinocchio::Convention::LOCAL);",
        "crba_world": "pinocchio::crba(model, *d[{k}], Q[s], pinocchio::Convention::WORLD);",
        "crba_world_sym": ("pinocchio::crba(model, *d[{k}], Q[s], pinocchio::Convention::WORLD);\n"
                           "  d[{k}]->M.triangularView<Eigen::StrictlyLower>() = "
                           "d[{k}]->M.transpose().triangularView<Eigen::StrictlyLower>();"),
        "gravity": "pinocchio::computeGeneralizedGravity(model, *d[{k}], Q[s]);",
        "regressor": "pinocchio::computeJointTorqueRegressor(model, *d[{k}], Q[s], V[s], A[s]);",
    }
    out = {"rnea": ("tau", n), "crba": ("M", n * n), "crba_world": ("M", n * n), "crba_world_sym": ("M", n * n),
           "gravity": ("g", n), "regressor": ("jointTorqueRegressor", 10 * n * n)}
    gen = cb.c_case_parts(f"gen_{ident}", generated_cases(setup, "gen_"), ns)
    parts = [f"namespace sgb_{ident} {{", gen.definitions, pinocchio_model_cxx(setup.model, "build_model"),
             "pinocchio::Model model;", "std::vector<Eigen::VectorXd> Q, V, A;",
             f"pinocchio::Data* d[{len(PIN_CASES)}];"]
    for k, case in enumerate(PIN_CASES):
        parts.append(f"void run_{case}(int s) {{\n  " + run[case].format(k=k) + "\n}")
    entries = [f'  {{"{c}", run_{c}, nullptr, {out[c][1]}}}' for c in PIN_CASES] + list(gen.entries)
    parts.append(f"sgb_case cases[{len(entries)}] = {{\n" + ",\n".join(entries) + "\n};")
    parts += [
        "void init() {",
        "  int s;",
        "  build_model(model);",
        f"  for (s = 0; s < {ns}; ++s) {{",
        f"    Q.emplace_back(Eigen::Map<const Eigen::VectorXd>({ident}_q[s], {n}));",
        f"    V.emplace_back(Eigen::Map<const Eigen::VectorXd>({ident}_qd[s], {n}));",
        f"    A.emplace_back(Eigen::Map<const Eigen::VectorXd>({ident}_qdd[s], {n}));",
        "  }",
        f"  for (int k = 0; k < {len(PIN_CASES)}; ++k) {{ d[k] = new pinocchio::Data(model); cases[k].run(0); }}",
        *[f"  cases[{k}].out = d[{k}]->{out[c][0]}.data();" for k, c in enumerate(PIN_CASES)],
        *gen.init,
        "}",
        f"}}  // namespace sgb_{ident}",
        "",
    ]
    return "\n".join(parts)


def cxx_driver(setups: list[RobotSetup]) -> str:
    """The C++ benchmark program for all robots (links the generated objects too)."""
    head = ["// Generated by safegen.benchmarks.dynamics; do not edit.",
            "#include <vector>",
            '#include "pinocchio/multibody.hpp"',
            '#include "pinocchio/algorithm/rnea.hpp"',
            '#include "pinocchio/algorithm/crba.hpp"',
            '#include "pinocchio/algorithm/regressor.hpp"',
            '#include "sgb_harness.h"']
    head += [f'#include "{st.ident}_{suffix}.h"' for st in setups for suffix in ("dyn", "inputs")]
    all_gen = [c for st in setups for c in generated_cases(st)]
    sz_iw, sz_w = cb.casadi_work_sizes(all_gen)
    head += [f"static casadi_int sgb_iw[{sz_iw}];", f"static double sgb_w[{sz_w}];"]
    ncases = len(PIN_CASES) + len(GEN_CASES)
    table = ",\n".join(f'  {{"{st.ident}", sgb_{st.ident}::init, sgb_{st.ident}::cases, {ncases}, '
                       f"{st.ident.upper()}_NS}}" for st in setups)
    tail = [f"static const sgb_robot sgb_robots[{len(setups)}] = {{\n{table}\n}};",
            "int main(int argc, char** argv) {",
            f"  return sgb_main(argc, argv, sgb_robots, {len(setups)});", "}", ""]
    return "\n".join(head) + "\n\n" + "\n".join(cxx_robot_block(st) for st in setups) + "\n".join(tail)


def build_pinocchio_program(setups: list[RobotSetup], folder: Path, *, shared: bool,
                            force: bool = False) -> tuple[Path, float | None, list[str]]:
    """Compile the C++ program (cached on its sources, the generated objects and the command);
    returns (exe, compile seconds or None when cached, command).  Needs
    :func:`build_generated_program` to have run in ``folder`` (it links ``<ident>_dyn.o``)."""
    cxx = cb.find_pinocchio_cxx()
    src = cb.write_if_changed(folder / "bench_pin.cpp", cxx_driver(setups))
    exe = folder / ("bench_pin" if shared else "bench_pin_header_only")
    objects = [folder / f"{st.ident}_dyn.o" for st in setups]
    missing = [o.name for o in objects if not o.exists()]
    if missing:
        raise cb.BenchmarkError(f"generated objects {missing} missing in {folder}; build the C program first")
    cmd = cxx.compile_command(src, exe, shared=shared, extra_inputs=[str(o) for o in objects])
    headers = [folder / "sgb_harness.h"] + [folder / f"{st.ident}_{x}.h" for st in setups for x in ("dyn", "inputs")]
    return exe, cb.build_cached(cmd, [src, *headers, *objects], exe, force), cmd


def check_pinocchio(setup: RobotSetup, exe: Path, ncheck: int = NCHECK) -> tuple[dict, dict]:
    """C++ program outputs on the first ``ncheck`` samples: (Pinocchio in the reference layout,
    its ``gen_*`` cases in the generated layout)."""
    out = cb.parse_check(cb.run_program([str(exe), "check", setup.ident, str(ncheck)]))
    missing = [c for c in PIN_CASES + tuple("gen_" + g for g in GEN_CASES) if c not in out]
    if missing:
        raise cb.BenchmarkError(f"{exe.name} printed no check output for {missing}")
    gen = generated_as_reference({g: out["gen_" + g] for g in GEN_CASES}, setup.n)
    return pinocchio_as_reference(out, setup.n), gen


def verify(setup: RobotSetup, gen_exe: Path, pin_programs: dict[str, Path], rtol: float) -> dict:
    """Once, before timing: generated C vs C++ Pinocchio, C++ vs Python Pinocchio, and the C++
    program's copy of the generated kernels vs the C program (bit-identical).  Raises on mismatch."""
    ref = pinocchio_reference(setup, NCHECK)
    gen = check_generated(setup, gen_exe)
    record: dict = {"robot": setup.name, "samples": NCHECK}
    for label, exe in pin_programs.items():
        pin_out, gen_copy = check_pinocchio(setup, exe)
        vs_py = compare(pin_out, ref)
        assert_agree(vs_py, rtol, f"{setup.name}: C++ ({label}) and Python Pinocchio")
        record[f"{label}_vs_python"] = vs_py
        same = {k: cb.rel_error(gen_copy[k], gen[k]) for k in gen}
        assert_agree(same, 0.0, f"{setup.name}: generated kernels in the C and the C++ ({label}) program")
        if label == "pinocchio":
            pin_ref = {"tau": pin_out["tau"], "M": pin_out["M_local"], "G": pin_out["G"], "Y": pin_out["Y"]}
            record["generated_vs_pinocchio"] = compare(gen, pin_ref)
            assert_agree(record["generated_vs_pinocchio"], rtol, f"{setup.name}: generated C and C++ Pinocchio")
    record["generated_vs_python"] = compare(gen, ref)
    return record


# =========================================================================== measuring
def measure(programs: dict[str, Path], setups: list[RobotSetup], rounds: int, batches: int,
            batch_ns: float, log=print) -> dict[str, dict[str, dict[str, list[float]]]]:
    """{program: {robot: {case: ns per call of every batch}}}.  Programs alternate within a round
    (order reversed every other round); within a program run the cases interleave batch by batch,
    so index b of two cases of the same program are adjacent in time (paired)."""
    out = {p: {st.name: {} for st in setups} for p in programs}
    labels = list(programs)
    for r in range(rounds):
        for st in setups:
            for label in labels if r % 2 == 0 else labels[::-1]:
                res = cb.time_cases(programs[label], st.ident, batches, batch_ns)
                for case, values in res.items():
                    out[label][st.name].setdefault(case, []).extend(values)
        log(f"  round {r + 1}/{rounds} done")
    return out


def count_instructions(programs: dict[str, Path], setups: list[RobotSetup], calls: int,
                       log=print) -> dict[str, dict[str, dict[str, float]]]:
    """{program: {robot: {case: instructions per call}}} with callgrind (generated cases from the
    C program, Pinocchio cases from the C++ programs)."""
    out: dict = {}
    for label, exe in programs.items():
        cases = GEN_CASES if label == "generated" else PIN_CASES
        out[label] = {}
        for st in setups:
            out[label][st.name] = {c: cb.callgrind_instructions(exe, st.ident, c, calls) for c in cases}
            log(f"  callgrind {label}/{st.name} done")
    return out


# =========================================================================== reporting
def _best_crba(raw: dict[str, list[float]]) -> str:
    return min(("crba", "crba_world"), key=lambda c: float(np.median(raw[c])))


def comparison_rows(setup: RobotSetup, raw: dict, ir: dict | None) -> list[dict]:
    """One record per table row of ``setup``.

    generated / pinocchio: statistics of the paired batches of the C++ program (``gen_<case>``
    and the Pinocchio case); speedup_paired: median over batches of pinocchio[b] / generated[b];
    speedup_min: min / min; generated_standalone: the same kernel timed in the C program.
    """
    rows = []
    pin_raw = raw["pinocchio"][setup.name]
    for label, gen_case, pin_case in COMPARISONS:
        pc = pin_case or _best_crba(pin_raw)
        g, p = np.asarray(pin_raw["gen_" + gen_case]), np.asarray(pin_raw[pc])
        gs, ps = cb.summarize(g), cb.summarize(p)
        row = {"robot": setup.name, "n": setup.n, "quantity": label, "generated_case": gen_case,
               "pinocchio_case": pc, "generated": gs, "pinocchio": ps,
               "speedup_paired": float(np.median(p / g)), "speedup_min": ps["min_ns"] / gs["min_ns"],
               "generated_standalone": cb.summarize(raw["generated"][setup.name][gen_case])}
        if "pinocchio_header_only" in raw:
            ho = raw["pinocchio_header_only"][setup.name]
            row["pinocchio_header_only"] = cb.summarize(ho[pc])
            row["speedup_paired_header_only"] = float(np.median(np.asarray(ho[pc]) / np.asarray(ho["gen_" + gen_case])))
        if ir:
            row["generated_ir"] = ir["generated"][setup.name][gen_case]
            row["pinocchio_ir"] = ir["pinocchio"][setup.name][pc]
        rows.append(row)
    return rows


def targets(rows: list[dict]) -> list[dict]:
    """The acceptance targets per robot: RNEA >= 4x faster; M no slower than crba."""
    out = []
    for row in rows:
        if row["generated_case"] == "rnea":
            need, what = TARGET_RNEA_SPEEDUP, f"generated RNEA >= {TARGET_RNEA_SPEEDUP:g}x faster than rnea"
        elif row["generated_case"] == "M":
            need, what = 1.0, f"generated M (full) no slower than {PIN_LABELS[row['pinocchio_case']]}"
        else:
            continue
        rec = {"robot": row["robot"], "target": what, "required_speedup": need,
               "speedup_paired": row["speedup_paired"], "speedup_min": row["speedup_min"],
               "holds": row["speedup_paired"] >= need and row["speedup_min"] >= need}
        if "generated_ir" in row:
            rec["instruction_ratio"] = row["pinocchio_ir"] / row["generated_ir"]
        out.append(rec)
    return out


def markdown(rows: list[dict], checks: list[dict], facts: dict, meta: dict) -> str:
    """The Markdown report: results table, targets, verification, generated-code facts, setup."""
    with_ir = any("generated_ir" in r for r in rows)
    with_ho = any("pinocchio_header_only" in r for r in rows)
    header = ["robot", "quantity", "generated C ns/call", "Pinocchio function", "Pinocchio ns/call",
              "speed-up (paired median; min/min)", "generated C, standalone C program"]
    if with_ho:
        header += ["Pinocchio header-only -O2 ns/call (paired speed-up)"]
    if with_ir:
        header += ["instructions/call gen / Pinocchio (ratio)"]
    body = []
    for r in rows:
        line = [r["robot"], r["quantity"], cb.fmt_ns(r["generated"]), PIN_LABELS[r["pinocchio_case"]],
                cb.fmt_ns(r["pinocchio"]), f"{r['speedup_paired']:.2f}x; {r['speedup_min']:.2f}x",
                cb.fmt_ns(r["generated_standalone"])]
        if with_ho:
            line.append(f"{cb.fmt_ns(r['pinocchio_header_only'])} ({r['speedup_paired_header_only']:.2f}x)")
        if with_ir:
            ratio = r["pinocchio_ir"] / r["generated_ir"]
            line.append(f"{r['generated_ir']:.0f} / {r['pinocchio_ir']:.0f} ({ratio:.2f}x)")
        body.append(line)
    text = ["# Generated C (CasADi) vs Pinocchio", "",
            "ns/call: median (min) over all timed batches.", "", cb.markdown_table(header, body)]
    text.append("## Acceptance targets\n")
    for t in targets(rows):
        extra = f", instructions {t['instruction_ratio']:.2f}x" if "instruction_ratio" in t else ""
        text.append(f"- {t['robot']}: {t['target']}: {'HOLDS' if t['holds'] else 'MISSED'} "
                    f"(speed-up {t['speedup_paired']:.2f}x paired median, {t['speedup_min']:.2f}x min/min{extra})")
    text.append("\n## Verification (relative error max |a - b| / max |b| on the first "
                f"{NCHECK} benchmark inputs, tolerance {meta['settings']['rtol']:g})\n")
    for c in checks:
        text.append(f"- {c['robot']}: generated C vs C++ Pinocchio {max(c['generated_vs_pinocchio'].values()):.1e}; "
                    f"C++ vs Python Pinocchio {max(c['pinocchio_vs_python'].values()):.1e}; generated C vs Python "
                    f"Pinocchio {max(c['generated_vs_python'].values()):.1e}")
    text.append("\n## Generated code\n")
    ghead = ["robot", "C lines", "C KiB", "gcc s", "CasADi instructions " + " / ".join(GEN_CASES)]
    grows = [[name, f["c_lines"], f"{f['c_bytes'] / 1024:.0f}", f"{f['gcc_seconds']:.1f}",
              " / ".join(str(f["casadi_instructions"][c]) for c in GEN_CASES)] for name, f in facts.items()]
    text.append(cb.markdown_table(ghead, grows))
    m, s = meta, meta["settings"]
    text.append("## Setup\n")
    text.append(f"- machine: {m['machine']['cpu']}, {m['machine']['cores']} cores shared with other jobs; load average "
                f"{_load(m['machine'].get('loadavg_start'))} at start, {_load(m['machine'].get('loadavg_end'))} at end")
    text.append(f"- generated C: `gcc {' '.join(cb.c_flags(s['c_opt']))}`; Pinocchio: `g++ -std=c++17 -O2 -DNDEBUG` "
                "with PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION, i.e. the algorithms run from the wheel's "
                f"libpinocchio_default.so (rpath); Eigen {m['eigen_version']} headers from `{m['eigen']}`")
    text.append(f"- timing: {s['samples']} random inputs cycled; batches of ~{s['batch_ms']:g} ms; {s['batches']} "
                f"batches x {s['rounds']} rounds per case.  The C++ program also runs the generated kernels (the "
                "same gcc objects, cases `gen_*`) interleaved batch by batch with Pinocchio: the generated and "
                "Pinocchio columns and the paired speed-up come from it; the standalone C program's timings of "
                "the same kernels are shown for comparison")
    text.append("- Pinocchio M: faster of crba LOCAL/WORLD, upper triangle only as Pinocchio returns it (no "
                "symmetric fill); crba (WORLD) + fill is in the JSON.  Instructions: callgrind Ir per call "
                "including libm and libpinocchio")
    src = m["machine"].get("source") or {}
    text.append(f"- casadi {m['machine']['casadi']}, pinocchio {m['machine']['pinocchio']}, {m['machine']['gcc']}; "
                f"safegen commit {src.get('commit')}"
                + (f" + uncommitted {', '.join(src['uncommitted'])}" if src.get("uncommitted") else ""))
    return "\n".join(text) + "\n"


def _load(avg) -> str:
    return "/".join(f"{x:.2f}" for x in avg) if avg else "?"


# =========================================================================== main
def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m safegen.benchmarks.dynamics", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", nargs="+", default=list(DEFAULT_ROBOTS),
                    help="robot names (panda = arm only, fingers locked; chainN = synthetic N-DoF chain)")
    ap.add_argument("--out", type=Path, default=cb.DEFAULT_OUT, help="report folder (default runs/benchmarks)")
    ap.add_argument("--build", type=Path, help="build folder (default OUT/build/dynamics)")
    ap.add_argument("--samples", type=int, default=64, help="random inputs, cycled through (default 64)")
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--rounds", type=int, default=8, help="program runs per robot and program (default 8)")
    ap.add_argument("--batches", type=int, default=25, help="batches per case and round (default 25)")
    ap.add_argument("--batch-ms", type=float, default=4.0, help="target batch duration in ms (default 4)")
    ap.add_argument("--c-opt", default="-O2", help="optimisation flag for the generated C (default -O2)")
    ap.add_argument("--rtol", type=float, default=1e-9, help="verification tolerance (default 1e-9)")
    ap.add_argument("--pin-header-only", action="store_true",
                    help="also time Pinocchio compiled from its headers at -O2 (slow to compile: ~1-2 min)")
    ap.add_argument("--no-callgrind", action="store_true", help="skip the callgrind instruction counts")
    ap.add_argument("--callgrind-calls", type=int, default=2000, help="calls per callgrind count (default 2000)")
    ap.add_argument("--rebuild", action="store_true", help="recompile the C++ programs even if cached")
    return ap.parse_args(argv)


def run(args: argparse.Namespace, log=print) -> dict:
    """The whole benchmark; returns the JSON-serialisable report (also written to ``args.out``)."""
    build = args.build or args.out / "build" / "dynamics"
    build.mkdir(parents=True, exist_ok=True)
    meta = {"machine": cb.machine_info(), "settings": {k: (str(v) if isinstance(v, Path) else v)
                                                        for k, v in vars(args).items()}}
    cxx = cb.find_pinocchio_cxx()  # fail early with a clear message
    meta.update(eigen=str(cxx.eigen), eigen_version=cxx.eigen_version, pinocchio_prefix=str(cxx.prefix))
    log(f"symbolic functions for {', '.join(args.robots)}")
    setups = [prepare_robot(name, args.samples, args.seed) for name in args.robots]
    log(f"generating and compiling C (gcc {args.c_opt}) in {build}")
    gen_exe, facts = build_generated_program(setups, build, args.c_opt)
    programs = {"generated": gen_exe}
    variants = [("pinocchio", True)] + ([("pinocchio_header_only", False)] if args.pin_header_only else [])
    meta["cxx_compile"] = {}
    for label, shared in variants:
        log(f"compiling the Pinocchio C++ program ({label}; cached when unchanged)")
        exe, seconds, cmd = build_pinocchio_program(setups, build, shared=shared, force=args.rebuild)
        programs[label] = exe
        meta["cxx_compile"][label] = {"seconds": seconds, "command": cmd}
    pin_programs = {k: v for k, v in programs.items() if k != "generated"}
    checks = []
    for st in setups:
        checks.append(verify(st, gen_exe, pin_programs, args.rtol))
        log(f"  {st.name}: verified (generated C vs Pinocchio max rel. error "
            f"{max(checks[-1]['generated_vs_pinocchio'].values()):.1e})")
    log(f"timing: {args.rounds} rounds x {args.batches} batches of ~{args.batch_ms:g} ms per case")
    raw = measure(programs, setups, args.rounds, args.batches, args.batch_ms * 1e6, log)
    stats = {p: {r: {c: cb.summarize(v) for c, v in cases.items()} for r, cases in robots.items()}
             for p, robots in raw.items()}
    ir = None
    if not args.no_callgrind:
        log("instruction counts (callgrind)")
        ir = count_instructions(programs, setups, args.callgrind_calls, log)
    rows = [row for st in setups for row in comparison_rows(st, raw, ir)]
    report = {"meta": meta, "rows": rows, "targets": targets(rows), "verification": checks, "generated_code": facts,
              "stats": stats, "instructions": ir, "raw_ns_per_call": raw}
    meta["machine"]["loadavg_end"] = cb.load_average()
    md = markdown(rows, checks, facts, meta)
    cb.write_report(args.out, "dynamics", md, report)
    log("")
    log(md)
    log(f"wrote {args.out / 'dynamics.md'} and {args.out / 'dynamics.json'}")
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
