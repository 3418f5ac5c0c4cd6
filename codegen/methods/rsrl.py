"""Chapter 5: off-policy risk-sensitive single-critic RL with experience replay (Sec. 5.1-5.2).

Everything about this method is in this file (kernels, parameters, the Python reference runtime,
metrics) plus its C runtime template ``templates/rsrl_controller.c.j2``, which mirrors
:class:`RsrlRuntime` line by line.  The symbolic pieces come from ``codegen/symbolic/critic.py``.

Symbolic kernels (CasADi Functions, generated to C):

* ``coords(meas, ref) -> (s, aux)``: critic state (x for regulation, eta = [e, x_r] for tracking) and
  the known time-varying signals the model terms need.
* ``model_terms(s, aux, p) -> (F, G, H, K, rd, uff, hmax)``: grad(Phi) f, grad(Phi) g, grad(Phi) h,
  L(s) (5.8), r_d, a feed-forward command and max_i h_i(s) (the constraints (5.3), < 0 inside).
* ``replay(F, G, H, K, rd, W, p) -> (Y, Theta, u, v, margin)``: policies (5.37)/(5.38) (or the
  unsaturated u = -1/2 R^-1 g^T grad(Phi)^T W), Y = F + G u + H v and Theta = r(s, u, v) (5.29),
  and the pointwise margin of condition (5.14).

Runtime algorithm per control step (period h), in this order:

1. s, aux; model terms at the measured state; a state outside a constraint (hmax >= 0, the barrier
   (5.8) undefined) returns OUTSIDE_SET.
2. Current sample under the current weights W_k: u_k (the command, plus uff), v_k, Y, Theta.
3. Experience buffer:
   * ``replay = 4``, Algorithm 4 (see :func:`alg4_decision`): ``alg4_data = 1`` (default) stores the
     recorded state's model terms (F_l, G_l, H_l, K_l, rd_l) and re-evaluates Y_l, Theta_l under W_k every
     step (the exact off-policy residual, with d(Theta_l + W'Y_l)/dW = Y_l by stationarity of the policy:
     Theorem 5.2's Theta_l = -W*'Y_l + eps_h,l holds); ``alg4_data = 0`` keeps (Y_l, Theta_l) as recorded
     (residual R (u_l - u*)^2 at W*).  Line 4 compares ||W_k - W_k-1|| / h (``xi_rate = 1``) or the
     per-step increment (``xi_rate = 0``) with xi.
   * ``replay = 5``, Algorithm 5: a grid of P states built at init stores (F_l, G_l, H_l, K_l, rd_l);
     every step each Y_l, Theta_l is re-evaluated under W_k with the same ``replay`` kernel.
     ``replace_every = k > 0`` replaces one grid entry every k steps by the current state's terms
     (sequentially, "replaced with online counterparts"); 0 keeps the grid.
4. Update law (5.32) (Alg. 4: sum over the buffer) or (5.57) (Alg. 5: (1/P) sum).  For regressors held
   at their step-k values the law is linear in W:
   Wdot = -Gamma (A W + c),  A = kc Y Y^T + ke' sum_l Y_l Y_l^T,  c = kc Y Theta + ke' sum_l Y_l Theta_l,
   ke' = ke (5.32) or ke/P (5.57).  It is integrated by backward Euler in W with the regressors held
   (linearly implicit):  (Gamma^-1 + h A) W_k+1 = Gamma^-1 W_k - h c.  Unconditionally stable for
   the held regressors (explicit Euler with Gamma = 5 I diverges at 1 ms on rsrl_orp, see
   tests/test_rsrl_discretisation.py) and with the continuous law's fixed points (A W + c = 0).
   Optional safeguard (``pd_guard = 1``, a departure): the step is scaled so that the critic's Hessian
   at 0 keeps lambda_min >= min(pd_floor, its current value) (:meth:`RsrlRuntime.pd_guard`).
   Weight bound (a modification of the printed law): a non-finite W_k+1 is refused (NONFINITE_OUTPUT, nothing
   committed); a finite one is projected onto the box |W_i| <= ``W_max`` (``guards.project_box``), before
   ``pd_guard``, whose step fraction then stays inside the box.  For the diagonal Gamma of (5.32) the
   componentwise clip is the projection in the Gamma^-1 metric of the Lyapunov function (5.33),
   V_er = 1/2 W~' Gamma^-1 W~; projection onto a convex set containing W* is non-expansive in that metric,
   so V_er(W_k+1) after the projection is <= V_er before it whenever max_i |W*_i| <= W_max.  The
   decrease (5.34)-(5.35) and the residual set (5.36) of Theorem 5.2, and the term (5.53) in the proof of
   Theorem 5.3, therefore still hold, and the weights are bounded by W_max at every step whatever the
   data (the bound on W^ that Theorem 5.3's proof takes from the UUB argument is now enforced).  If
   W_max < max_i |W*_i| the learned weights cannot reach W* (biased, still bounded).  The default
   ``W_max`` (:data:`W_MAX_DEFAULT`) does not bind in any nominal run; ``weight_projections`` counts the
   steps it did.
5. Actuator limits (a model's ``CommandLimits``): the command is saturated; the saturated command is what
   is stored and counted in input_violations; the step returns COMMAND_LIMITED (advisory) if it clipped.
6. Rank of B = sum_l Y_l Y_l^T (Assumption 5.5), its extreme eigenvalues, the input-violation count.

Cost of a step (the C runtime; the same arithmetic to rounding, the Python twin computes the same matrices
with numpy's eigvalsh):

* Algorithm 4's prioritised step (line 5) needs lambda_min(B) of P + 1 buffers: slot l replaced by the
  current sample, B_l = gram - Y_l Y_l' + Y Y', and the buffer as it is, gram.  All are rank-one downdates
  of one matrix, G = gram + Y Y' (B_l = G - Y_l Y_l', gram = G - Y Y').  G is reduced once to tridiagonal
  T = Q' G Q (Householder, as before); each candidate is lambda_min(T - w w') with w = Q' Y_l, found by
  inertia tests: below lambda_min(T), T - mu I is positive definite and det(T - w w' - mu I) =
  det(T - mu I) (1 - w' (T - mu I)^-1 w), so lambda_min(T - w w') < mu iff w' (T - mu I)^-1 w > 1 (an O(N)
  LDL' solve), at Newton steps on 1/s - 1 inside a certified bracket (Weyl and interlacing:
  lambda_min(T) - w'w <= lambda_min(T - w w') <= lambda_min(T)).  O(N^2) per candidate instead of a
  Householder reduction (O(N^3)) and a bisection each; the decision (the slot, the tie band) is unchanged.
* Eigenvalues are bisected to the width 4 eps |lambda| + eps ||T|| (LAPACK dstebz's default absolute
  tolerance, below the reduction's own backward error): a rank-deficient buffer's lambda_min ~ 0 no longer
  takes ~100 halvings to a relative width.
* The Gram sums are formed on the lower triangle (every reader takes them from there) in the order of the
  rank-one accumulation, in blocks of four rows by two columns; B is not formed again where it equals gram
  (no slot replaced) or gram + Y Y' (filling), nor gram at all in a sequential step (line 7: nothing reads it).
  The Householder reduction forms A22 v column by column (each entry of the lower triangle read once).
* Time slicing (``alg4_slice``, a departure for the step time; the default is all units: the printed search,
  decided in the sample's own step).  The prioritised search is :func:`search_units` = N + P work units:
  the N - 2 reflector columns of the snapshot G = gram + Y Y', T with the bracket of lambda_min(T),
  lambda_min of the buffer as it was (gram), the P candidates.  ``alg4_slice`` of them run per control step.
  A search started in step k0 decides in step k0 + ceil((N + P) / alg4_slice) - 1, on its snapshot: the
  buffer's Y_l and the sample (Y, Theta and model terms) of step k0, under W_k0 -- the decision the printed
  rule makes in step k0 (slot of the largest candidate, not below the buffer's lambda_min then, same tie
  band).  The slot then receives the k0 sample's model terms (its Y, Theta re-evaluated under W_k, as every
  slot's, with ``alg4_data = 1``; as recorded with 0).  What Theorem 5.2's argument takes from the buffer
  holds for the snapshot: a replacement never lowers lambda_min of the buffer it was decided on, so a rank
  once N stays N under W_k0 (with re-evaluated data B moves with W every step, in the printed rule too).
  Samples arriving while a search runs are not considered (Algorithm 4 on a subsampled stream); the
  weights are updated every step with the whole buffer; nothing is replaced until the decision.  B after a
  sliced replacement is gram's rank-two change (the slot's Y_l out, the sample's in).  The units of a
  non-deciding step run after every failure return, in place in the state (a refused step leaves it as it
  was); the deciding step's run before the update law, on a copy.
* ``pd_guard``'s bisection tests lambda_min(Hess) >= c as "no eigenvalue of the Hessian below c", one Sturm
  count instead of a bisection per halving.

Before 1., a measurement or reference entry outside the model's ``InputRanges`` returns IMPLAUSIBLE_INPUT
(after the finiteness test): command held, state unchanged, so no weight, buffer or replay entry is ever
computed from such a sample.  init checks every declared parameter domain (``<model>_param_check``) and
then only the structural conditions the domains cannot state (prod(grid_count) = P, grid inside the set).

The applied input may carry a documented exploration signal (:func:`probe_signal`, ``probe_amp`` > 0;
Sec. 5.2.2 uses none); the critic's data are evaluated under the target policy, so it moves only the states.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import casadi as ca
import numpy as np

from .. import guards, status
from ..errors import DeclarationError
from ..params import STEP_COUNT_MAX, Param, first_violation, scalar
from ..spec import ControllerMethod, LogSignal
from ..symbolic.critic import Critic

#: eigenvalues of B below RANK_RTOL * lambda_max count as zero (Assumption 5.5)
RANK_RTOL = 1e-10
#: Algorithm 4's lambda_min comparisons treat differences below TIE_RTOL * trace(B) as ties
TIE_RTOL = 1e-10
#: probing frequencies [rad/s] of the optional exploration signal (probe_amp > 0), incommensurate
PROBE_OMEGA = (1.3, 2.9, 6.1, 11.7)
#: bisections of the positive-definiteness safeguard (pd_guard = 1)
PD_BISECT = 30
#: time_to_converge: first logged time after which max|W - W_ref| stays within this
CONVERGED_TOL = 1e-2
#: default weight bound W_max: far above every weight of the nominal runs and tested variants (measured
#: max |W_i| = 11.94, rsrl_crsp_2dof's Riccati W0), so the projection acts only on an absurd update
W_MAX_DEFAULT = 1e4


def _vec(v, size):
    return tuple(float(x) for x in np.broadcast_to(np.asarray(v, float), (size,)))


class RsrlController(ControllerMethod):
    """Off-policy risk-sensitive single-critic RL with experience replay (Ch. 5)."""

    template = "rsrl_controller.c.j2"

    def __init__(self, critic: Critic, *, meas: ca.SX, ref: ca.SX, s_expr: ca.SX, aux_expr: ca.SX,
                 Gamma, kc, ke, P, xi, W0, replay=4, xi_rate=1, alg4_data=1, probe_amp=0.0, probe_decay=0.0, pd_guard=0, pd_floor=0.0,
                 grid=None, replace_every=0, W_max=W_MAX_DEFAULT, alg4_slice=None,
                 weights_reference=None, origin_notes: Sequence[str] = (),
                 kernel_sampler: Callable | None = None, P_max: int | None = None):
        self.critic = critic
        self.name = "rsrl"
        N, n, m = critic.N, critic.n, critic.m
        self.N, self.n, self.m_in, self.r, self.na = N, n, m, critic.r, critic.na
        self.nmeas, self.nref, self.nu = meas.numel(), ref.numel(), m
        self.meas_sym, self.ref_sym, self.s_expr, self.aux_expr = meas, ref, s_expr, aux_expr
        self.weights_reference = None if weights_reference is None else np.asarray(weights_reference, float)
        self.origin_notes = tuple(origin_notes)
        self.kernel_sampler = kernel_sampler
        self.has_grid = grid is not None
        if self.has_grid and aux_expr.numel() > 0:
            raise DeclarationError("Algorithm 5 grids are over the critic state; this critic needs aux signals")
        P_need = int(np.prod(grid[2])) if self.has_grid else 0
        self.P_max = int(P_max or 2 * max(int(P), N, P_need))
        #: work units of one prioritised search at P = P_MAX: N - 2 reflector columns, a bracket, P candidates
        self.units_max = search_units(N, self.P_max)
        self.params = (
            Param("Gamma", _vec(Gamma, N), "-", "learning gain (diagonal of Gamma)", "(5.32)", size=N,
                  positive=True),
            Param("kc", kc, "-", "weight of the current sample", "(5.32)", low=0.0),
            Param("ke", ke, "-", "weight of the experience buffer", "(5.32), (5.57)", low=0.0),
            Param("P", P, "-", f"experience buffer volume (capacity {self.P_max}; Alg. 5: the grid size)",
                  "Alg. 4/5", integer=True, low=1, high=self.P_max),
            Param("xi", xi, "-", "Alg. 4: prioritised replay while ||W_k - W_k-1|| > xi, sequential otherwise",
                  "Alg. 4", low=0.0),
            Param("xi_rate", xi_rate, "-", "Alg. 4 line 4: 1 = compare the rate ||W_k - W_k-1|| / h with xi "
                  "(sampling-independent, ||Wdot|| of (5.32)); 0 = the per-step increment with xi (literal; at "
                  "1 kHz prioritised only while ||Wdot|| > 1000 xi)", "Alg. 4", integer=True, low=0, high=1,
                  choices=(("increment", 0), ("rate", 1))),
            Param("alg4_data", alg4_data, "-", "Alg. 4 buffer content: 1 = the recorded state's model terms "
                  "(F_l, G_l, H_l, K_l, rd_l), Y_l and Theta_l re-evaluated under W_k every step (exact off-policy "
                  "residual, as Alg. 5); 0 = (Y_l, Theta_l) frozen as recorded (policy of the recording time)",
                  "(5.29), Alg. 4", integer=True, low=0, high=1,
                  choices=(("frozen", 0), ("reevaluated", 1))),
            Param("alg4_slice", self.units_max if alg4_slice is None else int(alg4_slice), "-",
                  "Alg. 4: work units of the prioritised search per control step (bounds the step time): the "
                  "N - 2 Householder columns of G = gram + Y Y', its tridiagonal and lambda_min bracket, the "
                  "buffer's lambda_min, the P candidates; a search takes ceil((N + P) / alg4_slice) steps, decided "
                  "on the snapshot of its first step; >= N + P: decided in the sample's own step as printed "
                  f"(default {self.units_max})",
                  "Alg. 4", integer=True, low=1, high=self.units_max),
            Param("probe_amp", probe_amp, "as u", "exploration added to the applied input: bound of |p_j(t)|, "
                  "p_j = amp e^(-decay t) (1/4) sum_i sin(omega_i t + (i+1) j), omega = " + str(PROBE_OMEGA)
                  + " rad/s; 0 = none (as printed: Sec. 5.2.2 uses no probing noise)", "Sec. 5.2.2 (departure)",
                  low=0.0),
            Param("probe_decay", probe_decay, "1/s", "decay rate of the exploration envelope", "Sec. 5.2.2 (departure)",
                  low=0.0),
            Param("pd_guard", pd_guard, "-", "safeguard (departure): scale each weight step so that the critic's "
                  "Hessian at 0 keeps lambda_min >= pd_floor (V* > 0, proof of Theorem 5.1); 0 = off (as printed)",
                  "Thm. 5.1 (departure)", integer=True, low=0, high=1),
            Param("pd_floor", pd_floor, "-", "lambda_min floor of the critic's Hessian at 0 (pd_guard = 1)",
                  "Thm. 5.1 (departure)", low=0.0),
            Param("replay", replay, "-", "experience buffer: 4 = Algorithm 4 (online), 5 = Algorithm 5 (grid)"
                  if self.has_grid else "experience buffer: 4 = Algorithm 4 (online prioritised replay)",
                  "Alg. 4/5", integer=True, low=4, high=5 if self.has_grid else 4,
                  choices=(("alg4", 4), ("alg5", 5)) if self.has_grid else (("alg4", 4),)),
            Param("W_max", W_max, "-", "weight bound: every update (5.32)/(5.57) is projected onto |W_i| <= W_max "
                  "(the Gamma^-1-metric projection of a diagonal Gamma; must exceed max |W*_i|, then the Lyapunov "
                  "function (5.33) does not increase by it)", "(5.33) (projection)", positive=True),
            Param("W0", _vec(W0, N), "-", "initial critic weights W(0), basis [" + ", ".join(critic.basis.names)
                  + "]", "(5.27)", size=N, require=(("abs(W0) <= W_max", "the initial weights must lie inside the "
                                                     "weight bound: raise W_max or change W0"),)),
            *critic.params,
        )
        if self.has_grid:
            lo, hi, cnt = grid
            self.params += (
                Param("grid_lower", _vec(lo, n), "as s", "Alg. 5: lower corner A_ of the grid", "Alg. 5", size=n),
                Param("grid_upper", _vec(hi, n), "as s", "Alg. 5: upper corner A^ of the grid", "Alg. 5", size=n,
                      require=(("grid_lower <= grid_upper", "the grid's upper corner lies below its lower corner"),)),
                Param("grid_count", tuple(int(c) for c in np.broadcast_to(cnt, (n,))), "-",
                      "Alg. 5: points per dimension c_i (inclusive of both corners); P = prod c_i", "Alg. 5",
                      size=n, integer=True, low=1, high=self.P_max),
                Param("replace_every", replace_every, "steps", "Alg. 5: replace one grid entry by the current "
                      "state's terms every k steps (0: never)", "Alg. 5", integer=True, low=0, high=STEP_COUNT_MAX),
            )
        self.log_signals = (
            LogSignal("W", N, "critic weights after the step"),
            LogSignal("theta_err", 1, "Bellman residual Theta + W_k^T Y of the current sample (5.31)"),
            LogSignal("margin", 1, "pointwise margin of condition (5.14) at the current state and weights"),
            LogSignal("buffer_count", 1, "samples in the experience buffer"),
            LogSignal("buffer_rank", 1, "rank of B = sum_l Y_l Y_l^T (Assumption 5.5)"),
            LogSignal("buffer_lmin", 1, "lambda_min of B", scale_of="buffer_lmax"),
            LogSignal("buffer_lmax", 1, "lambda_max of B"),
            LogSignal("replay_mode", 1, "Alg. 4 mode of this step: 0 fill, 1 prioritised, 2 sequential; "
                      "Alg. 5: 3"),
            LogSignal("pd_scale", 1, "pd_guard: fraction of the step (5.32) taken (1 = the full step)"),
            LogSignal("input_violations", 1, "steps so far with |u_j| > beta_j (saturated policies)"),
            LogSignal("weight_projections", 1, "steps so far whose weight update was projected onto |W_i| <= W_max"),
        )

    # ------------------------------------------------------------ symbolic
    def kernels(self, prefix: str) -> list[ca.Function]:
        return self.critic.kernels(prefix, self.meas_sym, self.ref_sym, self.s_expr, self.aux_expr)

    def sample_kernel_input(self, fname, iname, shape, rng):
        if self.kernel_sampler is None:
            return None
        return self.kernel_sampler(fname, iname, shape, rng)

    def describe_symbolic(self) -> list[str]:
        c = self.critic
        lines = [f"critic:      n = {c.n} critic states [{', '.join(c.state_names)}], N = {c.N} basis terms, "
                 f"m = {c.m} inputs, r = {c.r if c.h is not None else 0} pseudo-controls; buffer capacity "
                 f"P_MAX = {self.P_max}",
                 "  basis Phi = [" + ", ".join(c.basis.names) + "]",
                 "  policy:    " + ("u = -beta tanh(R^-1 g' grad(Phi)' W / (2 beta)) (5.37), W(u) = "
                                    "2 beta^2 R (z tanh z - log cosh z) ((5.9) in z)" if c.saturated else
                                    "u = -1/2 R^-1 g' grad(Phi)' W (unsaturated), W(u) = u' R u")
                 + ("; v = -1/(2 rho) h' grad(Phi)' W (5.38)" if c.h is not None else ""),]
        lines += self.kernel_lines()
        if self.weights_reference is not None:
            lines.append("  reference weights W* = " + np.array2string(self.weights_reference, precision=6))
        for note in self.origin_notes:
            lines.append("  " + note)
        return lines

    def template_context(self, prefix: str) -> dict:
        cp = [dict(name=p.name, size=p.size) for p in self.critic.params]
        return dict(N=self.N, n=self.n, m=self.m_in, r=self.r, na=self.na, P_max=self.P_max,
                    has_grid=self.has_grid, critic_params=cp, saturated=self.critic.saturated,
                    pd_bisect=PD_BISECT, probe_omega=", ".join(repr(float(w)) for w in PROBE_OMEGA))

    # ------------------------------------------------------------- runtime
    def python_runtime(self, values: Mapping[str, np.ndarray]):
        return RsrlRuntime(self, values)

    def grid_points(self, values) -> np.ndarray:
        """Alg. 5 line 1: the P grid states (first dimension fastest), each (n,)."""
        lo, hi = values["grid_lower"], values["grid_upper"]
        cnt = np.asarray(values["grid_count"]).astype(int)
        P = int(np.prod(cnt))
        pts = np.zeros((P, self.n))
        for l in range(P):
            rem = l
            for i in range(self.n):
                j = rem % cnt[i]
                rem //= cnt[i]
                pts[l, i] = lo[i] if cnt[i] == 1 else lo[i] + (hi[i] - lo[i]) * j / (cnt[i] - 1)
        return pts

    def validate(self, model, values) -> None:
        P = int(values["P"][0])
        if P < self.N:
            raise DeclarationError(f"{model.name}: P = {P} < N = {self.N}: rank(B) = N (Assumption 5.5) cannot "
                                   f"hold; set P >= {self.N}")
        rt = RsrlRuntime(self, values)
        if self.has_grid and int(values["replay"][0]) == 5:
            cnt = np.asarray(values["grid_count"]).astype(int)
            if int(np.prod(cnt)) != P:
                raise DeclarationError(f"{model.name}: Algorithm 5 replays the whole grid: P = {P} must equal "
                                       f"prod(grid_count) = {int(np.prod(cnt))}")
            for pt in self.grid_points(values):
                terms = rt.model_terms(pt, np.zeros(self.na))
                if not (terms[6] < 0 and all(np.all(np.isfinite(t)) for t in terms)):
                    raise DeclarationError(f"{model.name}: Algorithm 5 grid point {pt.tolist()} is outside the "
                                           "constraint set or makes a model term non-finite; shrink the grid")
        # the barriers (5.8) are undefined outside the constraint set: refuse such initial states
        x0 = model.initial_state(values)
        ref0 = model.reference_at(values, 0.0)
        meas0 = x0
        if model.sensor is not None:   # the controller measures the sensor's output (noise-free, u = 0)
            from ..plants.generated import GeneratedPlant

            sen = model.sensor
            sp = np.concatenate([np.asarray(values[nm], float).reshape(-1) for nm in sen.param_names]) \
                if sen.param_names else np.zeros(0)
            meas0 = np.asarray(sen.function("sen0", model.plant)(0.0, x0, np.zeros(model.plant.nu),
                                                                 GeneratedPlant(model, values).p(), sp, np.zeros(sen.nw)),
                               float).reshape(-1)
        s0, aux0 = (np.asarray(o, float).reshape(-1) for o in rt.f_coords(meas0, ref0))
        terms = rt.model_terms(s0, aux0)
        if not (terms[6] < 0 and np.isfinite(terms[3])):
            raise DeclarationError(f"{model.name}: the initial state {np.round(x0, 6).tolist()} is outside the "
                                   f"constraint set (max_i h_i = {terms[6]:.4g} must be < 0) or the state penalty "
                                   "L (5.8) is not finite there; change the initial state")

    # ------------------------------------------------------------- metrics
    def metrics(self, model, values, result) -> dict:
        """Chapter-5 metrics: weights, convergence time, violations, buffer rank and conditioning."""
        N = self.N
        out: dict = {}
        if result.data.shape[0] == 0:
            return out
        W = result.block("W", N)
        t = result.col("t")
        out["weights_final"] = W[-1].tolist()
        if self.weights_reference is not None:
            err = np.max(np.abs(W - self.weights_reference), axis=1)
            out["weights_reference"] = self.weights_reference.tolist()
            out["weights_max_abs_error"] = float(err[-1])
            bad = np.flatnonzero(err > CONVERGED_TOL)
            if bad.size == 0:
                out["time_to_converge"] = float(t[0])
            elif bad[-1] + 1 < err.size:
                out["time_to_converge"] = float(t[bad[-1] + 1])
            else:
                out["time_to_converge"] = None
        else:
            out["weights_reference"] = None
            out["weights_max_abs_error"] = None
            out["time_to_converge"] = None
        # a run the controller ended with outside_set reached the boundary of the constraint set: count it
        out["state_violations"] = int(result.monitors.get("state_violations", {}).get("violations", 0)) \
            + (1 if result.status == "outside_set" else 0)
        out["input_violations"] = int(result.final("input_violations", 1)[0])
        out["weight_projections"] = int(result.final("weight_projections", 1)[0])
        out["ppf_violations"] = int(result.monitors.get("ppf_violations", {}).get("violations", 0))
        out["buffer_rank"] = int(result.final("buffer_rank", 1)[0])
        out["buffer_min_eigenvalue"] = float(result.final("buffer_lmin", 1)[0])
        xs = np.stack([result.col(c) for c in model.plant.state_names], 1)
        out["final_state_norm"] = float(np.linalg.norm(xs[-1]))
        mg = result.col("margin")
        out["condition_514_min_margin"] = float(mg.min())
        out["condition_514_fail_fraction"] = float(np.mean(mg <= 0.0))
        return out


# ======================================================= Python reference runtime
def alg4_decision(count: int, P: int, dW: float, xi: float, cand_fn, lmin: float, tie: float, nxt: int):
    """Algorithm 4, one step, as read from its pseudocode: (slot or -1, mode, next sequential slot).

    * while the buffer holds fewer than P samples (line 1, n_r < P): append the current (Y, Theta);
    * while the weights move, ||W_k - W_k-1|| > xi (line 4; the per-step increment, as printed):
      replace the slot l maximising lambda_min(B) with slot l replaced by the current sample, if that
      maximum is >= the current lambda_min (ties within TIE_RTOL * trace(B): the first such slot);
    * otherwise (line 7): cyclic replacement, slot ``nxt``, then nxt = (nxt + 1) mod P.
    """
    if count < P:
        return count, 0, nxt
    if dW > xi:
        cand = np.array([cand_fn(j) for j in range(P)])
        best = cand.max()
        slot = int(np.flatnonzero(cand >= best - tie)[0])
        return (slot if best >= lmin - tie else -1), 1, nxt
    return nxt, 2, (nxt + 1) % P


def search_units(N: int, P: int) -> int:
    """Work units of one prioritised search (``alg4_slice``): max(N - 2, 0) Householder columns of the
    snapshot G = gram + Y Y', one for its tridiagonal T with the bracket of lambda_min(T), one for lambda_min
    of the buffer as it was, and one per candidate slot."""
    return max(N - 2, 0) + 2 + P


def probe_signal(t: float, m: int, amp: float, decay: float) -> np.ndarray:
    """Exploration added to the behaviour input (a departure: Sec. 5.2.2 uses none), channel j:
    p_j(t) = amp e^(-decay t) (1/4) sum_i sin(PROBE_OMEGA_i t + (i + 1) j), |p_j| <= amp.
    The critic's data are re-evaluated under the target policy, so p moves only the visited states."""
    out = np.zeros(m)
    if amp == 0.0:
        return out
    env = amp * np.exp(-decay * t) * 0.25
    for j in range(m):
        acc = 0.0
        for i, w in enumerate(PROBE_OMEGA):
            acc += np.sin(w * t + (i + 1) * j)
        out[j] = env * acc
    return out


def grid_size(count, cap: int) -> int:
    """prod(count), or cap + 1 as soon as a partial product exceeds cap (the C init cannot overflow)."""
    P = 1
    for c in np.asarray(count).astype(int):
        P *= int(c)
        if P > cap:
            return cap + 1
    return P


def _eig_summary(B: np.ndarray) -> tuple[float, float, int]:
    ev = np.linalg.eigvalsh(B)
    lmax = float(ev[-1])
    return float(ev[0]), lmax, int(np.sum(ev > RANK_RTOL * max(lmax, 1e-300)))


@dataclass
class RsrlState:
    """Runtime state of the chapter-5 controller (the Python twin of ``<model>_state_t``)."""

    initialised: bool = False
    k: int = 0
    W: np.ndarray = None
    W_prev: np.ndarray = None
    u_last: np.ndarray = None
    bY: np.ndarray = None      # Alg. 4: Y_l (P_max x N)
    bT: np.ndarray = None      # Alg. 4: Theta_l
    bF: np.ndarray = None      # Alg. 5: grad(Phi) f at x_l (P_max x N)
    bG: np.ndarray = None      # grad(Phi) g (P_max x N x m)
    bH: np.ndarray = None      # grad(Phi) h (P_max x N x r)
    bK: np.ndarray = None      # L(x_l)
    bR: np.ndarray = None      # r_d(x_l)
    count: int = 0
    next: int = 0
    buffer_rank: int = 0
    buffer_lmin: float = 0.0
    buffer_lmax: float = 0.0
    replay_mode: int = 0
    input_violations: int = 0
    theta_err: float = 0.0
    margin: float = 0.0
    pd_scale: float = 1.0
    weight_projections: int = 0
    # Alg. 4's prioritised search in progress (alg4_slice < N + P): decided when pend_next reaches the
    # search's units, on the candidates of the snapshot taken in its first step
    pend_active: bool = False
    pend_next: int = 0
    pend_cand: np.ndarray = None   # lambda_min with slot l replaced by the pending sample (snapshot)
    pend_lmin: float = 0.0         # lambda_min of the buffer as it was (snapshot)
    pend_tie: float = 0.0
    pend_terms: tuple = None       # the pending sample's (F, G, H, K, rd)
    pend_YT: tuple = None          # its (Y, Theta) as recorded

    @property
    def buffer_count(self) -> int:
        return self.count

    def copy(self) -> "RsrlState":
        out = RsrlState()
        out.__dict__ = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in self.__dict__.items()}
        return out   # pend_terms / pend_YT are tuples of arrays never written in place


class RsrlRuntime:
    """Python reference of the generated ``init``/``step`` (same order of operations)."""

    def __init__(self, method: RsrlController, values: Mapping[str, np.ndarray]):
        self.method = method
        self.v = {k: np.asarray(v, float).reshape(-1) for k, v in values.items()}
        self.f_coords, self.f_model, self.f_replay, self.f_hess = method.kernels("py_")
        self.cp = [self.v[p.name] for p in method.critic.params]
        self._map = {}
        self.state = RsrlState()

    def model_terms(self, s, aux):
        F, G, H, K, rd, uff, hmax = self.f_model(s, aux, *self.cp)
        return (np.asarray(F, float).reshape(-1), np.asarray(G, float), np.asarray(H, float),
                float(K), float(rd), np.asarray(uff, float).reshape(-1), float(hmax))

    def replay(self, F, G, H, K, rd, W):
        Y, Th, u, v, mg = self.f_replay(F, G, H, K, rd, W, *self.cp)
        return (np.asarray(Y, float).reshape(-1), float(Th), np.asarray(u, float).reshape(-1),
                np.asarray(v, float).reshape(-1), float(mg))

    def replay_many(self, bF, bG, bH, bK, bR, W):
        """The replay kernel on P buffer entries at once (CasADi map of the same Function)."""
        P = bF.shape[0]
        if P not in self._map:
            self._map[P] = self.f_replay.map(P)
        Gc = np.concatenate([bG[l] for l in range(P)], axis=1)
        Hc = np.concatenate([bH[l] for l in range(P)], axis=1)
        cp = [np.asarray(c).reshape(-1, 1) for c in self.cp]
        Y, Th, *_ = self._map[P](bF.T, Gc, Hc, bK.reshape(1, -1), bR.reshape(1, -1), W.reshape(-1, 1), *cp)
        return np.asarray(Y, float).T, np.asarray(Th, float).reshape(-1)

    def hess_min(self, W) -> float:
        """lambda_min of the critic's Hessian at the origin, d^2 (W^T Phi)/ds^2 (0)."""
        return float(np.linalg.eigvalsh(np.asarray(self.f_hess(W), float))[0])

    def pd_guard(self, W, Wn, floor):
        """Safeguard (a departure, not in Ch. 5): W+ = W + a (Wn - W) with the largest a in [0, 1]
        (PD_BISECT bisections) such that lambda_min(Hess(W+)) >= c = min(floor, lambda_min(Hess(W))).
        lambda_min of an affine matrix function is concave in a, so {a : >= c} is an interval [0, a*].
        (The C runtime tests lambda_min >= c as a Sturm count: no eigenvalue below c.)"""
        if self.hess_min(Wn) >= floor:
            return Wn, 1.0
        c = min(floor, self.hess_min(W))
        lo, hi = 0.0, 1.0
        for _ in range(PD_BISECT):
            mid = 0.5 * (lo + hi)
            if self.hess_min(W + mid * (Wn - W)) >= c:
                lo = mid
            else:
                hi = mid
        return W + lo * (Wn - W), lo

    def init(self) -> int:
        M, v = self.method, self.v
        N, m, r, Pm = M.N, M.m_in, M.r, M.P_max
        # every declared domain (Python twin of <model>_param_check over the method's parameters; the
        # guards' meas_min ... cmd_max are checked by Model.resolve), incl. 1 <= P <= P_MAX, replay in {4, 5}
        if not scalar(v, "control_period") > 0 or first_violation(M.params, v) >= 0:
            return status.BAD_PARAMS
        P, replay = int(scalar(v, "P")), int(scalar(v, "replay"))
        s = RsrlState()
        s.W, s.W_prev = v["W0"].copy(), v["W0"].copy()
        s.u_last = np.zeros(m)
        s.bY, s.bT = np.zeros((Pm, N)), np.zeros(Pm)
        s.bF, s.bG, s.bH = np.zeros((Pm, N)), np.zeros((Pm, N, m)), np.zeros((Pm, N, r))
        s.bK, s.bR = np.zeros(Pm), np.zeros(Pm)
        if replay == 5:
            # structural (not a per-parameter domain): Alg. 5 replays the whole grid, prod(grid_count) = P
            if grid_size(v["grid_count"], Pm) != P:
                return status.BAD_PARAMS
            for l, pt in enumerate(M.grid_points(v)):
                F, G, H, K, rd, _, hmax = self.model_terms(pt, np.zeros(M.na))
                # structural: every grid state inside the constraint set, finite model terms (Alg. 5 line 2)
                if not (hmax < 0 and np.isfinite(K) and np.isfinite(rd) and np.all(np.isfinite(F))
                        and np.all(np.isfinite(G)) and np.all(np.isfinite(H))):
                    return status.BAD_PARAMS
                s.bF[l], s.bG[l], s.bH[l], s.bK[l], s.bR[l] = F, G, H, K, rd
            s.count = P
        s.initialised = True
        self.state = s
        return status.OK

    def step(self, meas: np.ndarray, ref: np.ndarray):
        s0, v, M = self.state, self.v, self.method
        N = M.N
        if not s0.initialised:
            return status.NOT_INITIALISED, np.zeros(M.m_in)
        if not (np.all(np.isfinite(meas)) and np.all(np.isfinite(ref))):
            return status.NONFINITE_INPUT, s0.u_last.copy()
        if not guards.inputs_plausible(v, meas, ref):
            return status.IMPLAUSIBLE_INPUT, s0.u_last.copy()
        sc, aux = (np.asarray(o, float).reshape(-1) for o in self.f_coords(meas, ref))
        # 1. model terms at the measured state; outside the constraint set the barriers are undefined
        F, G, H, K, rd, uff, hmax = self.model_terms(sc, aux)
        if not (hmax < 0.0) or not np.isfinite(K):
            return status.OUTSIDE_SET, s0.u_last.copy()
        # 2. current sample under W_k
        W = s0.W
        Y, Th, u, vv, margin = self.replay(F, G, H, K, rd, W)
        cmd = uff + u + probe_signal(s0.k * scalar(v, "control_period"), M.m_in, scalar(v, "probe_amp"),
                                     scalar(v, "probe_decay"))
        s = s0.copy()
        P, replay = int(scalar(v, "P")), int(scalar(v, "replay"))
        h, kc, ke = scalar(v, "control_period"), scalar(v, "kc"), scalar(v, "ke")
        # 3. experience buffer
        if replay == 4:
            reeval = int(scalar(v, "alg4_data")) == 1
            if reeval and s.count > 0:   # stored model terms: Y_l, Theta_l under the current W_k
                s.bY[:s.count], s.bT[:s.count] = self.replay_many(s.bF[:s.count], s.bG[:s.count], s.bH[:s.count],
                                                                  s.bK[:s.count], s.bR[:s.count], W)
            dW = float(np.linalg.norm(s.W - s.W_prev))
            xi_eff = scalar(v, "xi") * (h if int(scalar(v, "xi_rate")) == 1 else 1.0)
            old_count = s.count
            gram = np.zeros((N, N))
            for l in range(s.count):
                gram += np.outer(s.bY[l], s.bY[l])
            new_terms, nY, nT = (F, G, H, K, rd), Y, Th
            sliced = False
            if s.count >= P and (s.pend_active or dW > xi_eff):
                # Alg. 4 line 5, possibly spread over steps (alg4_slice work units per step, search_units in
                # all; the C reduces G once and works unit by unit): every candidate is a rank-one downdate of
                # G = gram + Y_p Y_p' of the search's first step (slot j replaced: G - Y_j Y_j'; the buffer as
                # it was: G - Y_p Y_p' = gram), the decision is made when the last unit is done
                if not s.pend_active:
                    Gy = gram + np.outer(Y, Y)
                    s.pend_cand = np.array([np.linalg.eigvalsh(Gy - np.outer(s.bY[j], s.bY[j]))[0] for j in range(P)])
                    s.pend_lmin = float(np.linalg.eigvalsh(Gy - np.outer(Y, Y))[0])
                    s.pend_tie = TIE_RTOL * np.trace(gram)
                    s.pend_terms, s.pend_YT = (F, G, H, K, rd), (Y.copy(), Th)
                    s.pend_next = 0
                started = s.pend_active
                U = search_units(N, P)
                s.pend_next = min(s.pend_next + int(scalar(v, "alg4_slice")), U)
                s.replay_mode = 1
                slot = -1
                if s.pend_next >= U:
                    s.pend_active = False
                    best = s.pend_cand.max()
                    slot = int(np.flatnonzero(s.pend_cand >= best - s.pend_tie)[0])
                    if not best >= s.pend_lmin - s.pend_tie:
                        slot = -1
                    if started:   # the pending sample: its (Y, Theta) under W_k (alg4_data = 1) or as recorded
                        sliced = True
                        new_terms = s.pend_terms
                        if reeval:
                            nY, nT, *_ = self.replay(*s.pend_terms, W)
                        else:
                            nY, nT = s.pend_YT
                else:
                    s.pend_active = True
            else:
                slot, s.replay_mode, s.next = alg4_decision(s.count, P, dW, xi_eff, None, 0.0, 0.0, s.next)
            y_old = s.bY[slot].copy() if slot >= 0 else None
            if slot >= 0:
                s.bY[slot], s.bT[slot] = nY, nT
                s.bF[slot], s.bG[slot], s.bH[slot], s.bK[slot], s.bR[slot] = new_terms
                s.count = max(s.count, slot + 1)
            # B of the buffer after the step: unchanged (slot -1) it is gram, the appended sample adds Y Y' last,
            # a sliced decision's replacement is gram's rank-two change (the C updates it so)
            if slot < 0:
                B = gram
            elif slot == old_count:
                B = gram + np.outer(Y, Y)
            elif sliced:
                B = (gram - np.outer(y_old, y_old)) + np.outer(nY, nY)
            else:
                B = sum((np.outer(s.bY[l], s.bY[l]) for l in range(s.count)), np.zeros((N, N)))
            Yl, Tl = s.bY[:s.count], s.bT[:s.count]
            bt = np.zeros(N)
            for l in range(s.count):
                bt += Yl[l] * Tl[l]
            kep = ke
        else:
            s.replay_mode = 3
            re = int(scalar(v, "replace_every"))
            if re > 0 and s.k > 0 and s.k % re == 0:
                j = s.next
                s.bF[j], s.bG[j], s.bH[j], s.bK[j], s.bR[j] = F, G, H, K, rd
                s.next = (s.next + 1) % P
            Yl, Tl = self.replay_many(s.bF[:P], s.bG[:P], s.bH[:P], s.bK[:P], s.bR[:P], W)
            kep = ke / P
            B = np.zeros((N, N))
            bt = np.zeros(N)
            for l in range(Yl.shape[0]):
                B += np.outer(Yl[l], Yl[l])
                bt += Yl[l] * Tl[l]
        # 4. update law (5.32)/(5.57) by backward Euler with the regressors held
        A = kc * np.outer(Y, Y) + kep * B
        c = kc * Y * Th + kep * bt
        lhs = np.diag(1.0 / v["Gamma"]) + h * A
        rhs = W / v["Gamma"] - h * c
        try:
            Lc = np.linalg.cholesky(lhs)
        except np.linalg.LinAlgError:
            return status.NUMERIC, s0.u_last.copy()
        Wn = np.linalg.solve(Lc.T, np.linalg.solve(Lc, rhs))
        if not np.all(np.isfinite(Wn)):    # refused, never projected: a non-finite update is a failure
            return status.NONFINITE_OUTPUT, s0.u_last.copy()
        # projection onto the weight bound |W_i| <= W_max (before pd_guard: its step fraction keeps the box)
        Wn, projected = guards.project_box(Wn, -scalar(v, "W_max"), scalar(v, "W_max"))
        s.weight_projections += int(projected)
        s.pd_scale = 1.0
        if int(scalar(v, "pd_guard")) == 1:
            Wn, s.pd_scale = self.pd_guard(W, Wn, scalar(v, "pd_floor"))
        if not (np.all(np.isfinite(Wn)) and np.all(np.isfinite(cmd)) and np.isfinite(Th)):
            return status.NONFINITE_OUTPUT, s0.u_last.copy()
        # actuator limits: what is stored and monitored is the applied (saturated) command
        cmd, limited = guards.limit_command(v, cmd)
        # 5. monitoring
        s.buffer_lmin, s.buffer_lmax, s.buffer_rank = _eig_summary(B)
        if M.critic.saturated:
            beta = v["beta"]
            if np.any(np.abs(cmd) > beta):
                s.input_violations += 1
        s.theta_err = Th + float(W @ Y)
        s.margin = margin
        s.W_prev, s.W = W.copy(), Wn
        s.u_last = cmd.copy()
        s.k += 1
        self.state = s
        return (status.COMMAND_LIMITED if limited else status.OK), cmd
