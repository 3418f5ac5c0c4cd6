"""A serial robot arm as a MuJoCo model built from its URDF: a plant the controller was not derived from.

The declaration's plant (``spec.Plant``) and this one describe the same robot independently: the
generated plant is CasADi dynamics from the rigid-body layer (Pinocchio), this one is MuJoCo's own
recursive dynamics of the URDF.  Without mismatch the two agree to rounding (``safegen check MODEL
--plant mujoco`` measures it); the mismatch parameters below add what real arms have and the
declaration does not, none of which the controller knows.

How the URDF becomes a MuJoCo model (:func:`urdf_for_mujoco`):

* ``<visual>``, ``<collision>``, ``<transmission>`` and ``<gazebo>`` elements are dropped (meshes are
  not needed: contacts are off); joints the declaration locks become fixed joints at the locked value;
  a ``<mimic>`` joint that is not locked is refused (MuJoCo would need an equality constraint);
* the compiler keeps every link as a body (``fusestatic="false"``) and every inertia as declared
  (``balanceinertia="false"``); joint limits are switched off and contacts disabled; the constraint
  solver runs only when Coulomb friction (``frictionloss``) is on, because MuJoCo models it as a
  constraint;
* joint damping is the URDF's ``<dynamics damping>`` unless the declaration assumes another
  (``MujocoArm.damping``); gravity is the declaration's.

Each control period the command is held (zero-order hold, or the previous one with
``mj_delay = 1``), optionally clipped to the URDF's effort limits, added to the declared external
joint torque, and MuJoCo's integrator (RK4 by default) takes the scenario's ``substeps`` steps of
h / substeps.  Plant states MuJoCo does not have (``extra``, e.g. a massless drifting tool) are
integrated beside it from the declaration's own derivative rows.
"""
from __future__ import annotations

import xml.etree.ElementTree as ET
from functools import lru_cache
from pathlib import Path
from typing import Mapping

import casadi as ca
import numpy as np

from ..errors import DeclarationError, ParameterError
from ..params import Param, ParamSet

#: MuJoCo's integrators by name (mjtIntegrator codes)
INTEGRATORS = (("euler", 0), ("rk4", 1), ("implicit", 2), ("implicitfast", 3))
EFFORT_LIMITS = (("off", 0), ("urdf", 1))
SECTION = "MuJoCo plant"
#: the body names safegen adds to the robot
PAYLOAD_BODY = "sg_payload"
UNMODELLED_BODY = "sg_unmodelled_payload"
#: the bodies, joints and tip site of a declared massless tool (``spec.MujocoTool``)
TOOL_BODY, TOOL_TIP_BODY = "sg_tool", "sg_tool_tip"
TOOL_ANGLE_JOINT, TOOL_LENGTH_JOINT, TOOL_TIP_SITE = "sg_tool_angle", "sg_tool_length", "sg_tool_tip"
#: MuJoCo needs a mass on a body with joints: the tool's is so small that its weight changes the arm's
#: accelerations by about 1e-13 of their size (measured; the dynamics check's tolerance is 1e-9); its
#: joints follow the declared states every sub-step, and an armature (rotor inertia on the joint's own
#: diagonal, which couples nothing) keeps MuJoCo from accelerating them in between
TOOL_MASS = 1e-14
TOOL_ARMATURE = 1.0


def mismatch_params(decl) -> tuple[Param, ...]:
    """The MuJoCo plant's own parameters (model mismatch the controller does not know)."""
    n = len(decl.joints)
    damping = decl.damping if decl.damping is not None else tuple(urdf_damping(decl))
    return (
        Param("mj_integrator", 1, "-", "MuJoCo's integrator over each sub-step", SECTION, role="plant",
              integer=True, choices=INTEGRATORS),
        Param("mj_armature", (0.0,) * n, "kg m^2", "reflected rotor inertia added to each joint's diagonal of M",
              SECTION, role="plant", size=n, low=0.0),
        Param("mj_frictionloss", (0.0,) * n, "N m", "Coulomb friction torque per joint (MuJoCo frictionloss)",
              SECTION, role="plant", size=n, low=0.0),
        Param("mj_damping", tuple(float(v) for v in damping), "N m s/rad", "viscous friction per joint "
              "(default: the declared plant's)", SECTION, role="plant", size=n, low=0.0),
        Param("mj_payload_mass", 0.0, "kg", "unmodelled payload at the end effector", SECTION, role="plant",
              low=0.0),
        Param("mj_payload_inertia", 0.0, "kg m^2", "its rotational inertia about each axis through its centre",
              SECTION, role="plant", low=0.0),
        Param("mj_effort_limits", 0, "-", "clip the applied torque to the URDF's effort limits", SECTION,
              role="plant", integer=True, choices=EFFORT_LIMITS),
        Param("mj_delay", 0, "samples", "actuation delay: the torque of period k is the command of k - mj_delay",
              SECTION, role="plant", integer=True, low=0, high=1),
    )


def mismatch_param_set(model, params=None) -> ParamSet:
    """The ``mj_*`` parameters ``params`` (default: this backend's) of ``model``'s MuJoCo plant."""
    from . import mujoco_backend

    mujoco_backend(model)          # refuses a model without a MuJoCo plant, naming those with one
    return ParamSet(mismatch_params(model.mujoco) if params is None else params)


def resolve_mismatch(model, params, presets: Mapping[str, str], preset: str | None, preset_values,
                     overrides: Mapping[str, object]) -> dict[str, np.ndarray]:
    """The ``mj_*`` values of ``params``: defaults, then ``preset_values()`` if a preset (one of ``presets``) is
    named, then ``overrides`` (validated)."""
    pset = mismatch_param_set(model, params)
    base: dict[str, object] = {}
    if preset is not None:
        if preset not in presets:
            raise ParameterError(f"--mismatch {preset}: expected one of {', '.join(presets)}")
        base = preset_values()
    return pset.resolve({**base, **dict(overrides)})


def describe(model, mj: Mapping[str, np.ndarray]) -> dict:
    """The ``mj_*`` values for summary.json: scalars as numbers, vectors as lists, choices by name."""
    from . import mismatch_values

    return mismatch_values(mismatch_params(model.mujoco), mj)


def split_overrides(model, overrides: Mapping[str, object]) -> tuple[dict, dict]:
    """(the model's overrides, the MuJoCo plant's ``mj_*`` overrides); refuses a ``--set`` of a plant
    parameter that is the robot itself (MuJoCo takes it from the URDF)."""
    mine = {k: v for k, v in overrides.items() if k.startswith("mj_")}
    rest = {k: v for k, v in overrides.items() if not k.startswith("mj_")}
    if model.mujoco is not None:
        for name in rest:
            if name in {p.name for p in model.plant.params} and model.mujoco.role(name) == "robot":
                raise ParameterError(f"{name} is the declared plant's robot; the MuJoCo plant takes the robot from "
                                     f"{Path(model.mujoco.urdf).name}: change it with the mj_* parameters "
                                     f"(`safegen show {model.name} --plant mujoco`)")
    return rest, mine


#: named mismatch presets (``--mismatch NAME``)
PRESETS = {
    "realistic": "reflected rotor inertia (armature: MujocoArm.realistic_armature, absolute or as a fraction of the "
                 "smallest diagonal entry of M(q0)), Coulomb friction of 5 % of each joint's peak torque in the "
                 "nominal run (the C harness on the same parameters), zero viscous damping and an unmodelled "
                 "payload (MujocoArm.realistic_payload) at the end effector",
}
#: Coulomb friction of the realistic preset, as a fraction of each joint's peak nominal torque
COULOMB_FRACTION = 0.05


def resolve(model, values: Mapping[str, np.ndarray], overrides: Mapping[str, object],
            preset: str | None = None) -> dict[str, np.ndarray]:
    """The ``mj_*`` values: defaults, then the preset's, then ``overrides`` (validated)."""
    return resolve_mismatch(model, mismatch_params(model.mujoco), PRESETS, preset,
                            lambda: realistic_preset(model, values), overrides)


def realistic_preset(model, values: Mapping[str, np.ndarray]) -> dict[str, object]:
    """The ``realistic`` preset's values for ``model`` (:data:`PRESETS`); runs the nominal scenario in the
    C harness once for the peak torques."""
    from .. import build

    decl = model.mujoco
    n = len(decl.joints)
    nominal = build.run_c(model, values)
    peak = np.asarray(nominal.extra["command_increments"]["u_max_abs"], float)
    arm = decl.realistic_armature
    if arm < 0:      # a fraction of the smallest diagonal entry of M(q0)
        import mujoco

        m = build_mjmodel(decl, mismatch_param_set(model).resolve({}), 1e-3)
        d = mujoco.MjData(m)
        q0 = model.initial_state(values)[:n]
        d.qpos[[m.jnt_qposadr[m.joint(j).id] for j in decl.joints]] = q0
        mujoco.mj_forward(m, d)
        dofs = [m.jnt_dofadr[m.joint(j).id] for j in decl.joints]      # the arm's (not a tool's) joints
        arm = -arm * float(np.min(np.diag(mass_matrix(m, d))[dofs]))
    return {"mj_armature": [arm] * n, "mj_frictionloss": (COULOMB_FRACTION * peak).tolist(),
            "mj_damping": [0.0] * n, "mj_payload_mass": decl.realistic_payload}


def mass_matrix(m, d) -> np.ndarray:
    """MuJoCo's joint-space inertia matrix M(q) at ``d`` (after mj_forward), dense."""
    import mujoco

    M = np.zeros((m.nv, m.nv))
    try:
        mujoco.mj_fullM(m, d, M)                 # MuJoCo 4: (model, data, dst)
    except TypeError:
        mujoco.mj_fullM(m, M, d.qM)              # MuJoCo 3: (model, dst, qM)
    return M


# ----------------------------------------------------------------------------- URDF -> MuJoCo
def _origin(el) -> tuple[np.ndarray, np.ndarray]:
    o = el.find("origin")
    xyz = np.array([float(v) for v in (o.get("xyz", "0 0 0") if o is not None else "0 0 0").split()])
    rpy = np.array([float(v) for v in (o.get("rpy", "0 0 0") if o is not None else "0 0 0").split()])
    return xyz, rpy


def _lock_joint(joint, value: float) -> None:
    """Make ``joint`` fixed at ``value``: its origin absorbs the joint's motion."""
    import pinocchio as pin

    kind = joint.get("type")
    axis_el = joint.find("axis")
    axis = np.array([float(v) for v in (axis_el.get("xyz") if axis_el is not None else "1 0 0").split()])
    axis = axis / np.linalg.norm(axis)
    xyz, rpy = _origin(joint)
    R = pin.rpy.rpyToMatrix(*rpy)
    if kind == "prismatic":
        xyz = xyz + R @ (axis * value)
    elif kind in ("revolute", "continuous"):
        R = R @ pin.exp3(axis * value)
    elif kind != "fixed":
        raise DeclarationError(f"MuJoCo plant: cannot lock joint {joint.get('name')} of type {kind}")
    for el in joint.findall("origin") + joint.findall("axis") + joint.findall("limit") + \
            joint.findall("dynamics") + joint.findall("mimic"):
        joint.remove(el)
    joint.set("type", "fixed")
    rpy = pin.rpy.matrixToRpy(R)
    ET.SubElement(joint, "origin", {"xyz": " ".join(repr(float(v)) for v in xyz),
                                    "rpy": " ".join(repr(float(v)) for v in rpy)})


def urdf_for_mujoco(urdf: str | Path, lock: Mapping[str, float] | None = None) -> str:
    """The URDF text MuJoCo compiles (see the module docstring); refuses what it cannot represent."""
    try:
        root = ET.parse(str(urdf)).getroot()
    except (OSError, ET.ParseError) as exc:
        raise DeclarationError(f"MuJoCo plant: cannot read {urdf}: {exc}") from None
    lock = dict(lock or {})
    for link in root.iter("link"):
        for tag in ("visual", "collision"):
            for el in link.findall(tag):
                link.remove(el)
    for tag in ("transmission", "gazebo", "mujoco"):
        for el in root.findall(tag):
            root.remove(el)
    joints = {j.get("name"): j for j in root.findall("joint")}
    unknown = sorted(set(lock) - set(joints))
    if unknown:
        raise DeclarationError(f"MuJoCo plant: locked joint(s) {unknown} are not in {Path(urdf).name}")
    for name, joint in joints.items():
        if name in lock:
            _lock_joint(joint, float(lock[name]))
        elif joint.find("mimic") is not None:
            raise DeclarationError(f"MuJoCo plant: joint {name} of {Path(urdf).name} mimics another; lock it")
        elif joint.get("type") in ("floating", "planar"):
            raise DeclarationError(f"MuJoCo plant: joint {name} is {joint.get('type')}: only fixed-base serial "
                                   "arms are supported")
    mj = ET.SubElement(root, "mujoco")
    ET.SubElement(mj, "compiler", {"fusestatic": "false", "discardvisual": "true", "balanceinertia": "false",
                                   "angle": "radian"})
    return ET.tostring(root, encoding="unicode")


def _urdf_joint_values(decl, tag: str, attr: str, missing: float) -> np.ndarray:
    """``<joint><tag attr=...>`` of each declared joint in state order; ``missing`` where the URDF has none."""
    root = ET.parse(str(decl.urdf)).getroot()
    joints = {j.get("name"): j for j in root.findall("joint")}
    out = []
    for name in decl.joints:
        el = joints[name].find(tag)
        out.append(float(el.get(attr, missing)) if el is not None else missing)
    return np.array(out)


def urdf_damping(decl) -> np.ndarray:
    """Viscous friction [N m s/rad] per joint (``<dynamics damping>``; 0 where absent)."""
    return _urdf_joint_values(decl, "dynamics", "damping", 0.0)


def urdf_effort_limits(decl) -> np.ndarray:
    """Torque limit [N m] per joint (``<limit effort>``; unlimited where absent)."""
    return _urdf_joint_values(decl, "limit", "effort", np.inf)


@lru_cache(maxsize=32)
def _urdf_text(urdf: str, lock: tuple) -> str:
    return urdf_for_mujoco(urdf, dict(lock))


def build_mjmodel(decl, mj: Mapping[str, np.ndarray], timestep: float, payload_mass: float = 0.0):
    """The compiled ``mujoco.MjModel`` of the declaration with the mismatch values ``mj``."""
    import mujoco

    spec = mujoco.MjSpec.from_string(_urdf_text(str(decl.urdf), tuple(decl.lock)))
    joints = {j.name: j for j in spec.joints}
    missing = [j for j in decl.joints if j not in joints]
    extra = sorted(set(joints) - set(decl.joints))
    if missing or extra:
        raise DeclarationError(f"MuJoCo plant: joints {missing} missing from, {extra} not declared for "
                               f"{Path(decl.urdf).name}")
    friction = np.asarray(mj["mj_frictionloss"], float)
    for i, name in enumerate(decl.joints):
        j = joints[name]
        j.limited = mujoco.mjtLimited.mjLIMITED_FALSE
        j.armature = float(mj["mj_armature"][i])
        j.frictionloss = float(friction[i])
        damping = np.zeros_like(np.asarray(j.damping, float))
        damping.reshape(-1)[0] = float(mj["mj_damping"][i])
        j.damping = damping
    bodies = {b.name for b in spec.bodies}
    for link in (decl.ee_link, decl.payload_link):
        if link is not None and link not in bodies:
            raise DeclarationError(f"MuJoCo plant: link {link} is not a body of {Path(decl.urdf).name}")
    if decl.payload_link is not None:
        b = spec.body(decl.payload_link).add_body(name=PAYLOAD_BODY)
        b.explicitinertial, b.mass, b.inertia = True, float(payload_mass), [0.0, 0.0, 0.0]
    if decl.tool is not None:
        _add_tool(spec, decl.tool, bodies)
    b = spec.body(decl.ee_link).add_body(name=UNMODELLED_BODY)
    b.explicitinertial, b.mass = True, float(mj["mj_payload_mass"][0])
    b.inertia = [float(mj["mj_payload_inertia"][0])] * 3
    return compile_spec(spec, decl.gravity, timestep, mj, constraints=bool(np.any(friction > 0)),
                        what=Path(decl.urdf).name)


def compile_spec(spec, gravity, timestep: float, mj: Mapping[str, np.ndarray], constraints: bool, what: str):
    """``spec`` compiled with the plant's options: ``gravity``, the sub-step ``timestep``, the integrator
    ``mj_integrator``, contacts off and the constraint solver off unless ``constraints``; a compiler error
    becomes a DeclarationError naming ``what`` (every MuJoCo backend)."""
    import mujoco

    opt = spec.option
    opt.gravity = [float(g) for g in gravity]
    opt.timestep = float(timestep)
    opt.integrator = int(mj["mj_integrator"][0])
    flags = mujoco.mjtDisableBit
    opt.disableflags |= int(flags.mjDSBL_CONTACT)
    if not constraints:
        opt.disableflags |= int(flags.mjDSBL_CONSTRAINT)
    try:
        return spec.compile()
    except Exception as exc:  # MuJoCo's compiler error names the element
        raise DeclarationError(f"MuJoCo plant: {what} does not compile: {exc}") from None


def _add_tool(spec, tool, bodies) -> None:
    """The tool of ``spec.MujocoTool``: a hinge body on ``tool.parent``, a slide body on it along the
    hinge's x axis, a site at the slide body's origin (the tip)."""
    import mujoco

    if tool.parent not in bodies:
        raise DeclarationError(f"MuJoCo plant: the tool's parent {tool.parent} is not a body of the robot")
    hinge = spec.body(tool.parent).add_body(name=TOOL_BODY)
    hinge.add_joint(name=TOOL_ANGLE_JOINT, type=mujoco.mjtJoint.mjJNT_HINGE, axis=list(tool.axis),
                    armature=TOOL_ARMATURE)
    tip = hinge.add_body(name=TOOL_TIP_BODY)
    tip.add_joint(name=TOOL_LENGTH_JOINT, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[1.0, 0.0, 0.0],
                  armature=TOOL_ARMATURE)
    tip.add_site(name=TOOL_TIP_SITE)
    for b in (hinge, tip):
        b.explicitinertial, b.mass, b.inertia = True, TOOL_MASS, [TOOL_MASS] * 3


class MujocoLoopPlant:
    """What every MuJoCo loop plant (``safegen.plants``) shares: the declaration, the ``mj_*`` values, the
    declared plant parameters' current values, the sensor along MuJoCo's state derivative."""

    kind = "mujoco"

    def __init__(self, model, values: Mapping[str, np.ndarray], mj: Mapping[str, np.ndarray]):
        import mujoco

        self._mujoco = mujoco
        if model.mujoco is None:
            raise ParameterError(f"{model.name} has no MuJoCo plant")
        self.model, self.decl = model, model.mujoco
        self.mj = {k: np.asarray(v) for k, v in mj.items()}
        self.pvals = {p.name: np.asarray(values[p.name], float).copy() for p in model.plant.params}
        #: MuJoCo's time step: one sub-step of the scenario
        self.substep_time = float(values["control_period"][0]) / int(values["substeps"][0])
        self._sensor = model.sensor.function_of_xdot("sensor", model.plant) if model.sensor is not None else None

    def p(self) -> np.ndarray:
        prm = self.model.plant.params
        return np.concatenate([self.pvals[p.name] for p in prm]) if prm else np.zeros(0)

    def measure(self, t: float, sp: np.ndarray, w: np.ndarray) -> np.ndarray | None:
        if self._sensor is None:
            return None
        return np.asarray(self._sensor(t, self.x, self.xdot(), self.p(), sp, w), float).reshape(-1)


class MujocoArmPlant(MujocoLoopPlant):
    """The loop-plant interface (``safegen.plants``) over a MuJoCo model of the declared robot."""

    def __init__(self, model, values: Mapping[str, np.ndarray], mj: Mapping[str, np.ndarray]):
        super().__init__(model, values, mj)
        mujoco, decl, pl = self._mujoco, self.decl, model.plant
        self.n = n = len(decl.joints)
        for ev in model.scenario.events:
            if decl.role(ev.target) == "robot":
                raise ParameterError(f"{model.name}: the event on {ev.target} changes the robot, which the MuJoCo "
                                     "plant takes from the URDF")
        self.m = build_mjmodel(decl, self.mj, self.substep_time, self._payload())
        self.d = mujoco.MjData(self.m)
        ids = [self.m.joint(name).id for name in decl.joints]
        self.qadr = np.array([self.m.jnt_qposadr[i] for i in ids])
        self.vadr = np.array([self.m.jnt_dofadr[i] for i in ids])
        self.payload_id = self.m.body(PAYLOAD_BODY).id if decl.payload_link is not None else -1
        self.effort = urdf_effort_limits(decl) if int(self.mj["mj_effort_limits"][0]) else None
        self.delay = int(self.mj["mj_delay"][0])
        self.nx, self.nextra = pl.nx, pl.nx - 2 * n
        self._extra_fn = ca.Function("extra", [pl.x, pl.u, pl.p], [pl.xdot[2 * n:]]) if self.nextra else None
        self.u = np.zeros(n)             # the command of the current period
        self._pending = np.zeros(n)      # the command of the last period (mj_delay = 1)
        self.extra = np.zeros(self.nextra)
        self._tool = self._tool_layout(decl.tool, pl) if decl.tool is not None else None

    # ------------------------------------------------------------ tool
    def _tool_layout(self, tool, pl) -> dict:
        """Where the tool's states sit in ``extra`` and its joints in MuJoCo's qpos/qvel."""
        if self._sensor is None or self._sensor.size1_out(0) != 3 * len(tool.axes):
            raise DeclarationError("MuJoCo plant: a tool needs the task sensor [p, p', p''] of its tip "
                                   f"({3 * len(tool.axes)} rows)")
        extra = list(pl.state_names[2 * self.n:])
        joints = [self.m.joint(j).id for j in (TOOL_ANGLE_JOINT, TOOL_LENGTH_JOINT)]
        return {"extra": [extra.index(tool.angle_state), extra.index(tool.length_state)],
                "qadr": [int(self.m.jnt_qposadr[j]) for j in joints],
                "vadr": [int(self.m.jnt_dofadr[j]) for j in joints],
                "site": self.m.site(TOOL_TIP_SITE).id, "axes": list(tool.axes)}

    def _sync_tool(self) -> None:
        """The tool joints at the declared tool states and rates (the tool is kinematic)."""
        if self._tool is None:
            return
        rates = np.asarray(self._extra_fn(self._x_declared(), self.u, self.p()), float).reshape(-1)
        for e, qa, va in zip(self._tool["extra"], self._tool["qadr"], self._tool["vadr"]):
            self.d.qpos[qa] = self.extra[e]
            self.d.qvel[va] = rates[e]

    def _x_declared(self) -> np.ndarray:
        return np.concatenate([self.d.qpos[self.qadr], self.d.qvel[self.vadr], self.extra])

    def tool_tip(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """MuJoCo's tool-tip position, velocity and acceleration along the task axes at the current state
        under the applied torque (the tool's own rates are constant: its joints do not accelerate)."""
        self.xdot()                                  # mj_forward at the current state
        return self._tip_after_forward()

    def _tip_after_forward(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        mj, tl = self._mujoco, self._tool
        for va in tl["vadr"]:
            self.d.qacc[va] = 0.0
        mj.mj_rnePostConstraint(self.m, self.d)
        vel, acc = np.zeros(6), np.zeros(6)
        mj.mj_objectVelocity(self.m, self.d, mj.mjtObj.mjOBJ_SITE, tl["site"], vel, 0)
        mj.mj_objectAcceleration(self.m, self.d, mj.mjtObj.mjOBJ_SITE, tl["site"], acc, 0)
        ax = tl["axes"]
        # MuJoCo's accelerations carry gravity as the base's acceleration (the RNE convention): remove it
        acc_lin = acc[3:] + np.asarray(self.m.opt.gravity, float)
        return self.d.site_xpos[tl["site"]][ax].copy(), vel[3:][ax], acc_lin[ax]

    # ------------------------------------------------------------ parameters
    def _payload(self) -> float:
        for name, role in self.decl.param_roles:
            if role == "payload_mass":
                return float(self.pvals[name][0])
        return 0.0

    def set_param(self, name: str, value) -> None:
        role = self.decl.role(name)
        if role == "robot":
            raise ParameterError(f"{name} is the robot itself; the MuJoCo plant cannot change it")
        self.pvals[name] = np.asarray(value, float).copy()
        if role == "payload_mass":
            self.m.body_mass[self.payload_id] = float(self.pvals[name][0])

    def _external_torque(self) -> np.ndarray:
        tau = np.zeros(self.n)
        for name, role in self.decl.param_roles:
            if role == "joint_torque":
                tau += self.pvals[name]
        return tau

    # ------------------------------------------------------------ state
    def reset(self, x0: np.ndarray) -> None:
        mj = self._mujoco
        mj.mj_resetData(self.m, self.d)
        x0 = np.asarray(x0, float)
        self.d.qpos[self.qadr] = x0[:self.n]
        self.d.qvel[self.vadr] = x0[self.n:2 * self.n]
        self.extra = x0[2 * self.n:].copy()
        self.u = np.zeros(self.n)
        self._pending = np.zeros(self.n)
        self._apply()
        self._sync_tool()
        mj.mj_forward(self.m, self.d)

    @property
    def x(self) -> np.ndarray:
        return np.concatenate([self.d.qpos[self.qadr], self.d.qvel[self.vadr], self.extra])

    def applied_torque(self) -> np.ndarray:
        """The joint torque MuJoCo applies this period: command (delayed, clipped) + external torque."""
        tau = self.u.copy()
        if self.effort is not None:
            tau = np.clip(tau, -self.effort, self.effort)
        return tau + self._external_torque()

    def _apply(self) -> None:
        self.d.qfrc_applied[:] = 0.0
        self.d.qfrc_applied[self.vadr] = self.applied_torque()

    def hold(self, u: np.ndarray) -> None:
        u = np.array(u, float)
        if self.delay:
            self.u, self._pending = self._pending, u
        else:
            self.u = u
        self._apply()

    def substep(self, hs: float) -> None:
        if self.nextra:
            self.extra = self._rk4_extra(hs)
        self._mujoco.mj_step(self.m, self.d)
        self._sync_tool()

    def _rk4_extra(self, hs: float) -> np.ndarray:
        """RK4 on the extra states with the joint states frozen at the sub-step's start (exact for
        rates that do not depend on the joints, as the tool's)."""
        qv = np.concatenate([self.d.qpos[self.qadr], self.d.qvel[self.vadr]])
        p = self.p()

        def f(e):
            return np.asarray(self._extra_fn(np.concatenate([qv, e]), self.u, p), float).reshape(-1)
        e = self.extra
        k1 = f(e)
        k2 = f(e + 0.5 * hs * k1)
        k3 = f(e + 0.5 * hs * k2)
        k4 = f(e + hs * k3)
        return e + (hs / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    def xdot(self) -> np.ndarray:
        """MuJoCo's state derivative at the current state under the applied torque."""
        self._mujoco.mj_forward(self.m, self.d)
        x = self.x
        extra = np.asarray(self._extra_fn(x, self.u, self.p()), float).reshape(-1) if self.nextra else np.zeros(0)
        return np.concatenate([self.d.qvel[self.vadr], self.d.qacc[self.vadr], extra])

    def measure(self, t: float, sp: np.ndarray, w: np.ndarray) -> np.ndarray | None:
        if self._sensor is None:
            return None
        x, xd, p = self.x, self.xdot(), self.p()
        y = np.asarray(self._sensor(t, x, xd, p, sp, w), float).reshape(-1)
        if self._tool is None:
            return y
        # the tip from MuJoCo's bodies; the declared sensor's noise (its output with w minus without) on top
        noise = y - np.asarray(self._sensor(t, x, xd, p, sp, np.zeros_like(w)), float).reshape(-1)
        return np.concatenate(self._tip_after_forward()) + noise

    def constraint_torque(self) -> np.ndarray:
        """The joint torque of MuJoCo's constraints at the current state (the Coulomb friction)."""
        return self.d.qfrc_constraint[self.vadr].copy()


#: the loop plant of this backend (``safegen.plants.mujoco_backend``)
Plant = MujocoArmPlant

#: ``check_dynamics`` samples joint positions within this of x(0) [rad], speeds within +-this [rad/s] and,
#: for a model without command limits, torques within +-this [N m]
CHECK_POSITION_SPAN = 1.0
CHECK_SPEED_SPAN = 2.0
CHECK_TORQUE_SPAN = 10.0


def check_dynamics(model, values: Mapping[str, np.ndarray], mj: Mapping[str, np.ndarray],
                   samples: int = 200, seed: int = 0):
    """MuJoCo's state derivative against the generated plant's at random states and torques: positions
    within :data:`CHECK_POSITION_SPAN` of x(0), speeds within +-:data:`CHECK_SPEED_SPAN`, torques within
    the command limits (+-:data:`CHECK_TORQUE_SPAN` if none).  With a tool (``spec.MujocoTool``) also the
    measurement, MuJoCo's tool tip against the declared sensor (noise-free), in the same worst figures."""
    from ..check import DynamicsCheck
    from .generated import GeneratedPlant

    mjp, gp = MujocoArmPlant(model, values, mj), GeneratedPlant(model, values)
    sensor = model.sensor
    sp = np.concatenate([np.asarray(values[nm], float).reshape(-1) for nm in sensor.param_names]) \
        if sensor is not None and sensor.param_names else np.zeros(0)
    n, rng = mjp.n, np.random.default_rng(seed)
    lim = model.command_limits
    u_lo, u_hi = ((np.array(lim.cmd_min), np.array(lim.cmd_max)) if lim is not None
                  else (-CHECK_TORQUE_SPAN, CHECK_TORQUE_SPAN))
    x0 = model.initial_state(values)
    worst = (0.0, 0.0)
    for _ in range(samples):
        x = x0.copy()
        x[:n] += rng.uniform(-CHECK_POSITION_SPAN, CHECK_POSITION_SPAN, n)
        x[n:2 * n] = rng.uniform(-CHECK_SPEED_SPAN, CHECK_SPEED_SPAN, n)
        u = rng.uniform(u_lo, u_hi, n)
        mjp.reset(x)
        mjp.hold(u)
        gp.reset(x)
        pairs = [(mjp.xdot(), gp.deriv(x, u, gp.p()))]
        if mjp._tool is not None:
            w = np.zeros(sensor.noise.shape[0])
            gp.hold(u)
            pairs.append((mjp.measure(0.0, sp, w), gp.measure(0.0, sp, w)))
        worst = worst_gap(pairs, worst)
    return DynamicsCheck(samples, *worst)


def worst_gap(pairs, worst: tuple[float, float] = (0.0, 0.0)) -> tuple[float, float]:
    """The running worst (absolute, relative) gap of ``pairs`` of (MuJoCo's value, the declared plant's):
    the largest entry of |a - b|, and that over the largest entry of |b| (every backend's check)."""
    worst_abs, worst_rel = worst
    for a, b in pairs:
        dev = float(np.max(np.abs(np.asarray(a) - np.asarray(b))))
        worst_abs = max(worst_abs, dev)
        worst_rel = max(worst_rel, dev / max(float(np.max(np.abs(b))), np.finfo(float).tiny))
    return worst_abs, worst_rel
