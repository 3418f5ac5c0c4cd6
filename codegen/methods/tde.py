"""The time-delay-estimation (incremental-system) layer shared by chapters 3, 6 and 7.

For x2' = f + g u + g d and a chosen constant g_bar (m x nu, full row rank), time-delayed data give
h_hat = g_bar^+ x2'_0 - u_0 (3.6) and the incremental system x2' = x2'_0 + g_bar Delta_u + g_bar xi
(3.7); a controller picks Delta_u and applies u = u_0 + Delta_u (3.22).  In discrete time the
delayed pair (x2'_0, u_0) is (the latest acceleration sample, the command held while it was
produced): u_0 = u_(k-1).  The acceleration is either measured (simulation truth at t_k^-) or
obtained by backward differences of measured positions (:func:`differentiate`).

Pieces (Python here; the C twins are the macros of ``templates/tde.j2``):

* :func:`pinv_kernel` -- CasADi Function g_bar (row-major) -> g_bar^+ = g_bar^T (g_bar g_bar^T)^-1;
* :func:`nullspace` -- N = I - g_bar^+ g_bar, the orthogonal projector onto the null space of g_bar
  (g_bar N = 0: an input N z changes no task-space acceleration the incremental model predicts);
* :func:`differentiate` -- v_k = c v_(k-1) + (1 - c)(p_k - p_(k-1))/h, a_k = c a_(k-1) + (1 - c)(v_k -
  v_(k-1))/h with c = e^{-h/T_f} (T_f = 0: c = 0, plain differences; the filter is exact for a
  piecewise-constant input), at rest before the first sample (v_0 = a_0 = 0);
* :func:`synchronise` -- the u_0 that belongs to a differentiated x2'_0 (below);
* :func:`check_gbar` -- the full-row-rank declaration check.

**Synchronised delayed pair** (``tde_sync = 1``, with ``tde_source = 1``).  The differentiator is the
linear filter ``a_k = F(z) (1 - z^-1)^2 p_k / h^2`` with ``F = ((1 - c) / (1 - c z^-1))^2``.  Under the
zero-order hold, ``(1 - z^-1)^2 p_k / h^2 = (a(t_(k-1)) + a(t_(k-2))) / 2`` exactly for constant f, g
(p_k - 2 p_(k-1) + p_(k-2) = h^2 (a_(k-1) + a_(k-2)) / 2), i.e. the estimate is F applied to
``f + g (u_(k-1) + u_(k-2)) / 2``.  The input of the same instant is therefore
``u_0 = F(z) (u_(k-1) + u_(k-2)) / 2`` -- the same two first-order stages on the same samples.  With it
h_hat = g_bar^+ x2'_0 - u_0 = F[g_bar^+ (f + g u) - u] is a filtered estimate of the lumped term, and the
loop u_k = u_0 + Delta_u feeds u back only through (I - g_bar^+ g) F, a contraction where the TDE
condition holds; without it (u_0 = u_(k-1), the printed pairing) the feedback is an integrator closed
through the lag of F, unstable once T_f is a few samples (README, chapter 3).  This is the
synchronisation of incremental nonlinear dynamic inversion with filtered measurements.  Default
``tde_sync = 0`` in every method: without a filter the printed pairing measures slightly better
(the averaging adds half a sample of delay); use 1 with any ``diff_filter`` > 0.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from ..errors import DeclarationError
from ..params import Param, scalar


def pinv_kernel(name: str, m: int, nu: int) -> ca.Function:
    """``name(gbar) -> gpinv``: gbar is the row-major m x nu matrix, gpinv (nu x m) column-major."""
    g = ca.SX.sym("gbar", m * nu)
    G = ca.reshape(g, nu, m).T
    return ca.Function(name, [g], [ca.densify(pseudo_inverse(G))], ["gbar"], ["gpinv"])


def pseudo_inverse(G: ca.SX) -> ca.SX:
    """g_bar^+ = g_bar^T (g_bar g_bar^T)^-1 of a full-row-rank g_bar (3.5)."""
    return G.T @ ca.inv(G @ G.T)


def nullspace(G: ca.SX) -> ca.SX:
    """N = I - g_bar^+ g_bar (nu x nu, symmetric) of the m x nu matrix G, from :func:`pseudo_inverse`."""
    return ca.SX.eye(G.shape[1]) - pseudo_inverse(G) @ G


def synchronise(u_raw: np.ndarray, u_raw_prev: np.ndarray, y1_prev: np.ndarray, y2_prev: np.ndarray,
                c: float) -> tuple[np.ndarray, np.ndarray]:
    """u_0 synchronised with :func:`differentiate` (module doc): ``x = (u_raw + u_raw_prev) / 2``,
    ``y1 = c y1_prev + (1 - c) x``, ``y2 = c y2_prev + (1 - c) y1``; returns (y1, y2), u_0 = y2.
    ``u_raw`` is the u_0 of the printed pairing (the command held over the last period)."""
    x = 0.5 * (u_raw + u_raw_prev)
    y1 = c * y1_prev + (1.0 - c) * x
    y2 = c * y2_prev + (1.0 - c) * y1
    return y1, y2


def sync_param(default: int, inputs: str, eq: str) -> Param:
    """The ``tde_sync`` switch of a TDE method (module doc); ``inputs`` names its delayed inputs."""
    return Param("tde_sync", default, "-", f"1: {inputs} synchronised with the differentiated accelerations "
                 "(F(z) (u_(k-1) + u_(k-2)) / 2, tde.synchronise); 0: the printed pairing u_0 = u_(k-1) "
                 "(tde_source = 1 only; use 1 with diff_filter > 0)", eq, integer=True, low=0, high=1,
                 choices=(("printed", 0), ("synchronised", 1)))


def sync_enabled(values) -> bool:
    """Whether the delayed inputs are synchronised: ``tde_sync = 1`` with differentiated accelerations."""
    return int(scalar(values, "tde_source")) == 1 and int(scalar(values, "tde_sync")) == 1


def check_gbar(values, name: str, m: int, nu: int, model_name: str) -> None:
    G = np.asarray(values[name], float).reshape(m, nu)
    sv = np.linalg.svd(G, compute_uv=False)
    if m > nu or sv.min() <= 1e-9 * max(sv.max(), 1e-300):
        raise DeclarationError(f"{model_name}: {name} must have full row rank {m} (it is used through its "
                               f"pseudo-inverse g^T (g g^T)^-1); singular values {sv.tolist()}")


def filter_coefficient(h: float, tf: float) -> float:
    return float(np.exp(-h / tf)) if tf > 0 else 0.0


def differentiate(p: np.ndarray, p_prev: np.ndarray, vel_prev: np.ndarray, acc_prev: np.ndarray, h: float,
                  c: float, first: bool) -> tuple[np.ndarray, np.ndarray]:
    """(velocity, acceleration) estimates by filtered backward differences (see module doc)."""
    if first:
        return np.zeros_like(p), np.zeros_like(p)
    vel = c * vel_prev + (1.0 - c) * ((p - p_prev) / h)
    acc = c * acc_prev + (1.0 - c) * ((vel - vel_prev) / h)
    return vel, acc
