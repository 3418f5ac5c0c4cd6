"""The 3-DoF LSR arm of Appendix A.1 as a simulated plant (grouped parameters (A.1), theta in R^11).

The structure of M, C, F is derived from ``models/urdf/lsr_3dof.urdf`` by ``safegen.rigidbody.lsr_3dof``;
the true grouped parameters come from that URDF's (documented, assumed) masses and inertias, with a
point ``payload`` [kg] at the end effector.  theta*(payload) is affine in the payload mass, so the
plant's parameter is the payload itself.
"""
from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from safegen.params import Param
from safegen.rigidbody import lsr_3dof
from safegen.spec import MujocoArm, Plant
from safegen.rigidbody.robots import PROJECT_URDF_DIR


@lru_cache(maxsize=None)
def _theta_affine() -> tuple[np.ndarray, np.ndarray]:
    """(theta0, dtheta) with theta*(payload) = theta0 + payload dtheta, checked at 0.5 kg."""
    th0 = lsr_3dof.grouped_parameters(payload=0.0)
    th1 = lsr_3dof.grouped_parameters(payload=1.0)
    mid = lsr_3dof.grouped_parameters(payload=0.5)
    if np.abs(th0 + 0.5 * (th1 - th0) - mid).max() > 1e-12:
        raise AssertionError("grouped parameters are not affine in the payload mass")
    return th0, th1 - th0


def theta_true(payload: float) -> np.ndarray:
    th0, dth = _theta_affine()
    return th0 + float(payload) * dth


def manipulator(name: str = "lsr_3dof"):
    return lsr_3dof.lsr_3dof_model(name)


def plant(manip, payload_default: float = 0.0) -> Plant:
    th0, dth = _theta_affine()
    payload = ca.SX.sym("payload")
    theta = ca.DM(th0) + payload * ca.DM(dth)
    tau = ca.SX.sym("tau", manip.n)
    x = ca.vertcat(manip.q, manip.qd)
    qdd = ca.substitute(manip.forward_dynamics(tau), manip.theta, theta)
    xdot = ca.vertcat(manip.qd, qdd)
    prm = Param("payload", payload_default, "kg", "point mass at the end effector (unknown to the controller)",
                "Sec. 2.6", role="plant", low=0.0, high=5.0)
    n = manip.n
    return Plant(manip.name, x, tau, xdot, (prm,), (payload,),
                 state_names=tuple(f"q{i + 1}" for i in range(n)) + tuple(f"qd{i + 1}" for i in range(n)),
                 input_names=tuple(f"tau{i + 1}" for i in range(n)),
                 description="3-DoF LSR arm of App. A.1 (grouped model (A.1), URDF masses assumed)")


def mujoco(*extra_roles: tuple[str, str]) -> MujocoArm:
    """The LSR arm's URDF as a MuJoCo plant; the declared payload is a point mass at its ``ee`` body."""
    return MujocoArm(urdf=str(PROJECT_URDF_DIR / "lsr_3dof.urdf"), joints=("joint1", "joint2", "joint3"),
                     param_roles=(("payload", "payload_mass"), *extra_roles), ee_link="ee", payload_link="ee",
                     gravity=(0.0, 0.0, -9.81))
