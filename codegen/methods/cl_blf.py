"""Chapter 2: torque-filtered concurrent learning + asymmetric-BLF backstepping (Sec. 2.2-2.4).

Everything about this method is in this file (symbolic kernels, parameters, the Python reference
runtime, metrics) plus its C runtime template ``templates/cl_blf_controller.c.j2``, which mirrors
:class:`ClBlfRuntime` line by line.

Symbolic kernels (CasADi Functions, generated to C):

* ``regressors(q, qd) -> (Y1, Y2)``: (2.12), exact Jacobians of the declared model.
* ``blf_terms(q, qd, ref, k1, k2, ka, kb, delta, cross_term) -> (X, e1, e2, tau_fb, V1)``:
  e1 = q - y_d (2.5), alpha (2.31), alpha_dot by differentiation along the trajectory
  (d alpha/dq qd + d alpha/dy_d y_d' + d alpha/dy_d' y_d''), e2 = qd - alpha, X (2.39),
  tau_fb = -k2 e2 - (e2^T)^+ L (2.42), V1 (2.27).  ``cross_term = 1`` replaces the Moore-Penrose
  term by b = dV1/de1 (L = b^T e2): the proof of Theorem 2.2 only needs e2^T v = L, which b meets
  exactly and smoothly, while e2 L/|e2|^2 switches direction with e2 (a chattering command when
  |b| is large, i.e. when e1 is not small).

Runtime algorithm per control step (period h), in this order:

1. Torque filter 1/(k s + 1) (2.14), (2.17), discretised exactly for the signals' sample behaviour:
   Y1 and Y2 are smooth functions of the state, so they are treated as linearly interpolated
   between samples (first-order hold):  x+ = a x + b0 u_prev + b1 u,  a = e^{-h/k},
   b0 = (k/h)(1 - a) - a,  b1 = 1 - (k/h)(1 - a).  The torque is piecewise constant (zero-order
   hold), so tau_f+ = a tau_f + (1 - a) tau_prev is exact.  Initial values Y1f(0) = Y1(0),
   Y2f(0) = 0, tau_f(0) = 0 make Yf(0) theta* = tau_f(0) hold exactly; with Y1f(0) = 0 as printed
   in (2.17) the term (Y1 - Y1f)/k would be ~Y1/k at t = 0.
   Yf = (Y1 - Y1f)/k + Y2f (2.18).
2. History stack, Algorithm 1 (see :class:`HistoryStack` for the reading of the pseudocode).
3. Update law (2.41) with the history term re-evaluated under the current estimate,
   e_fj = Yf_j theta_hat - tau_fj (as in the proof (2.48)).  The law is linear in theta_hat:
   theta_hat' = -Gamma (A theta_hat - c),  A = kt Yf^T Yf + kh sum_j Yf_j^T Yf_j,
   c = kt Yf^T tau_f + kh sum_j Yf_j^T tau_fj - X^T e2.  It is integrated by backward Euler,
   (Gamma^{-1} + h A) theta_hat+ = Gamma^{-1} theta_hat + h c, which is unconditionally stable
   (explicit Euler with kt = 200 at h = 1 ms diverges) and has the same fixed points as the
   continuous law, so it neither blows up nor biases the estimate.  The system is solved with the
   Cholesky factor U'U = Gamma^{-1} + h kh sum_j Yf_j^T Yf_j of the stack's part, built once per commit
   (:class:`HistoryStack`), and the rank-n term h kt Yf^T Yf by the Woodbury identity:
   Z = U'^{-1} W^T (W = sqrt(h kt) Yf), z = U'^{-1} rhs, theta_hat+ = U^{-1} (z - Z (I + Z^T Z)^{-1} Z^T z).
4. Projection onto the declared parameter box theta_min <= theta_hat <= theta_max (parameters
   ``theta_min``/``theta_max``): theta_hat+ is clipped componentwise.  For the diagonal Gamma of (2.41)
   componentwise clipping is the Gamma^{-1}-weighted projection onto the box, so whenever theta* lies in
   the box it does not increase the estimation-error term theta_tilde^T Gamma^{-1} theta_tilde / 2 of the
   Lyapunov function of Theorem 2.2 ((2.44), (2.48)): every step of that proof that bounds V-dot stays a
   bound, and the estimate stays bounded whatever a sample does.  The defaults (per model) are wide
   enough never to bind in the nominal runs; the count of projected steps is logged (``proj_count``).
5. Control (2.42): tau = X theta_hat+ + tau_fb, using the estimate updated with this sample.
6. Guards (``guards.py``): a measurement or reference outside its declared physical range returns
   ``implausible_input`` before anything is computed (no filter, stack or estimate sees the sample); the
   command is saturated at the declared actuator limits and the torque filter (2.14) sees the applied,
   saturated torque; such a step returns the advisory ``command_limited`` (failures take precedence:
   they are returned before saturation and leave the state unchanged).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import casadi as ca
import numpy as np

from .. import guards, status
from ..errors import DeclarationError
from ..params import Param, first_violation, scalar
from ..spec import ControllerMethod, LogSignal
from ..symbolic import blf
from ..symbolic.manipulator import ManipulatorModel

#: eigenvalues of the stack's Gram matrix below RANK_RTOL * lambda_max count as zero (Assumption 2.2).
RANK_RTOL = 1e-10
#: Algorithm 1's comparisons of lambda_min values treat differences below TIE_RTOL * trace(gram) as ties.
#: Replacing different slots often gives the *same* lambda_min (when its eigenvector is orthogonal to
#: those slots); without a tie band the choice would be decided by rounding, differently in C and Python.
TIE_RTOL = 1e-10
#: default parameter box |theta_i| <= THETA_BOX: no mass, inertia (SI) or friction coefficient of an arm
#: this method targets comes near it, and it keeps the estimate (and the command X theta_hat) bounded
THETA_BOX = 1e4
#: largest stack_split: a candidate's reduction cut into more parts than it has Householder reflections
#: (m - 2) only adds empty steps
STACK_SPLIT_MAX = 256


def theta_box_bounds(box, m: int) -> tuple[np.ndarray, np.ndarray]:
    """(theta_min, theta_max) from a bound B (the box |theta_i| <= B) or a pair (lo, hi) of bounds."""
    if np.ndim(box) == 0:
        return np.full(m, -float(box)), np.full(m, float(box))
    lo, hi = box
    return np.broadcast_to(np.asarray(lo, float), (m,)).copy(), np.broadcast_to(np.asarray(hi, float), (m,)).copy()


class ClBlfController(ControllerMethod):
    """TF-CL parameter estimation + asymmetric-BLF backstepping tracking control (Ch. 2)."""

    template = "cl_blf_controller.c.j2"

    def __init__(self, manip: ManipulatorModel, *, Gamma, kt, kh, P, eps, k, k1, k2, ka, kb,
                 theta_hat0, pinv_delta=1e-3, cross_term=0, Yf_min=1e-6, stack_evals=None, stack_split=1,
                 theta_box=THETA_BOX, theta_true_param="theta_true",
                 true_theta=None, capacity: int | None = None):
        """``true_theta(values, t)`` gives theta* in the controller's coordinates for the metrics; by
        default it is the plant parameter ``theta_true_param`` after the scenario's events.
        ``capacity`` is the compile-time history-stack size P_MAX (default 2 max(P, m)); it dominates the
        state's RAM for large robots (``safegen bench`` reports it), so a small board declares P_MAX = P.
        ``theta_box`` is the default parameter box: a bound B (|theta_i| <= B) or a pair (theta_min,
        theta_max) of per-entry bounds; it must contain theta* for the guarantee of step 4 above."""
        self.manip = manip
        self.name = "cl_blf"
        n, m = manip.n, manip.m
        self.n, self.m = n, m
        self.nmeas, self.nref, self.nu = 2 * n, 3 * n, n
        self.theta_true_param = theta_true_param
        self.true_theta = true_theta
        self.P_default = int(P)
        #: compile-time capacity of the history stack; P may be raised up to this without rebuilding
        self.P_max = 2 * max(int(P), m) if capacity is None else int(capacity)
        if self.P_max < int(P) or self.P_max < 1:
            raise DeclarationError(f"history-stack capacity {self.P_max} must be >= P = {int(P)}")
        box_lo, box_hi = theta_box_bounds(theta_box, m)
        self.params = (
            Param("Gamma", tuple(np.broadcast_to(Gamma, (m,)).tolist()), "-", "adaptation gain (diagonal of Gamma)",
                  "(2.41)", size=m, positive=True),
            Param("kt", kt, "-", "weight of the current data in the update law", "(2.41)", positive=True),
            Param("kh", kh, "-", "weight of the history stack in the update law", "(2.41)", low=0.0),
            Param("P", P, "-", f"history stack volume (capacity {self.P_max} without rebuilding)",
                  "Alg. 1", integer=True, low=1, high=self.P_max),
            Param("eps", eps, "-", "data threshold: relative novelty needed to record a sample", "Alg. 1", low=0.0),
            Param("stack_evals", stack_evals if stack_evals is not None else self.P_max, "-",
                  "candidate evaluations (parts of them with stack_split > 1) Algorithm 1 does per control step "
                  "(bounds the step time; a decision takes ceil(P stack_split / stack_evals) steps, an accepted "
                  "sample is committed stack_split - 1 parts later; >= P with stack_split = 1: decided and "
                  "committed in the sample's own step as printed)",
                  "Alg. 1", integer=True, low=1, high=self.P_max),
            Param("stack_split", stack_split, "-",
                  "steps one candidate evaluation is spread over: it is cut into stack_split parts of equal "
                  "cost, the update-law factorization after a decision into stack_split - 1, and stack_evals "
                  "counts parts per step (1: whole candidates)",
                  "Alg. 1", integer=True, low=1, high=STACK_SPLIT_MAX),
            Param("Yf_min", Yf_min, "as Yf", "samples with ||Yf||_F <= Yf_min carry no excitation and are not "
                  "recorded (Alg. 1's novelty test is relative, so it would accept rounding noise at rest)",
                  "Alg. 1", low=0.0),
            Param("k", k, "s", "time constant of the torque filter 1/(k s + 1)", "(2.14)", positive=True),
            Param("k1", tuple(np.broadcast_to(k1, (n,)).tolist()), "1/s", "step-1 gain (diagonal of k1)",
                  "(2.31)", size=n, positive=True),
            Param("k2", tuple(np.broadcast_to(k2, (n,)).tolist()), "N m s/rad", "step-2 gain (diagonal of k2)",
                  "(2.42)", size=n, positive=True),
            Param("ka", tuple(np.broadcast_to(ka, (n,)).tolist()), "rad", "lower performance bound: e1 > -ka",
                  "(2.8)", size=n, positive=True),
            Param("kb", tuple(np.broadcast_to(kb, (n,)).tolist()), "rad", "upper performance bound: e1 < kb",
                  "(2.8)", size=n, positive=True),
            Param("pinv_delta", pinv_delta, "rad/s",
                  "regularisation of the Moore-Penrose term: e2 L/(e2'e2 + delta^2)", "(2.42)", low=0.0),
            Param("cross_term", cross_term, "-", "0: Moore-Penrose term (e2')^+ L as printed; 1: gradient "
                  "b = dV1/de1 (smooth, same dV/dt)", "(2.42)", integer=True, low=0, high=1,
                  choices=(("pinv", 0), ("gradient", 1))),
            Param("theta_hat0", tuple(np.broadcast_to(theta_hat0, (m,)).tolist()), "mixed",
                  "initial parameter estimate [" + ", ".join(manip.theta_names) + "]", "(2.41)", size=m),
            Param("theta_min", tuple(box_lo.tolist()), "mixed", "lower corner of the parameter box the estimate "
                  "is projected onto (must contain theta*)", "(2.41)", size=m),
            Param("theta_max", tuple(box_hi.tolist()), "mixed", "upper corner of the parameter box",
                  "(2.41)", size=m, require=(("theta_min < theta_max", "an empty parameter box"),
                                              ("theta_min <= theta_hat0 and theta_hat0 <= theta_max",
                                               "the initial estimate theta_hat0 must lie in the parameter box"))),
        )
        self.log_signals = (
            LogSignal("theta_hat", m, "parameter estimate"),
            LogSignal("e2", n, "backstepping error qd - alpha"),
            LogSignal("V1", 1, "BLF value (2.27)"),
            LogSignal("tauf", n, "filtered torque"),
            LogSignal("Yf", n * m, "filtered regressor, column-major"),
            LogSignal("stack_count", 1, "samples in the history stack"),
            LogSignal("stack_rank", 1, "rank of sum Yf_j^T Yf_j (Assumption 2.2)"),
            LogSignal("stack_lmin", 1, "lambda_min of sum Yf_j^T Yf_j", scale_of="stack_lmax"),
            LogSignal("stack_lmax", 1, "lambda_max of sum Yf_j^T Yf_j"),
            LogSignal("proj_count", 1, "steps whose estimate was projected onto the parameter box"),
        )

    # ------------------------------------------------------------ symbolic
    def symbols(self):
        n = self.n
        s = {name: ca.SX.sym(name, n) for name in ("k1", "k2", "ka", "kb")}
        s["delta"] = ca.SX.sym("delta")
        s["cross_term"] = ca.SX.sym("cross_term")
        s["ref"] = ca.SX.sym("ref", 3 * n)
        return s

    def law_expressions(self):
        """Symbolic e1, alpha, alpha_dot, e2, X, L, tau_fb, V1 in (q, qd, ref, gains)."""
        M = self.manip
        n = self.n
        s = self.symbols()
        yd, yd_d, yd_dd = s["ref"][:n], s["ref"][n:2 * n], s["ref"][2 * n:]
        e1 = M.q - yd
        alpha = blf.stabilising_function(e1, yd_d, s["k1"], s["ka"], s["kb"])
        # alpha depends on time through q, y_d and y_d': differentiate along the trajectory.
        alpha_dot = (ca.jacobian(alpha, M.q) @ M.qd + ca.jacobian(alpha, yd) @ yd_d
                     + ca.jacobian(alpha, yd_d) @ yd_dd)
        e2 = M.qd - alpha
        X = M.X(alpha, alpha_dot)
        L = blf.cross_term(e1, e2, s["ka"], s["kb"])
        cross = ca.if_else(s["cross_term"] > 0.5, blf.blf_gradient_weights(e1, s["ka"], s["kb"]),
                           blf.pinv_cross_term(e2, L, s["delta"]))
        tau_fb = -s["k2"] * e2 - cross
        V1 = blf.blf_value(e1, s["ka"], s["kb"])
        return dict(sym=s, e1=e1, alpha=alpha, alpha_dot=alpha_dot, e2=e2, X=X, L=L, tau_fb=tau_fb, V1=V1)

    def kernels(self, prefix: str) -> list[ca.Function]:
        M = self.manip
        reg = ca.Function(f"{prefix}regressors", [M.q, M.qd], [M.Y1(), M.Y2()],
                          ["q", "qd"], ["Y1", "Y2"])
        ex = self.law_expressions()
        s = ex["sym"]
        terms = ca.Function(
            f"{prefix}blf_terms",
            [M.q, M.qd, s["ref"], s["k1"], s["k2"], s["ka"], s["kb"], s["delta"], s["cross_term"]],
            [ca.densify(ex["X"]), ca.densify(ex["e1"]), ca.densify(ex["e2"]), ca.densify(ex["tau_fb"]),
             ca.densify(ex["V1"])],
            ["q", "qd", "ref", "k1", "k2", "ka", "kb", "delta", "cross_term"], ["X", "e1", "e2", "tau_fb", "V1"])
        return [reg, terms]

    def describe_symbolic(self) -> list[str]:
        """Lines for ``safegen show``: the derived kernels and their sizes."""
        M = self.manip
        lines = [f"model:       n = {self.n} joints, theta = [{', '.join(M.theta_names[:6])}"
                 f"{', ...' if self.m > 6 else ''}] (m = {self.m}), history stack capacity P_MAX = {self.P_max}",]
        lines += self.kernel_lines()
        lines.append("  Y1 = d(M qd)/dtheta, Y2 = d(-Mdot qd + C qd + G + F)/dtheta (2.12); "
                     "X = d(M alpha' + C qd + G + F - Mdot e2/2)/dtheta (2.39)")
        return lines

    def control_law_function(self) -> ca.Function:
        """tau(q, qd, ref, theta, gains) of (2.42) as one Function (for symbolic tests)."""
        ex = self.law_expressions()
        s = ex["sym"]
        theta = ca.SX.sym("theta", self.m)
        tau = ex["X"] @ theta + ex["tau_fb"]
        M = self.manip
        return ca.Function("tau", [M.q, M.qd, s["ref"], theta, s["k1"], s["k2"], s["ka"], s["kb"], s["delta"],
                                   s["cross_term"]], [tau])

    def template_context(self, prefix: str) -> dict:
        runs = self.row_runs()
        return dict(n=self.n, m=self.m, P_max=self.P_max, row_runs=[x for row in runs for run in row for x in run],
                    run_start=np.cumsum([0] + [len(row) for row in runs]).tolist())

    def row_runs(self) -> list[list[tuple[int, int]]]:
        """Per row r of Yf = (Y1 - Y1f)/k + Y2f (2.18): the runs (first column, end column) of consecutive
        columns where Y1 or Y2 (2.12) is not structurally zero (Yf is zero wherever both are).  A joint's
        torque depends only on the parameters of the links after it, so an arm's regressor is block upper
        triangular and a row is one or two runs; the C runtime's Gram updates run over these columns only
        (exactly: the skipped products are zeros)."""
        Y1, Y2 = self.manip.Y1(), self.manip.Y2()
        out = []
        for r in range(self.n):
            cols = [i for i in range(self.m) if not (Y1[r, i].is_zero() and Y2[r, i].is_zero())]
            runs = []
            for i in cols:
                if runs and runs[-1][1] == i:
                    runs[-1] = (runs[-1][0], i + 1)
                else:
                    runs.append((i, i + 1))
            out.append(runs)
        return out

    def true_theta_at(self, model, values, t: float) -> np.ndarray:
        if self.true_theta is not None:
            return np.asarray(self.true_theta(values, t), float)
        return true_parameters_at(model, values, self.theta_true_param, t)


    def metrics(self, model, values, result) -> dict:
        """Chapter-2 metrics: estimate error, stack rank/conditioning, filter identity residual."""
        n, m = self.n, self.m
        out: dict = {}
        if result.data.shape[0] == 0:
            return out
        t_end = float(result.col("t")[-1])
        theta_hat = result.final("theta_hat", m)
        theta_true = self.true_theta_at(model, values, t_end)
        out["theta_hat_final"] = theta_hat.tolist()
        out["theta_true_final"] = theta_true.tolist()
        out["theta_rel_error"] = float(np.linalg.norm(theta_hat - theta_true) / np.linalg.norm(theta_true))
        e1_mon = next((mon for name, mon in result.monitors.items()
                       if any(x.name == name and x.signal == "e1" for x in model.scenario.monitors)), None)
        if e1_mon is not None:
            out["max_abs_tracking_error"] = e1_mon["max_abs"]
        out["stack_rank"] = int(result.final("stack_rank", 1)[0])
        out["stack_min_singular_value"] = float(np.sqrt(max(result.final("stack_lmin", 1)[0], 0.0)))
        # Discrete torque-filter identity Yf theta* = tau_f (2.18), on the logged samples; samples within
        # 50 filter time constants after an event are skipped (the identity re-converges like e^{-t/k}).
        ts = result.col("t")
        Yf = result.block("Yf", n * m).reshape(-1, m, n).transpose(0, 2, 1)   # column-major -> (rows, n, m)
        tauf = result.block("tauf", n)
        kf = float(values["k"][0])
        keep = np.ones(ts.size, bool)
        for ev in model.scenario.events:
            te = float(values[ev.time][0])
            keep &= ~((ts >= te) & (ts < te + 50 * kf))
        res = []
        for i in np.flatnonzero(keep):
            th = self.true_theta_at(model, values, ts[i])
            res.append(np.max(np.abs(Yf[i] @ th - tauf[i])))
        scale = float(np.max(np.abs(tauf[keep]))) if np.any(keep) else 0.0
        out["filter_residual_max"] = float(max(res)) if res else 0.0
        out["filter_residual_rel"] = float(max(res) / scale) if res and scale > 0 else 0.0
        return out

    # ------------------------------------------------------------- runtime
    def python_runtime(self, values: Mapping[str, np.ndarray]):
        return ClBlfRuntime(self, values)

    # ---------------------------------------------------------- validation
    def validate(self, model, values) -> None:
        from ..errors import DeclarationError

        P = int(values["P"][0])
        if P < self.m:
            raise DeclarationError(
                f"{model.name}: P = {P} < m = {self.m}: the rank condition of Assumption 2.2 "
                f"(rank of sum Yf_j^T Yf_j = m) cannot hold; set P >= {self.m}")
        # The BLF is singular outside the performance set: refuse initial errors outside it.
        ref = model_reference(model, values, 0.0)
        q0 = model.initial_state(values)[: self.n]
        e1 = q0 - ref[: self.n]
        ka, kb = values["ka"], values["kb"]
        bad = [i for i in range(self.n) if not (-ka[i] < e1[i] < kb[i])]
        if bad:
            raise DeclarationError(
                f"{model.name}: initial tracking error e1(0) = {np.round(e1, 6).tolist()} is outside the "
                f"performance set -ka < e1 < kb (ka = {ka.tolist()}, kb = {kb.tolist()}) for joint(s) "
                f"{[i + 1 for i in bad]}; the BLF (2.27) is singular there. Change x1_0 or the bounds.")


def model_reference(model, values, t: float) -> np.ndarray:
    """The scenario reference stack [y_d, y_d', y_d''] at time t (numeric); see ``Model.reference_at``."""
    return model.reference_at(values, t)


# ======================================================= Python reference runtime
def spectrum(G: np.ndarray) -> tuple[float, float, int]:
    """(lambda_min, lambda_max, rank) of the symmetric G; rank = eigenvalues above RANK_RTOL lambda_max."""
    ev = np.linalg.eigvalsh(G)
    return float(ev[0]), float(ev[-1]), int(np.sum(ev > RANK_RTOL * max(ev[-1], 1e-300)))


class HistoryStack:
    """Algorithm 1 (history stack management), as read from its pseudocode and text.

    Reading of the pseudocode (its line 2 compares with slot i, which is still empty while the stack
    fills; the text says "the newly coming data always compares with the latest data inserted"):

    * a sample (Yf, tau_f) is *novel* when ||Yf - Yf_last||_F / ||Yf||_F >= eps, Yf_last being the
      latest inserted sample (any sample is novel for an empty stack; a sample with
      ||Yf||_F <= Yf_min, i.e. no excitation, never is);
    * while fewer than P samples are stored, a novel sample is appended;
    * when full, a novel sample replaces the slot l that maximises lambda_min of
      sum_j Yf_j^T Yf_j with slot l replaced, if that maximum is >= the current lambda_min
      (ties within TIE_RTOL * trace of the Gram matrix: the first such slot; a maximum within that
      band of the current lambda_min counts as >=).  lambda_min of the Gram matrix stands for the text's
      sigma_min(H H^T) (both are the same number for the symmetric PSD matrix H H^T).

    Bounded work per step: the candidate evaluations of a novel sample are spread over control steps.
    One evaluation (lambda_min, lambda_max and rank of the candidate Gram matrix, :func:`spectrum`) is cut
    into ``split`` parts (parameter ``stack_split``): part 0 forms the matrix, the parts share the
    Householder reduction to tridiagonal form by equal multiply-add counts (part c does the reflections
    k_c <= k < k_{c+1}, k_c the first k whose preceding reflections cost sum r^2 >= c / split of the total,
    r = m - k - 1 the trailing block's size; C: ``sg_split_point``), the last part ends with the
    eigenvalues.  At most ``evals`` parts run per step (parameter
    ``stack_evals``).  The sample is held as *pending* until its candidates are evaluated; samples arriving
    meanwhile are not considered (Algorithm 1 on a subsampled stream).  An append (fewer than P samples
    stored) is one candidate, slot ``count`` with nothing removed, so its spectrum comes out of the same
    evaluation; a full stack has P candidates.  With ``split = 1`` and ``evals >= P`` the decision is made
    in the step the sample arrives, exactly as printed.  A decision for a slot is followed by ``split - 1``
    parts (in C: forming the new Gram matrix and factorizing Gamma^-1 + h kh gram = U'U for the update
    law, column ranges of equal multiply-add counts, ``sg_fact_point``; with ``split = 1`` in the
    decision's part); the sample is committed after the last of them (the update law uses the previous
    stack and its factor until then).  The Gram matrix sum_j Yf_j^T Yf_j and
    sum_j Yf_j^T tau_fj are updated by the rank-n change of each commit (not recomputed: O(n m^2) instead
    of O(P n m^2)); the committed Gram matrix's spectrum (lambda_min, lambda_max, rank) is the one computed
    for its candidate -- the same matrix, built by the same operations in C -- so a commit costs no
    eigenvalue problem of its own.

    Stored per slot: Yf_j and tau_fj (not e_fj), so that e_fj = Yf_j theta_hat - tau_fj is
    re-evaluated under the current estimate in the update law, as in the proof (2.48).
    """

    def __init__(self, capacity: int, n: int, m: int):
        self.H = np.zeros((capacity, n, m))
        self.T = np.zeros((capacity, n))
        self.count = 0
        self.last = -1
        self.gram = np.zeros((m, m))
        self.target = np.zeros(m)
        self.lmin = 0.0
        self.lmax = 0.0
        self.rank = 0
        # pending candidate (time-sliced decision)
        self.pend_active = False
        self.pend_Y = np.zeros((n, m))
        self.pend_T = np.zeros(n)
        self.pend_next = 0
        self.pend_part = 0
        self.pend_slot = -1        # the decided slot whose update-law factor is being built
        self.decided = -1          # the slot whose candidate the last completed decision evaluated
        self.cand = np.zeros(capacity)
        self.cand_lmax = np.zeros(capacity)
        self.cand_rank = np.zeros(capacity, dtype=int)

    def copy(self) -> "HistoryStack":
        out = HistoryStack.__new__(HistoryStack)
        out.__dict__ = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in self.__dict__.items()}
        return out

    def novel(self, Yf: np.ndarray, eps: float, Yf_min: float) -> bool:
        nrm = np.linalg.norm(Yf)
        if not nrm > max(Yf_min, 1e-300):
            return False
        return self.count == 0 or np.linalg.norm(Yf - self.H[self.last]) / nrm >= eps

    def candidate(self, j: int, P: int) -> np.ndarray:
        """The Gram matrix with the pending sample in slot j: appended (count < P) or replacing slot j."""
        G = self.gram if self.count < P else self.gram - self.H[j].T @ self.H[j]
        return G + self.pend_Y.T @ self.pend_Y

    def advance(self, Yf, tauf, P: int, eps: float, Yf_min: float, evals: int, split: int = 1):
        """One step of Algorithm 1: (slot, Y, tau) to commit, or None.  Mutates only the pending state."""
        if not self.pend_active:
            if not self.novel(Yf, eps, Yf_min):
                return None
            self.pend_active, self.pend_part, self.pend_slot = True, 0, -1
            self.pend_next = self.count if self.count < P else 0
            self.pend_Y, self.pend_T = Yf.copy(), tauf.copy()
        append = self.count < P
        end = self.count + 1 if append else P
        fparts = split - 1
        for _ in range(evals):
            if self.pend_slot >= 0:             # a part of the factorization (done in C; no numbers here)
                self.pend_part += 1
                if self.pend_part < fparts:
                    continue
                break
            if self.pend_part + 1 < split:      # a part of the reduction (done in C; no numbers here)
                self.pend_part += 1
                continue
            j = self.pend_next
            self.cand[j], self.cand_lmax[j], self.cand_rank[j] = spectrum(self.candidate(j, P))
            self.pend_next, self.pend_part = j + 1, 0
            if self.pend_next < end:
                continue
            if append:                          # the decision
                self.pend_slot = self.count
            else:
                tie = TIE_RTOL * np.trace(self.gram)
                best = self.cand[:P].max()
                if not best >= self.lmin - tie:
                    self.pend_active = False
                    return None
                self.pend_slot = int(np.flatnonzero(self.cand[:P] >= best - tie)[0])
            if fparts == 0:                     # stack_split = 1: factorized in the decision's part
                break
        if self.pend_slot < 0 or self.pend_part < fparts:
            return None
        slot, self.pend_slot, self.pend_part, self.pend_active = self.pend_slot, -1, 0, False
        self.decided = slot
        return slot, self.pend_Y, self.pend_T

    def commit(self, slot: int, Yf: np.ndarray, tauf: np.ndarray) -> None:
        """Store the decided sample; the new Gram matrix is the candidate evaluated for ``slot``, so its
        spectrum is that candidate's (a sample stored without a decision, as tests fill a stack, gets
        its spectrum computed)."""
        decided, self.decided = self.decided == slot, -1
        if slot < self.count:   # replacement: remove the old sample's contribution
            self.gram -= self.H[slot].T @ self.H[slot]
            self.target -= self.H[slot].T @ self.T[slot]
        self.gram += Yf.T @ Yf
        self.target += Yf.T @ tauf
        self.H[slot] = Yf
        self.T[slot] = tauf
        self.last = slot
        self.count = max(self.count, slot + 1)
        if decided:
            self.lmin, self.lmax, self.rank = float(self.cand[slot]), float(self.cand_lmax[slot]), \
                int(self.cand_rank[slot])
        else:
            self.lmin, self.lmax, self.rank = spectrum(self.gram)


@dataclass
class ClBlfState:
    """Runtime state of the chapter-2 controller (the Python twin of ``<model>_state_t``)."""

    initialised: bool = False
    k: int = 0
    theta_hat: np.ndarray = None
    Y1f: np.ndarray = None
    Y2f: np.ndarray = None
    Y1_prev: np.ndarray = None
    Y2_prev: np.ndarray = None
    tauf: np.ndarray = None
    tau_prev: np.ndarray = None
    u_last: np.ndarray = None
    Yf: np.ndarray = None
    e1: np.ndarray = None
    e2: np.ndarray = None
    V1: float = 0.0
    stack: HistoryStack = None
    fa: float = 0.0
    fb0: float = 0.0
    fb1: float = 0.0
    proj_count: int = 0
    chol: np.ndarray = None     # U, U'U = Gamma^-1 + h kh gram (built when a sample is committed)
    extra: dict = field(default_factory=dict)

    # log signals (same names as in C)
    @property
    def stack_count(self):
        return self.stack.count

    @property
    def stack_rank(self):
        return self.stack.rank

    @property
    def stack_lmin(self):
        return self.stack.lmin

    @property
    def stack_lmax(self):
        return self.stack.lmax


class ClBlfRuntime:
    """Python reference of the generated ``init``/``step`` (same order of operations)."""

    def __init__(self, method: ClBlfController, values: Mapping[str, np.ndarray]):
        self.method = method
        self.v = {k: np.asarray(v, float).reshape(-1) for k, v in values.items()}
        prefix = "py_"
        self.f_reg, self.f_terms = method.kernels(prefix)
        self.state = ClBlfState()

    def init(self) -> int:
        m, n, v = self.method.m, self.method.n, self.v
        if first_violation(self.method.checked_params(), v) >= 0:
            return status.BAD_PARAMS
        h, kf = scalar(v, "control_period"), scalar(v, "k")
        s = ClBlfState()
        s.theta_hat = v["theta_hat0"].copy()
        for name in ("Y1f", "Y2f", "Y1_prev", "Y2_prev", "Yf"):
            setattr(s, name, np.zeros((n, m)))
        s.tauf, s.tau_prev, s.u_last = np.zeros(n), np.zeros(n), np.zeros(n)
        s.e1, s.e2 = np.zeros(n), np.zeros(n)
        s.stack = HistoryStack(self.method.P_max, n, m)
        s.chol = np.diag(np.sqrt(1.0 / v["Gamma"]))
        a = np.exp(-h / kf)
        r = kf / h * (1.0 - a)
        s.fa, s.fb0, s.fb1 = a, r - a, 1.0 - r
        s.initialised = True
        self.state = s
        return status.OK

    def step(self, meas: np.ndarray, ref: np.ndarray):
        s, v, n = self.state, self.v, self.method.n
        if not s.initialised:
            return status.NOT_INITIALISED, np.zeros(n)
        if not (np.all(np.isfinite(meas)) and np.all(np.isfinite(ref))):
            return status.NONFINITE_INPUT, s.u_last.copy()
        if not guards.inputs_plausible(v, meas, ref):
            return status.IMPLAUSIBLE_INPUT, s.u_last.copy()
        q, qd = meas[:n], meas[n:2 * n]
        e1 = q - ref[:n]
        if np.any(e1 <= -v["ka"]) or np.any(e1 >= v["kb"]):
            return status.OUTSIDE_SET, s.u_last.copy()
        Y1, Y2 = (np.asarray(o, float) for o in self.f_reg(q, qd))
        if s.k == 0:
            Y1f, Y2f, tauf = Y1.copy(), np.zeros_like(Y2), np.zeros(n)
        else:
            Y1f = s.fa * s.Y1f + s.fb0 * s.Y1_prev + s.fb1 * Y1
            Y2f = s.fa * s.Y2f + s.fb0 * s.Y2_prev + s.fb1 * Y2
            tauf = s.fa * s.tauf + (1.0 - s.fa) * s.tau_prev
        kf = scalar(v, "k")
        Yf = (Y1 - Y1f) / kf + Y2f
        P = int(scalar(v, "P"))
        stack = s.stack.copy()
        decision = stack.advance(Yf, tauf, P, scalar(v, "eps"), scalar(v, "Yf_min"), int(scalar(v, "stack_evals")),
                                 int(scalar(v, "stack_split")))
        h, kt, kh = scalar(v, "control_period"), scalar(v, "kt"), scalar(v, "kh")
        chol = s.chol
        if decision is not None:
            stack.commit(*decision)
            # C: factorized in stack_split - 1 parts after the decision (HistoryStack.advance)
            try:
                chol = np.linalg.cholesky(np.diag(1.0 / v["Gamma"]) + (h * kh) * stack.gram).T
            except np.linalg.LinAlgError:
                return status.NUMERIC, s.u_last.copy()
        X, e1k, e2, tau_fb, V1 = (np.asarray(o, float) for o in self.f_terms(
            q, qd, ref, v["k1"], v["k2"], v["ka"], v["kb"], scalar(v, "pinv_delta"), scalar(v, "cross_term")))
        e1k, e2, tau_fb = e1k.reshape(-1), e2.reshape(-1), tau_fb.reshape(-1)
        # The update law sees the stack including a sample Algorithm 1 accepts in this step:
        # (Gamma^-1 + h kh gram + W'W) theta = rhs, W = sqrt(h kt) Yf, by the Woodbury identity with
        # U'U = Gamma^-1 + h kh gram: Z = U'^-1 W', z = U'^-1 rhs, theta = U^-1 (z - Z (I + Z'Z)^-1 Z'z).
        c = kt * Yf.T @ tauf + kh * stack.target - X.T @ e2
        rhs = s.theta_hat / v["Gamma"] + h * c
        Z = np.linalg.solve(chol.T, np.sqrt(h * kt) * Yf.T)
        z = np.linalg.solve(chol.T, rhs)
        try:
            Sc = np.linalg.cholesky(np.eye(n) + Z.T @ Z)
        except np.linalg.LinAlgError:
            return status.NUMERIC, s.u_last.copy()
        y = np.linalg.solve(Sc.T, np.linalg.solve(Sc, Z.T @ z))
        theta = np.linalg.solve(chol, z - Z @ y)
        theta, projected = guards.project_box(theta, v["theta_min"], v["theta_max"])   # step 4 (module doc)
        tau = X @ theta + tau_fb
        if not (np.all(np.isfinite(tau)) and np.all(np.isfinite(theta))):
            return status.NONFINITE_OUTPUT, s.u_last.copy()
        tau, limited = guards.limit_command(v, tau)   # the torque filter sees the applied torque
        # commit
        s.stack = stack
        s.chol = chol
        s.Y1f, s.Y2f, s.tauf, s.Yf = Y1f, Y2f, tauf, Yf
        s.Y1_prev, s.Y2_prev = Y1, Y2
        s.theta_hat = theta
        s.proj_count += int(projected)
        s.e1, s.e2, s.V1 = e1k, e2, float(V1.reshape(-1)[0])
        s.tau_prev = tau.copy()
        s.u_last = tau.copy()
        s.k += 1
        return (status.COMMAND_LIMITED if limited else status.OK), tau



def true_parameters_at(model, values, name: str, t: float) -> np.ndarray:
    """Value of plant parameter ``name`` at time t, after the scenario's events."""
    val = np.asarray(values[name], float)
    for ev in sorted(model.scenario.events, key=lambda e: float(values[e.time][0])):
        if ev.target == name and t >= float(values[ev.time][0]):
            val = np.asarray(values[ev.value], float)
    return val

