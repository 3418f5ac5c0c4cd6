"""Scenario ``issblf_quadrotor`` (Sec. 3.4.2): safe flight through a seeded column field.

* Vehicle: mass and inertia of the hector quadrotor of example-robot-data (parsed by Pinocchio:
  1.477 kg, I = diag(0.01152, 0.01152, 0.0218) kg m^2); dynamics (A.4) in Z-Y-X Euler angles
  (``rigidbody/quadrotor.py``); an optional wind gust (force ``gust_force`` over
  [gust_time, gust_end), events on the plant parameter ``wind``).
* Controller (printed): ISS-PS-BLF position loop with epsilon = 0.05 per axis, g_bar = 6.5 I,
  L1 = 0.25 I, L2 = 8 I, p(0) = [1, 0, 5], 1 kHz; the decoupling (A.8)-(A.10); attitude by
  incremental dynamic inversion (not printed: g_att = 2 diag(1/I) -- half the true inverse inertia at
  hover, a constant gain estimate; kp_att = 40000, kd_att = 400, i.e. 200 rad/s critically damped:
  with 20 rad/s the attitude lag makes five of six seeded runs leave the 5 cm set).
* u_0 of the position loop is the realised pseudo-control T_(k-1) R(eta_k) e3 (see
  ``methods/iss_blf_quadrotor.py``); the planner limits the reference to ``speed`` and 1 m/s^2.
* Environment: ``n_obstacles`` vertical columns, radii 0.3-0.8 m, centres uniform in
  [3, 17] x [-4, 4] m, drawn from ``seed`` (never within 1.5 m of start or goal); goal [19, 0, 6].
* Planner (``codegen/planning.py``, the dissertation uses a reachable-set planner): grid A* on the
  columns inflated by the tube radius r = d_q + sqrt(3) epsilon + margin (d_q = 0.27 m printed,
  margin 0.1 m: a box error |e1_i| < epsilon keeps the centre within sqrt(3) epsilon of p_d, so the
  rotors stay clear of every column), line-of-sight shortcuts, min-jerk timing at peak speed
  ``speed`` along the straight segments (the reference stops at each waypoint).  Waypoints, segment
  times and obstacles are scenario parameters derived from ``seed`` (a new seed needs no rebuild;
  explicit ``--set`` values win).
* Safety: ``safety_violations`` counts RK4 sub-steps where the clearance min_k(|p_xy - c_k| - r_k) - d_q
  (or the height above ground minus d_q) is <= 0 -- rotor disc touching a column; performance as
  in every chapter-3 scenario.
"""
from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from safegen import planning
from safegen.methods.iss_blf_quadrotor import IssBlfQuadrotorController
from safegen.params import Param
from safegen.rigidbody import quadrotor
from safegen.rigidbody.robots import rigid_body
from safegen.spec import (Claim, Event, InputRanges, Monitor, MujocoFreeBody, Plant, Scenario, Sensor,
                          standard_scenario_params)

from . import ch3

SECTION = "Sec. 3.4.2"
K_WP = 12          # waypoint capacity of the reference
N_OBS = 14         # obstacle capacity
D_Q = 0.27         # centre of mass to rotor centre [m] (printed)
EPS = 0.05
START, GOAL = (1.0, 0.0, 5.0), (19.0, 0.0, 6.0)
MARGIN = 0.1


@lru_cache(maxsize=None)
def vehicle():
    m, _, inertia = rigid_body("hector")
    return m, inertia


def plant() -> Plant:
    m, inertia = vehicle()
    wind = ca.SX.sym("wind", 3)
    x, u, xdot = quadrotor.dynamics(m, inertia, wind=wind)
    prm = (Param("wind", (0.0, 0.0, 0.0), "N", "wind force on the vehicle (world frame; set by the gust events)",
                 SECTION, role="plant", size=3),)
    names = ("x", "y", "z", "phi", "theta", "psi", "xd", "yd", "zd", "phid", "thetad", "psid")
    return Plant("hector_quadrotor", x, u, xdot, prm, (wind,), state_names=names,
                 input_names=("T", "tau_x", "tau_y", "tau_z"),
                 description="quadrotor (A.4), hector mass/inertia from example-robot-data")


def sensor(pl: Plant) -> Sensor:
    """[zeta + s_p w, zeta', zeta'', eta + s_a w, eta', eta''] of the true vehicle."""
    t = ca.SX.sym("t")
    w = ca.SX.sym("w", 6)
    sp, sa = ca.SX.sym("noise_std"), ca.SX.sym("noise_std_att")
    zeta, eta, zeta_d, eta_d = pl.x[0:3], pl.x[3:6], pl.x[6:9], pl.x[9:12]
    zeta_dd, eta_dd = pl.xdot[6:9], pl.xdot[9:12]
    expr = ca.vertcat(zeta + sp * w[:3], zeta_d, zeta_dd, eta + sa * w[3:], eta_d, eta_dd)
    # the same along any plant's state derivative (an external plant, e.g. MuJoCo)
    xdot = ca.SX.sym("xdot", pl.nx)
    expr_of_xdot = ca.vertcat(zeta + sp * w[:3], zeta_d, xdot[6:9], eta + sa * w[3:], eta_d, xdot[9:12])
    names = tuple(f"{a}{s}" for s in ("", "_d", "_dd") for a in "xyz") + \
        tuple(f"{a}{s}" for s in ("", "_d", "_dd") for a in ("phi", "theta", "psi"))
    names = names[:9] + names[9:]
    return Sensor(expr=expr, t=t, names=names, noise=w, param_names=("noise_std", "noise_std_att"),
                  param_syms=(sp, sa), xdot=xdot, expr_of_xdot=expr_of_xdot,
                  description="position, attitude (noisy), rates and accelerations")


def mujoco(obstacles: bool = True) -> MujocoFreeBody:
    """The vehicle as a MuJoCo free body (``safegen run --plant mujoco``): the same mass and inertia, the
    rotor disc of radius d_q, with ``obstacles`` the column field and the ground as collision geometry."""
    m, inertia = vehicle()
    return MujocoFreeBody(mass=float(m), inertia=tuple(np.asarray(inertia, float).reshape(-1).tolist()),
                          param_roles=(("wind", "world_force"),), gravity=(0.0, 0.0, -quadrotor.GRAVITY),
                          radius=D_Q, radius_param="d_q" if obstacles else None,
                          obstacles=("obstacle_centres", "obstacle_radii") if obstacles else None,
                          ground=obstacles, name="hector quadrotor")


def input_ranges() -> InputRanges:
    """Physical ranges of [zeta, zeta', zeta'', eta, eta', eta''] and of the reference [zeta_d, ', '']:
    positions: the planner's area [0, 20] x [-6, 6] m widened by 20 m, height -2..30 m; speeds 30 m/s
    (the runs: <= 1.2); accelerations +-16 g, an accelerometer's full scale (the runs: <= 20 m/s^2);
    Euler angles within one turn.  Rates 1e4 rad/s and angular accelerations 1e7 rad/s^2: the simulated
    vehicle has no rotor limits, and the failing variant with the printed delayed pair (tde_sync = 0 on
    filtered noisy differences) spins up to 700 rad/s and 4e5 rad/s^2 before its numeric_failure, a
    figure these bounds must not change."""
    g16 = 16 * 9.81
    lo = (-20.0, -26.0, -2.0, -30.0, -30.0, -30.0, -g16, -g16, -g16)
    hi = (40.0, 26.0, 30.0, 30.0, 30.0, 30.0, g16, g16, g16)
    att = (2 * np.pi,) * 3 + (1e4,) * 3 + (1e7,) * 3
    return InputRanges((*lo, *(-a for a in att)), (*hi, *att), lo, hi,
                       "planner area + 20 m, 30 m/s, 16 g; angles one turn, 1e4 rad/s, 1e7 rad/s^2 (see source)")


def tube_radius(eps: float) -> float:
    return D_Q + np.sqrt(3.0) * eps + MARGIN


def environment(seed: int, start=START, goal=GOAL, eps: float = EPS, speed: float = 1.0, count: int = 10,
                field: planning.Field | None = None) -> dict:
    """Obstacles and planned reference of one environment (scenario parameter values): the seeded
    field, or ``field`` if given (explicit obstacles)."""
    if field is None:
        field = planning.obstacle_field(seed, count, (3.0, 17.0), (-4.0, 4.0), (0.3, 0.8),
                                        [np.asarray(start), np.asarray(goal)], 1.5)
    wps, seg, clear = planning.plan(np.asarray(start), np.asarray(goal), field, tube_radius(eps),
                                    ((0.0, 20.0), (-6.0, 6.0)), K_WP, speed, hover=5.0)
    k = len(field.radii)
    centres = np.full((N_OBS, 2), -100.0)        # unused slots: far away, zero radius
    radii = np.zeros(N_OBS)
    centres[:k], radii[:k] = field.centres, field.radii
    return {"obstacle_centres": centres.reshape(-1), "obstacle_radii": radii,
            "waypoints": wps.T.reshape(-1, order="F"), "segment_time": seg,
            "duration": float(np.sum(seg)), "planned_clearance": clear}


def scenario(x: ca.SX) -> Scenario:
    t = ca.SX.sym("t")
    wp, seg = ca.SX.sym("waypoints", 3 * K_WP), ca.SX.sym("segment_time", K_WP - 1)
    pd = planning.reference_expression(t, wp, seg, K_WP)
    ref = ca.SX.sym("ref", 9)
    oc, orad = ca.SX.sym("obstacle_centres", 2 * N_OBS), ca.SX.sym("obstacle_radii", N_OBS)
    dq = ca.SX.sym("d_q")
    clear = x[2] - dq
    for k in range(N_OBS):
        clear = ca.fmin(clear, ca.sqrt((x[0] - oc[2 * k])**2 + (x[1] - oc[2 * k + 1])**2) - orad[k] - dq)
    env = environment(1)
    params = standard_scenario_params(env["duration"], 1e-3, substeps=2, log_every=20) + [
        Param("seed", 1, "-", "obstacle field and measurement-noise seed", SECTION, role="scenario", integer=True,
              low=0),
        Param("n_obstacles", 10, "-", f"columns in the field (capacity {N_OBS})", SECTION, role="scenario",
              integer=True, low=0, high=N_OBS),
        Param("speed", 1.0, "m/s", "peak reference speed on each segment", SECTION, role="scenario", positive=True),
        Param("goal", GOAL, "m", "target position", SECTION, role="scenario", size=3),
        Param("goal_tolerance", 0.1, "m", "goal reached when |p(T) - goal| <= this", SECTION, role="scenario",
              positive=True),
        Param("p0", START, "m", "initial position p(0) (printed)", SECTION, role="scenario", size=3),
        Param("eta0", (0.0, 0.0, 0.0), "rad", "initial Euler angles", SECTION, role="scenario", size=3),
        Param("v0", (0.0, 0.0, 0.0), "m/s", "initial velocity", SECTION, role="scenario", size=3),
        Param("w0", (0.0, 0.0, 0.0), "rad/s", "initial Euler-angle rates", SECTION, role="scenario", size=3),
        Param("waypoints", tuple(env["waypoints"]), "m", f"planned waypoints (3 x {K_WP}, column-major; "
              "derived from seed)", SECTION, role="scenario", size=3 * K_WP),
        Param("segment_time", tuple(env["segment_time"]), "s", "duration of each min-jerk segment (derived)",
              SECTION, role="scenario", size=K_WP - 1, check=lambda a: None if np.all(np.asarray(a) > 0)
              else "all entries must be > 0"),
        Param("obstacle_centres", tuple(env["obstacle_centres"]), "m",
              f"column centres (2 x {N_OBS}, derived from seed)", SECTION, role="scenario", size=2 * N_OBS),
        Param("obstacle_radii", tuple(env["obstacle_radii"]), "m", "column radii (derived from seed)", SECTION,
              role="scenario", size=N_OBS, check=lambda a: None if np.all(np.asarray(a) >= 0) else "must be >= 0"),
        Param("d_q", D_Q, "m", "centre of mass to rotor centre (printed)", SECTION, role="scenario", positive=True),
        Param("clearance_zero", 0.0, "m", "lower bound of the clearance monitor", SECTION, role="scenario"),
        Param("clearance_inf", 1e9, "m", "upper bound of the clearance monitor", SECTION, role="scenario"),
        Param("gust_force", (0.0, 0.0, 0.0), "N", "wind gust force", SECTION, role="scenario", size=3),
        Param("gust_time", 10.0, "s", "gust start", SECTION, role="scenario", low=0.0),
        Param("gust_end", 13.0, "s", "gust end", SECTION, role="scenario", low=0.0),
        Param("calm", (0.0, 0.0, 0.0), "N", "wind after the gust", SECTION, role="scenario", size=3),
        Param("noise_std", 0.0, "m", "position measurement noise (standard deviation)", SECTION, role="scenario",
              low=0.0),
        Param("noise_std_att", 0.0, "rad", "attitude measurement noise (standard deviation)", SECTION,
              role="scenario", low=0.0),
    ]
    return Scenario(
        name="issblf_quadrotor", t=t, reference=pd, ref_order=2, ref_p=(wp, seg),
        ref_p_names=("waypoints", "segment_time"), initial_state=("p0", "eta0", "v0", "w0"),
        params=tuple(params), x_sym=x,
        signals=(("e1", x[:3] - ref[:3]), ("clearance", clear)),
        signal_param_names=("obstacle_centres", "obstacle_radii", "d_q"), signal_param_syms=(oc, orad, dq),
        monitors=(
            Monitor("performance_violations", "e1", "eps_lo", "eps_hi", lower_sign=-1.0,
                    doc="control samples with e1 outside the performance set (3.15)"),
            Monitor("safety_violations", "clearance", "clearance_zero", "clearance_inf", fine=True,
                    doc="rotor disc touching a column or the ground, on every RK4 sub-step"),
        ),
        events=(Event("gust_time", "wind", "gust_force"), Event("gust_end", "wind", "calm")),
        ref_names=tuple(f"{a}d{s}" for s in ("", "_d", "_dd") for a in "xyz"), ref_sym=ref,
    )


DERIVED = ("obstacle_centres", "obstacle_radii", "waypoints", "segment_time", "duration")


def derived_environment(values, overrides) -> dict:
    """Obstacles (from ``seed``, unless given), plan and duration, unless set explicitly."""
    if all(n in overrides for n in DERIVED):
        return {}
    field = None
    if "obstacle_centres" in overrides or "obstacle_radii" in overrides:
        keep = values["obstacle_radii"] > 0
        field = planning.Field(values["obstacle_centres"].reshape(-1, 2)[keep], values["obstacle_radii"][keep])
    env = environment(int(values["seed"][0]), start=values["p0"], goal=values["goal"],
                      eps=float(np.max(np.concatenate([values["eps_lo"], values["eps_hi"]]))),
                      speed=float(values["speed"][0]), count=int(values["n_obstacles"][0]), field=field)
    return {k: v for k, v in env.items() if k in DERIVED and k not in overrides}


def issblf_quadrotor():
    pl = plant()
    x = ca.SX.sym("x", pl.nx)
    sc = scenario(x)
    m, inertia = vehicle()
    ctrl = IssBlfQuadrotorController(gbar=np.diag([6.5] * 3), L1=0.25, L2=8.0, eps=EPS,
                                     gbar_att=np.diag(2.0 / np.diag(inertia)), kp_att=40000.0, kd_att=400.0)
    model = ch3.Ch3Model(name="issblf_quadrotor", title="ISS-PS-BLF position + INDI attitude: quadrotor through a "
                         "seeded column field", section=SECTION, plant=pl, controller=ctrl, scenario=sc,
                         sensor=sensor(pl), input_ranges=input_ranges(), notes=__doc__, mujoco=mujoco(),
                         claims=(Claim("the quadrotor reaches the goal through the column field", "goal_reached", "==",
                                       1.0, "Sec. 3.4.2"),
                                 Claim("no collision: the rotor disc keeps clear of every column", "min_clearance", ">",
                                       0.0, "Sec. 3.4.2")))
    return ch3.with_derived(model, derived_environment)
