"""Shared plumbing of the step-contract tests: a small C driver compiled against a model's generated
controller (strict flags), run, its "label int int ..." lines parsed."""
import subprocess
from pathlib import Path

import numpy as np

from safegen import build, export


def c_assign(p, v) -> str:
    """C statements setting parameter ``p`` of the params struct ``P`` to value ``v``."""
    arr = np.asarray(v).reshape(-1)
    if p.size == 1:
        return f"    P.{p.name} = {int(arr[0]) if p.integer else repr(float(arr[0]))};"
    return "\n".join(f"    P.{p.name}[{i}] = {int(x) if p.integer else repr(float(x))};" for i, x in enumerate(arr))


def controller_assignments(model, values) -> str:
    return "\n".join(c_assign(p, values[p.name]) for p in model.controller_params)


def compile_driver(model, source: str, workdir: Path, controller_only: bool = False) -> Path:
    """Generate and compile ``model`` into ``workdir`` and compile ``source`` against its controller
    objects with the strict flags; returns the executable.  ``controller_only`` builds just the two
    controller objects (not the plant and the harness)."""
    workdir = Path(workdir)
    export.write(model, workdir)
    if controller_only:
        for suffix in ("", "_kernels"):
            build.make(model, f"build/{model.name}_controller{suffix}.o", workdir)
    else:
        build.make(model, "all", workdir)
    gen = workdir / model.name
    (workdir / "drv.c").write_text(source)
    exe = workdir / "drv"
    subprocess.run(["cc", "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", f"-I{gen}", str(workdir / "drv.c"),
                    str(gen / "build" / f"{model.name}_controller.o"),
                    str(gen / "build" / f"{model.name}_controller_kernels.o"), "-lm", "-o", str(exe)], check=True)
    return exe


def run_driver(model, source: str, workdir: Path) -> dict[str, list[int]]:
    """:func:`compile_driver`, run it (must exit 0) and return {label: [ints]} from its output lines."""
    exe = compile_driver(model, source, workdir)
    proc = subprocess.run([str(exe)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return {line.split()[0]: [int(x) for x in line.split()[1:] if x.lstrip("-").isdigit()]
            for line in proc.stdout.splitlines()}
