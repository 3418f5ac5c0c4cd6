"""Discrete time for chapter 5: the update law (5.57) at h = 1 ms on rsrl_orp (Algorithm 5 grid).

The law is linear in W for held regressors, Wdot = -Gamma (A W + c).  Explicit Euler is stable only
for h Gamma lambda_max(A) < 2; the grid's regressors make lambda_max(A) ~ 2.5e5 / P ~ 2.5e3 here, so
explicit Euler with the issue's Gamma = 5 I diverges; backward Euler (the implementation) does not,
and both have the continuous law's fixed point W* (A W* + c = 0).
"""
import numpy as np
import pytest

import safegen.models as catalogue
from safegen.methods.rsrl import RsrlRuntime
from safegen.plants.generated import GeneratedPlant, rk4_step
from safegen.simulate import run_python


def _loop(model, values, scheme, steps):
    ctrl = model.controller
    rt = RsrlRuntime(ctrl, values)
    assert rt.init() == 0
    s = rt.state
    P = int(values["P"][0])
    h, kc, ke = (float(values[k][0]) for k in ("control_period", "kc", "ke"))
    Gam = values["Gamma"]
    plant = GeneratedPlant(model, values)
    p = plant.p()
    x = model.initial_state(values).astype(float)
    W = values["W0"].astype(float).copy()
    hist = []
    for _ in range(steps):
        F, G, H, K, rd, uff, _ = rt.model_terms(x, np.zeros(1))
        Y, Th, u, _, _ = rt.replay(F, G, H, K, rd, W)
        Yl, Tl = rt.replay_many(s.bF[:P], s.bG[:P], s.bH[:P], s.bK[:P], s.bR[:P], W)
        B = sum(np.outer(y, y) for y in Yl)
        bt = sum(y * t for y, t in zip(Yl, Tl))
        A = kc * np.outer(Y, Y) + ke / P * B
        c = kc * Y * Th + ke / P * bt
        if scheme == "explicit":
            W = W - h * Gam * (A @ W + c)
        else:
            W = np.linalg.solve(np.diag(1 / Gam) + h * A, W / Gam - h * c)
        hist.append(W.copy())
        if not np.all(np.isfinite(W)) or np.abs(W).max() > 1e6:
            return np.array(hist), True
        for _ in range(int(values["substeps"][0])):
            x = rk4_step(plant.deriv, x, uff + u, p, h / int(values["substeps"][0]))
    return np.array(hist), False


@pytest.fixture(scope="module")
def orp():
    return catalogue.load("rsrl_orp")


def test_explicit_euler_diverges_backward_euler_converges(orp):
    values = orp.resolve({"Gamma": 5.0})
    hist_e, div_e = _loop(orp, values, "explicit", 1000)
    hist_b, div_b = _loop(orp, values, "backward", 1000)
    assert div_e, "explicit Euler with Gamma = 5 I at 1 ms should blow up"
    assert len(hist_e) < 200            # measured: |W| > 1e6 within a few tens of steps
    assert not div_b
    assert np.abs(hist_b[-1] - np.array([0.5, 0.0, 1.0])).max() < 1e-2


def test_the_loop_above_is_the_implementation(orp):
    """Backward Euler in the test loop reproduces the runtime's weights (printed Gamma, 0.3 s)."""
    values = orp.resolve({"duration": 0.3, "log_every": 1})
    hist, _ = _loop(orp, values, "backward", 300)
    res = run_python(orp, values)
    assert np.abs(res.block("W", 3) - hist).max() < 1e-12


def test_fixed_point_is_the_continuous_one(orp, rng):
    """A W* + c = 0 at every state with the grid replay: W* is a fixed point of both schemes, exactly."""
    values = orp.resolve()
    rt = RsrlRuntime(orp.controller, values)
    rt.init()
    s = rt.state
    Ws = np.array([0.5, 0.0, 1.0])
    Yl, Tl = rt.replay_many(s.bF[:100], s.bG[:100], s.bH[:100], s.bK[:100], s.bR[:100], Ws)
    for _ in range(5):
        x = rng.uniform(-2, 2, 2)
        F, G, H, K, rd, *_ = rt.model_terms(x, np.zeros(1))
        Y, Th, *_ = rt.replay(F, G, H, K, rd, Ws)
        B = sum(np.outer(y, y) for y in Yl)
        A = np.outer(Y, Y) + B / 100
        c = Y * Th + sum(y * t for y, t in zip(Yl, Tl)) / 100
        assert np.abs(A @ Ws + c).max() <= 1e-9 * np.abs(A).max()
