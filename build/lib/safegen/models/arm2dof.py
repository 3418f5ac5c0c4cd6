"""The planar 2-DoF benchmark arm of Sec. 2.5.1 (refs [20], [66] of the dissertation).

    M(q) = [[p1 + 2 p3 c2, p2 + p3 c2], [p2 + p3 c2, p2]]
    C(q, qd) = [[-p3 qd2 s2, -p3 (qd1 + qd2) s2], [p3 qd1 s2, 0]]
    F = diag(f1, f2),  G = 0,  theta = [p1, p2, p3, f1, f2]

(The print says "s2 = cos q2"; it is sin q2 -- with cos, Mdot - 2C would not be skew.)
Only M, C, G and F are declared here; the regressors are derived (codegen/symbolic/manipulator.py).
"""
from __future__ import annotations

import casadi as ca

from safegen.params import Param
from safegen.rigidbody.robots import PROJECT_URDF_DIR
from safegen.spec import MujocoArm, Plant
from safegen.symbolic.manipulator import ManipulatorModel

THETA_NAMES = ("p1", "p2", "p3", "f1", "f2")
#: theta* of Sec. 2.5.1 (from [66])
THETA_STAR = (3.473, 0.196, 0.242, 5.3, 1.1)


def manipulator(name: str = "arm2dof") -> ManipulatorModel:
    q = ca.SX.sym("q", 2)
    qd = ca.SX.sym("qd", 2)
    th = ca.SX.sym("theta", 5)
    p1, p2, p3, f1, f2 = (th[i] for i in range(5))
    c2, s2 = ca.cos(q[1]), ca.sin(q[1])
    M = ca.vertcat(ca.horzcat(p1 + 2 * p3 * c2, p2 + p3 * c2), ca.horzcat(p2 + p3 * c2, p2))
    C = ca.vertcat(ca.horzcat(-p3 * qd[1] * s2, -p3 * (qd[0] + qd[1]) * s2), ca.horzcat(p3 * qd[0] * s2, 0))
    G = ca.SX.zeros(2, 1)
    friction = ca.vertcat(f1 * qd[0], f2 * qd[1])
    return ManipulatorModel(name, q, qd, th, M, C, G, friction, THETA_NAMES)


def plant(manip: ManipulatorModel, theta_default=THETA_STAR) -> Plant:
    """State x = [q; qd], input tau, plant parameter theta_true; xdot = [qd; M^-1 (tau - C qd - F qd)] (2.3)."""
    tau = ca.SX.sym("tau", manip.n)
    x = ca.vertcat(manip.q, manip.qd)
    xdot = ca.vertcat(manip.qd, manip.forward_dynamics(tau))
    theta_true = Param("theta_true", tuple(theta_default), "mixed",
                       "true dynamic parameters [" + ", ".join(manip.theta_names) + "] of the simulated arm",
                       "Sec. 2.5.1", role="plant", size=manip.m)
    return Plant(manip.name, x, tau, xdot, (theta_true,), (manip.theta,),
                 state_names=tuple(f"q{i + 1}" for i in range(manip.n)) + tuple(f"qd{i + 1}" for i in range(manip.n)),
                 input_names=tuple(f"tau{i + 1}" for i in range(manip.n)),
                 description="planar 2-DoF arm of Sec. 2.5.1")


def mujoco() -> MujocoArm:
    """The arm as a MuJoCo plant: ``models/urdf/arm2dof_benchmark.urdf``, one exact two-link realisation of
    the printed grouped model at theta* (the URDF's comment derives it)."""
    return MujocoArm(urdf=str(PROJECT_URDF_DIR / "arm2dof_benchmark.urdf"), joints=("joint1", "joint2"),
                     param_roles=(("theta_true", "robot"),), ee_link="tip")
