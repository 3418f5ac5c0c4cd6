"""``iadp_pendulum`` (Sec. 6.4.1), its model-based baselines ``zsadp_pendulum`` (6.57), ``tadp_pendulum``
(6.58) and ``pendulum_open_loop`` (u = 0), all on one plant and one "complex environment".

Plant: the pendulum (6.54), x = [theta, theta'], M = 1/3 kg, l = 3/2 m, J = 4/3 M l^2 = 1, f_d = 0.2,
g = 9.8, replaced at ``change_time`` = 20 s by the printed (6.55)
x' = [-x2, 4.9 sin x1 - 0.2 x2] + [0, -0.25] u + [1, -0.2] (d1(x) + d(t)), d1 = w1 x1 sin(w2 x2),
with the square wave d(t) of amplitude 0.5 and period 1 s on [20, 60) s (the print does not say
through which channel d(t) enters after the change; here through k(x) of (6.55)).  The measured
coordinates are kept: (6.55) is the same pendulum with x2 = -theta' and input gain 0.25 (4.9 = M g l/J),
so at 20 s the controller sees the sign of its velocity sensor and of its input gain flip.  A clock
state x3 (x3' = 1, never measured) carries time into the plant (change and square wave).

w1 in [-sqrt(2)/2, sqrt(2)/2], w2 in [-2, 2] are drawn uniformly from ``seed`` (numpy default_rng) unless
set.  The controller measures [x + noise_std w, x' + noise_std_rate w'] (x' of the true plant at t_k^-
under the held command: the delayed derivative x'_0 of (6.3)).

Printed and used: 1 kHz, g_bar = [0, 0.1], Q = I, cbar = 2, P = 8, Gamma = 1e-3 I, k_c = 0.5,
k_e = 0.3, x(0) = [2, -2], u(0) = 0.  Chosen here (not printed):

* beta = 1 (N m): the input bound is not printed; 1 is below the gravity torque M g l = 4.9 N m, so
  the bound is active at the start;
* noise: "white Gaussian noise with 10 dBW" is a power of 10 W, sigma = sqrt(10) = 3.2 -- larger than
  the initial state.  Default ``noise_std`` = 0.01 (-40 dBW) on x, 0 on x'; ``--set noise_std=3.162``
  runs the literal reading;
* basis: the printed Phi = [x1^2, x1 x2, x2^2, x3^2, x1 x2^2, x1^2 x2] has a stray x3 in a 2-D
  problem; x3^2 is replaced by x1^4 (the next even term of the pendulum's energy 1 - cos x1);
* W0 = 0 (not printed; u(0) = 0 as printed);
* the safety filter (6.53) (Sec. 6.3; not used in the printed simulation): box barrier
  h = (p_max - x1)(x1 - p_min) with [p_min, p_max] = [-1.8, 2.5], alpha = [4, 4], on the incremental
  position model x1'' = x1''_0 + b Delta_u with b = 0.6 (the true gains are 1/J = 1 before and 0.25
  after the change; b = 0.6 gives |1 - g/b| <= 0.67 < 1 for both, the TDE condition of Remark 7.1);
  x1''_0 by backward differences of the measured x1'.
* duration 80 s (20 s of (6.54), 40 s of disturbance, 20 s after).

Baselines (model-based, "same critic settings": the chapter-5 method ``rsrl`` with Algorithm-4 replay,
P = 8, Gamma = 1e-3 I, k_c = 0.5, k_e = 0.3, xi = 1e-3, W0 = 0) use f, g, k of (6.55) throughout:

* ZSADP (6.57): u = -beta tanh(g' grad(Phi)' W / (2 beta)), d = 1/(2 gamma^2) k' grad(Phi)' W with
  gamma = 1: the chapter-5 critic with pseudo control h = k and rho = -gamma^2 (the disturbance
  maximises), Theta = x'Qx + W(u) - gamma^2 d'd;
* TADP (6.58): h = (I - g g^+) k (5.4) = [1, 0] (derived), rho = 0.1, r_d = l_M^2 + d_M^2 with
  d_M = 0.5 (the square wave's amplitude) and l_M = |g^+ k| d_M = 0.4 (not printed).
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from safegen.methods.iadp import IadpController, PositionBarrier, regulation_metrics
from safegen.methods.rsrl import RsrlController
from safegen.params import Param
from safegen.spec import Claim, InputRanges, Model, Monitor, Plant, Scenario, Sensor, standard_scenario_params
from safegen.symbolic.critic import Critic, monomial_basis, pseudo_control_split

SECTION = "Sec. 6.4.1"
BASIS_TERMS = [(1, (2, 0)), (1, (1, 1)), (1, (0, 2)), (1, (4, 0)), (1, (1, 2)), (1, (2, 1))]
BETA = 1.0
P_MIN, P_MAX = -1.8, 2.5
W_RANGES = ((-np.sqrt(2) / 2, np.sqrt(2) / 2), (-2.0, 2.0))


#: Physically possible measurements [x1, x2, x1', x2'] (not the safe set [p_min, p_max]).  Speed: with
#: |u| <= beta the friction-limited speed of (6.54) is (beta + M g l) / f_d = 29.5 rad/s -> 50 rad/s (also
#: for x1' = x2 + d, |d| <= 0.5).  Angle: the pendulum has no stops; 100 rad (16 turns) also covers the
#: literal noise reading sigma = 3.162 (30 sigma).  x2': |u| + M g l + f_d 50 = 15.9 rad/s^2 by (6.54), and
#: (6.55) adds 0.2 |d1| <= 0.14 |x1|: 100 rad/s^2.  The reference is the constant 0.  Measured (nominal,
#: policy 1, unfiltered, open loop, 50 Hz, noise_std = 3.162): max |.| = 2.0, 3.98, 3.98, 6.15 (+ the noise).
PENDULUM_RANGES = InputRanges.symmetric(
    (100.0, 50.0, 50.0, 100.0), (1.0,),
    doc="angle 100 rad, speed 50 rad/s (friction-limited 29.5), acceleration 100 rad/s^2 by (6.54)/(6.55)")


def draw_w(seed: int) -> tuple[float, float]:
    """(w1, w2) of d1 = w1 x1 sin(w2 x2), uniform on the printed ranges, from ``seed``."""
    rng = np.random.default_rng(int(seed))
    return tuple(float(rng.uniform(lo, hi)) for lo, hi in W_RANGES)


def f655(x):
    """f, g, k of (6.55), as printed."""
    f = ca.vertcat(-x[1], 4.9 * ca.sin(x[0]) - 0.2 * x[1])
    g = ca.vertcat(0.0, -0.25)
    k = ca.vertcat(1.0, -0.2)
    return f, g, k


def plant() -> Plant:
    x = ca.SX.sym("x", 3)
    u = ca.SX.sym("u", 1)
    Mm, l, fd, grav = ca.SX.sym("mass"), ca.SX.sym("length"), ca.SX.sym("friction"), ca.SX.sym("gravity")
    tc, amp, per, on, off = (ca.SX.sym(n) for n in ("change_time", "dist_amp", "dist_period", "dist_on", "dist_off"))
    w1, w2 = ca.SX.sym("w1"), ca.SX.sym("w2")
    tau = x[2]
    J = 4.0 / 3.0 * Mm * l ** 2
    # square wave d(t): amplitude amp, period per, on [on, off)
    half = ca.floor(2.0 * (tau - on) / per)            # half periods since dist_on
    phase = half - 2.0 * ca.floor(0.5 * half)           # 0 or 1 (no fmod: floor only)
    d = ca.if_else(ca.logic_and(tau >= on, tau < off), amp * (1.0 - 2.0 * phase), 0.0)
    # (6.54): theta' = vartheta + d, J vartheta' = u - M g l sin theta - f_d theta'
    th_d = x[1] + d
    x54 = ca.vertcat(th_d, (u[0] - Mm * grav * l * ca.sin(x[0]) - fd * th_d) / J)
    f, g, k = f655(x)
    d1 = w1 * x[0] * ca.sin(w2 * x[1])
    x55 = f + g * u[0] + k * (d1 + d)
    xd = ca.if_else(tau >= tc, x55, x54)
    prm = (
        Param("mass", 1.0 / 3.0, "kg", "pendulum mass M", SECTION, role="plant", positive=True),
        Param("length", 1.5, "m", "pendulum length l (J = 4/3 M l^2)", SECTION, role="plant", positive=True),
        Param("friction", 0.2, "N m s", "friction factor f_d", SECTION, role="plant", low=0.0),
        Param("gravity", 9.8, "m/s^2", "gravity", SECTION, role="plant", low=0.0),
        Param("change_time", 20.0, "s", "the plant is replaced by (6.55) from this time", SECTION, role="plant",
              low=0.0),
        Param("dist_amp", 0.5, "-", "square-wave disturbance amplitude", SECTION, role="plant", low=0.0),
        Param("dist_period", 1.0, "s", "square-wave period", SECTION, role="plant", positive=True),
        Param("dist_on", 20.0, "s", "square wave from", SECTION, role="plant", low=0.0),
        Param("dist_off", 60.0, "s", "square wave until", SECTION, role="plant", low=0.0),
        Param("w1", draw_w(0)[0], "-", "d1 = w1 x1 sin(w2 x2): w1 ~ U[-sqrt(2)/2, sqrt(2)/2] from seed", SECTION,
              role="plant"),
        Param("w2", draw_w(0)[1], "-", "w2 ~ U[-2, 2] from seed", SECTION, role="plant"),
    )
    syms = (Mm, l, fd, grav, tc, amp, per, on, off, w1, w2)
    return Plant("pendulum_complex", x, u, ca.vertcat(xd, 1.0), prm, syms, state_names=("x1", "x2", "clock"),
                 input_names=("u",), description="pendulum (6.54), replaced by (6.55) at change_time, square-wave "
                 "disturbance, clock state")


def sensor(pl: Plant) -> Sensor:
    t = ca.SX.sym("t")
    w = ca.SX.sym("w", 4)
    sx, sr = ca.SX.sym("noise_std"), ca.SX.sym("noise_std_rate")
    expr = ca.vertcat(pl.x[:2] + sx * w[:2], pl.xdot[:2] + sr * w[2:])
    return Sensor(expr=expr, t=t, names=("x1", "x2", "x1_d", "x2_d"), noise=w,
                  param_names=("noise_std", "noise_std_rate"), param_syms=(sx, sr),
                  description="state with noise, and its derivative at t_k^- under the held command")


def scenario(name: str, x: ca.SX, duration: float, control_period: float, bounds: bool) -> Scenario:
    """``bounds``: declare p_min, p_max here (models whose controller has no barrier)."""
    t = ca.SX.sym("t")
    ref = ca.SX.sym("ref", 1)
    params = standard_scenario_params(duration, control_period, substeps=2, log_every=10) + [
        Param("x0", (2.0, -2.0), "[rad, rad/s]", "initial state x(0)", SECTION, role="scenario", size=2),
        Param("clock0", 0.0, "s", "initial clock (plant time)", SECTION, role="scenario"),
        Param("noise_std", 0.01, "as x", "measurement noise on x (std; '10 dBW' = 3.162 literally)", SECTION,
              role="scenario", low=0.0),
        Param("noise_std_rate", 0.0, "as x'", "measurement noise on x' (std)", SECTION, role="scenario", low=0.0),
        Param("seed", 0, "-", "seed of the noise and of (w1, w2)", SECTION, role="scenario", integer=True, low=0),
        Param("state_bound", 1e6, "-", "bound of the state-norm monitor (records max ||x||)", SECTION,
              role="scenario", positive=True),
    ] + ([Param("p_min", P_MIN, "rad", "monitored set p_min < x1 < p_max (the IADP filter's safe set)", "(6.53)",
                role="scenario"),
          Param("p_max", P_MAX, "rad", "x1 < p_max", "(6.53)", role="scenario")] if bounds else [])
    return Scenario(name=name, t=t, reference=ca.SX.zeros(1, 1), ref_order=0, ref_p=(), ref_p_names=(),
                    initial_state=("x0", "clock0"), params=tuple(params), x_sym=x,
                    signals=(("xnorm", ca.norm_2(x[:2])), ("p", x[:1])),
                    monitors=(Monitor("state_norm", "xnorm", "state_bound", "state_bound", lower_sign=-1.0,
                                      doc="||x|| (records its maximum)"),
                              Monitor("barrier", "p", "p_min", "p_max", fine=True,
                                      doc="x1 inside the filter's safe set, on every RK4 sub-step")),
                    ref_names=("ref_unused",), ref_sym=ref)


class PendulumModel(Model):
    """(w1, w2) follow ``seed`` unless set explicitly."""

    def resolve(self, overrides=None, precision: str = "double"):
        overrides = dict(overrides or {})
        values = self.param_set.resolve(overrides, precision)
        w = draw_w(int(values["seed"][0]))
        for nm, val in zip(("w1", "w2"), w):
            if nm not in overrides:
                values[nm] = np.array([val])
        self.validate(values)
        return values


class BaselineController(RsrlController):
    """The chapter-5 method (Algorithm 4) as a model-based baseline, with the chapter-6 regulation metrics."""

    def metrics(self, model, values, result) -> dict:
        out = super().metrics(model, values, result)
        out.pop("final_state_norm", None)   # would include the clock state
        out.update(regulation_metrics(model, values, result, self))
        return out


def _basis(s):
    return monomial_basis(s, BASIS_TERMS, state_names=("x1", "x2"))


def _iadp_controller(safety_filter: int = 1) -> IadpController:
    p = ca.SX.sym("p", 1)
    pmin, pmax = ca.SX.sym("p_min"), ca.SX.sym("p_max")
    barrier = PositionBarrier(expr=(pmax - p[0]) * (p[0] - pmin), p=p, params=(
        (Param("p_min", P_MIN, "rad", "filter barrier: lower bound of x1 (h = (p_max - x1)(x1 - p_min))",
               "(6.53)"), pmin),
        (Param("p_max", P_MAX, "rad", "filter barrier: upper bound of x1", "(6.53)",
               require=(("p_min < p_max", "the safe set p_min < x1 < p_max is empty"),)), pmax)))
    s = ca.SX.sym("x", 2)
    return IadpController(_basis(s), n=2, m=1, gbar=(0.0, 0.1), Q=1.0, cbar=2.0, beta=BETA, Gamma=1e-3, kc=0.5,
                          ke=0.3, P=8, record_every=100, W0=0.0, barrier=barrier, safety_filter=safety_filter,
                          alpha=(4.0, 4.0), cbf_gbar=0.6, P_max=16,
                          origin_notes=("basis: the printed x3^2 replaced by x1^4; beta = 1, noise, filter: "
                                        "see `safegen show` notes",))


def iadp_pendulum(name: str = "iadp_pendulum", duration: float = 80.0, control_period: float = 1e-3) -> Model:
    pl = plant()
    x = ca.SX.sym("x", 3)
    return PendulumModel(name=name, title="IADP regulation of the pendulum in a complex environment, CBF filter",
                         section=SECTION, plant=pl, controller=_iadp_controller(), sensor=sensor(pl),
                         scenario=scenario(name, x, duration, control_period, False), notes=__doc__,
                         input_ranges=PENDULUM_RANGES,
                         claims=(Claim("the safety filter keeps x1 inside the safe set on every RK4 sub-step (6.53)",
                                       "min_barrier", ">", 0.0, SECTION),
                                 Claim("the command respects |u| <= 1", "input_violations", "==", 0.0, SECTION)))


def _baseline(kind: str) -> Model:
    pl = plant()
    x = ca.SX.sym("x", 3)
    s = ca.SX.sym("s", 2)
    f, g, k = f655(s)
    Q, beta, R = ca.SX.sym("Q", 2), ca.SX.sym("beta", 1), ca.SX.sym("R", 1)
    prm_common = [Param("Q", (1.0, 1.0), "-", "state weight (diagonal of Q)", SECTION, size=2, low=0.0),
                  Param("beta", BETA, "N m", "input bound", SECTION, positive=True),
                  Param("R", 1.0, "-", "input weight in W(u)", SECTION, positive=True)]
    if kind == "zsadp":
        rho = ca.SX.sym("rho")
        h = k
        rd = ca.SX(0.0)
        extra = [Param("rho", -1.0, "-", "-gamma^2 (zero-sum game: the disturbance d = 1/(2 gamma^2) k' grad(Phi)' W "
                       "maximises), gamma = 1", "(6.57)")]
        syms = (Q, beta, R, rho)
        title, sec = "zero-sum-game ADP baseline (6.57) on the pendulum (model of (6.55))", "Sec. 6.4.1, (6.57)"
    else:
        rho, lM, dM = ca.SX.sym("rho"), ca.SX.sym("l_M"), ca.SX.sym("d_M")
        _, h = pseudo_control_split(g, k)
        rd = lM ** 2 + dM ** 2
        extra = [Param("rho", 0.1, "-", "pseudo-control weight", "(6.58)", positive=True),
                 Param("l_M", 0.4, "-", "bound of g^+ k d (|g^+ k| d_M, not printed)", "(6.58)", low=0.0),
                 Param("d_M", 0.5, "-", "bound of d (the square wave's amplitude, not printed)", "(6.58)", low=0.0)]
        syms = (Q, beta, R, rho, lM, dM)
        title, sec = "transformed-optimal-control ADP baseline (6.58) on the pendulum (model of (6.55))", \
            "Sec. 6.4.1, (6.58)"
    critic = Critic(kind, s, ca.SX(0, 1), _basis(s), f, g, h, L=ca.dot(Q * s, s), rd=rd, R=R, beta=beta, rho=rho,
                    params=tuple(prm_common + extra), p_syms=syms, state_names=("x1", "x2"))
    meas, ref = ca.SX.sym("meas", 4), ca.SX.sym("ref", 1)
    ctrl = BaselineController(critic, meas=meas, ref=ref, s_expr=meas[:2], aux_expr=ca.SX(0, 1), Gamma=1e-3, kc=0.5,
                          ke=0.3, P=8, xi=1e-3, W0=0.0, replay=4, P_max=16,
                          origin_notes=(f"{kind.upper()} baseline: f, g, k of (6.55) throughout",))
    name = f"{kind}_pendulum"
    claims = (Claim("without a safety filter the baseline leaves the safe set x1 in (p_min, p_max)", "barrier", ">",
                    0.0, "Sec. 6.4.1", "the comparison of Sec. 6.4.1: only the CBF-filtered IADP stays inside"),
              Claim("the baseline diverges in the complex environment (Fig. 6.2)", "max_state_norm", ">", 10.0,
                    "Sec. 6.4.1 (Fig. 6.2)", "measured: it stays bounded, its largest state is the initial swing "
                    "(about 4); the downward position is open-loop stable before and after the plant change "
                    "(docs/chapters6-7.md)"))
    return PendulumModel(name=name, title=title, section=sec, plant=pl, controller=ctrl, sensor=sensor(pl),
                         scenario=scenario(name, x, 80.0, 1e-3, True), notes=__doc__, input_ranges=PENDULUM_RANGES,
                         claims=claims)


def zsadp_pendulum() -> Model:
    return _baseline("zsadp")


def tadp_pendulum() -> Model:
    return _baseline("tadp")
