"""Issue #5 acceptance figures for the IL-CBF scenarios (Sec. 4.6.2, 4.6.3), measured in the generated C.

min_barrier is the true signed distance to the nearest obstacle, minimised over every RK4 sub-step
(10 per control period); collisions count samples and sub-steps with distance <= 0.
"""
import numpy as np
import pytest

import safegen.models as catalogue
from safegen import build
from safegen.results import build_summary

SEEDS = (1, 2, 3, 4, 5)


def _run(name, overrides):
    m = catalogue.load(name)
    values = m.resolve(overrides)
    res = build.run_c(m, values)
    return build_summary(m, values, res)["metrics"] | {"status": res.status}


@pytest.mark.parametrize("seed", SEEDS)
def test_outdoor_safe_and_reaches_goal(seed):
    r = _run("ilcbf_outdoor", {"seed": seed})
    assert r["status"] == "ok"
    assert r["collisions"] == 0 and r["min_barrier"] > 0.0, r["min_barrier"]
    assert r["goal_reached"] and r["time_to_goal"] < 30.0
    assert r["input_violations"] == 0
    assert r["max_clusters"] >= 1          # obstacles were learned: the field is in the way


def test_printed_clf_without_velocity_reference_does_not_start():
    """(4.11) with v_d = 0 (k_v = 0): L_g V = 0 at rest, the QP returns u = 0, the robot never moves."""
    r = _run("ilcbf_outdoor", {"seed": 1, "k_v": 0.0, "v0": [0.0, 0.0], "duration": 10.0})
    assert r["path_length_total"] == 0.0 and not r["goal_reached"]


def test_maze_printed_rule_trapped():
    """Algorithm 3 as printed (sub_memory = 0): zero collisions, but the shortest-distance subgoal rule traps
    the robot at the wall between rooms 2 and 3 (the door is 13 m away from the goal): goal not reached."""
    r = _run("ilcbf_maze", {"sub_memory": 0})
    assert r["status"] == "ok"
    assert r["collisions"] == 0 and r["min_barrier"] > 0.0
    assert r["input_violations"] == 0
    assert not r["goal_reached"] and r["final_goal_distance"] > 5.0


def test_maze_visited_subgoal_memory_reaches_goal():
    """Default extension (sub_memory = 64, sub_memory_radius = 2.5 m): measured goal at 92.7 s, path 86.5 m,
    min distance 0.059 m, 20 subgoals, zero collisions."""
    r = _run("ilcbf_maze", {})
    assert r["status"] == "ok"
    assert r["collisions"] == 0 and r["min_barrier"] > 0.0
    assert r["input_violations"] == 0
    assert r["goal_reached"] and r["time_to_goal"] < 120.0
