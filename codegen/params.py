"""Parameters: declaration, documentation, parsing of ``--set NAME=VALUE`` and validation.

Every number a user can change is a :class:`Param` with a default, a unit, a meaning and the
equation it appears in, so ``safegen show`` can list it and ``--set`` can override it without
regenerating code: parameters are runtime inputs of the generated controller, plant and harness.
"""
from __future__ import annotations

import ast
import math
import operator
from dataclasses import dataclass
from typing import Callable, Iterable, Mapping

import numpy as np

from .errors import ParameterError

ROLES = ("plant", "controller", "scenario")


@dataclass(frozen=True)
class Param:
    """One declared parameter.

    ``size`` is the number of entries (1 for a scalar); values are float64 arrays of that size,
    or ints for ``integer=True``.  ``low``/``high`` are inclusive bounds checked per entry;
    ``check`` is an extra validator returning an error message or None.
    """

    name: str
    default: float | int | tuple
    unit: str
    doc: str
    eq: str = ""
    role: str = "controller"
    size: int = 1
    integer: bool = False
    low: float | None = None
    high: float | None = None
    positive: bool = False
    check: Callable[[np.ndarray], str | None] | None = None

    def __post_init__(self) -> None:
        if self.role not in ROLES:
            raise ValueError(f"parameter {self.name}: role must be one of {ROLES}")
        if not self.name.isidentifier():
            raise ValueError(f"parameter name {self.name!r} is not an identifier")
        # Validate the default itself: a declaration with an invalid default is a bug.
        self.coerce(self.default)

    def coerce(self, value) -> np.ndarray:
        """Turn ``value`` (number, list, array) into this parameter's canonical array, or raise."""
        arr = np.asarray(value, dtype=float).reshape(-1)
        if arr.size == 1 and self.size > 1:
            arr = np.full(self.size, float(arr[0]))  # a scalar broadcasts over a vector parameter
        if arr.size != self.size:
            raise ParameterError(
                f"{self.name}: expected {self._shape_text()}, got {arr.size} value(s)"
            )
        if not np.all(np.isfinite(arr)):
            raise ParameterError(f"{self.name}: values must be finite, got {arr.tolist()}")
        if self.integer:
            if not np.all(arr == np.round(arr)):
                raise ParameterError(f"{self.name}: expected an integer, got {arr.tolist()}")
        if self.positive and np.any(arr <= 0):
            raise ParameterError(f"{self.name}: must be > 0, got {arr.tolist()}")
        if self.low is not None and np.any(arr < self.low):
            raise ParameterError(f"{self.name}: must be >= {self.low}, got {arr.tolist()}")
        if self.high is not None and np.any(arr > self.high):
            raise ParameterError(f"{self.name}: must be <= {self.high}, got {arr.tolist()}")
        if self.check is not None:
            msg = self.check(arr)
            if msg:
                raise ParameterError(f"{self.name}: {msg}")
        return arr

    def _shape_text(self) -> str:
        kind = "integer" if self.integer else "number"
        return f"one {kind}" if self.size == 1 else f"{self.size} {kind}s as [a,b,...]"

    def default_array(self) -> np.ndarray:
        return self.coerce(self.default)


# ---------------------------------------------------------------- value parsing
_BINOPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul,
           ast.Div: operator.truediv, ast.Pow: operator.pow}
_NAMES = {"pi": math.pi, "e": math.e, "inf": math.inf}
_FUNCS = {"sqrt": math.sqrt, "sin": math.sin, "cos": math.cos, "exp": math.exp}


def _eval_node(node):
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)):
        return float(node.value)
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        v = _eval_node(node.operand)
        return -v if isinstance(node.op, ast.USub) else v
    if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
        return _BINOPS[type(node.op)](_eval_node(node.left), _eval_node(node.right))
    if isinstance(node, ast.Name) and node.id in _NAMES:
        return _NAMES[node.id]
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in _FUNCS \
            and len(node.args) == 1 and not node.keywords:
        return _FUNCS[node.func.id](_eval_node(node.args[0]))
    if isinstance(node, (ast.List, ast.Tuple)):
        return [_eval_node(e) for e in node.elts]
    raise ValueError("unsupported")


def parse_value(text: str):
    """Parse a ``--set`` value: a number, an arithmetic expression (``pi/6``) or a list ``[a,b]``.

    Only literals, + - * / **, pi, e, sqrt/sin/cos/exp are accepted; nothing is executed.
    """
    try:
        tree = ast.parse(text.strip(), mode="eval")
        value = _eval_node(tree.body)
    except (SyntaxError, ValueError, ZeroDivisionError, OverflowError, TypeError) as exc:
        raise ParameterError(
            f"cannot read {text!r} as a number or a list like [1.0, 2.0] ({type(exc).__name__})"
        ) from None
    if isinstance(value, list) and any(isinstance(v, list) for v in value):
        raise ParameterError(f"nested lists are not supported: {text!r}")
    return value


def parse_assignments(items: Iterable[str]) -> dict[str, object]:
    """Turn ``["k1=[40,30]", "kt=200"]`` into ``{"k1": [40.0, 30.0], "kt": 200.0}``."""
    out: dict[str, object] = {}
    for item in items:
        if "=" not in item:
            raise ParameterError(f"--set expects NAME=VALUE, got {item!r}")
        name, text = item.split("=", 1)
        name = name.strip()
        if not name:
            raise ParameterError(f"--set expects NAME=VALUE, got {item!r}")
        try:
            out[name] = parse_value(text)
        except ParameterError as exc:
            raise ParameterError(f"--set {name}: {exc}") from None
    return out


class ParamSet:
    """An ordered, read-only collection of declared parameters (names unique)."""

    def __init__(self, params: Iterable[Param]):
        self._params: dict[str, Param] = {}
        for p in params:
            if p.name in self._params:
                raise ValueError(f"parameter {p.name!r} declared twice")
            self._params[p.name] = p

    def __iter__(self):
        return iter(self._params.values())

    def __contains__(self, name: str) -> bool:
        return name in self._params

    def __getitem__(self, name: str) -> Param:
        return self._params[name]

    def names(self) -> list[str]:
        return list(self._params)

    def by_role(self, role: str) -> list[Param]:
        return [p for p in self if p.role == role]

    def resolve(self, overrides: Mapping[str, object] | None = None) -> dict[str, np.ndarray]:
        """Defaults with ``overrides`` applied; unknown names and bad values raise ParameterError."""
        overrides = dict(overrides or {})
        unknown = sorted(set(overrides) - set(self._params))
        if unknown:
            import difflib

            hints = []
            for name in unknown:
                close = difflib.get_close_matches(name, self.names(), n=1)
                hints.append(f"{name}" + (f" (did you mean {close[0]}?)" if close else ""))
            raise ParameterError(
                "unknown parameter(s): " + ", ".join(hints) + ". `safegen show MODEL` lists them."
            )
        values = {}
        for p in self:
            values[p.name] = p.coerce(overrides[p.name]) if p.name in overrides else p.default_array()
        return values


def scalar(values: Mapping[str, np.ndarray], name: str) -> float:
    """The scalar value of parameter ``name``."""
    return float(np.asarray(values[name]).reshape(-1)[0])


def format_value(arr: np.ndarray, integer: bool = False) -> str:
    """Short human form of a parameter value, as accepted back by ``--set``."""
    arr = np.asarray(arr).reshape(-1)
    fmt = (lambda v: str(int(v))) if integer else (lambda v: f"{v:.6g}")
    if arr.size == 1:
        return fmt(arr[0])
    return "[" + ", ".join(fmt(v) for v in arr) + "]"
