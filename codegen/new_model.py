"""``safegen new``: a readable declaration of a method on the user's own robot, from its URDF.

:func:`write_declaration` checks the URDF (:mod:`safegen.rigidbody.urdf_check`), loads it through
Pinocchio, chooses a persistently exciting reference inside the joint limits, and renders
``templates/new/<method>.py.j2`` into ``OUT/<name>.py``: a file the user edits, with a comment on every
choice.  The file is written only after it has been imported and its model built and validated, so a
URDF or a choice the method cannot use leaves nothing behind.  ``safegen --models OUT ...`` (or
``SAFEGEN_MODELS``) finds it.
"""
from __future__ import annotations

import dataclasses
import importlib.util
import math
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from . import __version__, export
from .errors import DeclarationError, ParameterError

#: methods `safegen new` writes, with what they are
METHODS = {
    "cl_blf": "chapter 2: concurrent learning with torque filtering + asymmetric BLF backstepping (joint space)",
    "iss_blf": "chapter 3: ISS-PS-BLF on the time-delay incremental system, a task-space circle (needs --ee)",
    "iadp_track": "chapter 7: decoupled incremental tracking with parallel critics (joint space)",
}
#: methods that take a URDF but `safegen new` does not write yet
NOT_YET: dict[str, str] = {}
#: the circle radius of iss_blf [m]
ISS_RADIUS = 0.05
#: largest reference amplitude [rad]
AMP_MAX = 0.5
#: the performance bound ka = kb and the safety margin of the chapter-2 recipe [rad] (blf_cl_robots)
PERFORMANCE_BOUND, SAFETY_MARGIN = 0.1, 0.05
#: a joint's range must leave at least this amplitude [rad] after the bounds
AMP_MIN = 0.05
#: the range declared for a continuous joint (it has no limits) [rad]
CONTINUOUS_RANGE = math.pi
#: reference frequency of the first joint and the step between joints [rad/s]
OMEGA_FIRST, OMEGA_STEP = 0.5, 0.1


@dataclass(frozen=True)
class Choices:
    """What the declaration file states: the reference and the limits, per controlled joint."""

    joints: tuple[str, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    unlimited: tuple[str, ...]
    q_mid: tuple[float, ...]
    amp: tuple[float, ...]
    omega: tuple[float, ...]


def default_name(urdf: str, method: str) -> str:
    stem = Path(urdf).stem if urdf.endswith(".urdf") else urdf
    base = re.sub(r"[^a-z0-9_]", "_", stem.lower()).strip("_") or "robot"
    if not base[0].isalpha():
        base = "robot_" + base
    return f"{method}_{base}"


def resolve_urdf(urdf: str) -> tuple[str, Path]:
    """(what the file names, the URDF path): an example-robot-data robot by name, else a file path."""
    from .rigidbody import robots

    known = robots.available_robots()
    if urdf in known and not Path(urdf).exists():
        return urdf, Path(known[urdf])
    path = Path(urdf).expanduser()
    if not path.is_file():
        raise ParameterError(f"--urdf {urdf}: no such file, and no robot of that name "
                             f"(example-robot-data: {', '.join(sorted(known))})")
    return str(path.resolve()), path.resolve()


def reference_choices(robot) -> Choices:
    """Limits (a continuous joint: +-CONTINUOUS_RANGE), the middle of each range, amplitudes that keep
    reference +- bounds inside the limits, distinct frequencies."""
    from .rigidbody import robots

    names = tuple(robot.names[1:])
    finite = np.isfinite(robot.lowerPositionLimit) & np.isfinite(robot.upperPositionLimit)
    unlimited = tuple(n for n, f in zip(names, finite) if not f)
    lo, hi = robots.sampling_limits(robot, CONTINUOUS_RANGE)
    mid = 0.5 * (lo + hi)
    room = 0.5 * (hi - lo) - PERFORMANCE_BOUND - SAFETY_MARGIN
    amp = np.minimum(AMP_MAX, 0.8 * room)
    small = [n for n, a in zip(names, amp) if a < AMP_MIN]
    if small:
        raise DeclarationError(f"joint(s) {small}: the range leaves less than {AMP_MIN} rad of reference amplitude "
                               f"after the performance bound ({PERFORMANCE_BOUND} rad) and the safety margin "
                               f"({SAFETY_MARGIN} rad) on each side; lock them (--lock) or widen their limits")
    omega = OMEGA_FIRST + OMEGA_STEP * np.arange(len(names))
    r = lambda v: tuple(round(float(x), 6) for x in v)   # noqa: E731 (readable numbers in the file)
    return Choices(names, r(lo), r(hi), unlimited, r(mid), r(np.floor(amp * 1000) / 1000), r(omega))


def last_moving_body(robot) -> str:
    """The body the last controlled joint moves (where an unmodelled payload would hang)."""
    last = robot.njoints - 1
    bodies = [f.name for f in robot.frames if f.parentJoint == last and f.type.name == "BODY"]
    return bodies[0] if bodies else robot.names[last]


def render(method: str, name: str, urdf_text: str, robot_label: str, lock: dict, choices: Choices,
           control_period: float, duration: float, file_name: str, ee: str | None = None,
           ee_link: str | None = None, friction: str = "viscous") -> str:
    from safegen.models.blf_cl_robots import COULOMB_SMOOTHING

    env = export.environment()
    return env.get_template(f"new/{method}.py.j2").render(
        name=name, urdf=urdf_text, robot_label=robot_label, lock=lock, joints=list(choices.joints), ee=ee,
        ee_link=ee_link,
        radius=repr(ISS_RADIUS),
        lower=list(choices.lower), upper=list(choices.upper), unlimited=list(choices.unlimited),
        q_mid=list(choices.q_mid), amp=list(choices.amp), omega=list(choices.omega), amp_max=AMP_MAX,
        control_period=repr(float(control_period)), rate_hz=f"{1.0 / control_period:g}",
        duration=repr(float(duration)), version=__version__, file_name=file_name, friction=friction,
        coulomb_smoothing=repr(COULOMB_SMOOTHING))


def _build_from(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(f"safegen_new_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    model = module.MODELS[name]()
    model.resolve({})
    return model


def write_declaration(method: str, urdf: str, *, name: str | None = None, ee: str | None = None,
                      lock: Sequence[str] = (), out: Path = Path("models"), rate: float = 1000.0,
                      duration: float = 60.0, force: bool = False, friction: str = "viscous") -> tuple[Path, object]:
    """Check, choose, render, build and validate; then write ``out/<name>.py``.  Returns (path, model)."""
    import pinocchio as pin

    from . import models as catalogue
    from .rigidbody import robots, urdf_check

    if method in NOT_YET:
        raise ParameterError(f"safegen new {method} ({NOT_YET[method]}) is not available yet; methods: "
                             f"{', '.join(METHODS)}")
    if method not in METHODS:
        raise ParameterError(f"unknown method {method!r}; methods: {', '.join(METHODS)}")
    if not (rate > 0 and math.isfinite(rate)) or not (duration > 0 and math.isfinite(duration)):
        raise ParameterError("--rate and --duration must be positive numbers")
    from safegen.models.blf_cl_robots import FRICTION_MODELS

    if friction not in FRICTION_MODELS:
        raise ParameterError(f"--friction {friction}: expected one of {', '.join(FRICTION_MODELS)}")
    if friction != "viscous" and method != "cl_blf":
        raise ParameterError(f"--friction {friction}: only cl_blf learns its friction (a regressor column per "
                             f"coefficient); {method} takes its plant's friction from the URDF as it is")
    urdf_text, path = resolve_urdf(urdf)
    name = name or default_name(urdf, method)
    if not (name.isidentifier() and name.lower() == name):
        raise ParameterError(f"--name {name!r}: a model name is a lower-case C identifier")
    if name in catalogue.CATALOGUE:
        raise ParameterError(f"--name {name}: a catalogue model has that name; choose another")
    target = Path(out) / f"{name}.py"
    if target.exists() and not force:
        raise ParameterError(f"{target} exists; choose another --name or --out, or --force to replace it")
    urdf_check.check_urdf(path, lock=lock)
    robot = robots.load_robot(str(path), lock=list(lock))
    urdf_check.check_mass_matrix(robot, path.name)
    if method == "iss_blf" and ee is None:
        frames = [f.name for f in robot.frames if f.type == pin.FrameType.BODY]
        raise ParameterError(f"safegen new iss_blf tracks a point of the robot: give --ee FRAME (bodies of "
                             f"{path.name}: {', '.join(frames)})")
    if ee is not None and not robot.existFrame(ee):
        frames = [f.name for f in robot.frames if f.type == pin.FrameType.BODY]
        raise ParameterError(f"--ee {ee}: {path.name} has no such frame; bodies: {', '.join(frames)}")
    full = robots.load_robot(str(path))
    lock_values = {j: float(robots.lock_value(full, full.getJointId(j))[0]) for j in lock}
    choices = reference_choices(robot)
    text = render(method, name, urdf_text, urdf if urdf_text == urdf else path.name, lock_values, choices,
                  1.0 / rate, duration, str(target), ee=ee, ee_link=ee or last_moving_body(robot), friction=friction)
    Path(out).mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{name}-", suffix=".py", dir=out)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        try:
            model = _build_from(Path(tmp), name)
        except Exception as exc:
            raise DeclarationError(f"the declaration written for {path.name} does not build: "
                                   f"{type(exc).__name__}: {exc}") from exc
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    # the model was built from the temporary file: its notes name the file it now is
    return target, dataclasses.replace(model, notes=model.notes.replace(tmp, str(target)))
