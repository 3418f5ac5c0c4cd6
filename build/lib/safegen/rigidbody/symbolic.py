"""Symbolic rigid-body dynamics of a Pinocchio model in CasADi SX, linear in the inertial parameters.

The pip ``pin`` wheel has no CasADi bindings, so the recursive algorithms are written here
on CasADi SX and cross-checked against Pinocchio (``tests/test_rigidbody.py``):

* joint placements (``model.jointPlacements``) are *numeric* constants of the model; only the
  joint motion ``X_J(q_i)`` (a rotation about / translation along the joint axis) is symbolic;
* every body carries a *symbolic* inertial-parameter vector in Pinocchio's ordering
  ``pi_i = [m, mc_x, mc_y, mc_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]``: mass, first moment
  ``h = m c`` and rotational inertia about the *joint-frame origin*
  (``I_O = I_c - m [c]x^2``) -- the same as ``pin.Inertia.toDynamicParameters()``;
* gravity is ``model.gravity`` (zeroed with ``gravity=False``).

Spatial vectors follow Pinocchio: a motion is ``(v, w)`` (linear first), a force ``(f, n)``.
A placement ``aMb = (R, p)`` maps b-coordinates to a-coordinates.

Algorithms (R. Featherstone, *Rigid Body Dynamics Algorithms*, Springer 2008):

* :meth:`SymbolicTree.rnea` -- recursive Newton-Euler, Table 5.1, body coordinates;
* :meth:`SymbolicTree.crba` -- composite-rigid-body algorithm, Sec. 6.2, evaluated in world
  coordinates (composite inertias are plain sums of world-frame body inertias, as in
  Pinocchio's CRBA); M_ij = S_i^T I^c_j S_j for i in the support of j;
* :meth:`SymbolicTree.gravity_torque` -- G_i = -S_i^T sum_{j in subtree(i)} (m_j g, h_j x g);
* :meth:`SymbolicTree.coriolis` -- the Christoffel-consistent C(q, qd) by the O(n^2)
  recursion of Echeandia & Wensing (2021), used by the models; :func:`christoffel_coriolis`
  derives the same C from any M by Christoffel symbols of the first kind,
  C_kj = 1/2 sum_i (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k) qd_i (Mdot - 2C skew), by CasADi AD
  -- 3-4x larger for n = 6..9 (UR5 C: 4189 vs 11465 instructions);
* :meth:`SymbolicTree.aba` -- articulated-body algorithm, Table 7.1 (forward dynamics);
* :meth:`SymbolicTree.frame_placement` / :meth:`SymbolicTree.frame_jacobian` -- forward
  kinematics and the 6 x n frame Jacobian in ``LOCAL_WORLD_ALIGNED`` convention
  (linear velocity of the frame origin and angular velocity, both in world axes).

The plant's forward dynamics uses the symbolic ABA.  Measured against
``solve(M, tau - C qd - G - F)`` (CasADi's symbolic QR, recursive C), generated C at gcc -O2:
UR5 (n = 6) 2384 vs 6163 instructions, 0.34 vs 0.60 us per call; Panda arm (n = 7) 2595 vs
7768, 0.40 vs 1.62 us; Panda with fingers (n = 9) 3443 vs 10992, 0.59 vs 2.54 us -- and the
ABA is more accurate (1e-14 vs 1e-12 against ``pin.aba``).

:func:`manipulator_from_pinocchio` packs it into the chapter-2 :class:`ManipulatorModel`.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np
import pinocchio as pin

from ..errors import DeclarationError
from ..symbolic.manipulator import ManipulatorModel

#: Names of the 10 inertial parameters of a body, Pinocchio's ``toDynamicParameters`` order.
INERTIAL_NAMES = ("m", "mc_x", "mc_y", "mc_z", "Ixx", "Ixy", "Iyy", "Ixz", "Iyz", "Izz")
FRICTION_MODES = ("none", "viscous", "viscous+coulomb")

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}
_SNAP = 1e-15  # placement entries below this are round-off of exact zeros (e.g. cos(pi/2))


# --------------------------------------------------------------------------- joints
@dataclass(frozen=True)
class Joint:
    """One 1-DoF joint of a fixed-base tree, read from a ``pin.Model`` (read-only).

    index: Pinocchio joint id (1..n); its coordinate is q[index - 1].
    parent: Pinocchio id of the parent joint (0 = universe).
    kind: "revolute" or "prismatic"; axis: unit axis in the joint frame.
    rotation, translation: numeric joint placement (parent joint frame <- this joint frame at q = 0).
    body: name of the body moved by the joint (first BODY frame on it), used in theta names.
    """

    index: int
    name: str
    body: str
    parent: int
    kind: str
    axis: tuple[float, float, float]
    rotation: tuple[tuple[float, ...], ...]
    translation: tuple[float, ...]

    @property
    def aligned(self) -> str | None:
        """'X', 'Y' or 'Z' when the axis is a coordinate axis, else None."""
        for label, unit in _AXES.items():
            if self.axis == unit:
                return label
        return None


def _snap(values: np.ndarray) -> np.ndarray:
    out = np.array(values, dtype=float)
    out[np.abs(out) < _SNAP] = 0.0
    return out


def _joint_kind(jmodel) -> tuple[str, tuple[float, float, float]]:
    short = jmodel.shortname()
    if short in ("JointModelRX", "JointModelRY", "JointModelRZ"):
        return "revolute", _AXES[short[-1]]
    if short in ("JointModelPX", "JointModelPY", "JointModelPZ"):
        return "prismatic", _AXES[short[-1]]
    if short in ("JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned"):
        axis = np.asarray(jmodel.extract().axis, dtype=float)
        axis = _snap(axis / np.linalg.norm(axis))
        kind = "revolute" if "Revolute" in short else "prismatic"
        return kind, tuple(float(a) for a in axis)
    if short.startswith("JointModelRUB") or short == "JointModelRevoluteUnboundedUnaligned":
        raise DeclarationError(
            f"continuous joint ({short}) has nq=2 in Pinocchio; load the model with "
            "safegen.rigidbody.robots.load_urdf/load_robot (converts it to a revolute joint) "
            "or call robots.unbounded_to_revolute(model)"
        )
    raise DeclarationError(
        f"joint type {short} is not supported by the symbolic rigid-body layer "
        "(only fixed-base trees of revolute and prismatic joints); lock it or change the URDF"
    )


def _body_names(model: pin.Model) -> list[str]:
    """Per joint id, the name of the first BODY frame attached to it (else the joint name)."""
    names = [model.names[i] for i in range(model.njoints)]
    seen = set()
    for frame in model.frames:
        j = frame.parentJoint
        if frame.type == pin.FrameType.BODY and j not in seen and j > 0:
            names[j] = frame.name
            seen.add(j)
    return names


def model_joints(model: pin.Model) -> tuple[Joint, ...]:
    """The joints of ``model`` as :class:`Joint` records; raises for unsupported models."""
    kinds = [_joint_kind(model.joints[jid]) for jid in range(1, model.njoints)]  # raises on others
    if model.nq != model.nv or model.nv != model.njoints - 1:  # pragma: no cover - implied by kinds
        raise DeclarationError(f"model '{model.name}' must have nq = nv = njoints - 1")
    if len(model.mimicking_joints) > 0:
        raise DeclarationError(f"model '{model.name}' has mimic joints; build it with mimic=False")
    bodies = _body_names(model)
    joints = []
    for jid in range(1, model.njoints):
        kind, axis = kinds[jid - 1]
        placement = model.jointPlacements[jid]
        joints.append(
            Joint(
                index=jid,
                name=model.names[jid],
                body=bodies[jid],
                parent=int(model.parents[jid]),
                kind=kind,
                axis=axis,
                rotation=tuple(map(tuple, _snap(placement.rotation))),
                translation=tuple(_snap(placement.translation)),
            )
        )
    return tuple(joints)


def parameter_names(model: pin.Model, friction: str = "viscous") -> tuple[str, ...]:
    """Names of theta: ``<body>.m, <body>.mc_x, ..., <body>.Izz`` per joint, then ``fv1..fvn``
    (viscous) and ``fc1..fcn`` (Coulomb) as selected by ``friction``."""
    _check_friction(friction)
    joints = model_joints(model)
    names = [f"{j.body}.{p}" for j in joints for p in INERTIAL_NAMES]
    n = len(joints)
    if friction in ("viscous", "viscous+coulomb"):
        names += [f"fv{k}" for k in range(1, n + 1)]
    if friction == "viscous+coulomb":
        names += [f"fc{k}" for k in range(1, n + 1)]
    return tuple(names)


def true_parameters(
    model: pin.Model,
    friction: str = "viscous",
    viscous: np.ndarray | float | None = None,
    coulomb: np.ndarray | float | None = None,
) -> np.ndarray:
    """Numeric theta of ``model`` in the order of :func:`parameter_names`.

    Inertial part: ``model.inertias[i].toDynamicParameters()`` stacked over joints 1..n.
    Friction: ``viscous`` (default ``model.damping``) and ``coulomb`` (default the dry
    friction ``model.friction`` of the URDF ``<dynamics friction=...>``), scalars broadcast.
    """
    _check_friction(friction)
    n = model.nv
    parts = [np.asarray(model.inertias[i].toDynamicParameters(), dtype=float) for i in range(1, model.njoints)]
    if friction in ("viscous", "viscous+coulomb"):
        fv = model.damping if viscous is None else viscous
        parts.append(np.broadcast_to(np.asarray(fv, dtype=float), (n,)))
    if friction == "viscous+coulomb":
        fc = model.friction if coulomb is None else coulomb
        parts.append(np.broadcast_to(np.asarray(fc, dtype=float), (n,)))
    return np.concatenate(parts)


def _check_friction(friction: str) -> None:
    if friction not in FRICTION_MODES:
        raise DeclarationError(f"friction must be one of {FRICTION_MODES}, got '{friction}'")


# ------------------------------------------------------------------ spatial algebra
def _rotation(axis: str | None, unit: tuple[float, float, float], angle: ca.SX) -> ca.SX:
    """Rotation matrix about a unit axis (sparse for coordinate axes, Rodrigues otherwise)."""
    c, s = ca.cos(angle), ca.sin(angle)
    if axis == "X":
        return ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))
    if axis == "Y":
        return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))
    if axis == "Z":
        return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))
    k = ca.DM(_skew_np(np.array(unit)))
    return ca.SX.eye(3) + s * k + (1 - c) * (k @ k)


def _skew_np(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _skew(a: ca.SX) -> ca.SX:
    return ca.vertcat(
        ca.horzcat(0, -a[2], a[1]),
        ca.horzcat(a[2], 0, -a[0]),
        ca.horzcat(-a[1], a[0], 0),
    )


@dataclass(frozen=True)
class _Body:
    """Symbolic inertial parameters of one body: mass m, first moment h = m c, inertia I about O."""

    m: ca.SX
    h: ca.SX
    I: ca.SX

    @staticmethod
    def from_params(pi: ca.SX) -> "_Body":
        m, hx, hy, hz, ixx, ixy, iyy, ixz, iyz, izz = (pi[k] for k in range(10))
        inertia = ca.vertcat(ca.horzcat(ixx, ixy, ixz), ca.horzcat(ixy, iyy, iyz), ca.horzcat(ixz, iyz, izz))
        return _Body(m, ca.vertcat(hx, hy, hz), inertia)

    def apply(self, v: ca.SX, w: ca.SX) -> tuple[ca.SX, ca.SX]:
        """Spatial momentum of the motion (v, w): f = m v - h x w, n = I w + h x v."""
        return self.m * v - ca.cross(self.h, w), self.I @ w + ca.cross(self.h, v)

    def matrix(self) -> ca.SX:
        """6x6 spatial inertia [[m 1, -[h]x], [[h]x, I]] (linear-first ordering)."""
        hx = _skew(self.h)
        return ca.vertcat(ca.horzcat(self.m * ca.SX.eye(3), -hx), ca.horzcat(hx, self.I))

    def to_parent(self, R: ca.SX, p: ca.SX) -> "_Body":
        """Same body expressed in a frame where this frame is at (R, p) (parallel-axis theorem):
        h' = R h + m p,  I' = R I R^T - [R h][p] - [p][R h] - m [p]^2."""
        hr = R @ self.h
        P, H = _skew(p), _skew(hr)
        return _Body(self.m, hr + self.m * p, R @ self.I @ R.T - H @ P - P @ H - self.m * (P @ P))

    def __add__(self, other: "_Body") -> "_Body":
        return _Body(self.m + other.m, self.h + other.h, self.I + other.I)


def _act_inv_motion(R, p, v, w):
    """Motion (v, w) given in the parent frame -> child frame of the placement (R, p)."""
    return R.T @ (v - ca.cross(p, w)), R.T @ w


def _act_force(R, p, f, n):
    """Force (f, n) given in the child frame -> parent frame of the placement (R, p)."""
    rf = R @ f
    return rf, R @ n + ca.cross(p, rf)


def _cross_motion(v, w, v2, w2):
    """Spatial motion cross product (v, w) x (v2, w2)."""
    return ca.cross(w, v2) + ca.cross(v, w2), ca.cross(w, w2)


def _cross_force(v, w, f, n):
    """Spatial force cross product (v, w) x* (f, n)."""
    return ca.cross(w, f), ca.cross(w, n) + ca.cross(v, f)


def _motion_matrix_inv(R: ca.SX, p: ca.SX) -> ca.SX:
    """6x6 matrix of the parent->child motion transform: [[R^T, -R^T[p]], [0, R^T]]."""
    rt = R.T
    return ca.vertcat(ca.horzcat(rt, -rt @ _skew(p)), ca.horzcat(ca.SX.zeros(3, 3), rt))


def _crm(m: ca.SX) -> ca.SX:
    """6x6 motion cross-product matrix: crm(v) u = v x u, v = (v, w): [[w x, v x], [0, w x]]."""
    v, w = _skew(m[:3]), _skew(m[3:])
    return ca.vertcat(ca.horzcat(w, v), ca.horzcat(ca.SX.zeros(3, 3), w))


def _crf(m: ca.SX) -> ca.SX:
    """6x6 force cross-product matrix: crf(v) f = v x* f = -crm(v)^T f."""
    return -_crm(m).T


def _crf_bar(f: ca.SX) -> ca.SX:
    """Matrix of v -> v x* f for a fixed force f = (f, n): [[0, -[f]x], [-[f]x, -[n]x]]."""
    fl, fn = _skew(f[:3]), _skew(f[3:])
    return ca.vertcat(ca.horzcat(ca.SX.zeros(3, 3), -fl), ca.horzcat(-fl, -fn))


# --------------------------------------------------------------------- the tree
@dataclass(frozen=True)
class SymbolicTree:
    """Symbolic kinematics and dynamics of a fixed-base tree of revolute/prismatic joints.

    Built from a ``pin.Model`` (read, never modified) and an SX column ``q`` (n).  Methods
    take the remaining symbols (qd, qdd, tau) and the stacked body parameters
    ``pi`` (10 n, any SX expression -- e.g. a base-parameter reconstruction ``E theta_b``).
    Kinematic quantities depend on q only and are built once (cached).
    """

    joints: tuple[Joint, ...]
    q: ca.SX
    gravity_vector: tuple[float, float, float]
    frames: tuple[tuple[str, int, tuple[tuple[float, ...], ...], tuple[float, ...]], ...]

    @staticmethod
    def from_model(model: pin.Model, q: ca.SX | None = None) -> "SymbolicTree":
        joints = model_joints(model)
        q = ca.SX.sym("q", len(joints)) if q is None else q
        if q.shape != (len(joints), 1):
            raise DeclarationError(f"q must be {len(joints)}x1, got {q.shape}")
        frames = tuple(
            (f.name, int(f.parentJoint), tuple(map(tuple, _snap(f.placement.rotation))), tuple(_snap(f.placement.translation)))
            for f in model.frames
        )
        return SymbolicTree(joints, q, tuple(float(g) for g in model.gravity.linear), frames)

    @property
    def n(self) -> int:
        return len(self.joints)

    def _gravity(self, gravity: bool) -> ca.DM:
        return ca.DM(self.gravity_vector) if gravity else ca.DM.zeros(3)

    def _bodies(self, pi: ca.SX) -> list[_Body]:
        if pi.shape != (10 * self.n, 1):
            raise DeclarationError(f"body parameters must be {10 * self.n}x1, got {pi.shape}")
        return [_Body.from_params(pi[10 * k : 10 * k + 10]) for k in range(self.n)]

    def _motion_subspace(self, k: int) -> tuple[ca.DM, ca.DM]:
        """S_k = (0, a) for revolute, (a, 0) for prismatic, in joint coordinates."""
        a = ca.DM(self.joints[k].axis)
        zero = ca.DM.zeros(3)
        return (zero, a) if self.joints[k].kind == "revolute" else (a, zero)

    # ---------------------------------------------------------------- kinematics
    @cached_property
    def local(self) -> tuple[tuple[ca.SX, ca.SX], ...]:
        """liMi(q) = placement * X_J(q_i) per joint: (R, p) of joint i in its parent's frame."""
        out = []
        for k, j in enumerate(self.joints):
            R0, p0 = ca.DM(j.rotation), ca.DM(j.translation)
            if j.kind == "revolute":
                out.append((R0 @ _rotation(j.aligned, j.axis, self.q[k]), ca.SX(p0)))
            else:
                out.append((ca.SX(R0), p0 + R0 @ ca.DM(j.axis) * self.q[k]))
        return tuple(out)

    @cached_property
    def world(self) -> tuple[tuple[ca.SX, ca.SX], ...]:
        """oMi(q) per joint: (R, p) of joint frame i in the world frame."""
        out: list[tuple[ca.SX, ca.SX]] = []
        for k, j in enumerate(self.joints):
            R, p = self.local[k]
            if j.parent == 0:
                out.append((R, p))
            else:
                Rp, pp = out[j.parent - 1]
                out.append((Rp @ R, pp + Rp @ p))
        return tuple(out)

    @cached_property
    def world_subspace(self) -> tuple[tuple[ca.SX, ca.SX], ...]:
        """S_i in world coordinates at the world origin: revolute (p_i x w, w), w = R_i a;
        prismatic (R_i a, 0)."""
        out = []
        for k, j in enumerate(self.joints):
            R, p = self.world[k]
            axis = R @ ca.DM(j.axis)
            out.append((ca.cross(p, axis), axis) if j.kind == "revolute" else (axis, ca.SX.zeros(3)))
        return tuple(out)

    def support(self, k: int) -> list[int]:
        """0-based indices of the joints from the root to joint k (inclusive)."""
        chain = []
        while k >= 0:
            chain.append(k)
            k = self.joints[k].parent - 1
        return chain[::-1]

    def frame_index(self, frame: str | int) -> int:
        if isinstance(frame, int):
            if not 0 <= frame < len(self.frames):
                raise DeclarationError(f"frame index {frame} out of range 0..{len(self.frames) - 1}")
            return frame
        names = [f[0] for f in self.frames]
        if frame not in names:
            raise DeclarationError(f"unknown frame '{frame}'; frames: {names}")
        return names.index(frame)

    def frame_placement(self, frame: str | int) -> tuple[ca.SX, ca.SX]:
        """oMf(q) = oMj(q) * jMf: (rotation 3x3, position 3) of a frame in the world."""
        _, parent, rot, trans = self.frames[self.frame_index(frame)]
        R0, p0 = ca.DM(rot), ca.DM(trans)
        if parent == 0:
            return ca.SX(R0), ca.SX(p0)
        R, p = self.world[parent - 1]
        return R @ R0, p + R @ p0

    def frame_jacobian(self, frame: str | int) -> ca.SX:
        """6 x n Jacobian, LOCAL_WORLD_ALIGNED: [v; w] = J qd with v the velocity of the frame
        origin and w the angular velocity, both in world axes.  Column k (k in the support):
        revolute (w_k x (p_f - p_k), w_k), prismatic (R_k a_k, 0); other columns are zero."""
        _, parent, _, _ = self.frames[self.frame_index(frame)]
        _, pf = self.frame_placement(frame)
        J = ca.SX.zeros(6, self.n)
        if parent == 0:
            return J
        for k in self.support(parent - 1):
            R, p = self.world[k]
            axis = R @ ca.DM(self.joints[k].axis)
            if self.joints[k].kind == "revolute":
                J[:3, k] = ca.cross(axis, pf - p)
                J[3:, k] = axis
            else:
                J[:3, k] = axis
        return J

    # ------------------------------------------------------------------ dynamics
    def rnea(self, qd: ca.SX, qdd: ca.SX, pi: ca.SX, gravity: bool = True) -> ca.SX:
        """Recursive Newton-Euler (Featherstone Table 5.1), in joint coordinates:

        v_i = iX_l v_l + S_i qd_i,  a_i = iX_l a_l + S_i qdd_i + v_i x S_i qd_i  (a_0 = -g),
        f_i = I_i a_i + v_i x* I_i v_i,  tau_i = S_i^T f_i,  f_l += lX_i^* f_i.

        Returns tau = M qdd + C qd + G (no friction), same as ``pin.rnea``.
        """
        bodies = self._bodies(pi)
        g = self._gravity(gravity)
        vel: list[tuple] = []
        acc: list[tuple] = []
        forces: list[list] = []
        for k, j in enumerate(self.joints):
            R, p = self.local[k]
            if j.parent == 0:
                vp, wp, ap, alp = ca.SX.zeros(3), ca.SX.zeros(3), -g, ca.SX.zeros(3)
            else:
                (vp, wp), (ap, alp) = vel[j.parent - 1], acc[j.parent - 1]
            sv, sw = self._motion_subspace(k)
            v, w = _act_inv_motion(R, p, vp, wp)
            v, w = v + sv * qd[k], w + sw * qd[k]
            a, al = _act_inv_motion(R, p, ap, alp)
            cv, cw = _cross_motion(v, w, sv * qd[k], sw * qd[k])
            a, al = a + sv * qdd[k] + cv, al + sw * qdd[k] + cw
            vel.append((v, w))
            acc.append((a, al))
            f, n = bodies[k].apply(a, al)
            hv, hw = bodies[k].apply(v, w)
            bf, bn = _cross_force(v, w, hv, hw)
            forces.append([f + bf, n + bn])
        tau = [None] * self.n
        for k in reversed(range(self.n)):
            f, n = forces[k]
            sv, sw = self._motion_subspace(k)
            tau[k] = ca.dot(sv, f) + ca.dot(sw, n)
            parent = self.joints[k].parent
            if parent > 0:
                R, p = self.local[k]
                pf, pn = _act_force(R, p, f, n)
                forces[parent - 1][0] += pf
                forces[parent - 1][1] += pn
        return ca.vertcat(*tau)

    def _composite_world(self, pi: ca.SX) -> list[_Body]:
        """Composite inertias I^c_i = sum_{j in subtree(i)} oX_j^* I_j jX_o, world coordinates."""
        composite = [body.to_parent(*self.world[k]) for k, body in enumerate(self._bodies(pi))]
        for k in reversed(range(self.n)):
            parent = self.joints[k].parent
            if parent > 0:
                composite[parent - 1] = composite[parent - 1] + composite[k]
        return composite

    def crba(self, pi: ca.SX) -> ca.SX:
        """Joint-space inertia matrix by the composite-rigid-body algorithm (Featherstone Sec. 6.2)
        in world coordinates: F_j = I^c_j S_j,  M_ij = M_ji = S_i^T F_j for i in support(j)."""
        composite = self._composite_world(pi)
        M = ca.SX.zeros(self.n, self.n)
        for k in range(self.n):
            fv, fn = composite[k].apply(*self.world_subspace[k])
            for i in self.support(k):
                sv, sw = self.world_subspace[i]
                M[i, k] = ca.dot(sv, fv) + ca.dot(sw, fn)
                M[k, i] = M[i, k]
        return M

    def coriolis(self, qd: ca.SX, pi: ca.SX) -> ca.SX:
        """Christoffel-consistent Coriolis matrix by the O(n^2) recursion of S. Echeandia and
        P. M. Wensing, "Numerical methods to compute the Coriolis matrix and Christoffel
        symbols for rigid-body systems", J. Comput. Nonlinear Dyn. 16(9), 2021 (Alg. 1;
        the algorithm behind ``pin.computeCoriolisMatrix``), in world coordinates:

            C = sum_k J_k^T (I_k Jdot_k + B_k J_k),
            B_k = 1/2 (v_k x* I_k - I_k v_k x + (I_k v_k) xbar*),   (f xbar*) v := v x* f,

        with world velocities v_k = v_parent + S_k qd_k and Sdot_k = v_k x S_k.  Grouping by the
        deeper joint d of each pair (a ancestor of d), with composites I^C_d, B^C_d:
            C_ad = S_a^T (I^C_d Sdot_d + B^C_d S_d),   C_da = Sdot_a^T I^C_d S_d + S_a^T B^C_d^T S_d.
        Equal to :func:`christoffel_coriolis` (C_kj = sum_i Gamma_kji qd_i) of the CRBA mass
        matrix, with a far smaller expression (tests compare both with Pinocchio)."""
        n = self.n
        S = [ca.vertcat(*sub) for sub in self.world_subspace]
        vel: list[ca.SX] = []
        for k, j in enumerate(self.joints):
            base = ca.SX.zeros(6) if j.parent == 0 else vel[j.parent - 1]
            vel.append(base + S[k] * qd[k])
        Sdot = [_crm(vel[k]) @ S[k] for k in range(n)]
        IC, BC = [], []
        for k, body in enumerate(self._bodies(pi)):
            I = body.to_parent(*self.world[k]).matrix()
            Iv = I @ vel[k]
            IC.append(I)
            BC.append(0.5 * (_crf(vel[k]) @ I - I @ _crm(vel[k]) + _crf_bar(Iv)))
        for k in reversed(range(n)):
            parent = self.joints[k].parent
            if parent > 0:
                IC[parent - 1] = IC[parent - 1] + IC[k]
                BC[parent - 1] = BC[parent - 1] + BC[k]
        C = ca.SX.zeros(n, n)
        for d in range(n):
            f1 = IC[d] @ Sdot[d] + BC[d] @ S[d]
            f2 = IC[d] @ S[d]
            f3 = BC[d].T @ S[d]
            for a in self.support(d):
                C[a, d] = ca.dot(S[a], f1)
                if a != d:
                    C[d, a] = ca.dot(Sdot[a], f2) + ca.dot(S[a], f3)
        return C

    def gravity_torque(self, pi: ca.SX, gravity: bool = True) -> ca.SX:
        """G(q) = -S_i^T sum_{j in subtree(i)} (m_j g, h_j x g), h_j the world first moment
        (equal to ``pin.computeGeneralizedGravity``)."""
        g = self._gravity(gravity)
        if not gravity or float(ca.norm_2(g)) == 0.0:
            return ca.SX.zeros(self.n)
        composite = self._composite_world(pi)
        out = []
        for k in range(self.n):
            sv, sw = self.world_subspace[k]
            out.append(-(ca.dot(sv, composite[k].m * g) + ca.dot(sw, ca.cross(composite[k].h, g))))
        return ca.vertcat(*out)

    def aba(self, qd: ca.SX, tau: ca.SX, pi: ca.SX, gravity: bool = True) -> ca.SX:
        """Forward dynamics qdd = FD(q, qd, tau) by the articulated-body algorithm
        (Featherstone Table 7.1), joint coordinates, 6x6 articulated inertias:

        pass 1: v_i, c_i = v_i x S_i qd_i, I^A_i = I_i, p^A_i = v_i x* I_i v_i;
        pass 2 (leaves to root): U_i = I^A_i S_i, D_i = S_i^T U_i, u_i = tau_i - S_i^T p^A_i,
            I^a = I^A_i - U_i U_i^T / D_i, p^a = p^A_i + I^a c_i + U_i u_i / D_i,
            I^A_l += lX_i^* I^a iX_l, p^A_l += lX_i^* p^a;
        pass 3: a'_i = iX_l a_l + c_i (a_0 = -g), qdd_i = (u_i - U_i^T a'_i) / D_i,
            a_i = a'_i + S_i qdd_i.
        """
        bodies = self._bodies(pi)
        g = self._gravity(gravity)
        n = self.n
        S, X, c, IA, pA, vel = [], [], [], [], [], []
        for k, j in enumerate(self.joints):
            R, p = self.local[k]
            sv, sw = self._motion_subspace(k)
            S.append(ca.vertcat(sv, sw))
            X.append(_motion_matrix_inv(R, p))
            if j.parent == 0:
                v, w = sv * qd[k], sw * qd[k]
            else:
                vp, wp = vel[j.parent - 1]
                v, w = _act_inv_motion(R, p, vp, wp)
                v, w = v + sv * qd[k], w + sw * qd[k]
            vel.append((v, w))
            cv, cw = _cross_motion(v, w, sv * qd[k], sw * qd[k])
            c.append(ca.vertcat(cv, cw))
            IA.append(bodies[k].matrix())
            hv, hw = bodies[k].apply(v, w)
            pA.append(ca.vertcat(*_cross_force(v, w, hv, hw)))
        U, D, u = [None] * n, [None] * n, [None] * n
        for k in reversed(range(n)):
            U[k] = IA[k] @ S[k]
            D[k] = ca.dot(S[k], U[k])
            u[k] = tau[k] - ca.dot(S[k], pA[k])
            parent = self.joints[k].parent
            if parent > 0:
                Ia = IA[k] - (U[k] @ U[k].T) / D[k]
                pa = pA[k] + Ia @ c[k] + U[k] * (u[k] / D[k])
                IA[parent - 1] = IA[parent - 1] + X[k].T @ Ia @ X[k]
                pA[parent - 1] = pA[parent - 1] + X[k].T @ pa
        acc: list[ca.SX] = [None] * n
        qdd = [None] * n
        a0 = ca.vertcat(-g, ca.DM.zeros(3))
        for k, j in enumerate(self.joints):
            ap = a0 if j.parent == 0 else acc[j.parent - 1]
            a = X[k] @ ap + c[k]
            qdd[k] = (u[k] - ca.dot(U[k], a)) / D[k]
            acc[k] = a + S[k] * qdd[k]
        return ca.vertcat(*qdd)


# ------------------------------------------------------------------ Coriolis, friction
def mdot(M: ca.SX, q: ca.SX, qd: ca.SX) -> ca.SX:
    """dM/dt = sum_i dM/dq_i qd_i (forward directional derivative)."""
    n = q.shape[0]
    return ca.reshape(ca.jtimes(ca.vec(M), q, qd), n, n)


def christoffel_coriolis(M: ca.SX, q: ca.SX, qd: ca.SX) -> ca.SX:
    """Coriolis/centrifugal matrix in Christoffel form,

        C_kj = sum_i 1/2 (dM_kj/dq_i + dM_ki/dq_j - dM_ij/dq_k) qd_i  =  1/2 (Mdot + A - A^T),
        A = d(M qd)/dq,

    so that Mdot - 2C = A^T - A is skew-symmetric (Property 2 of Ch. 2; equal to
    ``pin.computeCoriolisMatrix``)."""
    A = ca.jacobian(M @ qd, q)
    return 0.5 * (mdot(M, q, qd) + A - A.T)


def friction_torque(qd: ca.SX, theta_friction: ca.SX, friction: str, coulomb_smoothing: float | None = None) -> ca.SX:
    """F(qd) = diag(fv) qd  [+ diag(fc) sign(qd)].

    Caveat on Coulomb friction: sign(qd) is discontinuous at qd = 0 (the closed loop is no
    longer locally Lipschitz there, CasADi's derivative of sign is 0, and an integrator may
    chatter near rest).  ``coulomb_smoothing = eps`` replaces sign(qd) by tanh(qd / eps).
    """
    _check_friction(friction)
    n = qd.shape[0]
    if friction == "none":
        return ca.SX.zeros(n)
    out = theta_friction[:n] * qd
    if friction == "viscous+coulomb":
        sgn = ca.sign(qd) if coulomb_smoothing is None else ca.tanh(qd / coulomb_smoothing)
        out = out + theta_friction[n : 2 * n] * sgn
    return out


# ------------------------------------------------------------------ the manipulator model
def manipulator_from_pinocchio(
    model: pin.Model,
    name: str | None = None,
    friction: str = "viscous",
    gravity: bool = True,
    forward_dynamics: str = "aba",
    coulomb_smoothing: float | None = None,
    theta_map: tuple[ca.SX, ca.SX, tuple[str, ...]] | None = None,
    fd_theta: ca.SX | None = None,
) -> ManipulatorModel:
    """Symbolic (2.1) model M qdd + C qd + G + F = tau of a Pinocchio model, linear in theta.

    theta = [pi_1 .. pi_n (10 each, Pinocchio order), fv_1..fv_n, fc_1..fc_n] with names
    from :func:`parameter_names`; M by CRBA, C Christoffel, G from ``model.gravity``
    (zero when ``gravity=False``), friction per :func:`friction_torque`.  C is built by
    :meth:`SymbolicTree.coriolis` (Echeandia-Wensing recursion, equal to the Christoffel C).

    forward_dynamics: "aba" (symbolic ABA, default), "solve" (``solve(M, ...)`` left to
    :class:`ManipulatorModel`).
    theta_map: hook for base parameters: (theta symbol, full-theta expression linear in it,
    names) -- M, C, G, F are built with theta_full = expression.
    fd_theta: full-theta expression used by the ABA instead (any expression with the same
    M, C, G, F; base parameters pass a physically consistent one so the ABA pivots stay
    those of a real robot).
    """
    if forward_dynamics not in ("aba", "solve"):
        raise DeclarationError(f"forward_dynamics must be 'aba' or 'solve', got '{forward_dynamics}'")
    tree = SymbolicTree.from_model(model)
    n = tree.n
    q = tree.q
    qd = ca.SX.sym("qd", n)
    full_names = parameter_names(model, friction)
    if theta_map is None:
        theta = ca.SX.sym("theta", len(full_names))
        theta_full, names = theta, full_names
    else:
        theta, theta_full, names = theta_map
        if theta_full.shape != (len(full_names), 1):
            raise DeclarationError(f"theta_map must give {len(full_names)} full parameters, got {theta_full.shape}")
    pi, theta_f = theta_full[: 10 * n], theta_full[10 * n :]
    M = tree.crba(pi)
    C = tree.coriolis(qd, pi)  # == christoffel_coriolis(M, q, qd), 3-4x smaller expression
    G = tree.gravity_torque(pi, gravity)
    F = friction_torque(qd, theta_f, friction, coulomb_smoothing)
    qdd = tau = None
    if forward_dynamics == "aba":
        tau = ca.SX.sym("tau", n)
        fd_full = theta_full if fd_theta is None else fd_theta
        F_fd = F if fd_theta is None else friction_torque(qd, fd_full[10 * n :], friction, coulomb_smoothing)
        qdd = tree.aba(qd, tau - F_fd, fd_full[: 10 * n], gravity)
    return ManipulatorModel(
        name=name or model.name,
        q=q,
        qd=qd,
        theta=theta,
        M=M,
        C=C,
        G=G,
        friction=F,
        theta_names=tuple(names),
        qdd=qdd,
        tau=tau,
        christoffel=True,
        rnea=lambda v, a, with_gravity: tree.rnea(v, a, pi, gravity and with_gravity),
    )


def joint_torque_regressor(model: pin.Model) -> ca.Function:
    """Function (q, qd, qdd) -> Y (n x 10n) with Y pi = rnea(q, qd, qdd), columns in the order of
    ``pin.computeJointTorqueRegressor`` (the Jacobian of the symbolic RNEA w.r.t. pi)."""
    tree = SymbolicTree.from_model(model)
    n = tree.n
    qd, qdd, pi = ca.SX.sym("qd", n), ca.SX.sym("qdd", n), ca.SX.sym("pi", 10 * n)
    Y = ca.densify(ca.jacobian(tree.rnea(qd, qdd, pi), pi))
    return ca.Function("Y", [tree.q, qd, qdd], [Y], ["q", "qd", "qdd"], ["Y"])
