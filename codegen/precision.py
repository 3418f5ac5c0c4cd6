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
"""
from __future__ import annotations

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
