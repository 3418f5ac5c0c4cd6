"""Symbolic Euler-Lagrange manipulator models and their regressors (Sec. 2.1-2.4).

A :class:`ManipulatorModel` is the immutable, symbolic description of

    M(q) qdd + C(q, qd) qd + G(q) + F(qd) = tau                        (2.1)

linear in a parameter vector theta (Property 1, (2.2)).  Everything the
chapter-2 controller needs is *derived* from M, C, G and the friction torque by
CasADi differentiation -- never typed in:

* ``Y(q, qd, qdd)``      with  Y theta = M qdd + C qd + G + F            (2.2)
* ``Y1(q, qd)``          with  Y1 theta = M qd                          (2.12)
* ``Y2(q, qd)``          with  Y2 theta = -Mdot qd + C qd + G + F       (2.12)
* ``X(q, qd, a, ad)``    with  X theta = M ad + C qd + G + F - 1/2 Mdot (qd - a)   (2.39)

All regressors are exact Jacobians with respect to theta of expressions built
from the model, so ``Y theta == expression`` holds identically (tests check it).
The same class is produced by hand-declared models (``models/arm2dof.py``) and
by the rigid-body layer from Pinocchio models.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca


def _is_linear_in(expr: ca.SX, sym: ca.SX) -> bool:
    """True when ``expr`` is affine in ``sym`` (its Jacobian does not depend on ``sym``)."""
    jac = ca.jacobian(expr, sym)
    return not ca.depends_on(jac, sym)


@dataclass(frozen=True)
class ManipulatorModel:
    """Read-only symbolic model of an n-joint manipulator, linear in ``theta``.

    Attributes
    ----------
    name: identifier used as a prefix in generated code.
    q, qd: SX column symbols (n) of joint positions and velocities.
    theta: SX column symbol (m) of the (base) dynamic parameters.
    M: SX (n x n) inertia matrix in (q, theta).
    C: SX (n x n) Coriolis/centrifugal matrix in (q, qd, theta), Christoffel form
       so that Mdot - 2 C is skew-symmetric.
    G: SX (n) gravity torque in (q, theta).
    friction: SX (n) friction torque in (qd, theta); ``F qd`` for viscous friction.
    theta_names: one name per entry of theta (for ``safegen show`` and logs).
    qdd: optional SX (n) forward-dynamics expression in (q, qd, tau, theta), e.g. from
       a symbolic ABA; when absent it is derived as ``solve(M, tau - C qd - G - F)``.
    tau: the SX symbol (n) that ``qdd`` uses for the joint torque, if ``qdd`` is given.
    """

    name: str
    q: ca.SX
    qd: ca.SX
    theta: ca.SX
    M: ca.SX
    C: ca.SX
    G: ca.SX
    friction: ca.SX
    theta_names: tuple[str, ...]
    qdd: ca.SX | None = None
    tau: ca.SX | None = None
    #: C is in Christoffel form, so Mdot = C + C^T exactly: use it instead of differentiating M
    #: (3-4x smaller Y2 and X for 6-7 DoF robots).  Checked numerically at construction.
    christoffel: bool = False
    #: optional recursive Newton-Euler ``rnea(v, a, gravity) -> M(q) a + C(q, v) v [+ G(q)]`` in the
    #: model's q and theta (no friction).  When given, h, g and x of (2.12), (2.39) are built from
    #: RNEA passes (3-8x smaller kernels than from M and C for 6-12 DoF), checked numerically
    #: against the M, C, G form at construction.
    rnea: object = field(default=None, compare=False, repr=False)
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        n, m = self.n, self.m
        problems = []
        if self.qd.shape != (n, 1):
            problems.append(f"qd must be {n}x1, got {self.qd.shape}")
        if self.M.shape != (n, n):
            problems.append(f"M must be {n}x{n}, got {self.M.shape}")
        if self.C.shape != (n, n):
            problems.append(f"C must be {n}x{n}, got {self.C.shape}")
        if self.G.shape != (n, 1):
            problems.append(f"G must be {n}x1, got {self.G.shape}")
        if self.friction.shape != (n, 1):
            problems.append(f"friction must be {n}x1, got {self.friction.shape}")
        if len(self.theta_names) != m:
            problems.append(f"theta_names has {len(self.theta_names)} names for {m} parameters")
        if not problems:
            for label, expr in (("M", self.M), ("C", self.C), ("G", self.G), ("friction", self.friction)):
                if not _is_linear_in(ca.vec(expr), self.theta):
                    problems.append(f"{label} is not linear in theta (Property 1 needs Y(q,qd,qdd) theta = tau)")
            if ca.depends_on(self.M, self.qd):
                problems.append("M must depend on q only")
            if self.rnea is not None and not problems:
                err = self._rnea_residual()
                if err > 1e-9:
                    problems.append(f"the RNEA passes differ from the M, C, G form by {err:.2e}")
            if self.christoffel and not problems:
                err = self._christoffel_residual()
                if err > 1e-9:
                    problems.append(f"christoffel=True but C + C^T differs from dM/dt by {err:.2e}")
        if problems:
            from ..errors import DeclarationError

            raise DeclarationError(f"manipulator model '{self.name}': " + "; ".join(problems))

    # ------------------------------------------------------------------ sizes
    @property
    def n(self) -> int:
        """Number of joints."""
        return self.q.shape[0]

    @property
    def m(self) -> int:
        """Number of dynamic parameters."""
        return self.theta.shape[0]

    # ------------------------------------------------------------ expressions
    def _rnea_residual(self, samples: int = 3) -> float:
        """max relative difference of h, g, x from RNEA passes and from M, C, G at random points."""
        import numpy as np

        a, ad = ca.SX.sym("a", self.n), ca.SX.sym("ad", self.n)
        fast = ca.vertcat(self.h_expr(), self.g_expr(), self.x_expr(a, ad))
        slow = ca.vertcat(self.M @ self.qd, -self.Mdot() @ self.qd + self.C @ self.qd + self.G + self.friction,
                          self.M @ ad + self.C @ self.qd + self.G + self.friction - 0.5 * self.Mdot() @ (self.qd - a))
        f = ca.Function("chk", [self.q, self.qd, a, ad, self.theta], [fast - slow, slow])
        rng = np.random.default_rng(1)
        worst = 0.0
        for _ in range(samples):
            d, ref = (np.abs(np.array(v)) for v in f(*(rng.uniform(-2, 2, self.n) for _ in range(4)),
                                                     rng.uniform(0.1, 2, self.m)))
            worst = max(worst, float(d.max() / max(1.0, ref.max())))
        return worst

    def _mdot_times(self, w: ca.SX) -> ca.SX:
        """Mdot w = d/dq[M(q) w] qd with w held, from one RNEA pass (no gravity, zero velocity)."""
        ws = ca.SX.sym("w", self.n)
        Mw = self.rnea(ca.SX.zeros(self.n), ws, False)
        return ca.substitute(ca.jacobian(Mw, self.q) @ self.qd, ws, w)

    def _christoffel_residual(self, samples: int = 5) -> float:
        """max |dM/dt - (C + C^T)| / max(1, |dM/dt|) at random (q, qd, theta)."""
        import numpy as np

        f = ca.Function("chk", [self.q, self.qd, self.theta], [self._mdot_by_differentiation() - self.C - self.C.T,
                                                              self._mdot_by_differentiation()])
        rng = np.random.default_rng(0)
        worst = 0.0
        for _ in range(samples):
            d, md = (np.abs(np.array(v)) for v in f(rng.uniform(-2, 2, self.n), rng.uniform(-2, 2, self.n),
                                                     rng.uniform(0.1, 2, self.m)))
            worst = max(worst, float(d.max() / max(1.0, md.max())))
        return worst

    def Mdot(self) -> ca.SX:
        """dM/dt: C + C^T when C is in Christoffel form, else sum_k dM/dq_k qd_k by differentiation."""
        if self.christoffel:
            return self.C + self.C.T
        return self._mdot_by_differentiation()

    def _mdot_by_differentiation(self) -> ca.SX:
        qd = self.qd
        n = self.n
        out = ca.SX.zeros(n, n)
        for k in range(n):
            out += ca.jacobian(ca.vec(self.M), self.q[k]).reshape((n, n)) * qd[k]
        return out

    def inverse_dynamics(self, qdd: ca.SX) -> ca.SX:
        """tau = M qdd + C qd + G + F  (2.1)."""
        return self.M @ qdd + self.C @ self.qd + self.G + self.friction

    def h_expr(self) -> ca.SX:
        """h(q, qd) = M qd  (2.12); with RNEA: rnea(0, qd, no gravity)."""
        if self.rnea is not None:
            return self.rnea(ca.SX.zeros(self.n), self.qd, False)
        return self.M @ self.qd

    def g_expr(self) -> ca.SX:
        """g(q, qd) = -Mdot qd + C qd + G + F  (2.12); with RNEA: rnea(qd, 0) + F - Mdot qd."""
        if self.rnea is not None:
            return self.rnea(self.qd, ca.SX.zeros(self.n), True) + self.friction - self._mdot_times(self.qd)
        return -self.Mdot() @ self.qd + self.C @ self.qd + self.G + self.friction

    def x_expr(self, alpha: ca.SX, alpha_dot: ca.SX) -> ca.SX:
        """M alpha_dot + C qd + G + F - 1/2 Mdot e2, e2 = qd - alpha  (2.39); with RNEA:
        rnea(qd, alpha_dot) + F - 1/2 Mdot e2."""
        e2 = self.qd - alpha
        if self.rnea is not None:
            return self.rnea(self.qd, alpha_dot, True) + self.friction - 0.5 * self._mdot_times(e2)
        return self.M @ alpha_dot + self.C @ self.qd + self.G + self.friction - 0.5 * self.Mdot() @ e2

    def forward_dynamics(self, tau: ca.SX) -> ca.SX:
        """qdd = M^{-1}(tau - C qd - G - F)  (2.3), or the supplied symbolic ABA."""
        if self.qdd is not None:
            return ca.substitute(self.qdd, self.tau, tau)
        return ca.solve(self.M, tau - self.C @ self.qd - self.G - self.friction)

    # ------------------------------------------------------------- regressors
    def Y(self, qdd: ca.SX) -> ca.SX:
        """Y(q, qd, qdd) = d(inverse_dynamics)/d theta  (2.2)."""
        return ca.densify(ca.jacobian(self.inverse_dynamics(qdd), self.theta))

    def Y1(self) -> ca.SX:
        """Y1(q, qd) = d(M qd)/d theta  (2.12)."""
        return ca.densify(ca.jacobian(self.h_expr(), self.theta))

    def Y2(self) -> ca.SX:
        """Y2(q, qd) = d(-Mdot qd + C qd + G + F)/d theta  (2.12)."""
        return ca.densify(ca.jacobian(self.g_expr(), self.theta))

    def X(self, alpha: ca.SX, alpha_dot: ca.SX) -> ca.SX:
        """X(q, qd, alpha, alpha_dot) = d(x_expr)/d theta  (2.39)."""
        return ca.densify(ca.jacobian(self.x_expr(alpha, alpha_dot), self.theta))
