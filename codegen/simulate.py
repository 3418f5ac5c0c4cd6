"""Python reference backend: the fixed-step closed loop with the same semantics as ``harness/``.

Time is owned here, not by the controller.  Step k (t_k = k h, h = control_period):

1. apply due events (``t_k >= event time``: set the plant parameter, once);
2. reference r_k = [y_d, y_d', y_d''](t_k); measurement y_k = x(t_k), or, with a sensor,
   y_k = y(t_k, x(t_k), u_(k-1), p, sp, w_k) (``spec.Sensor``; w_k seeded normals, ``noise.py``);
3. ``status, u_k = controller.step(y_k, r_k)``; a non-zero status ends the run, except an advisory
   one (``status.advisory``: a valid new command, e.g. braking), which is counted;
4. evaluate the scenario signals at (t_k, x_k, r_k), update the monitors, log the row;
5. integrate the plant over [t_k, t_k + h] with u_k held (zero-order hold) by ``substeps`` RK4 steps;
   after each, monitors declared ``fine`` are checked at (t, x, r(t)) of that sub-step.

The C harness implements exactly this loop (``harness/sg_harness.c``).
"""
from __future__ import annotations

import time
from typing import Callable, Mapping

import numpy as np

from . import status as st
from .noise import NormalNoise
from .results import MonitorBank, RunResult, columns


def rk4_step(f: Callable, x: np.ndarray, u: np.ndarray, p: np.ndarray, h: float) -> np.ndarray:
    """Classical 4th-order Runge-Kutta step of xdot = f(x, u, p) with u held."""
    k1 = f(x, u, p)
    k2 = f(x + 0.5 * h * k1, u, p)
    k3 = f(x + 0.5 * h * k2, u, p)
    k4 = f(x + h * k3, u, p)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


class PlantSim:
    """Numeric plant with mutable parameters (events change them during a run)."""

    def __init__(self, model, values: Mapping[str, np.ndarray]):
        self.model = model
        self.fn = model.plant.deriv_function("plant_deriv")
        self.pvals = {p.name: np.asarray(values[p.name], float).copy() for p in model.plant.params}

    def p(self) -> np.ndarray:
        return np.concatenate([self.pvals[p.name] for p in self.model.plant.params]) \
            if self.model.plant.params else np.zeros(0)

    def deriv(self, x, u, p):
        return np.asarray(self.fn(x, u, p), float).reshape(-1)


def run_python(model, values: Mapping[str, np.ndarray], progress: Callable[[float], None] | None = None,
               max_steps: int | None = None) -> RunResult:
    """Run ``model``'s scenario with the Python reference controller."""
    sc, ctrl = model.scenario, model.controller
    h = float(values["control_period"][0])
    nsub = int(values["substeps"][0])
    log_every = int(values["log_every"][0])
    N = sc.steps(values) if max_steps is None else min(max_steps, sc.steps(values))
    ref_fn = sc.reference_function("reference")
    rp = np.concatenate([np.asarray(values[n], float).reshape(-1) for n in sc.ref_p_names]) \
        if sc.ref_p_names else np.zeros(0)
    sig_fn0 = sc.signals_function("signals")
    if sc.signal_param_names:
        sigp = sc.signal_param_vector(values)
        sig_fn = lambda t_, x_, r_: sig_fn0(t_, x_, r_, sigp)  # noqa: E731
    else:
        sig_fn = sig_fn0
    plant = PlantSim(model, values)
    mons = MonitorBank(model, values)
    sensor = model.sensor
    if sensor is not None:
        sensor_fn = sensor.function("sensor", model.plant)
        sp = np.concatenate([np.asarray(values[n], float).reshape(-1) for n in sensor.param_names]) \
            if sensor.param_names else np.zeros(0)
        noise = NormalNoise(int(values[sensor.seed_param][0])) if sensor.nw > 0 else None
    rt = ctrl.python_runtime(values)
    code = rt.init()
    x = model.initial_state(values).astype(float)
    applied = [False] * len(sc.events)
    rows, times = [], np.zeros(N, dtype=np.int64)
    status_name, done, advisory_steps = st.name(code), 0, 0
    advisory_counts = {st.name(c): 0 for c in sorted(st.NAMES) if st.advisory(c)}
    nu = model.plant.nu
    du_max, du_sq, u_prev, u_abs = np.zeros(nu), np.zeros(nu), np.zeros(nu), np.zeros(nu)
    if code == st.OK:
        p = plant.p()
        for k in range(N):
            t = k * h
            for i, ev in enumerate(sc.events):
                if not applied[i] and t >= float(values[ev.time][0]):
                    plant.pvals[ev.target] = np.asarray(values[ev.value], float).copy()
                    applied[i] = True
                    p = plant.p()
            ref = np.asarray(ref_fn(t, rp), float).reshape(-1)
            if sensor is None:
                meas = x.copy()
            else:
                w = np.array(noise.draw(sensor.nw)) if noise is not None else np.zeros(0)
                meas = np.asarray(sensor_fn(t, x, u_prev, p, sp, w), float).reshape(-1)
            t0 = time.perf_counter_ns()
            code, u = rt.step(meas, ref)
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
                logs = [np.asarray(getattr(rt.state, s.name), float).reshape(-1, order="F")
                        for s in ctrl.log_signals]
                rows.append(np.concatenate([[t], x, u, ref, sig, *logs]))
            hs = h / nsub
            for j in range(nsub):
                x = rk4_step(plant.deriv, x, u, p, hs)
                if mons.any_fine:
                    ts = t + (j + 1) * hs
                    mons.update_fine(np.asarray(sig_fn(ts, x, np.asarray(ref_fn(ts, rp), float)), float).reshape(-1))
            done = k + 1
            if progress is not None and k % 1000 == 0:
                progress(k / N)
        if not np.all(np.isfinite(x)):
            status_name = "plant_nonfinite"
    data = np.array(rows) if rows else np.zeros((0, len(columns(model))))
    res = RunResult(model.name, "python", columns(model), data, status_name, done, mons.summary(),
                    step_time_ns=times[:max(done, 0)])
    res.extra["advisory_steps"] = advisory_steps
    res.extra["advisory_counts"] = advisory_counts
    res.extra["command_increments"] = {"max": du_max.tolist(),
                                       "rms": (np.sqrt(du_sq / (done - 1)) if done > 1 else np.zeros(nu)).tolist(),
                                       "u_max_abs": u_abs.tolist()}
    return res
