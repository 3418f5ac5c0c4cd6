"""The safety-QP layer shared by chapter 4 (4.12), (4.15) and chapter 6 (6.53).

* :class:`SafetyQP` -- a dense QP ``min 1/2 z'Hz + g'z  s.t.  lba <= A z <= uba,  lbx <= z <= ubx`` of
  fixed size (``nz`` variables, ``nrow`` rows), solved by CasADi's active-set solver ``qrqp``.  qrqp
  is chosen because CasADi generates it as self-contained C99 without heap (``ca.conic`` +
  ``CodeGenerator``); the generated function returns 0 on success, 4 when no search direction is
  found and -1 otherwise (e.g. ``max_iter`` reached), which the template reads as the solver flag.
  Options: no printing, ``max_iter = QP_MAX_ITER`` (a static bound on the work per step), tolerances
  ``constr_viol_tol = dual_inf_tol`` = the tolerance ``QP_TOL`` of the precision being generated
  (CasADi's default 1e-8 in double; :mod:`safegen.precision`).
* Rows are scaled to unit norm before the solve (:func:`normalise_rows`): qrqp cycles to
  ``max_iter`` on nearly parallel rows of very different scale (measured on the sampled-data row
  pair of ``cbf_reach_avoid``), and unit rows also make one feasibility tolerance meaningful.
* Infeasibility is decided by the layer, not by the solver's flag (qrqp reports an infeasible problem
  as "no search direction" or as reaching max_iter, like other failures): a solution is accepted when
  the flag is 0 and every row and bound holds within ``feas_tol`` (:func:`max_violation`).  Otherwise
  the caller applies the braking command of Remark 4.1 (:func:`braking_command`) and reports
  ``status.BRAKING`` -- never the nominal command.
* :func:`alpha_lp` -- the coefficient optimisation (4.14), solved exactly over its boundary candidates.

The C twins of these functions are the macros of ``templates/cbf.j2``; they compute the same numbers
in the same order.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

#: static bound on qrqp's active-set iterations per control step
QP_MAX_ITER = 100
#: rows with ||a|| below this are constant rows (checked directly, not passed to the solver)
ROW_NORM_MIN = 1e-12
#: candidate values of the alpha LP within ALPHA_TIE_RTOL * scale of the best are ties (first wins):
#: C and Python could otherwise pick different candidates on rounding when two are equally good.
ALPHA_TIE_RTOL = 1e-12


class SafetyQP:
    """A fixed-size dense QP solved by qrqp (see the module docstring)."""

    def __init__(self, nz: int, nrow: int):
        self.nz, self.nrow = int(nz), int(nrow)

    def function(self, name: str) -> ca.Function:
        from . import precision

        tol = precision.kernel_tolerance("QP_TOL")   # the precision being generated (1e-8 in double)
        opts = {"print_iter": False, "print_header": False, "print_info": False, "max_iter": QP_MAX_ITER,
                "error_on_fail": False, "constr_viol_tol": tol, "dual_inf_tol": tol}
        return ca.conic(name, "qrqp", {"h": ca.Sparsity.dense(self.nz, self.nz),
                                       "a": ca.Sparsity.dense(self.nrow, self.nz)}, opts)


def solve(fn: ca.Function, H, g, A, lba, uba, lbx, ubx) -> tuple[np.ndarray, int]:
    """Reference solve with the CasADi Function ``fn``: ``(z, flag)``, flag 0 = converged."""
    nz = fn.size1_in(1)
    out = fn(H, g, A, lba, uba, lbx, ubx, np.zeros(nz), np.zeros(nz), np.zeros(fn.size1_in(3)), [], [])
    z = np.asarray(out[0], float).reshape(-1)
    return z, (0 if fn.stats().get("success", False) else 1)


def normalise_rows(A: np.ndarray, lb: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """Rows ``A z >= lb`` scaled to unit norm.

    A row with ``||a|| < ROW_NORM_MIN`` is constant: it holds for every z iff ``lb <= 0`` (then it is
    replaced by the inactive row ``0 z >= -inf``); otherwise the problem is infeasible (third result
    False).  Python twin of ``sg_normalise_rows`` in ``cbf.j2``.
    """
    A = np.array(A, float)
    lb = np.array(lb, float)
    ok = True
    for i in range(A.shape[0]):
        nrm = _norm(A[i])
        if nrm < ROW_NORM_MIN:
            if lb[i] > 0.0:
                ok = False
            A[i] = 0.0
            lb[i] = -np.inf
        else:
            A[i] = A[i] / nrm
            lb[i] = lb[i] / nrm
    return A, lb, ok


def _norm(a: np.ndarray) -> float:
    """sqrt of the sum of squares in index order (the C loop's order)."""
    s = 0.0
    for v in a:
        s += float(v) * float(v)
    return math.sqrt(s)


def max_violation(A, lba, uba, lbx, ubx, z) -> float:
    """Largest violation of ``lba <= A z <= uba`` and ``lbx <= z <= ubx`` (0 if all hold)."""
    viol = 0.0
    for i in range(A.shape[0]):
        r = 0.0
        for j in range(A.shape[1]):
            r += float(A[i, j]) * float(z[j])
        viol = max(viol, lba[i] - r, r - uba[i])
    for j in range(len(z)):
        viol = max(viol, lbx[j] - z[j], z[j] - ubx[j])
    return float(viol)


def braking_command(v: np.ndarray, u_max: np.ndarray, T: float) -> np.ndarray:
    """Remark 4.1: maximum deceleration, per axis ``u = -clip(v / T, -u_max, u_max)``.

    Each axis decelerates at its bound until the velocity would reverse within the hold interval;
    then it stops exactly at the end of the interval (no reversal, no chattering at rest).
    """
    out = np.zeros(len(v))
    for i in range(len(v)):
        a = -v[i] / T
        out[i] = min(max(a, -u_max[i]), u_max[i])
    return out


# ----------------------------------------------------------------- alpha LP (4.14)
def alpha_lp(h: float, Lfh: float, amin: float, abar: float, guard: bool):
    """Exact solution of the coefficient optimisation (4.14) at the current state, or None.

    (4.14): min alpha^T Psi with Psi = -xi = -[L_f h, h] (module docstring of ``symbolic/cbf.py``),
    i.e. max ``J = alpha_1 L_f h + alpha_2 h`` -- the slack of (4.3), the offset of the ACS (Fig. 4.4) --
    over ``amin <= alpha_1, alpha_2 <= abar`` (the open bounds 0 < alpha < alpha_bar of (4.14b) made
    closed: the supremum at alpha -> 0 is not attained) and ``alpha_1^2 >= 4 alpha_2`` (4.14c: real
    negative roots, Remark 4.7).

    ``guard`` adds recursive safety under a time-varying alpha: with the roots l_min <= l_max of
    s^2 + alpha_1 s + alpha_2 = (s + l_min)(s + l_max), (4.3) is (d/dt + l_min) psi >= 0 with
    psi = L_f h + l_max h, and h stays >= 0 while psi >= 0.  Without the guard the LP drives alpha
    towards 0 whenever the robot approaches (L_f h < 0), which removes the braking from (4.3)
    (measured: the robot crosses the obstacle).  The guard requires psi(x_k) >= 0 for the chosen
    alpha, i.e. l_max >= rho := -L_f h / h; the alpha of the previous period satisfies it again at
    the next sample whenever (4.3) held in between, so the LP stays feasible.

    The feasible set is {a1 in [a1_lo, abar], amin <= a2 <= U(a1)} with U nondecreasing:
    U = min(abar, a1^2/4) without an active guard, and with rho > 0 U = min(abar, rho (a1 - rho)) on
    [rho, 2 rho) (the tangent of a1^2/4 at 2 rho) and min(abar, a1^2/4) from 2 rho on.  For h > 0 the
    optimum has a2 = U(a1), and J(a1) = Lfh a1 + h U(a1) is convex on every piece, so the maximum is
    at a breakpoint: a1 in {a1_lo, 2 rho, rho + abar/rho, 2 sqrt(abar), abar}.  Returns None when
    h <= 0 or the set is empty (the caller keeps the previous alpha).
    """
    if not (h > 0.0) or not (abar >= amin) or not (amin > 0.0):
        return None
    rho = -Lfh / h if (guard and Lfh < 0.0) else 0.0

    def upper(a1: float) -> float:
        if rho > 0.0 and a1 < 2.0 * rho:
            u = rho * (a1 - rho)
        else:
            u = 0.25 * a1 * a1
        return u if u < abar else abar

    if rho > 0.0 and amin < rho * rho:
        lo = rho + amin / rho
    else:
        lo = 2.0 * math.sqrt(amin)
    if lo < amin:
        lo = amin
    if lo > abar:
        return None
    cands = [lo, abar, 2.0 * math.sqrt(abar)]
    if rho > 0.0:
        cands += [2.0 * rho, rho + abar / rho]
    vals = []
    for a1 in cands:
        if a1 < lo or a1 > abar:
            vals.append(None)
            continue
        a2 = upper(a1)
        if a2 < amin:
            vals.append(None)
            continue
        vals.append((Lfh * a1 + h * a2, a1, a2))
    best = -math.inf
    for v in vals:
        if v is not None and v[0] > best:
            best = v[0]
    if best == -math.inf:
        return None
    tie = ALPHA_TIE_RTOL * abar * (abs(Lfh) + abs(h))
    for v in vals:
        if v is not None and v[0] >= best - tie:
            return np.array([v[1], v[2]])
    return None


def alpha_lp_grid(h: float, Lfh: float, amin: float, abar: float, guard: bool, n: int = 401):
    """Brute force of :func:`alpha_lp` on an n x n grid (for tests): best (J, a1, a2) or None."""
    best = None
    g = np.linspace(amin, abar, n)
    A1, A2 = np.meshgrid(g, g, indexing="ij")
    feas = A1 * A1 >= 4.0 * A2
    if guard:
        lmax = 0.5 * (A1 + np.sqrt(np.maximum(A1 * A1 - 4.0 * A2, 0.0)))
        feas &= Lfh + lmax * h >= 0.0
    if not np.any(feas) or not h > 0:
        return None
    J = np.where(feas, A1 * Lfh + A2 * h, -np.inf)
    i = np.unravel_index(np.argmax(J), J.shape)
    best = (float(J[i]), float(A1[i]), float(A2[i]))
    return best


# ------------------------------------------------------- exact small-QP fallback
#: feasibility / dual tolerances of the enumeration (rows have unit norm, so absolute values)
ENUM_TOL = 1e-9
#: a (reduced) KKT matrix pivot below ENUM_PIVOT * (1 + its diagonal) marks dependent active rows
ENUM_PIVOT = 1e-12


def _chol_inplace(M: np.ndarray, n: int) -> bool:
    """Lower Cholesky factor of the leading n x n block of M in place (C loop order); False if not PD."""
    for j in range(n):
        d = M[j, j]
        for k in range(j):
            d -= M[j, k] * M[j, k]
        if not d > ENUM_PIVOT * (1.0 + abs(M[j, j])):
            return False
        d = math.sqrt(d)
        M[j, j] = d
        for i in range(j + 1, n):
            v = M[i, j]
            for k in range(j):
                v -= M[i, k] * M[j, k]
            M[i, j] = v / d
    return True


def _chol_solve_inplace(L: np.ndarray, n: int, b: np.ndarray) -> None:
    for i in range(n):
        v = b[i]
        for k in range(i):
            v -= L[i, k] * b[k]
        b[i] = v / L[i, i]
    for i in range(n - 1, -1, -1):
        v = b[i]
        for k in range(i + 1, n):
            v -= L[k, i] * b[k]
        b[i] = v / L[i, i]


def enum_constraints(A, lba, lbx, ubx) -> tuple[np.ndarray, np.ndarray]:
    """The QP's inequalities as ``G z >= c``: finite rows of ``A z >= lba`` (in row order), then
    ``z_j >= lbx_j`` and ``-z_j >= -ubx_j`` for finite bounds (in variable order)."""
    nz = A.shape[1]
    G, c = [], []
    for i in range(A.shape[0]):
        if lba[i] > -math.inf:
            G.append(np.array(A[i], float))
            c.append(float(lba[i]))
    for j in range(nz):
        if lbx[j] > -math.inf:
            e = np.zeros(nz)
            e[j] = 1.0
            G.append(e)
            c.append(float(lbx[j]))
        if ubx[j] < math.inf:
            e = np.zeros(nz)
            e[j] = -1.0
            G.append(e)
            c.append(-float(ubx[j]))
    return np.array(G, float).reshape(-1, nz), np.array(c, float)


def solve_enum(H, g, A, lba, lbx, ubx, tol: float = ENUM_TOL) -> tuple[np.ndarray, bool]:
    """Exact solution of a small strictly convex QP ``min 1/2 z'Hz + g'z, A z >= lba, lbx <= z <= ubx``
    by enumeration of active sets (the fallback when qrqp does not converge).

    For a strictly convex QP the minimiser is unique and satisfies the KKT conditions with an active
    set of at most nz linearly independent constraints (Caratheodory: -(Hz + g) lies in the cone of
    some independent subset of the active normals).  Every subset S of the constraints ``G z >= c``
    (:func:`enum_constraints`) with |S| <= nz is visited in a fixed order -- by size, then
    lexicographically -- and the equality-constrained problem is solved by the range-space method,
    ``z = H^-1 (G_S' lam - g)``, ``(G_S H^-1 G_S') lam = c_S + G_S H^-1 g``; the first S whose z is
    feasible (``G z >= c - tol``) and whose multipliers are nonnegative (``lam >= -tol``) gives the
    solution.  No such S: the QP is infeasible (returns ``(zeros, False)``).  Subsets with dependent
    rows (a non-positive pivot of the reduced matrix) are skipped.  Work: sum_{k<=nz} C(m, k) small
    solves, e.g. 470 for nz = 3 and m = 14.  The C twin ``sg_qp_enum`` (``templates/cbf.j2``) makes the
    same operations in the same order, so both take the same active set.
    """
    H = np.asarray(H, float)
    g = np.asarray(g, float)
    nz = H.shape[0]
    G, c = enum_constraints(np.asarray(A, float).reshape(-1, nz), np.asarray(lba, float), np.asarray(lbx, float),
                            np.asarray(ubx, float))
    m = G.shape[0]
    L = H.copy()
    if not _chol_inplace(L, nz):
        return np.zeros(nz), False
    # Y = H^-1 G' (nz x m), y0 = H^-1 g
    Y = np.zeros((nz, m))
    for i in range(m):
        col = G[i].copy()
        _chol_solve_inplace(L, nz, col)
        Y[:, i] = col
    y0 = g.copy()
    _chol_solve_inplace(L, nz, y0)
    idx = [0] * nz
    for k in range(0, nz + 1):
        if k > m:
            break
        for j in range(k):
            idx[j] = j
        while True:
            z = _enum_try(G, c, Y, y0, idx, k, nz, m, tol)
            if z is not None:
                return z, True
            # next k-subset in lexicographic order
            j = k - 1
            while j >= 0 and idx[j] == m - k + j:
                j -= 1
            if j < 0:
                break
            idx[j] += 1
            for t in range(j + 1, k):
                idx[t] = idx[t - 1] + 1
    return np.zeros(nz), False


def _enum_try(G, c, Y, y0, idx, k, nz, m, tol):
    M = np.zeros((3, 3)) if k <= 3 else np.zeros((k, k))
    lam = np.zeros(max(k, 1))
    for a in range(k):
        ia = idx[a]
        v = c[ia]
        for t in range(nz):
            v += G[ia, t] * y0[t]
        lam[a] = v
        for b in range(k):
            ib = idx[b]
            s = 0.0
            for t in range(nz):
                s += G[ia, t] * Y[t, ib]
            M[a, b] = s
    if k > 0:
        if not _chol_inplace(M, k):
            return None
        _chol_solve_inplace(M, k, lam)
        for a in range(k):
            if lam[a] < -tol:
                return None
    z = np.zeros(nz)
    for t in range(nz):
        v = -y0[t]
        for a in range(k):
            v += Y[t, idx[a]] * lam[a]
        z[t] = v
    for i in range(m):
        r = 0.0
        for t in range(nz):
            r += G[i, t] * z[t]
        if r < c[i] - tol:
            return None
    return z
