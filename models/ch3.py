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


def task_sensor(plant, p_expr: ca.SX, names: Sequence[str], noise_param: str = "noise_std",
                joints: int = 0) -> Sensor:
    """[p + sigma w, p', p''] with p' = dp/dx xdot, p'' = dp'/dx xdot (exact, derived by CasADi); with
    ``joints = n`` > 0 followed by the joint positions and speeds [q, q'] = x[:2n] (the posture task of
    ``IssBlfController``; a rigid-body plant's state is [q, q'])."""
    m = p_expr.shape[0]
    t = ca.SX.sym("t")
    w = ca.SX.sym("w", m)
    sigma = ca.SX.sym(noise_param)
    dp_dx = ca.jacobian(p_expr, plant.x)
    pd = dp_dx @ plant.xdot                      # a function of x (and of rates in p), not of the command
    dpd_dx = ca.jacobian(pd, plant.x)
    pdd = dpd_dx @ plant.xdot
    qq = plant.x[:2 * joints]
    expr = ca.vertcat(p_expr + sigma * w, pd, pdd, qq)
    # the same along any plant's state derivative xdot (an external plant, e.g. MuJoCo: same kinematics)
    xdot = ca.SX.sym("xdot", plant.nx)
    expr_of_xdot = ca.vertcat(p_expr + sigma * w, dp_dx @ xdot, dpd_dx @ xdot, qq)
    labels = tuple(names) + tuple(f"{n}_d" for n in names) + tuple(f"{n}_dd" for n in names) \
        + tuple(plant.state_names[:2 * joints])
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


def with_joint_ranges(ranges: InputRanges, q_lo, q_hi, qd_max, doc: str) -> InputRanges:
    """``ranges`` of [p, p', p''] extended by the joint measurement [q, q'] of the posture task: q in
    [q_lo, q_hi], |q'| <= qd_max (per joint)."""
    q_lo, q_hi, qd = (np.asarray(x, float).reshape(-1) for x in (q_lo, q_hi, qd_max))
    return InputRanges((*ranges.meas_min, *q_lo, *-qd), (*ranges.meas_max, *q_hi, *qd), ranges.ref_min,
                       ranges.ref_max, f"{ranges.doc}; {doc}")


#: natural frequency of the null-space posture loop [rad/s]: below the task loop's L2 = 20 1/s (the posture must
#: not fight the task where g_bar N = 0 holds only approximately, g != g_bar), fast enough to hold the null space
#: against gravity
POSTURE_BANDWIDTH = 10.0
#: the posture loop's natural frequency times the period stays below this (ZOH: far inside stability)
POSTURE_STEP_MAX = 0.1
#: damping ratio of the posture loop (critically damped: no overshoot of the null-space motion)
POSTURE_DAMPING_RATIO = 1.0


def posture_gains(M: np.ndarray, h: float, bandwidth: float = POSTURE_BANDWIDTH) -> dict:
    """The posture task's parameters (``IssBlfController(posture=True)``) from the joint-space inertia
    M = M(q_rest) at period h: per joint the critically damped pair of M_ii q_i'' = -K_p,i q_i - K_d,i q_i',
    K_p = M_ii w^2, K_d = 2 zeta M_ii w, with w = min(bandwidth, POSTURE_STEP_MAX / h) and
    zeta = POSTURE_DAMPING_RATIO, and ``posture_inertia`` M_p = I (joint stiffness and damping; M_p = M(q0)
    in every direction measured worse: ``issblf_3dof_posture`` in MuJoCo stopped at 1.2 s, docs/chapter3.md).
    Discrete-time stability is checked on the full inertia: the zero-order-hold loop
    x+ = (A_d - B_d [K_p K_d]) x of M q'' = -K_p q - K_d q' (A_d = [[I, h I], [0, I]],
    B_d = [[h^2/2 M^-1], [h M^-1]], exact for the double integrator) must have spectral radius < 1; a
    DeclarationError otherwise."""
    from safegen.errors import DeclarationError

    M = np.asarray(M, float)
    n = M.shape[0]
    w = min(float(bandwidth), POSTURE_STEP_MAX / h)
    d = np.diag(M)
    kp, kd = d * w ** 2, 2.0 * POSTURE_DAMPING_RATIO * d * w
    Minv = np.linalg.inv(M)
    Ad = np.block([[np.eye(n), h * np.eye(n)], [np.zeros((n, n)), np.eye(n)]])
    Bd = np.vstack([0.5 * h * h * Minv, h * Minv])
    rho = float(np.max(np.abs(np.linalg.eigvals(Ad - Bd @ np.hstack([np.diag(kp), np.diag(kd)])))))
    if not rho < 1.0:
        raise DeclarationError(f"posture gains K_p = {kp.tolist()}, K_d = {kd.tolist()}: the sampled joint-space "
                               f"loop at h = {h} s has spectral radius {rho:.6g} >= 1; lower the posture bandwidth")
    return dict(posture=True, posture_kp=tuple(np.round(kp, 6).tolist()), posture_kd=tuple(np.round(kd, 6).tolist()),
                posture_inertia=tuple(np.eye(n).reshape(-1).tolist()))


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
