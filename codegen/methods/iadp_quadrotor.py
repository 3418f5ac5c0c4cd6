"""Chapter 7, Sec. 7.6: decoupled incremental tracking with parallel critics on a quadrotor (App. A.2).

Method ``iadp_track_quadrotor``: the machinery of ``iadp_track`` (:class:`~.iadp.IadpTrackController`:
per-subsystem error dynamics (7.13), Delta_u_if (7.10), one critic per subsystem with
Phi_i = [e1^2, e2^2, e1 e2, e2^3], the learner of (7.44), Delta_u_ib (7.45), u = u_0 + Delta_u_f + Delta_u_b
(7.46)) applied to the six decoupled subsystems of App. A.2 in a cascade.  C twin:
``templates/iadp_track_quadrotor_controller.c.j2`` (line by line :class:`IadpTrackQuadRuntime`).

Measurement [zeta, zeta', zeta'', eta, eta', eta''] (Z-Y-X Euler angles), reference [zeta_d, zeta_d', zeta_d''],
command [T, tau_x, tau_y, tau_z].  Per step:

1. **Translational subsystems i = 1, 2, 3** (A.6): x_i2' = x_i2,0' + g_bar_i Delta_u_i with the pseudo-control
   U = [u1, u2, u3] of (A.5).  u_i,0 is the pseudo-control *realised* over the last period, by its definition
   (A.5) with the measured angles: U_0 = T_(k-1) R(eta_k) e3 (as in ``iss_blf_quadrotor``: pairing the
   measured acceleration with the *commanded* U_(k-1), which the attitude loop reaches only after a lag, makes
   the increments integrate against that lag).  U = U_0 + Delta_u_f + Delta_u_b.
2. **Decoupling** (A.8)-(A.10): T = |U|, phi_d, theta_d from U and the measured yaw; psi_d = ``yaw_ref``.
   Needs u3 > 0 (an upward force), otherwise the step fails with a numeric status.
3. **Rotational subsystems i = 4, 5, 6** (A.7): eta_j'' = eta_j'',0 + g_bar_i Delta_tau_j (the coupling H_j/J_jj
   and the Euler-rate map W^T of ``rigidbody/quadrotor.py`` are part of the time-delay estimate), reference
   eta_d with eta_d' = eta_d'' = 0 (the print does not say how the reference angles are differentiated; a
   set point per sample is the choice here), tau = tau_0 + Delta_u_f + Delta_u_b, tau_0 = tau_(k-1).

The learned increment of a translational critic is a force, of a rotational one a torque; beta bounds both
(Table 7.2: beta = 0.1, the same for every critic unless declared per critic).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .. import guards, status
from ..params import Param, first_violation, scalar
from ..rigidbody import quadrotor
from ..spec import LogSignal
from . import tde
from .iadp import (CriticLearner, IadpTrackController, TrackState, new_memory, record_phase_next,
                   tracking_metrics)

NSUB = 6


class IadpTrackQuadController(IadpTrackController):
    """Decoupled incremental tracking with six parallel 2-D critics on a quadrotor cascade (Sec. 7.6, App. A.2)."""

    template = "iadp_track_quadrotor_controller.c.j2"

    def __init__(self, *, yaw_ref: float = 0.0, T_init: float = 0.0, acc_init=(0.0, 0.0, -9.81, 0.0, 0.0, 0.0),
                 **kw):
        names = ("x", "y", "z", "phi", "theta", "psi")
        super().__init__(NSUB, joint_names=names, **kw)
        self.name = "iadp_track_quadrotor"
        self.nmeas, self.nref, self.nu = 18, 9, 4
        keep = [p for p in self.params if p.name != "u_init"]
        for i, p in enumerate(keep):
            if p.name == "gbar":
                keep[i] = Param("gbar", p.default, "1/kg, 1/(kg m^2)", "constant g_bar_i of the six incremental "
                                "subsystems [x, y, z, phi, theta, psi]", "(A.6), (A.7)", size=NSUB,
                                positive=p.positive)
        self.params = tuple(keep) + (
            Param("yaw_ref", yaw_ref, "rad", "reference yaw psi_d", "(A.8)-(A.10)"),
            Param("T_init", T_init, "N", "thrust before the first step (T_0 of the first realised pseudo-control)",
                  "(A.5)", low=0.0),
            Param("acc_init", tuple(acc_init), "m/s^2, rad/s^2", "tde_source = 1: [zeta'', eta''] assumed at the "
                  "first sample, before any difference exists (default: free fall under the zero initial thrust)",
                  "(7.5)", size=6),
        )
        logs = tuple(LogSignal(sg.name, sg.size, sg.doc, scale_of="buffer_lmax") if sg.name == "buffer_lmin" else sg
                     for sg in self.log_signals)
        self.log_signals = logs + (
            LogSignal("buffer_lmax", NSUB, "lambda_max of B_i per subsystem (the scale lambda_min is compared at)"),
            LogSignal("U", 3, "pseudo-control force [u1, u2, u3] (A.5)"),
            LogSignal("eta_des", 3, "reference angles [phi_d, theta_d, psi_d] (A.9)-(A.10)"),
        )

    def kernels(self, prefix: str) -> list[ca.Function]:
        eta, T0 = ca.SX.sym("eta", 3), ca.SX.sym("T0")
        U0 = quadrotor.rotation_zyx(eta) @ ca.DM([0, 0, 1]) * T0                       # (A.5), realised
        f_real = ca.Function(f"{prefix}realised", [T0, eta], [ca.densify(U0)], ["T0", "eta"], ["U0"])
        U, psi, yaw = ca.SX.sym("U", 3), ca.SX.sym("psi"), ca.SX.sym("yaw_ref")
        T = ca.norm_2(U)                                                                 # (A.8)
        a = U[0] * ca.cos(psi) + U[1] * ca.sin(psi)
        phi_d = ca.atan((U[0] * ca.sin(psi) - U[1] * ca.cos(psi)) / ca.sqrt(a ** 2 + U[2] ** 2))   # (A.9)
        theta_d = ca.atan(a / U[2])                                                      # (A.10)
        f_dec = ca.Function(f"{prefix}decouple", [U, psi, yaw], [T, ca.vertcat(phi_d, theta_d, yaw)],
                            ["U", "psi", "yaw_ref"], ["T", "eta_des"])
        return super().kernels(prefix) + [f_real, f_dec]

    def sample_kernel_input(self, fname, iname, shape, rng):
        if fname.endswith("_decouple") and iname == "U":
            return np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(2, 20)]).reshape(shape)
        return super().sample_kernel_input(fname, iname, shape, rng)

    def describe_symbolic(self) -> list[str]:
        lines = super().describe_symbolic()
        lines.insert(1, "  cascade: translational subsystems (A.6) with U_0 = T_(k-1) R(eta_k) e3 (realised) -> "
                        "(A.8)-(A.10) -> rotational subsystems (A.7) on eta_d (eta_d' = eta_d'' = 0)")
        return lines

    def metrics(self, model, values, result) -> dict:
        out = tracking_metrics(model, values, result, self)
        if result.data.shape[0]:
            e1 = result.block("e1", NSUB)[:, :3]
            out["position_rms_error"] = float(np.sqrt(np.mean(np.sum(e1 ** 2, axis=1))))
            out["position_rms_error_axes"] = np.sqrt(np.mean(e1 ** 2, axis=0)).tolist()
            out["position_max_error"] = float(np.sqrt(np.sum(e1 ** 2, axis=1)).max())
            t = result.col("t")
            late = t >= 0.5 * t[-1]
            out["position_rms_error_second_half"] = float(np.sqrt(np.mean(np.sum(e1[late] ** 2, axis=1))))
            out["max_abs_attitude"] = np.abs(np.stack([result.col(n) for n in model.plant.state_names[3:6]], 1)
                                             ).max(axis=0).tolist()
        return out

    def python_runtime(self, values):
        return IadpTrackQuadRuntime(self, values)


@dataclass
class QuadState(TrackState):
    U: np.ndarray = field(default_factory=lambda: np.zeros(3))
    eta_des: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tau_last: np.ndarray = field(default_factory=lambda: np.zeros(3))
    buffer_lmax: np.ndarray = field(default_factory=lambda: np.zeros(NSUB))
    T_last: float = 0.0

    def copy(self) -> "QuadState":
        out = QuadState()
        out.__dict__ = {k: (v.copy() if isinstance(v, np.ndarray) else ([m.copy() for m in v] if k == "mems" else v))
                        for k, v in self.__dict__.items()}
        return out


class IadpTrackQuadRuntime:
    """Python reference of the generated ``init``/``step`` of :class:`IadpTrackQuadController`."""

    def __init__(self, method: IadpTrackQuadController, values):
        self.M = method
        self.v = {k: np.asarray(x, float).reshape(-1) for k, x in values.items()}
        self.f_terms, self.f_eval, self.f_real, self.f_dec = method.kernels("py_")
        self.learner = CriticLearner(self.f_eval, method.N, 1)
        self.state = QuadState()

    def init(self) -> int:
        M, v = self.M, self.v
        N = M.N
        h = scalar(v, "control_period")
        if first_violation(M.checked_params(), v) >= 0:
            return status.BAD_PARAMS
        z = np.zeros(NSUB)
        s = QuadState(True, 0, [new_memory(N, 1, M.P_max, v["W0"][i * N:(i + 1) * N]) for i in range(NSUB)],
                      np.concatenate([[scalar(v, "T_init")], np.zeros(3)]), z.copy(), z.copy(), z.copy(),
                      tde.filter_coefficient(h, scalar(v, "diff_filter")), z.copy(), z.copy(), z.copy(), z.copy(),
                      z.copy(), z.copy(), 0)
        s.T_last = scalar(v, "T_init")
        rest = np.array([0.0, 0.0, scalar(v, "T_init"), 0.0, 0.0, 0.0])   # [U_0, tau_0] before t0 (level)
        s.u_prev2, s.sy1, s.sy2 = rest.copy(), rest.copy(), rest.copy()
        self.state = s
        return status.OK

    def _subsystem(self, s, i, e1, e2, acc, rdd, rec):
        """Delta_u_f (7.10), Delta_u_b (7.45) and the learning step (7.44) of subsystem i."""
        v, N = self.v, self.M.N
        k1, k2, gb = v["k1"][i], v["k2"][i], v["gbar"][i]
        du_f = (rdd - acc - k1 * e1 - k2 * e2) / gb
        F, G, K = (np.asarray(o, float) for o in self.f_terms(np.array([e1, e2]), k1, k2, gb, v["Q"][2 * i:2 * i + 2]))
        F, K = F.reshape(-1), float(K.reshape(-1)[0])
        beta, pol, cbar = v["beta"][i:i + 1], scalar(v, "policy"), v["cbar"][i]
        mem = s.mems[i]
        Y, Th, d, z, r = self.learner.eval(F, G, K, np.zeros(1), mem.W, beta, cbar, pol)
        res = self.learner.learn(mem, Y, Th, (F, G, K, np.zeros(1)), rec, int(scalar(v, "P")), v["kc"][i], v["ke"][i],
                                 v["Gamma"][i * N:(i + 1) * N], scalar(v, "control_period"), scalar(v, "W_max"),
                                 beta, cbar, pol)
        if res is None:
            return None
        return du_f, d[0], r[0], res[0], res[1], res[2]

    def step(self, meas, ref):
        s0, v = self.state, self.v
        if not s0.initialised:
            return status.NOT_INITIALISED, np.zeros(4)
        if not (np.all(np.isfinite(meas)) and np.all(np.isfinite(ref))):
            return status.NONFINITE_INPUT, s0.u_last.copy()
        if not guards.inputs_plausible(v, meas, ref):
            return status.IMPLAUSIBLE_INPUT, s0.u_last.copy()
        h = scalar(v, "control_period")
        zeta, eta = meas[0:3], meas[9:12]
        q = np.concatenate([zeta, eta])
        if int(scalar(v, "tde_source")) == 0:
            vel = np.concatenate([meas[3:6], meas[12:15]])
            acc = np.concatenate([meas[6:9], meas[15:18]])
        else:
            vel, acc = tde.differentiate(q, s0.q_prev, s0.vel, s0.acc, h, s0.fc, s0.k == 0)
            if s0.k == 0:
                acc = v["acc_init"].copy()
        rec = s0.rec_phase == 0
        on = 1.0 if int(scalar(v, "critic")) == 1 else 0.0
        s = s0.copy()
        e1, e2, du_f, du_b, resid, lmin, lmax = (np.zeros(NSUB) for _ in range(7))
        # 1. translational subsystems (A.6) on the realised pseudo-control (A.5)
        U0 = np.asarray(self.f_real(s0.T_last, eta), float).reshape(-1)
        raw = np.concatenate([U0, s0.tau_last])       # the delayed inputs [U_0, tau_0] of the six subsystems
        if tde.sync_enabled(v):
            s.sy1, s.sy2 = tde.synchronise(raw, s0.u_prev2, s0.sy1, s0.sy2, s0.fc)
            d0 = s.sy2
        else:
            d0 = raw
        U0 = d0[:3]
        for i in range(3):
            e1[i], e2[i] = zeta[i] - ref[i], vel[i] - ref[3 + i]
            out = self._subsystem(s, i, e1[i], e2[i], acc[i], ref[6 + i], rec)
            if out is None:
                return status.NUMERIC, s0.u_last.copy()
            du_f[i], du_b[i], resid[i], s.mems[i], lmin[i], lmax[i] = out
        U = U0 + du_f[:3] + on * du_b[:3]                                         # (7.46)
        if not U[2] > 0.0:
            return status.NUMERIC, s0.u_last.copy()                               # (A.10) needs an upward force
        # 2. decoupling (A.8)-(A.10)
        T, eta_des = (np.asarray(o, float).reshape(-1) for o in self.f_dec(U, eta[2], scalar(v, "yaw_ref")))
        # 3. rotational subsystems (A.7) on eta_d (eta_d' = eta_d'' = 0)
        for j in range(3):
            i = 3 + j
            e1[i], e2[i] = eta[j] - eta_des[j], vel[i]
            out = self._subsystem(s, i, e1[i], e2[i], acc[i], 0.0, rec)
            if out is None:
                return status.NUMERIC, s0.u_last.copy()
            du_f[i], du_b[i], resid[i], s.mems[i], lmin[i], lmax[i] = out
        tau = d0[3:] + du_f[3:] + on * du_b[3:]                                   # (7.46)
        u = np.concatenate([T, tau])
        if not (np.all(np.isfinite(u)) and all(np.all(np.isfinite(mm.W)) for mm in s.mems)):
            return status.NONFINITE_OUTPUT, s0.u_last.copy()
        u, limited = guards.limit_command(v, u)    # T_0 of U_0 (A.5) and tau_0 are the applied commands
        if np.any(np.abs(du_b) > v["beta"]):
            s.input_violations += 1
        s.q_prev, s.vel, s.acc = q.copy(), vel, acc
        s.e1, s.e2, s.du_f, s.du_b, s.resid, s.buffer_lmin = e1, e2, du_f, du_b, resid, lmin
        s.U, s.eta_des, s.buffer_lmax = U, eta_des, lmax
        s.u_prev2 = raw
        s.T_last, s.tau_last = float(u[0]), u[1:].copy()
        s.u_last = u.copy()
        s.rec_phase = record_phase_next(s0.rec_phase, int(scalar(v, "record_every")))
        s.k += 1
        self.state = s
        return (status.COMMAND_LIMITED if limited else status.OK), u
