"""clang -std=c99 -Weverything -Werror on the template-written C of every model.

Translation units: ``<model>_controller.c``, ``<model>_plant.c`` and a probe that includes only
``sg_harness_config.h`` (and so checks that the binding header is self-contained) and references each of
its static functions and tables.  The flags are ``-Weverything -Werror`` minus the exceptions of
``docs/c-warnings.md``: rows with status ``exception`` are disabled (``-Wno-X``); rows with status ``open``
(warnings in templates that are not cleaned yet) stay warnings (``-Wno-error=X``) and must come only from
files of that row's scope.  A warning in any other scope, or a new kind of warning, fails the test.
"""
import re
import subprocess
from pathlib import Path

import pytest

import safegen.models as catalogue
from conftest import require_tool
from safegen import export

MODELS = catalogue.names()
DOC = Path(__file__).resolve().parent.parent / "docs" / "c-warnings.md"
BASE_FLAGS = ["-std=c99", "-Weverything", "-Werror", "-O2", "-c", "-o", "/dev/null"]
_ROW = re.compile(r"^\|\s*`(-W[\w-]+)`\s*\|\s*(exception|open)\s*\|\s*([\w ]+?)\s*\|")
_DIAG = re.compile(r"^(?P<file>[^:\s]+):\d+:\d+: (?P<kind>warning|error): .*\[(?P<flag>-W[\w-]+)[,\]]", re.M)


def documented() -> tuple[list[str], dict[str, set[str]]]:
    """(flags disabled everywhere, {flag: scopes where it may still warn}) from docs/c-warnings.md."""
    disabled, open_rows = [], {}
    for line in DOC.read_text().splitlines():
        m = _ROW.match(line)
        if m is None:
            continue
        flag, status, scope = m.groups()
        if status == "exception":
            assert scope == "all", f"{flag}: an exception applies to all scopes"
            disabled.append(flag)
        else:
            open_rows.setdefault(flag, set()).add(scope)
    return disabled, open_rows


def scope_of(file: str, model: str) -> str:
    name = Path(file).name
    if name in (f"{model}_controller.c", f"{model}_controller.h"):
        return "controller"
    if name in (f"{model}_plant.c", f"{model}_plant.h"):
        return "plant"
    if name == "sg_harness_config.h":
        return "harness binding"
    if name.endswith(("_kernels.h", "_kernels.c")):
        return "kernels"
    return "probe"


def probe_source(model: str) -> str:
    """A translation unit that includes only sg_harness_config.h and uses each of its statics."""
    cfg = (export.GENERATED / model / "sg_harness_config.h").read_text()
    names = re.findall(r"^static [^(\[=]*?\b(sg_\w+)\s*[(\[]", cfg, re.M)
    assert "sg_ctrl_step" in names and "sg_param_table" in names
    body = "".join(f"    (void){n};\n" for n in names)
    return f'#include "sg_harness_config.h"\n\nint main(void);\n\nint main(void)\n{{\n{body}    return 0;\n}}\n'


def compile_and_check(clang: str, src: Path, model: str, cwd: Path):
    disabled, open_rows = documented()
    flags = BASE_FLAGS + [f"-Wno-{f[2:]}" for f in disabled] + [f"-Wno-error={f[2:]}" for f in sorted(open_rows)]
    proc = subprocess.run([clang, *flags, "-I", str(cwd), str(src)], capture_output=True, text=True, cwd=cwd)
    assert proc.returncode == 0, f"{src.name}: clang {' '.join(flags)}\n{proc.stderr}"
    bad = []
    for m in _DIAG.finditer(proc.stderr):
        scope = scope_of(m["file"], model)
        if scope not in open_rows.get(m["flag"], set()):
            bad.append(f"{m['file']}: {m['flag']} (scope {scope})")
    assert not bad, f"{src.name}: warnings outside the open rows of docs/c-warnings.md:\n" + "\n".join(bad) + \
        "\n" + proc.stderr


@pytest.fixture(scope="module")
def clang():
    return require_tool("clang")


def test_the_exception_list_is_documented():
    disabled, open_rows = documented()
    assert "-Wpadded" in disabled  # the table is read (a format change would silently drop every row)
    for flag, scopes in open_rows.items():
        assert scopes <= {"controller"}, f"{flag}: open rows are for templates not cleaned yet (controller)"


@pytest.mark.parametrize("name", MODELS)
def test_template_written_c_is_clean_under_weverything(clang, name, tmp_path):
    d = export.GENERATED / name
    for src in (d / f"{name}_controller.c", d / f"{name}_plant.c"):
        compile_and_check(clang, src, name, d)
    probe = tmp_path / "sg_harness_config_probe.c"
    probe.write_text(probe_source(name))
    compile_and_check(clang, probe, name, d)
