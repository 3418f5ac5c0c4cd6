"""Scenarios ``blf_cl_2dof`` (Sec. 2.5.1) and ``blf_cl_2dof_switch`` (Sec. 2.5.2).

Chapter-2 controller (TF-CL + asymmetric BLF) on the 2-DoF arm, y_d = [sin 0.5t, 2 cos 0.5t],
safety set q1 in (-1.17, 1.2), q2 in (-2.17, 2.2), performance set e1 in (-0.17, 0.2) per joint,
x1(0) = [0, 2], x2(0) = [0.5, 0], 1 kHz.  All numbers as printed in Sec. 2.5.1 / 2.5.2.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from safegen.params import Param
from safegen.spec import Claim, Event, Model

from . import arm2dof, ch2

THETA_AFTER = (4.0, 0.2, 0.3, 5.6, 0.8)
KC, KD = (-1.17, -2.17), (1.2, 2.2)
#: the arm of [66] has no declared joint or speed limits: angles within half a turn of the safety set
#: (2.7), speeds up to 10 rad/s (10x the fastest reference speed, 1 rad/s; the runs reach 1.001 rad/s)
RANGES = ch2.joint_ranges(np.array(KC) - np.pi, np.array(KD) + np.pi, 10.0,
                          "angles: safety set (2.7) +- pi; speeds: 10 rad/s, 10x the reference's")


def _model(name: str, title: str, section: str, duration: float, switch: bool) -> Model:
    manip = arm2dof.manipulator()
    extra, events = [], []
    if switch:
        extra = [
            Param("switch_time", 50.0, "s", "time at which the true parameters jump to theta_true_after",
                  "Sec. 2.5.2", role="scenario", low=0.0),
            Param("theta_true_after", THETA_AFTER, "mixed", "true parameters after switch_time",
                  "Sec. 2.5.2", role="scenario", size=manip.m),
        ]
        events = [Event("switch_time", "theta_true", "theta_true_after")]
    scen = ch2.scenario(name, 2, lambda t, _: ca.vertcat(ca.sin(0.5 * t), 2 * ca.cos(0.5 * t)),
                        duration=duration, x1_0=(0.0, 2.0), x2_0=(0.5, 0.0), kc=KC, kd=KD,
                        extra=extra, events=events, section="Sec. 2.5.1")
    ctrl = ch2.controller(manip, Gamma=1.0, kt=200.0, kh=0.001, P=7, eps=0.1, k=0.001,
                          k1=(40.0, 30.0), k2=(30.0, 40.0), ka=(0.17, 0.17), kb=(0.2, 0.2),
                          theta_hat0=(0.0, 9.0, 6.0, 0.0, 0.0))
    # the switching variant changes the robot itself at t = 50 s, which a MuJoCo model of one URDF cannot
    return ch2.Ch2Model(name=name, title=title, section=section, plant=arm2dof.plant(manip),
                        controller=ctrl, scenario=scen, input_ranges=RANGES,
                        mujoco=None if switch else arm2dof.mujoco(),
                        claims=(Claim("the estimate converges to the true parameters (after the jump, to the new "
                                      "ones)" if switch else "the estimate converges to the true parameters theta*",
                                      "theta_rel_error", "<=", 0.02 if switch else 0.01, section,
                                      "the print shows convergence in its figures; the bound is this reproduction's "
                                      "acceptance figure"),))


def blf_cl_2dof() -> Model:
    return _model("blf_cl_2dof", "TF-CL + asymmetric BLF on the 2-DoF arm, static parameters",
                  "Sec. 2.5.1", 100.0, switch=False)


def blf_cl_2dof_switch() -> Model:
    return _model("blf_cl_2dof_switch", "TF-CL + asymmetric BLF on the 2-DoF arm, parameters jump at t = 50 s",
                  "Sec. 2.5.2", 150.0, switch=True)
