"""Chapter 4 (Sec. 4.2-4.5): IL-CBFs learned from the latest lidar scan + GD-CLF subgoals in the QP (4.12).

Scan in, command out -- all of it in the generated C step (``templates/ilcbf_controller.c.j2``, which
mirrors :class:`IlcbfRuntime` line by line).  The measurement is ``[p, v, r_0 .. r_{N-1}]``: the state
(perfect localisation, Sec. 4.1.1) and the N ranges of the 360-degree lidar of ``lidar.py`` (beam i at
the world angle ``-pi + 2 pi i / N``).  Static bounds: N beams (from the sensor), ``K_MAX`` clusters,
polynomial degree <= 2, ``n_irls <= N_IRLS_MAX`` IRLS iterations, QP of 3 variables and
``2 K_MAX + 1`` rows.

Per control step (period T), after the input checks (non-finite: ``nonfinite_input``; outside the
declared physical ranges -- e.g. a lidar range beyond the sensor's -- ``implausible_input``; both return
before anything is computed, so no barrier is ever learned from such a scan):

1. **Scan points** (kernel ``scan_points``): world points ``p + r_i d_i`` and the beam directions.
2. **Obstacle data D** (Table 4.2 "IL-CBF": S_r = ``il_range``, S_theta = +-``il_fov`` around the
   heading): beams with ``r_i < il_range`` and ``d_i . v >= cos(theta) |v|``; with ``sampled_fov = 1``
   (default) theta = il_fov + asin(T ||u_max|| / (2 |v|)) widens the printed angle by every direction
   the robot can move in during the hold interval (full circle once that reaches pi; ``fov_threshold``).
   A double integrator has no heading at rest: for ``|v| <= v_eps`` every beam within ``il_range`` is
   used (a robot at rest looks around).  Beam order is kept (DBSCAN visits points in that order).
3. **Algorithm 2** (``ilcbf.learn`` / ``templates/ilcbf.j2``): DBSCAN, M-estimate fits (4.9), IL-CBFs
   (4.10) ``h_k = eta - F(xi, zeta_k) - d_safe`` in each cluster's frame; K <= ``k_max`` barriers.
   *Refused fits (not in the dissertation)*: a fit with a non-finite zeta or ``|zeta_j| > zeta_max_j``
   is replaced by the cluster's half-plane ``F = max_i eta_i`` (:func:`refuse_absurd_fits`; logged as
   ``fit_refused_count``).  Every point of the cluster lies on its obstacle side, so the barrier stays
   of the form (4.10), an HO-CBF of Definition 4.1, and (4.12b) keeps its safe set forward invariant;
   it is only more conservative than the fit.  The defaults never bind in the nominal and noisy runs.
4. **HO-CBF rows** (kernel ``ilcbf_terms``, Lie derivatives of (4.10) along (4.1) by CasADi,
   ``symbolic/cbf.py``): (4.12b) at the sample and at the end of the hold interval (the sampled-data
   row of ``cbf_qp``), one alpha per barrier from the exact LP (4.14) with the recursive-safety guard
   (``qp.alpha_lp``); where the LP has no solution the barrier uses ``alpha0`` = alpha(t0) (the learned
   barriers are new every period, so "the previous alpha" of ``cbf_qp`` has no meaning here).
5. **Algorithm 3** (GD-CLF subgoals) from the collision-free data A (Table 4.2 "GD-CLF": S_r =
   ``sub_range``, full circle): the free part of beam i is the segment from p of length ``sub_range``
   (no return within it) or ``r_i - sub_clearance`` (a return); its point closest to p_d is the
   candidate, and the subgoal is the candidate closest to p_d (line 1/3; first minimum in beam order).
   A new subgoal is chosen only when ``||p - p~_d|| <= subgoal_tol`` (line 2), or when none exists yet.
   When the best candidate lies within ``goal_snap`` of p_d the goal itself is visible and becomes the
   (last) subgoal.
   *Extension (not in the dissertation), ``sub_memory`` = M > 0*: the last M chosen subgoals are kept in
   a ring buffer (static capacity ``SUB_MEM_MAX``); a candidate within ``sub_memory_radius`` of any of
   them is excluded, and each free segment offers a second candidate, its far end (it can only win when
   the nearest point is excluded: it is never closer to p_d).  If every candidate is excluded,
   ``sub_fallback`` decides: ``least_visited`` (default) takes the candidate whose nearest remembered
   subgoal is farthest, ``printed`` the printed rule's choice (which, at the wall the memory was
   escaping, is that wall again); the goal-visibility test (``goal_snap``) always uses the printed rule's
   candidate (so a remembered subgoal near p_d cannot hide the goal).  This escapes the local minimum
   of the shortest-distance rule in ``ilcbf_maze`` (docs/chapter4.md).
   *Extension, ``subgoal_timeout`` = T_s > 0*: a subgoal the robot has not come ``subgoal_progress``
   closer to within T_s is given up and a new one chosen (with the memory the stale one is excluded):
   the robot can slide around a wall corner onto the side from which its subgoal is behind the wall,
   where the GD-CLF and the IL-CBFs balance forever (measured: ``ilcbf_maze`` noise seed 7, 320 s).
   ``sub_memory = 0`` with ``subgoal_timeout = 0`` is Algorithm 3 as printed (bit for bit).
6. **GD-CLF** (4.11) (kernel ``gdclf``): ``V = e'Pe + (v - v_d)'Q(v - v_d)``, e = p - p~_d, with the
   velocity reference ``v_d = -k_v e / sqrt(1 + (k_v |e| / v_ref)^2)`` towards the subgoal (saturated at
   ``v_ref``).  ``k_v = 0`` is the printed v_d = 0, under which ``L_g V = 2 (v - v_d)' Q`` vanishes at
   rest -- the CLF then has no control authority at v = 0 (measured: the robot never starts from
   v0 = 0; see README).  Row (4.12c): ``L_f V + L_g V u + c_2 V <= nu``.
7. **QP (4.12)** in z = [u, nu]: ``min u'u + c_1 nu^2`` s.t. the HO-CBF rows, the CLF row, ``nu >= 0``
   and the input box |u_i| <= u_max_i tightened by the velocity box |v_i + T u_i| <= v_max_i (the
   v_max of the sensor-horizon rule (4.6), a declared domain of v_max, checked by --set and by the generated init: ``il_range >= ||v_max||^2 / ||u_max||``).
   Solved by qrqp (``qp.SafetyQP``); accepted if converged and every row/bound holds within
   ``feas_tol``.  Otherwise, with ``qp_fallback = 1``, the exact active-set enumeration
   (``qp.solve_enum``) decides: a solution, or infeasibility.  Infeasible / unsolved: the braking
   command of Remark 4.1 and the advisory status BRAKING (never the nominal or a stale command).
8. **Actuator limits** (optional ``CommandLimits`` of the model): the command is saturated and the step
   returns COMMAND_LIMITED unless BRAKING applies (the more important advisory); the applied command is
   the one remembered.  The chapter-4 models declare none: the QP box and the braking command already
   keep |u_i| <= u_max_i.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import casadi as ca
import numpy as np

from .. import guards, status
from .. import ilcbf as il
from .. import qp as sqp
from ..errors import DeclarationError
from ..params import Param, first_violation, scalar
from ..spec import ControllerMethod, LogSignal
from ..symbolic import cbf
from .cbf_qp import ALPHA_BOX, alpha_roots, cbf_metrics, qp_sample

N_IRLS_MAX = 50
#: static capacity of the visited-subgoal memory (extension of Algorithm 3, parameter ``sub_memory``)
SUB_MEM_MAX = 64
#: what the memory extension picks when it excludes every free point (parameter ``sub_fallback``)
SUB_FALLBACKS = (("printed", 0), ("least_visited", 1))
#: default bounds on |zeta_j| of a fitted boundary (``zeta_max``); measured largest |zeta_j| of the nominal
#: and noisy runs (ilcbf_outdoor, ilcbf_maze, seeds 1-10): see the README and tests/test_hardening_ch4.py
ZETA_MAX = (10.0, 1e3, 1e5)


def _spd2(name: str) -> tuple[tuple[str, str], ...]:
    """Domain of a row-major 2 x 2 weight [a, b, b, d]: symmetric positive definite."""
    return ((f"{name}[1] == {name}[2]", "must be symmetric ([a, b, b, d], row-major)"),
            (f"{name}[0] > 0 and {name}[0] * {name}[3] - {name}[1] * {name}[2] > 0", "must be positive definite"))


def ilcbf_barrier(p: ca.SX, frame: ca.SX, zeta: ca.SX, d_safe: ca.SX) -> ca.SX:
    """(4.10) in the cluster frame: h = eta - (z0 + z1 xi + z2 xi^2) - d_safe, (xi, eta) = frame coords of p."""
    q = p - frame[0:2]
    xi = frame[2] * q[0] + frame[3] * q[1]
    eta = frame[4] * q[0] + frame[5] * q[1]
    return eta - (zeta[0] + zeta[1] * xi + zeta[2] * xi * xi) - d_safe


def fov_threshold(vn2: float, vn: float, il_fov: float, v_eps: float, sampled: bool, reach: float):
    """Which beams within ``il_range`` are obstacle data: ``(full, c)``; full circle, or ``d . v >= c |v|``.

    Printed rule (Table 4.2): S_theta = +-il_fov around the heading v/|v|.  Under a zero-order hold the
    robot moves by ``v t + u t^2 / 2`` during the interval, i.e. in the directions of ``v + w`` with
    ``|w| <= reach = T ||u_max|| / 2``: a cone of half-angle ``beta = asin(reach / |v|)`` around v, the
    whole circle when ``reach >= |v|`` (the command can reverse the motion within one period).  With
    ``sampled`` every beam within il_fov of one of those directions is kept: half-angle il_fov + beta.
    Without it an obstacle the robot is backing away from leaves S_theta, the QP is unconstrained and one
    period of full command drives the robot back into it (``ilcbf_maze``, seed 2: -0.004 m, README).
    At rest (``|v| <= v_eps``) there is no heading and every beam is kept.
    """
    if vn2 <= v_eps * v_eps:
        return True, 1.0
    half = il_fov
    if sampled:
        if reach >= vn:
            return True, 1.0
        half = il_fov + math.asin(reach / vn)
    if half >= math.pi:
        return True, 1.0
    return False, math.cos(half)


def velocity_reference(e: ca.SX, k_v, v_ref) -> ca.SX:
    """v_d = -k_v e / sqrt(1 + (k_v |e| / v_ref)^2): -k_v e near the subgoal, speed -> v_ref far away."""
    return -k_v * e / ca.sqrt(1.0 + (k_v * k_v) * ca.sumsqr(e) / (v_ref * v_ref))


class IlcbfController(ControllerMethod):
    """IL-CBF + GD-CLF safety QP (4.12) from lidar scans, Algorithms 2 and 3, alpha LP (4.14) (Ch. 4)."""

    template = "ilcbf_controller.c.j2"

    def __init__(self, *, x: ca.SX, u: ca.SX, xdot: ca.SX, n_beams: int, k_max: int = 4, u_max=(20.0, 20.0),
                 v_max=(1.5, 1.5), il_range=0.5, il_fov=math.pi / 2, sub_range=4.0, alpha0=(5.0, 6.0),
                 alpha_bar=6.0, P=(25.0, 12.5, 12.5, 25.0), Q=(50.0, 25.0, 25.0, 50.0), c1=1.0, c2=1.5,
                 k_v=1.0, v_ref=1.0, d_safe=0.05, dbscan_eps=0.1, sub_clearance=0.3, subgoal_tol=0.25,
                 goal_snap=0.3, sub_memory=SUB_MEM_MAX, sub_memory_radius=3.0, sub_fallback="least_visited",
                 subgoal_timeout=10.0, zeta_max=ZETA_MAX):
        self.name = "ilcbf"
        self.x, self.u, self.xdot = x, u, xdot
        self.n_beams = int(n_beams)
        self.k_max = int(k_max)
        if self.n_beams < 8 or self.k_max < 1:
            raise DeclarationError("ilcbf: at least 8 beams and one cluster")
        self.nu = u.shape[0]
        if x.shape[0] != 4 or self.nu != 2:
            raise DeclarationError("ilcbf is written for the planar double integrator (4.1): 4 states, 2 inputs")
        self.nmeas = 4 + self.n_beams
        self.nref = 4
        self.nz = 3
        self.nrow = 2 * self.k_max + 1
        # symbolic pieces
        self.frame = ca.SX.sym("frame", 6)
        self.zeta = ca.SX.sym("zeta", 3)
        self.dsafe = ca.SX.sym("d_safe")
        self.terms = cbf.hocbf_terms(xdot, x, u, ilcbf_barrier(x[:2], self.frame, self.zeta, self.dsafe),
                                     [self.frame, self.zeta, self.dsafe])
        self.sg = ca.SX.sym("subgoal", 2)
        self.Pm = ca.SX.sym("P", 4)
        self.Qm = ca.SX.sym("Q", 4)
        self.kv = ca.SX.sym("k_v")
        self.vref = ca.SX.sym("v_ref")
        e = x[:2] - self.sg
        s = x[2:] - velocity_reference(e, self.kv, self.vref)
        Pm = ca.reshape(self.Pm, 2, 2).T
        Qm = ca.reshape(self.Qm, 2, 2).T
        self.V = ca.bilin(Pm, e, e) + ca.bilin(Qm, s, s)
        self.clf = cbf.clf_terms(xdot, x, u, self.V)
        big = 1e3
        self.params = (
            Param("il_range", il_range, "m", "IL-CBF sensor horizon S_r: returns closer than this are obstacle data",
                  "Table 4.2, (4.6)", positive=True),
            Param("il_fov", il_fov, "rad", "IL-CBF half sensor angle: S_theta = [-il_fov, il_fov] around the heading "
                  "(velocity direction)", "Table 4.2", positive=True, high=math.pi),
            Param("v_eps", 1e-3, "m/s", "below this speed there is no heading: all beams within il_range are used",
                  "Sec. 4.2", positive=True),
            Param("sampled_fov", 1, "-", "1: widen S_theta by the directions the robot can move in during one hold "
                  "interval (il_fov + asin(T ||u_max|| / (2 |v|)), full circle when that reaches pi); 0: the "
                  "printed S_theta around the current heading", "Table 4.2, Sec. 4.2", integer=True, low=0, high=1),
            Param("dbscan_eps", dbscan_eps, "m", "DBSCAN neighbourhood radius", "Alg. 2 line 1", positive=True),
            Param("min_pts", 2, "-", "DBSCAN core-point count (2: a single return is noise)", "Alg. 2 line 1",
                  integer=True, low=2, high=self.n_beams),
            Param("k_max", self.k_max, "-", f"clusters kept (nearest first), <= K_MAX = {self.k_max}", "Alg. 2",
                  integer=True, low=1, high=self.k_max),
            Param("degree", 2, "-", "polynomial degree of F (Phi = [1, x, x^2] of Table 4.2)", "(4.7)",
                  integer=True, low=0, high=2),
            Param("n_irls", 10, "-", "fixed IRLS iterations of the M-estimate", "(4.9)", integer=True, low=0,
                  high=N_IRLS_MAX),
            Param("gamma_min", 1e-3, "m", "floor of the M-estimate scale gamma (MAD = 0 for exact fits)", "(4.9)",
                  positive=True),
            Param("d_safe", d_safe, "m", "learned boundary shifted this far towards the robot", "(4.10)", low=0.0),
            Param("zeta_max", tuple(zeta_max), "[m, -, 1/m]", "bounds on |zeta_0|, |zeta_1|, |zeta_2| of a fitted "
                  "boundary F = zeta_0 + zeta_1 xi + zeta_2 xi^2 (4.9): a fit outside them (or not finite) is refused "
                  "and the cluster's half-plane eta = max_i eta_i is used (zeta_0 bound >= il_range keeps that "
                  "one admissible)", "(4.9), (4.10)", size=3, positive=True,
                  require=(("zeta_max[0] >= il_range", "the refused-fit half-plane (|eta| < il_range) must be "
                            "admissible: raise zeta_max[0]"),)),
            Param("alpha0", tuple(alpha0), "-", "alpha(t0); used by a barrier whose LP (4.14) has no solution",
                  "Table 4.2", size=2, require=alpha_roots("alpha0")),
            Param("alpha_bar", alpha_bar, "-", "upper bound of alpha_1, alpha_2", "(4.14b)", positive=True),
            Param("alpha_min", 0.01, "-", "lower bound of alpha_1, alpha_2 ((4.14b) made closed)", "(4.14b)",
                  positive=True, require=ALPHA_BOX),
            Param("alpha_guard", 1, "-", "1: LP keeps L_f h + l_max h >= 0 (see cbf_qp); 0: (4.14) as printed",
                  "(4.14)", integer=True, low=0, high=1),
            Param("sampled_row", 1, "-", "1: also enforce (4.12b) at the end of the hold interval", "(4.12b)",
                  integer=True, low=0, high=1),
            Param("cbf_margin", 0.0, "1/s^2", "margin added to every HO-CBF row", "(4.12b)", low=0.0),
            Param("P", tuple(P), "1/m^2", "GD-CLF position weight (row-major 2 x 2)", "(4.11), Table 4.2", size=4,
                  require=_spd2("P")),
            Param("Q", tuple(Q), "s^2/m^2", "GD-CLF velocity weight (row-major 2 x 2)", "(4.11), Table 4.2", size=4,
                  require=_spd2("Q")),
            Param("c1", c1, "-", "weight of the relaxation nu^2 in the cost", "(4.12a), Table 4.2", positive=True),
            Param("c2", c2, "1/s", "GD-CLF decay rate", "(4.12c), Table 4.2", positive=True),
            Param("k_v", k_v, "1/s", "velocity-reference gain towards the subgoal (0: the printed v_d = 0)",
                  "(4.11)", low=0.0),
            Param("v_ref", v_ref, "m/s", "speed of the velocity reference far from the subgoal", "(4.11)",
                  positive=True),
            Param("sub_range", sub_range, "m", "GD-CLF sensor horizon S_r for collision-free data", "Table 4.2",
                  positive=True),
            Param("sub_clearance", sub_clearance, "m", "free part of a beam with a return ends this far before it",
                  "Alg. 3", low=0.0),
            Param("subgoal_tol", subgoal_tol, "m", "subgoal reached: a new one is chosen (delta of Alg. 3 line 2)",
                  "Alg. 3", positive=True),
            Param("goal_snap", goal_snap, "m", "the goal is visible when the best free point is this close to it",
                  "Alg. 3", positive=True),
            Param("sub_memory", sub_memory, "-", f"extension: remember the last M chosen subgoals (<= SUB_MEM_MAX = "
                  f"{SUB_MEM_MAX}) and exclude free points near them; 0: Algorithm 3 as printed",
                  "Alg. 3 (extension)", integer=True, low=0, high=SUB_MEM_MAX),
            Param("sub_memory_radius", sub_memory_radius, "m", "extension: a free point closer than this to a "
                  "remembered subgoal is excluded", "Alg. 3 (extension)", positive=True),
            Param("sub_fallback", dict(SUB_FALLBACKS)[sub_fallback], "-", "extension: the subgoal when every free "
                  "point is excluded: printed = the printed rule's (nearest p_d), least_visited = the free point "
                  "farthest from every remembered subgoal", "Alg. 3 (extension)", integer=True, low=0, high=1,
                  choices=SUB_FALLBACKS),
            Param("subgoal_timeout", subgoal_timeout, "s", "extension: a subgoal the robot has not come "
                  "subgoal_progress closer to for this long is given up and a new one chosen (deadlock behind a "
                  "wall corner); 0: never, Algorithm 3 as printed", "Alg. 3 (extension)", low=0.0),
            Param("subgoal_progress", 0.1, "m", "extension: approach that counts as progress towards the subgoal",
                  "Alg. 3 (extension)", positive=True),
            Param("u_max", tuple(u_max), "m/s^2", "input box |u_i| <= u_max_i", "(4.2c), Table 4.2", size=2,
                  positive=True, high=big),
            Param("v_max", tuple(v_max), "m/s", "velocity box |v_i| <= v_max_i (enforced one period ahead); "
                  "the v_max of (4.6)", "(4.6)", size=2, positive=True,
                  require=(("il_range * sqrt(u_max[0] * u_max[0] + u_max[1] * u_max[1]) >= "
                            "v_max[0] * v_max[0] + v_max[1] * v_max[1]",
                            "sensor horizon rule (4.6): S_r = il_range >= D_brake = ||v_max||^2 / ||a_max|| with "
                            "a_max = u_max; raise il_range or lower v_max"),)),
            Param("feas_tol", 1e-7, "-", "largest row/bound violation of an accepted QP solution", "(4.12)",
                  positive=True, tolerance=True),
            Param("qp_fallback", 1, "-", "1: exact active-set enumeration when qrqp fails; 0: brake then",
                  "(4.12)", integer=True, low=0, high=1),
        )
        self.log_signals = (
            LogSignal("alpha", 2, "HO-CBF coefficients of the most critical learned barrier (alpha0 if K = 0)"),
            LogSignal("h", 1, "smallest learned barrier value h_k(x_k) (0 if K = 0)"),
            LogSignal("Lfh", 1, "L_f h of that barrier (0 if K = 0)"),
            LogSignal("n_clusters", 1, "K: learned IL-CBFs this step"),
            LogSignal("n_obs", 1, "obstacle points (returns within il_range in the sensor angle)"),
            LogSignal("subgoal", 2, "current subgoal p~_d (Algorithm 3)"),
            LogSignal("subgoal_count", 1, "subgoals chosen so far (j of Algorithm 3)"),
            LogSignal("V", 1, "GD-CLF value (4.11)"),
            LogSignal("nu", 1, "relaxation of the GD-CLF row"),
            LogSignal("qp_flag", 1, "qrqp: 0 solved and feasible; 1 solver flag; 2 residual above feas_tol; "
                      "3 constant infeasible row"),
            LogSignal("qp_solver", 1, "0: qrqp solution; 1: exact enumeration; -1: none (braking)"),
            LogSignal("braking", 1, "1: this step applied the braking command (Remark 4.1)"),
            LogSignal("braking_count", 1, "steps with the braking command so far"),
            LogSignal("fallback_count", 1, "steps solved by the enumeration after qrqp failed"),
            LogSignal("lp_fail_count", 1, "barrier-steps where (4.14) had no solution (alpha0 used)"),
            LogSignal("fit_refused_count", 1, "fitted boundaries refused so far (|zeta_j| > zeta_max_j or not "
                      "finite; the cluster's half-plane was used)"),
        )

    # ------------------------------------------------------------ symbolic
    def scan_points_function(self, name: str) -> ca.Function:
        from ..lidar import beam_dirs

        meas = ca.SX.sym("meas", self.nmeas)
        dirs = beam_dirs(self.n_beams)
        pts, ds = [], []
        for i in range(self.n_beams):
            r = meas[4 + i]
            pts += [meas[0] + r * dirs[i, 0], meas[1] + r * dirs[i, 1]]
            ds += [ca.SX(dirs[i, 0]), ca.SX(dirs[i, 1])]
        return ca.Function(name, [meas], [ca.vertcat(*pts), ca.densify(ca.vertcat(*ds))], ["meas"], ["pts", "dirs"])

    def kernels(self, prefix: str) -> list[ca.Function]:
        terms = cbf.hocbf_function(f"{prefix}ilcbf_terms", self.terms, self.x,
                                   [("frame", self.frame), ("zeta", self.zeta), ("d_safe", self.dsafe)])
        V, LfV, LgV = self.clf
        clf = ca.Function(f"{prefix}gdclf", [self.x, self.sg, self.Pm, self.Qm, self.kv, self.vref],
                          [ca.densify(V), ca.densify(LfV), ca.densify(LgV)],
                          ["x", "subgoal", "P", "Q", "k_v", "v_ref"], ["V", "LfV", "LgV"])
        return [self.scan_points_function(f"{prefix}scan_points"), terms, clf,
                sqp.SafetyQP(self.nz, self.nrow).function(f"{prefix}qp")]

    def describe_symbolic(self) -> list[str]:
        lines = [f"scan:        {self.n_beams} beams (world angles -pi + 2 pi i / N), K_MAX = {self.k_max} IL-CBFs, "
                 f"degree <= 2, IRLS <= {N_IRLS_MAX}",
                 f"QP:          (4.12) in [u, nu]: {self.nz} variables, {self.nrow} rows (2 per IL-CBF + GD-CLF); "
                 f"qrqp (max_iter {sqp.QP_MAX_ITER}) + exact enumeration fallback",
                 "departures:  (defaults; each can be --set back to the print) sampled-data sensor angle "
                 "(sampled_fov=0: printed S_theta), velocity reference in the GD-CLF (k_v=0: printed v_d = 0), "
                 "visited-subgoal memory (sub_memory=0) and subgoal timeout (subgoal_timeout=0), alpha LP guard "
                 "(alpha_guard=0), sampled-data HO-CBF row (sampled_row=0)"]
        lines += self.kernel_lines()
        return lines

    def template_context(self, prefix: str) -> dict:
        return dict(n_beams=self.n_beams, k_max=self.k_max, nrow=self.nrow, nz=self.nz,
                    enum_m=self.nrow + 2 * self.nz, n_irls_max=N_IRLS_MAX, sub_mem_max=SUB_MEM_MAX)

    def sample_kernel_input(self, fname: str, iname: str, shape, rng):
        if not fname.endswith("_qp"):
            return None
        return qp_sample(self.nz, self.nrow, iname, shape, rng, self._qp_sample)

    _qp_sample: dict = {}

    # ---------------------------------------------------------- validation
    def validate(self, model, values) -> None:
        s_r = scalar(values, "il_range")
        if "lidar_range" in values and scalar(values, "sub_range") > scalar(values, "lidar_range"):
            raise DeclarationError(f"{model.name}: sub_range = {scalar(values, 'sub_range'):g} m exceeds the lidar's "
                                   f"range {scalar(values, 'lidar_range'):g} m")
        if "lidar_range" in values and s_r > scalar(values, "lidar_range"):
            raise DeclarationError(f"{model.name}: il_range exceeds the lidar's range")
        vmax = np.asarray(values["v_max"], float)
        v0 = model.initial_state(values)[2:]
        if np.any(np.abs(v0) > vmax):
            raise DeclarationError(f"{model.name}: initial velocity {v0.tolist()} outside the velocity box "
                                   f"v_max = {vmax.tolist()} ((4.6) assumes |v| <= v_max)")
        if "meas_max" in values:   # a legitimate reading must never be implausible
            lo, hi = np.asarray(values["meas_min"], float), np.asarray(values["meas_max"], float)
            if np.any(hi[2:4] < vmax) or np.any(lo[2:4] > -vmax):
                raise DeclarationError(f"{model.name}: the velocity box v_max = {vmax.tolist()} exceeds the plausible "
                                       f"velocities meas_min/meas_max[2:4]; widen them with --set")
            if "lidar_range" in values and (np.any(hi[4:] < scalar(values, "lidar_range")) or np.any(lo[4:] > 0.0)):
                raise DeclarationError(f"{model.name}: lidar ranges [0, lidar_range = "
                                       f"{scalar(values, 'lidar_range'):g} m] exceed the plausible ranges "
                                       "meas_min/meas_max[4:]; widen them with --set")

    def metrics(self, model, values, result) -> dict:
        out = cbf_metrics(model, values, result, self)
        if "fallback_count" in result.columns and result.data.shape[0]:
            out["qp_fallback_steps"] = int(result.final("fallback_count", 1)[0])
            out["subgoals"] = int(result.final("subgoal_count", 1)[0])
            out["max_clusters"] = int(result.col("n_clusters").max())
            out["lp_fail_barrier_steps"] = out.pop("lp_fail_steps", 0)
            out["fit_refused"] = int(result.final("fit_refused_count", 1)[0])
        return out

    def python_runtime(self, values: Mapping[str, np.ndarray]):
        return IlcbfRuntime(self, values)


# ======================================================= Python reference runtime
@dataclass
class IlcbfState:
    """Runtime state (the Python twin of ``<model>_state_t``)."""

    initialised: bool = False
    k: int = 0
    alpha: np.ndarray = field(default_factory=lambda: np.zeros(2))
    h: float = 0.0
    Lfh: float = 0.0
    n_clusters: int = 0
    n_obs: int = 0
    have_subgoal: int = 0
    subgoal_is_goal: int = 0
    subgoal: np.ndarray = field(default_factory=lambda: np.zeros(2))
    subgoal_count: int = 0
    V: float = 0.0
    nu: float = 0.0
    qp_flag: int = 0
    qp_solver: int = 0
    braking: int = 0
    braking_count: int = 0
    fallback_count: int = 0
    lp_fail_count: int = 0
    fit_refused_count: int = 0
    u_last: np.ndarray = field(default_factory=lambda: np.zeros(2))
    mem: np.ndarray = field(default_factory=lambda: np.zeros((SUB_MEM_MAX, 2)))
    mem_n: int = 0                # remembered subgoals (<= sub_memory)
    mem_head: int = 0             # next ring slot to write
    sub_best: float = 0.0         # closest approach to the current subgoal since the last progress
    sub_stall: int = 0            # steps since the last progress (subgoal_timeout)


def select_subgoal(p, pd, r, dirs, sub_range, clearance, mem=None, mem_radius=0.0, fallback=0):
    """Algorithm 3 lines 1/3 on the free beam segments: (best index or -1, candidate, its squared distance
    to p_d, squared distance of the printed rule's candidate -- the goal-visibility test uses the latter).

    ``mem`` (n x 2, n >= 1): the extension -- candidates within ``mem_radius`` of a row of ``mem`` are
    excluded, and the far end of each free segment is a second candidate; if all are excluded,
    ``fallback`` 0 returns the printed rule's choice, 1 the candidate whose nearest row of ``mem`` is
    farthest (the least visited; first in beam order on a tie).  ``mem`` None or empty: the printed rule."""
    n_mem = 0 if mem is None else len(mem)
    rho2 = mem_radius * mem_radius
    best, bc, bd2 = -1, np.zeros(2), 0.0          # best admissible candidate
    fb, fc, fd2 = -1, np.zeros(2), 0.0            # printed rule (nearest points, no exclusion)
    lb, lc, lv2, ld2 = -1, np.zeros(2), 0.0, 0.0  # least visited (fallback 1)
    for i in range(len(r)):
        L = sub_range if r[i] >= sub_range else r[i] - clearance
        if not L > 0.0:
            continue
        s = dirs[i, 0] * (pd[0] - p[0]) + dirs[i, 1] * (pd[1] - p[1])
        if s < 0.0:
            s = 0.0
        if s > L:
            s = L
        for j in range(2 if n_mem > 0 else 1):
            sj = s if j == 0 else L
            cx = p[0] + sj * dirs[i, 0]
            cy = p[1] + sj * dirs[i, 1]
            dx, dy = cx - pd[0], cy - pd[1]
            d2 = dx * dx + dy * dy
            if j == 0 and (fb < 0 or d2 < fd2):
                fb, fc, fd2 = i, np.array([cx, cy]), d2
            excluded = False
            near2 = 0.0
            for k in range(n_mem):
                mx, my = cx - mem[k, 0], cy - mem[k, 1]
                m2 = mx * mx + my * my
                if k == 0 or m2 < near2:
                    near2 = m2
                if m2 < rho2:
                    excluded = True
                    if fallback == 0:
                        break
            if fallback == 1 and n_mem > 0 and (lb < 0 or near2 > lv2):
                lb, lc, lv2, ld2 = i, np.array([cx, cy]), near2, d2
            if excluded:
                continue
            if best < 0 or d2 < bd2:
                best, bc, bd2 = i, np.array([cx, cy]), d2
    if best < 0:
        if fallback == 1 and lb >= 0:
            return lb, lc, ld2, fd2
        return fb, fc, fd2, fd2
    return best, bc, bd2, fd2


def refuse_absurd_fits(fits, zeta_max) -> int:
    """Replace every fit with a non-finite zeta or |zeta_j| > zeta_max_j by its cluster's half-plane
    ``F = max_i eta_i`` (degree 0); returns how many were replaced (C twin in the generated step).

    The half-plane has every point of the cluster on its obstacle side (eta_i <= zeta_0), so the
    barrier (4.10) built from it keeps the robot at least d_safe (along eta) from all of them: it is
    more conservative than any fit through the points, and of the form (4.10) with relative degree 2
    (L_g L_f h = e_eta' != 0): an HO-CBF in the sense of Definition 4.1, so (4.12b) keeps {h >= 0}
    forward invariant for it as for a printed fit."""
    n = 0
    for f in fits:
        z = f.zeta
        if not (np.all(np.isfinite(z)) and abs(z[0]) <= zeta_max[0] and abs(z[1]) <= zeta_max[1]
                and abs(z[2]) <= zeta_max[2]):
            f.zeta = np.array([f.eta_max, 0.0, 0.0])
            f.deg = 0
            n += 1
    return n


class IlcbfRuntime:
    """Python reference of the generated ``init``/``step`` (same order of operations)."""

    def __init__(self, method: IlcbfController, values: Mapping[str, np.ndarray]):
        self.m = method
        self.v = {k: np.asarray(v, float).reshape(-1) for k, v in values.items()}
        self.f_scan, self.f_terms, self.f_clf, self.f_qp = method.kernels("py_")
        self.state = IlcbfState()
        self.last_fits: list = []

    def init(self) -> int:
        v = self.v
        if first_violation(self.m.checked_params(), v) >= 0:   # the C init: <model>_param_check(p) >= 0
            return status.BAD_PARAMS
        s = IlcbfState()
        s.alpha = v["alpha0"].copy()
        s.initialised = True
        self.state = s
        return status.OK

    def step(self, meas: np.ndarray, ref: np.ndarray):
        s, v, m = self.state, self.v, self.m
        if not s.initialised:
            return status.NOT_INITIALISED, np.zeros(2)
        if not (np.all(np.isfinite(meas)) and np.all(np.isfinite(ref))):
            return status.NONFINITE_INPUT, s.u_last.copy()
        if not guards.inputs_plausible(v, meas, ref):   # nothing below (nor any learned barrier) sees it
            return status.IMPLAUSIBLE_INPUT, s.u_last.copy()
        T = scalar(v, "control_period")
        N = m.n_beams
        p = np.array([meas[0], meas[1]])
        vel = np.array([meas[2], meas[3]])
        r = np.asarray(meas[4:4 + N], float)
        pd = np.array([ref[0], ref[1]])
        # 1. scan points
        pts_flat, dirs_flat = (np.asarray(o, float).reshape(-1) for o in self.f_scan(meas))
        pts = pts_flat.reshape(N, 2)
        dirs = dirs_flat.reshape(N, 2)
        # 2. obstacle data D: returns within il_range inside the sensor angle around the heading
        il_range = scalar(v, "il_range")
        vn2 = vel[0] * vel[0] + vel[1] * vel[1]
        veps = scalar(v, "v_eps")
        vn = math.sqrt(vn2)
        full, cf = fov_threshold(vn2, vn, scalar(v, "il_fov"), veps, int(scalar(v, "sampled_fov")) == 1,
                                 0.5 * T * math.sqrt(v["u_max"][0] ** 2 + v["u_max"][1] ** 2))
        obs = []
        for i in range(N):
            if r[i] < il_range:
                if not full:
                    dot = dirs[i, 0] * vel[0] + dirs[i, 1] * vel[1]
                    inside = dot >= cf * vn
                else:
                    inside = True
                if inside:
                    obs.append(pts[i])
        obs = np.array(obs, float).reshape(-1, 2)
        # 3. Algorithm 2
        fits, _ = il.learn(obs, p, eps=scalar(v, "dbscan_eps"), min_pts=int(scalar(v, "min_pts")),
                           k_max=int(scalar(v, "k_max")), degree=int(scalar(v, "degree")),
                           n_irls=int(scalar(v, "n_irls")), gamma_min=scalar(v, "gamma_min"))
        K = len(fits)
        refused = refuse_absurd_fits(fits, v["zeta_max"])
        self.last_fits = fits
        # 4. HO-CBF rows (4.12b) with per-barrier alpha (4.14)
        A = np.zeros((m.nrow, m.nz))
        lb = np.zeros(m.nrow)
        alpha_crit = v["alpha0"].copy()
        h_crit, Lfh_crit, jmin, lp_fail = 0.0, 0.0, -1, 0
        for k, f in enumerate(fits):
            frame = np.array([f.o[0], f.o[1], f.e_xi[0], f.e_xi[1], f.e_eta[0], f.e_eta[1]])
            o = self.f_terms(meas[:4], frame, f.zeta, scalar(v, "d_safe"))
            t = dict(zip(("h", "Lfh", "LgLfh", "Lf2h", "Ra", "Rb"), (np.asarray(x, float) for x in o)))
            hk = float(t["h"].reshape(-1)[0])
            Lfhk = float(t["Lfh"].reshape(-1)[0])
            a = sqp.alpha_lp(hk, Lfhk, scalar(v, "alpha_min"), scalar(v, "alpha_bar"),
                             int(scalar(v, "alpha_guard")) == 1)
            if a is None:
                a = v["alpha0"].copy()
                lp_fail += 1
            Ak, bk = cbf.hocbf_rows(t, a, T, int(scalar(v, "sampled_row")) == 1, scalar(v, "cbf_margin"))
            A[2 * k:2 * k + 2, :2] = Ak
            lb[2 * k:2 * k + 2] = bk
            if jmin < 0 or hk < h_crit:
                jmin, h_crit, Lfh_crit, alpha_crit = k, hk, Lfhk, a.copy()
        # 5. Algorithm 3: subgoal
        sg, have, is_goal, count = s.subgoal.copy(), s.have_subgoal, s.subgoal_is_goal, s.subgoal_count
        if is_goal:
            sg = pd.copy()
        dx, dy = p[0] - sg[0], p[1] - sg[1]
        tol = scalar(v, "subgoal_tol")
        pushed = 0
        best_d, stall = s.sub_best, s.sub_stall
        tmo = scalar(v, "subgoal_timeout")
        stalled = tmo > 0.0 and have and not is_goal and (stall + 1) * T >= tmo
        if not have or (not is_goal and dx * dx + dy * dy <= tol * tol) or stalled:
            stall = 0
            mem = s.mem[:s.mem_n] if int(scalar(v, "sub_memory")) > 0 else None
            best, cand, bd2, fd2 = select_subgoal(p, pd, r, dirs, scalar(v, "sub_range"), scalar(v, "sub_clearance"),
                                                  mem, scalar(v, "sub_memory_radius"), int(scalar(v, "sub_fallback")))
            snap = scalar(v, "goal_snap")
            if best >= 0:
                if fd2 <= snap * snap:       # goal visible (printed rule's candidate, never excluded)
                    sg, is_goal = pd.copy(), 1
                else:
                    sg = cand
                    pushed = 1
                have = 1
                count += 1
            elif not have:
                sg, have = p.copy(), 1
            best_d = math.sqrt((p[0] - sg[0]) * (p[0] - sg[0]) + (p[1] - sg[1]) * (p[1] - sg[1]))
        else:                           # extension: progress towards the subgoal (subgoal_timeout)
            d = math.sqrt(dx * dx + dy * dy)
            if d < best_d - scalar(v, "subgoal_progress"):
                best_d, stall = d, 0
            else:
                stall += 1
        # 6. GD-CLF row (4.12c): -L_g V u + nu >= L_f V + c2 V
        Vv, LfV, LgV = (np.asarray(x, float).reshape(-1) for x in
                        self.f_clf(meas[:4], sg, v["P"], v["Q"], scalar(v, "k_v"), scalar(v, "v_ref")))
        c2 = scalar(v, "c2")
        ic = 2 * m.k_max
        A[ic, 0] = -LgV[0]
        A[ic, 1] = -LgV[1]
        A[ic, 2] = 1.0
        lb[ic] = LfV[0] + c2 * Vv[0]
        A, lb, const_ok = sqp.normalise_rows(A, lb)
        uba = np.full(m.nrow, np.inf)
        # 7. bounds: input box tightened by the velocity box one period ahead; nu >= 0
        umax, vmax = v["u_max"], v["v_max"]
        lbx, ubx = np.zeros(3), np.zeros(3)
        for i in range(2):
            lo = (-vmax[i] - vel[i]) / T
            hi = (vmax[i] - vel[i]) / T
            lo = max(-umax[i], min(umax[i], lo))
            hi = min(umax[i], max(-umax[i], hi))
            lbx[i], ubx[i] = lo, hi
        lbx[2], ubx[2] = 0.0, math.inf
        H = np.diag([2.0, 2.0, 2.0 * scalar(v, "c1")])
        g = np.zeros(3)
        flag, viol, solver = 3, 0.0, -1
        z = np.zeros(3)
        feas_tol = scalar(v, "feas_tol")
        fallback = 0
        if const_ok:
            z, sflag = sqp.solve(self.f_qp, H, g, A, lb, uba, lbx, ubx)
            viol = sqp.max_violation(A, lb, uba, lbx, ubx, z) if np.all(np.isfinite(z)) else np.inf
            flag = 1 if sflag != 0 else (2 if not viol <= feas_tol else 0)
            if flag == 0:
                solver = 0
            elif int(scalar(v, "qp_fallback")) == 1:
                ze, ok = sqp.solve_enum(H, g, A, lb, lbx, ubx)
                if ok:
                    ve = sqp.max_violation(A, lb, uba, lbx, ubx, ze)
                    if ve <= feas_tol:
                        z, viol, solver, fallback = ze, ve, 1, 1
            if not np.isfinite(viol):
                viol = 0.0
        code = status.OK
        if solver >= 0:
            u = np.array([z[0], z[1]])
            nu = float(z[2])
        else:
            u = sqp.braking_command(vel, umax, T)
            nu = 0.0
            code = status.BRAKING
        if not np.all(np.isfinite(u)):
            return status.NONFINITE_OUTPUT, s.u_last.copy()
        u, limited = guards.limit_command(v, u)   # actuator limits: the applied command is remembered
        if limited and code == status.OK:         # BRAKING is the more important advisory
            code = status.COMMAND_LIMITED
        # commit
        s.alpha = alpha_crit
        s.h, s.Lfh = h_crit, Lfh_crit
        s.n_clusters, s.n_obs = K, obs.shape[0]
        s.subgoal, s.have_subgoal, s.subgoal_is_goal, s.subgoal_count = sg, have, is_goal, count
        s.sub_best, s.sub_stall = best_d, stall
        s.V, s.nu = float(Vv[0]), nu
        s.qp_flag, s.qp_solver = flag, solver
        s.braking = 1 if solver < 0 else 0
        s.braking_count += s.braking
        s.fallback_count += fallback
        s.lp_fail_count += lp_fail
        s.fit_refused_count += refused
        s.u_last = u.copy()
        M = int(scalar(v, "sub_memory"))
        if pushed and M > 0:          # remember the new subgoal (ring buffer of the last M)
            s.mem[s.mem_head] = sg
            s.mem_head = s.mem_head + 1 if s.mem_head + 1 < M else 0
            if s.mem_n < M:
                s.mem_n += 1
        s.k += 1
        return code, u
