"""Chapters 6 and 7: incremental ADP on the time-delay incremental system.

Two methods share the critic layer of ``symbolic/iadp.py`` (sample, printed/consistent policies) and
the learning runtime here (:class:`CriticLearner`, C twin: the macros of ``templates/iadp.j2``):

* :class:`IadpController` (``iadp``, Sec. 6.1-6.3): one critic on the measured state x, the
  incremental model x' = x'_0 + g_bar Delta_u (6.9) with x'_0 the measured derivative at t_k^-
  (under the held u_0 = u_(k-1)), utility (6.10), Y = grad(Phi)(g_bar Delta_u + x'_0) (6.32), the
  policy (6.34)/(6.35) or the consistent stationary point, and the optional **safety filter** (6.53):
  u_s = argmin ||u - u_hat||^2 s.t. one HO-CBF row and |u| <= beta (qrqp of ``qp.py``).  The filtered
  command is the data: u_0 of the next step is u_s and the current sample uses Delta_u = u_s - u_0.
  Template ``iadp_controller.c.j2``.
* :class:`IadpTrackController` (``iadp_track``, Sec. 7.2-7.4): one 2-D critic per joint on the error
  subsystem (7.13) with Phi_i(e_i), u_i = u_i,0 + Delta_u_if (7.10) + Delta_u_ib (7.45), (7.46); the
  accelerations x'_i2,0 measured (plant) or from backward differences of the measured angles; with
  ``tde_sync = 1`` u_i,0 is synchronised with the differentiator (``tde.synchronise``; default 0, the
  printed u_i,0 = u_i(k-1)).  Template ``iadp_track_controller.c.j2``.

**Learning** (6.33)/(7.44), per critic: Wdot = -Gamma (kc Y Theta~ + ke sum_l Y_l Theta~_l) with
Theta~ = Theta + W^T Y.  The buffer holds P entries of *model terms* (F_l, G_l, K_l, off_l), recorded
every ``record_every`` steps into slots in sequence ("sequentially reusing experience data", Sec.
7.4.2), and every step each entry's (Y_l, Theta_l) is re-evaluated under the current weights with the
same kernel as the current sample (off-policy: the identity Theta = -W*^T Y (6.32)/(7.42) holds for
the optimal increment, not for the one recorded under older weights; re-evaluation makes W* a fixed
point, which the Riccati cross-check tests).  For held regressors the law is linear in W:
Wdot = -Gamma (A W + c), A = kc Y Y^T + ke sum Y_l Y_l^T, c = kc Y Theta + ke sum Y_l Theta_l,
integrated by backward Euler (Gamma^-1 + h A) W+ = Gamma^-1 W - h c (as ``rsrl.py``: the continuous
fixed point is kept and the step is stable for every gain; tests/test_iadp_identities.py measures explicit
Euler unstable for Sec. 7.5's gains).

**Weight bound** (a departure from the print): every backward-Euler update is projected onto the box
|W_i| <= ``W_max`` (``guards.project_box``).  For a diagonal Gamma this is the projection in the Gamma^-1
metric of L_W = 1/2 W~' Gamma^-1 W~, which cannot increase ||W - W*||_Gamma^-1 when W* lies in the box: the
decrease (6.51) / (7.61) that Theorems 6.2 and 7.3 use holds unchanged, and the UUB conclusion (6.52) /
(7.63) needs the one added assumption |W*_i| <= W_max.  The default 1e6 is 26x the largest weight of the
scenarios (3.8e4, iadp_track_3dof with the consistent policy); the projection does not bind in them.

A step is transactional: bad or physically implausible input (``guards.py``), a failed solve or a
non-finite result returns a status and leaves the state (weights, buffer) unchanged, so no learned
quantity is ever updated from such a sample.  Otherwise the status is, in this precedence: BRAKING (an
infeasible safety QP: the row-maximising box vertex is applied), COMMAND_LIMITED (the command was
saturated at the declared actuator limits; the saturated command is the applied one and is what the next
increment starts from, u_0 of (6.3)/(7.46)), OK.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from .. import guards, status
from .. import qp as sqp
from ..errors import DeclarationError
from ..params import STEP_COUNT_MAX, Param, first_violation, scalar
from ..spec import ControllerMethod, LogSignal
from ..symbolic import iadp as si
from ..symbolic.critic import Basis
from . import tde

RANK_RTOL = 1e-10
#: default bound of the critic weights (parameter ``W_max``): the projection of the update law must never
#: bind in a scenario (tests/test_hardening_ch67.py measures the weights against it)
W_MAX = 1e6
#: the filter intervened when |u_s - u_hat| > INTERVENE_RTOL beta in some input (otherwise u_s = u_hat:
#: the QP's solution of an inactive row equals u_hat only to rounding)
INTERVENE_RTOL = 1e-9


def _vec(v, size):
    return tuple(float(x) for x in np.broadcast_to(np.asarray(v, float), (size,)))


def _describe_kernels(fns) -> list[str]:
    out = []
    for f in fns:
        ins = ", ".join(f"{f.name_in(i)}[{f.numel_in(i)}]" for i in range(f.n_in()))
        outs = ", ".join(f"{f.name_out(i)}[{f.size1_out(i)}x{f.size2_out(i)}]" for i in range(f.n_out()))
        ops = f"{f.n_instructions()} operations" if f.is_a("SXFunction") else f"{f.class_name()} solver"
        out.append(f"  {f.name()[2:]:<14} ({ins}) -> ({outs}); {ops}")
    return out


def learning_params(N: int, *, Gamma, kc, ke, P, record_every, W0, P_max: int, eq: str, ncrit: int = 1,
                    names: Sequence[str] = (), W_max: float = W_MAX, assumption: str = "Assumption 5.5"
                    ) -> tuple[Param, ...]:
    per = f" (per critic, {ncrit} x {N})" if ncrit > 1 else ""
    return (
        Param("Gamma", _vec(Gamma, ncrit * N), "-", "learning gain (diagonal of Gamma)" + per, eq,
              size=ncrit * N, positive=True),
        Param("kc", _vec(kc, ncrit) if ncrit > 1 else kc, "-", "weight of the current sample (k_c, k_t)", eq,
              size=ncrit, low=0.0),
        Param("ke", _vec(ke, ncrit) if ncrit > 1 else ke, "-", "weight of the experience buffer (k_e)", eq,
              size=ncrit, low=0.0),
        Param("P", P, "-", f"experience buffer volume (capacity {P_max}; at least N = {N}, or rank(B) = N "
              f"({assumption}) cannot hold)", eq, integer=True, low=N, high=P_max),
        Param("record_every", record_every, "steps", "record the current model terms into the next buffer "
              "slot every k steps (sequential replacement)", eq, integer=True, low=1, high=STEP_COUNT_MAX),
        Param("W0", _vec(W0, ncrit * N), "-", "initial critic weights, basis [" + ", ".join(names) + "]" + per,
              eq, size=ncrit * N),
        Param("policy", 0, "-", "0 = printed closed form (6.34)/(7.45); 1 = consistent stationary point of "
              "the Hamiltonian with xi_o = cbar ||Delta|| (fixed-count Newton)", "(6.16), (7.19)", integer=True,
              low=0, high=1, choices=(("printed", 0), ("consistent", 1))),
        Param("W_max", W_max, "-", "bound of every critic weight: each update is projected onto |W_i| <= W_max "
              "(keeps the UUB result if |W*_i| <= W_max; far above the weights of the scenarios)",
              eq + ", projection", positive=True,
              require=(("abs(W0) <= W_max", "the initial weights must lie in the weight box"),)),
    )


def record_phase_next(phase: int, record_every: int) -> int:
    """The recording phase after a step (C: ``s->rec_phase``): 0..record_every-1, a sample is recorded at
    phase 0, i.e. every ``record_every`` steps from the first (k mod record_every == 0 without a modulus
    or a step counter that could overflow)."""
    return 0 if phase + 1 >= record_every else phase + 1


# ======================================================= the learner (Python twin of iadp.j2)
@dataclass
class CriticMemory:
    """Buffer and weights of one critic."""

    W: np.ndarray
    bF: np.ndarray
    bG: np.ndarray
    bK: np.ndarray
    bO: np.ndarray
    count: int = 0
    next: int = 0

    def copy(self) -> "CriticMemory":
        return CriticMemory(self.W.copy(), self.bF.copy(), self.bG.copy(), self.bK.copy(), self.bO.copy(),
                            self.count, self.next)


def new_memory(N: int, m: int, P_max: int, W0: np.ndarray) -> CriticMemory:
    return CriticMemory(np.asarray(W0, float).copy(), np.zeros((P_max, N)), np.zeros((P_max, N, m)),
                        np.zeros(P_max), np.zeros((P_max, m)))


class CriticLearner:
    """One learning step of one critic (the C function ``sg_critic_learn`` of ``iadp.j2``)."""

    def __init__(self, f_eval: ca.Function, N: int, m: int):
        self.f_eval, self.N, self.m = f_eval, N, m
        self._map: dict = {}

    def eval(self, F, G, K, off, W, beta, cbar, pol):
        Y, Th, d, z, r = self.f_eval(F, G, K, off, W, beta, cbar, pol)
        return (np.asarray(Y, float).reshape(-1), float(Th), np.asarray(d, float).reshape(-1),
                np.asarray(z, float).reshape(-1), np.asarray(r, float).reshape(-1))

    def eval_many(self, mem: CriticMemory, W, beta, cbar, pol):
        c = mem.count
        if c not in self._map:
            self._map[c] = self.f_eval.map(c)
        Gc = np.concatenate([mem.bG[l] for l in range(c)], axis=1)
        Y, Th, *_ = self._map[c](mem.bF[:c].T, Gc, mem.bK[:c].reshape(1, -1), mem.bO[:c].T, W.reshape(-1, 1),
                                 np.asarray(beta).reshape(-1, 1), cbar, pol)
        return np.asarray(Y, float).reshape(self.N, c).T, np.asarray(Th, float).reshape(-1)

    def learn(self, mem: CriticMemory, Y, Th, terms, record: bool, P: int, kc, ke, Gamma, h, W_max, beta, cbar,
              pol):
        """-> (new memory, buffer lambda_min, lambda_max, rank) or None (failed solve).  The backward-Euler
        step of (6.33)/(7.44) is projected onto the box |W_i| <= W_max (``guards.project_box``)."""
        N = self.N
        out = mem.copy()
        if record:
            j = out.next
            out.bF[j], out.bG[j], out.bK[j], out.bO[j] = terms
            out.next = 0 if (j + 1 >= P or j + 1 >= len(out.bK)) else j + 1   # sequential replacement
            out.count = max(out.count, j + 1)
        W = mem.W
        A = np.zeros((N, N))
        c = np.zeros(N)
        A += kc * np.outer(Y, Y)
        c += kc * Y * Th
        B = np.zeros((N, N))
        if out.count > 0:
            Yl, Tl = self.eval_many(out, W, beta, cbar, pol)
            for l in range(out.count):
                B += np.outer(Yl[l], Yl[l])
                A += ke * np.outer(Yl[l], Yl[l])
                c += ke * Yl[l] * Tl[l]
        lhs = np.diag(1.0 / Gamma) + h * A
        rhs = W / Gamma - h * c
        try:
            L = np.linalg.cholesky(lhs)
        except np.linalg.LinAlgError:
            return None
        out.W = guards.project_box(np.linalg.solve(L.T, np.linalg.solve(L, rhs)), -W_max, W_max)[0]
        ev = np.linalg.eigvalsh(B)
        lmax = float(ev[-1])
        return out, float(ev[0]), lmax, int(np.sum(ev > RANK_RTOL * max(lmax, 1e-300)))


# ======================================================= chapter 6: IADP regulation + filter
@dataclass(frozen=True)
class PositionBarrier:
    """A barrier h(p) >= 0 on the position part p = x[:np] of a mechanical state x = [p, v]."""

    expr: ca.SX
    p: ca.SX
    params: tuple[tuple[Param, ca.SX], ...]


class IadpController(ControllerMethod):
    """Incremental ADP regulation on the time-delay incremental system with a CBF safety filter (Ch. 6)."""

    template = "iadp_controller.c.j2"

    def __init__(self, basis: Basis, *, n: int, m: int, gbar, Q, cbar, beta, Gamma, kc, ke, P, record_every,
                 W0=0.0, policy: int = 0, barrier: PositionBarrier | None = None, safety_filter: int = 1,
                 alpha=(4.0, 4.0), cbf_gbar=None, feas_tol=1e-7, P_max: int | None = None,
                 origin_notes: Sequence[str] = (), nref: int = 1, W_max: float = W_MAX):
        self.name = "iadp"
        if basis.s.numel() != n:
            raise DeclarationError(f"iadp: the basis is over {basis.s.numel()} states, the plant has {n}")
        self.basis, self.n, self.m_in, self.N = basis, n, m, basis.N
        self.nmeas, self.nref, self.nu = 2 * n, nref, m
        self.P_max = int(P_max or 2 * max(int(P), self.N))
        self.barrier = barrier
        self.np_ = barrier.p.numel() if barrier is not None else 0
        self.origin_notes = tuple(origin_notes)
        # Assumption 6.1 (full column rank of g_bar): for one input "not all zero", a declared condition;
        # the rank of a matrix (m > 1) is beyond the condition language and stays in validate()
        rank1 = ((" + ".join(f"abs(gbar[{k}])" for k in range(n * m)) + " > 0",
                  "g_bar must not be zero (Assumption 6.1)"),) if m == 1 else ()
        pr = (
            Param("gbar", _vec(gbar, n * m), "mixed", f"constant input matrix g_bar ({n} x {m}, row-major) of the "
                  "incremental model x' = x'_0 + g_bar Delta_u", "(6.4), (6.9)", size=n * m, require=rank1),
            Param("Q", _vec(Q, n), "-", "state weight (diagonal of Q)", "(6.10)", size=n, low=0.0),
            Param("cbar", cbar, "-", "TDE-error weight: xi_o = cbar ||Delta_u||", "(6.10)", low=0.0),
            Param("beta", _vec(beta, m), "as u", "input bound |u_j| <= beta", "(6.11), (6.35)", size=m,
                  positive=True),
            *learning_params(self.N, Gamma=Gamma, kc=kc, ke=ke, P=P, record_every=record_every, W0=W0,
                             P_max=self.P_max, eq="(6.33)", names=basis.names, W_max=W_max),
            Param("u_init", _vec(0.0, m), "as u", "command before the first step (u_0 of the first increment)",
                  "(6.3)", size=m, require=(("abs(u_init) < beta", "W(u) (6.11) is infinite on the bound"),)),
        )
        if barrier is not None:
            npos = self.np_
            pr += (
                Param("safety_filter", safety_filter, "-", "1: filter the learned command by the CBF-QP (6.53); "
                      "0: apply it", "(6.53)", integer=True, low=0, high=1),
                Param("alpha", tuple(alpha), "-", "HO-CBF coefficients [alpha_1, alpha_2]", "(6.53)", size=2,
                      positive=True, require=(("alpha[0] * alpha[0] >= 4 * alpha[1]",
                                               "real negative roots need alpha_1^2 >= 4 alpha_2 (Remark 4.7)"),)),
                Param("cbf_gbar", _vec(cbf_gbar if cbf_gbar is not None else 1.0, npos * m), "mixed",
                      f"constant gain of the incremental position model p'' = p''_0 + b Delta_u ({npos} x {m}, "
                      "row-major)", "(6.53)", size=npos * m),
                Param("feas_tol", feas_tol, "-", "largest row/bound violation of an accepted QP solution",
                      "(6.53)", positive=True, tolerance=True),
                *[prm for prm, _ in barrier.params],
            )
        self.params = pr
        logs = [
            LogSignal("W", self.N, "critic weights after the step"),
            LogSignal("u_hat", m, "learned command u_0 + Delta_u_hat (6.35) before the filter"),
            LogSignal("du", m, "applied increment Delta_u = u - u_0"),
            LogSignal("resid", m, "stationarity residual dH/dDelta_u / (2 beta) of the policy"),
            LogSignal("theta_err", 1, "Bellman residual Theta + W^T Y of the current sample"),
            LogSignal("buffer_count", 1, "entries in the experience buffer"),
            LogSignal("buffer_lmin", 1, "lambda_min of B = sum Y_l Y_l^T", scale_of="buffer_lmax"),
            LogSignal("buffer_lmax", 1, "lambda_max of B"),
            LogSignal("buffer_rank", 1, "rank of B (Assumption 5.5)"),
            LogSignal("input_violations", 1, "steps so far with |u_j| > beta_j"),
        ]
        if barrier is not None:
            logs += [LogSignal("h", 1, "barrier value at the sample"),
                     LogSignal("cbf_interventions", 1, "steps so far where the filter changed the command"),
                     LogSignal("cbf_infeasible", 1, "steps so far with an infeasible or unsolved QP")]
        self.log_signals = tuple(logs)

    # ------------------------------------------------------------ symbolic
    def kernels(self, prefix: str) -> list[ca.Function]:
        n, m, N = self.n, self.m_in, self.N
        F, G, K, s = si.regulation_terms(self.basis, n, m)
        f_terms = ca.Function(f"{prefix}terms", [s["x"], s["xdot0"], s["gbar"], s["Q"]],
                              [ca.densify(F), ca.densify(G), ca.densify(K)], ["x", "xdot0", "gbar", "Q"],
                              ["F", "G", "K"])
        out = [f_terms, si.eval_function(f"{prefix}eval", N, m), si.applied_function(f"{prefix}applied", N, m)]
        if self.barrier is not None:
            out += [self.cbf_function(f"{prefix}cbf_row"), sqp.SafetyQP(m, 1).function(f"{prefix}qp")]
        return out

    def cbf_function(self, name: str) -> ca.Function:
        """(p, p', p''_0, u_0, alpha, b, barrier params) -> (a, lb, h): the HO-CBF row a u >= lb of (6.53)
        on the incremental position model p'' = p''_0 + b (u - u_0):
        h'' = p'^T (d^2h/dp^2) p' + (dh/dp)(p''_0 + b (u - u_0)) >= -alpha_1 h' - alpha_2 h."""
        b = self.barrier
        npos, m = self.np_, self.m_in
        p = b.p
        pd, pdd0, u0 = ca.SX.sym("pdot", npos), ca.SX.sym("pddot0", npos), ca.SX.sym("u0", m)
        alpha, bb = ca.SX.sym("alpha", 2), ca.SX.sym("bbar", npos * m)
        Bm = ca.reshape(bb, m, npos).T
        dh = ca.jacobian(b.expr, p)
        hess = ca.jacobian(dh.T, p)
        hdot = dh @ pd
        c0 = pd.T @ hess @ pd + dh @ (pdd0 - Bm @ u0) + alpha[0] * hdot + alpha[1] * b.expr
        a = dh @ Bm
        ins = [p, pd, pdd0, u0, alpha, bb, *[s for _, s in b.params]]
        return ca.Function(name, ins, [ca.densify(a), ca.densify(-c0), ca.densify(b.expr)],
                           ["p", "pdot", "pddot0", "u0", "alpha", "bbar", *[q.name for q, _ in b.params]],
                           ["a", "lb", "h"])

    def sample_kernel_input(self, fname, iname, shape, rng):
        if fname.endswith("_qp"):
            from .cbf_qp import qp_sample

            return qp_sample(self.m_in, 1, iname, shape, rng, self._qp_cache)
        if fname.endswith("_applied") and iname == "u":
            return rng.uniform(-0.45, 0.45, shape)  # inside the box |u| < beta (beta sampled from U(0.5, 2))
        if iname == "beta":
            return rng.uniform(0.5, 2.0, shape)
        return None

    _qp_cache: dict = {}

    def describe_symbolic(self) -> list[str]:
        lines = [f"critic:      n = {self.n} states, N = {self.N} basis terms [" + ", ".join(self.basis.names)
                 + f"], m = {self.m_in} inputs; buffer capacity P_MAX = {self.P_max}",
                 "  Y = grad(Phi)(g_bar Delta_u + x'_0), Theta = x'Qx + W(u_0 + Delta_u) + cbar^2 ||Delta_u||^2 "
                 "(6.10), (6.32); policy (6.34) or the consistent stationary point "
                 f"({si.NEWTON_STEPS} Newton steps)",
                 "kernels:     (derived by CasADi; generated to <model>_controller_kernels.c)"]
        lines += _describe_kernels(self.kernels("k_"))
        if self.barrier is not None:
            lines.append(f"  safety filter (6.53): h(p) = {self.barrier.expr}, one HO-CBF row on "
                         "p'' = p''_0 + b Delta_u (p''_0 by backward differences of the measured p'), box |u| <= beta")
        lines += ["  " + s for s in self.origin_notes]
        return lines

    def template_context(self, prefix: str) -> dict:
        bp = [] if self.barrier is None else [(f"p->{q.name}" if q.size > 1 else f"&p->{q.name}")
                                              for q, _ in self.barrier.params]
        return dict(N=self.N, n=self.n, m=self.m_in, P_max=self.P_max, has_filter=self.barrier is not None,
                    npos=self.np_, barrier_args=bp,
                    cbf_gbar_arg="p->cbf_gbar" if self.np_ * self.m_in > 1 else "&p->cbf_gbar")

    def validate(self, model, values) -> None:
        # the domains (P >= N, |u_init| < beta, alpha_1^2 >= 4 alpha_2, ...) are the Param declarations
        G = np.asarray(values["gbar"], float).reshape(self.n, self.m_in)
        if np.linalg.matrix_rank(G) < self.m_in:
            raise DeclarationError(f"{model.name}: gbar must have full column rank {self.m_in} (Assumption 6.1)")
        if self.barrier is not None:
            fn = ca.Function("h", [self.barrier.p, *[s for _, s in self.barrier.params]], [self.barrier.expr])
            x0 = model.initial_state(values)
            h0 = float(fn(x0[:self.np_], *[values[q.name] for q, _ in self.barrier.params]))
            if int(values["safety_filter"][0]) == 1 and not h0 > 0:
                raise DeclarationError(f"{model.name}: the initial state is outside the safe set (h(p0) = "
                                       f"{h0:.4g} <= 0); move x0 or the barrier")

    def metrics(self, model, values, result) -> dict:
        return regulation_metrics(model, values, result, self)

    def python_runtime(self, values: Mapping[str, np.ndarray]):
        return IadpRuntime(self, values)


def regulation_metrics(model, values, result, method) -> dict:
    """Issue-7 metrics of a regulation run (IADP and its model-based baselines)."""
    out: dict = {}
    mons = result.monitors
    if "state_norm" in mons:
        out["max_state_norm"] = float(mons["state_norm"]["max_abs"][0])
    if "barrier" in mons:
        lo, hi = float(values["p_min"][0]), float(values["p_max"][0])
        pmin, pmax = float(mons["barrier"]["min"][0]), float(mons["barrier"]["max"][0])
        # h = (p_max - p)(p - p_min) is concave in p: its minimum over the run is at the extreme p
        out["min_barrier"] = min((hi - pmin) * (pmin - lo), (hi - pmax) * (pmax - lo))
        out["barrier_violations_fine"] = int(mons["barrier"]["violations"] + mons["barrier"].get("fine_violations", 0))
    ci = result.extra.get("command_increments", {})
    if "u_max_abs" in ci:
        out["max_abs_command"] = ci["u_max_abs"]
    if result.data.shape[0] == 0:
        return out
    u = np.stack([result.col(nm) for nm in model.plant.input_names], axis=1)
    t = result.col("t")
    if "change_time" in values:
        late = t >= float(values["change_time"][0])
        if np.any(late):
            xs = np.stack([result.col(nm) for nm in model.plant.state_names[:2]], axis=1)
            out["max_state_norm_after_change"] = float(np.linalg.norm(xs[late], axis=1).max())
            out["rms_state_norm_after_change"] = float(np.sqrt(np.mean(np.sum(xs[late] ** 2, axis=1))))
            out["effort_after_change"] = float(np.sum(u[late] ** 2) * (t[1] - t[0]))
            out["after_change_note"] = "logged samples with t >= change_time"
    out["rms_command"] = np.sqrt(np.mean(u ** 2, axis=0)).tolist()
    out["effort"] = float(np.sum(u ** 2) * (t[1] - t[0]) if t.size > 1 else 0.0)
    out["effort_note"] = "integral of u^2 dt over the logged samples"
    if "W" in result.columns or any(c.startswith("W_") for c in result.columns):
        out["weights_final"] = result.final("W", method.N).tolist()
    if "input_violations" in result.columns:
        out["input_violations"] = int(result.final("input_violations", 1)[0])
    if "cbf_interventions" in result.columns:
        out["cbf_interventions"] = int(result.final("cbf_interventions", 1)[0])
        out["cbf_infeasible"] = int(result.final("cbf_infeasible", 1)[0])
    if "resid" in result.columns or "resid_1" in result.columns:
        out["max_abs_stationarity_residual"] = float(np.abs(result.block("resid", method.m_in)).max())
    return out


@dataclass
class IadpState:
    initialised: bool = False
    k: int = 0
    mem: CriticMemory = None
    u_last: np.ndarray = None
    pd_prev: np.ndarray = None
    u_hat: np.ndarray = None
    du: np.ndarray = None
    resid: np.ndarray = None
    theta_err: float = 0.0
    buffer_lmin: float = 0.0
    buffer_lmax: float = 0.0
    buffer_rank: int = 0
    input_violations: int = 0
    rec_phase: int = 0
    h: float = 0.0
    cbf_interventions: int = 0
    cbf_infeasible: int = 0

    @property
    def W(self):
        return self.mem.W

    @property
    def buffer_count(self):
        return self.mem.count

    def copy(self) -> "IadpState":
        out = IadpState()
        out.__dict__ = {k: (v.copy() if isinstance(v, (np.ndarray, CriticMemory)) else v)
                        for k, v in self.__dict__.items()}
        return out


class IadpRuntime:
    """Python reference of the generated ``init``/``step`` of :class:`IadpController`."""

    def __init__(self, method: IadpController, values):
        self.M = method
        self.v = {k: np.asarray(x, float).reshape(-1) for k, x in values.items()}
        ks = method.kernels("py_")
        self.f_terms, self.f_eval, self.f_applied = ks[:3]
        if method.barrier is not None:
            self.f_cbf, self.f_qp = ks[3], ks[4]
        self.learner = CriticLearner(self.f_eval, method.N, method.m_in)
        self.state = IadpState()

    def init(self) -> int:
        M, v = self.M, self.v
        if first_violation(M.checked_params(), v) >= 0:
            return status.BAD_PARAMS
        s = IadpState()
        s.mem = new_memory(M.N, M.m_in, M.P_max, v["W0"])
        s.u_last = v["u_init"].copy()
        s.pd_prev = np.zeros(max(M.np_, 1))
        s.u_hat, s.du, s.resid = np.zeros(M.m_in), np.zeros(M.m_in), np.zeros(M.m_in)
        s.initialised = True
        self.state = s
        return status.OK

    def step(self, meas, ref):
        s0, v, M = self.state, self.v, self.M
        n, m = M.n, M.m_in
        if not s0.initialised:
            return status.NOT_INITIALISED, np.zeros(m)
        if not (np.all(np.isfinite(meas)) and np.all(np.isfinite(ref))):
            return status.NONFINITE_INPUT, s0.u_last.copy()
        if not guards.inputs_plausible(v, meas, ref):
            return status.IMPLAUSIBLE_INPUT, s0.u_last.copy()
        h = scalar(v, "control_period")
        beta, cbar, pol = v["beta"], scalar(v, "cbar"), scalar(v, "policy")
        x, xd0 = meas[:n], meas[n:2 * n]
        u0 = s0.u_last
        # 1. model terms of the incremental system at the measured state (6.32)
        F, G, K = (np.asarray(o, float) for o in self.f_terms(x, xd0, v["gbar"], v["Q"]))
        F, K = F.reshape(-1), float(K.reshape(-1)[0])
        # 2. learned command (6.34)/(6.35) (or the consistent stationary point) under W_k
        W = s0.mem.W
        Y, Th, delta, z, resid = self.learner.eval(F, G, K, u0, W, beta, cbar, pol)
        u_hat = u0 + delta
        u = u_hat.copy()
        code = status.OK
        s = s0.copy()
        # 3. safety filter (6.53)
        if M.barrier is not None:
            npos = M.np_
            pd = xd0[:npos]
            pdd0 = (pd - s0.pd_prev) / h if s0.k > 0 else np.zeros(npos)
            bp = [v[q.name] for q, _ in M.barrier.params]
            a, lb, hv = self.f_cbf(x[:npos], pd, pdd0, u0, v["alpha"], v["cbf_gbar"], *bp)
            a = np.asarray(a, float).reshape(1, m)
            lb = np.asarray(lb, float).reshape(1)
            s.h = float(np.asarray(hv).reshape(-1)[0])
            if int(scalar(v, "safety_filter")) == 1:
                A, lbn, const_ok = sqp.normalise_rows(a, lb)
                flag = 3
                if const_ok:
                    zq, sflag = sqp.solve(self.f_qp, 2.0 * np.eye(m), -2.0 * u_hat, A, lbn, np.full(1, np.inf),
                                          -beta, beta)
                    viol = sqp.max_violation(A, lbn, np.full(1, np.inf), -beta, beta, zq) \
                        if np.all(np.isfinite(zq)) else np.inf
                    flag = 1 if sflag != 0 else (2 if not viol <= scalar(v, "feas_tol") else 0)
                if flag == 0:
                    if np.any(np.abs(zq - u_hat) > INTERVENE_RTOL * beta):
                        u = zq.copy()
                else:   # best effort: the box vertex that maximises the (normalised) row
                    u = np.array([beta[j] if A[0, j] >= 0.0 else -beta[j] for j in range(m)])
                    s.cbf_infeasible += 1
                    code = status.BRAKING
                if flag != 0 or np.any(u != u_hat):
                    s.cbf_interventions += 1
        # actuator limits: the saturated command is the applied one (u_0 of the next increment, the data)
        u, limited = guards.limit_command(v, u)
        if limited and code == status.OK:
            code = status.COMMAND_LIMITED
        # 4. the sample of the applied command (the filtered and saturated command is the data)
        if np.any(u != u_hat):
            Y, Th = (np.asarray(o, float) for o in self.f_applied(F, G, K, u0, u, beta, cbar))
            Y, Th = Y.reshape(-1), float(Th.reshape(-1)[0])
        # 5. buffer and update law (6.33) by backward Euler
        rec = s0.rec_phase == 0
        res = self.learner.learn(s0.mem, Y, Th, (F, G, K, u0.copy()), rec, int(scalar(v, "P")), scalar(v, "kc"),
                                 scalar(v, "ke"), v["Gamma"], h, scalar(v, "W_max"), beta, cbar, pol)
        if res is None:
            return status.NUMERIC, s0.u_last.copy()
        mem, s.buffer_lmin, s.buffer_lmax, s.buffer_rank = res
        if not (np.all(np.isfinite(mem.W)) and np.all(np.isfinite(u)) and np.isfinite(Th)):
            return status.NONFINITE_OUTPUT, s0.u_last.copy()
        s.theta_err = Th + float(W @ Y)
        if np.any(np.abs(u) > beta):
            s.input_violations += 1
        s.mem = mem
        s.u_hat, s.du, s.resid = u_hat, u - u0, resid
        if M.barrier is not None:
            s.pd_prev = xd0[:M.np_].copy()
        s.u_last = u.copy()
        s.rec_phase = record_phase_next(s0.rec_phase, int(scalar(v, "record_every")))
        s.k += 1
        self.state = s
        return code, u


# ======================================================= chapter 7: decoupled tracking
class IadpTrackController(ControllerMethod):
    """Decoupled incremental tracking with parallel 2-D critics on the time-delay subsystems (Ch. 7)."""

    template = "iadp_track_controller.c.j2"

    def __init__(self, n: int, *, gbar, k1, k2, Q, cbar, beta, Gamma, kt, ke, P, record_every, W0=0.0,
                 policy: int = 0, tde_source: int = 1, diff_filter: float = 0.0, tde_sync: int = 0,
                 P_max: int | None = None, joint_names: Sequence[str] | None = None, origin_notes: Sequence[str] = (),
                 W_max: float = W_MAX, u_init=0.0):
        self.name = "iadp_track"
        self.basis = si.tracking_basis()
        self.n, self.N, self.m_in = n, self.basis.N, 1
        self.nmeas, self.nref, self.nu = 3 * n, 3 * n, n
        self.P_max = int(P_max or 2 * max(int(P), self.N))
        self.joint_names = tuple(joint_names or [f"q{i + 1}" for i in range(n)])
        self.origin_notes = tuple(origin_notes)
        Q = np.asarray(Q, float)
        Q = np.broadcast_to(Q, (n, 2)) if Q.size == 2 else Q.reshape(n, 2)
        self.params = (
            Param("gbar", _vec(gbar, n), "rad/(s^2 N m)", "constant g_bar_i of the incremental subsystems",
                  "(7.4)-(7.7)", size=n, positive=True),
            Param("k1", _vec(k1, n), "1/s^2", "error-subsystem gain k_i1", "(7.10)", size=n, positive=True),
            Param("k2", _vec(k2, n), "1/s", "error-subsystem gain k_i2", "(7.10)", size=n, positive=True),
            Param("Q", tuple(Q.reshape(-1).tolist()), "-", "per joint [Q_i11, Q_i22] (Q_i diagonal)", "(7.14)",
                  size=2 * n, low=0.0),
            Param("cbar", _vec(cbar, n), "-", "TDE-error weight: xi_oi = cbar_i |Delta_u_ib|", "(7.14)", size=n,
                  low=0.0),
            Param("beta", _vec(beta, n), "N m", "bound |Delta_u_ib| <= beta_i per joint (a scalar sets every "
                  "joint's)", "(7.15), (7.45)", size=n, positive=True),
            *learning_params(self.N, Gamma=Gamma, kc=kt, ke=ke, P=P, record_every=record_every, W0=W0,
                             P_max=self.P_max, eq="(7.44)", ncrit=n, names=self.basis.names, W_max=W_max,
                             assumption="Assumption 7.2"),
            Param("critic", 1, "-", "1: apply the learned Delta_u_ib (7.45); 0: zero critic (Delta_u_ib = 0, "
                  "learning still runs)", "(7.46)", integer=True, low=0, high=1),
            Param("tde_source", tde_source, "-", "x'_i2,0: 0 = measured (plant), 1 = backward differences of the "
                  "measured angles (the experiment)", "(7.5)", integer=True, low=0, high=1,
                  choices=(("measured", 0), ("differentiated", 1))),
            Param("diff_filter", diff_filter, "s", "time constant of the differentiation filter (0: none)",
                  "(7.5)", low=0.0),
            tde.sync_param(tde_sync, "u_i,0", "(7.5), (7.46)"),
            Param("u_init", _vec(u_init, n), "N m", "command before the first step (u_i,0)", "(7.46)", size=n),
        )
        self.log_signals = (
            LogSignal("W", n * self.N, "critic weights, joint after joint"),
            LogSignal("e1", n, "tracking error q - q_d"),
            LogSignal("e2", n, "velocity error q' - q_d'"),
            LogSignal("du_f", n, "incremental dynamic inversion Delta_u_if (7.10)"),
            LogSignal("du_b", n, "learned increment Delta_u_ib (7.45) (applied if critic = 1)"),
            LogSignal("resid", n, "stationarity residual of the policy per joint"),
            LogSignal("buffer_lmin", n, "lambda_min of B_i per joint"),
            LogSignal("input_violations", 1, "steps so far with |Delta_u_ib| > beta"),
        )

    def kernels(self, prefix: str) -> list[ca.Function]:
        F, G, K, s = si.tracking_terms(self.basis)
        f_terms = ca.Function(f"{prefix}terms", [s["e"], s["k1"], s["k2"], s["gbar"], s["Q"]],
                              [ca.densify(F), ca.densify(G), ca.densify(K)], ["e", "k1", "k2", "gbar", "Q"],
                              ["F", "G", "K"])
        return [f_terms, si.eval_function(f"{prefix}eval", self.N, 1)]

    def sample_kernel_input(self, fname, iname, shape, rng):
        if iname == "beta":
            return rng.uniform(0.05, 2.0, shape)
        return None

    def describe_symbolic(self) -> list[str]:
        lines = [f"critics:     {self.n} parallel 2-D critics, Phi_i = [" + ", ".join(self.basis.names)
                 + f"] (Sec. 7.5), buffer capacity P_MAX = {self.P_max} each",
                 "  Y_i = grad(Phi_i)(A_i e_i + B_i Delta_u_ib) (7.42), Theta_i = e'Q_i e + W(Delta_u_ib) + "
                 "cbar_i^2 Delta_u_ib^2 (7.14); Delta_u_if (7.10); u = u_0 + Delta_u_f + Delta_u_b (7.46)",
                 "kernels:     (derived by CasADi; generated to <model>_controller_kernels.c)"]
        lines += _describe_kernels(self.kernels("k_"))
        lines += ["  " + s for s in self.origin_notes]
        return lines

    def template_context(self, prefix: str) -> dict:
        return dict(N=self.N, n=self.n, P_max=self.P_max)

    def metrics(self, model, values, result) -> dict:
        return tracking_metrics(model, values, result, self)

    def python_runtime(self, values):
        return IadpTrackRuntime(self, values)


def tracking_metrics(model, values, result, method) -> dict:
    n = method.n
    out: dict = {}
    mons = result.monitors
    if "tracking_error" in mons:
        out["max_abs_tracking_error"] = mons["tracking_error"]["max_abs"]
    ci = result.extra.get("command_increments", {})
    if "u_max_abs" in ci:
        out["max_abs_command"] = ci["u_max_abs"]
    if result.data.shape[0] == 0:
        return out
    e1 = result.block("e1", n)
    out["rms_tracking_error"] = np.sqrt(np.mean(e1 ** 2, axis=0)).tolist()
    if "kp_switch" in values:   # the printed reference jumps at the task change: the error before it
        early = result.col("t") < float(values["kp_switch"][0])
        if np.any(early):
            out["max_abs_tracking_error_before_switch"] = np.abs(e1[early]).max(axis=0).tolist()
    du_f, du_b = result.block("du_f", n), result.block("du_b", n)
    applied = float(values["critic"][0]) > 0
    tot = du_f + (du_b if applied else 0.0)
    rb, rt = np.sqrt(np.mean(du_b ** 2, axis=0)), np.sqrt(np.mean(tot ** 2, axis=0))
    out["critic_share"] = (np.where(rt > 0, rb / np.maximum(rt, 1e-300), 0.0) * (1.0 if applied else 0.0)).tolist()
    out["critic_share_note"] = ("RMS of the applied Delta_u_ib over RMS of the whole increment Delta_u_if + "
                                "Delta_u_ib, per joint, logged samples (0 with critic = 0)")
    out["weights_final"] = result.final("W", n * method.N).reshape(n, method.N).tolist()
    out["input_violations"] = int(result.final("input_violations", 1)[0])
    out["max_abs_stationarity_residual"] = float(np.abs(result.block("resid", n)).max())
    return out


@dataclass
class TrackState:
    initialised: bool = False
    k: int = 0
    mems: list = field(default_factory=list)
    u_last: np.ndarray = None
    q_prev: np.ndarray = None
    vel: np.ndarray = None
    acc: np.ndarray = None
    fc: float = 0.0
    e1: np.ndarray = None
    e2: np.ndarray = None
    du_f: np.ndarray = None
    du_b: np.ndarray = None
    resid: np.ndarray = None
    buffer_lmin: np.ndarray = None
    input_violations: int = 0
    u_prev2: np.ndarray = None      # u_(k-2) and the synchroniser stages (tde_sync)
    sy1: np.ndarray = None
    sy2: np.ndarray = None
    rec_phase: int = 0              # steps since the last recording (record_phase_next)

    @property
    def W(self):
        return np.concatenate([m.W for m in self.mems])

    def copy(self) -> "TrackState":
        out = TrackState()
        out.__dict__ = {k: (v.copy() if isinstance(v, np.ndarray) else ([m.copy() for m in v] if k == "mems" else v))
                        for k, v in self.__dict__.items()}
        return out


class IadpTrackRuntime:
    """Python reference of the generated ``init``/``step`` of :class:`IadpTrackController`."""

    def __init__(self, method: IadpTrackController, values):
        self.M = method
        self.v = {k: np.asarray(x, float).reshape(-1) for k, x in values.items()}
        self.f_terms, self.f_eval = method.kernels("py_")
        self.learner = CriticLearner(self.f_eval, method.N, 1)
        self.state = TrackState()

    def init(self) -> int:
        M, v = self.M, self.v
        n, N = M.n, M.N
        h = scalar(v, "control_period")
        if first_violation(M.checked_params(), v) >= 0:
            return status.BAD_PARAMS
        z = np.zeros(n)
        self.state = TrackState(True, 0, [new_memory(N, 1, M.P_max, v["W0"][i * N:(i + 1) * N]) for i in range(n)],
                                v["u_init"].copy(), z.copy(), z.copy(), z.copy(),
                                tde.filter_coefficient(h, scalar(v, "diff_filter")), z.copy(), z.copy(), z.copy(),
                                z.copy(), z.copy(), z.copy(), 0, v["u_init"].copy(), v["u_init"].copy(),
                                v["u_init"].copy())
        return status.OK

    def step(self, meas, ref):
        s0, v, M = self.state, self.v, self.M
        n, N = M.n, M.N
        if not s0.initialised:
            return status.NOT_INITIALISED, np.zeros(n)
        if not (np.all(np.isfinite(meas)) and np.all(np.isfinite(ref))):
            return status.NONFINITE_INPUT, s0.u_last.copy()
        if not guards.inputs_plausible(v, meas, ref):
            return status.IMPLAUSIBLE_INPUT, s0.u_last.copy()
        h = scalar(v, "control_period")
        q = meas[:n]
        if int(scalar(v, "tde_source")) == 0:
            vel, acc = meas[n:2 * n].copy(), meas[2 * n:3 * n].copy()
        else:
            vel, acc = tde.differentiate(q, s0.q_prev, s0.vel, s0.acc, h, s0.fc, s0.k == 0)
        qd, qdd, qddd = ref[:n], ref[n:2 * n], ref[2 * n:3 * n]
        e1, e2 = q - qd, vel - qdd
        pol = scalar(v, "policy")
        rec = s0.rec_phase == 0
        P = int(scalar(v, "P"))
        s = s0.copy()
        du_f, du_b, resid, lmin = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
        violated = False
        for i in range(n):
            k1, k2, gb = v["k1"][i], v["k2"][i], v["gbar"][i]
            du_f[i] = (qddd[i] - acc[i] - k1 * e1[i] - k2 * e2[i]) / gb            # (7.10)
            F, G, K = (np.asarray(o, float) for o in self.f_terms(np.array([e1[i], e2[i]]), k1, k2, gb,
                                                                   v["Q"][2 * i:2 * i + 2]))
            F, K = F.reshape(-1), float(K.reshape(-1)[0])
            cbar, beta = v["cbar"][i], v["beta"][i:i + 1]
            mem = s0.mems[i]
            Y, Th, d, z, r = self.learner.eval(F, G, K, np.zeros(1), mem.W, beta, cbar, pol)
            res = self.learner.learn(mem, Y, Th, (F, G, K, np.zeros(1)), rec, P, v["kc"][i], v["ke"][i],
                                     v["Gamma"][i * N:(i + 1) * N], h, scalar(v, "W_max"), beta, cbar, pol)
            if res is None:
                return status.NUMERIC, s0.u_last.copy()
            s.mems[i], lmin[i] = res[0], res[1]
            du_b[i], resid[i] = d[0], r[0]
            if abs(du_b[i]) > beta[0]:
                violated = True
        on = 1.0 if int(scalar(v, "critic")) == 1 else 0.0
        if tde.sync_enabled(v):
            s.sy1, s.sy2 = tde.synchronise(s0.u_last, s0.u_prev2, s0.sy1, s0.sy2, s0.fc)
            u0 = s.sy2
        else:
            u0 = s0.u_last
        u = u0 + du_f + on * du_b                                                   # (7.46)
        if not (np.all(np.isfinite(u)) and all(np.all(np.isfinite(mm.W)) for mm in s.mems)):
            return status.NONFINITE_OUTPUT, s0.u_last.copy()
        u, limited = guards.limit_command(v, u)    # u_i,0 of the next step is the applied torque
        if violated:
            s.input_violations += 1
        s.q_prev, s.vel, s.acc = q.copy(), vel, acc
        s.e1, s.e2, s.du_f, s.du_b, s.resid, s.buffer_lmin = e1, e2, du_f, du_b, resid, lmin
        s.u_prev2 = s0.u_last.copy()
        s.u_last = u.copy()
        s.rec_phase = record_phase_next(s0.rec_phase, int(scalar(v, "record_every")))
        s.k += 1
        self.state = s
        return (status.COMMAND_LIMITED if limited else status.OK), u
