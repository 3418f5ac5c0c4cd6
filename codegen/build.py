"""Compile generated models and drive the C harness (the C backend of ``safegen run``); cross-compile
the controller library for an embedded target (``safegen build --target``)."""
from __future__ import annotations

import contextlib
import fcntl
import json
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Mapping

import numpy as np

from . import export, targets
from .errors import BuildError, RunError
from .results import RunResult, atomic_write, columns, read_csv


def model_dir(model, root: Path | None = None) -> Path:
    return Path(root or export.root_for("double", model)) / model.name


@contextlib.contextmanager
def model_lock(model, root: Path | None = None, product: str = "harness"):
    """Hold the lock of one build product of the model (``root/<model>/build/.<product>.lock``, an
    advisory ``flock``) for the block.

    Several processes may build one model at once -- the workers of a local campaign, each a ``safegen
    run``, or parallel test workers -- and two compilers writing one folder would link half-written
    objects.  Whoever comes second waits, then finds the work done.  Not reentrant: hold it around one
    step (the products are "harness" -- sources and ``make`` --, "binding", "fuzz", "pil-<target>")."""
    d = model_dir(model, root) / "build"
    d.mkdir(parents=True, exist_ok=True)
    with open(d / f".{product}.lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def make(model, target: str = "all", root: Path | None = None) -> None:
    """Run the generated Makefile under the model's build lock (compile errors become a BuildError with
    the compiler output)."""
    d = model_dir(model, root)
    if not (d / "Makefile").exists():
        raise BuildError(f"{d} has no Makefile: run `safegen build {model.name}` first")
    if shutil.which("make") is None or shutil.which("cc") is None:
        raise BuildError("`make` and a C compiler (`cc`) are needed to build the harness")
    harness_dir = Path(export.HARNESS).resolve()
    with model_lock(model, root):
        proc = subprocess.run(["make", "-s", target, f"TARGET={targets.HOST}", f"HARNESS_DIR={harness_dir}"],
                              cwd=d, capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"compiling {d} failed:\n{proc.stdout}{proc.stderr}")


def target_build_dir(model, target: targets.Target | str, root: Path | None = None) -> Path:
    """``generated/<model>/build-<target>/``: where a cross build goes (the generated Makefile's
    ``BUILD`` for ``TARGET=<target>``; ignored by git like ``build/``)."""
    t = targets.get(target) if isinstance(target, str) else target
    return model_dir(model, root) / f"build-{t.name}"


def build_for_target(model, target: targets.Target | str, root: Path | None = None,
                     precision: str = "double") -> tuple[Path, dict]:
    """Cross-compile the controller library for ``target`` (a cross profile of :mod:`safegen.targets`).

    Compiles ``<model>_controller.c`` and ``<model>_controller_kernels.c`` with the target's compiler and
    flags (C99, -Wall -Wextra -Wpedantic -Werror -O2, the machine flags) into
    :func:`target_build_dir`, archives ``lib<model>_controller.a`` with the target's ``ar`` and measures
    the objects (:func:`safegen.footprint.measure`).  Returns the library and the footprint dict.  A
    missing cross toolchain is a BuildError naming the packages to install.
    """
    from . import footprint

    t = targets.get(target) if isinstance(target, str) else target
    if not t.cross:
        raise BuildError("build_for_target is for cross targets; the host build is `make` (build.make)")
    targets.require_precision(precision)
    t.require_toolchain()
    root = export.root_for(precision, model) if root is None else root
    out = target_build_dir(model, t, root)
    with model_lock(model, root):
        objs = footprint.compile_controller(model, out, t, root, precision)
        lib = out / f"lib{model.name}_controller.a"
        lib.unlink(missing_ok=True)          # `ar r` would keep members of an older archive
        proc = subprocess.run([t.tool("ar"), "rcs", str(lib), *[str(o) for o in objs]], capture_output=True,
                              text=True)
        if proc.returncode != 0:
            raise BuildError(f"{t.tool('ar')} failed for {lib}:\n{proc.stdout}{proc.stderr}")
        return lib, footprint.measure(model, objs, t, root, precision)


def harness_path(model, root: Path | None = None) -> Path:
    return model_dir(model, root) / "build" / "harness"


def write_params_file(path: Path, model, values: Mapping[str, np.ndarray]) -> None:
    lines = ["# safegen parameters for " + model.name]
    for p in model.param_set:
        vals = np.asarray(values[p.name]).reshape(-1)
        lines.append(p.name + " " + " ".join(("%d" % int(v)) if p.integer else ("%.17g" % v) for v in vals))
    atomic_write(path, "\n".join(lines) + "\n")


def require_current(model, root: Path | None = None, precision: str = "double", generate: bool = False,
                    error: type = RunError) -> Path:
    """``root/<model>/`` (default root: the precision's), checked to be what would be generated now; else
    ``error`` naming the command that regenerates it (compiling or measuring stale sources would report
    on old code).  ``generate``: write the sources instead of refusing where they are a build product, not
    committed -- another precision than double, and every precision of a user model or of an installed
    safegen (only the catalogue's double sources in a checkout are committed, and kept as they are)."""
    root = export.root_for(precision, model) if root is None else Path(root)
    stale = export.stale_files(model, root, precision)
    committed = precision == "double" and export.root_for(precision, model) == export.GENERATED
    if stale and generate and not committed and root == export.root_for(precision, model):
        with model_lock(model, root):
            if export.stale_files(model, root, precision):
                export.write(model, root, precision)
        stale = export.stale_files(model, root, precision)
    if stale:
        option = "" if precision == "double" else f" --precision {precision}"
        raise error(f"{model_dir(model, root)} is missing or out of date ({', '.join(stale[:4])}"
                    f"{' ...' if len(stale) > 4 else ''}): run `safegen build {model.name}{option}`")
    return model_dir(model, root)


def ensure_built(model, root: Path | None = None, precision: str = "double") -> Path:
    """The harness binary, built if missing; refuses stale committed sources (it would run old code) and
    generates the others when they are missing or stale (:func:`require_current`)."""
    root = export.root_for(precision, model) if root is None else Path(root)
    require_current(model, root, precision, generate=True)
    exe = harness_path(model, root)
    make(model, "all", root)
    return exe


def read_harness_result(model, out_dir: Path, backend: str, precision: str = "double", step_time_ns=None,
                        error: type = RunError) -> RunResult:
    """The RunResult of a finished harness run in ``out_dir`` (trajectory.csv, harness_summary.json);
    ``error`` when its columns are not the model's (a harness built from other sources)."""
    summary = json.loads((out_dir / "harness_summary.json").read_text())
    cols, data = read_csv(out_dir / "trajectory.csv")
    if cols != columns(model):
        raise error("harness columns differ from the model's: rebuild with `safegen build`")
    res = RunResult(model.name, backend, cols, data, summary["status"], int(summary["steps"]), summary["monitors"],
                    step_time_ns=step_time_ns)
    res.extra["harness_step_time_ns"] = summary.get("step_time_ns", {})
    res.extra["precision"] = precision
    res.extra["advisory_steps"] = int(summary.get("advisory_steps", 0))
    res.extra["advisory_counts"] = {k: int(v) for k, v in summary.get("advisory_counts", {}).items()}
    res.extra["command_increments"] = summary.get("command_increments", {})
    res.extra["summary"] = summary
    return res


def run_c(model, values: Mapping[str, np.ndarray], out_dir: Path | None = None,
          times_file: Path | None = None, root: Path | None = None, precision: str = "double") -> RunResult:
    """Run the compiled harness on ``values``; returns the parsed RunResult.  ``precision``: the
    controller's real type (the plant and the scenario are simulated in double either way)."""
    exe = ensure_built(model, root, precision)
    tmp = None
    if out_dir is None:
        tmp = tempfile.TemporaryDirectory()
        out_dir = Path(tmp.name)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        pfile = out_dir / "params.txt"
        write_params_file(pfile, model, values)
        cmd = [str(exe), "--params", str(pfile), "--out", str(out_dir)]
        if times_file is not None:
            cmd += ["--times", str(times_file)]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise RunError(f"harness failed ({proc.returncode}): {proc.stderr.strip()}")
        times = np.fromfile(times_file, dtype=np.int64) if times_file is not None else None
        return read_harness_result(model, out_dir, "c", precision, step_time_ns=times)
    finally:
        if tmp is not None:
            tmp.cleanup()
