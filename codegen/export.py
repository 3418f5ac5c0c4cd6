"""``safegen build``: CasADi CodeGenerator for numeric kernels + Jinja2 for everything else.

Output of ``generate(model)`` for model ``NAME`` (all in ``generated/NAME/``):

* ``NAME_controller_kernels.{c,h}``  -- CasADi: the method's symbolic kernels
* ``NAME_controller.{c,h}``          -- Jinja2: params/state structs, ``NAME_init``, ``NAME_step``
* ``NAME_plant_kernels.{c,h}``       -- CasADi: ``NAME_plant_deriv(x, u, p) -> xdot``
* ``NAME_plant.{c,h}``               -- Jinja2: plant params struct and ``NAME_plant_deriv``
* ``NAME_scenario_kernels.{c,h}``    -- CasADi: reference stack, monitored signals, sensor (if any)
* ``sg_harness_config.h``            -- Jinja2: what ``harness/sg_harness.c`` needs of this model
* ``Makefile`` (``TARGET=host|cortex-m7|...``), ``CMakeLists.txt``, ``toolchain-arm-none-eabi.cmake``
  (cross builds of the controller library; the profiles of :mod:`safegen.targets`), ``manifest.json``

Generation is byte-deterministic: no timestamps, no absolute paths, stable ordering; the texts are
rendered in memory first and written only when all of them rendered (each file atomically), so a
failed build never leaves a half-written ``generated/NAME``.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import jinja2

from . import __version__, status, targets
from . import precision as precision_mod
from .errors import BuildError
from .results import atomic_write

TEMPLATES = Path(__file__).with_name("templates")
PROJECT_ROOT = Path(__file__).resolve().parent.parent
#: a source checkout (editable install): the catalogue's generated code is committed in it
CHECKOUT = (PROJECT_ROOT / "pyproject.toml").is_file() and (PROJECT_ROOT / "harness" / "sg_harness.c").is_file()
#: the catalogue's generated code (double committed; other precisions in ``generated/<precision>/``)
GENERATED = PROJECT_ROOT / "generated"
#: the C harness sources: the checkout's ``harness/``, or the installed package's ``safegen/harness/``
HARNESS = PROJECT_ROOT / "harness" if CHECKOUT else Path(__file__).resolve().parent / "harness"
#: environment variable naming the folder of the user models' generated code
GENERATED_ENV = "SAFEGEN_GENERATED"
_user_root: Path | None = None


def set_user_root(path) -> None:
    """Generate user models into ``path`` (``safegen --generated DIR``)."""
    global _user_root
    _user_root = Path(path).expanduser().resolve()


def user_root() -> Path:
    """Where user models are generated: ``--generated``, else ``$SAFEGEN_GENERATED``, else ``./generated``."""
    if _user_root is not None:
        return _user_root
    env = os.environ.get(GENERATED_ENV, "").strip()
    return Path(env).expanduser().resolve() if env else Path.cwd().resolve() / "generated"


def root_for(precision: str = "double", model=None) -> Path:
    """The folder that holds the model folders generated in ``precision``: in a source checkout the
    catalogue's ``generated/`` for a catalogue model (or no model), else -- a user model (``model``: a
    Model or its name), or any model of an installed package -- :func:`user_root`; other precisions than
    double in a sub-folder named after the precision."""
    from . import models as catalogue

    name = getattr(model, "name", model)
    user = not CHECKOUT or (name is not None and catalogue.is_user_model(name))
    base = user_root() if user else GENERATED
    real = precision_mod.real(precision).name
    return base if real == "double" else base / real
CFLAGS = " ".join(targets.COMMON_CFLAGS)


def manifest_digest(model_name: str, root: Path | None = None) -> str:
    """The identity of a model's generated code: SHA-256 (16 hex digits) of its ``manifest.json``, which
    hashes every generated file; "" when the model has not been generated under ``root``.  Runs record
    it, so that campaigns and ``safegen report`` know whether a run used the current code."""
    path = Path(root or root_for("double", model_name)) / model_name / "manifest.json"
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    except OSError:
        return ""


@dataclass(frozen=True)
class KernelInfo:
    """What a template needs to call a CasADi-generated function from static work arrays."""

    name: str
    inputs: tuple[tuple[str, int], ...]
    outputs: tuple[tuple[str, int], ...]
    sz_arg: int
    sz_res: int
    sz_iw: int
    sz_w: int

    @classmethod
    def of(cls, f: ca.Function) -> "KernelInfo":
        ins = tuple((f.name_in(i), f.numel_in(i)) for i in range(f.n_in()))
        outs = tuple((f.name_out(i), f.numel_out(i)) for i in range(f.n_out()))
        for i in range(f.n_out()):
            if f.nnz_out(i) != f.numel_out(i):
                raise BuildError(f"kernel {f.name()}: output {f.name_out(i)} is sparse; densify it")
        return cls(f.name(), ins, outs, int(f.sz_arg()), int(f.sz_res()), int(f.sz_iw()), int(f.sz_w()))


def work_sizes(kernels: list[KernelInfo]) -> dict:
    """Shared CasADi work-array sizes (max over the kernels that use one work struct)."""
    return {k: max([getattr(ki, k) for ki in kernels] + [1]) for k in ("sz_arg", "sz_res", "sz_iw", "sz_w")}


# -------------------------------------------------------------------- CasADi
_SIG = re.compile(r"^(static int casadi_f\d+\(const casadi_real\*\* arg, casadi_real\*\* res, "
                  r"casadi_int\* iw, casadi_real\* w, int mem\) \{)$", re.M)
_REL = re.compile(r"^(void \w+_release\(int mem\) \{)$", re.M)
#: CasADi's qrqp runtime (a generated ``ca.conic``) has helpers with parameters unused in C without
#: printing: (function head, parameters to mark as used)
_QRQP_UNUSED = (
    ("void casadi_qp_work(const struct casadi_qp_prob* p, casadi_int* sz_arg, casadi_int* sz_res,\n"
     "    casadi_int* sz_iw, casadi_int* sz_w) {", ("p",)),
    ("int casadi_qrqp_print_header(struct casadi_qrqp_data* d, char* buf, size_t buf_sz) {", ("d",)),
    ("int casadi_qrqp_print_colcomb(struct casadi_qrqp_data* d, char* buf, size_t buf_sz, casadi_int j) {",
     ("d", "j")),
    ("int casadi_qrqp_print_iteration(struct casadi_qrqp_data* d, char* buf, int buf_sz) {", ("d",)),
)


def casadi_source(functions: list[ca.Function], basename: str, prefix: str,
                  precision: str = "double") -> tuple[str, str]:
    """C source and header of ``functions`` from CasADi's CodeGenerator, warning-clean.

    CasADi's output is deterministic; the only change made to it is to mark the unused
    parameters of its internal functions as used, so that it compiles with -Wextra -Werror, and in
    single precision the rewrite of ``precision.to_single`` (float literals and libm calls: CasADi
    writes double ones even with ``casadi_real`` = float).
    """
    real = precision_mod.real(precision)
    opts = {"with_header": True, "prefix": prefix, "casadi_real": real.c_type, "casadi_int": "long long int",
            "with_export": False, "include_math": True, "verbose": False, "mex": False}
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{basename}.c", opts)
        for f in functions:
            cg.add(f)
        cg.generate(tmp + "/")
        c_text = Path(tmp, f"{basename}.c").read_text()
        h_text = Path(tmp, f"{basename}.h").read_text()
    c_text = _SIG.sub(r"\1\n  (void)arg; (void)res; (void)iw; (void)w; (void)mem;", c_text)
    c_text = _REL.sub(r"\1\n  (void)mem;", c_text)
    for head, names in _QRQP_UNUSED:
        c_text = c_text.replace(head, head + "\n  " + " ".join(f"(void){n};" for n in names))
    if real.name != "double":
        # CasADi's headers define ``casadi_real`` only if undefined: a translation unit that includes a
        # float and a double kernel header (the harness) would silently see the first definition.  Each
        # non-double kernel set gets its own type name instead.
        c_text, h_text = (re.sub(r"\bcasadi_real\b", f"{prefix}real", x) for x in (c_text, h_text))
    return (precision_mod.convert(c_text, precision, f"{basename}.c"),
            precision_mod.convert(h_text, precision, f"{basename}.h"))


# --------------------------------------------------------------------- Jinja2
def environment() -> jinja2.Environment:
    """The templates' Jinja2 environment.  Compiled templates are cached in Jinja's per-user temporary
    folder (keyed by each template's source, written atomically): every ``safegen run`` renders the model
    to check the committed sources are current, and compiling the templates dominated that check."""
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATES)), undefined=jinja2.StrictUndefined,
                             keep_trailing_newline=True, trim_blocks=True, lstrip_blocks=True,
                             autoescape=False, bytecode_cache=jinja2.FileSystemBytecodeCache())
    env.filters["cfloat"] = cfloat
    return env


def cfloat(v) -> str:
    """A C double literal that round-trips exactly."""
    r = repr(float(v))
    if r in ("inf", "-inf", "nan"):
        raise BuildError(f"non-finite constant {r} in generated code")
    return r if any(ch in r for ch in ".e") else r + ".0"


def c_param_fields(params) -> list[dict]:
    out = []
    for p in params:
        ctype = "int" if p.integer else "double"
        out.append({"name": p.name, "ctype": ctype, "size": p.size, "doc": p.doc, "unit": p.unit, "eq": p.eq,
                    "decl": f"{ctype} {p.name}" + (f"[{p.size}]" if p.size > 1 else "")})
    return out


def param_checks(model) -> list[dict]:
    """Rows {name, index, size, domain, conds} of ``<model>_param_check``: every controller parameter in
    struct order, then the control period; ``conds`` are C conditions on entry ``i`` (``Param.c_conditions``)."""
    params = [*model.controller_params, model.param_set["control_period"]]
    sizes = {p.name: p.size for p in params}

    def member(n: str, indexed: bool) -> str:
        return f"p->{n}[i]" if indexed else f"p->{n}"

    rows = []
    for i, p in enumerate(params):
        if p.check is not None:
            raise BuildError(f"{model.name}: controller parameter {p.name} has a Python-only check; declare its "
                             "domain with positive/above/low/high/require so that init checks it too")
        try:
            conds = p.c_conditions(member, sizes)
        except ValueError as exc:
            raise BuildError(f"{model.name}: {exc}") from None
        groups = {}
        for n, cond in conds:               # conditions grouped by how many entries they loop over
            groups.setdefault(n, []).append(cond)
        rows.append(dict(name=p.name, index=i, domain=p.domain_text(),
                         groups=[dict(size=n, conds=cs) for n, cs in sorted(groups.items())] or
                         [dict(size=1, conds=["1"])]))
    return rows


# ------------------------------------------------------------------ generate
def generate(model, precision: str = "double") -> dict[str, str]:
    """Render every file of ``generated/<model>/`` in memory: {relative name: text}.

    ``precision``: the real type of the controller (its kernels, structs, API and runtime algorithms;
    :mod:`safegen.precision`).  The plant, the scenario and the harness stay in double; in single
    precision the harness binding converts at the controller boundary."""
    name = model.name
    real = precision_mod.real(precision)
    ctrl, plant, scen = model.controller, model.plant, model.scenario
    files: dict[str, str] = {}
    env = environment()

    with precision_mod.building_kernels(precision):
        ck = ctrl.kernels(f"{name}_")
    files[f"{name}_controller_kernels.c"], files[f"{name}_controller_kernels.h"] = \
        casadi_source(ck, f"{name}_controller_kernels", f"{name}_ck_", precision)
    pk = [plant.deriv_function(f"{name}_plant_xdot")]
    files[f"{name}_plant_kernels.c"], files[f"{name}_plant_kernels.h"] = \
        casadi_source(pk, f"{name}_plant_kernels", f"{name}_pk_")
    sk = [scen.reference_function(f"{name}_reference"), scen.signals_function(f"{name}_signals")]
    if model.sensor is not None:
        sk.append(model.sensor.function(f"{name}_sensor", plant))
    files[f"{name}_scenario_kernels.c"], files[f"{name}_scenario_kernels.h"] = \
        casadi_source(sk, f"{name}_scenario_kernels", f"{name}_sk_")

    ck_info = [KernelInfo.of(f) for f in ck]
    pk_info = [KernelInfo.of(f) for f in pk]
    sk_info = [KernelInfo.of(f) for f in sk]
    ctx = dict(
        model=name, MODEL=name.upper(), version=__version__, title=model.title, section=model.section,
        statuses=status.c_defines(name), advisory_min=status.ADVISORY_MIN,
        ctrl_params=c_param_fields(model.controller_params), param_checks=param_checks(model),
        input_ranges=model.input_ranges is not None, command_limits=model.command_limits is not None,
        kernels={k.name[len(name) + 1:]: k for k in ck_info},
        ctrl_work=work_sizes(ck_info), nmeas=ctrl.nmeas, nref=ctrl.nref, nu=ctrl.nu,
        log_signals=ctrl.log_signals, method=ctrl.name, cflags=CFLAGS,
        targets=targets.TARGETS, host=targets.get(targets.HOST), cross_targets=targets.CROSS,
        arm_targets=targets.ARM_EABI, cmake_default=targets.CMAKE_DEFAULT,
        plant_params=c_param_fields(plant.params), nx=plant.nx, np_=plant.np_, plant_kernel=pk_info[0],
        plant_work=work_sizes(pk_info), state_names=plant.state_names, input_names=plant.input_names,
        scen_params=c_param_fields(scen.params), scen_kernels={k.name[len(name) + 1:]: k for k in sk_info},
        scen_work=work_sizes(sk_info), nsig=sum(sz for _, sz in scen.signal_layout()),
        signal_layout=scen.signal_layout(), monitors=_monitor_ctx(model), events=scen.events,
        initial_state=[(n, model.param_set[n].size) for n in scen.initial_state],
        ref_p_names=[(n, model.param_set[n].size) for n in scen.ref_p_names],
        nrp=sum(model.param_set[n].size for n in scen.ref_p_names),
        param_table=_param_table(model, precision),
        sensor=model.sensor is not None, nw=model.sensor.nw if model.sensor is not None else 0,
        sensor_params=[(n, model.param_set[n].size) for n in model.sensor.param_names] if model.sensor else [],
        nsp=sum(model.param_set[n].size for n in model.sensor.param_names) if model.sensor else 0,
        seed_param=model.sensor.seed_param if model.sensor is not None and model.sensor.nw > 0 else None,
        any_fine=any(m.fine for m in scen.monitors),
        sig_params=[(n, model.param_set[n].size) for n in scen.signal_param_names],
        nsigp=sum(model.param_set[n].size for n in scen.signal_param_names),
        int_param_names=sorted(p.name for p in model.param_set if p.integer),
        precision=real.name, tol=precision_mod.c_tolerances(real.name), real_eps=repr(real.eps),
        bisection_max=precision_mod.BISECTION_MAX[real.name],
        harness_rel="../../harness" if real.name == "double" else "../../../harness",
        **ctrl.template_context(name),
    )
    from .results import columns

    ctx["columns"] = columns(model)
    files[f"{name}_controller.h"] = precision_mod.convert(
        env.get_template(ctrl.template.replace(".c.j2", ".h.j2")).render(**ctx), precision, f"{name}_controller.h")
    files[f"{name}_controller.c"] = precision_mod.convert(
        env.get_template(ctrl.template).render(**ctx), precision, f"{name}_controller.c")
    files[f"{name}_plant.h"] = env.get_template("plant.h.j2").render(**ctx)
    files[f"{name}_plant.c"] = env.get_template("plant.c.j2").render(**ctx)
    files["sg_harness_config.h"] = env.get_template("harness_config.h.j2").render(**ctx)
    files["Makefile"] = env.get_template("Makefile.j2").render(**ctx)
    files["CMakeLists.txt"] = env.get_template("CMakeLists.txt.j2").render(**ctx)
    files[targets.CMAKE_TOOLCHAIN_FILE] = env.get_template(targets.CMAKE_TOOLCHAIN_FILE + ".j2").render(**ctx)
    manifest = {
        "model": name, "safegen": __version__, "casadi": ca.__version__,
        "kernels": {k.name: {"inputs": k.inputs, "outputs": k.outputs} for k in ck_info + pk_info + sk_info},
        "files": {fn: hashlib.sha256(txt.encode()).hexdigest() for fn, txt in sorted(files.items())},
    }
    files["manifest.json"] = json.dumps(manifest, indent=2, sort_keys=True) + "\n"
    return files


def _monitor_ctx(model) -> list[dict]:
    offs, off = {}, 0
    for nm, sz in model.scenario.signal_layout():
        offs[nm] = (off, sz)
        off += sz
    out = []
    for mon in model.scenario.monitors:
        o, sz = offs[mon.signal]
        out.append(dict(name=mon.name, offset=o, size=sz, lower=mon.lower, upper=mon.upper, fine=mon.fine,
                        lower_sign=mon.lower_sign, upper_sign=mon.upper_sign,
                        lower_role=model.param_set[mon.lower].role, upper_role=model.param_set[mon.upper].role,
                        lower_size=model.param_set[mon.lower].size, upper_size=model.param_set[mon.upper].size))
    return out


_ROLE_STRUCT = {"controller": "ctrl", "plant": "plant", "scenario": "scen"}


#: sg_param_entry_t.kind (harness_config.h.j2)
PARAM_DOUBLE, PARAM_INT, PARAM_FLOAT = 0, 1, 2


def _param_table(model, precision: str = "double") -> list[dict]:
    """Rows {name, member, size, kind} the harness uses to read params.txt (sorted by name); kind: the
    entries' C type (PARAM_DOUBLE, PARAM_INT; PARAM_FLOAT for the controller's reals in single precision)."""
    ctrl_real = PARAM_DOUBLE if precision_mod.real(precision).name == "double" else PARAM_FLOAT

    def kind(p, role):
        return PARAM_INT if p.integer else (ctrl_real if role == "controller" else PARAM_DOUBLE)

    rows = []
    for p in model.param_set:
        rows.append(dict(name=p.name, member=f"{_ROLE_STRUCT[p.role]}.{p.name}", size=p.size, kind=kind(p, p.role),
                         integer=p.integer))
    # The controller also receives the scenario's control period (its discretisation depends on it).
    rows.append(dict(name="control_period", member="ctrl.control_period", size=1, kind=ctrl_real, integer=False))
    return sorted(rows, key=lambda r: (r["name"], r["member"]))


def write(model, root: Path | None = None, precision: str = "double") -> Path:
    """Render and write ``root/<model>/`` (default root: :func:`root_for` the precision); remove files a
    previous build left that are no longer generated."""
    files = generate(model, precision)
    root = root_for(precision, model) if root is None else root
    out = Path(root) / model.name
    out.mkdir(parents=True, exist_ok=True)
    for fn, text in sorted(files.items()):
        target = out / fn
        if not target.exists() or target.read_text() != text:
            atomic_write(target, text)
    for old in out.iterdir():
        if old.is_file() and old.name not in files:
            old.unlink()
    return out


def stale_files(model, root: Path | None = None, precision: str = "double") -> list[str]:
    """Names of files in ``root/<model>/`` that differ from what would be generated now."""
    files = generate(model, precision)
    root = root_for(precision, model) if root is None else root
    out = Path(root) / model.name
    bad = [fn for fn, text in sorted(files.items()) if not (out / fn).exists() or (out / fn).read_text() != text]
    if out.exists():
        bad += sorted(p.name for p in out.iterdir() if p.is_file() and p.name not in files)
    return bad
