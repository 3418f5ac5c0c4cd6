"""Chapter 4 symbolic and numeric layer: HO-CBF rows, alpha LP (4.14), safety QP, braking, reach-avoid.

Level (a): Lie-derivative rows against hand-derived rows for the double integrator (4.1) and against
finite differences along simulated trajectories of a nonlinear plant; the alpha LP against a grid;
the qrqp solution against an independent KKT enumeration.  Degenerate cases: infeasible QP ->
BRAKING with the braking command and no NaN (Python and generated C); initial state inside the
obstacle -> DeclarationError.
"""
import itertools
import subprocess

import casadi as ca
import numpy as np
import pytest
from cdriver import compile_driver, controller_assignments

import safegen.models as catalogue
from safegen import qp as sqp, status
from safegen.errors import DeclarationError
from safegen.symbolic import cbf


@pytest.fixture(scope="module")
def ra():
    return catalogue.load("cbf_reach_avoid")


def _di():
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 2)
    return x, u, ca.vertcat(x[2], x[3], u[0], u[1])


def test_hocbf_rows_double_integrator_match_hand_derivation(rng):
    """(4.1) with h = |p - c|^2 - r^2: Lfh = 2(p-c)'v, LgLfh = 2(p-c)', Lf2h = 2|v|^2, R = 6 v'u."""
    x, u, xdot = _di()
    c, r = ca.SX.sym("c", 2), ca.SX.sym("r")
    t = cbf.hocbf_terms(xdot, x, u, ca.sumsqr(x[:2] - c) - r ** 2, [c, r])
    fn = ca.Function("t", [x, c, r], [t.h, t.Lfh, t.LgLfh, t.Lf2h, t.Ra, t.Rb])
    for _ in range(50):
        xv, cv, rv = rng.uniform(-2, 2, 4), rng.uniform(-2, 2, 2), rng.uniform(0.1, 2)
        h, Lfh, LgLfh, Lf2h, Ra, Rb = (np.asarray(o, float).reshape(-1) for o in fn(xv, cv, rv))
        p, v = xv[:2], xv[2:]
        np.testing.assert_allclose(h, (p - cv) @ (p - cv) - rv ** 2, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(Lfh, 2 * (p - cv) @ v, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(LgLfh, 2 * (p - cv), rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(Lf2h, 2 * v @ v, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(Ra, 6 * v, rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(Rb, 0.0, atol=1e-14)


def _rk4(f, x, u, h):
    k1 = f(x, u); k2 = f(x + h / 2 * k1, u); k3 = f(x + h / 2 * k2, u); k4 = f(x + h * k3, u)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def test_hocbf_rows_nonlinear_plant_finite_differences(rng):
    """A nonlinear control-affine plant (state-dependent drift and input gain), a non-quadratic h:
    h', h'' and phi' along simulated trajectories with u held match Lfh, phi - alpha terms and phi_dot."""
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 2)
    p, v = x[:2], x[2:]
    xdot = ca.vertcat(v, -0.3 * ca.sin(p[0]) * v - 0.1 * v * ca.norm_2(v) + (1 + 0.2 * ca.cos(p[1])) * u)
    h = ca.exp(0.3 * p[0]) + p[1] ** 2 * p[0] - 1.0
    t = cbf.hocbf_terms(xdot, x, u, h)
    al = ca.SX.sym("al", 2)
    fn = ca.Function("t", [x, u, al], [t.h, t.Lfh, t.phi(u, al), t.phi_dot(u, al)])
    fx = ca.Function("f", [x, u], [xdot])
    f = lambda xx, uu: np.asarray(fx(xx, uu), float).reshape(-1)  # noqa: E731
    for _ in range(10):
        x0, u0, a0 = rng.uniform(-1, 1, 4), rng.uniform(-1, 1, 2), rng.uniform(0.5, 3, 2)
        dt = 1e-4
        xs = [x0]
        for _ in range(4):
            xs.append(_rk4(f, xs[-1], u0, dt))
        hv = [float(fn(xx, u0, a0)[0]) for xx in xs]
        ph = [float(fn(xx, u0, a0)[2]) for xx in xs]
        h0, Lfh0, phi0, phid0 = (float(o) for o in fn(x0, u0, a0))
        dh = (-25 * hv[0] + 48 * hv[1] - 36 * hv[2] + 16 * hv[3] - 3 * hv[4]) / (12 * dt)
        ddh = (35 * hv[0] - 104 * hv[1] + 114 * hv[2] - 56 * hv[3] + 11 * hv[4]) / (12 * dt ** 2)
        dphi = (-25 * ph[0] + 48 * ph[1] - 36 * ph[2] + 16 * ph[3] - 3 * ph[4]) / (12 * dt)
        assert abs(dh - Lfh0) < 1e-8 * max(1, abs(Lfh0))
        assert abs((ddh + a0[0] * dh + a0[1] * h0) - phi0) < 1e-4 * max(1, abs(phi0))
        assert abs(dphi - phid0) < 1e-6 * max(1, abs(phid0))


def test_relative_degree_and_affinity_are_checked():
    x, u, xdot = _di()
    with pytest.raises(DeclarationError, match="relative degree 1"):
        cbf.hocbf_terms(xdot, x, u, x[2] + x[0])
    with pytest.raises(DeclarationError, match="control-affine"):
        cbf.hocbf_terms(ca.vertcat(x[2], x[3], u[0] ** 3, u[1]), x, u, x[0] ** 2)
    with pytest.raises(DeclarationError, match="above 2"):
        cbf.hocbf_terms(xdot, x, u, ca.SX(1.0) + 0 * x[0])


@pytest.mark.parametrize("guard", [False, True])
def test_alpha_lp_exact_against_grid(rng, guard):
    """(4.14) by boundary candidates: feasible, and no grid point is better (and the grid comes close)."""
    amin, abar = 0.01, 7.0
    n_checked = 0
    for _ in range(300):
        h = float(rng.uniform(1e-3, 2.0))
        Lfh = float(rng.uniform(-3, 3))
        a = sqp.alpha_lp(h, Lfh, amin, abar, guard)
        g = sqp.alpha_lp_grid(h, Lfh, amin, abar, guard, n=301)
        if g is None:
            assert a is None
            continue
        assert a is not None
        a1, a2 = a
        tol = 1e-9 * abar
        assert amin - tol <= a1 <= abar + tol and amin - tol <= a2 <= abar + tol
        assert a1 * a1 >= 4 * a2 - 1e-9
        if guard:
            lmax = 0.5 * (a1 + np.sqrt(max(a1 * a1 - 4 * a2, 0.0)))
            assert Lfh + lmax * h >= -1e-9
        J = a1 * Lfh + a2 * h
        assert J >= g[0] - 1e-9 * (abs(g[0]) + 1)            # exact beats every grid point
        step = (abar - amin) / 300
        assert J - g[0] <= 2 * step * (abs(Lfh) + abs(h)) * 4 + 1e-9   # and the grid approaches it
        n_checked += 1
    assert n_checked > 200


def test_alpha_lp_without_guard_lets_alpha_vanish():
    """Approaching fast (Lfh << 0): (4.14) as printed picks alpha at its lower bound (no braking left)."""
    a = sqp.alpha_lp(0.5, -1.5, 0.01, 7.0, guard=False)
    assert a[0] < 0.5 and a[1] <= 0.01 + 1e-12
    g = sqp.alpha_lp(0.5, -1.5, 0.01, 7.0, guard=True)     # rho = 3: l_max >= 3 is kept
    lmax = 0.5 * (g[0] + np.sqrt(g[0] ** 2 - 4 * g[1]))
    assert lmax >= 3.0 - 1e-9
    assert sqp.alpha_lp(0.5, -5.0, 0.01, 7.0, guard=True) is None   # rho = 10 > alpha_bar: no safe alpha


def _kkt_enumeration(H, gv, A, lb, lbx, ubx):
    """Independent reference: enumerate active sets of min 1/2 z'Hz + g'z, A z >= lb, lbx <= z <= ubx."""
    nz = H.shape[0]
    G = np.vstack([A, np.eye(nz), -np.eye(nz)])
    hv = np.concatenate([lb, lbx, -ubx])
    best = None
    for k in range(0, nz + 1):
        for act in itertools.combinations(range(G.shape[0]), k):
            Ga = G[list(act)]
            K = np.block([[H, -Ga.T], [Ga, np.zeros((k, k))]])
            try:
                sol = np.linalg.solve(K, np.concatenate([-gv, hv[list(act)]]))
            except np.linalg.LinAlgError:
                continue
            z, lam = sol[:nz], sol[nz:]
            if np.all(G @ z >= hv - 1e-9) and np.all(lam >= -1e-9):
                f = 0.5 * z @ H @ z + gv @ z
                if best is None or f < best[0] - 1e-12:
                    best = (f, z)
    return best


def test_qrqp_matches_kkt_enumeration(rng):
    """Converged qrqp solutions equal the enumerated KKT solution; non-converged ones are flagged.

    qrqp cycles to max_iter on a few percent of random 2-variable problems (measured 8 of 300 with
    this seed); the layer then reports the flag and the controller brakes (never a silent pass-through).
    """
    fn = sqp.SafetyQP(2, 2).function("qp")
    failed = 0
    for _ in range(300):
        M = rng.uniform(-1, 1, (2, 2))
        H = M @ M.T + 0.1 * np.eye(2)
        gv = rng.uniform(-2, 2, 2)
        A = rng.uniform(-1, 1, (2, 2))
        lbx, ubx = -rng.uniform(0.2, 1, 2), rng.uniform(0.2, 1, 2)
        lb = A @ (lbx + (ubx - lbx) * rng.uniform(0, 1, 2)) - rng.uniform(0, 0.5, 2)
        An, lbn, ok = sqp.normalise_rows(A, lb)
        assert ok
        z, flag = sqp.solve(fn, H, gv, An, lbn, np.full(2, np.inf), lbx, ubx)
        ref = _kkt_enumeration(H, gv, A, lb, lbx, ubx)
        assert ref is not None
        if flag != 0:
            failed += 1
            continue
        np.testing.assert_allclose(z, ref[1], atol=1e-8)
        assert sqp.max_violation(An, lbn, np.full(2, np.inf), lbx, ubx, z) <= 1e-9
    assert failed <= 15, failed


def test_infeasible_qp_brakes_in_python(ra):
    """Moving at 1 m/s straight into the obstacle 5 mm away with |u| <= 0.3: no input keeps (4.3)."""
    values = ra.resolve({"alpha_mode": 0, "alpha": [4.0, 1.0]})
    rt = ra.controller.python_runtime(values)
    assert rt.init() == status.OK
    meas = np.array([-0.005, 1.0, 1.0, 0.0])     # left of the circle (1,1) r=1, heading right
    code, u = rt.step(meas, np.array([2.0, 1.5, 0.0, 0.0]))
    assert code == status.BRAKING and status.advisory(code)
    np.testing.assert_array_equal(u, sqp.braking_command(meas[2:], values["u_max"], 0.1))
    assert np.all(np.isfinite(u)) and u[0] == -0.3 and u[1] == 0.0
    assert rt.state.braking == 1 and rt.state.braking_count == 1 and rt.state.qp_flag in (1, 2)
    # a feasible state afterwards: a regular step again
    code, u = rt.step(np.array([-0.2, 0.1, 0.0, 0.0]), np.array([2.0, 1.5, 0.0, 0.0]))
    assert code == status.OK and rt.state.braking == 0 and rt.state.braking_count == 1


def test_constant_row_handling():
    A, lb, ok = sqp.normalise_rows(np.array([[0.0, 0.0], [3.0, 4.0]]), np.array([-1.0, 5.0]))
    assert ok and lb[0] == -np.inf and np.allclose(A[1], [0.6, 0.8]) and lb[1] == 1.0
    _, _, ok = sqp.normalise_rows(np.array([[0.0, 0.0]]), np.array([1e-3]))
    assert not ok


def test_initial_state_inside_obstacle_is_refused(ra):
    with pytest.raises(DeclarationError, match="inside the obstacle"):
        ra.resolve({"p0": [1.2, 1.1]})


DRIVER = r"""
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "cbf_reach_avoid_controller.h"
static cbf_reach_avoid_params_t P;
static cbf_reach_avoid_state_t S, S0;
int main(void) {
    double ok_meas[4] = {-0.2, 0.1, 0.0, 0.0}, bad[4] = {-0.005, 1.0, 1.0, 0.0}, ref[4] = {2.0, 1.5, 0.0, 0.0};
    double cmd[2], first[2];
    int st;
%(assign)s
    P.control_period = 0.1;
    printf("not_init %%d\n", cbf_reach_avoid_step(&P, &S, ok_meas, ref, cmd));
    printf("init %%d\n", cbf_reach_avoid_init(&P, &S));
    st = cbf_reach_avoid_step(&P, &S, ok_meas, ref, cmd);
    memcpy(first, cmd, sizeof(cmd));
    printf("ok %%d %%d\n", st, isfinite(cmd[0]) && isfinite(cmd[1]));
    memcpy(&S0, &S, sizeof(S));
    ok_meas[2] = NAN;
    st = cbf_reach_avoid_step(&P, &S, ok_meas, ref, cmd);
    printf("nan %%d held %%d unchanged %%d\n", st, !memcmp(cmd, first, sizeof(cmd)), !memcmp(&S0, &S, sizeof(S)));
    st = cbf_reach_avoid_step(&P, &S, bad, ref, cmd);
    printf("brake %%d %%.17g %%.17g %%d %%ld\n", st, cmd[0], cmd[1], S.qp_flag, S.braking_count);
    return 0;
}
"""


def test_generated_c_brakes_on_infeasible_qp(ra, tmp_path):
    values = ra.resolve({"alpha_mode": 0, "alpha": [4.0, 1.0]})
    exe = compile_driver(ra, DRIVER % {"assign": controller_assignments(ra, values)}, tmp_path / "gen")
    out = {ln.split()[0]: ln.split()[1:] for ln in subprocess.run([str(exe)], capture_output=True, text=True,
                                                                    check=True).stdout.splitlines()}
    assert out["not_init"] == [str(status.NOT_INITIALISED)]
    assert out["init"] == [str(status.OK)]
    assert out["ok"] == [str(status.OK), "1"]
    assert out["nan"] == [str(status.NONFINITE_INPUT), "held", "1", "unchanged", "1"]
    st, u0, u1, flag, count = out["brake"]
    assert int(st) == status.BRAKING and float(u0) == -0.3 and float(u1) == 0.0
    assert int(flag) in (1, 2) and int(count) == 1


def test_nominal_trajectory_is_the_sampled_nominal_loop():
    """Fig. 4.5's nominal trajectory (one accumulated CasADi call) equals the nominal loop stepped sample by
    sample: u = u_nom(x_k, ref(t_k)) held, ``substeps`` RK4 steps of the plant with its parameters."""
    from safegen.plants.generated import GeneratedPlant, rk4_step

    m = catalogue.load("cbf_reach_avoid")
    v = m.resolve({"u_dist": [0.01, -0.02]})
    c = m.controller
    steps, h, nsub = 60, float(v["control_period"][0]), int(v["substeps"][0])
    got = c.nominal_trajectory(m, v, steps)
    f_nom = c.nominal_function("nd_")
    nargs = [np.asarray(v[p.name], float) for p, _ in c.nominal_params]
    plant = GeneratedPlant(m, v)
    x = m.initial_state(v).astype(float)
    for k in range(steps):
        assert np.allclose(got[k], x[:2], rtol=0, atol=1e-13), k
        u = np.asarray(f_nom(x, m.reference_at(v, k * h), *nargs), float).reshape(-1)
        for _ in range(nsub):
            x = rk4_step(plant.deriv, x, u, plant.p(), h / nsub)
