"""The 3-DoF LSR arm of Appendix A.1: grouped-parameter model (A.1) derived from its URDF.

(A.1):  M(q) qdd + C(q, qd) qd + F qd = tau,  F = f I,  no gravity (horizontal plane), with

    m11 = p1 + p2 c23 + p3 c2 + p4 c3      m22 = p5 + p10 c3
    m12 = p5 + p6 c23 + p7 c2 + p4 c3      m23 = p8 + p9 c3     (missing in the print of (A.1);
    m13 = p8 + p6 c23 + p9 c3              m33 = p8              rows 2-3 of Y1 in Sec. 2.6 imply it)

and theta* = [p1 .. p10, f] (Sec. 2.6).  This module *derives* that structure from
``models/urdf/lsr_3dof.urdf``: the symbolic CRBA mass matrix M(q, pi) of the URDF (pi its
30 inertial parameters) is projected on the functions {1, c2, c3, c23, s2, s3, s23}; the
coefficient of each is a linear form in pi.  p1..p10 are *defined* by the slots of (A.1)
(p1 = constant of m11, p2 = c23-coefficient of m11, ..., p10 = c3-coefficient of m22) and
every other slot is checked to equal the p that (A.1) puts there; the sine coefficients
(nonzero only for a COM off the link axes) must vanish.  The C matrix is the Christoffel
matrix of the grouped M(q, p) (so Mdot - 2C is skew for every p, not only physical ones).

With x-axis COMs (m_i mass, X_i = m_i c_x,i, Z_i = I_zz,i about joint i, lengths l_i) the
map is (:func:`grouped_parameters_closed_form`, checked against the derived one):

    p1 = Z1 + Z2 + Z3 + (m2 + m3) l1^2 + m3 l2^2    p6  = l1 X3
    p2 = 2 l1 X3                                   p7  = l1 (X2 + m3 l2)
    p3 = 2 l1 (X2 + m3 l2)                         p8  = Z3
    p4 = 2 l2 X3                                   p9  = l2 X3
    p5 = Z2 + Z3 + m3 l2^2                         p10 = 2 l2 X3

A payload mass m_p at the end effector adds (m_p, m_p l3, m_p l3^2) to (m3, X3, Z3).  For
physical parameters therefore p2 = 2 p6, p3 = 2 p7, p4 = 2 p9 = p10: only 5 inertial
combinations (+ f) are independent, although the 11 regressor columns are.
"""
from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np
import pinocchio as pin

from ..errors import DeclarationError
from ..symbolic.manipulator import ManipulatorModel
from .robots import PROJECT_URDF_DIR, load_urdf
from .symbolic import Joint, SymbolicTree, christoffel_coriolis, model_joints, true_parameters

URDF_PATH = PROJECT_URDF_DIR / "lsr_3dof.urdf"
LENGTHS = (0.30, 0.24, 0.34)  # l1, l2, l3 of (A.3) [m]
GROUPED_NAMES = ("p1", "p2", "p3", "p4", "p5", "p6", "p7", "p8", "p9", "p10", "f")
BASIS = ("1", "c2", "c3", "c23", "s2", "s3", "s23")

#: (A.1): entry (row, col) of M -> ((p, basis function), ...).  (1, 2) = m23 is not printed in
#: (A.1); it follows from Y1 in Sec. 2.6 (and from the mathematics, see module doc).
A1_STRUCTURE: dict[tuple[int, int], tuple[tuple[str, str], ...]] = {
    (0, 0): (("p1", "1"), ("p2", "c23"), ("p3", "c2"), ("p4", "c3")),
    (0, 1): (("p5", "1"), ("p6", "c23"), ("p7", "c2"), ("p4", "c3")),
    (0, 2): (("p8", "1"), ("p6", "c23"), ("p9", "c3")),
    (1, 1): (("p5", "1"), ("p10", "c3")),
    (1, 2): (("p8", "1"), ("p9", "c3")),
    (2, 2): (("p8", "1"),),
}

#: The slot of (A.1) that defines each grouped parameter.
_DEFINING_SLOT = {
    "p1": (0, 0, "1"), "p2": (0, 0, "c23"), "p3": (0, 0, "c2"), "p4": (0, 0, "c3"),
    "p5": (0, 1, "1"), "p6": (0, 1, "c23"), "p7": (0, 1, "c2"),
    "p8": (0, 2, "1"), "p9": (0, 2, "c3"), "p10": (1, 1, "c3"),
}  # fmt: skip


def load_lsr_3dof(payload: float = 0.0) -> pin.Model:
    """The URDF model; ``payload`` [kg] adds a point mass at the end-effector frame ``ee``."""
    return with_payload(load_urdf(URDF_PATH), payload)


def with_payload(model: pin.Model, payload: float, frame: str = "ee") -> pin.Model:
    """Copy of ``model`` with a point mass ``payload`` [kg] at the origin of ``frame``
    (added to the inertia of the frame's parent joint); the model itself is not modified."""
    if payload < 0:
        raise DeclarationError(f"payload mass must be >= 0, got {payload}")
    if not model.existFrame(frame):
        raise DeclarationError(f"model '{model.name}' has no frame '{frame}' for the payload")
    out = pin.Model(model)
    if payload:
        ee = out.frames[out.getFrameId(frame)]
        point = pin.Inertia(float(payload), ee.placement.translation.copy(), np.zeros((3, 3)))
        out.inertias[ee.parentJoint] = out.inertias[ee.parentJoint] + point
    return out


def _basis_values(q: np.ndarray) -> np.ndarray:
    """Values of BASIS at configurations q (N x 3) -> (N x 7)."""
    q2, q3 = q[:, 1], q[:, 2]
    return np.column_stack(
        [np.ones_like(q2), np.cos(q2), np.cos(q3), np.cos(q2 + q3), np.sin(q2), np.sin(q3), np.sin(q2 + q3)]
    )


@lru_cache(maxsize=8)
def _coefficients(joints: tuple[Joint, ...]) -> np.ndarray:
    if len(joints) != 3 or any(j.kind != "revolute" for j in joints):
        raise DeclarationError("the arm of (A.1) has three revolute joints")
    tree = SymbolicTree(joints, ca.SX.sym("q", 3), (0.0, 0.0, 0.0), ())
    pi = ca.SX.sym("pi", 30)
    dM = ca.Function("dM", [tree.q], [ca.densify(ca.jacobian(ca.vec(tree.crba(pi)), pi))])  # 9 x 30
    qs = np.random.default_rng(7).uniform(-np.pi, np.pi, (40, 3))
    A = _basis_values(qs)  # 40 x 7
    stack = np.stack([np.array(dM(q)) for q in qs]).reshape(len(qs), -1)  # 40 x (9 * 30)
    coef, *_ = np.linalg.lstsq(A, stack, rcond=None)
    residual = np.abs(A @ coef - stack).max()
    if residual > 1e-12 * max(1.0, np.abs(stack).max()):
        raise DeclarationError(
            f"M(q) is not spanned by {BASIS} (residual {residual:.1e}); "
            "the model is not a planar 3R arm about parallel axes"
        )
    coef[np.abs(coef) < 1e-13] = 0.0
    return coef.reshape(len(BASIS), 3, 3, 30)  # [basis, col, row, pi]: vec() is column-major


def mass_matrix_coefficients(model: pin.Model | None = None) -> dict[tuple[int, int, str], np.ndarray]:
    """Derived from the symbolic CRBA of the URDF (default ``lsr_3dof.urdf``):
    (row, col, basis) -> linear form w (30,) in pi with M_rc(q, pi) = sum_b basis_b(q) w_rcb . pi,
    basis {1, c2, c3, c23, s2, s3, s23}."""
    coef = _coefficients(model_joints(load_urdf(URDF_PATH) if model is None else model))
    return {(r, c, b): coef[k, c, r].copy() for k, b in enumerate(BASIS) for r in range(3) for c in range(3)}


def grouped_parameter_map(model: pin.Model | None = None) -> np.ndarray:
    """P (10 x 30): [p1..p10] = P pi for the inertial parameters pi (Pinocchio order) of the
    URDF (default ``lsr_3dof.urdf``), after checking that every cosine slot of the derived M
    has the structure of (A.1)."""
    coefs = mass_matrix_coefficients(model)
    P = np.array([coefs[_DEFINING_SLOT[name]] for name in GROUPED_NAMES[:10]])
    index = {name: k for k, name in enumerate(GROUPED_NAMES[:10])}
    for r in range(3):
        for c in range(r, 3):
            for basis in BASIS[:4]:
                expected = np.zeros(30)
                for p_name, b in A1_STRUCTURE[(r, c)]:
                    if b == basis:
                        expected = expected + P[index[p_name]]
                got = coefs[(r, c, basis)]
                if np.abs(got - expected).max() > 1e-12:
                    raise DeclarationError(
                        f"derived m{r + 1}{c + 1} has a {basis} coefficient that differs from (A.1); "
                        "the URDF is not the 3-DoF arm of Appendix A.1"
                    )
    return P


def grouped_parameters(model: pin.Model | None = None, payload: float = 0.0, f: float | None = None) -> np.ndarray:
    """theta* = [p1..p10, f] of a URDF model of the arm (default: ``models/urdf/lsr_3dof.urdf``)
    with a point ``payload`` [kg] at the end effector; f defaults to the URDF damping (which
    must be equal on the three joints, as (A.1) assumes)."""
    model = with_payload(load_urdf(URDF_PATH) if model is None else model, payload)
    pi = true_parameters(model, "none")
    coefs = mass_matrix_coefficients(model)
    sine = max(abs(coefs[(r, c, b)] @ pi) for r in range(3) for c in range(3) for b in ("s2", "s3", "s23"))
    if sine > 1e-12:
        raise DeclarationError(
            "the link centres of mass are off the link axes (M has sine terms); "
            "(A.1) assumes c_y = 0 on every link"
        )
    if f is None:
        damping = np.asarray(model.damping, dtype=float)
        if np.ptp(damping) > 0:
            raise DeclarationError(f"(A.1) assumes f1 = f2 = f3, the URDF has damping {damping}; pass f explicitly")
        f = float(damping[0])
    return np.concatenate([grouped_parameter_map(model) @ pi, [f]])


def grouped_parameters_closed_form(
    masses: tuple[float, float, float],
    first_moments_x: tuple[float, float, float],
    inertias_zz: tuple[float, float, float],
    lengths: tuple[float, float, float] = LENGTHS,
    payload: float = 0.0,
) -> np.ndarray:
    """p1..p10 from link masses m_i, first moments X_i = m_i c_x,i and I_zz,i about joint i
    (x-axis COMs), plus an end-effector point payload (formulas in the module doc)."""
    m1, m2, m3 = masses
    _, X2, X3 = first_moments_x
    Z1, Z2, Z3 = inertias_zz
    l1, l2, l3 = lengths
    m3, X3, Z3 = m3 + payload, X3 + payload * l3, Z3 + payload * l3**2
    return np.array([
        Z1 + Z2 + Z3 + (m2 + m3) * l1**2 + m3 * l2**2,
        2 * l1 * X3,
        2 * l1 * (X2 + m3 * l2),
        2 * l2 * X3,
        Z2 + Z3 + m3 * l2**2,
        l1 * X3,
        l1 * (X2 + m3 * l2),
        Z3,
        l2 * X3,
        2 * l2 * X3,
    ])  # fmt: skip


def grouped_mass_matrix(q: ca.SX, p: ca.SX) -> ca.SX:
    """M(q, p) of (A.1) built from :data:`A1_STRUCTURE` (p = [p1..p10])."""
    q2, q3 = q[1], q[2]
    basis = {"1": 1, "c2": ca.cos(q2), "c3": ca.cos(q3), "c23": ca.cos(q2 + q3)}
    index = {name: k for k, name in enumerate(GROUPED_NAMES[:10])}
    M = ca.SX.zeros(3, 3)
    for (r, c), terms in A1_STRUCTURE.items():
        M[r, c] = sum(p[index[name]] * basis[b] for name, b in terms)
        M[c, r] = M[r, c]
    return M


def lsr_3dof_model(name: str = "lsr_3dof", model: pin.Model | None = None) -> ManipulatorModel:
    """Grouped-parameter ManipulatorModel of (A.1), theta = [p1..p10, f].

    M from (A.1) (structure verified against the URDF's symbolic CRBA by
    :func:`grouped_parameter_map`), C = Christoffel matrix of that M, G = 0, F = f qd.
    """
    grouped_parameter_map(model)  # raises when the URDF does not have the structure of (A.1)
    q, qd = ca.SX.sym("q", 3), ca.SX.sym("qd", 3)
    theta = ca.SX.sym("theta", len(GROUPED_NAMES))
    M = grouped_mass_matrix(q, theta[:10])
    return ManipulatorModel(
        name=name,
        q=q,
        qd=qd,
        theta=theta,
        M=M,
        C=christoffel_coriolis(M, q, qd),
        G=ca.SX.zeros(3),
        friction=theta[10] * qd,
        theta_names=GROUPED_NAMES,
        christoffel=True,
    )
