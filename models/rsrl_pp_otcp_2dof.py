"""``rsrl_pp_otcp_2dof`` / ``rsrl_otcp_2dof_quadratic``: Sec. 5.3.3, optimal tracking with prescribed performance.

The arm of Sec. 5.3.2 (no friction, no disturbance) tracks x_r = [0.5 cos 2t, cos t, -sin 2t, -sin t];
PPF rho_i(t) = (60 - 3) pi/180 e^{-0.1 t} + 3 pi/180 (scenario parameters ``ppf_rho0``, ``ppf_rhoinf``,
``ppf_decay``).  The critic works on eta = [e, x_r] (e = x - x_r) with the 23-term basis as printed,
the state penalty as printed

    L = sum_i k_i log(alpha_i^2 / (alpha_i^2 - zeta_i^2)) + h_i log(beta_i^2 / (beta_i^2 - delta_i^2)),
    zeta_i = e_i / rho_i, delta_i = x_ri / rho_i,

k = [1, 0.3, 1, 1], alpha = [0.2, 0.25, 0.25, 0.25], h_i = 0.01 (all as printed).  Choices and
corrections (``safegen show`` prints them):

* the print lists eta1^2 eta6^2 twice (terms 9 and 13); term 13 is taken as eta2^2 eta6^2 (the
  pattern of terms 12-15), otherwise the basis is linearly dependent and rank(B) = N cannot hold;
* beta_i = 20 instead of the printed 10: with 10, delta_i = x_ri/rho_i reaches 10 (the barrier's
  pole) once rho_i(t) < 0.1, i.e. for t > 30.4 s, while |x_r2|, |x_r3|, |x_r4| reach 1: L is undefined
  from then on (tests/test_critic_identities.py measures it);
* the tracking scheme of [51] is not printed: here the learned input is added to the reference's
  feed-forward u_d = g^+(x_r)(xdot_r - f(x_r)) (derived, = M(q_r) qdd_r + C qd_r) and the critic learns
  mu for the error system eta_dot = [f(e + x_r) + g(e + x_r) u_d - xdot_r; xdot_r] + [g(e + x_r); 0] mu,
  unsaturated (no input bound is printed), R = 0.1 I; experience replay by Algorithm 4 with P = 2N,
  its prioritised search spread over control steps (``alg4_slice = 2``: a departure for the step time),
  kc = 1, ke = 1, Gamma = I, xi = 1e-3 (chosen);
* x(0) = x_r(0) + [0.1, -0.1, 0, 0] (e(0) = 0 would be tracked exactly by the feed-forward);
* W0 = 1 on the terms that give the initial policy a position (eta1 eta3, eta2 eta4) and a velocity
  (eta3^2 eta_r^2, eta4^2 eta_r^2) feedback, 0 elsewhere (chosen; W0 = 0 gives mu = 0).

``rsrl_otcp_2dof_quadratic`` is the comparison of Fig. 5.7: the same with L = e^T Q e,
Q = diag(k_i / (alpha_i rho_i(0))^2) (the PP penalty's second-order term at t = 0) and no barriers.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from safegen.methods.rsrl import RsrlController
from safegen.params import Param
from safegen.spec import InputRanges, Model, Monitor, Scenario, standard_scenario_params
from safegen.symbolic.critic import Basis, Critic

from . import arm2dof
from .ch5 import ARM_ANGLE_RANGE, ARM_VELOCITY_RANGE
from .rsrl_crsp_2dof import THETA_NOMINAL, arm_terms

K_PP, ALPHA_PP, H_PP, BETA_PP = (1.0, 0.3, 1.0, 1.0), (0.20, 0.25, 0.25, 0.25), (0.01,) * 4, (20.0,) * 4
BETA_PP_PRINTED = 10.0
#: Algorithm 4's prioritised search, 2 of its N + P = 69 work units per control step (a decision every 35 steps):
#: the worst step then fits a 1 kHz period on a 480 MHz Cortex-M7 (docs/chapter5.md)
ALG4_SLICE = 2
RHO0, RHOINF, DECAY = 60 * np.pi / 180, 3 * np.pi / 180, 0.1
E0 = (0.1, -0.1, 0.0, 0.0)
#: plausible reference accelerations xdd_r [rad/s^2]: 50x the declared |xdd_r| <= 2
REF_ACCEL_RANGE = 100.0
#: plausible PPF values: 0 < rho <= one turn, |rho'| <= 10 rad/s (declared: rho(0) = 1.05, |rho'| <= 0.1)
RHO_RANGE, RHO_RATE_RANGE = ARM_ANGLE_RANGE, 10.0


def input_ranges() -> InputRanges:
    """Physical ranges of meas = x and ref = [x_r, rho, xdot_r, rho'] (the arm's, models/ch5.py)."""
    a, v = ARM_ANGLE_RANGE, ARM_VELOCITY_RANGE
    hi = (a, a, v, v)
    ref_hi = hi + (RHO_RANGE,) + (v, v, REF_ACCEL_RANGE, REF_ACCEL_RANGE) + (RHO_RATE_RANGE,)
    ref_lo = tuple(-b for b in hi) + (0.0,) + tuple(-b for b in ref_hi[5:])
    return InputRanges(tuple(-b for b in hi), hi, ref_lo, ref_hi,
                       "the arm's joint angles within one turn, velocities |u| <= 3 N m for 1 s from rest; the "
                       "reference likewise, its accelerations within 100 rad/s^2, 0 <= rho <= 2 pi, |rho'| <= 10")


def basis_terms(eta: ca.SX, printed: bool = False):
    """The 23 terms of Sec. 5.3.3 (1/2 [...]); ``printed=True`` keeps the duplicated eta1^2 eta6^2."""
    e = [eta[i] for i in range(8)]
    t = [(e[0] ** 2, "eta1^2"), (e[1] ** 2, "eta2^2"), (2 * e[0] * e[2], "2 eta1 eta3"), (2 * e[0] * e[3], "2 eta1 eta4"),
         (2 * e[1] * e[2], "2 eta2 eta3"), (2 * e[1] * e[3], "2 eta2 eta4"), (e[0] ** 2 * e[1] ** 2, "eta1^2 eta2^2")]
    for i in range(4):
        for j in range(4, 8):
            ii = 0 if (printed and i == 1 and j == 5) else i
            t.append((e[ii] ** 2 * e[j] ** 2, f"eta{ii + 1}^2 eta{j + 1}^2"))
    # printed order: eta1^2 eta5..8, eta2^2 eta5..8, eta3^2 ..., eta4^2 ...
    return [0.5 * a for a, _ in t], [n for _, n in t]


def ppf(t, rho0, rhoinf, decay):
    return (rho0 - rhoinf) * ca.exp(-decay * t) + rhoinf


def _model(name: str, quadratic: bool) -> Model:
    manip = arm2dof.manipulator()
    plant = arm2dof.plant(manip, THETA_NOMINAL)
    # scenario: reference [x_r; rho] and its derivative
    t = ca.SX.sym("t")
    rp = ca.SX.sym("ppf", 3)
    xr = ca.vertcat(0.5 * ca.cos(2 * t), ca.cos(t), -ca.sin(2 * t), -ca.sin(t))
    reference = ca.vertcat(xr, ppf(t, rp[0], rp[1], rp[2]))
    x = ca.SX.sym("x", 4)
    ref = ca.SX.sym("ref", 10)
    e = x - ref[:4]
    params = standard_scenario_params(40.0, 1e-3, substeps=2, log_every=10) + [
        Param("ppf_rho0", RHO0, "rad", "PPF rho_i(0)", "Sec. 5.3.3", role="scenario", positive=True),
        Param("ppf_rhoinf", RHOINF, "rad", "PPF rho_i(inf)", "Sec. 5.3.3", role="scenario", positive=True),
        Param("ppf_decay", DECAY, "1/s", "PPF decay rate", "Sec. 5.3.3", role="scenario", positive=True),
        Param("ppf_level", 1.0, "-", "PPF monitor: |e_i| < ppf_level rho_i(t)", "Sec. 5.3.3", role="scenario",
              positive=True),
    ]
    scen = Scenario(name=name, t=t, reference=reference, ref_order=1, ref_p=(rp,),
                    ref_p_names=("ppf_rho0", "ppf_rhoinf", "ppf_decay"), initial_state=("x0_pp",),
                    params=tuple(params + [Param("x0_pp", tuple(np.add((0.5, 1.0, 0.0, 0.0), E0)), "mixed",
                                                 "initial state x(0) = x_r(0) + [0.1, -0.1, 0, 0] (chosen)", "Sec. 5.3.3", role="scenario",
                                                 size=4)]),
                    x_sym=x, signals=(("e", e), ("e_over_rho", e / ref[4])),
                    monitors=(Monitor("ppf_violations", "e_over_rho", "ppf_level", "ppf_level", lower_sign=-1.0,
                                      doc="control samples with |e_i| >= rho_i(t) for some i (the PPF of Sec. 5.3.3)"),),
                    ref_names=("xr1", "xr2", "xr3", "xr4", "rho", "xr1_d", "xr2_d", "xr3_d", "xr4_d", "rho_d"),
                    ref_sym=ref)
    # critic on eta = [e, x_r]; aux = [xdot_r, rho]
    eta, aux = ca.SX.sym("eta", 8), ca.SX.sym("aux", 5)
    es, xrs, xrd, rho = eta[:4], eta[4:], aux[:4], aux[4]
    fq, gq, _ = arm_terms(manip, THETA_NOMINAL)
    xq = ca.vertcat(manip.q, manip.qd)
    f_at = lambda z: ca.substitute(fq, xq, z)
    g_at = lambda z: ca.substitute(gq, xq, z)
    gr = g_at(xrs)
    ud = ca.solve(gr.T @ gr, gr.T @ (xrd - f_at(xrs)))          # g^+(x_r)(xdot_r - f(x_r))
    xs = es + xrs
    F = ca.vertcat(f_at(xs) + g_at(xs) @ ud - xrd, xrd)
    G = ca.vertcat(g_at(xs), ca.SX.zeros(4, 2))
    terms, names = basis_terms(eta)
    basis = Basis(eta, ca.vertcat(*terms), tuple(names))
    R = ca.SX.sym("R", 2)
    cparams = [Param("R", (0.1, 0.1), "-", "input weight (diagonal of R) of the learned part; chosen", "(5.7)",
                     size=2, positive=True)]
    psyms = [R]
    if quadratic:
        Qs = ca.SX.sym("Q", 4)
        L = ca.dot(Qs * es, es)
        qdef = tuple(float(k / (a * RHO0) ** 2) for k, a in zip(K_PP, ALPHA_PP))
        cparams.append(Param("Q", qdef, "-", "diag Q of the quadratic cost e'Qe (= PP penalty's 2nd-order term at t=0)",
                             "Sec. 5.3.3", size=4, low=0.0))
        psyms.append(Qs)
        cons = None
    else:
        kp, al, hp, bp = (ca.SX.sym(n, 4) for n in ("k_pp", "alpha_pp", "h_pp", "beta_pp"))
        zeta, dl = es / rho, xrs / rho
        L = ca.sum1(kp * ca.log(al ** 2 / (al ** 2 - zeta ** 2)) + hp * ca.log(bp ** 2 / (bp ** 2 - dl ** 2)))
        cons = ca.vertcat(zeta ** 2 - al ** 2, dl ** 2 - bp ** 2)
        cparams += [Param("k_pp", K_PP, "-", "risk awareness k_i of the error barrier", "Sec. 5.3.3", size=4, low=0.0),
                    Param("alpha_pp", ALPHA_PP, "-", "error barrier |e_i| < alpha_i rho_i(t)", "Sec. 5.3.3", size=4,
                          positive=True),
                    Param("h_pp", H_PP, "-", "risk awareness h_i of the reference barrier", "Sec. 5.3.3", size=4,
                          low=0.0),
                    Param("beta_pp", BETA_PP, "-", "reference barrier |x_ri| < beta_i rho_i(t) (printed 10: undefined "
                          "for t > 30.4 s)", "Sec. 5.3.3", size=4, positive=True)]
        psyms += [kp, al, hp, bp]
    critic = Critic(name, eta, aux, basis, F, G, None, L=L, rd=ca.SX(0.0), R=R, beta=None, rho=None,
                    params=tuple(cparams), p_syms=tuple(psyms), uff=ud, constraints=cons,
                    state_names=tuple(f"eta{i + 1}" for i in range(8)))
    meas = ca.SX.sym("meas", 4)
    s_expr = ca.vertcat(meas - ref[:4], ref[:4])
    aux_expr = ca.vertcat(ref[5:9], ref[4])
    N = basis.N
    W0 = np.zeros(N)
    W0[[2, 5]] = 1.0              # 2 eta1 eta3, 2 eta2 eta4
    W0[15:23] = 1.0               # eta3^2 eta_r^2, eta4^2 eta_r^2

    def sampler(fname, iname, shape, rng):
        if fname.endswith("model_terms") and iname == "s":
            return np.concatenate([rng.uniform(-0.01, 0.01, 4), rng.uniform(-1, 1, 4)]).reshape(shape)
        if fname.endswith("model_terms") and iname == "aux":
            return np.concatenate([rng.uniform(-2, 2, 4), rng.uniform(0.5, 1.0, 1)]).reshape(shape)
        return None

    notes = ("basis: the printed 13th term eta1^2 eta6^2 repeats the 9th; eta2^2 eta6^2 is used",
             "chosen: u = u_d(x_r) + mu (feed-forward derived from the model), mu unsaturated, R = 0.1 I, "
             "Alg. 4 with P = 2N (its search sliced, alg4_slice = 2), kc = ke = Gamma = 1; W0 = 1 on eta1 eta3, eta2 eta4, eta3^2 eta_r^2, eta4^2 eta_r^2",
             "quadratic-cost variant (Fig. 5.7 comparison)" if quadratic else
             "beta_i = 20 (printed 10 makes L undefined for t > 30.4 s)")
    ctrl = RsrlController(critic, meas=meas, ref=ref, s_expr=s_expr, aux_expr=aux_expr, Gamma=1.0, kc=1.0, ke=1.0,
                          P=2 * N, xi=1e-3, W0=W0, replay=4, kernel_sampler=sampler, origin_notes=notes,
                          alg4_slice=ALG4_SLICE)
    title = ("single-critic RL, optimal tracking with a plain quadratic cost (comparison of Fig. 5.7)" if quadratic
             else "risk-sensitive single-critic RL: optimal tracking with prescribed performance")
    return Model(name=name, title=title, section="Sec. 5.3.3", plant=plant, controller=ctrl, scenario=scen,
                 input_ranges=input_ranges())


def rsrl_pp_otcp_2dof() -> Model:
    return _model("rsrl_pp_otcp_2dof", quadratic=False)


def rsrl_otcp_2dof_quadratic() -> Model:
    return _model("rsrl_otcp_2dof_quadratic", quadratic=True)
