"""Closed-loop inverse kinematics (CLIK) by damped least squares, on a Pinocchio model.

Task-space *position* references x_d(t_k) of a frame (all three coordinates or a subset,
e.g. x, y for a planar arm) are turned into a joint trajectory q(t_k).  At each sample

    predictor:  q <- q_{k-1} (+) J^#(q_{k-1}) (x_d(t_k) - x_d(t_{k-1}))       (feed-forward)
    corrector:  q <- q (+) J^#(q) (x_d(t_k) - x(q))   until |e| < tol or max_iter

with the damped least-squares inverse (Nakamura & Hanafusa 1986, Wampler 1986; Siciliano
et al., *Robotics*, Sec. 3.7)  J^# = J^T (J J^T + lambda^2 1)^{-1}.  This is the discrete
CLIK law qd = J^#(xd_d + K e) with the error gain K dt = 1 applied repeatedly; the damping
keeps steps bounded near singularities at the price of a slower (linear) convergence.
J is the position part of ``pin.computeFrameJacobian(..., LOCAL_WORLD_ALIGNED)``; (+) is
``pin.integrate``.  Joint limits that are proper intervals are enforced by clipping.
Corrector steps that do not reduce |e| are rejected and the damping is raised tenfold
(Levenberg-Marquardt step control), so an unreachable target ends at a local minimum of |e|
(e.g. the stretched arm) instead of diverging near the singularity.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from ..errors import DeclarationError

_MAX_DAMPING = 1e6  # the corrector gives up when even this damping cannot reduce the error


@dataclass(frozen=True)
class IKResult:
    """Joint trajectory from :func:`clik`: q (N x nq), the remaining task error norm per
    sample (N), corrector iterations used (N), and whether every sample met ``tol``."""

    q: np.ndarray
    error: np.ndarray
    iterations: np.ndarray
    converged: bool


def circle(
    times: np.ndarray,
    center: Sequence[float],
    radius: float,
    period: float,
    normal: Sequence[float] = (0.0, 0.0, 1.0),
    phase: float = 0.0,
) -> np.ndarray:
    """Points (N x 3) of a circle of ``radius`` about ``center`` in the plane with unit
    ``normal``, traversed once per ``period`` starting at angle ``phase``."""
    n = np.asarray(normal, dtype=float)
    if radius <= 0 or period <= 0 or np.linalg.norm(n) == 0:
        raise DeclarationError("circle needs radius > 0, period > 0 and a nonzero normal")
    n = n / np.linalg.norm(n)
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(n, helper)
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    angle = phase + 2.0 * np.pi * np.asarray(times, dtype=float) / period
    return np.asarray(center, dtype=float) + radius * (np.outer(np.cos(angle), u) + np.outer(np.sin(angle), v))


def dls_inverse(J: np.ndarray, damping: float) -> np.ndarray:
    """J^# = J^T (J J^T + damping^2 1)^{-1} (computed by a linear solve)."""
    A = J @ J.T + damping**2 * np.eye(J.shape[0])
    return np.linalg.solve(A, J).T


def clik(
    model: pin.Model,
    frame: str,
    positions: np.ndarray,
    q0: np.ndarray,
    *,
    axes: Sequence[int] = (0, 1, 2),
    damping: float = 1e-3,
    tol: float = 1e-10,
    max_iter: int = 100,
    clip_limits: bool = True,
) -> IKResult:
    """Joint trajectory tracking the frame-origin ``positions`` (N x 3, world coordinates).

    axes: which world coordinates are tracked (``(0, 1)`` for a planar arm in x-y).
    q0: initial configuration (the first sample starts its corrector from it).
    Returns an :class:`IKResult`; check ``converged``/``error`` -- an unreachable point
    leaves a residual instead of raising.
    """
    if not model.existFrame(frame):
        raise DeclarationError(f"unknown frame '{frame}' in model '{model.name}'")
    positions = np.atleast_2d(np.asarray(positions, dtype=float))
    if positions.shape[1] != 3:
        raise DeclarationError(f"positions must be N x 3, got {positions.shape}")
    axes = list(axes)
    if not axes or any(a not in (0, 1, 2) for a in axes):
        raise DeclarationError(f"axes must be a non-empty subset of (0, 1, 2), got {axes}")
    q = np.array(q0, dtype=float)
    if q.shape != (model.nq,):
        raise DeclarationError(f"q0 must have {model.nq} entries, got {q.shape}")
    if damping < 0:
        raise DeclarationError(f"damping must be >= 0, got {damping}")
    fid = model.getFrameId(frame)
    data = model.createData()
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    proper = np.isfinite(lo) & np.isfinite(hi) & (lo < hi) if model.nq == model.nv else None

    def position_and_jacobian(qv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        J = pin.computeFrameJacobian(model, data, qv, fid, pin.LOCAL_WORLD_ALIGNED)
        pin.updateFramePlacement(model, data, fid)
        return data.oMf[fid].translation[axes].copy(), J[:3][axes]

    def step(qv: np.ndarray, dx: np.ndarray, J: np.ndarray, lam: float) -> np.ndarray:
        out = pin.integrate(model, qv, dls_inverse(J, lam) @ dx)
        if clip_limits and proper is not None:
            out = np.where(proper, np.clip(out, lo, hi), out)
        return out

    qs, errors, iters = [], [], []
    previous = None
    for target in positions[:, axes]:
        if previous is not None:  # feed-forward predictor along the reference increment
            _, J = position_and_jacobian(q)
            q = step(q, target - previous, J, damping)
        k, lam = 0, damping
        x, J = position_and_jacobian(q)
        err = np.linalg.norm(target - x)
        while err > tol and k < max_iter and lam < _MAX_DAMPING:
            q_try = step(q, target - x, J, lam)
            x_try, J_try = position_and_jacobian(q_try)
            err_try = np.linalg.norm(target - x_try)
            k += 1
            if err_try < err:  # accept; relax the damping back towards its nominal value
                q, x, J, err, lam = q_try, x_try, J_try, err_try, max(damping, lam / 10.0)
            else:  # reject; damp harder (Levenberg-Marquardt step control)
                lam = max(10.0 * lam, 1e-6)
        qs.append(q.copy())
        errors.append(float(np.linalg.norm(target - x)))
        iters.append(k)
        previous = target
    errors_arr = np.array(errors)
    return IKResult(np.array(qs), errors_arr, np.array(iters), bool(np.all(errors_arr <= tol)))
