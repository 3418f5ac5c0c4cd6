"""Memory footprint of a generated controller (``safegen bench``): flash, RAM and stack, measured.

Everything is read from the compiler's own output for the controller's two translation units
(``<model>_controller.c`` and ``<model>_controller_kernels.c``), compiled for a target profile
(:mod:`safegen.targets`: the host's ``cc``, or ``arm-none-eabi-gcc`` with a Cortex-M's flags) with the
generated Makefile's flags plus ``-fstack-usage -fcallgraph-info=su``:

* **RAM** -- ``sizeof`` of the parameter struct, the state struct and the work struct inside it *on the
  target*.  A cross-compiled program cannot be run here, so the sizes are taken at compile time: a probe
  translation unit defines one array per struct, ``char sg_sizeof_params[sizeof(<model>_params_t)];``
  (likewise state and work), compiled with the target's compiler and flags, and the target's ``nm
  --print-size`` reports each array's size, which is the struct's ``sizeof`` under the target's ABI
  (alignment and padding included).  The controller itself has no globals, so params + state (+ data +
  bss, which are 0) are all the RAM it uses besides the stack;
* **flash** -- ``text`` (code + read-only data, CasADi's sparsity tables included), ``data`` and ``bss``
  of the two objects (``size``, Berkeley format; ``size -A`` for the ``.rodata`` share of ``text``).
  Flash = text + data (initial values of ``data`` are stored in flash).  ``data + bss = 0`` is the
  "no globals" rule, measured (``tests/test_footprint.py`` checks it for every model);
* **stack** -- the frames GCC reports and the call graph it writes (``-fcallgraph-info=su``, GCC >= 10:
  one VCG graph per unit, ``.ci``, nodes with each function's frame, edges for every call, libcalls the
  back end inserts such as ``__aeabi_dmul`` included).  The graphs of both units are joined by symbol
  name, and the **stack bound** is the largest sum of frames along a call chain of the generated code
  (:func:`stack_analysis`; the code has no recursion and no calls through pointers -- either one, or a
  frame GCC calls unbounded ("dynamic": VLA / alloca), makes the bound ``None``, never an
  underestimate).  GCC's "dynamic,bounded" (e.g. stack-passed arguments of CasADi's 11-argument
  ``casadi_qr_solve``) is bounded by the value it reports and counts as such.

  Functions without a body in the two units (libm, ``memcpy``/``memset``, the EABI floating-point
  helpers on a single-precision FPU) have no frame in the graph.  Their own stack is *not* in the bound;
  it is accounted for conservatively by listing, in ``stack_library_calls``, each such function with the
  stack the generated code has in use at its deepest call (the caller's whole frame included).  The stack
  of the whole program is at most ``max(stack_bound, max over f of stack_library_calls[f] + stack(f))``,
  where ``stack(f)`` is the C library's own figure for ``f``.

  ``stack_frames_sum_bytes`` is the sum of all frames, an older and looser bound (every function at once);
  it is the bound when the compiler has no ``-fcallgraph-info``.

For the host the figures are this machine's compiler and ABI at -O2.
"""
from __future__ import annotations

import functools
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

from . import build, export, targets
from .errors import BuildError

#: the flags of the Makefile's host build (kept for callers; targets.COMMON_CFLAGS is the source)
CFLAGS = list(targets.COMMON_CFLAGS)
#: added to the build flags for the measurement (they change no code, only write the .su / .ci files)
ANALYSIS_FLAGS = ["-fstack-usage", "-fcallgraph-info=su"]
#: GCC's name of the node that stands for a call through a function pointer in a .ci graph
INDIRECT_CALL = "__indirect_call"
#: prefix of the probe arrays whose sizes are the structs' sizes (see the module doc)
SIZEOF_PREFIX = "sg_sizeof_"


def _run(cmd, cwd) -> str:
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"{' '.join(str(c) for c in cmd)} failed:\n{proc.stdout}{proc.stderr}")
    return proc.stdout


# ------------------------------------------------------------------ parsers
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


def parse_sections(text: str) -> dict[str, int]:
    """Section sizes summed over the objects of ``size -A`` (SysV format: ``name size addr`` rows)."""
    tot: dict[str, int] = {}
    for line in text.splitlines():
        f = line.split()
        if len(f) == 3 and f[0].startswith(".") and f[1].isdigit():
            tot[f[0]] = tot.get(f[0], 0) + int(f[1])
    return tot


def parse_nm_sizes(text: str, prefix: str = SIZEOF_PREFIX) -> dict[str, int]:
    """{name without ``prefix``: size} of the symbols ``prefix*`` in ``nm -P -t d --print-size`` output."""
    out = {}
    for line in text.splitlines():
        f = line.split()
        if len(f) == 4 and f[0].startswith(prefix) and f[3].isdigit():
            out[f[0][len(prefix):]] = int(f[3])
    return out


_NODE = re.compile(r'^node:\s*\{\s*title:\s*"([^"]*)"\s*label:\s*"([^"]*)"', re.M)
_EDGE = re.compile(r'^edge:\s*\{\s*sourcename:\s*"([^"]*)"\s*targetname:\s*"([^"]*)"', re.M)
_FRAME = re.compile(r"\\n(\d+) bytes \(([^)]*)\)")


def parse_callgraph(text: str) -> tuple[dict[str, tuple[int, str] | None], list[tuple[str, str]]]:
    """Nodes and edges of a GCC ``-fcallgraph-info=su`` graph (``.ci``, VCG text).

    Nodes: {title: (frame bytes, qualifier)} for a function compiled in the unit, {title: None} for a
    callee without a body there (its label has no "N bytes (...)").  Titles are the symbol name, prefixed
    with the source file (``file.c:name``) for a function with internal linkage.  Edges: (caller, callee).
    """
    nodes: dict[str, tuple[int, str] | None] = {}
    for title, label in _NODE.findall(text):
        m = _FRAME.search(label)
        frame = (int(m.group(1)), m.group(2)) if m else None
        if frame is not None or title not in nodes:
            nodes[title] = frame
    return nodes, _EDGE.findall(text)


def _short(title: str) -> str:
    """A node title without the ``file:`` of functions with internal linkage."""
    return title.rsplit(":", 1)[-1]


def stack_analysis(nodes: dict[str, tuple[int, str] | None], edges: list[tuple[str, str]]) -> dict:
    """Worst call chain of a joined call graph (see the module doc).

    Returns ``bound`` (largest frame sum along a chain, None when unbounded), ``chain`` (its functions,
    outermost first), ``depth`` ({function: worst stack of a chain starting at it}), ``library_calls``
    ({callee without body: the stack in use at its deepest call}) and ``unbounded`` (why the bound is
    None: a recursion, a call through a pointer, a frame GCC calls dynamic; empty otherwise).
    """
    callees: dict[str, list[str]] = {}
    for src, dst in edges:
        callees.setdefault(src, [])
        if dst not in callees[src]:
            callees[src].append(dst)
    defined = {t: f for t, f in nodes.items() if f is not None}
    unbounded = sorted(f"{_short(t)}: frame of unbounded size (dynamic)" for t, (b, k) in defined.items()
                       if k == "dynamic")
    unbounded += sorted({f"{_short(s)}: call through a function pointer" for s, d in edges if d == INDIRECT_CALL})
    # topological order of the defined functions (callees first); a back edge is a recursion
    order, state = [], {}
    for root in sorted(defined):
        if root in state:
            continue
        state[root] = 1
        stack = [(root, iter(callees.get(root, ())))]
        while stack:
            fn, it = stack[-1]
            nxt = next((c for c in it if c in defined), None)
            if nxt is None:
                stack.pop()
                state[fn] = 2
                order.append(fn)
            elif state.get(nxt) == 1:
                unbounded.append(f"{_short(fn)}: recursion through {_short(nxt)}")
            elif nxt not in state:
                state[nxt] = 1
                stack.append((nxt, iter(callees.get(nxt, ()))))
    if any("recursion" in u for u in unbounded):
        return {"bound": None, "chain": [], "depth": {}, "library_calls": {}, "unbounded": unbounded}
    depth, best = {}, {}
    for fn in order:                                   # callees are done before their callers
        below = [(depth[c], c) for c in callees.get(fn, ()) if c in defined]
        d, c = max(below, default=(0, None))
        depth[fn], best[fn] = defined[fn][0] + d, c
    # stack in use when a function is entered: the worst over its callers (callers first = reversed order)
    enter = {fn: 0 for fn in defined}
    library: dict[str, int] = {}
    for fn in reversed(order):
        here = enter[fn] + defined[fn][0]
        for c in callees.get(fn, ()):
            if c in defined:
                enter[c] = max(enter[c], here)
            elif c != INDIRECT_CALL:
                library[_short(c)] = max(library.get(_short(c), 0), here)
    top = max(order, key=lambda f: (depth[f], f), default=None)
    chain = []
    while top is not None:
        chain.append(_short(top))
        top = best[top]
    bound = max(depth.values(), default=0)
    return {"bound": None if unbounded else bound, "chain": chain,
            "depth": {_short(f): d for f, d in depth.items()}, "library_calls": dict(sorted(library.items())),
            "unbounded": unbounded}


# ---------------------------------------------------------------- compiling
@functools.lru_cache(maxsize=None)
def supports_callgraph_info(cc: str) -> bool:
    """Whether ``cc`` accepts ``-fcallgraph-info=su`` (GCC >= 10; clang does not)."""
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "probe.c"
        src.write_text("int sg_probe(void);\nint sg_probe(void) { return 0; }\n")
        proc = subprocess.run([cc, "-fcallgraph-info=su", "-c", str(src), "-o", str(Path(tmp) / "probe.o")],
                              capture_output=True, text=True, cwd=tmp)
        return proc.returncode == 0 and (Path(tmp) / "probe.ci").exists()


def controller_units(model, root: Path | None = None) -> tuple[Path, list[Path]]:
    """The model's folder and its controller's two translation units (a BuildError if any file is missing)."""
    src = build.model_dir(model, root)
    name = model.name
    units = [src / f"{name}_controller.c", src / f"{name}_controller_kernels.c"]
    missing = [p.name for p in units + [src / f"{name}_controller.h"] if not p.exists()]
    if missing:
        raise BuildError(f"{src} lacks {', '.join(missing)}: run `safegen build {name}` first")
    return src, units


def compile_controller(model, out_dir: Path, target: targets.Target | str = targets.HOST,
                       root: Path | None = None, precision: str = "double") -> list[Path]:
    """Compile the controller's two units for ``target`` into ``out_dir`` (objects, ``.su`` and, where the
    compiler has it, ``.ci`` files beside them); returns the objects."""
    t = targets.get(target) if isinstance(target, str) else target
    flags = list(t.cflags(precision))
    t.require_toolchain()
    src, units = controller_units(model, export.root_for(precision, model) if root is None else root)
    analysis = ANALYSIS_FLAGS if supports_callgraph_info(t.cc) else ANALYSIS_FLAGS[:1]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    objs = []
    for u in units:
        o = out_dir / (u.stem + ".o")
        _run([t.cc, *flags, *analysis, f"-I{src}", "-c", str(u), "-o", str(o)], out_dir)
        objs.append(o)
    return objs


def struct_sizes(model, target: targets.Target, root: Path | None = None, precision: str = "double") -> dict:
    """{"params", "state", "work"}: ``sizeof`` of the model's structs on ``target`` (probe object + nm)."""
    src, _ = controller_units(model, export.root_for(precision, model) if root is None else root)
    name = model.name
    structs = {"params": f"{name}_params_t", "state": f"{name}_state_t", "work": f"{name}_work_t"}
    with tempfile.TemporaryDirectory() as tmp:
        probe = Path(tmp) / "sg_sizeof_probe.c"
        probe.write_text(
            f'/* one array per struct: nm --print-size reports sizeof on the target */\n'
            f'#include "{name}_controller.h"\n' +
            "".join(f"char {SIZEOF_PREFIX}{k}[sizeof({v})];\n" for k, v in structs.items()))
        obj = probe.with_suffix(".o")
        _run([target.cc, *target.cflags(precision), "-fno-common", f"-I{src}", "-c", str(probe), "-o", str(obj)], tmp)
        sizes = parse_nm_sizes(_run([target.tool("nm"), "-P", "-t", "d", "--print-size", str(obj)], tmp))
    if set(sizes) != set(structs):
        raise BuildError(f"{target.tool('nm')} did not report the sizes of {', '.join(sorted(set(structs) - set(sizes)))}")
    return sizes


def _compiler_version(cc: str) -> str:
    proc = subprocess.run([cc, "--version"], capture_output=True, text=True)
    return proc.stdout.splitlines()[0].strip() if proc.returncode == 0 and proc.stdout else cc


def measure(model, objs: list[Path], target: targets.Target | str = targets.HOST, root: Path | None = None,
            precision: str = "double") -> dict:
    """The footprint dict of objects compiled by :func:`compile_controller` (see the module doc)."""
    t = targets.get(target) if isinstance(target, str) else target
    name = model.name
    cwd = objs[0].parent
    sizes = parse_size(_run([t.tool("size"), *[str(o) for o in objs]], cwd))
    sections = parse_sections(_run([t.tool("size"), "-A", *[str(o) for o in objs]], cwd))
    rodata = sum(v for k, v in sections.items() if k.startswith(".rodata"))
    frames, nodes, edges = [], {}, []
    for o in objs:
        su = o.with_suffix(".su")
        if su.exists():
            frames += parse_stack_usage(su.read_text())
        ci = o.with_suffix(".ci")
        if ci.exists():
            n, e = parse_callgraph(ci.read_text())
            for k, v in n.items():
                if v is not None or k not in nodes:
                    nodes[k] = v
            edges += e
    st = struct_sizes(model, t, root, precision)
    top = max(frames, key=lambda r: r[1]) if frames else ("", 0, "")
    frame_sum = sum(b for _, b, _ in frames)
    dynamic = any(k == "dynamic" for _, _, k in frames)
    if nodes:
        sa = stack_analysis(nodes, edges)
        method = "call graph (-fcallgraph-info=su): worst chain of frames of the generated code"
    else:
        sa = {"bound": None if dynamic else frame_sum, "chain": [], "depth": {}, "library_calls": {},
              "unbounded": ["a frame of unbounded size (dynamic)"] if dynamic else []}
        method = f"sum of all frames ({t.cc} has no -fcallgraph-info)"
    return {
        "target": t.name, "precision": precision, "compiler": _compiler_version(t.cc),
        "cflags": " ".join(t.cflags(precision)),
        "params_bytes": st["params"], "state_bytes": st["state"], "work_bytes_in_state": st["work"],
        "ram_bytes": st["params"] + st["state"] + sizes["data"] + sizes["bss"],
        "flash_bytes": sizes["text"] + sizes["data"],
        "code_text_bytes": sizes["text"], "code_bytes": sizes["text"] - rodata, "rodata_bytes": rodata,
        "data_bytes": sizes["data"], "bss_bytes": sizes["bss"],
        "stack_bound_bytes": sa["bound"], "stack_bound_method": method,
        "stack_worst_chain": sa["chain"], "stack_unbounded_reasons": sa["unbounded"],
        "stack_step_bytes": sa["depth"].get(f"{name}_step"), "stack_init_bytes": sa["depth"].get(f"{name}_init"),
        "stack_library_calls": sa["library_calls"],
        "stack_step_frame_bytes": next((b for f, b, _ in frames if f == f"{name}_step"), None),
        "stack_frame_max_bytes": top[1], "stack_frame_max_function": top[0],
        "stack_frames_sum_bytes": frame_sum, "stack_dynamic": dynamic,
        "note": f"{t.name} ({t.cc} -O2); RAM = params + state (work included) + data + bss; flash = text "
                "(code + rodata) + data; stack bound = worst call chain of the generated code, the C library's "
                "own frames excluded (stack_library_calls: stack in use at each library call)",
    }


def controller_footprint(model, root: Path | None = None, target: targets.Target | str = targets.HOST,
                         precision: str = "double", out_dir: Path | None = None) -> dict:
    """Flash / RAM / stack of ``generated/<model>/``'s controller built for ``target`` (see the module doc).

    The objects go to ``out_dir`` when given (kept, with their ``.su`` / ``.ci`` files), else to a
    temporary folder.  The result is JSON-serialisable.
    """
    t = targets.get(target) if isinstance(target, str) else target
    targets.require_precision(precision)
    if not t.cross and (shutil.which(t.cc) is None or shutil.which(t.tool("size")) is None):
        raise BuildError("measuring the footprint needs a C compiler (`cc`) and binutils' `size` and `nm`")
    if out_dir is not None:
        return measure(model, compile_controller(model, out_dir, t, root, precision), t, root, precision)
    with tempfile.TemporaryDirectory() as tmp:
        return measure(model, compile_controller(model, Path(tmp), t, root, precision), t, root, precision)


def summary_lines(fp: dict) -> list[str]:
    """A footprint dict in three lines of text (``safegen build --target``)."""
    if fp["stack_bound_bytes"] is None:
        stack = "stack unbounded (" + "; ".join(fp["stack_unbounded_reasons"]) + ")"
    else:
        stack = (f"stack bound {fp['stack_bound_bytes']} B (step {fp['stack_step_bytes']}, init "
                 f"{fp['stack_init_bytes']}; worst chain {' > '.join(fp['stack_worst_chain'])})")
    lib = fp["stack_library_calls"]
    return [
        f"flash {fp['flash_bytes']} B (code {fp['code_bytes']}, rodata {fp['rodata_bytes']}, data {fp['data_bytes']}); "
        f"RAM {fp['ram_bytes']} B (params {fp['params_bytes']}, state {fp['state_bytes']} of which work "
        f"{fp['work_bytes_in_state']}, data + bss {fp['data_bytes'] + fp['bss_bytes']})",
        stack,
        (f"library calls (their own stack not in the bound): {', '.join(lib)}; deepest at "
         f"{max(lib.values())} B in use" if lib else "no library calls"),
    ]
