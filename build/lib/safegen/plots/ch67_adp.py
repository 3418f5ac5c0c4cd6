"""Chapters 6-7 (``iadp``: incremental ADP with a CBF safety filter; ``iadp_track``, ``iadp_track_quadrotor``:
decoupled incremental tracking with parallel critics) figures, and those of the chapter-6 baselines.

Chapter 6 (pendulum, Sec. 6.4.1; IADP and the model-based baselines ZSADP (6.57), TADP (6.58)):

* the critic weights and the command u against the input bound beta, with the learned command before the
  safety filter (Fig. 6.1);
* the states against the safe set p_min < x1 < p_max of the filter (6.53), the plant change to (6.55)
  and the disturbance window (Fig. 6.2);
* the barrier h = (p_max - x1)(x1 - p_min) of (6.53) on the true state, its minimum over every RK4
  sub-step (summary.json), the value the filter sees, h = 0.

Chapter 7 (LSR arm, Sec. 7.5; quadrotor, Sec. 7.6):

* per joint (subsystem) the tracking error e_i1 and the weights W_i of the parallel critics (Fig. 7.2);
* joint trajectories q against q_d and the torque against its limits (Fig. 7.3);
* the task-space path h(q) of the arm (forward kinematics (A.3) of the logged angles) against the
  printed circles and the reachable reference h(q_d), with the task-space errors in mm (Fig. 7.4);
* the quadrotor's 3-D path and per-axis position tracking (Fig. 7.5);
* the two parts of the increment: the incremental dynamic inversion Delta_u_if (7.10) and the learned
  Delta_u_ib (7.45), with lambda_min of each critic's buffer.
"""
from __future__ import annotations

import numpy as np

from . import (C_REF, C_RUN, PANEL_HEIGHT, TITLE_HEIGHT, Plot, RunData, blank_figure, bounds, circles,
               entry_labels, event_lines, figure, finish, fmt, grid_shape, hline, lines, log_panel,
               minimum_marker, monitor_extremes, needs_log_panel, start_goal, time_axes, violations_text, xy_axes)

FIGURES = {
    "Sec. 6.4.1": {"weights": "6.1", "states": "6.2"},
    "Sec. 7.5": {"errors": "7.2", "joints": "7.3", "task": "7.4"},
    "Sec. 7.6": {"path": "7.5"},
}
LAYOUT = {"weights": "6.1", "states": "6.2", "errors": "7.2", "joints": "7.3", "task": "7.4", "path": "7.5"}
#: the pendulum's time parameters drawn as vertical lines: the plant change and the disturbance window
PENDULUM_TIMES = (("change_time", "plant replaced by (6.55)"), ("dist_on", "square-wave disturbance on"),
                  ("dist_off", "disturbance off"))
ANGLE, RATE, POS, MM = "rad", "rad/s", "m", "mm"
PATH3D_WIDTH = 12.0


def ref(model, kind: str) -> str:
    sec = model.section.split(",")[0]
    own = FIGURES.get(sec, {})
    if run_has_circles(model) and kind in ("errors", "joints"):
        return f"as Fig. {own[kind]}"     # Fig. 7.2, 7.3 are the payload runs of Sec. 7.5, not the circles
    return f"Fig. {own[kind]}" if kind in own else f"as Fig. {LAYOUT[kind]}"


def plots(model) -> list[Plot]:
    family = model.controller.name
    if family == "iadp":
        return pendulum_plots(model)
    if family == "iadp_track_quadrotor":
        return [
            Plot(ref(model, "path"), "position-tracking", "position tracking of the quadrotor: 3-D path and axes",
                 quadrotor_path),
            Plot(ref(model, "errors"), "errors-weights", "tracking errors e_i1 and critic weights W_i of the six "
                 "subsystems", errors_weights),
            Plot("(7.45)", "increments", "increments Delta_u_if (7.10), Delta_u_ib (7.45) and the critics' buffers",
                 increments),
        ]
    out = [
        Plot(ref(model, "errors"), "errors-weights", "tracking errors e_i1 and critic weights W_i per joint",
             errors_weights),
        Plot(ref(model, "joints"), "joint-trajectories", "joint trajectories q, q_d and torque", joints),
    ]
    if run_has_circles(model):
        out.append(Plot(ref(model, "task"), "task-space-circles", "task-space path h(q), the printed circles and "
                        "the task-space errors", task_circles))
    out.append(Plot("(7.45)", "increments", "increments Delta_u_if (7.10), Delta_u_ib (7.45) and the critics' "
                    "buffers", increments))
    return out


def run_has_circles(model) -> bool:
    return "circle_centres" in model.param_set


def pendulum_plots(model) -> list[Plot]:
    """Fig. 6.1, Fig. 6.2 and the barrier of (6.53), for IADP and for the baselines (6.57), (6.58)."""
    return [
        Plot(ref(model, "weights"), "weights-control", "critic weights and the command u", weights_control),
        Plot(ref(model, "states"), "states", "states and the safe set p_min < x1 < p_max (6.53)", pendulum_states),
        Plot("(6.53)", "barrier", "barrier h = (p_max - x1)(x1 - p_min) of the safety filter", pendulum_barrier),
    ]


def basis_names(model) -> tuple[str, ...]:
    c = model.controller
    basis = c.critic.basis if hasattr(c, "critic") else c.basis
    return tuple(basis.names)


# ================================================================= chapter 6
def weights_control(run: RunData, plot: Plot):
    """Fig. 6.1: W(t) (legend: basis terms) and u(t) against +-beta; for IADP also the learned command
    u_0 + Delta_u_hat (6.35) before the CBF filter (6.53)."""
    t = run.t
    N = run.log("W").shape[1]
    fig, ax = figure(run, plot, 2, height=PANEL_HEIGHT * 2.6 + TITLE_HEIGHT)
    a = ax[0, 0]
    names = [f"$W_{{{i + 1}}}$: {nm}" for i, nm in enumerate(basis_names(run.model))]
    lines(a, t, run.log("W"), entry_labels("W", N, names))
    a.set_ylabel("W [-]")
    b = ax[1, 0]
    b.plot(t, run.inputs()[:, 0], color=C_RUN, label="applied u")
    if run.has("log", "u_hat"):
        b.plot(t, run.log("u_hat")[:, 0], "--", color=C_REF, lw=0.9, label=r"learned $u_0 + \Delta\hat u$ (6.35)")
    beta = run.scalar("beta")
    bounds(b, t, -beta, beta, r"input bound $\pm\beta$")
    b.set_ylabel("u [N m]")
    text = f"input violations: {run.metric('input_violations')}"
    if run.metric("cbf_interventions") is not None:
        text += f"; filter interventions: {run.metric('cbf_interventions')}, infeasible: {run.metric('cbf_infeasible')}"
    b.set_title(text, fontsize="small")
    for x in ax[:, 0]:
        event_lines(x, run, PENDULUM_TIMES)
    time_axes(ax)
    return finish(fig, ncol=2)


def pendulum_states(run: RunData, plot: Plot):
    """Fig. 6.2: x1 against the safe set [p_min, p_max] (monitor ``barrier``, every RK4 sub-step: its
    extremes drawn when the log misses them) and x2."""
    t = run.t
    fig, ax = figure(run, plot, 2)
    a = ax[0, 0]
    x1 = run.state("x1")
    a.plot(t, x1, color=C_RUN, label="$x_1$ (angle)")
    bounds(a, t, run.scalar("p_min"), run.scalar("p_max"), "safe set $p_{min}$, $p_{max}$ (6.53)")
    hline(a, 0.0, None, color="k", style="-")
    monitor_extremes(a, run, "p", 0, x1, ANGLE)
    a.set_title(violations_text(run, "p"), fontsize="small")
    a.set_ylabel(f"$x_1$ [{ANGLE}]")
    b = ax[1, 0]
    b.plot(t, run.state("x2"), color=C_RUN, label="$x_2$ (rate; sign flips with (6.55))")
    hline(b, 0.0, None, color="k", style="-")
    b.set_ylabel(f"$x_2$ [{RATE}]")
    b.set_title(f"max |x| = {fmt(run.metric('max_state_norm'))}", fontsize="small")
    for x in ax[:, 0]:
        event_lines(x, run, PENDULUM_TIMES)
    time_axes(ax)
    return finish(fig)


def pendulum_barrier(run: RunData, plot: Plot):
    """The barrier of (6.53) on the true angle, its minimum over every RK4 sub-step (summary.json), the
    value the IADP filter sees (from the measured angle), h = 0."""
    t = run.t
    lo, hi = run.scalar("p_min"), run.scalar("p_max")
    x1 = run.state("x1")
    h = (hi - x1) * (x1 - lo)
    true_min = run.metric("min_barrier")
    log = needs_log_panel(h, true_min)
    fig, ax = figure(run, plot, 2 if log else 1)
    a = ax[0, 0]
    a.plot(t, h, color=C_RUN, label="h on the true angle")
    if run.has("log", "h"):
        a.plot(t, run.log("h")[:, 0], "--", color=C_REF, lw=0.9, label="h the filter sees (measured angle)")
    hline(a, 0.0, "h = 0 (safe-set boundary)")
    minimum_marker(a, t, h, true_min, f"{ANGLE}$^2$", "h")
    a.set_title(f"{violations_text(run, 'p')} (samples + RK4 sub-steps)", fontsize="small")
    a.set_ylabel(f"h [{ANGLE}$^2$]")
    if log:
        log_panel(ax[1, 0], t, h, true_min, f"{ANGLE}$^2$", "h")
    for x in ax[:, 0]:
        event_lines(x, run, PENDULUM_TIMES)
    time_axes(ax)
    return finish(fig)


# ================================================================= chapter 7
def subsystems(run: RunData) -> tuple[list[str], list[str]]:
    """(names, units) of the decoupled subsystems: the joints, or the quadrotor's x, y, z, phi, theta, psi."""
    if run.model.controller.name == "iadp_track_quadrotor":
        return ["x", "y", "z", "phi", "theta", "psi"], [POS] * 3 + [ANGLE] * 3
    n = run.model.controller.nu
    return [f"joint {i + 1}" for i in range(n)], [ANGLE] * n


def errors_weights(run: RunData, plot: Plot):
    """Fig. 7.2: per subsystem i the tracking error e_i1 (left; the true plant's for the arm, with the
    monitor's extremes) and the weights W_i of its critic (right; basis terms in the legend)."""
    names, units = subsystems(run)
    n = len(names)
    basis = basis_names(run.model)
    N = len(basis)
    fig, ax = figure(run, plot, n, 2, width=11.0, height=1.8 * n + TITLE_HEIGHT)
    t = run.t
    arm = run.model.controller.name != "iadp_track_quadrotor"
    e = run.signal("e1") if arm else run.log("e1")
    W = run.log("W")
    for i in range(n):
        a = ax[i, 0]
        a.plot(t, e[:, i], color=C_RUN, label=f"$e_{{{i + 1},1}}$")
        hline(a, 0.0, None, color="k", style="-")
        if arm:
            monitor_extremes(a, run, "e1", i, e[:, i], units[i])
        a.set_ylabel(f"$e_{{{i + 1},1}}$ [{units[i]}]")
        a.set_title(names[i], fontsize="small")
        b = ax[i, 1]
        lines(b, t, W[:, i * N:(i + 1) * N], [f"$W_{{{i + 1},{k + 1}}}$: {basis[k]}" for k in range(N)])
        b.set_ylabel(f"$W_{{{i + 1}}}$ [-]")
    ax[0, 1].set_title(f"{names[0]}; input violations: {run.metric('input_violations')}", fontsize="small")
    time_axes(ax)
    return finish(fig)


def joints(run: RunData, plot: Plot):
    """Fig. 7.3: each joint's q against q_d; the torque against the actuator limits."""
    n = run.model.controller.nu
    rows, cols = grid_shape(n + 1)
    fig, ax = figure(run, plot, rows, cols)
    t = run.t
    refs = run.model.scenario.ref_names
    flat = ax.reshape(-1)
    for i in range(n):
        a = flat[i]
        a.plot(t, run.state(run.model.plant.state_names[i]), color=C_RUN, label=f"$q_{i + 1}$")
        a.plot(t, run.ref(refs[i]), "--", color=C_REF, label=f"$q_{{d,{i + 1}}}$")
        a.set_ylabel(f"$q_{i + 1}$ [{ANGLE}]")
    a = flat[n]
    lines(a, t, run.inputs(), entry_labels(r"\tau", n))
    lim = run.model.command_limits
    if lim is not None:
        bounds(a, t, np.min(lim.cmd_min), np.max(lim.cmd_max), f"actuator limits ({lim.unit})", style=":")
        a.set_title(f"command_limited_steps: {run.metric('command_limited_steps')}", fontsize="small")
    a.set_ylabel(r"$\tau$ [N m]")
    for x in flat[:n + 1]:
        event_lines(x, run, (("kp_switch", "task change"),))
    time_axes(ax, n + 1)
    return finish(fig)


def forward_kinematics(q: np.ndarray) -> np.ndarray:
    """End-effector position (A.3) of the LSR arm (``models/urdf/lsr_3dof.urdf``) at each row of q."""
    import casadi as ca

    from safegen.models import issblf_3dof

    manip, _, ee = issblf_3dof._arm()
    fk = ca.Function("fk", [manip.q], [ee]).map(q.shape[0])
    return np.asarray(fk(q.T), float).T


def task_circles(run: RunData, plot: Plot):
    """Fig. 7.4: h(q) of the logged angles and h(q_d) of the reference in the plane with the printed
    circles (dashed); the task-space errors over time with their maxima over every control sample."""
    refs = run.model.scenario.ref_names
    q = run.states(run.model.plant.state_names[:3])
    qd = np.stack([run.ref(r) for r in refs[:3]], axis=1)
    p, pd = forward_kinematics(q), forward_kinematics(qd)
    fig = blank_figure(run, plot, 12.0, 3 * PANEL_HEIGHT + TITLE_HEIGHT)
    gs = fig.add_gridspec(3, 2, width_ratios=(1.0, 1.3))
    a = fig.add_subplot(gs[:, 0])
    circles(a, run.param("circle_centres").reshape(-1, 2), run.param("circle_radii"), "printed circles",
            fill=False, edge="k", style="--")
    a.plot(pd[:, 0], pd[:, 1], color=C_REF, lw=1.0, label="reference $h(q_d)$ (reachable, dented)")
    a.plot(p[:, 0], p[:, 1], color=C_RUN, lw=0.8, label="end effector $h(q)$")
    start_goal(a, p[0])
    xy_axes(a, POS)
    t = run.t
    for k, (sig, label, metric, name) in enumerate((
            ("task_error_mm", "|h(q) - h(q_d)|", "max_task_error_mm", "task error"),
            ("circle_error_mm", "|h(q) - printed circle| (on a circle)", "max_circle_error_mm", "circle error"),
            ("path_deviation_mm", "|h(q_d) - printed circle| (dent + fit)", "max_path_deviation_mm",
             "path deviation"))):
        b = fig.add_subplot(gs[k, 1])
        y = run.signal(sig)[:, 0]
        b.plot(t, y, color=C_RUN, label=label)
        monitor_extremes(b, run, sig, 0, y, MM)
        b.set_title(f"max over the run: {fmt(run.metric(metric))} mm", fontsize="small")
        b.set_ylabel(f"{name} [{MM}]")
        if k == 2:
            b.set_xlabel("t [s]")
    return finish(fig)


def quadrotor_path(run: RunData, plot: Plot):
    """Fig. 7.5: the 3-D path p against the spiral p_d; right, each axis against its reference."""
    p = run.states(["x", "y", "z"])
    refs = run.model.scenario.ref_names
    pd = np.stack([run.ref(r) for r in refs[:3]], axis=1)
    fig = blank_figure(run, plot, PATH3D_WIDTH, 3 * PANEL_HEIGHT + TITLE_HEIGHT)
    gs = fig.add_gridspec(3, 2, width_ratios=(1.2, 1.0))
    a = fig.add_subplot(gs[:, 0], projection="3d")
    a.plot(pd[:, 0], pd[:, 1], pd[:, 2], "--", color=C_REF, label="reference $p_d$")
    a.plot(p[:, 0], p[:, 1], p[:, 2], color=C_RUN, lw=1.0, label="flown p")
    a.scatter([p[0, 0]], [p[0, 1]], [p[0, 2]], color="green", label="start")
    a.set_xlabel(f"x [{POS}]")
    a.set_ylabel(f"y [{POS}]")
    a.set_zlabel(f"z [{POS}]")
    t = run.t
    first = None
    for i, nm in enumerate("xyz"):
        b = fig.add_subplot(gs[i, 1], sharex=first)
        first = first or b
        b.plot(t, p[:, i], color=C_RUN, label=nm)
        b.plot(t, pd[:, i], "--", color=C_REF, label=f"{nm}$_d$")
        b.set_ylabel(f"{nm} [{POS}]")
        if i == 2:
            b.set_xlabel("t [s]")
    first.set_title(f"position RMS error {fmt(run.metric('position_rms_error'))} m, max "
                    f"{fmt(run.metric('position_max_error'))} m", fontsize="small")
    return finish(fig)


def increments(run: RunData, plot: Plot):
    """(7.10), (7.45): the incremental dynamic inversion and the learned increment per subsystem, and
    lambda_min of each critic's buffer (its excitation)."""
    names, _ = subsystems(run)
    t = run.t
    unit = "N, N m" if run.model.controller.name == "iadp_track_quadrotor" else "N m"
    fig, ax = figure(run, plot, 3)
    lines(ax[0, 0], t, run.log("du_f"), [f"{nm}" for nm in names])
    ax[0, 0].set_ylabel(rf"$\Delta u_{{if}}$ [{unit}]")
    ax[0, 0].set_title("incremental dynamic inversion (7.10)", fontsize="small")
    lines(ax[1, 0], t, run.log("du_b"), [f"{nm}" for nm in names])
    ax[1, 0].set_ylabel(rf"$\Delta u_{{ib}}$ [{unit}]")
    share = run.metric("critic_share")
    ax[1, 0].set_title("learned increment (7.45); RMS share of the increment: "
                       + (", ".join(fmt(s) for s in share) if share else "n/a"), fontsize="small")
    lm = run.log("buffer_lmin")
    lines(ax[2, 0], t, lm, [f"{nm}" for nm in names])
    if np.any(lm > 0):
        ax[2, 0].set_yscale("symlog", linthresh=float(np.min(lm[lm > 0])))
    ax[2, 0].set_ylabel(r"$\lambda_{min}(B_i)$ [$Y$ units$^2$]")
    time_axes(ax)
    return finish(fig, ncol=3)
