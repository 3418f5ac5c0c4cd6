"""Base (minimal identifiable) dynamic parameters by numeric QR of sampled regressors.

The full regressor Y(q, qd, qdd) (n x m, m = 10 n inertial + friction parameters) has
linearly dependent columns: some parameters never affect the torques (e.g. the first
link's mass), others only in fixed combinations.  Following Gautier's numerical method
(M. Gautier, "Numerical calculation of the base inertial parameters of robots", 1991):

1. stack W = [Y(x_1); ...; Y(x_N)] at N random states x_k = (q, qd, qdd)
   (q uniform in the joint limits when they are a proper interval, else [-pi, pi]);
2. QR with column pivoting, W P = Q R; the rank b is the number of |R_kk| above
   ``tol * |R_00|``; the first b pivoted columns (indices ``independent``) are a basis;
3. W_2 = W_1 K_d with K_d = R_11^{-1} R_12 (columns ``dependent``), hence
   Y theta = Y_1 (theta_1 + K_d theta_2) = Y_1 theta_b:  theta_b = K theta, K (b x m) with
   K[:, independent] = 1 and K[:, dependent] = K_d;
4. reconstruction E (m x b): theta = E theta_b sets the dependent parameters to zero and the
   independent ones to theta_b; it is exact *for the dynamics* because Y (1 - E K) = 0 -- the
   dropped directions lie in the null space of every regressor (checked on fresh samples
   by :func:`check_base_parameters`).  As inverse dynamics is affine in qdd and the friction
   and gravity terms separate by homogeneity in qd, M, C, G and F are each exact in theta_b.

Sampling uses Pinocchio's numeric regressor ``pin.computeJointTorqueRegressor`` (plus the
friction columns diag(qd), diag(sign qd)), which the tests show equals the symbolic one.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import pinocchio as pin
import scipy.linalg

from ..errors import DeclarationError
from ..symbolic.manipulator import ManipulatorModel
from .robots import random_configuration
from .symbolic import manipulator_from_pinocchio, parameter_names, true_parameters


@dataclass(frozen=True)
class BaseParameters:
    """The linear map between full and base parameters (read-only).

    full_names: names of the full theta (m); names: names of theta_b (b), the name of the
        independent parameter with suffix ``_R`` when others are regrouped into it.
    independent: index into the full theta of each base parameter.
    K: (b x m) theta_b = K theta.   E: (m x b) theta = E theta_b (Y E K = Y).
    singular: |R_kk| of the pivoted QR (for judging the rank gap).
    """

    full_names: tuple[str, ...]
    names: tuple[str, ...]
    independent: tuple[int, ...]
    K: np.ndarray
    E: np.ndarray
    singular: np.ndarray

    @property
    def b(self) -> int:
        return len(self.independent)

    @property
    def m(self) -> int:
        return len(self.full_names)

    def to_base(self, theta: np.ndarray) -> np.ndarray:
        """theta_b = K theta."""
        return self.K @ np.asarray(theta, dtype=float)

    def describe(self, digits: int = 6) -> list[str]:
        """Each base parameter as a linear combination of full parameters, e.g.
        ``link3.Izz_R = link3.Izz + 0.09*link4.m``."""
        lines = []
        for k, name in enumerate(self.names):
            terms = []
            for j, coef in enumerate(self.K[k]):
                if abs(coef) > 10.0 ** (-digits):
                    terms.append(self.full_names[j] if abs(coef - 1.0) < 1e-12 else f"{coef:.{digits}g}*{self.full_names[j]}")
            lines.append(f"{name} = " + " + ".join(terms))
        return lines


def regressor_samples(
    model: pin.Model,
    friction: str = "viscous",
    gravity: bool = True,
    n_samples: int = 500,
    seed: int = 0,
) -> np.ndarray:
    """Stacked full regressor W (N n x m) at ``n_samples`` random states, columns in the order
    of :func:`parameter_names`."""
    names = parameter_names(model, friction)  # validates friction and the joint types
    rng = np.random.default_rng(seed)
    work = model if gravity else _without_gravity(model)
    data = work.createData()
    n = model.nv
    rows = []
    for q in random_configuration(model, rng, n_samples):
        qd, qdd = rng.normal(size=n), rng.normal(size=n)
        blocks = [np.array(pin.computeJointTorqueRegressor(work, data, q, qd, qdd))]
        if friction in ("viscous", "viscous+coulomb"):
            blocks.append(np.diag(qd))
        if friction == "viscous+coulomb":
            blocks.append(np.diag(np.sign(qd)))
        rows.append(np.hstack(blocks))
    W = np.vstack(rows)
    assert W.shape[1] == len(names)
    return W


def _without_gravity(model: pin.Model) -> pin.Model:
    copy = pin.Model(model)
    copy.gravity = pin.Motion.Zero()
    return copy


def base_parameters(
    model: pin.Model,
    friction: str = "viscous",
    gravity: bool = True,
    n_samples: int = 500,
    seed: int = 0,
    tol: float = 1e-8,
) -> BaseParameters:
    """Base parameters of ``model`` by pivoted QR of sampled regressors (see module doc).

    tol: relative threshold on |R_kk| / |R_00| for the numerical rank.  Column scales of
    the regressor differ by a few decades (masses vs. inertias), and the gap between
    dependent (~1e-14) and independent (>~1e-5) diagonal entries is wide for the shipped
    robots, so the default 1e-8 sits in the gap.
    """
    names = parameter_names(model, friction)
    if n_samples * model.nv < len(names):
        raise DeclarationError(f"need n_samples * n >= {len(names)} rows, got {n_samples * model.nv}")
    W = regressor_samples(model, friction, gravity, n_samples, seed)
    _, R, perm = scipy.linalg.qr(W, mode="economic", pivoting=True)
    diag = np.abs(np.diag(R))
    if diag[0] == 0.0:
        raise DeclarationError(f"model '{model.name}': the regressor is identically zero")
    b = int(np.sum(diag > tol * diag[0]))
    ind, dep = perm[:b], perm[b:]
    Kd = scipy.linalg.solve_triangular(R[:b, :b], R[:b, b:])
    m = len(names)
    K = np.zeros((b, m))
    K[:, ind] = np.eye(b)
    K[:, dep] = Kd
    E = np.zeros((m, b))
    E[ind, np.arange(b)] = 1.0
    # keep the base parameters in the order of the full vector (readable, deterministic)
    order = np.argsort(ind)
    ind, K, E = ind[order], K[order], E[:, order]
    base_names = tuple(
        names[j] + ("_R" if np.count_nonzero(np.abs(K[k]) > 1e-12) > 1 else "") for k, j in enumerate(ind)
    )
    return BaseParameters(tuple(names), base_names, tuple(int(j) for j in ind), K, E, diag)


def check_base_parameters(
    model: pin.Model,
    base: BaseParameters,
    friction: str = "viscous",
    gravity: bool = True,
    n_samples: int = 50,
    seed: int = 12345,
) -> float:
    """max |Y (1 - E K)| / max |Y| over fresh samples: ~1e-15 when the reduction is exact."""
    W = regressor_samples(model, friction, gravity, n_samples, seed)
    return float(np.abs(W - W @ base.E @ base.K).max() / np.abs(W).max())


def base_manipulator_from_pinocchio(
    model: pin.Model,
    name: str | None = None,
    friction: str = "viscous",
    gravity: bool = True,
    base: BaseParameters | None = None,
    **kwargs,
) -> tuple[ManipulatorModel, BaseParameters]:
    """(ManipulatorModel in theta_b, BaseParameters): the dynamics of
    :func:`~safegen.rigidbody.symbolic.manipulator_from_pinocchio` built with
    theta = E theta_b, so Y_b(q, qd, qdd) theta_b = Y(q, qd, qdd) theta for theta_b = K theta.

    The base parameters are computed when not given; ``kwargs`` go to
    ``manipulator_from_pinocchio`` (forward_dynamics, coulomb_smoothing).
    """
    base = base_parameters(model, friction, gravity) if base is None else base
    if base.full_names != parameter_names(model, friction):
        raise DeclarationError("base parameters were computed for another model or friction mode")
    theta_b = ca.SX.sym("theta_b", base.b)
    theta_full = ca.mtimes(ca.DM(base.E), theta_b)
    # For the ABA: theta_ref + E (theta_b - K theta_ref) has the same M, C, G, F as E theta_b
    # (E K - 1 is in the regressor null space) and equals the model's own physical
    # parameters at theta_b = K theta_ref, so the ABA pivots D_i are those of the real robot.
    theta_ref = true_parameters(model, friction)
    fd_theta = ca.DM(theta_ref - base.E @ (base.K @ theta_ref)) + theta_full
    model_b = manipulator_from_pinocchio(
        model, name, friction, gravity, theta_map=(theta_b, theta_full, base.names), fd_theta=fd_theta, **kwargs
    )
    return model_b, base
