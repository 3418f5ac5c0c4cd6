"""Chapter 5 (``rsrl``: off-policy risk-sensitive single-critic RL with experience replay) figures.

* the critic weights W(t) against W* where the model declares it (Fig. 5.4: V* = 0.5 x1^2 + x2^2 of the
  benchmark gives W* = [0.5, 0, 1]; Fig. 5.5 right, Fig. 5.6), with the experience buffer's rank and
  lambda_min(B) (Assumption 5.5);
* the states against the constraint set: the phase plot x1-x2 with the circle x1^2 + x2^2 < state_bound
  of (5.8) (Fig. 5.5), the monitored x1^2 + x2^2 with its maximum over every sample, u(t) against the
  input bound beta (5.2);
* the tracking errors e = x - x_r against the prescribed-performance function rho(t) and the barrier
  alpha_i rho_i(t) of the PP penalty (Fig. 5.7), e_i / rho_i against the monitored level.

The chapter-6 baselines ZSADP (6.57) and TADP (6.58) use this controller on the pendulum; they get the
chapter-6 figures (``ch67_adp.pendulum_plots``).
"""
from __future__ import annotations

import numpy as np

from . import (C_BOUND, C_REF, C_RUN, PANEL_HEIGHT, TITLE_HEIGHT, Plot, RunData, blank_figure, bounds, circles,
               entry_labels, figure, finish, fmt, hline, lines, monitor_extremes, start_goal, time_axes,
               violations_text, xy_axes)

FIGURES = {
    "Sec. 5.3.1": {"weights": "5.4"},
    "Sec. 5.3.2": {"weights": "5.5", "states": "5.5"},
    "Sec. 5.3.3": {"weights": "5.6", "tracking": "5.7"},
}
LAYOUT = {"weights": "5.4", "states": "5.5", "tracking": "5.7"}
PHASE_WIDTH = 11.0


def ref(model, kind: str) -> str:
    own = FIGURES.get(model.section, {})
    if kind == "weights" and model.section == "Sec. 5.3.3" and "alpha_pp" not in model.param_set:
        return f"as Fig. {own[kind]}"     # Fig. 5.6 is the PP-OTCP case; the quadratic cost borrows its layout
    return f"Fig. {own[kind]}" if kind in own else f"as Fig. {LAYOUT[kind]}"


def tracking(model) -> bool:
    return "rho" in model.scenario.ref_names


def plots(model) -> list[Plot]:
    if model.section.startswith("Sec. 6"):
        from .ch67_adp import pendulum_plots

        return pendulum_plots(model)
    out = [Plot(ref(model, "weights"), "critic-weights", "critic weights W (5.32) and the experience buffer "
                "(Assumption 5.5)", weights)]
    if tracking(model):
        out.append(Plot(ref(model, "tracking"), "tracking-errors", "tracking errors e = x - x_r and the "
                        "prescribed performance rho(t)", tracking_errors))
    else:
        out.append(Plot(ref(model, "states"), "phase-plot", "phase plot, state constraint (5.8) and input bound "
                        "(5.2)", states))
    return out


def state_units(model) -> list[str]:
    """Units of the plant states: the 2-DoF arm's angles and rates, the benchmark's are dimensionless."""
    names = model.plant.state_names
    if names[0].startswith("q"):
        return ["rad" if not n.startswith("qd") else "rad/s" for n in names]
    return ["-"] * len(names)


def input_unit(model) -> str:
    return "N m" if model.plant.input_names[0].startswith("tau") else "-"


def basis_names(model) -> tuple[str, ...]:
    c = model.controller
    basis = c.critic.basis if hasattr(c, "critic") else c.basis
    return tuple(basis.names)


def weights(run: RunData, plot: Plot):
    """Fig. 5.4 / 5.5 / 5.6: W_i(t) (legend: the basis term of each), W* dashed where declared; the
    buffer's samples and rank, lambda_min and lambda_max of B = sum_l Y_l Y_l^T."""
    c = run.model.controller
    N = c.N
    t, W = run.t, run.log("W")
    fig, ax = figure(run, plot, 3, height=PANEL_HEIGHT * 3.4 + TITLE_HEIGHT)
    a = ax[0, 0]
    names = [f"$W_{{{i + 1}}}$: {nm}" for i, nm in enumerate(basis_names(run.model))]
    colors = [f"C{i % 10}" for i in range(N)]
    lines(a, t, W, entry_labels("W", N, names), colors=colors)
    ws = run.metric("weights_reference")
    if ws is not None:
        ws = np.asarray(ws, float)
        for i in range(N):
            a.axhline(ws[i], ls="--", color=colors[i], lw=0.9)
        a.plot([], [], "k--", lw=0.9, label="$W^*$ (dashed, same colour)")
        ttc = run.metric("time_to_converge")
        a.set_title(f"max |W - W*| at the end: {fmt(run.metric('weights_max_abs_error'))}; converged (all within "
                    f"tolerance from then on) at t = {fmt(ttc)} s", fontsize="small")
    else:
        a.set_title(f"no W* declared for this model; weight projections: {run.metric('weight_projections')}",
                    fontsize="small")
    a.set_ylabel("W [-]")
    b = ax[1, 0]
    b.step(t, run.log("buffer_rank")[:, 0], where="post", color=C_RUN, label="rank B")
    b.step(t, run.log("buffer_count")[:, 0], where="post", color=C_REF, label="samples in the buffer")
    hline(b, N, f"N = {N} (full rank, Assumption 5.5)")
    b.set_ylabel("count [-]")
    d = ax[2, 0]
    lmin, lmax = run.log("buffer_lmin")[:, 0], run.log("buffer_lmax")[:, 0]
    d.plot(t, lmax, color=C_REF, label=r"$\lambda_{max}(B)$")
    d.plot(t, lmin, color=C_RUN, label=r"$\lambda_{min}(B)$")
    if np.any(lmin > 0):
        d.set_yscale("symlog", linthresh=float(np.min(lmin[lmin > 0])))
    d.set_ylabel(r"eigenvalue [$Y$ units$^2$]")
    time_axes(ax)
    return finish(fig, ncol=3)


def states(run: RunData, plot: Plot):
    """Fig. 5.5 (left): the phase plot of (x1, x2) with the constraint circle where declared; the states,
    the monitored x1^2 + x2^2 and u(t) against +-beta."""
    m = run.model
    units = state_units(m)
    names = m.plant.state_names
    X = run.states(names)
    fig = blank_figure(run, plot, PHASE_WIDTH, 3 * PANEL_HEIGHT + TITLE_HEIGHT)
    gs = fig.add_gridspec(3, 2, width_ratios=(1.0, 1.4))
    a = fig.add_subplot(gs[:, 0])
    bound = run.scalar("state_bound") if "state_bound" in run.values else None
    if bound is not None:
        circles(a, [[0.0, 0.0]], [np.sqrt(bound)], f"constraint $x_1^2 + x_2^2 < {fmt(bound)}$ (5.8)", fill=False,
                edge=C_BOUND, style="--")
    a.plot(X[:, 0], X[:, 1], color=C_RUN, label="trajectory")
    start_goal(a, X[0])
    a.plot([0.0], [0.0], "+", color="k", ms=10, label="origin")
    xy_axes(a, "", ("$x_1$", "$x_2$"))
    a.set_xlabel(f"$x_1$ ({names[0]}) [{units[0]}]")
    a.set_ylabel(f"$x_2$ ({names[1]}) [{units[1]}]")
    t = run.t
    b = fig.add_subplot(gs[0, 1])
    for i, nm in enumerate(names):
        b.plot(t, X[:, i], label=f"{nm} [{units[i]}]")
    b.set_ylabel(f"x [{', '.join(sorted(set(units)))}]")
    c = fig.add_subplot(gs[1, 1], sharex=b)
    if run.has("signal", "radius_sq"):
        r2 = run.signal("radius_sq")[:, 0]
        c.plot(t, r2, color=C_RUN, label="$x_1^2 + x_2^2$")
        if bound is not None:
            hline(c, bound, "state_bound (5.8)")
        monitor_extremes(c, run, "radius_sq", 0, r2, f"{units[0]}$^2$")
        c.set_title(violations_text(run, "radius_sq"), fontsize="small")
        c.set_ylabel(f"$x_1^2 + x_2^2$ [{units[0]}$^2$]")
    else:
        nrm = np.linalg.norm(X, axis=1)
        c.plot(t, nrm, color=C_RUN, label=r"$\|x\|$")
        c.set_ylabel(rf"$\|x\|$ [{units[0]}]")
        c.set_title(f"final |x| = {fmt(run.metric('final_state_norm'))}", fontsize="small")
    d = fig.add_subplot(gs[2, 1], sharex=b)
    u = run.inputs()
    lines(d, t, u, entry_labels("u", u.shape[1]))
    if "beta" in run.values:
        beta = run.param("beta")
        bounds(d, t, -np.max(beta), np.max(beta), r"input bound $\pm\beta$ (5.2)")
    d.set_title(f"input violations: {run.metric('input_violations')}", fontsize="small")
    d.set_ylabel(f"u [{input_unit(m)}]")
    d.set_xlabel("t [s]")
    return finish(fig)


def tracking_errors(run: RunData, plot: Plot):
    """Fig. 5.7: e_i (positions, velocities) against +-rho(t) (the monitored level ppf_level rho) and the
    PP penalty's barrier +-alpha_i rho(t); below, e_i / rho_i with the monitor's extremes."""
    t = run.t
    e = run.signal("e")
    rho = run.ref("rho")
    level = run.scalar("ppf_level") if "ppf_level" in run.values else 1.0
    alpha = run.param("alpha_pp") if "alpha_pp" in run.values else None
    fig, ax = figure(run, plot, 5, height=PANEL_HEIGHT * 5 + TITLE_HEIGHT)
    units = ["rad", "rad", "rad/s", "rad/s"]
    for i in range(4):
        a = ax[i, 0]
        a.plot(t, e[:, i], color=C_RUN, label=f"$e_{i + 1}$")
        bounds(a, t, -level * rho, level * rho, r"$\pm\rho(t)$ (PPF, monitored)")
        if alpha is not None:
            bounds(a, t, -alpha[i] * rho, alpha[i] * rho, rf"$\pm\alpha_{i + 1}\rho(t)$ (PP barrier)",
                   color="purple", style=":")
        hline(a, 0.0, None, color="k", style="-")
        a.set_ylabel(f"$e_{i + 1}$ [{units[i]}]")
    a = ax[4, 0]
    er = run.signal("e_over_rho")
    lines(a, t, er, entry_labels(r"e/\rho", 4, [f"$e_{i + 1}/\\rho$" for i in range(4)]))
    bounds(a, t, -level, level, "monitored level")
    for i in range(4):
        monitor_extremes(a, run, "e_over_rho", i, er[:, i], "-")
    a.set_title(violations_text(run, "e_over_rho"), fontsize="small")
    a.set_ylabel(r"$e_i / \rho$ [-]")
    time_axes(ax)
    return finish(fig, ncol=2)
