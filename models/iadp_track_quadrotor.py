"""``iadp_track_quadrotor`` (Sec. 7.6): decoupled incremental tracking with six parallel critics on the hector
quadrotor (App. A.2; method ``iadp_track_quadrotor``, ``codegen/methods/iadp_quadrotor.py``).

* Vehicle: the plant and sensor of ``issblf_quadrotor`` (dynamics (A.4) in Z-Y-X Euler angles, hector mass
  1.477 kg and inertia diag(0.01152, 0.01152, 0.0218) kg m^2 via Pinocchio; the sensor gives [zeta, zeta',
  zeta'', eta, eta', eta''] of the true vehicle, optional noise).  No ground is modelled.
* Reference: the printed spiral "x_r = [3/(10 sin t), cos t, t/(10 pi), 0]" is garbled (3/(10 sin t) is
  singular at t = 0); used here: zeta_d = [0.3 sin t, cos t, t/(10 pi)], psi_d = 0, t in [0, 50] s
  (``spiral_amplitude``, ``spiral_rate``, ``climb_rate`` are parameters).
* Printed and used (Table 7.2): zeta(0) = [0.1, 1.1, 0] (the print's xi(0)), eta(0) = 0, Q_i = diag(1, 1),
  cbar_i = 4, beta = 0.1, k_t = 1, k_e = 0.01, P = 6, Gamma_i = 0.01 I, W_i(0) = 0, k_i1 = k_i2 = 3 for the
  translational subsystems; Phi_i as in Sec. 7.5.
  u(0) = [0, 0, 0.5] is read as the pseudo-control U(0), i.e. T_init = 0.5 N.
* Not printed: the sampling rate (1 kHz used, as Sec. 7.5), v(0) = 0, record_every = 10 steps.
* Changed from the print, measured (``--set gbar=[300,300,300,60000,60000,60000]`` etc. restores it):
  g_bar = 2/m for the translational and 2/J_jj for the rotational subsystems (a constant gain estimate at
  hover: each sample removes half of the acceleration error, as ``issblf_quadrotor``'s INDI).  The printed
  300 is 443x this vehicle's 1/m = 0.677 1/kg: a learned increment Delta_u_b is then compensated by the
  time-delay loop only after ~440 samples, i.e. it is integrated with a ~440x gain, and the run failed
  (U_3 <= 0) at 18.1 s; with the zero critic as well (12.7 s).  The printed 60000 is 691x 1/J_11.  The
  rotational subsystems use k_1 = 40000, k_2 = 400 (200 rad/s, critically damped, the chapter-3 finding that
  the attitude loop must be much faster than the position loop); printed k = 3 / 3 for all six.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from safegen.methods.iadp_quadrotor import IadpTrackQuadController
from safegen.params import Param
from safegen.spec import InputRanges, Model, Monitor, Scenario, standard_scenario_params

from . import issblf_quadrotor as iq

SECTION = "Sec. 7.6"
PRINTED_GBAR = (300.0, 300.0, 300.0, 60000.0, 60000.0, 60000.0)

#: Physically possible [zeta, zeta', zeta'', eta, eta', eta''] and reference [zeta_d, zeta_d', zeta_d'']:
#: a flight volume of +-50 m around the start, 30 m/s, 100 m/s^2 (10 g); roll and yaw +-2 pi (a flip, an
#: unwrapped yaw), pitch +-pi/2 (the Z-Y-X singularity); rates +-35 rad/s (the 2000 deg/s full scale of a
#: MEMS gyro); angular accelerations +-1e4 rad/s^2.  No actuator limits are declared: measured, the
#: nominal attitude gains command 28 N m of roll torque at the start (2.4e3 rad/s^2 over J_xx), beyond
#: any real motor set of this vehicle, so real limits would change the Sec. 7.6 figures.  Measured
#: (nominal, policy 1, zero critic, tde_source = 1): max |zeta| 1.59 m, |zeta'| 1.04 m/s, |zeta''| 4.5 m/s^2,
#: |eta| 0.13 rad, |eta'| 7.5 rad/s, |eta''| 2441 rad/s^2; the spiral stays below 1.6 m, 1 m/s, 1 m/s^2.
_ANG = (2 * np.pi, np.pi / 2, 2 * np.pi)
QUAD_RANGES = InputRanges.symmetric((50.0,) * 3 + (30.0,) * 3 + (100.0,) * 3 + _ANG + (35.0,) * 3 + (1e4,) * 3,
                                    (50.0,) * 3 + (30.0,) * 3 + (100.0,) * 3,
                                    doc="+-50 m flight volume, 30 m/s, 10 g, MEMS gyro 35 rad/s, 1e4 rad/s^2")


def scenario(x: ca.SX) -> Scenario:
    t = ca.SX.sym("t")
    amp, om, climb = ca.SX.sym("spiral_amplitude", 2), ca.SX.sym("spiral_rate"), ca.SX.sym("climb_rate")
    pd = ca.vertcat(amp[0] * ca.sin(om * t), amp[1] * ca.cos(om * t), climb * t)
    ref = ca.SX.sym("ref", 9)
    params = standard_scenario_params(50.0, 1e-3, substeps=2, log_every=20) + [
        Param("spiral_amplitude", (0.3, 1.0), "m", "x and y amplitudes of the spiral (0.3 sin t, cos t)", SECTION,
              role="scenario", size=2),
        Param("spiral_rate", 1.0, "rad/s", "angular rate of the spiral", SECTION, role="scenario"),
        Param("climb_rate", float(1.0 / (10.0 * np.pi)), "m/s", "z_d = climb_rate t (printed t/(10 pi))", SECTION,
              role="scenario"),
        Param("p0", (0.1, 1.1, 0.0), "m", "initial position (Table 7.2)", SECTION, role="scenario", size=3),
        Param("eta0", (0.0, 0.0, 0.0), "rad", "initial Euler angles (Table 7.2)", SECTION, role="scenario", size=3),
        Param("v0", (0.0, 0.0, 0.0), "m/s", "initial velocity (not printed)", SECTION, role="scenario", size=3),
        Param("w0", (0.0, 0.0, 0.0), "rad/s", "initial Euler-angle rates", SECTION, role="scenario", size=3),
        Param("error_bound", 1e3, "m", "bound of the tracking-error monitor (records max |e1|)", SECTION,
              role="scenario", positive=True),
        Param("seed", 1, "-", "measurement-noise seed", SECTION, role="scenario", integer=True, low=0),
        Param("noise_std", 0.0, "m", "position measurement noise (standard deviation)", SECTION, role="scenario",
              low=0.0),
        Param("noise_std_att", 0.0, "rad", "attitude measurement noise (standard deviation)", SECTION,
              role="scenario", low=0.0),
    ]
    return Scenario(
        name="iadp_track_quadrotor", t=t, reference=pd, ref_order=2, ref_p=(amp, om, climb),
        ref_p_names=("spiral_amplitude", "spiral_rate", "climb_rate"), initial_state=("p0", "eta0", "v0", "w0"),
        params=tuple(params), x_sym=x, signals=(("e1", x[:3] - ref[:3]),),
        monitors=(Monitor("tracking_error", "e1", "error_bound", "error_bound", lower_sign=-1.0,
                          doc="position tracking error (records max |e1| per axis)"),),
        ref_names=tuple(f"{a}d{s}" for s in ("", "_d", "_dd") for a in "xyz"), ref_sym=ref)


def controller(**kw) -> IadpTrackQuadController:
    mass, inertia = iq.vehicle()
    gpos = (round(2.0 / mass, 6),) * 3
    gatt = tuple((2.0 / np.diag(inertia)).round(6).tolist())
    gains = dict(gbar=gpos + gatt, k1=(3.0,) * 3 + (40000.0,) * 3, k2=(3.0,) * 3 + (400.0,) * 3,
                 Q=(1.0, 1.0), cbar=4.0, beta=0.1, Gamma=0.01, kt=1.0, ke=0.01, P=6, record_every=10, tde_source=0,
                 T_init=0.5, P_max=12)
    gains.update(kw)
    return IadpTrackQuadController(**gains)


def iadp_track_quadrotor() -> Model:
    pl = iq.plant()
    x = ca.SX.sym("x", pl.nx)
    return Model(name="iadp_track_quadrotor", title="decoupled incremental tracking with six parallel critics on "
                 "the quadrotor", section=SECTION, plant=pl, controller=controller(), scenario=scenario(x),
                 sensor=iq.sensor(pl), notes=__doc__, input_ranges=QUAD_RANGES, mujoco=iq.mujoco(obstacles=False))
