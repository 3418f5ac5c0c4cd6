"""Generated C is embedded-grade and deterministic; generated/ is never stale.

C99 with -Wall -Wextra -Wpedantic -Werror, no heap and no stdio in controller or plant objects, no
mutable globals (no .data/.bss symbols), byte-identical regeneration, committed generated/ current.
"""
import shutil
import subprocess
from pathlib import Path

import pytest

import safegen.models as catalogue
from safegen import build, export

MODELS = catalogue.names()
FORBIDDEN = {"malloc", "calloc", "realloc", "free", "printf", "fprintf", "sprintf", "snprintf", "puts",
             "fopen", "fwrite", "fputs", "putchar", "stdout", "stderr", "exit", "abort"}


@pytest.mark.parametrize("name", MODELS)
def test_generation_is_deterministic(name):
    m = catalogue.load(name)
    a = export.generate(m)
    b = export.generate(m)
    assert a == b
    for fn, text in a.items():
        assert "/work/" not in text and "/tmp/" not in text, f"{fn} contains an absolute path"


@pytest.mark.parametrize("name", MODELS)
def test_committed_generated_is_current(name):
    stale = export.stale_files(catalogue.load(name))
    assert not stale, f"generated/{name} is stale ({stale}); run `safegen build {name}` and commit"


@pytest.fixture(scope="module")
def built():
    """Each model compiled in generated/ by its Makefile (strict flags; incremental, so models built
    by `safegen build` are not compiled again).  generated/ equals a fresh generation (test above)."""
    for name in MODELS:
        build.make(catalogue.load(name), "all")
    return export.GENERATED


def _symbols(obj: Path):
    out = subprocess.run(["nm", "-P", str(obj)], capture_output=True, text=True, check=True).stdout
    rows = [line.split() for line in out.splitlines() if line.strip()]
    return [(r[0], r[1]) for r in rows]


@pytest.mark.parametrize("name", MODELS)
def test_controller_and_plant_objects_are_embedded_grade(built, name):
    objs = sorted((built / name / "build").glob(f"{name}_*.o"))
    assert len(objs) == 5
    for obj in objs:
        syms = _symbols(obj)
        undefined = {s for s, t in syms if t == "U"}
        assert not (undefined & FORBIDDEN), f"{obj.name} references {undefined & FORBIDDEN}"
        allowed_undefined = {"sqrt", "exp", "sin", "cos", "tan", "fabs", "pow", "log", "tanh", "atan2",
                             "memcpy", "memset", "floor", "ceil", "fmin", "fmax", "cosh", "sinh", "asin",
                             "acos", "atan", "log1p", "expm1", "sincos"}  # sincos: gcc fuses sin+cos
        external = {s for s in undefined if not s.startswith(f"{name}_")}  # the model's own kernels are fine
        assert external <= allowed_undefined, f"{obj.name} needs {external - allowed_undefined}"
        mutable = [s for s, t in syms if t in "DdBbCc" and t != "U"]
        assert not mutable, f"{obj.name} has mutable global data {mutable}"


def test_makefile_uses_the_strict_flags():
    for name in MODELS:
        mk = (export.GENERATED / name / "Makefile").read_text()
        assert "CFLAGS ?= -std=c99 -Wall -Wextra -Wpedantic -Werror -O2" in mk


@pytest.mark.parametrize("name", ["blf_cl_2dof"])
def test_strict_c99_compile_of_each_source(tmp_path, name):
    """Every source alone, also without optimisation (other warnings appear at -O0 and -O2)."""
    m = catalogue.load(name)
    export.write(m, tmp_path)
    d = tmp_path / name
    for src in sorted(d.glob("*.c")):
        proc = subprocess.run(["cc", "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-O0", "-c",
                               str(src), "-o", "/dev/null"], capture_output=True, text=True, cwd=d)
        assert proc.returncode == 0, proc.stderr


@pytest.mark.skipif(shutil.which("cmake") is None, reason="cmake not installed")
def test_cmake_builds(tmp_path):
    name = MODELS[0]
    src = export.GENERATED / name
    b = tmp_path / "cmake"
    harness = Path(export.HARNESS).resolve()
    subprocess.run(["cmake", "-S", str(src), "-B", str(b), f"-DSAFEGEN_HARNESS_DIR={harness}"],
                   check=True, capture_output=True)
    proc = subprocess.run(["cmake", "--build", str(b)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert (b / f"{name}_harness").exists()
