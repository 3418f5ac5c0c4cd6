"""Per-call cost of the Python binding of a generated controller (``safegen.controller``).

    python -m safegen.benchmarks.binding [MODEL ...] [--calls N] [--repeat R]

For each model: the median time of one ``Controller.step`` call (the compiled controller included),
of the same Python/ctypes path around an empty C function (the binding's own overhead), and their
difference (the controller's step as seen from Python).  Calls are made with the model's initial
measurement and reference; the best of ``--repeat`` medians is reported (the least disturbed).
"""
from __future__ import annotations

import argparse
import time

import numpy as np


def measure(name: str, calls: int, repeat: int) -> dict:
    import safegen.models as catalogue
    from safegen import controller

    model = catalogue.load(name)
    values = model.resolve()
    ctrl = controller.load(model)
    if ctrl.init() != 0:
        raise SystemExit(f"{name}: init failed")
    meas = model.initial_state(values) if model.sensor is None else np.zeros(model.controller.nmeas)
    ref = model.reference_at(values, 0.0)
    out = {}
    for label, fn in (("step", ctrl.step), ("overhead", ctrl.overhead_probe)):
        best = np.inf
        for _ in range(repeat):
            ctrl.init()
            ts = np.empty(calls)
            for i in range(calls):
                t0 = time.perf_counter_ns()
                fn(meas, ref)
                ts[i] = time.perf_counter_ns() - t0
            best = min(best, float(np.median(ts)) / 1e3)
        out[label] = best
    return {"model": name, "step_us": out["step"], "overhead_us": out["overhead"],
            "controller_us": out["step"] - out["overhead"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m safegen.benchmarks.binding", description=__doc__.splitlines()[0])
    ap.add_argument("models", nargs="*", default=["blf_cl_2dof", "issblf_3dof", "rsrl_orp"])
    ap.add_argument("--calls", type=int, default=20000, help="calls per measurement (default 20000)")
    ap.add_argument("--repeat", type=int, default=5, help="measurements per model; the best median counts")
    args = ap.parse_args(argv)
    print(f"{'model':<22} {'step [us]':>10} {'overhead [us]':>14} {'controller [us]':>16}")
    for name in args.models:
        r = measure(name, args.calls, args.repeat)
        print(f"{r['model']:<22} {r['step_us']:>10.2f} {r['overhead_us']:>14.2f} {r['controller_us']:>16.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
