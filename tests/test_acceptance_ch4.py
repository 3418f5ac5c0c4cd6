"""Acceptance figures for cbf_reach_avoid (Sec. 4.6.1), measured in the generated C.

min_barrier is the minimum of the true CBF over every RK4 sub-step (10 per control period), not only
over control samples.  The path-length claim of Fig. 4.5 (optimised alpha path not longer than the
shorter fixed-alpha path) does NOT hold in this implementation: it is kept as a strict xfail so that
the suite notices if it ever starts to hold.  Why (README, chapter 4; ``python -m safegen.models.ch4``):
for h > 0 the objective of (4.14) increases with alpha_2, so the LP puts alpha_2 at alpha_bar = 7 every
period; every alpha with alpha_2 = 7 runs at the obstacle and slides along it (>= 3.374 m), whereas the
paths <= 3.287 m need alpha_2 <= 1 -- the claim holds with alpha_bar = 1, not with Table 4.1's 7.  The
other readings of (4.14) measured in ``models/ch4.py:study`` do not meet it either.
"""
import math

import pytest

import safegen.models as catalogue
from safegen import build
from safegen.models import ch4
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
                   "([4,2]); (4.14) pins alpha_2 at alpha_bar = 7, which reaches the obstacle at t = 2.2 s and "
                   "slides along it; the optimised mode is the fastest to the goal (24.8 s vs 25.3 s / 24.9 s) "
                   "but not the shortest")
def test_optimised_path_not_longer_than_fixed(runs):
    assert runs["optimised"]["path_length"] <= min(runs["fixed_4_1"]["path_length"], runs["fixed_4_2"]["path_length"])


def test_optimised_is_closest_to_the_desired_trajectory(runs):
    """Fig. 4.5a's claim as worded: the optimised trajectory is "closer to the desired trajectory (the cyan
    line) associated with u_pd" -- mean distance to the nominal closed loop at the same instants (measured
    0.841 m vs 0.917 m for [4, 1] and 0.865 m for [4, 2])."""
    opt = runs["optimised"]["nominal_deviation_mean"]
    assert opt < min(runs["fixed_4_1"]["nominal_deviation_mean"], runs["fixed_4_2"]["nominal_deviation_mean"])


def test_nominal_trajectory_is_the_pd_closed_loop():
    """nominal_trajectory: the double integrator under u = -Kp (p - p_d) - Kd v from rest, checked against the
    exact solution of the linear ODE (matrix exponential; the ZOH sampling error at T = 0.1 s is O(T))."""
    import numpy as np
    m = catalogue.load("cbf_reach_avoid")
    v = m.resolve({})
    p = m.controller.nominal_trajectory(m, v, 201)
    kp, kd = float(v["Kp"][0]), float(v["Kd"][0])
    A = np.array([[0.0, 1.0], [-kp, -kd]])
    lam, V = np.linalg.eig(A)
    e0 = np.array([[v["p0"][i] - v["p_d"][i], 0.0] for i in range(2)]).T     # per axis [e, e']
    for k in (0, 50, 200):
        t = 0.1 * k
        exact = (V @ np.diag(np.exp(lam * t)) @ np.linalg.solve(V, e0)).real[0] + v["p_d"]
        assert np.abs(p[k] - exact).max() < 0.02 * np.abs(e0[0]).max()
    assert np.linalg.norm(p[200] - v["p_d"]) < 0.05    # the nominal loop converges (through the obstacle)


def test_optimised_reaches_goal_first(runs):
    assert runs["optimised"]["time_to_goal"] <= min(runs["fixed_4_1"]["time_to_goal"], runs["fixed_4_2"]["time_to_goal"])


def test_lp_pins_alpha_2_at_alpha_bar(runs):
    """The mechanism behind the xfail: for h > 0, (4.14) maximises alpha_1 L_f h + alpha_2 h, increasing in
    alpha_2, so alpha_2 = alpha_bar = 7 in every period (alpha_1 in [2 sqrt(7), 7] by (4.14c) and the guard)."""
    tr = runs["optimised"]["alpha_trace"]
    assert tr["alpha2_min"] == tr["alpha2_max"] == 7.0
    assert tr["alpha1_min"] >= 2.0 * math.sqrt(7.0) - 1e-12 and tr["alpha1_max"] <= 7.0


def test_shortest_path_length_geometry():
    """Tangent-arc-tangent around a unit disc: from (-2, 0) to (2, 0) it is 2 sqrt(3) + pi/3; a segment that
    misses the disc is straight."""
    assert ch4.shortest_path_length((-2, 0), (2, 0), (0, 0), 1.0, 1e-12) == pytest.approx(
        2 * math.sqrt(3) + math.pi / 3, abs=1e-9)
    assert ch4.shortest_path_length((-2, 2), (2, 2), (0, 0), 1.0, 1e-12) == pytest.approx(4.0, abs=1e-9)


def test_paths_are_above_the_shortest_collision_free_path(runs):
    """No safe run can beat the tangent-arc-tangent path into the goal ball (3.2251 m); fixed [4, 1] is
    within 0.07 m of it, which is all the room the claim has."""
    m = catalogue.load("cbf_reach_avoid")
    v = m.resolve({})
    lb = ch4.shortest_path_length(v["p0"], v["p_d"], v["obstacle_c"], float(v["obstacle_r"][0]),
                                  float(v["goal_tol"][0]))
    for name, r in runs.items():
        assert r["path_length"] >= lb, name
    assert runs["fixed_4_1"]["path_length"] - lb < 0.07


def test_claim_holds_with_alpha_bar_1_not_7(runs):
    """With alpha_bar = 1 (not Table 4.1's 7) the LP's alpha is [1, 0.25] and the optimised path is the
    shortest, still safe between samples."""
    m = catalogue.load("cbf_reach_avoid")
    values = m.resolve({"alpha_mode": 1, "alpha_bar": 1.0})
    r = build_summary(m, values, build.run_c(m, values))["metrics"]
    assert r["min_barrier"] >= 0.0 and r["goal_reached"] and r["input_violations"] == 0
    assert r["path_length"] <= min(runs["fixed_4_1"]["path_length"], runs["fixed_4_2"]["path_length"])


@pytest.mark.parametrize("name,policy", ch4.STUDY_PY, ids=[n for n, _ in ch4.STUDY_PY])
def test_other_readings_of_4_14_do_not_meet_the_claim(runs, name, policy):
    """(4.14) with the other sign of Psi, solved once at t0, only when the QP is infeasible, or only when a
    CBF row is active (Python reference, same QP): none gives a safe run to the goal with a path not longer
    than the shorter fixed-alpha path."""
    r = ch4.study(c_variants=(), py_variants=((name, policy),))[0]
    best_fixed = min(runs["fixed_4_1"]["path_length"], runs["fixed_4_2"]["path_length"])
    meets = r["min_barrier"] >= 0.0 and r["time_to_goal"] is not None and r["path"] <= best_fixed
    assert not meets, r
