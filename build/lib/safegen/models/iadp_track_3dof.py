"""``iadp_track_3dof`` (Sec. 7.5, in simulation): decoupled incremental tracking with parallel critics on
the 3-DoF LSR arm (``models/lsr3dof.py``, point ``payload`` at the end effector).

Printed and used: q_d = (1 + sin(t/2 - pi/2)) k_p, k_p = [0.3, 0.6, 1] for t < 5 s and [0.2, 0.5, 0.8]
after (the reference jumps at 5 s, as printed), 10 s; Phi_i = [e1^2, e2^2, e1 e2, e2^3];
Q_i = diag(300, 40000), cbar_i = 200, Gamma_i = diag(100, 4, 0.1, 16), k_t = 0.2, k_e = 0.01, P_i = 10,
k_i1 = k_i2 = 8, beta = 0.1, g_bar = [40, 46, 54], 1 kHz, L = 1 ms; the angular velocity and
acceleration from backward differences of the measured angles (``tde_source = 1``, as in the
experiment; ``tde_source = 0`` measures them from the plant).

Chosen here (not printed): W_i(0) = 0, x(0) = 0 (q_d(0) = 0, q_d'(0) = 0), record_every = 10 steps
(the buffer spans the last 0.1 s), noise_std = 0 (``--set noise_std=...`` adds Gaussian angle noise).

Note on the printed g_bar: this URDF's g_i = 1/M_ii (torques in N m) is 0.38-1.15 (joint 1), 1.1-3.5
(joint 2) and 3.9-7.2 (joint 3) at q = 0 and q = [0.5, 1, 1.8] for payloads 0-1 kg, so with g_bar = 40-54
the time-delay loop removes only g_i / g_bar_i = 1-18 % of the acceleration error per sample (the TDE
condition |1 - g_i/g_bar_i| < 1 of Remark 7.1 holds); the run measures what that gives.
"""
from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from safegen.methods.iadp import IadpTrackController
from safegen.params import Param
from safegen.spec import CommandLimits, InputRanges, Model, Monitor, Scenario, standard_scenario_params

from . import ch3, lsr3dof

SECTION = "Sec. 7.5"

#: Physically possible [q, q', q''] and reference [q_d, q_d', q_d''] of the LSR arm (models/urdf/lsr_3dof.urdf:
#: joint limits +-2.8 rad, 3 rad/s, 30 N m).  Angles: the limits + 0.7 rad; velocities: 3.3x the drive
#: limit; accelerations: the 30 N m drives give at most 2.2e3 rad/s^2 at rest over the joint range and
#: 0-5 kg payloads (sampled), 5e3 with gravity and Coriolis terms.  Measured over the Sec. 7.5 runs
#: (payloads, policies, zero critic, tde_source = 0, noise_std = 1e-4, 10 ms filter + tde_sync): max |q| 1.97,
#: |q'| 0.93, |q''| 944 rad/s^2 (noise 1e-4 without filter; 16 nominal); the references stay below
#: 2 k_p = 2 rad, 0.5 rad/s, 0.25 rad/s^2.
LSR_RANGES = InputRanges.symmetric((3.5,) * 3 + (10.0,) * 3 + (5000.0,) * 3, (3.5,) * 3 + (10.0,) * 3 + (5000.0,) * 3,
                                   doc="URDF joint limits 2.8 rad + 0.7, 3.3x the 3 rad/s drive limit, "
                                       "5e3 rad/s^2 (30 N m through M(q)^-1)")
#: The URDF effort limit.  Measured max |tau|: 3.4 N m nominal, 15.1 N m with noise_std = 1e-4.
LSR_LIMITS = CommandLimits((-30.0,) * 3, (30.0,) * 3, "N m", "URDF effort limit 30 N m")


@lru_cache(maxsize=None)
def _plant():
    manip = lsr3dof.manipulator("lsr_3dof_iadp")
    return lsr3dof.plant(manip)


def scenario(name: str, x: ca.SX, duration: float = 10.0) -> Scenario:
    t = ca.SX.sym("t")
    kp1, kp2, ts = ca.SX.sym("kp1", 3), ca.SX.sym("kp2", 3), ca.SX.sym("kp_switch")
    kp = ca.if_else(t < ts, kp1, kp2)
    qd = (1.0 + ca.sin(t / 2.0 - np.pi / 2.0)) * kp
    ref = ca.SX.sym("ref", 9)
    params = standard_scenario_params(duration, 1e-3, substeps=2, log_every=10) + [
        Param("kp1", (0.3, 0.6, 1.0), "rad", "k_p for t < kp_switch", SECTION, role="scenario", size=3),
        Param("kp2", (0.2, 0.5, 0.8), "rad", "k_p from kp_switch on", SECTION, role="scenario", size=3),
        Param("kp_switch", 5.0, "s", "time of the task change", SECTION, role="scenario", low=0.0),
        Param("q0", (0.0, 0.0, 0.0), "rad", "initial joint angles", SECTION, role="scenario", size=3),
        Param("qd0", (0.0, 0.0, 0.0), "rad/s", "initial joint velocities", SECTION, role="scenario", size=3),
        Param("error_bound", 1e3, "rad", "bound of the tracking-error monitor (records max |e1|)", SECTION,
              role="scenario", positive=True),
        *ch3.sensor_params(SECTION),
    ]
    return Scenario(name=name, t=t, reference=qd, ref_order=2, ref_p=(kp1, kp2, ts),
                    ref_p_names=("kp1", "kp2", "kp_switch"), initial_state=("q0", "qd0"), params=tuple(params),
                    x_sym=x, signals=(("e1", x[:3] - ref[:3]),),
                    monitors=(Monitor("tracking_error", "e1", "error_bound", "error_bound", lower_sign=-1.0,
                                      doc="joint tracking error (records max |e1| per joint)"),),
                    ref_names=tuple(f"qd{i}" for i in (1, 2, 3)) + tuple(f"qd{i}_d" for i in (1, 2, 3))
                    + tuple(f"qd{i}_dd" for i in (1, 2, 3)), ref_sym=ref)


def controller(**kw) -> IadpTrackController:
    gains = dict(gbar=(40.0, 46.0, 54.0), k1=8.0, k2=8.0, Q=(300.0, 40000.0), cbar=200.0, beta=0.1,
                 Gamma=(100.0, 4.0, 0.1, 16.0) * 3, kt=0.2, ke=0.01, P=10, record_every=10, tde_source=1,
                 P_max=20)
    gains.update(kw)
    return IadpTrackController(3, joint_names=("q1", "q2", "q3"), **gains)


def iadp_track_3dof() -> Model:
    pl = _plant()
    x = ca.SX.sym("x", pl.nx)
    sensor = ch3.task_sensor(pl, pl.x[:3], ("q1", "q2", "q3"))
    return Model(name="iadp_track_3dof", title="decoupled incremental tracking with parallel critics on the 3-DoF arm",
                 section=SECTION, plant=pl, controller=controller(), scenario=scenario("iadp_track_3dof", x),
                 sensor=sensor, notes=__doc__, input_ranges=LSR_RANGES, command_limits=LSR_LIMITS,
                 mujoco=lsr3dof.mujoco())
