"""Campaigns: designs, records, resume after a kill, failures recorded, Dask, falsification."""
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pyarrow.parquet as pq
import pytest

import safegen.models as catalogue
from safegen import campaign
from safegen.cli import main
from safegen.errors import DeclarationError, ParameterError
from safegen.results import margin_metric, set_margin
from safegen.spec import Falsification, Monitor, SearchRange

SHORT = ["--set", "duration=0.2"]


def test_design_expansion_is_deterministic_and_complete():
    d = campaign.Design("m", grid=(("a", (1.0, 2.0)), ("b", ("x", "y"))),
                        random=(("c", campaign.parse_distribution("uniform(0, 1)")),), samples=3, seeds=(1, 2),
                        design_seed=5)
    runs = d.runs()
    assert len(runs) == 2 * 2 * 3 * 2
    assert [r.id for r in runs] == [r.id for r in d.runs()]                 # same ids and values each time
    assert len({r.id for r in runs}) == len(runs)
    assert runs[0].set_args()[:2] == ["a=1", "b=x"] and runs[-1].set_args()[-1] == "seed=2"
    cs = [dict(r.overrides)["c"] for r in runs]
    assert all(0 <= c <= 1 for c in cs) and len(set(cs)) == 3


@pytest.mark.parametrize("text, err", [("uniform(1, 0)", "a < b"), ("normal(0, -1)", "s > 0"), ("gauss(0,1)", "expected"),
                                       ("choice()", "at least one")])
def test_bad_distributions_are_refused(text, err):
    with pytest.raises(ParameterError, match=err):
        campaign.parse_distribution(text)


def test_seeds_and_grid_parsing():
    assert campaign.parse_seeds("3..5") == (3, 4, 5) and campaign.parse_seeds("1,7") == (1, 7)
    with pytest.raises(ParameterError):
        campaign.parse_seeds("5..3")
    assert campaign.parse_grid("x1_0=[0,1],[0.5,2]") == ("x1_0", ([0.0, 1.0], [0.5, 2.0]))


def test_sweep_records_table_summary_and_a_failing_run(tmp_path, capsys):
    """One run of the grid starts at 200 rad/s and fails in its first step: recorded with its status, the
    campaign completes, and the table and pass rates say so."""
    out = tmp_path / "c"
    rc = main(["sweep", "blf_cl_2dof", "--grid", "x2_0=[0.5,0],[200,200]", *SHORT,
               "--workers", "2", "--out", str(out), "--table", "x2_0,status,performance_margin,max_abs_tracking_error"])
    assert rc == 0
    table = (out / "table.md").read_text().splitlines()
    assert table[0] == "| x2_0 | status | performance_margin | max_abs_tracking_error |" and len(table) == 4
    assert table[2].startswith("| [0.5,0] | ok | 0.") and "implausible_input" in table[3]
    figs = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert "margin_performance_margin_histogram.png" in figs and "margin_safety_margin_vs_x2_00.png" in figs
    recs = [json.loads(p.read_text()) for p in sorted((out / "records").glob("*.json"))]
    assert len(recs) == 2 and all(r["outcome"] == "finished" for r in recs)
    statuses = [r["status"] for r in recs]
    assert statuses.count("ok") == 1   # the other: implausible_input (200 rad/s is outside the velocity range)
    t = pq.read_table(out / "results.parquet")
    assert t.num_rows == 2 and "param.x2_0" in t.column_names and "metric.theta_rel_error" in t.column_names
    summ = json.loads((out / "summary.json").read_text())
    assert summ["pass_rate"]["status ok"] == 0.5
    assert "metric" not in capsys.readouterr().err


def test_timeouts_are_recorded_and_do_not_stop_the_campaign(tmp_path):
    out = tmp_path / "t"
    assert main(["sweep", "blf_cl_2dof", "--grid", "kt=100,200", "--timeout", "0.01", *SHORT,
                 "--workers", "2", "--out", str(out)]) == 0
    recs = [json.loads(p.read_text()) for p in (out / "records").glob("*.json")]
    assert len(recs) == 2 and {r["outcome"] for r in recs} == {"timeout"}


def test_resume_after_a_kill_repeats_no_finished_run(tmp_path):
    out = tmp_path / "k"
    cmd = [sys.executable, "-m", "safegen.cli", "sweep", "blf_cl_2dof", "--grid", "kt=100,150,200,250,300",
           *SHORT, "--workers", "1", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 300
    while time.time() < deadline and len(list((out / "records").glob("*.json"))) < 2:
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    first = {p.name: p.read_text() for p in (out / "records").glob("*.json")}
    assert 2 <= len(first) < 5, "the kill came too late to test resuming"
    res = subprocess.run(cmd + ["--resume"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert f"({len(first)} already recorded)" in res.stderr
    after = {p.name: p.read_text() for p in (out / "records").glob("*.json")}
    assert len(after) == 5 and all(after[k] == v for k, v in first.items())
    # a second campaign in the same folder without --resume is refused
    assert main(["sweep", "blf_cl_2dof", "--grid", "kt=1,2", *SHORT, "--out", str(out)]) == 2


def test_dask_local_cluster_gives_the_same_records(tmp_path):
    from distributed import LocalCluster

    local, remote = tmp_path / "local", tmp_path / "dask"
    args = ["sweep", "blf_cl_2dof", "--grid", "kh=0.001,0.002", *SHORT]
    assert main(args + ["--workers", "2", "--out", str(local)]) == 0
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None) as cluster:
        assert main(args + ["--scheduler", cluster.scheduler_address, "--out", str(remote)]) == 0
    a = {p.name: json.loads(p.read_text()) for p in (local / "records").glob("*.json")}
    b = {p.name: json.loads(p.read_text()) for p in (remote / "records").glob("*.json")}
    assert a.keys() == b.keys() and len(a) == 2
    for k in a:
        assert a[k]["metrics"] == b[k]["metrics"] and a[k]["code"] == b[k]["code"] != ""


def test_falsification_beats_random_sampling_on_a_known_landscape(tmp_path, monkeypatch):
    """CMA-ES against uniform sampling with the same budget on an objective whose minimum is known
    (the runs are replaced by a function of the parameters, so the search itself is what is tested)."""
    m = catalogue.load("blf_cl_2dof")
    target = np.array([0.031, -0.043])

    def fake_task(model, spec_id, set_args, backend, run_dir, timeout):
        x = [float(a.split("=", 1)[1].strip("[]").split(",")[1]) for a in set_args if a.startswith("x2_0=")][0]
        y = [float(a.split("=", 1)[1].strip("[]").split(",")[0]) for a in set_args if a.startswith("x2_0=")][0]
        val = float(np.hypot(y - target[0], x - target[1]))
        return {"id": spec_id, "outcome": "finished", "status": "ok", "metrics": {"margin": val}, "code": ""}

    monkeypatch.setattr(campaign, "run_task", fake_task)
    variables = [campaign.parse_vary("x2_0[0]=[-0.1,0.1]", m), campaign.parse_vary("x2_0[1]=[-0.1,0.1]", m)]
    results = {}
    for method in ("cmaes", "random"):
        camp = campaign.Campaign(tmp_path / method, m.name)
        results[method] = campaign.falsify(camp, m, variables, "margin", 120, method=method, seed=1)
    assert results["cmaes"]["runs"] == results["random"]["runs"] == 120
    # measured: CMA-ES 1.7e-4, uniform sampling 8.0e-3 (seeds 1-3: 1.7e-4..6.3e-4 vs 8.0e-3..8.1e-3)
    assert results["cmaes"]["worst"]["value"] < 0.25 * results["random"]["worst"]["value"]
    assert results["cmaes"]["worst"]["value"] < 2e-3
    best = results["cmaes"]["best_so_far"]
    assert all(b2 <= b1 for b1, b2 in zip(best, best[1:]))
    from safegen.plots.campaigns import falsification_figure

    fig = falsification_figure(results["cmaes"], tmp_path / "fig", results["random"])
    assert fig[0].name == "falsification_history.png" and fig[0].stat().st_size > 1000
    line = campaign.run_line(m.name, results["cmaes"]["worst"]["params"])
    assert line.startswith("safegen run blf_cl_2dof --set x2_0=[")


def test_vary_refuses_unknown_and_vector_parameters():
    m = catalogue.load("blf_cl_2dof")
    with pytest.raises(ParameterError, match="no parameter"):
        campaign.parse_vary("nope=[0,1]", m)
    with pytest.raises(ParameterError, match="vary one entry"):
        campaign.parse_vary("x2_0=[0,1]", m)
    with pytest.raises(ParameterError, match="lo < hi"):
        campaign.parse_vary("kt=[2,1]", m)


def test_set_margin_is_the_distance_to_the_nearest_bound_and_negative_outside():
    mon = Monitor("performance_violations", "e1", "ka", "kb", lower_sign=-1.0)
    values = {"ka": np.array([0.1, 0.2]), "kb": np.array([0.3, 0.3])}
    inside = {"min": [-0.05, -0.15], "max": [0.25, 0.0]}        # margins 0.05, 0.05 / 0.05, 0.3
    assert margin_metric(mon) == "performance_margin"
    assert set_margin(mon, values, inside) == pytest.approx(0.05)
    left = {"min": [-0.12, 0.0], "max": [0.0, 0.0]}             # 0.02 below -ka[0]
    assert set_margin(mon, values, left) == pytest.approx(-0.02)
    assert set_margin(mon, values, {"min": [], "max": []}) is None


def test_declared_falsifications_are_checked_against_the_parameters():
    m = catalogue.load("cbf_reach_avoid")
    for ranges, err in [((SearchRange("nope", 0, 1),), "unknown parameter"),
                        ((SearchRange("p0", 0, 1),), "one entry at a time"),
                        ((SearchRange("p0[2]", 0, 1),), "2 entries"),
                        ((SearchRange("goal_tol", -1, 1),), "domain")]:
        with pytest.raises(DeclarationError, match=err):
            dataclasses.replace(m, falsification=Falsification("min_barrier", ranges))
    with pytest.raises(DeclarationError, match="lo < hi"):
        Falsification("min_barrier", (SearchRange("goal_tol", 1.0, 0.5),))


@pytest.mark.parametrize("name", ["cbf_reach_avoid", "issblf_3dof", "ilcbf_outdoor"])
def test_a_declared_search_corner_runs_and_reports_its_objective(tmp_path, name):
    """The box corner of every declared range (all low ends) is a valid run that reports the objective."""
    m = catalogue.load(name)
    f = m.falsification
    variables = [campaign.parse_vary(r.vary, m) for r in f.ranges]
    ov = dict(campaign.overrides_for(m.resolve(dict(f.fixed)), variables, np.zeros(len(variables)), dict(f.fixed)))
    ov["duration"] = 1.0
    sets = [a for k, v in ov.items() for a in ("--set", f"{k}={campaign.format_override(v)}")]
    assert main(["run", name, *sets, "--out", str(tmp_path)]) in (0, 1)
    metrics = json.loads((tmp_path / "summary.json").read_text())["metrics"]
    assert np.isfinite(metrics[f.objective])


def test_falsify_without_vary_searches_the_declared_ranges(tmp_path, monkeypatch, capsys):
    """``safegen falsify MODEL`` takes the model's ranges, objective and fixed --set values."""
    seen = []

    def fake_task(model, spec_id, set_args, backend, run_dir, timeout):
        seen.append(set_args)
        payload = float([a for a in set_args if a.startswith("payload=")][0].split("=")[1])
        return {"id": spec_id, "outcome": "finished", "status": "ok", "code": "",
                "metrics": {"safety_margin": 0.01 - 0.02 * payload}}

    monkeypatch.setattr(campaign, "run_task", fake_task)
    rc = main(["falsify", "issblf_3dof", "--budget", "6", "--workers", "2", "--out", str(tmp_path / "f")])
    out = capsys.readouterr().out
    assert rc == 1 and "guarantee VIOLATED: safety_margin < 0" in out     # payloads above 0.5 kg "fail"
    assert len(seen) == 6 and all("duration=18" in a for a in seen)
    names = {a.split("=")[0] for a in seen[0]}
    assert {"payload", "disturbance_torque", "noise_std", "seed"} <= names
    res = json.loads((tmp_path / "f" / "falsification.json").read_text())
    assert [v["name"] for v in res["variables"]][:2] == ["payload", "disturbance_torque[0]"]


def test_cases_go_together_and_sweep_files_are_checked(tmp_path):
    d = campaign.Design("m", grid=(("a", (1.0, 2.0)),),
                        cases=(("fast", (("h", 0.001), ("n", 2))), ("slow", (("h", 0.01), ("n", 20)))))
    runs = [dict(r.overrides) for r in d.runs()]
    assert len(runs) == 4 and {(r["h"], r["n"]) for r in runs} == {(0.001, 2), (0.01, 20)}
    with pytest.raises(ParameterError, match="varied twice"):
        campaign.Design("m", grid=(("h", (1.0,)),), cases=(("x", (("h", 2.0),)),))
    bad = tmp_path / "bad.toml"
    bad.write_text('model = "blf_cl_2dof"\ngird = {kt = [1, 2]}\n')
    with pytest.raises(ParameterError, match="unknown key.*gird"):
        campaign.design_from_file(bad)
    bad.write_text('model = "blf_cl_2dof"\ncriteria = ["theta_rel_error about 0.01"]\n')
    with pytest.raises(ParameterError, match="METRIC OP VALUE"):
        campaign.design_from_file(bad)
    with pytest.raises(ParameterError, match="no sweep file 'nope'"):
        campaign.find_sweep_file("nope", "issblf_3dof")


def test_every_shipped_sweep_file_names_its_model_and_valid_runs():
    """The sweep files next to the models (``models/sweeps``): each names a catalogue model, expands to runs
    whose parameters that model accepts, and its criteria parse."""
    shipped = campaign.shipped_sweeps()
    assert {"issblf_3dof_payload_torque_noise", "rsrl_crsp_2dof_starts", "iadp_pendulum_rates",
            "issblf_tool_2dof_rates", "ilcbf_maze_seeds"} <= set(shipped)
    for name, path in shipped.items():
        design, opts = campaign.design_from_file(path)
        m = catalogue.load(design.model)
        runs = design.runs()
        assert runs, name
        for spec in runs:
            m.resolve(dict(spec.overrides))
        assert name in campaign.shipped_sweeps(design.model)
    design, _ = campaign.design_from_file(shipped["issblf_3dof_payload_torque_noise"])
    assert len(design.runs()) == 100


def test_criteria_read_vector_metrics_as_their_largest_magnitude():
    rec = {"outcome": "finished", "status": "ok", "metrics": {"e[0]": 0.01, "e[1]": -0.03, "n": 2}}
    assert campaign.parse_criterion("e <= 0.02").holds(rec) is False
    assert campaign.parse_criterion("e <= 0.05").holds(rec) is True
    assert campaign.parse_criterion("n == 2").holds(rec) is True
    crit = [c.name for c in campaign.default_criteria(catalogue.load("cbf_reach_avoid"), ("collisions == 0",))]
    assert crit[0] == "status ok" and "goal_reached == 1" in crit and crit.count("collisions == 0") == 1
