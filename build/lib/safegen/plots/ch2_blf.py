"""Chapter 2 (``cl_blf``: TF-CL estimation + asymmetric-BLF backstepping) figures.

* parameter estimate theta_hat against theta* and the error theta_tilde (Fig. 2.2; Fig. 2.5 with the
  parameter jump of Sec. 2.5.2): theta* is the plant's true parameter after the scenario's events
  (``ClBlfController.true_theta_at``, the value the metrics use);
* joint angles q against the reference y_d and the safety set k_c < q < k_d (2.7) (Fig. 2.3, 2.6);
* tracking errors e1 = q - y_d against the asymmetric performance set -k_a < e1 < k_b (2.8) and the
  torque tau (2.42) (Fig. 2.4, 2.7; Fig. 2.8 for the LSR experiment of Sec. 2.6);
* the history stack of Algorithm 1: rank and eigenvalues of sum_j Yf_j^T Yf_j, whose full rank is
  Assumption 2.2 (no dissertation figure).
"""
from __future__ import annotations

import numpy as np

from . import (figure_ref, PANEL_HEIGHT, TITLE_HEIGHT, C_BOUND, C_REF, C_RUN, Plot, RunData, bounds, entry_labels, event_lines, figure, finish,
               fmt, grid_shape, hline, lines, monitor_extremes, time_axes, violations_text, zoom_inset)

#: the figure each section of chapter 2 has for each kind; another section's model borrows Sec. 2.5.1's
FIGURES = {
    "Sec. 2.5.1": {"estimate": "2.2", "angles": "2.3", "errors": "2.4"},
    "Sec. 2.5.2": {"estimate": "2.5", "angles": "2.6", "errors": "2.7"},
    "Sec. 2.6": {"errors": "2.8"},
}
LAYOUT = FIGURES["Sec. 2.5.1"]
ANGLE, TORQUE, PARAM = "rad", "N m", "SI units per entry"
#: error panels are taller: they carry an inset at the error's own scale
ERROR_PANEL_HEIGHT = 1.3 * PANEL_HEIGHT


def ref(model, kind: str) -> str:
    return figure_ref(FIGURES, LAYOUT, model.section, kind)


def plots(model) -> list[Plot]:
    return [
        Plot(ref(model, "estimate"), "parameter-estimate", "parameter estimate theta_hat vs theta* (2.41)", estimate),
        Plot(ref(model, "angles"), "joint-angles", "joint angles, reference and safety set (2.7)", angles),
        Plot(ref(model, "errors"), "tracking-errors", "tracking errors, performance bounds (2.8) and torque (2.42)",
             errors),
        Plot("Alg. 1", "history-stack", "history stack: rank and eigenvalues of sum Yf_j^T Yf_j (Assumption 2.2)",
             stack),
    ]


def true_theta(run: RunData) -> np.ndarray:
    """theta*(t) at every logged sample (rows x m), after the scenario's events."""
    c = run.model.controller
    return np.stack([c.true_theta_at(run.model, run.values, float(t)) for t in run.t])


def estimate(run: RunData, plot: Plot):
    """Fig. 2.2 / 2.5: theta_hat (solid) and theta* (dashed, same colour), theta_tilde = theta_hat - theta*,
    and ||theta_tilde|| / ||theta*||."""
    m = run.model.controller.m
    t, th, ts = run.t, run.log("theta_hat"), true_theta(run)
    fig, ax = figure(run, plot, 3)
    colors = [f"C{i % 10}" for i in range(m)]
    lines(ax[0, 0], t, th, entry_labels(r"\hat\theta", m), colors=colors)
    lines(ax[0, 0], t, ts, ["_nolegend_"] * m, style="--", colors=colors, lw=0.9)
    ax[0, 0].plot([], [], "k--", lw=0.9, label=r"$\theta^*$ (dashed, same colour)")
    ax[0, 0].set_ylabel(rf"$\hat\theta$, $\theta^*$ [{PARAM}]")
    lines(ax[1, 0], t, th - ts, entry_labels(r"\tilde\theta", m), colors=colors)
    ax[1, 0].set_ylabel(rf"$\tilde\theta = \hat\theta - \theta^*$ [{PARAM}]")
    rel = np.linalg.norm(th - ts, axis=1) / np.maximum(np.linalg.norm(ts, axis=1), np.finfo(float).tiny)
    ax[2, 0].plot(t, rel, color=C_RUN, label=rf"$\|\tilde\theta\| / \|\theta^*\|$, final {fmt(rel[-1])}")
    ax[2, 0].set_ylabel(r"relative error [-]")
    for a in ax[:, 0]:
        event_lines(a, run)
    time_axes(ax)
    return finish(fig, ncol=3)


def angles(run: RunData, plot: Plot):
    """Fig. 2.3 / 2.6: each joint's q against y_d and the safety set (2.7)."""
    n = run.model.controller.n
    rows, cols = grid_shape(n)
    fig, ax = figure(run, plot, rows, cols, width=7.5 if cols == 1 else 11.0)
    t, q = run.t, run.signal("q")
    kc, kd = run.param("kc"), run.param("kd")
    for i in range(n):
        a = ax.reshape(-1)[i]
        a.plot(t, q[:, i], color=C_RUN, label=f"$q_{i + 1}$")
        a.plot(t, run.ref(run.model.scenario.ref_names[i]), "--", color=C_REF, label=f"$y_{{d,{i + 1}}}$")
        bounds(a, t, kc[i], kd[i], "safety set (2.7): $k_c$, $k_d$")
        monitor_extremes(a, run, "q", i, q[:, i], ANGLE)
        event_lines(a, run)
        a.set_ylabel(f"$q_{i + 1}$ [{ANGLE}]")
        a.set_title(f"joint {i + 1}; {violations_text(run, 'q')}", fontsize="small")
    time_axes(ax, n)
    return finish(fig)


def errors(run: RunData, plot: Plot):
    """Fig. 2.4 / 2.7 / 2.8: each joint's e1 against -k_a, k_b (2.8); last panel the torque (2.42)."""
    n = run.model.controller.n
    rows, cols = grid_shape(n + 1)
    fig, ax = figure(run, plot, rows, cols, width=7.5 if cols == 1 else 11.0,
                     height=ERROR_PANEL_HEIGHT * rows + TITLE_HEIGHT)
    t, e1 = run.t, run.signal("e1")
    ka, kb = run.param("ka"), run.param("kb")
    flat = ax.reshape(-1)
    for i in range(n):
        a = flat[i]
        a.plot(t, e1[:, i], color=C_RUN, label=f"$e_{{1,{i + 1}}}$")
        bounds(a, t, -ka[i], kb[i], "performance set (2.8): $-k_a$, $k_b$")
        hline(a, 0.0, None, color="k", style="-")
        ins = zoom_inset(a, t, e1[:, i], -ka[i], kb[i], f"$e_{{1,{i + 1}}}$ [{ANGLE}]")
        monitor_extremes(a, run, "e1", i, e1[:, i], ANGLE, also=(ins,))
        event_lines(a, run)
        a.set_ylabel(f"$e_{{1,{i + 1}}}$ [{ANGLE}]")
        a.set_title(f"joint {i + 1}; {violations_text(run, 'e1')}", fontsize="small")
    a = flat[n]
    u = run.inputs()
    lines(a, t, u, entry_labels(r"\tau", n))
    lim = run.model.command_limits
    if lim is not None:
        bounds(a, t, np.min(lim.cmd_min), np.max(lim.cmd_max), f"actuator limits ({lim.unit})", color=C_BOUND,
               style=":")
        steps = run.metric("command_limited_steps")
        if steps is not None:
            a.set_title(f"command_limited_steps: {steps}", fontsize="small")
    a.set_ylabel(rf"$\tau$ [{TORQUE}]")
    time_axes(ax, n + 1)
    return finish(fig, ncol=2)


def stack(run: RunData, plot: Plot):
    """Algorithm 1: samples and rank of the history stack (full rank m is Assumption 2.2), lambda_min and
    lambda_max of sum_j Yf_j^T Yf_j (the excitation the update law (2.41) sees)."""
    c = run.model.controller
    t = run.t
    fig, ax = figure(run, plot, 2)
    a = ax[0, 0]
    a.step(t, run.log("stack_rank")[:, 0], where="post", color=C_RUN, label="rank")
    a.step(t, run.log("stack_count")[:, 0], where="post", color=C_REF, label="samples in the stack")
    hline(a, c.m, f"m = {c.m} (full rank, Assumption 2.2)", color=C_BOUND)
    a.set_ylabel("count [-]")
    a = ax[1, 0]
    lmin, lmax = run.log("stack_lmin")[:, 0], run.log("stack_lmax")[:, 0]
    a.plot(t, lmin, color=C_RUN, label=r"$\lambda_{min}$")
    a.plot(t, lmax, color=C_REF, label=r"$\lambda_{max}$")
    if np.any(lmin > 0) and np.all(lmax[lmax != 0] > 0):
        a.set_yscale("log")
    final = run.metric("stack_min_singular_value")
    if final is not None:
        a.set_title(f"final sqrt(lambda_min) = {fmt(final)}; stack rank {run.metric('stack_rank')}",
                    fontsize="small")
    a.set_ylabel(r"eigenvalue [$Y_f$ units$^2$]")
    for x in ax[:, 0]:
        event_lines(x, run)
    time_axes(ax)
    return finish(fig)
