"""Embedded target profiles (codegen/targets.py) and what is built with them.

Every model's controller library cross-compiles with -Werror for every Cortex-M profile; the Cortex-M7
objects have no mutable globals and call nothing but libm and memcpy/memset; double precision on a
single-precision FPU really is emulated (the EABI helpers are called) exactly when the profile says so;
the generated Makefile (and CMake toolchain file, when cmake is installed) builds the controller library
for a target; ``safegen build/bench --target`` warn, refuse and measure as documented.

The cross compiles run in one module fixture, in parallel on every core, and each model x target pair
is its own test: a model of each family on every profile by default; the other models and the two largest
models' pairs are marked slow (``-m slow``).
"""
import concurrent.futures
import dataclasses
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

import safegen.models as catalogue
from conftest import FAMILIES, require_tool
from safegen import build, export, footprint, targets
from safegen.cli import main
from safegen.precision import LIBM

MODELS = catalogue.names()
CROSS = [t.name for t in targets.CROSS]
ARM_CC = "arm-none-eabi-gcc"
#: what a controller object may call besides its own kernels: C99 libm and the two string.h functions
ALLOWED_EXTERNAL = set(LIBM) | {"memcpy", "memset"}
#: EABI run-time helpers of software double precision (ARM IHI 0043): called iff double is emulated
SOFT_DOUBLE = {"__aeabi_dadd", "__aeabi_dmul"}
SMALL = "blf_cl_2dof"


# ------------------------------------------------------------------ the table
def test_profiles_state_compiler_flags_and_fpu():
    t = {p.name: p for p in targets.TARGETS}
    assert list(t) == ["host", "cortex-m7", "cortex-m4f", "cortex-m33"]
    assert t["host"].cc == "cc" and t["host"].flags == () and not t["host"].cross
    assert t["cortex-m7"].flags == ("-mcpu=cortex-m7", "-mfpu=fpv5-d16", "-mfloat-abi=hard", "-mthumb")
    assert t["cortex-m4f"].flags == ("-mcpu=cortex-m4", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-mthumb")
    assert t["cortex-m33"].flags == ("-mcpu=cortex-m33", "-mfpu=fpv5-sp-d16", "-mfloat-abi=hard", "-mthumb")
    assert [t[n].fpu_precision for n in CROSS] == ["double", "single", "single"]
    for n in CROSS:
        assert t[n].cc == ARM_CC and t[n].tool("nm") == "arm-none-eabi-nm"
        assert t[n].cflags() == ("-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-O2") + t[n].flags
    with pytest.raises(dataclasses.FrozenInstanceError):
        t["cortex-m7"].flags = ()


def test_emulation_and_precision():
    assert [targets.emulates_in_software(n) for n in targets.NAMES] == [False, False, True, True]
    assert targets.emulation_warning("cortex-m7") is None
    assert "emulated in software" in targets.emulation_warning("cortex-m4f", "double")
    no_fpu = dataclasses.replace(targets.get("cortex-m7"), name="no-fpu", fpu_precision=None)
    assert targets.emulates_in_software(no_fpu, "double")
    assert not targets.emulates_in_software("cortex-m4f", "single")     # float on an SP FPU: hardware
    assert targets.emulation_warning("cortex-m33", "single") is None
    assert targets.get("cortex-m7").cflags("single") == targets.get("cortex-m7").cflags("double")
    with pytest.raises(ValueError, match="unknown precision"):
        targets.require_precision("half")
    with pytest.raises(ValueError, match="unknown target 'cortex-m0'.*cortex-m4f"):
        targets.get("cortex-m0")


@pytest.mark.parametrize("target", CROSS)
def test_each_profile_selects_a_hard_float_multilib_with_libm(target):
    require_tool(ARM_CC)
    t = targets.get(target)
    multilib = subprocess.run([t.cc, *t.flags, "-print-multi-directory"], capture_output=True, text=True,
                              check=True).stdout.strip()
    assert multilib.startswith("thumb/") and multilib.endswith("/hard"), multilib
    assert ("+dp/" in multilib) == (t.fpu_precision == "double"), multilib
    libm = subprocess.run([t.cc, *t.flags, "-print-file-name=libm.a"], capture_output=True, text=True,
                          check=True).stdout.strip()
    assert Path(libm).is_file() and f"/{multilib}/" in libm, libm


def test_the_toolchain_packages_are_installed_by_the_project_script():
    text = (Path(__file__).resolve().parent.parent / ".ci" / "install-os-packages").read_text()
    listed = re.search(r"^PACKAGES=\((.*?)^\)", text, re.S | re.M).group(1)
    names = {ln.split("#")[0].strip() for ln in listed.splitlines()} - {""}
    for t in targets.CROSS:
        assert set(t.packages) <= names, t.packages
    assert " ".join(targets.ARM_DEBIAN_PACKAGES) == "gcc-arm-none-eabi libnewlib-arm-none-eabi"


def test_generated_build_files_carry_the_profiles_flags():
    """One source of truth: every model's Makefile and toolchain file have each profile's flags."""
    for name in MODELS:
        d = export.GENERATED / name
        mk = (d / "Makefile").read_text()
        tc = (d / targets.CMAKE_TOOLCHAIN_FILE).read_text()
        for t in targets.CROSS:
            flags = " ".join(t.flags)
            assert f"else ifeq ($(TARGET),{t.name})\nCC := {t.cc}\nAR := {t.tool('ar')}\nTARGET_FLAGS := {flags}\n" in mk
            assert f'(SAFEGEN_TARGET STREQUAL "{t.name}")\n    set(SAFEGEN_TARGET_FLAGS "{flags}")' in tc
        assert f'set(SAFEGEN_TARGET "{targets.CMAKE_DEFAULT}" CACHE' in tc
        assert "if(NOT CMAKE_CROSSCOMPILING)" in (d / "CMakeLists.txt").read_text()


# ------------------------------------------------------- cross compile of all
#: the 6- and 7-DoF arms: their regressor kernels (0.2 and 0.4 MB of C) take about half of the compile
#: time of all models; their cross compiles run with `-m slow`
HEAVY = ("blf_cl_ur5", "blf_cl_panda")


def _pair_params(names, targets_):
    """A model of each family on every profile (the other models, with the same templates, with -m slow)."""
    return [pytest.param(n, t, marks=[pytest.mark.slow] if n in HEAVY or n not in FAMILIES else [], id=f"{n}-{t}")
            for n in names for t in targets_]


#: the software-double helpers that must not appear in a single-precision build (any double operation)
SOFT_DOUBLE_ANY = re.compile(r"^__aeabi_(d|f2d|d2f|i2d|ui2d|l2d|ul2d)")


def _compile(src: Path, obj: Path, target: targets.Target):
    proc = subprocess.run([target.cc, *target.cflags(), "-c", str(src), "-o", str(obj)],
                          capture_output=True, text=True, cwd=src.parent)
    return obj, proc.returncode, proc.stderr


@pytest.fixture(scope="module")
def cross_objects(request, tmp_path_factory):
    """``get(model, target) -> [(object, returncode, stderr), ...]``: both controller units compiled with the
    profile's compiler and flags only.  The (model, target) pairs the selected tests of this module use are
    all submitted at once to a pool of one worker per core, the largest sources first."""
    require_tool(ARM_CC)
    out = tmp_path_factory.mktemp("cross")
    here = Path(__file__).resolve()
    wanted = {(SMALL, t, "double") for t in CROSS}
    for item in request.session.items:
        params = getattr(getattr(item, "callspec", None), "params", {})
        if Path(str(item.path)).resolve() == here and "name" in params:
            wanted.add((params["name"], params.get("target", "cortex-m7"), params.get("precision", "double")))
    single_root = out / "generated-single"
    for name in sorted({n for n, _, p in wanted if p == "single"}):   # the single sources are not committed
        export.write(catalogue.load(name), root=single_root, precision="single")
    jobs = []
    for name, tn, prec in sorted(wanted):
        d = out / prec / tn / name
        d.mkdir(parents=True)
        root = export.GENERATED if prec == "double" else single_root
        for unit in (f"{name}_controller", f"{name}_controller_kernels"):
            src = root / name / f"{unit}.c"
            jobs.append((-src.stat().st_size, name, tn, prec, src, d / f"{unit}.o"))
    pool = concurrent.futures.ThreadPoolExecutor(max_workers=os.cpu_count() or 1)
    futures: dict = {}
    for _, name, tn, prec, src, obj in sorted(jobs, key=lambda j: j[0]):
        futures.setdefault((name, tn, prec), []).append(pool.submit(_compile, src, obj, targets.get(tn)))

    def get(name: str, target: str, precision: str = "double"):
        return [f.result() for f in futures[(name, target, precision)]]
    yield get
    pool.shutdown(wait=True, cancel_futures=True)


def _nm(obj: Path):
    out = subprocess.run(["arm-none-eabi-nm", "-P", str(obj)], capture_output=True, text=True, check=True).stdout
    return [(r[0], r[1]) for r in (line.split() for line in out.splitlines() if line.strip())]


@pytest.mark.parametrize("name,target", _pair_params(MODELS, CROSS))
def test_controller_cross_compiles_with_werror(cross_objects, name, target):
    """Compiles with -Werror; and the EABI double helpers are called iff the profile says double is emulated."""
    built = cross_objects(name, target)
    for obj, rc, err in built:
        assert rc == 0, f"{obj.name} for {target}:\n{err}"
        assert obj.stat().st_size > 0
    undefined = {s for obj, _, _ in built for s, t in _nm(obj) if t == "U"}
    assert bool(undefined & SOFT_DOUBLE) == targets.emulates_in_software(target, "double"), \
        sorted(undefined & SOFT_DOUBLE)


#: single-precision FPUs, where the float build matters; the Cortex-M7 and the host build run with -m slow
#: (besides a model of each family), the code is the same
SINGLE_FPU = [t.name for t in targets.CROSS if t.fpu_precision == "single"]


def _single_params(targets_):
    return [pytest.param(n, t, marks=[pytest.mark.slow] if n in HEAVY or (t not in SINGLE_FPU and n not in FAMILIES)
                         else [], id=f"{n}-{t}") for n in MODELS for t in targets_]


@pytest.mark.parametrize("precision", ["single"])
@pytest.mark.parametrize("name,target", _single_params(CROSS))
def test_single_precision_controller_cross_compiles_without_double_arithmetic(cross_objects, name, target, precision):
    """The float controller compiles with -Werror for every profile and calls no software-double helper of
    the EABI (on the Cortex-M4F/M33 any double operation would be one): every literal, libm call and
    tolerance of the generated controller is in float."""
    built = cross_objects(name, target, precision)
    for obj, rc, err in built:
        assert rc == 0, f"{obj.name} for {target}, single precision:\n{err}"
    undefined = {s for obj, _, _ in built for s, t in _nm(obj) if t == "U"}
    soft = sorted(s for s in undefined if SOFT_DOUBLE_ANY.match(s))
    assert not soft, f"{name} single precision on {target} calls software double: {soft}"
    external = {s for s in undefined if not s.startswith(f"{name}_") and not s.startswith("__aeabi_")}
    assert external <= ALLOWED_EXTERNAL | {f + "f" for f in LIBM}, sorted(external - ALLOWED_EXTERNAL)
    assert not (external & set(LIBM) - {"memcpy", "memset"}), f"double libm calls: {sorted(external & set(LIBM))}"


@pytest.mark.parametrize("precision", ["single"])
@pytest.mark.parametrize("name,target", _single_params(["host"]))
def test_single_precision_controller_compiles_on_the_host(cross_objects, name, target, precision):
    for obj, rc, err in cross_objects(name, target, precision):
        assert rc == 0, f"{obj.name} on the host, single precision:\n{err}"
        assert obj.stat().st_size > 0


@pytest.mark.parametrize("name", [pytest.param(n, marks=[pytest.mark.slow] if n in HEAVY or n not in FAMILIES else [])
                                  for n in MODELS])
def test_cortex_m7_objects_are_embedded_grade(cross_objects, name):
    built = cross_objects(name, "cortex-m7")
    assert all(rc == 0 for _, rc, _ in built)
    objs = [obj for obj, _, _ in built]
    sizes = footprint.parse_size(subprocess.run(["arm-none-eabi-size", *map(str, objs)], capture_output=True,
                                                text=True, check=True).stdout)
    assert sizes["text"] > 0 and sizes["data"] == 0 and sizes["bss"] == 0, sizes
    for obj in objs:
        syms = _nm(obj)
        external = {s for s, t in syms if t == "U" and not s.startswith(f"{name}_")}
        assert external <= ALLOWED_EXTERNAL, f"{obj.name} needs {sorted(external - ALLOWED_EXTERNAL)}"
        mutable = [s for s, t in syms if t in "DdBbCc"]
        assert not mutable, f"{obj.name} has mutable global data {mutable}"


# ------------------------------------------------------ Makefile and CMake
def _copy_model(name: str, dest: Path) -> Path:
    d = dest / name
    shutil.copytree(export.GENERATED / name, d, ignore=shutil.ignore_patterns("build", "build-*"))
    return d


def test_generated_makefile_builds_the_controller_for_cortex_m4f(tmp_path):
    require_tool(ARM_CC)
    d = _copy_model(SMALL, tmp_path)
    proc = subprocess.run(["make", "-C", str(d), "TARGET=cortex-m4f", "controller"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "-mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard -mthumb" in proc.stdout
    lib = d / "build-cortex-m4f" / f"lib{SMALL}_controller.a"
    members = subprocess.run(["arm-none-eabi-ar", "t", str(lib)], capture_output=True, text=True, check=True)
    assert members.stdout.split() == [f"{SMALL}_controller.o", f"{SMALL}_controller_kernels.o"]
    attrs = subprocess.run(["arm-none-eabi-readelf", "-A", str(d / "build-cortex-m4f" / f"{SMALL}_controller.o")],
                           capture_output=True, text=True, check=True).stdout
    assert 'Tag_CPU_name: "7E-M"' in attrs and "Tag_ABI_VFP_args: VFP registers" in attrs
    # `all` for a cross target is the controller library only; the kernel .so are refused with a reason
    proc = subprocess.run(["make", "-C", str(d), "TARGET=cortex-m4f", "all"], capture_output=True, text=True)
    assert proc.returncode == 0 and not (d / "build-cortex-m4f" / "harness").exists()
    assert sorted(p.name for p in (d / "build-cortex-m4f").glob("*.a")) == [lib.name]
    proc = subprocess.run(["make", "-C", str(d), "TARGET=cortex-m4f", "kernels"], capture_output=True, text=True)
    assert proc.returncode != 0 and "TARGET=host" in proc.stderr
    proc = subprocess.run(["make", "-C", str(d), "TARGET=cortex-m9", "controller"], capture_output=True, text=True)
    assert proc.returncode != 0 and "unknown TARGET=cortex-m9" in proc.stderr
    assert not (d / "build").exists()                          # the host build folder is untouched


@pytest.mark.skipif(shutil.which("cmake") is None, reason="cmake not installed")
@pytest.mark.parametrize("target", ["cortex-m4f", "cortex-m7"])
def test_cmake_toolchain_builds_only_the_controller(tmp_path, target):
    require_tool(ARM_CC)
    src = export.GENERATED / SMALL
    b = tmp_path / "b"
    proc = subprocess.run(["cmake", "-S", str(src), "-B", str(b), f"-DCMAKE_TOOLCHAIN_FILE={targets.CMAKE_TOOLCHAIN_FILE}",
                           f"-DSAFEGEN_TARGET={target}"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    proc = subprocess.run(["cmake", "--build", str(b), "--", "VERBOSE=1"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert " ".join(targets.get(target).flags) in proc.stdout
    built = sorted(p.name for p in b.iterdir() if p.suffix == ".a" or p.name.endswith("_harness"))
    assert built == [f"lib{SMALL}_controller.a"]
    proc = subprocess.run(["cmake", "-S", str(src), "-B", str(tmp_path / "bad"),
                           f"-DCMAKE_TOOLCHAIN_FILE={targets.CMAKE_TOOLCHAIN_FILE}", "-DSAFEGEN_TARGET=cortex-m9"],
                          capture_output=True, text=True)
    assert proc.returncode != 0 and "unknown SAFEGEN_TARGET" in proc.stderr


# ------------------------------------------------------------------ the CLI
def test_build_target_warns_for_double_on_a_single_precision_fpu(capsys):
    require_tool(ARM_CC)
    lib = build.target_build_dir(catalogue.load(SMALL), "cortex-m4f") / f"lib{SMALL}_controller.a"
    lib.unlink(missing_ok=True)
    assert main(["build", SMALL, "--target", "cortex-m4f"]) == 0
    out, err = capsys.readouterr()
    assert "warning: cortex-m4f has a single-precision FPU: double-precision arithmetic is emulated in software" in err
    assert f"built generated/{SMALL}/build-cortex-m4f/lib{SMALL}_controller.a for cortex-m4f, double" in out
    assert re.search(r"flash \d+ B .*RAM \d+ B", out) and "stack bound" in out
    assert lib.exists()
    assert main(["build", SMALL, "--target", "cortex-m7"]) == 0
    assert "warning" not in capsys.readouterr().err


def test_build_target_refusals(capsys, monkeypatch, tmp_path):
    assert main(["build", SMALL, "--target", "cortex-m7", "--no-compile"]) == 2
    assert "--target compiles the controller library for the target, --no-compile compiles nothing" in \
        capsys.readouterr().err
    assert main(["build", SMALL, "--target", "cortex-m7", "--check"]) == 2
    assert "--check" in capsys.readouterr().err
    monkeypatch.setenv("PATH", str(tmp_path))                 # no cross compiler on PATH
    assert main(["build", SMALL, "--target", "cortex-m33"]) == 2
    err = capsys.readouterr().err
    assert "gcc-arm-none-eabi libnewlib-arm-none-eabi" in err and "bash .ci/install-os-packages" in err
    assert "arm-none-eabi-gcc" in err


def test_bench_target_reports_the_target_footprint(capsys, cross_objects):
    assert main(["bench", SMALL, "--target", "cortex-m7"]) == 0
    b = json.loads(capsys.readouterr().out)
    fp = b["memory"]
    assert b["target"] == fp["target"] == "cortex-m7" and b["precision"] == "double"
    assert "c_step_us" not in b                                # no timing for a target that cannot run here
    # flash equals text + data of the plain build (without the analysis flags), and holds every function
    objs = [obj for obj, _, _ in cross_objects(SMALL, "cortex-m7")]
    plain = footprint.parse_size(subprocess.run(["arm-none-eabi-size", *map(str, objs)], capture_output=True,
                                                text=True, check=True).stdout)
    assert fp["flash_bytes"] == plain["text"] + plain["data"] > 0
    nm = subprocess.run(["arm-none-eabi-nm", "-P", "-t", "d", "--print-size", *map(str, objs)], capture_output=True,
                        text=True, check=True).stdout
    functions = sum(int(r[3]) for r in (line.split() for line in nm.splitlines()) if len(r) == 4 and r[1] in "Tt")
    assert 0 < functions <= fp["code_bytes"] and fp["rodata_bytes"] > 0
    assert fp["data_bytes"] == fp["bss_bytes"] == 0
    assert fp["ram_bytes"] == fp["params_bytes"] + fp["state_bytes"]
    assert 0 < fp["work_bytes_in_state"] < fp["state_bytes"]
    assert fp["stack_frame_max_bytes"] <= fp["stack_bound_bytes"] <= fp["stack_frames_sum_bytes"]
    assert fp["stack_bound_bytes"] == fp["stack_step_bytes"]   # the step is the deepest entry point
    assert fp["stack_worst_chain"][0] == f"{SMALL}_step"
    assert set(fp["stack_library_calls"]) <= ALLOWED_EXTERNAL and "sqrt" in fp["stack_library_calls"]
    assert max(fp["stack_library_calls"].values()) <= fp["stack_bound_bytes"]
    # a 32-bit target: the state (pointers and casadi work pointers inside) differs from the host's
    host = footprint.controller_footprint(catalogue.load(SMALL))
    assert host["params_bytes"] == fp["params_bytes"]          # doubles and ints only: same layout
    assert fp["state_bytes"] != host["state_bytes"]


# --------------------------------------------------------- the measurements
def test_compile_time_sizeof_equals_the_runtime_sizeof(tmp_path):
    """The probe-array method (nm --print-size) against a host program that prints sizeof."""
    m = catalogue.load(SMALL)
    sizes = footprint.struct_sizes(m, targets.get("host"))
    probe = tmp_path / "p.c"
    probe.write_text(f'#include <stdio.h>\n#include "{SMALL}_controller.h"\nint main(void)\n{{\n'
                     f'    printf("%lu %lu %lu\\n", (unsigned long)sizeof({SMALL}_params_t), '
                     f'(unsigned long)sizeof({SMALL}_state_t), (unsigned long)sizeof({SMALL}_work_t));\n'
                     "    return 0;\n}\n")
    subprocess.run(["cc", "-std=c99", f"-I{export.GENERATED / SMALL}", str(probe), "-o", str(tmp_path / "p")],
                   check=True)
    printed = [int(x) for x in subprocess.run([str(tmp_path / "p")], capture_output=True, text=True,
                                              check=True).stdout.split()]
    assert printed == [sizes["params"], sizes["state"], sizes["work"]]


def _graph(frames, edges, external=()):
    nodes = {f: (b, "static") for f, b in frames.items()}
    nodes.update({e: None for e in external})
    return nodes, edges


def test_stack_analysis_worst_chain_and_library_depths():
    nodes, edges = _graph({"step": 100, "a": 40, "b": 60, "leaf": 30, "init": 10},
                          [("step", "a"), ("step", "b"), ("a", "leaf"), ("b", "leaf"), ("a", "sqrt"),
                           ("leaf", "memcpy"), ("init", "memset")], external=("sqrt", "memcpy", "memset"))
    sa = footprint.stack_analysis(nodes, edges)
    assert sa["bound"] == 190 and sa["chain"] == ["step", "b", "leaf"]
    assert sa["depth"] == {"step": 190, "a": 70, "b": 90, "leaf": 30, "init": 10}
    # memcpy is entered with step + b + leaf = 190 B in use; sqrt from a under step: 140 B
    assert sa["library_calls"] == {"memcpy": 190, "memset": 10, "sqrt": 140}
    assert sa["unbounded"] == []


def test_stack_analysis_is_none_when_unbounded():
    nodes, edges = _graph({"f": 8, "g": 8}, [("f", "g"), ("g", "f")])
    sa = footprint.stack_analysis(nodes, edges)
    assert sa["bound"] is None and "recursion" in sa["unbounded"][0]
    nodes, edges = _graph({"f": 8}, [("f", footprint.INDIRECT_CALL)], external=(footprint.INDIRECT_CALL,))
    assert footprint.stack_analysis(nodes, edges)["bound"] is None
    sa = footprint.stack_analysis({"f": (8, "dynamic")}, [])
    assert sa["bound"] is None and "dynamic" in sa["unbounded"][0]
    assert footprint.stack_analysis({"f": (144, "dynamic,bounded")}, [])["bound"] == 144


def test_parse_callgraph_of_gcc_output():
    ci = ('graph: { title: "a.c"\n'
          'node: { title: "a.c:helper.constprop.0" label: "helper.constprop\\na.c:3:13\\n24 bytes (static)" }\n'
          'node: { title: "sqrt" label: "sqrt\\n/usr/include/math.h:1:1" shape : ellipse }\n'
          'edge: { sourcename: "a.c:helper.constprop.0" targetname: "sqrt" label: "a.c:4:5" }\n'
          'node: { title: "m_step" label: "m_step\\na.c:9:5\\n208 bytes (dynamic,bounded)" }\n'
          'edge: { sourcename: "m_step" targetname: "a.c:helper.constprop.0" label: "a.c:10:5" }\n}\n')
    nodes, edges = footprint.parse_callgraph(ci)
    assert nodes == {"a.c:helper.constprop.0": (24, "static"), "sqrt": None, "m_step": (208, "dynamic,bounded")}
    assert edges == [("a.c:helper.constprop.0", "sqrt"), ("m_step", "a.c:helper.constprop.0")]
    sa = footprint.stack_analysis(nodes, edges)
    assert sa["bound"] == 232 and sa["chain"] == ["m_step", "helper.constprop.0"]
    assert sa["library_calls"] == {"sqrt": 232}
