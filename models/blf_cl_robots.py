"""Scenarios ``blf_cl_ur5`` and ``blf_cl_panda``: the chapter-2 controller on base-parameter
regressors of real robots from example-robot-data (gravity included).

Choices (the dissertation has no such experiment; all documented here and in ``safegen show``):

* dynamics: Pinocchio model -> symbolic RNEA/CRBA/Christoffel C/ABA (``safegen.rigidbody``), viscous
  friction per joint, minimal base parameters theta_b by pivoted QR (UR5 42 = 36 inertial + 6
  friction, Panda arm 7-DoF); the plant is the same structure at the robot's true theta_b.
* friction: UR5's URDF has none; 0.5 N m s/rad per joint is assumed.  Panda: its URDF's 0.003.
* reference: q_d,i = q_mid,i + A_i sin(w_i t) with distinct frequencies w_i (persistent excitation
  of many parameters from one trajectory), inside the joint limits; x(0) = (q_d(0), q_d'(0)).
* sets: performance -0.1 < e1 < 0.1 rad; safety = the reference's range +- (0.1 + 0.05) rad, inside
  the joint limits (checked at declaration).
* gains: k1 = 20; k2 chosen for the discrete velocity loop, h k2 = 0.9 min lambda_min(M(q)) over the
  reference range (the ZOH loop e2+ = (1 - h k2 / lambda) e2 is stable for h k2 < 2 lambda);
* plant sub-steps: enough RK4 steps per period for the fastest friction pole of M(q)^-1 D (at least 2;
  2 for UR5 and Panda, more for a light wrist behind a damped joint);
  Gamma = 1, kt = 1, kh = 1, P = m, eps = 0.1.
* initial estimate: 0.8 theta_b* (a CAD model 20 % off), since with theta_hat = 0 no controller with
  these gains can hold the arm against gravity at t = 0.
* cross term: the smooth gradient form (cross_term = 1).  The printed Moore-Penrose form switches
  direction with e2 and, on the light wrist joints, makes the torque chatter by ~1 N m per step.
* stack_evals = 1, stack_split = 12: one candidate evaluation of Algorithm 1 (its
  lambda_min of a 42x42 / 50x50 Gram matrix) is spread over 12 control steps, to bound the worst
  step on a 480 MHz Cortex-M7 (``safegen pil``, docs/chapter2.md); a decision takes P stack_split steps.
"""
from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from safegen.params import Param
from safegen.rigidbody import base_params, robots
from safegen.rigidbody.symbolic import true_parameters
from safegen.spec import Departure, Model, MujocoArm, Plant

from . import ch2

FINGERS = ("panda_finger_joint1", "panda_finger_joint2")


def _pin_model(name: str):
    if name == "ur5":
        model = robots.load_robot("ur5")
        model.damping = np.full(model.nv, 0.5)
    else:
        model = robots.load_robot("panda", lock=FINGERS)
    return model


#: the friction models a chapter-2 regressor can carry: viscous per joint, or viscous plus Coulomb
#: friction smoothed as fc tanh(q' / coulomb_smoothing) (``safegen.rigidbody.symbolic.friction_torque``)
FRICTION_MODELS = ("viscous", "viscous+coulomb")
#: the joint speed [rad/s] over which the smoothed Coulomb term tanh(q' / v) turns from -fc to +fc: below
#: the reference speeds of the generated scenarios (>= 0.1 rad/s away from the reversals), above the
#: speeds a 1 kHz loop resolves (the term's slope fc / v enters the plant's stiffness)
COULOMB_SMOOTHING = 0.05


@lru_cache(maxsize=None)
def robot_dynamics(name: str, model=None, friction: str = "viscous", coulomb_smoothing: float = COULOMB_SMOOTHING):
    """(Pinocchio model, symbolic manipulator in base parameters, the base-parameter map, true theta_b) of a
    catalogue robot by name, or of ``model``; ``friction``: one of :data:`FRICTION_MODELS` (the Coulomb
    coefficients' true values are the URDF's ``<dynamics friction>``)."""
    from safegen.errors import DeclarationError

    if friction not in FRICTION_MODELS:
        raise DeclarationError(f"friction {friction!r}: expected one of {', '.join(FRICTION_MODELS)}")
    model = _pin_model(name) if model is None else model
    smoothing = {"coulomb_smoothing": float(coulomb_smoothing)} if friction == "viscous+coulomb" else {}
    manip, base = base_params.base_manipulator_from_pinocchio(model, name, friction=friction, gravity=True,
                                                              **smoothing)
    theta_b = base.to_base(true_parameters(model, friction))
    return model, manip, base, theta_b


def rigid_body_plant(manip, theta_b) -> Plant:
    """x = [q, q'], u = tau: the forward dynamics of ``manip`` at the true base parameters ``theta_b``."""
    tau = ca.SX.sym("tau", manip.n)
    x = ca.vertcat(manip.q, manip.qd)
    xdot = ca.vertcat(manip.qd, manip.forward_dynamics(tau))
    prm = Param("theta_true", tuple(theta_b.tolist()), "mixed", "true base parameters theta_b* = K theta* of "
                "the URDF (inertial + friction)", "Sec. 2.1", role="plant", size=manip.m)
    n = manip.n
    return Plant(manip.name, x, tau, xdot, (prm,), (manip.theta,),
                 state_names=tuple(f"q{i + 1}" for i in range(n)) + tuple(f"qd{i + 1}" for i in range(n)),
                 input_names=tuple(f"tau{i + 1}" for i in range(n)),
                 description=f"{manip.name} from example-robot-data, base-parameter dynamics")


#: the end-effector link an unmodelled payload hangs on, per catalogue robot
EE_LINKS = {"ur5": "tool0", "panda": "panda_hand"}


def _mujoco(robot: str, model) -> MujocoArm | None:
    """The catalogue robot's URDF as a MuJoCo plant (the same friction the declaration assumes)."""
    if robot not in EE_LINKS:
        return None
    return MujocoArm(urdf=str(robots.available_robots()[robot]), joints=tuple(model.names[1:]),
                     param_roles=(("theta_true", "robot"),), ee_link=EE_LINKS[robot],
                     lock=tuple((f, 0.0) for f in FINGERS) if robot == "panda" else (),
                     damping=tuple(float(v) for v in model.damping) if robot == "ur5" else None,
                     realistic_armature=0.05, realistic_payload=0.5)


def _k2_for(manip, theta_b, q_mid, amp, h: float) -> np.ndarray:
    """k2 = 0.9 min lambda_min(M(q)) / h over the reference range (discrete stability needs < 2)."""
    f = ca.Function("M", [manip.q, manip.theta], [manip.M])
    rng = np.random.default_rng(0)
    lmin = min(np.linalg.eigvalsh(np.array(f(q_mid + amp * rng.uniform(-1, 1, len(q_mid)), theta_b)))[0]
               for _ in range(200))
    return np.full(len(q_mid), round(0.9 * lmin / h, 3))


#: the plant's RK4 step resolves its fastest damping pole: h_sub max |eig(M^-1 D)| <= RK4_STEP_SCALE (RK4 is
#: stable up to 2.78 on the negative real axis; 1 keeps it accurate too)
RK4_STEP_SCALE = 1.0
#: never fewer RK4 sub-steps than the catalogue's
MIN_SUBSTEPS = 2


def plant_substeps(model, q_mid, amp, h: float) -> int:
    """RK4 sub-steps per control period for the plant's viscous friction D = diag(damping): the fastest
    pole b / m of M(q)^-1 D over the reference range (a light wrist behind a damped joint is stiff; the
    explicit RK4 plant would diverge with a step beyond its stability interval)."""
    data = model.createData()
    rng = np.random.default_rng(0)
    D = np.diag(np.asarray(model.damping, float))
    fastest = 0.0
    for _ in range(200):
        M = robots.mass_matrix(model, data, q_mid + amp * rng.uniform(-1, 1, len(q_mid)))
        fastest = max(fastest, float(np.max(np.abs(np.linalg.eigvals(np.linalg.solve(M, D))))))
    return max(MIN_SUBSTEPS, int(np.ceil(h * fastest / RK4_STEP_SCALE)))


def chapter2_model(name: str, robot: str, q_mid, amp, omega, duration: float, pin_model=None,
                   capacity: int | None = None, control_period: float = 1e-3, title: str | None = None,
                   notes: str | None = None, mujoco: MujocoArm | None = None, friction: str = "viscous",
                   coulomb_smoothing: float = COULOMB_SMOOTHING, stack_split: int = 8) -> Model:
    """The chapter-2 scenario on any serial robot (``pin_model``, or the catalogue's ur5/panda);
    ``friction``: the regressor's (and the plant's) friction model, :data:`FRICTION_MODELS`;
    ``capacity``: the history stack's compile-time size (default 2 max(P, m), see ``ClBlfController``);
    ``control_period``: the sampling period the gain k2 is derived for (:func:`_k2_for`); ``mujoco``: the
    robot as a MuJoCo plant for a ``pin_model`` (the catalogue robots declare theirs); ``stack_split``: the
    steps one candidate evaluation of Algorithm 1 is spread over (the module docstring)."""
    model, manip, base, theta_b = robot_dynamics(robot, pin_model, friction, coulomb_smoothing)
    n = manip.n
    q_mid, amp, omega = (np.asarray(v, float) for v in (q_mid, amp, omega))
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    kab = 0.1
    kc = np.maximum(q_mid - amp - kab - 0.05, lo)
    kd = np.minimum(q_mid + amp + kab + 0.05, hi)
    ref_params = [
        Param("q_mid", tuple(q_mid), "rad", "reference centre", "", role="scenario", size=n),
        Param("q_amp", tuple(amp), "rad", "reference amplitude per joint", "", role="scenario", size=n),
        Param("q_omega", tuple(omega), "rad/s", "reference frequency per joint", "", role="scenario", size=n),
    ]

    def reference(t, s):
        return s["q_mid"] + s["q_amp"] * ca.sin(s["q_omega"] * t)

    h = float(control_period)
    scen = ch2.scenario(name, n, reference, duration=duration, x1_0=tuple(q_mid), x2_0=tuple(amp * omega),
                        kc=tuple(kc), kd=tuple(kd), ref_params=ref_params, control_period=h,
                        substeps=plant_substeps(model, q_mid, amp, h))
    ctrl = ch2.controller(manip, Gamma=1.0, kt=1.0, kh=1.0, P=manip.m, eps=0.1, k=0.001, k1=20.0, stack_evals=1,
                          stack_split=stack_split, cross_term=1,
                          k2=tuple(_k2_for(manip, theta_b, q_mid, amp, h)), ka=kab, kb=kab,
                          theta_hat0=tuple((0.8 * theta_b).tolist()), capacity=capacity)
    ranges = ch2.joint_ranges(lo - 0.1, hi + 0.1, 2 * model.velocityLimit,
                              "URDF joint limits plus 0.1 rad; speeds: twice the URDF velocity limits")
    return ch2.Ch2Model(name=name, title=title or f"TF-CL + asymmetric BLF on {robot} (base parameters, gravity)",
                        section="Sec. 2.4", plant=rigid_body_plant(manip, theta_b), controller=ctrl, scenario=scen,
                        input_ranges=ranges, mujoco=_mujoco(robot, model) if pin_model is None else mujoco,
                        departures=(Departure("the cross term is the smooth gradient form; the printed Moore-Penrose "
                                              "form switches with e2 and makes the light wrist joints' torque "
                                              "chatter by ~1 N m per step", "--set cross_term=0"),),
                        notes=notes or f"{manip.m} base parameters; see models/blf_cl_robots.py for every choice")


def blf_cl_ur5() -> Model:
    return chapter2_model("blf_cl_ur5", "ur5", q_mid=(0.0, -1.57, 1.57, -1.57, -1.57, 0.0),
                  amp=(0.5, 0.4, 0.4, 0.5, 0.5, 0.5), omega=(0.5, 0.6, 0.7, 0.8, 0.9, 1.0), duration=60.0,
                  stack_split=12)


def blf_cl_panda() -> Model:
    return chapter2_model("blf_cl_panda", "panda", q_mid=(0.0, -0.3, 0.0, -2.0, 0.0, 1.6, 0.8),
                  amp=(0.5, 0.4, 0.5, 0.4, 0.5, 0.4, 0.5), omega=(0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1), duration=60.0,
                  stack_split=12)
