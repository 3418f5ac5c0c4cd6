"""A quadrotor as a MuJoCo free body: a plant the controller was not derived from.

The declaration's plant is the Euler-Lagrange model (A.4) in Z-Y-X Euler angles
(``rigidbody/quadrotor.py``): J(eta) eta'' + C(eta, eta') eta' = W(eta)^T tau_B with J = W^T I W.
MuJoCo integrates the same rigid body in its own coordinates -- a free joint, position and unit
quaternion, world-frame linear and body-frame angular velocity (Newton-Euler) -- so without mismatch
the two agree to rounding in the state derivative (``safegen check MODEL --plant mujoco``).

How the declaration (``spec.MujocoFreeBody``) becomes a MuJoCo model (:func:`mjcf`):

* one body with a free joint; its frame origin is the rotor centre, where the thrust acts and whose
  position the declared state holds; the inertial (mass, inertia about the centre of mass) is the
  declaration's, at ``mj_com_offset`` from the origin (zero: the declared vehicle);
* four actuators on a site at the rotor centre: the thrust along the body z axis and the three body
  torques (MuJoCo's site transmission, gear in the site frame), each a first-order lag of time
  constant ``mj_rotor_lag`` (zero: the command acts at once; :data:`LAG_DYNTYPE`).  The lag's
  state starts at the first command (the rotors spin at the start);
* linear aerodynamic drag ``mj_drag``: the translational damping of the free joint, -mj_drag zeta'
  at the rotor centre (world frame);
* the declared world forces (role ``world_force``, the wind events) act at the centre of mass
  (``xfrc_applied``); gravity is the declaration's;
* collision geometry without contact forces: the rotor disc (a cylinder in the body's x-y plane), the
  column field as vertical cylinders and optionally the ground plane.  After every sub-step the
  distance of the disc to each of them is MuJoCo's (``mj_geomDistance``): the run reports the
  smallest (``mj_min_distance``) and the sub-steps at which it was <= 0 (``mj_collisions``).

State conversion (:func:`euler_from_matrix`, :class:`EulerKinematics`): eta from the rotation matrix of
the quaternion, R = Rz(psi) Ry(theta) Rx(phi) (``quadrotor.rotation_zyx``), unwrapped to stay within
pi of the last value; omega_B = W(eta) eta' and eta'' = W^-1 (omega_B' - (d W / dt) eta'), both derived
by CasADi from ``quadrotor.euler_rate_matrix``.
"""
from __future__ import annotations

import math
from functools import lru_cache
from typing import Mapping

import casadi as ca
import numpy as np

from ..errors import DeclarationError
from ..params import Param
from ..rigidbody import quadrotor
from . import mismatch_values
from .mujoco_arm import INTEGRATORS, SECTION, MujocoLoopPlant, resolve_mismatch, worst_gap

VEHICLE_BODY = "sg_vehicle"
ROTOR_SITE = "sg_rotor_centre"
DISC_GEOM = "sg_rotor_disc"
GROUND_GEOM = "sg_ground"
COLUMN_GEOM = "sg_column_{}"
ACTUATORS = ("sg_thrust", "sg_tau_x", "sg_tau_y", "sg_tau_z")
#: the MJCF keyword of each of MuJoCo's integrators
MJCF_INTEGRATORS = {"euler": "Euler", "rk4": "RK4", "implicit": "implicit", "implicitfast": "implicitfast"}
#: MuJoCo's actuator dynamics of the rotor lag a' = (u - a) / tau under each integrator.  ``filterexact``
#: is the exact step a += (u - a)(1 - exp(-h / tau)) for Euler and the implicit integrators, but MuJoCo's RK4
#: combined with it is not: measured at h = 0.5 ms, tau = 20 ms, a step of u gives a(40 h) 0.46 % of the step
#: short (an effective tau of 20.25 ms).  Under RK4 the plain ``filter`` is integrated by RK4 itself, within
#: 1.2e-9 of the step's exponential at the same point (tests/test_mujoco_quadrotor.py checks every integrator).
LAG_DYNTYPE = {"Euler": "filterexact", "RK4": "filter", "implicit": "filterexact", "implicitfast": "filterexact"}
#: the site-frame force/torque axis of each actuator (thrust along body z, torques about x, y, z)
GEARS = ((0, 0, 1, 0, 0, 0), (0, 0, 0, 1, 0, 0), (0, 0, 0, 0, 1, 0), (0, 0, 0, 0, 0, 1))


def mismatch_params(decl) -> tuple[Param, ...]:
    """The MuJoCo plant's own parameters (model mismatch the controller does not know)."""
    return (
        Param("mj_integrator", 1, "-", "MuJoCo's integrator over each sub-step", SECTION, role="plant",
              integer=True, choices=INTEGRATORS),
        Param("mj_drag", 0.0, "N s/m", "linear aerodynamic drag: force -mj_drag zeta' at the rotor centre",
              SECTION, role="plant", low=0.0),
        Param("mj_rotor_lag", 0.0, "s", "time constant of a first-order lag on thrust and torques (0: none)",
              SECTION, role="plant", low=0.0, high=1.0),
        Param("mj_com_offset", (0.0, 0.0, 0.0), "m", "centre of mass relative to the rotor centre (body axes)",
              SECTION, role="plant", size=3, low=-1.0, high=1.0),
    )


def describe(model, mj: Mapping[str, np.ndarray]) -> dict:
    """The ``mj_*`` values for summary.json."""
    return mismatch_values(mismatch_params(model.mujoco), mj)


def split_overrides(model, overrides: Mapping[str, object]) -> tuple[dict, dict]:
    """(the model's overrides, the MuJoCo plant's ``mj_*`` overrides)."""
    mine = {k: v for k, v in overrides.items() if k.startswith("mj_")}
    rest = {k: v for k, v in overrides.items() if not k.startswith("mj_")}
    return rest, mine


#: named mismatch presets (``--mismatch NAME``)
PRESETS = {
    "realistic": "free bodies: linear drag MujocoFreeBody.realistic_drag (0.1 N s/m) and a first-order rotor lag "
                 "MujocoFreeBody.realistic_lag (20 ms) on thrust and torques",
}


def resolve(model, values: Mapping[str, np.ndarray], overrides: Mapping[str, object],
            preset: str | None = None) -> dict[str, np.ndarray]:
    """The ``mj_*`` values: defaults, then the preset's, then ``overrides`` (validated)."""
    decl = model.mujoco
    return resolve_mismatch(model, mismatch_params(decl), PRESETS, preset,
                            lambda: {"mj_drag": decl.realistic_drag, "mj_rotor_lag": decl.realistic_lag}, overrides)


# ----------------------------------------------------------------------------- kinematics
TURN = 2.0 * math.pi


def euler_from_matrix(R: np.ndarray) -> np.ndarray:
    """Z-Y-X Euler angles [phi, theta, psi] of R = Rz(psi) Ry(theta) Rx(phi), theta in [-pi/2, pi/2]."""
    r = np.asarray(R, float).reshape(-1).tolist()
    return np.array([math.atan2(r[7], r[8]), math.atan2(-r[6], math.hypot(r[7], r[8])), math.atan2(r[3], r[0])])


def unwrap_near(eta: np.ndarray, previous: np.ndarray) -> np.ndarray:
    """``eta`` with roll and yaw shifted by whole turns to lie within pi of ``previous``."""
    out = np.array(eta, float)
    for i in (0, 2):
        out[i] += TURN * round((float(previous[i]) - out[i]) / TURN)
    return out


@lru_cache(maxsize=1)
def _kinematics_functions() -> tuple[ca.Function, ca.Function, ca.Function]:
    eta, eta_d, om, om_d = (ca.SX.sym(n, 3) for n in ("eta", "eta_d", "omega", "omega_d"))
    W = quadrotor.euler_rate_matrix(eta)
    dW_eta_d = ca.jacobian(W @ eta_d, eta) @ eta_d          # (d W / dt) eta' at fixed eta'
    rates = ca.Function("euler_rates", [eta, om], [ca.solve(W, om)])
    accel = ca.Function("euler_accel", [eta, eta_d, om_d], [ca.solve(W, om_d - dW_eta_d)])
    body = ca.Function("body_rates", [eta, eta_d], [W @ eta_d])
    return rates, accel, body


def euler_rate_matrix(eta) -> np.ndarray:
    """W(eta) of ``quadrotor.euler_rate_matrix`` in numpy (omega_B = W eta')."""
    sf, cf = math.sin(eta[0]), math.cos(eta[0])
    st, ct = math.sin(eta[1]), math.cos(eta[1])
    return np.array([[1.0, 0.0, -st], [0.0, cf, sf * ct], [0.0, -sf, cf * ct]])


class EulerKinematics:
    """omega_B = W(eta) eta' and its inverse, and eta'' from omega_B' (the module docstring)."""

    def __init__(self):
        self._rates, self._accel, self._body = _kinematics_functions()

    def rates(self, eta, omega) -> np.ndarray:
        """eta' = W(eta)^-1 omega_B (numerically: the loop calls it on every sub-step; a test checks it
        against the CasADi form)."""
        return np.linalg.solve(euler_rate_matrix(eta), omega)

    def rates_symbolic(self, eta, omega) -> np.ndarray:
        return np.asarray(self._rates(eta, omega), float).reshape(-1)

    def accel(self, eta, eta_d, omega_d) -> np.ndarray:
        return np.asarray(self._accel(eta, eta_d, omega_d), float).reshape(-1)

    def body_rates(self, eta, eta_d) -> np.ndarray:
        return np.asarray(self._body(eta, eta_d), float).reshape(-1)


@lru_cache(maxsize=1)
def _rotation_function() -> ca.Function:
    eta = ca.SX.sym("eta", 3)
    return ca.Function("rotation_zyx", [eta], [quadrotor.rotation_zyx(eta)])


def rotation(eta) -> np.ndarray:
    """R(eta) of the declaration (``quadrotor.rotation_zyx``)."""
    return np.asarray(_rotation_function()(eta), float)


def quaternion_from_euler(eta) -> np.ndarray:
    """MuJoCo's unit quaternion [w, x, y, z] of R(eta)."""
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, rotation(eta).reshape(-1))
    return q


def euler_from_quaternion(q) -> np.ndarray:
    import mujoco

    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(q, float))
    return euler_from_matrix(R)


# ----------------------------------------------------------------------------- MJCF
def _num(v) -> str:
    return " ".join(repr(float(x)) for x in np.atleast_1d(v))


def mjcf(decl, values: Mapping[str, np.ndarray], mj: Mapping[str, np.ndarray], timestep: float) -> str:
    """The MuJoCo model (MJCF text) of the declaration with the scenario's geometry and mismatch ``mj``."""
    I = np.reshape(decl.inertia, (3, 3))
    full = (I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2])
    radius = float(values[decl.radius_param][0]) if decl.radius_param is not None else float(decl.radius)
    lag = float(mj["mj_rotor_lag"][0])
    integrator = MJCF_INTEGRATORS[dict((c, n) for n, c in INTEGRATORS)[int(mj["mj_integrator"][0])]]
    dyn = f'dyntype="{LAG_DYNTYPE[integrator]}" dynprm="{lag!r}"' if lag > 0 else 'dyntype="none"'
    world = []
    nogeom = 'contype="0" conaffinity="0"'
    if decl.ground:
        world.append(f'<geom name="{GROUND_GEOM}" type="plane" size="0 0 1" {nogeom}/>')
    if decl.obstacles is not None:
        centres = np.asarray(values[decl.obstacles[0]], float).reshape(-1, 2)
        radii = np.asarray(values[decl.obstacles[1]], float).reshape(-1)
        if len(centres) != len(radii):
            raise DeclarationError(f"MuJoCo free body: {len(centres)} column centres for {len(radii)} radii")
        hh = 0.5 * decl.column_height
        for k, (c, r) in enumerate(zip(centres, radii)):
            if r > 0:
                world.append(f'<geom name="{COLUMN_GEOM.format(k)}" type="cylinder" pos="{_num([*c, hh])}" '
                             f'size="{_num([r, hh])}" {nogeom}/>')
    disc = (f'<geom name="{DISC_GEOM}" type="cylinder" size="{_num([radius, decl.disc_half_height])}" {nogeom}/>'
            if radius > 0 else "")
    acts = "\n    ".join(f'<general name="{n}" site="{ROTOR_SITE}" gear="{_num(g)}" {dyn} ctrllimited="false" '
                         'forcelimited="false"/>' for n, g in zip(ACTUATORS, GEARS))
    return f"""<mujoco model="sg_free_body">
  <compiler angle="radian" inertiafromgeom="false" autolimits="false"/>
  <option timestep="{timestep!r}" integrator="{integrator}" gravity="{_num(decl.gravity)}">
    <flag contact="disable"/>
  </option>
  <worldbody>
    {chr(10).join(world)}
    <body name="{VEHICLE_BODY}">
      <freejoint name="sg_free"/>
      <inertial pos="{_num(mj['mj_com_offset'])}" mass="{decl.mass!r}" fullinertia="{_num(full)}"/>
      <site name="{ROTOR_SITE}"/>
      {disc}
    </body>
  </worldbody>
  <actuator>
    {acts}
  </actuator>
</mujoco>
"""


def build_mjmodel(decl, values: Mapping[str, np.ndarray], mj: Mapping[str, np.ndarray], timestep: float):
    """The compiled ``mujoco.MjModel`` (:func:`mjcf`), with the drag as the free joint's translational damping."""
    import mujoco

    try:
        m = mujoco.MjModel.from_xml_string(mjcf(decl, values, mj, timestep))
    except Exception as exc:  # MuJoCo's compiler error names the element
        raise DeclarationError(f"MuJoCo free body: the model does not compile: {exc}") from None
    j = m.joint("sg_free").id
    m.dof_damping[m.jnt_dofadr[j]:m.jnt_dofadr[j] + 3] = float(mj["mj_drag"][0])
    return m


# ----------------------------------------------------------------------------- the loop plant
class MujocoQuadrotorPlant(MujocoLoopPlant):
    """The loop-plant interface (``safegen.plants``) over a MuJoCo free body of the declared vehicle."""

    def __init__(self, model, values: Mapping[str, np.ndarray], mj: Mapping[str, np.ndarray]):
        super().__init__(model, values, mj)
        pl = model.plant
        self.m = build_mjmodel(self.decl, values, self.mj, self.substep_time)
        self.d = self._mujoco.MjData(self.m)
        self.body = self.m.body(VEHICLE_BODY).id
        j = self.m.joint("sg_free").id
        self.qadr, self.vadr = int(self.m.jnt_qposadr[j]), int(self.m.jnt_dofadr[j])
        self.lagged = float(self.mj["mj_rotor_lag"][0]) > 0
        self.kin = EulerKinematics()
        names = [self.m.geom(i).name for i in range(self.m.ngeom)]
        self.disc = names.index(DISC_GEOM) if DISC_GEOM in names else -1
        self.obstacles = [i for i, n in enumerate(names) if n != DISC_GEOM] if self.disc >= 0 else []
        self.u = np.zeros(pl.nu)
        self._eta = np.zeros(3)
        self._x = np.zeros(pl.nx)
        self._fresh = True
        self._reset_distances()

    # ------------------------------------------------------------ parameters
    def set_param(self, name: str, value) -> None:
        self.decl.role(name)       # every plant parameter has a role (checked at declaration)
        self.pvals[name] = np.asarray(value, float).copy()
        self._apply_forces()

    def _apply_forces(self) -> None:
        force = np.zeros(3)
        for name, role in self.decl.param_roles:
            if role == "world_force":
                force += self.pvals[name]
        self.d.xfrc_applied[self.body, :3] = force
        self.d.xfrc_applied[self.body, 3:] = 0.0

    # ------------------------------------------------------------ state
    def reset(self, x0: np.ndarray) -> None:
        mj = self._mujoco
        mj.mj_resetData(self.m, self.d)
        x0 = np.asarray(x0, float)
        q, v = self.qadr, self.vadr
        self.d.qpos[q:q + 3] = x0[0:3]
        self.d.qpos[q + 3:q + 7] = quaternion_from_euler(x0[3:6])
        self.d.qvel[v:v + 3] = x0[6:9]
        self.d.qvel[v + 3:v + 6] = self.kin.body_rates(x0[3:6], x0[9:12])
        self._eta = x0[3:6].copy()
        self.u = np.zeros(self.model.plant.nu)
        self.d.ctrl[:] = 0.0
        self._fresh = True
        self._apply_forces()
        mj.mj_forward(self.m, self.d)
        self._update_state()
        self._reset_distances()
        self._measure_distances()

    def _update_state(self) -> None:
        """The declared state of MuJoCo's qpos/qvel (the module docstring), kept until MuJoCo moves on."""
        q, v = self.qadr, self.vadr
        eta = unwrap_near(euler_from_quaternion(self.d.qpos[q + 3:q + 7]), self._eta)
        self._eta = eta
        self._x = np.concatenate([self.d.qpos[q:q + 3], eta, self.d.qvel[v:v + 3],
                                  self.kin.rates(eta, self.d.qvel[v + 3:v + 6])])

    @property
    def x(self) -> np.ndarray:
        return self._x.copy()

    def hold(self, u: np.ndarray) -> None:
        self.u = np.array(u, float)
        self.d.ctrl[:] = self.u
        if self.lagged and self._fresh:      # the lag's state starts at the first command
            self.d.act[:] = self.u
        self._fresh = False

    def substep(self, hs: float) -> None:
        self._mujoco.mj_step(self.m, self.d)
        self._update_state()
        if self.obstacles:
            self._mujoco.mj_kinematics(self.m, self.d)
            self._measure_distances()

    def applied(self) -> np.ndarray:
        """[T, tau] the actuators apply now (the command through the rotor lag)."""
        return self.d.act.copy() if self.lagged else self.d.ctrl.copy()

    def xdot(self) -> np.ndarray:
        """MuJoCo's state derivative at the current state under the applied thrust and torques."""
        self._mujoco.mj_forward(self.m, self.d)
        x = self._x
        v = self.vadr
        eta_dd = self.kin.accel(x[3:6], x[9:12], self.d.qacc[v + 3:v + 6])
        return np.concatenate([x[6:12], self.d.qacc[v:v + 3], eta_dd])

    # ------------------------------------------------------------ collisions
    def _reset_distances(self) -> None:
        self.min_distance = np.inf
        self.collisions = 0
        self.distance_samples = 0

    def distances(self) -> np.ndarray:
        """MuJoCo's signed distance of the rotor disc to each column (and the ground), at the current kinematics."""
        return np.array([self._mujoco.mj_geomDistance(self.m, self.d, self.disc, g, DISTANCE_MAX, None)
                         for g in self.obstacles])

    def _measure_distances(self) -> None:
        if not self.obstacles:
            return
        dmin = min(self._mujoco.mj_geomDistance(self.m, self.d, self.disc, g, DISTANCE_MAX, None)
                   for g in self.obstacles)
        self.min_distance = min(self.min_distance, dmin)
        self.collisions += dmin <= 0.0
        self.distance_samples += 1

    def metrics(self) -> dict:
        """Collisions by MuJoCo distance over the run (for summary.json); none without collision geometry."""
        if not self.obstacles:
            return {}
        return {"mj_min_distance": float(self.min_distance), "mj_collisions": int(self.collisions),
                "mj_distance_samples": int(self.distance_samples)}


#: mj_geomDistance reports distances up to this [m] (beyond: this value); larger than the flight area
DISTANCE_MAX = 1e3

#: ``check.check_mujoco_loop`` compares the loop at (at least) this many sub-steps per control period:
#: MuJoCo integrates position and quaternion, the harness the Euler angles, so the two RK4 discretisations
#: of the same dynamics differ by RK4's truncation error, O((h / substeps)^4).  Measured on
#: iadp_track_quadrotor over 1 s: tau_z differs by 1.4e-10 N m at 2 sub-steps (2.8x its loop tolerance),
#: 5.5e-13 at 8 (the 4^4 = 256-fold drop of a fourth-order error)
LOOP_CHECK_SUBSTEPS = 8

#: the loop plant of this backend (``safegen.plants.mujoco_backend``)
Plant = MujocoQuadrotorPlant

#: ``check_dynamics`` samples positions within this of x(0) [m], roll and pitch within +-this [rad]
#: (away from the Z-Y-X singularity at |theta| = pi/2), yaw within +-pi, speeds and rates within
#: +-CHECK_SPEED_SPAN, thrust in [0, CHECK_THRUST_SPAN m g], torques within +-CHECK_TORQUE_SPAN and
#: world forces within +-CHECK_FORCE_SPAN
CHECK_POSITION_SPAN = 2.0
CHECK_TILT_SPAN = 1.0
CHECK_SPEED_SPAN = 3.0
CHECK_THRUST_SPAN = 3.0
CHECK_TORQUE_SPAN = 1.0
CHECK_FORCE_SPAN = 5.0


def check_dynamics(model, values: Mapping[str, np.ndarray], mj: Mapping[str, np.ndarray],
                   samples: int = 200, seed: int = 0):
    """MuJoCo's state derivative against the generated plant's at random states, inputs and world forces
    (the ranges: :data:`CHECK_POSITION_SPAN` etc.)."""
    from ..check import DynamicsCheck
    from .generated import GeneratedPlant

    mjp, gp = MujocoQuadrotorPlant(model, values, mj), GeneratedPlant(model, values)
    rng = np.random.default_rng(seed)
    x0 = model.initial_state(values)
    mg = model.mujoco.mass * float(np.linalg.norm(model.mujoco.gravity))
    forces = [p.name for p in model.plant.params]
    worst = (0.0, 0.0)
    for _ in range(samples):
        x = x0.copy()
        x[0:3] += rng.uniform(-CHECK_POSITION_SPAN, CHECK_POSITION_SPAN, 3)
        x[3:6] = rng.uniform(-1.0, 1.0, 3) * [CHECK_TILT_SPAN, CHECK_TILT_SPAN, np.pi]
        x[6:12] = rng.uniform(-CHECK_SPEED_SPAN, CHECK_SPEED_SPAN, 6)
        u = np.concatenate([[rng.uniform(0.0, CHECK_THRUST_SPAN * mg)],
                            rng.uniform(-CHECK_TORQUE_SPAN, CHECK_TORQUE_SPAN, 3)])
        for name in forces:
            f = rng.uniform(-CHECK_FORCE_SPAN, CHECK_FORCE_SPAN, 3)
            mjp.set_param(name, f)
            gp.set_param(name, f)
        mjp.reset(x)
        mjp.hold(u)
        worst = worst_gap([(mjp.xdot(), gp.deriv(x, u, gp.p()))], worst)
    return DynamicsCheck(samples, *worst)
