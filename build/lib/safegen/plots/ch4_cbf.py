"""Chapter 4 (``cbf_qp``: known HO-CBF QP (4.15); ``ilcbf``: IL-CBFs from lidar + GD-CLF subgoals, QP (4.12))
figures.

* the planar path from p0 to the goal ball among the obstacles of the scenario declaration (the circle of
  Table 4.1 and the known CBF's circle; the seeded outdoor field of ``lidar.field_numeric``; the maze
  walls), with the subgoals of Algorithm 3 (Fig. 4.5 path; Fig. 4.6 outdoor, Fig. 4.8 maze);
* the commands in the input set |u_i| <= u_max_i (Fig. 4.5: the green rectangle), u against the nominal
  command of (4.15);
* u(t) and alpha*(t) (Fig. 4.7); p(t), v(t), u(t), alpha*(t) (Fig. 4.9);
* the barrier: the true one (the monitor's signal, checked on every RK4 sub-step, its minimum over the run
  from summary.json) and the value the controller sees (known h of (4.15b), or the smallest learned
  IL-CBF (4.10)), with h = 0; alpha(t) from the LP (4.14) against its bounds.
"""
from __future__ import annotations

import numpy as np

from . import (figure_ref, C_BOUND, C_REF, C_RUN, C_SET, PANEL_HEIGHT, TITLE_HEIGHT, Plot, RunData, blank_figure, bounds, boxes, circles,
               figure, finish, fmt, hline, lines, log_panel, minimum_marker, needs_log_panel, start_goal, time_axes, xy_axes)

FIGURES = {
    "Sec. 4.6.1": {"path": "4.5", "inputs": "4.5"},
    "Sec. 4.6.2": {"path": "4.6", "commands": "4.7"},
    "Sec. 4.6.3": {"path": "4.8", "commands": "4.9"},
}
LAYOUT = {"path": "4.5", "inputs": "4.5", "commands": "4.9"}
POS, VEL, ACC = "m", "m/s", "m/s$^2$"
PATH_HEIGHT = 6.0
INPUT_SET_WIDTH = 9.0


def ref(model, kind: str) -> str:
    return figure_ref(FIGURES, LAYOUT, model.section, kind)


def learned(model) -> bool:
    return model.controller.name == "ilcbf"


def plots(model) -> list[Plot]:
    out = [Plot(ref(model, "path"), "path", "path, obstacles and goal" if not learned(model)
                else "path among the obstacles (unknown to the controller), subgoals of Alg. 3", path)]
    if learned(model):
        full = model.section == "Sec. 4.6.3"
        out.append(Plot(ref(model, "commands"), "states-commands-alpha" if full else "commands-alpha",
                        "position, velocity, command and alpha* (4.14)" if full else "command u and alpha* (4.14)",
                        commands))
        out.append(Plot("(4.10)", "barrier", "true barrier (signed distance) and the smallest learned IL-CBF",
                        barrier))
    else:
        out.append(Plot(ref(model, "inputs"), "input-set", "commands in the input set |u_i| <= u_max (4.15)",
                        input_set))
        out.append(Plot("(4.14)", "barrier-alpha", "barrier value h(t) (4.15b) and alpha(t) of the LP (4.14)",
                        barrier))
    return out


# ------------------------------------------------------------------- scenes
def _outdoor(run: RunData, ax) -> None:
    from safegen import lidar
    from safegen.models import ch4_ilcbf

    c = lidar.field_numeric(ch4_ilcbf.OUTDOOR_FIELD, int(run.scalar("seed")), run.param("p0"), run.param("p_d"))
    keep = c[:, 3] > 0.5
    circles(ax, c[keep, :2], c[keep, 2], f"obstacles (seed {int(run.scalar('seed'))})")


def _maze(run: RunData, ax) -> None:
    from safegen.models import ch4_ilcbf

    w = np.asarray(ch4_ilcbf.MAZE_WALLS, float)
    boxes(ax, np.minimum(w[:, :2], w[:, 2:]), np.maximum(w[:, :2], w[:, 2:]), "walls")


def _known_circle(run: RunData, ax) -> None:
    circles(ax, run.param("obstacle_c"), run.param("obstacle_r"), "obstacle (Table 4.1)")
    cc, cr = run.param("cbf_c"), run.param("cbf_r")
    if not (np.allclose(cc, run.param("obstacle_c")) and np.allclose(cr, run.param("obstacle_r"))):
        circles(ax, cc, cr, "known CBF's circle h = 0", fill=False, edge="k", style="--")


#: the obstacle geometry of each scenario (from its declaration: parameters, the seeded field, the walls)
SCENES = {"cbf_reach_avoid": _known_circle, "ilcbf_outdoor": _outdoor, "ilcbf_maze": _maze}


def path(run: RunData, plot: Plot):
    """Fig. 4.5 / 4.6 / 4.8: obstacles, start, goal ball (4.2e), the path; subgoals for the IL-CBF runs."""
    fig, ax = figure(run, plot, 1, sharex=False, height=PATH_HEIGHT)
    a = ax[0, 0]
    scene = SCENES.get(run.model.name)
    if scene is not None:
        scene(run, a)
    p = run.states(["px", "py"])
    if learned(run.model):
        sg = run.log("subgoal")
        keep = np.any(sg != 0.0, axis=1)
        if np.any(keep):
            uniq = np.unique(np.round(sg[keep], 9), axis=0)
            a.plot(uniq[:, 0], uniq[:, 1], "x", color="purple", ms=7, label=f"subgoals (Alg. 3): {len(uniq)}")
    a.plot(p[:, 0], p[:, 1], color=C_RUN, lw=1.2, label="path p")
    start_goal(a, p[0], run.param("p_d"), run.scalar("goal_tol"))
    reached = run.metric("goal_reached")
    a.set_title(f"collisions: {run.metric('collisions')}; goal reached: {reached}; time to goal: "
                f"{fmt(run.metric('time_to_goal'))} s; path length {fmt(run.metric('path_length'))} m",
                fontsize="small")
    xy_axes(a, POS, ("$p_x$", "$p_y$"))
    return finish(fig)


def input_set(run: RunData, plot: Plot):
    """Fig. 4.5 (input panel): the applied commands in the box |u_i| <= u_max_i (green) with the nominal
    command u_nom of (4.15a); below, u(t) and u_nom(t) against +-u_max."""
    fig = blank_figure(run, plot, INPUT_SET_WIDTH, 2 * PANEL_HEIGHT + TITLE_HEIGHT + 1.0)
    gs = fig.add_gridspec(2, 2, width_ratios=(1.0, 1.6))
    a = fig.add_subplot(gs[:, 0])
    umax = run.param("u_max")
    boxes(a, [-umax], [umax], "input set $|u_i| \\leq u_{max}$", face=C_SET, edge="green")
    u, un = run.inputs(), run.log("u_nom")
    a.plot(un[:, 0], un[:, 1], ".", color=C_REF, ms=3, label="nominal $u_{nom}$")
    a.plot(u[:, 0], u[:, 1], ".", color=C_RUN, ms=3, label="applied u (QP)")
    margin = 1.3 * float(np.max(umax))
    a.set_xlim(-margin, margin)
    a.set_ylim(-margin, margin)
    a.set_aspect("equal")
    a.set_xlabel(f"$u_x$ [{ACC}]")
    a.set_ylabel(f"$u_y$ [{ACC}]")
    t = run.t
    for i, nm in enumerate(("x", "y")):
        b = fig.add_subplot(gs[i, 1])
        b.plot(t, u[:, i], color=C_RUN, label=f"$u_{nm}$")
        b.plot(t, un[:, i], "--", color=C_REF, label=f"$u_{{nom,{nm}}}$")
        bounds(b, t, -umax[i], umax[i], r"$\pm u_{max}$", color="green")
        b.set_ylabel(f"$u_{nm}$ [{ACC}]")
        if i == 1:
            b.set_xlabel("t [s]")
    fig.axes[1].set_title(f"braking steps: {run.metric('braking_steps')}; QP infeasible steps: "
                          f"{run.metric('qp_infeasible_steps')}", fontsize="small")
    return finish(fig)


def _alpha_panel(a, run: RunData) -> None:
    t = run.t
    lines(a, t, run.log("alpha"), [r"$\alpha_1$", r"$\alpha_2$"])
    if "alpha_bar" in run.values:
        hline(a, run.scalar("alpha_bar"), r"$\bar\alpha$ (4.14b)")
    if "alpha_min" in run.values:
        hline(a, run.scalar("alpha_min"), r"$\alpha_{min}$", color="grey")
    a.set_ylabel(r"$\alpha$ [-]")


def commands(run: RunData, plot: Plot):
    """Fig. 4.7 (u, alpha*) or Fig. 4.9 (p, v, u, alpha*) of the IL-CBF runs."""
    full = run.model.section == "Sec. 4.6.3"
    n = 4 if full else 2
    fig, ax = figure(run, plot, n)
    t = run.t
    k = 0
    if full:
        a = ax[0, 0]
        lines(a, t, run.states(["px", "py"]), ["$p_x$", "$p_y$"])
        hline(a, run.param("p_d")[0], "goal $p_{d,x}$", color="C0", style=":")
        hline(a, run.param("p_d")[1], "goal $p_{d,y}$", color="C1", style=":")
        a.set_ylabel(f"p [{POS}]")
        a = ax[1, 0]
        lines(a, t, run.states(["vx", "vy"]), ["$v_x$", "$v_y$"])
        vmax = run.param("v_max")
        bounds(a, t, -np.max(vmax), np.max(vmax), r"velocity box $\pm v_{max}$")
        a.set_ylabel(f"v [{VEL}]")
        k = 2
    a = ax[k, 0]
    lines(a, t, run.inputs(), ["$u_x$", "$u_y$"])
    umax = run.param("u_max")
    bounds(a, t, -np.max(umax), np.max(umax), r"input box $\pm u_{max}$")
    a.set_ylabel(f"u [{ACC}]")
    a.set_title(f"braking steps: {run.metric('braking_steps')}; QP fallback steps: "
                f"{run.metric('qp_fallback_steps')}", fontsize="small")
    _alpha_panel(ax[k + 1, 0], run)
    time_axes(ax)
    return finish(fig)


def barrier(run: RunData, plot: Plot):
    """The true barrier (the monitor's signal, its minimum over every RK4 sub-step from summary.json), the
    barrier value the controller sees, h = 0; for the known CBF also alpha(t) of (4.14)."""
    ilc = learned(run.model)
    t = run.t
    true = run.signal("barrier")[:, 0]
    mon = run.monitor("barrier")
    true_min = run.metric("min_barrier", mon["min"][0] if mon else None)
    log = needs_log_panel(true, true_min)
    fig, ax = figure(run, plot, 3 if log else 2)
    a = ax[0, 0]
    unit = POS if ilc else "m$^2$"
    a.plot(t, true, color=C_RUN, label="true barrier: signed distance to the nearest obstacle" if ilc
           else r"true barrier $h = \|p - c\|^2 - r^2$")
    h = run.log("h")[:, 0]
    if ilc:
        k = run.log("n_clusters")[:, 0] > 0
        a.plot(t[k], h[k], ".", color=C_REF, ms=2, label="smallest learned IL-CBF $h_k$ (4.10) (K > 0)")
    else:
        a.plot(t, h, "--", color=C_REF, label="h the controller sees (known CBF)")
    hline(a, 0.0, "h = 0 (collision)")
    minimum_marker(a, t, true, true_min, unit, "true barrier")
    a.set_ylabel(f"h [{unit}]")
    a.set_title(f"collisions: {run.metric('collisions')}; barrier violations (samples + RK4 sub-steps): "
                f"{run.metric('barrier')}", fontsize="small")
    if log:
        log_panel(ax[1, 0], t, true, true_min, unit, "true barrier")
    if ilc:
        b = ax[-1, 0]
        b.step(t, run.log("n_clusters")[:, 0], where="post", color=C_RUN, label="K: learned IL-CBFs")
        b.step(t, run.log("fit_refused_count")[:, 0], where="post", color=C_BOUND, label="refused fits (total)")
        b.set_ylabel("count [-]")
    else:
        _alpha_panel(ax[-1, 0], run)
    time_axes(ax)
    return finish(fig)
