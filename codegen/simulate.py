"""Python reference backend: the fixed-step closed loop with the same semantics as ``harness/``.

Time is owned here, not by the controller.  Step k (t_k = k h, h = control_period):

1. apply due events (``t_k >= event time``: set the plant parameter, once);
2. reference r_k = [y_d, y_d', y_d''](t_k); measurement y_k = x(t_k), or, with a sensor,
   y_k = y(t_k, x(t_k), u_(k-1), p, sp, w_k) (``spec.Sensor``; w_k seeded normals, ``noise.py``);
3. ``status, u_k = controller.step(y_k, r_k)``; a non-zero status ends the run, except an advisory
   one (``status.advisory``: a valid new command, e.g. braking), which is counted;
4. evaluate the scenario signals at (t_k, x_k, r_k), update the monitors, log the row;
5. advance the plant over [t_k, t_k + h] with u_k held (zero-order hold) by ``substeps`` sub-steps
   (RK4 for the declared plant); after each, monitors declared ``fine`` are checked at (t, x, r(t)).

The C harness implements exactly this loop (``harness/sg_harness.c``).  Either side is
interchangeable (:func:`run_loop`): the controller is the Python reference (:class:`PythonController`)
or the generated C through its binding (:class:`CompiledController`), the plant the declared one or
a MuJoCo model of the same robot (``safegen.plants``).
"""
from __future__ import annotations

import time
from typing import Callable, Mapping, Protocol

import numpy as np

from . import status as st
from .noise import NormalNoise
from .plants.generated import GeneratedPlant
from .results import MonitorBank, RunResult, columns


class LoopController(Protocol):
    """The controller side of the loop: ``init() -> status``, ``step(meas, ref) -> (status, u)`` and the
    logged controller quantities after a step (``logs()``, in ``controller.log_signals`` order)."""

    def init(self) -> int: ...

    def step(self, meas: np.ndarray, ref: np.ndarray) -> tuple[int, np.ndarray]: ...

    def logs(self) -> list[np.ndarray]: ...


class PythonController:
    """The Python reference runtime of the model's controller method."""

    def __init__(self, model, values: Mapping[str, np.ndarray]):
        self.rt = model.controller.python_runtime(values)
        self.signals = model.controller.log_signals

    def init(self) -> int:
        return self.rt.init()

    def step(self, meas, ref):
        return self.rt.step(meas, ref)

    def logs(self) -> list[np.ndarray]:
        return [np.asarray(getattr(self.rt.state, s.name), float).reshape(-1, order="F") for s in self.signals]


class CompiledController:
    """The generated C controller through its Python binding (``safegen.controller``)."""

    def __init__(self, model, values: Mapping[str, np.ndarray], precision: str = "double"):
        from . import controller

        self.ctrl = controller.Controller(model, values, controller.build_library(model, precision=precision),
                                          precision=precision)

    def init(self) -> int:
        return self.ctrl.init()

    def step(self, meas, ref):
        u, code = self.ctrl.step(meas, ref)
        return code, u

    def logs(self) -> list[np.ndarray]:
        return list(self.ctrl.learned().values())

    def scenario_kernels(self):
        """The scenario's reference and signals as the generated C kernels (what the harness evaluates)."""
        return self.ctrl.scenario_kernels()


def run_python(model, values: Mapping[str, np.ndarray], progress: Callable[[float], None] | None = None,
               max_steps: int | None = None) -> RunResult:
    """Run ``model``'s scenario with the Python reference controller on the declared plant."""
    return run_loop(model, values, PythonController(model, values), GeneratedPlant(model, values), "python",
                    progress, max_steps)


def run_loop(model, values: Mapping[str, np.ndarray], ctrl: LoopController, plant, backend: str,
             progress: Callable[[float], None] | None = None, max_steps: int | None = None) -> RunResult:
    """The fixed-step closed loop of the module docstring with any controller and plant
    (``safegen.plants``); ``backend`` labels the result (e.g. ``python``, ``c+mujoco``)."""
    sc = model.scenario
    h = float(values["control_period"][0])
    nsub = int(values["substeps"][0])
    log_every = int(values["log_every"][0])
    N = sc.steps(values) if max_steps is None else min(max_steps, sc.steps(values))
    # a compiled controller brings the generated scenario kernels: the same functions, called in microseconds
    kernels = ctrl.scenario_kernels() if hasattr(ctrl, "scenario_kernels") else None
    ref_fn = kernels[0] if kernels else sc.reference_function("reference")
    rp = np.concatenate([np.asarray(values[n], float).reshape(-1) for n in sc.ref_p_names]) \
        if sc.ref_p_names else np.zeros(0)
    sig_fn0 = kernels[1] if kernels else sc.signals_function("signals")
    if sc.signal_param_names:
        sigp = sc.signal_param_vector(values)
        sig_fn = lambda t_, x_, r_: sig_fn0(t_, x_, r_, sigp)  # noqa: E731
    else:
        sig_fn = sig_fn0
    mons = MonitorBank(model, values)
    sensor = model.sensor
    if sensor is not None:
        sp = np.concatenate([np.asarray(values[n], float).reshape(-1) for n in sensor.param_names]) \
            if sensor.param_names else np.zeros(0)
        noise = NormalNoise(int(values[sensor.seed_param][0])) if sensor.nw > 0 else None
    code = ctrl.init()
    plant.reset(model.initial_state(values).astype(float))
    applied = [False] * len(sc.events)
    rows, times = [], np.zeros(N, dtype=np.int64)
    status_name, done, advisory_steps = st.name(code), 0, 0
    advisory_counts = {st.name(c): 0 for c in sorted(st.NAMES) if st.advisory(c)}
    nu = model.plant.nu
    du_max, du_sq, u_prev, u_abs = np.zeros(nu), np.zeros(nu), np.zeros(nu), np.zeros(nu)
    if code == st.OK:
        for k in range(N):
            t = k * h
            for i, ev in enumerate(sc.events):
                if not applied[i] and t >= float(values[ev.time][0]):
                    plant.set_param(ev.target, values[ev.value])
                    applied[i] = True
            ref = np.asarray(ref_fn(t, rp), float).reshape(-1)
            x = plant.x
            if sensor is None:
                meas = x.copy()
            else:
                w = np.array(noise.draw(sensor.nw)) if noise is not None else np.zeros(0)
                meas = plant.measure(t, sp, w)
            t0 = time.perf_counter_ns()
            code, u = ctrl.step(meas, ref)
            times[k] = time.perf_counter_ns() - t0
            if st.advisory(code):   # a valid new command (e.g. braking): the run goes on
                advisory_steps += 1
                advisory_counts[st.name(code)] += 1
                code = st.OK
            if code != st.OK:
                status_name = st.name(code)
                break
            if k > 0:
                du = np.abs(u - u_prev)
                du_max = np.maximum(du_max, du)
                du_sq += du * du
            u_prev = np.array(u, float)
            u_abs = np.maximum(u_abs, np.abs(u_prev))
            sig = np.asarray(sig_fn(t, x, ref), float).reshape(-1)
            mons.update(sig)
            if k % log_every == 0 or k == N - 1:
                rows.append(np.concatenate([[t], x, u, ref, sig, *ctrl.logs()]))
            hs = h / nsub
            plant.hold(u)
            for j in range(nsub):
                plant.substep(hs)
                if mons.any_fine:
                    ts = t + (j + 1) * hs
                    mons.update_fine(np.asarray(sig_fn(ts, plant.x, np.asarray(ref_fn(ts, rp), float)),
                                                float).reshape(-1))
            done = k + 1
            if progress is not None and k % 1000 == 0:
                progress(k / N)
        if not np.all(np.isfinite(plant.x)):
            status_name = "plant_nonfinite"
    data = np.array(rows) if rows else np.zeros((0, len(columns(model))))
    res = RunResult(model.name, backend, columns(model), data, status_name, done, mons.summary(),
                    step_time_ns=times[:max(done, 0)])
    res.extra["advisory_steps"] = advisory_steps
    if hasattr(plant, "metrics"):      # what the plant itself measured (e.g. MuJoCo's collision distances)
        res.extra["plant_metrics"] = plant.metrics()
    res.extra["advisory_counts"] = advisory_counts
    res.extra["command_increments"] = {"max": du_max.tolist(),
                                       "rms": (np.sqrt(du_sq / (done - 1)) if done > 1 else np.zeros(nu)).tolist(),
                                       "u_max_abs": u_abs.tolist()}
    return res
