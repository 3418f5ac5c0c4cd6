"""Chapter 3: ISS-PS-BLF tracking on the time-delay-estimation (incremental) system.

Everything about this method is in this file (parameters, kernels, the Python reference runtime,
metrics) plus its C runtime template ``templates/iss_blf_controller.c.j2``, which mirrors
:class:`IssBlfRuntime` line by line; the barrier and the law are in ``symbolic/iss_blf.py``.

**Incremental system** (3.5)-(3.7), (3.22).  For x2' = f + g u + g d with a chosen constant
g_bar (m x nu, full row rank, used through g_bar^+ = g_bar^T (g_bar g_bar^T)^{-1}), time-delayed
data estimate h_hat = g_bar^+ x2'_0 - u_0 (3.6), and the command is u = u_0 + Delta_u (3.22).  In
discrete time the delayed pair (x2'_0, u_0) is (the latest acceleration sample, the command held
while it was produced): u_0 = u_(k-1), and x2'_0 is, selectable by ``tde_source``:

* 0 (``plant``): the acceleration measured at t_k^- under u_(k-1) (the sensor's third block; in
  simulation the true p'' of the plant -- the consistent pair of (3.6));
* 1 (``differentiate``): backward differences of the measured position, as the experiments
  differentiate encoder angles: v_k = (p_k - p_(k-1))/h, a_k = (v_k - v_(k-1))/h, each optionally
  low-pass filtered (``diff_filter`` = T_f > 0: y+ = c y + (1 - c) raw, c = e^{-h/T_f}, exact for a
  piecewise-constant input).  The robot starts at rest: v_0 = a_0 = 0.  The velocity used for e2
  is then the (filtered) difference as well.  That acceleration belongs to the input
  F(z) (u_(k-1) + u_(k-2)) / 2, not to u_(k-1): with ``tde_sync = 1`` u_0 is that
  synchronised input (``tde.synchronise``; exact for constant f, g), which keeps the loop stable under
  the filter lag (README, chapter 3: the LSR arm takes T_f = 20 ms, the printed pairing fails at 2 ms).
  Default 0 (the printed pairing): without a filter it tracks slightly better (measured, README).

**Control** (3.15)-(3.21): e1 = p - p_d, z = p_d' - P^{-1} L1 e1, e2 = x2 - z,
Delta_u = g_bar^+ (z' - x2'_0 - L2 e2 - P e1).

**Null-space posture task** (optional, ``posture=True``; not in the dissertation, which controls a
non-redundant arm).  On a redundant arm (nu > m) the increment (3.21) lies in the range of g_bar^T, so
the null space of g_bar gets no feedback and drifts (gravity drags it).  With joint positions q and speeds
q' measured (the measurement is then [p, p', p'', q, q']), the command is split into the incremental
state w and a posture term:

    w_k   = w_0 + Delta_u_k,  w_0 = w_(k-1)                                     ((3.21)-(3.22) on w)
    u_N,k = N M_p (-K_p (q_k - q_rest) - K_d q'_k),  N = I - g_bar^+ g_bar      (posture, static PD)
    u_k   = w_k + u_N,k.

N is derived by CasADi from the runtime g_bar (:func:`tde.nullspace`); init evaluates the product N M_p
once, as it does g_bar^+.  M_p (``posture_inertia``, symmetric positive definite, checked at init)
weights the desired null-space acceleration -K_p (q - q_rest) - K_d q' by a joint-space inertia; M_p = I
(the default) makes K_p, K_d joint stiffness and damping.  The recipes use M_p = I with per-joint gains on
the diagonal of M(q_rest) (``models/ch3.py: posture_gains``); M_p = M(q_rest) measured worse
(docs/chapter3.md).  Why the time-delay estimate stays consistent: the incremental model predicts
p''_k = p''_(k-1) + g_bar (u_k - u_(k-1)) from the *total* applied input; u_k - u_(k-1) = Delta_u_k +
u_N,k - u_N,(k-1), and g_bar N = 0, so g_bar (u_k - u_(k-1)) = g_bar Delta_u_k = v_k - p''_(k-1): the
task-space prediction is that of (3.21) unchanged, i.e. h_hat (3.6) pairs x2'_0 with the total input
that produced it, u_0 = w_0 + u_N,(k-1).  Keeping w separate (not u_k = u_(k-1) + Delta_u + u_N) keeps
the posture term a proportional-derivative one (added to u each step it would integrate).  With
actuator limits the applied u is saturated and w_k := sat(u_k) - u_N,k, so u_0 is again the applied
total; with ``tde_sync = 1`` w_0 is the synchronised w (the filter is linear, so it equals the
synchronised total input minus the synchronised u_N).  Without the posture task w = u exactly (the
generated code is that of the printed method).  The gains ``posture_kp``, ``posture_kd`` (>= 0, per
joint), ``posture_inertia`` and the rest posture ``q_rest`` (inside the declared joint-position ranges) are
checked at init; joint measurements outside their declared ranges return ``implausible_input`` like any
other entry.

**Diagnostics**: the estimation error of the previous step, xi_(k-1) = g_bar^+ (x2'_0 - v_(k-1))
with v = z' - L2 e2 - P e1 the commanded acceleration ((3.27)-(3.28)), and its running maximum
norm.  The measurement layout is [p (m), p' (m), p'' (m)] (a model's ``Sensor``), followed by [q (nu), q' (nu)]
with the posture task.

A step is transactional: a non-finite measurement, an error outside the performance set (the BLF
is singular there) or a non-finite command returns a status and leaves the state unchanged.

**Guards** (``guards.py``).  A measurement or reference outside its declared physical range returns
``implausible_input`` before anything is computed, so the time-delay estimate (the delayed pair
(x2'_0, u_0), the differentiator's memory) never learns from it; a non-finite velocity, acceleration
estimate or command is refused (``nonfinite_output``).  With declared actuator limits the command is
u = sat(u_0 + Delta_u), a change of (3.22), and the saturated, applied u is the u_0 of the next
increment, so h_hat (3.6) pairs x2'_0 with the input that really produced it.  The saturation error
g_bar (sat(u) - u) then enters the estimation error xi of (3.27)-(3.28) like a disturbance: Theorem 3.1
still gives input-to-state stability of (e1, e2) with respect to xi, with the larger xi while the
command is clipped (no guarantee that the performance set is kept then).  Such a step returns the
advisory ``command_limited``; every failure status takes precedence (returned before saturation).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import casadi as ca
import numpy as np

from .. import guards, status
from ..errors import DeclarationError, ParameterError
from ..params import Param, first_violation, scalar
from ..spec import ControllerMethod, LogSignal
from ..symbolic import iss_blf
from . import tde


#: Theorem 3.1 needs L2 - I > 0 (the condition after (3.33))
L2_ABOVE_ONE = (("L2 > 1", "L2 - I must be positive definite: all entries > 1 (Thm. 3.1)"),)


def posture_params(m: int, nu: int, kp, kd, q_rest, inertia=None) -> tuple[Param, ...]:
    """The parameters of the null-space posture task (module doc).  q_rest must lie inside the declared
    physical range of the joint-position measurement (:func:`rest_inside_ranges`);
    ``inertia`` M_p (nu x nu, default I) must be symmetric positive definite (checked by init:
    :func:`symmetric_positive_definite`)."""
    # stated as "not outside", so that a non-finite range (declared later) is named by its own check
    rest = np.zeros(nu) if q_rest is None else np.broadcast_to(np.asarray(q_rest, float), (nu,))
    Mp = np.eye(nu) if inertia is None else np.asarray(inertia, float).reshape(nu, nu)
    return (
        Param("posture_kp", tuple(np.broadcast_to(np.asarray(kp, float), (nu,)).tolist()), "N m/rad",
              "posture stiffness K_p (diagonal) of the null-space task u_N = N M_p (-K_p (q - q_rest) - K_d q') "
              "(1/s^2 when posture_inertia is an inertia)", "posture", size=nu, low=0.0),
        Param("posture_kd", tuple(np.broadcast_to(np.asarray(kd, float), (nu,)).tolist()), "N m s/rad",
              "posture damping K_d (diagonal) of the null-space task (1/s when posture_inertia is an inertia)",
              "posture", size=nu, low=0.0),
        Param("posture_inertia", tuple(Mp.reshape(-1).tolist()), "-",
              f"weight M_p ({nu} x {nu}, row-major; symmetric positive definite, checked by init) of the posture "
              "task: I (gains are stiffness and damping) or a joint-space inertia [kg m^2]", "posture", size=nu * nu),
        Param("q_rest", tuple(rest.tolist()), "rad", "rest posture of the null-space task (inside the declared "
              "joint-position ranges: checked by init after the ranges themselves)", "posture", size=nu),
    )


def rest_inside_ranges(values, m: int, nu: int) -> bool:
    """Python twin of the C init's check: q_rest within meas_min/meas_max of the joint-position block
    (entries 3m .. 3m + nu - 1), checked after every declared domain (so a bad range is named by its own)."""
    q = np.asarray(values["q_rest"], float)
    lo = np.asarray(values["meas_min"], float)[3 * m:3 * m + nu]
    hi = np.asarray(values["meas_max"], float)[3 * m:3 * m + nu]
    return bool(np.all(q >= lo) and np.all(q <= hi))


def symmetric_positive_definite(A: np.ndarray) -> bool:
    """Python twin of the C init's check of ``posture_inertia``: exactly symmetric, and a Cholesky
    factorisation (in place, row by row) meets only positive pivots."""
    A = np.asarray(A, float)
    n = A.shape[0]
    if np.any(A != A.T):
        return False
    L = np.zeros_like(A)
    for i in range(n):
        for j in range(i + 1):
            acc = A[i, j]
            for k in range(j):
                acc -= L[i, k] * L[j, k]
            if i == j:
                if not acc > 0.0:
                    return False
                L[i, i] = np.sqrt(acc)
            else:
                L[i, j] = acc / L[j, j]
    return True


def gbar_matrix(values: Mapping[str, np.ndarray], m: int, nu: int) -> np.ndarray:
    """g_bar (m x nu) from its row-major parameter vector."""
    return np.asarray(values["gbar"], float).reshape(m, nu)


class IssBlfController(ControllerMethod):
    """ISS-PS-BLF tracking on the time-delay incremental system, model-free (Ch. 3)."""

    template = "iss_blf_controller.c.j2"

    def __init__(self, m: int, nu: int, *, gbar, L1, L2, eps, tde_source: int = 0, diff_filter: float = 0.0,
                 tde_sync: int = 0, u_init=None, task_names: tuple[str, ...] | None = None,
                 posture: bool = False, posture_kp=0.0, posture_kd=0.0, q_rest=None, posture_inertia=None):
        self.name = "iss_blf"
        self.m, self.nu_ = m, nu
        self.posture = bool(posture)
        self.nmeas, self.nref, self.nu = 3 * m + (2 * nu if self.posture else 0), 3 * m, nu
        self.task_names = task_names or tuple(f"p{i + 1}" for i in range(m))
        eps = np.broadcast_to(np.asarray(eps, float), (m,))
        self.params = (
            Param("gbar", tuple(np.asarray(gbar, float).reshape(-1).tolist()), "mixed",
                  f"constant input matrix g_bar ({m} x {nu}, row-major), used through its pseudo-inverse",
                  "(3.5)", size=m * nu),
            Param("L1", tuple(np.broadcast_to(L1, (m,)).tolist()), "1/s", "step-1 gain (diagonal of L1)",
                  "(3.17)", size=m, positive=True),
            Param("L2", tuple(np.broadcast_to(L2, (m,)).tolist()), "1/s", "step-2 gain (diagonal of L2), > 1",
                  "(3.21)", size=m, require=L2_ABOVE_ONE),
            Param("eps_lo", tuple(eps.tolist()), "m", "lower performance bound: e1 > -eps_lo", "(3.15)", size=m,
                  positive=True),
            Param("eps_hi", tuple(eps.tolist()), "m", "upper performance bound: e1 < eps_hi", "(3.15)", size=m,
                  positive=True),
            Param("tde_source", tde_source, "-", "x2'_0 for the time-delay estimate: 0 = measured (plant), "
                  "1 = backward differences of the measured position", "(3.6)", integer=True, low=0, high=1,
                  choices=(("measured", 0), ("differentiated", 1))),
            Param("diff_filter", diff_filter, "s", "time constant of the first-order filter on the differenced "
                  "velocity and acceleration (0: none; tde_source = 1 only)", "(3.6)", low=0.0),
            tde.sync_param(tde_sync, "u_0", "(3.6), (3.22)"),
            Param("u_init", tuple(np.zeros(nu) if u_init is None else np.broadcast_to(u_init, (nu,))), "as u",
                  "command before the first step (u_0 of the first increment)", "(3.22)", size=nu),
        )
        if self.posture:
            self.params += posture_params(m, nu, posture_kp, posture_kd, q_rest, posture_inertia)
        self.log_signals = (
            LogSignal("e1", m, "tracking error p - p_d"),
            LogSignal("e2", m, "backstepping error x2 - z"),
            LogSignal("V1", 1, "barrier value (3.15)"),
            LogSignal("du", nu, "increment Delta_u (3.21)"),
            LogSignal("a0", m, "x2'_0 used by the time-delay estimate"),
            LogSignal("xi", nu, "estimation error of the previous step g_bar^+ (x2'_0 - v_(k-1)) (3.28)"),
            LogSignal("xi_max", 1, "running maximum of |xi|"),
        )
        if self.posture:
            self.log_signals += (LogSignal("uN", nu, "null-space posture term u_N = N M_p (-K_p (q - q_rest) - K_d q')"),)

    # ------------------------------------------------------------ symbolic
    def symbols(self) -> dict:
        m, nu = self.m, self.nu
        return dict(x1=ca.SX.sym("x1", m), x2=ca.SX.sym("x2", m), a0=ca.SX.sym("a0", m),
                    ref=ca.SX.sym("ref", 3 * m), eps_lo=ca.SX.sym("eps_lo", m), eps_hi=ca.SX.sym("eps_hi", m),
                    L1=ca.SX.sym("L1", m), L2=ca.SX.sym("L2", m), gpinv=ca.SX.sym("gpinv", nu, m),
                    gbar=ca.SX.sym("gbar", m * nu), q=ca.SX.sym("q", nu), qd=ca.SX.sym("qd", nu),
                    q_rest=ca.SX.sym("q_rest", nu), kp=ca.SX.sym("posture_kp", nu),
                    kd=ca.SX.sym("posture_kd", nu), NM=ca.SX.sym("NM", nu, nu),
                    Mp=ca.SX.sym("posture_inertia", nu * nu))

    def law_expressions(self) -> dict:
        s = self.symbols()
        ex = iss_blf.law(s["x1"], s["x2"], s["ref"], s["eps_lo"], s["eps_hi"], s["L1"], s["L2"])
        ex["du"] = s["gpinv"] @ (ex["v"] - s["a0"])          # (3.21)
        G = ca.reshape(s["gbar"], self.nu, self.m).T
        ex["N"] = tde.nullspace(G)
        ex["NM"] = ex["N"] @ ca.reshape(s["Mp"], self.nu, self.nu).T             # N M_p, evaluated by init
        ex["uN"] = s["NM"] @ (-s["kp"] * (s["q"] - s["q_rest"]) - s["kd"] * s["qd"])   # posture (module doc)
        ex["sym"] = s
        return ex

    def kernels(self, prefix: str) -> list[ca.Function]:
        ex = self.law_expressions()
        s = ex["sym"]
        f_pinv = tde.pinv_kernel(f"{prefix}gbar_pinv", self.m, self.nu)   # full row rank: validate
        f_law = ca.Function(
            f"{prefix}iss_law",
            [s["x1"], s["x2"], s["a0"], s["ref"], s["eps_lo"], s["eps_hi"], s["L1"], s["L2"], s["gpinv"]],
            [ca.densify(ex[k]) for k in ("du", "e1", "e2", "v", "V1")],
            ["x1", "x2", "a0", "ref", "eps_lo", "eps_hi", "L1", "L2", "gpinv"],
            ["du", "e1", "e2", "v", "V1"])
        if not self.posture:
            return [f_pinv, f_law]
        f_null = ca.Function(f"{prefix}posture_projector", [s["gbar"], s["Mp"]], [ca.densify(ex["NM"])],
                             ["gbar", "posture_inertia"], ["NM"])
        f_post = ca.Function(f"{prefix}posture", [s[k] for k in ("q", "qd", "q_rest", "kp", "kd", "NM")],
                             [ca.densify(ex["uN"])], ["q", "qd", "q_rest", "posture_kp", "posture_kd", "NM"],
                             ["uN"])
        return [f_pinv, f_law, f_null, f_post]

    def describe_symbolic(self) -> list[str]:
        meas = "[p, p', p'', q, q']" if self.posture else "[p, p', p'']"
        lines = [f"task:        m = {self.m} coordinates [{', '.join(self.task_names)}], nu = {self.nu} inputs; "
                 f"measurement {meas}",]
        lines += self.kernel_lines()
        lines.append("  P = diag(s d(s e1)/de1) from V1 (3.15)-(3.16); z' by the chain rule; "
                     "du = g_bar^+ (z' - x2'_0 - L2 e2 - P e1) (3.21)")
        if self.posture:
            lines.append("  posture: u = w + u_N, w = w_0 + du, u_N = N M_p (-K_p (q - q_rest) - K_d q'), "
                         "N = I - g_bar^+ g_bar (g_bar N = 0: the task-space prediction is unchanged)")
        return lines

    def template_context(self, prefix: str) -> dict:
        return dict(m=self.m, posture=self.posture)

    def describe_model(self, model, values) -> list[str]:
        """The TDE condition of Lemma 3.1 at the initial state (``run`` reports it over the whole run)."""
        if model.sensor is None:
            return []
        x0 = model.initial_state(values)
        f = tde_figures(model, values, x0[None, :], self.m, self.nu)
        return [f"TDE at x(0): ||I - g_bar^+ g|| = {f['tde_condition']:.4g}, ||I - g g_bar^+|| = "
                f"{f['tde_condition_task']:.4g}, spectral radius {f['tde_spectral_radius_task']:.4g}, "
                f"min Re eig(g g_bar^+) = {f['tde_gain_min']:.4g} (Lemma 3.1; g = dp''/du of the true plant)"]

    # ---------------------------------------------------------- validation
    def validate(self, model, values) -> None:
        tde.check_gbar(values, "gbar", self.m, self.nu, model.name)
        if self.posture and model.input_ranges is None:
            raise DeclarationError(f"{model.name}: the posture task reads joint measurements; declare their "
                                   "physical ranges (input_ranges over [p, p', p'', q, q'])")
        if self.posture and not rest_inside_ranges(values, self.m, self.nu):
            lo = values["meas_min"][3 * self.m:3 * self.m + self.nu]
            hi = values["meas_max"][3 * self.m:3 * self.m + self.nu]
            raise ParameterError(f"{model.name}: q_rest = {values['q_rest'].tolist()} must lie inside the declared "
                                 f"joint-position ranges [{lo.tolist()}, {hi.tolist()}]")
        if int(values["tde_source"][0]) == 1 and float(values["control_period"][0]) <= 0:
            raise DeclarationError(f"{model.name}: differentiation needs a positive control_period")
        e1 = initial_error(model, values, self.m)
        lo, hi = values["eps_lo"], values["eps_hi"]
        bad = [i for i in range(self.m) if not (-lo[i] < e1[i] < hi[i])]
        if bad:
            raise DeclarationError(
                f"{model.name}: the initial tracking error e1(0) = {np.round(e1, 6).tolist()} is outside the "
                f"performance set -eps_lo < e1 < eps_hi (eps_lo = {lo.tolist()}, eps_hi = {hi.tolist()}) in "
                f"coordinates {[self.task_names[i] for i in bad]}: the ISS-PS-BLF (3.15) is undefined there; "
                "move the initial state or the reference start, or widen the bounds")

    # ------------------------------------------------------------ metrics
    def metrics(self, model, values, result) -> dict:
        """Chapter-3 metrics: tracking error, TDE condition (Lemma 3.1), xi, and the bandwidths of the
        sampling-rate rule (:func:`rate_figures`)."""
        out: dict = {}
        mons = result.monitors
        if "performance_violations" in mons:   # control samples with e1 outside the set (3.15)
            out["max_abs_tracking_error"] = mons["performance_violations"]["max_abs"]
        if "safety_violations" in mons:        # executed position outside C, on the RK4 grid
            out["max_abs_error_fine"] = mons["safety_violations"]["max_abs"]
        if result.data.shape[0]:
            t = result.col("t")
            late = t >= 0.5 * t[-1]
            if np.any(late):   # logged samples only (every log_every-th)
                e1 = result.block("e1", self.m)
                out["max_abs_tracking_error_second_half"] = np.abs(e1[late]).max(axis=0).tolist()
            out["tde_error_max"] = float(result.final("xi_max", 1)[0])
            out.update(tde_condition(model, values, result, self.m, self.nu))
        out.update(rate_figures(self, values, out.get("tde_gain_min")))
        return out

    def python_runtime(self, values: Mapping[str, np.ndarray]):
        return IssBlfRuntime(self, values)


#: Remark 6.3: the sampling frequency 2 pi / h should be at least this many times the loop's bandwidth
SAMPLING_RULE_FACTOR = 30.0


def error_dynamics(ctrl: IssBlfController, values) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, C) of the error loop (3.17)-(3.21) linearised at e = 0 with xi = 0: x1' = x2,
    x2' = v(x1, x2) + d, from an acceleration disturbance d on the first axis to e1 on it.  A is
    derived by CasADi from the controller's own law."""
    m = ctrl.m
    ex = ctrl.law_expressions()
    s = ex["sym"]
    x = ca.vertcat(s["x1"], s["x2"])
    f = ca.vertcat(s["x2"], ex["v"])
    A_fn = ca.Function("A", [x, s["ref"], s["eps_lo"], s["eps_hi"], s["L1"], s["L2"]], [ca.jacobian(f, x)])
    A = np.asarray(A_fn(np.zeros(2 * m), np.zeros(3 * m), values["eps_lo"], values["eps_hi"], values["L1"],
                        values["L2"]), float)
    B = np.vstack([np.zeros((m, 1)), np.eye(m)[:, :1]])
    C = np.hstack([np.eye(m)[:1], np.zeros((1, m))])
    return A, B, C


def bandwidth(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> float:
    """-3 dB bandwidth [rad/s] of the stable SISO system G(s) = C (sI - A)^-1 B: the smallest w with
    |G(jw)| = 10^(-3/20) |G(0)| (python-control's ``bandwidth``; a log-spaced scan for the first crossing,
    then bisection to 1e-12 relative); inf if |G| never falls that low, nan if G(0) = 0 or A is not
    Hurwitz."""
    if np.any(np.linalg.eigvals(A).real >= 0):
        return float("nan")
    eye = np.eye(A.shape[0])

    def mag(w: float) -> float:
        return float(abs((C @ np.linalg.solve(1j * w * eye - A, B))[0, 0]))

    level = mag(0.0) * 10.0 ** (-3.0 / 20.0)
    if level == 0.0:
        return float("nan")
    scale = float(np.max(np.abs(np.linalg.eigvals(A))))
    grid = scale * np.logspace(-8, 8, 1601)
    below = [w for w in grid if mag(w) < level]
    if not below:
        return float("inf")
    hi = below[0]
    i = int(np.searchsorted(grid, hi))
    lo = grid[i - 1] if i > 0 else 0.0
    while hi - lo > 1e-12 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if mag(mid) >= level else (lo, mid)
    return float(0.5 * (lo + hi))


def rate_figures(ctrl: IssBlfController, values, tde_gain_min: float | None) -> dict:
    """The sampling-rate rule of Remark 6.3 for the cascade at period h:

    * ``blf_bandwidth`` w_blf: :func:`bandwidth` of :func:`error_dynamics` [rad/s];
    * ``sampling_to_blf_bandwidth``: (2 pi / h) / w_blf, to be >= SAMPLING_RULE_FACTOR;
    * ``tde_bandwidth`` w_tde = -ln(1 - mu) / h with mu = ``tde_gain_min`` (the smallest real part of
      eig(g g_bar^+) on the run): the fraction of the acceleration error the incremental loop removes
      per sample, as a rate [rad/s];
    * ``tde_to_blf_bandwidth``: w_tde / w_blf, the time-scale separation (the incremental loop must be
      faster than the BLF loop it serves)."""
    h = float(values["control_period"][0])
    w_blf = bandwidth(*error_dynamics(ctrl, values))
    out = {"blf_bandwidth": w_blf, "sampling_to_blf_bandwidth": 2.0 * np.pi / h / w_blf}
    if tde_gain_min is not None and 0.0 < tde_gain_min < 1.0:
        w_tde = -np.log(1.0 - tde_gain_min) / h
        out.update(tde_bandwidth=float(w_tde), tde_to_blf_bandwidth=float(w_tde / w_blf))
    return out


def initial_error(model, values, m: int) -> np.ndarray:
    """e1(0) from the scenario signal ``e1`` at t = 0 (the true task-space error)."""
    sc = model.scenario
    names = [n for n, _ in sc.signals]
    if "e1" not in names:
        raise DeclarationError(f"{model.name}: the ISS-PS-BLF scenario must declare the signal 'e1'")
    return model.signal_at(values, "e1", 0.0, model.initial_state(values))


def input_matrix_function(model, m: int) -> ca.Function:
    """g(x) = d p''/du of the true plant, from the sensor's acceleration block (control-affine)."""
    sen = model.sensor
    acc = sen.expr[2 * m:3 * m]
    g = ca.jacobian(acc, model.plant.u)
    return ca.Function("g", [model.plant.x, model.plant.u, model.plant.p, sen.t, sen.sp, sen.noise], [g])


def tde_condition(model, values, result, m: int, nu: int) -> dict:
    """Lemma 3.1 on the states of the run (every logged sample), see :func:`tde_figures`."""
    if model.sensor is None:
        return {}
    x = np.stack([result.col(n) for n in model.plant.state_names], axis=1)
    return tde_figures(model, values, x, m, nu)


def tde_figures(model, values, states: np.ndarray, m: int, nu: int) -> dict:
    """Worst TDE figures over ``states`` (rows of plant states).

    ``tde_condition``: max ||I_nu - g_bar^+ g||_2 (the printed form, (3.31)); for nu > m (a redundant
    arm) it is >= 1 by rank, whatever g_bar.  ``tde_condition_task``: max ||I_m - g g_bar^+||_2, the
    factor of the task-space acceleration error recursion a - v = (I - g g_bar^+)(a_0 - v) + ...;
    ``tde_spectral_radius_task``: its max spectral radius (< 1: the recursion contracts);
    ``tde_gain_min``: min real part of the eigenvalues of g g_bar^+, the fraction of the acceleration
    error the incremental loop removes per sample (its bandwidth is about tde_gain_min / h).
    """
    gf = input_matrix_function(model, m)
    Gp = np.linalg.pinv(gbar_matrix(values, m, nu))
    from ..plants.generated import GeneratedPlant

    p = GeneratedPlant(model, values).p()
    sp = np.concatenate([np.asarray(values[n], float).reshape(-1) for n in model.sensor.param_names]) \
        if model.sensor.param_names else np.zeros(0)
    worst_in, worst_task, worst_rho, mu_min = 0.0, 0.0, 0.0, np.inf
    for xi in states:
        g = np.asarray(gf(xi, np.zeros(nu), p, 0.0, sp, np.zeros(model.sensor.nw)), float)
        worst_in = max(worst_in, np.linalg.norm(np.eye(nu) - Gp @ g, 2))
        A = np.eye(m) - g @ Gp
        worst_task = max(worst_task, np.linalg.norm(A, 2))
        worst_rho = max(worst_rho, float(np.max(np.abs(np.linalg.eigvals(A)))))
        mu_min = min(mu_min, float(np.min(np.linalg.eigvals(g @ Gp).real)))
    return {"tde_condition": float(worst_in), "tde_condition_task": float(worst_task),
            "tde_spectral_radius_task": float(worst_rho), "tde_gain_min": float(mu_min)}


# ======================================================= Python reference runtime
@dataclass
class IssBlfState:
    initialised: bool = False
    k: int = 0
    u_last: np.ndarray = field(default_factory=lambda: np.zeros(0))   # u_0 of the next increment
    gpinv: np.ndarray = field(default_factory=lambda: np.zeros(0))
    p_prev: np.ndarray = field(default_factory=lambda: np.zeros(0))   # differentiation memory
    vel: np.ndarray = field(default_factory=lambda: np.zeros(0))
    acc: np.ndarray = field(default_factory=lambda: np.zeros(0))
    v_des: np.ndarray = field(default_factory=lambda: np.zeros(0))    # commanded acceleration v_(k-1)
    e1: np.ndarray = field(default_factory=lambda: np.zeros(0))
    e2: np.ndarray = field(default_factory=lambda: np.zeros(0))
    V1: float = 0.0
    du: np.ndarray = field(default_factory=lambda: np.zeros(0))
    a0: np.ndarray = field(default_factory=lambda: np.zeros(0))
    xi: np.ndarray = field(default_factory=lambda: np.zeros(0))
    xi_max: float = 0.0
    fc: float = 0.0                                                    # filter coefficient e^{-h/T_f}
    u_prev2: np.ndarray = field(default_factory=lambda: np.zeros(0))  # w_(k-2) (synchronised u_0)
    sy1: np.ndarray = field(default_factory=lambda: np.zeros(0))      # synchroniser stages
    sy2: np.ndarray = field(default_factory=lambda: np.zeros(0))
    w_last: np.ndarray = field(default_factory=lambda: np.zeros(0))   # incremental state w (= u_last without
    N: np.ndarray = field(default_factory=lambda: np.zeros(0))        # posture), N M_p (init)
    uN: np.ndarray = field(default_factory=lambda: np.zeros(0))       # posture term of the last step


class IssBlfRuntime:
    """Python reference of the generated ``init``/``step`` (same order of operations)."""

    def __init__(self, method: IssBlfController, values: Mapping[str, np.ndarray]):
        self.method = method
        self.v = {k: np.asarray(v, float).reshape(-1) for k, v in values.items()}
        self.f_pinv, self.f_law, *self.f_posture = method.kernels("py_")
        self.state = IssBlfState()

    def init(self) -> int:
        v, m, nu = self.v, self.method.m, self.method.nu
        if first_violation(self.method.checked_params(), v) >= 0:
            return status.BAD_PARAMS
        h, tf = scalar(v, "control_period"), scalar(v, "diff_filter")
        gp = np.asarray(self.f_pinv(v["gbar"]), float)
        if not np.all(np.isfinite(gp)):
            return status.BAD_PARAMS
        if self.method.posture:
            if not (symmetric_positive_definite(v["posture_inertia"].reshape(nu, nu))
                    and rest_inside_ranges(v, m, nu)):
                return status.BAD_PARAMS
            N = np.asarray(self.f_posture[0](v["gbar"], v["posture_inertia"]), float)
            if not np.all(np.isfinite(N)):
                return status.BAD_PARAMS
        else:
            N = np.zeros((nu, nu))
        z = np.zeros(m)
        self.state = IssBlfState(True, 0, v["u_init"].copy(), gp, z.copy(), z.copy(), z.copy(), z.copy(),
                                 z.copy(), z.copy(), 0.0, np.zeros(nu), z.copy(), np.zeros(nu), 0.0,
                                 tde.filter_coefficient(h, tf), v["u_init"].copy(), v["u_init"].copy(),
                                 v["u_init"].copy(), v["u_init"].copy(), N, np.zeros(nu))
        return status.OK

    def step(self, meas: np.ndarray, ref: np.ndarray):
        s, v, m = self.state, self.v, self.method.m
        if not s.initialised:
            return status.NOT_INITIALISED, np.zeros(self.method.nu)
        if not (np.all(np.isfinite(meas)) and np.all(np.isfinite(ref))):
            return status.NONFINITE_INPUT, s.u_last.copy()
        if not guards.inputs_plausible(v, meas, ref):
            return status.IMPLAUSIBLE_INPUT, s.u_last.copy()
        h = scalar(v, "control_period")
        p = meas[:m]
        e1 = p - ref[:m]
        if np.any(e1 <= -v["eps_lo"]) or np.any(e1 >= v["eps_hi"]):
            return status.OUTSIDE_SET, s.u_last.copy()       # the BLF (3.15) is singular there
        if int(scalar(v, "tde_source")) == 0:
            vel, acc = meas[m:2 * m].copy(), meas[2 * m:3 * m].copy()
        else:
            vel, acc = tde.differentiate(p, s.p_prev, s.vel, s.acc, h, s.fc, s.k == 0)
        sync = tde.sync_enabled(v)
        sy1, sy2 = tde.synchronise(s.w_last, s.u_prev2, s.sy1, s.sy2, s.fc) if sync else (s.sy1, s.sy2)
        w0 = sy2 if sync else s.w_last                      # = u_0 without the posture task
        du, e1, e2, vdes, V1 = (np.asarray(o, float).reshape(-1) for o in self.f_law(
            p, vel, acc, ref, v["eps_lo"], v["eps_hi"], v["L1"], v["L2"], s.gpinv))
        w = w0 + du                                         # (3.22) on the incremental state
        nu = self.method.nu
        if self.method.posture:
            q, qd = meas[3 * m:3 * m + nu], meas[3 * m + nu:3 * m + 2 * nu]
            uN = np.asarray(self.f_posture[1](q, qd, v["q_rest"], v["posture_kp"], v["posture_kd"], s.N),
                            float).reshape(-1)
            u = w + uN
        else:
            uN, u = np.zeros(nu), w
        xi = s.gpinv @ (acc - s.v_des) if s.k > 0 else np.zeros(self.method.nu)
        if not all(np.all(np.isfinite(a)) for a in (u, vdes, vel, acc)):
            return status.NONFINITE_OUTPUT, s.u_last.copy()   # refused: no estimate is updated from it
        u, limited = guards.limit_command(v, u)               # u_0 of the next increment is the applied u
        w = u - uN if self.method.posture else u              # w_k = sat(u_k) - u_N,k
        # commit
        s.p_prev, s.vel, s.acc, s.v_des = p.copy(), vel, acc, vdes
        s.e1, s.e2, s.V1, s.du, s.a0, s.xi = e1, e2, float(V1[0]), du, acc, xi
        s.xi_max = max(s.xi_max, float(np.sqrt(sum(float(x) * float(x) for x in xi))))
        s.sy1, s.sy2, s.u_prev2 = sy1.copy(), sy2.copy(), s.w_last.copy()
        s.u_last, s.w_last, s.uN = u.copy(), w.copy(), uN
        s.k += 1
        return (status.COMMAND_LIMITED if limited else status.OK), u
