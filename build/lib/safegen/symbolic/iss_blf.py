"""ISS-PS-BLF of chapter 3: the barrier (3.15), its gain P (3.16), the stabilising term and
the incremental law (3.21) -- as CasADi expressions, derived rather than transcribed.

Per task coordinate i, with lower/upper bounds eps_lo_i, eps_hi_i > 0 (set -eps_lo < e1 < eps_hi):

    s_i  = eps_hi_i eps_lo_i / ((eps_hi_i - e1_i)(eps_lo_i + e1_i))      (smooth on the set)
    w_i  = s_i e1_i,   V1 = 1/2 sum_i w_i^2                                  (3.15)
    dV1/de1_i = w_i dw_i/de1_i = e1_i (s_i dw_i/de1_i) =: e1_i p_i             (3.16)

so P = diag(s_i dw_i/de1_i) is obtained by differentiating w (no division by e1, smooth at 0); the
printed closed form p_i = (eps_hi^3 eps_lo^3 + eps_hi^2 eps_lo^2 e^2)/((eps_hi - e)^3 (eps_lo + e)^3)
is a test (tests/test_iss_blf.py), as is dV1/de1 = e1^T P.

Backstepping (Sec. 3.3): z = p_d' - P^{-1} L1 e1, e2 = x2 - z, z' by the chain rule along the
trajectory (e1' = x2 - p_d'), and the desired acceleration

    v = z' - L2 e2 - P e1           so that  Delta_u = g_bar^+ (v - x2dot_0)     (3.21)

(the notation v is that of the proof of Lemma 3.1, (3.26)).
"""
from __future__ import annotations

import casadi as ca


def barrier_scale(e1: ca.SX, eps_lo: ca.SX, eps_hi: ca.SX) -> ca.SX:
    """s(e1) with w = s e1 the barrier coordinate of (3.15); elementwise."""
    return eps_hi * eps_lo / ((eps_hi - e1) * (eps_lo + e1))


def blf_value(e1: ca.SX, eps_lo: ca.SX, eps_hi: ca.SX) -> ca.SX:
    """V1 of (3.15)."""
    w = barrier_scale(e1, eps_lo, eps_hi) * e1
    return 0.5 * ca.sumsqr(w)


def blf_gain(e1: ca.SX, eps_lo: ca.SX, eps_hi: ca.SX) -> ca.SX:
    """diag of P (3.16), derived: p_i = s_i d(s_i e1_i)/de1_i (e1 may be any expression)."""
    e = ca.SX.sym("e", e1.numel())
    s = barrier_scale(e, eps_lo, eps_hi)
    dw = ca.diag(ca.jacobian(s * e, e))  # w_i depends on e_i only
    return ca.substitute(s * dw, e, e1)


def printed_gain(e1: ca.SX, eps_lo: ca.SX, eps_hi: ca.SX) -> ca.SX:
    """p_i as printed in (3.16) (kept for the test that compares it with the derived one)."""
    return (eps_hi**3 * eps_lo**3 + eps_hi**2 * eps_lo**2 * e1**2) / ((eps_hi - e1)**3 * (eps_lo + e1)**3)


def law(x1: ca.SX, x2: ca.SX, ref: ca.SX, eps_lo: ca.SX, eps_hi: ca.SX, L1: ca.SX, L2: ca.SX) -> dict:
    """e1, e2, z, z', v, V1, P of Sec. 3.3 for task dimension m = x1.numel().

    ``ref = [p_d, p_d', p_d'']``; gains L1, L2 are the diagonals.
    """
    m = x1.numel()
    pd, pd_d, pd_dd = ref[:m], ref[m:2 * m], ref[2 * m:3 * m]
    e1 = x1 - pd
    e = ca.SX.sym("e", m)                      # e1 as a symbol, for the chain rule
    Pe = blf_gain(e, eps_lo, eps_hi)
    ze = pd_d - L1 * e / Pe
    e1_dot = x2 - pd_d
    # z depends on time through e1 and p_d': chain rule along the trajectory
    z_dot = ca.substitute(ca.jacobian(ze, e) @ e1_dot + ca.jacobian(ze, pd_d) @ pd_dd, e, e1)
    z = ca.substitute(ze, e, e1)
    P = ca.substitute(Pe, e, e1)
    e2 = x2 - z
    v = z_dot - L2 * e2 - P * e1
    return dict(e1=e1, e2=e2, z=z, z_dot=z_dot, v=v, P=P, V1=blf_value(e1, eps_lo, eps_hi))
