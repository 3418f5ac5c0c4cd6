"""Chapter 3: ISS-PS-BLF identities (level a), the TDE layer's runtime contract, declarations.

Kernel-vs-CasADi (level b) and C-vs-Python closed loops (level c) for the chapter-3 models are in
test_c_vs_reference.py with every other model; acceptance runs in test_acceptance_ch3.py.
"""
import casadi as ca
import numpy as np
import pytest

import safegen.models as catalogue
from safegen import status
from safegen.errors import DeclarationError, ParameterError
from safegen.noise import NormalNoise
from safegen.symbolic import iss_blf


@pytest.fixture(scope="module")
def tool():
    return catalogue.load("issblf_tool_2dof")


def _syms(m=2):
    e = ca.SX.sym("e", m)
    lo, hi = ca.SX.sym("lo", m), ca.SX.sym("hi", m)
    return e, lo, hi


def _inside_samples(rng, n, m=2):
    lo = rng.uniform(0.05, 1.0, (n, m))
    hi = rng.uniform(0.05, 1.0, (n, m))
    e = -lo + (lo + hi) * rng.uniform(0.02, 0.98, (n, m))
    return e, lo, hi


def test_derived_gain_equals_printed_3_16_and_is_the_gradient(rng):
    """P derived from V1 equals the printed p_i of (3.16), and dV1/de1 = e1^T P."""
    e, lo, hi = _syms()
    P = iss_blf.blf_gain(e, lo, hi)
    f = ca.Function("f", [e, lo, hi], [P, iss_blf.printed_gain(e, lo, hi),
                                       ca.gradient(iss_blf.blf_value(e, lo, hi), e), e * P])
    for ev, lv, hv in zip(*_inside_samples(rng, 200)):
        Pd, Pp, grad, eP = (np.asarray(o, float).ravel() for o in f(ev, lv, hv))
        np.testing.assert_allclose(Pd, Pp, rtol=1e-12)
        np.testing.assert_allclose(grad, eP, rtol=1e-11, atol=1e-14)
    # P(0) = I: the linearisation at e1 = 0 is that of a quadratic V1
    np.testing.assert_allclose(np.asarray(f([0, 0], [0.3, 0.1], [0.2, 0.5])[0]).ravel(), 1.0)


def _law_fn(m=2):
    x1, x2 = ca.SX.sym("x1", m), ca.SX.sym("x2", m)
    ref = ca.SX.sym("ref", 3 * m)
    lo, hi, L1, L2 = (ca.SX.sym(n, m) for n in ("lo", "hi", "L1", "L2"))
    ex = iss_blf.law(x1, x2, ref, lo, hi, L1, L2)
    # V1' along e1' = x2 - p_d' (3.17), and V' with x2' = v (no estimation error, (3.20)-(3.21))
    V1dot = ca.jacobian(ex["V1"], x1) @ (x2 - ref[m:2 * m])
    V2dot = ex["e2"].T @ (ex["v"] - ex["z_dot"])
    outs = [V1dot, -ex["e1"].T @ (L1 * ex["e1"]) + ex["e1"].T @ (ex["P"] * ex["e2"]),
            V1dot + V2dot, -ex["e1"].T @ (L1 * ex["e1"]) - ex["e2"].T @ (L2 * ex["e2"]), ex["z"], ex["z_dot"]]
    return ca.Function("law", [x1, x2, ref, lo, hi, L1, L2], outs)


def test_lyapunov_identities_3_18_and_3_33(rng):
    """V1' = -e1'L1 e1 + e1'P e2 (3.18); with x2' = v: V' = -e1'L1 e1 - e2'L2 e2 ((3.33), xi = 0)."""
    f = _law_fn()
    e, lo, hi = _inside_samples(rng, 200)
    for i in range(200):
        pd = rng.normal(size=6)
        x1 = pd[:2] + e[i]
        x2 = rng.normal(size=2)
        L1, L2 = rng.uniform(0.1, 3, 2), rng.uniform(1.1, 5, 2)
        a, b, c, d, _, _ = (float(np.asarray(o).ravel()[0]) if np.asarray(o).size == 1 else None
                            for o in f(x1, x2, pd, lo[i], hi[i], L1, L2))
        assert a == pytest.approx(b, rel=1e-9, abs=1e-9)
        assert c == pytest.approx(d, rel=1e-9, abs=1e-9)


def test_z_dot_is_the_time_derivative_of_z():
    """z' from the chain rule equals a central difference of z along a smooth trajectory."""
    f = _law_fn()
    lo, hi, L1, L2 = [0.3, 0.2], [0.25, 0.4], [1.0, 2.0], [2.0, 3.0]

    def at(t):
        pd = np.array([np.sin(t), np.cos(2 * t), np.cos(t), -2 * np.sin(2 * t), -np.sin(t), -4 * np.cos(2 * t)])
        x1 = pd[:2] + 0.1 * np.array([np.sin(3 * t), np.cos(t)])
        x2 = pd[2:4] + 0.1 * np.array([3 * np.cos(3 * t), -np.sin(t)])
        out = f(x1, x2, pd, lo, hi, L1, L2)
        return np.asarray(out[4]).ravel(), np.asarray(out[5]).ravel()

    for t in (0.1, 0.7, 2.3):
        dt = 1e-5
        fd = (at(t + dt)[0] - at(t - dt)[0]) / (2 * dt)
        np.testing.assert_allclose(at(t)[1], fd, rtol=1e-6, atol=1e-8)


def test_incremental_law_is_exact_for_a_known_linear_plant():
    """With g = g_bar and x2' = g u (no f, no d), one increment makes the acceleration equal v:
    x2'(u_0 + du) = x2'_0 + g_bar g_bar^+ (v - x2'_0) = v (3.7) with xi = 0."""
    ctrl = catalogue.load("issblf_tool_2dof").controller
    f_pinv, f_law = ctrl.kernels("t_")
    G = np.array([[10.0, 2.0], [-1.0, 8.0]])
    gp = np.asarray(f_pinv(G.reshape(-1)), float)
    np.testing.assert_allclose(gp @ G, np.eye(2), atol=1e-14)
    u0 = np.array([0.3, -0.2])
    a0 = G @ u0
    du, e1, e2, v, V1 = (np.asarray(o).ravel() for o in f_law([0.05, -0.02], [0.1, 0.0], a0,
                                                              [0, 0, 0.2, 0.1, 0, 0], [0.3] * 2, [0.3] * 2,
                                                              [1, 1], [2, 2], gp))
    np.testing.assert_allclose(G @ (u0 + du), v, rtol=1e-13)


# ------------------------------------------------------------------ declarations
def test_task_selects_circle_and_tool_unless_overridden(tool):
    v = tool.resolve({"task": 3})
    np.testing.assert_allclose(v["centre"], [2.3, 0.6])
    assert v["tool_length0"][0] == 0.6 and v["tool_angle0"][0] == pytest.approx(np.pi / 3)
    v = tool.resolve({"task": 3, "tool_length0": 0.55})
    assert v["tool_length0"][0] == 0.55


def test_bad_declarations_are_refused(tool):
    with pytest.raises(ParameterError, match="L2 - I"):
        tool.resolve({"L2": [1.0, 2.0]})
    with pytest.raises(DeclarationError, match="outside the performance set"):
        tool.resolve({"q0": [0.3, 0.0]})
    with pytest.raises(DeclarationError, match="full row rank"):
        tool.resolve({"gbar": [10.0, 10.0, 1.0, 1.0]})
    with pytest.raises(DeclarationError, match="safety_violations"):
        tool.resolve({"buffer": 0.09})                 # e1(0) = (0.073, 0.1): outside C already
    with pytest.raises(ParameterError, match="did you mean"):
        tool.resolve({"tool_lenght0": 0.3})


# ------------------------------------------------------------------ runtime contract
def test_python_step_contract(tool):
    values = tool.resolve()
    rt = tool.controller.python_runtime(values)
    meas = np.array([2.373, 0.1, 0, 0, 0, -9.0])
    ref = np.array([2.3, 0.0, 0.0, 0.1, -0.05, 0.0])
    assert rt.step(meas, ref)[0] == status.NOT_INITIALISED
    assert rt.init() == status.OK
    code, first = rt.step(meas, ref)
    assert code == status.OK and np.all(np.isfinite(first))
    snap = {k: np.copy(v) for k, v in vars(rt.state).items()}
    for bad_meas, bad_ref, want in ((np.r_[np.nan, meas[1:]], ref, status.NONFINITE_INPUT),
                                    (meas, np.r_[ref[:2], np.inf, ref[3:]], status.NONFINITE_INPUT),
                                    (np.r_[2.7, meas[1:]], ref, status.OUTSIDE_SET)):
        code, cmd = rt.step(bad_meas, bad_ref)
        assert code == want and np.array_equal(cmd, first)
        for k, v in vars(rt.state).items():
            assert np.array_equal(np.asarray(v), snap[k]), k


DRIVER = r"""
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "{m}_controller.h"
static {m}_params_t P;
static {m}_state_t S, S0;
int main(void) {{
    double meas[{M}_NMEAS] = {{ 2.373, 0.1, 0, 0, 0, -9.0 }}, ref[{M}_NREF] = {{ 2.3, 0.0, 0.0, 0.1, -0.05, 0.0 }};
    double cmd[{M}_NU], first[{M}_NU];
    int st;
{assign}
    P.control_period = 1e-3;
    printf("not_init %d\n", {m}_step(&P, &S, meas, ref, cmd));
    P.L2[0] = 1.0;
    printf("bad_params %d\n", {m}_init(&P, &S));
    P.L2[0] = 2.0;
    printf("init %d\n", {m}_init(&P, &S));
    st = {m}_step(&P, &S, meas, ref, cmd);
    memcpy(first, cmd, sizeof(cmd));
    printf("ok %d %d\n", st, isfinite(cmd[0]) && isfinite(cmd[1]));
    memcpy(&S0, &S, sizeof(S));
    meas[0] = NAN;
    st = {m}_step(&P, &S, meas, ref, cmd);
    printf("nan %d %d %d\n", st, !memcmp(cmd, first, sizeof(cmd)), !memcmp(&S0, &S, sizeof(S)));
    meas[0] = 2.7; /* e1 = 0.4 > eps_hi = 0.3 */
    st = {m}_step(&P, &S, meas, ref, cmd);
    printf("outside %d %d %d\n", st, !memcmp(cmd, first, sizeof(cmd)), !memcmp(&S0, &S, sizeof(S)));
    return 0;
}}
"""


def test_c_step_contract(tool, tmp_path):
    from cdriver import controller_assignments, run_driver

    src = DRIVER.format(m=tool.name, M=tool.name.upper(), assign=controller_assignments(tool, tool.resolve()))
    out = run_driver(tool, src, tmp_path)
    assert out["not_init"] == [status.NOT_INITIALISED]
    assert out["bad_params"] == [status.BAD_PARAMS]
    assert out["init"] == [status.OK]
    assert out["ok"] == [status.OK, 1]
    assert out["nan"] == [status.NONFINITE_INPUT, 1, 1]
    assert out["outside"] == [status.OUTSIDE_SET, 1, 1]


# ------------------------------------------------------------------ noise, fine monitors
def test_noise_generator_is_seeded_and_standard_normal():
    a, b = NormalNoise(7).draw(20000), NormalNoise(7).draw(20000)
    assert a == b and NormalNoise(8).draw(3) != a[:3]
    assert abs(np.mean(a)) < 0.03 and abs(np.std(a) - 1.0) < 0.02
    assert np.all(np.isfinite(a))


def test_noisy_run_and_fine_monitor_agree_between_c_and_python(tool):
    """Seeded noise is bit-identical in C and Python; the fine safety monitor counts sub-steps outside C
    (here a tight buffer at 200 Hz with 5 sub-steps: violations happen between samples too)."""
    from safegen import check

    values = tool.resolve({"duration": 2.0, "log_every": 1, "noise_std": 1e-4, "seed": 5,
                           "control_period": 0.005, "substeps": 5, "buffer": 0.13})
    lc, rc, rp = check.check_loop(tool, values, floor=False)
    assert rc.status == rp.status == "ok"
    assert lc.ok, [w for w in lc.worst if w[1] > w[2]]
    mc, mp = rc.monitors["safety_violations"], rp.monitors["safety_violations"]
    assert mc["fine_violations"] == mp["fine_violations"] > mc["violations"] > 0
    # the noise reached the controller: the same run without noise commands differently
    from safegen.simulate import run_python

    clean = run_python(tool, {**values, "noise_std": np.array([0.0])})
    assert np.max(np.abs(clean.block("du", 2) - rp.block("du", 2))) > 1e-4


def test_synchronised_u0_makes_the_differentiated_pair_exact():
    """tde.synchronise: for x'' = f + g u with constant f, g under the zero-order hold, the filtered
    backward-difference acceleration equals f + g u_0 with the synchronised u_0 -- exactly, for any filter
    coefficient (module doc of methods/tde.py); the printed pairing u_0 = u_(k-1) does not."""
    from safegen.methods import tde
    rng = np.random.default_rng(3)
    h, f, g = 1e-3, np.array([-9.81, 2.0]), np.array([[2.0, 0.3], [-0.4, 1.5]])
    for c in (0.0, tde.filter_coefficient(h, 0.005), tde.filter_coefficient(h, 0.02)):
        u_init = -np.linalg.solve(g, f)                      # at rest before t0: f + g u_init = 0
        p, v = np.zeros(2), np.zeros(2)
        p_prev, vel, acc = p.copy(), np.zeros(2), np.zeros(2)
        u_last, u_prev2, y1, y2 = u_init.copy(), u_init.copy(), u_init.copy(), u_init.copy()
        worst_sync, worst_printed = 0.0, 0.0
        for k in range(400):
            vel, acc = tde.differentiate(p, p_prev, vel, acc, h, c, k == 0)
            y1, y2 = tde.synchronise(u_last, u_prev2, y1, y2, c)
            if k > 0:
                worst_sync = max(worst_sync, np.abs(acc - (f + g @ y2)).max())
                worst_printed = max(worst_printed, np.abs(acc - (f + g @ u_last)).max())
            u = u_init + rng.normal(size=2)                   # any command sequence
            a = f + g @ u                                     # exact ZOH step of the double integrator
            p_prev, p, v = p.copy(), p + h * v + 0.5 * h * h * a, v + h * a
            u_prev2, u_last = u_last, u
        assert worst_sync < 1e-6, (c, worst_sync)
        assert worst_printed > 0.1, (c, worst_printed)
