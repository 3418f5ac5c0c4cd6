"""Quadrotor dynamics (A.4) in Euler angles, derived symbolically from a rigid body's mass and inertia.

State x = [zeta (x, y, z), eta (phi, theta, psi), zeta', eta'], input u = [T, tau_x, tau_y, tau_z]
(thrust along the body z axis, body torques).  Z-Y-X Euler angles: R = Rz(psi) Ry(theta) Rx(phi);
the body angular velocity is omega = W(eta) eta' with

    W = [[1, 0, -s_theta], [0, c_phi, s_phi c_theta], [0, -s_phi, c_phi c_theta]].

Translation (A.4a)/(A.5): m zeta'' = R e3 T - m g e3 + F_wind.
Rotation (A.4b): the kinetic energy 1/2 omega^T I omega gives J(eta) = W^T I W, C(eta, eta') its
Christoffel matrix (``rigidbody.symbolic.christoffel_coriolis``), and the generalised force of the
body torques is W^T tau_B (the printed (A.4b) writes tau_B directly, i.e. W ~ I near hover):

    J(eta) eta'' + C(eta, eta') eta' = W^T tau_B + tau_d.

Mass and inertia come from a URDF via Pinocchio (``robots.rigid_body``; the catalogue uses the
hector quadrotor of example-robot-data).
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from .symbolic import christoffel_coriolis

GRAVITY = 9.81


def rotation_zyx(eta: ca.SX) -> ca.SX:
    phi, th, psi = eta[0], eta[1], eta[2]
    cf, sf, ct, st, cp, sp = ca.cos(phi), ca.sin(phi), ca.cos(th), ca.sin(th), ca.cos(psi), ca.sin(psi)
    Rz = ca.vertcat(ca.horzcat(cp, -sp, 0), ca.horzcat(sp, cp, 0), ca.horzcat(0, 0, 1))
    Ry = ca.vertcat(ca.horzcat(ct, 0, st), ca.horzcat(0, 1, 0), ca.horzcat(-st, 0, ct))
    Rx = ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, cf, -sf), ca.horzcat(0, sf, cf))
    return Rz @ Ry @ Rx


def euler_rate_matrix(eta: ca.SX) -> ca.SX:
    """W(eta) with omega_body = W eta'."""
    phi, th = eta[0], eta[1]
    cf, sf, ct, st = ca.cos(phi), ca.sin(phi), ca.cos(th), ca.sin(th)
    return ca.vertcat(ca.horzcat(1, 0, -st), ca.horzcat(0, cf, sf * ct), ca.horzcat(0, -sf, cf * ct))


def dynamics(mass: float, inertia: np.ndarray, wind: ca.SX | None = None, tau_d: ca.SX | None = None):
    """(x, u, xdot) of the quadrotor; ``wind`` (force, world frame) and ``tau_d`` are optional symbols."""
    zeta, eta = ca.SX.sym("zeta", 3), ca.SX.sym("eta", 3)
    zeta_d, eta_d = ca.SX.sym("zeta_d", 3), ca.SX.sym("eta_d", 3)
    u = ca.SX.sym("u", 4)
    T, tau = u[0], u[1:4]
    R = rotation_zyx(eta)
    e3 = ca.DM([0, 0, 1])
    force = R @ e3 * T + (wind if wind is not None else 0)
    zeta_dd = force / mass - GRAVITY * e3
    W = euler_rate_matrix(eta)
    J = W.T @ ca.DM(inertia) @ W
    C = christoffel_coriolis(J, eta, eta_d)
    gen = W.T @ tau + (tau_d if tau_d is not None else 0)
    eta_dd = ca.solve(J, gen - C @ eta_d)
    x = ca.vertcat(zeta, eta, zeta_d, eta_d)
    return x, u, ca.vertcat(zeta_d, eta_d, zeta_dd, eta_dd)
