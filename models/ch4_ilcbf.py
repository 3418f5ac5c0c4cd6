"""Chapter-4 IL-CBF scenarios: the outdoor field of Sec. 4.6.2 / Table 4.2 and the maze of Sec. 4.6.3 / Table 4.3.

The robot (4.1) carries the 360-degree lidar of ``safegen/lidar.py`` (``n_beams`` beams, range
``lidar_range`` = 4 m = the GD-CLF horizon of Table 4.2, Gaussian range noise ``range_sigma``, outliers
with probability 1 - Phi(``outlier_z``)); the controller (``methods/ilcbf.py``) receives
``[p, v, r_0..r_{N-1}]`` and knows nothing of the geometry.  The true barrier of the ``barrier``
monitor is the signed distance to the nearest obstacle, checked on every RK4 sub-step.

* ``ilcbf_outdoor``: circles on a jittered 8 x 8 lattice of pitch 1.5 m over [0, 12]^2 (presence 55 %,
  jitter +-0.1 m, radius 0.2..0.45 m, so every gap between circles is >= 0.4 m), drawn from ``seed``
  by the exact Park-Miller generator of ``lidar.outdoor_field``; circles within 0.6 m of p0 or p_d are
  removed.  p0 = [2, 4], v0 = [1, 1], p_d = [10, 10] (Table 4.2).
* ``ilcbf_maze``: a 24 m x 20 m maze of 0.3 m thick walls (``MAZE_WALLS``); p0 = [2, 2], v0 = 0,
  p_d = [22, 18] (Table 4.3).  ``seed`` drives only the sensor noise there.
"""
from __future__ import annotations

import casadi as ca

from safegen import lidar
from safegen.methods.ilcbf import IlcbfController
from safegen.params import Param
from safegen.spec import Claim, Departure, Falsification, Model, Monitor, SearchRange, Sensor

from .ch4 import (RANGE_MARGIN, barrier_monitor_params, goal_scenario, known_dynamics, mobile_robot, planar_mujoco,
                  robot_ranges)

N_BEAMS = 72
K_MAX = 4
LIDAR_RANGE = 4.0
#: plausible speed per axis: the QP (4.12) keeps |v_i| <= v_max = 1.5 m/s at every sample; the sensor horizon
#: rule (4.6) with the default u_max = 20 m/s^2 admits a v_max of 10 m/s per axis only for il_range >= 7.1 m
V_PLAUSIBLE = 10.0
OUTDOOR_FIELD = lidar.FieldSpec(origin=(0.0, 0.0), nx=8, ny=8, pitch=1.5, jitter=0.1, r_min=0.2, r_max=0.45,
                                density=0.55, clearance=0.6)
_T = 0.3  # wall thickness
#: maze walls (x0, y0, x1, y1): outer frame, then the inner walls (three rooms joined by doors)
MAZE_WALLS = (
    (0.0, 0.0, 24.0, _T), (0.0, 20.0 - _T, 24.0, 20.0), (0.0, 0.0, _T, 20.0), (24.0 - _T, 0.0, 24.0, 20.0),
    (8.0, 0.0, 8.0 + _T, 12.0), (8.0, 15.0, 8.0 + _T, 20.0),          # room 1 | room 2, door y in [12, 15]
    (16.0, 5.0, 16.0 + _T, 20.0), (16.0, 0.0, 16.0 + _T, 2.0),        # room 2 | room 3, door y in [2, 5]
    (16.0, 10.0, 21.0, 10.0 + _T),                                    # room 3: partition, pass at x > 21
    (3.0, 7.0, 6.0, 7.0 + _T), (11.0, 9.0, 13.0, 9.0 + _T),           # free-standing shelves
)


def _lidar_params(section: str) -> list[Param]:
    return [
        Param("seed", 1, "-", "seed of the sensor noise (and of the outdoor obstacle field)", section,
              role="scenario", integer=True, low=0, high=2 ** 31 - 2),
        Param("lidar_range", LIDAR_RANGE, "m", "lidar range (no return within it reads lidar_range); S_r of the GD-CLF data",
              "Table 4.2", role="scenario", positive=True),
        Param("range_sigma", 0.005, "m", "standard deviation of the Gaussian range noise", "(4.7)", role="scenario",
              low=0.0),
        Param("outlier_z", 2.5, "-", "a beam is an outlier when a standard normal draw exceeds this "
              "(probability 1 - Phi(outlier_z), 0.6 % at 2.5)", "Sec. 4.2", role="scenario"),
        Param("outlier_range", 0.5, "m", "outlier ranges lie in (0, outlier_range]", "Sec. 4.2", role="scenario",
              positive=True),
    ]


def _sensor(plant, scene_of, extra_syms) -> Sensor:
    """The lidar of ``lidar.sensor_function`` (a loop over beams and obstacles in the generated C)."""
    base = ("seed", "lidar_range", "range_sigma", "outlier_z", "outlier_range")
    syms = {n: ca.SX.sym(n) for n in base}
    syms.update({n: ca.SX.sym(n, s.numel()) for n, s in extra_syms.items()})
    sp = ca.vertcat(*syms.values())
    scene = scene_of(syms)
    circles_fn = None
    if scene.circles:
        circles_fn = ca.Function("lidar_circles", [sp], [ca.horzcat(*[ca.vertcat(*c) for c in scene.circles])])
    fn = lidar.sensor_function(N_BEAMS, plant.nx, plant.nu, plant.np_, int(sp.numel()), circles_fn,
                               len(scene.circles), scene.boxes)
    names = tuple(plant.state_names) + tuple(f"r{i}" for i in range(N_BEAMS))
    return Sensor(ca.SX(0, 1), ca.SX.sym("t"), names, noise=ca.SX.sym("w", 3 * N_BEAMS), param_names=tuple(syms),
                  param_syms=tuple(syms.values()), fn=fn,
                  description=f"state + {N_BEAMS}-beam 360-degree lidar ranges (lidar.py)")


def _controller(plant) -> IlcbfController:
    return IlcbfController(x=plant.x, u=plant.u, xdot=known_dynamics(plant), n_beams=N_BEAMS, k_max=K_MAX)


def _ranges(world_lo, world_hi, margin: float, why: str):
    """Input ranges of the lidar robot: positions in the world box plus ``margin``, |v_i| <= V_PLAUSIBLE,
    ranges in [0, LIDAR_RANGE] (no return reads LIDAR_RANGE, a return inside an obstacle 0, noisy returns
    are clipped to [0, LIDAR_RANGE] and outliers lie in (0, outlier_range]: lidar.py)."""
    lo = [a - margin for a in world_lo]
    hi = [b + margin for b in world_hi]
    return robot_ranges(lo, hi, V_PLAUSIBLE, (0.0,) * N_BEAMS, (LIDAR_RANGE,) * N_BEAMS,
                        doc=f"positions: {why}; |v_i| <= {V_PLAUSIBLE:g} m/s (the QP keeps |v_i| <= v_max); "
                            f"lidar ranges in [0, {LIDAR_RANGE:g} m], the sensor's range")


def _model(name, title, section, scene_of, scene_syms, *, duration, p0, v0, p_d, notes, ranges, departures=(),
           falsification=None) -> Model:
    plant = mobile_robot()
    sig_syms = {n: ca.SX.sym(n, s.numel()) for n, s in scene_syms.items()}
    sig_seed = ca.SX.sym("seed")
    sig_scene = scene_of({"seed": sig_seed, **sig_syms})

    def barrier(x, r):
        return ("barrier", sig_scene.signed_distance(x[:2]))

    sig_params = (("seed", sig_seed),) + tuple(sig_syms.items())
    scen = goal_scenario(
        name, duration=duration, p0=p0, v0=v0, p_d=p_d, goal_tol=0.2,
        extra=[*_lidar_params(section), *barrier_monitor_params(section)], signals=[barrier],
        signal_params=sig_params, section=section,
        monitors=(Monitor("barrier", "barrier", "barrier_lo", "barrier_hi", fine=True,
                          doc="signed distance to the nearest obstacle <= 0 (collision), at samples and every "
                              "RK4 sub-step"),))
    sensor = _sensor(plant, scene_of, scene_syms)
    return Model(name=name, title=title, section=section, plant=plant, controller=_controller(plant), scenario=scen,
                 sensor=sensor, notes=notes, input_ranges=ranges, departures=tuple(departures),
                 falsification=falsification,
                 mujoco=planar_mujoco(scene_of, ("seed", *scene_syms), N_BEAMS),
                 claims=(Claim("the robot reaches the goal", "goal_reached", "==", 1.0, section),
                         Claim("no collision", "collisions", "==", 0.0, section)))


def _outdoor_scene(syms):
    return lidar.outdoor_field(OUTDOOR_FIELD, syms["seed"], syms["p0"], syms["p_d"])


def _maze_scene(syms):
    return lidar.Scene(boxes=lidar.boxes_from_walls(MAZE_WALLS))


def ilcbf_outdoor() -> Model:
    return _model("ilcbf_outdoor", "IL-CBFs from lidar + GD-CLF subgoals, QP (4.12), seeded outdoor field",
                  "Sec. 4.6.2", _outdoor_scene, {"p0": ca.SX(2, 1), "p_d": ca.SX(2, 1)}, duration=40.0,
                  p0=(2.0, 4.0), v0=(1.0, 1.0), p_d=(10.0, 10.0),
                  notes=f"obstacle field from `seed` (lidar.outdoor_field, min gap {OUTDOOR_FIELD.min_gap:.2f} m)",
                  ranges=_outdoor_ranges(40.0), falsification=OUTDOOR_FALSIFICATION)


#: ``safegen falsify ilcbf_outdoor``: the obstacle field and the start that bring the robot closest to an
#: obstacle (the field keeps OUTDOOR_FIELD.clearance free around p0 and p_d whatever they are)
OUTDOOR_FALSIFICATION = Falsification(
    "min_barrier",
    (SearchRange("seed", 1, 100000, "the obstacle field (and the sensor noise)"),
     SearchRange("p0[0]", 0.5, 5.0, "a start in the field's lower-left 4.5 m x 4.5 m, as the printed [2, 4]"),
     SearchRange("p0[1]", 0.5, 5.0, "a start in the field's lower-left 4.5 m x 4.5 m")),
    doc="the signed distance to the nearest obstacle must stay positive on every RK4 sub-step (min_barrier > 0)")


def _outdoor_ranges(duration: float):
    """The field [0, nx pitch] x [0, ny pitch] plus RANGE_MARGIN times the distance the robot can cover in the
    run at the velocity box v_max = 1.5 m/s (an open field: nothing stops it at the edge)."""
    f = OUTDOOR_FIELD
    reach = RANGE_MARGIN * 1.5 * duration
    return _ranges(f.origin, (f.origin[0] + f.nx * f.pitch, f.origin[1] + f.ny * f.pitch), reach,
                   f"the field plus {reach:g} m ({RANGE_MARGIN:g} x v_max x {duration:g} s)")


def ilcbf_maze() -> Model:
    return _model("ilcbf_maze", "IL-CBFs from lidar + GD-CLF subgoals, QP (4.12), maze", "Sec. 4.6.3",
                  _maze_scene, {}, duration=200.0, p0=(2.0, 2.0), v0=(0.0, 0.0), p_d=(22.0, 18.0),
                  notes="maze walls in models/ch4_ilcbf.py MAZE_WALLS; seed drives the sensor noise only",
                  ranges=_ranges((0.0, 0.0), (24.0, 20.0), 2.0, "inside the outer walls [0, 24] x [0, 20] plus 2 m"),
                  departures=(Departure("Algorithm 3 remembers visited subgoals and gives up a subgoal after a "
                                        "timeout; as printed it has neither", "--set sub_memory=0 --set subgoal_timeout=0"),))
