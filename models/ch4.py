"""Chapter-4 declarations: the mobile robot (4.1) and the reach-avoid benchmark of Sec. 4.6.1 / Table 4.1.

``cbf_reach_avoid``: known CBF h = (x - 1)^2 + (y - 1)^2 - 1, p0 = [-0.2, 0.1], v0 = 0, p_d = [2, 1.5],
nominal u_pd = -0.2 (p - p_d) - 0.9 (v - v_d), |u_x|, |u_y| <= 0.3, 10 Hz, alpha(t0) = [5, 6],
alpha_bar = 7, QP (4.15); ``alpha_mode`` 1 (optimised by (4.14)) or 0 (fixed ``alpha``; the
comparisons of Fig. 4.5 are alpha_2 = [4, 1] and alpha_3 = [4, 2]).
"""
from __future__ import annotations

import casadi as ca

from safegen.methods.cbf_qp import Barrier, CbfQpController
from safegen.params import Param
from safegen.spec import Model, Monitor, Plant, Scenario, standard_scenario_params


def mobile_robot() -> Plant:
    """(4.1): double integrator in the plane, x = [p_x, p_y, v_x, v_y], u = [u_x, u_y]."""
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 2)
    xdot = ca.vertcat(x[2], x[3], u[0], u[1])
    return Plant("mobile_robot", x, u, xdot, (), (), state_names=("px", "py", "vx", "vy"),
                 input_names=("ux", "uy"), description="mobile robot (4.1): pdot = v, vdot = u")


def goal_scenario(name: str, *, duration: float, p0, v0, p_d, goal_tol: float, extra=(), signals=(),
                  monitors=(), signal_params=(), control_period: float = 0.1, substeps: int = 10,
                  log_every: int = 1, section: str = "") -> Scenario:
    """A constant goal p_d (reference [p_d, v_d = 0], derivative by CasADi) from p0, v0."""
    t = ca.SX.sym("t")
    pd = ca.SX.sym("p_d", 2)
    x = ca.SX.sym("x", 4)
    ref = ca.SX.sym("ref", 4)
    params = standard_scenario_params(duration, control_period, substeps=substeps, log_every=log_every) + [
        Param("p0", tuple(p0), "m", "initial position p(t0)", section, role="scenario", size=2),
        Param("v0", tuple(v0), "m/s", "initial velocity v(t0)", section, role="scenario", size=2),
        Param("p_d", tuple(p_d), "m", "goal position p_d", section, role="scenario", size=2),
        Param("goal_tol", goal_tol, "m", "goal reached when ||p - p_d|| <= goal_tol", "(4.2e)", role="scenario",
              positive=True),
        *extra,
    ]
    sigs = (("goal_dist", ca.norm_2(x[:2] - ref[:2])),) + tuple(s(x, ref) for s in signals)
    return Scenario(name=name, t=t, reference=pd, ref_order=1, ref_p=(pd,), ref_p_names=("p_d",),
                    initial_state=("p0", "v0"), params=tuple(params), x_sym=x, signals=sigs,
                    monitors=tuple(monitors), ref_names=("pd_x", "pd_y", "vd_x", "vd_y"), ref_sym=ref,
                    signal_param_names=tuple(n for n, _ in signal_params),
                    signal_param_syms=tuple(s for _, s in signal_params))


def barrier_monitor_params(section: str) -> list[Param]:
    return [
        Param("barrier_lo", 0.0, "-", "collision when the true barrier is <= barrier_lo", section,
              role="scenario"),
        Param("barrier_hi", 1e12, "-", "upper end of the barrier monitor box (unbounded in effect)", section,
              role="scenario"),
    ]


def cbf_reach_avoid() -> Model:
    plant = mobile_robot()
    oc = ca.SX.sym("obstacle_c", 2)
    orr = ca.SX.sym("obstacle_r")
    extra = [
        Param("obstacle_c", (1.0, 1.0), "m", "centre of the (true) circular obstacle", "Table 4.1", role="scenario",
              size=2),
        Param("obstacle_r", 1.0, "m", "radius of the (true) circular obstacle", "Table 4.1", role="scenario",
              positive=True),
        *barrier_monitor_params("Table 4.1"),
    ]
    sig = [lambda x, r: ("barrier", ca.sumsqr(x[:2] - oc) - orr ** 2),
           lambda x, r: ("obstacle_distance", ca.norm_2(x[:2] - oc) - orr)]
    scen = goal_scenario(
        "cbf_reach_avoid", duration=40.0, p0=(-0.2, 0.1), v0=(0.0, 0.0), p_d=(2.0, 1.5), goal_tol=0.05,
        extra=extra, signals=sig, signal_params=(("obstacle_c", oc), ("obstacle_r", orr)), section="Table 4.1",
        monitors=(Monitor("barrier", "barrier", "barrier_lo", "barrier_hi", fine=True,
                          doc="true CBF h <= 0 (collision), checked at samples and every RK4 sub-step"),))
    x, u = plant.x, plant.u
    ref = ca.SX.sym("ref", 4)
    kp, kd = ca.SX.sym("Kp"), ca.SX.sym("Kd")
    nominal = -kp * (x[:2] - ref[:2]) - kd * (x[2:] - ref[2:])
    c, r = ca.SX.sym("cbf_c", 2), ca.SX.sym("cbf_r")
    barrier = Barrier("obstacle", ca.sumsqr(x[:2] - c) - r ** 2,
                      ((Param("cbf_c", (1.0, 1.0), "m", "centre of the known CBF's circle", "Table 4.1", size=2), c),
                       (Param("cbf_r", 1.0, "m", "radius of the known CBF's circle", "Table 4.1", positive=True), r)))
    ctrl = CbfQpController(
        x=x, u=u, xdot=plant.xdot, ref=ref, nominal=nominal,
        nominal_params=((Param("Kp", 0.2, "1/s^2", "nominal PD position gain", "Table 4.1"), kp),
                        (Param("Kd", 0.9, "1/s", "nominal PD velocity gain", "Table 4.1"), kd)),
        barriers=(barrier,), u_max=(0.3, 0.3), alpha=(4.0, 1.0), alpha0=(5.0, 6.0), alpha_bar=7.0, alpha_mode=1)
    return Model(name="cbf_reach_avoid", title="known HO-CBF safety QP (4.15) with the alpha LP (4.14), reach-avoid",
                 section="Sec. 4.6.1", plant=plant, controller=ctrl, scenario=scen,
                 notes="alpha_mode=0 with alpha=[4,1] / [4,2] gives the fixed-alpha comparisons of Fig. 4.5")
