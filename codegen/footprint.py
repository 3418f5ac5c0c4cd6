"""Memory footprint of a generated controller (``safegen bench``): RAM, code size and stack, measured.

Everything is read from the compiler's own output for the controller's two translation units
(``<model>_controller.c`` and ``<model>_controller_kernels.c``), compiled in a temporary folder with the
generated Makefile's flags plus ``-fstack-usage``:

* **RAM** -- ``sizeof`` of the parameter struct, the state struct and the work struct inside it, printed
  by a probe program compiled against the generated header (the controller itself has no globals, so
  these structs are all the RAM it uses besides the stack);
* **code** -- ``text`` (code + read-only data, CasADi's sparsity tables included), ``data`` and ``bss``
  of the two objects (``size``, Berkeley format).  ``data + bss = 0`` is the "no globals" rule,
  measured (``tests/test_footprint.py`` checks it for every model);
* **stack** -- the per-function frames of ``-fstack-usage``.  The generated code has no recursion, so
  the sum of all frames bounds the deepest call chain (a safe, loose bound); ``stack_frame_max`` is the
  largest single frame, and ``stack_dynamic`` says whether any frame is *unbounded* (GCC's "dynamic":
  VLA / alloca; never expected).  GCC's "dynamic,bounded" (e.g. stack-passed arguments of CasADi's
  11-argument ``casadi_qr_solve``) is bounded by the value it reports and counts as such.

The figures are for this machine's compiler and ABI at -O2 (a Cortex-M build differs in bytes, not in
what is allocated).
"""
from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

from . import build
from .errors import BuildError

CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-O2"]


def _run(cmd, cwd) -> str:
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"{' '.join(cmd)} failed:\n{proc.stdout}{proc.stderr}")
    return proc.stdout


def parse_stack_usage(text: str) -> list[tuple[str, int, str]]:
    """Rows ``file:line:col:function<TAB>bytes<TAB>qualifier`` of a GCC ``.su`` file -> (function, bytes, kind)."""
    rows = []
    for line in text.splitlines():
        parts = line.split("\t")
        if len(parts) >= 3 and parts[1].strip().isdigit():
            rows.append((parts[0].rsplit(":", 1)[-1], int(parts[1]), parts[2].strip()))
    return rows


def parse_size(text: str) -> dict[str, int]:
    """Totals of ``size`` (Berkeley format: text data bss dec hex filename) over its object rows."""
    tot = {"text": 0, "data": 0, "bss": 0}
    for line in text.splitlines()[1:]:
        f = line.split()
        if len(f) >= 3 and all(x.isdigit() for x in f[:3]):
            tot["text"] += int(f[0])
            tot["data"] += int(f[1])
            tot["bss"] += int(f[2])
    return tot


def controller_footprint(model, root: Path | None = None) -> dict:
    """RAM / code / stack of ``generated/<model>/``'s controller (see the module doc)."""
    src = build.model_dir(model, root)
    name = model.name
    units = [f"{name}_controller.c", f"{name}_controller_kernels.c"]
    missing = [u for u in units + [f"{name}_controller.h"] if not (src / u).exists()]
    if missing:
        raise BuildError(f"{src} lacks {', '.join(missing)}: run `safegen build {name}` first")
    if shutil.which("cc") is None or shutil.which("size") is None:
        raise BuildError("measuring the footprint needs a C compiler (`cc`) and binutils' `size`")
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        objs = []
        for u in units:
            o = t / (Path(u).stem + ".o")
            _run(["cc", *CFLAGS, "-fstack-usage", f"-I{src}", "-c", str(src / u), "-o", str(o)], t)
            objs.append(o)
        sizes = parse_size(_run(["size", *[str(o) for o in objs]], t))
        frames = []
        for o in objs:
            su = o.with_suffix(".su")
            if su.exists():
                frames += parse_stack_usage(su.read_text())
        probe = t / "probe.c"
        probe.write_text(
            f'#include <stdio.h>\n#include "{name}_controller.h"\n'
            f"int main(void)\n{{\n"
            f'    printf("%lu %lu %lu\\n", (unsigned long)sizeof({name}_params_t),\n'
            f"           (unsigned long)sizeof({name}_state_t), (unsigned long)sizeof({name}_work_t));\n"
            f"    return 0;\n}}\n")
        _run(["cc", "-std=c99", f"-I{src}", str(probe), "-o", str(t / "probe")], t)
        p_bytes, s_bytes, w_bytes = (int(x) for x in _run([str(t / "probe")], t).split())
    top = max(frames, key=lambda r: r[1]) if frames else ("", 0, "")
    step = next((b for f, b, _ in frames if f == f"{name}_step"), None)
    return {
        "params_bytes": p_bytes, "state_bytes": s_bytes, "work_bytes_in_state": w_bytes,
        "ram_bytes": p_bytes + s_bytes,
        "code_text_bytes": sizes["text"], "data_bytes": sizes["data"], "bss_bytes": sizes["bss"],
        "stack_step_frame_bytes": step, "stack_frame_max_bytes": top[1], "stack_frame_max_function": top[0],
        "stack_bound_bytes": sum(b for _, b, _ in frames),
        "stack_dynamic": any(k == "dynamic" for _, _, k in frames),
        "note": "cc -O2 on this machine; RAM = params + state (work included); stack bound = sum of all "
                "frames (no recursion)",
    }
