"""``safegen fuzz``: the generated controller's step contract under injected faults, with sanitizers.

The C side is ``harness/sg_fuzz.c`` (generic over models, bound through ``sg_harness_config.h``; see
its header for what an episode injects and what is checked).  This module

* compiles it with the model's generated controller, plant and scenario kernels into
  ``generated/<model>/build/fuzz/`` (git-ignored; :data:`SANITIZE_FLAGS`, or ``build/fuzz-fast-math/``
  with :data:`FAST_MATH_FLAGS`), each translation unit once per content (a stamp of source, headers and
  flags), in parallel;
* runs it for a budget of steps / seconds, restarting after a process that a sanitizer or a signal
  ended (the next episode follows the one that crashed);
* shrinks each distinct violation (delta debugging over the injected parameter perturbations and faults
  of its episode: the smallest subset that still gives the same violation signature), replays the
  shrunk case with ``--trace`` for the failing call's inputs and writes a reproducer file that
  :func:`replay` (``safegen fuzz MODEL --replay FILE``) runs again.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from . import build, export
from .errors import BuildError, ParameterError, RunError
from .results import atomic_write

STRICT = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror"]
#: the sanitizer build: -g keeps line tables for the reports; without variable tracking the big CasADi
#: kernels compile 3x faster (the reports need lines, not variable locations)
SANITIZE_FLAGS = STRICT + ["-g", "-O1", "-fno-var-tracking", "-fsanitize=address,undefined",
                           "-fno-sanitize-recover=all"]
#: the fast-math build of the controller, plant and kernels (no sanitizers); the driver itself is compiled
#: without -ffast-math (:data:`FAST_MATH_DRIVER_FLAGS`) so that its own checks keep IEEE semantics
FAST_MATH_FLAGS = STRICT + ["-O3", "-ffast-math"]
FAST_MATH_DRIVER_FLAGS = STRICT + ["-O2"]
#: the generated sources are held to -Werror by their own Makefile (-O2); in the instrumented -O1 build
#: gcc's flow analysis also warns that CasADi's qrqp (``qrqp_singular_step``) may read ``neg`` unset (it
#: is set by a loop over the singular directions, which runs whenever there is one): CasADi's code, so the
#: warning stays a warning here
GENERATED_EXTRA = ["-Wno-error=maybe-uninitialized"]
#: sanitizer runtime options: a report ends the process with these exit codes; leak checking is off
#: (the controller has no heap; LeakSanitizer needs ptrace, often unavailable in containers)
SANITIZER_ENV = {"ASAN_OPTIONS": "detect_leaks=0:abort_on_error=0:exitcode=86:handle_abort=1",
                 "UBSAN_OPTIONS": "print_stacktrace=1:exitcode=87"}
DRIVER = "sg_fuzz.c"
SHRINK_REPLAYS = 200          # replays spent on shrinking one violation at most
EPISODE_SECONDS = 60          # an episode running longer is a hang (SIGALRM)


# ----------------------------------------------------------------------------------------- build
def build_dir(model, fast_math: bool = False, root: Path | None = None) -> Path:
    return build.model_dir(model, root) / "build" / ("fuzz-fast-math" if fast_math else "fuzz")


def _compiler() -> str:
    cc = shutil.which("gcc")
    if cc is None:
        raise BuildError("`safegen fuzz` needs gcc (with its address and undefined-behaviour sanitizers)")
    return cc


def _digest(*parts) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(p if isinstance(p, bytes) else str(p).encode())
        h.update(b"\0")
    return h.hexdigest()


def build_driver(model, *, fast_math: bool = False, root: Path | None = None, check_stale: bool | None = None,
                 jobs: int | None = None) -> Path:
    """The fuzz driver of ``model`` compiled from ``root/<model>/`` (default ``generated/``); returns it.

    A stale ``generated/`` is refused (it would fuzz old code); ``check_stale`` defaults to True for the
    project's ``generated/`` and False for another ``root`` (e.g. a hand-modified copy).
    """
    return build_drivers([model], fast_math=fast_math, root=root, check_stale=check_stale, jobs=jobs)[model.name]


def build_drivers(models, *, fast_math: bool = False, root: Path | None = None, check_stale: bool | None = None,
                  jobs: int | None = None) -> dict[str, Path]:
    """:func:`build_driver` for several models, all translation units in one pool of ``jobs`` compilers."""
    product = "fuzz-fast-math" if fast_math else "fuzz"
    with contextlib.ExitStack() as locks:    # every model's driver lock, in one order (no deadlock)
        for m in sorted(models, key=lambda m: m.name):
            locks.enter_context(build.model_lock(m, root, product))
        plans = [_plan(m, fast_math, root, check_stale) for m in models]
        _run_parallel([job for objs, _ in plans for job in objs], jobs)
        _run_parallel([link for _, link in plans if link is not None], jobs)
    return {m.name: build_dir(m, fast_math, root) / "fuzz" for m in models}


def _plan(model, fast_math: bool, root: Path | None, check_stale: bool | None):
    """The compile jobs (object, argv, stamp) of ``model``'s driver that are not up to date, and its link."""
    src = build.model_dir(model, root)
    if check_stale is None:
        check_stale = root is None
    if check_stale:
        build.require_current(model, root, error=BuildError)
    units = [src / f"{model.name}_{u}.c" for u in
             ("controller", "controller_kernels", "plant", "plant_kernels", "scenario_kernels")]
    missing = [u.name for u in units + [src / "sg_harness_config.h"] if not u.exists()]
    if missing:
        raise BuildError(f"{src} lacks {', '.join(missing)}: run `safegen build {model.name}` first")
    harness = Path(export.HARNESS)
    cc = _compiler()
    flags = FAST_MATH_FLAGS if fast_math else SANITIZE_FLAGS
    driver_flags = FAST_MATH_DRIVER_FLAGS if fast_math else SANITIZE_FLAGS
    out = build_dir(model, fast_math, root)
    out.mkdir(parents=True, exist_ok=True)
    headers = b"".join(h.read_bytes() for h in sorted(src.glob("*.h")))
    shared = b"".join((harness / n).read_bytes() for n in (DRIVER, "sg_common.h"))
    version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout.splitlines()[:1]
    todo, objs, stamps = [], [], []
    for u in units:
        obj = out / (u.stem + ".o")
        stamp = _digest(version, flags, GENERATED_EXTRA, u.read_bytes(), headers)
        objs.append(obj)
        stamps.append(stamp)
        if not _fresh(obj, stamp):
            todo.append((obj, [cc, *flags, *GENERATED_EXTRA, f"-I{src}", "-c", str(u), "-o", str(obj)], stamp))
    exe = out / "fuzz"
    link_stamp = _digest(version, driver_flags, shared, headers, *stamps)
    link = None
    if todo or not _fresh(exe, link_stamp):
        link = (exe, [cc, *driver_flags, f"-I{src}", str(harness / DRIVER), *map(str, objs), "-lm", "-o", str(exe)],
                link_stamp)
    return todo, link


def _stamp_of(path: Path) -> str | None:
    s = path.with_name(path.name + ".stamp")
    return s.read_text() if s.exists() else None


def _fresh(path: Path, stamp: str) -> bool:
    return path.exists() and _stamp_of(path) == stamp


def _run_parallel(todo, jobs: int | None) -> None:
    """Run the compile commands of ``todo`` (object, argv, stamp), ``jobs`` at a time; stamp what succeeded."""
    jobs = max(1, jobs or os.cpu_count() or 1)
    pending = list(todo)
    running: list[tuple[Path, list, str, subprocess.Popen]] = []
    errors = []
    while pending or running:
        while pending and len(running) < jobs:
            obj, cmd, stamp = pending.pop(0)
            obj.with_name(obj.name + ".stamp").unlink(missing_ok=True)
            running.append((obj, cmd, stamp, subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                                              text=True)))
        obj, cmd, stamp, proc = running.pop(0)
        text, _ = proc.communicate()
        if proc.returncode != 0:
            errors.append(f"{' '.join(cmd)}\n{text}")
        else:
            obj.with_name(obj.name + ".stamp").write_text(stamp)
    if errors:
        raise BuildError("compiling the fuzz driver failed:\n" + "\n".join(errors))


# ------------------------------------------------------------------------------ output parsing
@dataclass
class Case:
    """An episode as the driver prints and replays it: header lines, trials of perturbations, faults."""

    header: list[str]                 # seed / episode / length / episode_params lines
    trials: list[list[str]]           # perturb lines of each trial
    faults: list[str]                 # fault lines (ordered by step)

    @classmethod
    def parse(cls, lines) -> "Case":
        header, trials, faults = [], [], []
        for line in lines:
            w = line.split()
            if not w or w[0] in ("case-begin", "case-end"):
                continue
            if w[0] == "trial":
                trials.append([])
            elif w[0] == "perturb":
                trials[-1].append(line)
            elif w[0] == "fault":
                faults.append(line)
            else:
                header.append(line)
        return cls(header, trials, faults)

    def items(self) -> list[tuple]:
        """The injected items shrinking works on: ("n",) the measurement noise, ("p", trial, index) the
        parameter perturbations, ("f", index) the faults."""
        return [("n",)] * any(h.startswith("noise ") for h in self.header) + \
               [("p", t, j) for t, tr in enumerate(self.trials) for j in range(len(tr))] + \
               [("f", i) for i in range(len(self.faults))]

    def with_items(self, items, length: int | None = None, drop_empty_trials: bool = False) -> "Case":
        """The case with only ``items`` (of :meth:`items`) injected, optionally ``length`` steps long."""
        keep = set(items)
        trials = [[ln for j, ln in enumerate(tr) if ("p", t, j) in keep] for t, tr in enumerate(self.trials)]
        if drop_empty_trials:
            trials = [tr for tr in trials if tr]
        faults = [ln for i, ln in enumerate(self.faults) if ("f", i) in keep]
        header = [h for h in self.header if ("n",) in keep or not h.startswith("noise ")]
        if length is not None:
            header = [f"length {length}" if h.startswith("length ") else h for h in header]
            faults = [ln for ln in faults if int(ln.split()[1]) < length]
        return Case(header, trials, faults)

    def text(self) -> str:
        lines = ["case-begin", *self.header]
        for tr in self.trials:
            lines += ["trial", *tr]
        return "\n".join(lines + self.faults + ["case-end"]) + "\n"

    def get(self, key: str) -> str:
        return next(h.split(None, 1)[1] for h in self.header if h.split()[0] == key)

    @property
    def size(self) -> int:
        return len(self.items())


@dataclass
class Outcome:
    """What one driver process reported."""

    returncode: int
    blocks: list[dict]                # violation blocks (contract violations), in order
    summary: dict | None              # the summary line (absent when the process was ended)
    last_episode: dict | None         # the last "episode E steps=..." line
    crash: dict | None                # {"kind", "signature", "detail", "report"} when the process was ended
    trace: list[dict] = field(default_factory=list)   # --trace records (kind, lines)

    @property
    def signature(self) -> str | None:
        if self.crash:
            return self.crash["signature"]
        return self.blocks[0]["signature"] if self.blocks else None


_KV = re.compile(r"(\w+)=(\S+)")
_UBSAN = re.compile(r"^(?P<file>[^\s:]+):(?P<line>\d+):\d+: runtime error: (?P<msg>.*)$", re.M)
_ASAN = re.compile(r"ERROR: AddressSanitizer: (?P<what>[\w-]+)")
_FRAME = re.compile(r"#\d+ 0x[0-9a-f]+ in (?P<fn>\S+) (?P<file>[^\s:]+):(?P<line>\d+)")
_SIGNALS = {4: "SIGILL", 6: "SIGABRT", 7: "SIGBUS", 8: "SIGFPE", 11: "SIGSEGV", 14: "SIGALRM (episode timeout)"}


def _kv(line: str) -> dict:
    return dict(_KV.findall(line))


def parse_output(stdout: str, stderr: str, returncode: int) -> Outcome:
    blocks, summary, last_ep, trace = [], None, None, []
    lines = stdout.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("violation "):
            j = lines.index("violation-end", i) if "violation-end" in lines[i:] else len(lines)
            body = lines[i + 1:j]
            head = _kv(line)
            b = {"kind": head.get("kind"), "status": head.get("status_name"), "episode": int(head.get("episode", -1)),
                 "step": int(head.get("step", -1)), "trial": int(head.get("trial", -1)), "phase": head.get("phase"),
                 "counts": {k: int(head[k]) for k in ("steps", "episodes", "init_trials") if k in head},
                 "detail": next((ln[7:] for ln in body if ln.startswith("detail ")), "")}
            if "case-begin" in body:
                a, z = body.index("case-begin"), body.index("case-end")
                b["case"] = Case.parse(body[a + 1:z])
            b["init"] = [ln for ln in body if ln.startswith("init ")]
            b["vectors"] = [ln for ln in body if ln.split()[:1] in (["meas"], ["ref"], ["cmd_previous"],
                                                                    ["cmd_returned"])]
            b["signature"] = f"{b['kind']} ({b['status']})"
            blocks.append(b)
            i = j + 1
            continue
        if line.startswith("summary "):
            summary = {k: float(v) if k == "seconds" else int(v) for k, v in _kv(line).items()}
        elif line.startswith("episode "):
            last_ep = {"episode": int(line.split()[1]), **{k: int(v) for k, v in _kv(line).items()}}
        elif line.startswith("trace "):
            trace.append({"head": line, "lines": []})
        elif trace and line.split()[:1] in (["init"], ["meas"], ["ref"]):
            trace[-1]["lines"].append(line)
        i += 1
    crash = None
    if summary is None and returncode not in (0, 1, 2) or _UBSAN.search(stderr) or _ASAN.search(stderr):
        crash = classify_crash(stderr, returncode)
    return Outcome(returncode, blocks, summary, last_ep, crash, trace)


def classify_crash(stderr: str, returncode: int) -> dict:
    """Kind and signature of a process a sanitizer or a signal ended (the location, not the values)."""
    m = _UBSAN.search(stderr)
    if m:
        what = m.group("msg").split(":")[0].strip()
        where = Path(m.group("file")).name
        return {"kind": "sanitizer", "signature": f"sanitizer {where}:{m.group('line')} {what}",
                "detail": m.group(0).replace(m.group("file"), where, 1), "report": _report_excerpt(stderr)}
    m = _ASAN.search(stderr)
    if m:
        loc = "?"
        for f in _FRAME.finditer(stderr[m.end():]):
            if not re.search(r"sanitizer|asan_|libc|interceptor", f.group("file")):
                loc = f"{Path(f.group('file')).name}:{f.group('line')}"
                break
        return {"kind": "sanitizer", "signature": f"sanitizer {loc} {m.group('what')}",
                "detail": f"AddressSanitizer: {m.group('what')} at {loc}", "report": _report_excerpt(stderr)}
    if returncode < 0:
        name = _SIGNALS.get(-returncode, f"signal {-returncode}")
        kind = "timeout" if -returncode == 14 else "signal"
        return {"kind": kind, "signature": f"{kind} {name}", "detail": f"the driver was ended by {name}",
                "report": _report_excerpt(stderr)}
    return {"kind": "crash", "signature": f"crash exit {returncode}",
            "detail": f"the driver exited with status {returncode} without a summary", "report": _report_excerpt(stderr)}


def _report_excerpt(stderr: str, n: int = 40) -> str:
    return "\n".join(stderr.strip().splitlines()[:n])


# ------------------------------------------------------------------------------ running
@dataclass
class Driver:
    """A compiled driver with its parameter file."""

    model: str
    exe: Path
    params: Path
    fast_math: bool = False

    def run(self, args, timeout: float | None = None) -> Outcome:
        env = dict(os.environ, **SANITIZER_ENV)
        try:
            proc = subprocess.run([str(self.exe), "--params", str(self.params), *map(str, args)], capture_output=True,
                                  text=True, env=env, timeout=timeout)
        except subprocess.TimeoutExpired as exc:
            raise RunError(f"the fuzz driver of {self.model} did not finish in {timeout:.0f} s") from exc
        if proc.returncode == 2 and "fuzz (" in proc.stderr and not _UBSAN.search(proc.stderr):
            raise RunError(proc.stderr.strip())
        return parse_output(proc.stdout, proc.stderr, proc.returncode)

    def replay(self, case: Case, trace: bool = False) -> Outcome:
        with tempfile.TemporaryDirectory() as tmp:
            f = Path(tmp) / "case.txt"
            f.write_text(case.text())
            return self.run(["--replay", f, *(["--trace"] if trace else [])])

    def case_of(self, seed: int, episode: int, max_len: int) -> Case:
        proc = subprocess.run([str(self.exe), "--params", str(self.params), "--seed", str(seed), "--max-len",
                               str(max_len), "--print-case", str(episode)], capture_output=True, text=True,
                              env=dict(os.environ, **SANITIZER_ENV))
        if proc.returncode != 0:
            raise RunError(f"the fuzz driver of {self.model} could not print case {episode}: {proc.stderr.strip()}")
        return Case.parse(proc.stdout.splitlines())


@dataclass
class Violation:
    """One distinct violation (by signature), shrunk, with its reproducer."""

    model: str
    signature: str
    kind: str
    detail: str
    seed: int
    episode: int
    step: int                        # the failing step of the shrunk case (-1: in init)
    trial: int                       # -1: the closed loop; else the init trial (steps after its rejected init)
    phase: str
    case: Case                       # shrunk
    items_before: int
    replays: int
    init: list[str]                  # controller parameters passed to the failing init
    vectors: list[str]               # meas / ref (and commands) of the failing call, hex floats
    report: str = ""                 # sanitizer report excerpt
    after_steps: int = 0             # steps of the run when it was first found
    occurrences: int = 1
    path: Path | None = None


@dataclass
class FuzzResult:
    model: str
    seed: int
    mode: str
    steps: int = 0
    episodes: int = 0
    init_trials: int = 0
    violations: int = 0              # violating episodes (each counted once)
    sanitizer_reports: int = 0
    seconds: float = 0.0
    distinct: list[Violation] = field(default_factory=list)
    stopped: str = ""                # why the run ended before the budget, if it did

    def summary_line(self) -> str:
        kinds = ", ".join(f"{v.signature} x{v.occurrences}" for v in self.distinct)
        return (f"{self.model}: {self.steps} steps, {self.episodes} episodes, {self.init_trials} init trials, "
                f"{self.violations} violation{'s' if self.violations != 1 else ''}"
                f"{' (' + kinds + ')' if kinds else ''}, {self.seconds:.1f} s"
                f"{' [' + self.mode + ']' if self.mode != 'sanitize' else ''}{'; ' + self.stopped if self.stopped else ''}")

    def as_dict(self) -> dict:
        return {"model": self.model, "seed": self.seed, "mode": self.mode, "steps": self.steps,
                "episodes": self.episodes, "init_trials": self.init_trials, "violations": self.violations,
                "sanitizer_reports": self.sanitizer_reports, "seconds": round(self.seconds, 3),
                "stopped": self.stopped,
                "distinct": [{"signature": v.signature, "occurrences": v.occurrences, "episode": v.episode,
                              "step": v.step, "found_after_steps": v.after_steps,
                              "reproducer": str(v.path) if v.path else None} for v in self.distinct]}


def prepare(model, values: Mapping[str, np.ndarray], out: Path, *, fast_math: bool = False, root: Path | None = None,
            check_stale: bool | None = None) -> Driver:
    """Build the driver and write the scenario's parameters into ``out/params.txt``."""
    exe = build_driver(model, fast_math=fast_math, root=root, check_stale=check_stale)
    out.mkdir(parents=True, exist_ok=True)
    pfile = out / "params.txt"
    build.write_params_file(pfile, model, values)
    return Driver(model.name, exe, pfile, fast_math)


def fuzz(model, values: Mapping[str, np.ndarray], *, steps: int, seconds: float | None = None, seed: int = 1,
         out: Path, max_len: int = 1000, fast_math: bool = False, root: Path | None = None,
         check_stale: bool | None = None, max_violations: int = 20, shrink: bool = True,
         log: Callable[[str], None] | None = None) -> FuzzResult:
    """Fuzz ``model`` for ``steps`` controller steps (or ``seconds``); reproducers go to ``out``."""
    if steps < 1:
        raise ParameterError("--steps must be at least 1")
    if seconds is not None and not seconds > 0:
        raise ParameterError("--seconds must be positive")
    if max_len < 1:
        raise ParameterError("--max-len must be at least 1")
    say = log or (lambda msg: None)
    out = Path(out)
    drv = prepare(model, values, out, fast_math=fast_math, root=root, check_stale=check_stale)
    res = FuzzResult(model.name, seed, "fast-math" if fast_math else "sanitize")
    by_sig: dict[str, Violation] = {}
    t0 = time.perf_counter()
    episode = 0
    while res.steps < steps and res.violations < max_violations:
        elapsed = time.perf_counter() - t0
        if seconds is not None and elapsed >= seconds:
            break
        args = ["--seed", seed, "--first-episode", episode, "--steps", steps - res.steps, "--max-len", max_len,
                "--max-violations", max_violations - res.violations, "--episode-seconds", EPISODE_SECONDS]
        if seconds is not None:
            args += ["--seconds", f"{seconds - elapsed:.3f}"]
        o = drv.run(args)
        found = []     # (signature, case, block-or-crash, steps of the run when found)
        for b in o.blocks:
            found.append((b["signature"], b["case"], b, res.steps + b["counts"].get("steps", 0)))
        if o.summary is not None and o.crash is None:
            res.steps += o.summary["steps"]
            res.episodes += o.summary["episodes"]
            res.init_trials += o.summary["init_trials"]
            episode = o.summary["next_episode"]
        else:
            if o.last_episode is None:
                raise RunError(f"the fuzz driver of {model.name} ended before its first episode:\n"
                               f"{o.crash['report'] if o.crash else ''}")
            ep = o.last_episode["episode"]
            case = drv.case_of(seed, ep, max_len)
            t = drv.replay(case, trace=True)
            res.steps += o.last_episode["steps"] + sum(1 for r in t.trace if r["head"].startswith("trace step"))
            res.episodes += o.last_episode["episodes"] + 1
            res.init_trials += o.last_episode["init_trials"] + \
                sum(1 for r in t.trace if r["head"].startswith("trace init") and "trial=-1" not in r["head"])
            crash = o.crash or {"kind": "crash", "signature": "crash", "detail": "", "report": ""}
            if crash["kind"] == "sanitizer":
                res.sanitizer_reports += 1
            found.append((crash["signature"], case, dict(crash, episode=ep, **_trace_position(t)), res.steps))
            episode = ep + 1
        for sig, case, info, after in found:
            res.violations += 1
            if sig in by_sig:
                by_sig[sig].occurrences += 1
                continue
            say(f"  {model.name}: {sig} in episode {info['episode']}; shrinking ...")
            v = _shrink(drv, model.name, seed, info["episode"], sig, case, info, shrink)
            v.after_steps = after
            v.path = write_reproducer(out / f"repro-{len(by_sig) + 1}.txt", v, model, values, drv.fast_math)
            by_sig[sig] = v
            say(f"  {model.name}: wrote {v.path} ({v.items_before} -> {v.case.size} injected items, "
                f"{v.replays} replays)")
        if o.summary is not None and o.crash is None and o.summary["steps"] == 0 and not o.blocks:
            break     # nothing ran (the time budget is spent)
    res.seconds = time.perf_counter() - t0
    res.distinct = list(by_sig.values())
    if res.violations >= max_violations and res.steps < steps:
        res.stopped = f"stopped after {res.violations} violations"
    atomic_write(out / "summary.json", json.dumps(res.as_dict(), indent=2) + "\n")
    return res


def _trace_position(o: Outcome) -> dict:
    """phase, step and trial of the last call a --trace replay printed (the one that did not return)."""
    if not o.trace:
        return {"phase": "idle", "step": -1, "trial": -1}
    head = o.trace[-1]["head"].split()
    kv = _kv(o.trace[-1]["head"])
    if head[1] == "step":
        return {"phase": "step", "step": int(head[2]), "trial": int(kv.get("trial", -1))}
    return {"phase": "init", "step": -1, "trial": int(kv.get("trial", -1))}


def _shrink(drv: Driver, model: str, seed: int, episode: int, sig: str, case: Case, info: dict,
            shrink: bool) -> Violation:
    """Delta debugging: the fewest injected items of ``case`` that still give violation ``sig``."""
    replays = [0]

    def same(c: Case) -> bool:
        replays[0] += 1
        return drv.replay(c).signature == sig

    items = case.items()
    n_before = len(items)
    step = info.get("step", -1) if info.get("trial", -1) == -1 else -1   # a closed-loop step
    cur = case
    if shrink:
        if step >= 0:
            shorter = case.with_items(items, length=step + 1)
            if same(shorter):
                cur = shorter
        items = cur.items()
        if items and same(cur.with_items([])):
            items = []
        else:
            items = _ddmin(items, lambda sub: replays[0] < SHRINK_REPLAYS and same(cur.with_items(sub)))
        cur = cur.with_items(items)
        compact = cur.with_items(cur.items(), drop_empty_trials=True)
        if compact.trials != cur.trials and replays[0] < SHRINK_REPLAYS and same(compact):
            cur = compact
        if step >= 0:               # fewer faults may fail earlier: end the episode at that step
            pos = _trace_position(drv.replay(cur, trace=True))
            if pos["trial"] == -1 and pos["phase"] == "step":
                shorter = cur.with_items(cur.items(), length=pos["step"] + 1)
                if shorter.text() != cur.text() and same(shorter):
                    cur = shorter
    final = drv.replay(cur, trace=True)
    if final.signature != sig:      # not reproducible in a fresh process: report the episode as found
        cur, final = case, drv.replay(case, trace=True)
    pos = _trace_position(final)
    init = next((r["lines"] for r in reversed(final.trace) if r["head"].startswith("trace init")), [])
    vectors = final.trace[-1]["lines"] if pos["phase"] == "step" else []
    detail = final.crash["detail"] if final.crash else info.get("detail", "")
    if final.blocks:                # a contract violation: the driver's own block (with the commands)
        b = final.blocks[0]
        init, vectors, detail = b["init"], b["vectors"], b["detail"]
        pos = {"phase": b["phase"], "step": b["step"], "trial": b["trial"]}
    return Violation(model, sig, sig.split()[0], detail, seed, episode, pos["step"], pos["trial"], pos["phase"], cur,
                     n_before, replays[0], init, vectors, report=final.crash["report"] if final.crash else "")


def _ddmin(items: list, test: Callable[[list], bool]) -> list:
    """Zeller's ddmin: a 1-minimal subset of ``items`` for which ``test`` holds (it holds for ``items``)."""
    n = 2
    while len(items) >= 2:
        size = max(1, len(items) // n)
        chunks = [items[i:i + size] for i in range(0, len(items), size)]
        for i, ch in enumerate(chunks):
            if test(ch):
                items, n = ch, 2
                break
            rest = [x for j, c in enumerate(chunks) if j != i for x in c]
            if len(chunks) > 2 and test(rest):
                items, n = rest, max(n - 1, 2)
                break
        else:
            if size == 1:
                break
            n = min(len(items), 2 * n)
            continue
    if len(items) == 1 and test([]):
        return []
    return items


# ----------------------------------------------------------------------------- reproducers
def write_reproducer(path: Path, v: Violation, model, values: Mapping[str, np.ndarray], fast_math: bool) -> Path:
    atomic_write(path, reproducer_text(v, model, values, fast_math))
    return path


def reproducer_text(v: Violation, model, values: Mapping[str, np.ndarray], fast_math: bool) -> str:
    lines = [f"# safegen fuzz reproducer -- replay: safegen fuzz {v.model} --replay THIS_FILE",
             f"model {v.model}", f"mode {'fast-math' if fast_math else 'sanitize'}", f"seed {v.seed}",
             f"episode {v.episode}", f"violation {v.kind}", f"signature {v.signature}", f"detail {v.detail}",
             f"phase {v.phase}", f"step {v.step}", f"trial {v.trial}",
             f"shrunk {v.items_before} -> {v.case.size} injected items ({v.replays} replays)",
             "# the failing call: the controller parameters passed to init, then the step's inputs (hex floats)",
             *v.init, *(v.vectors if v.phase == "step" else []),
             "# the case the fuzz driver replays (harness/sg_fuzz.c --replay)",
             *v.case.text().splitlines(),
             "# the scenario's parameters the case starts from"]
    for p in model.param_set:
        vals = np.asarray(values[p.name]).reshape(-1)
        lines.append("param " + p.name + " " + " ".join(str(int(x)) if p.integer else float(x).hex() for x in vals))
    if v.report:
        lines += ["# sanitizer / crash report (excerpt)", *("#| " + ln for ln in v.report.splitlines())]
    return "\n".join(lines) + "\n"


def format_reproducer(v: Violation) -> str:
    """The reproducer as printed on the terminal (the file holds the same and the parameters)."""
    rows = [f"  {v.signature}: {v.detail}",
            f"  model {v.model}, seed {v.seed}, episode {v.episode} (after {v.after_steps} steps), {_where(v)}; "
            f"shrunk {v.items_before} -> {v.case.size} injected items",
            *("    " + ln for ln in v.init), *("    " + ln for ln in (v.vectors if v.phase == "step" else [])),
            *("    " + ln for ln in v.case.text().splitlines() if ln.split()[0] in ("perturb", "fault", "trial",
                                                                                      "length", "episode_params", "noise"))]
    if v.path:
        rows.append(f"  reproducer: {v.path}  (safegen fuzz {v.model} --replay {v.path})")
    return "\n".join(rows)


def _where(v: Violation) -> str:
    if v.phase == "init":
        return "in init" + (f" of trial {v.trial}" if v.trial >= 0 else "")
    if v.trial >= 0:
        return f"step {v.step} after the rejected init of trial {v.trial}"
    return f"closed-loop step {v.step}"


@dataclass
class Reproducer:
    model: str
    fast_math: bool
    signature: str
    params: list[str]
    case: Case


def read_reproducer(path: Path) -> Reproducer:
    path = Path(path)
    if not path.is_file():
        raise ParameterError(f"reproducer {path} does not exist")
    lines = path.read_text().splitlines()
    fields = {}
    params, body, inside = [], [], False
    for ln in lines:
        w = ln.split(None, 1)
        if not w or ln.startswith("#"):
            continue
        if w[0] == "case-begin":
            inside = True
        elif w[0] == "case-end":
            inside = False
        elif inside:
            body.append(ln)
        elif w[0] == "param":
            params.append(w[1])
        elif len(w) == 2:
            fields.setdefault(w[0], w[1])
    if "model" not in fields or not body:
        raise ParameterError(f"{path} is not a safegen fuzz reproducer (no model line or no case)")
    return Reproducer(fields["model"], fields.get("mode") == "fast-math", fields.get("signature", ""), params,
                      Case.parse(body))


@dataclass
class ReplayResult:
    expected: str
    found: str | None
    outcome: Outcome

    @property
    def reproduced(self) -> bool:
        return self.found is not None and self.found == self.expected


def replay(model, path: Path, *, root: Path | None = None, check_stale: bool | None = None,
           fast_math: bool | None = None) -> ReplayResult:
    """Run the case of reproducer ``path`` against ``model``'s current generated code."""
    rep = read_reproducer(path)
    if rep.model != model.name:
        raise ParameterError(f"{path} is a reproducer for {rep.model}, not {model.name}")
    fm = rep.fast_math if fast_math is None else fast_math
    exe = build_driver(model, fast_math=fm, root=root, check_stale=check_stale)
    with tempfile.TemporaryDirectory() as tmp:
        pfile = Path(tmp) / "params.txt"
        pfile.write_text("".join(f"{p}\n" for p in rep.params))
        o = Driver(model.name, exe, pfile, fm).replay(rep.case, trace=False)
    return ReplayResult(rep.signature, o.signature, o)
