"""A generated C controller as a Python object: the way to put it into any Python simulator.

    >>> import safegen.controller
    >>> ctrl = safegen.controller.load("blf_cl_2dof", params={"k1": [40, 30]})
    >>> ctrl.init()                      # status code; 0 = ok (safegen.status names the others)
    >>> cmd, st = ctrl.step(meas, ref)   # one control step of the compiled generated code
    >>> ctrl.learned()["theta_hat"]      # read-only snapshot of the learned quantities

The object calls the model's compiled controller library (``generated/<model>/``, the same object
files the C harness links) through ``harness/sg_binding.c`` with ctypes and raw pointers into
preallocated arrays; the per-call overhead is measured by ``python -m safegen.benchmarks.binding``.
Parameters are validated against their declared domains before anything is loaded (as ``--set``
is), the controller's state lives in a buffer owned by the object, and every step returns the
generated code's status (``safegen.status``): on a failure the returned command is the held one.
"""
from __future__ import annotations

import ctypes
import subprocess
from pathlib import Path
from typing import Mapping

import casadi as ca
import numpy as np

from . import build, export, status
from .errors import BuildError

_VP = ctypes.c_void_p
#: numpy type of a parameter row by its kind (sg_param_entry_t.kind: safegen.export.PARAM_DOUBLE, ...)
_PARAM_DTYPES = {0: np.float64, 1: np.int32, 2: np.float32}


def _binding_source() -> Path:
    return Path(export.HARNESS) / "sg_binding.c"


def library_path(model, root: Path | None = None, precision: str = "double") -> Path:
    """Where the model's binding library is built (in the precision's generated tree)."""
    root = export.root_for(precision, model) if root is None else root
    return build.model_dir(model, root) / "build" / f"lib{model.name}_binding.so"


def build_library(model, root: Path | None = None, precision: str = "double") -> Path:
    """Compile ``harness/sg_binding.c`` with the model's controller objects into a shared library
    (rebuilt when the binding source or an object is newer).  ``precision``: the controller's real
    type; the binding's interface is double either way (a single controller converts at its boundary,
    saturating, as the C harness does)."""
    root = export.root_for(precision, model) if root is None else root
    build.ensure_built(model, root, precision)  # sources current, controller objects compiled
    d = build.model_dir(model, root)
    objs = [d / "build" / f"{model.name}_controller.o", d / "build" / f"{model.name}_controller_kernels.o",
            d / "build" / f"{model.name}_plant.o", d / "build" / f"{model.name}_plant_kernels.o",
            d / "build" / f"{model.name}_scenario_kernels.o"]
    src = _binding_source()
    lib = library_path(model, root, precision)
    deps = [src, d / "sg_harness_config.h", *objs]
    with build.model_lock(model, root, "binding"):
        if lib.exists() and all(lib.stat().st_mtime >= p.stat().st_mtime for p in deps):
            return lib
        tmp = lib.with_suffix(".so.tmp")
        # -Wno-unused-function: the harness binding's static helpers (plant, scenario) are not used here
        cmd = ["cc", *export.CFLAGS.split(), "-Wno-unused-function", "-fPIC", "-shared", f"-I{d}", str(src),
               *map(str, objs), "-lm", "-o", str(tmp)]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise BuildError(f"compiling the Python binding of {model.name} failed:\n{proc.stderr}")
        tmp.replace(lib)
    return lib


class Kernel:
    """A CasADi-generated C function of a compiled library, called with buffers allocated once.

    ``dtype`` is the library's real type (float64, or float32 for a single-precision build).  Inputs are
    taken column-major as CasADi's (a sparse input by its nonzeros).  ``k(*inputs)`` returns the first
    output as a dense float64 vector and raises BuildError when the function returns non-zero;
    :meth:`evaluate` returns every output's nonzeros, or None on a non-zero return (e.g. a QP that did
    not converge).  A call costs a few microseconds against the CasADi virtual machine's tens to
    hundreds for the same Function.
    """

    def __init__(self, lib, f: ca.Function, dtype=np.float64, symbol: str | None = None):
        self.f = f
        real = ctypes.c_float if dtype == np.float32 else ctypes.c_double
        self._nin = [f.nnz_in(i) for i in range(f.n_in())]
        self._sparse_in = [not f.sparsity_in(i).is_dense() for i in range(f.n_in())]
        self._ins = [np.zeros(max(1, n), dtype=dtype) for n in self._nin]
        self._outs = [np.zeros(max(1, f.nnz_out(i)), dtype=dtype) for i in range(f.n_out())]
        self._arg = (_VP * max(1, int(f.sz_arg())))(*[a.ctypes.data for a in self._ins])
        self._res = (_VP * max(1, int(f.sz_res())))(*[o.ctypes.data for o in self._outs])
        self._iw = (ctypes.c_longlong * max(1, int(f.sz_iw())))()
        self._w = (real * max(1, int(f.sz_w())))()
        self._fn = getattr(lib, symbol or f.name())
        self._fn.argtypes = [_VP] * 4 + [ctypes.c_int]
        self._fn.restype = ctypes.c_int

    def _call(self, inputs) -> bool:
        for i, (buf, n, v) in enumerate(zip(self._ins, self._nin, inputs)):
            if not n:
                continue
            if self._sparse_in[i]:
                sp = self.f.sparsity_in(i)
                buf[:n] = ca.DM(sp, ca.DM(v)[sp]).nonzeros()
            else:
                buf[:n] = np.asarray(v, float).reshape(-1, order="F")
        return self._fn(self._arg, self._res, self._iw, self._w, 0) == 0

    def evaluate(self, *inputs) -> list[np.ndarray] | None:
        if not self._call(inputs):
            return None
        return [o[:self.f.nnz_out(i)].astype(float) for i, o in enumerate(self._outs)]

    def __call__(self, *inputs) -> np.ndarray:
        if not self._call(inputs):
            raise BuildError(f"kernel {self.f.name()} returned an error")
        nz = self._outs[0][:self.f.nnz_out(0)]
        if not self.f.sparsity_out(0).is_dense():
            return np.asarray(ca.DM(self.f.sparsity_out(0), nz.tolist())).reshape(-1, order="F")
        return nz.astype(float)


class Controller:
    """One generated controller instance: parameters and state owned by this object.

    ``step(meas, ref) -> (cmd, status)``; ``init()`` and ``reset()`` return the init status;
    ``learned()`` returns copies of the logged controller quantities (estimates, stack rank and
    lambda_min, critic weights ... as ``safegen show`` lists them), ``param_error()`` the name of the
    first parameter outside its domain (as the generated ``<model>_param_check`` sees it).
    """

    def __init__(self, model, values: Mapping[str, np.ndarray], lib_path: Path, precision: str = "double"):
        self.model = model
        self.precision = precision
        self.values = {k: np.array(v, copy=True) for k, v in values.items()}
        lib = ctypes.CDLL(str(lib_path))
        self._lib = lib
        for fn in ("sg_bind_params_size", "sg_bind_state_size"):
            getattr(lib, fn).restype = ctypes.c_size_t
        lib.sg_bind_param_row.argtypes = [ctypes.c_int, ctypes.POINTER(ctypes.c_char_p),
                                          ctypes.POINTER(ctypes.c_size_t), ctypes.POINTER(ctypes.c_int),
                                          ctypes.POINTER(ctypes.c_int)]
        lib.sg_bind_param_name.restype = ctypes.c_char_p
        lib.sg_bind_param_name.argtypes = [ctypes.c_int]
        for fn in ("sg_bind_init", "sg_bind_param_check", "sg_bind_log"):
            getattr(lib, fn).argtypes = [_VP] * (2 if fn != "sg_bind_param_check" else 1)
        c = model.controller
        if (lib.sg_bind_nmeas(), lib.sg_bind_nref(), lib.sg_bind_nu()) != (c.nmeas, c.nref, c.nu):
            raise BuildError(f"{lib_path} does not match {model.name}'s sizes: rebuild with `safegen build`")
        self._params = (ctypes.c_char * lib.sg_bind_params_size())()
        self._state = (ctypes.c_char * lib.sg_bind_state_size())()
        self._meas = np.zeros(c.nmeas)
        self._ref = np.zeros(c.nref)
        self._cmd = np.zeros(c.nu)
        self._log = np.zeros(max(1, sum(s.size for s in c.log_signals)))
        self._fill_params()
        self._pp, self._sp = ctypes.addressof(self._params), ctypes.addressof(self._state)
        # the hot path: pointers wrapped once, no per-call argument conversion
        self._args = tuple(ctypes.c_void_p(a) for a in (self._pp, self._sp, self._meas.ctypes.data,
                                                         self._ref.ctypes.data, self._cmd.ctypes.data))
        self._step = ctypes.CDLL(str(lib_path)).sg_bind_step
        self._nop = ctypes.CDLL(str(lib_path)).sg_bind_nop
        for fn in (self._step, self._nop):
            fn.argtypes, fn.restype = None, ctypes.c_int

    def _fill_params(self) -> None:
        name, off, size, kind = ctypes.c_char_p(), ctypes.c_size_t(), ctypes.c_int(), ctypes.c_int()
        i = 0
        base = ctypes.addressof(self._params)
        while self._lib.sg_bind_param_row(i, ctypes.byref(name), ctypes.byref(off), ctypes.byref(size),
                                          ctypes.byref(kind)) == 0:
            v = np.asarray(self.values[name.value.decode()]).reshape(-1)
            if v.size != size.value:
                raise BuildError(f"parameter {name.value.decode()}: {v.size} values for {size.value} entries")
            arr = v.astype(_PARAM_DTYPES[kind.value])
            ctypes.memmove(base + off.value, arr.ctypes.data, arr.nbytes)
            i += 1

    # ------------------------------------------------------------ the API
    @property
    def name(self) -> str:
        return self.model.name

    def init(self) -> int:
        """Validate the parameters and reset the state (the generated ``<model>_init``)."""
        return int(self._lib.sg_bind_init(self._pp, self._sp))

    reset = init

    def step(self, meas, ref) -> tuple[np.ndarray, int]:
        """One control step: ``(command, status)``; on a failure status the command is the held one."""
        np.copyto(self._meas, meas)
        np.copyto(self._ref, ref)
        st = self._step(*self._args)
        return self._cmd.copy(), st

    def overhead_probe(self, meas, ref) -> tuple[np.ndarray, int]:
        """Exactly :meth:`step`'s Python and ctypes path around an empty C function (for measuring
        the binding's own per-call cost; the controller is not called)."""
        np.copyto(self._meas, meas)
        np.copyto(self._ref, ref)
        st = self._nop(*self._args)
        return self._cmd.copy(), st

    def param_error(self) -> str | None:
        """Name of the first parameter outside its declared domain, or None."""
        i = int(self._lib.sg_bind_param_check(self._pp))
        return None if i < 0 else self._lib.sg_bind_param_name(i).decode()

    def learned(self) -> dict[str, np.ndarray]:
        """Copies of the controller's logged quantities after the last step (name -> array)."""
        self._lib.sg_bind_log(self._sp, self._log.ctypes.data)
        out, k = {}, 0
        for sig in self.model.controller.log_signals:
            out[sig.name] = self._log[k:k + sig.size].copy()
            k += sig.size
        return out

    @staticmethod
    def status_name(code: int) -> str:
        return status.name(code)

    def scenario_kernels(self) -> tuple[Kernel, Kernel]:
        """The model's generated reference and signals functions (``<model>_reference(t, rp)``,
        ``<model>_signals(t, x, ref[, sp])``) from the same library, for a fast Python loop."""
        sc, name = self.model.scenario, self.model.name
        return (Kernel(self._lib, sc.reference_function(f"{name}_reference")),
                Kernel(self._lib, sc.signals_function(f"{name}_signals")))


def load(model, params: Mapping[str, object] | None = None, precision: str = "double",
         root: Path | None = None) -> Controller:
    """The compiled generated controller of ``model`` (a catalogue name or a ``spec.Model``) with
    ``params`` overriding the declared defaults (validated against their domains first).

    The model must have been generated (``safegen build MODEL``); its controller objects and the
    binding library are compiled here if needed.  ``precision="single"`` loads the controller generated
    in float (its sources are generated on demand, as ``safegen run --precision single`` does).
    """
    if isinstance(model, str):
        import safegen.models as catalogue

        model = catalogue.load(model)
    values = model.resolve(params or {}, precision)
    return Controller(model, values, build_library(model, root, precision), precision)
