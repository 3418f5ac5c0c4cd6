"""Symbolic rigid-body layer vs Pinocchio (numerical ground truth).

Every symbolic quantity is compared with Pinocchio on random states to <= 1e-10 relative:
rnea, crba, computeCoriolisMatrix (Christoffel C, both by AD of M and by the recursion),
computeGeneralizedGravity, aba,
computeJointTorqueRegressor (same column order), frame placements and Jacobians
(LOCAL_WORLD_ALIGNED).  The chapter-2 regressors Y1, Y2, X of the resulting
ManipulatorModel are checked against their defining identities (2.12), (2.39), and the base
parameters against the expected counts and Y_b theta_b = Y theta.

Measured (2 cores): symbolic ManipulatorModel build 0.01 s (2-DoF) .. 0.25 s (Panda, 9 DoF),
base-parameter model incl. 500-sample QR 0.2 .. 1.7 s; the whole file runs in ~10 s.
Forward dynamics, symbolic ABA vs solve(M, tau - C qd - G - F) (instructions / generated-C
time per call, gcc -O2): UR5 2384 / 0.34 us vs 6163 / 0.60 us, Panda arm (7) 2595 / 0.40 us
vs 7768 / 1.62 us, Panda (9) 3443 / 0.59 us vs 10992 / 2.54 us -> ABA is the plant's default.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from safegen.errors import DeclarationError
from safegen.rigidbody import robots
from safegen.rigidbody.base_params import (
    base_manipulator_from_pinocchio,
    base_parameters,
    check_base_parameters,
    regressor_samples,
)
from safegen.rigidbody.symbolic import (
    SymbolicTree,
    christoffel_coriolis,
    joint_torque_regressor,
    manipulator_from_pinocchio,
    parameter_names,
    true_parameters,
)

RTOL = 1e-10
N_STATES = 4
ROBOTS = {
    "ur5": {},
    "panda": {},  # 7 arm joints + 2 prismatic fingers = 9 DoF
    "double_pendulum": {},
    "asr_twodof": {},
    "lsr_3dof": {},
}
# base-parameter counts (inertial only) measured with 500 samples; + one per moving joint with friction
BASE_COUNTS = {"ur5": (36, 60), "panda": (51, 90), "double_pendulum": (6, 20), "asr_twodof": (4, 20), "lsr_3dof": (7, 30)}


def assert_close(actual, expected, rtol=RTOL, what=""):
    actual, expected = np.asarray(actual, dtype=float), np.asarray(expected, dtype=float).reshape(np.shape(actual))
    scale = max(np.abs(expected).max(), 1e-9)
    err = np.abs(actual - expected).max() / scale
    assert err <= rtol, f"{what}: relative error {err:.2e} > {rtol:.0e}"


def with_random_inertias(model: pin.Model, rng: np.random.Generator) -> pin.Model:
    """Copy of the model with random (physically consistent) body inertias and damping."""
    out = pin.Model(model)
    for i in range(1, out.njoints):
        out.inertias[i] = pin.Inertia.Random()
    out.damping = rng.uniform(0.1, 2.0, out.nv)
    return out


@dataclass
class Bundle:
    """Everything built once per robot (module-scoped)."""

    name: str
    model: pin.Model
    fn: ca.Function  # (q, qd, qdd, tau, pi) -> rnea, M, C (Christoffel by AD), G, aba (no friction), C (recursive)
    manip: object
    man_fn: ca.Function  # (q, qd, qdd, a, ad, tau, theta) -> M, C, G, F, Mdot, Y, Y1, Y2, X, FD
    frames: ca.Function  # q -> [R_f, p_f, J_f for the chosen frames]
    frame_ids: list


def _build(name: str) -> Bundle:
    model = robots.load_robot(name, **ROBOTS[name])
    n = model.nv
    tree = SymbolicTree.from_model(model)
    q = tree.q
    qd, qdd, tau, pi = (ca.SX.sym(s, k) for s, k in (("qd", n), ("qdd", n), ("tau", n), ("pi", 10 * n)))
    M = tree.crba(pi)
    fn = ca.Function(
        "dyn",
        [q, qd, qdd, tau, pi],
        [tree.rnea(qd, qdd, pi), M, christoffel_coriolis(M, q, qd), tree.gravity_torque(pi), tree.aba(qd, tau, pi),
         tree.coriolis(qd, pi)],
    )  # fmt: skip
    mm = manipulator_from_pinocchio(model, name, friction="viscous")
    a, ad = ca.SX.sym("a", n), ca.SX.sym("ad", n)
    man_fn = ca.Function(
        "man",
        [mm.q, mm.qd, qdd, a, ad, mm.tau, mm.theta],
        [mm.M, mm.C, mm.G, mm.friction, mm.Mdot(), mm.Y(qdd), mm.Y1(), mm.Y2(), mm.X(a, ad), mm.forward_dynamics(mm.tau)],
    )
    # the last frame (tool side), a body frame in the middle, and the first joint frame
    frame_ids = sorted({model.nframes - 1, model.nframes // 2, 2})
    outs = []
    for fid in frame_ids:
        R, p = tree.frame_placement(fid)
        outs += [R, p, tree.frame_jacobian(fid)]
    frames = ca.Function("frames", [q], outs)
    return Bundle(name, model, fn, mm, man_fn, frames, frame_ids)


@pytest.fixture(scope="module", params=list(ROBOTS))
def bundle(request) -> Bundle:
    return _build(request.param)


def _states(model, seed, count=N_STATES):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        q = robots.random_configuration(model, rng)
        yield q, rng.normal(size=model.nv), rng.normal(size=model.nv), rng.normal(size=model.nv), rng


# ----------------------------------------------------------------- Pinocchio cross-checks
def test_rnea_crba_coriolis_gravity_aba_match_pinocchio(bundle):
    rng = np.random.default_rng(1)
    for model in (bundle.model, with_random_inertias(bundle.model, rng)):
        data = model.createData()
        pi = true_parameters(model, "none")
        for q, qd, qdd, tau, _ in _states(model, 2):
            rnea, M, C, G, qdd_fd, C_rec = (np.array(x) for x in bundle.fn(q, qd, qdd, tau, pi))
            assert_close(rnea.ravel(), pin.rnea(model, data, q, qd, qdd), what="rnea")
            Mp = pin.crba(model, data, q)
            Mp = np.triu(Mp) + np.triu(Mp, 1).T
            assert_close(M, Mp, what="crba")
            C_pin = pin.computeCoriolisMatrix(model, data, q, qd)
            assert_close(C, C_pin, what="Christoffel C (AD of M)")
            assert_close(C_rec, C_pin, what="Christoffel C (Echeandia-Wensing recursion)")
            assert_close(G.ravel(), pin.computeGeneralizedGravity(model, data, q), what="G")
            assert_close(qdd_fd.ravel(), pin.aba(model, data, q, qd, tau), what="aba")


def test_joint_torque_regressor_matches_pinocchio_column_order(bundle):
    model = with_random_inertias(bundle.model, np.random.default_rng(3))
    Yfun = joint_torque_regressor(model)
    data = model.createData()
    pi = true_parameters(model, "none")
    for q, qd, qdd, _, _ in _states(model, 4):
        Y = np.array(Yfun(q, qd, qdd))
        assert_close(Y, pin.computeJointTorqueRegressor(model, data, q, qd, qdd), what="Y")
        assert_close(Y @ pi, pin.rnea(model, data, q, qd, qdd), what="Y pi")


def test_frame_placements_and_jacobians_match_pinocchio(bundle):
    model = bundle.model
    data = model.createData()
    for q, *_ in _states(model, 5):
        pin.framesForwardKinematics(model, data, q)
        outs = bundle.frames(q)
        for k, fid in enumerate(bundle.frame_ids):
            R, p, J = (np.array(x) for x in outs[3 * k : 3 * k + 3])
            assert_close(R, data.oMf[fid].rotation, what=f"R {model.frames[fid].name}")
            assert_close(p.ravel(), data.oMf[fid].translation, what=f"p {model.frames[fid].name}")
            J_ref = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)
            assert_close(J, J_ref, what=f"J {model.frames[fid].name}")


# --------------------------------------------------------- ManipulatorModel identities
def _man(bundle, q, qd, qdd, a, ad, tau, theta):
    keys = ("M", "C", "G", "F", "Mdot", "Y", "Y1", "Y2", "X", "FD")
    return dict(zip(keys, (np.array(x) for x in bundle.man_fn(q, qd, qdd, a, ad, tau, theta))))


def test_manipulator_model_matches_pinocchio_with_friction(bundle):
    model = with_random_inertias(bundle.model, np.random.default_rng(6))
    data = model.createData()
    theta = true_parameters(model, "viscous")
    n = model.nv
    assert bundle.manip.theta_names == parameter_names(model, "viscous")
    assert bundle.manip.theta_names[-1] == f"fv{n}"
    for q, qd, qdd, tau, rng in _states(model, 7):
        a, ad = rng.normal(size=n), rng.normal(size=n)
        out = _man(bundle, q, qd, qdd, a, ad, tau, theta)
        F = model.damping * qd
        assert_close(out["F"].ravel(), F, what="friction")
        assert_close(out["C"], pin.computeCoriolisMatrix(model, data, q, qd), what="model C")
        assert_close(out["G"].ravel(), pin.computeGeneralizedGravity(model, data, q), what="model G")
        assert_close(out["Y"] @ theta, pin.rnea(model, data, q, qd, qdd) + F, what="Y theta = tau")
        Yp = pin.computeJointTorqueRegressor(model, data, q, qd, qdd)
        assert_close(out["Y"][:, : 10 * n], Yp, what="Y inertial columns")
        assert_close(out["Y"][:, 10 * n :], np.diag(qd), what="Y friction columns")
        assert_close(out["FD"].ravel(), pin.aba(model, data, q, qd, tau - F), what="forward dynamics")


def test_mdot_equals_c_plus_ct(bundle):
    """Property 2: Mdot - 2C skew  <=>  Mdot = C + C^T (Christoffel C); Mdot also vs central
    finite differences of pin.crba."""
    model = with_random_inertias(bundle.model, np.random.default_rng(8))
    theta = true_parameters(model, "viscous")
    data = model.createData()
    for q, qd, qdd, tau, _ in _states(model, 9):
        out = _man(bundle, q, qd, qdd, qd, qdd, tau, theta)
        assert_close(out["Mdot"], out["C"] + out["C"].T, what="Mdot = C + C^T")
        h = 1e-5

        def crba(x):
            M = pin.crba(model, data, x)
            return np.triu(M) + np.triu(M, 1).T

        fd = (crba(q + h * qd) - crba(q - h * qd)) / (2 * h)
        assert_close(out["Mdot"], fd, rtol=1e-7, what="Mdot vs finite differences")
        skew = out["Mdot"] - 2 * out["C"]
        assert np.abs(skew + skew.T).max() <= RTOL * max(1.0, np.abs(out["Mdot"]).max()), "Mdot - 2C not skew"


def test_regressors_y1_y2_x(bundle):
    """Y1 = regressor(q, 0, qd) without gravity; Y1 th = M qd; Y2 th = -Mdot qd + C qd + G + F;
    X th = M ad + C qd + G + F - 1/2 Mdot (qd - a)   ((2.12), (2.39))."""
    model = with_random_inertias(bundle.model, np.random.default_rng(10))
    no_gravity = pin.Model(model)
    no_gravity.gravity = pin.Motion.Zero()
    data, data0 = model.createData(), no_gravity.createData()
    theta = true_parameters(model, "viscous")
    n = model.nv
    for q, qd, qdd, tau, rng in _states(model, 11):
        a, ad = rng.normal(size=n), rng.normal(size=n)
        out = _man(bundle, q, qd, qdd, a, ad, tau, theta)
        Y1_ref = pin.computeJointTorqueRegressor(no_gravity, data0, q, np.zeros(n), qd)
        assert_close(out["Y1"][:, : 10 * n], Y1_ref, what="Y1 vs pinocchio")
        assert not out["Y1"][:, 10 * n :].any(), "friction does not enter M qd"
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        C = pin.computeCoriolisMatrix(model, data, q, qd)
        G = pin.computeGeneralizedGravity(model, data, q)
        Mdot = C + C.T
        F = model.damping * qd
        assert_close(out["Y1"] @ theta, M @ qd, what="Y1 theta = M qd")
        assert_close(out["Y2"] @ theta, -Mdot @ qd + C @ qd + G + F, what="Y2 theta")
        assert_close(out["X"] @ theta, M @ ad + C @ qd + G + F - 0.5 * Mdot @ (qd - a), what="X theta")


# -------------------------------------------------------------------------- base parameters
@pytest.mark.parametrize("name", list(BASE_COUNTS))
def test_base_parameter_counts(name):
    model = robots.load_robot(name)
    b, m = BASE_COUNTS[name]
    base = base_parameters(model, friction="none")
    assert (base.b, base.m) == (b, m)
    assert base.singular[b - 1] / base.singular[0] > 1e-6 > 1e-12 > base.singular[b] / base.singular[0]
    with_friction = base_parameters(model, friction="viscous")
    assert (with_friction.b, with_friction.m) == (b + model.nv, m + model.nv)
    assert check_base_parameters(model, with_friction, friction="viscous") < 1e-12


def test_base_parameters_need_gravity_for_g_terms():
    """Without gravity the double pendulum loses identifiable first moments (fewer base params)."""
    model = robots.load_robot("double_pendulum")
    assert base_parameters(model, "none", gravity=False).b < base_parameters(model, "none").b


def test_base_manipulator_reproduces_full_model(bundle):
    model = bundle.model
    n = model.nv
    base_model, base = base_manipulator_from_pinocchio(model, friction="viscous")
    assert base_model.m == base.b and len(base_model.theta_names) == base.b
    qdd = ca.SX.sym("qdd", n)
    f_base = ca.Function("Yb", [base_model.q, base_model.qd, qdd, base_model.tau, base_model.theta],
                         [base_model.Y(qdd), base_model.forward_dynamics(base_model.tau)])  # fmt: skip
    rng = np.random.default_rng(12)
    for theta in (true_parameters(model, "viscous"), rng.normal(size=base.m)):  # physical and arbitrary
        theta_b = base.to_base(theta)
        for q, qd, qdd_v, tau, _ in _states(model, 13, 3):
            out = _man(bundle, q, qd, qdd_v, qd, qdd_v, tau, theta)
            Yb, _ = (np.array(x) for x in f_base(q, qd, qdd_v, tau, theta_b))
            assert_close(Yb @ theta_b, out["Y"] @ theta, what="Y_b theta_b = Y theta")
            assert_close(Yb, out["Y"] @ base.E, what="Y_b = Y E")
    # the plant in base parameters (symbolic ABA with theta = E theta_b) is the true plant
    data = model.createData()
    theta_b = base.to_base(true_parameters(model, "viscous"))
    for q, qd, _, tau, _ in _states(model, 14, 2):
        _, fd_b = (np.array(x) for x in f_base(q, qd, np.zeros(n), tau, theta_b))
        assert_close(fd_b.ravel(), pin.aba(model, data, q, qd, tau - model.damping * qd), what="base FD")
    described = base.describe()
    assert len(described) == base.b and all(line.split(" = ")[0] in base.names for line in described)


def test_regressor_samples_respect_friction_columns():
    model = robots.load_robot("asr_twodof")
    W = regressor_samples(model, "viscous+coulomb", n_samples=5)
    assert W.shape == (10, 24)
    assert set(np.unique(np.abs(W[:, -2:]))) <= {0.0, 1.0}


# ------------------------------------------------------------------------ loading, errors
def test_unknown_robot_lists_available():
    with pytest.raises(DeclarationError, match="available:.*panda.*ur5"):
        robots.load_robot("no_such_robot")


def test_missing_urdf_file():
    with pytest.raises(DeclarationError, match="not found"):
        robots.load_robot("/nonexistent/arm.urdf")


def test_continuous_joints_are_converted_to_revolute():
    original = pin.buildModelFromUrdf(str(robots.available_robots()["double_pendulum_continuous"]))
    assert original.nq == 4 and original.nv == 2
    model = robots.load_robot("double_pendulum_continuous")
    assert model.nq == model.nv == 2 and np.isinf(model.upperPositionLimit).all()
    with pytest.raises(DeclarationError, match="continuous"):
        robots.load_robot("double_pendulum_continuous", unbounded="reject")
    with pytest.raises(DeclarationError, match="continuous"):
        SymbolicTree.from_model(original)
    rng = np.random.default_rng(15)
    q, qd, qdd = rng.uniform(-np.pi, np.pi, 2), rng.normal(size=2), rng.normal(size=2)
    q_cs = np.concatenate([[np.cos(x), np.sin(x)] for x in q])
    ref = pin.rnea(original, original.createData(), q_cs, qd, qdd)
    assert_close(pin.rnea(model, model.createData(), q, qd, qdd), ref, what="converted rnea")
    tree = SymbolicTree.from_model(model)
    pi = ca.SX.sym("pi", 20)
    f = ca.Function("f", [tree.q, pi], [tree.rnea(ca.DM(qd), ca.DM(qdd), pi)])
    assert_close(np.array(f(q, true_parameters(model, "none"))).ravel(), ref, what="symbolic rnea (continuous)")


def test_locked_joints_reduce_the_model():
    full = robots.load_robot("panda")
    arm = robots.load_robot("panda", lock=["panda_finger_joint1", "panda_finger_joint2"])
    assert (full.nv, arm.nv) == (9, 7)
    rng = np.random.default_rng(16)
    q = robots.random_configuration(arm, rng)
    qd, qdd = rng.normal(size=7), rng.normal(size=7)
    # fingers locked at 0 with zero motion: the arm torques of the full model
    tau_full = pin.rnea(full, full.createData(), np.r_[q, 0, 0], np.r_[qd, 0, 0], np.r_[qdd, 0, 0])[:7]
    mm = manipulator_from_pinocchio(arm, "panda7", friction="none")
    f = ca.Function("tau", [mm.q, mm.qd, mm.theta], [mm.inverse_dynamics(ca.DM(qdd))])
    assert_close(np.array(f(q, qd, true_parameters(arm, "none"))).ravel(), tau_full, what="locked panda")
    with pytest.raises(DeclarationError, match="unknown joints"):
        robots.load_robot("panda", lock=["nope"])
    locked_at = robots.load_robot("ur5", lock={"shoulder_lift_joint": 0.3})
    assert locked_at.nv == 5


def test_unsupported_joint_type_is_rejected():
    path = robots.available_robots()["ur5"]
    floating = pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())
    with pytest.raises(DeclarationError, match="fixed-base"):
        SymbolicTree.from_model(floating)


def test_friction_modes_and_names():
    model = robots.load_robot("asr_twodof")
    with pytest.raises(DeclarationError, match="friction must be"):
        manipulator_from_pinocchio(model, friction="dry")
    mm = manipulator_from_pinocchio(model, friction="viscous+coulomb")
    assert mm.theta_names[:2] == ("link1.m", "link1.mc_x") or mm.theta_names[0].endswith(".m")
    assert mm.theta_names[-4:] == ("fv1", "fv2", "fc1", "fc2")
    f = ca.Function("F", [mm.qd, mm.theta], [mm.friction])
    theta = true_parameters(model, "viscous+coulomb", viscous=[0.5, 0.7], coulomb=[0.2, 0.3])
    assert_close(np.array(f([1.5, -2.0], theta)).ravel(), [0.5 * 1.5 + 0.2, -0.7 * 2.0 - 0.3], what="coulomb")
    smooth = manipulator_from_pinocchio(model, friction="viscous+coulomb", coulomb_smoothing=0.01)
    fs = ca.Function("F", [smooth.qd, smooth.theta], [smooth.friction])
    assert abs(float(fs([0.0, 0.0], theta)[0])) == 0.0
    assert_close(np.array(fs([1.5, -2.0], theta)).ravel(), [0.5 * 1.5 + 0.2, -0.7 * 2.0 - 0.3], rtol=1e-9, what="tanh")
    none = manipulator_from_pinocchio(model, friction="none", gravity=False)
    assert none.m == 20 and not ca.depends_on(none.G, none.q)


def test_sampling_limits_replace_degenerate_intervals():
    model = robots.load_robot("double_pendulum")  # URDF limits [0, 0]
    lo, hi = robots.sampling_limits(model)
    assert np.allclose(lo, -np.pi) and np.allclose(hi, np.pi)
    panda = robots.load_robot("panda")
    lo, hi = robots.sampling_limits(panda)
    assert np.allclose(hi[-2:], 0.04) and np.allclose(lo, panda.lowerPositionLimit)
