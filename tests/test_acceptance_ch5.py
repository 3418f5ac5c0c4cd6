"""Issue #4 acceptance figures, measured with the C backend (the C-vs-Python agreement is
tests/test_c_vs_reference.py).  The numbers are recomputed on every run, nothing is pasted."""
import numpy as np
import pytest

import safegen.models as catalogue
from safegen import build, export
from safegen.results import build_summary


def _run(name, overrides):
    m = catalogue.load(name)
    assert not export.stale_files(m)
    values = m.resolve(overrides)
    res = build.run_c(m, values)
    return res, build_summary(m, values, res)["metrics"]


@pytest.mark.parametrize("W0,t_max", [([1.0, 1.0, 1.0], 1.0), ([0.5, 0.5, 0.5], 3.0), ([2.0, 0.0, 2.0], 1.0)])
def test_orp_alg5_converges_to_w_star(W0, t_max):
    """rsrl_orp, Algorithm 5: max|W - W*| <= 1e-3 at 10 s and time_to_converge <= 1 s from W0 = [1, 1, 1]
    (issue #4); from [0.5, 0.5, 0.5] it takes longer (measured 2.45 s: Gamma_3 = 0.01 is slow)."""
    res, met = _run("rsrl_orp", {"W0": W0})
    assert res.status == "ok" and res.steps == 10000
    assert met["weights_max_abs_error"] <= 1e-3, met["weights_final"]
    assert met["time_to_converge"] is not None and met["time_to_converge"] <= t_max
    assert met["buffer_rank"] == 3


@pytest.mark.parametrize("W0", [[1.0, 1.0, 1.0], [2.0, 0.0, 2.0], pytest.param(
    [0.5, 0.5, 0.5], marks=pytest.mark.xfail(strict=True, reason="measured: Algorithm 4 as printed drives W to "
                                             "[-3.31, 0.80, -0.18] and the plant diverges (|x(10 s)| = 1.5e6) "
                                             "although W0 is admissible"))])
def test_orp_alg4_does_not_diverge(W0):
    """rsrl_orp_alg4 (Algorithm 4 as printed): the weights stay bounded and the state does not grow from
    admissible W0; where they end depends on W0 (recorded Theta_l of earlier policies bias the fit:
    at W* the recorded residual is R (u_l - u*(x_l))^2 >= 0, not 0)."""
    res, met = _run("rsrl_orp_alg4", {"W0": W0})
    assert res.status == "ok"
    W = res.block("W", 3)
    assert np.all(np.isfinite(W)) and np.abs(W).max() < 10.0
    assert met["final_state_norm"] < 0.05


def test_orp_alg4_result_depends_on_w0():
    finals = [np.array(_run("rsrl_orp_alg4", {"W0": w})[1]["weights_final"]) for w in ([1, 1, 1], [2, 0, 2])]
    assert np.abs(finals[0] - finals[1]).max() > 1e-2


@pytest.fixture(scope="module")
def crsp_sweeps():
    from safegen.models.rsrl_crsp_2dof import sweep

    return {"printed": sweep(), "gamma_0.1": sweep(overrides={"Gamma": 0.1})}


def test_crsp_sweep_with_gamma_0_1_meets_the_acceptance(crsp_sweeps):
    """8 initial positions x delta in {[-1,-1], [0.5,-0.5], [1,1]}: zero state and input violations,
    final ||x|| <= 0.05 -- with Gamma = 0.1 I (the other gains as printed)."""
    rows = crsp_sweeps["gamma_0.1"]
    assert len(rows) == 24 and len({r["q0"] for r in rows}) == 8
    bad = [(r["delta"], r["q0"], r["status"], r["final_norm"]) for r in rows if not r["ok"]]
    assert not bad, bad


def test_crsp_sweep_with_printed_gains_reports_its_failures(crsp_sweeps):
    """With the printed Gamma = I some cases leave the state constraint (the controller refuses the
    state, status outside_set, counted as a state violation); each failure is such a run, and the
    passing ones meet the acceptance.  (Why: see the README's chapter-5 section.)"""
    rows = crsp_sweeps["printed"]
    for r in rows:
        if r["ok"]:
            assert r["final_norm"] <= 0.05 and r["state_violations"] == 0
        else:
            assert r["status"] == "outside_set" and r["state_violations"] >= 1 and r["max_radius_sq"] > 0.95
    assert all(r["input_violations"] == 0 for r in rows)


def test_pp_otcp_has_no_ppf_violations():
    res, met = _run("rsrl_pp_otcp_2dof", {})
    assert res.status == "ok" and res.steps == 40000
    assert met["ppf_violations"] == 0
    assert max(res.monitors["ppf_violations"]["max_abs"]) < 1.0


def test_quadratic_variant_reports_its_violations():
    res, met = _run("rsrl_otcp_2dof_quadratic", {})
    assert res.status == "ok"
    # the count and the monitored peak of |e_i / rho_i| agree (a violation means a peak >= 1)
    assert (met["ppf_violations"] > 0) == (max(res.monitors["ppf_violations"]["max_abs"]) >= 1.0)
