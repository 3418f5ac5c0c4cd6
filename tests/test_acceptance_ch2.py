"""Chapter-2 acceptance on the C backend, full length (each run takes ~1-3 s in C)."""
import pytest

import safegen.models as catalogue
from safegen import build
from safegen.results import build_summary


def _run(name, overrides=None):
    m = catalogue.load(name)
    values = m.resolve(overrides or {})
    res = build.run_c(m, values)
    assert res.status == "ok" and res.steps == m.scenario.steps(values)
    return build_summary(m, values, res)["metrics"]


def test_blf_cl_2dof_dissertation_parameters():
    mt = _run("blf_cl_2dof")
    assert mt["theta_rel_error"] <= 0.01
    assert mt["performance_violations"] == 0 and mt["safety_violations"] == 0
    assert mt["stack_rank"] == 5
    assert mt["filter_residual_rel"] < 5e-4


@pytest.mark.parametrize("theta_hat0", [[1, 1, 1, 1, 1], [5, 0.5, 0.5, 3, 3]])
def test_blf_cl_2dof_other_initial_estimates(theta_hat0):
    mt = _run("blf_cl_2dof", {"theta_hat0": theta_hat0, "duration": 200.0})
    assert mt["theta_rel_error"] <= 0.01
    assert mt["performance_violations"] == 0 and mt["safety_violations"] == 0


def test_blf_cl_2dof_switch():
    mt = _run("blf_cl_2dof_switch")
    assert mt["theta_true_final"] == [4.0, 0.2, 0.3, 5.6, 0.8]
    assert mt["theta_rel_error"] <= 0.02
    assert mt["performance_violations"] == 0 and mt["safety_violations"] == 0


@pytest.mark.parametrize("payload", [0.0, pytest.param(0.5, marks=pytest.mark.slow), pytest.param(1.0, marks=pytest.mark.slow)])
def test_blf_cl_3dof_payloads(payload):
    """Zero violations for payloads 0, 0.5 and 1 kg; theta_rel_error <= 5 % for payload 0."""
    mt = _run("blf_cl_3dof", {"payload": payload})
    assert mt["performance_violations"] == 0 and mt["safety_violations"] == 0
    assert mt["stack_rank"] == 11
    if payload == 0.0:
        assert mt["theta_rel_error"] <= 0.05


@pytest.mark.parametrize("name", ["blf_cl_ur5", pytest.param("blf_cl_panda", marks=pytest.mark.slow)])
def test_blf_cl_robots(name):
    """The controller on base-parameter regressors of real robots: zero violations."""
    mt = _run(name)
    assert mt["performance_violations"] == 0 and mt["safety_violations"] == 0
    assert mt["theta_rel_error"] < 0.2          # reported: ~6 % (UR5), ~8 % (Panda) after 60 s
