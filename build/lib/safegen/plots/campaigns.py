"""Figures of a campaign (``safegen sweep`` and ``safegen falsify``): margins against the swept
parameters, their histograms, and the falsification's search history against random sampling.

Every figure reads the campaign's records (``OUT/records/<id>.json``, streamed) and is drawn on an Agg
canvas like the run figures (:mod:`safegen.plots`); files are written atomically into ``OUT/figures``.

* ``margin_<metric>_vs_<param>``: one point per finished run, the margin metric against one swept scalar
  parameter (vector parameters by the entry that varies), the guarantee's boundary 0 as a line and the
  runs that left the set in red;
* ``margin_<metric>_histogram``: the distribution of the margin over the runs;
* ``falsification_history``: the smallest margin found after each run (``best_so_far``), of the search
  and, when given, of the random-sampling baseline with the same budget.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Iterable, Mapping

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..results import atomic_write
from . import C_BOUND, C_RUN, render

#: most swept parameters that get a scatter figure per margin
MAX_PARAMS = 6
#: histogram bins (at most; fewer for small campaigns)
BINS = 30
#: colour of the runs whose margin is below the guarantee (the guarantee line is C_BOUND)
C_FAIL = "black"


def margin_metrics(records: Iterable[Mapping]) -> list[str]:
    """The set margins the runs report (``<monitor>_margin``, ``min_barrier``), in name order."""
    names = set()
    for rec in records:
        names |= {k for k in rec.get("metrics", {}) if k.endswith("_margin") or k == "min_barrier"}
    return sorted(names)


def _numeric_params(records: list[Mapping]) -> dict[str, list[float | None]]:
    """Swept parameters with a numeric value per run: scalars as they are, vectors by each entry that varies."""
    out: dict[str, list[float | None]] = {}
    keys = sorted({k for r in records for k in r.get("params", {})})
    for k in keys:
        vals = []
        for r in records:
            text = r.get("params", {}).get(k)
            try:
                v = json.loads(text) if text is not None else None
            except (TypeError, ValueError):
                v = None
            vals.append(v)
        if all(isinstance(v, (int, float)) for v in vals):
            if len(set(vals)) > 1:
                out[k] = [float(v) for v in vals]
        elif all(isinstance(v, list) and all(isinstance(x, (int, float)) for x in v) for v in vals):
            for i in range(min(len(v) for v in vals)):
                col = [float(v[i]) for v in vals]
                if len(set(col)) > 1:
                    out[f"{k}[{i}]"] = col
    return out


def _figure(title: str, width: float = 6.5, height: float = 4.0):
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    fig.suptitle(title, fontsize="medium")
    return fig, fig.subplots()


def sweep_figures(camp, fmt: str = "png") -> list[Path]:
    """Draw the margin figures of a sweep into ``camp.out/figures``; returns the files written."""
    records = [r for r in camp.records() if r.get("outcome") == "finished"]
    if not records:
        return []
    blobs = []
    params = dict(list(_numeric_params(records).items())[:MAX_PARAMS])
    for metric in margin_metrics(records):
        y = np.array([float(r["metrics"].get(metric, math.nan)) for r in records])
        ok = np.isfinite(y)
        if not ok.any():
            continue
        fail = ok & (y < 0.0)
        label = f"{camp.model}: {metric} over {int(ok.sum())} runs ({int(fail.sum())} below 0)"
        for pname, xs in params.items():
            x = np.array(xs)
            fig, ax = _figure(label)
            ax.scatter(x[ok & ~fail], y[ok & ~fail], s=14, color=C_RUN, label="run")
            if fail.any():
                ax.scatter(x[fail], y[fail], s=22, color=C_FAIL, marker="x", label="run below the guarantee")
            ax.axhline(0.0, color=C_BOUND, ls="--", lw=1.0, label="guarantee (margin 0)")
            ax.set_xlabel(pname)
            ax.set_ylabel(metric)
            ax.legend(fontsize="small")
            blobs.append((f"margin_{metric}_vs_{pname.replace('[', '').replace(']', '')}", fig))
        fig, ax = _figure(label)
        ax.hist(y[ok], bins=min(BINS, max(5, int(ok.sum()) // 3)), color=C_RUN)
        ax.axvline(0.0, color=C_BOUND, ls="--", lw=1.0, label="guarantee (margin 0)")
        ax.set_xlabel(metric)
        ax.set_ylabel("runs")
        ax.legend(fontsize="small")
        blobs.append((f"margin_{metric}_histogram", fig))
    return _write(camp.out / "figures", blobs, fmt)


def falsification_figure(result: Mapping, out_dir: Path, baseline: Mapping | None = None,
                         fmt: str = "png") -> list[Path]:
    """The search history (``falsification.json``'s ``best_so_far``), with a baseline's if given."""
    fig, ax = _figure(f"{result['model']}: smallest {result['objective']} found")
    for res, color, name in ((result, C_RUN, result["method"]), (baseline, "tab:orange", None)):
        if res is None:
            continue
        best = np.array([v if math.isfinite(v) else np.nan for v in res["best_so_far"]], float)
        ax.plot(np.arange(1, best.size + 1), best, color=color, label=name or res["method"])
    ax.axhline(0.0, color=C_BOUND, ls="--", lw=1.0, label="guarantee (margin 0)")
    ax.set_xlabel("runs")
    ax.set_ylabel(f"best {result['objective']} so far")
    ax.legend(fontsize="small")
    return _write(Path(out_dir), [("falsification_history", fig)], fmt)


def _write(out_dir: Path, blobs, fmt: str) -> list[Path]:
    rendered = [(out_dir / f"{stem}.{fmt}", render(fig, fmt)) for stem, fig in blobs]   # all drawn first
    for path, blob in rendered:
        atomic_write(path, blob)
    return [p for p, _ in rendered]

