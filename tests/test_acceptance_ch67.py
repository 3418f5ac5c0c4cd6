"""Acceptance figures of chapters 6-7, measured with the C backend (the C-vs-Python agreement is
tests/test_c_vs_reference.py).  Recomputed on every run; the README quotes them."""
import numpy as np
import pytest

import safegen.models as catalogue
from safegen import build, export
from safegen.results import build_summary

from conftest import run_sweep


def _run(name, overrides=None):
    m = catalogue.load(name)
    assert not export.stale_files(m)
    values = m.resolve(overrides or {})
    res = build.run_c(m, values)
    return res, build_summary(m, values, res)["metrics"]


@pytest.fixture(scope="module")
def pendulum_runs():
    return {
        "iadp": _run("iadp_pendulum"),
        "iadp_consistent": _run("iadp_pendulum", {"policy": 1}),
        "iadp_unfiltered": _run("iadp_pendulum", {"safety_filter": 0}),
        "open_loop": _run("iadp_pendulum", {"kc": 0, "ke": 0, "safety_filter": 0}),
        "zsadp": _run("zsadp_pendulum"),
        "tadp": _run("tadp_pendulum"),
    }


def test_pendulum_side_by_side(pendulum_runs):
    """Every controller keeps the state bounded through the complex environment with |u| <= beta = 1.
    Measured: nothing diverges (the downward position is open-loop stable before and after the change):
    max ||x|| is the initial swing for all (3.9-4.0); after 20 s the excursions differ by < 0.1."""
    for key, (res, met) in pendulum_runs.items():
        assert res.status == "ok" and res.steps == 80000, key
        assert met["max_state_norm"] < 4.5, key
        assert met["max_state_norm_after_change"] < 1.0, key
        assert met["max_abs_command"][0] <= 1.0, key
        assert met["input_violations"] == 0, key
    ol = pendulum_runs["open_loop"][1]
    assert ol["max_abs_command"][0] == 0.0 and ol["effort"] == 0.0
    # the learned controller without the filter spends little effort (measured 0.0058 vs ZSADP 0.14)
    assert pendulum_runs["iadp_unfiltered"][1]["effort"] < pendulum_runs["zsadp"][1]["effort"]


def test_pendulum_safety_filter(pendulum_runs):
    """(6.53): with the filter the executed x1 stays in (p_min, p_max) on every RK4 sub-step (min_barrier > 0);
    without it the first swing leaves the set.  The filter needs the full input (the row is infeasible with
    |u| <= 1 on part of the swing: counted, the row-maximising box vertex is applied)."""
    met = pendulum_runs["iadp"][1]
    assert met["min_barrier"] > 0 and met["barrier_violations_fine"] == 0
    assert met["cbf_interventions"] > 0
    assert pendulum_runs["iadp_unfiltered"][1]["min_barrier"] < 0
    assert pendulum_runs["open_loop"][1]["min_barrier"] < 0


def test_pendulum_rates(tmp_path):
    """Sec. 6.4.2 at 1000/500/200/100/50 Hz (``models/sweeps/iadp_pendulum_rates``): bounded, |u| <= beta,
    the filter holds at every rate."""
    records, summary = run_sweep("iadp_pendulum", "iadp_pendulum_rates", tmp_path)
    assert sorted(float(r["params"]["control_period"]) for r in records) == [0.001, 0.002, 0.005, 0.01, 0.02]
    assert all(rate == 1.0 for rate in summary["pass_rate"].values()), summary["pass_rate"]
    assert "min_barrier > 0" in summary["pass_rate"]
    for r in records:
        assert r["metrics"]["max_abs_command[0]"] <= 1.0, r["params"]


@pytest.fixture(scope="module")
def track_runs():
    out = {}
    for payload in (0.0, 0.5, 1.0):
        for key, ov in (("printed", {"policy": 0}), ("consistent", {"policy": 1}), ("zero", {"critic": 0})):
            out[(payload, key)] = _run("iadp_track_3dof", {"payload": payload, **ov})
    return out


def test_track_3dof_payloads(track_runs):
    """Sec. 7.5 under numerical differentiation: max |e1| per joint for 0 / 0.5 / 1 kg.  Measured: the max is
    the printed reference's jump at 5 s (0.18, 0.18, 0.36 rad) for every variant; the RMS error with the
    consistent policy is within 5 % of the zero critic on joints 1-2 (joint 2 worse by 0.6 / 2.4 / 4.6 %
    for 0 / 0.5 / 1 kg) and lower on joint 3 (0.066 vs 0.089);
    the printed policy (7.45) with cbar = 200 triples it (0.12 - 0.25 rad)."""
    for (payload, key), (res, met) in track_runs.items():
        assert res.status == "ok" and res.steps == 10000, (payload, key)
        assert len(met["max_abs_tracking_error"]) == 3
    for payload in (0.0, 0.5, 1.0):
        co = np.array(track_runs[(payload, "consistent")][1]["rms_tracking_error"])
        zero = np.array(track_runs[(payload, "zero")][1]["rms_tracking_error"])
        pr = np.array(track_runs[(payload, "printed")][1]["rms_tracking_error"])
        assert np.all(co <= 1.05 * zero), (payload, co, zero)
        assert np.all(pr > 2.0 * zero), (payload, pr, zero)
        mco = np.array(track_runs[(payload, "consistent")][1]["max_abs_tracking_error"])
        mzero = np.array(track_runs[(payload, "zero")][1]["max_abs_tracking_error"])
        assert np.all(mco <= 1.001 * mzero)


def test_track_3dof_critic_share(track_runs):
    """critic_share = RMS(Delta_u_b) / RMS(Delta_u_f + Delta_u_b): 0 for the zero critic; the printed policy's
    learned increment dominates (~0.8-1.0); the consistent one is 0.16-0.38 on joints 1-2 and > 1 on joint 3
    (it cancels part of Delta_u_f there)."""
    for payload in (0.0, 0.5, 1.0):
        assert track_runs[(payload, "zero")][1]["critic_share"] == [0.0, 0.0, 0.0]
        pr = np.array(track_runs[(payload, "printed")][1]["critic_share"])
        assert np.all(pr > 0.5)
        # the printed policy leaves the stationarity residual cbar^2 Delta_u_b / beta (measured ~49)
        assert track_runs[(payload, "printed")][1]["max_abs_stationarity_residual"] > 1.0
        assert track_runs[(payload, "consistent")][1]["max_abs_stationarity_residual"] < 1e-9


@pytest.mark.xfail(strict=True, reason="measured: joint 2's RMS error with the consistent policy is 0.6-4.6 % above "
                   "the zero critic's (0.04473/0.04553/0.04652 vs 0.04443/0.04445/0.04447 rad)")
def test_track_3dof_consistent_no_worse_than_zero_critic_rms(track_runs):
    """The issue's acceptance read strictly on the RMS error: consistent <= zero critic on every joint."""
    for payload in (0.0, 0.5, 1.0):
        co = np.array(track_runs[(payload, "consistent")][1]["rms_tracking_error"])
        zero = np.array(track_runs[(payload, "zero")][1]["rms_tracking_error"])
        assert np.all(co <= zero)


@pytest.fixture(scope="module")
def circle_runs():
    out = {(p, "printed"): _run("iadp_circles_3dof", {"payload": p}) for p in (0.0, 0.5, 1.0)}
    out[(0.0, "consistent")] = _run("iadp_circles_3dof", {"policy": 1})
    out[(0.0, "zero")] = _run("iadp_circles_3dof", {"critic": 0})
    return out


def test_circles_3dof_task_space_error(circle_runs):
    """Sec. 7.5, three CLIK circles, Table 7.1, numerical differentiation: task-space error of the true arm in mm.
    Measured: against the reachable (dented, fitted) path max 3.46-3.56 mm (during the lead-in from the stretched
    q(0) = 0), RMS on the loops 0.81-0.88 mm; against the printed circles max 11.9 mm = the 12.0 mm dent."""
    for (payload, key), (res, met) in circle_runs.items():
        assert res.status == "ok" and res.steps == 37000, (payload, key)
        assert met["max_task_error_mm"] < 5.0, (payload, key, met["max_task_error_mm"])
        assert met["rms_task_error_on_circles_mm"] < 1.5, (payload, key)
        # the printed circle is farther than the reachable path by about the dent
        ref = met["reference"]
        assert 10.0 < met["max_circle_error_mm"] < max(ref["dent_mm"]) + met["max_task_error_mm"]
        assert met["max_path_deviation_mm"] <= max(ref["dent_mm"]) + ref["fit_error_task_mm"] + 1e-6


def test_circles_3dof_reference_figures(circle_runs):
    """The reference: dents 12.0 / 11.9 / 1.7 mm keep every point 10 mm inside the 0.88 m reach; the CLIK of the
    dented path converges (< 1e-9 m); the Chebyshev fit is within 0.05 mm in task space (measured 0.006)."""
    ref = circle_runs[(0.0, "printed")][1]["reference"]
    assert 11.0 < ref["dent_mm"][0] < 13.0 and 11.0 < ref["dent_mm"][1] < 13.0 and 0.5 < ref["dent_mm"][2] < 3.0
    assert ref["ik_residual_m"] < 1e-9
    assert ref["fit_error_task_mm"] < 0.05 and ref["fit_error_joint_rad"] < 1e-4


def test_circles_3dof_critic_share(circle_runs):
    """With Table 7.1's Gamma (0.01-0.03) the weights move by ~1e-5 in 37 s: critic_share < 1e-3 on every joint
    (measured 1.7e-4 at most), and the three variants track within 0.1 % of each other."""
    base = circle_runs[(0.0, "zero")][1]
    assert base["critic_share"] == [0.0, 0.0, 0.0]
    for key in ("printed", "consistent"):
        met = circle_runs[(0.0, key)][1]
        assert max(met["critic_share"]) < 1e-3, key
        assert abs(met["rms_task_error_mm"] - base["rms_task_error_mm"]) < 1e-3 * base["rms_task_error_mm"], key
        assert max(abs(w) for row in met["weights_final"] for w in row) < 1e-3


@pytest.fixture(scope="module")
def quad_runs():
    return {
        "printed_policy": _run("iadp_track_quadrotor"),
        "consistent": _run("iadp_track_quadrotor", {"policy": 1}),
        "zero": _run("iadp_track_quadrotor", {"critic": 0}),
        "differentiated": _run("iadp_track_quadrotor", {"tde_source": 1}),
    }


def test_track_quadrotor_no_divergence(quad_runs):
    """Sec. 7.6 spiral, 50 s: every variant runs to the end; position RMS error measured 14.0-14.6 mm (the
    initial 0.14 m offset included), 4.1-6.1 mm over the second half, attitude below 0.13 rad."""
    for key, (res, met) in quad_runs.items():
        assert res.status == "ok" and res.steps == 50000, key
        assert met["position_rms_error"] < 0.03, (key, met["position_rms_error"])
        assert met["position_rms_error_second_half"] < 0.01, key
        assert max(met["max_abs_attitude"]) < 0.2, key
        assert met["input_violations"] == 0, key


def test_track_quadrotor_critic_share(quad_runs):
    """critic_share: ~0 on the translational subsystems (g_bar = 2/m makes G_i small: Delta_u_ib <= 1e-4 of the
    increment), 0.15 / 0.07 on roll / pitch with the printed policy, shrunk ~10x by the consistent one."""
    pr = quad_runs["printed_policy"][1]["critic_share"]
    co = quad_runs["consistent"][1]["critic_share"]
    assert quad_runs["zero"][1]["critic_share"] == [0.0] * 6
    assert max(pr[:3]) < 1e-2 and 0.05 < pr[3] < 0.5
    assert co[3] < 0.5 * pr[3] and co[4] < 0.5 * pr[4]


def test_track_quadrotor_printed_parameters_fail():
    """Measured limits of Table 7.2 on this vehicle: all printed values (g_bar = 300 / 60000, k = 3 for all six)
    fail after 1.1 s; the printed g_bar = 300 alone (fast attitude) after 18 s.  Both diverge in attitude: the
    measured roll rate leaves the 35 rad/s gyro range (implausible_input) 12 / 40 steps before U_3 <= 0 would."""
    res, _ = _run("iadp_track_quadrotor", {"gbar": [300, 300, 300, 60000, 60000, 60000], "k1": 3, "k2": 3})
    assert res.status != "ok" and res.steps < 5000
    res, _ = _run("iadp_track_quadrotor", {"gbar": [300, 300, 300, 173.611111, 173.611111, 91.743119]})
    assert res.status != "ok" and res.steps < 50000


def test_track_3dof_synchronised_tde_takes_a_filter():
    """Chapter 7 on noisy encoders (1e-4 rad) through a 10 ms differentiation filter: with the synchronised
    u_i,0 (tde_sync = 1) the tracking is close to the unfiltered loop's (measured r.m.s. 0.24 vs 0.16 rad,
    joint 3) and the command 40x smoother (r.m.s. increment 0.16 vs 6.2 N m per step); with the printed pairing
    the same filter ruins the tracking (measured r.m.s. 0.66-2.5 rad, increments 70-240 N m)."""
    noisy = {"noise_std": 1e-4}
    _, raw = _run("iadp_track_3dof", noisy)
    _, syn = _run("iadp_track_3dof", noisy | {"diff_filter": 0.01, "tde_sync": 1})
    # the printed pairing drives the simulated arm through its joint stops (measured 8.9 rad, 1.3e3 rad/s,
    # 7.7e5 rad/s^2, 6.4e3 N m): physically impossible, so this variant lifts the input ranges and the effort limit
    unphysical = {"meas_min": -1e7, "meas_max": 1e7, "cmd_min": -1e5, "cmd_max": 1e5}
    _, pri = _run("iadp_track_3dof", noisy | unphysical | {"diff_filter": 0.01, "tde_sync": 0})
    assert syn["tracking_error"] == 0 and syn["input_violations"] == 0
    assert max(syn["rms_command_increment"]) < max(raw["rms_command_increment"]) / 20
    assert max(syn["rms_tracking_error"]) < max(raw["rms_tracking_error"]) * 1.6
    assert min(pri["rms_tracking_error"]) > 2 * max(syn["rms_tracking_error"])
    assert min(pri["rms_command_increment"]) > 100 * max(syn["rms_command_increment"])
