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

#: upper bound of step-count parameters ("every k steps"): more than eleven days at 1 kHz, and far
#: below INT_MAX, so no counter arithmetic on them can overflow a 32-bit int
STEP_COUNT_MAX = 1_000_000_000


@dataclass(frozen=True)
class Param:
    """One declared parameter and its domain.

    ``size`` is the number of entries (1 for a scalar); values are float64 arrays of that size,
    or ints for ``integer=True``.  The domain is declared once and enforced twice from the same
    declaration: by ``--set`` validation here and by the generated C ``<model>_init`` (through
    ``<model>_param_check``, :func:`c_conditions`):

    * every entry is finite;
    * ``positive``: > 0; ``above``: > above (strict); ``low``/``high``: inclusive bounds per entry
      (integer controller parameters must declare both, so no step can overflow or divide by them);
    * ``require``: conditions ``(expression, reason)`` over this and other parameters of the same
      struct, elementwise (a scalar broadcasts), e.g. ``("alpha_min <= alpha_bar", "...")``; the
      expression language is :data:`EXPR_HELP`.  Declare a condition on the *later* of the parameters it
      names (e.g. on ``W0`` for ``abs(W0) <= W_max`` with ``W_max`` declared first): both enforcers then
      name the same parameter, since every earlier parameter is already known to be finite.

    ``check`` is a Python-only validator (returning an error message or None) for conditions the
    generated C cannot state (e.g. on scenario geometry); controller parameters must not use it.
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
    above: float | None = None
    require: tuple[tuple[str, str], ...] = ()
    #: names of an enumerated integer parameter: ``(("alg4", 4), ("alg5", 5))``; ``--set`` accepts the
    #: names and the codes, ``show`` and summary.json show the names
    choices: tuple[tuple[str, int], ...] = ()
    #: the default is a numerical tolerance of the double controller: a controller generated in another
    #: precision starts from that type's value (the double default carried by safegen.precision's rule,
    #: a power of the type's epsilon); an explicit --set value is taken as given
    tolerance: bool = False

    def __post_init__(self) -> None:
        if self.role not in ROLES:
            raise ValueError(f"parameter {self.name}: role must be one of {ROLES}")
        if not self.name.isidentifier():
            raise ValueError(f"parameter name {self.name!r} is not an identifier")
        for expr, _ in self.require:
            parse_condition(expr)   # a malformed condition is a declaration bug
        if self.choices:
            codes = [c for _, c in self.choices]
            if not self.integer or len(set(codes)) != len(codes) or not all(n.isidentifier() for n, _ in self.choices):
                raise ValueError(f"parameter {self.name}: choices need an integer parameter, distinct codes and "
                                 "identifier names")
        # Validate the default itself: a declaration with an invalid default is a bug.
        self.coerce(self.default)

    def coerce(self, value) -> np.ndarray:
        """Turn ``value`` (number, list, array, or a choice's name) into this parameter's canonical
        array, or raise."""
        if isinstance(value, str) or (isinstance(value, (list, tuple)) and any(isinstance(v, str) for v in value)):
            value = self._codes_of(value)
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
        if self.choices and not np.all(np.isin(arr, [c for _, c in self.choices])):
            raise ParameterError(f"{self.name}: expected one of {self.choices_text()}, got {arr.tolist()}")
        if self.positive and np.any(arr <= 0):
            raise ParameterError(f"{self.name}: must be > 0, got {arr.tolist()}")
        if self.above is not None and np.any(arr <= self.above):
            raise ParameterError(f"{self.name}: must be > {self.above}, got {arr.tolist()}")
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

    def _codes_of(self, value):
        names = dict(self.choices)
        items = [value] if isinstance(value, str) else list(value)
        out = []
        for v in items:
            if isinstance(v, str):
                if v not in names:
                    if not self.choices:
                        raise ParameterError(f"{self.name}: {v!r} is not a number (this parameter has no named "
                                             "choices)")
                    raise ParameterError(f"{self.name}: unknown choice {v!r}; expected one of {self.choices_text()}")
                v = names[v]
            out.append(v)
        return out[0] if isinstance(value, str) else out

    def choices_text(self) -> str:
        return ", ".join(f"{n} ({c})" for n, c in self.choices)

    def display(self, arr) -> object:
        """summary.json's form of a value: choice names for enumerated parameters, else numbers."""
        arr = np.asarray(arr).reshape(-1)
        if self.choices:
            names = {c: n for n, c in self.choices}
            out = [names.get(int(v), int(v)) for v in arr]
            return out[0] if self.size == 1 else out
        if self.integer and self.size == 1:
            return int(arr[0])
        return arr.tolist() if self.size > 1 else float(arr[0])

    def domain_text(self) -> str:
        """The declared domain in words (``safegen show``, error messages)."""
        if self.choices:
            return "one of " + self.choices_text()
        parts = ["integer" if self.integer else "finite"]
        if self.positive:
            parts.append("> 0")
        if self.above is not None:
            parts.append(f"> {self.above:g}")
        if self.low is not None:
            parts.append(f">= {self.low:g}")
        if self.high is not None:
            parts.append(f"<= {self.high:g}")
        parts += [expr for expr, _ in self.require]
        return ", ".join(parts)

    def c_conditions(self, member: Callable[[str, bool], str], sizes: Mapping[str, int]) -> list[tuple[int, str]]:
        """C conditions (true = inside the domain) as ``(entries, condition on entry i)`` pairs: the
        parameter's own conditions over its ``size`` entries, then each ``require`` over the entries it
        broadcasts to (a condition on a scalar may name a vector: ``abs(W0) <= W_max``).

        ``member(name, indexed)`` renders a parameter of the same struct (``p->k1[i]`` or ``p->kt``);
        ``sizes`` gives every parameter's size.  Finiteness is tested on the IEEE bit pattern
        (``sg_isfinite``), so the check survives ``-ffast-math``.
        """
        v = member(self.name, self.size > 1)
        conds = [] if self.integer else [f"sg_isfinite({v})"]
        if self.integer and (self.low is None or self.high is None):
            raise ValueError(f"parameter {self.name}: an integer controller parameter needs low and high "
                             "(no step may overflow, divide or index by an unbounded value)")
        if self.positive:
            conds.append(f"{v} > {_c_num(0, self.integer)}")
        if self.above is not None:
            conds.append(f"{v} > {_c_num(self.above, self.integer)}")
        if self.low is not None:
            conds.append(f"{v} >= {_c_num(self.low, self.integer)}")
        if self.high is not None:
            conds.append(f"{v} <= {_c_num(self.high, self.integer)}")
        if self.choices:
            conds.append("(" + " || ".join(f"{v} == {c}" for _, c in self.choices) + ")")
        out = [(self.size, c) for c in conds]
        for expr, _ in self.require:
            n = condition_entries(expr, sizes)
            out.append((n, condition_to_c(expr, member, sizes, n)))
        return out


def _c_num(x: float, integer: bool) -> str:
    if integer:
        if float(x) != int(x):
            raise ValueError(f"integer bound {x} is not an integer")
        return str(int(x))
    r = repr(float(x))
    return r if any(ch in r for ch in ".e") else r + ".0"


# ------------------------------------------------------- domain conditions
#: what a ``Param.require`` expression may contain
EXPR_HELP = ("parameter names of the same struct, entries name[k], numbers, + - * /, abs(), sqrt(), "
             "comparisons (< <= > >= == !=), and/or/not; evaluated per entry, scalars broadcast")
_CMP = {ast.Lt: ("<", operator.lt), ast.LtE: ("<=", operator.le), ast.Gt: (">", operator.gt),
        ast.GtE: (">=", operator.ge), ast.Eq: ("==", operator.eq), ast.NotEq: ("!=", operator.ne)}
_ARITH = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/"}
_COND_FUNCS = {"abs": ("fabs", np.abs), "sqrt": ("sqrt", np.sqrt)}


def parse_condition(expr: str) -> ast.AST:
    """Parse and check a ``require`` expression (raises ValueError naming what is not allowed)."""
    tree = ast.parse(expr, mode="eval").body

    def visit(n):
        if isinstance(n, ast.BoolOp) and isinstance(n.op, (ast.And, ast.Or)):
            for v in n.values:
                visit(v)
        elif isinstance(n, ast.UnaryOp) and isinstance(n.op, (ast.Not, ast.USub)):
            visit(n.operand)
        elif isinstance(n, ast.Compare) and len(n.ops) == 1 and type(n.ops[0]) in _CMP:
            visit(n.left)
            visit(n.comparators[0])
        elif isinstance(n, ast.BinOp) and type(n.op) in _ARITH:
            visit(n.left)
            visit(n.right)
        elif isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id in _COND_FUNCS \
                and len(n.args) == 1 and not n.keywords:
            visit(n.args[0])
        elif isinstance(n, ast.Subscript) and isinstance(n.value, ast.Name) \
                and isinstance(n.slice, ast.Constant) and isinstance(n.slice.value, int):
            pass
        elif isinstance(n, ast.Name) or (isinstance(n, ast.Constant) and isinstance(n.value, (int, float))):
            pass
        else:
            raise ValueError(f"condition {expr!r}: {ast.dump(n)[:40]} is not allowed ({EXPR_HELP})")

    visit(tree)
    return tree


def condition_names(expr: str) -> set[str]:
    return {n.id for n in ast.walk(parse_condition(expr)) if isinstance(n, ast.Name)} - set(_COND_FUNCS)


def evaluate_condition(expr: str, values: Mapping[str, np.ndarray]) -> np.ndarray:
    """Elementwise truth of a ``require`` expression (numpy broadcasting)."""
    def ev(n):
        if isinstance(n, ast.BoolOp):
            parts = [ev(v) for v in n.values]
            out = parts[0]
            for q in parts[1:]:
                out = np.logical_and(out, q) if isinstance(n.op, ast.And) else np.logical_or(out, q)
            return out
        if isinstance(n, ast.UnaryOp):
            return np.logical_not(ev(n.operand)) if isinstance(n.op, ast.Not) else -ev(n.operand)
        if isinstance(n, ast.Compare):
            return _CMP[type(n.ops[0])][1](ev(n.left), ev(n.comparators[0]))
        if isinstance(n, ast.BinOp):
            a, b = ev(n.left), ev(n.right)
            return {ast.Add: a + b, ast.Sub: a - b, ast.Mult: a * b}.get(type(n.op)) \
                if not isinstance(n.op, ast.Div) else a / b
        if isinstance(n, ast.Call):
            return _COND_FUNCS[n.func.id][1](ev(n.args[0]))
        if isinstance(n, ast.Subscript):
            return np.asarray(values[n.value.id], float).reshape(-1)[n.slice.value]
        if isinstance(n, ast.Name):
            return np.asarray(values[n.id], float).reshape(-1)
        return np.asarray(float(n.value))

    with np.errstate(all="ignore"):
        return np.asarray(ev(parse_condition(expr)), bool).reshape(-1)


def condition_entries(expr: str, sizes: Mapping[str, int]) -> int:
    """How many entries a ``require`` condition has: the common size of the vectors it names whole
    (1 if it names only scalars and entries ``name[k]``)."""
    tree = parse_condition(expr)
    subscripted = {id(n.value) for n in ast.walk(tree) if isinstance(n, ast.Subscript)}
    whole = {n.id for n in ast.walk(tree)
             if isinstance(n, ast.Name) and id(n) not in subscripted and n.id not in _COND_FUNCS}
    vec = {sizes[n] for n in whole if sizes.get(n, 1) > 1}
    if len(vec) > 1:
        raise ValueError(f"condition {expr!r} names vectors of different sizes {sorted(vec)}")
    return vec.pop() if vec else 1


def condition_to_c(expr: str, member: Callable[[str, bool], str], sizes: Mapping[str, int], size: int) -> str:
    """The C twin of :func:`evaluate_condition` for entry ``i`` (parameters of size > 1 are indexed)."""
    def c(n):
        if isinstance(n, ast.BoolOp):
            op = " && " if isinstance(n.op, ast.And) else " || "
            return "(" + op.join(c(v) for v in n.values) + ")"
        if isinstance(n, ast.UnaryOp):
            return f"!({c(n.operand)})" if isinstance(n.op, ast.Not) else f"(-{c(n.operand)})"
        if isinstance(n, ast.Compare):
            a, b = c(n.left), c(n.comparators[0])
            # equality as two ordered comparisons: the same truth values as == / != (NaN included), and
            # no exact floating-point comparison for the compiler to warn about (-Wfloat-equal)
            if isinstance(n.ops[0], ast.Eq):
                return f"({a} <= {b} && {a} >= {b})"
            if isinstance(n.ops[0], ast.NotEq):
                return f"!({a} <= {b} && {a} >= {b})"
            return f"({a} {_CMP[type(n.ops[0])][0]} {b})"
        if isinstance(n, ast.BinOp):
            return f"({c(n.left)} {_ARITH[type(n.op)]} {c(n.right)})"
        if isinstance(n, ast.Call):
            return f"{_COND_FUNCS[n.func.id][0]}({c(n.args[0])})"
        if isinstance(n, ast.Subscript):
            name, k = n.value.id, n.slice.value
            if name not in sizes or not 0 <= k < sizes[name]:
                raise ValueError(f"condition {expr!r}: {name}[{k}] is not an entry of a parameter of this struct")
            return f"{member(name, False)}[{k}]" if sizes[name] > 1 else member(name, False)
        if isinstance(n, ast.Name):
            if n.id not in sizes:
                raise ValueError(f"condition {expr!r}: {n.id} is not a parameter of this struct")
            if sizes[n.id] not in (1, size) and size > 1:
                raise ValueError(f"condition {expr!r}: {n.id} has {sizes[n.id]} entries, not 1 or {size}")
            return member(n.id, sizes[n.id] > 1)
        return _c_num(n.value, False)

    return c(parse_condition(expr))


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


def split_entry(text: str) -> tuple[str, int | None]:
    """``NAME`` -> (NAME, None); ``NAME[i]`` (one entry of a vector parameter) -> (NAME, i)."""
    text = text.strip()
    if not (text.endswith("]") and "[" in text):
        return text, None
    name, idx = text[:-1].split("[", 1)
    try:
        return name.strip(), int(idx)
    except ValueError:
        raise ParameterError(f"{text!r}: the entry index must be an integer") from None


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
        if _NAME_LIST.fullmatch(text.strip()):
            # a choice's name (``replay=alg5``) or a list of names; the parameter resolves it
            words = [w.strip() for w in text.strip().strip("[]").split(",")]
            out[name] = words[0] if not text.strip().startswith("[") else words
            continue
        try:
            out[name] = parse_value(text)
        except ParameterError as exc:
            raise ParameterError(f"--set {name}: {exc}") from None
    return out


#: a bare identifier that is no constant of the value language, or a list of them
_NAME_LIST = __import__("re").compile(r"(?!(?:pi|e|inf)$)[A-Za-z_]\w*|\[\s*[A-Za-z_]\w*(\s*,\s*[A-Za-z_]\w*)*\s*\]")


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

    def resolve(self, overrides: Mapping[str, object] | None = None,
                precision: str = "double") -> dict[str, np.ndarray]:
        """Defaults with ``overrides`` applied; unknown names and bad values raise ParameterError.
        ``precision``: the controller's real type (the defaults of ``tolerance`` parameters follow it)."""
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
            if p.name in overrides:
                values[p.name] = p.coerce(overrides[p.name])
            elif p.tolerance:
                from .precision import carry_tolerance

                values[p.name] = carry_tolerance(p.default_array(), precision)
            else:
                values[p.name] = p.default_array()
        self.check_requirements(values)
        return values

    def check_requirements(self, values: Mapping[str, np.ndarray]) -> None:
        """Raise ParameterError for the first declared ``require`` condition that does not hold."""
        for p in self:
            for expr, reason in p.require:
                missing = condition_names(expr) - set(values)
                if missing:
                    raise ValueError(f"parameter {p.name}: condition {expr!r} names unknown {sorted(missing)}")
                ok = evaluate_condition(expr, values)
                if not np.all(ok):
                    shown = {n: np.asarray(values[n]).tolist() for n in sorted(condition_names(expr))}
                    raise ParameterError(f"{p.name}: {expr} does not hold ({reason}); values {shown}")


def first_violation(params: Iterable[Param], values: Mapping[str, np.ndarray]) -> int:
    """Python twin of the generated ``<model>_param_check``: the index (declaration order) of the first
    parameter of ``params`` outside its declared domain (finite, positive/above/low/high, choices,
    ``require``), or -1 when all are inside."""
    for i, p in enumerate(params):
        try:
            p.coerce(values[p.name])
        except ParameterError:
            return i
        if not all(np.all(evaluate_condition(expr, values)) for expr, _ in p.require):
            return i
    return -1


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
