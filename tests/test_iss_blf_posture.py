"""The null-space posture task of the chapter-3 controller (safegen.methods.iss_blf): the projector's
identity, the parameters' domains at init (Python reference and generated C), the task-space prediction
the posture term leaves unchanged, and the gains derived from the joint-space inertia.

The C-vs-Python closed loop of the posture variant is in test_c_vs_reference.py (issblf_3dof_posture);
the recipe on a redundant test arm in test_own_robots.py."""
import casadi as ca
import numpy as np
import pytest

import safegen.models as catalogue
from safegen import status
from safegen.errors import DeclarationError, ParameterError
from safegen.methods import iss_blf, tde
from safegen.models import ch3


@pytest.fixture(scope="module")
def posture():
    return catalogue.load("issblf_3dof_posture")


@pytest.mark.parametrize("m, nu", [(2, 3), (3, 7), (2, 2)])
def test_the_derived_projector_annihilates_g_bar(m, nu, rng):
    """N = I - g_bar^+ g_bar from the CasADi expression: g_bar N = 0, N symmetric and idempotent, rank nu - m."""
    G = ca.SX.sym("G", m, nu)
    N = tde.nullspace(G)
    f = ca.Function("f", [G], [G @ N, N - N.T, N @ N - N, N])
    for _ in range(50):
        Gv = rng.normal(size=(m, nu))
        GN, asym, idem, Nv = (np.asarray(o, float) for o in f(Gv))
        scale = np.abs(Gv).max()
        assert np.abs(GN).max() <= 1e-12 * scale
        assert np.abs(asym).max() <= 1e-12 and np.abs(idem).max() <= 1e-12
        assert np.isclose(np.trace(Nv), nu - m)


def test_existing_models_have_no_posture_task():
    """The posture task is an option: the catalogue's chapter-3 models measure [p, p', p''] as before."""
    for name in ("issblf_3dof", "issblf_tool_2dof"):
        c = catalogue.load(name).controller
        assert not c.posture and c.nmeas == 3 * c.m
        assert not any(p.name.startswith("posture") for p in c.params)


def test_posture_term_leaves_the_task_prediction_unchanged(posture):
    """One step from the same state and measurement with and without the posture gains: the commands differ
    by u_N = N M_p (-K_p (q - q_rest) - K_d q') and g_bar u_N = 0, so g_bar u (the incremental model's
    task-space prediction) is the same; without gains u_N = 0 exactly."""
    v = posture.resolve()
    m, nu = 2, 3
    meas = np.zeros(3 * m + 2 * nu)
    meas[:m] = posture.signal_at(v, "p", 0.0, posture.initial_state(v))
    meas[3 * m:3 * m + nu] = v["q_rest"] + np.array([0.05, -0.03, 0.02])   # off the rest posture, moving
    meas[3 * m + nu:] = [0.1, -0.2, 0.3]
    ref = np.concatenate([meas[:m], np.zeros(2 * m)])
    cmds = {}
    for label, gains in (("on", {}), ("off", {"posture_kp": [0.0] * nu, "posture_kd": [0.0] * nu})):
        rt = posture.controller.python_runtime({**v, **{k: np.asarray(g) for k, g in gains.items()}})
        assert rt.init() == status.OK
        code, u = rt.step(meas, ref)
        assert code == status.OK
        cmds[label] = (u, rt.state.uN)
    G = v["gbar"].reshape(m, nu)
    uN = cmds["on"][1]
    assert np.abs(uN).max() > 1e-3 and not np.any(cmds["off"][1])
    np.testing.assert_allclose(cmds["on"][0] - cmds["off"][0], uN, atol=1e-12)
    assert np.abs(G @ uN).max() <= 1e-12 * np.abs(G).max() * np.abs(uN).max()


@pytest.mark.parametrize("over, what", [
    ({"posture_kp": [-1.0, 0.0, 0.0]}, "posture_kp"),
    ({"posture_kd": [0.0, -0.5, 0.0]}, "posture_kd"),
    ({"q_rest": [0.0, 3.5, 0.0]}, "q_rest"),            # outside the declared joint range +-(2.8 + 0.2)
])
def test_a_posture_parameter_out_of_its_domain_is_refused(posture, over, what):
    with pytest.raises(ParameterError, match=what):
        posture.resolve(over)


def _bad_values(posture, over):
    v = posture.resolve()
    return {**v, **{k: np.asarray(x, float) for k, x in over.items()}}


@pytest.mark.parametrize("over", [
    {"posture_kp": [-1.0, 0.0, 0.0]},
    {"q_rest": [0.0, 3.5, 0.0]},
    {"posture_inertia": [1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0]},   # not positive definite
    {"posture_inertia": [1.0, 0.1, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]},    # not symmetric
])
def test_init_refuses_out_of_domain_posture_parameters_in_python_and_c(posture, over):
    from safegen import controller

    vals = _bad_values(posture, over)
    assert posture.controller.python_runtime(vals).init() == status.BAD_PARAMS
    c = controller.Controller(posture, vals, controller.build_library(posture))
    assert c.init() == status.BAD_PARAMS
    assert controller.Controller(posture, posture.resolve(), controller.build_library(posture)).init() == status.OK


def test_an_implausible_joint_measurement_is_refused(posture):
    """A joint speed outside its declared range: implausible_input, command held, state unchanged."""
    v = posture.resolve()
    rt = posture.controller.python_runtime(v)
    assert rt.init() == status.OK
    meas = np.zeros(12)
    meas[:2] = posture.signal_at(v, "p", 0.0, posture.initial_state(v))
    meas[6:9] = v["q_rest"]
    ref = np.concatenate([meas[:2], np.zeros(4)])
    code, u = rt.step(meas, ref)
    assert code == status.OK
    k = rt.state.k
    meas[10] = 1.01 * v["meas_max"][10]
    code, held = rt.step(meas, ref)
    assert code == status.IMPLAUSIBLE_INPUT and np.array_equal(held, u) and rt.state.k == k


def test_posture_gains_from_the_inertia_are_stable_at_the_period(monkeypatch):
    """ch3.posture_gains: per joint a critically damped pair on the diagonal of M, capped by the period,
    M_p = I; a bandwidth the sampled loop cannot hold is refused."""
    M = np.array([[1.4, 0.3, 0.05], [0.3, 0.5, 0.04], [0.05, 0.04, 0.01]])
    g = ch3.posture_gains(M, 1e-3)
    assert g["posture"] and np.allclose(np.reshape(g["posture_inertia"], (3, 3)), np.eye(3))
    w = ch3.POSTURE_BANDWIDTH
    np.testing.assert_allclose(g["posture_kp"], np.diag(M) * w * w)
    np.testing.assert_allclose(g["posture_kd"], 2 * ch3.POSTURE_DAMPING_RATIO * np.diag(M) * w)
    slow = ch3.posture_gains(M, 0.05)                      # capped at POSTURE_STEP_MAX / h
    np.testing.assert_allclose(slow["posture_kp"], np.diag(M) * (ch3.POSTURE_STEP_MAX / 0.05) ** 2)
    monkeypatch.setattr(ch3, "POSTURE_STEP_MAX", 5.0)       # w h = 5: beyond what the ZOH loop holds
    with pytest.raises(DeclarationError, match="spectral radius"):
        ch3.posture_gains(M, 1e-3, bandwidth=5000.0)


def test_symmetric_positive_definite_twin():
    assert iss_blf.symmetric_positive_definite(np.array([[2.0, 0.5], [0.5, 1.0]]))
    assert not iss_blf.symmetric_positive_definite(np.array([[1.0, 2.0], [2.0, 1.0]]))    # indefinite
    assert not iss_blf.symmetric_positive_definite(np.array([[1.0, 0.1], [0.0, 1.0]]))    # not symmetric
