"""``safegen check``: generated C against the CasADi/Python reference, at two levels.

1. Per function: every CasADi kernel of the model (controller, plant, scenario) is compiled from
   ``generated/<model>/`` into a shared library, loaded back with ``casadi.external`` and evaluated
   on random inputs next to the original ``casadi.Function``.
2. Closed loop: the scenario runs in the C harness and in the Python reference with the same
   parameters; every logged signal must agree within ``max(atol, rtol * max|ref|, floor)``.

   ``floor`` is the closed loop's own sensitivity: FLOOR_FACTOR times the larger deviation of two C
   runs from x(0) scaled by 1 +- 1e-14 (about 50 ulp) from the nominal C run.  Where the loop contracts, the floor is far below
   ``rtol * max|ref|`` and the plain tolerance decides.  Where it amplifies (adaptive loops do, for
   stretches: the chapter-2 loop amplifies perturbations ~1e7-fold in about 0.6 s around t = 9 s of
   ``blf_cl_2dof``), two implementations that differ only in rounding cannot agree better than that,
   and the check says so instead of failing on rounding.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import casadi as ca
import numpy as np

from . import build
from .results import RunResult
from .simulate import run_python

FUNCTION_RTOL = 1e-12
LOOP_RTOL = 1e-9
LOOP_ATOL = 1e-12
#: relative perturbation of x(0) used to measure the closed loop's sensitivity floor
PERTURBATION = 1e-14
#: the tolerance admits FLOOR_FACTOR x the floor: rounding differs at every step, not only in x(0)
FLOOR_FACTOR = 10.0


@dataclass
class FunctionCheck:
    name: str
    worst_abs: float
    worst_rel: float
    samples: int

    @property
    def ok(self) -> bool:
        return self.worst_rel <= FUNCTION_RTOL


@dataclass
class LoopCheck:
    worst: list[tuple[str, float, float, float]] = field(default_factory=list)  # (col, dev, tol, scale)
    floor: dict = field(default_factory=dict)   # col -> deviation of a perturbed C run from the C run
    status_c: str = ""
    status_py: str = ""
    steps_c: int = 0
    steps_py: int = 0
    monitors_equal: bool = True

    @property
    def ok(self) -> bool:
        return (self.status_c == self.status_py and self.steps_c == self.steps_py and self.monitors_equal
                and all(dev <= tol for _, dev, tol, _ in self.worst))


def model_kernels(model) -> list[tuple[str, ca.Function]]:
    """(library basename, Function) for every kernel generated for ``model``."""
    name = model.name
    out = [(f"{name}_controller_kernels", f) for f in model.controller.kernels(f"{name}_")]
    out.append((f"{name}_plant_kernels", model.plant.deriv_function(f"{name}_plant_xdot")))
    sc = model.scenario
    out.append((f"{name}_scenario_kernels", sc.reference_function(f"{name}_reference")))
    out.append((f"{name}_scenario_kernels", sc.signals_function(f"{name}_signals")))
    if model.sensor is not None:
        out.append((f"{name}_scenario_kernels", model.sensor.function(f"{name}_sensor", model.plant)))
    return out


#: random kernel inputs are drawn from [-INPUT_RANGE, INPUT_RANGE] unless the method narrows them
INPUT_RANGE = 2.0


def sample_inputs(f: ca.Function, sampler, rng) -> list:
    """One random input per argument of ``f``: the method's ``sample_kernel_input`` where it has one
    for this input, else uniform on [-INPUT_RANGE, INPUT_RANGE]."""
    args = []
    for i in range(f.n_in()):
        shape = f.size_in(i)
        val = sampler(f.name(), f.name_in(i), shape, rng) if sampler else None
        args.append(rng.uniform(-INPUT_RANGE, INPUT_RANGE, size=shape) if val is None else val)
    return args


def check_functions(model, samples: int = 200, seed: int = 0, root: Path | None = None) -> list[FunctionCheck]:
    """Evaluate each generated C kernel and its CasADi Function on the same random inputs.

    Inputs are drawn uniformly from [-2, 2] (a method may narrow them with ``sample_kernel_input``),
    so singular points of a barrier are avoided only by chance; relative errors are measured
    against max(1, |reference|).
    """
    build.require_current(model, root, generate=True)     # a user model's sources are generated on demand
    build.make(model, "kernels", root)
    libdir = build.model_dir(model, root) / "build"
    rng = np.random.default_rng(seed)
    results = []
    sampler = getattr(model.controller, "sample_kernel_input", None)
    for lib, f in model_kernels(model):
        ext = ca.external(f.name(), str(libdir / f"{lib}.so"))
        worst_abs = worst_rel = 0.0
        for _ in range(samples):
            args = sample_inputs(f, sampler, rng)
            ref = f(*args)
            try:
                got = ext(*args)
            except RuntimeError:
                # the generated function returned non-zero (a solver that did not converge): agreed
                # if the reference reports the same failure, else a mismatch
                ok_ref = f.stats().get("success", True) if f.is_a("Conic", True) else True
                if ok_ref:
                    worst_abs = worst_rel = float("inf")
                continue
            ref = ref if isinstance(ref, (list, tuple)) else [ref]
            got = got if isinstance(got, (list, tuple)) else [got]
            for r, g in zip(ref, got):
                r, g = np.asarray(r, float), np.asarray(g, float)
                if not np.all(np.isfinite(r)):
                    continue
                d = np.abs(r - g)
                worst_abs = max(worst_abs, float(d.max(initial=0.0)))
                worst_rel = max(worst_rel, float((d / np.maximum(1.0, np.abs(r))).max(initial=0.0)))
        results.append(FunctionCheck(f.name(), worst_abs, worst_rel, samples))
    return results


def signal_scales(model) -> dict[str, list[str]]:
    """column -> columns whose max |value| is its comparison scale.

    The entries of a vector signal share one scale (its largest entry: a structurally zero entry of
    Yf is compared at the scale of Yf, not at its own rounding noise); LogSignal.scale_of names
    another signal (lambda_min is compared at lambda_max).
    """
    from .results import expand

    sizes = {s.name: s.size for s in model.controller.log_signals}
    sizes.update(dict(model.scenario.signal_layout()))
    out = {}
    for name, size in sizes.items():
        cols = expand(name, size)
        for col in cols:
            out[col] = cols
    for sig in model.controller.log_signals:
        if sig.scale_of:
            for col in expand(sig.name, sig.size):
                out[col] = expand(sig.scale_of, sizes[sig.scale_of])
    return out


def compare_runs(rc: RunResult, rp: RunResult, rtol: float = LOOP_RTOL, atol: float = LOOP_ATOL,
                 scales: dict[str, list[str]] | None = None) -> LoopCheck:
    out = LoopCheck(status_c=rc.status, status_py=rp.status, steps_c=rc.steps, steps_py=rp.steps)
    n = min(rc.data.shape[0], rp.data.shape[0])
    scales = scales or {}
    for j, col in enumerate(rp.columns):
        ref = rp.data[:n, j]
        dev = float(np.max(np.abs(rc.data[:n, j] - ref), initial=0.0))
        scale_ref = rp.data[:n, [rp.columns.index(s) for s in scales[col]]] if col in scales else ref
        scale = float(np.max(np.abs(scale_ref), initial=0.0))
        out.worst.append((col, dev, max(atol, rtol * scale), scale))
    if rc.data.shape[0] != rp.data.shape[0]:
        out.worst.append(("<rows>", float(abs(rc.data.shape[0] - rp.data.shape[0])), 0.0, 0.0))
    for name, mc in rc.monitors.items():
        mp = rp.monitors.get(name, {})
        if mc["violations"] != mp.get("violations"):
            out.monitors_equal = False
        dev = float(np.max(np.abs(np.subtract(mc["max_abs"], mp.get("max_abs", mc["max_abs"]))), initial=0.0))
        scale = float(np.max(np.abs(mp.get("max_abs", [0.0])), initial=0.0))
        out.worst.append((f"monitor:{name}.max_abs", dev, max(atol, rtol * scale), scale))
    return out


def perturbed(model, values: Mapping[str, np.ndarray], rel: float = PERTURBATION) -> dict:
    """``values`` with the initial-state parameters scaled by (1 + rel) (plus rel where they are 0)."""
    out = dict(values)
    for name in model.scenario.initial_state:
        v = np.asarray(values[name], float)
        out[name] = v * (1.0 + rel) + rel
    return out


def check_loop(model, values: Mapping[str, np.ndarray], rtol: float = LOOP_RTOL, atol: float = LOOP_ATOL,
               root: Path | None = None, progress=None, floor: bool = True) -> tuple[LoopCheck, RunResult, RunResult]:
    """C vs Python closed loop; with ``floor`` also C vs C from a perturbed x(0) (the loop's sensitivity)."""
    rc = build.run_c(model, values, root=root)
    rp = run_python(model, values, progress=progress)
    scales = signal_scales(model)
    lc = compare_runs(rc, rp, rtol, atol, scales)
    if floor:
        _apply_sensitivity_floor(lc, model, values, rc, PERTURBATION, rtol, atol, scales, root=root)
    return lc, rc, rp


def _apply_sensitivity_floor(lc: LoopCheck, model, values, nominal: RunResult, rel: float, rtol: float,
                             atol: float, scales, root: Path | None = None, precision: str = "double") -> None:
    """Raise each signal's tolerance in ``lc`` to the loop's own sensitivity: FLOOR_FACTOR x the deviation
    from ``nominal`` of C runs whose x(0) is scaled by 1 +- ``rel`` (runs that end differently are skipped)."""
    for r in (rel, -rel):
        rq = build.run_c(model, perturbed(model, values, r), root=root, precision=precision)
        if rq.status == nominal.status and rq.data.shape == nominal.data.shape:
            for col, dev, _, _ in compare_runs(rq, nominal, rtol, atol, scales).worst:
                lc.floor[col] = max(lc.floor.get(col, 0.0), FLOOR_FACTOR * dev)
    lc.worst = [(col, dev, max(tol, lc.floor.get(col, 0.0)), scale) for col, dev, tol, scale in lc.worst]


# ------------------------------------------------------------------ single precision
#: a float kernel may deviate from the double Function by KERNEL_FACTOR x (its measured sensitivity to a
#: relative input perturbation of float's epsilon + float's epsilon): each operation of a kernel rounds, and
#: the measured worst kernel (the BLF terms of blf_cl_2dof, cancellation in the backstepping law) reaches
#: 30 x that figure
KERNEL_FACTOR = 100.0
#: random perturbations per sample that measure a kernel's sensitivity (the worst of them counts)
SENSITIVITY_DRAWS = 4


def call_kernel(lib, f: ca.Function, inputs: list[np.ndarray], dtype) -> list[np.ndarray] | None:
    """Evaluate the generated kernel ``f.name()`` of the shared library ``lib`` (ctypes) in ``dtype``;
    None when it returns non-zero (e.g. a QP that did not converge)."""
    from .controller import Kernel

    return Kernel(lib, f, dtype).evaluate(*inputs)


@dataclass
class SingleFunctionCheck:
    """A float kernel against its double Function: worst deviation relative to max(1, |ref|) and the
    tolerance KERNEL_FACTOR x (the kernel's sensitivity to relative input changes of float's epsilon
    + float's epsilon), both as the worst ratio over the samples."""

    name: str
    worst_rel: float
    worst_ratio: float    # max over samples of deviation / tolerance (<= 1 passes)
    samples: int
    failures: int         # samples where the float kernel failed and the double one did not

    @property
    def ok(self) -> bool:
        return self.worst_ratio <= 1.0 and self.failures == 0


def check_functions_single(model, samples: int = 200, seed: int = 0) -> list[SingleFunctionCheck]:
    """Every controller kernel generated in single precision against its CasADi Function (double).

    The double reference is evaluated at the inputs rounded to float (what the float kernel sees), so
    input rounding is not counted; the tolerance is the kernel's own conditioning, measured: the
    deviation of the double Function when its inputs move by a random relative float epsilon."""
    import ctypes

    from . import export, precision as precision_mod

    eps = precision_mod.real("single").eps
    root = export.root_for("single", model)
    build.ensure_built(model, root, "single")        # generates generated/single/MODEL/ when needed
    build.make(model, "kernels", root)
    lib = ctypes.CDLL(str(build.model_dir(model, root) / "build" / f"{model.name}_controller_kernels.so"))
    with precision_mod.building_kernels("single"):
        functions = model.controller.kernels(f"{model.name}_")
    rng = np.random.default_rng(seed)
    sampler = getattr(model.controller, "sample_kernel_input", None)
    out = []
    for f in functions:
        worst_rel = worst_ratio = 0.0
        failures = 0
        for _ in range(samples):
            args = [np.asarray(np.asarray(v, float).astype(np.float32), float) for v in sample_inputs(f, sampler, rng)]
            ref = [np.asarray(r, float).reshape(-1, order="F") for r in _as_list(f(*args))]
            got = call_kernel(lib, f, args, np.float32)
            if got is None:
                failures += int(not f.is_a("Conic", True))
                continue
            # sensitivity: the largest change over SENSITIVITY_DRAWS random relative input perturbations of eps
            sens = None
            for _ in range(SENSITIVITY_DRAWS):
                shaken = [a * (1.0 + eps * rng.uniform(-1.0, 1.0, size=np.shape(a))) for a in args]
                outs = [np.asarray(r, float).reshape(-1, order="F") for r in _as_list(f(*shaken))]
                diff = [np.abs(o - r) for o, r in zip(outs, ref)]
                sens = diff if sens is None else [np.maximum(x, y) for x, y in zip(sens, diff)]
            for r, g, s in zip(ref, got, sens):
                dense_r = r if r.size == g.size else r[:g.size]
                if not np.all(np.isfinite(dense_r)):
                    continue
                scale = np.maximum(1.0, np.abs(dense_r))
                rel = np.abs(g - dense_r) / scale
                tol = KERNEL_FACTOR * (np.nan_to_num(s[:g.size], nan=np.inf) / scale + eps)
                worst_rel = max(worst_rel, float(rel.max(initial=0.0)))
                worst_ratio = max(worst_ratio, float((rel / tol).max(initial=0.0)))
        out.append(SingleFunctionCheck(f.name(), worst_rel, worst_ratio, samples, failures))
    return out


def same_outcome(lc: LoopCheck) -> bool:
    """The verdict of the single-precision closed loop: the float controller ends the run like the double
    one (status, steps) with the same monitor violation counts.  Deviations per signal are reported
    against the float loop's sensitivity floor but do not decide: a float controller may take other
    discrete decisions (stack replacement, active sets) and follow its own trajectory."""
    return lc.status_c == lc.status_py and lc.steps_c == lc.steps_py and lc.monitors_equal


def _as_list(x):
    return list(x) if isinstance(x, (list, tuple)) else [x]


def check_loop_single(model, values: Mapping[str, np.ndarray], values_single: Mapping[str, np.ndarray] | None = None,
                      rtol: float = LOOP_RTOL, atol: float = LOOP_ATOL) -> tuple[LoopCheck, RunResult, RunResult]:
    """The single-precision controller in closed loop against the double one (both in the C harness,
    the plant in double).  The floor is the single loop's own sensitivity: FLOOR_FACTOR x the deviation
    of single runs from x(0) scaled by 1 +- float's epsilon from the nominal single run (a one-ulp change of
    the first measurement changes the rounding of every later step: the loop's amplification of float
    rounding, measured)."""
    from . import precision as precision_mod

    eps = precision_mod.real("single").eps
    values_single = values if values_single is None else values_single   # e.g. model.resolve(..., "single")
    rd = build.run_c(model, values)
    rs = build.run_c(model, values_single, precision="single")
    scales = signal_scales(model)
    lc = compare_runs(rs, rd, rtol, atol, scales)
    _apply_sensitivity_floor(lc, model, values_single, rs, eps, rtol, atol, scales, precision="single")
    return lc, rs, rd


# ------------------------------------------------------------------ processor in the loop
def pil_perturbation(precision: str) -> float:
    """The relative x(0) perturbation that measures the loop's sensitivity floor for a PIL check: the
    double check's :data:`PERTURBATION`, or the real type's epsilon in single precision (as
    :func:`check_loop_single`): a one-ulp difference of a libm result on the target (newlib against glibc)
    is of that size, and the floor is what the closed loop makes of it."""
    from . import precision as precision_mod

    return PERTURBATION if precision == "double" else float(precision_mod.real(precision).eps)


def check_pil(model, values: Mapping[str, np.ndarray], target: str, precision: str = "double",
              rtol: float = LOOP_RTOL, atol: float = LOOP_ATOL, out_dir: Path | None = None,
              reply_timeout_s: float | None = None) -> tuple[LoopCheck, RunResult, RunResult]:
    """The controller on the emulated ``target`` (``safegen pil``) against the host C harness, the same
    scenario, precision and parameters: per signal the worst deviation against max(atol, rtol * max|host|,
    the loop's sensitivity floor), FLOOR_FACTOR x the deviation of host runs from x(0) scaled by
    1 +- :func:`pil_perturbation` (the same rule as :func:`check_loop`).  Returns (check, pil run, host run)."""
    from . import pil

    kw = {} if reply_timeout_s is None else {"reply_timeout_s": reply_timeout_s}
    rt = pil.run_pil(model, values, target, precision, out_dir=out_dir, **kw)
    rh = build.run_c(model, values, precision=precision)
    scales = signal_scales(model)
    lc = compare_runs(rt, rh, rtol, atol, scales)
    _apply_sensitivity_floor(lc, model, values, rh, pil_perturbation(precision), rtol, atol, scales,
                             precision=precision)
    return lc, rt, rh


# ------------------------------------------------------------------ MuJoCo plant
#: MuJoCo's and the declaration's dynamics of the same URDF may differ by this much, relative to the state
#: derivative's largest entry (two recursive algorithms round differently; measured <= 3e-14 on the arms)
MUJOCO_DYNAMICS_RTOL = 1e-9
#: the closed loop on MuJoCo is compared with the C harness over this window: a run of a learning controller
#: with discrete decisions (Algorithm 1's stack updates) is chaotic beyond a few seconds, where rounding
#: differences of 1e-16 grow to the size of the signals (the sensitivity floor then admits anything)
MUJOCO_WINDOW_S = 1.0


@dataclass
class DynamicsCheck:
    samples: int
    worst_abs: float
    worst_rel: float

    @property
    def ok(self) -> bool:
        return self.worst_rel <= MUJOCO_DYNAMICS_RTOL


def check_mujoco_dynamics(model, values: Mapping[str, np.ndarray], mj: Mapping[str, np.ndarray],
                          samples: int = 200, seed: int = 0) -> DynamicsCheck:
    """MuJoCo's dynamics against the generated plant's at ``samples`` random states and inputs (what is
    sampled, and within which ranges, is the backend's: ``check_dynamics`` of :func:`plants.mujoco_backend`)."""
    from .plants import mujoco_backend

    return mujoco_backend(model).check_dynamics(model, values, mj, samples=samples, seed=seed)


def check_mujoco_loop(model, values: Mapping[str, np.ndarray], mj: Mapping[str, np.ndarray],
                      window: float = MUJOCO_WINDOW_S, rtol: float = LOOP_RTOL, atol: float = LOOP_ATOL,
                      root: Path | None = None) -> tuple[LoopCheck, RunResult, RunResult]:
    """The generated C controller on MuJoCo against the C harness over the first ``window`` seconds (with the
    C harness's sensitivity floor, as :func:`check_loop`)."""
    from .plants import mujoco_backend
    from .simulate import CompiledController, run_loop

    backend = mujoco_backend(model)
    v = dict(values)
    v["duration"] = np.array([min(window, float(values["duration"][0]))])
    # a backend whose MuJoCo coordinates differ from the declared state's (a free body's quaternion) names
    # the sub-steps at which the two RK4 discretisations agree to the loop tolerance
    refine = getattr(backend, "LOOP_CHECK_SUBSTEPS", 0)
    if refine > int(values["substeps"][0]):
        v["substeps"] = np.full_like(np.asarray(values["substeps"]), refine)
    rc = build.run_c(model, v, root=root)
    rm = run_loop(model, v, CompiledController(model, v), backend.Plant(model, v, mj), "c+mujoco")
    scales = signal_scales(model)
    lc = compare_runs(rm, rc, rtol, atol, scales)
    _apply_sensitivity_floor(lc, model, v, rc, PERTURBATION, rtol, atol, scales, root=root)
    return lc, rm, rc
