"""Chapters 6-7, level (a): symbolic identities of the IADP critic layer (symbolic/iadp.py).

* every policy is the stationary point of its Hamiltonian -- except the printed closed forms (6.16)/(6.34)
  and (7.19)/(7.45) with cbar > 0: they are derived as if xi_o = cbar ||Delta|| did not depend on Delta,
  and leave the residual dH/dDelta = 2 cbar^2 Delta (measured here);
* the fixed-count Newton iteration of the consistent policy converges to rounding in NEWTON_STEPS;
* the Riccati cross-check: on the linear error subsystem (7.13) with large beta and cbar = 0 the
  learning law (7.44) with re-evaluated experience converges to V = e'Pe of the CARE (python-control),
  W -> [P11, P22, 2 P12, 0].
"""
import casadi as ca
import control
import numpy as np
import pytest

from safegen.methods.iadp import W_MAX, CriticLearner, new_memory
from safegen.symbolic import iadp as si


def _hamiltonian_gradient(N, m):
    F, G, K = ca.SX.sym("F", N), ca.SX.sym("G", N, m), ca.SX.sym("K")
    off, d, W = ca.SX.sym("off", m), ca.SX.sym("d", m), ca.SX.sym("W", N)
    beta, cbar = ca.SX.sym("beta", m), ca.SX.sym("cbar")
    H = si.hamiltonian(F, G, K, off, d, W, beta, cbar)
    return ca.Function("dH", [F, G, K, off, d, W, beta, cbar], [ca.jacobian(H, d)])


@pytest.mark.parametrize("m", [1, 2])
@pytest.mark.parametrize("cbar", [0.0, 2.0, 200.0])
def test_policies_versus_stationarity(m, cbar, rng):
    """dH/dDelta (CasADi, closed-form W(u) (6.11)) at each policy: consistent = 0; printed = 0 only for cbar = 0."""
    N = 6
    f_eval = si.eval_function("ev", N, m)
    dH = _hamiltonian_gradient(N, m)
    worst_co, worst_pr_rel = 0.0, np.inf
    for _ in range(200):
        F, G, K = rng.normal(size=N), rng.normal(size=(N, m)), rng.uniform(0, 2)
        beta = rng.uniform(0.5, 2.0, m)
        off = beta * rng.uniform(-0.9, 0.9, m)
        W = rng.normal(size=N) * rng.choice([0.01, 1.0, 10.0])
        for pol in (0, 1):
            _, _, d, z, r = (np.asarray(o, float).reshape(-1) for o in f_eval(F, G, K, off, W, beta, cbar, pol))
            g = np.asarray(dH(F, G, K, off, d, W, beta, cbar), float).reshape(-1)
            if np.any(np.abs(off + d) >= 0.99 * beta):   # closed form (6.11) loses precision near the bound
                continue
            scale = 1.0 + np.abs(G.T @ W) + 2 * cbar ** 2 * np.abs(d)
            # the kernel's residual output is dH/dDelta / (2 beta), computed in z
            np.testing.assert_allclose(2 * beta * r, g, rtol=1e-6, atol=1e-8 * scale.max())
            if pol == 1:
                worst_co = max(worst_co, float(np.max(np.abs(g) / scale)))
            else:
                # printed: dH/dDelta = 2 cbar^2 Delta exactly (the xi_o term it ignores)
                np.testing.assert_allclose(g, 2 * cbar ** 2 * d, rtol=1e-6, atol=1e-8 * scale.max())
                if cbar > 0 and np.max(np.abs(d)) > 1e-3:
                    worst_pr_rel = min(worst_pr_rel, float(np.max(np.abs(g) / scale)))
    assert worst_co < 1e-10   # measured 7.6e-12 (rounding of the closed form (6.11) near |u| -> beta)
    if cbar > 0:
        assert worst_pr_rel > 1e-4   # the printed form is measurably not stationary


def test_ch6_printed_form_does_not_depend_on_u0(rng):
    """(6.35): u = u_0 + Delta_u = -beta tanh(g' grad(Phi)' W / (2 beta)) for the printed policy, any u_0."""
    f_eval = si.eval_function("ev", 3, 1)
    F, G, W = rng.normal(size=3), rng.normal(size=(3, 1)), rng.normal(size=3)
    us = []
    for off in (-0.5, 0.0, 0.7):
        d = float(np.asarray(f_eval(F, G, 0.0, off, W, 1.0, 2.0, 0)[2]).reshape(-1)[0])
        us.append(off + d)
    np.testing.assert_allclose(us, -np.tanh((G.T @ W) / 2.0).item(), rtol=1e-14, atol=1e-15)


def test_newton_residual_versus_step_count():
    """Monotone Newton from z_0 = -sign(b) max(|b|/(1+k), |b|-k): measured residual per step count; the
    generated count NEWTON_STEPS reaches rounding for k = cbar^2 up to 1e6 and |b| over 16 decades."""
    bs = np.concatenate([-np.logspace(-8, 8, 300), np.logspace(-8, 8, 300)])
    worst = {}
    for steps in (2, 4, 6, si.NEWTON_STEPS):
        w = 0.0
        for k in (4.0, 4e4, 1e6):
            for b in bs:
                z = si.newton_z_numeric(b, k, steps)
                w = max(w, abs(z + k * np.tanh(z) + b) / max(1.0, abs(b)))
        worst[steps] = w
    assert worst[2] > 1e-3            # the iteration is not trivially exact: the count matters
    assert worst[si.NEWTON_STEPS] < 1e-14
    # monotone: no iterate passes the root (checked on the iterates of a hard case)
    k, b = 4e4, -3e4
    z = -np.sign(b) * max(abs(b) / (1 + k), abs(b) - k)
    for _ in range(si.NEWTON_STEPS):
        assert z + k * np.tanh(z) + b <= 1e-9 * abs(b)
        t = np.tanh(z)
        z = z - (z + k * t + b) / (1 + k * (1 - t * t))


def test_applied_sample_matches_policy_sample(rng):
    """The applied-command kernel (filtered u) gives the policy's own sample back for u = u_hat."""
    ev, ap = si.eval_function("ev", 6, 1), si.applied_function("ap", 6, 1)
    for _ in range(20):
        F, G, K, W = rng.normal(size=6), rng.normal(size=(6, 1)), 1.3, 0.3 * rng.normal(size=6)
        off = rng.uniform(-0.5, 0.5)
        Y, Th, d, _, _ = (np.asarray(o, float).reshape(-1) for o in ev(F, G, K, off, W, 1.0, 2.0, 1))
        Ya, Tha = (np.asarray(o, float).reshape(-1) for o in ap(F, G, K, off, off + d, 1.0, 2.0))
        np.testing.assert_allclose(Ya, Y, rtol=1e-12)
        np.testing.assert_allclose(Tha, Th, rtol=1e-9)


def test_baseline_policies_are_stationary(rng):
    """ZSADP (rho = -gamma^2: a saddle) and TADP policies of the pendulum baselines are stationary points of
    their chapter-5 Hamiltonians (u and the disturbance / pseudo control)."""
    import safegen.models as catalogue

    for name in ("zsadp_pendulum", "tadp_pendulum"):
        crit = catalogue.load(name).controller.critic
        W = ca.SX.sym("W", crit.N)
        u, v = ca.SX.sym("u", crit.m), ca.SX.sym("v", crit.r)
        H = crit.hamiltonian(W, u, v)
        pol = crit.policy_in_s(W)
        grad = ca.jacobian(H, ca.vertcat(u, v))
        grad = ca.substitute(grad, ca.vertcat(u, v), ca.vertcat(pol["u"], pol["v"]))
        fn = ca.Function("g", [crit.s, W, *crit.p_syms], [grad])
        vals = [np.asarray(p.default, float) for p in crit.params]
        for _ in range(50):
            s = rng.uniform(-1, 1, 2)
            Wv = 0.2 * rng.normal(size=crit.N)
            g = np.asarray(fn(s, Wv, *vals), float)
            assert np.abs(g).max() < 1e-9, (name, g)


def test_riccati_cross_check(rng):
    """Linear error subsystem (7.13), beta = 1e3 (W(u) -> u^2), cbar = 0: the critic learned by (7.44) with
    re-evaluated experience converges to V = e'Pe, P from python-control care/lqr: W -> [P11, P22, 2 P12, 0]."""
    k1, k2, gb, Q = 8.0, 8.0, 2.0, np.array([3.0, 1.0])
    A = np.array([[0.0, 1.0], [-k1, -k2]])
    B = np.array([[0.0], [gb]])
    P, _, _ = control.care(A, B, np.diag(Q), np.eye(1))
    K_lqr, P2, _ = control.lqr(A, B, np.diag(Q), np.eye(1))
    np.testing.assert_allclose(P, P2, rtol=1e-10)
    W_star = np.array([P[0, 0], P[1, 1], 2 * P[0, 1], 0.0])
    basis = si.tracking_basis()
    F, G, K, s = si.tracking_terms(basis)
    f_terms = ca.Function("t", [s["e"], s["k1"], s["k2"], s["gbar"], s["Q"]], [F, G, K])
    learner = CriticLearner(si.eval_function("ev", 4, 1), 4, 1)
    mem = new_memory(4, 1, 10, np.zeros(4))
    beta, Gamma, h = np.array([1e3]), np.full(4, 5.0), 1e-3
    # experience: 10 states spread over the error plane (rank(B) = N, Assumption 7.2)
    for l in range(10):
        e = rng.uniform(-1, 1, 2)
        Fl, Gl, Kl = (np.asarray(o, float) for o in f_terms(e, k1, k2, gb, Q))
        mem.bF[l], mem.bG[l], mem.bK[l], mem.bO[l] = Fl.reshape(-1), Gl, float(Kl.reshape(-1)[0]), 0.0
    mem.count = 10
    for _ in range(4000):
        Y, Th, *_ = learner.eval(mem.bF[0], mem.bG[0], mem.bK[0], np.zeros(1), mem.W, beta, 0.0, 1)
        mem, lmin, _, rank = learner.learn(mem, Y, Th, None, False, 10, 0.1, 1.0, Gamma, h, W_MAX, beta, 0.0, 1)
    assert rank == 4 and lmin > 0
    np.testing.assert_allclose(mem.W, W_star, rtol=2e-4, atol=2e-4 * np.abs(W_star).max())
    # the learned policy is the LQR gain: Delta_u_b = -B' grad(V)/2 = -K e
    e = np.array([0.3, -0.2])
    Fe, Ge, Ke = (np.asarray(o, float) for o in f_terms(e, k1, k2, gb, Q))
    d = learner.eval(Fe.reshape(-1), Ge, float(Ke.reshape(-1)[0]), np.zeros(1), mem.W, beta, 0.0, 0)[2]
    np.testing.assert_allclose(d, -(K_lqr @ e), rtol=1e-3)


def test_riccati_cross_check_fails_with_cbar(rng):
    """The same experiment with cbar = 2 does not end at the CARE solution (the test above can fail)."""
    k1, k2, gb, Q = 8.0, 8.0, 2.0, np.array([3.0, 1.0])
    A, B = np.array([[0.0, 1.0], [-k1, -k2]]), np.array([[0.0], [gb]])
    P, _, _ = control.care(A, B, np.diag(Q), np.eye(1))
    W_star = np.array([P[0, 0], P[1, 1], 2 * P[0, 1], 0.0])
    # cbar = 2 is an input weight 1 + cbar^2 = 5 in the quadratic limit: the CARE with R = 5
    P5, _, _ = control.care(A, B, np.diag(Q), 5.0 * np.eye(1))
    W5 = np.array([P5[0, 0], P5[1, 1], 2 * P5[0, 1], 0.0])
    basis = si.tracking_basis()
    F, G, K, s = si.tracking_terms(basis)
    f_terms = ca.Function("t", [s["e"], s["k1"], s["k2"], s["gbar"], s["Q"]], [F, G, K])
    learner = CriticLearner(si.eval_function("ev", 4, 1), 4, 1)
    mem = new_memory(4, 1, 10, np.zeros(4))
    for l in range(10):
        Fl, Gl, Kl = (np.asarray(o, float) for o in f_terms(rng.uniform(-1, 1, 2), k1, k2, gb, Q))
        mem.bF[l], mem.bG[l], mem.bK[l] = Fl.reshape(-1), Gl, float(Kl.reshape(-1)[0])
    mem.count = 10
    for _ in range(4000):
        mem = learner.learn(mem, np.zeros(4), 0.0, None, False, 10, 0.0, 1.0, np.full(4, 5.0), 1e-3,
                            W_MAX, np.array([1e3]), 2.0, 1)[0]
    assert np.abs(mem.W - W_star).max() > 0.005 * np.abs(W_star).max()   # measured 0.0096 (A_i is stable: P depends weakly on R)
    np.testing.assert_allclose(mem.W, W5, rtol=2e-4, atol=2e-4 * np.abs(W5).max())


def test_backward_euler_is_needed_for_the_printed_gains(rng):
    """(7.44) with Sec. 7.5's gains (Gamma = diag(100, 4, 0.1, 16), k_e = 0.01, Q = diag(300, 40000), g_bar = 40)
    and held regressors: explicit Euler at h = 1 ms is unstable once the errors reach the size of the 5-s
    reference jump (spectral radius of I - h Gamma A measured 7.6 for |e1| ~ 0.2 rad, |e2| ~ 2 rad/s), while the
    backward-Euler step of CriticLearner contracts for any gain and keeps the continuous fixed point A W + c = 0."""
    basis = si.tracking_basis()
    F, G, K, s = si.tracking_terms(basis)
    ft = ca.Function("t", [s["e"], s["k1"], s["k2"], s["gbar"], s["Q"]], [F, G, K])
    ev = si.eval_function("ev", 4, 1)
    learner = CriticLearner(ev, 4, 1)
    mem = new_memory(4, 1, 10, np.zeros(4))
    A = np.zeros((4, 4))
    for l in range(10):
        e = rng.uniform(-1, 1, 2) * np.array([0.2, 2.0])
        Fl, Gl, Kl = (np.asarray(o, float) for o in ft(e, 8.0, 8.0, 40.0, [300.0, 40000.0]))
        mem.bF[l], mem.bG[l], mem.bK[l] = Fl.reshape(-1), Gl, float(Kl.reshape(-1)[0])
        Y = np.asarray(ev(Fl, Gl, Kl, 0.0, np.zeros(4), 0.1, 200.0, 1)[0]).reshape(-1)
        A += 0.01 * np.outer(Y, Y)
    mem.count = 10
    Gamma, h = np.array([100.0, 4.0, 0.1, 16.0]), 1e-3
    rad = np.max(np.abs(np.linalg.eigvals(np.eye(4) - h * np.diag(Gamma) @ A)))
    assert rad > 1.5
    # one learner step (current-sample weight 0) is the backward-Euler solve (Gamma^-1 + h A) W+ = Gamma^-1 W - h c
    # with the buffer's regressors re-evaluated at W
    W0 = rng.normal(size=4)
    Yl = [np.asarray(ev(mem.bF[l], mem.bG[l], mem.bK[l], 0.0, W0, 0.1, 200.0, 1)[0]).reshape(-1) for l in range(10)]
    Tl = [float(np.asarray(ev(mem.bF[l], mem.bG[l], mem.bK[l], 0.0, W0, 0.1, 200.0, 1)[1]).reshape(-1)[0])
          for l in range(10)]
    Al = sum(0.01 * np.outer(y, y) for y in Yl)
    cl = sum(0.01 * y * t for y, t in zip(Yl, Tl))
    mem.W = W0.copy()
    Wn = learner.learn(mem, np.zeros(4), 0.0, None, False, 10, 0.0, 0.01, Gamma, h, W_MAX, np.array([0.1]), 200.0, 1)[0].W
    np.testing.assert_allclose(Wn, np.linalg.solve(np.diag(1 / Gamma) + h * Al, W0 / Gamma - h * cl), rtol=1e-10)
    # and the step contracts towards the held fixed point W_f = -A^-1 c, whatever the gain
    Wf = np.linalg.solve(Al, -cl)
    assert np.linalg.norm(Wn - Wf) < np.linalg.norm(W0 - Wf)


def test_quadrotor_decoupling_inverts_the_pseudo_control():
    """(A.8)-(A.10) invert (A.5): decouple(T R(eta) e3, psi, psi) = (T, eta) for |phi|, |theta| < pi/2, and the
    realised kernel is the z column of rotation_zyx times T (checked against the Newton-Euler plant's force)."""
    import casadi as ca

    from safegen.methods.iadp_quadrotor import IadpTrackQuadController
    from safegen.models import iadp_track_quadrotor as mq

    ker = {f.name(): f for f in mq.controller().kernels("k_")}
    assert isinstance(mq.controller(), IadpTrackQuadController)
    rng = np.random.default_rng(3)
    for _ in range(200):
        eta = np.array([rng.uniform(-1.4, 1.4), rng.uniform(-1.4, 1.4), rng.uniform(-3.0, 3.0)])
        T = rng.uniform(0.1, 40.0)
        U0 = np.asarray(ker["k_realised"](T, eta), float).reshape(-1)
        Tn, eta_d = (np.asarray(o, float).reshape(-1) for o in ker["k_decouple"](U0, eta[2], eta[2]))
        assert abs(Tn[0] - T) < 1e-12 * T
        np.testing.assert_allclose(eta_d, eta, atol=1e-11)
    # the plant's translational acceleration is U0/m - g e3 (A.5)
    pl = mq.iq.plant()
    m, _ = mq.iq.vehicle()
    f = ca.Function("f", [pl.x, pl.u, *pl.p_syms], [pl.xdot[6:9]])
    eta = np.array([0.3, -0.2, 0.7])
    x = np.concatenate([np.zeros(3), eta, np.zeros(6)])
    acc = np.asarray(f(x, [12.0, 0, 0, 0], np.zeros(3)), float).reshape(-1)
    U0 = np.asarray(ker["k_realised"](12.0, eta), float).reshape(-1)
    np.testing.assert_allclose(acc, U0 / m - np.array([0, 0, 9.81]), atol=1e-12)
