"""The short table ``safegen run`` prints: status and exit reason, the monitors' violation counts, the
model's key metrics with units, and where the files went (``--json`` prints the summary instead).

Which metrics are key is declared per controller family (:data:`KEY_METRICS`); a metric a run does not
have (e.g. a model without actuator limits has no ``command_limited_steps``) is left out.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

from . import status

#: vectors longer than this are shown by their largest magnitude and their length
VECTOR_SHOWN = 4
#: significant digits of the printed numbers
DIGITS = 4

#: per controller family (``model.controller.name``): (metric key, label, unit) in the order printed
KEY_METRICS: dict[str, Sequence[tuple[str, str, str]]] = {
    "cl_blf": (
        ("max_abs_tracking_error", "max |e1| per joint", "rad"),
        ("theta_rel_error", "final |theta_hat - theta*| / |theta*|", "-"),
        ("stack_rank", "history-stack rank (Assumption 2.2)", "-"),
        ("stack_min_singular_value", "history-stack sqrt(lambda_min)", "-"),
        ("command_limited_steps", "steps at the actuator limits", "steps"),
    ),
    "iss_blf": (
        ("max_abs_tracking_error", "max |e1| per axis", "m"),
        ("max_abs_tracking_error_second_half", "max |e1| per axis, second half", "m"),
        ("tde_error_max", "max |xi| (3.28)", "N m"),
        ("command_limited_steps", "steps at the actuator limits", "steps"),
    ),
    "iss_blf_quadrotor": (
        ("max_abs_tracking_error", "max |e1| per axis", "m"),
        ("min_clearance", "min rotor clearance", "m"),
        ("goal_reached", "goal reached", ""),
        ("final_distance_to_goal", "final distance to the goal", "m"),
    ),
    "cbf_qp": (
        ("min_barrier", "min true barrier h (RK4 sub-steps)", "m^2"),
        ("collisions", "collisions", ""),
        ("goal_reached", "goal reached", ""),
        ("time_to_goal", "time to goal", "s"),
        ("path_length", "path length", "m"),
        ("braking_steps", "braking steps (Remark 4.1)", "steps"),
        ("qp_infeasible_steps", "QP infeasible steps", "steps"),
    ),
    "ilcbf": (
        ("min_barrier", "min distance to an obstacle (RK4 sub-steps)", "m"),
        ("collisions", "collisions", ""),
        ("goal_reached", "goal reached", ""),
        ("time_to_goal", "time to goal", "s"),
        ("path_length", "path length", "m"),
        ("subgoals", "subgoals (Alg. 3)", ""),
        ("braking_steps", "braking steps (Remark 4.1)", "steps"),
        ("qp_fallback_steps", "QP fallback steps", "steps"),
    ),
    "rsrl": (
        ("weights_max_abs_error", "final max |W - W*|", "-"),
        ("time_to_converge", "weights converged at", "s"),
        ("min_barrier", "min barrier h (6.53) (RK4 sub-steps)", "rad^2"),
        ("final_state_norm", "final |x|", ""),
        ("max_state_norm", "max |x|", ""),
        ("buffer_rank", "buffer rank (Assumption 5.5)", "-"),
        ("input_violations", "input violations", "steps"),
        ("weight_projections", "weight projections", "steps"),
        ("command_limited_steps", "steps at the actuator limits", "steps"),
    ),
    "iadp": (
        ("min_barrier", "min barrier h (6.53) (RK4 sub-steps)", "rad^2"),
        ("max_state_norm", "max |x|", ""),
        ("max_state_norm_after_change", "max |x| after the plant change", ""),
        ("cbf_interventions", "safety-filter interventions", "steps"),
        ("cbf_infeasible", "safety-filter infeasible", "steps"),
        ("input_violations", "input violations", "steps"),
    ),
    "iadp_track": (
        ("max_abs_tracking_error", "max |e1| per joint", "rad"),
        ("rms_tracking_error", "RMS e1 per joint", "rad"),
        ("max_task_error_mm", "max task-space error", "mm"),
        ("max_circle_error_mm", "max distance to the printed circles", "mm"),
        ("input_violations", "input violations", "steps"),
        ("command_limited_steps", "steps at the actuator limits", "steps"),
    ),
    "iadp_track_quadrotor": (
        ("position_rms_error", "position RMS error", "m"),
        ("position_max_error", "position max error", "m"),
        ("max_abs_attitude", "max |phi|, |theta|, |psi|", "rad"),
        ("input_violations", "input violations", "steps"),
    ),
}


def value_text(v) -> str:
    """A metric value for the table: numbers to DIGITS significant digits, short vectors in full, long
    ones by their largest magnitude, booleans as yes/no, None as '-'."""
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return f"{v:.{DIGITS}g}"
    if isinstance(v, (list, tuple)):
        flat = [x for x in v if isinstance(x, (int, float)) and not isinstance(x, bool)]
        if len(flat) != len(v):
            return "-"
        if len(v) <= VECTOR_SHOWN:
            return "[" + ", ".join(f"{x:.{DIGITS}g}" for x in flat) + "]"
        return f"max {max(abs(x) for x in flat):.{DIGITS}g} ({len(v)} entries)"
    return str(v)


def run_table(model, summary: dict, out: Path) -> list[str]:
    """The lines ``safegen run`` prints for ``summary`` (at most about 15)."""
    st = summary.get("status", "?")
    steps, planned = summary.get("steps"), summary.get("steps_planned", summary.get("steps"))
    head = (f"{model.name} ({summary.get('backend')} backend): status {st}, {steps} of {planned} steps "
            f"({summary.get('duration', 0):g} s at {summary.get('control_period', 0):g} s), "
            f"wall time {summary.get('wall_time_s', 0):g} s")
    lines = [head]
    if st != "ok":
        lines.append(f"  stopped: {status.describe(st) or st}")
    metrics = summary.get("metrics", {})
    mons = [(mo.name, metrics.get(mo.name)) for mo in model.scenario.monitors if mo.name in metrics]
    rows = []
    if mons:
        rows.append(("monitor violations", ", ".join(f"{n} {value_text(v)}" for n, v in mons), ""))
    for key, label, unit in KEY_METRICS.get(model.controller.name, ()):
        if key in metrics and key not in dict(mons):
            rows.append((label, value_text(metrics[key]), unit))
    width = max((len(r[0]) for r in rows), default=0)
    for label, text, unit in rows:
        shown = unit not in ("", "-") and text != "-"          # "-": dimensionless, nothing to print
        lines.append(f"  {label:<{width}}  {text}{' ' + unit if shown else ''}")
    lines.append(f"  wrote {Path(out) / 'trajectory.csv'}, {Path(out) / 'summary.json'}")
    return lines
