"""HO-CBF and CLF rows by Lie derivatives of a declared control-affine plant (Ch. 4, reused by Ch. 6).

For ``xdot = f(x) + g(x) u`` (``f = xdot|_{u=0}``, ``g = d xdot / du``, both derived by CasADi from
the declared plant; a plant that is not affine in u is refused) and a barrier ``h(x)`` of relative
degree 2 (``L_g h = 0``, ``L_g L_f h != 0``):

* HO-CBF condition (4.3) with r = 2, i.e. (4.12b) / (4.15c) / (6.53)::

      phi(x, u; alpha) = L_g L_f h u + L_f^2 h + alpha_1 L_f h + alpha_2 h >= 0,

  affine in u: ``xi = [L_f h, h]`` is the vector of (4.3), and Psi of (4.13) is ``-xi`` (with the
  printed components Psi_1 = F' v_x - v_y = -h', the text's "smaller alpha^T Psi, larger ACS" holds
  only for Psi = -xi: the constraint reads ``L_g L_f h u >= -L_f^2 h + alpha^T Psi``).
* Sampled-data row: the controller holds u over a period T (zero-order hold), but (4.3) is a
  continuous-time condition.  ``phi`` is also required at the end of the hold interval to first
  order, ``phi + T dphi/dt >= 0``, with ``dphi/dt = d phi/dx (f + g u)`` along the flow with u held:
  ``dphi/dt = R(x, u) + alpha_1 (L_f^2 h + L_g L_f h u) + alpha_2 L_f h`` where
  ``R = d(L_g L_f h u + L_f^2 h)/dx (f + g u)``.  R must be affine in u (true when L_g L_f h does not
  depend on the states u drives directly, e.g. for (4.1) and any h(p)); otherwise the declaration is
  refused.  With ``R = R_b(x) + R_a(x) u`` both rows are affine in u and linear in alpha, so alpha can
  be chosen at run time (the coefficient LP (4.14)) without regenerating code.
* CLF (4.5b) / (4.12c): ``L_f V + L_g V u + c_2 V <= nu``.

Everything here is symbolic; :func:`hocbf_function` and :func:`clf_function` wrap the terms as CasADi
Functions that are generated to C.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import DeclarationError


def affine_split(xdot: ca.SX, x: ca.SX, u: ca.SX) -> tuple[ca.SX, ca.SX]:
    """``(f, g)`` with ``xdot = f(x) + g(x) u``; refuses a plant that is not affine in u."""
    g = ca.jacobian(xdot, u)
    if ca.depends_on(g, u):
        raise DeclarationError("HO-CBF rows need a control-affine plant: d xdot/du depends on u")
    f = ca.substitute(xdot, u, ca.DM.zeros(u.shape[0]))
    return f, g


def _is_zero(e: ca.SX, syms: list[ca.SX], rng: np.random.Generator, what: str) -> bool:
    """Structurally zero, or zero to rounding on random points (for expressions CasADi did not simplify)."""
    e = ca.simplify(e)
    if e.nnz() == 0 or e.is_zero():
        return True
    fn = ca.Function("z", syms, [e])
    for _ in range(20):
        vals = [rng.uniform(-2.0, 2.0, size=s.shape) for s in syms]
        if np.max(np.abs(np.asarray(fn(*vals), float)), initial=0.0) > 1e-12:
            return False
    return True


@dataclass(frozen=True)
class HoCbfTerms:
    """Lie-derivative terms of a relative-degree-2 barrier (see the module docstring)."""

    h: ca.SX
    Lfh: ca.SX
    LgLfh: ca.SX      # 1 x nu
    Lf2h: ca.SX
    Ra: ca.SX         # 1 x nu: d(L_g L_f h u + L_f^2 h)/dt = Rb + Ra u
    Rb: ca.SX

    def phi(self, u, alpha) -> ca.SX:
        """(4.3) with r = 2: L_g L_f h u + L_f^2 h + alpha_1 L_f h + alpha_2 h."""
        return self.LgLfh @ u + self.Lf2h + alpha[0] * self.Lfh + alpha[1] * self.h

    def phi_dot(self, u, alpha) -> ca.SX:
        """d phi / dt along the flow with u held (the sampled-data row's first-order term)."""
        return self.Rb + self.Ra @ u + alpha[0] * (self.Lf2h + self.LgLfh @ u) + alpha[1] * self.Lfh


def hocbf_terms(xdot: ca.SX, x: ca.SX, u: ca.SX, h: ca.SX, params: list[ca.SX] = (),
                seed: int = 0) -> HoCbfTerms:
    """Derive the terms of (4.3) (r = 2) and of the sampled-data row for barrier ``h(x, params)``."""
    if h.numel() != 1:
        raise DeclarationError("a barrier h(x) must be scalar")
    f, g = affine_split(xdot, x, u)
    rng = np.random.default_rng(seed)
    syms = [x, *params]
    dh = ca.jacobian(h, x)
    Lgh = dh @ g
    if not _is_zero(Lgh, syms, rng, "Lgh"):
        raise DeclarationError("the barrier has relative degree 1 (L_g h != 0); HO-CBF rows here are for r = 2")
    Lfh = dh @ f
    dLfh = ca.jacobian(Lfh, x)
    LgLfh = dLfh @ g
    if _is_zero(LgLfh, syms, rng, "LgLfh"):
        raise DeclarationError("L_g L_f h = 0 everywhere: the barrier's relative degree is above 2")
    Lf2h = dLfh @ f
    r_expr = LgLfh @ u + Lf2h
    R = ca.jacobian(r_expr, x) @ (f + g @ u)
    Ra = ca.jacobian(R, u)
    if ca.depends_on(Ra, u):
        raise DeclarationError("d/dt (L_g L_f h u + L_f^2 h) is not affine in u: the sampled-data row "
                               "would not be linear; use a plant/barrier pair where L_g L_f h does not depend "
                               "on the directly actuated states")
    Rb = ca.substitute(R, u, ca.DM.zeros(u.shape[0]))
    return HoCbfTerms(h=h, Lfh=Lfh, LgLfh=LgLfh, Lf2h=Lf2h, Ra=Ra, Rb=Rb)


def hocbf_function(name: str, terms: HoCbfTerms, x: ca.SX, params: list[tuple[str, ca.SX]] = ()) -> ca.Function:
    """``name(x, params...) -> (h, Lfh, LgLfh, Lf2h, Ra, Rb)`` (dense)."""
    ins = [x, *[s for _, s in params]]
    outs = [terms.h, terms.Lfh, terms.LgLfh, terms.Lf2h, terms.Ra, terms.Rb]
    return ca.Function(name, ins, [ca.densify(o) for o in outs], ["x", *[n for n, _ in params]],
                       ["h", "Lfh", "LgLfh", "Lf2h", "Ra", "Rb"])


def clf_terms(xdot: ca.SX, x: ca.SX, u: ca.SX, V: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
    """``(V, L_f V, L_g V)`` of (4.5b) / (4.12c)."""
    f, g = affine_split(xdot, x, u)
    dV = ca.jacobian(V, x)
    return V, dV @ f, dV @ g


# ---------------------------------------------------------------- numeric rows
def hocbf_rows(terms: dict, alpha: np.ndarray, T: float, sampled: bool, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``a u >= b`` of (4.3) at the sample and, with ``sampled``, at the end of the hold interval.

    ``terms`` holds numeric h, Lfh, LgLfh, Lf2h, Ra, Rb.  Returns ``(A, b)`` (2 rows; without
    ``sampled`` the second row repeats the first).  ``margin`` is added to both right-hand sides.
    The C template computes the same numbers in the same order.
    """
    h, Lfh, Lf2h, Rb = (float(np.asarray(terms[k]).reshape(-1)[0]) for k in ("h", "Lfh", "Lf2h", "Rb"))
    LgLfh = np.asarray(terms["LgLfh"], float).reshape(-1)
    Ra = np.asarray(terms["Ra"], float).reshape(-1)
    a0 = LgLfh.copy()
    c0 = Lf2h + alpha[0] * Lfh + alpha[1] * h
    if sampled:
        a1 = LgLfh + T * (Ra + alpha[0] * LgLfh)
        c1 = c0 + T * (Rb + alpha[0] * Lf2h + alpha[1] * Lfh)
    else:
        a1, c1 = a0.copy(), c0
    return np.stack([a0, a1]), np.array([margin - c0, margin - c1])
