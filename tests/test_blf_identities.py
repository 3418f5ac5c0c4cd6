"""Level (a): BLF backstepping identities of Sec. 2.4, on the derived symbolic law.

* (2.32): with alpha of (2.31), dV1/dt = -e1' K1 e1 + L, K1 = diag(k1_i k_i^2).
* Theorem 2.2's step 2: with the true theta, tau = X theta - k2 e2 - (e2')^+ L (2.40) gives
  dV_blf/dt = -e1' K1 e1 - e2' k2 e2 + L delta^2 / (|e2|^2 + delta^2)  (the last term is the
  residual of the regularised Moore-Penrose term; it vanishes for delta = 0).
dV/dt is computed by CasADi along the closed-loop dynamics, independently of how X and
alpha_dot were derived, so this checks (2.31), (2.39), alpha_dot and (2.42) together.
"""
import casadi as ca
import numpy as np
import pytest

from safegen.symbolic import blf


def _inside(rng, ka, kb):
    return np.array([rng.uniform(-0.95 * a, 0.95 * b) for a, b in zip(ka, kb)])


def test_step1_identity(rng):
    n = 3
    e1, e2, yd_d, k1, ka, kb = (ca.SX.sym(s, n) for s in ("e1", "e2", "ydd", "k1", "ka", "kb"))
    alpha = blf.stabilising_function(e1, yd_d, k1, ka, kb)
    e1dot = e2 + alpha - yd_d                                             # (2.29)
    V1 = blf.blf_value(e1, ka, kb)
    V1dot = ca.jacobian(V1, e1) @ e1dot
    k = blf.active_bound(e1, ka, kb)
    rhs = -ca.sum1(k1 * k**2 * e1**2) + blf.cross_term(e1, e2, ka, kb)   # (2.32)
    f = ca.Function("f", [e1, e2, yd_d, k1, ka, kb], [V1dot - rhs, V1dot])
    for _ in range(200):
        ka_v, kb_v = rng.uniform(0.1, 1, n), rng.uniform(0.1, 1, n)
        args = (_inside(rng, ka_v, kb_v), rng.uniform(-2, 2, n), rng.uniform(-2, 2, n),
                rng.uniform(1, 50, n), ka_v, kb_v)
        res, v1dot = f(*args)
        assert abs(float(res)) <= 1e-11 * max(1.0, abs(float(v1dot)))


def test_blf_is_barrier():
    """V1 grows without bound at -ka and kb and is zero at e1 = 0 (2.10)."""
    e1 = ca.SX.sym("e1")
    f = ca.Function("V", [e1], [blf.blf_value(e1, ca.DM(0.17), ca.DM(0.2))])
    assert float(f(0.0)) == 0.0
    assert float(f(0.2 - 1e-9)) > 1e6 and float(f(-0.17 + 1e-9)) > 1e6
    assert float(f(0.1)) > 0 and float(f(-0.1)) > 0


@pytest.mark.parametrize("delta, cross", [(0.0, 0), (1e-3, 0), (0.1, 0), (0.1, 1)])
def test_step2_closed_loop_identity(model_2dof, rng, delta, cross):
    """cross = 0: Moore-Penrose term (2.42); cross = 1: gradient b, for which the residual is 0."""
    ctrl = model_2dof.controller
    M = ctrl.manip
    ex = ctrl.law_expressions()
    s = ex["sym"]
    n = ctrl.n
    theta = M.theta
    tau = ex["X"] @ theta + ex["tau_fb"]                       # (2.40) with the true theta
    qdd = M.forward_dynamics(tau)
    ref = s["ref"]
    yddd = ca.SX.sym("yddd", n)
    e1, e2 = ex["e1"], ex["e2"]
    V = ex["V1"] + 0.5 * e2.T @ M.M @ e2                       # (2.33), (2.34)
    ref_dot = ca.vertcat(ref[n:2 * n], ref[2 * n:], yddd)
    Vdot = ca.jacobian(V, M.q) @ M.qd + ca.jacobian(V, M.qd) @ qdd + ca.jacobian(V, ref) @ ref_dot
    k = blf.active_bound(e1, s["ka"], s["kb"])
    L = ex["L"]
    residual = 0 if cross else L * s["delta"]**2 / (e2.T @ e2 + s["delta"]**2)
    expected = -ca.sum1(s["k1"] * k**2 * e1**2) - e2.T @ (s["k2"] * e2) + residual
    f = ca.Function("f", [M.q, M.qd, ref, yddd, theta, s["k1"], s["k2"], s["ka"], s["kb"], s["delta"],
                          s["cross_term"]], [Vdot, expected])
    worst = 0.0
    for _ in range(100):
        ka, kb = rng.uniform(0.1, 0.3, n), rng.uniform(0.1, 0.3, n)
        yd = rng.uniform(-2, 2, n)
        q = yd + _inside(rng, ka, kb)
        args = (q, rng.uniform(-2, 2, n), np.concatenate([yd, rng.uniform(-2, 2, 2 * n)]), rng.uniform(-2, 2, n),
                rng.uniform(0.1, 6, M.m), rng.uniform(1, 50, n), rng.uniform(1, 50, n), ka, kb, delta, cross)
        got, want = (float(v) for v in f(*args))
        worst = max(worst, abs(got - want) / max(1.0, abs(want)))
    assert worst < 1e-9, worst


def test_pinv_term_limits():
    """(e2')^+ L regularised: equals e2 L/|e2|^2 for delta = 0, is 0 at e2 = 0 for delta > 0."""
    e2 = ca.SX.sym("e2", 2)
    L, d = ca.SX.sym("L"), ca.SX.sym("d")
    f = ca.Function("p", [e2, L, d], [blf.pinv_cross_term(e2, L, d)])
    v = np.array([0.3, -0.4])
    np.testing.assert_allclose(np.array(f(v, 2.0, 0.0)).ravel(), v * 2.0 / (v @ v), rtol=1e-15)
    np.testing.assert_array_equal(np.array(f([0.0, 0.0], 2.0, 1e-3)).ravel(), [0.0, 0.0])
    # e2' (e2')^+ L = L |e2|^2 / (|e2|^2 + delta^2)
    got = v @ np.array(f(v, 2.0, 0.1)).ravel()
    assert abs(got - 2.0 * (v @ v) / (v @ v + 0.01)) < 1e-15
