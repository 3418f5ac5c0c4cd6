"""Levels (b) and (c): generated C against CasADi (per function) and against the Python reference
(closed loop), for every model in the catalogue."""
import numpy as np
import pytest

import safegen.models as catalogue
from safegen import check

MODELS = catalogue.names()


@pytest.mark.parametrize("name", MODELS)
def test_every_kernel_matches_casadi(name):
    m = catalogue.load(name)
    big = getattr(m.controller, "m", 0) >= 20
    results = check.check_functions(m, samples=10 if big else 100)
    names = {r.name for r in results}
    expected = {f.name() for f in m.controller.kernels(f"{name}_")} | {f"{name}_plant_xdot", f"{name}_reference",
                                                                       f"{name}_signals"}
    if m.sensor is not None:
        expected.add(f"{name}_sensor")
    assert expected <= names
    # per method: the kernels its template calls
    method_kernels = {"cl_blf": ["regressors", "blf_terms"], "cbf_qp": ["nominal", "qp"],
                      "ilcbf": ["scan_points", "qp"], "rsrl": ["coords", "model_terms", "replay"],
                      "iss_blf": ["gbar_pinv", "iss_law"], "iss_blf_quadrotor": ["pinv3", "quad_law", "realised"],
                      "iadp": ["terms", "eval", "applied"], "iadp_track": ["terms", "eval"],
                      "iadp_track_quadrotor": ["terms", "eval", "realised", "decouple"]}
    assert {f"{name}_{k}" for k in method_kernels[m.controller.name]} <= names
    for r in results:
        assert r.ok, (r.name, r.worst_rel)


SHORT = {
    "blf_cl_2dof": {"duration": 3.0, "log_every": 1},
    "blf_cl_2dof_switch": {"duration": 3.0, "switch_time": 1.5, "log_every": 1},
    "blf_cl_3dof": {"duration": 4.0, "t_start": 1.0, "log_every": 1},
    "blf_cl_ur5": {"duration": 0.5, "log_every": 1},
    "blf_cl_panda": {"duration": 0.5, "log_every": 1},
    "issblf_tool_2dof": {"duration": 3.0, "log_every": 1, "task": 2},
    "issblf_3dof": {"duration": 2.0, "log_every": 1, "disturbance_torque": [5.0, 5.0, 2.0],
                    "disturbance_time": 1.0, "disturbance_end": 1.2, "tde_source": 1,
                    "noise_std": 1e-5, "diff_filter": 0.005, "tde_sync": 1},   # synchronised u_0, filter
    "issblf_3dof_posture": {"duration": 2.0, "log_every": 1, "disturbance_torque": [5.0, 5.0, 2.0],
                            "disturbance_time": 1.0, "disturbance_end": 1.2, "tde_source": 1, "noise_std": 1e-5,
                            "diff_filter": 0.005, "tde_sync": 1},   # the posture term with the synchronised w_0
    "cbf_reach_avoid": {"duration": 20.0, "log_every": 1, "u_dist": [0.004, -0.003]},   # unknown to the controller
    "issblf_quadrotor": {"duration": 3.0, "log_every": 1, "gust_time": 1.0, "gust_end": 2.0,
                         "gust_force": [2.0, 1.0, 0.0], "noise_std": 1e-4, "noise_std_att": 1e-4},
    "ilcbf_outdoor": {"duration": 15.0, "log_every": 1, "u_dist": [-0.05, 0.1]},
    "ilcbf_maze": {"duration": 15.0, "log_every": 1},
    "rsrl_orp": {"duration": 2.0, "log_every": 1},
    "rsrl_orp_alg4": {"duration": 3.0, "log_every": 1},
    "rsrl_crsp_2dof": {"duration": 2.0, "log_every": 1},
    "rsrl_pp_otcp_2dof": {"duration": 1.5, "log_every": 1},
    "rsrl_otcp_2dof_quadratic": {"duration": 1.5, "log_every": 1},
    "iadp_pendulum": {"duration": 2.0, "log_every": 1, "policy": 1, "change_time": 1.0, "dist_on": 1.0,
                      "dist_off": 1.8},
    "zsadp_pendulum": {"duration": 2.0, "log_every": 1},
    "tadp_pendulum": {"duration": 2.0, "log_every": 1},
    "iadp_track_3dof": {"duration": 1.5, "log_every": 1, "noise_std": 1e-4},
    # Table 7.1's Gamma moves W by ~1e-5 in 37 s: a larger gain so the comparison sees the critic learn
    "iadp_circles_3dof": {"duration": 1.5, "log_every": 1, "Gamma": 100.0, "policy": 1, "noise_std": 1e-5},
    "iadp_track_quadrotor": {"duration": 1.0, "log_every": 1, "tde_source": 1, "Gamma": 1.0, "policy": 1},
}

#: the learned quantity of each method (the comparison must see it move)
ESTIMATE = {"cl_blf": "theta_hat", "rsrl": "W", "ilcbf": "h", "iadp": "W", "iadp_track": "W",
            "iadp_track_quadrotor": "W"}


@pytest.mark.parametrize("name", MODELS)
def test_closed_loop_c_matches_python(name):
    m = catalogue.load(name)
    values = m.resolve(SHORT[name])
    lc, rc, rp = check.check_loop(m, values, floor=False)  # strict: rtol 1e-9, no sensitivity floor
    assert rc.status == rp.status == "ok"
    assert rc.steps == rp.steps == m.scenario.steps(values)
    bad = [(c, d, t) for c, d, t, _ in lc.worst if d > t]
    assert not bad, bad
    for key in ("max", "rms"):
        np.testing.assert_allclose(rc.extra["command_increments"][key], rp.extra["command_increments"][key],
                                   rtol=1e-8, atol=1e-12)
    assert lc.ok
    # the comparison is not vacuous: the runs move and the method's own state changes
    assert max(np.ptp(rp.col(u)) for u in m.plant.input_names) > 0.1
    est = ESTIMATE.get(m.controller.name)
    if est is not None:
        size = next(s.size for s in m.controller.log_signals if s.name == est)
        assert np.ptp(rp.block(est, size), axis=0).max() > 1e-3
    elif m.controller.name == "cbf_qp":  # chapter 4: the barrier constraint is active and alpha moves
        assert np.ptp(rp.col("h")) > 0.1 and np.ptp(rp.block("alpha", 2), axis=0).max() > 0.1
    else:
        assert max(np.ptp(rp.block(sg.name, sg.size), axis=0).max() for sg in m.controller.log_signals) > 1e-3


#: non-default code paths the SHORT windows do not take (name, overrides)
VARIANTS = {
    "quadrotor_synchronised_tde": ("issblf_quadrotor", {"duration": 2.0, "log_every": 1, "tde_source": 1,
                                                       "diff_filter": 0.002, "noise_std": 1e-6,
                                                       "noise_std_att": 1e-6, "tde_sync": 1}),
    "tool_synchronised_tde": ("issblf_tool_2dof", {"duration": 2.0, "log_every": 1, "tde_source": 1,
                                                  "diff_filter": 0.003, "noise_std": 1e-5, "tde_sync": 1}),
    "track_3dof_synchronised_tde": ("iadp_track_3dof", {"duration": 1.5, "log_every": 1, "noise_std": 1e-4,
                                                        "diff_filter": 0.005, "tde_sync": 1}),
    "track_quadrotor_synchronised_tde": ("iadp_track_quadrotor", {"duration": 1.0, "log_every": 1, "tde_source": 1,
                                                                  "tde_sync": 1, "diff_filter": 0.005,
                                                                  "noise_std": 1e-5, "noise_std_att": 1e-5,
                                                                  "Gamma": 1.0, "policy": 1}),
    # a short, strict timeout so that the window re-selects often (37 subgoals instead of 9 in 40 s)
    "maze_subgoal_timeout": ("ilcbf_maze", {"duration": 40.0, "log_every": 1, "subgoal_timeout": 0.5,
                                            "subgoal_progress": 0.3}),
    "maze_printed_sensor_angle": ("ilcbf_maze", {"duration": 15.0, "log_every": 1, "sampled_fov": 0}),
    # noise seed 2: every free point is excluded at 44.8 s, where the two fallbacks of the memory part
    "maze_least_visited_fallback": ("ilcbf_maze", {"duration": 50.0, "log_every": 1, "seed": 2}),
    "maze_printed_fallback": ("ilcbf_maze", {"duration": 50.0, "log_every": 1, "seed": 2, "sub_fallback": 0}),
    # Algorithm 4's search spread over steps on a small model (re-evaluated and frozen data), and the printed
    # same-step search on a tracking model (which slices by default)
    "orp_alg4_sliced_search": ("rsrl_orp_alg4", {"duration": 3.0, "log_every": 1, "alg4_slice": 3}),
    "orp_alg4_sliced_frozen": ("rsrl_orp_alg4", {"duration": 3.0, "log_every": 1, "alg4_slice": 3, "alg4_data": 0}),
    "pp_otcp_same_step_search": ("rsrl_pp_otcp_2dof", {"duration": 1.0, "log_every": 1, "alg4_slice": 115}),
}


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_closed_loop_variants_c_matches_python(variant):
    name, overrides = VARIANTS[variant]
    m = catalogue.load(name)
    values = m.resolve(overrides)
    lc, rc, rp = check.check_loop(m, values, floor=False)
    assert rc.status == rp.status == "ok"
    assert rc.steps == rp.steps == m.scenario.steps(values)
    assert lc.ok, [(c, d, t) for c, d, t, _ in lc.worst if d > t]
    assert max(np.ptp(rp.col(u)) for u in m.plant.input_names) > 0.1


def test_check_detects_a_difference(model_2dof):
    """compare_runs flags a perturbed run (the check can fail)."""
    values = model_2dof.resolve({"duration": 0.2, "log_every": 1})
    from safegen.simulate import run_python

    rp = run_python(model_2dof, values)
    import copy

    rc = copy.deepcopy(rp)
    rc.data[-1, rc.columns.index("theta_hat_1")] += 1e-6
    assert not check.compare_runs(rc, rp).ok


def test_sensitivity_floor_is_measured(model_2dof):
    """The floor is two perturbed C runs; on a short window it is far below the 1e-9 tolerance."""
    values = model_2dof.resolve({"duration": 1.0, "log_every": 1})
    lc, rc, rp = check.check_loop(model_2dof, values, floor=True)
    assert lc.ok and lc.floor
    scale = np.abs(rp.col("theta_hat_3")).max()
    assert 0 < lc.floor["theta_hat_3"] < 1e-9 * scale
