"""The chapter-3 controller (ISS-PS-BLF on the time-delay incremental system, Sec. 3.5) in task space on
any fixed-base serial robot: the recipe ``safegen new iss_blf`` declares a user's robot with.

Choices (the same as the LSR scenario ``issblf_3dof``, derived for the robot instead of printed):

* plant: Pinocchio model -> base-parameter rigid-body dynamics with viscous friction (the URDF's
  ``<dynamics damping>``) and gravity, at the URDF's true parameters; RK4 sub-steps for the fastest
  friction pole (``blf_cl_robots``);
* task: the position of the end-effector frame, in the world axes the arm can move it along at the
  start configuration (rank of the Jacobian's rows: x-y for a planar arm, x-y-z for a spatial one);
* reference: a circle of radius ``radius`` in the first two task axes around the end effector's position
  at the best-conditioned (largest smallest singular value of J) of sampled configurations near the middle
  of the joint ranges, started from rest (theta(t) = omega (t - T (1 - e^{-t/T}))); the arm
  starts at rest where the circle starts (closed-loop IK of the rigid-body layer);
* start: the drives hold the arm at rest, so the first increment starts from the holding torque (gravity
  at q0, ``u_init``; an arm under gravity starting from u = 0 falls out of the 1 cm set within 0.1 s);
* controller: the printed gains of Sec. 3.5 (L1 = 0.1, L2 = 20, epsilon = 0.01 m, 1 kHz), the constant
  input-matrix estimate g_bar = g(q_c) / 0.5 with g = J M^-1 at the circle centre (one identification
  experiment: the controller never sees the model otherwise); the safe set C = p_d +- buffer;
* redundancy: with more joints than task axes (n > m) the null space of g_bar gets no feedback from (3.21)
  and gravity drags it (measured on xarm7 without it: out of the 1 cm set after 3.4 s), so the null-space
  posture task of ``safegen.methods.iss_blf`` is on: the sensor also measures [q, q'], the rest posture is the
  start q0, and the gains follow from the joint-space inertia M(q0) (``ch3.posture_gains``: M_p = M(q0),
  critically damped at 10 rad/s in every joint direction, the sampled loop checked for stability at the
  control period); plausible joint
  measurements: the URDF limits plus ``JOINT_MARGIN`` (``UNLIMITED_JOINT_RANGE`` for a joint without limits),
  speeds within twice the URDF velocity limits.  A joint that does not move the end effector (a zero column
  of J at the centre, e.g. a flange rotating about an axis through the frame) gets a zero column of g_bar:
  its torque moves the point only through the inertia coupling, whose sign changes as the joint turns
  (xarm7's joint7: g_bar entries up to 16 against 18 for the wrist joints, and without the rule the
  joint spins up to 6 rad/s within 4.5 s); the posture task alone holds it.  With n = m there is no
  null space and nothing is added;
* ranges: positions within the reach (the largest distance of the frame from the base over random
  configurations) plus 0.1 m, speeds within the URDF velocity limits times the largest Jacobian column
  norm, accelerations 1e5 m/s^2 (as ``issblf_3dof``).
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from safegen.params import Param
from safegen.rigidbody import robots
from safegen.rigidbody.ik import clik
from safegen.rigidbody.symbolic import SymbolicTree
from safegen.spec import Monitor, Scenario, standard_scenario_params

from . import ch3
from .blf_cl_robots import plant_substeps, rigid_body_plant, robot_dynamics

SECTION = "Sec. 3.5"
#: the task uses a world axis when its Jacobian row has at least this norm at the start [m/rad]
AXIS_TOL = 1e-6
#: g_bar = g(q_c) / GBAR_FRACTION (as issblf_3dof: the estimate over-estimates g twice)
GBAR_FRACTION = 0.5
#: plausible task acceleration [m/s^2] (as issblf_3dof)
ACC_MAX = 1e5
#: configurations sampled for the reach and speed ranges
RANGE_SAMPLES = 200
#: the plant's sub-steps are derived over the centre configuration +- this [rad] (the circle stays near it)
SUBSTEP_SPREAD = 0.3
#: the circle's centre is the best-conditioned of RANGE_SAMPLES configurations within this fraction of each
#: joint's half range around its middle (a stretched arm at mid-range is singular)
CENTRE_SPREAD = 0.5
#: the joint-position measurement of the posture task is plausible within the URDF limits plus this [rad]
JOINT_MARGIN = 0.1
#: ... or within +- this for a joint without limits (no physical bound; it only catches corrupted data) [rad]
UNLIMITED_JOINT_RANGE = 100.0
#: ... and its speed within this multiple of the URDF velocity limit
JOINT_SPEED_FACTOR = 2.0


def task_axes(model, frame: str, q: np.ndarray) -> tuple[int, ...]:
    """The world axes along which the joints move the frame at ``q`` (rows of the Jacobian that are not 0)."""
    import pinocchio as pin

    data = model.createData()
    fid = model.getFrameId(frame)
    J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)[:3]
    return tuple(i for i in range(3) if np.linalg.norm(J[i]) > AXIS_TOL)


def mid_range(model) -> tuple[np.ndarray, np.ndarray]:
    """The middle and half width of each joint's range (a joint without limits: 0 +- pi)."""
    lo, hi = robots.sampling_limits(model)
    return 0.5 * (lo + hi), 0.5 * (hi - lo)


def generic_task_axes(model, frame: str, rng: np.random.Generator) -> tuple[int, ...]:
    """:func:`task_axes` at a random configuration near the middle of the ranges (a stretched arm at
    mid-range is singular and would hide an axis)."""
    q_mid, half = mid_range(model)
    return task_axes(model, frame, q_mid + CENTRE_SPREAD * half * rng.uniform(-1, 1, model.nv))


def joint_position_ranges(model) -> tuple[np.ndarray, np.ndarray]:
    """Plausible joint positions: the URDF limits plus JOINT_MARGIN, +- UNLIMITED_JOINT_RANGE without limits."""
    lo = np.array(model.lowerPositionLimit, float)
    hi = np.array(model.upperPositionLimit, float)
    proper = np.isfinite(lo) & np.isfinite(hi) & (lo < hi)
    return (np.where(proper, lo - JOINT_MARGIN, -UNLIMITED_JOINT_RANGE),
            np.where(proper, hi + JOINT_MARGIN, UNLIMITED_JOINT_RANGE))


def chapter3_model(name: str, pin_model, ee: str, *, radius: float = 0.05, omega: float = 0.5,
                   ramp_time: float = 1.0, duration: float = 30.0, control_period: float = 1e-3,
                   title: str | None = None, notes: str | None = None):
    """The ISS-PS-BLF task-space circle on ``pin_model`` with end-effector frame ``ee`` (module docstring)."""
    import pinocchio as pin

    if not pin_model.existFrame(ee):
        raise ValueError(f"{name}: the robot has no frame {ee!r}")
    model, manip, _, theta_b = robot_dynamics(name, pin_model)
    n = manip.n
    q_mid, half = mid_range(model)
    rng = np.random.default_rng(0)
    axes = generic_task_axes(model, ee, rng)
    m = len(axes)
    if m < 2 or m > n:
        raise ValueError(f"{name}: the frame {ee!r} moves along {m} world axes; the circle needs 2 to {n}")
    _, p_world = SymbolicTree.from_model(model, manip.q).frame_placement(ee)
    p_task = ca.vertcat(*[p_world[i] for i in axes])
    Jf = ca.Function("J", [manip.q], [ca.jacobian(p_task, manip.q)])
    # the circle's centre: the best-conditioned configuration near the middle of the ranges
    cands = q_mid + CENTRE_SPREAD * half * rng.uniform(-1, 1, (RANGE_SAMPLES, n))
    q_centre = max(cands, key=lambda q: np.linalg.svd(np.asarray(Jf(q), float), compute_uv=False)[-1])
    data = model.createData()
    pin.framesForwardKinematics(model, data, q_centre)
    centre = np.array(data.oMf[model.getFrameId(ee)].translation, float)    # a copy: data is reused below
    start = centre.copy()
    start[axes[0]] += radius
    ik0 = clik(model, ee, start[None, :], q_centre, axes=axes)
    ikc = clik(model, ee, centre[None, :], q_centre, axes=axes)
    if not (ik0.converged and ikc.converged):
        raise ValueError(f"{name}: the circle of radius {radius} m around the end effector at mid-range is not "
                         "reachable; give a smaller radius")
    q0, qc = ik0.q[0], ikc.q[0]
    # g_bar = J M^-1 / fraction at the circle centre
    Mf = ca.Function("M", [manip.q, manip.theta], [manip.M])
    Jc = np.asarray(Jf(qc), float)
    g = Jc @ np.linalg.inv(np.asarray(Mf(qc, theta_b), float))
    # a joint that does not move the point (zero Jacobian column, e.g. a flange about an axis through it)
    # accelerates it only through the inertia coupling, whose sign changes as the joint turns: its g_bar
    # column is 0, so the increments never command it and the posture task alone holds it (module doc)
    g[:, np.linalg.norm(Jc, axis=0) <= AXIS_TOL] = 0.0
    gbar = tuple(np.round(g / GBAR_FRACTION, 6).reshape(-1).tolist())
    # ranges from the reach and the speeds
    reach, speed = 0.0, 0.0
    for q in robots.random_configuration(model, rng, RANGE_SAMPLES):
        pin.framesForwardKinematics(model, data, q)
        reach = max(reach, float(np.abs(data.oMf[model.getFrameId(ee)].translation).max()))
        Jq = np.asarray(Jf(q), float)
        speed = max(speed, float(np.abs(Jq).sum(axis=1).max() * np.max(model.velocityLimit)))
    ranges = ch3.task_ranges(m, -(reach + 0.1), reach + 0.1, 2.0 * speed, ACC_MAX,
                             f"reach {reach:.3g} m + 0.1 m; speeds 2 x {speed:.3g} m/s (URDF velocity limits); "
                             f"{ACC_MAX:g} m/s^2")
    plant = rigid_body_plant(manip, theta_b)
    x = ca.SX.sym("x", plant.nx)
    ee_of_x = ca.substitute(p_task, manip.q, x[:n])
    names = tuple("xyz"[i] for i in axes)
    scen = _scenario(name, ee_of_x, x, m, centre[list(axes)], radius, omega, ramp_time, q0, duration,
                     control_period, plant_substeps(model, q_centre, np.full(n, SUBSTEP_SPREAD), control_period))
    posture = n > m     # a null space the task does not control (module doc)
    sensor = ch3.task_sensor(plant, ca.substitute(p_task, manip.q, plant.x[:n]), names, joints=n if posture else 0)
    # the drives hold the arm at rest before the controller takes over: its first increment starts from the
    # holding torque (gravity at q0, what the drives report), not from 0 (an arm under gravity would fall)
    u_hold = tuple(np.round(pin.computeGeneralizedGravity(model, model.createData(), q0), 9).tolist())
    extra = {}
    if posture:
        extra = dict(ch3.posture_gains(np.asarray(Mf(q0, theta_b), float), control_period),
                     q_rest=tuple(np.round(q0, 12).tolist()))
        ranges = ch3.with_joint_ranges(ranges, *joint_position_ranges(model),
                                       JOINT_SPEED_FACTOR * np.asarray(model.velocityLimit, float),
                                       f"joints: URDF limits + {JOINT_MARGIN} rad, {JOINT_SPEED_FACTOR:g} x URDF speeds")
    ctrl = ch3.controller(m, n, gbar=gbar, L1=0.1, L2=20.0, eps=0.01, tde_source=0, u_init=u_hold, **extra)
    return ch3.Ch3Model(name=name, title=title or f"ISS-PS-BLF task-space circle on {name}", section=SECTION,
                        plant=plant, controller=ctrl, scenario=scen, sensor=sensor, input_ranges=ranges,
                        notes=notes or "see models/iss_blf_robots.py for every choice")


def _scenario(name, ee, x, m, centre, radius, omega, ramp_time, q0, duration, h, substeps) -> Scenario:
    t = ca.SX.sym("t")
    c, r, om, T = ca.SX.sym("centre", m), ca.SX.sym("radius"), ca.SX.sym("omega"), ca.SX.sym("ramp_time")
    th = om * (t - T * (1 - ca.exp(-t / T)))
    circle = ca.vertcat(r * ca.cos(th), r * ca.sin(th), *([0] * (m - 2)))
    pd = c + circle
    ref = ca.SX.sym("ref", 3 * m)
    n = len(q0)
    params = standard_scenario_params(duration, h, substeps=substeps, log_every=10) + [
        Param("centre", tuple(np.round(centre, 9).tolist()), "m", "circle centre (the end effector at mid-range)",
              SECTION, role="scenario", size=m),
        Param("radius", radius, "m", "circle radius", SECTION, role="scenario", positive=True),
        Param("omega", omega, "rad/s", "final angular rate on the circle", SECTION, role="scenario"),
        Param("ramp_time", ramp_time, "s", "time constant of the smooth start theta' = omega (1 - e^{-t/T})",
              SECTION, role="scenario", positive=True),
        Param("buffer", 0.01, "m", "safe set C = p_d +- buffer", SECTION, role="scenario", positive=True),
        Param("q0", tuple(np.round(q0, 12).tolist()), "rad", "initial joint angles (tip at the circle's start)",
              SECTION, role="scenario", size=n),
        Param("qd0", (0.0,) * n, "rad/s", "initial joint velocities", SECTION, role="scenario", size=n),
        *ch3.sensor_params(SECTION),
    ]
    return Scenario(
        name=name, t=t, reference=pd, ref_order=2, ref_p=(c, r, om, T),
        ref_p_names=("centre", "radius", "omega", "ramp_time"), initial_state=("q0", "qd0"),
        params=tuple(params), x_sym=x, signals=(("e1", ee - ref[:m]), ("p", ee)),
        monitors=(
            Monitor("performance_violations", "e1", "eps_lo", "eps_hi", lower_sign=-1.0,
                    doc="control samples with e1 outside the performance set (3.15)"),
            Monitor("safety_violations", "e1", "buffer", "buffer", lower_sign=-1.0, fine=True,
                    doc="end effector outside the safe set C = p_d +- buffer, on every RK4 sub-step"),
        ),
        ref_names=tuple(f"{a}d" for a in "xyz"[:m]) + tuple(f"{a}d_d" for a in "xyz"[:m])
        + tuple(f"{a}d_dd" for a in "xyz"[:m]), ref_sym=ref,
    )
