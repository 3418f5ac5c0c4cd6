"""``rsrl_crsp_2dof``: Sec. 5.3.2, constrained robust stabilisation (CRSP) of the 2-DoF arm.

The arm of Sec. 2.5.1 without friction, x = [q1, q2, qd1, qd2], xdot = f + g u + k d with
f = [qd; M^-1 (-C qd)], g = [0; M^-1], k = [I; 0], d(x) = [delta1 x1 sin x2, delta2 x2 cos x1]
(plant parameter ``delta``), |u_j| <= 3, state constraint h = x1^2 + x2^2 - 1 < 0, the 10-term
quadratic basis, P = 15, kc = 0.2, ke = 0.01, Gamma = I, xi = 1e-3 (all as printed).

Derived, not typed: h(x) = (I - g g^+) k (5.4) (= k here, since g^T k = 0), l_M = |g^+ k d| = 0,
Y, policies, Theta.  Chosen (the print leaves them open; ``safegen show`` prints this):

* d_M(x) = ||q|| = sqrt(x1^2 + x2^2), so r_d = rho (x1^2 + x2^2): |delta1 x1 sin x2| <= |x1| and
  |delta2 x2 cos x1| <= |x2| for |delta_i| <= 1, a tighter valid bound than the print's ||d(x)|| <= ||x||.
  With the print's ||x||, r_d also weights the velocities and the design is not robust: the
  linearised closed loop under the LQR weights is unstable for delta2 = 1 for every Q = qI, R = rI,
  rho tried (q in {1, 10, 100}, r in {1, 0.1, 0.01}, rho in {1, 10, 100}; max Re eig 0.30 ... 0.92),
  because ``delta2 x2`` needs a position gain above the velocity gain (tests/test_critic_identities.py);
* S(x) = log(h(0)/h(x)) = -log(1 - x1^2 - x2^2) (Definition 5.2), k = 1/(1 + d^2) with the exact
  distance d = 1 - sqrt(x1^2 + x2^2) to the circle (5.8);
* Q = I, R = I, rho = 10 (``Q``, ``R``, ``rho``);
* W0 from the Riccati solution of the linearisation at 0, computed at declaration with python-control
  ``lqr``: the auxiliary system (5.5) linearised, inputs [u; v], state weight
  Q + rho diag(1, 1, 0, 0) (r_d) + k(0) diag(1, 1, 0, 0) (the second-order term of k S at 0), input weight
  diag(R, rho I) (W(u) = u^T R u + O(u^4)); V = x^T P x mapped onto the basis.  W0 = 0 learns nothing
  (at rest Y = 0) and u = 0 does not hold the arm against the disturbance.

Departure (``pd_guard = 1``, ``pd_floor = 0.1``; ``pd_guard = 0`` is the method as printed): each weight
step (5.32) is scaled back (bisection on the step fraction) so that the critic's Hessian at 0 keeps
lambda_min >= 0.1.  V* is positive definite (proof of Theorem 5.1); the learned quadratic critic must
not lose that.  Why it is needed at the printed Gamma = I: the update is dominated by the current
sample (kc = 0.2 against ke = 0.01 on P = 15 samples), whose regressor along one reach motion spans
4-7 of the 10 basis directions, the quadratic basis cannot zero the HJB residual of the barrier cost
along it, and the gradient lowers the qd2^2 weight below 0 within 0.4 s (lambda_min of the Hessian
< 0 at 0.31 s from q0 = [0, 0.8], delta = [1, 1]): the policy (5.37) then anti-damps joint 2.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from safegen.methods.rsrl import RsrlController
from safegen.params import Param
from safegen.spec import CommandLimits, Departure, Model, Monitor, Plant
from safegen.symbolic.critic import (Critic, disturbance_bound_term, pseudo_control_split, quadratic_basis,
                                     quadratic_weights, risk_sensitive_penalty, risk_sensitivity)

from . import arm2dof
from .ch5 import ARM_ANGLE_RANGE, ARM_VELOCITY_RANGE, regulation_ranges, regulation_scenario

#: the arm of Sec. 2.5.1 without friction
THETA_NOMINAL = arm2dof.THETA_STAR[:3] + (0.0, 0.0)
PAIRS = [(0, 0), (1, 1), (2, 2), (3, 3), (0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
Q_DEFAULT, R_DEFAULT, RHO_DEFAULT, BETA = (1.0, 1.0, 1.0, 1.0), (1.0, 1.0), 10.0, 3.0
#: initial positions of the sweep ``sweeps/rsrl_crsp_2dof_starts.toml`` (velocities 0): 8 directions on the
#: ring of radius 0.8; the scenario starts at the first
SWEEP_POSITIONS = tuple((round(0.8 * np.cos(a), 12), round(0.8 * np.sin(a), 12))
                        for a in np.arange(8) * np.pi / 4)


def arm_terms(manip, theta):
    """f, g, k of Sec. 5.3.2 for the arm with parameters theta (numbers or symbols)."""
    th = ca.DM(theta) if not isinstance(theta, ca.SX) else theta
    M = ca.substitute(manip.M, manip.theta, th)
    C = ca.substitute(manip.C, manip.theta, th)
    Minv = ca.inv(M)
    f = ca.vertcat(manip.qd, Minv @ (-C @ manip.qd))
    g = ca.vertcat(ca.SX.zeros(2, 2), Minv)
    k = ca.vertcat(ca.SX.eye(2), ca.SX.zeros(2, 2))
    return f, g, k


def disturbance(x, delta):
    return ca.vertcat(delta[0] * x[0] * ca.sin(x[1]), delta[1] * x[1] * ca.cos(x[0]))


def care(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The stabilising solution P of A' P + P A - P B R^-1 B' P + Q = 0: P = X2 X1^-1 from the stable
    invariant subspace [X1; X2] of the Hamiltonian [[A, -B R^-1 B'], [-Q, -A']] (its n eigenvalues with
    negative real part).  Refuses a pair without one (an eigenvalue on the imaginary axis)."""
    n = A.shape[0]
    H = np.block([[A, -B @ np.linalg.solve(R, B.T)], [-Q, -A.T]])
    lam, vec = np.linalg.eig(H)
    stable = vec[:, lam.real < 0]
    if stable.shape[1] != n:
        raise ValueError("the Hamiltonian has eigenvalues on the imaginary axis: (A, B) is not stabilisable "
                         "or (A, Q) has an unobservable mode on it")
    P = np.real(stable[n:] @ np.linalg.inv(stable[:n]))
    return 0.5 * (P + P.T)


def lqr_weights(Q, R, rho, theta=THETA_NOMINAL, dM_velocities=False):
    """W0: Riccati solution of the auxiliary system (5.5) linearised at 0 (:func:`care`)."""
    manip = arm2dof.manipulator()
    x = ca.vertcat(manip.q, manip.qd)
    u, v = ca.SX.sym("u", 2), ca.SX.sym("v", 2)
    f, g, k = arm_terms(manip, theta)
    _, h = pseudo_control_split(g, k)
    xdot = f + g @ u + h @ v
    z = np.zeros(4)
    A = np.array(ca.Function("A", [x, u, v], [ca.jacobian(xdot, x)])(z, 0, 0))
    B = np.array(ca.Function("B", [x, u, v], [ca.jacobian(xdot, ca.vertcat(u, v))])(z, 0, 0))
    k0 = 0.5  # k = 1/(1 + d^2) at x = 0, d = 1
    Qe = np.diag(Q) + rho * np.diag([1.0, 1.0, 1.0 if dM_velocities else 0.0, 1.0 if dM_velocities else 0.0]) \
        + k0 * np.diag([1.0, 1.0, 0.0, 0.0])
    Re = np.diag(list(R) + [rho, rho])
    P = care(A, B, Qe, Re)
    return quadratic_weights(P, PAIRS), A, B, P


def closed_loop_linear_margin(W, R, delta, theta=THETA_NOMINAL) -> float:
    """max Re eig of the linearised closed loop (5.1) under u = -R^-1 g^T P x (the policy (5.37) near 0)
    for weights W and disturbance delta: d2 = delta2 x2 cos x1 linearises to delta2 x2 in q2's row (k = [I; 0]),
    d1 = delta1 x1 sin x2 is second order."""
    P = np.zeros((4, 4))
    for w, (i, j) in zip(W, PAIRS):
        if i == j:
            P[i, i] = w
        else:
            P[i, j] = P[j, i] = w / 2
    _, A, B, _ = lqr_weights(Q_DEFAULT, R, RHO_DEFAULT, theta)
    Bu = B[:, :2]
    Ad = np.zeros((4, 4))
    Ad[1, 1] = delta[1]  # d2 = delta2 x2 cos x1 ~ delta2 x2; d1 = delta1 x1 sin x2 is second order
    K = np.diag(1.0 / np.asarray(R)) @ Bu.T @ P
    return float(np.max(np.linalg.eigvals(A + Ad - Bu @ K).real))


def rsrl_crsp_2dof() -> Model:
    manip = arm2dof.manipulator()
    x = ca.vertcat(manip.q, manip.qd)
    tau = ca.SX.sym("tau", 2)
    delta = ca.SX.sym("delta", 2)
    f_true, g_true, k_true = arm_terms(manip, manip.theta)
    xdot = f_true + g_true @ tau + k_true @ disturbance(x, delta)
    plant = Plant("arm2dof_nofriction", x, tau, xdot, (
        Param("theta_true", THETA_NOMINAL, "mixed", "dynamic parameters [p1, p2, p3, f1, f2] of the simulated arm "
              "(Sec. 2.5.1 without friction)", "Sec. 5.3.2", role="plant", size=5),
        Param("delta", (1.0, 1.0), "-", "disturbance d = [delta1 x1 sin x2, delta2 x2 cos x1], delta_i in [-1, 1]",
              "Sec. 5.3.2", role="plant", size=2, low=-1.0, high=1.0)),
        (manip.theta, delta), state_names=("q1", "q2", "qd1", "qd2"), input_names=("tau1", "tau2"),
        description="2-DoF arm of Sec. 2.5.1 without friction, unmatched disturbance k(x) d(x)")
    # critic on the nominal model (the controller knows f, g, k, not d)
    s = ca.SX.sym("s", 4)
    f, g, k = (ca.substitute(e, x, s) for e in arm_terms(manip, THETA_NOMINAL))
    gpk, h = pseudo_control_split(g, k)
    Q, R, beta, rho = ca.SX.sym("Q", 4), ca.SX.sym("R", 2), ca.SX.sym("beta", 2), ca.SX.sym("rho")
    hc = s[0] ** 2 + s[1] ** 2 - 1.0
    dist = 1.0 - ca.sqrt(s[0] ** 2 + s[1] ** 2)
    L = ca.dot(Q * s, s) + risk_sensitivity(dist) * risk_sensitive_penalty(hc, s)
    lM = ca.norm_2(gpk @ disturbance(s, ca.DM([1.0, 1.0])))   # = 0: g^+ k = 0 for this arm
    rd = disturbance_bound_term(lM, ca.norm_2(s[:2]), rho)
    basis = quadratic_basis(s, PAIRS, state_names=("x1", "x2", "x3", "x4"))
    critic = Critic("crsp", s, ca.SX(0, 1), basis, f, g, h, L=L, rd=rd, R=R, beta=beta, rho=rho,
                    params=(Param("Q", Q_DEFAULT, "-", "state weight (diagonal of Q) in L (5.8); chosen", "(5.8)",
                                  size=4, low=0.0),
                            Param("R", R_DEFAULT, "-", "input weight (diagonal of R) in W(u); chosen", "(5.7)",
                                  size=2, positive=True),
                            Param("beta", (BETA, BETA), "N m", "input bound |u_j| <= beta", "(5.2)", size=2,
                                  positive=True),
                            Param("rho", RHO_DEFAULT, "-", "pseudo-control weight and disturbance-bound weight; "
                                  "chosen", "(5.6)", positive=True)),
                    p_syms=(Q, R, beta, rho), constraints=hc, state_names=("x1", "x2", "x3", "x4"))
    W0, _, _, _ = lqr_weights(Q_DEFAULT, R_DEFAULT, RHO_DEFAULT)
    meas, ref = ca.SX.sym("meas", 4), ca.SX.sym("ref", 1)

    def sampler(fname, iname, shape, rng):
        if fname.endswith("model_terms") and iname == "s":
            return np.concatenate([rng.uniform(-0.7, 0.7, 2), rng.uniform(-2, 2, 2)]).reshape(shape)
        return None

    notes = ("chosen: Q = I, R = I, rho = 10, d_M = ||q||, S = -log(1 - x1^2 - x2^2), k = 1/(1 + (1 - |q|)^2)",
             "W0 = Riccati solution of the linearised auxiliary system (python-control lqr, computed at "
             "declaration): " + np.array2string(W0, precision=4, max_line_width=200),
             f"linearised closed loop under W0 (max Re eig): delta2 = -1: "
             f"{closed_loop_linear_margin(W0, R_DEFAULT, (-1, -1)):.3f}, delta2 = 1: "
             f"{closed_loop_linear_margin(W0, R_DEFAULT, (1, 1)):.3f}")
    notes += ("departure (pd_guard = 1, pd_floor = 0.1; pd_guard = 0 is the method as printed): each weight step "
              "is scaled so that the critic's Hessian at 0 keeps lambda_min >= 0.1 (W0's: 0.30); without it the "
              "printed Gamma = I drives the qd2^2 weight below 0 within 0.4 s from some starts (anti-damping of joint 2)",)
    ctrl = RsrlController(critic, meas=meas, ref=ref, s_expr=meas, aux_expr=ca.SX(0, 1), Gamma=1.0, kc=0.2,
                          ke=0.01, P=15, xi=1e-3, W0=W0, replay=4, pd_guard=1, pd_floor=0.1, kernel_sampler=sampler,
                          origin_notes=notes)
    scen = regulation_scenario(
        "rsrl_crsp_2dof", ca.SX.sym("x", 4), x0=SWEEP_POSITIONS[0] + (0.0, 0.0), duration=20.0, section="Sec. 5.3.2",
        signals=(("radius_sq", ca.SX.sym("x", 4)[0] ** 2 + ca.SX.sym("x", 4)[1] ** 2),), monitors=(),
        x0_doc="initial state [q1, q2, qd1, qd2](0) (q inside the unit circle)")
    # signals must use the scenario's x symbol: rebuild with it
    xs = scen.x_sym
    scen = regulation_scenario(
        "rsrl_crsp_2dof", xs, x0=SWEEP_POSITIONS[0] + (0.0, 0.0), duration=20.0, section="Sec. 5.3.2",
        signals=(("radius_sq", xs[0] ** 2 + xs[1] ** 2),),
        monitors=(Monitor("state_violations", "radius_sq", "state_bound", "state_bound", lower_sign=-1.0,
                          doc="control samples with x1^2 + x2^2 >= 1 (state constraint of Sec. 5.3.2)"),),
        extra=(Param("state_bound", 1.0, "rad^2", "state constraint x1^2 + x2^2 < state_bound (monitor)",
                     "Sec. 5.3.2", role="scenario", positive=True),),
        x0_doc="initial state [q1, q2, qd1, qd2](0) (q inside the unit circle)")
    # physical range of the arm, not the safe set x1^2 + x2^2 < 1 (measured max |x| over the sweep with and
    # without pd_guard: [0.80, 0.98, 0.84, 8.03], the 8.03 rad/s from a run that leaves the safe set)
    ranges = regulation_ranges((ARM_ANGLE_RANGE,) * 2 + (ARM_VELOCITY_RANGE,) * 2,
                               "joint angles within one turn; velocities: |u| <= 3 N m for 1 s from rest")
    # the input constraint (5.2) as an actuator limit: the policy (5.37) keeps |u_j| < beta by itself,
    # the saturation also holds it under the exploration signal (probe_amp) or a larger --set beta
    limits = CommandLimits((-BETA, -BETA), (BETA, BETA), "N m", "the input constraint |u_j| <= 3 N m (5.2)")
    return Model(name="rsrl_crsp_2dof", title="risk-sensitive single-critic RL: constrained robust stabilisation "
                 "of the 2-DoF arm", section="Sec. 5.3.2", plant=plant, controller=ctrl, scenario=scen,
                 input_ranges=ranges, command_limits=limits,
                 departures=(Departure("a safeguard (pd_guard) keeps the re-evaluated Algorithm-4 policy inside the "
                                       "state constraint; as printed 12 of the 24 sweep cases leave it",
                                       "--set pd_guard=0"),),
                 notes="sweep: safegen sweep rsrl_crsp_2dof --file rsrl_crsp_2dof_starts (8 positions x 3 deltas)")
