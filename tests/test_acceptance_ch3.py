"""Chapter-3 acceptance on the C backend, full length (a 60 s tool run takes ~1.5 s in C)."""
import control
import pytest

import safegen.models as catalogue
from safegen import build
from safegen.methods.iss_blf import bandwidth, error_dynamics
from safegen.results import build_summary


def _run(name, overrides=None):
    m = catalogue.load(name)
    values = m.resolve(overrides or {})
    res = build.run_c(m, values)
    return res, build_summary(m, values, res)["metrics"], values


@pytest.mark.parametrize("tde_source", [0, 1])
@pytest.mark.parametrize("task", [1, 2, 3, 4])
def test_tool_tasks_zero_violations(task, tde_source):
    """Sec. 3.4.1: all four tasks, drifting tool, printed gains, 1 kHz; x2'_0 measured or differenced."""
    res, mt, values = _run("issblf_tool_2dof", {"task": task, "tde_source": tde_source})
    assert res.status == "ok" and res.steps == 60000
    assert mt["performance_violations"] == 0 and mt["safety_violations"] == 0
    assert max(mt["max_abs_tracking_error"]) < 0.3
    # after the start transient the tip follows the circle closely
    assert max(mt["max_abs_tracking_error_second_half"]) < 0.01
    assert mt["tde_spectral_radius_task"] < 1.0


def test_tool_breaks_at_100_hz_and_says_so():
    """The rate study's failing point is a defined status, not a NaN (see the closing note for why)."""
    res, mt, _ = _run("issblf_tool_2dof", {"task": 1, "control_period": 0.01})
    assert res.status == "outside_set" and res.steps < 60000
    assert mt["safety_violations"] > 0


def test_blf_bandwidth_matches_the_hand_linearisation():
    """x1'' = -(1 + L1 L2) x1 - (L1 + L2) x1' + d at e = 0 (P(0) = I): 1/(s^2 + 3 s + 3) for L1 = 1, L2 = 2."""
    m = catalogue.load("issblf_tool_2dof")
    values = m.resolve()
    want = control.bandwidth(control.tf([1.0], [1.0, 3.0, 3.0]))
    A, B, C = error_dynamics(m.controller, values)
    assert bandwidth(A, B, C) == pytest.approx(want, rel=1e-9)
    # safegen's own bandwidth against python-control's on the same state-space model, other gains too
    for L1, L2 in ((0.1, 20.0), (2.0, 5.0)):
        v = m.resolve({"L1": [L1, L1], "L2": [L2, L2]})
        A, B, C = error_dynamics(m.controller, v)
        assert bandwidth(A, B, C) == pytest.approx(control.bandwidth(control.ss(A, B, C, 0)), rel=1e-9)


@pytest.mark.parametrize("pulse", [False, True])
@pytest.mark.parametrize("payload", [0.0, 0.5, 1.0])
def test_lsr_3dof_payloads_and_torque_pulse(payload, pulse):
    """Sec. 3.5 in simulation: zero violations of the 1 cm set for 0 / 0.5 / 1 kg, with and without a
    0.5 s joint-torque pulse of (5, 5, 2) N m at t = 15 s (25x the torque the task needs)."""
    over = {"payload": payload}
    if pulse:
        over["disturbance_torque"] = [5.0, 5.0, 2.0]
    res, mt, _ = _run("issblf_3dof", over)
    assert res.status == "ok" and res.steps == 30000
    assert mt["performance_violations"] == 0 and mt["safety_violations"] == 0
    assert max(mt["max_abs_tracking_error"]) < 0.002
    if pulse:
        assert max(mt["max_abs_command"]) > 4.0      # the pulse was there and was rejected


def test_lsr_3dof_printed_gbar_is_too_slow_for_this_arm():
    """The printed g_bar (units of the real drive) against this URDF's arm: the incremental loop removes
    < 1 % of the acceleration error per sample and the error leaves the 1 cm set: a status, no NaN."""
    res, mt, _ = _run("issblf_3dof", {"gbar": [120.0, 0.0, 0.0, 0.0, 120.0, 80.0]})
    assert res.status == "outside_set"
    assert mt["tde_gain_min"] < 0.01


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5, 6])
def test_quadrotor_six_environments(seed):
    """Sec. 3.4.2: zero collisions (rotor disc vs columns, on every RK4 sub-step) and the goal reached in
    six seeded environments, epsilon = 0.05 never exceeded."""
    res, mt, values = _run("issblf_quadrotor", {"seed": seed})
    assert res.status == "ok" and res.steps == round(values["duration"][0] / 1e-3)
    assert mt["safety_violations"] == 0 and mt["performance_violations"] == 0
    assert mt["min_clearance"] > 0.1 and mt["goal_reached"]
    assert max(mt["max_abs_tracking_error"]) < 0.05


@pytest.mark.parametrize("tde_source", [0, 1])
def test_quadrotor_wind_gust(tde_source):
    """A 3 s gust of (4, -3, 1) N (27 % of the weight) at t = 10 s: still inside the 5 cm set."""
    res, mt, _ = _run("issblf_quadrotor", {"gust_force": [4.0, -3.0, 1.0], "tde_source": tde_source})
    assert res.status == "ok"
    assert mt["safety_violations"] == 0 and mt["performance_violations"] == 0 and mt["goal_reached"]


def test_noisy_encoders_need_the_synchronised_pair():
    """LSR arm, differentiated encoder angles with 1e-4 rad noise through a 10 ms filter: with the
    synchronised u_0 (tde_sync = 1) zero violations and a smooth command (measured: max |e1| 3.1
    mm of the 10 mm set, r.m.s. torque increment 1.4 N m per step, vs 221 N m unfiltered); the printed
    pairing u_0 = u_(k-1) with the same filter leaves the set (measured at ~0.2 s)."""
    noisy = {"tde_source": 1, "noise_std": 1e-4, "diff_filter": 0.01, "tde_sync": 1}
    res, mt, _ = _run("issblf_3dof", noisy)
    assert res.status == "ok" and mt["performance_violations"] == 0
    assert max(mt["max_abs_tracking_error"]) < 0.005
    assert max(mt["rms_command_increment"]) < 3.0
    _, raw, _ = _run("issblf_3dof", {"tde_source": 1, "noise_std": 1e-4})
    assert max(raw["rms_command_increment"]) > 50 * max(mt["rms_command_increment"])
    res0, _, _ = _run("issblf_3dof", noisy | {"tde_sync": 0})
    assert res0.status == "outside_set"


def test_quadrotor_synchronised_tde_takes_filtered_noisy_differences():
    """Quadrotor, tde_source = 1, position and angle noise 1e-5 through a 2 ms filter: with the
    synchronised U_0 / tau_0 (tde_sync = 1) the flight succeeds; with the printed pairing it fails at once
    (numeric status: no upward force)."""
    noisy = {"tde_source": 1, "noise_std": 1e-5, "noise_std_att": 1e-5, "diff_filter": 0.002, "tde_sync": 1}
    res, mt, _ = _run("issblf_quadrotor", noisy)
    assert res.status == "ok" and mt["goal_reached"]
    assert mt["performance_violations"] == 0 and mt["safety_violations"] == 0
    res0, _, _ = _run("issblf_quadrotor", noisy | {"tde_sync": 0})
    assert res0.status == "numeric_failure"


def test_quadrotor_gbar_near_g_takes_a_10_ms_filter():
    """With g_bar = 0.7 I (near the vehicle's 1/m = 0.68 /kg instead of the default 6.5) the synchronised
    loop is fast enough for a 10 ms filter: noise 1e-4 (m and rad), goal reached, zero violations;
    the printed pairing fails within 20 steps."""
    noisy = {"gbar": [0.7, 0, 0, 0, 0.7, 0, 0, 0, 0.7], "tde_source": 1, "noise_std": 1e-4,
             "noise_std_att": 1e-4, "diff_filter": 0.01, "tde_sync": 1}
    res, mt, _ = _run("issblf_quadrotor", noisy)
    assert res.status == "ok" and mt["goal_reached"]
    assert mt["performance_violations"] == 0 and mt["safety_violations"] == 0
    res0, _, _ = _run("issblf_quadrotor", noisy | {"tde_sync": 0})
    assert res0.status == "numeric_failure" and res0.steps < 20
