"""Smoke test of the benchmark scripts' generation and verification paths (2-DoF robot, no timing).

The Pinocchio C++ program takes about a minute to compile, so it is not built here; the
generated C is checked against Python Pinocchio instead, and the C++ model emitter only for
its structure.
"""
import shutil

import numpy as np
import pytest

from safegen.benchmarks import _cbench as cb
from safegen.benchmarks import dynamics, scaling

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not installed")

ROBOT = "double_pendulum"


def test_dynamics_generated_c_agrees_with_pinocchio(tmp_path):
    setup = dynamics.prepare_robot(ROBOT, nsamples=8, seed=1)
    exe, facts = dynamics.build_generated_program([setup], tmp_path)
    errors = dynamics.verify_generated_against_python(setup, exe, rtol=1e-9, ncheck=8)
    assert set(errors) == {"tau", "M", "Mtri", "G", "Y"}
    assert max(errors.values()) < 1e-12
    assert facts[ROBOT]["c_lines"] > 0


def test_dynamics_cxx_program_text():
    setup = dynamics.prepare_robot(ROBOT, nsamples=4, seed=1)
    text = dynamics.cxx_driver([setup])
    assert text.count("model.addJoint(") == setup.n
    for call in ("pinocchio::rnea(", "pinocchio::crba(", "computeGeneralizedGravity(", "computeJointTorqueRegressor("):
        assert call in text
    assert all(f'"gen_{c}"' in text for c in dynamics.GEN_CASES)


def test_synthetic_chain_is_a_serial_chain():
    model = cb.synthetic_chain(12)
    assert model.nv == 12
    assert list(model.parents)[1:] == list(range(12))  # joint k hangs from joint k - 1
    lo, hi = np.asarray(model.lowerPositionLimit), np.asarray(model.upperPositionLimit)
    assert np.all(lo == -np.pi) and np.all(hi == np.pi)


def test_scaling_kernels_agree(tmp_path):
    robot = scaling.build_symbolic(ROBOT, "base")
    objects, facts = scaling.generate_and_compile(robot, tmp_path, "-O2")
    inputs = {ROBOT: scaling.sample_inputs(robot, 8, seed=3)}
    exe = scaling.build_program([robot], inputs, objects, tmp_path, "-O2")
    errors = scaling.verify(robot, inputs[ROBOT], exe, rtol=1e-9)
    assert set(errors) == set(scaling.CASES) | {"rnea_vs_model"}
    assert max(errors.values()) < 1e-12
    assert facts["all"]["lines"] > facts["kernels"]["lines"] > 0


def test_controller_step_only_and_stack_evals(tmp_path, capsys):
    """The controller-step benchmark's selection options: one model, two stack_evals values, one row each."""
    import json

    from safegen.benchmarks import controller_step
    assert controller_step.main(["--only", "blf_cl_2dof", "--stack-evals", "1,14", "--duration", "0.2",
                                 "--repeat", "1", "--out", str(tmp_path)]) == 0
    rows = json.loads((tmp_path / "controller_step.json").read_text())
    assert [(r["model"], r["stack_evals"]) for r in rows] == [("blf_cl_2dof", 1), ("blf_cl_2dof", 14)]
    assert all(r["status"] == "ok" and r["steps"] == 200 for r in rows)


def test_mujoco_table_has_the_three_plants_per_model(tmp_path):
    from safegen.benchmarks import mujoco_table

    out = tmp_path / "mujoco-table.md"
    assert mujoco_table.main(["--set", "duration=0.3", "--out", str(out), "blf_cl_2dof"]) == 0
    text = out.read_text()
    assert "--set duration=0.3 blf_cl_2dof" in text and "do not edit" in text
    rows = [line for line in text.splitlines() if line.startswith("| C harness") or line.startswith("| MuJoCo")]
    assert len(rows) == 3 and all("| ok | 300 |" in r for r in rows)
    assert mujoco_table.main(["rsrl_orp"]) == 2 and not (tmp_path / "other.md").exists()


def test_mujoco_mobile_table_runs_both_plants_per_seed_and_resumes_from_its_log(tmp_path, capsys):
    import json

    from safegen.benchmarks import mujoco_mobile_table as mmt

    log, out = tmp_path / "runs.jsonl", tmp_path / "table.md"
    args = ["--seeds", "2", "--set", "duration=0.3", "--log", str(log), "--out", str(out), "ilcbf_maze"]
    assert mmt.main(args) == 0
    recs = [json.loads(line) for line in log.read_text().splitlines()]
    assert sorted((r["seed"], r["plant"]) for r in recs) == [(2, "C harness"), (2, "MuJoCo")]
    by = {r["plant"]: r for r in recs}
    assert all(r["status"] == "ok" and r["steps"] == 3 for r in recs)
    assert by["MuJoCo"]["mj_collisions"] == 0 and by["C harness"]["mj_collisions"] is None
    assert by["MuJoCo"]["mj_min_distance"] == pytest.approx(by["MuJoCo"]["min_barrier"], abs=1e-12)
    assert "--set seed=2" in by["MuJoCo"]["command"] and "--plant mujoco" in by["MuJoCo"]["command"]
    # the maze's acceptance scenario (400 s) first, the command line's --set after it (so 0.3 s here)
    assert by["MuJoCo"]["sets"] == ["duration=400", "duration=0.3"]
    text = out.read_text()
    assert "| 2 | MuJoCo | ok | 3 |" in text and "do not edit" in text
    capsys.readouterr()
    assert mmt.main(args) == 0                           # everything is in the log: nothing runs again
    assert "..." not in capsys.readouterr().err and len(log.read_text().splitlines()) == 2
    assert mmt.main(["--seeds", "1-3", "--set", "duration=0.3", "--page-only", "--log", str(log), "ilcbf_maze"]) == 0
    assert capsys.readouterr().out.count("not run") == 4
    assert mmt.main(["--seeds", "2", "--page-only", "--log", str(log), "ilcbf_maze"]) == 0
    assert capsys.readouterr().out.count("not run") == 2      # a run of another scenario is another run
    assert mmt.main(["blf_cl_2dof"]) == 2 and mmt.main(["--seeds", "0"]) == 2
    assert mmt.parse_seeds("1,4,7-9") == [1, 4, 7, 8, 9]
    assert mmt.main(["--mismatch", "optimistic", "ilcbf_maze"]) == 2
    assert mmt.plants_of("realistic")[-1] == ("MuJoCo, realistic mismatch",
                                              ("--plant", "mujoco", "--mismatch", "realistic"))


def test_own_robots_table_writes_runs_and_checks_a_urdf_with_no_edit(tmp_path, capsys):
    """The own-robots page on the test arm of test_own_robots (a URDF file): new, run, check in a scratch
    folder, a row with status, violations and the check's verdict; a malformed case is refused."""
    from safegen.benchmarks import own_robots_table as ort
    from test_own_robots import ARM

    urdf = tmp_path / "two_link.urdf"
    urdf.write_text(ARM)
    out = tmp_path / "own.md"
    assert ort.main(["--case", f"cl_blf:{urdf}", "--duration", "2", "--check-duration", "0.2",
                     "--work", str(tmp_path / "work"), "--out", str(out)]) == 0
    text = out.read_text()
    row = next(line for line in text.splitlines() if line.startswith("| `cl_blf`"))
    assert "| two_link.urdf | ok | 2000 of 2000 |" in row and "performance_violations 0" in row and "| pass |" in row
    assert "1 of 1 cases" in text and "do not edit" in text
    assert (tmp_path / "work" / "cases" / "cl_blf_two_link" / "cl_blf_two_link.py").exists()
    with pytest.raises(SystemExit):
        ort.main(["--case", "cl_blf"])
