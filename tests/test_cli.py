"""The CLI contract (scripts depend on it): commands, outputs, exit codes, errors."""
import json
import subprocess
import sys

import pytest

from safegen.cli import main


def run(*args):
    return subprocess.run([sys.executable, "-m", "safegen.cli", *args], capture_output=True, text=True)


def test_list_and_show(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "blf_cl_2dof " in out and "Sec. 2.5.1" in out and "blf_cl_2dof_switch" in out
    assert main(["show", "blf_cl_2dof"]) == 0
    out = capsys.readouterr().out
    for token in ("kt", "200", "(2.41)", "Alg. 1", "theta_hat0", "performance set", "regressors", "blf_terms",
                  "operations", "P_MAX = 14"):
        assert token in out


def test_unknown_model_and_set_are_errors(tmp_path):
    p = run("show", "blf_cl_3dofx")
    assert p.returncode == 2 and "unknown model" in p.stderr
    p = run("run", "blf_cl_2dof", "--set", "kq=3", "--out", str(tmp_path / "o"))
    assert p.returncode == 2 and "unknown parameter" in p.stderr
    p = run("run", "blf_cl_2dof", "--set", "x1_0=[0.3,2]", "--out", str(tmp_path / "o"))
    assert p.returncode == 2 and "performance set" in p.stderr
    assert not (tmp_path / "o").exists()              # nothing half-written


#: `safegen run` prints a short table, not the summary
RUN_TABLE_MAX_LINES = 15


@pytest.mark.parametrize("backend", ["c", "python"])
def test_run_writes_csv_and_summary(tmp_path, backend, capsys):
    out = tmp_path / backend
    assert main(["run", "blf_cl_2dof", "--backend", backend, "--set", "duration=0.5", "--set", "k1=[40,30]",
                 "--out", str(out)]) == 0
    table = capsys.readouterr().out.splitlines()
    s = json.loads((out / "summary.json").read_text())
    assert 3 <= len(table) <= RUN_TABLE_MAX_LINES
    assert table[0].startswith(f"blf_cl_2dof ({backend} backend): status ok, 500 of 500 steps (0.5 s at 0.001 s)")
    row = {ln.split("  ")[1].strip(): ln for ln in table[1:] if ln.startswith("  ") and "  " in ln[2:]}
    err = s["metrics"]["max_abs_tracking_error"]
    assert row["max |e1| per joint"].endswith(f"[{err[0]:.4g}, {err[1]:.4g}] rad")
    assert "performance_violations 0, safety_violations 0" in row["monitor violations"]
    assert table[-1] == f"  wrote {out / 'trajectory.csv'}, {out / 'summary.json'}"
    for key in ("model", "backend", "control_period", "duration", "steps", "status", "params", "metrics"):
        assert key in s
    assert s["backend"] == backend and s["steps"] == 500 and s["status"] == "ok"
    assert s["params"]["k1"] == [40.0, 30.0] and s["params"]["P"] == 7
    for key in ("theta_hat_final", "theta_true_final", "theta_rel_error", "performance_violations",
                "safety_violations", "max_abs_tracking_error", "stack_rank", "stack_min_singular_value"):
        assert key in s["metrics"]
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert header[:5] == ["t", "q1", "q2", "qd1", "qd2"] and "theta_hat_1" in header
    assert not list(out.glob(".*tmp*"))


def test_run_json_and_a_stopped_run(tmp_path, capsys):
    """--json prints status, steps and every metric but the monitors' details (the summary's); a run that
    stops says why in the table and exits 1."""
    out = tmp_path / "j"
    assert main(["run", "rsrl_orp", "--set", "duration=0.3", "--out", str(out), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    s = json.loads((out / "summary.json").read_text())
    assert printed["status"] == s["status"] == "ok" and printed["steps"] == s["steps"] == 300
    assert printed["metrics"] == {k: v for k, v in s["metrics"].items() if k != "monitors"}
    assert main(["run", "issblf_3dof", "--set", "noise_std=0.02", "--set", "duration=0.05",
                 "--out", str(tmp_path / "stop")]) == 1
    table = capsys.readouterr().out.splitlines()
    assert "status outside_set" in table[0] and len(table) <= RUN_TABLE_MAX_LINES
    assert table[1] == "  stopped: tracking error outside the BLF performance set; command held"


def test_check_and_bench(capsys):
    assert main(["check", "blf_cl_2dof", "--set", "duration=0.5", "--samples", "20"]) == 0
    out = capsys.readouterr().out
    assert "check: passed" in out and "worst relative deviation" in out and "theta_hat_1" in out
    assert main(["bench", "blf_cl_2dof", "--set", "duration=1", "--python-steps", "200"]) == 0
    b = json.loads(capsys.readouterr().out)
    assert b["c_step_us"]["median_us"] > 0 and b["python_over_c_median"] > 1
    mem = b["memory"]
    assert mem["ram_bytes"] == mem["params_bytes"] + mem["state_bytes"] > 0
    assert mem["data_bytes"] == mem["bss_bytes"] == 0 and mem["stack_bound_bytes"] > 0


def test_build_check_reports_current(capsys):
    assert main(["build", "--check"]) == 0


def test_help_explains():
    p = run("--help")
    assert p.returncode == 0 and "examples:" in p.stdout
    p = run("run", "--help")
    assert "--set" in p.stdout and "--backend" in p.stdout and "--json" in p.stdout
    p = run("plot", "--help")
    assert p.returncode == 0 and "examples:" in p.stdout and "--format" in p.stdout and "--run" in p.stdout
