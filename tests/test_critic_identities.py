"""Level (a) for chapter 5: symbolic identities of the critic layer (codegen/symbolic/critic.py).

W(u) (5.7) vs its closed form (5.9) and the z form, HJB stationarity of the policies (5.37)/(5.38),
W* of Sec. 5.3.1 solves the HJB exactly, Y = grad(Phi) xdot, the pseudo-control split (5.4), the
RS-SP terms (Definition 5.2), and the printed forms that are wrong (with the reason).
"""
import casadi as ca
import numpy as np
import pytest
from scipy.integrate import quad

import safegen.models as catalogue
from safegen.errors import DeclarationError
from safegen.symbolic import critic as cr


def _num(f, *args):
    return np.asarray(f(*args), float)


@pytest.fixture(scope="module")
def crsp():
    return catalogue.load("rsrl_crsp_2dof")


@pytest.fixture(scope="module")
def orp():
    return catalogue.load("rsrl_orp")


@pytest.mark.parametrize("beta,R", [(1.0, 1.0), (3.0, 0.5)])
def test_input_penalty_closed_form_vs_integration(beta, R):
    """(5.9) equals the integral (5.7) with phi = tanh, also at 1 - 1e-9 of the bound; the z form
    2 beta^2 R (z tanh z - log cosh z) equals both and stays finite where (5.9) overflows."""
    u = ca.SX.sym("u")
    z = ca.SX.sym("z")
    closed = ca.Function("c", [u], [cr.input_penalty_closed(u, beta, R)])
    zform = ca.Function("z", [z], [cr.input_penalty_z(z, beta, R)])
    for frac in (0.1, 0.5, 0.9, 0.999, 1 - 1e-6, 1 - 1e-9):
        for sign in (1.0, -1.0):
            uj = sign * frac * beta
            integral, err = quad(lambda th: cr.input_penalty_integrand(th, beta, R), 0.0, uj, limit=200,
                                 points=None, epsabs=1e-13, epsrel=1e-13)
            c = float(closed(uj))
            zz = -np.arctanh(uj / beta)          # u = -beta tanh z
            w = float(zform(zz))
            # measured: (5.9) is off by 8e-8 (relative) at 1 - 1e-9 of the bound, 1e-15 at 0.9 of it
            tol_c = 1e-9 if frac < 0.9999 else 1e-6
            assert abs(c - integral) <= tol_c * max(1.0, abs(integral)) + 10 * err, (frac, c, integral)
            # (5.9) loses digits near the bound (log(1 - u^2/beta^2) cancels); the z form does not
            assert abs(w - integral) <= 1e-10 * max(1.0, abs(integral)) + 10 * err, (frac, w, integral)
    # saturated pre-activations: cosh(800) overflows, the z form is finite and tends to 2 beta^2 R log 2.
    # Sec. 5.1.3 says W(u) "will be infinity" as u_j -> +-beta: it is not; the integral of atanh over
    # [0, 1] is log 2, so W(u) < 2 beta^2 R log 2 (it is the tanh policy that keeps |u| <= beta).
    for zz in (50.0, 800.0, -800.0, 1e5):
        w = float(zform(zz))
        assert np.isfinite(w)
        assert abs(w - 2 * beta ** 2 * R * np.log(2.0)) <= 1e-15 * (1 + abs(zz)) * w  # cancellation ~ |z| ulp
    # (5.9) evaluated at the saturated policy (tanh(z) rounds to 1) is NaN: that is the overflow
    assert not np.isfinite(float(closed(beta * np.tanh(50.0))))


def test_logcosh_is_stable():
    z = ca.SX.sym("z")
    f = ca.Function("lc", [z], [cr.logcosh(z)])
    for v in (0.0, 1e-8, 0.3, -2.0, 20.0):
        assert abs(float(f(v)) - np.log(np.cosh(v))) <= 1e-15 * max(1.0, abs(v))
    assert float(f(1000.0)) == pytest.approx(1000.0 - np.log(2.0), rel=1e-15)
    with np.errstate(over="ignore"):
        assert not np.isfinite(np.log(np.cosh(1000.0)))


def _hjb_terms(model):
    c = model.controller.critic
    W = ca.SX.sym("W", c.N)
    pol = c.policy_in_s(W)
    u, v = ca.SX.sym("u", c.m), ca.SX.sym("v", c.r)
    H = c.hamiltonian(W, u, v)
    cp = model.controller.critic.p_syms
    args = [c.s, c.aux if c.aux.numel() else ca.SX.sym("a0", 1), W, u, v, *cp]
    return c, W, pol, u, v, H, args


@pytest.mark.parametrize("name", ["rsrl_crsp_2dof", "rsrl_orp"])
def test_policy_is_stationary_point_of_the_hamiltonian(name, rng):
    """dH/du = 0 at u = (5.37) (or the unsaturated policy) and dH/dv = 0 at v = (5.38): stationarity of
    the HJB bracket (5.11); the Hessian in u is positive definite (a minimum)."""
    m = catalogue.load(name)
    c, W, pol, u, v, H, args = _hjb_terms(m)
    grads = ca.Function("g", args, [ca.gradient(H, u), ca.gradient(H, v), ca.hessian(H, u)[0]])
    pv = [m.param_set[p.name].default_array() for p in c.params]
    for _ in range(20):
        s = rng.uniform(-0.6, 0.6, c.n)
        Wn = rng.uniform(-3, 3, c.N)
        fpol = ca.Function("p", [c.s, W, *c.p_syms], [pol["u"], pol["v"]])
        un, vn = (np.asarray(o, float).reshape(-1) for o in fpol(s, Wn, *pv))
        gu, gv, Huu = (np.asarray(o, float) for o in grads(s, 0.0, Wn, un, vn, *pv))
        scale = 1.0 + np.abs(Wn).max()
        assert np.abs(gu).max() <= 1e-9 * scale, gu
        if c.h is not None:
            assert np.abs(gv).max() <= 1e-9 * scale, gv
        assert np.all(np.linalg.eigvalsh(0.5 * (Huu + Huu.T)) > 0)


def test_orp_reference_weights_solve_the_hjb(orp, rng):
    """W* = [0.5, 0, 1] (Sec. 5.3.1): the HJB (5.11) residual is zero with the unsaturated policy, and the
    replay kernel's Bellman residual Theta + W*'Y vanishes at every state (so W* is the law's fixed point)."""
    ctrl = orp.controller
    Wst = np.array([0.5, 0.0, 1.0])
    _, mt, rp, _ = ctrl.kernels("t_")
    for _ in range(50):
        s = rng.uniform(-3, 3, 2)
        F, G, H, K, rd, uff, hmax = mt(s, 0.0, [1.0, 1.0], 1.0)
        Y, Th, u, v, mg = rp(F, G, H, K, rd, Wst, [1.0, 1.0], 1.0)
        resid = float(Th) + float(ca.dot(ca.DM(Wst), Y))
        assert abs(resid) <= 1e-12 * (1 + float(Th)), resid
        # the printed V* = 0.5 x1^2 + x2^2 and u* = -(cos 2x1 + 2) x2
        assert float(u) == pytest.approx(-(np.cos(2 * s[0]) + 2) * s[1], rel=1e-12, abs=1e-12)
    # and a wrong weight vector does not solve it (the test can fail)
    F, G, H, K, rd, *_ = mt([1.0, 1.0], 0.0, [1.0, 1.0], 1.0)
    Y, Th, *_ = rp(F, G, H, K, rd, [0.5, 0.1, 1.0], [1.0, 1.0], 1.0)
    assert abs(float(Th) + float(ca.dot(ca.DM([0.5, 0.1, 1.0]), Y))) > 1e-3


@pytest.mark.parametrize("name", ["rsrl_crsp_2dof", "rsrl_pp_otcp_2dof"])
def test_Y_is_grad_phi_times_xdot(name, rng):
    """Y (5.29) = d/dt Phi(s) along sdot = f + g u + h v: central differences of Phi along the flow."""
    m = catalogue.load(name)
    ctrl = m.controller
    c = ctrl.critic
    W = ca.SX.sym("W", c.N)
    pol = c.policy_in_s(W)
    aux = c.aux if c.aux.numel() else ca.SX.sym("a0", 1)
    sdot = c.f + c.g @ pol["u"] + (c.hh() @ pol["v"] if c.h is not None else 0)
    fn = ca.Function("sd", [c.s, aux, W, *c.p_syms], [sdot])
    phi = ca.Function("phi", [c.s], [c.basis.phi])
    _, mt, rp, _ = ctrl.kernels("t_")
    pv = [m.param_set[p.name].default_array() for p in c.params]
    for _ in range(10):
        if c.n == 8:
            s = np.concatenate([rng.uniform(-0.01, 0.01, 4), rng.uniform(-1, 1, 4)])
            a = np.concatenate([rng.uniform(-1, 1, 4), [0.8]])
        else:
            s = np.concatenate([rng.uniform(-0.6, 0.6, 2), rng.uniform(-1, 1, 2)])
            a = np.zeros(1)
        Wn = rng.uniform(-2, 2, c.N)
        sd = np.asarray(fn(s, a, Wn, *pv), float).reshape(-1)
        eps = 1e-6
        fd = (np.asarray(phi(s + eps * sd), float) - np.asarray(phi(s - eps * sd), float)).reshape(-1) / (2 * eps)
        F, G, H, K, rd, uff, hmax = mt(s, a, *pv)
        Y = np.asarray(rp(F, G, H, K, rd, Wn, *pv)[0], float).reshape(-1)
        assert np.allclose(Y, fd, rtol=1e-6, atol=1e-8 * max(1.0, np.abs(fd).max())), (Y, fd)


def test_pseudo_control_split(rng):
    """(5.4): k d = g (g^+ k d) + h d with h = (I - g g^+) k, and g^T h = 0; for the arm of Sec. 5.3.2
    h = k and g^+ k = 0 (the disturbance is entirely unmatched)."""
    g, k = ca.SX.sym("g", 4, 2), ca.SX.sym("k", 4, 2)
    gpk, h = cr.pseudo_control_split(g, k)
    f = ca.Function("s", [g, k], [gpk, h])
    for _ in range(10):
        gn, kn, d = rng.normal(size=(4, 2)), rng.normal(size=(4, 2)), rng.normal(size=2)
        a, hn = (np.asarray(o, float) for o in f(gn, kn))
        assert np.allclose(gn @ (a @ d) + hn @ d, kn @ d, atol=1e-12)
        assert np.abs(gn.T @ hn).max() < 1e-12
    from safegen.models.rsrl_crsp_2dof import THETA_NOMINAL, arm_terms
    from safegen.models import arm2dof

    manip = arm2dof.manipulator()
    fx, gx, kx = arm_terms(manip, THETA_NOMINAL)
    a, hx = cr.pseudo_control_split(gx, kx)
    fn = ca.Function("h", [manip.q, manip.qd], [a, hx - kx])
    for _ in range(5):
        a_n, dh = (np.asarray(o, float) for o in fn(rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 2)))
        assert np.abs(a_n).max() < 1e-12 and np.abs(dh).max() < 1e-12


def test_risk_sensitive_state_penalty():
    """Definition 5.2 for S = log(h(0)/h(x)), h = x1^2 + x2^2 - 1: S(0) = 0, S > 0 elsewhere, S -> inf at
    the boundary; k = 1/(1 + d^2) in (0.5, 1] inside the unit circle.

    The printed S1 = log(alpha(x2)/(alpha(x2) - x1^2)), alpha = 1 - x2^2 (Sec. 5.1.3) vanishes on the
    whole axis x1 = 0, so property (1) of Definition 5.2 (S(x) > 0 for x != 0) fails for it; it is not used.
    """
    x = ca.SX.sym("x", 2)
    hx = x[0] ** 2 + x[1] ** 2 - 1
    S = ca.Function("S", [x], [cr.risk_sensitive_penalty(hx, x)])
    assert float(S([0.0, 0.0])) == 0.0
    for p in ([0.3, 0.0], [0.0, -0.5], [0.4, 0.4]):
        assert float(S(p)) > 0
    assert float(S([0.0, 1 - 1e-12])) > 25
    a = 1 - x[1] ** 2
    S_printed = ca.Function("Sp", [x], [ca.log(a / (a - x[0] ** 2))])
    assert float(S_printed([0.0, 0.5])) == 0.0      # zero away from the origin: Definition 5.2 (1) fails
    d = ca.SX.sym("d")
    k = ca.Function("k", [d], [cr.risk_sensitivity(d)])
    assert float(k(1.0)) == 0.5 and float(k(0.0)) == 1.0


def test_printed_pp_basis_is_linearly_dependent():
    """The printed 23-term basis of Sec. 5.3.3 lists eta1^2 eta6^2 twice: rank(B) = N is impossible;
    the declaration refuses it, the model uses eta2^2 eta6^2."""
    from safegen.models.rsrl_pp_otcp_2dof import basis_terms

    eta = ca.SX.sym("eta", 8)
    terms, names = basis_terms(eta, printed=True)
    assert names[8] == names[12] == "eta1^2 eta6^2"
    with pytest.raises(DeclarationError, match="linearly dependent"):
        cr.Basis(eta, ca.vertcat(*terms), tuple(names))
    terms, names = basis_terms(eta)
    assert len(set(names)) == 23
    cr.Basis(eta, ca.vertcat(*terms), tuple(names))


def test_printed_pp_reference_barrier_is_undefined_after_30_s():
    """With the printed beta_i = 10 the reference barrier log(beta^2/(beta^2 - (x_ri/rho_i)^2)) has its pole
    where rho_i(t) = |x_ri|/10; |x_r2| = |cos t| reaches 1 while rho_i < 0.1 from t = 30.4 s on."""
    from safegen.models.rsrl_pp_otcp_2dof import BETA_PP, DECAY, RHO0, RHOINF

    t_pole = -np.log((0.1 - RHOINF) / (RHO0 - RHOINF)) / DECAY
    assert 30.3 < t_pole < 30.5
    t = 10 * np.pi       # cos t = 1 at t = 31.4 s
    rho = (RHO0 - RHOINF) * np.exp(-DECAY * t) + RHOINF
    assert (1.0 / rho) > 10.0 and (1.0 / rho) < BETA_PP[0]


def test_crsp_printed_disturbance_bound_is_not_robust():
    """With r_d = rho ||x||^2 (the print's d_M = ||x||) the LQR weights of the linearisation give an
    unstable linearised closed loop for delta2 = 1 for every tried Q = qI, R = rI, rho; with d_M = ||q||
    (also a valid bound) both delta2 = +-1 are stable."""
    from safegen.models.rsrl_crsp_2dof import closed_loop_linear_margin, lqr_weights

    worst = []
    for q in (1.0, 10.0, 100.0):
        for r in (1.0, 0.1, 0.01):
            for rho in (1.0, 10.0, 100.0):
                W, A, B, P = lqr_weights((q,) * 4, (r, r), rho, dM_velocities=True)
                Ku = np.diag([1 / r, 1 / r]) @ B[:, :2].T @ P
                Ad = np.zeros((4, 4))
                Ad[1, 1] = 1.0
                worst.append(np.max(np.linalg.eigvals(A + Ad - B[:, :2] @ Ku).real))
    assert min(worst) > 0.25
    W0 = np.asarray(catalogue.load("rsrl_crsp_2dof").param_set["W0"].default_array())
    assert closed_loop_linear_margin(W0, (1.0, 1.0), (1, 1)) < -0.3
    assert closed_loop_linear_margin(W0, (1.0, 1.0), (-1, -1)) < -0.3


def test_riccati_solution_against_python_control(rng):
    """models.rsrl_crsp_2dof.care (Hamiltonian stable subspace) against python-control's lqr, on the model's
    linearisation and on random stabilisable pairs: the same P and a vanishing Riccati residual."""
    import control

    from safegen.models.rsrl_crsp_2dof import care, lqr_weights

    _, A, B, P = lqr_weights((1.0,) * 4, (1.0, 1.0), 10.0)
    cases = [(A, B, np.diag([11.5, 11.5, 1.0, 1.0]), np.diag([1.0, 1.0, 10.0, 10.0]))]
    for _ in range(5):
        n, m = 4, 2
        cases.append((rng.normal(size=(n, n)), rng.normal(size=(n, m)), np.eye(n), np.eye(m)))
    for A, B, Q, R in cases:
        P = care(A, B, Q, R)
        _, Pc, _ = control.lqr(A, B, Q, R)
        assert np.allclose(P, Pc, rtol=1e-9, atol=1e-10)
        res = A.T @ P + P @ A - P @ B @ np.linalg.solve(R, B.T) @ P + Q
        assert np.abs(res).max() < 1e-9 * max(1.0, np.abs(P).max())


@pytest.mark.parametrize("name", ["rsrl_orp", "rsrl_crsp_2dof", "rsrl_pp_otcp_2dof"])
def test_reevaluated_residual_gradient_is_Y(name, rng):
    """The exact off-policy residual e_l(W) = Theta(F_l, G_l, H_l, K_l, rd_l; W) + W'Y(...; W), re-evaluated
    under the current policy (Alg. 5, and Alg. 4 with alg4_data = 1), has de_l/dW = Y_l exactly: the
    terms through u(W), v(W) vanish by stationarity (G'W + dW(u)/du = 0, H'W + 2 rho v = 0).  So (5.32)
    with re-evaluated data is the gradient flow of E = 1/2 (kc e^2 + ke sum_l e_l^2) in the metric Gamma^-1,
    with W* (e_l = 0) as its fixed point.  Frozen (Y_l, Theta_l) of an earlier policy u_l leave the
    residual R (u_l - u*(x_l))^2 at W* (unsaturated), not 0 -- checked below on rsrl_orp."""
    m = catalogue.load(name)
    c = m.controller.critic
    rt = c.replay_terms()
    e = rt["Theta"] + ca.dot(rt["W"], rt["Y"])
    ins = [rt["F"], rt["G"], rt["H"], rt["K"], rt["rd"], rt["W"], *c.p_syms]
    fn = ca.Function("g", ins, [ca.jacobian(e, rt["W"]).T - rt["Y"], rt["Y"]])
    pv = [m.param_set[p.name].default_array() for p in c.params]
    for _ in range(20):
        args = [rng.normal(size=a.shape) for a in ins[:6]]
        args[3] = abs(args[3])
        args[4] = abs(args[4])
        diff, Y = (np.asarray(o, float) for o in fn(*args, *pv))
        assert np.abs(diff).max() <= 1e-12 * (1 + np.abs(Y).max()), diff


def test_frozen_data_bias_at_w_star(orp, rng):
    """Alg. 4 with frozen (Y_l, Theta_l) recorded under weights W_l: at W* the residual is R (u_l - u*)^2."""
    _, mt, rp, _ = orp.controller.kernels("t_")
    Wst = np.array([0.5, 0.0, 1.0])
    for _ in range(10):
        s, Wl = rng.uniform(-2, 2, 2), rng.uniform(0, 2, 3)
        F, G, H, K, rd, *_ = mt(s, 0.0, [1.0, 1.0], 1.0)
        Yl, Tl, ul, *_ = rp(F, G, H, K, rd, Wl, [1.0, 1.0], 1.0)
        us = rp(F, G, H, K, rd, Wst, [1.0, 1.0], 1.0)[2]
        resid = float(Tl) + float(ca.dot(ca.DM(Wst), Yl))
        assert resid == pytest.approx(float(ul - us) ** 2, rel=1e-9, abs=1e-12)


def test_hess_kernel_is_the_quadratic_form(crsp, rng):
    """hess(W) = d^2 (W'Phi)/ds^2 at 0 = 2 P(W) for the quadratic basis (the pd_guard safeguard's matrix)."""
    from safegen.models.rsrl_crsp_2dof import PAIRS

    fh = crsp.controller.kernels("t_")[3]
    for _ in range(5):
        W = rng.normal(size=10)
        P = np.zeros((4, 4))
        for w, (i, j) in zip(W, PAIRS):
            P[i, j] += w / (1 if i == j else 2)
            if i != j:
                P[j, i] += w / 2
        assert np.allclose(np.asarray(fh(W), float), 2 * P, atol=1e-14)


def test_a_basis_with_foreign_symbols_is_refused_by_name():
    import casadi as ca

    from safegen.errors import DeclarationError
    from safegen.symbolic.critic import Basis

    s, y = ca.SX.sym("s", 2), ca.SX.sym("y")
    with pytest.raises(DeclarationError, match=r"other than the critic state: \['y'\]"):
        Basis(s, ca.vertcat(s[0] ** 2, y * s[1]), ("s1^2", "y s2"))
