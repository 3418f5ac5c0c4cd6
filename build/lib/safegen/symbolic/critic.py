"""Single-critic value-function learning (chapter 5; reused by chapters 6-7): symbolic layer.

Everything a critic controller needs is *derived* here by CasADi from a declaration (basis, dynamics,
penalties) -- nothing is typed in:

* basis Phi(s) (monomials or a user list), its Jacobian grad(Phi) (N x n)            (5.27)
* model terms at a state: F = grad(Phi) f, G = grad(Phi) g, H = grad(Phi) h, the state penalty
  K = L(s) (5.8) and the disturbance-bound term r_d = l_M^2 + rho d_M^2 (Problem 5.2)  (Alg. 5)
* from those and the weights W: the policies
  u = -beta tanh(R^-1 G^T W / (2 beta))   (5.37)   or, unsaturated, u = -1/2 R^-1 G^T W,
  v = -1/(2 rho) H^T W                     (5.38),
  the regressor Y = F + G u + H v = grad(Phi)(f + g u + h v) and Theta = r(s, u, v)       (5.29)
* utilities: W(u) (5.7) for phi = tanh, closed form (5.9) and the overflow-safe form in the
  policy's pre-activation z (u = -beta tanh z):  W = 2 beta^2 R (z tanh z - log cosh z);
  risk-sensitive state penalties S_i (Definition 5.2) with k_i = 1/(1 + d_i^2) (5.8);
  the pseudo-control decomposition k d = g dbar + h d, h = (I - g g^+) k (5.4)-(5.5).

Because the policy is written in terms of G = grad(Phi) g and H = grad(Phi) h, an experience buffer
that stores (F, G, H, K, r_d) per state (Algorithm 5) re-evaluates Y_l and Theta_l under the current
weights with the *same* expression as the current sample.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Sequence

import casadi as ca
import numpy as np

from ..errors import DeclarationError
from ..params import Param


def _free(ins, outs) -> list:
    """Symbols used by ``outs`` that are not among ``ins`` (empty list: none)."""
    fn = ca.Function("chk", ins, outs, {"allow_free": True})
    return [str(v) for v in fn.free_sx()] if fn.has_free() else []


def _has_free(ins, outs) -> bool:
    return bool(_free(ins, outs))


# ------------------------------------------------------------------ bases
@dataclass(frozen=True)
class Basis:
    """A critic basis Phi(s) in R^N with human-readable term names."""

    s: ca.SX
    phi: ca.SX
    names: tuple[str, ...]

    def __post_init__(self) -> None:
        if self.phi.shape[1] != 1:
            raise DeclarationError(f"basis must be a column, got {self.phi.shape}")
        if len(self.names) != self.N:
            raise DeclarationError(f"basis: {len(self.names)} names for {self.N} terms")
        free = _free([self.s], [self.phi])
        if free:
            raise DeclarationError(f"basis uses symbols other than the critic state: {free}")
        # linearly dependent terms make rank(B) = N (Assumption 5.5) impossible: refuse them
        rng = np.random.default_rng(7)
        S = rng.uniform(-1.0, 1.0, size=(self.s.numel(), 4 * self.N + 8))
        Phi = np.array(ca.Function("b", [self.s], [self.phi]).map(S.shape[1])(S))
        sv = np.linalg.svd(Phi, compute_uv=False)
        if sv[-1] <= 1e-10 * sv[0]:
            raise DeclarationError("basis terms are linearly dependent (rank of Phi over random states "
                                   f"{int(np.sum(sv > 1e-10 * sv[0]))} < N = {self.N}); Assumption 5.5 cannot hold")

    @property
    def N(self) -> int:
        return self.phi.shape[0]

    def jacobian(self) -> ca.SX:
        """grad(Phi) = dPhi/ds (N x n)."""
        return ca.densify(ca.jacobian(self.phi, self.s))


def monomial_basis(s: ca.SX, terms: Sequence[tuple[float, Sequence[int]]], names: Sequence[str] | None = None,
                   state_names: Sequence[str] | None = None) -> Basis:
    """Phi_k = c_k prod_i s_i^(e_ki) for terms [(c_k, (e_k1, ..., e_kn)), ...]."""
    n = s.numel()
    sn = list(state_names or [f"s{i + 1}" for i in range(n)])
    parts, nm = [], []
    for c, exps in terms:
        if len(exps) != n:
            raise DeclarationError(f"monomial exponents {tuple(exps)} have {len(exps)} entries for {n} states")
        if any(e < 0 or int(e) != e for e in exps) or sum(exps) == 0:
            raise DeclarationError(f"monomial exponents {tuple(exps)} must be non-negative integers, not all 0")
        term = ca.SX(float(c))
        txt = [] if c == 1 else [f"{c:g}"]
        for i, e in enumerate(exps):
            if e:
                term = term * s[i] ** int(e)
                txt.append(sn[i] + (f"^{int(e)}" if e > 1 else ""))
        parts.append(term)
        nm.append("*".join(txt))
    return Basis(s, ca.vertcat(*parts), tuple(names or nm))


def quadratic_basis(s: ca.SX, pairs: Sequence[tuple[int, int]] | None = None,
                    state_names: Sequence[str] | None = None) -> Basis:
    """Phi = [s_i s_j for (i, j) in pairs] (0-based); default all i <= j in lexicographic order."""
    n = s.numel()
    pairs = list(pairs) if pairs is not None else [(i, j) for i in range(n) for j in range(i, n)]
    terms = []
    for i, j in pairs:
        e = [0] * n
        e[i] += 1
        e[j] += 1
        terms.append((1.0, tuple(e)))
    return monomial_basis(s, terms, state_names=state_names)


def quadratic_weights(P: np.ndarray, pairs: Sequence[tuple[int, int]]) -> np.ndarray:
    """Weights W with W^T Phi(s) = s^T P s for the basis quadratic_basis(s, pairs) (P symmetric)."""
    P = 0.5 * (np.asarray(P, float) + np.asarray(P, float).T)
    out = np.array([P[i, i] if i == j else 2.0 * P[i, j] for i, j in pairs])
    covered = {(min(i, j), max(i, j)) for i, j in pairs}
    n = P.shape[0]
    missing = [(i, j) for i, j in itertools.product(range(n), range(n)) if i <= j and (i, j) not in covered
               and abs(P[i, j]) > 1e-12 * np.abs(P).max()]
    if missing:
        raise DeclarationError(f"quadratic_weights: the basis has no terms for P entries {missing}")
    return out


# ------------------------------------------------------------- utilities
def logcosh(z):
    """log cosh z = |z| + log1p(exp(-2|z|)) - log 2: finite for every finite z (cosh overflows at |z| > 710)."""
    a = ca.fabs(z)
    return a + ca.log1p(ca.exp(-2.0 * a)) - np.log(2.0)


def input_penalty_closed(u, beta, R):
    """W(u) of (5.9): sum_j 2 beta_j R_j u_j atanh(u_j/beta_j) + beta_j^2 R_j log(1 - u_j^2/beta_j^2).

    Defined for |u_j| < beta_j; loses all precision as |u_j| -> beta_j (1 - u^2/beta^2 cancels)."""
    return ca.sum1(2.0 * beta * R * u * ca.atanh(u / beta) + beta ** 2 * R * ca.log(1.0 - u ** 2 / beta ** 2))


def input_penalty_z(z, beta, R):
    """W(u) for u = -beta tanh(z) (any sign of z: W is even): sum_j 2 beta_j^2 R_j (z_j tanh z_j - log cosh z_j).

    Equal to (5.9) (atanh(u/beta) = -z, 1 - u^2/beta^2 = 1/cosh^2 z) and finite for every finite z."""
    return ca.sum1(2.0 * beta ** 2 * R * (z * ca.tanh(z) - logcosh(z)))


def input_penalty_integrand(theta, beta, R):
    """Integrand of (5.7) for one input: 2 beta R phi^-1(theta/beta), phi = tanh (numeric, for tests)."""
    return 2.0 * beta * R * np.arctanh(theta / beta)


def risk_sensitive_penalty(hx: ca.SX, s: ca.SX) -> ca.SX:
    """S(s) = log(h(0)/h(s)) for a constraint h(s) < 0 with h(0) < 0 (Definition 5.2).

    S(0) = 0, S -> inf as h -> 0^-; S > 0 wherever h(s) > h(0) (true for the convex sets used here)."""
    h0 = ca.substitute(hx, s, ca.DM.zeros(s.shape))
    return ca.log(h0 / hx)


def risk_sensitivity(distance) -> ca.SX:
    """k_i = 1 / (1 + d_i^2), d_i the distance of the state to the boundary of h_i < 0 (5.8)."""
    return 1.0 / (1.0 + distance ** 2)


def pseudo_control_split(g: ca.SX, k: ca.SX) -> tuple[ca.SX, ca.SX]:
    """(g^+ k, h) of (5.4)-(5.5): k d = g (g^+ k d) + h d with h = (I - g g^+) k, g^+ = (g^T g)^-1 g^T
    (g of full column rank)."""
    gp = ca.solve(g.T @ g, g.T)
    h = (ca.SX.eye(g.shape[0]) - g @ gp) @ k
    return gp @ k, h


def disturbance_bound_term(lM, dM, rho):
    """r_d = l_M^2 + rho d_M^2 (Problem 5.2)."""
    return lM ** 2 + rho * dM ** 2


# ---------------------------------------------------------- the critic
@dataclass(frozen=True)
class Critic:
    """Declaration of a single-critic controller's learning problem in critic coordinates s.

    ``s`` (n) critic state, ``aux`` known time-varying signals (reference derivatives, a PPF value),
    ``f`` (n), ``g`` (n x m), ``h`` (n x r or None: no pseudo control) the auxiliary system (5.5)
    ``sdot = f + g u + h v`` in (s, aux, p); ``L`` the state penalty (5.8), ``rd`` the disturbance term,
    ``uff`` a known feed-forward added to the learned command (tracking: the reference's torque),
    ``constraints`` h_i(s, aux) < 0 (refused outside: the barriers are undefined there).
    ``R`` (m), ``beta`` (m, None = unsaturated policy and u^T R u), ``rho`` (scalar, None without h) are
    symbols among ``p_syms``; ``params`` declare them (controller role) for the generated code.
    """

    name: str
    s: ca.SX
    aux: ca.SX
    basis: Basis
    f: ca.SX
    g: ca.SX
    h: ca.SX | None
    L: ca.SX
    rd: ca.SX
    R: ca.SX
    beta: ca.SX | None
    rho: ca.SX | None
    params: tuple[Param, ...]
    p_syms: tuple[ca.SX, ...]
    uff: ca.SX | None = None
    constraints: ca.SX | None = None
    state_names: tuple[str, ...] = ()
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        n, m = self.n, self.m
        bad = []
        if _has_free([self.s], [self.basis.phi]):
            bad.append("the basis is not a function of the critic state s")
        if self.f.shape != (n, 1):
            bad.append(f"f must be {n}x1, got {self.f.shape}")
        if self.g.shape[0] != n:
            bad.append(f"g must have {n} rows, got {self.g.shape}")
        if self.h is not None and self.h.shape[0] != n:
            bad.append(f"h must have {n} rows, got {self.h.shape}")
        if self.h is not None and self.rho is None:
            bad.append("a pseudo control h needs rho")
        if self.R.numel() != m:
            bad.append(f"R must hold {m} diagonal entries")
        if self.beta is not None and self.beta.numel() != m:
            bad.append(f"beta must hold {m} entries")
        if self.L.numel() != 1 or self.rd.numel() != 1:
            bad.append("L and r_d must be scalars")
        if len(self.params) != len(self.p_syms):
            bad.append(f"{len(self.params)} params for {len(self.p_syms)} symbols")
        for prm, sym in zip(self.params, self.p_syms):
            if sym.numel() != prm.size:
                bad.append(f"symbol of {prm.name} has {sym.numel()} entries, the parameter {prm.size}")
        if not bad:
            ins = [self.s, self.aux, *self.p_syms]
            outs = [self.f, self.g, self.L, self.rd] + ([self.h] if self.h is not None else []) \
                + ([self.uff] if self.uff is not None else []) + \
                ([self.constraints] if self.constraints is not None else [])
            free = _free(ins, [ca.vec(o) for o in outs])
            if free:
                bad.append(f"the declaration uses undeclared symbols {free}")
        if bad:
            raise DeclarationError(f"critic {self.name}: " + "; ".join(bad))

    # sizes
    @property
    def n(self) -> int:
        return self.s.numel()

    @property
    def m(self) -> int:
        return self.g.shape[1]

    @property
    def r(self) -> int:
        """Pseudo-control size (1 with h = 0 when the problem has none: keeps C arrays non-empty)."""
        return self.h.shape[1] if self.h is not None else 1

    @property
    def na(self) -> int:
        return max(1, self.aux.numel())

    @property
    def N(self) -> int:
        return self.basis.N

    @property
    def saturated(self) -> bool:
        return self.beta is not None

    # ------------------------------------------------------ model terms
    def hh(self) -> ca.SX:
        return self.h if self.h is not None else ca.SX.zeros(self.n, 1)

    def model_terms(self) -> dict:
        """F = grad(Phi) f, G = grad(Phi) g, H = grad(Phi) h, K = L, r_d, uff, hmax (Alg. 5 line 2)."""
        dphi = self.basis.jacobian()
        cons = self.constraints if self.constraints is not None else ca.SX(-1.0)
        hmax = cons[0]
        for i in range(1, cons.numel()):
            hmax = ca.fmax(hmax, cons[i])
        return dict(F=ca.densify(dphi @ self.f), G=ca.densify(dphi @ self.g), H=ca.densify(dphi @ self.hh()),
                    K=ca.densify(self.L), rd=ca.densify(self.rd),
                    uff=ca.densify(self.uff if self.uff is not None else ca.SX.zeros(self.m, 1)),
                    hmax=ca.densify(hmax))

    def rho_expr(self):
        return self.rho if self.rho is not None else ca.SX(1.0)

    def policy_from_terms(self, G: ca.SX, H: ca.SX, W: ca.SX) -> dict:
        """u (5.37) or unsaturated, v (5.38), pre-activation z, W(u), from G = grad(Phi) g, H, W."""
        GW = G.T @ W
        if self.saturated:
            z = GW / (2.0 * self.beta * self.R)
            u = -self.beta * ca.tanh(z)
            Wu = input_penalty_z(z, self.beta, self.R)
            eps_s = ca.sum1(self.beta ** 2 * self.R ** 2 * z ** 2) - Wu
        else:
            u = -GW / (2.0 * self.R)
            z = u
            Wu = ca.sum1(self.R * u ** 2)
            eps_s = ca.sum1((self.R ** 2 - self.R) * u ** 2)
        v = -(H.T @ W) / (2.0 * self.rho_expr())
        return dict(u=u, v=v, z=z, Wu=Wu, eps_s=eps_s)

    def replay_terms(self):
        """Symbols (F, G, H, K, rd, W) and the expressions Y, Theta, u, v, margin of (5.14).

        margin = L - 2 rho v^T v - eps_s with the pointwise eps_s of the proof of Theorem 5.1:
        saturated beta^2 sum R_j^2 z_j^2 - W(u) ((5.19)-(5.26) with the exact eps_t (5.20)), unsaturated
        sum (R_j^2 - R_j) u_j^2; V* decreases along (5.1) where margin > 0."""
        N, m, r = self.N, self.m, self.r
        F, G, H = ca.SX.sym("F", N), ca.SX.sym("G", N, m), ca.SX.sym("H", N, r)
        K, rd, W = ca.SX.sym("K"), ca.SX.sym("rd"), ca.SX.sym("W", N)
        pol = self.policy_from_terms(G, H, W)
        rho = self.rho_expr()
        v = pol["v"] if self.h is not None else ca.SX.zeros(r, 1)
        Y = F + G @ pol["u"] + H @ v
        Theta = rd + rho * ca.dot(v, v) + pol["Wu"] + K
        margin = K - 2.0 * rho * ca.dot(v, v) - pol["eps_s"]
        return dict(F=F, G=G, H=H, K=K, rd=rd, W=W, Y=Y, Theta=Theta, u=pol["u"], v=v, margin=margin)

    # ------------------------------------------------------ in x form (tests)
    def policy_in_s(self, W: ca.SX) -> dict:
        """u(s), v(s) of (5.37)/(5.38) written directly in s: for the symbolic tests."""
        dphi = self.basis.jacobian()
        return self.policy_from_terms(dphi @ self.g, dphi @ self.hh(), W)

    def utility(self, u: ca.SX, v: ca.SX) -> ca.SX:
        """r(s, u, v) = r_d + rho v^T v + W(u) + L with W(u) in the closed form (5.9) (or u^T R u)."""
        Wu = input_penalty_closed(u, self.beta, self.R) if self.saturated else ca.sum1(self.R * u ** 2)
        rho = self.rho_expr()
        vv = ca.dot(v, v) if self.h is not None else 0.0
        return self.rd + rho * vv + Wu + self.L

    def hamiltonian(self, W: ca.SX, u: ca.SX, v: ca.SX) -> ca.SX:
        """H(s, u, v, W) = W^T grad(Phi) (f + g u + h v) + r(s, u, v), the bracket of the HJB (5.11)."""
        dphi = self.basis.jacobian()
        sdot = self.f + self.g @ u + (self.hh() @ v if self.h is not None else 0.0)
        return ca.dot(W, dphi @ sdot) + self.utility(u, v)

    # ------------------------------------------------------ kernels
    def kernels(self, prefix: str, meas: ca.SX, ref: ca.SX, s_expr: ca.SX, aux_expr: ca.SX) -> list[ca.Function]:
        """coords(meas, ref) -> (s, aux); model_terms(s, aux, p...) -> (F, G, H, K, rd, uff, hmax);
        replay(F, G, H, K, rd, W, p...) -> (Y, Theta, u, v, margin); hess(W) -> the critic's Hessian
        d^2 (W^T Phi)/ds^2 at s = 0 (n x n, linear in W: the positive-definiteness safeguard)."""
        mt = self.model_terms()
        pn = [p.name for p in self.params]
        aux = self.aux if self.aux.numel() > 0 else ca.SX.sym("aux_unused", 1)
        aux_out = aux_expr if aux_expr.numel() > 0 else ca.SX.zeros(1, 1)
        f_coords = ca.Function(f"{prefix}coords", [meas, ref], [ca.densify(s_expr), ca.densify(aux_out)],
                               ["meas", "ref"], ["s", "aux"])
        f_model = ca.Function(f"{prefix}model_terms", [self.s, aux, *self.p_syms],
                              [mt["F"], mt["G"], mt["H"], mt["K"], mt["rd"], mt["uff"], mt["hmax"]],
                              ["s", "aux", *pn], ["F", "G", "H", "K", "rd", "uff", "hmax"])
        rt = self.replay_terms()
        f_replay = ca.Function(f"{prefix}replay", [rt["F"], rt["G"], rt["H"], rt["K"], rt["rd"], rt["W"],
                                                   *self.p_syms],
                               [ca.densify(rt[k]) for k in ("Y", "Theta", "u", "v", "margin")],
                               ["F", "G", "H", "K", "rd", "W", *pn], ["Y", "Theta", "u", "v", "margin"])
        Wh = ca.SX.sym("W", self.N)
        hess = ca.substitute(ca.hessian(ca.dot(Wh, self.basis.phi), self.s)[0], self.s, ca.DM.zeros(self.n))
        f_hess = ca.Function(f"{prefix}hess", [Wh], [ca.densify(hess)], ["W"], ["Hs"])
        return [f_coords, f_model, f_replay, f_hess]
