"""The arm models against MuJoCo (safegen.plants.mujoco_arm): the same robot built independently from its
URDF, the generated C controller driving it through the Python binding, and the mismatch options."""
import numpy as np
import pytest

import safegen.models as catalogue
from safegen import check, plants
from safegen.errors import DeclarationError, ParameterError
from safegen.plants import mujoco_arm
from safegen.plants.generated import GeneratedPlant
from safegen.simulate import CompiledController, run_loop

ARMS = ["blf_cl_2dof", "blf_cl_3dof", "blf_cl_ur5", "blf_cl_panda", "issblf_tool_2dof", "issblf_3dof", "iadp_track_3dof",
        "iadp_circles_3dof"]


def _plant(name, sets=None, **mj):
    m = catalogue.load(name)
    values, plant, _ = plants.make(m, "mujoco", {**(sets or {}), **mj})
    return m, values, plant


@pytest.mark.parametrize("name", ARMS)
def test_mujoco_dynamics_equal_the_generated_plant(name):
    m = catalogue.load(name)
    values = m.resolve()
    dc = check.check_mujoco_dynamics(m, values, mujoco_arm.resolve(m, values, {}), samples=20)
    assert dc.ok and dc.worst_rel < 1e-12, dc


def test_the_sensor_of_xdot_is_the_declared_sensor_along_the_declared_plant():
    m = catalogue.load("issblf_tool_2dof")
    pl, s = m.plant, m.sensor
    f, g, fx = s.function("f", pl), s.function_of_xdot("g", pl), pl.deriv_function("d")
    rng = np.random.default_rng(3)
    for _ in range(10):
        x, u, p = rng.normal(size=pl.nx), rng.normal(size=pl.nu), rng.normal(size=pl.np_)
        w = rng.normal(size=s.nw)
        xd = np.asarray(fx(x, u, p)).ravel()
        assert np.allclose(f(0.3, x, u, p, 0.01, w), g(0.3, x, xd, p, 0.01, w), rtol=1e-14, atol=1e-14)


def test_closed_loop_on_mujoco_follows_the_c_harness_over_a_short_window():
    m = catalogue.load("issblf_3dof")
    values = m.resolve({"duration": 0.3})
    lc, rm, rc = check.check_mujoco_loop(m, values, mujoco_arm.resolve(m, values, {}))
    assert lc.ok and rm.status == rc.status == "ok"
    assert max(dev for _, dev, _, _ in lc.worst) < 1e-9


def test_payload_event_and_set_reach_the_mujoco_body():
    m, values, plant = _plant("issblf_3dof", {"payload": 0.4})
    assert plant.m.body_mass[plant.payload_id] == pytest.approx(0.4)
    plant.set_param("payload", [1.5])
    assert plant.m.body_mass[plant.payload_id] == 1.5
    gp = GeneratedPlant(m, values)
    gp.set_param("payload", [1.5])
    x, u = m.initial_state(values), np.array([1.0, -2.0, 0.5])
    plant.reset(x), plant.hold(u), gp.reset(x), gp.hold(u)
    assert np.allclose(plant.xdot(), gp.deriv(x, u, gp.p()), rtol=1e-12, atol=1e-12)


def test_coulomb_friction_is_the_declared_torque():
    """MuJoCo's frictionloss is a constraint: a sliding joint gets -f sign(q'), a sticking one at most f
    (static friction holding it against the coupling), never more."""
    f = np.array([0.7, 0.5, 0.3])
    _, _, plant = _plant("blf_cl_3dof", mj_frictionloss=f.tolist())
    for i in range(3):
        for sign in (1.0, -1.0):
            qd = np.zeros(3)
            qd[i] = 0.5 * sign
            plant.reset(np.concatenate([[0.1, 0.2, 0.3], qd]))
            plant.hold(np.zeros(3))
            plant.xdot()
            tau = plant.constraint_torque()
            assert tau[i] == pytest.approx(-sign * f[i], rel=1e-9)
            assert np.all(np.abs(tau) <= f * (1 + 1e-12))


def test_armature_damping_delay_and_effort_limits():
    m, values, nominal = _plant("blf_cl_3dof")
    _, _, heavy = _plant("blf_cl_3dof", mj_armature=[0.05] * 3, mj_damping=[0.0] * 3)
    assert np.allclose(heavy.m.dof_armature, 0.05) and np.all(heavy.m.dof_damping == 0.0)
    _, _, delayed = _plant("blf_cl_3dof", mj_delay=1, mj_effort_limits="urdf")
    delayed.reset(m.initial_state(values))
    delayed.hold(np.array([50.0, 1.0, -50.0]))
    assert np.all(delayed.applied_torque() == 0.0)            # period 0 applies the command of period -1
    delayed.hold(np.zeros(3))
    assert np.array_equal(delayed.applied_torque(), [30.0, 1.0, -30.0])   # the URDF's 30 N m effort limit


def test_mismatched_run_records_its_plant(tmp_path):
    m, values, plant = _plant("blf_cl_3dof", {"duration": 0.2}, mj_payload_mass=0.2, mj_payload_inertia=1e-4)
    res = run_loop(m, values, CompiledController(m, values), plant, "c+mujoco")
    assert res.status == "ok" and res.backend == "c+mujoco" and res.steps == 200
    assert plant.m.body_mass[plant.m.body(mujoco_arm.UNMODELLED_BODY).id] == 0.2


def test_bad_mujoco_settings_are_refused():
    m = catalogue.load("blf_cl_ur5")
    with pytest.raises(ParameterError, match="robot"):
        plants.make(m, "mujoco", {"theta_true": [0.0] * 42})
    with pytest.raises(ParameterError, match="--plant mujoco"):
        plants.make(m, "generated", {"mj_delay": 1})
    with pytest.raises(ParameterError, match="mj_armature"):
        plants.make(m, "mujoco", {"mj_armature": [-1.0] * 6})
    with pytest.raises(ParameterError, match="no MuJoCo plant"):
        plants.make(catalogue.load("rsrl_orp"), "mujoco", {})


def test_urdf_features_mujoco_cannot_take_are_refused(tmp_path):
    bad = tmp_path / "mimic.urdf"
    bad.write_text('<robot name="r"><link name="a"/><link name="b"/><link name="c"/>'
                   '<joint name="j1" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/>'
                   '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint>'
                   '<joint name="j2" type="revolute"><parent link="b"/><child link="c"/><axis xyz="0 0 1"/>'
                   '<mimic joint="j1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>')
    with pytest.raises(DeclarationError, match="mimics"):
        mujoco_arm.urdf_for_mujoco(bad)
    with pytest.raises(DeclarationError, match="cannot read"):
        mujoco_arm.urdf_for_mujoco(tmp_path / "missing.urdf")
    text = mujoco_arm.urdf_for_mujoco(bad, lock={"j2": 0.3})
    assert 'type="fixed"' in text and "mimic" not in text


def test_realistic_preset_is_derived_from_the_model_and_its_nominal_run():
    from safegen import build

    m = catalogue.load("blf_cl_3dof")
    values = m.resolve({"duration": 7.0})
    mj = mujoco_arm.resolve(m, values, {}, preset="realistic")
    peak = np.asarray(build.run_c(m, values).extra["command_increments"]["u_max_abs"])
    assert np.allclose(mj["mj_frictionloss"], mujoco_arm.COULOMB_FRACTION * peak)
    plant = mujoco_arm.MujocoArmPlant(m, values, mujoco_arm.resolve(m, values, {}))
    plant.reset(m.initial_state(values))
    M = mujoco_arm.mass_matrix(plant.m, plant.d)
    assert np.allclose(mj["mj_armature"], 0.1 * np.min(np.diag(M)))     # 10 % of M's smallest diagonal entry
    assert np.all(mj["mj_damping"] == 0.0) and mj["mj_payload_mass"][0] == m.mujoco.realistic_payload
    with pytest.raises(ParameterError, match="--mismatch"):
        mujoco_arm.resolve(m, values, {}, preset="optimistic")


def test_the_tool_is_a_mujoco_body_that_follows_the_tool_states():
    """issblf_tool_2dof's massless tool: MuJoCo bodies on the wrist whose joints follow the drifting tool
    states every sub-step, and the measured tip is MuJoCo's tip site (equal to the declared kinematics)."""
    m, values, plant = _plant("issblf_tool_2dof")
    x0 = m.initial_state(values)
    plant.reset(x0)
    plant.hold(np.array([1.0, -0.5]))
    for _ in range(20):
        plant.substep(1e-3)
    tl = plant._tool
    lt, qt = plant.x[m.plant.state_names.index("lt")], plant.x[m.plant.state_names.index("qt")]
    assert plant.d.qpos[tl["qadr"]] == pytest.approx([qt, lt], abs=0.0)
    assert lt == pytest.approx(x0[4] - 20e-3 * float(values["tool_length_rate"][0]), rel=1e-12)
    pos, _, _ = plant.tool_tip()
    wrist = plant.d.xpos[plant.m.body("wrist").id][:2]
    phi = plant.x[0] + plant.x[1] + qt
    assert pos == pytest.approx(wrist + lt * np.array([np.cos(phi), np.sin(phi)]), abs=1e-12)


def test_a_tool_on_a_state_mujoco_integrates_is_refused():
    import dataclasses

    from safegen.spec import MujocoTool

    m = catalogue.load("issblf_tool_2dof")
    with pytest.raises(DeclarationError, match="tool state 'q1'"):
        dataclasses.replace(m.mujoco, tool=MujocoTool(parent="wrist", angle_state="q1", length_state="lt")
                            ).check_against(m.plant)
