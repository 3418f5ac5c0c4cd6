"""The chapter-4 mobile robot against MuJoCo (safegen.plants.mujoco_planar): the scenario's obstacles as MuJoCo
geoms, MuJoCo's own dynamics, ray-cast lidar and distance monitor, next to the declared ones."""
import json
import math

import casadi as ca
import numpy as np
import pytest

import safegen.models as catalogue
from safegen import check, lidar, plants
from safegen.cli import main
from safegen.errors import DeclarationError, ParameterError
from safegen.plants import mujoco_planar
from safegen.plants.generated import GeneratedPlant
from safegen.spec import MujocoPlanar

MOBILE = ["cbf_reach_avoid", "ilcbf_outdoor", "ilcbf_maze"]


def _plant(name, sets=None, **mj):
    m = catalogue.load(name)
    values, plant, _ = plants.make(m, "mujoco", {**(sets or {}), **mj})
    return m, values, plant


@pytest.mark.parametrize("name", MOBILE)
def test_dynamics_equal_the_declared_double_integrator(name):
    m = catalogue.load(name)
    values = m.resolve({"u_dist": [0.3, -0.2]})
    dc = check.check_mujoco_dynamics(m, values, mujoco_planar.resolve(m, values, {}), samples=20)
    assert dc.ok and dc.worst_rel < 1e-14, dc


@pytest.mark.parametrize("name", ["ilcbf_outdoor", "ilcbf_maze"])
def test_mujoco_ranges_and_distances_equal_the_built_in_lidar_and_scene(name):
    m = catalogue.load(name)
    values = m.resolve({"seed": 7})
    sc = mujoco_planar.check_sensor(m, values, mujoco_planar.resolve(m, values, {}), samples=40, seed=3)
    assert sc.ok and sc.beams == lidar_beams(m), sc
    assert sc.inside > 0                       # positions inside obstacles are compared too (every beam reads 0)
    assert sc.range_worst < 1e-12 and sc.distance_worst < 1e-13


def lidar_beams(m):
    return m.sensor.nmeas - m.plant.nx


def test_reach_avoid_distance_is_the_obstacle_distance():
    m = catalogue.load("cbf_reach_avoid")
    values = m.resolve({"obstacle_c": [0.5, 1.5], "obstacle_r": 0.7})
    sc = mujoco_planar.check_sensor(m, values, mujoco_planar.resolve(m, values, {}), samples=60, seed=1)
    assert sc.ok and sc.beams == 0 and sc.inside > 0
    _, _, plant = _plant("cbf_reach_avoid", {"obstacle_c": [0.5, 1.5], "obstacle_r": 0.7})
    assert plant.circles.tolist() == [[0.5, 1.5, 0.7]]
    plant.set_state(np.array([0.5 + 0.2, 1.5, 0.0, 0.0]))
    assert plant.distance() == pytest.approx(-0.5, abs=1e-14)


def test_a_lidar_offset_is_seen_by_the_range_check():
    """The check can fail: beams cast 0.05 rad off differ from the declared beams by far more than rounding."""
    m = catalogue.load("ilcbf_maze")
    values = m.resolve()
    sc = mujoco_planar.check_sensor(m, values, mujoco_planar.resolve(m, values, {"mj_lidar_offset": 0.05}),
                                    samples=10)
    assert not sc.ok and sc.range_worst > 1e-3


def test_collisions_are_counted_by_mujoco_distance():
    m, values, plant = _plant("ilcbf_maze")
    plant.reset(np.array([8.15, 5.0, 0.0, 0.0]))          # inside the wall x in [8, 8.3]
    met = plant.metrics()
    assert met["mj_collisions"] == 1 and met["mj_min_distance"] == pytest.approx(-0.15, abs=1e-14)
    assert np.all(plant.true_ranges(4.0) == 0.0)
    plant.reset(m.initial_state(values))
    assert plant.metrics()["mj_collisions"] == 0 and plant.metrics()["mj_min_distance"] == pytest.approx(1.7)


@pytest.mark.parametrize("name", ["cbf_reach_avoid", "ilcbf_maze"])
def test_closed_loop_on_mujoco_follows_the_c_harness_over_a_short_window(name):
    m = catalogue.load(name)
    values = m.resolve({"duration": 0.5})
    lc, rm, rc = check.check_mujoco_loop(m, values, mujoco_planar.resolve(m, values, {}))
    assert lc.ok and rm.status == rc.status == "ok" and lc.monitors_equal
    assert max(dev / max(scale, 1.0) for _, dev, _, scale in lc.worst) < 1e-9


def test_a_run_reports_mujoco_distance_next_to_the_built_in_monitor(tmp_path):
    out = tmp_path / "run"
    assert main(["run", "ilcbf_outdoor", "--plant", "mujoco", "--set", "duration=3", "--out", str(out),
                 "--json"]) == 0
    s = json.loads((out / "summary.json").read_text())
    met = s["metrics"]
    assert met["mj_collisions"] == met["collisions"] == 0
    assert met["mj_distance_checks"] == 1 + 30 * 10
    assert met["mj_min_distance"] == pytest.approx(met["min_barrier"], abs=1e-12)
    assert s["plant"]["mismatch"]["mj_mass"] == 1.0


def test_mismatch_changes_what_mujoco_integrates():
    m, values, plant = _plant("cbf_reach_avoid", mj_mass=2.0, mj_damping=[0.5, 0.1])
    gp = GeneratedPlant(m, values)
    x, u = np.array([0.0, 0.0, 1.0, -2.0]), np.array([0.3, -0.1])
    plant.reset(x)
    plant.hold(u)
    acc = plant.xdot()[2:]
    assert np.allclose(acc, (u - np.array([0.5, 0.1]) * x[2:]) / 2.0, rtol=1e-14)
    assert not np.allclose(acc, gp.deriv(x, u, gp.p())[2:])
    _, _, off = _plant("ilcbf_outdoor", mj_lidar_offset=0.1)
    dirs = off._rays.reshape(-1, 3)[:, :2]
    angles = np.array(lidar.beam_angles(len(dirs))) + 0.1
    assert np.allclose(dirs, np.column_stack([np.cos(angles), np.sin(angles)]))
    mj = mujoco_planar.resolve(m, values, {}, preset="realistic")
    assert mj["mj_mass"][0] == pytest.approx(1.1) and mj["mj_lidar_offset"][0] == pytest.approx(math.radians(1.0))


def test_bad_mujoco_settings_are_refused():
    m = catalogue.load("ilcbf_maze")
    with pytest.raises(ParameterError, match="mj_mass"):
        plants.make(m, "mujoco", {"mj_mass": -1.0})
    with pytest.raises(ParameterError, match="mj_damping"):
        plants.make(m, "mujoco", {"mj_damping": [-0.1, 0.0]})
    with pytest.raises(ParameterError, match="mj_lidar_offset"):
        plants.make(m, "mujoco", {"mj_lidar_offset": 4.0})
    with pytest.raises(ParameterError, match="mj_armature"):
        plants.make(m, "mujoco", {"mj_armature": [0.1, 0.1]})
    with pytest.raises(ParameterError, match="--mismatch"):
        mujoco_planar.resolve(m, m.resolve(), {}, preset="optimistic")


def test_a_plant_that_is_not_the_double_integrator_is_refused():
    import dataclasses

    robot = catalogue.load("cbf_reach_avoid").plant
    decl = MujocoPlanar(scene=lambda s: lidar.Scene(), scene_params=(), param_roles=(("u_dist", "input_disturbance"),))
    decl.check_against(robot)
    with pytest.raises(DeclarationError, match="states"):
        decl.check_against(catalogue.load("iadp_pendulum").plant)
    damped = dataclasses.replace(robot, xdot=robot.xdot - ca.vertcat(0, 0, robot.x[2], robot.x[3]))
    with pytest.raises(DeclarationError, match="double integrator"):
        decl.check_against(damped)
    with pytest.raises(DeclarationError, match="role"):
        MujocoPlanar(scene=lambda s: lidar.Scene(), scene_params=(), param_roles=(("u_dist", "robot"),))
    with pytest.raises(DeclarationError, match="no role"):
        dataclasses.replace(decl, param_roles=()).check_against(robot)


def test_noise_function_is_the_sensor_noise():
    """lidar.noise_function applies (4.7) with the draws in the sensor's layout (Scene.scan)."""
    n, R = 6, 4.0
    sc = lidar.Scene(circles=((1.0, 0.0, 0.4, 1.0), (-2.0, 1.0, 0.5, 1.0)))
    p = ca.SX.sym("p", 2)
    w = ca.SX.sym("w", 3 * n)
    scan = ca.Function("scan", [p, w], [sc.scan(p, n, R, w, 0.05, 0.5, 0.3)])
    true = ca.Function("true", [p], [ca.vertcat(*sc.true_ranges(p, n, R))])
    fn = lidar.noise_function(n)
    rng = np.random.default_rng(0)
    for _ in range(20):
        q, draws = rng.uniform(-1, 1, 2), rng.standard_normal(3 * n)
        a = np.asarray(fn(true(q), R, draws, 0.05, 0.5, 0.3)).ravel()
        assert np.array_equal(a, np.asarray(scan(q, draws)).ravel())
