"""Campaigns: many runs of one model -- Monte-Carlo / grid sweeps and falsification.

A campaign is a list of runs, each **exactly** a ``safegen run MODEL --set ...`` (the same command, in
its own process: a run that crashes, hangs or fails cannot take the campaign with it).  Runs execute
on a local pool (``workers`` at a time) or as tasks of a Dask distributed cluster (``scheduler``);
every finished run is recorded atomically in ``OUT/records/<id>.json``, so an interrupted campaign
resumes where it stopped and memory does not grow with the number of runs.

How Dask workers get the compiled model: **each worker builds it from the same commit.**  A worker
runs the same ``safegen run`` command in its own installation; that command refuses generated code
that does not match the declarations of the installed safegen (``safegen build --check``) and compiles
the harness when it is missing.  Every record carries the ``manifest.json`` digest of the generated
code the run used, and the campaign refuses records whose digest differs from the client's, so runs
from different code can never be mixed in one table.  (Shipping binaries instead would tie workers to
the client's CPU, OS and libc.)

Designs (``Design``): a cartesian grid ``NAME=v1,v2,...``, random samples ``NAME=uniform(a,b)``,
``normal(m,s)`` or ``choice(a,b,...)`` drawn from a seeded generator, and noise seeds ``A..B``; the
runs are grid x random samples x seeds, in a fixed order with stable ids.  A sweep file (TOML) holds
the same keys.  Falsification (:func:`falsify`) searches declared ranges with CMA-ES for the run that
minimises a margin metric.
"""
from __future__ import annotations

import ast
import hashlib
import itertools
import json
import math
import os
import subprocess
import sys
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, Mapping

import numpy as np

from .errors import ParameterError, SafegenError
from .params import parse_value, split_entry
from .results import atomic_write, compare

#: default time limit of one run [s]
DEFAULT_TIMEOUT = 600.0
#: what CMA-ES is told for a run without the objective (crash, timeout): worse than any real margin
UNSCORED = 1e300
#: CMA-ES step size in the unit box: from the best explored point, and at a restart
CMA_SIGMA0, CMA_SIGMA_RESTART = 0.2, 0.1


# ==================================================================== design
@dataclass(frozen=True)
class Distribution:
    """A random design variable: ``uniform(a, b)``, ``normal(m, s)`` or ``choice(v1, v2, ...)``."""

    kind: str
    args: tuple

    def draw(self, rng: np.random.Generator):
        if self.kind == "uniform":
            return float(rng.uniform(self.args[0], self.args[1]))
        if self.kind == "normal":
            return float(rng.normal(self.args[0], self.args[1]))
        return self.args[int(rng.integers(len(self.args)))]


def parse_distribution(text: str) -> Distribution:
    try:
        node = ast.parse(text.strip(), mode="eval").body
    except SyntaxError:
        node = None
    if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
            and node.func.id in ("uniform", "normal", "choice") and not node.keywords):
        raise ParameterError(f"cannot read {text!r}: expected uniform(a,b), normal(m,s) or choice(v1,v2,...)")
    kind = node.func.id
    args = tuple(parse_value(ast.unparse(a)) if not isinstance(a, ast.Name) else a.id for a in node.args)
    if kind in ("uniform", "normal"):
        if len(args) != 2 or not all(isinstance(a, float) for a in args):
            raise ParameterError(f"{kind}() takes two numbers, got {text!r}")
        if kind == "uniform" and not args[0] < args[1]:
            raise ParameterError(f"uniform(a, b) needs a < b, got {text!r}")
        if kind == "normal" and not args[1] > 0:
            raise ParameterError(f"normal(m, s) needs s > 0, got {text!r}")
    elif not args:
        raise ParameterError("choice() needs at least one value")
    return Distribution(kind, args)


def _split_top(text: str) -> list[str]:
    """Split ``a,[b,c],d`` at top-level commas."""
    out, depth, cur = [], 0, ""
    for ch in text:
        depth += ch == "["
        depth -= ch == "]"
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    return [s.strip() for s in out if s.strip()]


def _value(text: str):
    t = text.strip()
    return t if t.isidentifier() and t not in ("pi", "e", "inf") else parse_value(t)


def parse_grid(item: str) -> tuple[str, tuple]:
    """``NAME=v1,v2,...`` -> (name, values)."""
    if "=" not in item:
        raise ParameterError(f"--grid expects NAME=v1,v2,..., got {item!r}")
    name, text = item.split("=", 1)
    vals = tuple(_value(v) for v in _split_top(text))
    if not vals:
        raise ParameterError(f"--grid {name}: no values")
    return name.strip(), vals


def parse_seeds(text: str) -> tuple[int, ...]:
    """``A..B`` (inclusive) or ``a,b,c``."""
    try:
        if ".." in text:
            a, b = (int(v) for v in text.split("..", 1))
            if b < a:
                raise ValueError
            return tuple(range(a, b + 1))
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        raise ParameterError(f"--seeds expects A..B with A <= B or a,b,c, got {text!r}") from None


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign: a stable id and the ``--set`` overrides."""

    id: str
    overrides: tuple[tuple[str, object], ...]

    def set_args(self) -> list[str]:
        return [f"{k}={format_override(v)}" for k, v in self.overrides]


def format_override(v) -> str:
    """A ``--set`` value that reads back exactly (repr of floats, names as they are)."""
    if isinstance(v, str):
        return v
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ",".join(format_override(x) for x in v) + "]"
    if isinstance(v, (int, np.integer)) or (isinstance(v, float) and v.is_integer() and abs(v) < 2 ** 53):
        return str(int(v))
    return repr(float(v))


@dataclass(frozen=True)
class Design:
    """What a sweep runs; :meth:`runs` expands it in a fixed order."""

    model: str
    grid: tuple[tuple[str, tuple], ...] = ()
    random: tuple[tuple[str, Distribution], ...] = ()
    samples: int = 0
    seeds: tuple[int, ...] = ()
    seed_param: str = "seed"
    design_seed: int = 0
    fixed: tuple[tuple[str, object], ...] = ()
    #: named sets of overrides that go together (e.g. a sampling rate and its sub-steps), each a run
    #: of its own before the grid: ``((name, ((param, value), ...)), ...)``
    cases: tuple[tuple[str, tuple[tuple[str, object], ...]], ...] = ()

    def __post_init__(self) -> None:
        case_names = sorted({n for _, ov in self.cases for n, _ in ov})
        names = [n for n, _ in self.grid] + [n for n, _ in self.random] + ([self.seed_param] if self.seeds else []) \
            + case_names
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ParameterError(f"parameters varied twice: {', '.join(dup)}")
        if self.random and self.samples < 1:
            raise ParameterError("random design variables need --samples N (N >= 1)")

    def runs(self) -> list[RunSpec]:
        rng = np.random.default_rng(self.design_seed)
        samples = [tuple((n, d.draw(rng)) for n, d in self.random) for _ in range(self.samples)] \
            if self.random else [()]
        grid = list(itertools.product(*[[(n, v) for v in vals] for n, vals in self.grid])) or [()]
        seeds = [((self.seed_param, s),) for s in self.seeds] or [()]
        cases = [tuple(ov) for _, ov in self.cases] or [()]
        out = []
        for i, (c, g, r, s) in enumerate(itertools.product(cases, grid, samples, seeds)):
            ov = tuple(self.fixed) + c + tuple(g) + tuple(r) + tuple(s)
            digest = hashlib.sha1(json.dumps([[k, format_override(v)] for k, v in ov]).encode()).hexdigest()[:8]
            out.append(RunSpec(f"{i:05d}-{digest}", ov))
        return out

    def to_json(self) -> dict:
        return {"model": self.model, "grid": [[n, list(v)] for n, v in self.grid],
                "random": [[n, d.kind, list(d.args)] for n, d in self.random], "samples": self.samples,
                "seeds": list(self.seeds), "seed_param": self.seed_param, "design_seed": self.design_seed,
                "fixed": [[n, format_override(v)] for n, v in self.fixed],
                **({"cases": [[c, [[n, format_override(v)] for n, v in ov]] for c, ov in self.cases]}
                   if self.cases else {})}


def shipped_sweeps(model: str | None = None) -> dict[str, Path]:
    """The sweep files shipped with the catalogue (``safegen/models/sweeps/*.toml``) by name (the file's
    stem); those of ``model`` only, if given."""
    from . import models as catalogue

    found = {}
    for p in sorted(Path(catalogue.__file__).parent.joinpath("sweeps").glob("*.toml")):
        if model is None or _file_model(p) == model:
            found[p.stem] = p
    return found


def _file_model(path: Path) -> str | None:
    try:
        return tomllib.loads(path.read_text()).get("model")
    except (OSError, tomllib.TOMLDecodeError):
        return None


def find_sweep_file(text: str, model: str | None = None) -> Path:
    """``--file``: a path, or the name of a sweep file shipped with the catalogue."""
    p = Path(text)
    if p.exists():
        return p
    shipped = shipped_sweeps()
    if text in shipped:
        return shipped[text]
    mine = ", ".join(shipped_sweeps(model)) if model else ""
    raise ParameterError(f"no sweep file {text!r}: give a path or a shipped sweep"
                         f"{f' of {model} ({mine})' if mine else ''}; `safegen show MODEL` lists them")


def design_from_file(path: Path, model: str | None = None) -> tuple[Design, dict]:
    """A sweep file (TOML): ``model``, ``[grid]`` NAME = [values], ``[random]`` NAME = "uniform(a,b)",
    ``samples``, ``seeds = "A..B"``, ``[set]`` NAME = value, ``[cases.NAME]`` NAME = value (overrides that
    go together, a run each), ``criteria = ["METRIC OP VALUE", ...]`` (pass rates beyond the model's
    claims), ``table = [COLUMN, ...]`` (the Markdown table the sweep prints: :func:`markdown_table`),
    ``backend``, ``timeout``, ``description``.  Returns the design and the file's options."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ParameterError(f"sweep file {path}: {exc}") from None
    unknown = sorted(set(data) - {"model", "grid", "random", "samples", "seeds", "seed_param", "design_seed", "set",
                                  "cases", "criteria", "table", "backend", "timeout", "workers", "description"})
    if unknown:
        raise ParameterError(f"sweep file {path}: unknown key(s) {', '.join(unknown)}")
    name = data.get("model", model)
    if name is None:
        raise ParameterError(f"sweep file {path}: no model (give `model = \"...\"` or the MODEL argument)")
    if model is not None and name != model:
        raise ParameterError(f"sweep file {path} is for {name}, not {model}")
    design = Design(
        model=name,
        grid=tuple((k, tuple(v if isinstance(v, list) else [v])) for k, v in data.get("grid", {}).items()),
        random=tuple((k, parse_distribution(v)) for k, v in data.get("random", {}).items()),
        samples=int(data.get("samples", 0)),
        seeds=parse_seeds(str(data["seeds"])) if "seeds" in data else (),
        seed_param=data.get("seed_param", "seed"),
        design_seed=int(data.get("design_seed", 0)),
        fixed=tuple(data.get("set", {}).items()),
        cases=tuple((c, tuple(ov.items())) for c, ov in data.get("cases", {}).items()))
    opts = {k: data[k] for k in ("backend", "timeout", "workers", "description") if k in data}
    crit = data.get("criteria", [])
    if not (isinstance(crit, list) and all(isinstance(c, str) for c in crit)):
        raise ParameterError(f"sweep file {path}: criteria must be a list of \"METRIC OP VALUE\" strings")
    opts["criteria"] = tuple(parse_criterion(c).name for c in crit)
    table = data.get("table", [])
    if not (isinstance(table, list) and all(isinstance(c, str) for c in table)):
        raise ParameterError(f"sweep file {path}: table must be a list of column names (parameters, metrics, status)")
    opts["table"] = tuple(table)
    return design, opts


# ================================================================ execution
def flatten(d: Mapping, prefix: str = "") -> dict:
    """Nested metrics -> flat columns (``a.b``, vectors as ``name[i]``)."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        elif isinstance(v, (list, tuple)):
            for i, x in enumerate(v):
                if isinstance(x, Mapping):
                    out.update(flatten(x, f"{key}[{i}]."))
                else:
                    out[f"{key}[{i}]"] = x
        else:
            out[key] = v
    return out


def manifest_digest(model_name: str, root: Path | None = None) -> str:
    """The identity of the model's generated code (``safegen.export.manifest_digest``)."""
    from . import export

    return export.manifest_digest(model_name, root)


def run_task(model: str, spec_id: str, set_args: list[str], backend: str, run_dir: str,
             timeout: float) -> dict:
    """Execute one run as ``safegen run`` in a child process; returns its record.  Used by the local
    pool and, unchanged, as the Dask task (it imports nothing heavy)."""
    cmd = [sys.executable, "-m", "safegen.cli", "run", model, "--backend", backend, "--out", run_dir]
    for s in set_args:
        cmd += ["--set", s]
    t0 = time.perf_counter()
    rec = {"id": spec_id, "code": manifest_digest(model), "host": os.uname().nodename}
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        rec.update(outcome="timeout", error=f"no result within {timeout:g} s", wall_time_s=time.perf_counter() - t0)
        return rec
    rec["wall_time_s"] = time.perf_counter() - t0
    summary_path = Path(run_dir) / "summary.json"
    if proc.returncode in (0, 1) and summary_path.exists():
        summary = json.loads(summary_path.read_text())
        rec.update(outcome="finished", status=summary["status"], steps=summary["steps"],
                   run_wall_time_s=summary.get("wall_time_s"),
                   metrics=flatten({k: v for k, v in summary["metrics"].items() if k != "monitors"}))
    else:
        lines = [ln for ln in (proc.stderr or "").strip().splitlines() if ln.strip()]
        rec.update(outcome="error" if proc.returncode == 2 else "crashed", exit_code=proc.returncode,
                   error=lines[-1] if lines else f"exit code {proc.returncode}")
    return rec


@dataclass
class Campaign:
    """A campaign folder: ``design.json``, ``records/<id>.json`` (one per finished run), ``runs/<id>/``."""

    out: Path
    model: str
    backend: str = "c"
    timeout: float = DEFAULT_TIMEOUT
    specs: list[RunSpec] = field(default_factory=list)

    @property
    def records_dir(self) -> Path:
        return self.out / "records"

    def done(self) -> set[str]:
        return {p.stem for p in self.records_dir.glob("*.json")} if self.records_dir.exists() else set()

    def record(self, spec: RunSpec, rec: dict) -> None:
        rec["params"] = {k: format_override(v) for k, v in spec.overrides}
        atomic_write(self.records_dir / f"{spec.id}.json", json.dumps(rec, sort_keys=True) + "\n")

    def records(self) -> Iterator[dict]:
        for p in sorted(self.records_dir.glob("*.json")):
            yield json.loads(p.read_text())


def prepare(out: Path, design_json: dict, resume: bool) -> None:
    """Create the campaign folder, or check that ``--resume`` continues the same design."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "design.json"
    if path.exists():
        old = json.loads(path.read_text())
        if not resume:
            raise SafegenError(f"{out} already holds a campaign; use --resume to continue it or choose another --out")
        if old != design_json:
            raise SafegenError(f"{out} holds a different campaign design; --resume continues only the same design")
    else:
        atomic_write(path, json.dumps(design_json, indent=2) + "\n")


def execute(camp: Campaign, specs: list[RunSpec], workers: int = 1, scheduler: str | None = None,
            progress: Callable[[int, int, dict], None] | None = None) -> list[dict]:
    """Run the specs not yet recorded; returns the new records (each also written to disk at once)."""
    todo = [s for s in specs if s.id not in camp.done()]
    runs_dir = (camp.out / "runs").resolve()
    args = [(camp.model, s.id, s.set_args(), camp.backend, str(runs_dir / s.id), camp.timeout) for s in todo]
    by_id = {s.id: s for s in todo}
    expected_code = manifest_digest(camp.model)
    new: list[dict] = []

    def finish(rec: dict) -> None:
        if rec.get("code") and expected_code and rec["code"] != expected_code:
            rec = {**rec, "outcome": "error", "error": "the worker ran different generated code "
                   f"({rec['code']} != {expected_code}): build every worker from the same commit"}
        camp.record(by_id[rec["id"]], rec)
        new.append(rec)
        if progress is not None:
            progress(len(new), len(todo), rec)

    if not todo:
        return new
    if scheduler:
        from distributed import Client, as_completed as dask_completed

        with Client(scheduler) as client:
            futures = [client.submit(run_task, *a, pure=False, key=f"safegen-{camp.model}-{a[1]}") for a in args]
            for fut in dask_completed(futures):
                try:
                    finish(fut.result())
                except Exception as exc:   # a worker lost mid-task: recorded, the campaign goes on
                    key = str(fut.key).rsplit("-", 2)
                    rid = "-".join(key[-2:])
                    finish({"id": rid, "outcome": "crashed", "error": f"{type(exc).__name__}: {exc}"})
        return new
    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        futs = [pool.submit(run_task, *a) for a in args]
        for fut in as_completed(futs):
            finish(fut.result())
    return new


# ================================================================== results
#: columns every table row starts with
BASE_COLUMNS = ("id", "outcome", "status", "steps", "wall_time_s", "run_wall_time_s", "host", "error")


def write_table(camp: Campaign, batch: int = 1000) -> tuple[Path, Path]:
    """``results.parquet`` and ``results.csv`` from the records, streamed in batches (two passes over
    the record files: the column set, then the rows), so memory does not grow with the campaign."""
    import csv

    import pyarrow as pa
    import pyarrow.parquet as pq

    params, metrics = [], []
    for rec in camp.records():
        for k in rec.get("params", {}):
            if k not in params:
                params.append(k)
        for k in rec.get("metrics", {}):
            if k not in metrics:
                metrics.append(k)
    cols = list(BASE_COLUMNS) + [f"param.{p}" for p in params] + [f"metric.{m}" for m in metrics]

    def row(rec: dict) -> dict:
        r = {c: rec.get(c) for c in BASE_COLUMNS}
        r.update({f"param.{p}": rec.get("params", {}).get(p) for p in params})
        r.update({f"metric.{m}": _num(rec.get("metrics", {}).get(m)) for m in metrics})
        return r

    schema = pa.schema([(c, pa.string() if c in ("id", "outcome", "status", "host", "error") or c.startswith("param.")
                         else pa.float64()) for c in cols])
    pq_path, csv_path = camp.out / "results.parquet", camp.out / "results.csv"
    pq_tmp, csv_tmp = pq_path.with_suffix(".parquet.tmp"), csv_path.with_suffix(".csv.tmp")
    with pq.ParquetWriter(pq_tmp, schema) as pw, open(csv_tmp, "w", newline="") as fh:
        cw = csv.DictWriter(fh, fieldnames=cols)
        cw.writeheader()
        chunk: list[dict] = []
        for rec in camp.records():
            r = row(rec)
            for c in cols:
                if schema.field(c).type == pa.float64() and r[c] is not None:
                    r[c] = float(r[c])
                elif schema.field(c).type == pa.string() and r[c] is not None:
                    r[c] = str(r[c])
            chunk.append(r)
            cw.writerow(r)
            if len(chunk) >= batch:
                pw.write_table(pa.Table.from_pylist(chunk, schema=schema))
                chunk = []
        if chunk:
            pw.write_table(pa.Table.from_pylist(chunk, schema=schema))
    pq_tmp.replace(pq_path)
    csv_tmp.replace(csv_path)
    return pq_path, csv_path


def markdown_table(camp: "Campaign", columns: tuple[str, ...]) -> str:
    """A Markdown table of the campaign's runs (in id order), one column per name: ``status``,
    ``outcome``, a swept parameter (as its ``--set`` text), or a metric (flattened: ``name[i]``; a
    vector metric by name alone lists its entries).  Numbers with 4 significant digits."""
    def cell(rec: dict, col: str) -> str:
        if col in ("status", "outcome", "id"):
            return str(rec.get(col, ""))
        if col in rec.get("params", {}):
            return str(rec["params"][col])
        met = rec.get("metrics", {})
        if col in met:
            v = met[col]
        else:
            entries = [met[k] for k in sorted(met, key=_entry_order) if k.startswith(col + "[") and k.endswith("]")]
            if not entries:
                return "-"
            v = entries
        return fmt(v)

    def fmt(v) -> str:
        if isinstance(v, list):
            return "[" + ", ".join(fmt(x) for x in v) + "]"
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return str(v)
        return f"{v:.4g}" if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(r, c) for c in columns) + " |" for r in camp.records()]
    return "\n".join(lines) + "\n"


def _entry_order(key: str):
    head, _, idx = key.rpartition("[")
    return (head, int(idx[:-1])) if idx[:-1].isdigit() else (key, 0)


def _num(v):
    if isinstance(v, bool):
        return float(v)
    if isinstance(v, (int, float)):
        return float(v)
    return None


@dataclass(frozen=True)
class Criterion:
    """A pass/fail test of one run: ``metric op value`` (op one of ==, <=, >=, <, >) or the run status."""

    name: str
    metric: str | None
    op: str = "=="
    value: float = 0.0

    def holds(self, rec: dict) -> bool:
        if rec.get("outcome") != "finished":
            return False
        if self.metric is None:
            return rec.get("status") == "ok"
        v = metric_value(rec.get("metrics", {}), self.metric)
        return v is not None and compare(v, self.op, self.value)


def metric_value(metrics: Mapping, name: str) -> float | None:
    """A flattened record's metric: the number, or for a vector metric (``name[i]`` columns) the largest
    magnitude of its entries (as ``spec.Claim.measured`` reads a vector)."""
    v = _num(metrics.get(name))
    if v is not None:
        return v
    entries = [_num(x) for k, x in metrics.items() if k.startswith(name + "[") and k.endswith("]")]
    entries = [x for x in entries if x is not None]
    return max(abs(x) for x in entries) if entries else None


def parse_criterion(text: str) -> Criterion:
    """``METRIC OP VALUE``, e.g. ``final_state_norm <= 0.05`` (op one of ==, <=, >=, <, >)."""
    from .results import COMPARISONS

    parts = text.split()
    if len(parts) != 3 or parts[1] not in COMPARISONS:
        raise ParameterError(f"criterion {text!r}: expected METRIC OP VALUE with OP one of {', '.join(COMPARISONS)}")
    value = parse_value(parts[2])
    if not isinstance(value, float):
        raise ParameterError(f"criterion {text!r}: the value must be a number")
    return Criterion(text, parts[0], parts[1], value)


def default_criteria(model, extra: tuple[str, ...] = ()) -> list[Criterion]:
    """The run finished with status ok; every claim of the model holds (``Model.all_claims``: each
    monitored set never left, and what the dissertation states about the scenario); then ``extra``
    criteria (``METRIC OP VALUE``, e.g. from a sweep file)."""
    out = [Criterion("status ok", None)]
    out += [Criterion(f"{c.metric} {c.op} {c.value:g}", c.metric, c.op, c.value) for c in model.all_claims()]
    out += [parse_criterion(t) for t in extra]
    unique: dict[str, Criterion] = {}
    for c in out:                       # a criterion stated twice (a claim and the sweep file) counts once
        unique.setdefault(c.name, c)
    return list(unique.values())


def summarise(camp: Campaign, criteria: list[Criterion], worst: int = 3) -> dict:
    """Outcome counts, the pass rate of each criterion, and per metric its extremes with the runs'
    parameters (streamed over the records)."""
    n = 0
    outcomes: dict[str, int] = {}
    statuses: dict[str, int] = {}
    passed = {c.name: 0 for c in criteria}
    lo: dict[str, list] = {}
    hi: dict[str, list] = {}
    failures = []
    for rec in camp.records():
        n += 1
        outcomes[rec.get("outcome", "?")] = outcomes.get(rec.get("outcome", "?"), 0) + 1
        if rec.get("outcome") == "finished":
            statuses[rec["status"]] = statuses.get(rec["status"], 0) + 1
        elif len(failures) < 20:
            failures.append({"id": rec["id"], "outcome": rec.get("outcome"), "error": rec.get("error"),
                             "params": rec.get("params")})
        for c in criteria:
            passed[c.name] += c.holds(rec)
        for k, v in rec.get("metrics", {}).items():
            x = _num(v)
            if x is None or not math.isfinite(x):
                continue
            for store, sign in ((lo, 1.0), (hi, -1.0)):
                lst = store.setdefault(k, [])
                lst.append((sign * x, rec["id"], rec.get("params")))
                lst.sort(key=lambda t: t[0])
                del lst[worst:]
    return {"model": camp.model, "runs": n, "outcomes": outcomes, "statuses": statuses,
            "pass_rate": {k: (v / n if n else None) for k, v in passed.items()},
            "passed": passed, "not_finished": failures,
            "extremes": {k: {"min": [{"value": v, "id": i, "params": p} for v, i, p in lo[k]],
                             "max": [{"value": -v, "id": i, "params": p} for v, i, p in hi[k]]} for k in lo}}


# ============================================================= falsification
@dataclass(frozen=True)
class Variable:
    """A searched parameter (or one entry ``NAME[i]`` of a vector parameter) and its range."""

    name: str
    index: int | None
    lo: float
    hi: float
    integer: bool = False

    def value(self, u: float):
        v = self.lo + float(np.clip(u, 0.0, 1.0)) * (self.hi - self.lo)
        return int(round(v)) if self.integer else v


def parse_vary(item: str, model) -> Variable:
    """``NAME=[lo,hi]`` or ``NAME[i]=[lo,hi]``."""
    if "=" not in item:
        raise ParameterError(f"--vary expects NAME=[lo,hi], got {item!r}")
    lhs, rhs = item.split("=", 1)
    try:
        lhs, index = split_entry(lhs)
    except ParameterError as exc:
        raise ParameterError(f"--vary {exc}") from None
    if lhs not in model.param_set:
        raise ParameterError(f"--vary: {model.name} has no parameter {lhs!r} (`safegen show {model.name}`)")
    p = model.param_set[lhs]
    if index is not None and not 0 <= index < p.size:
        raise ParameterError(f"--vary {lhs}[{index}]: {lhs} has {p.size} entries")
    if index is None and p.size > 1:
        raise ParameterError(f"--vary {lhs}: a vector parameter; vary one entry at a time, e.g. {lhs}[0]=[lo,hi]")
    rng = parse_value(rhs)
    if not (isinstance(rng, list) and len(rng) == 2 and rng[0] < rng[1]):
        raise ParameterError(f"--vary {lhs}: expected a range [lo,hi] with lo < hi, got {rhs!r}")
    return Variable(lhs, index, float(rng[0]), float(rng[1]), p.integer)


def overrides_for(values: Mapping[str, np.ndarray], variables: list[Variable], u: np.ndarray,
                  fixed: Mapping[str, object]) -> tuple:
    """``--set`` overrides for the normalised point ``u``; a varied entry of a vector parameter starts
    from the vector's resolved ``values``."""
    ov = dict(fixed)
    for var, ui in zip(variables, u):
        if var.index is None:
            ov[var.name] = var.value(ui)
        else:
            vec = list(np.asarray(ov.get(var.name, values[var.name]), float).reshape(-1))
            vec[var.index] = var.value(ui)
            ov[var.name] = vec
    return tuple(ov.items())


def falsify(camp: Campaign, model, variables: list[Variable], objective: str, budget: int, *,
            fixed: Mapping[str, object] | None = None, method: str = "cmaes", seed: int = 0, workers: int = 1,
            scheduler: str | None = None, popsize: int | None = None, explore: float = 0.25,
            progress: Callable[[int, int, dict], None] | None = None) -> dict:
    """Search the box of ``variables`` for the run minimising metric ``objective`` within ``budget`` runs.

    ``method="cmaes"`` (CMA-ES, the ``cma`` package) or ``"random"`` (uniform sampling, the baseline).
    CMA-ES is used because it needs no gradients, adapts its search distribution to the problem's
    scaling and couplings, works with budgets of a few hundred runs, and evaluates a whole population
    at once (parallel runs); differential evolution needs larger budgets for the same dimension.

    The search first spends ``explore`` of the budget on uniform samples (the same points the random
    baseline draws first), then runs CMA-ES from the best of them over the continuous variables, the
    integer ones (seeds: no neighbourhood) kept at the best point's values, restarting from the best
    point so far when it converges.  A margin is often flat where the guarantee holds comfortably and
    falls only in a small region (e.g. one push direction): started blind, CMA-ES settles in the nearest
    shallow minimum; the exploration gives it the region to refine.
    A run that ends without the metric (crash, timeout, invalid input) scores +inf and is listed.
    """
    fixed = dict(fixed or {})
    base = model.resolve(fixed)
    d = len(variables)
    rng = np.random.default_rng(seed)
    history: list[dict] = []
    spent = 0

    def evaluate(points: list[np.ndarray]) -> list[float]:
        nonlocal spent
        specs = []
        for u in points:
            ov = overrides_for(base, variables, u, fixed)
            digest = hashlib.sha1(json.dumps([[k, format_override(v)] for k, v in ov]).encode()).hexdigest()[:8]
            specs.append(RunSpec(f"{spent + len(specs):05d}-{digest}", ov))
        execute(camp, specs, workers=workers, scheduler=scheduler, progress=None)
        out = []
        for s in specs:
            rec = json.loads((camp.records_dir / f"{s.id}.json").read_text())
            v = _num(rec.get("metrics", {}).get(objective)) if rec.get("outcome") == "finished" else None
            f = float(v) if v is not None and math.isfinite(v) else math.inf
            history.append({"run": len(history), "id": s.id, "value": f, "status": rec.get("status"),
                            "outcome": rec.get("outcome"), "params": dict((k, format_override(x)) for k, x in s.overrides)})
            out.append(f)
            if progress is not None:
                progress(len(history), budget, history[-1])
        spent += len(points)
        return out

    if method == "random":
        while spent < budget:
            n = min(max(1, workers), budget - spent)
            evaluate([rng.uniform(0.0, 1.0, d) for _ in range(n)])
    elif method == "cmaes":
        import cma

        lam = popsize or max(4, 4 + int(3 * math.log(max(d, 1))))
        n_explore = min(budget, max(lam, int(round(explore * budget))))
        points: list[np.ndarray] = []
        while spent < n_explore:
            n = min(max(1, workers), n_explore - spent)
            batch = [rng.uniform(0.0, 1.0, d) for _ in range(n)]
            points += batch
            evaluate(batch)
        # integer variables (noise or field seeds) have no neighbourhood: the local phase keeps them at the
        # best point's values and searches the continuous ones
        cont = [i for i, v in enumerate(variables) if not v.integer]
        restart = 0
        while spent < budget:
            best = min(range(len(history)), key=lambda i: history[i]["value"]) if history else None
            x0 = points[best] if best is not None and math.isfinite(history[best]["value"]) else 0.5 * np.ones(d)
            if not cont:                           # nothing continuous to refine: keep sampling uniformly
                batch = [rng.uniform(0.0, 1.0, d) for _ in range(min(max(1, workers), budget - spent))]
                points += batch
                evaluate(batch)
                continue

            def full(z, x0=x0):
                x = np.array(x0, float)
                x[cont] = z
                return x

            opts = {"bounds": [0.0, 1.0], "seed": int(seed) + 1 + restart, "verbose": -9,
                    "maxfevals": budget - spent, "popsize": lam}
            sigma = CMA_SIGMA0 if restart == 0 else CMA_SIGMA_RESTART
            if len(cont) == 1:                     # the cma package needs two coordinates: pad with a dummy
                es = cma.CMAEvolutionStrategy(np.r_[np.clip(x0[cont], 0, 1), 0.5], sigma, opts)
                take = lambda p: np.asarray(p)[:1]   # noqa: E731
            else:
                es = cma.CMAEvolutionStrategy(np.clip(x0[cont], 0.0, 1.0), sigma, opts)
                take = np.asarray
            while spent < budget and not es.stop():
                pts = es.ask()
                if spent + len(pts) > budget:      # the budget ends inside a generation: evaluate what is left
                    batch = [full(take(p)) for p in pts[: budget - spent]]
                    points += batch
                    evaluate(batch)
                    break
                batch = [full(take(p)) for p in pts]
                points += batch
                vals = evaluate(batch)
                es.tell(pts, [v if math.isfinite(v) else UNSCORED for v in vals])
            restart += 1
    else:
        raise ParameterError(f"unknown search method {method!r}: cmaes or random")
    finite = [h for h in history if math.isfinite(h["value"])]
    best = min(finite, key=lambda h: h["value"]) if finite else None
    running = []
    cur = math.inf
    for h in history:
        cur = min(cur, h["value"])
        running.append(cur)
    return {"model": model.name, "objective": objective, "method": method, "budget": budget, "runs": len(history),
            "variables": [{"name": v.name if v.index is None else f"{v.name}[{v.index}]", "lo": v.lo, "hi": v.hi}
                          for v in variables],
            "worst": best, "best_so_far": running, "unscored": [h for h in history if not math.isfinite(h["value"])]}


def run_line(model_name: str, params: Mapping[str, str]) -> str:
    """The ready ``safegen run`` command line of a recorded run."""
    return f"safegen run {model_name} " + " ".join(f"--set {k}={v}" for k, v in params.items())
