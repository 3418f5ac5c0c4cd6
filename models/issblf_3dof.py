"""Scenario ``issblf_3dof`` (Sec. 3.5, in simulation): task-space circle on the 3-DoF LSR arm.

The plant is the LSR arm (``models/lsr3dof.py``: grouped model (A.1) of
``models/urdf/lsr_3dof.urdf``, point ``payload`` at the end effector) with an external joint-torque
pulse ``disturbance_torque`` applied over [disturbance_time, disturbance_time + disturbance_width)
(the stick of Fig. 3.5b), by scenario events on the plant parameter ``tau_ext``.  The controller
measures the end-effector position p = (x, y) (forward kinematics of the true arm, derived from
the URDF) and knows nothing else.

Printed (Sec. 3.5): epsilon = 0.01, L1 = 0.1 I, L2 = 20 I, 1 kHz, x2(0) = 0, u(0) = 0 and
g_bar = [[120, 0, 0], [0, 120, 80]].  Chosen here, and why:

* g_bar: the printed matrix is in the units and frame of the real arm's drive.  For this URDF's arm
  (torque in N m) it is 40-100x larger than the true g = J M^{-1} (entries <= 2.9): sampled over the
  workspace, the smallest real eigenvalue of g g_bar^+ is at most 0.0066, i.e. the incremental loop
  would remove < 0.7 % of the acceleration error per sample (slower than the BLF loop with L2 = 20),
  and near the stretched start it is 0 or negative.  The default is instead a constant gain estimate,
  g_bar = g(q_c) / gbar_gain_fraction with q_c the joint configuration at the circle's centre (one
  identification experiment, computed at declaration from the URDF; the controller never sees the
  model otherwise); ``--set gbar=[120,0,0,0,120,80]`` runs the printed one.
* start: the printed x1(0) = [0.88, 0] is the fully stretched arm for the printed link lengths
  (0.30 + 0.24 + 0.34 = 0.88): the x-row of J vanishes there and no torque accelerates the tip along
  x.  The default starts at a bent configuration q0 whose tip is the circle's first point; ``q0``
  and the circle are parameters.
* reference: p_d = c + r [cos theta(t), sin theta(t)], theta(t) = omega (t - T (1 - e^{-t/T})) (starts
  from rest: the arm starts at rest, as x2(0) = 0 is printed); c = (0.6, 0.1), r = 0.12, omega = 0.5,
  T = 1 s.  The safe set is C = p_d +- buffer with buffer = epsilon = 0.01 (obstacles inflated by
  epsilon, Sec. 3.5).

``issblf_3dof_posture`` is the same scenario with the null-space posture task (not in the dissertation;
``safegen.methods.iss_blf``): the arm has 3 joints for a 2-D task, so one direction of joint motion gets no
feedback from (3.21).  The sensor then also measures [q, q'] (joint-position ranges: the URDF limits +-2.8
rad plus ``JOINT_MARGIN``; speeds: twice the URDF's 3 rad/s), the rest posture is the start q0, and the
gains follow from the joint-space inertia M(q0) (``ch3.posture_gains``: M_p = M(q0), critically damped at
10 rad/s in every joint direction, the sampled loop checked for stability at 1 kHz).
"""
from __future__ import annotations

import dataclasses
from functools import lru_cache

import casadi as ca
import numpy as np

from safegen.params import Param
from safegen.rigidbody.ik import clik
from safegen.rigidbody.robots import PROJECT_URDF_DIR, load_urdf
from safegen.rigidbody.symbolic import SymbolicTree
from safegen.spec import (Departure, Event, Falsification, Monitor, Plant, Scenario, SearchRange,
                          standard_scenario_params)

from . import ch3, lsr3dof

SECTION = "Sec. 3.5"
CENTRE, RADIUS = (0.6, 0.1), 0.12
PRINTED_GBAR = (120.0, 0.0, 0.0, 0.0, 120.0, 80.0)
#: reach 0.30 + 0.24 + 0.34 = 0.88 m (1 m declared); speeds: three joints at the URDF's 3 rad/s move the
#: tip by <= (0.88 + 0.58 + 0.34) 3 = 5.4 m/s (10 declared); accelerations: 1e5 m/s^2, above what the
#: unfiltered differenced-noise variant (torque chatter of ~200 N m per step, README) produces
RANGES = ch3.task_ranges(2, -1.0, 1.0, 10.0, 1e5, "reach 0.88 m; 10 m/s; 1e5 m/s^2 (URDF limits, see source)")
#: the joint-position measurement of the posture variant is plausible within the URDF limits plus this [rad]
JOINT_MARGIN = 0.2
#: ... and its speed within this multiple of the URDF velocity limit
JOINT_SPEED_FACTOR = 2.0


@lru_cache(maxsize=None)
def _arm():
    manip = lsr3dof.manipulator("lsr_3dof_tde")
    urdf = load_urdf(PROJECT_URDF_DIR / "lsr_3dof.urdf")
    _, ee = SymbolicTree.from_model(urdf, manip.q).frame_placement("ee")
    return manip, urdf, ee[:2]


def plant() -> tuple[Plant, ca.SX]:
    """LSR arm + payload + external joint torque tau_ext; returns (plant, end-effector p(x))."""
    manip, _, ee = _arm()
    base = lsr3dof.plant(manip)
    tau = base.u
    tau_ext = ca.SX.sym("tau_ext", 3)
    xdot = ca.substitute(base.xdot, tau, tau + tau_ext)
    prms = (*base.params,
            Param("tau_ext", (0.0, 0.0, 0.0), "N m", "external joint torque (set by the disturbance events)",
                  SECTION, role="plant", size=3))
    pl = Plant("lsr_3dof_disturbed", base.x, tau, xdot, prms, (*base.p_syms, tau_ext),
               state_names=base.state_names, input_names=base.input_names,
               description="3-DoF LSR arm (A.1) with payload and an external torque pulse")
    return pl, ee


@lru_cache(maxsize=None)
def start_configuration() -> np.ndarray:
    """Elbow-up joint angles whose tip is the circle's first point c + (r, 0) (CLIK of the rigid-body layer)."""
    _, urdf, _ = _arm()
    target = np.array([[CENTRE[0] + RADIUS, CENTRE[1], 0.0]])
    res = clik(urdf, "ee", target, np.array([-0.6, 1.2, 0.6]), axes=(0, 1))
    if not res.converged:
        raise AssertionError("IK of the start point failed")
    return res.q[0]


@lru_cache(maxsize=None)
def default_gbar(fraction: float = 0.5) -> tuple[float, ...]:
    """g_bar = g(q_c) / fraction, g = J M^{-1} of the arm (no payload) at the circle centre's IK."""
    manip, urdf, ee = _arm()
    res = clik(urdf, "ee", np.array([[CENTRE[0], CENTRE[1], 0.0]]), start_configuration(), axes=(0, 1))
    th = lsr3dof.theta_true(0.0)
    Mf = ca.Function("M", [manip.q, manip.theta], [manip.M])
    Jf = ca.Function("J", [manip.q], [ca.jacobian(ee, manip.q)])
    qc = res.q[0]
    g = np.asarray(Jf(qc), float) @ np.linalg.inv(np.asarray(Mf(qc, th), float))
    return tuple(np.round(g / fraction, 3).reshape(-1).tolist())


def scenario(ee: ca.SX, x: ca.SX, duration: float = 30.0) -> Scenario:
    t = ca.SX.sym("t")
    c, r, om, T = ca.SX.sym("centre", 2), ca.SX.sym("radius"), ca.SX.sym("omega"), ca.SX.sym("ramp_time")
    th = om * (t - T * (1 - ca.exp(-t / T)))
    pd = c + r * ca.vertcat(ca.cos(th), ca.sin(th))
    ref = ca.SX.sym("ref", 6)
    q0 = start_configuration()
    params = standard_scenario_params(duration, 1e-3, substeps=2, log_every=10) + [
        Param("centre", CENTRE, "m", "circle centre (welding/cutting path)", SECTION, role="scenario", size=2),
        Param("radius", RADIUS, "m", "circle radius", SECTION, role="scenario", positive=True),
        Param("omega", 0.5, "rad/s", "final angular rate on the circle", SECTION, role="scenario"),
        Param("ramp_time", 1.0, "s", "time constant of the smooth start theta' = omega (1 - e^{-t/T})",
              SECTION, role="scenario", positive=True),
        Param("buffer", 0.01, "m", "obstacle inflation epsilon: safe set C = p_d +- buffer", SECTION,
              role="scenario", positive=True),
        Param("q0", tuple(np.round(q0, 12).tolist()), "rad", "initial joint angles (tip at c + (r, 0))", SECTION,
              role="scenario", size=3),
        Param("qd0", (0.0, 0.0, 0.0), "rad/s", "initial joint velocities", SECTION, role="scenario", size=3),
        Param("disturbance_torque", (0.0, 0.0, 0.0), "N m", "external joint torque pulse (the stick of Fig. 3.5)",
              SECTION, role="scenario", size=3),
        Param("disturbance_time", 15.0, "s", "start of the torque pulse", SECTION, role="scenario", low=0.0),
        Param("disturbance_end", 15.5, "s", "end of the torque pulse", SECTION, role="scenario", low=0.0),
        Param("no_torque", (0.0, 0.0, 0.0), "N m", "value of tau_ext after the pulse", SECTION, role="scenario",
              size=3),
        *ch3.sensor_params(SECTION),
    ]
    return Scenario(
        name="issblf_3dof", t=t, reference=pd, ref_order=2, ref_p=(c, r, om, T),
        ref_p_names=("centre", "radius", "omega", "ramp_time"), initial_state=("q0", "qd0"),
        params=tuple(params), x_sym=x, signals=(("e1", ee - ref[:2]), ("p", ee)),
        monitors=(
            Monitor("performance_violations", "e1", "eps_lo", "eps_hi", lower_sign=-1.0,
                    doc="control samples with e1 outside the performance set (3.15)"),
            Monitor("safety_violations", "e1", "buffer", "buffer", lower_sign=-1.0, fine=True,
                    doc="end effector outside the safe set C = p_d +- buffer, on every RK4 sub-step"),
        ),
        events=(Event("disturbance_time", "tau_ext", "disturbance_torque"),
                Event("disturbance_end", "tau_ext", "no_torque")),
        ref_names=("xd", "yd", "xd_d", "yd_d", "xd_dd", "yd_dd"), ref_sym=ref,
    )


#: ``safegen falsify issblf_3dof``: the payload, the torque pulse (the stick of Fig. 3.5b) and the
#: measurement noise that bring the end effector closest to the boundary of the safe set C = p_d +- buffer,
#: checked on every RK4 sub-step (the performance set (3.15) is the same box checked at the samples only)
FALSIFICATION = Falsification(
    "safety_margin",
    (SearchRange("payload", 0.0, 1.0, "the payloads of Sec. 3.5 (0 to 1 kg)"),
     *(SearchRange(f"disturbance_torque[{i}]", -1.5, 1.5, "a push of up to 1.5 N m per joint for 0.5 s, 2.5 times "
                   "the largest command of the undisturbed run (0.6 N m)") for i in range(3)),
     SearchRange("noise_std", 0.0, 2e-4, "position noise up to 2 % of the bound epsilon = 0.01 m"),
     SearchRange("seed", 0, 10000, "the noise realisation")),
    fixed=(("duration", 18.0),),
    doc="the end effector must stay inside C = p_d +- buffer on every RK4 sub-step (safety_margin > 0); 18 s "
        "hold the ramp, the pulse at 15-15.5 s and 2.5 s of recovery")


def posture_defaults(h: float = 1e-3) -> dict:
    """The posture variant's gains from the joint-space inertia at the start q0 (``ch3.posture_gains``)."""
    manip, _, _ = _arm()
    Mf = ca.Function("M", [manip.q, manip.theta], [manip.M])
    M0 = np.asarray(Mf(start_configuration(), lsr3dof.theta_true(0.0)), float)
    return ch3.posture_gains(M0, h)


def joint_ranges(ranges):
    """``ranges`` extended by the plausible [q, q'] of the posture variant (URDF limits, see the module doc)."""
    _, urdf, _ = _arm()
    lo, hi = np.asarray(urdf.lowerPositionLimit, float), np.asarray(urdf.upperPositionLimit, float)
    return ch3.with_joint_ranges(ranges, lo - JOINT_MARGIN, hi + JOINT_MARGIN,
                                 JOINT_SPEED_FACTOR * np.asarray(urdf.velocityLimit, float),
                                 f"joints: URDF limits + {JOINT_MARGIN} rad, {JOINT_SPEED_FACTOR:g} x URDF speeds")


def issblf_3dof(posture: bool = False, name: str = "issblf_3dof"):
    """The scenario of the module doc; ``posture``: with the null-space posture task (``issblf_3dof_posture``)."""
    pl, ee = plant()
    x = ca.SX.sym("x", pl.nx)
    sc = scenario(ca.substitute(ee, pl.x, x), x)
    sc = dataclasses.replace(sc, name=name) if name != sc.name else sc
    n = pl.nu
    sensor = ch3.task_sensor(pl, ee, ("px", "py"), joints=n if posture else 0)
    extra = {}
    if posture:
        extra = dict(posture_defaults(), q_rest=tuple(np.round(start_configuration(), 12)))
    ctrl = ch3.controller(2, n, gbar=default_gbar(), L1=0.1, L2=20.0, eps=0.01, tde_source=0, **extra)
    title = "ISS-PS-BLF task-space circle on the 3-DoF LSR arm" + (" with a null-space posture task" if posture
                                                                    else "")
    return ch3.Ch3Model(name=name, title=title,
                        section=SECTION, plant=pl, controller=ctrl, scenario=sc, sensor=sensor,
                        input_ranges=joint_ranges(RANGES) if posture else RANGES, notes=__doc__,
                        mujoco=lsr3dof.mujoco(("tau_ext", "joint_torque")), falsification=FALSIFICATION,
                        departures=(Departure("g_bar is derived from this arm's inertia at the circle's centre; the "
                                              "printed matrix is in the real arm's drive units and ends this run "
                                              "with outside_set at 4.1 s", "--set gbar=[120,0,0,0,120,80]"),))


def issblf_3dof_posture():
    """``issblf_3dof`` with the null-space posture task (module doc)."""
    return issblf_3dof(posture=True, name="issblf_3dof_posture")
