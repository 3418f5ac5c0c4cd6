"""Run results shared by both backends: column layout, CSV I/O, monitors, summary, metrics.

Both simulators (``simulate.py`` and the C harness) write the same ``trajectory.csv`` columns and
the same raw summary fields, so metrics are computed once, here, for either backend.
"""
from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from .params import format_value


#: the comparisons a claim or a campaign criterion states, ``metric op value``
COMPARISONS = {"==": lambda v, x: v == x, "<=": lambda v, x: v <= x, ">=": lambda v, x: v >= x,
               "<": lambda v, x: v < x, ">": lambda v, x: v > x}


def compare(v: float, op: str, value: float) -> bool:
    """``v op value`` for an op of :data:`COMPARISONS`."""
    return COMPARISONS[op](v, value)


def expand(name: str, size: int) -> list[str]:
    return [name] if size == 1 else [f"{name}_{i + 1}" for i in range(size)]


def columns(model) -> list[str]:
    """trajectory.csv header: t, states, inputs, reference, scenario signals, controller logs."""
    p, s, c = model.plant, model.scenario, model.controller
    cols = ["t", *p.state_names, *p.input_names, *s.ref_names]
    for name, size in s.signal_layout():
        cols += expand(name, size)
    for sig in c.log_signals:
        cols += expand(sig.name, sig.size)
    return cols


@dataclass
class RunResult:
    model: str
    backend: str
    columns: list[str]
    data: np.ndarray                      # logged rows (every log_every-th sample and the last)
    status: str
    steps: int                            # control steps completed with status ok
    monitors: dict                        # name -> {"violations", "max_abs", "min", "max"[, "fine_violations"]}
    step_time_ns: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    def col(self, name: str) -> np.ndarray:
        return self.data[:, self.columns.index(name)]

    def block(self, name: str, size: int) -> np.ndarray:
        return np.stack([self.col(c) for c in expand(name, size)], axis=1)

    def final(self, name: str, size: int) -> np.ndarray:
        return self.block(name, size)[-1]


class MonitorBank:
    """Box monitors of a scenario: samples outside ``lower < s < upper``, max |s|, signed min/max.

    ``update`` is called at every control sample; ``update_fine`` at the end of every plant RK4
    sub-step, for the monitors declared ``fine`` (it counts ``fine_violations``).
    """

    def __init__(self, model, values):
        self.items = []
        layout = model.scenario.signal_layout()
        offsets, off = {}, 0
        for name, size in layout:
            offsets[name] = (off, size)
            off += size
        for mon in model.scenario.monitors:
            o, sz = offsets[mon.signal]
            lo = mon.lower_sign * np.asarray(values[mon.lower], float).reshape(-1)
            hi = mon.upper_sign * np.asarray(values[mon.upper], float).reshape(-1)
            self.items.append(dict(name=mon.name, o=o, sz=sz, lo=np.broadcast_to(lo, (sz,)),
                                   hi=np.broadcast_to(hi, (sz,)), fine=mon.fine, count=0, fine_count=0,
                                   max_abs=np.zeros(sz), min=np.full(sz, np.inf), max=np.full(sz, -np.inf)))
        self.any_fine = any(it["fine"] for it in self.items)

    @staticmethod
    def _record(it, v) -> bool:
        it["max_abs"] = np.maximum(it["max_abs"], np.abs(v))
        it["min"] = np.minimum(it["min"], v)
        it["max"] = np.maximum(it["max"], v)
        return bool(np.any(v <= it["lo"]) or np.any(v >= it["hi"]))

    def update(self, sig: np.ndarray) -> None:
        for it in self.items:
            if self._record(it, sig[it["o"]:it["o"] + it["sz"]]):
                it["count"] += 1

    def update_fine(self, sig: np.ndarray) -> None:
        for it in self.items:
            if it["fine"] and self._record(it, sig[it["o"]:it["o"] + it["sz"]]):
                it["fine_count"] += 1

    def summary(self) -> dict:
        out = {}
        for it in self.items:
            d = {"violations": int(it["count"]), "max_abs": it["max_abs"].tolist(),
                 "min": [float(v) if np.isfinite(v) else None for v in it["min"]],   # None: nothing evaluated
                 "max": [float(v) if np.isfinite(v) else None for v in it["max"]]}
            if it["fine"]:
                d["fine_violations"] = int(it["fine_count"])
            out[it["name"]] = d
        return out


def write_csv(path: Path, cols: list[str], data: np.ndarray) -> None:
    """Write rows with full precision (%.17g) atomically (temp file + rename)."""
    def body(fh):
        fh.write(",".join(cols) + "\n")
        for row in data:
            fh.write(",".join("%.17g" % v for v in row) + "\n")
    atomic_write(path, body)


def read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    with open(path) as fh:
        cols = fh.readline().strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return cols, data


def atomic_write(path: Path, writer) -> None:
    """Write ``path`` via a temporary file in the same folder, renamed only when complete.

    ``writer`` is the text (``str``), the content (``bytes``, written in binary mode) or a function
    that writes to the open text file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb" if isinstance(writer, (bytes, bytearray)) else "w") as fh:
            if isinstance(writer, (str, bytes, bytearray)):
                fh.write(writer)
            else:
                writer(fh)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def timing_summary(ns: np.ndarray | None) -> dict:
    if ns is None or len(ns) == 0:
        return {}
    ns = np.asarray(ns, float)
    return {"median_us": float(np.median(ns) / 1e3), "max_us": float(ns.max() / 1e3),
            "p99_us": float(np.percentile(ns, 99) / 1e3), "mean_us": float(ns.mean() / 1e3),
            "samples": int(ns.size)}


def margin_metric(monitor) -> str:
    """The metric name of a monitor's set margin: ``safety_violations`` -> ``safety_margin``."""
    base = monitor.name[: -len("_violations")] if monitor.name.endswith("_violations") else monitor.name
    return f"{base}_margin"


def set_margin(monitor, values: Mapping[str, np.ndarray], record: Mapping) -> float | None:
    """How close the monitored signal came to leaving its box ``lower < s < upper`` over the run:
    ``min_i min(min_t s_i - lower_i, upper_i - max_t s_i)``, in the signal's unit (negative: it left).

    Computed from the monitor's recorded extremes (control samples, and the RK4 sub-steps of a ``fine``
    monitor), so it is the margin falsification minimises.  None when the run recorded no sample."""
    smin = np.asarray(record.get("min", ()), float).reshape(-1)
    smax = np.asarray(record.get("max", ()), float).reshape(-1)
    if smin.size == 0 or smax.size != smin.size:
        return None
    lo = monitor.lower_sign * np.broadcast_to(np.asarray(values[monitor.lower], float).reshape(-1), smin.shape)
    hi = monitor.upper_sign * np.broadcast_to(np.asarray(values[monitor.upper], float).reshape(-1), smax.shape)
    m = np.minimum(smin - lo, hi - smax)
    m = m[np.isfinite(m)]
    return float(m.min()) if m.size else None


def build_summary(model, values, result: RunResult) -> dict:
    """summary.json: model, backend, precision, control_period, duration, steps, status, params, metrics.

    Besides each monitor's violation count, ``<monitor>_margin`` (:func:`set_margin`): the distance the
    run kept from each monitored set's boundary."""
    metrics = {name: mon["violations"] + mon.get("fine_violations", 0) for name, mon in result.monitors.items()}
    for mon in model.scenario.monitors:
        if mon.name in result.monitors:
            margin = set_margin(mon, values, result.monitors[mon.name])
            if margin is not None:
                metrics[margin_metric(mon)] = margin
    metrics["monitors"] = result.monitors
    inc = result.extra.get("command_increments") or {}
    if inc:
        # |u_k - u_(k-1)| over the run, per input: large values flag chattering commands
        metrics["max_command_increment"] = inc.get("max")
        metrics["rms_command_increment"] = inc.get("rms")
        metrics["max_abs_command"] = inc.get("u_max_abs")
    if model.command_limits is not None:
        # steps whose command was saturated at the declared actuator limits (status command_limited)
        metrics["command_limited_steps"] = int(result.extra.get("advisory_counts", {}).get("command_limited", 0))
    metrics.update(model.controller.metrics(model, values, result))
    metrics.update(result.extra.get("plant_metrics") or {})
    pset = model.param_set
    return {
        "model": model.name,
        "backend": result.backend,
        "precision": result.extra.get("precision", "double"),   # the controller's real type (C backend)
        "control_period": float(values["control_period"][0]),
        "duration": float(values["duration"][0]),
        "steps": int(result.steps),
        "steps_planned": int(model.scenario.steps(values)),
        "status": result.status,
        "params": {p.name: p.display(values[p.name]) for p in pset},
        "params_text": {p.name: format_value(values[p.name], p.integer) for p in pset},
        "controller_step_time": timing_summary(result.step_time_ns),
        "metrics": metrics,
    }


def write_summary(path: Path, summary: dict) -> None:
    atomic_write(path, json.dumps(summary, indent=2, sort_keys=False) + "\n")
