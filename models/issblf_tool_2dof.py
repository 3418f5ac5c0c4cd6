"""Scenario ``issblf_tool_2dof`` (Sec. 3.4.1): a planar 2-DoF arm holding an unknown, drifting tool.

The controller knows neither the arm (kinematics, dynamics) nor the tool: it measures the tool-tip
position p (and, with ``tde_source = 0``, its velocity and acceleration) and commands joint torques
through the incremental system with the printed g_bar = diag(10, 10).

Declared here (the dissertation cites the arm's model [79] without numbers):

* arm: ``models/urdf/planar_2dof.urdf`` (l1 = 1.2 m, l2 = 1.0 m, 1.0 / 0.6 kg rods, viscous
  friction 0.2 N m s/rad, gravity in the plane), dynamics by Pinocchio -> symbolic ABA;
* tool: massless, length l_t and grasp angle q_t relative to link 2, plant states with
  l_t' = -tool_length_rate, q_t' = -tool_angle_rate (l_t = l_t0 - 0.0002 t, q_t = q_t0 - 0.002 t as
  printed); tip p = wrist + l_t [cos(q1 + q2 + q_t), sin(q1 + q2 + q_t)];
* tasks (printed): circles of radius 0.2 m, c = (2.1, 0), (2.3, 0.1), (2.3, 0.6), (2, 0.9) with tools
  (l_t0, q_t0) = (0.2, pi/6), (0.4, pi/4), (0.6, pi/3), (0.8, pi/2); ``task`` selects centre and tool
  (explicit ``--set centre=...`` etc. override the task's values);
* reference p_d = c + r [cos(omega t + phase), sin(omega t + phase)] with phase = 0 (p_d(0) = c + (r, 0)):
  with q(0) = 0 the initial error e1(0) = p(0) - p_d(0) is then inside the printed bound 0.3 for all
  four tasks (task 1: (0.273 -> 0.073, 0.1) ...; the declaration refuses an initial error outside the
  set); omega = 0.5 rad/s (not printed);
* safe set C = p_d +- buffer with the planner's buffer epsilon = 0.3 (Sec. 3.4.1), checked on
  every RK4 sub-step; q(0) = 0, tau(0) = 0, g_bar = diag(10, 10), L1 = I, L2 = 2 I, 1 kHz (printed).
"""
from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from safegen.params import Param
from safegen.rigidbody.robots import PROJECT_URDF_DIR, load_urdf
from safegen.rigidbody.symbolic import SymbolicTree, manipulator_from_pinocchio, true_parameters
from safegen.spec import (Claim, CommandLimits, Monitor, MujocoArm, MujocoTool, Plant, Scenario,
                          standard_scenario_params)

from . import ch3

TASKS = {
    1: {"centre": (2.1, 0.0), "tool_length0": 0.2, "tool_angle0": np.pi / 6},
    2: {"centre": (2.3, 0.1), "tool_length0": 0.4, "tool_angle0": np.pi / 4},
    3: {"centre": (2.3, 0.6), "tool_length0": 0.6, "tool_angle0": np.pi / 3},
    4: {"centre": (2.0, 0.9), "tool_length0": 0.8, "tool_angle0": np.pi / 2},
}
SECTION = "Sec. 3.4.1"
#: reach l1 + l2 + longest tool = 1.2 + 1.0 + 0.8 = 3 m (+0.5 m); speeds: both joints at the URDF's 5 rad/s
#: move the tip by <= 2 x 3 m x 5 rad/s = 30 m/s (50 declared); accelerations: the URDF's 100 N m on the
#: lighter link (I ~ 0.2 kg m^2) gives ~500 rad/s^2, ~1.5e3 m/s^2 at 3 m (1e4 declared)
RANGES = ch3.task_ranges(2, -3.5, 3.5, 50.0, 1e4, "reach 3 m + 0.5 m; 50 m/s; 1e4 m/s^2 (URDF limits, see source)")


@lru_cache(maxsize=None)
def arm():
    """(pin model, manipulator, true theta, symbolic wrist position) of the planar arm."""
    model = load_urdf(PROJECT_URDF_DIR / "planar_2dof.urdf")
    model.gravity.linear = np.array([0.0, -9.81, 0.0])      # vertical plane of motion
    manip = manipulator_from_pinocchio(model, "planar_2dof", friction="viscous", gravity=True)
    theta = true_parameters(model, "viscous")
    tree = SymbolicTree.from_model(model, manip.q)
    _, wrist = tree.frame_placement("wrist")
    return model, manip, theta, wrist[:2]


def plant() -> tuple[Plant, ca.SX]:
    """The arm with its tool as one plant; returns (plant, tool-tip position p(x))."""
    _, manip, theta, wrist = arm()
    lt, qt = ca.SX.sym("lt"), ca.SX.sym("qt")
    tau = ca.SX.sym("tau", 2)
    rate_l, rate_q = ca.SX.sym("tool_length_rate"), ca.SX.sym("tool_angle_rate")
    qdd = ca.substitute(manip.forward_dynamics(tau), manip.theta, ca.DM(theta))
    x = ca.vertcat(manip.q, manip.qd, lt, qt)
    xdot = ca.vertcat(manip.qd, qdd, -rate_l, -rate_q)
    phi = manip.q[0] + manip.q[1] + qt
    tip = wrist + lt * ca.vertcat(ca.cos(phi), ca.sin(phi))
    prms = (
        Param("tool_length_rate", 0.0002, "m/s", "tool wear: l_t = l_t0 - rate t", SECTION, role="plant"),
        Param("tool_angle_rate", 0.002, "rad/s", "grasp slip: q_t = q_t0 - rate t", SECTION, role="plant"),
    )
    pl = Plant("planar_2dof_tool", x, tau, xdot, prms, (rate_l, rate_q),
               state_names=("q1", "q2", "qd1", "qd2", "lt", "qt"), input_names=("tau1", "tau2"),
               description="planar 2-DoF arm (vertical plane) + massless drifting tool")
    return pl, tip


def scenario(tip: ca.SX, x: ca.SX, duration: float = 60.0) -> Scenario:
    """The tool task; ``tip`` is the tool-tip position in the scenario's state symbol ``x``."""
    t = ca.SX.sym("t")
    c, r, om, ph = ca.SX.sym("centre", 2), ca.SX.sym("radius"), ca.SX.sym("omega"), ca.SX.sym("phase")
    pd = c + r * ca.vertcat(ca.cos(om * t + ph), ca.sin(om * t + ph))
    ref = ca.SX.sym("ref", 6)
    task1 = TASKS[1]
    params = standard_scenario_params(duration, 1e-3, substeps=2, log_every=10) + [
        Param("task", 1, "-", "task of Sec. 3.4.1 (1-4): selects centre, tool_length0 and tool_angle0",
              SECTION, role="scenario", integer=True, low=1, high=4),
        Param("centre", task1["centre"], "m", "circle centre c (default: the task's)", SECTION, role="scenario",
              size=2),
        Param("radius", 0.2, "m", "circle radius r", SECTION, role="scenario", positive=True),
        Param("omega", 0.5, "rad/s", "angular rate of the reference on the circle (not printed)", SECTION,
              role="scenario"),
        Param("phase", 0.0, "rad", "phase of p_d(0) on the circle (0: p_d(0) = c + (r, 0))", SECTION,
              role="scenario"),
        Param("buffer", 0.3, "m", "planner's obstacle buffer epsilon: safe set C = p_d +- buffer", SECTION,
              role="scenario", positive=True),
        Param("q0", (0.0, 0.0), "rad", "initial joint angles q(0)", SECTION, role="scenario", size=2),
        Param("qd0", (0.0, 0.0), "rad/s", "initial joint velocities", SECTION, role="scenario", size=2),
        Param("tool_length0", task1["tool_length0"], "m", "initial tool length l_t0 (default: the task's)",
              SECTION, role="scenario", positive=True),
        Param("tool_angle0", task1["tool_angle0"], "rad", "initial grasp angle q_t0 (default: the task's)",
              SECTION, role="scenario"),
        *ch3.sensor_params(SECTION),
    ]
    return Scenario(
        name="issblf_tool_2dof", t=t, reference=pd, ref_order=2, ref_p=(c, r, om, ph),
        ref_p_names=("centre", "radius", "omega", "phase"),
        initial_state=("q0", "qd0", "tool_length0", "tool_angle0"), params=tuple(params), x_sym=x,
        signals=(("e1", tip - ref[:2]), ("p", tip)),
        monitors=(
            Monitor("performance_violations", "e1", "eps_lo", "eps_hi", lower_sign=-1.0,
                    doc="control samples with e1 outside the performance set (3.15)"),
            Monitor("safety_violations", "e1", "buffer", "buffer", lower_sign=-1.0, fine=True,
                    doc="tool tip outside the safe set C = p_d +- buffer, on every RK4 sub-step"),
        ),
        ref_names=("xd", "yd", "xd_d", "yd_d", "xd_dd", "yd_dd"), ref_sym=ref,
    )


def issblf_tool_2dof():
    pl, tip_expr = plant()
    x = ca.SX.sym("x", pl.nx)   # the scenario's signals are expressions of its own state symbol
    sc = scenario(ca.substitute(tip_expr, pl.x, x), x)
    sensor = ch3.task_sensor(pl, tip_expr, ("px", "py"))
    ctrl = ch3.controller(2, 2, gbar=(10.0, 0.0, 0.0, 10.0), L1=1.0, L2=2.0, eps=0.3, tde_source=0)
    model = ch3.Ch3Model(name="issblf_tool_2dof", title="ISS-PS-BLF on a 2-DoF arm with an unknown drifting tool",
                         section=SECTION, plant=pl, controller=ctrl, scenario=sc, sensor=sensor,
                         input_ranges=RANGES, notes=__doc__,
                         command_limits=CommandLimits((-100.0, -100.0), (100.0, 100.0), "N m",
                                                      "URDF effort limit 100 N m per joint"),
                         claims=(Claim("after the start transient the tool tip follows the circle (Fig. 3.6)",
                                       "max_abs_tracking_error_second_half", "<", 0.01, "Sec. 3.4.1",
                                       "the print shows the errors; the 1 cm bound is this reproduction's figure"),
                                 Claim("the time-delay estimation is stable: spectral radius of I - g g_bar^+ below 1",
                                       "tde_spectral_radius_task", "<", 1.0, "Lemma 3.1")),
                         mujoco=MujocoArm(urdf=str(PROJECT_URDF_DIR / "planar_2dof.urdf"), joints=("joint1", "joint2"),
                                          param_roles=(("tool_length_rate", "extra_state_rate"),
                                                       ("tool_angle_rate", "extra_state_rate")),
                                          ee_link="wrist", gravity=(0.0, -9.81, 0.0),
                                          tool=MujocoTool(parent="wrist", angle_state="qt", length_state="lt"),
                                          notes="the tool is a massless MuJoCo body on the wrist (a hinge for its "
                                                "grasp angle, a slide for its length, following the drifting "
                                                "tool states); the measured tip is MuJoCo's"))
    return ch3.with_tasks(model, TASKS)
