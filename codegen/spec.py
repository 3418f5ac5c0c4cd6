"""Declarations: plant, scenario, controller method and the model that binds them.

The split mirrors Drake and Pinocchio: a declaration is immutable symbolic data plus parameters;
simulation (``simulate.py`` in Python, ``harness/`` in C) owns time; a controller's runtime state
lives in a separate, mutable object (Python) or struct (C).

* :class:`Plant`     -- ``xdot = f(x, u, p)`` as CasADi expressions; ``p`` are plant parameters.
* :class:`Scenario`  -- reference trajectory ``y_d(t)`` (derivatives derived by CasADi), initial state,
  sampling, duration, events (parameter changes during the run), monitored signals and sets.
* :class:`ControllerMethod` -- one method of the dissertation: symbolic kernels (CasADi Functions),
  a C runtime template and a Python reference runtime with identical discrete-time semantics.
* :class:`Model`     -- a catalogue entry ``(plant, controller, scenario)``, what the CLI calls MODEL.
"""
from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Callable, ClassVar, Mapping, Sequence

import casadi as ca
import numpy as np

from .errors import DeclarationError, ParameterError
from .params import Param, ParamSet


def _col(x: ca.SX, what: str) -> ca.SX:
    if not isinstance(x, ca.SX):
        raise DeclarationError(f"{what} must be a CasADi SX expression, got {type(x).__name__}")
    if x.shape[1] != 1:
        raise DeclarationError(f"{what} must be a column vector, got shape {x.shape}")
    return x


def _names(names: Sequence[str] | None, base: str, size: int, what: str) -> tuple[str, ...]:
    if names is None:
        return tuple(f"{base}{i + 1}" for i in range(size))
    names = tuple(names)
    if len(names) != size:
        raise DeclarationError(f"{what}: {len(names)} names for {size} entries")
    return names


# ====================================================================== plant
@dataclass(frozen=True)
class Plant:
    """Continuous-time plant ``xdot = f(x, u, p)``.

    ``params`` are the plant-role parameters; their values, concatenated in order, form ``p``.
    ``p_syms`` maps each parameter name to the SX symbol used in ``xdot``.
    """

    name: str
    x: ca.SX
    u: ca.SX
    xdot: ca.SX
    params: tuple[Param, ...]
    p_syms: tuple[ca.SX, ...]
    state_names: tuple[str, ...] | None = None
    input_names: tuple[str, ...] | None = None
    description: str = ""

    def __post_init__(self) -> None:
        _col(self.x, f"plant {self.name}: x")
        _col(self.u, f"plant {self.name}: u")
        _col(self.xdot, f"plant {self.name}: xdot")
        if self.xdot.shape[0] != self.x.shape[0]:
            raise DeclarationError(f"plant {self.name}: xdot has {self.xdot.shape[0]} rows for {self.nx} states")
        if len(self.params) != len(self.p_syms):
            raise DeclarationError(f"plant {self.name}: {len(self.params)} params but {len(self.p_syms)} symbols")
        for prm, sym in zip(self.params, self.p_syms):
            if prm.role != "plant":
                raise DeclarationError(f"plant {self.name}: parameter {prm.name} must have role 'plant'")
            if sym.numel() != prm.size:
                raise DeclarationError(f"plant {self.name}: symbol for {prm.name} has {sym.numel()} entries, param {prm.size}")
        if not ca.depends_on(self.xdot, self.x) and self.nx > 0:
            raise DeclarationError(f"plant {self.name}: xdot does not depend on x")
        fn = ca.Function("chk", [self.x, self.u, self.p], [self.xdot])
        if fn.has_free():
            raise DeclarationError(
                f"plant {self.name}: xdot uses symbols that are neither states, inputs nor parameters: {fn.free_sx()}"
            )
        object.__setattr__(self, "state_names", _names(self.state_names, "x", self.nx, f"plant {self.name} states"))
        object.__setattr__(self, "input_names", _names(self.input_names, "u", self.nu, f"plant {self.name} inputs"))

    @property
    def nx(self) -> int:
        return self.x.shape[0]

    @property
    def nu(self) -> int:
        return self.u.shape[0]

    @property
    def p(self) -> ca.SX:
        return ca.vertcat(*[ca.vec(s) for s in self.p_syms]) if self.p_syms else ca.SX(0, 1)

    @property
    def np_(self) -> int:
        return int(sum(p.size for p in self.params))

    def deriv_function(self, fname: str) -> ca.Function:
        """``fname(x, u, p) -> xdot``: the plant's right-hand side, for RK4 in the harness."""
        return ca.Function(fname, [self.x, self.u, self.p], [ca.densify(self.xdot)], ["x", "u", "p"], ["xdot"])

    def p_vector(self, values: Mapping[str, np.ndarray]) -> np.ndarray:
        return np.concatenate([np.asarray(values[p.name], float).reshape(-1) for p in self.params]) \
            if self.params else np.zeros(0)


# =================================================================== scenario
@dataclass(frozen=True)
class Event:
    """At ``t >= values[time]`` set plant parameter ``target`` to ``values[value]`` (once)."""

    time: str
    target: str
    value: str


@dataclass(frozen=True)
class Monitor:
    """Count control samples where a signal leaves an open box ``lower < s < upper``.

    ``lower``/``upper`` name parameters; ``lower_sign``/``upper_sign`` multiply them (e.g. the
    performance set (2.8) is ``-k_a < e1 < k_b``: ``lower="ka", lower_sign=-1``).
    The monitor also records per entry the maximum of ``|s|`` and the signed minimum and maximum of
    ``s``.  With ``fine=True`` the box is also checked at the end of every RK4 sub-step of the
    plant (``fine_violations`` counts those steps; min/max include them).
    """

    name: str
    signal: str
    lower: str
    upper: str
    lower_sign: float = 1.0
    upper_sign: float = 1.0
    doc: str = ""
    #: also check the box at the end of every plant integration (RK4) step, not only at control
    #: samples: safety between samples (a zero-order-hold controller sees only the samples)
    fine: bool = False


@dataclass(frozen=True)
class Scenario:
    """What happens in a run: reference, initial state, sampling, duration, events, monitors.

    ``reference`` is an SX expression of the time symbol ``t`` and ``ref_p`` (scenario params); the
    controller's reference input is ``[y_d, y_d', ..., y_d^(ref_order)]``, derivatives by CasADi.
    ``signals`` maps names to SX expressions of ``(t, x, ref)`` evaluated by both simulators and used
    by monitors and logs.  ``initial_state`` lists parameter names whose values, concatenated,
    form ``x(0)``.  Scenario parameters must include ``duration``, ``control_period``,
    ``substeps`` and ``log_every`` (see :func:`standard_scenario_params`).
    """

    name: str
    t: ca.SX
    reference: ca.SX
    ref_order: int
    ref_p: tuple[ca.SX, ...]
    ref_p_names: tuple[str, ...]
    initial_state: tuple[str, ...]
    params: tuple[Param, ...]
    x_sym: ca.SX
    signals: tuple[tuple[str, ca.SX], ...] = ()
    monitors: tuple[Monitor, ...] = ()
    events: tuple[Event, ...] = ()
    ref_names: tuple[str, ...] | None = None
    ref_sym: ca.SX | None = None
    #: scenario parameters the signals may use (e.g. obstacle geometry for a signed distance); the
    #: signals function then takes a fourth input, their values concatenated in this order
    signal_param_names: tuple[str, ...] = ()
    signal_param_syms: tuple[ca.SX, ...] = ()

    def __post_init__(self) -> None:
        if self.ref_sym is None:
            object.__setattr__(self, "ref_sym", ca.SX.sym("ref", self.nref))
        if self.ref_sym.numel() != self.nref:
            raise DeclarationError(f"scenario {self.name}: ref_sym has {self.ref_sym.numel()} entries, "
                                   f"the reference stack {self.nref}")
        if self.t.numel() != 1:
            raise DeclarationError(f"scenario {self.name}: t must be a scalar symbol")
        _col(self.reference, f"scenario {self.name}: reference")
        required = {"duration", "control_period", "substeps", "log_every"}
        names = {p.name for p in self.params}
        if not required <= names:
            raise DeclarationError(f"scenario {self.name}: missing parameters {sorted(required - names)}")
        for p in self.params:
            if p.role != "scenario":
                raise DeclarationError(f"scenario {self.name}: parameter {p.name} must have role 'scenario'")
        for pn in self.ref_p_names:
            if pn not in names:
                raise DeclarationError(f"scenario {self.name}: reference parameter {pn} is not declared")
        if len(self.signal_param_names) != len(self.signal_param_syms):
            raise DeclarationError(f"scenario {self.name}: signal_param_names and signal_param_syms differ in length")
        for pn in self.signal_param_names:
            if pn not in names:
                raise DeclarationError(f"scenario {self.name}: signal parameter {pn} is not declared")
        sig_names = [s for s, _ in self.signals]
        for mon in self.monitors:
            if mon.signal not in sig_names:
                raise DeclarationError(f"scenario {self.name}: monitor {mon.name} watches unknown signal {mon.signal}")
        ny = self.reference.shape[0]
        if self.ref_names is None:
            rn = []
            for order in range(self.ref_order + 1):
                suffix = "" if order == 0 else "_" + "d" * order
                rn += [f"yd{i + 1}{suffix}" for i in range(ny)]
            object.__setattr__(self, "ref_names", tuple(rn))

    @property
    def ny(self) -> int:
        return self.reference.shape[0]

    @property
    def nref(self) -> int:
        return self.ny * (self.ref_order + 1)

    @property
    def ref_p_vec(self) -> ca.SX:
        return ca.vertcat(*[ca.vec(s) for s in self.ref_p]) if self.ref_p else ca.SX(0, 1)

    def reference_stack(self) -> ca.SX:
        """``[y_d; y_d'; y_d''; ...]`` by repeated symbolic differentiation in ``t``."""
        parts = [self.reference]
        for _ in range(self.ref_order):
            parts.append(ca.jacobian(parts[-1], self.t))
        return ca.densify(ca.vertcat(*parts))

    def reference_function(self, fname: str) -> ca.Function:
        return ca.Function(fname, [self.t, self.ref_p_vec], [self.reference_stack()], ["t", "rp"], ["ref"])

    @cached_property
    def _reference_numeric(self) -> ca.Function:
        """The reference stack's Function, built once (numeric evaluation: ``Model.reference_at``)."""
        return self.reference_function("ref")

    @cached_property
    def _signals_numeric(self) -> ca.Function:
        return self.signals_function("sig")

    def signal_layout(self) -> list[tuple[str, int]]:
        return [(n, e.shape[0]) for n, e in self.signals]

    @property
    def signal_p_vec(self) -> ca.SX:
        return ca.vertcat(*[ca.vec(s) for s in self.signal_param_syms]) if self.signal_param_syms else ca.SX(0, 1)

    def signals_function(self, fname: str) -> ca.Function:
        """``fname(t, x, ref[, sp]) -> s`` stacking every declared signal (``ref_sym`` is the reference
        stack; ``sp`` the signal parameters, only if the scenario declares some)."""
        expr = ca.vertcat(*[ca.densify(e) for _, e in self.signals]) if self.signals else ca.SX(0, 1)
        if self.signal_param_names:
            return ca.Function(fname, [self.t, self.x_sym, self.ref_sym, self.signal_p_vec], [expr],
                               ["t", "x", "ref", "sp"], ["s"])
        return ca.Function(fname, [self.t, self.x_sym, self.ref_sym], [expr], ["t", "x", "ref"], ["s"])

    def signal_param_vector(self, values: Mapping[str, np.ndarray]) -> np.ndarray:
        return np.concatenate([np.asarray(values[n], float).reshape(-1) for n in self.signal_param_names]) \
            if self.signal_param_names else np.zeros(0)

    def steps(self, values: Mapping[str, np.ndarray]) -> int:
        dur = float(values["duration"][0])
        dt = float(values["control_period"][0])
        return int(round(dur / dt))


def control_period_param(default: float = 1e-3) -> Param:
    """The sampling period h: a scenario parameter that the controller also receives (its discretisation
    depends on it; the generated params struct has a ``control_period`` member)."""
    return Param("control_period", default, "s", "controller sampling period (zero-order hold)",
                 role="scenario", positive=True, high=1.0)


def standard_scenario_params(duration: float, control_period: float, substeps: int = 2,
                             log_every: int = 10) -> list[Param]:
    """The four parameters every scenario has (time is owned by the simulator, not the controller)."""
    return [
        Param("duration", duration, "s", "length of the run", role="scenario", positive=True),
        control_period_param(control_period),
        Param("substeps", substeps, "-", "RK4 plant sub-steps per control period", role="scenario",
              integer=True, low=1, high=1000),
        Param("log_every", log_every, "-", "write every N-th control sample to trajectory.csv "
              "(monitors and metrics use every sample)", role="scenario", integer=True, low=1),
    ]


# ===================================================================== sensor
@dataclass(frozen=True)
class Sensor:
    """What the controller measures: ``y_k = y(t_k, x(t_k), u_held, p, sp, w_k)``.

    Without a sensor the controller measures the plant state.  A sensor expresses, e.g., task-space
    positions of an unknown tool (forward kinematics of the true plant), accelerations "from the
    plant" for time-delay estimation (``u_held`` is the command held over the last period, so
    ``xdot(t_k^-)`` is consistent with it), or additive measurement noise.

    ``expr`` is an SX expression of the plant's ``x``, ``u`` and parameter symbols, the time symbol
    ``t``, the scenario parameters ``param_syms`` (named ``param_names``) and ``noise``: a vector of
    independent standard normal draws, new every control sample, produced by both simulators from
    the same seeded generator (``codegen/noise.py``, ``harness/sg_harness.c``) from the scenario
    parameter ``seed_param``.
    """

    expr: ca.SX
    t: ca.SX
    names: tuple[str, ...]
    noise: ca.SX = ca.SX(0, 1)
    param_names: tuple[str, ...] = ()
    param_syms: tuple[ca.SX, ...] = ()
    seed_param: str = "seed"
    description: str = ""
    #: alternatively a prebuilt ``(t, x, u, p, sp, w) -> y`` Function (``expr`` is then ignored and
    #: ``noise``/``param_syms`` only give sizes), e.g. an MX Function built with ``map`` so that the
    #: generated C is a loop instead of an unrolled expression (a ray-casting lidar: ``lidar.py``)
    fn: ca.Function | None = None
    #: the same measurement with the plant's state derivative as an input (``xdot``, an SX symbol of
    #: the state's size): ``expr_of_xdot`` with ``xdot := f(x, u, p)`` is ``expr``.  A sensor that reads
    #: the plant's dynamics (accelerations for time-delay estimation) declares it, so that it can
    #: measure a plant whose dynamics are not the declaration's (MuJoCo: ``safegen.plants``)
    xdot: ca.SX | None = None
    expr_of_xdot: ca.SX | None = None

    def __post_init__(self) -> None:
        if (self.xdot is None) != (self.expr_of_xdot is None):
            raise DeclarationError("sensor: declare xdot and expr_of_xdot together")
        if self.fn is not None:
            if self.fn.n_in() != 6 or self.fn.n_out() != 1 or self.fn.size2_out(0) != 1:
                raise DeclarationError("sensor: fn must map (t, x, u, p, sp, w) to one column y")
            if self.fn.numel_in(5) != self.nw or self.fn.numel_in(4) != int(self.sp.numel()):
                raise DeclarationError("sensor: fn's sp/w sizes differ from param_syms/noise")
        else:
            _col(self.expr, "sensor expression")
        if len(self.names) != self.nmeas:
            raise DeclarationError(f"sensor: {len(self.names)} names for {self.nmeas} measurements")
        if len(self.param_names) != len(self.param_syms):
            raise DeclarationError("sensor: param_names and param_syms differ in length")

    @property
    def nmeas(self) -> int:
        return self.fn.size1_out(0) if self.fn is not None else self.expr.shape[0]

    @property
    def nw(self) -> int:
        return int(self.noise.numel())

    @property
    def sp(self) -> ca.SX:
        return ca.vertcat(*[ca.vec(s) for s in self.param_syms]) if self.param_syms else ca.SX(0, 1)

    def function(self, fname: str, plant: "Plant") -> ca.Function:
        """``fname(t, x, u, p, sp, w) -> y``."""
        if self.fn is not None:
            sizes = (1, plant.nx, plant.nu, plant.np_, int(self.sp.numel()), self.nw)
            if tuple(self.fn.numel_in(i) for i in range(6)) != sizes:
                raise DeclarationError(f"sensor: fn inputs have sizes {[self.fn.numel_in(i) for i in range(6)]}, "
                                       f"expected (t, x, u, p, sp, w) = {list(sizes)}")
            ins = [ca.MX.sym(n, self.fn.size_in(i)) for i, n in enumerate(("t", "x", "u", "p", "sp", "w"))]
            return ca.Function(fname, ins, [self.fn(*ins)], ["t", "x", "u", "p", "sp", "w"], ["y"])
        fn = ca.Function(fname, [self.t, plant.x, plant.u, plant.p, self.sp, self.noise], [ca.densify(self.expr)],
                         ["t", "x", "u", "p", "sp", "w"], ["y"])
        if fn.has_free():
            raise DeclarationError(f"sensor uses undeclared symbols: {fn.free_sx()}")
        return fn

    def reads_dynamics(self, plant: "Plant") -> bool:
        """Whether the measurement depends on the command or on the plant's parameters (through xdot);
        a prebuilt ``fn`` is assumed to."""
        if self.fn is not None:
            return True
        up = ca.vertcat(plant.u, plant.p)
        return up.numel() > 0 and bool(ca.depends_on(self.expr, up))

    def function_of_xdot(self, fname: str, plant: "Plant") -> ca.Function:
        """``fname(t, x, xdot, p, sp, w) -> y`` for a plant whose dynamics are not ``plant.xdot``.

        A sensor that does not read the dynamics needs no ``expr_of_xdot``; one that does and has none
        cannot measure an external plant (DeclarationError)."""
        if self.expr_of_xdot is not None:
            ins = [self.t, plant.x, self.xdot, plant.p, self.sp, self.noise]
            expr = self.expr_of_xdot
        elif not self.reads_dynamics(plant):
            ins = [self.t, plant.x, ca.SX.sym("xdot", plant.nx), plant.p, self.sp, self.noise]
            expr = self.expr
        else:
            raise DeclarationError("the sensor reads the plant's dynamics but declares no expr_of_xdot: it can "
                                   "only measure the declared plant")
        fn = ca.Function(fname, ins, [ca.densify(expr)], ["t", "x", "xdot", "p", "sp", "w"], ["y"])
        if fn.has_free():
            raise DeclarationError(f"sensor (of xdot) uses undeclared symbols: {fn.free_sx()}")
        return fn


# ========================================================== controller method
@dataclass(frozen=True)
class LogSignal:
    """A controller runtime quantity written to the trajectory (``state.<name>`` in Python and C)."""

    name: str
    size: int
    doc: str = ""
    #: compare this signal at the scale of another logged signal (e.g. lambda_min at lambda_max:
    #: a near-zero eigenvalue is only known to rounding of the matrix, not of itself)
    scale_of: str | None = None


class ControllerMethod(abc.ABC):
    """One controller method: symbolic kernels + runtime algorithm, in C (template) and Python.

    Subclasses are immutable after construction.  The contract:

    * ``params``        -- controller-role :class:`Param` list (runtime values, no rebuild needed).
    * ``kernels(prefix)`` -- CasADi Functions generated to C with CodeGenerator.
    * ``template``      -- Jinja2 template of the C runtime (``<model>_controller.c``).
    * ``template_context(prefix)`` -- values the template needs (sizes, capacities).
    * ``python_runtime(values)`` -- reference runtime with ``init()`` and ``step(meas, ref)``.
    * ``log_signals``   -- what the trajectory records from the runtime state.
    * ``validate(model, values)`` -- raise DeclarationError before anything is generated or run.
    * ``metrics(model, values, result)`` -- method metrics from a finished run.
    """

    name: str = "controller"
    template: str = ""
    params: tuple[Param, ...] = ()
    log_signals: tuple[LogSignal, ...] = ()
    nmeas: int = 0
    nref: int = 0
    nu: int = 0

    @abc.abstractmethod
    def kernels(self, prefix: str) -> list[ca.Function]: ...

    @abc.abstractmethod
    def template_context(self, prefix: str) -> dict: ...

    @abc.abstractmethod
    def python_runtime(self, values: Mapping[str, np.ndarray]): ...

    def validate(self, model: "Model", values: Mapping[str, np.ndarray]) -> None:
        return None

    def checked_params(self) -> list[Param]:
        """What a runtime's ``init`` checks, in the order of ``<model>_param_check``: the method's parameters,
        then the control period (the guards' parameters are the model's, validated by ``Model.resolve``)."""
        return [*self.params, control_period_param()]

    def metrics(self, model: "Model", values: Mapping[str, np.ndarray], result) -> dict:
        return {}

    def describe(self) -> str:
        return self.__doc__.strip().splitlines()[0] if self.__doc__ else self.name

    def describe_symbolic(self) -> list[str]:
        """Lines ``safegen show`` prints about the derived kernels (by default :meth:`kernel_lines`)."""
        return self.kernel_lines()

    def describe_model(self, model: "Model", values: Mapping[str, np.ndarray]) -> list[str]:
        """Lines ``safegen show`` prints about this method on a concrete model (e.g. conditions checked
        at the default parameters); none by default."""
        return []

    def kernel_lines(self) -> list[str]:
        """One line per kernel: signature, sizes and operation count (or the solver's class)."""
        lines = ["kernels:     (derived by CasADi; generated to <model>_controller_kernels.c)"]
        for f in self.kernels("k_"):
            ins = ", ".join(f"{f.name_in(i)}[{f.numel_in(i)}]" for i in range(f.n_in()))
            outs = ", ".join(f"{f.name_out(i)}[{f.size1_out(i)}x{f.size2_out(i)}]" for i in range(f.n_out()))
            ops = f"{f.n_instructions()} operations" if f.is_a("SXFunction") else f"{f.class_name()} solver"
            lines.append(f"  {f.name()[2:]:<12} ({ins}) -> ({outs}); {ops}")
        return lines


# ===================================================================== guards
@dataclass(frozen=True)
class InputRanges:
    """The physically possible range of each measurement and reference entry (``guards.py``).

    Physical possibility, not the safe set: e.g. joint angles within the joint limits plus a margin,
    velocities within what the drives can reach, lidar ranges within the sensor's range.  A step
    outside it returns ``implausible_input`` and changes nothing.  ``doc`` says where the numbers
    come from (shown by ``safegen show``).
    """

    meas_min: tuple[float, ...]
    meas_max: tuple[float, ...]
    ref_min: tuple[float, ...]
    ref_max: tuple[float, ...]
    doc: str = ""

    @classmethod
    def symmetric(cls, meas, ref, doc: str = "") -> "InputRanges":
        """Ranges ``-b <= v <= b`` from per-entry bounds ``b``."""
        m = tuple(float(b) for b in np.asarray(meas, float).reshape(-1))
        r = tuple(float(b) for b in np.asarray(ref, float).reshape(-1))
        return cls(tuple(-b for b in m), m, tuple(-b for b in r), r, doc)


@dataclass(frozen=True)
class CommandLimits:
    """Actuator limits ``cmd_min <= u <= cmd_max``: the step saturates and reports ``command_limited``."""

    cmd_min: tuple[float, ...]
    cmd_max: tuple[float, ...]
    unit: str = "as u"
    doc: str = ""


# ====================================================================== model
@dataclass(frozen=True)
class Claim:
    """What the dissertation states about a scenario, as a test of one run: ``metric op value``.

    ``text`` says the claim in words, ``source`` where the dissertation makes it, ``note`` why a run of
    this declaration can differ from the print (a departure and the ``--set`` that restores it).  Every
    monitor of a scenario is a claim too ("no sample outside the set"): :meth:`Model.all_claims`.
    """

    text: str
    metric: str
    op: str = "=="
    value: float = 0.0
    source: str = ""
    note: str = ""

    def __post_init__(self) -> None:
        from .results import COMPARISONS

        if self.op not in COMPARISONS:
            raise DeclarationError(f"claim {self.text!r}: op must be one of {tuple(COMPARISONS)}")

    def measured(self, metrics: Mapping[str, object]) -> float | None:
        """The claim's metric in a run's metrics (the largest magnitude of a vector), or None."""
        v = metrics.get(self.metric)
        if isinstance(v, bool):
            return float(v)
        if isinstance(v, (int, float)):
            return float(v)
        if isinstance(v, (list, tuple)) and v and all(isinstance(x, (int, float)) for x in v):
            return float(max(abs(float(x)) for x in v))
        return None

    def holds(self, metrics: Mapping[str, object]) -> bool:
        from .results import compare

        v = self.measured(metrics)
        return v is not None and compare(v, self.op, self.value)


@dataclass(frozen=True)
class Departure:
    """Where a declaration's default differs from the print, why, and the ``--set`` that restores the print."""

    text: str
    restore: str

    def __post_init__(self) -> None:
        if not self.restore.startswith("--set "):
            raise DeclarationError(f"departure {self.text!r}: restore must be a --set line")


@dataclass(frozen=True)
class SearchRange:
    """A parameter (or one entry ``NAME[i]`` of a vector parameter) falsification may vary, over the range
    ``[lo, hi]`` that is physically meaningful for the scenario (``doc`` says why)."""

    param: str
    lo: float
    hi: float
    doc: str = ""

    @property
    def vary(self) -> str:
        """The ``--vary`` text of this range."""
        return f"{self.param}=[{self.lo!r},{self.hi!r}]"


@dataclass(frozen=True)
class Falsification:
    """What ``safegen falsify MODEL`` searches when given no ``--vary``: the ``ranges`` to vary, the margin
    ``objective`` to minimise (a run metric, e.g. ``barrier_margin`` or ``min_barrier``) and the guarantee
    ``objective >= threshold``.  ``fixed``: ``--set`` values of every search run (e.g. a duration that
    still holds the critical part of the scenario)."""

    objective: str
    ranges: tuple[SearchRange, ...]
    threshold: float = 0.0
    fixed: tuple[tuple[str, object], ...] = ()
    doc: str = ""

    def __post_init__(self) -> None:
        if not self.ranges:
            raise DeclarationError(f"falsification of {self.objective}: no range to search")
        for r in self.ranges:
            if not (math.isfinite(r.lo) and math.isfinite(r.hi) and r.lo < r.hi):
                raise DeclarationError(f"falsification range {r.param}: needs finite lo < hi, got [{r.lo}, {r.hi}]")


#: what a plant parameter of the declaration is in the MuJoCo model of the same robot
MUJOCO_PARAM_ROLES = {
    "payload_mass": "the mass [kg] of a point payload at the MuJoCo body ``payload_link``",
    "joint_torque": "a joint torque [N m] added to the command (an external disturbance)",
    "extra_state_rate": "enters only the derivatives of the states MuJoCo does not have (integrated beside it)",
    "robot": "the robot itself (e.g. its true inertial parameters): MuJoCo takes it from the URDF, so it "
             "cannot be changed with the MuJoCo plant",
    "input_disturbance": "an acceleration [m/s^2] added to the command (the mobile robot's constant disturbance "
                         "d of vdot = u + d), applied as the force mass * d",
    "world_force": "a force [N] in the world frame on the free body's centre of mass (e.g. wind)",
}


class MujocoPlant:
    """What every MuJoCo plant declaration offers (``Model.mujoco``; ``safegen run/check --plant mujoco``).

    A declaration says how the model's plant is built as an independent MuJoCo model; its ``backend`` names
    the module of ``safegen.plants`` that builds and runs it (:func:`safegen.plants.mujoco_backend`), which
    provides ``mismatch_params(decl)``, ``PRESETS``, ``split_overrides``, ``resolve``, ``describe``,
    ``check_dynamics`` and the loop plant ``Plant``.  ``param_roles`` gives every plant parameter of the
    declaration its role on MuJoCo; ``source`` names what the MuJoCo model is built from (for messages).
    """

    #: the module of ``safegen.plants`` that implements this kind of MuJoCo plant
    backend: ClassVar[str] = ""
    param_roles: tuple[tuple[str, str], ...]

    @property
    def source(self) -> str:
        raise NotImplementedError

    def role(self, param: str) -> str:
        return dict(self.param_roles)[param]

    def check_against(self, plant: "Plant") -> None:
        raise NotImplementedError


@dataclass(frozen=True)
class MujocoTool:
    """A massless tool the arm holds, as MuJoCo bodies: on the body ``parent`` a hinge about ``axis`` (the
    grasp angle, plant state ``angle_state``) carries a slide along the hinge's x axis (the tool length,
    plant state ``length_state``) with a site at the tip.  Both are states MuJoCo does not integrate: their
    joints follow the declared states and rates every sub-step (kinematically: the tool has no mass).

    With a tool the task measurement comes from MuJoCo: the sensor's position, velocity and acceleration
    rows (``ch3.task_sensor``: ``[p + noise, p', p'']`` of ``len(axes)`` world axes) are the tip site's
    position, velocity and acceleration in MuJoCo, plus the declared sensor's noise."""

    parent: str
    angle_state: str
    length_state: str
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    #: the world axes the task position is measured along (x, y for a planar arm)
    axes: tuple[int, ...] = (0, 1)


@dataclass(frozen=True)
class MujocoArm(MujocoPlant):
    """How the plant of a model is built as a MuJoCo model of the same serial robot.

    The plant's state must be ``[q, q', extra]``: ``q`` the positions of ``joints`` (MuJoCo joint names,
    in state order), ``q'`` their velocities, ``extra`` states MuJoCo does not have (e.g. a drifting
    massless tool), which are integrated beside MuJoCo from the declaration's own derivative rows.

    ``urdf``: the robot description; ``lock``: joints fixed at a value (name, value), as the rigid-body
    layer locks them; ``damping``: viscous friction per joint [N m s/rad] where the declaration assumes
    one the URDF does not carry (None: the URDF's ``<dynamics damping>``); ``gravity``: the world's;
    ``ee_link``: the body an unmodelled payload is attached to; ``payload_link``: the body of the
    declared payload (if a plant parameter has role ``payload_mass``); ``param_roles``: (plant
    parameter, role in :data:`MUJOCO_PARAM_ROLES`) for every plant parameter.
    """

    urdf: str
    joints: tuple[str, ...]
    param_roles: tuple[tuple[str, str], ...]
    ee_link: str
    lock: tuple[tuple[str, float], ...] = ()
    damping: tuple[float, ...] | None = None
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    payload_link: str | None = None
    #: the realistic mismatch preset: armature [kg m^2] per joint (negative: that fraction of the smallest
    #: diagonal entry of M(q0)) and an unmodelled payload [kg]
    realistic_armature: float = -0.1
    realistic_payload: float = 0.2
    notes: str = ""
    #: a massless tool held at ``tool.parent`` (its states are plant states MuJoCo does not have)
    tool: MujocoTool | None = None

    def __post_init__(self) -> None:
        for name, role in self.param_roles:
            if role not in MUJOCO_PARAM_ROLES:
                raise DeclarationError(f"MuJoCo plant: parameter {name}: role {role!r} is not one of "
                                       f"{sorted(MUJOCO_PARAM_ROLES)}")
        if self.damping is not None and len(self.damping) != len(self.joints):
            raise DeclarationError(f"MuJoCo plant: {len(self.damping)} damping values for {len(self.joints)} joints")
        if any(r == "payload_mass" for _, r in self.param_roles) and self.payload_link is None:
            raise DeclarationError("MuJoCo plant: a payload_mass parameter needs payload_link")

    backend: ClassVar[str] = "mujoco_arm"

    @property
    def source(self) -> str:
        return Path(self.urdf).name

    def check_against(self, plant: "Plant") -> None:
        """The declared plant fits: state ``[q, q', extra]`` with ``d q / dt = q'`` exactly, torque inputs,
        a role for every plant parameter."""
        n = len(self.joints)
        if plant.nu != n or plant.nx < 2 * n:
            raise DeclarationError(f"MuJoCo plant: {n} joints need {n} torques and a state [q, q', ...]; the plant "
                                   f"has {plant.nu} inputs and {plant.nx} states")
        kin = ca.simplify(plant.xdot[:n] - plant.x[n:2 * n])
        if not all(kin[i].is_zero() for i in range(n)):
            raise DeclarationError("MuJoCo plant: the plant's first n state derivatives are not its velocities q'")
        missing = sorted({p.name for p in plant.params} - {nm for nm, _ in self.param_roles})
        if missing:
            raise DeclarationError(f"MuJoCo plant: no role for plant parameter(s) {missing}")
        if self.tool is not None:
            extra = list(plant.state_names[2 * n:])
            for st in (self.tool.angle_state, self.tool.length_state):
                if st not in extra:
                    raise DeclarationError(f"MuJoCo plant: tool state {st!r} is not one of the states MuJoCo does "
                                           f"not have ({', '.join(extra) or 'none'})")


@dataclass(frozen=True)
class MujocoPlanar(MujocoPlant):
    """How the plant of a model is built as a MuJoCo model of a planar mobile robot among obstacles.

    The plant must be the double integrator (4.1) ``x = [p_x, p_y, v_x, v_y]``, ``pdot = v``,
    ``vdot = u + d`` with ``d`` the sum of the plant parameters of role ``input_disturbance``: MuJoCo
    gets a body of ``mass`` [kg] on two slide joints (x, y) driven by the force ``mass (u + d)``, so
    the command is an acceleration, as in (4.1).

    ``scene``: the obstacles, a function of a dict ``{name: SX symbol}`` of the scenario parameters
    ``scene_params`` returning a ``lidar.Scene`` (circles become MuJoCo cylinders, boxes MuJoCo boxes);
    ``n_beams``: the beams of the model's lidar sensor ``[x; r_0 .. r_{N-1}]`` (``lidar.sensor_function``;
    0: the model has no lidar), whose ranges MuJoCo then casts itself; ``lidar_params``: the names of
    the scenario parameters of its range, noise sigma, outlier threshold and outlier range.
    """

    scene: Callable[[Mapping[str, ca.SX]], object]
    scene_params: tuple[str, ...]
    param_roles: tuple[tuple[str, str], ...]
    n_beams: int = 0
    mass: float = 1.0
    lidar_params: tuple[str, str, str, str] = ("lidar_range", "range_sigma", "outlier_z", "outlier_range")
    notes: str = ""

    backend: ClassVar[str] = "mujoco_planar"

    def __post_init__(self) -> None:
        for name, role in self.param_roles:
            if role not in ("input_disturbance",):
                raise DeclarationError(f"MuJoCo planar plant: parameter {name}: role {role!r} is not "
                                       "'input_disturbance'")
        if not self.mass > 0:
            raise DeclarationError(f"MuJoCo planar plant: mass {self.mass} must be > 0")

    @property
    def source(self) -> str:
        return "planar robot among the scenario's obstacles"

    def check_against(self, plant: "Plant") -> None:
        """The declared plant is (4.1): state ``[p, v]``, ``pdot = v``, ``vdot = u + d`` with ``d`` the
        parameters of role ``input_disturbance``."""
        if plant.nx != 4 or plant.nu != 2:
            raise DeclarationError(f"MuJoCo planar plant: needs the state [p_x, p_y, v_x, v_y] and 2 inputs; the "
                                   f"plant has {plant.nx} states and {plant.nu} inputs")
        missing = sorted({p.name for p in plant.params} - {nm for nm, _ in self.param_roles})
        if missing:
            raise DeclarationError(f"MuJoCo planar plant: no role for plant parameter(s) {missing}")
        d = ca.SX.zeros(2)
        for p, sym in zip(plant.params, plant.p_syms):
            if p.size != 2:
                raise DeclarationError(f"MuJoCo planar plant: {p.name} must have 2 entries (an acceleration)")
            d = d + sym
        gap = ca.simplify(plant.xdot - ca.vertcat(plant.x[2:4], plant.u + d))
        if not all(gap[i].is_zero() for i in range(4)):
            raise DeclarationError("MuJoCo planar plant: the plant is not the double integrator pdot = v, "
                                   "vdot = u + d of (4.1)")


@dataclass(frozen=True)
class MujocoFreeBody(MujocoPlant):
    """How the plant of a model is built as a MuJoCo free body: a vehicle driven by a thrust along its
    body z axis and body torques (``safegen.plants.mujoco_quadrotor``).

    The plant's state must be ``[zeta, eta, zeta', eta']``: position of the rotor centre in the world
    frame, Z-Y-X Euler angles (R = Rz(psi) Ry(theta) Rx(phi)), their rates, with ``d [zeta, eta] / dt =
    [zeta', eta']`` exactly; the input ``[T, tau_x, tau_y, tau_z]`` (thrust [N] along the body z axis,
    body torques [N m]).  ``mass`` [kg] and ``inertia`` (3 x 3 about the centre of mass, body axes,
    row-major) [kg m^2] are the vehicle's, the same numbers the declaration's dynamics use; ``gravity``
    the world's.  Collision geometry (distances by MuJoCo, no contact forces): the rotor disc, a
    cylinder of radius ``radius_param``'s value (a scenario parameter; ``radius`` without one) and
    half-height ``disc_half_height``; the columns of ``obstacles`` = (centres parameter (2 x n,
    column-major x, y), radii parameter), vertical cylinders from the ground to ``column_height``
    (radius 0: no column); the ground plane z = 0 if ``ground``.  ``param_roles``: (plant parameter,
    role in :data:`MUJOCO_PARAM_ROLES`) for every plant parameter.
    """

    mass: float
    inertia: tuple[float, ...]
    param_roles: tuple[tuple[str, str], ...]
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    radius: float = 0.0
    radius_param: str | None = None
    disc_half_height: float = 0.02
    obstacles: tuple[str, str] | None = None
    column_height: float = 30.0
    ground: bool = False
    #: the realistic mismatch preset: linear drag [N s/m] and rotor lag [s]
    realistic_drag: float = 0.1
    realistic_lag: float = 0.02
    name: str = "free body"
    notes: str = ""

    backend: ClassVar[str] = "mujoco_quadrotor"

    def __post_init__(self) -> None:
        for name, role in self.param_roles:
            if role not in ("world_force",):
                raise DeclarationError(f"MuJoCo free body: parameter {name}: role {role!r} is not world_force")
        if len(self.inertia) != 9 or not self.mass > 0:
            raise DeclarationError("MuJoCo free body: needs a mass > 0 and a 3 x 3 inertia (9 values)")
        if not np.allclose(np.reshape(self.inertia, (3, 3)), np.reshape(self.inertia, (3, 3)).T):
            raise DeclarationError("MuJoCo free body: the inertia is not symmetric")

    @property
    def source(self) -> str:
        return f"{self.name} ({self.mass:g} kg)"

    def check_against(self, plant: "Plant") -> None:
        """The declared plant fits: 12 states ``[zeta, eta, zeta', eta']`` with the kinematic rows exactly
        the rates, 4 inputs, a role for every plant parameter (of size 3 for a world force)."""
        if plant.nx != 12 or plant.nu != 4:
            raise DeclarationError(f"MuJoCo free body: needs 12 states [zeta, eta, zeta', eta'] and 4 inputs "
                                   f"[T, tau]; the plant has {plant.nx} states and {plant.nu} inputs")
        kin = ca.simplify(plant.xdot[:6] - plant.x[6:12])
        if not all(kin[i].is_zero() for i in range(6)):
            raise DeclarationError("MuJoCo free body: the plant's first 6 state derivatives are not x[6:12]")
        missing = sorted({p.name for p in plant.params} - {nm for nm, _ in self.param_roles})
        if missing:
            raise DeclarationError(f"MuJoCo free body: no role for plant parameter(s) {missing}")
        for p in plant.params:
            if p.size != 3:
                raise DeclarationError(f"MuJoCo free body: the world force {p.name} must have 3 entries")


@dataclass(frozen=True)
class Model:
    """A catalogue entry: what ``safegen build/run/check/bench MODEL`` works on."""

    name: str
    title: str
    section: str
    plant: Plant
    controller: ControllerMethod
    scenario: Scenario
    notes: str = ""
    #: what the controller measures (default: the plant state)
    sensor: Sensor | None = None
    #: physically possible measurements and references (``guards.py``); none: only finiteness is checked
    input_ranges: InputRanges | None = None
    #: actuator limits; none: the command is not saturated
    command_limits: CommandLimits | None = None
    #: the same robot as a MuJoCo model (``safegen run --plant mujoco``); none: no MuJoCo plant
    mujoco: MujocoPlant | None = None
    #: what the dissertation states about this scenario, beyond its monitors (``all_claims``)
    claims: tuple[Claim, ...] = ()
    #: where the defaults depart from the print, each with the --set that restores it
    departures: tuple[Departure, ...] = ()
    #: the default search of ``safegen falsify MODEL``: margin metric and physically meaningful ranges
    falsification: Falsification | None = None

    def __post_init__(self) -> None:
        if not self.name.isidentifier() or self.name.lower() != self.name:
            raise DeclarationError(f"model name {self.name!r} must be a lower-case C identifier")
        c, p, s = self.controller, self.plant, self.scenario
        if c.nu != p.nu:
            raise DeclarationError(f"{self.name}: controller commands {c.nu} inputs, plant has {p.nu}")
        if self.sensor is None and c.nmeas != p.nx:
            raise DeclarationError(f"{self.name}: controller measures {c.nmeas} values, plant state has {p.nx}")
        if self.sensor is not None:
            if c.nmeas != self.sensor.nmeas:
                raise DeclarationError(f"{self.name}: controller measures {c.nmeas} values, "
                                       f"the sensor gives {self.sensor.nmeas}")
            for nm in self.sensor.param_names:
                if nm not in self.param_set or self.param_set[nm].role != "scenario":
                    raise DeclarationError(f"{self.name}: sensor parameter {nm} is not a scenario parameter")
            if self.sensor.nw > 0:
                sp = self.param_set[self.sensor.seed_param] if self.sensor.seed_param in self.param_set else None
                if sp is None or not sp.integer or sp.role != "scenario":
                    raise DeclarationError(f"{self.name}: a noisy sensor needs the integer scenario parameter "
                                           f"{self.sensor.seed_param!r}")
            self.sensor.function("chk", p)
        if c.nref != s.nref:
            raise DeclarationError(f"{self.name}: controller needs {c.nref} reference values, scenario gives {s.nref}")
        if s.x_sym.shape[0] != p.nx:
            raise DeclarationError(f"{self.name}: scenario state symbol has {s.x_sym.shape[0]} entries, plant {p.nx}")
        self.param_set  # builds and checks name uniqueness
        for ev in s.events:
            for nm in (ev.time, ev.value, ev.target):
                if nm not in self.param_set:
                    raise DeclarationError(f"{self.name}: event refers to unknown parameter {nm}")
            if self.param_set[ev.target].role != "plant":
                raise DeclarationError(f"{self.name}: event target {ev.target} is not a plant parameter")
            if self.param_set[ev.target].size != self.param_set[ev.value].size:
                raise DeclarationError(f"{self.name}: event value {ev.value} and target {ev.target} differ in size")
        for mon in s.monitors:
            for nm in (mon.lower, mon.upper):
                if nm not in self.param_set:
                    raise DeclarationError(f"{self.name}: monitor {mon.name} bound {nm} is not a parameter")
        if self.input_ranges is not None:
            r = self.input_ranges
            if (len(r.meas_min), len(r.meas_max), len(r.ref_min), len(r.ref_max)) != (c.nmeas, c.nmeas, c.nref, c.nref):
                raise DeclarationError(f"{self.name}: input ranges need {c.nmeas} measurement and {c.nref} reference "
                                       "bounds each")
        if self.command_limits is not None:
            lim = self.command_limits
            if (len(lim.cmd_min), len(lim.cmd_max)) != (c.nu, c.nu):
                raise DeclarationError(f"{self.name}: command limits need {c.nu} bounds each")
        if self.mujoco is not None:
            self.mujoco.check_against(p)
        if self.falsification is not None:
            self._check_falsification()
        x0 = sum(self.param_set[n].size for n in s.initial_state)
        if x0 != p.nx:
            raise DeclarationError(f"{self.name}: initial_state parameters give {x0} values for {p.nx} states")

    def _check_falsification(self) -> None:
        """Every searched parameter exists (an entry index within its size) and its range is in its domain."""
        from .params import split_entry

        for r in self.falsification.ranges:
            try:
                name, index = split_entry(r.param)
            except ParameterError as exc:
                raise DeclarationError(f"{self.name}: falsification range {exc}") from None
            if name not in self.param_set:
                raise DeclarationError(f"{self.name}: falsification varies unknown parameter {name!r}")
            prm = self.param_set[name]
            if (index is None) != (prm.size == 1) or (index is not None and not 0 <= index < prm.size):
                raise DeclarationError(f"{self.name}: falsification range {r.param}: {name} has {prm.size} "
                                       "entries (vary a vector parameter one entry at a time, NAME[i])")
            for bound in (r.lo, r.hi):
                vec = prm.default_array().copy()
                vec[index or 0] = bound
                try:
                    prm.coerce(vec)
                except ParameterError as exc:
                    raise DeclarationError(f"{self.name}: falsification range {r.param} = [{r.lo}, {r.hi}] leaves "
                                           f"the parameter's domain: {exc}") from None

    def all_claims(self) -> tuple[Claim, ...]:
        """The scenario's monitors as claims (no violation of each monitored set), then the declared ones; a
        declared claim on a monitor's count replaces that monitor's (e.g. a baseline that leaves the set)."""
        declared = {c.metric for c in self.claims}
        mons = tuple(Claim(f"no violation: {m.doc or m.name}", m.name, source=self.section)
                     for m in self.scenario.monitors if m.name not in declared)
        return mons + tuple(self.claims)

    @cached_property
    def controller_params(self) -> tuple[Param, ...]:
        """The generated ``<model>_params_t``: the method's parameters, then the guards' (``guards.py``)."""
        from . import guards

        extra: tuple[Param, ...] = ()
        if self.input_ranges is not None:
            extra += guards.range_params(self.input_ranges, self.controller.nmeas, self.controller.nref)
        if self.command_limits is not None:
            extra += guards.limit_params(self.command_limits, self.controller.nu)
        return tuple(self.controller.params) + extra

    @cached_property
    def param_set(self) -> ParamSet:
        try:
            return ParamSet([*self.plant.params, *self.scenario.params, *self.controller_params])
        except ValueError as exc:
            raise DeclarationError(f"{self.name}: {exc}") from None

    def resolve(self, overrides: Mapping[str, object] | None = None,
                precision: str = "double") -> dict[str, np.ndarray]:
        """Effective parameter values (defaults + overrides), validated for this model; ``precision``: the
        controller's real type (tolerance parameters default to that type's value)."""
        values = self.param_set.resolve(overrides, precision)
        self.validate(values)
        return values

    def validate(self, values: Mapping[str, np.ndarray]) -> None:
        s = self.scenario
        steps = s.steps(values)
        if steps < 1:
            raise DeclarationError(f"{self.name}: duration shorter than one control period")
        for mon in s.monitors:
            lo = mon.lower_sign * np.asarray(values[mon.lower])
            hi = mon.upper_sign * np.asarray(values[mon.upper])
            if np.any(lo >= hi):
                raise DeclarationError(f"{self.name}: monitor {mon.name}: empty set, lower {lo} >= upper {hi}")
        self.controller.validate(self, values)   # method-specific messages first
        self._check_initial_signals(values)

    def _check_initial_signals(self, values: Mapping[str, np.ndarray]) -> None:
        """Refuse an initial state that already violates a monitored set (e.g. outside the safe set)."""
        s = self.scenario
        if not s.monitors:
            return
        sig = self.signals_at(values, 0.0, self.initial_state(values))
        offs, off = {}, 0
        for nm, sz in s.signal_layout():
            offs[nm] = (off, sz)
            off += sz
        for mon in s.monitors:
            o, sz = offs[mon.signal]
            v = sig[o:o + sz]
            lo = np.broadcast_to(mon.lower_sign * np.asarray(values[mon.lower], float).reshape(-1), (sz,))
            hi = np.broadcast_to(mon.upper_sign * np.asarray(values[mon.upper], float).reshape(-1), (sz,))
            bad = np.flatnonzero((v <= lo) | (v >= hi))
            if bad.size:
                raise DeclarationError(
                    f"{self.name}: the initial state violates monitor {mon.name} ({mon.doc or mon.signal}): "
                    f"{mon.signal}(0) = {np.round(v, 6).tolist()} is not inside ({np.round(lo, 6).tolist()}, "
                    f"{np.round(hi, 6).tolist()}) in entries {bad.tolist()}; change the initial state, the "
                    "reference start or the bounds")

    def _reference_parameters(self, values: Mapping[str, np.ndarray]) -> np.ndarray:
        s = self.scenario
        return np.concatenate([np.asarray(values[n], float).reshape(-1) for n in s.ref_p_names]) \
            if s.ref_p_names else np.zeros(0)

    def reference_at(self, values: Mapping[str, np.ndarray], t: float) -> np.ndarray:
        """The reference stack [y_d, y_d', ...] at time t (numeric)."""
        return np.asarray(self.scenario._reference_numeric(t, self._reference_parameters(values)),
                          float).reshape(-1)

    def reference_over(self, values: Mapping[str, np.ndarray], ts) -> np.ndarray:
        """The reference stack at each time of ``ts``: one row per time (one mapped CasADi call)."""
        s = self.scenario
        ts = np.asarray(ts, float).reshape(-1)
        rp = self._reference_parameters(values)
        out = s._reference_numeric.map(ts.size)(ts.reshape(1, -1), np.tile(rp.reshape(-1, 1), (1, ts.size)))
        return np.asarray(out, float).T

    def signals_at(self, values: Mapping[str, np.ndarray], t: float, x: np.ndarray) -> np.ndarray:
        """The stacked scenario signals at (t, x, reference(t)) (numeric)."""
        s = self.scenario
        args = [t, x, self.reference_at(values, t)] + ([s.signal_param_vector(values)] if s.signal_param_names else [])
        return np.asarray(s._signals_numeric(*args), float).reshape(-1)

    def signal_at(self, values: Mapping[str, np.ndarray], name: str, t: float, x: np.ndarray) -> np.ndarray:
        """One named scenario signal at (t, x)."""
        off = 0
        for nm, sz in self.scenario.signal_layout():
            if nm == name:
                return self.signals_at(values, t, x)[off:off + sz]
            off += sz
        raise DeclarationError(f"{self.name}: the scenario declares no signal {name!r}")

    def initial_state(self, values: Mapping[str, np.ndarray]) -> np.ndarray:
        return np.concatenate([np.asarray(values[n], float).reshape(-1) for n in self.scenario.initial_state])
