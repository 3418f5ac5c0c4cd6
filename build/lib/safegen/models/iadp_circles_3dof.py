"""``iadp_circles_3dof`` (Sec. 7.5, second experiment, in simulation): three task-space circles in sequence,
turned into joint references by the CLIK helper of the rigid-body layer, tracked by the decoupled incremental ADP of
chapter 7 (``iadp_track``, parallel 2-D critics) on the 3-DoF LSR arm (``models/lsr3dof.py``, ``payload``).

Printed and used: circles c = (0.68, 0.05), (0.72, 0.05), (0.75, 0.05), r = 0.2, 0.16, 0.12, in sequence;
Table 7.1: g_bar = [14, 32, 80], k_i1 = k_i2 = 8, W_i(0) = 0, Q_1 = diag(16, 10), Q_2 = diag(18, 10),
Q_3 = diag(0.2, 0.1), beta = 1, cbar_i = 4, k_t = 0.1, k_e = 0.1, P = 10, Gamma = 0.01 I, 0.03 I, 0.01 I;
1 kHz, numerical differentiation of the measured angles (as in Sec. 7.5).  Table 7.1's x(0) = [0, 0, 0, 0],
u(0) = [0, 0] has the sizes of a 2-DoF arm (garbled); read as q(0) = 0, q'(0) = 0, u(0) = 0.

**Reachability (printed circles are not all reachable).**  The first two circles' rightmost point
(0.88, 0.05) is 0.8814 m from the base, beyond the reach l1 + l2 + l3 = 0.88 m.  Measured: the damped CLIK
on the printed circle 1 ends at the stretched (singular) arm there (residual 1.84 mm), flips the elbow branch
while passing it (loop closure 0.5 rad) and gives joint accelerations of ~275 rad/s^2 (differences at 10 ms):
not a reference a joint controller can follow.  The reference here is therefore the printed circle with a
smooth radial *dent* near its rightmost point, p(theta) = c + (r - delta b(phi)) [cos theta, sin theta],
b = cos^4(pi phi / (2 W)) for |phi| < W (phi the angle from the rightmost direction, W = ``dent_width``), delta
the smallest value (bisection) that keeps every point within ``reach - reach_margin`` (10 mm): delta = 12.0,
11.9, 1.7 mm for circles 1-3.  The CLIK of that path converges (residual < 1e-12 m); its distance to the
printed circle (the dent) is reported separately (``path_deviation``) from the tracking error.

**Reference** (a CasADi expression of t and scenario parameters, derived at declaration, recomputed when a
geometry parameter is ``--set``): each circle starts at its leftmost point, counter-clockwise, one loop in
``circle_period``; the CLIK joint path of each loop (continued from the previous loop's configuration; the
first from ``ik_guess``) is fitted by a Chebyshev series of degree CHEB_DEGREE on the loop's window (least
squares on 2001 samples); between loops, and from q(0) = 0 to circle 1, quintics in joint space match q, q',
q'' of both ends (C^2 reference).  q_d', q_d'' by CasADi.  Fit error: ``fit_error_joint`` (max |q_fit -
q_clik|), and in task space ``fit_error_task`` (max |h(q_fit) - p_dented|), both reported.

**Metrics** (forward kinematics h (A.3) of the *measured-state* q, i.e. the true arm): ``task_error_mm``
(|h(q) - h(q_d)|: against the reachable, fitted path, every control sample), ``circle_error_mm`` (|h(q) -
printed circle| during the three loops), ``path_deviation_mm`` (|h(q_d) - printed circle|: dent + fit).
"""
from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np
from numpy.polynomial import chebyshev as cheb

from safegen.methods.iadp import IadpTrackController
from safegen.params import Param
from safegen.rigidbody.ik import clik
from safegen.spec import Monitor, Scenario, standard_scenario_params

from . import ch3, iadp_track_3dof, issblf_3dof, lsr3dof

SECTION = "Sec. 7.5"
NC = 3                       # circles
CHEB_DEGREE = 45             # Chebyshev degree per loop (compile-time size of the reference)
NCH = CHEB_DEGREE + 1
REACH = 0.30 + 0.24 + 0.34   # l1 + l2 + l3 (A.3)
CENTRES = (0.68, 0.05, 0.72, 0.05, 0.75, 0.05)
RADII = (0.2, 0.16, 0.12)
FIT_SAMPLES = 2001


def _dent_profile(theta, width):
    phi = np.angle(np.exp(1j * theta))          # angle from the rightmost direction, in (-pi, pi]
    return np.where(np.abs(phi) < width, np.cos(np.pi * phi / (2.0 * width)) ** 4, 0.0)


def dented_circle(times, centre, radius, delta, width, period):
    """Points (N x 3) of the circle from its leftmost point, counter-clockwise, dented by delta b(phi)."""
    th = np.pi + 2.0 * np.pi * np.asarray(times, float) / period
    rr = radius - delta * _dent_profile(th, width)
    return np.stack([centre[0] + rr * np.cos(th), centre[1] + rr * np.sin(th), np.zeros_like(th)], axis=1)


def dent_depth(centre, radius, width, rmax, samples: int = 4001) -> float:
    """Smallest delta (bisection, 60 halvings) with max |p(theta)| <= rmax."""
    t = np.linspace(0.0, 1.0, samples)
    def worst(d):
        return np.linalg.norm(dented_circle(t, centre, radius, d, width, 1.0)[:, :2], axis=1).max()
    if worst(0.0) <= rmax:
        return 0.0
    lo, hi = 0.0, radius
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if worst(mid) <= rmax else (mid, hi)
    return hi


def _quintic(q0, v0, a0, q1, v1, a1, T):
    """Coefficients a_0..a_5 (per joint, 3 x 6) of sum a_j s^j on [0, T] matching q, q', q'' at both ends."""
    A = np.array([[1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0], [0, 0, 2, 0, 0, 0],
                  [1, T, T**2, T**3, T**4, T**5], [0, 1, 2 * T, 3 * T**2, 4 * T**3, 5 * T**4],
                  [0, 0, 2, 6 * T, 12 * T**2, 20 * T**3]], float)
    rhs = np.stack([q0, v0, a0, q1, v1, a1])          # 6 x 3
    return np.linalg.solve(A, rhs).T


def _cheb_ends(cf, T):
    """(q, q', q'') at tau = -1 and +1 of a Chebyshev series on a window of length T (per joint)."""
    d1, d2 = cheb.chebder(cf, 1), cheb.chebder(cf, 2)
    s = 2.0 / T
    ends = []
    for tau in (-1.0, 1.0):
        ends.append((cheb.chebval(tau, cf), s * cheb.chebval(tau, d1), s * s * cheb.chebval(tau, d2)))
    return ends


@lru_cache(maxsize=16)
def derive_reference(centres, radii, period, lead, trans, margin, width, q0, guess) -> dict:
    """The derived reference (Chebyshev + quintic coefficients) and its figures (see module doc)."""
    _, urdf, _ = issblf_3dof._arm()
    import pinocchio as pin

    data, fid = urdf.createData(), urdf.getFrameId("ee")

    def fk(q):
        pin.framesForwardKinematics(urdf, data, q)
        return data.oMf[fid].translation[:2].copy()

    t = np.linspace(0.0, period, FIT_SAMPLES)
    tau = 2.0 * t / period - 1.0
    qstart = np.asarray(guess, float)
    coeffs, deltas, fit_j, fit_t, ik_res, dev_printed = [], [], 0.0, 0.0, 0.0, 0.0
    for k in range(NC):
        c, r = centres[2 * k:2 * k + 2], radii[k]
        d = dent_depth(c, r, width, REACH - margin)
        pts = dented_circle(t, c, r, d, width, period)
        res = clik(urdf, "ee", pts, qstart, axes=(0, 1), tol=1e-12)
        cf = cheb.chebfit(tau, res.q, CHEB_DEGREE)            # (NCH x 3)
        qf = cheb.chebval(tau, cf).T
        fit_j = max(fit_j, float(np.abs(qf - res.q).max()))
        fit_t = max(fit_t, max(float(np.linalg.norm(fk(a) - b[:2])) for a, b in zip(qf[::10], pts[::10])))
        ik_res = max(ik_res, float(res.error.max()))
        printed = dented_circle(t, c, r, 0.0, width, period)
        dev_printed = max(dev_printed, float(np.abs(pts - printed).max()))
        coeffs.append(cf.T)                                   # 3 x NCH
        deltas.append(d)
        qstart = res.q[-1]
    quint = []
    zero = np.zeros(3)
    prev = (np.asarray(q0, float), zero, zero)
    for k in range(NC):
        (qa, va, aa), (qb, vb, ab) = _cheb_ends(coeffs[k].T, period)
        T = lead if k == 0 else trans
        quint.append(_quintic(*prev, qa, va, aa, T))
        prev = (qb, vb, ab)
    return dict(cheb=np.stack(coeffs).reshape(-1), quintic=np.stack(quint).reshape(-1), dents=tuple(deltas),
                fit_error_joint=fit_j, fit_error_task=fit_t, ik_residual=ik_res, dent_max=dev_printed,
                duration=lead + NC * period + (NC - 1) * trans)


def _key(values):
    f = lambda n: tuple(float(x) for x in np.asarray(values[n], float).reshape(-1))  # noqa: E731
    return (f("circle_centres"), f("circle_radii"), f("circle_period")[0], f("lead_time")[0],
            f("transition_time")[0], f("reach_margin")[0], f("dent_width")[0], f("q0"), f("ik_guess"))


DERIVED = ("ref_cheb", "ref_quintic", "duration")


def derived_reference(values, overrides) -> dict:
    d = derive_reference(*_key(values))
    out = {"ref_cheb": d["cheb"], "ref_quintic": d["quintic"], "duration": d["duration"]}
    return {k: v for k, v in out.items() if k not in overrides}


# ------------------------------------------------------------------ symbolic reference
def _clenshaw(c, tau):
    b1, b2 = 0.0, 0.0
    for j in range(c.numel() - 1, 0, -1):
        b1, b2 = c[j] + 2.0 * tau * b1 - b2, b1
    return c[0] + tau * b1 - b2


def _segments(t, period, lead, trans):
    """Start times of the loops and of the quintics (lead-in, then transitions)."""
    loop_start = [lead + k * (period + trans) for k in range(NC)]
    quint_start = [0.0] + [loop_start[k - 1] + period for k in range(1, NC)]
    return loop_start, quint_start


def reference_expression(t, cf, qc, period, lead, trans):
    """q_d(t): quintic, loop 1, quintic, loop 2, quintic, loop 3 (held after the last loop)."""
    loop_start, quint_start = _segments(t, period, lead, trans)
    C = ca.reshape(cf, NCH, 3 * NC)          # column (k, joint) = chebyshev coefficients
    Qc = ca.reshape(qc, 6, 3 * NC)
    q = []
    for j in range(3):
        expr = None
        for k in reversed(range(NC)):
            tau = ca.fmin(ca.fmax(2.0 * (t - loop_start[k]) / period - 1.0, -1.0), 1.0)
            loop = _clenshaw(C[:, 3 * k + j], tau)
            s = ca.fmax(t - quint_start[k], 0.0)
            a = Qc[:, 3 * k + j]
            quin = a[0] + s * (a[1] + s * (a[2] + s * (a[3] + s * (a[4] + s * a[5]))))
            seg = ca.if_else(t < loop_start[k], quin, loop)
            expr = seg if expr is None else ca.if_else(t < loop_start[k] + period, seg, expr)
        q.append(expr)
    return ca.vertcat(*q)


def printed_circle_expression(t, centres, radii, period, lead, trans):
    """(printed circle point, 1 inside a loop window else 0)."""
    loop_start, _ = _segments(t, period, lead, trans)
    p, on = ca.SX.zeros(2), 0
    for k in range(NC):
        inside = ca.logic_and(t >= loop_start[k], t <= loop_start[k] + period)
        th = np.pi + 2.0 * np.pi * (t - loop_start[k]) / period
        pk = ca.vertcat(centres[2 * k] + radii[k] * ca.cos(th), centres[2 * k + 1] + radii[k] * ca.sin(th))
        p = ca.if_else(inside, pk, p)
        on = ca.if_else(inside, 1.0, on)
    return p, on


def scenario(name: str, x: ca.SX, fk_of) -> Scenario:
    t = ca.SX.sym("t")
    cf, qc = ca.SX.sym("ref_cheb", NC * 3 * NCH), ca.SX.sym("ref_quintic", NC * 3 * 6)
    period, lead, trans = ca.SX.sym("circle_period"), ca.SX.sym("lead_time"), ca.SX.sym("transition_time")
    qd = reference_expression(t, cf, qc, period, lead, trans)
    ref = ca.SX.sym("ref", 9)
    centres, radii = ca.SX.sym("circle_centres", 2 * NC), ca.SX.sym("circle_radii", NC)
    speriod, slead, strans = ca.SX.sym("circle_period"), ca.SX.sym("lead_time"), ca.SX.sym("transition_time")
    pc, on = printed_circle_expression(t, centres, radii, speriod, slead, strans)
    p, p_d = fk_of(x[:3]), fk_of(ref[:3])
    q0 = (0.0, 0.0, 0.0)
    guess = tuple(issblf_3dof.start_configuration().round(12).tolist())
    d = derive_reference(CENTRES, RADII, 10.0, 3.0, 2.0, 0.01, float(np.pi / 2), q0, guess)
    params = standard_scenario_params(d["duration"], 1e-3, substeps=2, log_every=10) + [
        Param("circle_centres", CENTRES, "m", "centres of circles 1-3 (2 x 3, column-major; printed)", SECTION,
              role="scenario", size=2 * NC),
        Param("circle_radii", RADII, "m", "radii of circles 1-3 (printed)", SECTION, role="scenario", size=NC,
              check=lambda a: None if np.all(np.asarray(a) > 0) else "must be > 0"),
        Param("circle_period", 10.0, "s", "time of one loop (not printed)", SECTION, role="scenario", positive=True),
        Param("lead_time", 3.0, "s", "quintic from q(0) to circle 1's start (not printed)", SECTION, role="scenario",
              positive=True),
        Param("transition_time", 2.0, "s", "quintic between loops (not printed)", SECTION, role="scenario",
              positive=True),
        Param("reach_margin", 0.01, "m", "the reference stays within reach - margin (dent; see notes)", SECTION,
              role="scenario", low=1e-4, high=0.1),
        Param("dent_width", float(np.pi / 2), "rad", "half-width W of the dent around the rightmost point",
              SECTION, role="scenario", low=0.05, high=np.pi),
        Param("ik_guess", guess, "rad", "start of the CLIK corrector for circle 1's first point (elbow up)",
              SECTION, role="scenario", size=3),
        Param("ref_cheb", tuple(d["cheb"].tolist()), "rad", f"Chebyshev coefficients of the loops ({NC} loops x 3 "
              f"joints x {NCH}; derived)", SECTION, role="scenario", size=NC * 3 * NCH),
        Param("ref_quintic", tuple(d["quintic"].tolist()), "rad, s", f"quintic coefficients (lead-in, transitions: "
              f"{NC} x 3 joints x 6; derived)", SECTION, role="scenario", size=NC * 3 * 6),
        Param("q0", q0, "rad", "initial joint angles (Table 7.1: x(0) = 0)", SECTION, role="scenario", size=3),
        Param("qd0", (0.0, 0.0, 0.0), "rad/s", "initial joint velocities", SECTION, role="scenario", size=3),
        Param("error_bound", 1e3, "rad", "bound of the joint-error monitor (records max |e1|)", SECTION,
              role="scenario", positive=True),
        Param("mm_bound", 1e9, "mm", "bound of the task-space monitors (they record max values)", SECTION,
              role="scenario", positive=True),
        *ch3.sensor_params(SECTION),
    ]
    dev = 1e3 * (p_d - pc) * on
    return Scenario(
        name=name, t=t, reference=qd, ref_order=2, ref_p=(cf, qc, period, lead, trans),
        ref_p_names=("ref_cheb", "ref_quintic", "circle_period", "lead_time", "transition_time"),
        initial_state=("q0", "qd0"), params=tuple(params), x_sym=x,
        signals=(("e1", x[:3] - ref[:3]),
                 ("task_error_mm", ca.norm_2(1e3 * (p - p_d))),
                 ("circle_error_mm", ca.norm_2(1e3 * (p - pc) * on)),
                 ("path_deviation_mm", ca.norm_2(dev)),
                 ("on_circle", on)),
        signal_param_names=("circle_centres", "circle_radii", "circle_period", "lead_time", "transition_time"),
        signal_param_syms=(centres, radii, speriod, slead, strans),
        monitors=(Monitor("tracking_error", "e1", "error_bound", "error_bound", lower_sign=-1.0,
                          doc="joint tracking error (records max |e1| per joint)"),
                  Monitor("task_error", "task_error_mm", "mm_bound", "mm_bound", lower_sign=-1.0,
                          doc="|h(q) - h(q_d)| in mm (records its max over every control sample)"),
                  Monitor("circle_error", "circle_error_mm", "mm_bound", "mm_bound", lower_sign=-1.0,
                          doc="|h(q) - printed circle| in mm during the loops (records its max)")),
        ref_names=tuple(f"qd{i}" for i in (1, 2, 3)) + tuple(f"qd{i}_d" for i in (1, 2, 3))
        + tuple(f"qd{i}_dd" for i in (1, 2, 3)), ref_sym=ref)


class CirclesTrackController(IadpTrackController):
    """``iadp_track`` with the task-space figures of this scenario added to its metrics."""

    def metrics(self, model, values, result) -> dict:
        out = super().metrics(model, values, result)
        mons = result.monitors
        for key in ("task_error", "circle_error"):
            if key in mons:
                out[f"max_{key}_mm"] = float(mons[key]["max_abs"][0])
        if result.data.shape[0]:
            on = result.col("on_circle") > 0.5
            te, ce = result.col("task_error_mm"), result.col("circle_error_mm")
            out["rms_task_error_mm"] = float(np.sqrt(np.mean(te ** 2)))
            out["rms_task_error_on_circles_mm"] = float(np.sqrt(np.mean(te[on] ** 2))) if on.any() else 0.0
            out["rms_circle_error_mm"] = float(np.sqrt(np.mean(ce[on] ** 2))) if on.any() else 0.0
            out["max_path_deviation_mm"] = float(result.col("path_deviation_mm").max())
        d = derive_reference(*_key(values))
        out["reference"] = {"dent_mm": [1e3 * x for x in d["dents"]], "ik_residual_m": d["ik_residual"],
                            "fit_error_joint_rad": d["fit_error_joint"], "fit_error_task_mm": 1e3 * d["fit_error_task"],
                            "note": "dent: distance of the reachable path to the printed circle; ik_residual: CLIK "
                                    "of the dented path; fit: Chebyshev degree %d vs the CLIK samples" % CHEB_DEGREE}
        return out


def controller(**kw) -> CirclesTrackController:
    gains = dict(gbar=(14.0, 32.0, 80.0), k1=8.0, k2=8.0, Q=(16.0, 10.0, 18.0, 10.0, 0.2, 0.1), cbar=4.0, beta=1.0,
                 Gamma=(0.01,) * 4 + (0.03,) * 4 + (0.01,) * 4, kt=0.1, ke=0.1, P=10, record_every=10,
                 tde_source=1, P_max=20)
    gains.update(kw)
    return CirclesTrackController(3, joint_names=("q1", "q2", "q3"), **gains)


def iadp_circles_3dof():
    pl = iadp_track_3dof._plant()
    x = ca.SX.sym("x", pl.nx)
    manip, _, ee = issblf_3dof._arm()
    fk_of = lambda q: ca.substitute(ee, manip.q, q)   # noqa: E731  (A.3), derived from the URDF
    sensor = ch3.task_sensor(pl, pl.x[:3], ("q1", "q2", "q3"))
    model = ch3.Ch3Model(name="iadp_circles_3dof", title="decoupled incremental tracking of three CLIK circles on "
                         "the 3-DoF arm", section=SECTION, plant=pl, controller=controller(),
                         scenario=scenario("iadp_circles_3dof", x, fk_of), sensor=sensor, notes=__doc__,
                         input_ranges=iadp_track_3dof.LSR_RANGES, command_limits=iadp_track_3dof.LSR_LIMITS,
                         mujoco=lsr3dof.mujoco())
    return ch3.with_derived(model, derived_reference)
