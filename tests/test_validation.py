"""Bad input gets a clear error before anything is generated or run (and nothing is written)."""
import casadi as ca
import numpy as np
import pytest

from safegen.errors import DeclarationError, ParameterError
from safegen.params import Param, parse_assignments, parse_value
from safegen.symbolic.manipulator import ManipulatorModel


def test_initial_error_outside_performance_set(model_2dof):
    with pytest.raises(DeclarationError, match="outside the performance set"):
        model_2dof.resolve({"x1_0": [0.25, 2.0]})        # e1(0) = 0.25 >= kb = 0.2
    with pytest.raises(DeclarationError, match="joint"):
        model_2dof.resolve({"x1_0": [0.0, 1.8]})         # e1_2(0) = -0.2 <= -ka


def test_working_space_outside_safety_set(model_2dof):
    with pytest.raises(DeclarationError, match="safety set"):
        model_2dof.resolve({"kd": [1.1, 2.2]})            # sin(0.5 t) + kb reaches 1.2 > 1.1


def test_rank_condition_needs_P_at_least_m(model_2dof):
    with pytest.raises(DeclarationError, match="Assumption 2.2"):
        model_2dof.resolve({"P": 4})


@pytest.mark.parametrize("overrides, match", [
    ({"k1": [40, 30, 20]}, "expected 2 numbers"),
    ({"kt": -1}, "must be > 0"),
    ({"k": 0}, "must be > 0"),
    ({"ka": [0.1, -0.1]}, "must be > 0"),
    ({"P": 3.5}, "integer"),
    ({"P": 1000}, "<= 14"),
    ({"kx": 1}, "unknown parameter"),
    ({"k_1": 1}, "did you mean k1"),
    ({"Gamma": [1, 1, 0, 1, 1]}, "> 0"),
    ({"theta_hat0": [np.nan, 0, 0, 0, 0]}, "finite"),
    ({"duration": 0}, "> 0"),
])
def test_bad_parameter_values(model_2dof, overrides, match):
    with pytest.raises(ParameterError, match=match):
        model_2dof.resolve(overrides)


def test_scalar_broadcasts_to_vector(model_2dof):
    v = model_2dof.resolve({"k1": 35})
    assert v["k1"].tolist() == [35.0, 35.0]


@pytest.mark.parametrize("text, value", [("3", 3.0), ("[40, 30]", [40.0, 30.0]), ("pi/6", np.pi / 6),
                                         ("-1e-3", -1e-3), ("[sqrt(2)/2, -2]", [np.sqrt(2) / 2, -2.0])])
def test_parse_value(text, value):
    np.testing.assert_allclose(parse_value(text), value)


@pytest.mark.parametrize("text", ["abc", "__import__('os')", "[1, [2]]", "1/0", "", "[1,"])
def test_parse_value_rejects(text):
    with pytest.raises(ParameterError):
        parse_value(text)


def test_parse_assignments_needs_equals():
    with pytest.raises(ParameterError, match="NAME=VALUE"):
        parse_assignments(["k1"])


def test_invalid_param_declaration():
    with pytest.raises(ValueError):
        Param("not a name", 1.0, "-", "bad")
    with pytest.raises(ParameterError):
        Param("x", (1.0, 2.0), "-", "wrong size default", size=3)


def test_manipulator_must_be_linear_in_theta():
    q, qd, th = ca.SX.sym("q", 1), ca.SX.sym("qd", 1), ca.SX.sym("th", 1)
    with pytest.raises(DeclarationError, match="not linear in theta"):
        ManipulatorModel("bad", q, qd, th, ca.reshape(th**2, 1, 1), ca.SX.zeros(1, 1), ca.SX.zeros(1, 1),
                         th * qd, ("a",))
    with pytest.raises(DeclarationError, match="M must depend on q only"):
        ManipulatorModel("bad", q, qd, th, ca.reshape(th * qd, 1, 1), ca.SX.zeros(1, 1), ca.SX.zeros(1, 1),
                         th * qd, ("a",))
    with pytest.raises(DeclarationError, match="theta_names"):
        ManipulatorModel("bad", q, qd, th, ca.reshape(th, 1, 1), ca.SX.zeros(1, 1), ca.SX.zeros(1, 1),
                         th * qd, ("a", "b"))
