"""Chapter 3, quadrotor: dynamics (A.4) against Newton-Euler, the decoupling (A.8)-(A.10) against (A.5),
the corridor planner's guarantees, declarations."""
import casadi as ca
import numpy as np
import pytest

import safegen.models as catalogue
from safegen import planning
from safegen.errors import DeclarationError
from safegen.rigidbody import quadrotor
from safegen.rigidbody.robots import rigid_body


@pytest.fixture(scope="module")
def quad():
    return catalogue.load("issblf_quadrotor")


def test_hector_mass_and_inertia_come_from_the_urdf():
    m, com, inertia = rigid_body("hector")
    assert m == pytest.approx(1.477) and np.allclose(com, 0)
    np.testing.assert_allclose(np.diag(inertia), [0.01152, 0.01152, 0.0218])


def test_euler_lagrange_rotation_equals_newton_euler(rng):
    """J(eta) eta'' + C eta' = W^T tau  <=>  I w' + w x I w = tau with w = W eta' (an independent formula)."""
    m, _, inertia = rigid_body("hector")
    x, u, xdot = quadrotor.dynamics(m, inertia)
    f = ca.Function("f", [x, u], [xdot])
    eta_s, etad_s = ca.SX.sym("e", 3), ca.SX.sym("ed", 3)
    W = quadrotor.euler_rate_matrix(eta_s)
    Wdot = ca.reshape(ca.jtimes(ca.vec(W), eta_s, etad_s), 3, 3)
    Wf = ca.Function("W", [eta_s, etad_s], [W, Wdot])
    for _ in range(50):
        xv = np.concatenate([rng.normal(size=3), rng.uniform(-0.6, 0.6, 3), rng.normal(size=3), rng.normal(size=3)])
        uv = rng.normal(size=4) + np.array([15.0, 0, 0, 0])
        xd = np.asarray(f(xv, uv)).ravel()
        Wv, Wd = (np.asarray(a) for a in Wf(xv[3:6], xv[9:12]))
        w = Wv @ xv[9:12]
        wdot = Wv @ xd[9:12] + Wd @ xv[9:12]
        np.testing.assert_allclose(inertia @ wdot + np.cross(w, inertia @ w), uv[1:], rtol=1e-10, atol=1e-10)
        # translation (A.5) as printed
        ph, th, ps = xv[3:6]
        T = uv[0]
        printed = np.array([T * (np.cos(ps) * np.sin(th) * np.cos(ph) + np.sin(ps) * np.sin(ph)),
                            T * (np.sin(ps) * np.sin(th) * np.cos(ph) - np.cos(ps) * np.sin(ph)),
                            T * np.cos(th) * np.cos(ph)]) / m - np.array([0, 0, 9.81])
        np.testing.assert_allclose(xd[6:9], printed, rtol=1e-12, atol=1e-12)


def test_decoupling_a8_a10_inverts_a5(quad, rng):
    """T R(phi_d, theta_d, psi) e3 = U for the thrust and angles of (A.8)-(A.10) (u3 > 0)."""
    ctrl = quad.controller
    ex = ctrl.law_expressions()
    S = ex["sym"]
    f = ca.Function("d", [S[n] for n in ctrl.INPUTS], [ex["U"], ex["T"], ex["eta_des"]])
    values = quad.resolve()
    realised = ctrl.kernels("t_")[2]
    for _ in range(50):
        args = {n: rng.normal(size=S[n].numel()) * 0.1 for n in ctrl.INPUTS}
        args["zeta"] = args["ref"][:3] = rng.normal(size=3)
        args["eta"][2] = rng.uniform(-np.pi, np.pi)
        args["eps_lo"], args["eps_hi"] = values["eps_lo"], values["eps_hi"]
        args["L1"], args["L2"] = values["L1"], values["L2"]
        args["gpinv"], args["gpinv_att"] = np.eye(3) / 6.5, np.eye(3)
        args["U0"] = np.asarray(realised(args["eta"], rng.uniform(5, 20)), float).ravel()   # (A.5)
        U, T, eta_d = (np.asarray(o).ravel() for o in f(*[args[n] for n in ctrl.INPUTS]))
        assert U[2] > 0
        R = np.asarray(ca.Function("R", [S["eta"]], [quadrotor.rotation_zyx(S["eta"])])(
            [eta_d[0], eta_d[1], args["eta"][2]]))
        np.testing.assert_allclose(T[0] * R[:, 2], U, rtol=1e-12, atol=1e-12)


def test_planner_corridor_clearance_and_smoothness():
    field = planning.obstacle_field(3, 10, (3, 17), (-4, 4), (0.3, 0.8), [np.zeros(3), np.array([19, 0, 6.0])], 1.5)
    inflate = 0.45
    wps, seg, clear = planning.plan(np.array([1.0, 0, 5]), np.array([19.0, 0, 6]), field, inflate,
                                    ((0, 20), (-6, 6)), 12, speed=1.0, accel=1.0, hover=5.0)
    assert clear >= inflate
    for a, b in zip(wps[:-1], wps[1:]):       # an independent dense check of every segment
        for s in np.linspace(0, 1, 200):
            p = a[:2] + s * (b[:2] - a[:2])
            assert np.min(np.hypot(*(field.centres - p).T) - field.radii) >= inflate - 1e-9
    t = ca.SX.sym("t")
    wp_s, seg_s = ca.SX.sym("w", 36), ca.SX.sym("s", 11)
    pd = planning.reference_expression(t, wp_s, seg_s, 12)
    v = ca.jacobian(pd, t)
    a = ca.jacobian(v, t)
    f = ca.Function("p", [t, wp_s, seg_s], [pd, v, a])
    wv = wps.T.reshape(-1, order="F")
    ts = np.linspace(0, seg.sum(), 20001)
    P, V, A = (np.array([np.asarray(o).ravel() for o in outs]) for outs in zip(*[f(ti, wv, seg) for ti in ts]))
    assert np.linalg.norm(P[0] - [1, 0, 5]) < 1e-12 and np.linalg.norm(P[-1] - [19, 0, 6]) < 1e-12
    dt = ts[1] - ts[0]
    assert np.max(np.abs(np.diff(P, axis=0))) < 1.01 * dt * np.max(np.abs(V)) + 1e-12     # no jumps
    assert np.max(np.abs(np.diff(V, axis=0))) < 1.01 * dt * np.max(np.abs(A)) + 1e-9
    assert np.max(np.linalg.norm(V, axis=1)) <= 1.0 + 1e-6                                  # speed limit
    assert np.max(np.linalg.norm(A, axis=1)) <= 1.0 + 1e-3                                  # accel limit


def test_environment_is_derived_from_the_seed_unless_overridden(quad):
    a, b = quad.resolve({"seed": 2}), quad.resolve({"seed": 3})
    assert not np.allclose(a["obstacle_centres"], b["obstacle_centres"])
    c = quad.resolve({"seed": 3, "duration": 5.0})
    assert c["duration"][0] == 5.0 and np.allclose(c["waypoints"], b["waypoints"])


def test_start_inside_a_column_is_refused(quad):
    values = quad.resolve({"seed": 2})
    c = values["obstacle_centres"][:2]
    obstacles = {"obstacle_centres": values["obstacle_centres"].tolist(), "obstacle_radii": values["obstacle_radii"].tolist()}
    with pytest.raises(DeclarationError, match="inside an inflated obstacle"):
        quad.resolve({**obstacles, "p0": [float(c[0]), float(c[1]), 5.0]})
    # with the plan given too, the declaration checks still refuse it (initial error and clearance)
    plan = {k: values[k].tolist() for k in ("waypoints", "segment_time")}
    with pytest.raises(DeclarationError):
        quad.resolve({**obstacles, **plan, "duration": 5.0, "p0": [float(c[0]), float(c[1]), 5.0]})
