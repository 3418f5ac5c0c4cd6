"""Damped least-squares CLIK (codegen/rigidbody/ik.py), checked by forward kinematics."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from safegen.errors import DeclarationError
from safegen.rigidbody.ik import circle, clik, dls_inverse
from safegen.rigidbody.robots import load_robot


def fk(model, frame, qs):
    data = model.createData()
    fid = model.getFrameId(frame)
    out = []
    for q in qs:
        pin.framesForwardKinematics(model, data, q)
        out.append(data.oMf[fid].translation.copy())
    return np.array(out)


def test_circle_geometry():
    t = np.linspace(0.0, 2.0, 81)
    pts = circle(t, center=[0.1, 0.2, 0.3], radius=0.05, period=2.0, normal=[0, 1, 1])
    assert np.allclose(np.linalg.norm(pts - [0.1, 0.2, 0.3], axis=1), 0.05)
    assert np.allclose((pts - [0.1, 0.2, 0.3]) @ (np.array([0, 1, 1]) / np.sqrt(2)), 0.0)
    assert np.allclose(pts[0], pts[-1])
    with pytest.raises(DeclarationError):
        circle(t, [0, 0, 0], radius=-1.0, period=1.0)


def test_dls_inverse_is_damped_pseudoinverse():
    rng = np.random.default_rng(0)
    J = rng.normal(size=(3, 6))
    assert np.allclose(dls_inverse(J, 0.0), np.linalg.pinv(J))
    lam = 0.3
    assert np.allclose(dls_inverse(J, lam), np.linalg.solve(J.T @ J + lam**2 * np.eye(6), J.T))


def test_planar_circle_lsr_3dof():
    """A circle in the x-y plane of the LSR arm's workspace (reach 0.88 m)."""
    model = load_robot("lsr_3dof")
    t = np.linspace(0.0, 4.0, 201)
    ref = circle(t, center=[0.45, 0.25, 0.0], radius=0.12, period=4.0)
    res = clik(model, "ee", ref, q0=np.array([0.2, 0.8, 0.6]), axes=(0, 1))
    assert res.converged and res.error.max() < 1e-10
    assert np.abs(fk(model, "ee", res.q)[:, :2] - ref[:, :2]).max() < 1e-9
    assert np.abs(np.diff(res.q, axis=0)).max() < 0.1, "joint trajectory is continuous"
    assert np.all(res.q >= model.lowerPositionLimit) and np.all(res.q <= model.upperPositionLimit)
    assert res.iterations[1:].max() <= 3, "the feed-forward predictor leaves little to correct"
    # predictor only (open-loop differential IK): first-order drift of a few mm, no blow-up
    drift = clik(model, "ee", ref, q0=res.q[0], axes=(0, 1), max_iter=0)
    assert 1e-5 < drift.error.max() < 5e-3 and drift.error[0] < 1e-10
    # one corrector step per sample (discrete CLIK with K dt = 1) removes the drift
    one = clik(model, "ee", ref, q0=res.q[0], axes=(0, 1), max_iter=1)
    assert one.error.max() < 1e-5


def test_spatial_circle_ur5():
    model = load_robot("ur5")
    data = model.createData()
    q0 = np.array([0.0, -1.2, 1.5, -1.8, -1.5, 0.0])
    pin.framesForwardKinematics(model, data, q0)
    start = data.oMf[model.getFrameId("tool0")].translation
    t = np.linspace(0.0, 3.0, 151)
    ref = circle(t, center=start - [0.1, 0.0, 0.0], radius=0.1, period=3.0, normal=[0, 0.3, 1])
    res = clik(model, "tool0", ref, q0=q0)
    assert res.converged
    assert np.abs(fk(model, "tool0", res.q) - ref).max() < 1e-9
    assert np.abs(np.diff(res.q, axis=0)).max() < 0.2


def test_unreachable_point_reports_residual():
    model = load_robot("lsr_3dof")
    res = clik(model, "ee", np.array([[2.0, 0.0, 0.0]]), q0=np.array([0.1, 0.1, 0.1]), axes=(0, 1), max_iter=200)
    assert not res.converged
    assert res.error[0] == pytest.approx(2.0 - sum((0.30, 0.24, 0.34)), abs=1e-3)


def test_bad_arguments():
    model = load_robot("lsr_3dof")
    with pytest.raises(DeclarationError, match="unknown frame"):
        clik(model, "nope", np.zeros((1, 3)), np.zeros(3))
    with pytest.raises(DeclarationError, match="q0"):
        clik(model, "ee", np.zeros((1, 3)), np.zeros(2))
    with pytest.raises(DeclarationError, match="axes"):
        clik(model, "ee", np.zeros((1, 3)), np.zeros(3), axes=(3,))
