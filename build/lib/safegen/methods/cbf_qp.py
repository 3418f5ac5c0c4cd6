"""Chapter 4 (Sec. 4.5, 4.6.1): known HO-CBF safety QP (4.15) with the coefficient optimisation (4.14).

The same QP is the safety filter (6.53) of chapter 6: ``u = argmin ||u - u_nom||^2`` subject to the
HO-CBF rows of declared barriers and an input box; the nominal command ``u_nom(x, ref)`` is a
declared CasADi expression (here the PD law of Table 4.1), so another method can put its own
nominal in.  Everything about the method is in this file plus ``templates/cbf_qp_controller.c.j2``,
which mirrors :class:`CbfQpRuntime` line by line; the shared pieces are ``symbolic/cbf.py`` (rows
by Lie derivatives), ``qp.py`` (qrqp layer, alpha LP, braking) and ``templates/cbf.j2`` (their C twins).

Symbolic kernels (CasADi Functions, generated to C):

* ``nominal(x, ref, <nominal params>) -> u_nom``: the nominal law (Table 4.1: -Kp (p - p_d) - Kd (v - v_d)).
* ``hocbf(x, <barrier params>) -> (h, Lfh, LgLfh, Lf2h, Ra, Rb)``: (4.3) with r = 2 and the
  sampled-data term, by Lie derivatives of the declared plant (``symbolic/cbf.py``).
* ``qp``: qrqp for ``min ||u - u_nom||^2`` (H = 2I, g = -2 u_nom) with 2 rows per barrier.

Runtime algorithm per control step (period T):

1. nominal command and barrier terms at the measured state;
2. alpha: ``alpha_mode = 0`` the fixed ``alpha``; ``1`` the exact solution of (4.14) with the
   recursive-safety guard (``qp.alpha_lp``); when the LP has no solution the previous alpha is kept
   (alpha(t0) = ``alpha0``);
3. rows a u >= b: (4.3) at the sample and, with ``sampled_row = 1``, at the end of the hold interval
   to first order (``symbolic/cbf.hocbf_rows``), plus ``cbf_margin`` on both; rows scaled to unit
   norm;
4. QP (4.15) by qrqp; the solution is accepted if the solver converged and every row and bound holds
   within ``feas_tol``; otherwise the braking command of Remark 4.1 is applied and the step returns
   ``status.BRAKING`` (advisory: the command is new and valid, the run continues);
5. actuator limits (optional ``CommandLimits``): the command is saturated and the step returns
   ``status.COMMAND_LIMITED`` unless BRAKING applies (the more important advisory).

Before step 1 a non-finite input returns ``nonfinite_input`` and an input outside the declared physical
ranges ``implausible_input`` (command held, state unchanged).  The alpha of (4.14) always lies in
[alpha_min, alpha_bar]^2 with real negative roots (``qp.alpha_lp``), so Definition 4.1 holds for every
row; ``alpha0``/``alpha`` are checked against (4.14c) by the parameter domains.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from .. import guards, status
from .. import qp as sqp
from ..errors import DeclarationError
from ..params import Param, first_violation, scalar
from ..spec import ControllerMethod, LogSignal
from ..symbolic import cbf


def alpha_roots(name: str) -> tuple[tuple[str, str], ...]:
    """Domain of HO-CBF coefficients [alpha_1, alpha_2]: both > 0 with real negative roots."""
    return ((f"{name}[0] > 0 and {name}[1] > 0", "Definition 4.1: negative roots"),
            (f"{name}[0] * {name}[0] >= 4 * {name}[1]", "alpha_1^2 >= 4 alpha_2 for real negative roots "
             "(4.14c, Remark 4.7)"))


#: (4.14b) has a solution only for a non-empty box
ALPHA_BOX = (("alpha_min <= alpha_bar", "(4.14b) has no solution: lower alpha_min or raise alpha_bar"),)


@dataclass(frozen=True)
class Barrier:
    """A known barrier h(x, params) >= 0 (safe set), e.g. (x - 1)^2 + (y - 1)^2 - 1 of Table 4.1."""

    name: str
    expr: ca.SX
    params: tuple[tuple[Param, ca.SX], ...] = ()


class CbfQpController(ControllerMethod):
    """HO-CBF safety QP (4.15) / safety filter (6.53) with the alpha optimisation (4.14) (Ch. 4)."""

    template = "cbf_qp_controller.c.j2"

    def __init__(self, *, x: ca.SX, u: ca.SX, xdot: ca.SX, ref: ca.SX, nominal: ca.SX,
                 nominal_params: Sequence[tuple[Param, ca.SX]], barriers: Sequence[Barrier],
                 u_max: Sequence[float], alpha=(4.0, 1.0), alpha0=(5.0, 6.0), alpha_bar=7.0, alpha_min=0.01,
                 alpha_mode=1, alpha_guard=1, sampled_row=1, cbf_margin=0.0, feas_tol=1e-7,
                 velocity_index: Sequence[int] = (2, 3)):
        self.name = "cbf_qp"
        self.x, self.u, self.xdot, self.ref = x, u, xdot, ref
        self.nominal_expr = nominal
        self.nominal_params = tuple(nominal_params)
        self.barriers = tuple(barriers)
        if len(self.barriers) < 1:
            raise DeclarationError("cbf_qp needs at least one barrier")
        self.nmeas, self.nref, self.nu = x.shape[0], ref.shape[0], u.shape[0]
        self.nb = len(self.barriers)
        self.nrow = 2 * self.nb
        self.velocity_index = tuple(int(i) for i in velocity_index)
        if len(self.velocity_index) != self.nu:
            raise DeclarationError("braking (Remark 4.1) needs one velocity state per input")
        self.terms = [cbf.hocbf_terms(xdot, x, u, b.expr, [s for _, s in b.params]) for b in self.barriers]
        nu = self.nu
        self.params = (
            Param("alpha_mode", alpha_mode, "-", "0: fixed alpha; 1: alpha optimised each period by (4.14)",
                  "(4.14)", integer=True, low=0, high=1,
                  choices=(("fixed", 0), ("optimised", 1))),
            Param("alpha", tuple(alpha), "-", "fixed HO-CBF coefficients [alpha_1, alpha_2] (alpha_mode = 0)",
                  "(4.3)", size=2, require=alpha_roots("alpha")),
            Param("alpha0", tuple(alpha0), "-", "alpha(t0): initial coefficients of the optimised mode",
                  "Table 4.1", size=2, require=alpha_roots("alpha0")),
            Param("alpha_bar", alpha_bar, "-", "upper bound of alpha_1, alpha_2", "(4.14b)", positive=True),
            Param("alpha_min", alpha_min, "-", "lower bound of alpha_1, alpha_2 (the open bound 0 < alpha of "
                  "(4.14b) made closed)", "(4.14b)", positive=True, require=ALPHA_BOX),
            Param("alpha_guard", alpha_guard, "-", "1: the LP keeps psi = L_f h + l_max h >= 0 (recursive safety "
                  "under time-varying alpha); 0: (4.14) as printed", "(4.14)", integer=True, low=0, high=1),
            Param("sampled_row", sampled_row, "-", "1: also enforce (4.3) at the end of the hold interval "
                  "(first order); 0: only at the sample", "(4.3)", integer=True, low=0, high=1),
            Param("cbf_margin", cbf_margin, "1/s^2", "margin added to the right-hand side of every HO-CBF row",
                  "(4.3)", low=0.0),
            Param("u_max", tuple(np.broadcast_to(u_max, (nu,)).tolist()), "m/s^2", "input box |u_i| <= u_max_i",
                  "(4.15b)", size=nu, positive=True),
            Param("feas_tol", feas_tol, "-", "largest row/bound violation of an accepted QP solution "
                  "(rows have unit norm)", "(4.15)", positive=True, tolerance=True),
            *[p for p, _ in self.nominal_params],
            *[p for b in self.barriers for p, _ in b.params],
        )
        self.log_signals = (
            LogSignal("alpha", 2, "HO-CBF coefficients used in this step"),
            LogSignal("h", 1, "smallest barrier value h(x_k) the controller sees"),
            LogSignal("Lfh", 1, "L_f h(x_k) of that barrier"),
            LogSignal("u_nom", nu, "nominal command"),
            LogSignal("qp_flag", 1, "0: QP solved and feasible; 1: solver flag; 2: residual above feas_tol; "
                      "3: constant infeasible row"),
            LogSignal("qp_viol", 1, "largest row/bound violation of the QP solution"),
            LogSignal("braking", 1, "1: this step applied the braking command (Remark 4.1)"),
            LogSignal("braking_count", 1, "steps with the braking command so far"),
            LogSignal("lp_fail_count", 1, "steps where (4.14) had no solution (previous alpha kept)"),
        )

    # ------------------------------------------------------------ symbolic
    def nominal_function(self, prefix: str) -> ca.Function:
        """``nominal(x, ref, <nominal params>) -> u_nom``."""
        return ca.Function(f"{prefix}nominal", [self.x, self.ref, *[s for _, s in self.nominal_params]],
                           [ca.densify(self.nominal_expr)], ["x", "ref", *[p.name for p, _ in self.nominal_params]],
                           ["u_nom"])

    def kernels(self, prefix: str) -> list[ca.Function]:
        out = [self.nominal_function(prefix)]
        for b, t in zip(self.barriers, self.terms):
            out.append(cbf.hocbf_function(f"{prefix}hocbf_{b.name}", t, self.x, [(p.name, s) for p, s in b.params]))
        out.append(sqp.SafetyQP(self.nu, self.nrow).function(f"{prefix}qp"))
        return out

    def describe_symbolic(self) -> list[str]:
        lines = [f"QP:          (4.15)/(6.53): min ||u - u_nom||^2, {self.nu} variables, {self.nrow} HO-CBF rows "
                 f"({self.nb} barrier(s) x [sample, end of hold]), box; CasADi qrqp, max_iter {sqp.QP_MAX_ITER}",]
        lines += self.kernel_lines()
        for b, t in zip(self.barriers, self.terms):
            lines.append(f"  barrier {b.name}: h = {b.expr}; L_g L_f h = {ca.simplify(t.LgLfh)}")
        return lines

    def template_context(self, prefix: str) -> dict:
        def arg(p):
            return f"p->{p.name}" if p.size > 1 else f"&p->{p.name}"
        return dict(nb=self.nb, nrow=self.nrow,
                    barriers=[dict(name=b.name, args=[arg(p) for p, _ in b.params]) for b in self.barriers],
                    nominal_args=[arg(p) for p, _ in self.nominal_params], velocity_index=self.velocity_index)

    def sample_kernel_input(self, fname: str, iname: str, shape, rng):
        """Random inputs for ``check_functions``: a feasible, strictly convex QP for the qp kernel
        (drawn once per sample at the H input, the first one, and handed out input by input)."""
        if not fname.endswith("_qp"):
            return None
        return qp_sample(self.nu, self.nrow, iname, shape, rng, self._qp_sample)

    _qp_sample: dict = {}

    # ---------------------------------------------------------- validation
    def validate(self, model, values) -> None:
        x0 = model.initial_state(values)
        for b, fn in zip(self.barriers, self.kernels("v_")[1:1 + self.nb]):
            bp = [values[p.name] for p, _ in b.params]
            h, Lfh = (float(np.asarray(o).reshape(-1)[0]) for o in fn(x0, *bp)[:2])
            if not h > 0:
                raise DeclarationError(f"{model.name}: initial state inside the obstacle of barrier {b.name} "
                                       f"(h(x0) = {h:.6g} <= 0); move p0")
            for nm in ("alpha", "alpha0"):
                a = values[nm]
                lmax = 0.5 * (a[0] + np.sqrt(max(a[0] ** 2 - 4 * a[1], 0.0)))
                if Lfh + lmax * h < 0:
                    raise DeclarationError(f"{model.name}: initial state outside the HO-CBF safe set of {nm} "
                                           f"(L_f h + l_max h = {Lfh + lmax * h:.4g} < 0): it cannot be kept safe")

    # ------------------------------------------------------------- metrics
    def metrics(self, model, values, result) -> dict:
        out = cbf_metrics(model, values, result, self)
        if result.data.shape[0]:
            out.update(nominal_deviation(model, values, result, self))
        return out

    def nominal_trajectory(self, model, values, steps: int) -> np.ndarray:
        """Positions of the *nominal* closed loop (u = u_nom, no barrier, no box) at the control samples
        t_k = k T: Fig. 4.5's "desired trajectory associated with u_pd", on the same zero-order hold and
        RK4 grid as the harness."""
        from ..plants.generated import GeneratedPlant, rk4_step
        h = float(values["control_period"][0])
        nsub = int(values["substeps"][0])
        f_nom = self.nominal_function("nd_")
        nargs = [ca.DM(np.asarray(values[p.name], float)) for p, _ in self.nominal_params]
        plant = GeneratedPlant(model, values)
        p = ca.DM(plant.p())
        # one control period of the nominal loop as one SX Function, accumulated over the run in one call
        xs, rs = ca.SX.sym("x", model.plant.nx), ca.SX.sym("ref", model.scenario.nref)
        u = f_nom(xs, rs, *nargs)
        x = xs
        for _ in range(nsub):
            x = rk4_step(plant.fn, x, u, p, h / nsub)
        period = ca.Function("nominal_period", [xs, rs], [x])
        x0 = model.initial_state(values).astype(float)
        out = np.zeros((steps, 2))
        if steps == 0:
            return out
        refs = model.reference_over(values, h * np.arange(steps))
        xk = np.asarray(period.mapaccum(steps)(x0, refs.T), float)      # x_1 ... x_steps
        out[0] = x0[:2]
        out[1:] = xk[:2, :-1].T
        return out

    def python_runtime(self, values: Mapping[str, np.ndarray]):
        return CbfQpRuntime(self, values)


def qp_sample(nz: int, nrow: int, iname: str, shape, rng, cache: dict):
    """One input of a random feasible QP (bounds around a point z* inside the box)."""
    if iname == "h":
        M = rng.uniform(-1, 1, (nz, nz))
        A = rng.uniform(-1, 1, (nrow, nz))
        lbx, ubx = -rng.uniform(0.5, 2, nz), rng.uniform(0.5, 2, nz)
        zs = lbx + (ubx - lbx) * rng.uniform(0.1, 0.9, nz)
        r = A @ zs
        uba = np.where(rng.uniform(size=nrow) < 0.5, np.inf, r + rng.uniform(0, 1, nrow))
        cache.clear()
        cache.update(h=M @ M.T + np.eye(nz), g=rng.uniform(-2, 2, nz), a=A, lba=r - rng.uniform(0, 1, nrow),
                     uba=uba, lbx=lbx, ubx=ubx)
    if iname in cache:
        return cache[iname]
    return np.zeros(shape)


def cbf_metrics(model, values, result, method) -> dict:
    """Chapter-4 metrics from a finished run (either backend)."""
    out: dict = {}
    if result.data.shape[0] == 0:
        return out
    mon = result.monitors.get("barrier")
    if mon is not None:
        out["min_barrier"] = float(mon["min"][0])
        out["collisions"] = int(mon["violations"] + mon.get("fine_violations", 0))
    t = result.col("t")
    p = np.stack([result.col(model.plant.state_names[0]), result.col(model.plant.state_names[1])], axis=1)
    pd = np.asarray(values["p_d"], float)
    dist = np.linalg.norm(p - pd, axis=1)
    tol = float(values["goal_tol"][0])
    hit = np.flatnonzero(dist <= tol)
    out["goal_reached"] = bool(hit.size > 0)
    out["time_to_goal"] = float(t[hit[0]]) if hit.size else None
    out["final_goal_distance"] = float(dist[-1])
    every = int(values["log_every"][0])
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    out["path_length"] = float(seg[: hit[0]].sum()) if hit.size else float(seg.sum())
    out["path_length_total"] = float(seg.sum())
    out["path_length_note"] = (f"polyline through the logged samples (every {every} control period(s)) up to the goal"
                               if hit.size else "polyline through the logged samples, goal not reached")
    u = np.stack([result.col(n) for n in model.plant.input_names], axis=1)
    umax = np.asarray(values["u_max"], float)
    # the command is rounded to the controller's real type: a float saturated at u_max may exceed the double
    # u_max by one float ulp
    from ..precision import real

    rtol = max(1e-12, 4.0 * real(result.extra.get("precision", "double")).eps)
    out["input_violations"] = int(np.sum(np.any(np.abs(u) > umax * (1 + rtol), axis=1)))
    out["input_violations_note"] = "logged samples with |u_i| > u_max_i"
    out["braking_steps"] = int(result.final("braking_count", 1)[0])
    out["qp_infeasible_steps"] = out["braking_steps"]
    if "lp_fail_count" in result.columns:
        out["lp_fail_steps"] = int(result.final("lp_fail_count", 1)[0])
    al = result.block("alpha", 2)
    out["alpha_trace"] = {"alpha1_min": float(al[:, 0].min()), "alpha1_max": float(al[:, 0].max()),
                          "alpha1_mean": float(al[:, 0].mean()), "alpha2_min": float(al[:, 1].min()),
                          "alpha2_max": float(al[:, 1].max()), "alpha2_mean": float(al[:, 1].mean())}
    out["advisory_steps"] = int(result.extra.get("advisory_steps", 0))
    return out


def nominal_deviation(model, values, result, method) -> dict:
    """How close the safe run stays to the nominal one (Fig. 4.5: "closer to the desired trajectory"):
    ||p(t_k) - p_nom(t_k)|| over the logged samples up to the goal (or the end); mean and max."""
    t = result.col("t")
    h = float(values["control_period"][0])
    k = np.rint(t / h).astype(int)
    nom = method.nominal_trajectory(model, values, int(k[-1]) + 1)[k]
    p = np.stack([result.col(model.plant.state_names[0]), result.col(model.plant.state_names[1])], axis=1)
    d = np.linalg.norm(p - nom, axis=1)
    pd = np.asarray(values["p_d"], float)
    hit = np.flatnonzero(np.linalg.norm(p - pd, axis=1) <= float(values["goal_tol"][0]))
    end = hit[0] + 1 if hit.size else d.size
    return {"nominal_deviation_mean": float(d[:end].mean()), "nominal_deviation_max": float(d[:end].max()),
            "nominal_deviation_note": "||p - p_nom|| at the logged samples up to the goal; p_nom: u = u_nom "
                                      "without barrier and box (Fig. 4.5's desired trajectory)"}


# ======================================================= Python reference runtime
@dataclass
class CbfQpState:
    """Runtime state (the Python twin of ``<model>_state_t``)."""

    initialised: bool = False
    k: int = 0
    alpha: np.ndarray = None
    h: float = 0.0
    Lfh: float = 0.0
    u_nom: np.ndarray = None
    qp_flag: int = 0
    qp_viol: float = 0.0
    braking: int = 0
    braking_count: int = 0
    lp_fail_count: int = 0
    u_last: np.ndarray = None


class CbfQpRuntime:
    """Python reference of the generated ``init``/``step`` (same order of operations)."""

    def __init__(self, method: CbfQpController, values: Mapping[str, np.ndarray]):
        self.m = method
        self.v = {k: np.asarray(v, float).reshape(-1) for k, v in values.items()}
        ks = method.kernels("py_")
        self.f_nom, self.f_cbf, self.f_qp = ks[0], ks[1:1 + method.nb], ks[-1]
        self.state = CbfQpState()

    def init(self) -> int:
        v, m = self.v, self.m
        if first_violation(m.checked_params(), v) >= 0:   # the C init: <model>_param_check(p) >= 0
            return status.BAD_PARAMS
        s = CbfQpState()
        s.alpha = v["alpha0"].copy() if int(scalar(v, "alpha_mode")) == 1 else v["alpha"].copy()
        s.u_nom, s.u_last = np.zeros(m.nu), np.zeros(m.nu)
        s.initialised = True
        self.state = s
        return status.OK

    def select_alpha(self, terms, hs, Lfhs, j: int, u_nom):
        """Step 2: ``(alpha, lp_fail)`` -- the fixed ``alpha`` or (4.14) with the guard on barrier ``j``.

        (Overridden only by the alternative readings of (4.14) measured in ``models/ch4.py:study``;
        the generated C implements exactly this method.)
        """
        v, s = self.v, self.state
        if int(scalar(v, "alpha_mode")) != 1:
            return v["alpha"].copy(), 0
        a = sqp.alpha_lp(hs[j], Lfhs[j], scalar(v, "alpha_min"), scalar(v, "alpha_bar"),
                         int(scalar(v, "alpha_guard")) == 1)
        if a is None:
            return s.alpha.copy(), 1
        return a, 0

    def solve_qp(self, terms, alpha, u_nom):
        """Steps 3-4: rows ``a u >= b`` for ``alpha`` (scaled to unit norm) and qrqp on (4.15).

        Returns ``(z, flag, viol)``: flag 0 = accepted, 1 = solver flag, 2 = residual above
        ``feas_tol``, 3 = constant infeasible row.
        """
        v, m = self.v, self.m
        T = scalar(v, "control_period")
        A = np.zeros((m.nrow, m.nu))
        lb = np.zeros(m.nrow)
        for i, t in enumerate(terms):
            Ai, bi = cbf.hocbf_rows(t, alpha, T, int(scalar(v, "sampled_row")) == 1, scalar(v, "cbf_margin"))
            A[2 * i:2 * i + 2], lb[2 * i:2 * i + 2] = Ai, bi
        A, lb, const_ok = sqp.normalise_rows(A, lb)
        uba = np.full(m.nrow, np.inf)
        umax = v["u_max"]
        flag, viol = 3, 0.0
        z = np.zeros(m.nu)
        if const_ok:
            z, sflag = sqp.solve(self.f_qp, 2.0 * np.eye(m.nu), -2.0 * u_nom, A, lb, uba, -umax, umax)
            viol = sqp.max_violation(A, lb, uba, -umax, umax, z) if np.all(np.isfinite(z)) else np.inf
            flag = 1 if sflag != 0 else (2 if not viol <= scalar(v, "feas_tol") else 0)
            if not np.isfinite(viol):
                viol = 0.0
        return z, flag, viol

    def step(self, meas: np.ndarray, ref: np.ndarray):
        s, v, m = self.state, self.v, self.m
        if not s.initialised:
            return status.NOT_INITIALISED, np.zeros(m.nu)
        if not (np.all(np.isfinite(meas)) and np.all(np.isfinite(ref))):
            return status.NONFINITE_INPUT, s.u_last.copy()
        if not guards.inputs_plausible(v, meas, ref):
            return status.IMPLAUSIBLE_INPUT, s.u_last.copy()
        T = scalar(v, "control_period")
        u_nom = np.asarray(self.f_nom(meas, ref, *[v[p.name] for p, _ in m.nominal_params]), float).reshape(-1)
        terms = []
        for b, fn in zip(m.barriers, self.f_cbf):
            o = fn(meas, *[v[p.name] for p, _ in b.params])
            terms.append(dict(zip(("h", "Lfh", "LgLfh", "Lf2h", "Ra", "Rb"), (np.asarray(t, float) for t in o))))
        hs = np.array([float(t["h"].reshape(-1)[0]) for t in terms])
        Lfhs = np.array([float(t["Lfh"].reshape(-1)[0]) for t in terms])
        # 2. alpha: fixed, or (4.14) on the most critical barrier (smallest h) -- one alpha for all rows
        j = int(np.argmin(hs))   # first minimum, as the C loop
        alpha, lp_fail = self.select_alpha(terms, hs, Lfhs, j, u_nom)
        # 3.-4. rows and QP (4.15)
        z, flag, viol = self.solve_qp(terms, alpha, u_nom)
        umax = v["u_max"]
        code = status.OK
        if flag == 0:
            u = z.copy()
        else:
            vel = np.array([meas[i] for i in m.velocity_index])
            u = sqp.braking_command(vel, umax, T)
            code = status.BRAKING
        if not np.all(np.isfinite(u)):
            return status.NONFINITE_OUTPUT, s.u_last.copy()
        u, limited = guards.limit_command(v, u)   # actuator limits: the applied command is remembered
        if limited and code == status.OK:         # BRAKING is the more important advisory
            code = status.COMMAND_LIMITED
        # commit
        s.alpha = alpha
        s.h, s.Lfh, s.u_nom = float(hs[j]), float(Lfhs[j]), u_nom
        s.qp_flag, s.qp_viol = flag, float(viol)
        s.braking = 0 if flag == 0 else 1
        s.braking_count += s.braking
        s.lp_fail_count += lp_fail
        s.u_last = u.copy()
        s.k += 1
        return code, u
