"""Chapter-5 acceptance figures, measured with the C backend (the C-vs-Python agreement is
tests/test_c_vs_reference.py).  The numbers are recomputed on every run, nothing is pasted."""
import numpy as np
import pytest

import safegen.models as catalogue
from safegen import build, export
from safegen.results import build_summary

from conftest import run_sweep


def _run(name, overrides):
    m = catalogue.load(name)
    assert not export.stale_files(m)
    values = m.resolve(overrides)
    res = build.run_c(m, values)
    return res, build_summary(m, values, res)["metrics"]


@pytest.mark.parametrize("W0,t_max", [([1.0, 1.0, 1.0], 1.0), ([0.5, 0.5, 0.5], 3.0), ([2.0, 0.0, 2.0], 1.0)])
def test_orp_alg5_converges_to_w_star(W0, t_max):
    """rsrl_orp, Algorithm 5: max|W - W*| <= 1e-3 at 10 s and time_to_converge <= 1 s from W0 = [1, 1, 1];
    from [0.5, 0.5, 0.5] it takes longer (measured 2.45 s: Gamma_3 = 0.01 is slow)."""
    res, met = _run("rsrl_orp", {"W0": W0})
    assert res.status == "ok" and res.steps == 10000
    assert met["weights_max_abs_error"] <= 1e-3, met["weights_final"]
    assert met["time_to_converge"] is not None and met["time_to_converge"] <= t_max
    assert met["buffer_rank"] == 3


W0_ALG4 = ([1.0, 1.0, 1.0], [0.5, 0.5, 0.5], [2.0, 0.0, 2.0])


@pytest.mark.parametrize("W0", W0_ALG4)
def test_orp_alg4_does_not_diverge(W0):
    """rsrl_orp_alg4 with the defaults (alg4_data = 1: stored model terms re-evaluated under W_k, the exact
    off-policy residual; xi_rate = 1: line 4 of Alg. 4 on ||Wdot||): bounded weights, the state converges,
    rank(B) = 3 at every logged step after 0.1 s.  Without probing W does not reach W* in 10 s (measured
    max|W - W*| = 0.29, 0.14, 0.82): lambda_min(B) of the 5 samples stays 1e-3 ... 1e-1."""
    res, met = _run("rsrl_orp_alg4", {"W0": W0})
    assert res.status == "ok"
    W = res.block("W", 3)
    assert np.all(np.isfinite(W)) and np.abs(W).max() < 10.0
    assert met["final_state_norm"] < 0.05
    t = res.col("t")
    assert res.col("buffer_rank")[t >= 0.1].min() == 3


def test_orp_alg4_literal_reading_diverges_with_rank_2():
    """Mechanism of the divergence from the admissible W0 = [0.5, 0.5, 0.5]: with xi compared to the per-step
    increment (xi_rate = 0) Alg. 4 turns sequential at 1 kHz as soon as ||Wdot|| < 1, the last P = 5 samples
    (5 ms) fill the buffer, rank(B) = 2 until 1 s, and W drifts along the unidentified direction until the
    policy destabilises the plant -- with frozen (alg4_data = 0) as well as re-evaluated data."""
    for data in (0, 1):
        res, met = _run("rsrl_orp_alg4", {"W0": [0.5, 0.5, 0.5], "xi_rate": 0, "alg4_data": data})
        t = res.col("t")
        assert res.col("buffer_rank")[(t >= 0.1) & (t <= 1.0)].max() == 2
        assert met["final_state_norm"] > 1e3


@pytest.fixture(scope="module")
def probed():
    out = {}
    for data in (0, 1):
        for W0 in W0_ALG4:
            out[data, tuple(W0)] = _run("rsrl_orp_alg4", {"W0": W0, "probe_amp": 1.0, "alg4_data": data})[1]
    for W0 in W0_ALG4:
        out["amp2", tuple(W0)] = _run("rsrl_orp_alg4", {"W0": W0, "probe_amp": 2.0})[1]
    return out


def test_orp_alg4_with_probing_converges_to_w_star(probed):
    """With a documented exploration signal (probe_amp = 2, a departure: Sec. 5.2.2 uses none) and
    re-evaluated data, Alg. 4 reaches W* (measured max|W - W*| at 10 s: 1.0e-3, 1.1e-3, 1.1e-2)."""
    errs = [probed["amp2", tuple(W0)]["weights_max_abs_error"] for W0 in W0_ALG4]
    assert errs[0] <= 2e-3 and errs[1] <= 2e-3 and errs[2] <= 2e-2, errs


def test_orp_alg4_frozen_data_is_biased_under_probing(probed):
    """Same trajectories' kind (probe_amp = 1): frozen (Y_l, Theta_l) carry the recording policy's residual
    R (u_l - u*)^2, re-evaluated ones do not; measured errors frozen 0.07, 0.19, 0.43 vs 0.012, 0.023, 0.15."""
    for W0 in W0_ALG4:
        e0, e1 = probed[0, tuple(W0)]["weights_max_abs_error"], probed[1, tuple(W0)]["weights_max_abs_error"]
        assert e1 < e0 and e0 > 0.05, (W0, e0, e1)


@pytest.fixture(scope="module")
def crsp_sweep(tmp_path_factory):
    return run_sweep("rsrl_crsp_2dof", "rsrl_crsp_2dof_starts", tmp_path_factory.mktemp("crsp"))


def test_crsp_sweep_meets_the_acceptance(crsp_sweep):
    """8 initial positions x delta in {[-1,-1], [0.5,-0.5], [1,1]} (``models/sweeps/rsrl_crsp_2dof_starts``):
    zero state and input violations, final ||x|| <= 0.05 at the printed gains (Gamma = I) with the
    documented pd_guard safeguard -- every criterion of the sweep holds in every run."""
    records, summary = crsp_sweep
    assert len(records) == 24 and len({r["params"]["x0"] for r in records}) == 8
    assert {"final_state_norm <= 0.05", "state_violations == 0", "input_violations == 0"} <= set(summary["pass_rate"])
    assert all(rate == 1.0 for rate in summary["pass_rate"].values()), summary["pass_rate"]


@pytest.mark.slow
def test_crsp_sweep_without_guard_reports_its_failures(tmp_path):
    """The method as printed (pd_guard = 0, Gamma = I): some cases leave the state constraint (the controller
    refuses the state, status outside_set, counted as a state violation; measured 12 of 24 pass); each
    failure is such a run, and the passing ones meet the acceptance.  (Why: models/rsrl_crsp_2dof.py.)"""
    records, summary = run_sweep("rsrl_crsp_2dof", "rsrl_crsp_2dof_starts", tmp_path, "--set", "pd_guard=0")
    ok = [r for r in records if r["status"] == "ok"]
    assert 0 < len(ok) < len(records)
    for r in ok:
        assert r["metrics"]["final_state_norm"] <= 0.05 and r["metrics"]["state_violations"] == 0
    for r in records:
        if r["status"] != "ok":
            assert r["status"] == "outside_set" and r["metrics"]["state_violations"] >= 1
            assert r["metrics"]["state_margin"] < 0.05      # max x1^2 + x2^2 > 0.95 of the bound 1
    assert summary["pass_rate"]["input_violations == 0"] == 1.0


#: the default suite runs the first 21 s of the 40-s PP-OTCP scenario (every claim below is decided by then:
#: the errors peak in the first second and stay below 0.02 after 20 s); the full length and the quadratic-cost
#: comparison run with -m slow (a PP-OTCP step costs about 1.2 ms on x86-64: `safegen bench rsrl_pp_otcp_2dof`)
PP_DURATION = 21.0


@pytest.fixture(scope="module")
def pp_run():
    return _run("rsrl_pp_otcp_2dof", {"duration": PP_DURATION})


@pytest.fixture(scope="module")
def quadratic_run():
    return _run("rsrl_otcp_2dof_quadratic", {"duration": PP_DURATION})


def test_pp_otcp_has_no_ppf_violations(pp_run):
    res, met = pp_run
    assert res.status == "ok" and res.steps == round(PP_DURATION / 1e-3)
    assert met["ppf_violations"] == 0
    assert max(res.monitors["ppf_violations"]["max_abs"]) < 1.0
    _assert_decided_by_the_initial_policy(res, met)


@pytest.mark.slow
def test_pp_otcp_full_length_has_no_ppf_violations():
    res, met = _run("rsrl_pp_otcp_2dof", {})
    assert res.status == "ok" and res.steps == 40000 and met["ppf_violations"] == 0


@pytest.mark.slow
def test_quadratic_variant_reports_its_violations(quadratic_run):
    res, met = quadratic_run
    assert res.status == "ok"
    # the count and the monitored peak of |e_i / rho_i| agree (a violation means a peak >= 1)
    assert (met["ppf_violations"] > 0) == (max(res.monitors["ppf_violations"]["max_abs"]) >= 1.0)


def _assert_decided_by_the_initial_policy(res, met) -> None:
    """From e(0) = [0.1, -0.1, 0, 0] the errors only decay (peak max|e_i/rho_i| is the first second, 0.097, for
    both costs; below 0.02 after 20 s) under the initial policy plus the exact feed-forward u_d: the state penalty
    makes no visible difference, so Fig. 5.7's violation cannot appear here."""
    assert res.status == "ok" and met["ppf_violations"] == 0
    t = res.col("t")
    cols = [c for c in res.columns if c.startswith("e_over_rho")]
    E = np.abs(np.stack([res.col(c) for c in cols], 1)).max(1)
    assert E.max() == E[t <= 1.0].max() and E.max() < 0.1
    assert E[t >= 20].max() < 0.02


@pytest.mark.slow
def test_fig_5_7_comparison_from_the_default_start_is_decided_by_the_initial_policy(quadratic_run):
    _assert_decided_by_the_initial_policy(*quadratic_run)


def test_fig_5_7_comparison_from_a_start_near_the_barrier():
    """From e(0) = [0.16, -0.16, 0, 0] (q0 = [0.66, 0.84]): the quadratic cost violates the PPF (then
    leaves the declared measurement ranges: implausible_input), the PP-OTCP run reaches its own barrier |e_i| < alpha_i rho_i (alpha_i =
    0.2..0.25, inside the PPF) and the controller stops with outside_set -- no PPF violation, but no
    tracking either: the learned policy does not keep e inside alpha rho from there."""
    res_q, met_q = _run("rsrl_otcp_2dof_quadratic", {"x0_pp": [0.66, 0.84, 0.0, 0.0]})
    assert met_q["ppf_violations"] > 0
    res_p, met_p = _run("rsrl_pp_otcp_2dof", {"x0_pp": [0.66, 0.84, 0.0, 0.0]})
    assert met_p["ppf_violations"] == 0 and res_p.status == "outside_set"
