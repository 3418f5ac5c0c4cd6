"""The 3-DoF LSR arm (Appendix A.1): derived dynamics vs the printed model (A.1), (A.3) and the
printed regressors Y1, Y2, X of Sec. 2.6.

Findings about the print (each pinned by a test below):

1. (A.1) lists m11, m12, m13, m22, m33 but not m23.  The mathematics (and rows 2-3 of the
   printed Y1 in Sec. 2.6) give m23 = p8 + p9 c3.
2. The printed Coriolis vector N = C qd is the true one only on the *physical* parameter set,
   where p2 = 2 p6, p3 = 2 p7, p4 = 2 p9 = p10 (always true for a rigid arm, see
   codegen/rigidbody/lsr_3dof.py).  With p1..p10 independent -- as theta* in R^11 of Sec. 2.6
   treats them -- the Coriolis vector of the printed M is unique (Mdot qd - dT/dq) and differs:
   e.g. N1 has -2 p6 s23 qd2 qd3 where the print has -p2 s23 qd2 qd3.  We follow the
   mathematics: C is the Christoffel matrix of the grouped M (Mdot - 2C skew for every p).
3. Consequently the printed Y2 and X (which are exactly d/dtheta of -Mdot qd + N_printed + f qd
   and of M ad + N_printed + f qd - 1/2 Mdot (qd - a): the print is internally consistent)
   differ from the derived ones by the matrix D below, with D theta = 0 on the physical set.
   The printed Y1 agrees with the derived one exactly.
(The 2-DoF example of Sec. 2.5 also has typos -- "s2 = cos q2", "alpha_dot_1 + alpha_2" in X --
 outside this file's scope.)
"""
from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from safegen.errors import DeclarationError
from safegen.rigidbody import lsr_3dof as lsr
from safegen.rigidbody.base_params import base_parameters
from safegen.rigidbody.robots import load_robot
from safegen.rigidbody.symbolic import SymbolicTree, true_parameters

RTOL = 1e-10
PAYLOADS = (0.0, 0.5, 2.0)


def close(a, b, rtol=RTOL):
    a, b = np.asarray(a, float), np.asarray(b, float).reshape(np.shape(a))
    return np.abs(a - b).max() <= rtol * max(np.abs(b).max(), 1e-9)


@pytest.fixture(scope="module")
def grouped():
    mm = lsr.lsr_3dof_model()
    a, ad, qdd = ca.SX.sym("a", 3), ca.SX.sym("ad", 3), ca.SX.sym("qdd", 3)
    fn = ca.Function(
        "lsr",
        [mm.q, mm.qd, qdd, a, ad, mm.theta],
        [mm.M, mm.C @ mm.qd, mm.Y1(), mm.Y2(), mm.X(a, ad), mm.inverse_dynamics(qdd), mm.Mdot(), mm.C],
    )
    return mm, fn


def evaluate(fn, q, qd, qdd=None, a=None, ad=None, theta=None):
    z = np.zeros(3)
    theta = np.zeros(11) if theta is None else theta
    out = fn(q, qd, z if qdd is None else qdd, z if a is None else a, z if ad is None else ad, theta)
    return dict(zip(("M", "N", "Y1", "Y2", "X", "tau", "Mdot", "C"), (np.array(x) for x in out)))


def random_states(seed, count=5):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        yield tuple(rng.uniform(-np.pi, np.pi, 3) if k == 0 else rng.normal(size=3) for k in range(5)) + (rng,)


def random_physical_model(rng, payload=0.0):
    """The URDF with random on-axis link masses / COMs / inertias (any real arm of this shape)."""
    model = pin.Model(lsr.load_lsr_3dof())
    for i in range(1, 4):
        m, cx = rng.uniform(0.2, 3.0), rng.uniform(0.0, 0.3)
        model.inertias[i] = pin.Inertia(m, np.array([cx, 0.0, 0.0]), np.diag(rng.uniform(1e-4, 2e-2, 3)))
    return lsr.with_payload(model, payload)


# ---------------------------------------------------------------------- printed forms
def printed_M(q, p):
    """(A.1) as printed, plus m23 = p8 + p9 c3 (not printed; finding 1)."""
    p1, p2, p3, p4, p5, p6, p7, p8, p9, p10 = p[:10]
    c2, c3, c23 = np.cos(q[1]), np.cos(q[2]), np.cos(q[1] + q[2])
    m11 = p1 + p2 * c23 + p3 * c2 + p4 * c3
    m12 = p5 + p6 * c23 + p7 * c2 + p4 * c3
    m13 = p8 + p6 * c23 + p9 * c3
    m22 = p5 + p10 * c3
    m23 = p8 + p9 * c3
    m33 = p8
    return np.array([[m11, m12, m13], [m12, m22, m23], [m13, m23, m33]])


def printed_N(q, qd, p):
    """N1..N3 of Appendix A.1 exactly as printed."""
    p1, p2, p3, p4, p5, p6, p7, p8, p9, p10 = p[:10]
    s2, s3, s23 = np.sin(q[1]), np.sin(q[2]), np.sin(q[1] + q[2])
    d1, d2, d3 = qd
    N1 = (-p2 * (s23 * d1 * d3 + s23 * d2 * d3 + s23 * d1 * d2) - p3 * s2 * d1 * d2
          - p4 * (s3 * d1 * d3 + s3 * d2 * d3) - p6 * (s23 * d2**2 + s23 * d3**2) - p7 * s2 * d2**2 - p9 * s3 * d3**2)
    N2 = p7 * s2 * d1**2 + p6 * s23 * d1**2 - p9 * s3 * d3**2 - p4 * s3 * d1 * d3 - p4 * s3 * d2 * d3
    N3 = p9 * (s3 * d1**2 + s3 * d2**2) + p6 * s23 * d1**2 + p4 * s3 * d1 * d2
    return np.array([N1, N2, N3])  # fmt: skip


def printed_Y1(q, qd):
    c2, c3, c23 = np.cos(q[1]), np.cos(q[2]), np.cos(q[1] + q[2])
    d1, d2, d3 = qd
    return np.array([
        [d1, c23 * d1, c2 * d1, c3 * d1 + c3 * d2, d2, c23 * d2 + c23 * d3, c2 * d2, d3, c3 * d3, 0, 0],
        [0, 0, 0, c3 * d1, d1 + d2, c23 * d1, c2 * d1, d3, c3 * d3, c3 * d2, 0],
        [0, 0, 0, 0, 0, c23 * d1, 0, d1 + d2 + d3, c3 * d1 + c3 * d2, 0, 0],
    ])  # fmt: skip


def printed_Y2(q, qd):
    s2, s3, s23 = np.sin(q[1]), np.sin(q[2]), np.sin(q[1] + q[2])
    d1, d2, d3 = qd
    return np.array([
        [0, s23 * (d2 + d3) * d1 - s23 * d1 * d2 - s23 * d1 * d3 - s23 * d2 * d3, 0, 0, 0,
         s23 * (d2 + d3) * d2 + s23 * (d2 + d3) * d3 - s23 * d2**2 - s23 * d3**2, 0, 0, 0, 0, d1],
        [0, 0, 0, -s3 * d2 * d3, 0, s23 * (d2 + d3) * d1 + s23 * d1**2, s2 * d1 * d2 + s2 * d1**2, 0, 0,
         s3 * d2 * d3, d2],
        [0, 0, 0, s3 * d1 * d2, 0, s23 * (d2 + d3) * d1 + s23 * d1**2, 0, 0,
         s3 * d1 * d3 + s3 * d2 * d3 + s3 * d2**2 + s3 * d1**2, 0, d3],
    ])  # fmt: skip


def printed_X(q, qd, a, ad):
    c2, c3, c23 = np.cos(q[1]), np.cos(q[2]), np.cos(q[1] + q[2])
    s2, s3, s23 = np.sin(q[1]), np.sin(q[2]), np.sin(q[1] + q[2])
    d1, d2, d3 = qd
    a1, a2, a3 = a
    b1, b2, b3 = ad
    X1 = [b1,
          c23 * b1 - s23 * d1 * d2 - s23 * d1 * d3 - s23 * d2 * d3 + 0.5 * s23 * (d2 + d3) * (d1 - a1),
          c2 * b1 - s2 * d1 * d2 + 0.5 * s2 * d2 * (d1 - a1),
          c3 * b2 + c3 * b1 - s3 * d1 * d3 - s3 * d2 * d3 + 0.5 * s3 * d3 * (d1 - a1) + 0.5 * s3 * d3 * (d2 - a2),
          b2,
          c23 * b2 + c23 * b3 - s23 * d2**2 - s23 * d3**2 + 0.5 * s23 * (d2 + d3) * (d2 - a2)
          + 0.5 * s23 * (d2 + d3) * (d3 - a3),
          c2 * b2 - s2 * d2**2 + 0.5 * s2 * d2 * (d2 - a2),
          b3,
          c3 * b3 - s3 * d3**2 + 0.5 * s3 * d3 * (d3 - a3),
          0, d1]
    X2 = [0, 0, 0,
          c3 * b1 - s3 * d1 * d3 - s3 * d2 * d3 + 0.5 * s3 * d3 * (d1 - a1),
          b1 + b2,
          c23 * b1 + s23 * d1**2 + 0.5 * s23 * (d2 + d3) * (d1 - a1),
          c2 * b1 + s2 * d1**2 + 0.5 * s2 * d2 * (d1 - a1),
          b3,
          c3 * b3 - s3 * d3**2 + 0.5 * s3 * d3 * (d3 - a3),
          c3 * b2 + 0.5 * s3 * d3 * (d2 - a2),
          d2]
    X3 = [0, 0, 0, s3 * d1 * d2, 0,
          s23 * d1**2 + c23 * b1 + 0.5 * s23 * (d2 + d3) * (d1 - a1),
          0,
          b1 + b2 + b3,
          c3 * b1 + c3 * b2 + s3 * d1**2 + s3 * d2**2 + 0.5 * s3 * d3 * (d1 - a1) + 0.5 * s3 * d3 * (d2 - a2),
          0, d3]
    return np.array([X1, X2, X3])  # fmt: skip


def print_minus_derived(q, qd):
    """D = Y2_printed - Y2_derived = X_printed - X_derived (finding 3); D theta = 0 iff the
    print's silent substitutions p2 = 2 p6, p3 = 2 p7, p4 = 2 p9 = p10 hold."""
    s2, s3, s23 = np.sin(q[1]), np.sin(q[2]), np.sin(q[1] + q[2])
    d1, d2, d3 = qd
    D = np.zeros((3, 11))
    D[0, [1, 5]] = [-d2 * d3 * s23, 2 * d2 * d3 * s23]
    D[1, [1, 2, 3, 5, 6, 9]] = [-d1**2 * s23 / 2, -d1**2 * s2 / 2, -d2 * d3 * s3, d1**2 * s23, d1**2 * s2, d2 * d3 * s3]
    D[2, [1, 3, 5, 8, 9]] = [-d1**2 * s23 / 2, -d1**2 * s3 / 2, d1**2 * s23, (d1**2 + d2**2) * s3, -d2**2 * s3 / 2]
    return D


# ---------------------------------------------------------------------------- the URDF
def test_urdf_geometry_friction_and_no_gravity():
    model = load_robot("lsr_3dof")
    assert model.nv == 3 and [model.names[i] for i in range(1, 4)] == ["joint1", "joint2", "joint3"]
    lengths = [model.jointPlacements[2].translation[0], model.jointPlacements[3].translation[0],
               model.frames[model.getFrameId("ee")].placement.translation[0]]  # fmt: skip
    assert np.allclose(lengths, lsr.LENGTHS, atol=0, rtol=1e-15)
    assert np.all(model.damping == model.damping[0]) and model.damping[0] > 0
    assert np.linalg.norm(model.gravity.linear) > 9  # gravity is on, yet it has no effect:
    data = model.createData()
    for q, *_ in random_states(1):
        assert np.abs(pin.computeGeneralizedGravity(model, data, q)).max() < 1e-14
    tree = SymbolicTree.from_model(model)
    G = tree.gravity_torque(ca.SX.sym("pi", 30))
    assert not ca.depends_on(G, tree.q), "G must vanish for vertical joint axes"


def test_forward_kinematics_is_A3():
    model = load_robot("lsr_3dof")
    data = model.createData()
    fid = model.getFrameId("ee")
    l1, l2, l3 = lsr.LENGTHS
    for q, *_ in random_states(2):
        pin.framesForwardKinematics(model, data, q)
        q1, q12, q123 = q[0], q[0] + q[1], q.sum()
        h = [l1 * np.cos(q1) + l2 * np.cos(q12) + l3 * np.cos(q123), l1 * np.sin(q1) + l2 * np.sin(q12) + l3 * np.sin(q123)]
        assert close(data.oMf[fid].translation, [*h, 0.0])


# --------------------------------------------------------------- grouped parameters p1..p10
@pytest.mark.parametrize("payload", PAYLOADS)
def test_derived_map_equals_closed_form(payload):
    rng = np.random.default_rng(3)
    for model in (lsr.load_lsr_3dof(), random_physical_model(rng)):
        pi = true_parameters(model, "none").reshape(3, 10)
        expected = lsr.grouped_parameters_closed_form(pi[:, 0], pi[:, 1], pi[:, 9], payload=payload)
        p = lsr.grouped_parameters(model, payload=payload)
        assert close(p[:10], expected) and p[10] == model.damping[0]
        # the physical relations behind finding 2
        assert close([p[1], p[2], p[3], p[9]], [2 * p[5], 2 * p[6], 2 * p[8], p[3]])


def test_grouped_parameters_of_the_shipped_urdf():
    p = lsr.grouped_parameters()
    assert p.shape == (11,) and np.all(p[:10] > 0)
    # pinned: the URDF's masses were chosen for the discrete-time stability of the printed gains
    # (see the URDF comment); a change here changes every blf_cl_3dof figure.
    assert np.round(p, 6).tolist() == [0.895239, 0.2652, 0.503999, 0.21216, 0.333439, 0.1326, 0.251999, 0.13892,
                                       0.10608, 0.21216, 2.0]
    heavier = lsr.grouped_parameters(payload=1.0)
    assert np.all(heavier[:10] > p[:10])


def test_off_axis_com_and_unequal_friction_are_rejected():
    model = pin.Model(lsr.load_lsr_3dof())
    model.inertias[3] = pin.Inertia(0.6, np.array([0.2, 0.02, 0.0]), np.eye(3) * 1e-3)
    with pytest.raises(DeclarationError, match="off the link axes"):
        lsr.grouped_parameters(model)
    model = pin.Model(lsr.load_lsr_3dof())
    model.damping = np.array([1.0, 2.0, 3.0])
    with pytest.raises(DeclarationError, match="f1 = f2 = f3"):
        lsr.grouped_parameters(model)
    assert lsr.grouped_parameters(model, f=1.5)[10] == 1.5
    with pytest.raises(DeclarationError, match="three revolute"):
        lsr.grouped_parameter_map(load_robot("asr_twodof"))


def test_grouped_mass_matrix_is_A1_and_m23(grouped):
    """Finding 1: for *independent* p the grouped M is the printed (A.1) plus m23 = p8 + p9 c3."""
    _, fn = grouped
    rng = np.random.default_rng(4)
    for q, qd, *_ in random_states(5):
        p = rng.normal(size=11)
        out = evaluate(fn, q, qd, theta=p)
        assert close(out["M"], printed_M(q, p))
        assert close(out["M"][1, 2], p[7] + p[8] * np.cos(q[2]))


@pytest.mark.parametrize("payload", PAYLOADS)
def test_grouped_model_reproduces_urdf_dynamics(grouped, payload):
    """M(p(theta)) qdd + C qd + f qd of the grouped model == Pinocchio on the URDF (+ payload)."""
    _, fn = grouped
    rng = np.random.default_rng(6)
    for model in (lsr.load_lsr_3dof(payload), random_physical_model(rng, payload)):
        data = model.createData()
        p = lsr.grouped_parameters(model)
        for q, qd, qdd, *_ in random_states(7):
            out = evaluate(fn, q, qd, qdd, theta=p)
            M = pin.crba(model, data, q)
            assert close(out["M"], np.triu(M) + np.triu(M, 1).T)
            assert close(out["C"], pin.computeCoriolisMatrix(model, data, q, qd))
            assert close(out["tau"].ravel(), pin.rnea(model, data, q, qd, qdd) + model.damping * qd)


def test_printed_N_is_correct_only_on_the_physical_set(grouped):
    """Finding 2: printed N == C qd for physical p, != for independent p, with the difference
    (derived - printed) = D theta and D from print_minus_derived."""
    _, fn = grouped
    rng = np.random.default_rng(8)
    for q, qd, *_ in random_states(9):
        physical = lsr.grouped_parameters(random_physical_model(rng, rng.uniform(0, 2)))
        assert close(evaluate(fn, q, qd, theta=physical)["N"].ravel(), printed_N(q, qd, physical))
        generic = rng.normal(size=11)
        derived = evaluate(fn, q, qd, theta=generic)["N"].ravel()
        assert not close(derived, printed_N(q, qd, generic), rtol=1e-3)
        assert close(printed_N(q, qd, generic) - derived, print_minus_derived(q, qd) @ generic)


def test_printed_regressors_of_section_2_6(grouped):
    """Y1 as printed == derived; Y2, X as printed == derived + D (finding 3), D theta = 0 on the
    physical set; the print is internally consistent (Y2, X are the Jacobians of its own N)."""
    _, fn = grouped
    rng = np.random.default_rng(10)
    for q, qd, _, a, ad, _ in random_states(11):
        out = evaluate(fn, q, qd, a=a, ad=ad)
        D = print_minus_derived(q, qd)
        assert close(out["Y1"], printed_Y1(q, qd))
        assert close(printed_Y2(q, qd), out["Y2"] + D)
        assert close(printed_X(q, qd, a, ad), out["X"] + D)
        assert np.abs(D).max() > 1e-3, "the difference is real, not round-off"
        physical = lsr.grouped_parameters(random_physical_model(rng, rng.uniform(0, 2)))
        assert np.abs(D @ physical).max() < 1e-14
        assert close(printed_Y2(q, qd) @ physical, out["Y2"] @ physical)
        assert close(printed_X(q, qd, a, ad) @ physical, out["X"] @ physical)
        # internal consistency of the print: Y2 th = -Mdot qd + N_printed + f qd for any th
        generic = rng.normal(size=11)
        Mdot = evaluate(fn, q, qd, theta=generic)["Mdot"]
        assert close(printed_Y2(q, qd) @ generic, -Mdot @ qd + printed_N(q, qd, generic) + generic[10] * qd)
        M = printed_M(q, generic)
        assert close(printed_X(q, qd, a, ad) @ generic,
                     M @ ad + printed_N(q, qd, generic) + generic[10] * qd - 0.5 * Mdot @ (qd - a))  # fmt: skip


def test_christoffel_skew_for_any_grouped_parameters(grouped):
    _, fn = grouped
    rng = np.random.default_rng(12)
    for q, qd, *_ in random_states(13):
        out = evaluate(fn, q, qd, theta=rng.normal(size=11))
        S = out["Mdot"] - 2 * out["C"]
        assert np.abs(S + S.T).max() < 1e-12


def test_identifiability():
    """The 11 grouped columns are independent functions (rank 11) although a real arm has only
    5 inertial combinations + f; the URDF's 30 + 3 parameters have 7 + 3 base parameters
    (ZZ1R, ZZ2R, MX2R, MY2R, ZZ3R, MX3, MY3 with on- and off-axis first moments)."""
    mm = lsr.lsr_3dof_model()
    qdd = ca.SX.sym("qdd", 3)
    Y = ca.Function("Y", [mm.q, mm.qd, qdd], [mm.Y(qdd)])
    rng = np.random.default_rng(14)
    W = np.vstack([np.array(Y(rng.uniform(-3, 3, 3), rng.normal(size=3), rng.normal(size=3))) for _ in range(60)])
    assert np.linalg.matrix_rank(W) == 11
    P = lsr.grouped_parameter_map()
    assert np.linalg.matrix_rank(P) == 5
    assert base_parameters(load_robot("lsr_3dof"), "viscous").b == 10
