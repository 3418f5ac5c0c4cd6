"""Chapter-4 declarations: the mobile robot (4.1) and the reach-avoid benchmark of Sec. 4.6.1 / Table 4.1.

``cbf_reach_avoid``: known CBF h = (x - 1)^2 + (y - 1)^2 - 1, p0 = [-0.2, 0.1], v0 = 0, p_d = [2, 1.5],
nominal u_pd = -0.2 (p - p_d) - 0.9 (v - v_d), |u_x|, |u_y| <= 0.3, 10 Hz, alpha(t0) = [5, 6],
alpha_bar = 7, QP (4.15); ``alpha_mode`` 1 (optimised by (4.14)) or 0 (fixed ``alpha``; the
comparisons of Fig. 4.5 are alpha_2 = [4, 1] and alpha_3 = [4, 2]).

``python -m safegen.models.ch4`` measures the readings of (4.14) against the path-length claim of
Fig. 4.5 (:func:`study`, :func:`sweep_fixed`; table in README "Chapter 4").
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from safegen.methods.cbf_qp import Barrier, CbfQpController
from safegen.params import Param
from safegen.spec import (Claim, Falsification, InputRanges, Model, Monitor, MujocoPlanar, Plant, Scenario,
                          SearchRange, standard_scenario_params)

#: safety factor of the declared input ranges over the reachable set they are derived from
RANGE_MARGIN = 1.25


def robot_ranges(p_lo, p_hi, v_bound: float, extra_min=(), extra_max=(), doc: str = "") -> InputRanges:
    """Input ranges of the planar robot (4.1): measurement ``[p, v, extra]``, reference ``[p_d, v_d]``;
    positions within the box ``p_lo..p_hi``, velocities within ``+-v_bound`` (for p_d, v_d as well)."""
    pos_v_lo = (float(p_lo[0]), float(p_lo[1]), -v_bound, -v_bound)
    pos_v_hi = (float(p_hi[0]), float(p_hi[1]), v_bound, v_bound)
    return InputRanges(pos_v_lo + tuple(extra_min), pos_v_hi + tuple(extra_max), pos_v_lo, pos_v_hi, doc)


def reachable_ranges(p0, v0, p_d, a_max: float, duration: float) -> InputRanges:
    """Ranges from the reachable set of the double integrator (4.1) over the run: every command the
    controller can apply lies in the box |u_i| <= a_max ((4.15b); the braking command of Remark 4.1 too),
    so |v_i(t)| <= |v0_i| + a_max t and p_i(t) lies within |v0_i| t + a_max t^2 / 2 of p0; both times
    RANGE_MARGIN (the reference p_d is a position, v_d = 0 a velocity of the same ranges)."""
    v_bound = RANGE_MARGIN * (max(abs(float(a)) for a in v0) + a_max * duration)
    reach = RANGE_MARGIN * (max(abs(float(a)) for a in v0) * duration + 0.5 * a_max * duration ** 2)
    lo = [min(float(a), float(b)) - reach for a, b in zip(p0, p_d)]
    hi = [max(float(a), float(b)) + reach for a, b in zip(p0, p_d)]
    return robot_ranges(lo, hi, v_bound, doc=f"reachable set of (4.1) in {duration:g} s with |u_i| <= {a_max:g} "
                        f"from p0, p_d, times {RANGE_MARGIN:g}: |v_i| <= {v_bound:g} m/s, positions within "
                        f"{reach:g} m of p0 and p_d")


def mobile_robot() -> Plant:
    """(4.1): double integrator in the plane, x = [p_x, p_y, v_x, v_y], u = [u_x, u_y], with a constant
    acceleration disturbance d the controllers do not know (plant parameter ``u_dist``, default 0):
    pdot = v, vdot = u + d.  The controllers are derived from :func:`known_dynamics` (d = 0)."""
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 2)
    d = ca.SX.sym("u_dist", 2)
    xdot = ca.vertcat(x[2], x[3], u[0] + d[0], u[1] + d[1])
    dist = Param("u_dist", (0.0, 0.0), "m/s^2", "constant input disturbance d: vdot = u + d (unknown to the "
                 "controller; falsification searches it)", "(4.1)", role="plant", size=2)
    return Plant("mobile_robot", x, u, xdot, (dist,), (d,), state_names=("px", "py", "vx", "vy"),
                 input_names=("ux", "uy"), description="mobile robot (4.1): pdot = v, vdot = u + d")


def known_dynamics(plant: Plant) -> ca.SX:
    """The dynamics the controllers know: (4.1) without the disturbance (every plant parameter 0)."""
    return ca.substitute(plant.xdot, ca.vertcat(*plant.p_syms), ca.SX.zeros(plant.np_))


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


#: ``safegen falsify cbf_reach_avoid``: the start and the unmodelled input disturbance that bring the robot
#: closest to the obstacle (the barrier's guarantee assumes the model (4.1) exactly)
REACH_AVOID_FALSIFICATION = Falsification(
    "min_barrier",
    (SearchRange("p0[0]", -0.5, 0.1, "start within 0.3 m of the printed p0 = [-0.2, 0.1] (outside the obstacle)"),
     SearchRange("p0[1]", -0.2, 0.4, "start within 0.3 m of the printed p0"),
     SearchRange("u_dist[0]", -0.01, 0.01, "a constant acceleration up to 3.3 % of the input bound u_max = 0.3"),
     SearchRange("u_dist[1]", -0.01, 0.01, "a constant acceleration up to 3.3 % of the input bound u_max = 0.3")),
    doc="the true barrier h = |p - c|^2 - r^2 must stay positive on every RK4 sub-step (min_barrier > 0)")


def reach_avoid_scene(syms):
    """The true obstacle of Table 4.1 as a ``lidar.Scene`` (the MuJoCo plant's world)."""
    from safegen import lidar

    c, r = syms["obstacle_c"], syms["obstacle_r"]
    return lidar.Scene(circles=((c[0], c[1], r, 1.0),))


def planar_mujoco(scene, scene_params, n_beams: int = 0) -> MujocoPlanar:
    """The robot (4.1) as a MuJoCo body among the obstacles of ``scene`` (``safegen run MODEL --plant mujoco``);
    ``n_beams``: the model's lidar, cast by MuJoCo (0: none)."""
    return MujocoPlanar(scene=scene, scene_params=tuple(scene_params), n_beams=n_beams,
                        param_roles=(("u_dist", "input_disturbance"),))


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
    duration, p0, v0, p_d, u_max = 40.0, (-0.2, 0.1), (0.0, 0.0), (2.0, 1.5), 0.3
    scen = goal_scenario(
        "cbf_reach_avoid", duration=duration, p0=p0, v0=v0, p_d=p_d, goal_tol=0.05,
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
        x=x, u=u, xdot=known_dynamics(plant), ref=ref, nominal=nominal,
        nominal_params=((Param("Kp", 0.2, "1/s^2", "nominal PD position gain", "Table 4.1"), kp),
                        (Param("Kd", 0.9, "1/s", "nominal PD velocity gain", "Table 4.1"), kd)),
        barriers=(barrier,), u_max=(u_max, u_max), alpha=(4.0, 1.0), alpha0=(5.0, 6.0), alpha_bar=7.0, alpha_mode=1)
    # No CommandLimits: the QP box |u_i| <= u_max (4.15b) and the braking command (Remark 4.1) already keep
    # every command inside the actuator range (measured: max |u_i| = u_max, never above).
    return Model(name="cbf_reach_avoid", title="known HO-CBF safety QP (4.15) with the alpha LP (4.14), reach-avoid",
                 section="Sec. 4.6.1", plant=plant, controller=ctrl, scenario=scen,
                 input_ranges=reachable_ranges(p0, v0, p_d, u_max, duration),
                 notes="alpha_mode=0 with alpha=[4,1] / [4,2] gives the fixed-alpha comparisons of Fig. 4.5",
                 falsification=REACH_AVOID_FALSIFICATION,
                 mujoco=planar_mujoco(reach_avoid_scene, ("obstacle_c", "obstacle_r")),
                 claims=(Claim("the robot reaches the goal", "goal_reached", "==", 1.0, "Sec. 4.6.1 (Fig. 4.5)"),
                         Claim("no collision with the obstacle", "collisions", "==", 0.0, "Sec. 4.6.1 (Fig. 4.5)")))


# ============================================ study: readings of (4.14) vs the path claim of Fig. 4.5
#: ``python -m safegen.models.ch4`` prints the table of README "Chapter 4" (path-length claim).
STUDY_C = (
    ("optimised (4.14) + guard [default]", {"alpha_mode": 1}),
    ("fixed [4, 1]", {"alpha_mode": 0, "alpha": [4.0, 1.0]}),
    ("fixed [4, 2]", {"alpha_mode": 0, "alpha": [4.0, 2.0]}),
    ("fixed alpha(t0) = [5, 6]", {"alpha_mode": 0, "alpha": [5.0, 6.0]}),
    ("optimised, sampled_row = 0", {"alpha_mode": 1, "sampled_row": 0}),
    ("fixed [4, 1], sampled_row = 0", {"alpha_mode": 0, "alpha": [4.0, 1.0], "sampled_row": 0}),
    ("fixed [4, 2], sampled_row = 0", {"alpha_mode": 0, "alpha": [4.0, 2.0], "sampled_row": 0}),
    ("optimised, alpha_guard = 0 (as printed)", {"alpha_mode": 1, "alpha_guard": 0}),
    ("optimised, alpha_bar = 1", {"alpha_mode": 1, "alpha_bar": 1.0}),
    ("optimised, alpha_bar = 2", {"alpha_mode": 1, "alpha_bar": 2.0}),
    ("optimised, alpha_bar = 4", {"alpha_mode": 1, "alpha_bar": 4.0}),
    ("optimised, alpha_bar = 10", {"alpha_mode": 1, "alpha_bar": 10.0}),
)


def _lp(rt, hs, Lfhs, j):
    from safegen.params import scalar
    from safegen import qp as sqp
    v = rt.v
    return sqp.alpha_lp(hs[j], Lfhs[j], scalar(v, "alpha_min"), scalar(v, "alpha_bar"),
                        int(scalar(v, "alpha_guard")) == 1)


def policy_psi_plus(rt, terms, hs, Lfhs, j, u_nom):
    """(4.14) with Psi = +[L_f h, h]: min alpha_1 L_f h + alpha_2 h (the slack, i.e. the ACS, minimised).
    Exact for h > 0: alpha_2 = alpha_min, alpha_1 = alpha_bar if L_f h < 0 else 2 sqrt(alpha_min)."""
    from safegen.params import scalar
    amin, abar = scalar(rt.v, "alpha_min"), scalar(rt.v, "alpha_bar")
    if not hs[j] > 0:
        return rt.state.alpha.copy(), 1
    a1 = abar if Lfhs[j] < 0 else 2.0 * np.sqrt(amin)
    return np.array([a1, amin]), 0


def policy_once(rt, terms, hs, Lfhs, j, u_nom):
    """(4.14) solved once at the initial state (an offline tuning), then kept."""
    if rt.state.k > 0:
        return rt.state.alpha.copy(), 0
    a = _lp(rt, hs, Lfhs, j)
    return (rt.state.alpha.copy(), 1) if a is None else (a, 0)


def policy_when_infeasible(rt, terms, hs, Lfhs, j, u_nom):
    """Keep alpha (from alpha(t0)); solve (4.14) only when the QP with the current alpha is infeasible."""
    a = rt.state.alpha.copy()
    if rt.solve_qp(terms, a, u_nom)[1] == 0:
        return a, 0
    b = _lp(rt, hs, Lfhs, j)
    return (a, 1) if b is None else (b, 0)


def policy_when_active(rt, terms, hs, Lfhs, j, u_nom):
    """Keep alpha (from alpha(t0)); solve (4.14) only when u_nom violates a CBF row with the current alpha."""
    from safegen.params import scalar
    from safegen.symbolic import cbf
    v = rt.v
    a = rt.state.alpha.copy()
    active = False
    for t in terms:
        A, b = cbf.hocbf_rows(t, a, scalar(v, "control_period"), int(scalar(v, "sampled_row")) == 1,
                              scalar(v, "cbf_margin"))
        active |= bool(np.any(A @ u_nom < b))
    if not active:
        return a, 0
    c = _lp(rt, hs, Lfhs, j)
    return (a, 1) if c is None else (c, 0)


STUDY_PY = (
    ("(4.14) with Psi = +xi (min slack)", policy_psi_plus),
    ("(4.14) once at t0, then fixed", policy_once),
    ("(4.14) only when the QP is infeasible", policy_when_infeasible),
    ("(4.14) only when a CBF row is active", policy_when_active),
)


def shortest_path_length(p0, p_d, c, r, goal_tol, n: int = 7200) -> float:
    """Length of the shortest planar path from p0 into the goal ball ||p - p_d|| <= goal_tol that stays
    outside the open disc |p - c| < r: tangent - arc - tangent, minimised over the ball's boundary
    (a lower bound on ``path_length`` of any collision-free run)."""
    p0, p_d, c = (np.asarray(a, float) for a in (p0, p_d, c))

    def geodesic(q):
        d = q - p0
        s = np.clip(-(p0 - c) @ d / max(d @ d, 1e-300), 0.0, 1.0)
        if np.linalg.norm(p0 + s * d - c) >= r:
            return float(np.linalg.norm(d))
        a, b = np.linalg.norm(p0 - c), np.linalg.norm(q - c)
        th = abs(np.arctan2(*(p0 - c)[::-1]) - np.arctan2(*(q - c)[::-1])) % (2 * np.pi)
        th = min(th, 2 * np.pi - th)
        return float(np.sqrt(a * a - r * r) + np.sqrt(b * b - r * r) + r * (th - np.arccos(r / a) - np.arccos(r / b)))

    best = np.inf
    for phi in np.linspace(0.0, 2 * np.pi, n, endpoint=False):
        q = p_d + goal_tol * np.array([np.cos(phi), np.sin(phi)])
        if np.linalg.norm(q - c) >= r:
            best = min(best, geodesic(q))
    return best


def _study_row(name, backend, m, values, res):
    from safegen.results import build_summary
    r = build_summary(m, values, res)["metrics"]
    od = res.col("obstacle_distance")
    near = np.flatnonzero(od <= 0.05)
    al = res.block("alpha", 2)
    return dict(name=name, backend=backend, path=r["path_length"], path_total=r["path_length_total"],
                min_barrier=r["min_barrier"], time_to_goal=r["time_to_goal"], input_violations=r["input_violations"],
                braking=r["braking_steps"], t_contact=(float(res.col("t")[near[0]]) if near.size else None),
                alpha2=(float(al[:, 1].min()), float(al[:, 1].max())), status=res.status)


class _PolicyController:
    """The declared controller with another alpha selection in the Python reference (study only)."""

    def __init__(self, base, policy):
        self._base, self._policy = base, policy

    def __getattr__(self, name):
        return getattr(self._base, name)

    def python_runtime(self, values):
        from safegen.methods.cbf_qp import CbfQpRuntime
        policy = self._policy

        class _Rt(CbfQpRuntime):
            def select_alpha(self, terms, hs, Lfhs, j, u_nom):
                return policy(self, terms, hs, Lfhs, j, u_nom)

        return _Rt(self._base, values)


def study(c_variants=STUDY_C, py_variants=STUDY_PY) -> list[dict]:
    """Path length, min_barrier (RK4 sub-steps), time to goal, input violations of each reading."""
    import dataclasses
    import safegen.models as catalogue
    from safegen import build, simulate

    m = catalogue.load("cbf_reach_avoid")
    rows = []
    for name, ov in c_variants:
        values = m.resolve(ov)
        rows.append(_study_row(name, "C", m, values, build.run_c(m, values)))
    for name, pol in py_variants:
        mp = dataclasses.replace(m, controller=_PolicyController(m.controller, pol))
        values = mp.resolve({"alpha_mode": 1})
        rows.append(_study_row(name, "Python", mp, values, simulate.run_python(mp, values)))
    return rows


def print_table(rows) -> None:
    m = __import__("safegen.models", fromlist=["load"]).load("cbf_reach_avoid")
    v = m.resolve({})
    lb = shortest_path_length(v["p0"], v["p_d"], v["obstacle_c"], float(v["obstacle_r"][0]), float(v["goal_tol"][0]))
    print(f"shortest collision-free path into the goal ball: {lb:.4f} m")
    print("| reading | backend | path to goal | whole run | min_barrier | time to goal | first within 5 cm "
          "of obstacle | alpha_2 range | input viol. | braking |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    f = lambda x, s: "-" if x is None else format(x, s)  # noqa: E731
    for r in rows:
        print(f"| {r['name']} | {r['backend']} | {r['path']:.3f} m | {r['path_total']:.3f} m | {r['min_barrier']:.2e} | "
              f"{f(r['time_to_goal'], '.1f')} s | {f(r['t_contact'], '.1f')} s | "
              f"{r['alpha2'][0]:.3g}..{r['alpha2'][1]:.3g} | {r['input_violations']} | {r['braking']} |")


SWEEP_A1 = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0)
SWEEP_A2 = (0.25, 0.5, 1.0, 2.0, 4.0, 7.0)


def sweep_fixed(a1s=SWEEP_A1, a2s=SWEEP_A2) -> dict:
    """Path to goal (m) of fixed alpha = [a1, a2] on a grid (generated C); None where a1^2 < 4 a2."""
    import safegen.models as catalogue
    from safegen import build
    from safegen.results import build_summary

    m = catalogue.load("cbf_reach_avoid")
    out = {}
    for a1 in a1s:
        for a2 in a2s:
            if a1 * a1 < 4.0 * a2:
                continue
            values = m.resolve({"alpha_mode": 0, "alpha": [a1, a2]})
            r = build_summary(m, values, build.run_c(m, values))["metrics"]
            out[(a1, a2)] = (r["path_length"], r["min_barrier"], r["goal_reached"])
    return out


def print_sweep(res, a1s=SWEEP_A1, a2s=SWEEP_A2) -> None:
    print("path to goal of fixed alpha (m; * = min_barrier < 0, ! = goal not reached)")
    print("| alpha_1 \\ alpha_2 | " + " | ".join(f"{a2:g}" for a2 in a2s) + " |")
    print("|---" * (len(a2s) + 1) + "|")
    for a1 in a1s:
        cells = []
        for a2 in a2s:
            r = res.get((a1, a2))
            cells.append("" if r is None else f"{r[0]:.3f}" + ("*" if r[1] < 0 else "") + ("" if r[2] else "!"))
        print(f"| {a1:g} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    print_table(study())
    print()
    print_sweep(sweep_fixed())
