"""Chapter 3, Sec. 3.4.2: ISS-PS-BLF position control + incremental dynamic inversion attitude control
of a quadrotor, both on time-delay incremental systems (no model of the vehicle in the controller).

Everything about this method is in this file plus ``templates/iss_blf_quadrotor_controller.c.j2``
(which mirrors :class:`IssBlfQuadRuntime` line by line); the barrier and the position law are the
chapter-3 ones (``symbolic/iss_blf.py``), the TDE pieces those of ``methods/tde.py``.

Measurement [zeta, zeta', zeta'', eta, eta', eta''] (position, Euler angles Z-Y-X; the second
derivatives are used with ``tde_source = 0``, else both are differentiated from zeta and eta).
Per step:

1. **Position** (3.15)-(3.22) on the translational subsystem (A.6) with the pseudo-control
   U = [u1, u2, u3] (a force): U = U_0 + g_bar^+ (z' - zeta''_0 - L2 e2 - P e1).  U_0 is the
   pseudo-control *realised* over the last period, by its definition (A.5) with the measured
   angles: U_0 = T_(k-1) R(eta_k) e3.  (Pairing zeta''_0 with the *commanded* U_(k-1) instead, which
   the attitude loop reaches only after a lag, makes the increments integrate against that lag: the
   horizontal loop oscillated at ~5 Hz and diverged within 0.8 s, measured.)
2. **Decoupling** (A.8)-(A.10): T = |U|, phi_d = atan((u1 s_psi - u2 c_psi) / sqrt((u1 c_psi +
   u2 s_psi)^2 + u3^2)), theta_d = atan((u1 c_psi + u2 s_psi) / u3), psi_d = ``yaw_ref``; needs
   u3 > 0 (an upward force): otherwise the step fails with a numeric status.
3. **Attitude**, incremental dynamic inversion (INDI) on eta'' = eta''_0 + g_att Delta_tau:
   nu = kp_att (eta_d - eta) - kd_att eta', tau = tau_0 + g_att^+ (nu - eta''_0).

The command is u = [T, tau]; T_(k-1) and tau_0 = tau_(k-1) are kept in the state.

With differentiated accelerations (``tde_source = 1``) and ``tde_sync = 1`` (default 0) both delayed
inputs are synchronised with the differentiator (``tde.synchronise``, README chapter 3): the position
loop's U_0 = F(z) (U_r,k + U_r,k-1) / 2 of the realised forces U_r,k = T_(k-1) R(eta_k) e3 (kernel
``realised``), the attitude loop's tau_0 = F(z) (tau_(k-1) + tau_(k-2)) / 2.

Guards as in ``iss_blf.py``: an implausible measurement or reference changes nothing; with declared
actuator limits u = [T, tau] is saturated and the applied values are the delayed inputs of the next
step (T_(k-1) of the realised U_0, tau_0), the saturation error entering xi of (3.27)-(3.28) (Theorem
3.1: ISS with respect to it); ``command_limited`` unless a failure status applies.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import casadi as ca
import numpy as np

from .. import guards, status
from ..errors import DeclarationError
from ..params import Param, first_violation, scalar
from ..rigidbody import quadrotor
from ..spec import ControllerMethod, LogSignal
from ..symbolic import iss_blf
from . import tde
from .iss_blf import L2_ABOVE_ONE, initial_error


class IssBlfQuadrotorController(ControllerMethod):
    """ISS-PS-BLF position + INDI attitude control of a quadrotor on incremental systems (Sec. 3.4.2)."""

    template = "iss_blf_quadrotor_controller.c.j2"

    def __init__(self, *, gbar, L1, L2, eps, gbar_att, kp_att, kd_att, tde_source: int = 0,
                 diff_filter: float = 0.0, tde_sync: int = 0, yaw_ref: float = 0.0, acc_init=(0.0, 0.0, -9.81, 0.0, 0.0, 0.0)):
        self.name = "iss_blf_quadrotor"
        self.m = 3
        self.nmeas, self.nref, self.nu = 18, 9, 4
        eps = np.broadcast_to(np.asarray(eps, float), (3,))
        self.params = (
            Param("gbar", tuple(np.asarray(gbar, float).reshape(-1).tolist()), "1/kg",
                  "constant input matrix of the translational incremental system (3 x 3, row-major)", "(3.10b)",
                  size=9),
            Param("L1", tuple(np.broadcast_to(L1, (3,)).tolist()), "1/s", "step-1 gain (diagonal)", "(3.17)",
                  size=3, positive=True),
            Param("L2", tuple(np.broadcast_to(L2, (3,)).tolist()), "1/s", "step-2 gain (diagonal), > 1", "(3.21)",
                  size=3, require=L2_ABOVE_ONE),
            Param("eps_lo", tuple(eps.tolist()), "m", "lower performance bound: e1 > -eps_lo", "(3.15)", size=3,
                  positive=True),
            Param("eps_hi", tuple(eps.tolist()), "m", "upper performance bound: e1 < eps_hi", "(3.15)", size=3,
                  positive=True),
            Param("gbar_att", tuple(np.asarray(gbar_att, float).reshape(-1).tolist()), "1/(kg m^2)",
                  "constant input matrix of the attitude incremental system (3 x 3, row-major)", "(A.7)", size=9),
            Param("kp_att", tuple(np.broadcast_to(kp_att, (3,)).tolist()), "1/s^2", "attitude stiffness (INDI)",
                  "Sec. 3.4.2", size=3, positive=True),
            Param("kd_att", tuple(np.broadcast_to(kd_att, (3,)).tolist()), "1/s", "attitude damping (INDI)",
                  "Sec. 3.4.2", size=3, positive=True),
            Param("yaw_ref", yaw_ref, "rad", "reference yaw psi_d", "(A.8)"),
            Param("tde_source", tde_source, "-", "0 = measured second derivatives, 1 = backward differences",
                  "(3.6)", integer=True, low=0, high=1, choices=(("measured", 0), ("differentiated", 1))),
            Param("diff_filter", diff_filter, "s", "filter time constant on differenced signals (0: none)",
                  "(3.6)", low=0.0),
            tde.sync_param(tde_sync, "U_0 (realised T_(k-1) R(eta_k) e3) and tau_0", "(3.6), (3.22)"),
            Param("acc_init", tuple(acc_init), "m/s^2, rad/s^2", "tde_source = 1: [zeta'', eta''] assumed at the "
                  "first sample, before any difference exists (default: free fall under the zero initial thrust "
                  "-- gravity, not a vehicle model)", "(3.6)", size=6),
        )
        self.log_signals = (
            LogSignal("e1", 3, "position tracking error"),
            LogSignal("e2", 3, "backstepping error"),
            LogSignal("V1", 1, "barrier value (3.15)"),
            LogSignal("U", 3, "pseudo-control force [u1, u2, u3] (A.6)"),
            LogSignal("eta_des", 3, "reference angles [phi_d, theta_d, psi_d] (A.9)-(A.10)"),
            LogSignal("xi", 3, "position estimation error of the previous step g_bar^+ (zeta''_0 - v_(k-1))"),
            LogSignal("xi_max", 1, "running maximum of |xi|"),
        )

    # ------------------------------------------------------------ symbolic
    def law_expressions(self) -> dict:
        S = {n: ca.SX.sym(n, 3) for n in ("zeta", "zeta_v", "zeta_a0", "eta", "eta_v", "eta_a0", "tau0",
                                          "eps_lo", "eps_hi", "L1", "L2", "kp_att", "kd_att")}
        S["ref"] = ca.SX.sym("ref", 9)
        S["gpinv"], S["gpinv_att"] = ca.SX.sym("gpinv", 3, 3), ca.SX.sym("gpinv_att", 3, 3)
        S["yaw_ref"], S["U0"] = ca.SX.sym("yaw_ref"), ca.SX.sym("U0", 3)
        ex = iss_blf.law(S["zeta"], S["zeta_v"], S["ref"], S["eps_lo"], S["eps_hi"], S["L1"], S["L2"])
        U = S["U0"] + S["gpinv"] @ (ex["v"] - S["zeta_a0"])                       # (3.21)-(3.22)
        T = ca.norm_2(U)                                                          # (A.8)
        psi = S["eta"][2]
        a = U[0] * ca.cos(psi) + U[1] * ca.sin(psi)
        phi_d = ca.atan((U[0] * ca.sin(psi) - U[1] * ca.cos(psi)) / ca.sqrt(a**2 + U[2]**2))   # (A.9)
        theta_d = ca.atan(a / U[2])                                               # (A.10)
        eta_des = ca.vertcat(phi_d, theta_d, S["yaw_ref"])
        nu = S["kp_att"] * (eta_des - S["eta"]) - S["kd_att"] * S["eta_v"]
        tau = S["tau0"] + S["gpinv_att"] @ (nu - S["eta_a0"])                     # INDI
        ex.update(U=U, T=T, eta_des=eta_des, tau=tau, u=ca.vertcat(T, tau), sym=S)
        return ex

    INPUTS = ("zeta", "zeta_v", "zeta_a0", "eta", "eta_v", "eta_a0", "ref", "U0", "tau0", "eps_lo", "eps_hi",
              "L1", "L2", "gpinv", "gpinv_att", "kp_att", "kd_att", "yaw_ref")
    OUTPUTS = ("u", "U", "e1", "e2", "V1", "eta_des", "v")

    def kernels(self, prefix: str) -> list[ca.Function]:
        ex = self.law_expressions()
        S = ex["sym"]
        law = ca.Function(f"{prefix}quad_law", [S[n] for n in self.INPUTS], [ca.densify(ex[n]) for n in self.OUTPUTS],
                          list(self.INPUTS), list(self.OUTPUTS))
        eta, T0 = ca.SX.sym("eta", 3), ca.SX.sym("T0")
        realised = ca.Function(f"{prefix}realised", [eta, T0],
                               [ca.densify(quadrotor.rotation_zyx(eta) @ ca.DM([0, 0, 1]) * T0)],  # (A.5)
                               ["eta", "T0"], ["U0"])
        return [tde.pinv_kernel(f"{prefix}pinv3", 3, 3), law, realised]

    def describe_symbolic(self) -> list[str]:
        lines = self.kernel_lines()
        return lines

    def template_context(self, prefix: str) -> dict:
        return {}

    def validate(self, model, values) -> None:
        tde.check_gbar(values, "gbar", 3, 3, model.name)
        tde.check_gbar(values, "gbar_att", 3, 3, model.name)
        e1 = initial_error(model, values, 3)
        lo, hi = values["eps_lo"], values["eps_hi"]
        if np.any(e1 <= -lo) or np.any(e1 >= hi):
            raise DeclarationError(f"{model.name}: the initial position error e1(0) = {np.round(e1, 6).tolist()} "
                                   "is outside the performance set (3.15)")

    def metrics(self, model, values, result) -> dict:
        out: dict = {}
        mons = result.monitors
        if "performance_violations" in mons:
            out["max_abs_tracking_error"] = mons["performance_violations"]["max_abs"]
        if "safety_violations" in mons and mons["safety_violations"]["min"][0] is not None:
            out["min_clearance"] = float(mons["safety_violations"]["min"][0])
        if result.data.shape[0]:
            out["tde_error_max"] = float(result.final("xi_max", 1)[0])
            e1 = result.block("e1", 3)
            out["rms_tracking_error"] = np.sqrt(np.mean(e1**2, axis=0)).tolist()
            if "goal" in values:
                p_end = np.array([result.col(n)[-1] for n in model.plant.state_names[:3]])
                d = float(np.linalg.norm(p_end - np.asarray(values["goal"], float)))
                out["final_distance_to_goal"] = d
                out["goal_reached"] = bool(d <= float(values.get("goal_tolerance", [0.1])[0]))
        return out

    def python_runtime(self, values: Mapping[str, np.ndarray]):
        return IssBlfQuadRuntime(self, values)


@dataclass
class IssBlfQuadState:
    initialised: bool = False
    k: int = 0
    u_last: np.ndarray = field(default_factory=lambda: np.zeros(4))
    tau_last: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gpinv: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    gpinv_att: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    q_prev: np.ndarray = field(default_factory=lambda: np.zeros(6))     # [zeta, eta] differentiation memory
    vel: np.ndarray = field(default_factory=lambda: np.zeros(6))
    acc: np.ndarray = field(default_factory=lambda: np.zeros(6))
    v_des: np.ndarray = field(default_factory=lambda: np.zeros(3))
    e1: np.ndarray = field(default_factory=lambda: np.zeros(3))
    e2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    V1: float = 0.0
    U: np.ndarray = field(default_factory=lambda: np.zeros(3))
    eta_des: np.ndarray = field(default_factory=lambda: np.zeros(3))
    xi: np.ndarray = field(default_factory=lambda: np.zeros(3))
    xi_max: float = 0.0
    fc: float = 0.0
    Ur_prev: np.ndarray = field(default_factory=lambda: np.zeros(3))    # realised U of the last step (sync)
    sy1: np.ndarray = field(default_factory=lambda: np.zeros(3))        # synchroniser of U_0
    sy2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tau_prev2: np.ndarray = field(default_factory=lambda: np.zeros(3))  # tau_(k-2)
    ty1: np.ndarray = field(default_factory=lambda: np.zeros(3))        # synchroniser of tau_0
    ty2: np.ndarray = field(default_factory=lambda: np.zeros(3))


class IssBlfQuadRuntime:
    """Python reference of the generated ``init``/``step`` (same order of operations)."""

    def __init__(self, method: IssBlfQuadrotorController, values: Mapping[str, np.ndarray]):
        self.method = method
        self.v = {k: np.asarray(v, float).reshape(-1) for k, v in values.items()}
        self.f_pinv, self.f_law, self.f_realised = method.kernels("py_")
        self.state = IssBlfQuadState()

    def init(self) -> int:
        v = self.v
        if first_violation(self.method.checked_params(), v) >= 0:
            return status.BAD_PARAMS
        h, tf = scalar(v, "control_period"), scalar(v, "diff_filter")
        gp, ga = (np.asarray(self.f_pinv(v[n]), float) for n in ("gbar", "gbar_att"))
        if not (np.all(np.isfinite(gp)) and np.all(np.isfinite(ga))):
            return status.BAD_PARAMS
        self.state = IssBlfQuadState(initialised=True, gpinv=gp, gpinv_att=ga, fc=tde.filter_coefficient(h, tf))
        return status.OK

    def step(self, meas: np.ndarray, ref: np.ndarray):
        s, v = self.state, self.v
        if not s.initialised:
            return status.NOT_INITIALISED, np.zeros(4)
        if not (np.all(np.isfinite(meas)) and np.all(np.isfinite(ref))):
            return status.NONFINITE_INPUT, s.u_last.copy()
        if not guards.inputs_plausible(v, meas, ref):
            return status.IMPLAUSIBLE_INPUT, s.u_last.copy()
        zeta, eta = meas[0:3], meas[9:12]
        e1 = zeta - ref[:3]
        if np.any(e1 <= -v["eps_lo"]) or np.any(e1 >= v["eps_hi"]):
            return status.OUTSIDE_SET, s.u_last.copy()
        q = np.concatenate([zeta, eta])
        if int(scalar(v, "tde_source")) == 0:
            vel = np.concatenate([meas[3:6], meas[12:15]])
            acc = np.concatenate([meas[6:9], meas[15:18]])
        else:
            vel, acc = tde.differentiate(q, s.q_prev, s.vel, s.acc, scalar(v, "control_period"), s.fc, s.k == 0)
            if s.k == 0:
                acc = v["acc_init"].copy()
        Ur = np.asarray(self.f_realised(eta, s.u_last[0]), float).reshape(-1)
        sync = tde.sync_enabled(v)
        if sync:
            sy1, sy2 = tde.synchronise(Ur, s.Ur_prev, s.sy1, s.sy2, s.fc)
            ty1, ty2 = tde.synchronise(s.tau_last, s.tau_prev2, s.ty1, s.ty2, s.fc)
            U0, tau0 = sy2, ty2
        else:
            sy1, sy2, ty1, ty2 = s.sy1, s.sy2, s.ty1, s.ty2
            U0, tau0 = Ur, s.tau_last
        outs = self.f_law(zeta, vel[:3], acc[:3], eta, vel[3:], acc[3:], ref, U0, tau0, v["eps_lo"],
                          v["eps_hi"], v["L1"], v["L2"], s.gpinv, s.gpinv_att, v["kp_att"], v["kd_att"],
                          scalar(v, "yaw_ref"))
        u, U, e1k, e2, V1, eta_des, vdes = (np.asarray(o, float).reshape(-1) for o in outs)
        if not U[2] > 0.0:
            return status.NUMERIC, s.u_last.copy()          # (A.10) needs an upward force
        if not all(np.all(np.isfinite(a)) for a in (u, vdes, vel, acc)):
            return status.NONFINITE_OUTPUT, s.u_last.copy()   # refused: no estimate is updated from it
        u, limited = guards.limit_command(v, u)               # T_(k-1) and tau_0 are the applied values
        xi = s.gpinv @ (acc[:3] - s.v_des) if s.k > 0 else np.zeros(3)
        s.q_prev, s.vel, s.acc, s.v_des = q, vel, acc, vdes
        s.e1, s.e2, s.V1, s.U, s.eta_des, s.xi = e1k, e2, float(V1[0]), U, eta_des, xi
        s.xi_max = max(s.xi_max, float(np.sqrt(sum(float(x) * float(x) for x in xi))))
        s.Ur_prev, s.sy1, s.sy2, s.ty1, s.ty2 = Ur, sy1.copy(), sy2.copy(), ty1.copy(), ty2.copy()
        s.tau_prev2 = s.tau_last.copy()
        s.tau_last, s.u_last = u[1:4].copy(), u.copy()
        s.k += 1
        return (status.COMMAND_LIMITED if limited else status.OK), u
