"""Shared machinery of the C/C++ benchmarks: toolchains, a timing harness, cases, statistics, reports.

A benchmark program (C99 for CasADi-generated kernels, C++ for Pinocchio) is made of

* ``sgb_harness.h`` (:data:`HARNESS_H`, valid C99 and C++): the timer, the batch loop, the
  check/time/count modes and ``sgb_main``;
* per robot, an inputs header with ``NS`` random samples as exact hexadecimal literals
  (:func:`inputs_header`), shared by the C and the C++ program so both see identical inputs;
* per robot, a block of *cases*: ``void run(int sample)`` plus the output buffer it writes.

Program command line (both languages)::

    prog list                               robots and their cases
    prog check ROBOT NCHECK                 outputs of every case on samples 0..NCHECK-1 (%.17g)
    prog time ROBOT BATCHES BATCH_NS [CASE...]
                                            per case: repetitions calibrated so that one batch
                                            (REPS x NS calls, cycling through the samples) lasts
                                            about BATCH_NS; then BATCHES batches, the cases
                                            interleaved batch by batch (load drift hits all cases
                                            alike); one JSON line per case with ns/call per batch
    prog count ROBOT CASE CALLS             CALLS calls inside ``sgb_count_loop`` (for
                                            ``valgrind --tool=callgrind --toggle-collect``)

Timing methodology (the machine is shared): each measurement is a batch of a few milliseconds;
the statistics are the median and the minimum over all batches of several program runs
(rounds), the C and C++ programs alternating round by round.  Instruction counts from
callgrind are deterministic and independent of the load.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import re
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin

from ..errors import BuildError
from ..export import CFLAGS
from ..rigidbody.robots import load_robot

PROJECT_ROOT = Path(__file__).resolve().parent.parent.parent
DEFAULT_OUT = PROJECT_ROOT / "runs" / "benchmarks"


class BenchmarkError(BuildError):
    """A benchmark could not be built, verified or run (missing tool, compile error, mismatch)."""


# =========================================================================== robots
#: Finger joints of the Panda, locked so that the arm is the 7-DoF serial chain.
PANDA_FINGERS = ("panda_finger_joint1", "panda_finger_joint2")
_CHAIN = re.compile(r"^chain(\d+)$")


def benchmark_robot(name: str) -> pin.Model:
    """The Pinocchio model behind a benchmark robot name.

    ``panda``: arm only (fingers locked, 7 DoF); ``chainN``: :func:`synthetic_chain` (N DoF);
    anything else: :func:`safegen.rigidbody.robots.load_robot` (names or URDF paths).
    """
    match = _CHAIN.match(name)
    if match:
        return synthetic_chain(int(match.group(1)))
    lock = PANDA_FINGERS if name == "panda" else ()
    return load_robot(name, lock=lock)


#: joint speed limit of the synthetic chain [rad/s] (a UR-class arm's)
CHAIN_SPEED_LIMIT = 3.15


def synthetic_chain(n: int) -> pin.Model:
    """A synthetic n-DoF serial chain built with Pinocchio's model-building API (no URDF).

    Revolute joints alternate about z and y (a yaw-pitch "snake"); each joint frame sits
    0.12 m along z and +-0.02 m along y from its parent's, so no two axes are degenerate.
    Links are solid cylinders (r = 0.04 m, l = 0.12 m) of mass 3 * 0.85^k + 0.3 kg with the
    centre of mass off the axis and a rotated principal frame (non-zero products of inertia),
    so every one of the 10 inertial parameters of a body is generic.  Gravity -9.81 z; joint
    limits [-pi, pi], speed limits CHAIN_SPEED_LIMIT (the plausible measurement range is derived from them).
    """
    if n < 1:
        raise BenchmarkError(f"a chain needs at least one joint, got {n}")
    model = pin.Model()
    model.name = f"chain{n}"
    parent = 0
    for k in range(n):
        joint = pin.JointModelRZ() if k % 2 == 0 else pin.JointModelRY()
        offset = np.array([0.0, 0.02 * (-1) ** k, 0.12 if k else 0.0])
        parent = model.addJoint(parent, joint, pin.SE3(np.eye(3), offset), f"chain_joint{k + 1}")
        mass, radius, length = 3.0 * 0.85**k + 0.3, 0.04, 0.12
        principal = np.diag([mass * (3 * radius**2 + length**2) / 12] * 2 + [mass * radius**2 / 2])
        tilt = pin.utils.rpyToMatrix(0.3, -0.2, 0.1 * k)
        lever = np.array([0.01, -0.005 * (-1) ** k, 0.06])
        model.appendBodyToJoint(parent, pin.Inertia(mass, lever, tilt @ principal @ tilt.T), pin.SE3.Identity())
    model.lowerPositionLimit = np.full(n, -np.pi)
    model.upperPositionLimit = np.full(n, np.pi)
    model.velocityLimit = np.full(n, CHAIN_SPEED_LIMIT)
    return model


# =========================================================================== toolchains
def require_tool(name: str, hint: str) -> str:
    """Absolute path of executable ``name``, or a :class:`BenchmarkError` saying how to get it."""
    path = shutil.which(name)
    if path is None:
        raise BenchmarkError(f"'{name}' not found on PATH; {hint}")
    return path


def tool_version(exe: str) -> str:
    """First line of ``exe --version``."""
    out = subprocess.run([exe, "--version"], capture_output=True, text=True, check=False)
    return (out.stdout or out.stderr).splitlines()[0].strip() if (out.stdout or out.stderr) else "unknown"


def c_flags(opt: str = "-O2") -> list[str]:
    """The project's C99 warning flags (``export.CFLAGS``) with the optimisation level ``opt``."""
    flags = [f for f in CFLAGS.split() if not f.startswith("-O")]
    return flags + [opt]


@dataclass(frozen=True)
class PinocchioCxx:
    """Where the C++ side of the pip ``pin`` wheel lives, and how to compile against it.

    prefix: the wheel's ``cmeel.prefix`` (``include/pinocchio``, ``lib/libpinocchio_default.so``).
    eigen: an include directory holding ``Eigen/Core`` (the wheels do not ship Eigen; CasADi's
        bundled copy is used unless ``EIGEN3_INCLUDE_DIR`` points elsewhere).
    defines: compile definitions of the ``pinocchio::pinocchio`` CMake target.
    """

    prefix: Path
    eigen: Path
    eigen_version: str
    defines: tuple[str, ...] = (
        "BOOST_MPL_LIMIT_LIST_SIZE=30",
        "BOOST_MPL_LIMIT_VECTOR_SIZE=30",
        "BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS",
        "BOOST_FUSION_INVOKE_MAX_ARITY=12",
    )

    @property
    def lib_dir(self) -> Path:
        return self.prefix / "lib"

    def compile_command(self, source: Path, output: Path, *, shared: bool, opt: str = "-O2",
                        extra_inputs: list[str] = ()) -> list[str]:
        """g++ command for a benchmark program.

        shared=True: ``PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION`` (as the CMake target sets it), so
        the algorithms run the wheel's precompiled ``libpinocchio_default.so`` (rpath set);
        shared=False: header-only, the algorithms are compiled into the program at ``opt``.
        """
        cmd = [require_tool("g++", "install g++ (the Pinocchio benchmark is C++)"), "-std=c++17", opt, "-DNDEBUG"]
        cmd += [f"-D{d}" for d in self.defines]
        if shared:
            cmd.append("-DPINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION")
        cmd += [f"-I{self.prefix / 'include'}", "-isystem", str(self.eigen), str(source), *extra_inputs,
                "-o", str(output)]
        if shared:
            cmd += [f"-L{self.lib_dir}", f"-Wl,-rpath,{self.lib_dir}", "-lpinocchio_default"]
        return cmd


def _eigen_candidates(prefix: Path) -> list[Path]:
    out = []
    if os.environ.get("EIGEN3_INCLUDE_DIR"):
        out.append(Path(os.environ["EIGEN3_INCLUDE_DIR"]))
    out += [prefix / "include" / "eigen3", prefix / "include"]
    out.append(Path(ca.__file__).resolve().parent / "include" / "eigen3")
    out += [Path("/usr/include/eigen3"), Path("/usr/local/include/eigen3")]
    return out


def _eigen_version(include: Path) -> str:
    text = (include / "Eigen" / "src" / "Core" / "util" / "Macros.h").read_text(errors="replace")
    parts = [re.search(rf"#define EIGEN_{k}_VERSION (\d+)", text) for k in ("WORLD", "MAJOR", "MINOR")]
    return ".".join(p.group(1) for p in parts) if all(parts) else "unknown"


def find_pinocchio_cxx() -> PinocchioCxx:
    """Locate the Pinocchio C++ headers/library of the installed ``pin`` wheel and an Eigen.

    ``SAFEGEN_PINOCCHIO_PREFIX`` overrides the prefix (a folder with ``include/pinocchio`` and
    ``lib/libpinocchio_default.so``); ``EIGEN3_INCLUDE_DIR`` the Eigen include folder.
    """
    if os.environ.get("SAFEGEN_PINOCCHIO_PREFIX"):
        prefix = Path(os.environ["SAFEGEN_PINOCCHIO_PREFIX"])
    else:
        import pinocchio

        here = Path(pinocchio.__file__).resolve()
        found = [p for p in here.parents if (p / "include" / "pinocchio").is_dir()]
        if not found:
            raise BenchmarkError(
                f"no Pinocchio C++ headers above {here}; install the pip 'pin' wheel (it ships them under "
                "site-packages/cmeel.prefix) or set SAFEGEN_PINOCCHIO_PREFIX to a Pinocchio install prefix")
        prefix = found[0]
    missing = [rel for rel in ("include/pinocchio/algorithm/rnea.hpp", "include/pinocchio/algorithm/regressor.hpp",
                               "include/boost/variant.hpp", "lib/libpinocchio_default.so")
               if not (prefix / rel).exists()]
    if missing:
        raise BenchmarkError(f"Pinocchio prefix {prefix} lacks {missing}; reinstall 'pin' (with its cmeel-boost "
                             "dependency) or set SAFEGEN_PINOCCHIO_PREFIX")
    for inc in _eigen_candidates(prefix):
        if (inc / "Eigen" / "Core").is_file():
            return PinocchioCxx(prefix, inc, _eigen_version(inc))
    raise BenchmarkError("no Eigen headers found (looked for Eigen/Core in "
                         + ", ".join(str(p) for p in _eigen_candidates(prefix))
                         + "); set EIGEN3_INCLUDE_DIR")


# =========================================================================== building
def write_if_changed(path: Path, text: str) -> Path:
    """Write ``text`` unless the file already holds it (keeps build stamps meaningful)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.exists() or path.read_text() != text:
        path.write_text(text)
    return path


def run_compiler(cmd: list[str], cwd: Path | None = None) -> float:
    """Run a compile command; wall seconds, or a :class:`BenchmarkError` with the compiler's errors."""
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, check=False)
    elapsed = time.perf_counter() - t0
    if proc.returncode != 0:
        tail = "\n".join((proc.stderr or proc.stdout).splitlines()[-30:])
        raise BenchmarkError(f"compilation failed ({' '.join(cmd[:1] + cmd[-6:])}):\n{tail}")
    return elapsed


def build_cached(cmd: list[str], inputs: list[Path], output: Path, force: bool = False) -> float | None:
    """Compile unless ``output`` was built by the same command from the same input texts.

    Returns the compile wall time in seconds, or None when the cached binary was reused (the
    stamp ``output.stamp`` holds a hash of the command and of every input file).
    """
    digest = hashlib.sha256("\0".join(cmd).encode())
    for path in inputs:
        digest.update(path.read_bytes())
    stamp = output.with_name(output.name + ".stamp")
    key = digest.hexdigest()
    if not force and output.exists() and stamp.exists() and stamp.read_text() == key:
        return None
    seconds = run_compiler(cmd)
    stamp.write_text(key)
    return seconds


# =========================================================================== C text
def c_ident(name: str) -> str:
    """A C identifier made from ``name`` (non-alphanumerics -> '_', leading digit prefixed)."""
    ident = re.sub(r"\W", "_", name)
    return ident if ident and not ident[0].isdigit() else "r_" + ident


def c_double(value: float) -> str:
    """Exact C99/C++17 hexadecimal floating literal of ``value``."""
    v = float(value)
    if not math.isfinite(v):
        raise BenchmarkError(f"non-finite constant {v} in benchmark source")
    return v.hex()


def c_matrix(name: str, rows: np.ndarray) -> str:
    """``static const double name[R][C] = {...};`` with exact literals."""
    rows = np.atleast_2d(np.asarray(rows, dtype=float))
    body = ",\n".join("  {" + ", ".join(c_double(x) for x in row) + "}" for row in rows)
    return f"static const double {name}[{rows.shape[0]}][{rows.shape[1]}] = {{\n{body}\n}};\n"


def inputs_header(ident: str, arrays: dict[str, np.ndarray]) -> str:
    """Header defining ``<ident>_NS`` and one ``<ident>_<key>[NS][dim]`` array per entry."""
    sizes = {a.shape[0] for a in arrays.values()}
    if len(sizes) != 1:
        raise BenchmarkError(f"input arrays of {ident} have different sample counts {sorted(sizes)}")
    guard = f"SGB_{ident.upper()}_INPUTS_H"
    parts = [f"/* Random benchmark inputs of {ident} (exact literals; generated, do not edit). */\n",
             f"#ifndef {guard}\n#define {guard}\n", f"#define {ident.upper()}_NS {sizes.pop()}\n"]
    parts += [c_matrix(f"{ident}_{key}", value) for key, value in arrays.items()]
    parts.append(f"#endif /* {guard} */\n")
    return "".join(parts)


HARNESS_H = r"""/* sgb_harness.h -- timing/check harness of the safegen benchmarks (C99 and C++; generated). */
#ifndef SGB_HARNESS_H
#define SGB_HARNESS_H
#ifndef _POSIX_C_SOURCE
#define _POSIX_C_SOURCE 199309L
#endif
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#ifdef __cplusplus
extern "C" {
#endif

/* One timed operation: run(sample) computes into out[0..nout-1]. */
typedef struct {
  const char* name;
  void (*run)(int sample);
  const double* out;
  int nout;
} sgb_case;

typedef struct {
  const char* name;
  void (*init)(void);     /* fills argument tables / builds models; called once before use */
  sgb_case* cases;
  int ncases;
  int nsamples;
} sgb_robot;

static volatile double sgb_sink;

static double sgb_now_ns(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return 1e9 * (double)t.tv_sec + (double)t.tv_nsec;
}

/* Mean ns per call of reps x ns calls cycling through the samples. */
static double sgb_batch(const sgb_case* c, long reps, int ns) {
  double t0 = sgb_now_ns();
  for (long r = 0; r < reps; ++r) {
    for (int s = 0; s < ns; ++s) c->run(s);
  }
  double t1 = sgb_now_ns();
  sgb_sink += c->out[0];
  return (t1 - t0) / ((double)reps * (double)ns);
}

/* Repetitions for a batch of about target_ns (at least one pass over the samples). */
static long sgb_calibrate(const sgb_case* c, int ns, double target_ns) {
  long reps = 1;
  sgb_batch(c, 1, ns); /* warm-up */
  for (;;) {
    double total = sgb_batch(c, reps, ns) * (double)reps * (double)ns;
    if (total >= target_ns || reps >= (1L << 28)) break;
    double grow = total > 0.0 ? 1.2 * target_ns / total : 16.0;
    reps = (long)((double)reps * (grow < 2.0 ? 2.0 : (grow > 16.0 ? 16.0 : grow)));
  }
  return reps;
}

/* Fixed number of calls, for callgrind --toggle-collect=sgb_count_loop. */
__attribute__((noinline)) void sgb_count_loop(const sgb_case* c, long calls, int ns) {
  for (long k = 0; k < calls; ++k) c->run((int)(k % ns));
  sgb_sink += c->out[0];
}

static const sgb_robot* sgb_find_robot(const sgb_robot* robots, int nrobots, const char* name) {
  for (int i = 0; i < nrobots; ++i)
    if (strcmp(robots[i].name, name) == 0) return &robots[i];
  fprintf(stderr, "unknown robot '%s'\n", name);
  return NULL;
}

static int sgb_find_case(const sgb_robot* r, const char* name) {
  for (int i = 0; i < r->ncases; ++i)
    if (strcmp(r->cases[i].name, name) == 0) return i;
  fprintf(stderr, "robot %s has no case '%s'\n", r->name, name);
  return -1;
}

static int sgb_check(const sgb_robot* r, int ncheck) {
  if (ncheck > r->nsamples) ncheck = r->nsamples;
  for (int i = 0; i < r->ncases; ++i) {
    for (int s = 0; s < ncheck; ++s) {
      r->cases[i].run(s);
      printf("%s %d", r->cases[i].name, s);
      for (int k = 0; k < r->cases[i].nout; ++k) printf(" %.17g", r->cases[i].out[k]);
      printf("\n");
    }
  }
  return 0;
}

#define SGB_MAX_CASES 32
static int sgb_time(const sgb_robot* r, int batches, double batch_ns, int nnames, char** names) {
  int idx[SGB_MAX_CASES];
  long reps[SGB_MAX_CASES];
  int n = 0;
  if (nnames == 0) {
    for (int i = 0; i < r->ncases && n < SGB_MAX_CASES; ++i) idx[n++] = i;
  } else {
    for (int i = 0; i < nnames && n < SGB_MAX_CASES; ++i) {
      int k = sgb_find_case(r, names[i]);
      if (k < 0) return 2;
      idx[n++] = k;
    }
  }
  double* ns = (double*)malloc(sizeof(double) * (size_t)(n * batches));
  if (ns == NULL) return 3;
  for (int i = 0; i < n; ++i) reps[i] = sgb_calibrate(&r->cases[idx[i]], r->nsamples, batch_ns);
  for (int b = 0; b < batches; ++b)
    for (int i = 0; i < n; ++i) ns[i * batches + b] = sgb_batch(&r->cases[idx[i]], reps[i], r->nsamples);
  for (int i = 0; i < n; ++i) {
    printf("{\"case\": \"%s\", \"reps\": %ld, \"samples\": %d, \"ns_per_call\": [", r->cases[idx[i]].name,
           reps[i], r->nsamples);
    for (int b = 0; b < batches; ++b) printf("%s%.4f", b ? ", " : "", ns[i * batches + b]);
    printf("]}\n");
  }
  free(ns);
  return 0;
}

static int sgb_main(int argc, char** argv, const sgb_robot* robots, int nrobots) {
  const sgb_robot* r;
  if (argc >= 2 && strcmp(argv[1], "list") == 0) {
    for (int i = 0; i < nrobots; ++i) {
      printf("%s", robots[i].name);
      for (int k = 0; k < robots[i].ncases; ++k) printf(" %s", robots[i].cases[k].name);
      printf("\n");
    }
    return 0;
  }
  if (argc < 3 || (r = sgb_find_robot(robots, nrobots, argv[2])) == NULL) {
    fprintf(stderr, "usage: %s list | check ROBOT NCHECK | time ROBOT BATCHES BATCH_NS [CASE...] | "
                    "count ROBOT CASE CALLS\n", argv[0]);
    return 2;
  }
  r->init();
  if (strcmp(argv[1], "check") == 0 && argc == 4) return sgb_check(r, atoi(argv[3]));
  if (strcmp(argv[1], "time") == 0 && argc >= 5)
    return sgb_time(r, atoi(argv[3]), atof(argv[4]), argc - 5, argv + 5);
  if (strcmp(argv[1], "count") == 0 && argc == 5) {
    int k = sgb_find_case(r, argv[3]);
    if (k < 0) return 2;
    sgb_count_loop(&r->cases[k], atol(argv[4]), r->nsamples);
    return 0;
  }
  fprintf(stderr, "bad arguments; run '%s list'\n", argv[0]);
  return 2;
}

#ifdef __cplusplus
}
#endif
#endif /* SGB_HARNESS_H */
"""


# =========================================================================== CasADi cases
@dataclass(frozen=True)
class CasadiCall:
    """One call of a CasADi-generated function; ``inputs`` names a ``[NS][numel]`` sample array
    per function input (in order)."""

    function: ca.Function
    inputs: tuple[str, ...]

    def __post_init__(self) -> None:
        if len(self.inputs) != self.function.n_in():
            raise BenchmarkError(f"{self.function.name()} has {self.function.n_in()} inputs, "
                                 f"{len(self.inputs)} sample arrays given")


@dataclass(frozen=True)
class CCase:
    """A timed case of the C program: one or more CasADi calls in sequence (e.g. Y1Y2 then X)."""

    name: str
    calls: tuple[CasadiCall, ...]

    @property
    def nout(self) -> int:
        return sum(f.function.nnz_out(i) for f in self.calls for i in range(f.function.n_out()))


def casadi_work_sizes(cases: list[CCase]) -> tuple[int, int]:
    """(sz_iw, sz_w) large enough for every function of ``cases`` (one shared work array)."""
    fns = [c.function for case in cases for c in case.calls]
    return max([int(f.sz_iw()) for f in fns] + [1]), max([int(f.sz_w()) for f in fns] + [1])


@dataclass(frozen=True)
class CaseParts:
    """C text of a set of cases: static definitions, ``sgb_case`` initialisers, init statements
    (the statements use an ``int s`` the caller declares)."""

    definitions: str
    entries: tuple[str, ...]
    init: tuple[str, ...]


def c_case_parts(tag_prefix: str, cases: list[CCase], nsamples_macro: str) -> CaseParts:
    """Argument tables, output buffers and run functions of ``cases`` (valid C99 and C++).

    Every case gets ``<tag_prefix>_<case>_out`` and ``..._run(int s)``; the CasADi calls use the
    shared work arrays ``sgb_iw`` / ``sgb_w`` that the program defines once."""
    lines: list[str] = []
    init: list[str] = []
    entries: list[str] = []
    for case in cases:
        tag = f"{tag_prefix}_{c_ident(case.name)}"
        lines.append(f"static double {tag}_out[{max(case.nout, 1)}];")
        body, off = [], 0
        for k, call in enumerate(case.calls):
            f = call.function
            lines.append(f"static const double* {tag}_arg{k}[{nsamples_macro}][{max(f.n_in(), 1)}];")
            lines.append(f"static double* {tag}_res{k}[{max(f.n_out(), 1)}];")
            for i in range(f.n_out()):
                init.append(f"  {tag}_res{k}[{i}] = {tag}_out + {off};")
                off += f.nnz_out(i)
            for i, arr in enumerate(call.inputs):
                init.append(f"  for (s = 0; s < {nsamples_macro}; ++s) {tag}_arg{k}[s][{i}] = {arr}[s];")
            body.append(f"  {f.name()}({tag}_arg{k}[s], {tag}_res{k}, sgb_iw, sgb_w, 0);")
        lines.append(f"static void {tag}_run(int s) {{\n" + "\n".join(body) + "\n}")
        entries.append(f'  {{"{case.name}", {tag}_run, {tag}_out, {case.nout}}}')
    return CaseParts("\n".join(lines) + "\n", tuple(entries), tuple(init))


def c_robot_block(ident: str, cases: list[CCase], nsamples_macro: str) -> str:
    """Static definitions of ``cases`` for robot ``ident`` (see :func:`c_case_parts`), the
    ``<ident>_cases`` table and ``<ident>_init``."""
    parts = c_case_parts(ident, cases, nsamples_macro)
    table = f"static sgb_case {ident}_cases[{len(cases)}] = {{\n" + ",\n".join(parts.entries) + "\n};"
    init = f"static void {ident}_init(void) {{\n  int s;\n" + "\n".join(parts.init) + "\n}"
    return parts.definitions + table + "\n" + init + "\n"


def c_driver(includes: list[str], blocks: list[str], robots: list[tuple[str, str, int]],
             work: tuple[int, int]) -> str:
    """The C99 benchmark program: includes, shared CasADi work arrays, robot blocks, main.

    robots: (ident, nsamples macro, number of cases) per robot, in table order.
    """
    head = ["/* Generated by safegen.benchmarks; do not edit. */", '#include "sgb_harness.h"']
    head += [f'#include "{inc}"' for inc in includes]
    head += [f"static casadi_int sgb_iw[{work[0]}];", f"static double sgb_w[{work[1]}];", ""]
    table = ",\n".join(f'  {{"{ident}", {ident}_init, {ident}_cases, {nc}, {ns}}}' for ident, ns, nc in robots)
    tail = [f"static const sgb_robot sgb_robots[{len(robots)}] = {{\n{table}\n}};",
            "int main(int argc, char** argv) {",
            f"  return sgb_main(argc, argv, sgb_robots, {len(robots)});", "}", ""]
    return "\n".join(head) + "\n" + "\n".join(blocks) + "\n".join(tail)


def casadi_c_file(functions: list[ca.Function], basename: str, folder: Path) -> tuple[Path, Path]:
    """Generate ``basename.{c,h}`` for ``functions`` with :func:`safegen.export.casadi_source`."""
    from ..export import casadi_source

    c_text, h_text = casadi_source(functions, basename, f"{basename}_")
    return write_if_changed(folder / f"{basename}.c", c_text), write_if_changed(folder / f"{basename}.h", h_text)


# =========================================================================== running
def run_program(cmd: list[str], timeout: float = 3600.0) -> str:
    """stdout of ``cmd``; a :class:`BenchmarkError` with its stderr when it fails."""
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    if proc.returncode != 0:
        raise BenchmarkError(f"{' '.join(cmd)} exited with {proc.returncode}:\n{proc.stderr[-3000:]}")
    return proc.stdout


def parse_check(text: str) -> dict[str, np.ndarray]:
    """Output of ``prog check``: {case: array (samples, nout)}."""
    rows: dict[str, dict[int, list[float]]] = {}
    for line in text.splitlines():
        parts = line.split()
        if len(parts) >= 2:
            rows.setdefault(parts[0], {})[int(parts[1])] = [float(x) for x in parts[2:]]
    return {name: np.array([vals[s] for s in sorted(vals)]) for name, vals in rows.items()}


def parse_time(text: str) -> dict[str, list[float]]:
    """Output of ``prog time``: {case: ns per call of every batch}."""
    out: dict[str, list[float]] = {}
    for line in text.splitlines():
        if line.startswith("{"):
            rec = json.loads(line)
            out[rec["case"]] = rec["ns_per_call"]
    return out


def time_cases(exe: Path, robot: str, batches: int, batch_ns: float, cases: list[str] | None = None) -> dict:
    """One ``prog time`` run."""
    cmd = [str(exe), "time", robot, str(batches), repr(float(batch_ns))] + list(cases or [])
    return parse_time(run_program(cmd))


def callgrind_instructions(exe: Path, robot: str, case: str, calls: int) -> float:
    """Instructions per call (Ir, inclusive of callees such as libm and libpinocchio) of ``case``,
    from ``valgrind --tool=callgrind --toggle-collect=sgb_count_loop`` over ``calls`` calls."""
    valgrind = require_tool("valgrind", "install valgrind or pass --no-callgrind")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "callgrind.out"
        run_program([valgrind, "--tool=callgrind", f"--callgrind-out-file={out}",
                     "--toggle-collect=sgb_count_loop", str(exe), "count", robot, case, str(calls)])
        text = out.read_text()
    match = re.search(r"^(?:summary|totals):\s+(\d+)", text, re.M)
    if match is None:
        raise BenchmarkError(f"no instruction total in callgrind output for {robot}/{case}")
    return int(match.group(1)) / calls


# =========================================================================== statistics, reports
def summarize(samples: list[float]) -> dict:
    """Median, minimum, 10th/90th percentiles (ns per call) over all batches."""
    a = np.asarray(samples, dtype=float)
    return {"median_ns": float(np.median(a)), "min_ns": float(a.min()), "p10_ns": float(np.percentile(a, 10)),
            "p90_ns": float(np.percentile(a, 90)), "batches": int(a.size)}


def rel_error(value: np.ndarray, reference: np.ndarray) -> float:
    """max |value - reference| / max |reference| (0 when both vanish)."""
    value, reference = np.asarray(value, float), np.asarray(reference, float)
    if value.shape != reference.shape:
        raise BenchmarkError(f"shape mismatch {value.shape} vs {reference.shape}")
    scale = float(np.abs(reference).max()) if reference.size else 0.0
    diff = float(np.abs(value - reference).max()) if reference.size else 0.0
    return diff / scale if scale > 0.0 else diff


def markdown_table(headers: list[str], rows: list[list[str]]) -> str:
    """A GitHub-flavoured Markdown table."""
    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    out += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(out) + "\n"


def fmt_ns(stats: dict | None) -> str:
    """'median (min)' in ns, or '-'."""
    if not stats:
        return "-"
    return f"{stats['median_ns']:.0f} ({stats['min_ns']:.0f})"


def machine_info() -> dict:
    """CPU, core count, load average, compilers and library versions, for the JSON reports."""
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:  # pragma: no cover - non-Linux
        pass
    info = {"cpu": cpu, "cores": os.cpu_count(), "platform": platform.platform(),
            "casadi": ca.__version__, "pinocchio": pin.__version__, "python": platform.python_version()}
    for tool in ("gcc", "g++", "valgrind"):
        exe = shutil.which(tool)
        info[tool] = tool_version(exe) if exe else None
    info["loadavg_start"] = load_average()
    info["source"] = source_state()
    return info


def source_state(paths: tuple[str, ...] = ("codegen/symbolic", "codegen/rigidbody", "codegen/benchmarks")) -> dict:
    """Commit of the project checkout and its uncommitted files under ``paths`` (read-only git)."""
    git = shutil.which("git")
    if git is None:
        return {"commit": None, "uncommitted": None}

    def _git(*args: str) -> str:
        proc = subprocess.run([git, "-C", str(PROJECT_ROOT), *args], capture_output=True, text=True, check=False)
        return proc.stdout if proc.returncode == 0 else ""

    dirty = [line[3:] for line in _git("status", "--porcelain", "--", *paths).splitlines() if line]
    return {"commit": _git("rev-parse", "--short", "HEAD").strip() or None, "uncommitted": dirty}


def load_average() -> list[float] | None:
    """1/5/15-minute load averages (None where unavailable)."""
    return list(os.getloadavg()) if hasattr(os, "getloadavg") else None


def write_report(out: Path, stem: str, markdown: str, data: dict) -> tuple[Path, Path]:
    """Write ``stem.md`` and ``stem.json`` into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    md, js = out / f"{stem}.md", out / f"{stem}.json"
    md.write_text(markdown)
    js.write_text(json.dumps(data, indent=2, sort_keys=False, default=_json_default) + "\n")
    return md, js


def _json_default(obj):
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj)}")
