"""Acceptance figures for the IL-CBF scenarios (Sec. 4.6.2, 4.6.3), measured in the generated C.

min_barrier is the true signed distance to the nearest obstacle, minimised over every RK4 sub-step
(10 per control period); collisions count samples and sub-steps with distance <= 0.
"""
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
    """Algorithm 3 as printed (sub_memory = 0, subgoal_timeout = 0): zero collisions, but the shortest-distance subgoal rule traps
    the robot at the wall between rooms 2 and 3 (the door is 13 m away from the goal): goal not reached."""
    r = _run("ilcbf_maze", {"sub_memory": 0, "subgoal_timeout": 0.0})
    assert r["status"] == "ok"
    assert r["collisions"] == 0 and r["min_barrier"] > 0.0
    assert r["input_violations"] == 0
    assert not r["goal_reached"] and r["final_goal_distance"] > 5.0


def test_maze_visited_subgoal_memory_reaches_goal():
    """Default extension (sub_memory = 64, sub_memory_radius = 3.0 m): measured goal at 92.1 s, path 81.7 m,
    min distance 0.050 m, 17 subgoals, zero collisions."""
    r = _run("ilcbf_maze", {})
    assert r["status"] == "ok"
    assert r["collisions"] == 0 and r["min_barrier"] > 0.0
    assert r["input_violations"] == 0
    assert r["goal_reached"] and r["time_to_goal"] < 120.0


def test_maze_printed_sensor_angle_collides_sampled_one_does_not():
    """The printed S_theta = +-pi/2 around the heading loses a wall the robot is backing away from; one
    period of full command then drives it back in (noise seed 2, printed Algorithm 3: measured -0.004 m at
    t = 197 s).  The sampled-data sensor angle (default) keeps every direction reachable within the hold
    interval: no collision."""
    printed = _run("ilcbf_maze", {"seed": 2, "sub_memory": 0, "subgoal_timeout": 0.0, "sampled_fov": 0})
    assert printed["collisions"] > 0 and printed["min_barrier"] < 0.0
    sampled = _run("ilcbf_maze", {"seed": 2, "sub_memory": 0, "subgoal_timeout": 0.0})
    assert sampled["collisions"] == 0 and sampled["min_barrier"] > 0.0


@pytest.mark.parametrize("seed", range(1, 11))
def test_maze_no_collision_over_noise_seeds(seed):
    """400 s in the maze with the default controller, ten noise realisations: zero collisions every time
    (before the sampled-data sensor angle seed 2 collided, -0.146 m), and the goal is reached every time,
    within 120 s (measured 78.1-94.4 s; with the printed fallback of the memory seeds 2, 3 and 7 took
    233-328 s, see the next tests)."""
    r = _run("ilcbf_maze", {"seed": seed, "duration": 400.0})
    assert r["status"] == "ok"
    assert r["collisions"] == 0 and r["min_barrier"] > 0.0, r["min_barrier"]
    assert r["input_violations"] == 0   # braking (Remark 4.1) is allowed
    assert r["goal_reached"] and r["time_to_goal"] < 120.0, r["time_to_goal"]


def test_maze_least_visited_fallback_leaves_the_wall_the_printed_one_returns_to():
    """Noise seed 2: at the wall between rooms 2 and 3 every free point is near a remembered subgoal.  The
    printed fallback picks the point nearest p_d, i.e. the wall again (goal at 296.9 s); the least-visited
    one picks the free point farthest from every remembered subgoal and leaves (goal at 82.8 s)."""
    printed = _run("ilcbf_maze", {"seed": 2, "duration": 400.0, "sub_fallback": 0})
    least = _run("ilcbf_maze", {"seed": 2, "duration": 400.0})
    assert printed["collisions"] == 0 and least["collisions"] == 0
    assert printed["goal_reached"] and least["goal_reached"]
    assert least["time_to_goal"] < 120.0 < 200.0 < printed["time_to_goal"]


def test_maze_subgoal_timeout_breaks_the_wall_corner_deadlock():
    """Noise seed 7 with the printed fallback of the memory: the robot slides round the end of the wall
    between rooms 2 and 3 onto the side from which its subgoal is behind the wall; GD-CLF and IL-CBF
    balance there for the remaining 320 s without the timeout.  With subgoal_timeout = 10 s (default) it
    reaches the goal (measured 233.4 s)."""
    stuck = _run("ilcbf_maze", {"seed": 7, "duration": 400.0, "subgoal_timeout": 0.0, "sub_fallback": 0})
    assert not stuck["goal_reached"] and stuck["collisions"] == 0
    freed = _run("ilcbf_maze", {"seed": 7, "duration": 400.0, "sub_fallback": 0})
    assert freed["goal_reached"] and freed["collisions"] == 0
