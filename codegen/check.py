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


def check_functions(model, samples: int = 200, seed: int = 0, root: Path | None = None) -> list[FunctionCheck]:
    """Evaluate each generated C kernel and its CasADi Function on the same random inputs.

    Inputs are drawn uniformly from [-2, 2] (a method may narrow them with ``sample_kernel_input``),
    so singular points of a barrier are avoided only by chance; relative errors are measured
    against max(1, |reference|).
    """
    build.make(model, "kernels", root)
    libdir = build.model_dir(model, root) / "build"
    rng = np.random.default_rng(seed)
    results = []
    sampler = getattr(model.controller, "sample_kernel_input", None)
    for lib, f in model_kernels(model):
        ext = ca.external(f.name(), str(libdir / f"{lib}.so"))
        worst_abs = worst_rel = 0.0
        for _ in range(samples):
            args = []
            for i in range(f.n_in()):
                shape = f.size_in(i)
                val = sampler(f.name(), f.name_in(i), shape, rng) if sampler else None
                if val is None:
                    val = rng.uniform(-2.0, 2.0, size=shape)
                args.append(val)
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
        for rel in (PERTURBATION, -PERTURBATION):
            rq = build.run_c(model, perturbed(model, values, rel), root=root)
            if rq.status == rc.status and rq.data.shape == rc.data.shape:
                for col, dev, _, _ in compare_runs(rq, rc, rtol, atol, scales).worst:
                    lc.floor[col] = max(lc.floor.get(col, 0.0), FLOOR_FACTOR * dev)
        lc.worst = [(col, dev, max(tol, lc.floor.get(col, 0.0)), scale) for col, dev, tol, scale in lc.worst]
    return lc, rc, rp
