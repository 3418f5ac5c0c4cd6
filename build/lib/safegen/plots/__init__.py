"""Figures of a finished run (``safegen plot``), each mirroring a figure of Cong Li's dissertation.

A run is the folder ``safegen run`` writes (``trajectory.csv`` with the columns of
:func:`safegen.results.columns` and ``summary.json``).  :func:`load_run` reads and checks it into a
:class:`RunData`; the model's controller family (``model.controller.name``, :data:`FAMILIES`) names the
module of its chapter, whose ``plots(model)`` lists the :class:`Plot` s of that model: the dissertation
figure each one mirrors (``Fig. 2.4`` for the section the model reproduces, ``as Fig. 2.4`` for the same
layout on another section's model, or the equation/algorithm a diagnostic figure shows) and the function
that draws it from the run.

Figures are :class:`matplotlib.figure.Figure` objects on an Agg canvas: no pyplot, no global state, no
display needed.  ``trajectory.csv`` may hold only every ``log_every``-th control sample; the monitors of
``summary.json`` saw every sample (and, for ``fine`` monitors, every RK4 sub-step), so figures draw the
extremes the logged samples miss (:func:`hidden_extremes`, :func:`minimum_marker`): no event is hidden
by the decimation.

Modules: ``ch2_blf`` (Ch. 2), ``ch3_issblf`` (Ch. 3), ``ch4_cbf`` (Ch. 4), ``ch5_rsrl`` (Ch. 5),
``ch67_adp`` (Ch. 6-7).  ``docs/figures.md`` lists what each model gets.
"""
from __future__ import annotations

import io
import json
import re
import warnings
from dataclasses import dataclass
from importlib import import_module
from pathlib import Path
from typing import Callable, Sequence

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PatchCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from ..errors import ParameterError, ResultError, SafegenError
from ..results import atomic_write, columns as model_columns, read_csv

#: output formats of ``safegen plot --format``
FORMATS = ("png", "svg", "pdf")
#: raster resolution of PNG output [dots per inch]
DPI = 110
#: figure width [in] and height of one row of panels [in]; the title takes TITLE_HEIGHT
FIG_WIDTH, PANEL_HEIGHT, TITLE_HEIGHT = 7.5, 2.1, 0.8
#: no figure is lower than this [in] (a single panel under a three-line title)
MIN_HEIGHT = 4.0
#: a vector with more entries than this gets one legend entry for all of them
LEGEND_MAX = 10
#: a true extreme (summary.json) is drawn when it lies beyond the logged samples' range by more than this
#: fraction of that range (less is not visible on the figure)
EXTREME_VISIBLE = 0.01
#: a signal spanning less than this fraction of its bounds' range gets an inset at its own scale
ZOOM_RATIO = 0.05
#: most obstacle-free boxes drawn for a tube around a path (the logged samples are thinned to this)
TUBE_BOXES = 1500

#: controller family (``model.controller.name``) -> the module of its chapter's figures
FAMILIES = {
    "cl_blf": "ch2_blf",
    "iss_blf": "ch3_issblf",
    "iss_blf_quadrotor": "ch3_issblf",
    "cbf_qp": "ch4_cbf",
    "ilcbf": "ch4_cbf",
    "rsrl": "ch5_rsrl",
    "iadp": "ch67_adp",
    "iadp_track": "ch67_adp",
    "iadp_track_quadrotor": "ch67_adp",
}

# colours: measured/executed, reference/planned, bounds, sets, extremes
C_RUN, C_REF, C_BOUND, C_SET, C_EXTREME, C_EVENT = "tab:blue", "tab:orange", "tab:red", "#cfe8cf", "black", "grey"


# ====================================================================== run data
class RunData:
    """One run: the logged rows, split by the sections of :func:`safegen.results.columns` (names repeat
    across sections, e.g. the state ``qd1`` and the reference ``qd1``), its summary and its parameters."""

    def __init__(self, model, cols: list[str], data: np.ndarray, summary: dict, values: dict, path: Path):
        self.model, self.columns, self.data, self.summary, self.values, self.path = \
            model, cols, data, summary, values, Path(path)
        p, s, c = model.plant, model.scenario, model.controller
        sections = (("time", (("t", 1),)), ("state", tuple((n, 1) for n in p.state_names)),
                    ("input", tuple((n, 1) for n in p.input_names)), ("ref", tuple((n, 1) for n in s.ref_names)),
                    ("signal", tuple(s.signal_layout())), ("log", tuple((g.name, g.size) for g in c.log_signals)))
        self._index: dict[tuple[str, str], tuple[int, int]] = {}
        off = 0
        for sec, items in sections:
            for name, size in items:
                self._index[(sec, name)] = (off, size)
                off += size

    # ---- columns
    def _block(self, section: str, name: str) -> np.ndarray:
        if (section, name) not in self._index:
            raise ResultError(f"{self.model.name}: the run logs no {section} {name!r}")
        o, n = self._index[(section, name)]
        return self.data[:, o:o + n]

    def has(self, section: str, name: str) -> bool:
        return (section, name) in self._index

    @property
    def t(self) -> np.ndarray:
        return self.data[:, 0]

    def state(self, name: str) -> np.ndarray:
        return self._block("state", name)[:, 0]

    def states(self, names: Sequence[str]) -> np.ndarray:
        return np.stack([self.state(n) for n in names], axis=1)

    def inputs(self) -> np.ndarray:
        return np.stack([self._block("input", n)[:, 0] for n in self.model.plant.input_names], axis=1)

    def ref(self, name: str) -> np.ndarray:
        return self._block("ref", name)[:, 0]

    def signal(self, name: str) -> np.ndarray:
        """A scenario signal (evaluated on the true plant state), rows x entries."""
        return self._block("signal", name)

    def log(self, name: str) -> np.ndarray:
        """A controller log (``state.<name>`` of the runtime), rows x entries."""
        return self._block("log", name)

    # ---- parameters and summary
    def param(self, name: str) -> np.ndarray:
        return np.asarray(self.values[name], float).reshape(-1)

    def scalar(self, name: str) -> float:
        return float(self.param(name)[0])

    def metric(self, key: str, default=None):
        return self.summary.get("metrics", {}).get(key, default)

    def monitor(self, name: str) -> dict | None:
        return self.summary.get("metrics", {}).get("monitors", {}).get(name)

    def monitors_of(self, signal: str) -> list[tuple[object, dict]]:
        """(declaration, summary entry) of every scenario monitor that watches ``signal``."""
        out = []
        for mon in self.model.scenario.monitors:
            got = self.monitor(mon.name)
            if mon.signal == signal and got is not None:
                out.append((mon, got))
        return out

    @property
    def log_every(self) -> int:
        return int(self.scalar("log_every")) if "log_every" in self.values else 1

    @property
    def decimated(self) -> bool:
        return self.log_every > 1

    @property
    def caption(self) -> str:
        s = self.summary
        logged = (f"\nevery {self.log_every}th control sample logged; black dotted lines: extremes between "
                  "logged samples (summary.json)" if self.decimated else "; every control sample logged")
        return (f"{self.model.name} ({self.model.section}), {s.get('backend', '?')} backend, "
                f"{float(s.get('duration', self.t[-1])):g} s, {s.get('steps', '?')} steps, status "
                f"{s.get('status', '?')}{logged}")


def load_run(model, run_dir: Path) -> RunData:
    """Read and check ``run_dir``: both files present and readable, the summary of ``model``, the CSV with
    exactly the columns of :func:`safegen.results.columns` (so not another model's, nor an older layout)."""
    run_dir = Path(run_dir)
    csv, sj = run_dir / "trajectory.csv", run_dir / "summary.json"
    redo = f"`safegen run {model.name} --out {run_dir}` writes it"
    for f in (csv, sj):
        if not f.is_file():
            raise ResultError(f"{f} does not exist: {redo}")
    try:
        summary = json.loads(sj.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ResultError(f"{sj} is not readable JSON ({exc}); {redo} again") from None
    if not isinstance(summary, dict) or not isinstance(summary.get("metrics"), dict):
        raise ResultError(f"{sj} is not a summary of `safegen run` (no metrics); {redo} again")
    other = summary.get("model")
    if other != model.name:
        raise ResultError(f"{sj} is a run of {other!r}, not of {model.name}: plot it with "
                          f"`safegen plot {other} --run {run_dir}`, or {redo}")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")          # numpy warns about a file without data rows
            cols, data = read_csv(csv)
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ResultError(f"{csv} is corrupt or truncated ({str(exc).splitlines()[0]}); {redo} again") from None
    expected = model_columns(model)
    if cols != expected:
        i = next((k for k, (a, b) in enumerate(zip(cols, expected)) if a != b), min(len(cols), len(expected)))
        got = cols[i] if i < len(cols) else "(none)"
        want = expected[i] if i < len(expected) else "(none)"
        raise ResultError(f"{csv} does not have the columns of {model.name}: {len(cols)} columns, expected "
                          f"{len(expected)}; column {i + 1} is {got!r}, expected {want!r} (a run of another model "
                          f"or of an older safegen); {redo} again")
    if data.shape[0] == 0 or data.shape[1] != len(expected):
        raise ResultError(f"{csv} has no data rows: the run ended with status {summary.get('status')!r} after "
                          f"{summary.get('steps')} steps, before its first logged sample; nothing to plot")
    try:
        values = model.param_set.resolve(summary.get("params") or {})
    except SafegenError as exc:
        raise ResultError(f"{sj}: its parameters do not fit {model.name} ({exc}); {redo} again") from None
    return RunData(model, cols, data, summary, values, run_dir)


def find_run(model_name: str, root: Path = Path("runs")) -> Path:
    """The default run folder: ``runs/MODEL/c``, else ``runs/MODEL/python`` (whichever holds a
    ``trajectory.csv``); a ResultError naming the command that makes one if neither does."""
    tried = [Path(root) / model_name / b for b in ("c", "python")]
    for d in tried:
        if (d / "trajectory.csv").is_file():
            return d
    raise ResultError(f"no run of {model_name} in {tried[0]} or {tried[1]}: `safegen run {model_name}` makes one "
                      f"(or give the folder of a run with --run DIR)")


# ======================================================================= plots
@dataclass(frozen=True)
class Plot:
    """One figure of a model: ``ref`` is the dissertation figure it mirrors (``Fig. 2.4``; ``as Fig. 2.4``
    when the model's section has no such figure and the layout is borrowed) or the equation/algorithm it
    shows (``(3.28)``, ``Alg. 1``); ``name`` the stable part of its file name; ``draw(run, plot)`` makes it."""

    ref: str
    name: str
    title: str
    draw: Callable[["RunData", "Plot"], Figure]

    @property
    def heading(self) -> str:
        return f"{self.ref}: {self.title}"

    @property
    def stem(self) -> str:
        """File name without extension, e.g. ``fig-2-4-tracking-errors``, ``eq-3-28-tde-signals``."""
        r = self.ref.removeprefix("as ").strip()
        if r.startswith("("):
            r = "eq " + r
        return f"{re.sub(r'[^a-z0-9]+', '-', r.lower()).strip('-')}-{self.name}"


def plots_for(model) -> list[Plot]:
    """The figures of ``model``: those of its controller family's chapter module."""
    family = model.controller.name
    if family not in FAMILIES:
        raise ResultError(f"{model.name}: no figures are declared for the controller family {family!r}")
    plots = import_module(f"{__name__}.{FAMILIES[family]}").plots(model)
    stems = [p.stem for p in plots]
    if len(set(stems)) != len(stems):
        raise AssertionError(f"{model.name}: two figures share a file name: {stems}")
    return plots


def draw_all(run: RunData) -> list[tuple[Plot, Figure]]:
    """Every figure of the run's model, drawn (a figure that cannot be drawn from these files is a
    ResultError naming it)."""
    out = []
    for p in plots_for(run.model):
        try:
            out.append((p, p.draw(run, p)))
        except SafegenError:
            raise
        except Exception as exc:      # noqa: BLE001  (any failure of one figure: name it, keep the cause)
            raise ResultError(f"{run.model.name}: figure {p.stem} ({p.ref}) cannot be drawn from {run.path}: "
                              f"{type(exc).__name__}: {exc}") from exc
    return out


def render(fig: Figure, fmt: str) -> bytes:
    """The figure as PNG/SVG/PDF bytes, without time stamps (the same run gives the same file)."""
    if fmt not in FORMATS:
        raise ParameterError(f"unknown figure format {fmt!r}: one of {', '.join(FORMATS)}")
    meta = {"png": {"Software": None}, "svg": {"Date": None}, "pdf": {"CreationDate": None}}[fmt]
    buf = io.BytesIO()
    with matplotlib.rc_context({"svg.hashsalt": "safegen"}):
        fig.savefig(buf, format=fmt, dpi=DPI, metadata=meta)
    return buf.getvalue()


def plot_run(model, run_dir: Path, out_dir: Path | None = None, fmt: str = "png") -> list[Path]:
    """Draw every figure of the run in ``run_dir`` and write them to ``out_dir`` (default
    ``run_dir/figures``) as ``<stem>.<fmt>``.  Everything is drawn and rendered before the first file is
    written, and each file is written atomically: on any error no figure file is lost or half-written."""
    if fmt not in FORMATS:
        raise ParameterError(f"unknown figure format {fmt!r}: one of {', '.join(FORMATS)}")
    run = load_run(model, run_dir)
    out_dir = Path(out_dir) if out_dir is not None else Path(run_dir) / "figures"
    blobs = [(out_dir / f"{p.stem}.{fmt}", render(fig, fmt)) for p, fig in draw_all(run)]
    for path, blob in blobs:
        atomic_write(path, blob)
    return [path for path, _ in blobs]


# ===================================================================== helpers
def figure_ref(figures: dict, layout: dict, section: str, kind: str) -> str:
    """The dissertation figure a plot of ``kind`` mirrors: "Fig. X.Y" when the model's ``section`` has its
    own figure of that kind (``figures[section][kind]``), else "as Fig. X.Y" (the figure whose layout it
    borrows, ``layout[kind]``)."""
    own = figures.get(section, {})
    return f"Fig. {own[kind]}" if kind in own else f"as Fig. {layout[kind]}"


def figure(run: RunData, plot: Plot, nrows: int = 1, ncols: int = 1, *, sharex: bool = True,
           height: float | None = None, width: float = FIG_WIDTH, **subplot_kw):
    """A titled figure with an ``nrows x ncols`` grid of axes (always 2-D); the caption names the model,
    backend, duration, status and the logging."""
    fig = blank_figure(run, plot, width, max(MIN_HEIGHT, height if height is not None
                                             else PANEL_HEIGHT * nrows + TITLE_HEIGHT))
    axes = fig.subplots(nrows, ncols, sharex=sharex, squeeze=False, subplot_kw=subplot_kw or None)
    return fig, axes


def blank_figure(run: RunData, plot: Plot, width: float, height: float) -> Figure:
    """A titled figure on an Agg canvas without axes (for layouts of a grid spec)."""
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    title(fig, run, plot)
    return fig


def title(fig: Figure, run: RunData, plot: Plot) -> None:
    fig.suptitle(f"{plot.heading}\n{run.caption}", fontsize="medium")


def time_axes(axes, used: int | None = None) -> None:
    """A grid of time panels: panels after the first ``used`` (row-major) removed, and the x label
    ``t [s]`` with tick labels on the lowest remaining panel of every column."""
    grid = np.asarray(axes)
    rows, cols = grid.shape
    used = rows * cols if used is None else used
    for k, ax in enumerate(grid.reshape(-1)):
        if k >= used:
            ax.remove()
    for j in range(cols):
        kept = [i for i in range(rows) if i * cols + j < used]
        if kept:
            ax = grid[kept[-1], j]
            ax.set_xlabel("t [s]")
            ax.tick_params(axis="x", labelbottom=True)


def finish(fig: Figure, ncol: int = 1) -> Figure:
    """A legend on every axes that has labelled artists (small, best place)."""
    for ax in fig.axes:
        handles, labels = ax.get_legend_handles_labels()
        if labels and ax.get_legend() is None:
            ax.legend(fontsize="x-small", loc="upper right" if ax.child_axes else "best",
                      ncol=ncol if len(labels) > 4 else 1, framealpha=0.8)
    return fig


def fmt(x) -> str:
    return "n/a" if x is None else f"{float(x):.4g}"


def entry_labels(base: str, n: int, names: Sequence[str] | None = None) -> list[str]:
    """Legend labels of a vector: ``$base_{i}$`` (``base`` in TeX math, e.g. ``\\hat\\theta``) or the given
    names; only the first labelled when the vector is longer than LEGEND_MAX (matplotlib skips labels
    starting with an underscore)."""
    if names is not None and len(names) == n and n <= LEGEND_MAX:
        return list(names)
    if n == 1:
        return [f"${base}$"]
    if n <= LEGEND_MAX:
        return [f"${base}_{{{i + 1}}}$" for i in range(n)]
    return [f"${base}_i$, i = 1..{n}"] + ["_nolegend_"] * (n - 1)


def lines(ax, t, Y, labels, style: str = "-", colors=None, **kw) -> None:
    Y = np.asarray(Y).reshape(len(t), -1)
    for i in range(Y.shape[1]):
        c = None if colors is None else colors[i % len(colors)]
        ax.plot(t, Y[:, i], style, label=labels[i], color=c, **kw)


def bounds(ax, t, lo, hi, label: str, color: str = C_BOUND, style: str = "--") -> None:
    """Lower and upper bound lines (scalars or per-sample arrays), one legend entry."""
    t = np.asarray(t)
    lo_v, hi_v = (np.broadcast_to(np.asarray(b, float), t.shape) for b in (lo, hi))
    ax.plot(t, hi_v, style, color=color, lw=1.2, label=label)
    ax.plot(t, lo_v, style, color=color, lw=1.2)


def hline(ax, y: float, label: str | None, color: str = C_BOUND, style: str = "--") -> None:
    ax.axhline(y, ls=style, color=color, lw=1.0, label=label)


def hidden_extremes(ax, logged: np.ndarray, lo, hi, unit: str, what: str = "", also=()) -> bool:
    """Draw the true extremes ``lo``/``hi`` (summary.json: every control sample, RK4 sub-steps for fine
    monitors) as dotted lines when the logged samples miss them (on ``ax`` and, unlabelled, on the axes
    ``also``, e.g. a zoom inset); True if any was drawn."""
    logged = np.asarray(logged, float)
    finite = logged[np.isfinite(logged)]
    if finite.size == 0:
        return False
    span = max(float(finite.max() - finite.min()), float(np.max(np.abs(finite))), np.finfo(float).tiny)
    drawn = False
    for value, beyond, word in ((lo, lambda v: v < finite.min() - EXTREME_VISIBLE * span, "min"),
                                (hi, lambda v: v > finite.max() + EXTREME_VISIBLE * span, "max")):
        if value is not None and np.isfinite(value) and beyond(value):
            ax.axhline(value, ls=":", color=C_EXTREME, lw=1.0,
                       label=f"{word} {what} between logged samples: {fmt(value)} {unit}".replace("  ", " "))
            for other in also:
                if other is not None:
                    other.axhline(value, ls=":", color=C_EXTREME, lw=1.0)
            drawn = True
    return drawn


def monitor_extremes(ax, run: RunData, signal: str, entry: int, logged: np.ndarray, unit: str, also=()) -> None:
    """:func:`hidden_extremes` of entry ``entry`` of ``signal`` from the monitors watching it."""
    for _, mon in run.monitors_of(signal)[:1]:
        lo, hi = mon.get("min", [None])[entry], mon.get("max", [None])[entry]
        hidden_extremes(ax, logged, lo, hi, unit, also=also)


def violations_text(run: RunData, signal: str) -> str:
    """``"0 violations (performance_violations)"``-style text of the monitors on ``signal``."""
    parts = []
    for mon, got in run.monitors_of(signal):
        n = int(got.get("violations", 0)) + int(got.get("fine_violations", 0))
        parts.append(f"{mon.name}: {n}" if mon.name.endswith("violations") else f"{mon.name} monitor: {n} violations")
    return "; ".join(parts)


def zoom_inset(ax, t, y, lo: float, hi: float, ylabel: str):
    """An inset with ``y`` at its own scale when it spans less than ZOOM_RATIO of [lo, hi] (a tracking
    error far inside its bounds is otherwise a flat line); the inset axes, or None."""
    y = np.asarray(y, float)
    finite = y[np.isfinite(y)]
    if finite.size == 0 or float(finite.max() - finite.min()) >= ZOOM_RATIO * abs(hi - lo):
        return None
    ins = ax.inset_axes([0.14, 0.1, 0.36, 0.34])
    ins.plot(t, y, color=C_RUN, lw=0.8)
    ins.set_ylabel(ylabel, fontsize="xx-small", labelpad=1)
    ins.set_xlabel("t [s]", fontsize="xx-small", labelpad=1)
    ins.set_title("zoom", fontsize="xx-small", pad=2)
    ins.tick_params(labelsize="xx-small", pad=1)
    ins.yaxis.get_offset_text().set_fontsize("xx-small")
    ins.locator_params(nbins=4)
    return ins


def needs_log_panel(y, true_min) -> bool:
    """A barrier coming closer to 0 than ZOOM_RATIO of its largest value is also drawn on a log scale."""
    y = np.asarray(y, float)
    top = float(np.nanmax(np.abs(y))) if np.any(np.isfinite(y)) else 0.0
    low = min(float(np.nanmin(y)), true_min if true_min is not None else np.inf)
    return top > 0 and abs(low) < ZOOM_RATIO * top


def log_panel(ax, t, y, true_min, unit: str, what: str) -> None:
    """``y`` on a symmetric-log scale whose linear part is below the smallest positive value, so a
    barrier's approach to 0 (and a crossing) is visible; the true minimum dotted."""
    y = np.asarray(y, float)
    pos = np.abs(y[np.isfinite(y) & (y != 0)])
    floor = float(pos.min()) if pos.size else 1.0
    if true_min is not None and true_min != 0:
        floor = min(floor, abs(true_min))
    positive = bool(np.all(y[np.isfinite(y)] > 0)) and (true_min is None or true_min > 0)
    ax.plot(t, y, color=C_RUN, label=f"{what} ({'log' if positive else 'symmetric log'} scale)")
    if not positive:
        ax.axhline(0.0, ls="--", color=C_BOUND, lw=1.0, label="0")
    if true_min is not None and np.isfinite(true_min):
        ax.axhline(true_min, ls=":", color=C_EXTREME, lw=1.0, label=f"min over the run: {fmt(true_min)} {unit}")
    if positive:
        ax.set_yscale("log")
    else:
        ax.set_yscale("symlog", linthresh=floor / 2)
    ax.set_ylabel(f"{what} [{unit}]")


def minimum_marker(ax, t, y, true_min, unit: str, what: str) -> None:
    """Mark the smallest logged value and draw the run's true minimum (summary.json, every step or
    sub-step) as a dotted line with its value: the safety margin is never hidden by the logging."""
    y = np.asarray(y, float)
    if np.any(np.isfinite(y)):
        k = int(np.nanargmin(y))
        ax.plot([t[k]], [y[k]], "v", color=C_EXTREME, ms=6, label=f"smallest logged {what}: {fmt(y[k])} {unit}")
    if true_min is not None and np.isfinite(true_min):
        ax.axhline(true_min, ls=":", color=C_EXTREME, lw=1.0,
                   label=f"min {what} over the run (summary.json): {fmt(true_min)} {unit}")


def event_lines(ax, run: RunData, times: Sequence[tuple[str, str]] = ()) -> None:
    """Vertical lines at the scenario's events (parameter changes) and at the named time parameters
    ``times`` = ((param, label), ...) that fall inside the run."""
    t0, t1 = float(run.t[0]), float(run.t[-1])
    items, current = [], {}
    for ev in sorted(run.model.scenario.events, key=lambda e: run.scalar(e.time)):
        before = current.get(ev.target, run.param(ev.target))
        after = run.param(ev.value)
        current[ev.target] = after
        if not np.array_equal(before, after):       # an event that changes nothing is not drawn
            items.append((ev.time, f"{ev.target} := {ev.value}"))
    at: dict[float, list[str]] = {}
    for pname, label in items + list(times):
        if pname in run.values and t0 <= run.scalar(pname) <= t1:
            at.setdefault(run.scalar(pname), []).append(label)
    for te, labels in sorted(at.items()):
        ax.axvline(te, ls="-.", color=C_EVENT, lw=0.9, label=f"t = {te:g} s: {'; '.join(labels)}")


def circles(ax, centres, radii, label: str, face: str = "#d9a0a0", edge: str = "darkred", style: str = "-",
            fill: bool = True) -> None:
    """Circles (obstacles, sets) of the given centres (k x 2) and radii; one legend entry."""
    centres = np.asarray(centres, float).reshape(-1, 2)
    radii = np.asarray(radii, float).reshape(-1)
    patches = [Circle((c[0], c[1]), r) for c, r in zip(centres, radii) if r > 0]
    if not patches:
        return
    coll = PatchCollection(patches, facecolor=face if fill else "none", edgecolor=edge, linestyle=style, lw=1.0,
                           zorder=1)
    ax.add_collection(coll)
    ax.plot([], [], "o" if fill else "o", mfc=face if fill else "none", mec=edge, label=label)


def boxes(ax, lower, upper, label: str, face: str = "#d9a0a0", edge: str = "darkred") -> None:
    """Axis-aligned boxes with corners ``lower`` and ``upper`` (k x 2 each); one legend entry."""
    lower, upper = np.asarray(lower, float).reshape(-1, 2), np.asarray(upper, float).reshape(-1, 2)
    patches = [Rectangle((a[0], a[1]), b[0] - a[0], b[1] - a[1]) for a, b in zip(lower, upper)]
    ax.add_collection(PatchCollection(patches, facecolor=face, edgecolor=edge, lw=0.8, zorder=1))
    ax.plot([], [], "s", mfc=face, mec=edge, label=label)


def tube(ax, centre: np.ndarray, lo, hi, label: str, color: str = C_SET) -> None:
    """The union of the boxes centre_k + [-lo, hi] (per coordinate) along a path: a set such as
    C = p_d +- buffer drawn in the plane.  The path's samples are thinned to TUBE_BOXES boxes."""
    centre = np.asarray(centre, float).reshape(-1, 2)
    stride = max(1, int(np.ceil(centre.shape[0] / TUBE_BOXES)))
    pts = centre[::stride]
    lo, hi = np.broadcast_to(np.asarray(lo, float), (2,)), np.broadcast_to(np.asarray(hi, float), (2,))
    patches = [Rectangle((p[0] - lo[0], p[1] - lo[1]), lo[0] + hi[0], lo[1] + hi[1]) for p in pts]
    ax.add_collection(PatchCollection(patches, facecolor=color, edgecolor="none", zorder=0))
    ax.plot([], [], "s", color=color, ms=8, label=label)


def xy_axes(ax, unit: str = "m", names: tuple[str, str] = ("x", "y")) -> None:
    ax.set_xlabel(f"{names[0]} [{unit}]")
    ax.set_ylabel(f"{names[1]} [{unit}]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()


def start_goal(ax, start, goal=None, goal_radius: float | None = None) -> None:
    ax.plot([start[0]], [start[1]], "o", color="green", ms=6, label="start", zorder=5)
    if goal is not None:
        ax.plot([goal[0]], [goal[1]], "*", color="gold", mec="k", ms=12, label="goal", zorder=5)
        if goal_radius:
            ax.add_patch(Circle((goal[0], goal[1]), goal_radius, fill=False, ls=":", color="k"))


def grid_shape(n: int, max_rows: int = 4) -> tuple[int, int]:
    """Rows and columns of panels for ``n`` per-entry panels."""
    if n <= max_rows:
        return n, 1
    return int(np.ceil(n / 2)), 2
