"""Scenario ``blf_cl_3dof``: Sec. 2.6 (the experiment) in simulation on the LSR arm.

q_r = (1 + sin((t - t_start)/2 - pi/2)) k_amp for t >= t_start, k_amp = [0.2, 0.5, 0.8].  The print
runs the reference on 5 <= t <= 143 s; before t_start = 5 s the arm is commanded to hold q_r = 0
(the value of the sinusoid at its start, where its first derivative is 0 too), so the whole run is
0..143 s.  Safety sets q1 in (-0.1, 0.52), q2 in (-0.1, 1.15), q3 in (-0.15, 1.8); ka, kb, gains and
the TF-CL settings as printed; x(0) = 0; 1 kHz.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from safegen.params import Param
from safegen.spec import Claim, CommandLimits, Model

from . import ch2, lsr3dof


def _reference(t, syms):
    tau = t - syms["t_start"]
    shape = 1 + ca.sin(tau / 2 - np.pi / 2)
    return ca.if_else(tau >= 0, shape, 0) * syms["k_amp"]


def blf_cl_3dof() -> Model:
    manip = lsr3dof.manipulator()
    ref_params = [
        Param("k_amp", (0.2, 0.5, 0.8), "rad", "reference amplitudes q_r = (1 + sin(t'/2 - pi/2)) k_amp",
              "Sec. 2.6", role="scenario", size=3),
        Param("t_start", 5.0, "s", "start of the sinusoid; q_r = 0 before", "Sec. 2.6", role="scenario", low=0.0),
    ]
    scen = ch2.scenario("blf_cl_3dof", 3, _reference, duration=143.0, x1_0=(0.0, 0.0, 0.0), x2_0=(0.0, 0.0, 0.0),
                        kc=(-0.1, -0.1, -0.15), kd=(0.52, 1.15, 1.8), ref_params=ref_params, section="Sec. 2.6")
    ctrl = ch2.controller(manip, Gamma=0.06, kt=0.8, kh=0.4, P=15, eps=0.1, k=0.001,
                          k1=(20.0, 20.0, 20.0), k2=(25.0, 25.0, 25.0), ka=(0.1, 0.1, 0.15), kb=(0.12, 0.15, 0.2),
                          theta_hat0=0.0, true_theta=lambda values, t: lsr3dof.theta_true(values["payload"][0]))
    return ch2.Ch2Model(name="blf_cl_3dof", title="TF-CL + asymmetric BLF on the 3-DoF LSR arm (experiment of Sec. 2.6)",
                        section="Sec. 2.6", plant=lsr3dof.plant(manip), controller=ctrl, scenario=scen,
                        input_ranges=ch2.joint_ranges(
                            np.full(3, -2.8 - 0.2), np.full(3, 2.8 + 0.2), 2 * 3.0,
                            "URDF joint limits +-2.8 rad plus 0.2 rad; speeds: twice the URDF velocity limit 3 rad/s"),
                        command_limits=CommandLimits((-30.0,) * 3, (30.0,) * 3, "N m",
                                                     "URDF effort limit 30 N m per joint"),
                        notes="link masses/inertias of the LSR arm are assumed (models/urdf/lsr_3dof.urdf); "
                              "payload is a point mass at the end effector",
                        mujoco=lsr3dof.mujoco(),
                        claims=(Claim("the estimate converges to the arm's parameters", "theta_rel_error", "<=", 0.05,
                                      "Sec. 2.6", "the experiment's figures; masses of the simulated arm are assumed "
                                      "(models/urdf/lsr_3dof.urdf)"),))
