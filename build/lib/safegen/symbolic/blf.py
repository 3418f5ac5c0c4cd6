"""Asymmetric barrier Lyapunov function and backstepping step 1 of Sec. 2.4.

Per joint i, with the indicator p(e) = 1 for e > 0 and 0 otherwise (2.11), the active bound is
``k_i = kb_i`` for ``e1_i > 0`` and ``k_i = ka_i`` otherwise, and

    V1 = 1/2 sum_i e1_i^2 / (k_i^2 - e1_i^2)                                   (2.27)
    alpha_i = yd_dot_i - k1_i (k_i^2 - e1_i^2)^2 e1_i                          (2.31)
    L = sum_i k_i^2 e1_i e2_i / (k_i^2 - e1_i^2)^2                             (after 2.31)
    dV1/dt = -sum_i k1_i k_i^2 e1_i^2 + L = -e1^T K1 e1 + L                     (2.32)

Note on (2.31): the printed vector form writes ``(k_b^T k_b - e1^T e1)^2 k1 e1``, i.e. norms of the
whole vectors.  That does not make (2.30) negative semi-definite for n > 1 (each joint's term has
its own ``k_i^2 - e1_i^2`` denominator); the per-joint form above is what (2.32) requires and is
what is implemented (``tests/test_blf_identities.py`` checks (2.32) for it).
"""
from __future__ import annotations

import casadi as ca


def active_bound(e1: ca.SX, ka: ca.SX, kb: ca.SX) -> ca.SX:
    """k_i = kb_i if e1_i > 0 else ka_i  (indicator p(e) of (2.11))."""
    return ca.if_else(e1 > 0, kb, ka)


def blf_value(e1: ca.SX, ka: ca.SX, kb: ca.SX) -> ca.SX:
    """V1(e1) of (2.27), finite only for -ka < e1 < kb."""
    k = active_bound(e1, ka, kb)
    return 0.5 * ca.sum1(e1**2 / (k**2 - e1**2))


def stabilising_function(e1: ca.SX, yd_dot: ca.SX, k1: ca.SX, ka: ca.SX, kb: ca.SX) -> ca.SX:
    """alpha of (2.31), per joint: yd_dot - k1 (k^2 - e1^2)^2 e1 (k1 given as the diagonal)."""
    k = active_bound(e1, ka, kb)
    return yd_dot - k1 * (k**2 - e1**2) ** 2 * e1


def blf_gradient_weights(e1: ca.SX, ka: ca.SX, kb: ca.SX) -> ca.SX:
    """b_i = k_i^2 e1_i / (k_i^2 - e1_i^2)^2 = dV1/de1_i, so that L = b^T e2."""
    k = active_bound(e1, ka, kb)
    return k**2 * e1 / (k**2 - e1**2) ** 2


def cross_term(e1: ca.SX, e2: ca.SX, ka: ca.SX, kb: ca.SX) -> ca.SX:
    """L = sum_i k_i^2 e1_i e2_i / (k_i^2 - e1_i^2)^2  (defined after (2.31))."""
    return ca.dot(blf_gradient_weights(e1, ka, kb), e2)


def pinv_cross_term(e2: ca.SX, L: ca.SX, delta: ca.SX) -> ca.SX:
    """(e2^T)^+ L made safe at e2 -> 0:  e2 L / (e2^T e2 + delta^2)   (term of (2.42)).

    For e2 != 0 and delta = 0 this is the Moore-Penrose form e2 L / ||e2||^2.  Since L = b^T e2 the
    exact form is the projection of b on e2: bounded by ||b|| but discontinuous at e2 = 0.  The
    regularised form is smooth, and leaves in dV/dt the residual L delta^2 / (||e2||^2 + delta^2),
    of magnitude at most ||b|| delta / 2.  With delta = 0 it is the exact Moore-Penrose inverse,
    whose value at e2 = 0 is 0.
    """
    den = ca.dot(e2, e2) + delta**2
    return ca.if_else(den > 0, e2 * L / den, ca.SX.zeros(e2.shape))
