"""The Python binding of a generated controller (safegen.controller) drives the compiled C code."""
import numpy as np
import pytest

from safegen import build, controller, status
from safegen.errors import ParameterError
from safegen.plants.generated import GeneratedPlant, rk4_step


@pytest.fixture(scope="module")
def ctrl(model_2dof):
    return controller.load(model_2dof, params={"duration": 0.5})


def test_step_before_init_and_status_names(ctrl, model_2dof):
    fresh = controller.load(model_2dof)
    cmd, st = fresh.step(np.zeros(4), np.zeros(6))
    assert st == status.NOT_INITIALISED and fresh.status_name(st) == "not_initialised"
    assert np.all(cmd == 0.0)
    assert fresh.init() == status.OK and fresh.param_error() is None


def test_parameters_are_validated_before_loading(model_2dof):
    with pytest.raises(ParameterError, match="k1"):
        controller.load(model_2dof, params={"k1": [float("nan"), 1.0]})
    with pytest.raises(ParameterError, match="stack_evals"):
        controller.load(model_2dof, params={"stack_evals": 0})


def test_closed_loop_in_python_equals_the_c_harness(ctrl, model_2dof, tmp_path):
    """The binding in a Python loop (numpy RK4 plant) reproduces the C harness run command by command."""
    m = model_2dof
    values = m.resolve({"duration": 0.5, "log_every": 1})
    ref_run = build.run_c(m, values, out_dir=tmp_path)
    cols = ref_run.columns
    u_cols = [cols.index(n) for n in m.plant.input_names]
    plant = GeneratedPlant(m, values)
    p = plant.p()
    h, nsub = float(values["control_period"][0]), int(values["substeps"][0])
    x = m.initial_state(values)
    assert ctrl.init() == status.OK
    cmds = []
    for k in range(m.scenario.steps(values)):
        u, st = ctrl.step(x, m.reference_at(values, k * h))
        assert st == status.OK
        cmds.append(u)
        for _ in range(nsub):
            x = rk4_step(plant.deriv, x, u, p, h / nsub)
    cmds = np.array(cmds)
    c_cmds = ref_run.data[:, u_cols]
    assert cmds.shape == c_cmds.shape
    scale = np.max(np.abs(c_cmds))
    # same controller code; the plants differ only in rounding (numpy vs C RK4)
    assert np.max(np.abs(cmds - c_cmds)) <= 1e-9 * scale
    learned = ctrl.learned()
    assert set(learned) == {s.name for s in m.controller.log_signals}
    assert learned["theta_hat"].shape == (m.controller.m,)
    assert np.allclose(learned["theta_hat"], ref_run.data[-1, cols.index("theta_hat_1"):cols.index("theta_hat_1") + 5])


def test_reset_restarts_from_the_initial_estimate(ctrl, model_2dof):
    values = model_2dof.resolve()
    assert ctrl.reset() == status.OK
    assert np.array_equal(ctrl.learned()["theta_hat"], values["theta_hat0"])


def test_single_precision_controller_through_the_binding(model_2dof):
    """precision="single" loads the float controller (its interface stays double): along the double
    controller's closed loop its commands agree to float rounding amplified by the loop's gains."""
    m = model_2dof
    dbl = controller.load(m, params={"duration": 0.2})
    sgl = controller.load(m, params={"duration": 0.2}, precision="single")
    assert sgl.precision == "single" and sgl.init() == status.OK and dbl.init() == status.OK
    values = m.resolve({"duration": 0.2})
    plant = GeneratedPlant(m, values)
    h, nsub = float(values["control_period"][0]), int(values["substeps"][0])
    plant.reset(m.initial_state(values))
    worst, scale = 0.0, 0.0
    for k in range(m.scenario.steps(values)):
        ref = m.reference_at(values, k * h)
        u, st = dbl.step(plant.x, ref)
        us, sts = sgl.step(plant.x, ref)
        assert st == sts == status.OK
        worst, scale = max(worst, float(np.max(np.abs(us - u)))), max(scale, float(np.max(np.abs(u))))
        plant.hold(u)
        for _ in range(nsub):
            plant.substep(h / nsub)
    assert 0.0 < worst <= 1e3 * np.finfo(np.float32).eps * scale
    assert sgl.learned()["theta_hat"].dtype == np.float64


@pytest.mark.parametrize("name", ["blf_cl_2dof", "issblf_3dof"])   # without and with reference parameters
def test_scenario_kernels_equal_their_casadi_functions(name):
    import safegen.models as catalogue

    m = catalogue.load(name)
    values = m.resolve()
    ref_k, sig_k = controller.load(m).scenario_kernels()
    sc = m.scenario
    rp = np.concatenate([np.asarray(values[n], float).reshape(-1) for n in sc.ref_p_names]) \
        if sc.ref_p_names else np.zeros(0)
    extra = [sc.signal_param_vector(values)] if sc.signal_param_names else []
    rng = np.random.default_rng(0)
    for t in (0.0, 0.37, 2.5):
        ref = ref_k(t, rp)
        assert np.allclose(ref, np.asarray(sc.reference_function("r")(t, rp)).ravel(), rtol=1e-14, atol=1e-14)
        x = m.initial_state(values) + 0.01 * rng.normal(size=m.plant.nx)
        sig = np.asarray(sc.signals_function("s")(t, x, ref, *extra)).ravel()
        assert np.allclose(sig_k(t, x, ref, *extra), sig, rtol=1e-14, atol=1e-14)
