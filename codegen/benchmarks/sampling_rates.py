"""Sampling-rate sensitivity of the chapter-3 controller, with Remark 6.3's bandwidth rule.

    python -m safegen.benchmarks.sampling_rates [--model issblf_tool_2dof] [--tasks 1 2 3 4]
                                                [--rates 1000 500 200 100] [--duration 60]

Runs the C harness at each rate and prints per run: status, violations, max |e1|, the TDE figures,
and two bandwidths (rad/s):

* ``w_blf``: -3 dB bandwidth, by python-control, of the linearised closed-loop error dynamics
  (3.17)-(3.21) at e = 0 with xi = 0, from an acceleration disturbance (g_bar xi enters x2') to e1.
  The linearisation is derived by CasADi from the controller's own law, not written by hand.
* ``w_tde``: bandwidth of the incremental loop itself, -ln(1 - mu)/h with mu = tde_gain_min (the
  smallest real part of eig(g g_bar^+) seen on the run): the fraction of the acceleration error
  removed per sample.

Remark 6.3 asks for w_s = 2 pi / h >= 30 x the system bandwidth; the table prints w_s / w_blf and
the time-scale separation w_tde / w_blf of the cascade (the incremental loop must be faster than
the BLF loop it serves).
"""
from __future__ import annotations

import argparse

import casadi as ca
import control
import numpy as np

from .. import build
from ..results import build_summary


def blf_bandwidth(model, values) -> float:
    """-3 dB bandwidth [rad/s] of d -> e1 for x1' = x2, x2' = v(x1, x2, 0) + d, linearised at 0."""
    ctrl = model.controller
    m = ctrl.m
    ex = ctrl.law_expressions()
    s = ex["sym"]
    x = ca.vertcat(s["x1"], s["x2"])
    f = ca.vertcat(s["x2"], ex["v"])
    A_fn = ca.Function("A", [x, s["ref"], s["eps_lo"], s["eps_hi"], s["L1"], s["L2"]], [ca.jacobian(f, x)])
    A = np.asarray(A_fn(np.zeros(2 * m), np.zeros(3 * m), values["eps_lo"], values["eps_hi"], values["L1"],
                        values["L2"]), float)
    B = np.vstack([np.zeros((m, 1)), np.eye(m)[:, :1]])
    C = np.hstack([np.eye(m)[:1], np.zeros((1, m))])
    return float(control.bandwidth(control.ss(A, B, C, 0)))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="issblf_tool_2dof")
    ap.add_argument("--tasks", type=int, nargs="*", default=[1, 2, 3, 4])
    ap.add_argument("--rates", type=float, nargs="*", default=[1000, 500, 200, 100])
    ap.add_argument("--duration", type=float, default=60.0)
    args = ap.parse_args(argv)
    import safegen.models as catalogue

    model = catalogue.load(args.model)
    print(f"{'task':>4} {'rate':>6} {'status':>12} {'perf':>5} {'safe':>5} {'max|e1|':>16} {'rho_T':>6} "
          f"{'mu_min':>7} {'w_blf':>6} {'w_tde':>7} {'ws/w_blf':>8} {'w_tde/w_blf':>11}")
    for task in args.tasks:
        for rate in args.rates:
            over = {"duration": args.duration, "control_period": 1.0 / rate}
            if "task" in model.param_set:
                over["task"] = task
            values = model.resolve(over)
            res = build.run_c(model, values)
            mt = build_summary(model, values, res)["metrics"]
            h = 1.0 / rate
            w_blf = blf_bandwidth(model, values)
            mu = mt.get("tde_gain_min", float("nan"))
            w_tde = -np.log(1.0 - mu) / h if 0 < mu < 1 else float("nan")
            err = "[" + ", ".join(f"{v:.4f}" for v in mt.get("max_abs_tracking_error", [])) + "]"
            print(f"{task:>4} {rate:>6.0f} {res.status:>12} {mt.get('performance_violations', -1):>5} "
                  f"{mt.get('safety_violations', -1):>5} {err:>16} {mt.get('tde_spectral_radius_task', np.nan):>6.3f} "
                  f"{mu:>7.4f} {w_blf:>6.2f} {w_tde:>7.2f} {2 * np.pi * rate / w_blf:>8.0f} {w_tde / w_blf:>11.2f}")


if __name__ == "__main__":
    main()
