"""Loading rigid-body models: URDF files and the example-robot-data robots, as Pinocchio models.

Pinocchio is the parser and the numerical ground truth of the rigid-body layer; the
symbolic CasADi side (:mod:`safegen.rigidbody.symbolic`) reads the returned ``pin.Model``.

* Fixed joints are merged by Pinocchio (their bodies' inertias are added to the parent
  joint's inertia; their links remain as frames).
* Revolute and prismatic joints (axis-aligned or not) map to one coordinate each.
* Continuous (unbounded revolute) joints are parsed by Pinocchio as ``JointModelRUB*`` with
  nq = 2 (cos, sin) and nv = 1.  The symbolic layer needs nq = nv, so
  :func:`unbounded_to_revolute` rebuilds the model with ordinary revolute joints of
  unbounded range (limits -inf, inf) -- same kinematics and inertias, q is the angle.
* Joints can be locked at a configuration (``pin.buildReducedModel``): ``lock`` takes
  joint names (locked at 0, or at the middle of a proper limit interval that excludes 0)
  or a mapping name -> value.

The returned models are fresh objects; nothing in this package mutates a ``pin.Model``.
"""
from __future__ import annotations

import importlib.metadata
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..errors import DeclarationError

#: Names accepted by :func:`load_robot`, as paths below example-robot-data's ``robots`` folder.
#: Fixed-base robots that the rigid-body layer supports (revolute/prismatic/continuous joints).
ROBOTS: dict[str, str] = {
    "ur3": "ur_description/urdf/ur3_robot.urdf",
    "ur5": "ur_description/urdf/ur5_robot.urdf",
    "ur10": "ur_description/urdf/ur10_robot.urdf",
    "ur5_limited": "ur_description/urdf/ur5_joint_limited_robot.urdf",
    "panda": "panda_description/urdf/panda.urdf",
    "double_pendulum": "double_pendulum_description/urdf/double_pendulum.urdf",
    "double_pendulum_simple": "double_pendulum_description/urdf/double_pendulum_simple.urdf",
    "double_pendulum_continuous": "double_pendulum_description/urdf/double_pendulum_continuous.urdf",
    "asr_twodof": "asr_twodof_description/urdf/TwoDofs.urdf",
    "kinova": "kinova_description/robots/kinova.urdf",
    "xarm7": "xarm_description/urdf/xarm7.urdf",
    "z1": "z1_description/urdf/z1.urdf",
    "so100": "so_arm_description/urdf/so100.urdf",
    "so101": "so_arm_description/urdf/so101.urdf",
    "finger_edu": "finger_edu_description/robots/finger_edu.urdf",
    "talos_left_arm": "talos_data/robots/talos_left_arm.urdf",
    "hector": "hector_description/robots/quadrotor_base.urdf",
}

#: URDFs shipped with safegen (``models/urdf/<name>.urdf``), loadable by name.
PROJECT_URDF_DIR = Path(__file__).resolve().parent.parent.parent / "models" / "urdf"

_UNBOUNDED = {
    "JointModelRUBX": pin.JointModelRX,
    "JointModelRUBY": pin.JointModelRY,
    "JointModelRUBZ": pin.JointModelRZ,
}


def example_robot_data_dir() -> Path:
    """The ``robots`` folder of the installed example-robot-data wheel (data-only since 6.0)."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as exc:  # pragma: no cover - dependency
        raise DeclarationError(
            "example-robot-data is not installed; `pip install example-robot-data` "
            "or pass the path of a URDF file instead of a robot name"
        ) from exc
    path = Path(dist.locate_file("cmeel.prefix/share/example-robot-data/robots"))
    if not path.is_dir():  # pragma: no cover - depends on the wheel layout
        raise DeclarationError(f"example-robot-data has no robots folder at {path}")
    return path


def available_robots() -> dict[str, Path]:
    """Robot names accepted by :func:`load_robot` -> URDF path (project URDFs first)."""
    found: dict[str, Path] = {}
    if PROJECT_URDF_DIR.is_dir():
        for urdf in sorted(PROJECT_URDF_DIR.glob("*.urdf")):
            found[urdf.stem] = urdf
    base = example_robot_data_dir()
    for name, rel in ROBOTS.items():
        if (base / rel).is_file():
            found.setdefault(name, base / rel)
    return found


def load_robot(
    name: str | Path,
    *,
    lock: Sequence[str] | Mapping[str, float] = (),
    unbounded: str = "convert",
) -> pin.Model:
    """Load a robot by name (see :func:`available_robots`) or by URDF path.

    ``load_robot("ur5")``, ``load_robot("panda", lock=["panda_finger_joint1",
    "panda_finger_joint2"])``, ``load_robot("lsr_3dof")`` (``models/urdf/lsr_3dof.urdf``),
    ``load_robot("path/to/arm.urdf")``.  See :func:`load_urdf` for ``lock`` and ``unbounded``.
    """
    return load_urdf(urdf_path(name), lock=lock, unbounded=unbounded)


def urdf_path(name: str | Path) -> Path:
    """The URDF file of a robot name (see :func:`available_robots`) or a path, as :func:`load_robot` reads it."""
    text = str(name)
    if text.endswith(".urdf") or "/" in text or Path(text).is_file():
        return Path(text)
    robots = available_robots()
    if text not in robots:
        raise DeclarationError(
            f"unknown robot '{text}'; available: {', '.join(sorted(robots))} "
            "(or pass the path of a .urdf file)"
        )
    return Path(robots[text])


def load_urdf(
    path: str | Path,
    *,
    lock: Sequence[str] | Mapping[str, float] = (),
    unbounded: str = "convert",
) -> pin.Model:
    """Parse a URDF with ``pin.buildModelFromUrdf`` (fixed base), then lock joints and
    convert continuous joints.

    lock: joint names to lock (each at 0, or at the middle of its limits when 0 is outside
        them), or a mapping joint name -> locked position.  Locked joints become fixed
        joints of a reduced model (``pin.buildReducedModel``) whose bodies merge into the
        parent's inertia.
    unbounded: "convert" (default) rebuilds continuous joints (nq = 2) as revolute joints
        with unbounded limits (:func:`unbounded_to_revolute`); "reject" raises.
    """
    path = Path(path)
    if not path.is_file():
        raise DeclarationError(f"URDF file not found: {path}; check the path (or use a robot name)")
    if unbounded not in ("convert", "reject"):
        raise DeclarationError(f"unbounded must be 'convert' or 'reject', got '{unbounded}'")
    try:
        model = pin.buildModelFromUrdf(str(path))
    except (RuntimeError, ValueError) as exc:
        raise DeclarationError(f"Pinocchio could not parse {path}: {exc}") from exc
    if lock:
        model = lock_joints(model, lock)
    if any(j.shortname() in _UNBOUNDED for j in model.joints):
        if unbounded == "reject":
            names = [model.names[i] for i, j in enumerate(model.joints) if j.shortname() in _UNBOUNDED]
            raise DeclarationError(
                f"{path.name}: continuous joints {names} have nq=2 in Pinocchio; "
                "load with unbounded='convert' or lock them"
            )
        model = unbounded_to_revolute(model)
    return model


def lock_value(model: pin.Model, jid: int) -> np.ndarray:
    """Default locked configuration of joint ``jid``: 0, or mid-limits when 0 is outside."""
    joint = model.joints[jid]
    lo = model.lowerPositionLimit[joint.idx_q : joint.idx_q + joint.nq]
    hi = model.upperPositionLimit[joint.idx_q : joint.idx_q + joint.nq]
    neutral = pin.neutral(model)[joint.idx_q : joint.idx_q + joint.nq]
    if joint.nq == 1 and np.all(np.isfinite([lo, hi])) and lo[0] < hi[0] and not lo[0] <= 0.0 <= hi[0]:
        return 0.5 * (lo + hi)
    return neutral


def lock_joints(model: pin.Model, lock: Sequence[str] | Mapping[str, float]) -> pin.Model:
    """Reduced model with the joints named in ``lock`` fixed (``pin.buildReducedModel``)."""
    values = dict(lock) if isinstance(lock, Mapping) else {name: None for name in lock}
    unknown = [n for n in values if not model.existJointName(n)]
    if unknown:
        joints = [model.names[i] for i in range(1, model.njoints)]
        raise DeclarationError(f"cannot lock unknown joints {unknown}; joints of '{model.name}': {joints}")
    q_ref = pin.neutral(model)
    ids = []
    for name, value in values.items():
        jid = model.getJointId(name)
        joint = model.joints[jid]
        if value is None:
            q_ref[joint.idx_q : joint.idx_q + joint.nq] = lock_value(model, jid)
        elif joint.shortname() in _UNBOUNDED:
            q_ref[joint.idx_q : joint.idx_q + 2] = [np.cos(value), np.sin(value)]
        elif joint.nq == 1:
            q_ref[joint.idx_q] = float(value)
        else:
            raise DeclarationError(f"joint '{name}' has nq={joint.nq}; lock it by name without a value")
        ids.append(jid)
    return pin.buildReducedModel(model, sorted(ids), q_ref)


def unbounded_to_revolute(model: pin.Model) -> pin.Model:
    """Copy of ``model`` with every continuous joint (RUBX/RUBY/RUBZ, nq = 2) replaced by a
    revolute joint about the same axis (nq = 1, limits -inf..inf).

    Joint placements, inertias, frames, limits of the other joints, damping, friction,
    armature and gravity are copied; joint and frame indices are unchanged.  For an
    unbounded joint the angle is q = atan2(sin, cos) of Pinocchio's (cos, sin) pair.
    """
    new = pin.Model()
    new.name = model.name
    new.gravity = pin.Motion(model.gravity)
    for jid in range(1, model.njoints):
        joint = model.joints[jid]
        kind = joint.shortname()
        if kind in _UNBOUNDED:
            jmodel = _UNBOUNDED[kind]()
            qlo, qhi = np.array([-np.inf]), np.array([np.inf])
        else:
            jmodel = joint
            sl = slice(joint.idx_q, joint.idx_q + joint.nq)
            qlo, qhi = model.lowerPositionLimit[sl].copy(), model.upperPositionLimit[sl].copy()
        sv = slice(joint.idx_v, joint.idx_v + joint.nv)
        new_id = new.addJoint(
            model.parents[jid],
            jmodel,
            model.jointPlacements[jid],
            model.names[jid],
            model.lowerEffortLimit[sv].copy(),
            model.upperEffortLimit[sv].copy(),
            model.lowerVelocityLimit[sv].copy(),
            model.upperVelocityLimit[sv].copy(),
            qlo,
            qhi,
            model.lowerDryFrictionLimit[sv].copy(),
            model.upperDryFrictionLimit[sv].copy(),
            model.damping[sv].copy(),
        )
        assert new_id == jid
        new.appendBodyToJoint(jid, model.inertias[jid], pin.SE3.Identity())
    for fid in range(1, model.nframes):
        new.addFrame(pin.Frame(model.frames[fid]), False)
    new.armature = model.armature.copy()
    new.rotorInertia = model.rotorInertia.copy()
    new.rotorGearRatio = model.rotorGearRatio.copy()
    return new


def sampling_limits(model: pin.Model, default: float = np.pi) -> tuple[np.ndarray, np.ndarray]:
    """Per-coordinate sampling interval for random configurations.

    The joint limits when they are a proper finite interval (lower < upper), else
    [-default, default] -- some URDFs declare [0, 0] or no limits (continuous joints).
    """
    lo = np.array(model.lowerPositionLimit, dtype=float)
    hi = np.array(model.upperPositionLimit, dtype=float)
    proper = np.isfinite(lo) & np.isfinite(hi) & (lo < hi)
    return np.where(proper, lo, -default), np.where(proper, hi, default)


def mass_matrix(model: pin.Model, data: pin.Data, q: np.ndarray) -> np.ndarray:
    """The joint-space mass matrix M(q) by ``pin.crba``, symmetric (CRBA fills the upper triangle)."""
    M = pin.crba(model, data, q)
    return np.triu(M) + np.triu(M, 1).T


def random_configuration(model: pin.Model, rng: np.random.Generator, size: int | None = None) -> np.ndarray:
    """Uniform random q within :func:`sampling_limits` (shape (nq,) or (size, nq))."""
    lo, hi = sampling_limits(model)
    shape = (model.nq,) if size is None else (size, model.nq)
    return lo + (hi - lo) * rng.random(shape)


def rigid_body(name: str | Path) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, centre of mass, 3x3 rotational inertia about the COM) of a single-body robot
    (e.g. ``rigid_body("hector")``, the quadrotor of example-robot-data), parsed with a free-flyer
    root joint so that the base link's inertia is the robot's."""
    text = str(name)
    robots = available_robots()
    path = Path(text) if (text.endswith(".urdf") or "/" in text) else robots.get(text)
    if path is None or not Path(path).is_file():
        raise DeclarationError(f"unknown robot '{text}'; available: {', '.join(sorted(robots))}")
    model = pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())
    if model.njoints != 2:
        raise DeclarationError(f"{text}: not a single rigid body ({model.njoints - 1} joints)")
    Y = model.inertias[1]
    return float(Y.mass), np.array(Y.lever, float), np.array(Y.inertia, float)
