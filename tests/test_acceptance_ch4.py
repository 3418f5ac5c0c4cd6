"""Issue #5 acceptance figures for cbf_reach_avoid (Sec. 4.6.1), measured in the generated C.

min_barrier is the minimum of the true CBF over every RK4 sub-step (10 per control period), not only
over control samples.  The path-length claim of Fig. 4.5 (optimised alpha path not longer than the
shorter fixed-alpha path) does NOT hold in this implementation: it is kept as a strict xfail so that
the suite notices if it ever starts to hold.
"""
import pytest

import safegen.models as catalogue
from safegen import build
from safegen.results import build_summary

MODES = {"optimised": {"alpha_mode": 1}, "fixed_4_1": {"alpha_mode": 0, "alpha": [4.0, 1.0]},
         "fixed_4_2": {"alpha_mode": 0, "alpha": [4.0, 2.0]}}


@pytest.fixture(scope="module")
def runs():
    m = catalogue.load("cbf_reach_avoid")
    out = {}
    for name, ov in MODES.items():
        values = m.resolve(ov)
        res = build.run_c(m, values)
        out[name] = build_summary(m, values, res)["metrics"] | {"status": res.status}
    return out


@pytest.mark.parametrize("mode", list(MODES))
def test_reach_avoid_safe_and_reaches_goal(runs, mode):
    r = runs[mode]
    assert r["status"] == "ok"
    assert r["min_barrier"] >= 0.0 and r["collisions"] == 0, r["min_barrier"]
    assert r["goal_reached"] and r["final_goal_distance"] <= 0.05
    assert r["input_violations"] == 0
    assert r["braking_steps"] == 0


def test_without_the_sampled_data_row_fixed_4_2_dips_below_zero():
    """The margin is needed: (4.3) only at the samples lets h dip below 0 between them."""
    m = catalogue.load("cbf_reach_avoid")
    values = m.resolve({"alpha_mode": 0, "alpha": [4.0, 2.0], "sampled_row": 0})
    r = build_summary(m, values, build.run_c(m, values))["metrics"]
    assert r["min_barrier"] < 0.0


def test_printed_lp_without_guard_crosses_the_obstacle():
    m = catalogue.load("cbf_reach_avoid")
    values = m.resolve({"alpha_mode": 1, "alpha_guard": 0})
    r = build_summary(m, values, build.run_c(m, values))["metrics"]
    assert r["min_barrier"] < -0.5


@pytest.mark.xfail(strict=True, reason="measured: optimised path 3.394 m vs 3.287 m (alpha=[4,1]) and 3.318 m "
                   "([4,2]); the optimised mode is the fastest to the goal (24.8 s vs 25.3 s / 24.9 s) but not the shortest")
def test_optimised_path_not_longer_than_fixed(runs):
    assert runs["optimised"]["path_length"] <= min(runs["fixed_4_1"]["path_length"], runs["fixed_4_2"]["path_length"])


def test_optimised_reaches_goal_first(runs):
    assert runs["optimised"]["time_to_goal"] <= min(runs["fixed_4_1"]["time_to_goal"], runs["fixed_4_2"]["time_to_goal"])
