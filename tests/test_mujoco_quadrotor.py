"""The quadrotor models against MuJoCo (safegen.plants.mujoco_quadrotor): the declared vehicle as a free body,
its state converted from MuJoCo's position and quaternion, the mismatch options against their formulas, and
the column field's distances by MuJoCo."""
import math

import numpy as np
import pytest

import safegen.models as catalogue
from safegen import check, plants
from safegen.errors import DeclarationError, ParameterError
from safegen.plants import mujoco_quadrotor as mq
from safegen.simulate import CompiledController, run_loop
from safegen.spec import MujocoFreeBody

QUADS = ["issblf_quadrotor", "iadp_track_quadrotor"]


def _plant(name, sets=None, preset=None, **mj):
    m = catalogue.load(name)
    values, plant, info = plants.make(m, "mujoco", {**(sets or {}), **mj}, preset=preset)
    return m, values, plant, info


def _hover(plant, v0=(0.0, 0.0, 0.0)):
    """The plant at rest attitude at 1 m, speed ``v0``, holding the thrust that balances gravity."""
    mg = plant.decl.mass * float(np.linalg.norm(plant.decl.gravity))
    x = np.zeros(12)
    x[0:3] = (0.0, 0.0, 1.0)
    x[6:9] = v0
    plant.reset(x)
    plant.hold(np.array([mg, 0.0, 0.0, 0.0]))
    return mg


@pytest.mark.parametrize("name", QUADS)
def test_mujoco_dynamics_equal_the_generated_plant(name):
    m = catalogue.load(name)
    values = m.resolve()
    dc = check.check_mujoco_dynamics(m, values, mq.resolve(m, values, {}), samples=40)
    assert dc.ok and dc.worst_rel < 1e-12, dc


def test_mass_and_inertia_are_the_declared_vehicle():
    from safegen.rigidbody.robots import rigid_body

    mass, _, inertia = rigid_body("hector")
    for name in QUADS:
        _, _, plant, info = _plant(name)
        b = plant.body
        assert plant.m.body_mass[b] == pytest.approx(mass, rel=1e-15)
        # MuJoCo keeps the principal inertia and its frame; back to body axes
        R = np.zeros(9)
        import mujoco

        mujoco.mju_quat2Mat(R, plant.m.body_iquat[b])
        R = R.reshape(3, 3)
        assert np.allclose(R @ np.diag(plant.m.body_inertia[b]) @ R.T, np.asarray(inertia, float), rtol=1e-12,
                           atol=1e-15)
        assert info["source"].startswith("hector quadrotor")


def test_euler_quaternion_round_trip_and_rates():
    rng = np.random.default_rng(5)
    kin = mq.EulerKinematics()
    for _ in range(200):
        eta = rng.uniform(-1.0, 1.0, 3) * [math.pi * 0.999, 0.499 * math.pi, math.pi * 0.999]
        q = mq.quaternion_from_euler(eta)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-15)
        assert np.allclose(mq.euler_from_quaternion(q), eta, rtol=0, atol=1e-9)
        assert np.allclose(mq.euler_from_matrix(mq.rotation(eta)), eta, rtol=0, atol=1e-9)
        omega = rng.normal(size=3)
        assert np.allclose(kin.rates(eta, omega), kin.rates_symbolic(eta, omega), rtol=1e-12, atol=1e-12)
        assert np.allclose(kin.body_rates(eta, kin.rates(eta, omega)), omega, rtol=1e-12, atol=1e-12)
    # a yaw past +pi stays continuous: the angle of the matrix jumps by a turn, the unwrapped one does not
    eta = np.array([0.1, 0.2, math.pi - 0.01])
    previous = eta.copy()
    eta[2] += 0.02
    wrapped = mq.euler_from_quaternion(mq.quaternion_from_euler(eta))
    assert wrapped[2] == pytest.approx(eta[2] - 2 * math.pi, abs=1e-12)
    assert np.allclose(mq.unwrap_near(wrapped, previous), eta, atol=1e-12)


def test_state_read_back_after_reset_is_the_state_set():
    m, values, plant, _ = _plant("iadp_track_quadrotor")
    rng = np.random.default_rng(2)
    for _ in range(20):
        x = rng.normal(size=12)
        x[3:6] = rng.uniform(-1.0, 1.0, 3)
        plant.reset(x)
        assert np.allclose(plant.x, x, rtol=1e-12, atol=1e-12)


def test_closed_loop_on_mujoco_follows_the_c_harness_over_a_short_window():
    m = catalogue.load("iadp_track_quadrotor")
    values = m.resolve({"duration": 0.3})
    lc, rm, rc = check.check_mujoco_loop(m, values, mq.resolve(m, values, {}))
    assert lc.ok and rm.status == rc.status == "ok" and rm.steps == rc.steps == 300, lc


def test_drag_is_the_linear_force_it_declares():
    """Level hover, speed v0, drag c: zeta'' = -c zeta' / m, so zeta'(t) = v0 exp(-c t / m)."""
    c = 0.1
    _, values, plant, _ = _plant("iadp_track_quadrotor", mj_drag=c)
    v0 = np.array([2.0, -1.0, 0.5])
    _hover(plant, v0)
    mass = plant.decl.mass
    assert np.allclose(plant.xdot()[6:9], -c * v0 / mass, rtol=1e-12, atol=1e-12)
    h = float(values["control_period"][0]) / int(values["substeps"][0])
    n = 2000
    for _ in range(n):
        plant.substep(h)
    assert np.allclose(plant.x[6:9], v0 * math.exp(-c * n * h / mass), rtol=1e-9, atol=0)
    # no drag: the declared vehicle coasts
    _, _, nominal, _ = _plant("iadp_track_quadrotor")
    _hover(nominal, v0)
    assert np.allclose(nominal.xdot()[6:9], 0.0, atol=1e-12)


@pytest.mark.parametrize("integrator", ["rk4", "euler", "implicit", "implicitfast"])
def test_rotor_lag_is_a_first_order_lag_of_the_command(integrator):
    """A step of the command from u0 to u1 reaches the body as u1 + (u0 - u1) exp(-t / tau)."""
    tau = 0.02
    _, values, plant, _ = _plant("iadp_track_quadrotor", mj_rotor_lag=tau, mj_integrator=integrator)
    mg = _hover(plant)
    u0 = np.array([mg, 0.0, 0.0, 0.0])
    assert np.array_equal(plant.applied(), u0)             # the lag starts at the first command
    u1 = np.array([1.2 * mg, 0.01, -0.02, 0.005])
    plant.hold(u1)
    h = float(values["control_period"][0]) / int(values["substeps"][0])
    for k in range(1, 101):
        plant.substep(h)
        if k in (1, 10, 40, 100):
            want = u1 + (u0 - u1) * math.exp(-k * h / tau)
            # exact (filterexact) but for rounding; RK4: its local error (h / tau)^5 / 5! of the step, k times
            bound = k * (h / tau) ** 5 / math.factorial(5) if integrator == "rk4" else 1e-13
            assert np.all(np.abs(plant.applied() - want) <= bound * np.abs(u1 - u0) + 1e-15 * np.abs(u1)), k
    # the thrust the body feels is the lagged one: zeta'' = (T_applied R(eta) e_z - m g e_z) / m
    R = mq.rotation(plant.x[3:6])
    want = (plant.applied()[0] * R[:, 2] - [0.0, 0.0, mg]) / plant.decl.mass
    assert np.allclose(plant.xdot()[6:9], want, rtol=1e-12, atol=1e-12)


def test_centre_of_mass_offset_turns_the_thrust_into_a_torque():
    """Thrust T at the rotor centre, centre of mass at r: at rest omega_B' = I^-1 ((-r) x T e_z)."""
    r = np.array([0.01, -0.02, 0.0])
    _, _, plant, _ = _plant("iadp_track_quadrotor", mj_com_offset=r.tolist())
    mg = _hover(plant)
    I = np.reshape(plant.decl.inertia, (3, 3))
    want = np.linalg.solve(I, np.cross(-r, [0.0, 0.0, mg]))
    assert np.allclose(plant.xdot()[9:12], want, rtol=1e-9, atol=1e-12)    # at eta = 0, eta'' = omega_B'


def test_column_distances_are_mujocos_and_reach_the_summary():
    m, values, plant, _ = _plant("issblf_quadrotor", {"duration": 0.05})
    centres = np.asarray(values["obstacle_centres"], float).reshape(-1, 2)
    radii = np.asarray(values["obstacle_radii"], float).reshape(-1)
    k = int(np.argmax(radii))
    dq = float(values["d_q"][0])
    gap = 0.3
    x = np.zeros(12)
    x[0:2] = centres[k] + [radii[k] + dq + gap, 0.0]
    x[2] = 5.0
    plant.reset(x)
    d = plant.distances()
    col = [i for i, g in enumerate(plant.obstacles) if plant.m.geom(g).name == mq.COLUMN_GEOM.format(k)][0]
    assert d[col] == pytest.approx(gap, abs=1e-6)
    assert plant.metrics()["mj_min_distance"] <= gap + 1e-6
    x[0:2] = centres[k]                      # inside the column
    plant.reset(x)
    assert plant.metrics()["mj_collisions"] == 1
    # a run's summary carries the plant's own figures
    from safegen.results import build_summary

    _, _, plant, _ = _plant("issblf_quadrotor", {"duration": 0.05})
    res = run_loop(m, values, CompiledController(m, values), plant, "c+mujoco")
    met = build_summary(m, values, res)["metrics"]
    assert met["mj_collisions"] == 0 and met["mj_distance_samples"] == 2 * res.steps + 1
    assert 0 < met["mj_min_distance"] <= met["min_clearance"] + 1e-6


def test_presets_and_bad_mujoco_settings_are_refused():
    m, values, _, info = _plant("issblf_quadrotor", preset="realistic")
    assert info["mismatch"]["mj_drag"] == 0.1 and info["mismatch"]["mj_rotor_lag"] == 0.02
    mj = mq.resolve(m, values, {"mj_drag": 0.3}, preset="realistic")
    assert mj["mj_drag"][0] == 0.3 and mj["mj_rotor_lag"][0] == 0.02           # --set after the preset
    with pytest.raises(ParameterError, match="mj_drag"):
        plants.make(m, "mujoco", {"mj_drag": -0.1})
    with pytest.raises(ParameterError, match="mj_rotor_lag"):
        plants.make(m, "mujoco", {"mj_rotor_lag": 5.0})
    with pytest.raises(ParameterError, match="mj_com_offset"):
        plants.make(m, "mujoco", {"mj_com_offset": [0.0, 0.0]})
    with pytest.raises(ParameterError, match="mj_frictionloss"):             # an arm's setting
        plants.make(m, "mujoco", {"mj_frictionloss": [0.1] * 4})
    with pytest.raises(ParameterError, match="--plant mujoco"):
        plants.make(m, "generated", {"mj_drag": 0.1})
    with pytest.raises(ParameterError, match="--mismatch"):
        mq.resolve(m, values, {}, preset="optimistic")


def test_bad_free_body_declarations_are_refused():
    ok = dict(mass=1.0, inertia=(0.01, 0, 0, 0, 0.01, 0, 0, 0, 0.02), param_roles=(("wind", "world_force"),))
    MujocoFreeBody(**ok)
    with pytest.raises(DeclarationError, match="symmetric"):
        MujocoFreeBody(**{**ok, "inertia": (0.01, 0.001, 0, 0, 0.01, 0, 0, 0, 0.02)})
    with pytest.raises(DeclarationError, match="mass"):
        MujocoFreeBody(**{**ok, "mass": 0.0})
    with pytest.raises(DeclarationError, match="world_force"):
        MujocoFreeBody(**{**ok, "param_roles": (("wind", "robot"),)})
    arm = catalogue.load("blf_cl_3dof")
    with pytest.raises(DeclarationError, match="12 states"):
        MujocoFreeBody(**ok).check_against(arm.plant)


def test_rotor_lag_past_the_indi_bound_diverges_and_below_it_does_not():
    """The benchmark's linearised INDI attitude loop puts the critical rotor lag between a lag the run
    survives and one it does not (issblf_quadrotor, first 0.6 s)."""
    from safegen.benchmarks.mujoco_quadrotor_table import critical_lag

    m = catalogue.load("issblf_quadrotor")
    v = m.resolve()
    ratio = float(np.reshape(v["gbar_att"], (3, 3))[0, 0]) ** -1 / m.mujoco.inertia[0]
    lag = critical_lag(float(v["control_period"][0]), float(v["kp_att"][0]), float(v["kd_att"][0]), ratio)
    status = {}
    for tau in (0.5 * lag, 2.0 * lag):
        values, plant, _ = plants.make(m, "mujoco", {"duration": 0.6, "seed": 1, "mj_rotor_lag": tau})
        status[tau] = run_loop(m, values, CompiledController(m, values), plant, "c+mujoco").status
    assert status[0.5 * lag] == "ok" and status[2.0 * lag] != "ok", (lag, status)


def test_quadrotor_table_runs_resumes_from_its_log_and_writes_the_page(tmp_path):
    from safegen.benchmarks import mujoco_quadrotor_table as table

    out, log = tmp_path / "page.md", tmp_path / "runs.jsonl"
    argv = ["--seeds", "4", "--jobs", "1", "--set", "duration=0.02", "--log", str(log), "--out", str(out)]
    assert table.main(argv) == 0
    n = len(log.read_text().splitlines())
    assert n == 2 * (len(table.RUNS) + len(table.SWEEP_LAGS))    # each run on the seed and on the spiral
    assert table.main(argv) == 0 and len(log.read_text().splitlines()) == n      # nothing run again
    text = out.read_text()
    rows = [line for line in text.splitlines() if line.startswith("| 4 |")]
    assert len(rows) == len(table.RUNS) and all("| ok |" in r for r in rows)
    assert "--seeds 4 --jobs 1 --set duration=0.02" in text and "lag at radius 1" in text
