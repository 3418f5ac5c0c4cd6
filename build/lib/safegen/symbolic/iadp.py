"""Incremental ADP (chapters 6 and 7): the critic's sample, its policies and their stationarity.

Both chapters learn a critic V = W^T Phi(s) on a *known* nominal model that is affine in an increment
Delta (m inputs), with the regressor and utility

    Y = F + G Delta,   Theta = K + W(off + Delta) + cbar^2 ||Delta||^2                 (6.32), (7.42)

* chapter 6 (IADP regulation, s = x): F = grad(Phi)(x) x'_0, G = grad(Phi)(x) g_bar, K = x^T Q x,
  off = u_0, Delta = Delta_u: Y = grad(Phi)(g_bar Delta_u + x'_0) and the utility of (6.10) with
  W(u_0 + Delta_u) (6.11) and xi_o = cbar ||Delta_u||;
* chapter 7 (decoupled tracking, s = e_i): F = grad(Phi_i) A_i e_i, G = grad(Phi_i) B_i,
  K = e_i^T Q_i e_i, off = 0, Delta = Delta_u_ib: Y_i of (7.42) and r_i of (7.14)-(7.15).

W(u) = 2 sum_j int_0^u_j beta atanh(theta/beta) dtheta (6.11), (7.15) (R = 1 as printed), evaluated
overflow-safe in the pre-activation z (u = beta tanh z): W = 2 beta^2 (z tanh z - log cosh z).

**Policies.**  The Hamiltonian H(Delta) = Theta(Delta) + W^T Y(Delta) ((6.13), (7.17)) has

    dH/dDelta_j = 2 beta atanh((off_j + Delta_j)/beta) + 2 cbar^2 Delta_j + a_j,   a = G^T W.

* ``printed`` (policy 0): (6.34) Delta = -beta tanh(a/(2 beta)) - off, (7.45) the same with off = 0.
  These are the stationary points only for cbar = 0: (6.16) and (7.19) are derived as if xi_o did
  not depend on Delta (tests/test_iadp_identities.py measures the residual 2 cbar^2 Delta_j).
* ``consistent`` (policy 1): the stationary point itself.  With u = off + Delta = beta tanh z the
  condition is, per input, the scalar equation

      q(z) = z + k tanh z + b = 0,   k = cbar^2,  b = (a - 2 cbar^2 off)/(2 beta),

  q' = 1 + k sech^2 z in [1, 1 + k] (unique root, H strictly convex in Delta).  q is concave for
  z > 0 and convex for z < 0, and the root lies on the side of -b.  Newton's method started between
  the inflection point 0 and the root converges monotonically (on the concave side the tangent lies
  above q, so no iterate passes the root; likewise on the convex side).  The start is the larger of
  two lower bounds of |z*| (tanh z <= z gives |z*| >= |b|/(1 + k); |tanh| <= 1 gives
  |z*| >= |b| - k):  z_0 = -sign(b) max(|b|/(1 + k), |b| - k).  A fixed count NEWTON_STEPS of
  steps is generated (no data-dependent loop); the remaining residual is an output and is measured.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from .. import precision
from .critic import Basis, logcosh

#: Newton steps of the consistent policy (fixed count; tests measure the residual it leaves)
NEWTON_STEPS = 8
#: |u| / beta is clamped to 1 - U_CLAMP when W(u) is evaluated at an applied (filtered) command (the double
#: value; a kernel generated in another precision takes that type's, safegen.precision.TOLERANCES)
U_CLAMP = precision.TOLERANCES["U_CLAMP"].double

POLICIES = {"printed": 0, "consistent": 1}


def penalty_z(z, beta):
    """W(u) at u = beta tanh z (any sign): sum_j 2 beta_j^2 (z_j tanh z_j - log cosh z_j)."""
    return ca.sum1(2.0 * beta ** 2 * (z * ca.tanh(z) - logcosh(z)))


def penalty_closed(u, beta):
    """W(u) (6.11) in closed form: 2 beta u atanh(u/beta) + beta^2 log(1 - u^2/beta^2) (the printed (6.56))."""
    return ca.sum1(2.0 * beta * u * ca.atanh(u / beta) + beta ** 2 * ca.log(1.0 - u ** 2 / beta ** 2))


def newton_z(b, k, steps: int = NEWTON_STEPS):
    """Root of z + k tanh z + b = 0 by ``steps`` monotone Newton steps (module docstring)."""
    ab = ca.fabs(b)
    z = -ca.sign(b) * ca.fmax(ab / (1.0 + k), ab - k)
    for _ in range(steps):
        t = ca.tanh(z)
        z = z - (z + k * t + b) / (1.0 + k * (1.0 - t * t))
    return z


def newton_z_numeric(b: float, k: float, steps: int) -> float:
    """The same iteration in numpy (for tests)."""
    z = -np.sign(b) * max(abs(b) / (1.0 + k), abs(b) - k)
    for _ in range(steps):
        t = np.tanh(z)
        z = z - (z + k * t + b) / (1.0 + k * (1.0 - t * t))
    return float(z)


def policy(G, W, off, beta, cbar, pol, steps: int = NEWTON_STEPS) -> dict:
    """Delta (m), z with off + Delta = beta tanh z, and the stationarity residual dH/dDelta / (2 beta)."""
    a = G.T @ W
    z_pr = -a / (2.0 * beta)
    k = cbar ** 2
    b = (a - 2.0 * k * off) / (2.0 * beta)
    z_co = newton_z(b, k, steps)
    z = ca.if_else(pol > 0.5, z_co, z_pr)
    delta = beta * ca.tanh(z) - off
    resid = z + k * ca.tanh(z) + b          # = dH/dDelta / (2 beta) at the returned Delta
    return dict(delta=delta, z=z, resid=resid, a=a)


def sample(F, G, K, off, delta, z, beta, cbar):
    """Y = F + G Delta and Theta = K + W(off + Delta) + cbar^2 ||Delta||^2 with W in z form."""
    Y = F + G @ delta
    Theta = K + penalty_z(z, beta) + cbar ** 2 * ca.dot(delta, delta)
    return Y, Theta


def applied_z(u, beta):
    """z = atanh(u/beta) of an applied command, |u|/beta clamped to 1 - U_CLAMP (W finite on the box)."""
    clamp = precision.kernel_tolerance("U_CLAMP")
    r = ca.fmin(ca.fmax(u / beta, -(1.0 - clamp)), 1.0 - clamp)
    return 0.5 * (ca.log1p(r) - ca.log1p(-r))      # atanh r, from functions every embedded libm has


def eval_function(name: str, N: int, m: int) -> ca.Function:
    """``name(F, G, K, off, W, beta, cbar, policy) -> (Y, Theta, delta, z, resid)``: the policy
    (printed or consistent) at the current weights and the sample (Y, Theta) it produces."""
    F, G, K = ca.SX.sym("F", N), ca.SX.sym("G", N, m), ca.SX.sym("K")
    off, W = ca.SX.sym("off", m), ca.SX.sym("W", N)
    beta, cbar, pol = ca.SX.sym("beta", m), ca.SX.sym("cbar"), ca.SX.sym("policy")
    p = policy(G, W, off, beta, cbar, pol)
    Y, Th = sample(F, G, K, off, p["delta"], p["z"], beta, cbar)
    return ca.Function(name, [F, G, K, off, W, beta, cbar, pol],
                       [ca.densify(o) for o in (Y, Th, p["delta"], p["z"], p["resid"])],
                       ["F", "G", "K", "off", "W", "beta", "cbar", "policy"], ["Y", "Theta", "delta", "z", "resid"])


def applied_function(name: str, N: int, m: int) -> ca.Function:
    """``name(F, G, K, off, u, beta, cbar) -> (Y, Theta)``: the sample of an applied command u
    (e.g. the safety filter's u_s), Delta = u - off."""
    F, G, K = ca.SX.sym("F", N), ca.SX.sym("G", N, m), ca.SX.sym("K")
    off, u = ca.SX.sym("off", m), ca.SX.sym("u", m)
    beta, cbar = ca.SX.sym("beta", m), ca.SX.sym("cbar")
    delta = u - off
    Y, Th = sample(F, G, K, off, delta, applied_z(u, beta), beta, cbar)
    return ca.Function(name, [F, G, K, off, u, beta, cbar], [ca.densify(Y), ca.densify(Th)],
                       ["F", "G", "K", "off", "u", "beta", "cbar"], ["Y", "Theta"])


def hamiltonian(F, G, K, off, delta, W, beta, cbar):
    """H(Delta) = K + W(off + Delta) (closed form (6.11)) + cbar^2 ||Delta||^2 + W^T (F + G Delta)."""
    u = off + delta
    return K + penalty_closed(u, beta) + cbar ** 2 * ca.dot(delta, delta) + ca.dot(W, F + G @ delta)


# ------------------------------------------------------------------ model terms
def regulation_terms(basis: Basis, n: int, m: int) -> tuple[ca.Function, dict]:
    """Chapter 6: (x, x'_0, g_bar, Q) -> (F, G, K) with F = grad(Phi) x'_0, G = grad(Phi) g_bar, K = x'Qx."""
    x = basis.s
    xd0 = ca.SX.sym("xdot0", n)
    gbar = ca.SX.sym("gbar", n * m)            # row-major n x m
    Gb = ca.reshape(gbar, m, n).T
    Q = ca.SX.sym("Q", n)
    dphi = basis.jacobian()
    F, G, K = dphi @ xd0, dphi @ Gb, ca.dot(Q * x, x)
    syms = dict(x=x, xdot0=xd0, gbar=gbar, Q=Q)
    return F, G, K, syms


def tracking_terms(basis: Basis):
    """Chapter 7, one joint: (e, k1, k2, gbar, Q) -> (F, G, K) of the error subsystem (7.13):
    A = [[0, 1], [-k1, -k2]], B = [0, gbar]; F = grad(Phi) A e, G = grad(Phi) B, K = e' diag(Q) e."""
    e = basis.s
    k1, k2, gb = ca.SX.sym("k1"), ca.SX.sym("k2"), ca.SX.sym("gbar")
    Q = ca.SX.sym("Q", 2)
    A = ca.vertcat(ca.horzcat(0, 1), ca.horzcat(-k1, -k2))
    B = ca.vertcat(0, gb)
    dphi = basis.jacobian()
    F, G, K = dphi @ (A @ e), dphi @ B, ca.dot(Q * e, e)
    return F, G, K, dict(e=e, k1=k1, k2=k2, gbar=gb, Q=Q)


def tracking_basis() -> Basis:
    """Phi_i(e_i) = [e1^2, e2^2, e1 e2, e2^3] (Sec. 7.5)."""
    from .critic import monomial_basis

    e = ca.SX.sym("e", 2)
    return monomial_basis(e, [(1, (2, 0)), (1, (0, 2)), (1, (1, 1)), (1, (0, 3))], state_names=("e1", "e2"))
