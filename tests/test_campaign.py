"""Campaigns: designs, records, resume after a kill, failures recorded, Dask, falsification."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

import safegen.models as catalogue
from safegen import campaign
from safegen.cli import main
from safegen.errors import ParameterError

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
               "--workers", "2", "--out", str(out)])
    assert rc == 0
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
