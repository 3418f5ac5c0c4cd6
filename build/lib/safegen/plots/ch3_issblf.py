"""Chapter 3 (``iss_blf``, ``iss_blf_quadrotor``: ISS-PS-BLF on the time-delay incremental system) figures.

* the executed task-space path p against the planned p_d inside its tube: the safe set C = p_d +- buffer
  of Assumption 3.1 and the performance set p_d + (-eps_lo, eps_hi) of (3.15) (Fig. 3.2, the tool task
  of Sec. 3.4.1); for the quadrotor the top view through the column field with the planned corridor, and
  the rotor clearance over time (Fig. 3.4);
* the tracking error e1 = p - p_d per axis against -eps_lo, eps_hi (3.15) (Fig. 3.3; Fig. 3.6 for the LSR
  arm of Sec. 3.5, with its torque pulse);
* the time-delay-estimation signals: the delayed acceleration x2'_0 of (3.6), the increment Delta_u of
  (3.21) and the estimation error xi of (3.27)-(3.28) (no dissertation figure); for the quadrotor the
  pseudo-control U (A.6) and the reference attitude (A.9)-(A.10) instead of x2'_0.
"""
from __future__ import annotations

import numpy as np

from . import (figure_ref, C_REF, C_RUN, PANEL_HEIGHT, TITLE_HEIGHT, Plot, RunData, bounds, circles, entry_labels,
               event_lines, figure, finish, fmt, hline, lines, minimum_marker, monitor_extremes, start_goal,
               time_axes, tube, violations_text, xy_axes, zoom_inset)

FIGURES = {
    "Sec. 3.4.1": {"path": "3.2", "errors": "3.3"},
    "Sec. 3.4.2": {"path": "3.4"},
    "Sec. 3.5": {"errors": "3.6"},
}
LAYOUT = FIGURES["Sec. 3.4.1"]
POS, ACC = "m", "m/s$^2$"
#: the plane figures are square-ish
PATH_HEIGHT = 5.5


def ref(model, kind: str) -> str:
    return figure_ref(FIGURES, LAYOUT, model.section, kind)


def quadrotor(model) -> bool:
    return model.controller.name == "iss_blf_quadrotor"


def plots(model) -> list[Plot]:
    if quadrotor(model):
        path = Plot(ref(model, "path"), "flight-path", "flight through the column field: planned and flown path, "
                    "rotor clearance (Assumption 3.1)", flight_path)
    else:
        path = Plot(ref(model, "path"), "task-space-path", "task-space path inside the safe set C = p_d +- buffer "
                    "(Assumption 3.1)", task_path)
    return [
        path,
        Plot(ref(model, "errors"), "tracking-errors", "tracking error e1 = p - p_d and performance bounds (3.15)",
             errors),
        Plot("(3.28)", "tde-signals", "time-delay estimation: x2'_0 (3.6), Delta_u (3.21), xi (3.28)"
             if not quadrotor(model) else "time-delay estimation: pseudo-control U (A.6), attitude (A.9), xi (3.28)",
             tde),
    ]


def task_names(run: RunData) -> list[str]:
    n = run.model.controller.nref // 3
    return list(run.model.scenario.ref_names[:n])


def positions(run: RunData) -> tuple[np.ndarray, np.ndarray]:
    """(p, p_d): the executed (true plant) and planned positions, rows x task dimensions."""
    names = task_names(run)
    pd = np.stack([run.ref(n) for n in names], axis=1)
    if run.has("signal", "p"):
        p = run.signal("p")
    else:
        p = pd + run.signal("e1")
    return p, pd


def task_path(run: RunData, plot: Plot):
    """Fig. 3.2: p and p_d in the plane with the safe set C = p_d +- buffer (and the performance set of
    (3.15) when it differs) drawn as the union of boxes along p_d."""
    fig, ax = figure(run, plot, 1, height=PATH_HEIGHT, sharex=False)
    a = ax[0, 0]
    p, pd = positions(run)
    lo, hi = run.param("eps_lo"), run.param("eps_hi")
    buf = run.scalar("buffer") if "buffer" in run.values else None
    if buf is not None and np.allclose(lo, buf) and np.allclose(hi, buf):
        tube(a, pd, buf, buf, f"safe set C = $p_d \\pm$ {fmt(buf)} m = performance set (3.15)")
    else:
        if buf is not None:
            tube(a, pd, buf, buf, f"safe set C = $p_d \\pm$ {fmt(buf)} m", color="#e6f2e6")
        tube(a, pd, lo, hi, r"performance set (3.15): $p_d + (-\epsilon_{lo}, \epsilon_{hi})$", color="#cfdff2")
    a.plot(pd[:, 0], pd[:, 1], "--", color=C_REF, label="planned $p_d$")
    a.plot(p[:, 0], p[:, 1], color=C_RUN, lw=1.0, label="executed p (true tip)")
    start_goal(a, p[0])
    a.set_title(violations_text(run, "e1"), fontsize="small")
    xy_axes(a, POS)
    return finish(fig)


def flight_path(run: RunData, plot: Plot):
    """Fig. 3.4: top view of the column field (columns, and inflated by the rotor arm d_q), the planned
    reference (waypoints) and the flown path; below, the rotor clearance (the safety monitor's signal,
    checked on every RK4 sub-step) with its minimum over the run."""
    fig, ax = figure(run, plot, 2, sharex=False, height=2 * PATH_HEIGHT * 0.75 + TITLE_HEIGHT)
    a = ax[0, 0]
    centres, radii = run.param("obstacle_centres").reshape(-1, 2), run.param("obstacle_radii")
    dq = run.scalar("d_q")
    keep = radii > 0
    circles(a, centres[keep], radii[keep], "columns")
    circles(a, centres[keep], radii[keep] + dq, f"columns + rotor arm $d_q$ = {fmt(dq)} m", fill=False,
            edge="darkred", style="--")
    p = run.states(["x", "y", "z"])
    pd = np.stack([run.ref(n) for n in task_names(run)], axis=1)
    wp = run.param("waypoints").reshape(3, -1, order="F").T
    a.plot(wp[:, 0], wp[:, 1], "s", color=C_REF, ms=3, label="waypoints")
    a.plot(pd[:, 0], pd[:, 1], "--", color=C_REF, label="planned $p_d$")
    a.plot(p[:, 0], p[:, 1], color=C_RUN, lw=1.0, label="flown p")
    start_goal(a, p[0], run.param("goal"), run.scalar("goal_tolerance"))
    a.set_title(violations_text(run, "e1") + "; " + violations_text(run, "clearance"), fontsize="small")
    xy_axes(a, POS)
    b = ax[1, 0]
    cl = run.signal("clearance")[:, 0]
    b.plot(run.t, cl, color=C_RUN, label="clearance (rotor to nearest column or ground)")
    hline(b, 0.0, "contact (clearance 0)")
    mon = run.monitors_of("clearance")
    minimum_marker(b, run.t, cl, mon[0][1]["min"][0] if mon else None, POS, "clearance")
    event_lines(b, run)
    b.set_ylabel(f"clearance [{POS}]")
    b.set_xlabel("t [s]")
    return finish(fig)


def errors(run: RunData, plot: Plot):
    """Fig. 3.3 / 3.6: each task coordinate's e1 (true plant) against -eps_lo, eps_hi of (3.15), with the
    safe set's +- buffer when it differs, and the scenario's disturbance events."""
    names = task_names(run)
    n = len(names)
    height = 1.3 * PANEL_HEIGHT * n + TITLE_HEIGHT
    fig, ax = figure(run, plot, n, height=height)
    t, e1 = run.t, run.signal("e1")
    lo, hi = run.param("eps_lo"), run.param("eps_hi")
    buf = run.scalar("buffer") if "buffer" in run.values else None
    axis = [nm.removesuffix("d") for nm in names]
    for i in range(n):
        a = ax[i, 0]
        a.plot(t, e1[:, i], color=C_RUN, label=f"$e_{{1,{axis[i]}}}$")
        bounds(a, t, -lo[i], hi[i], r"performance set (3.15): $-\epsilon_{lo}$, $\epsilon_{hi}$")
        if buf is not None and not (np.isclose(buf, lo[i]) and np.isclose(buf, hi[i])):
            bounds(a, t, -buf, buf, r"safe set C: $\pm$ buffer", color="darkgreen", style=":")
        hline(a, 0.0, None, color="k", style="-")
        ins = zoom_inset(a, t, e1[:, i], -lo[i], hi[i], f"$e_{{1,{axis[i]}}}$ [{POS}]")
        monitor_extremes(a, run, "e1", i, e1[:, i], POS, also=(ins,))
        event_lines(a, run)
        a.set_ylabel(f"$e_{{1,{axis[i]}}}$ [{POS}]")
        a.set_title(f"{axis[i]}; {violations_text(run, 'e1')}", fontsize="small")
    time_axes(ax)
    return finish(fig)


def tde(run: RunData, plot: Plot):
    """The time-delay estimate at work: what the incremental law (3.21)-(3.22) uses and how wrong the
    previous step's estimate was, xi of (3.28) (its running maximum: ``tde_error_max``)."""
    fig, ax = figure(run, plot, 3)
    t = run.t
    c = run.model.controller
    quad = quadrotor(run.model)
    unit_u = "N" if quad else "N m"
    if quad:
        a = ax[0, 0]
        lines(a, t, run.log("U"), entry_labels("U", 3))
        a.set_ylabel("U [N]")
        a.set_title("pseudo-control force (A.6)", fontsize="small")
        a = ax[1, 0]
        eta = run.states(["phi", "theta", "psi"])
        des = run.log("eta_des")
        colors = ["C0", "C1", "C2"]
        lines(a, t, eta, [r"$\phi$", r"$\theta$", r"$\psi$"], colors=colors)
        lines(a, t, des, [r"$\phi_d$, $\theta_d$, $\psi_d$ (dashed)", "_nolegend_", "_nolegend_"], style="--",
              colors=colors)
        a.set_ylabel("attitude [rad]")
        a.set_title("attitude and its reference (A.9)-(A.10)", fontsize="small")
    else:
        a = ax[0, 0]
        axis = [nm.removesuffix("d") for nm in task_names(run)]
        lines(a, t, run.log("a0"), [f"$\\dot x_{{2,0}}$ ({x})" for x in axis])
        a.set_ylabel(f"$\\dot x_{{2,0}}$ [{ACC}]")
        a.set_title("delayed acceleration of the time-delay estimate (3.6)", fontsize="small")
        a = ax[1, 0]
        lines(a, t, run.log("du"), entry_labels(r"\Delta u", c.nu))
        a.set_ylabel(rf"$\Delta u$ [{unit_u}]")
        a.set_title("increment (3.21)", fontsize="small")
    a = ax[2, 0]
    lines(a, t, run.log("xi"), entry_labels(r"\xi", run.log("xi").shape[1]))
    a.plot(t, run.log("xi_max")[:, 0], "k:", label=r"running max $\|\xi\|$")
    peak = run.metric("tde_error_max")
    a.set_title(f"estimation error of the previous step (3.28); tde_error_max = {fmt(peak)} {unit_u}",
                fontsize="small")
    a.set_ylabel(rf"$\xi$ [{unit_u}]")
    for x in ax[:, 0]:
        event_lines(x, run)
    time_axes(ax)
    return finish(fig, ncol=2)
