"""The planar mobile robot (4.1) as a MuJoCo model among the scenario's obstacles.

The declaration's plant is the unit-less double integrator ``pdot = v, vdot = u + d`` and its world is
a ``lidar.Scene`` (circles and axis-aligned boxes, SX in the scenario parameters); the built-in sensor
casts its rays against that scene in CasADi and the ``barrier`` monitor evaluates the scene's signed
distance.  This plant rebuilds the same world in MuJoCo and lets MuJoCo do all three independently:

* **Dynamics**: a body of ``MujocoPlanar.mass`` on two slide joints (x, y), driven by the force
  ``mass (u + d)`` (``qfrc_applied``) and integrated by MuJoCo (RK4 by default), gravity and contacts
  off, so the robot passes through obstacles exactly as the declared plant does.
* **Obstacles**: every present circle a cylinder, every box a box, all of height
  2 :data:`OBSTACLE_HALF_HEIGHT` about the plane z = 0 in which the robot moves.
* **Lidar** (``MujocoPlanar.n_beams`` > 0): MuJoCo casts the declared beams ``theta_i = -pi + 2 pi i / N``
  (``lidar.beam_dirs``; plus ``mj_lidar_offset``) from the robot's position with ``mj_multiRay``; no
  return within the range reads the range, and a robot inside an obstacle (MuJoCo distance <= 0) reads
  0 on every beam, as the built-in sensor.  The scenario's noise and outliers (4.7) are then applied to
  MuJoCo's ranges by the same function of the same draws as the built-in sensor
  (``lidar.noise_function``), so noise-free ranges compare equal and noisy runs share their noise.
* **Collision monitor**: after every sub-step (and at the initial state) the distance from the robot's
  position to each obstacle by ``mj_geomDistance`` (a sphere of :data:`PROBE_RADIUS` at the robot,
  plus that radius); a run reports the smallest (``mj_min_distance``) and the number of checked states
  with distance <= 0 (``mj_collisions``), next to the built-in monitor's ``min_barrier`` and
  ``collisions`` evaluated on MuJoCo's state.

Mismatch the controller does not know: the robot's true mass (the drive still applies the force of
the declared mass), viscous floor friction per axis and an angular offset of the lidar's mounting.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import casadi as ca
import numpy as np

from .. import lidar
from ..errors import DeclarationError, ParameterError
from ..params import Param, ParamSet
from .mujoco_arm import INTEGRATORS, compile_spec, resolve_mismatch, worst_gap

SECTION = "MuJoCo plant"
#: half height [m] of every obstacle geom about the robot's plane z = 0 (the scene is planar)
OBSTACLE_HALF_HEIGHT = 1.0
#: radius [m] of the sphere at the robot's position that MuJoCo measures distances from; the point robot's
#: distance is MuJoCo's sphere distance plus this
PROBE_RADIUS = 1e-3
#: an obstacle farther than this [m] is reported at this distance (``mj_geomDistance``'s distmax)
DISTANCE_HORIZON = 100.0
#: the names safegen gives the robot's body, joints and probe geom
ROBOT_BODY, PROBE_GEOM, JOINTS = "sg_robot", "sg_probe", ("sg_x", "sg_y")
#: the realistic preset: the true mass this fraction above the declared one, viscous floor friction
#: [N s/m per kg of declared mass] on each axis, and the lidar mounted this many degrees off
REALISTIC_MASS_ERROR = 0.10
REALISTIC_DAMPING = 0.2
REALISTIC_LIDAR_OFFSET_DEG = 1.0


def mismatch_params(decl) -> tuple[Param, ...]:
    """The MuJoCo plant's own parameters (model mismatch the controller does not know)."""
    return (
        Param("mj_integrator", 1, "-", "MuJoCo's integrator over each sub-step", SECTION, role="plant",
              integer=True, choices=INTEGRATORS),
        Param("mj_mass", float(decl.mass), "kg", f"the robot's true mass; the drive applies the force of the declared "
              f"mass {decl.mass:g} kg times the commanded acceleration", SECTION, role="plant", positive=True),
        Param("mj_damping", (0.0, 0.0), "N s/m", "viscous floor friction per axis: the force -c v (the declared "
              "plant has none)", SECTION, role="plant", size=2, low=0.0),
        Param("mj_lidar_offset", 0.0, "rad", "angular offset of the lidar's mounting: MuJoCo casts beam i at "
              "theta_i + offset, the controller takes it for theta_i", SECTION, role="plant", low=-math.pi,
              high=math.pi),
    )


def mismatch_param_set(model) -> ParamSet:
    from . import mujoco_backend

    mujoco_backend(model)
    return ParamSet(mismatch_params(model.mujoco))


def describe(model, mj: Mapping[str, np.ndarray]) -> dict:
    """The ``mj_*`` values for summary.json."""
    from . import mismatch_values

    return mismatch_values(mismatch_params(model.mujoco), mj)


def split_overrides(model, overrides: Mapping[str, object]) -> tuple[dict, dict]:
    """(the model's overrides, the MuJoCo plant's ``mj_*`` overrides)."""
    return ({k: v for k, v in overrides.items() if not k.startswith("mj_")},
            {k: v for k, v in overrides.items() if k.startswith("mj_")})


#: named mismatch presets (``--mismatch NAME``)
PRESETS = {
    "realistic": f"mobile robot: true mass {100 * REALISTIC_MASS_ERROR:g} % above the declared one, viscous floor "
                 f"friction of {REALISTIC_DAMPING:g} N s/m per kg on each axis, lidar mounted "
                 f"{REALISTIC_LIDAR_OFFSET_DEG:g} degree off",
}


def resolve(model, values: Mapping[str, np.ndarray], overrides: Mapping[str, object],
            preset: str | None = None) -> dict[str, np.ndarray]:
    """The ``mj_*`` values: defaults, then the preset's, then ``overrides`` (validated)."""
    return resolve_mismatch(model, mismatch_params(model.mujoco), PRESETS, preset,
                            lambda: realistic_preset(model, values), overrides)


def realistic_preset(model, values: Mapping[str, np.ndarray]) -> dict[str, object]:
    """The ``mj_*`` values of ``--mismatch realistic`` (:data:`PRESETS`)."""
    m0 = model.mujoco.mass
    return {"mj_mass": m0 * (1.0 + REALISTIC_MASS_ERROR), "mj_damping": [REALISTIC_DAMPING * m0] * 2,
            "mj_lidar_offset": math.radians(REALISTIC_LIDAR_OFFSET_DEG)}


# ----------------------------------------------------------------------------- the scene
def _scene_symbols(model) -> dict[str, ca.SX]:
    decl, ps = model.mujoco, model.param_set
    missing = [n for n in decl.scene_params if n not in ps or ps[n].role != "scenario"]
    if missing:
        raise DeclarationError(f"MuJoCo plant of {model.name}: scene parameter(s) {missing} are not scenario "
                               "parameters of the model")
    return {n: ca.SX.sym(n, ps[n].size) for n in decl.scene_params}


def _scene_args(model, values: Mapping[str, np.ndarray]) -> list[np.ndarray]:
    return [np.asarray(values[n], float).reshape(-1) for n in model.mujoco.scene_params]


def scene_numeric(model, values: Mapping[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The obstacles of ``model``'s scene at ``values``: (present circles as rows cx, cy, r; boxes as rows
    cx, cy, hx, hy)."""
    syms = _scene_symbols(model)
    sc = model.mujoco.scene(syms)
    rows = lambda items: ca.vertcat(*[ca.vertcat(*it) for it in items]) if items else ca.DM(0, 1)  # noqa: E731
    fn = ca.Function("mujoco_scene", list(syms.values()), [rows(sc.circles), rows(sc.boxes)])
    c, b = (np.asarray(v, float).reshape(-1, 4) for v in fn(*_scene_args(model, values)))
    return c[c[:, 3] > 0.5, :3], b


def signed_distance_function(model) -> ca.Function:
    """``(p, scene parameters...) -> signed distance`` of the declared scene (``lidar.Scene.signed_distance``)."""
    syms = _scene_symbols(model)
    p = ca.SX.sym("p", 2)
    return ca.Function("scene_sd", [p, *syms.values()], [model.mujoco.scene(syms).signed_distance(p)])


def scene_extent(circles: np.ndarray, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The smallest axis-aligned box (lo, hi) holding every obstacle."""
    lo = [c[:2] - c[2] for c in circles] + [b[:2] - b[2:] for b in boxes]
    hi = [c[:2] + c[2] for c in circles] + [b[:2] + b[2:] for b in boxes]
    if not lo:
        return np.zeros(2), np.zeros(2)
    return np.min(lo, axis=0), np.max(hi, axis=0)


def build_mjmodel(circles: np.ndarray, boxes: np.ndarray, mj: Mapping[str, np.ndarray], timestep: float):
    """The compiled ``mujoco.MjModel``: the obstacles as static geoms, the robot on two slide joints."""
    import mujoco

    spec = mujoco.MjSpec()
    G = mujoco.mjtGeom
    for i, (cx, cy, r) in enumerate(circles):
        spec.worldbody.add_geom(name=f"sg_circle{i}", type=G.mjGEOM_CYLINDER, size=[r, OBSTACLE_HALF_HEIGHT, 0.0],
                                pos=[cx, cy, 0.0], contype=0, conaffinity=0)
    for i, (cx, cy, hx, hy) in enumerate(boxes):
        spec.worldbody.add_geom(name=f"sg_box{i}", type=G.mjGEOM_BOX, size=[hx, hy, OBSTACLE_HALF_HEIGHT],
                                pos=[cx, cy, 0.0], contype=0, conaffinity=0)
    body = spec.worldbody.add_body(name=ROBOT_BODY)
    mass = float(mj["mj_mass"][0])
    body.explicitinertial, body.mass = True, mass
    body.inertia = [mass * PROBE_RADIUS ** 2] * 3         # no rotational freedom: any positive inertia
    for name, axis, c in zip(JOINTS, ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]), mj["mj_damping"]):
        body.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis, damping=float(c))
    body.add_geom(name=PROBE_GEOM, type=G.mjGEOM_SPHERE, size=[PROBE_RADIUS, 0.0, 0.0], contype=0, conaffinity=0)
    return compile_spec(spec, (0.0, 0.0, 0.0), timestep, mj, constraints=False, what="the scene")


class MujocoPlanarPlant:
    """The loop-plant interface (``safegen.plants``) over the MuJoCo model of the module docstring."""

    kind = "mujoco"

    def __init__(self, model, values: Mapping[str, np.ndarray], mj: Mapping[str, np.ndarray]):
        import mujoco

        self._mujoco = mujoco
        decl = model.mujoco
        if decl is None or decl.backend != "mujoco_planar":
            raise ParameterError(f"{model.name} has no planar MuJoCo plant")
        self.model, self.decl = model, decl
        self.mj = {k: np.asarray(v) for k, v in mj.items()}
        self.pvals = {p.name: np.asarray(values[p.name], float).copy() for p in model.plant.params}
        self.circles, self.boxes = scene_numeric(model, values)
        h = float(values["control_period"][0]) / int(values["substeps"][0])
        self.m = build_mjmodel(self.circles, self.boxes, self.mj, h)
        self.d = mujoco.MjData(self.m)
        ids = [self.m.joint(j).id for j in JOINTS]
        self.qadr = np.array([self.m.jnt_qposadr[i] for i in ids])
        self.vadr = np.array([self.m.jnt_dofadr[i] for i in ids])
        self.body_id = self.m.body(ROBOT_BODY).id
        self.probe_id = self.m.geom(PROBE_GEOM).id
        self.obstacles = [g for g in range(self.m.ngeom) if g != self.probe_id]
        self.u = np.zeros(2)
        self._lidar_setup(model)
        self.reset(model.initial_state(values))

    def _lidar_setup(self, model) -> None:
        n, sensor = self.decl.n_beams, model.sensor
        if sensor is None:
            if n:
                raise DeclarationError(f"MuJoCo plant of {model.name}: {n} lidar beams declared, the model has no sensor")
            self.n_beams = 0
            return
        if not n or sensor.nmeas != 4 + n:
            raise DeclarationError(f"MuJoCo plant of {model.name}: the sensor gives {sensor.nmeas} values; the MuJoCo "
                                   f"plant measures [x; {n} lidar ranges] (MujocoPlanar.n_beams)")
        missing = [p for p in self.decl.lidar_params if p not in sensor.param_names]
        if missing:
            raise DeclarationError(f"MuJoCo plant of {model.name}: lidar parameter(s) {missing} are not the sensor's")
        self.n_beams = n
        self._sp_index = [sensor.param_names.index(p) for p in self.decl.lidar_params]
        offset = float(self.mj["mj_lidar_offset"][0])
        th = np.array(lidar.beam_angles(n)) + offset
        dirs = lidar.beam_dirs(n) if offset == 0.0 else np.column_stack([np.cos(th), np.sin(th)])
        self._rays = np.column_stack([dirs, np.zeros(n)]).reshape(-1).copy()
        self._noise = lidar.noise_function(n)
        self._geomid = np.zeros(n, np.int32)
        self._dist = np.zeros(n)

    # ------------------------------------------------------------ parameters
    def p(self) -> np.ndarray:
        prm = self.model.plant.params
        return np.concatenate([self.pvals[p.name] for p in prm]) if prm else np.zeros(0)

    def set_param(self, name: str, value) -> None:
        self.pvals[name] = np.asarray(value, float).copy()
        self._apply()

    def disturbance(self) -> np.ndarray:
        """d of vdot = u + d: the sum of the plant parameters of role ``input_disturbance``."""
        d = np.zeros(2)
        for name, _role in self.decl.param_roles:
            d += self.pvals[name]
        return d

    # ------------------------------------------------------------ state
    def reset(self, x0: np.ndarray) -> None:
        mj = self._mujoco
        mj.mj_resetData(self.m, self.d)
        x0 = np.asarray(x0, float)
        self.d.qpos[self.qadr] = x0[:2]
        self.d.qvel[self.vadr] = x0[2:4]
        self.u = np.zeros(2)
        self._apply()
        mj.mj_forward(self.m, self.d)
        self.min_distance, self.collisions, self.distance_checks = np.inf, 0, 0
        self._monitor()

    @property
    def x(self) -> np.ndarray:
        return np.concatenate([self.d.qpos[self.qadr], self.d.qvel[self.vadr]])

    def _apply(self) -> None:
        self.d.qfrc_applied[:] = 0.0
        self.d.qfrc_applied[self.vadr] = self.decl.mass * (self.u + self.disturbance())

    def hold(self, u: np.ndarray) -> None:
        self.u = np.array(u, float)
        self._apply()

    def substep(self, hs: float) -> None:
        self._mujoco.mj_step(self.m, self.d)
        self._mujoco.mj_kinematics(self.m, self.d)     # the probe geom at the new position
        self._monitor()

    def xdot(self) -> np.ndarray:
        """MuJoCo's state derivative at the current state under the applied force."""
        self._mujoco.mj_forward(self.m, self.d)
        return np.concatenate([self.d.qvel[self.vadr], self.d.qacc[self.vadr]])

    def set_state(self, x: np.ndarray) -> None:
        """Place the robot at ``x`` (positions and geoms updated) without touching the monitor's record."""
        self.d.qpos[self.qadr] = x[:2]
        self.d.qvel[self.vadr] = x[2:4]
        self._mujoco.mj_kinematics(self.m, self.d)

    # ------------------------------------------------------------ geometry
    def distance(self) -> float:
        """MuJoCo's distance from the robot's position to the nearest obstacle (< 0 inside one)."""
        gd = self._mujoco.mj_geomDistance
        best = DISTANCE_HORIZON
        for g in self.obstacles:
            best = min(best, gd(self.m, self.d, self.probe_id, g, DISTANCE_HORIZON, None) + PROBE_RADIUS)
        return best

    def _monitor(self) -> None:
        dist = self.distance()
        self.min_distance = min(self.min_distance, dist)
        self.collisions += dist <= 0.0
        self.distance_checks += 1

    def metrics(self) -> dict:
        """MuJoCo's collision monitor over the run so far (for summary.json)."""
        return {"mj_min_distance": float(self.min_distance), "mj_collisions": int(self.collisions),
                "mj_distance_checks": int(self.distance_checks)}

    def true_ranges(self, R: float) -> np.ndarray:
        """MuJoCo's ranges along the beams from the robot's position: the nearest return within R, else R;
        0 on every beam inside an obstacle."""
        if self.distance() <= 0.0:
            return np.zeros(self.n_beams)
        pnt = np.array([self.d.qpos[self.qadr[0]], self.d.qpos[self.qadr[1]], 0.0])
        self._mujoco.mj_multiRay(self.m, self.d, pnt, self._rays, None, 1, self.body_id, self._geomid, self._dist,
                                 None, self.n_beams, R)
        return np.where((self._dist < 0.0) | (self._dist > R), R, self._dist)

    def measure(self, t: float, sp: np.ndarray, w: np.ndarray) -> np.ndarray | None:
        if not self.n_beams:
            return None
        R, sigma, z, orng = (float(sp[i]) for i in self._sp_index)
        r = np.asarray(self._noise(self.true_ranges(R), R, w, sigma, z, orng), float).reshape(-1)
        return np.concatenate([self.x, r])


#: the loop plant of this backend (``safegen.plants.mujoco_backend``)
Plant = MujocoPlanarPlant

#: ``check_dynamics`` samples speeds within +-this [m/s] (the QP keeps |v_i| <= v_max = 1.5 m/s) and commands
#: within +-this [m/s^2] (the input box u_max of Table 4.2)
CHECK_SPEED_SPAN = 2.0
CHECK_COMMAND_SPAN = 20.0
#: positions are sampled within the scene's extent widened by this fraction of the lidar range on each side
#: (so that some beams see nothing)
CHECK_POSITION_MARGIN = 0.5
#: MuJoCo's and the scene's distance are a handful of operations (differences, squares, one square root)
#: on coordinates of magnitude L, each rounding by eps L: they may differ by this many ulp of L
DISTANCE_ULPS = 16


def _sample_positions(model, values, rng, samples: int, R: float) -> np.ndarray:
    circles, boxes = scene_numeric(model, values)
    lo, hi = scene_extent(circles, boxes)
    x0 = model.initial_state(values)[:2]
    lo, hi = np.minimum(lo, x0) - CHECK_POSITION_MARGIN * R, np.maximum(hi, x0) + CHECK_POSITION_MARGIN * R
    return rng.uniform(lo, hi, (samples, 2))


def check_dynamics(model, values: Mapping[str, np.ndarray], mj: Mapping[str, np.ndarray],
                   samples: int = 200, seed: int = 0):
    """MuJoCo's state derivative against the generated plant's at random states (positions over the scene,
    speeds within +-:data:`CHECK_SPEED_SPAN`) and commands (within +-:data:`CHECK_COMMAND_SPAN`)."""
    from ..check import DynamicsCheck
    from .generated import GeneratedPlant

    mjp, gp = MujocoPlanarPlant(model, values, mj), GeneratedPlant(model, values)
    rng = np.random.default_rng(seed)
    worst = (0.0, 0.0)
    for p in _sample_positions(model, values, rng, samples, 1.0):
        x = np.concatenate([p, rng.uniform(-CHECK_SPEED_SPAN, CHECK_SPEED_SPAN, 2)])
        u = rng.uniform(-CHECK_COMMAND_SPAN, CHECK_COMMAND_SPAN, 2)
        mjp.reset(x)
        mjp.hold(u)
        worst = worst_gap([(mjp.xdot(), gp.deriv(x, u, gp.p()))], worst)
    return DynamicsCheck(samples, *worst)


def range_tolerance(scale: float) -> float:
    """How far MuJoCo's and the built-in ray casting may differ [m] in a scene of coordinate magnitude
    ``scale``: a range is a root of s^2 + 2 b s + c = 0 whose coefficients round by eps scale^2; at a
    grazing ray (vanishing discriminant) the root then moves by sqrt(eps scale^2) = sqrt(eps) scale."""
    return math.sqrt(np.finfo(float).eps) * scale


def distance_tolerance(scale: float) -> float:
    """How far MuJoCo's and the scene's distance may differ [m]: :data:`DISTANCE_ULPS` ulp of ``scale``."""
    return DISTANCE_ULPS * np.finfo(float).eps * scale


@dataclass
class SensorCheck:
    """MuJoCo's geometry against the declared scene at random positions: distances (always), lidar ranges
    noise-free and with the declared noise on the same draws (when the model has a lidar)."""

    samples: int
    scale: float
    distance_worst: float
    beams: int = 0
    range_worst: float = 0.0
    inside: int = 0

    @property
    def distance_tol(self) -> float:
        return distance_tolerance(self.scale)

    @property
    def range_tol(self) -> float:
        return range_tolerance(self.scale)

    @property
    def ok(self) -> bool:
        return self.distance_worst <= self.distance_tol and self.range_worst <= self.range_tol

    def lines(self) -> list[str]:
        out = [f"{'ok ' if self.distance_worst <= self.distance_tol else 'BAD'} distance  worst |mujoco - scene| "
               f"{self.distance_worst:.3e} m  (tolerance {DISTANCE_ULPS} ulp of the scene scale {self.scale:g} m: "
               f"{self.distance_tol:.1e} m; {self.inside} of {self.samples} positions inside an obstacle)"]
        if self.beams:
            out.append(f"{'ok ' if self.range_worst <= self.range_tol else 'BAD'} ranges    worst |mujoco - sensor| "
                       f"{self.range_worst:.3e} m over {self.beams} beams, noise-free and with the declared noise "
                       f"(tolerance sqrt(eps) x scale: {self.range_tol:.1e} m)")
        return out


def check_sensor(model, values: Mapping[str, np.ndarray], mj: Mapping[str, np.ndarray],
                 samples: int = 200, seed: int = 0) -> SensorCheck:
    """MuJoCo's distance (``mj_geomDistance``) against the scene's signed distance, and MuJoCo's lidar against
    the built-in sensor (noise-free, then with random draws shared by both), at ``samples`` random positions
    over the scene (speeds random too: the sensor returns the state)."""
    rng = np.random.default_rng(seed)
    mjp = MujocoPlanarPlant(model, values, mj)
    sd = signed_distance_function(model)
    args = _scene_args(model, values)
    sensor = model.sensor if mjp.n_beams else None
    R = float(values[model.mujoco.lidar_params[0]][0]) if sensor is not None else 0.0
    pts = _sample_positions(model, values, rng, samples, max(R, 1.0))
    lo, hi = scene_extent(mjp.circles, mjp.boxes)
    scale = float(max(np.max(np.abs(pts)), np.max(np.abs(lo)), np.max(np.abs(hi)))) + R
    out = SensorCheck(samples, scale, 0.0, mjp.n_beams)
    if sensor is not None:
        fn = sensor.function("sensor", model.plant)
        sp = np.concatenate([np.asarray(values[n], float).reshape(-1) for n in sensor.param_names])
        u, p = np.zeros(model.plant.nu), mjp.p()
    for q in pts:
        x = np.concatenate([q, rng.uniform(-CHECK_SPEED_SPAN, CHECK_SPEED_SPAN, 2)])
        mjp.set_state(x)
        ref = float(sd(q, *args))
        out.inside += ref <= 0.0
        out.distance_worst = max(out.distance_worst, abs(mjp.distance() - min(ref, DISTANCE_HORIZON)))
        if sensor is None:
            continue
        for w in (np.zeros(sensor.nw), rng.standard_normal(sensor.nw)):
            a = mjp.measure(0.0, sp, w)
            b = np.asarray(fn(0.0, x, u, p, sp, w), float).reshape(-1)
            out.range_worst = max(out.range_worst, float(np.max(np.abs(a - b))))
    return out
