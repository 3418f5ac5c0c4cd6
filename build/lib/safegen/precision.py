"""The real type of the generated C: double (default) or single precision.

A model's generated files use one real type throughout.  In double precision the text is exactly
what the templates and CasADi's code generator write.  In single precision the same text goes through
:func:`to_single`, a C-token-aware rewrite:

* the type ``double`` becomes ``float`` (CasADi's kernels are generated with ``casadi_real`` = float);
* every floating literal gets the ``f`` suffix (``0.5`` -> ``0.5f``), so no expression is silently
  promoted to double -- on a single-precision FPU (Cortex-M4F, M33) a double operation is emulated in
  software, ~20x slower;
* every libm call takes its float variant (``sqrt`` -> ``sqrtf``, ``sin`` -> ``sinf`` ...) and the
  limits of ``<float.h>`` / ``<math.h>`` their float names (``DBL_EPSILON`` -> ``FLT_EPSILON``,
  ``HUGE_VAL`` -> ``HUGE_VALF``);
* a floating literal that float cannot represent (a magnitude below FLT_MIN or above FLT_MAX, e.g.
  ``1e-300``) is refused: tolerances must be written as named constants derived from the real type's
  epsilon and smallest normal number (:class:`RealType`), never as double-only numbers.

Comments, string and character literals are left as they are.

Tolerances.  Every threshold of a runtime algorithm in the templates is a named entry of
:data:`TOLERANCES`, rendered per real type (:func:`c_tolerances`): a double value (the one the double build
and the Python reference use) and the rule that carries it to another type -- it keeps the share of the
type's significand (relative tolerances: a power of the epsilon) or of its exponent range (floors near
the underflow threshold: a power of the smallest normal number).  In single precision a relative
tolerance of 1e-12 (eps_double^0.77) becomes 5e-06 (eps_single^0.77): the same number of significant
digits short of the type's resolution.  Iteration bounds follow the significand: a bisection gains one bit
per halving.
"""
from __future__ import annotations

import contextlib
import contextvars
import math
import re
import sys
from dataclasses import dataclass

from .errors import BuildError

PRECISIONS = ("double", "single")

#: libm functions with a float variant (C99 7.12); called names are rewritten with the suffix f
LIBM = ("acos", "asin", "atan", "atan2", "cos", "sin", "tan", "acosh", "asinh", "atanh", "cosh", "sinh", "tanh",
        "exp", "exp2", "expm1", "log", "log10", "log1p", "log2", "cbrt", "fabs", "hypot", "pow", "sqrt", "erf",
        "erfc", "ceil", "floor", "round", "trunc", "fmod", "fmax", "fmin", "copysign", "nextafter", "ldexp",
        "frexp", "lround")
#: float names of the double limits
LIMITS = {"DBL_EPSILON": "FLT_EPSILON", "DBL_MIN": "FLT_MIN", "DBL_MAX": "FLT_MAX", "HUGE_VAL": "HUGE_VALF",
          "DBL_MANT_DIG": "FLT_MANT_DIG"}

FLT_MIN = 1.1754943508222875e-38
FLT_MAX = 3.4028234663852886e38


@dataclass(frozen=True)
class RealType:
    """What the generated code and the tolerances derived from it need to know of a real type."""

    name: str          # "double" or "single"
    c_type: str        # "double" or "float"
    eps: float         # machine epsilon (DBL_EPSILON, FLT_EPSILON)
    tiny: float        # smallest positive normal number (DBL_MIN, FLT_MIN)
    mant_bits: int     # significand bits: bounds bisection counts (a halving gains one bit)


REALS = {"double": RealType("double", "double", sys.float_info.epsilon, sys.float_info.min, 53),
         "single": RealType("single", "float", 2.0 ** -23, FLT_MIN, 24)}


@dataclass(frozen=True)
class Tolerance:
    """A named threshold of the generated C; its double value and the rule that derives it per type.

    ``basis`` "eps": ``value(real) = real.eps ** k`` with ``k = log(double) / log(eps_double)``;
    "tiny": the same with the smallest normal number.  The result is rounded to one significant digit,
    so the double value is reproduced exactly (it is a round number by construction).  "twin": a band
    that exists only so that the double C and its Python twin take the same discrete decision on values
    equal up to rounding; another precision has no twin and takes the exact comparison (0)."""

    name: str
    double: float
    basis: str        # "eps" or "tiny"
    doc: str

    def exponent(self) -> float:
        return math.log(self.double) / math.log(getattr(REALS["double"], self.basis))

    def value(self, real_type: "RealType") -> float:
        if self.basis == "twin":
            return self.double if real_type.name == "double" else 0.0
        v = getattr(real_type, self.basis) ** self.exponent()
        digits = math.floor(math.log10(v))
        return float(f"{round(v / 10.0 ** digits)}e{digits}")


#: every tolerance of the templates (C macro ``SG_TOL_<name>`` or the template variable ``tol.<name>``)
TOLERANCES = {t.name: t for t in (
    Tolerance("RANK_RTOL", 1e-10, "eps", "eigenvalues above RANK_RTOL lambda_max count for the rank "
              "(Assumption 2.2 / 5.5 / 7.2); codegen/methods/cl_blf.py, iadp.py, rsrl.py"),
    Tolerance("TIE_RTOL", 1e-10, "twin", "relative tie band of the history-stack / buffer replacement: the "
              "first slot within it of the best candidate wins.  In single precision candidates differ at the "
              "rounding level, and any band of that size (5e-7 measured) makes the first slot win where the "
              "best should: blf_cl_2dof's theta error at 100 s grows from 0.46 % to 3.4 %; the exact maximum "
              "(band 0) gives 0.46 %, as double does"),
    Tolerance("ROW_NORM_MIN", 1e-12, "eps", "a QP row of smaller norm is a constant row (codegen/qp.py)"),
    Tolerance("ALPHA_TIE_RTOL", 1e-12, "twin", "tie band of the HO-CBF coefficient LP (4.14): the first "
              "candidate within it of the best wins, so that C and Python agree (codegen/qp.py)"),
    Tolerance("ENUM_TOL", 1e-9, "eps", "KKT tolerance of the active-set enumeration QP (codegen/qp.py)"),
    Tolerance("ENUM_PIVOT", 1e-12, "eps", "relative pivot floor of its Cholesky factorisation"),
    Tolerance("INTERVENE_RTOL", 1e-9, "eps", "the CBF filter intervened when it moved u by more than this "
              "share of the input bound (codegen/methods/iadp.py)"),
    Tolerance("RIDGE", 1e-9, "eps", "ridge of the IRLS weighted least squares of the IL-CBF fit (4.9)"),
    Tolerance("DIR_MIN", 1e-12, "eps", "smallest robot-to-cluster distance that defines a frame direction"),
    Tolerance("EIG_WIDEN", 1e-15, "eps", "relative widening of the Gershgorin interval of the bisection"),
    Tolerance("U_CLAMP", 1e-12, "eps", "|u|/beta is clamped to 1 - U_CLAMP where the non-quadratic input cost "
              "(6.11) is evaluated at an applied command (codegen/symbolic/iadp.py: applied_z); a CasADi kernel "
              "constant, taken from the precision being generated (kernel_tolerance)"),
    Tolerance("QP_TOL", 1e-8, "eps", "qrqp's constr_viol_tol and dual_inf_tol (CasADi's defaults in double; "
              "codegen/qp.py, a kernel constant)"),
    Tolerance("FLOOR", 1e-300, "tiny", "magnitude floor of divisions and of the bisection's interval "
              "(a quantity below it counts as zero)"),
    Tolerance("PIVMIN_RTOL", 1e-290, "tiny", "Sturm-count pivot floor relative to the matrix scale (LAPACK's "
              "pivmin, dstebz)"),
)}


def tolerance(name: str, precision: str) -> float:
    """The value of tolerance ``name`` in ``precision``."""
    return TOLERANCES[name].value(real(precision))


def carry_tolerance(value, precision: str):
    """A tolerance parameter's double default ``value`` (array) carried to ``precision`` by the epsilon rule
    of :class:`Tolerance` (its largest entry sets the factor; unchanged in double)."""
    import numpy as np

    value = np.asarray(value, float)
    if real(precision).name == "double":
        return value
    rule = Tolerance("parameter", float(np.max(value)), "eps", "a tolerance parameter's default")
    return value * (rule.value(real(precision)) / rule.double)


#: the precision whose kernels are being built (export.generate sets it around the CasADi graph
#: construction; the Python reference builds its Functions in double)
_KERNEL_PRECISION = contextvars.ContextVar("safegen_kernel_precision", default="double")


@contextlib.contextmanager
def building_kernels(precision: str):
    """Within this block, :func:`kernel_tolerance` gives the tolerances of ``precision``."""
    token = _KERNEL_PRECISION.set(real(precision).name)
    try:
        yield
    finally:
        _KERNEL_PRECISION.reset(token)


def kernel_tolerance(name: str) -> float:
    """Tolerance ``name`` for a constant inside a CasADi expression: the value of the precision whose
    kernels are being built (double outside :func:`building_kernels`)."""
    return tolerance(name, _KERNEL_PRECISION.get())


def c_tolerances(precision: str) -> dict[str, str]:
    """{name: C literal} of every tolerance in ``precision`` (rendered as double literals: ``to_single``
    adds the float suffix)."""
    rt = real(precision)
    return {n: repr(t.value(rt)) for n, t in TOLERANCES.items()}


#: halvings of the eigenvalue bisection: more than enough to reach the relative stop from a Gershgorin
#: interval (each halving gains one bit; the stop needs about mant_bits + log2(width / |lambda|))
BISECTION_MAX = {"double": 200, "single": 100}


def real(precision: str) -> RealType:
    if precision not in REALS:
        raise BuildError(f"unknown precision {precision!r}: choose one of {', '.join(PRECISIONS)}")
    return REALS[precision]


# one C token class per alternative; only `code` pieces are rewritten
_SPLIT = re.compile(r'(/\*.*?\*/|//[^\n]*|"(?:\\.|[^"\\\n])*"|\'(?:\\.|[^\'\\\n])*\')', re.S)
_FLOAT = re.compile(r"(?<![\w.])((?:\d+\.\d*|\.\d+)(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)(?![\w.])")
_LIBM = re.compile(r"\b(" + "|".join(LIBM) + r")(\s*\()")
_LIMIT = re.compile(r"\b(" + "|".join(LIMITS) + r")\b")
_DOUBLE = re.compile(r"\bdouble\b")


def _code_to_single(code: str, where: str) -> str:
    def lit(m: re.Match) -> str:
        text = m.group(1)
        v = abs(float(text))
        if v != 0.0 and not (FLT_MIN <= v <= FLT_MAX):
            raise BuildError(f"{where}: the literal {text} is not representable in single precision; write the "
                             "tolerance as a named constant of the real type (SG_EPS, SG_TINY, ...)")
        return text + "f"

    code = _FLOAT.sub(lit, code)
    code = _LIBM.sub(lambda m: m.group(1) + "f" + m.group(2), code)
    code = _LIMIT.sub(lambda m: LIMITS[m.group(1)], code)
    return _DOUBLE.sub("float", code)


def to_single(text: str, where: str = "generated C") -> str:
    """The single-precision form of generated C ``text`` (see the module docstring)."""
    parts = _SPLIT.split(text)
    # even indices are code, odd ones comments and string/character literals (kept verbatim)
    return "".join(_code_to_single(p, where) if i % 2 == 0 else p for i, p in enumerate(parts))


def convert(text: str, precision: str, where: str = "generated C") -> str:
    """``text`` in the real type of ``precision`` (unchanged for double)."""
    return text if real(precision).name == "double" else to_single(text, where)
