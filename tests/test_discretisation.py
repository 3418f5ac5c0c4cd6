"""Discrete time: the torque filter (2.14)-(2.18) and the update law (2.41) at the scenario's rate.

The dissertation's laws are continuous; these tests measure that the chosen discretisations keep
the identities and the stability at h = 1 ms with the dissertation's gains (kt = 200, k = h).
"""
import numpy as np
import pytest

from safegen.methods.cl_blf import HistoryStack
from safegen.simulate import run_python


@pytest.fixture(scope="module")
def short_run(model_2dof):
    values = model_2dof.resolve({"duration": 2.0, "log_every": 1})
    return values, run_python(model_2dof, values)


def _residual(model, values, res):
    m = model.controller
    Yf = res.block("Yf", m.n * m.m).reshape(-1, m.m, m.n).transpose(0, 2, 1)
    tauf = res.block("tauf", m.n)
    th = values["theta_true"]
    return np.abs(Yf @ th - tauf).max() / np.abs(tauf).max()


def test_filter_identity_first_order_hold(model_2dof, short_run):
    """Yf theta* = tau_f (2.18) holds in discrete time to ~1e-4 of |tau_f| with FOH weights."""
    values, res = short_run
    rel = _residual(model_2dof, values, res)
    assert rel < 5e-4, rel
    # ... and exactly at t = 0 thanks to Y1f(0) = Y1(0), Y2f(0) = 0, tau_f(0) = 0
    assert np.all(res.block("Yf", 10)[0] == 0.0) and np.all(res.block("tauf", 2)[0] == 0.0)


def test_filter_zoh_would_be_biased(model_2dof, short_run):
    """The alternative (zero-order-hold weights for Y1, Y2) leaves a residual tens of times larger.

    Recomputes the filter on the logged trajectory with ZOH weights; documents why FOH was chosen.
    """
    values, res = short_run
    ctrl = model_2dof.controller
    n = ctrl.n
    f_reg = ctrl.kernels("t_")[0]
    h, k = values["control_period"][0], values["k"][0]
    a = np.exp(-h / k)
    X = np.stack([res.col(c) for c in ("q1", "q2", "qd1", "qd2")], 1)
    tau = np.stack([res.col("tau1"), res.col("tau2")], 1)
    Y1f = Y2f = None
    tauf = np.zeros(n)
    worst = scale = 0.0
    for i in range(X.shape[0]):
        Y1, Y2 = (np.array(o) for o in f_reg(X[i, :2], X[i, 2:]))
        if i == 0:
            Y1f, Y2f = Y1.copy(), np.zeros_like(Y2)
        else:
            Y1f = a * Y1f + (1 - a) * Y1p
            Y2f = a * Y2f + (1 - a) * Y2p
            tauf = a * tauf + (1 - a) * tau[i - 1]
        Y1p, Y2p = Y1, Y2
        Yf = (Y1 - Y1f) / k + Y2f
        worst = max(worst, np.abs(Yf @ values["theta_true"] - tauf).max())
        scale = max(scale, np.abs(tauf).max())
    zoh = worst / scale
    foh = _residual(model_2dof, values, res)
    assert zoh > 20 * foh, (zoh, foh)


def test_update_law_backward_euler_vs_explicit(model_2dof):
    """theta' = -Gamma (A theta - c) with the dissertation's kt: explicit Euler diverges at 1 ms;
    backward Euler keeps the continuous law's fixed point theta* (A theta* = c) and contracts
    towards it monotonically from any start."""
    rng = np.random.default_rng(0)
    n, m = 2, 5
    Yf = rng.normal(0, 5, (n, m))
    theta_star = np.array([3.473, 0.196, 0.242, 5.3, 1.1])
    st = HistoryStack(14, n, m)
    for j in range(7):
        Y = rng.normal(0, 3, (n, m))
        st.commit(j, Y, Y @ theta_star)
    kt, kh, h = 200.0, 0.001, 1e-3
    tauf = Yf @ theta_star
    A = kt * Yf.T @ Yf + kh * st.gram
    c = kt * Yf.T @ tauf + kh * st.target
    assert h * np.linalg.eigvalsh(A).max() > 2.0  # explicit Euler's stability limit is exceeded
    np.testing.assert_allclose(A @ theta_star, c, rtol=1e-10)
    th_exp = np.zeros(m)
    th_imp = np.zeros(m)
    dist = [np.linalg.norm(th_imp - theta_star)]
    for _ in range(2000):
        with np.errstate(over="ignore", invalid="ignore"):
            th_exp = th_exp - h * (A @ th_exp - c)
        th_imp = np.linalg.solve(np.eye(m) + h * A, th_imp + h * c)
        dist.append(np.linalg.norm(th_imp - theta_star))
    assert not np.all(np.isfinite(th_exp)) or np.linalg.norm(th_exp) > 1e6
    assert np.all(np.diff(dist) <= 1e-12) and dist[-1] < 0.9 * dist[0]
    fixed = np.linalg.solve(np.eye(m) + h * A, theta_star + h * c)
    np.testing.assert_allclose(fixed, theta_star, rtol=1e-12)


def test_history_stack_algorithm1():
    """Algorithm 1: novelty threshold, filling, and monotone lambda_min once full."""
    rng = np.random.default_rng(3)
    n, m, P, eps = 2, 5, 7, 0.1
    st = HistoryStack(14, n, m)
    z = np.zeros(n)
    assert st.advance(np.zeros((n, m)), z, P, eps, 1e-6, P) is None            # no data
    Y0 = rng.normal(size=(n, m))
    slot, Y, _ = st.advance(Y0, z, P, eps, 1e-6, P)
    assert slot == 0
    st.commit(slot, Y, z)
    assert st.advance(Y0 * (1 + 0.05), z, P, eps, 1e-6, P) is None             # 5 % change < eps: not novel
    lmins = []
    for _ in range(400):
        Y = rng.normal(size=(n, m))
        d = st.advance(Y, rng.normal(size=n), P, eps, 1e-6, P)
        if d is not None:
            st.commit(*d)
        if st.count == P:
            lmins.append(st.lmin)
    assert st.count == P and st.rank == m
    assert np.all(np.diff(lmins) >= -1e-12)                         # never decreases once full
    assert lmins[-1] > lmins[0]
    # the incrementally updated Gram matrix and target equal the recomputed ones
    np.testing.assert_allclose(st.gram, sum(Y.T @ Y for Y in st.H[:P]), rtol=1e-10, atol=1e-10)
    # the spectrum a replacement reuses from its candidate is the committed Gram matrix's
    ev = np.linalg.eigvalsh(sum(Y.T @ Y for Y in st.H[:P]))
    assert st.lmin == pytest.approx(ev[0], rel=1e-9) and st.lmax == pytest.approx(ev[-1], rel=1e-12)
    np.testing.assert_allclose(st.target, sum(Y.T @ t for Y, t in zip(st.H[:P], st.T[:P])), rtol=1e-10, atol=1e-10)


def test_history_stack_time_slicing_gives_the_same_decision():
    """stack_evals < P spreads the P candidate evaluations over steps; the decision is the same."""
    rng = np.random.default_rng(5)
    n, m, P = 2, 5, 7
    full = HistoryStack(14, n, m)
    for j in range(P):
        full.commit(j, rng.normal(size=(n, m)), rng.normal(size=n))
    for _ in range(30):
        Y, t = rng.normal(size=(n, m)), rng.normal(size=n)
        sliced = full.copy()
        at_once = full.copy().advance(Y, t, P, 0.1, 1e-6, P)
        steps, d = 0, None
        while d is None and steps < 10:
            d = sliced.advance(Y, t, P, 0.1, 1e-6, 2)   # later arrivals are ignored while pending
            steps += 1
            if not sliced.pend_active:
                break
        assert steps == 4                                   # ceil(7 / 2)
        assert (d is None) == (at_once is None)
        if d is not None:
            assert d[0] == at_once[0]
            full.commit(*d)


def test_history_stack_split_candidates_give_the_same_decision():
    """stack_split cuts each candidate evaluation into parts, stack_evals counts parts per step: the decision
    comes after ceil(P split / evals) steps, the same slot as decided at once, the same committed spectrum;
    an accepted sample is committed split - 1 parts (the factorization of its update-law matrix) later, an
    append after ceil((2 split - 1) / evals) steps."""
    rng = np.random.default_rng(7)
    n, m, P, split, evals = 2, 5, 7, 3, 2
    st = HistoryStack(14, n, m)
    for j in range(P):
        Y, t = rng.normal(size=(n, m)), rng.normal(size=n)
        steps, d = 0, None
        while d is None:
            d = st.advance(Y, t, P, 0.1, 1e-6, evals, split)
            steps += 1
        assert steps == 3 and d[0] == j                     # ceil((3 + 2) / 2)
        st.commit(*d)
    assert st.rank == m
    decided = 0
    for _ in range(30):
        Y, t = rng.normal(size=(n, m)), rng.normal(size=n)
        at_once = st.copy()
        d_once = at_once.advance(Y, t, P, 0.1, 1e-6, P)
        steps, d = 0, None
        while True:
            d = st.advance(Y, t, P, 0.1, 1e-6, evals, split)
            steps += 1
            if not st.pend_active:
                break
        assert steps == (11 if d is None else 12)           # ceil(7 * 3 / 2), ceil((7 * 3 + 2) / 2)
        assert (d is None) == (d_once is None)
        if d is not None:
            decided += 1
            assert d[0] == d_once[0]
            at_once.commit(*d_once)
            st.commit(*d)
            assert st.lmin == at_once.lmin and st.lmax == at_once.lmax and st.rank == at_once.rank
            assert st.lmin == pytest.approx(np.linalg.eigvalsh(st.gram)[0], rel=1e-9)
    assert decided > 0
