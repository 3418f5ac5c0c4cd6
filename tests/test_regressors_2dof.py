"""Level (a): the derived chapter-2 regressors of the 2-DoF arm (Sec. 2.5.1).

Y1, Y2 and X are CasADi Jacobians of expressions built from the declared M, C, G, F; here they are
checked (1) against their defining identities and (2) against the forms printed in Sec. 2.5.1.
"""
import casadi as ca
import numpy as np
import pytest

from safegen.models import arm2dof


@pytest.fixture(scope="module")
def arm():
    return arm2dof.manipulator()


@pytest.fixture(scope="module")
def fns(arm):
    a = ca.SX.sym("a", 2)
    ad = ca.SX.sym("ad", 2)
    qdd = ca.SX.sym("qdd", 2)
    q, qd, th = arm.q, arm.qd, arm.theta
    return dict(
        Y1=ca.Function("Y1", [q, qd], [arm.Y1()]),
        Y2=ca.Function("Y2", [q, qd], [arm.Y2()]),
        X=ca.Function("X", [q, qd, a, ad], [arm.X(a, ad)]),
        Y=ca.Function("Y", [q, qd, qdd], [arm.Y(qdd)]),
        M=ca.Function("M", [q, th], [arm.M]),
        Mdot=ca.Function("Md", [q, qd, th], [arm.Mdot()]),
        C=ca.Function("C", [q, qd, th], [arm.C]),
        h=ca.Function("h", [q, qd, th], [arm.h_expr()]),
        g=ca.Function("g", [q, qd, th], [arm.g_expr()]),
        x=ca.Function("x", [q, qd, a, ad, th], [arm.x_expr(a, ad)]),
        tau=ca.Function("tau", [q, qd, qdd, th], [arm.inverse_dynamics(qdd)]),
    )


def _samples(rng, k=50):
    for _ in range(k):
        yield (rng.uniform(-3, 3, 2), rng.uniform(-3, 3, 2), rng.uniform(-3, 3, 2), rng.uniform(-3, 3, 2),
               rng.uniform(-3, 3, 2), rng.uniform(0.1, 6, 5))


def test_regressor_identities(fns, rng):
    """Y theta = tau (2.2), Y1 theta = M qd, Y2 theta = -Mdot qd + C qd + G + F qd (2.12), X theta = (2.39)."""
    for q, qd, a, ad, qdd, th in _samples(rng):
        np.testing.assert_allclose(fns["Y"](q, qd, qdd) @ th, fns["tau"](q, qd, qdd, th), rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(fns["Y1"](q, qd) @ th, fns["h"](q, qd, th), rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(fns["Y2"](q, qd) @ th, fns["g"](q, qd, th), rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(fns["X"](q, qd, a, ad) @ th, fns["x"](q, qd, a, ad, th), rtol=1e-13, atol=1e-13)


def test_y_equals_y1dot_plus_y2(fns, rng):
    """(2.13): Y(q, qd, qdd) = d/dt Y1(q, qd) + Y2(q, qd), with d/dt by finite differences along a path."""
    for q, qd, _, _, qdd, _ in _samples(rng, 10):
        eps = 1e-6
        Y1p = np.array(fns["Y1"](q + eps * qd, qd + eps * qdd))
        Y1m = np.array(fns["Y1"](q - eps * qd, qd - eps * qdd))
        Y1dot = (Y1p - Y1m) / (2 * eps)
        np.testing.assert_allclose(Y1dot + np.array(fns["Y2"](q, qd)), np.array(fns["Y"](q, qd, qdd)),
                                   rtol=1e-7, atol=1e-7)


def test_christoffel_structure(fns, rng):
    """Mdot - 2 C is skew-symmetric for the declared C (needed by V2 = 1/2 e2' M e2 in (2.35))."""
    for q, qd, _, _, _, th in _samples(rng, 20):
        S = np.array(fns["Mdot"](q, qd, th)) - 2 * np.array(fns["C"](q, qd, th))
        np.testing.assert_allclose(S, -S.T, atol=1e-13)


def printed_Y1(q, qd):
    c2 = np.cos(q[1])
    return np.array([[qd[0], qd[1], 2 * qd[0] * c2 + qd[1] * c2, 0, 0],
                     [0, qd[0] + qd[1], qd[0] * c2, 0, 0]])


def printed_Y2(q, qd):
    s2 = np.sin(q[1])
    return np.array([[0, 0, 0, qd[0], 0],
                     [0, 0, qd[0] * qd[1] * s2 + qd[0] ** 2 * s2, 0, qd[1]]])


def printed_X(q, qd, a, ad):
    """X exactly as printed in Sec. 2.5.1 (with its typos)."""
    c2, s2 = np.cos(q[1]), np.sin(q[1])
    X1 = 2 * ad[0] * c2 + ad[1] * c2 - 0.5 * qd[1] ** 2 * s2 - qd[0] * qd[1] * s2 + (0.5 * a[1] - a[0]) * qd[1] * s2
    X2 = ad[0] * c2 + qd[0] ** 2 * s2 + 0.5 * qd[0] * qd[1] * s2 - 0.5 * ad[0]
    return np.array([[ad[0], 0, X1, qd[0], 0],
                     [0, ad[0] + a[1], X2, 0, qd[1]]])


def corrected_X(q, qd, a, ad):
    """The mathematics of (2.39) for this model, written out by hand (independent of CasADi).

    Differences from the print, each a typo there:
    * row 1, column 2 (p2): the print has 0; M alpha_dot contributes p2 alpha_dot_2.
    * row 2, column 2 (p2): the print has alpha_dot_1 + alpha_2; it is alpha_dot_1 + alpha_dot_2.
    * X1, last term: the print has (1/2 alpha_2 - alpha_1) qd2 s2; -1/2 Mdot e2 gives
      (-1/2 alpha_2 - alpha_1) qd2 s2.
    * X2, last term: the print has -1/2 alpha_dot_1; -1/2 Mdot e2 gives -1/2 alpha_1 qd2 s2.
    """
    c2, s2 = np.cos(q[1]), np.sin(q[1])
    X1 = 2 * ad[0] * c2 + ad[1] * c2 - 0.5 * qd[1] ** 2 * s2 - qd[0] * qd[1] * s2 + (-0.5 * a[1] - a[0]) * qd[1] * s2
    X2 = ad[0] * c2 + qd[0] ** 2 * s2 + 0.5 * qd[0] * qd[1] * s2 - 0.5 * a[0] * qd[1] * s2
    return np.array([[ad[0], ad[1], X1, qd[0], 0],
                     [0, ad[0] + ad[1], X2, 0, qd[1]]])


def test_against_print_Y1_Y2(fns, rng):
    """The printed Y1 and Y2 of Sec. 2.5.1 are correct: the derived ones equal them."""
    for q, qd, *_ in _samples(rng):
        np.testing.assert_allclose(np.array(fns["Y1"](q, qd)), printed_Y1(q, qd), atol=1e-14)
        np.testing.assert_allclose(np.array(fns["Y2"](q, qd)), printed_Y2(q, qd), atol=1e-14)


def test_against_print_X(fns, rng):
    """The derived X equals the hand-corrected print and differs from the print exactly where it has typos."""
    for q, qd, a, ad, _, _ in _samples(rng):
        X = np.array(fns["X"](q, qd, a, ad))
        np.testing.assert_allclose(X, corrected_X(q, qd, a, ad), atol=1e-13)
        diff = np.abs(X - printed_X(q, qd, a, ad)) > 1e-12
        expected = np.array([[False, True, True, False, False], [False, True, True, False, False]])
        assert (diff == expected).all(), diff
