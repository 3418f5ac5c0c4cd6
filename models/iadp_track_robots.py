"""The chapter-7 controller (decoupled incremental tracking with parallel critics, Sec. 7.5) in joint space
on any fixed-base serial robot: the recipe ``safegen new iadp_track`` declares a user's robot with.

Choices (the gains are those printed for Sec. 7.5; the rest is derived for the robot):

* plant: Pinocchio model -> base-parameter rigid-body dynamics with viscous friction and gravity, at the
  URDF's true parameters; RK4 sub-steps for the fastest friction pole (``blf_cl_robots``);
* reference: q_d,i(t) = q_start,i + k_i (1 - cos(omega_i t)), the printed (1 + sin(t/2 - pi/2)) k_p shape
  (from rest) around the middle of each joint's range, q_start = q_mid - k;
* g_bar_i = the largest row sum sum_j |(M(q)^-1)_ij| over the reference range: the joints are coupled
  through M^-1, and the incremental loop contracts when the eigenvalues of M^-1 G_bar^-1 lie in (0, 2)
  (Remark 7.1 for one joint: |1 - g_i / g_bar_i| < 1); they are real and positive (similar to the
  symmetric G_bar^-1/2 M^-1 G_bar^-1/2) and, by Gershgorin's theorem on G_bar^-1 M^-1, at most 1;
* learned-increment bound: beta_i = BETA_ACCELERATION / g_bar_i per joint.  The printed beta = 0.1 N m
  goes with the printed g_bar of 40-54 rad/(s^2 N m): the learned increment may change a joint's
  acceleration by at most 0.1 x 54 = 5.4 rad/s^2 per sample.  One beta for every joint of a real arm gives
  its light wrist (g_bar ~ 7600 on xarm7) 760 rad/s^2 per sample, and the run diverges within 2 s;
* start: at rest at q_start, the first increment from the holding torque (gravity at q_start, as the drives
  report it; from u = 0 an arm under gravity falls);
* sets: the tracking-error monitor records max |e1|; the safety monitor counts samples outside the URDF's
  joint limits; the plausible ranges are the limits plus 0.2 rad, 3x the velocity limits and 5e3 rad/s^2;
  the command is saturated at the URDF's effort limits.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from safegen.methods.iadp import IadpTrackController
from safegen.params import Param
from safegen.rigidbody import robots
from safegen.spec import CommandLimits, InputRanges, Model, Monitor, Scenario, standard_scenario_params

from . import ch3
from .blf_cl_robots import plant_substeps, rigid_body_plant, robot_dynamics

SECTION = "Sec. 7.5"
#: configurations sampled for g_bar
SAMPLES = 200
#: plausible joint acceleration [rad/s^2] (as iadp_track_3dof)
ACC_MAX = 5e3
#: the printed learned-increment bound beta [N m] and the largest printed g_bar [rad/(s^2 N m)] (Sec. 7.5)
PRINTED_BETA, PRINTED_GBAR_MAX = 0.1, 54.0
#: the acceleration change per sample the learned increment may make, beta_i g_bar_i [rad/s^2]
BETA_ACCELERATION = PRINTED_BETA * PRINTED_GBAR_MAX


def chapter7_model(name: str, pin_model, q_mid, amp, omega, *, duration: float = 20.0,
                   control_period: float = 1e-3, title: str | None = None, notes: str | None = None) -> Model:
    """Decoupled incremental tracking on ``pin_model`` (module docstring); ``amp`` is k (the reference
    spans q_mid +- k)."""
    import pinocchio as pin

    model, manip, _, theta_b = robot_dynamics(name, pin_model)
    n = manip.n
    q_mid, k, w = (np.asarray(v, float).reshape(-1) for v in (q_mid, amp, omega))
    q_start = q_mid - k
    data = model.createData()
    rng = np.random.default_rng(0)
    gmax = np.zeros(n)
    inverses = []
    for _ in range(SAMPLES):
        inverses.append(np.linalg.inv(robots.mass_matrix(model, data, q_mid + k * rng.uniform(-1, 1, n))))
        gmax = np.maximum(gmax, np.abs(inverses[-1]).sum(axis=1))
    # the slowest direction of the incremental loop: the fraction of its error one sample removes
    slowest = min(float(np.linalg.eigvals(Mi / gmax[None, :]).real.min()) for Mi in inverses)
    u_hold = np.asarray(pin.computeGeneralizedGravity(model, model.createData(), q_start), float)
    plant = rigid_body_plant(manip, theta_b)
    lo, hi = np.asarray(model.lowerPositionLimit, float), np.asarray(model.upperPositionLimit, float)
    x = ca.SX.sym("x", plant.nx)
    names = tuple(f"q{i + 1}" for i in range(n))
    scen = _scenario(name, x, n, q_start, k, w, lo, hi, duration, control_period,
                     plant_substeps(model, q_mid, k, control_period))
    ctrl = IadpTrackController(n, joint_names=names, gbar=tuple(np.round(gmax, 6).tolist()), k1=8.0, k2=8.0,
                               Q=(300.0, 40000.0), cbar=200.0, beta=tuple(np.round(BETA_ACCELERATION / gmax, 9).tolist()), Gamma=(100.0, 4.0, 0.1, 16.0) * n, kt=0.2,
                               ke=0.01, P=10, record_every=10, tde_source=1, P_max=20,
                               u_init=tuple(np.round(u_hold, 9).tolist()))
    vmax = 3.0 * np.asarray(model.velocityLimit, float)
    bound_lo = tuple(lo - 0.2) + tuple(-vmax) + (-ACC_MAX,) * n
    bound_hi = tuple(hi + 0.2) + tuple(vmax) + (ACC_MAX,) * n
    ranges = InputRanges(bound_lo, bound_hi, bound_lo, bound_hi,
                         doc="URDF joint limits + 0.2 rad, 3x the URDF velocity limits, 5e3 rad/s^2")
    effort = np.asarray(model.effortLimit, float)
    limits = CommandLimits(tuple(-effort), tuple(effort), "N m", "URDF effort limits")
    sensor = ch3.task_sensor(plant, plant.x[:n], names)
    return Model(name=name, title=title or f"decoupled incremental tracking with parallel critics on {name}",
                 section=SECTION, plant=plant, controller=ctrl, scenario=scen, sensor=sensor, input_ranges=ranges,
                 command_limits=limits,
                 notes=(notes or "see models/iadp_track_robots.py for every choice")
                 + f"; the slowest incremental direction removes {slowest:.2g} of its error per sample "
                   "(smallest eigenvalue of M^-1 G_bar^-1 over the reference range)")


def _scenario(name, x, n, q_start, k, w, lo, hi, duration, h, substeps) -> Scenario:
    t = ca.SX.sym("t")
    qs, ks, ws = ca.SX.sym("q_start", n), ca.SX.sym("k_ref", n), ca.SX.sym("omega_ref", n)
    qd = qs + ks * (1.0 - ca.cos(ws * t))
    ref = ca.SX.sym("ref", 3 * n)
    params = standard_scenario_params(duration, h, substeps=substeps, log_every=10) + [
        Param("q_start", tuple(np.round(q_start, 9).tolist()), "rad", "reference start q_d(0) = q_mid - k", SECTION,
              role="scenario", size=n),
        Param("k_ref", tuple(np.round(k, 9).tolist()), "rad", "reference amplitude k: q_d in [q_start, q_start + 2k]",
              SECTION, role="scenario", size=n),
        Param("omega_ref", tuple(np.round(w, 9).tolist()), "rad/s", "reference frequency per joint", SECTION,
              role="scenario", size=n),
        Param("q0", tuple(np.round(q_start, 9).tolist()), "rad", "initial joint angles (the reference start)",
              SECTION, role="scenario", size=n),
        Param("qd0", (0.0,) * n, "rad/s", "initial joint velocities", SECTION, role="scenario", size=n),
        Param("joint_lo", tuple(lo.tolist()), "rad", "lower joint limits (URDF): the safety set", SECTION,
              role="scenario", size=n),
        Param("joint_hi", tuple(hi.tolist()), "rad", "upper joint limits (URDF): the safety set", SECTION,
              role="scenario", size=n),
        Param("error_bound", 1e3, "rad", "bound of the tracking-error monitor (records max |e1|)", SECTION,
              role="scenario", positive=True),
        *ch3.sensor_params(SECTION),
    ]
    return Scenario(name=name, t=t, reference=qd, ref_order=2, ref_p=(qs, ks, ws),
                    ref_p_names=("q_start", "k_ref", "omega_ref"), initial_state=("q0", "qd0"), params=tuple(params),
                    x_sym=x, signals=(("e1", x[:n] - ref[:n]), ("q", x[:n])),
                    monitors=(Monitor("tracking_error", "e1", "error_bound", "error_bound", lower_sign=-1.0,
                                      doc="joint tracking error (records max |e1| per joint)"),
                              Monitor("safety_violations", "q", "joint_lo", "joint_hi", fine=True,
                                      doc="joint angles outside the URDF limits, on every RK4 sub-step")),
                    ref_names=tuple(f"qd{i + 1}" for i in range(n)) + tuple(f"qd{i + 1}_d" for i in range(n))
                    + tuple(f"qd{i + 1}_dd" for i in range(n)), ref_sym=ref)
