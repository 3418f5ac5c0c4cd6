"""``rsrl_orp`` / ``rsrl_orp_alg4``: Sec. 5.3.1, the Vamvoudakis-Lewis benchmark (ref. [19]).

    xdot = f(x) + g(x) u,  f = [-x1 + x2, -0.5 x1 - 0.5 x2 (1 - (cos 2x1 + 2)^2)],  g = [0, cos 2x1 + 2],
    cost x^T Q x + u^T R u, Q = I, R = 1, Phi = [x1^2, x1 x2, x2^2], W* = [0.5, 0, 1], x(0) = [1, 1].

No input bound, no disturbance, no state constraint: the utility is x^T Q x + u^T R u and the policy
the unsaturated u = -1/2 R^-1 g^T grad(Phi)^T W, for which V* = 0.5 x1^2 + x2^2 solves the HJB exactly
(tests/test_critic_identities.py checks it symbolically).

Two catalogue entries of one declaration (the `replay` parameter switches between them at run time):

* ``rsrl_orp``      -- Algorithm 5 + (5.57): 10 x 10 grid on [-2, 2] x [-4, 4], P = 100,
  Gamma = diag(5, 0.5, 0.01), kc = ke = 1 (as printed); W0 = [1, 1, 1] (this reproduction's acceptance case;
  the print does not give W0).
* ``rsrl_orp_alg4`` -- Algorithm 4 + (5.32): P = 5, kc = ke = 1, Gamma = diag(2, 1.4, 1), xi = 1e-3.

W0 = 0 gives u = 0, which does not stabilise this plant (x2 grows: -0.5 x2 (1 - (cos 2x1 + 2)^2) > 0 for x2 > 0).
"""
from __future__ import annotations

import casadi as ca

from safegen.params import Param
from safegen.methods.rsrl import RsrlController
from safegen.spec import Claim, Model, Plant
from safegen.symbolic.critic import Critic, monomial_basis

from .ch5 import regulation_ranges, regulation_scenario

W_STAR = (0.5, 0.0, 1.0)
#: plausible |x_i|: the benchmark is no physical plant, so the range is what its dynamics reach in the
#: tested runs, with a margin: the literal-reading Algorithm-4 variants diverge (tests/test_acceptance_ch5.py)
#: and reach max |x| = [6.6e5, 1.7e6] in 10 s; nominal runs stay within [1.25, 1.40]
X_RANGE = 1e8


def _dynamics(x, b):
    c = ca.cos(2 * x[0]) + b
    f = ca.vertcat(-x[0] + x[1], -0.5 * x[0] - 0.5 * x[1] * (1 - c ** 2))
    g = ca.vertcat(0, c)
    return f, g


def _model(name: str, replay: int) -> Model:
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    b = ca.SX.sym("b")
    f, g = _dynamics(x, b)
    plant = Plant("vl_benchmark", x, u, f + g @ u,
                  (Param("b", 2.0, "-", "offset of the input gain g = [0, cos 2x1 + b] (also in f)", "Sec. 5.3.1",
                         role="plant"),), (b,), state_names=("x1", "x2"), input_names=("u",),
                  description="Vamvoudakis-Lewis benchmark of Sec. 5.3.1")
    # critic: nominal model (b = 2 as printed), Q = I, R = 1, unsaturated
    s = ca.SX.sym("s", 2)
    fs, gs = _dynamics(s, 2.0)
    Q, R = ca.SX.sym("Q", 2), ca.SX.sym("R", 1)
    basis = monomial_basis(s, [(1, (2, 0)), (1, (1, 1)), (1, (0, 2))], state_names=("x1", "x2"))
    critic = Critic("orp", s, ca.SX(0, 1), basis, fs, gs, None, L=ca.dot(Q * s, s), rd=ca.SX(0.0), R=R,
                    beta=None, rho=None,
                    params=(Param("Q", (1.0, 1.0), "-", "state weight (diagonal of Q)", "Sec. 5.3.1", size=2,
                                  low=0.0),
                            Param("R", 1.0, "-", "input weight R", "Sec. 5.3.1", positive=True)),
                    p_syms=(Q, R), state_names=("x1", "x2"))
    meas, ref = ca.SX.sym("meas", 2), ca.SX.sym("ref", 1)
    if replay == 5:
        gains = dict(Gamma=(5.0, 0.5, 0.01), kc=1.0, ke=1.0, P=100, xi=1e-3)
    else:
        gains = dict(Gamma=(2.0, 1.4, 1.0), kc=1.0, ke=1.0, P=5, xi=1e-3)
    ctrl = RsrlController(critic, meas=meas, ref=ref, s_expr=meas, aux_expr=ca.SX(0, 1), W0=(1.0, 1.0, 1.0),
                          replay=replay, grid=((-2.0, -4.0), (2.0, 4.0), (10, 10)), weights_reference=W_STAR,
                          P_max=200, origin_notes=(
                              "W* = [0.5, 0, 1] from V* = 0.5 x1^2 + x2^2 (Sec. 5.3.1); W0 = [1, 1, 1] is the "
                              "this reproduction's acceptance case (not printed); W0 = 0 does not stabilise the plant",),
                          **gains)
    scen = regulation_scenario(name, ca.SX.sym("x", 2), x0=(1.0, 1.0), duration=10.0, section="Sec. 5.3.1")
    title = ("single-critic RL with the Algorithm-5 grid buffer on the Vamvoudakis-Lewis benchmark" if replay == 5
             else "single-critic RL with Algorithm-4 online prioritised replay on the Vamvoudakis-Lewis benchmark")
    ranges = regulation_ranges((X_RANGE, X_RANGE), "no physical plant: 60x the largest |x| of the tested runs "
                               "(a diverging Alg.-4 variant, 1.7e6)")
    claims = (Claim("the critic weights converge to W* = [0.5, 0, 1]", "weights_max_abs_error", "<=", 1e-3,
                    "Sec. 5.3.1 (Fig. 5.2)"),) if replay == 5 else ()
    return Model(name=name, title=title, section="Sec. 5.3.1", plant=plant, controller=ctrl, scenario=scen,
                 input_ranges=ranges, claims=claims)


def rsrl_orp() -> Model:
    return _model("rsrl_orp", 5)


def rsrl_orp_alg4() -> Model:
    return _model("rsrl_orp_alg4", 4)
