"""Shared declaration pieces of the chapter-3 scenarios (ISS-PS-BLF on incremental systems).

Every chapter-3 scenario has: a task-space position p(x) of the true plant (unknown to the
controller), a sensor that measures [p + noise, p', p''] (p' and p'' by differentiating p(x)
along the plant's dynamics, so p'' is the true acceleration under the held command), a planned
reference p_d(t), and two monitors:

* ``performance_violations``: control samples with e1 = p - p_d outside the controller's set
  -eps_lo < e1 < eps_hi (3.15);
* ``safety_violations``: the executed position outside the planner's safe set C (Assumption 3.1),
  checked at the control samples *and* at the end of every RK4 sub-step of the plant (fine).
"""
from __future__ import annotations

from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from safegen.methods.iss_blf import IssBlfController
from safegen.params import Param
from safegen.spec import InputRanges, Model, Sensor


def task_sensor(plant, p_expr: ca.SX, names: Sequence[str], noise_param: str = "noise_std") -> Sensor:
    """[p + sigma w, p', p''] with p' = dp/dx xdot, p'' = dp'/dx xdot (exact, derived by CasADi)."""
    m = p_expr.shape[0]
    t = ca.SX.sym("t")
    w = ca.SX.sym("w", m)
    sigma = ca.SX.sym(noise_param)
    dp_dx = ca.jacobian(p_expr, plant.x)
    pd = dp_dx @ plant.xdot                      # a function of x (and of rates in p), not of the command
    dpd_dx = ca.jacobian(pd, plant.x)
    pdd = dpd_dx @ plant.xdot
    expr = ca.vertcat(p_expr + sigma * w, pd, pdd)
    # the same along any plant's state derivative xdot (an external plant, e.g. MuJoCo: same kinematics)
    xdot = ca.SX.sym("xdot", plant.nx)
    expr_of_xdot = ca.vertcat(p_expr + sigma * w, dp_dx @ xdot, dpd_dx @ xdot)
    labels = tuple(names) + tuple(f"{n}_d" for n in names) + tuple(f"{n}_dd" for n in names)
    return Sensor(expr=expr, t=t, names=labels, noise=w, param_names=(noise_param,), param_syms=(sigma,),
                  xdot=xdot, expr_of_xdot=expr_of_xdot,
                  description="task-space position (with Gaussian noise), velocity and acceleration of the true plant")


def sensor_params(section: str) -> list[Param]:
    return [
        Param("noise_std", 0.0, "m", "standard deviation of the position measurement noise", section,
              role="scenario", low=0.0),
        Param("seed", 0, "-", "seed of the measurement noise", section, role="scenario", integer=True, low=0),
    ]


def task_ranges(m: int, p_lo, p_hi, v_max, a_max, doc: str) -> InputRanges:
    """Physical ranges of [p, p', p''] (measurement and reference alike) of m coordinates: positions in
    [p_lo, p_hi], |p'| <= v_max, |p''| <= a_max (per coordinate; scalars broadcast)."""
    lo, hi, v, a = (np.broadcast_to(np.asarray(x, float), (m,)) for x in (p_lo, p_hi, v_max, a_max))
    low, high = (*lo, *-v, *-a), (*hi, *v, *a)
    return InputRanges(low, high, low, high, doc)


def controller(m: int, nu: int, **kw) -> IssBlfController:
    return IssBlfController(m, nu, **kw)


class Ch3Model(Model):
    """A chapter-3 model; a task table (:func:`with_tasks`) gives per-task defaults of parameters the
    user did not set (e.g. ``--set task=3`` selects task 3's circle and tool)."""

    def resolve(self, overrides=None, precision: str = "double"):
        overrides = dict(overrides or {})
        values = self.param_set.resolve(overrides, precision)
        table = getattr(self, "_task_table", None)
        if table and "task" in values:
            task = int(values["task"][0])
            for name, val in table[task].items():
                if name not in overrides:
                    values[name] = np.asarray(val, float).reshape(-1)
        derive = getattr(self, "_derive", None)
        if derive is not None:
            for name, val in derive(values, overrides).items():
                values[name] = self.param_set.resolve({name: np.asarray(val, float).reshape(-1).tolist()
                                                       if np.size(val) > 1 else float(val)})[name]
        self.validate(values)
        return values


def with_tasks(model: Model, table: Mapping[int, Mapping[str, object]]) -> Model:
    object.__setattr__(model, "_task_table", dict(table))
    return model


def with_derived(model: Model, fn) -> Model:
    """Attach ``fn(values, overrides) -> {name: value}``: parameters derived from others (e.g. a planned
    reference from an environment seed) unless the user set them explicitly."""
    object.__setattr__(model, "_derive", fn)
    return model
