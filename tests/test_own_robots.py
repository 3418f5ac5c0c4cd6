"""Bring your own robot: URDF validation, ``safegen new``, user models found by every command, their
generated code outside the package."""
import json
import textwrap
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import safegen.models as catalogue
from safegen import export
from safegen.cli import main
from safegen.errors import DeclarationError
from safegen.rigidbody import urdf_check

#: a two-link arm about parallel z axes under gravity along -y, with limits, inertias and friction
ARM = """<?xml version="1.0"?>
<robot name="test_arm">
  <link name="base"/>
  <link name="upper">
    <inertial><origin xyz="0.15 0 0"/><mass value="1.5"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.012" iyz="0" izz="0.012"/></inertial>
  </link>
  <link name="fore">
    <inertial><origin xyz="0.12 0 0"/><mass value="0.8"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.005" iyz="0" izz="0.005"/></inertial>
  </link>
  <link name="tool"/>
  <joint name="shoulder" type="revolute"><parent link="base"/><child link="upper"/>
    <axis xyz="0 0 1"/><limit lower="-1.5" upper="1.5" velocity="3" effort="20"/>
    <dynamics damping="0.1"/></joint>
  <joint name="elbow" type="revolute"><parent link="upper"/><child link="fore"/>
    <origin xyz="0.3 0 0"/><axis xyz="0 0 1"/><limit lower="-2" upper="2" velocity="3" effort="10"/>
    <dynamics damping="0.1"/></joint>
  <joint name="flange" type="fixed"><parent link="fore"/><child link="tool"/><origin xyz="0.25 0 0"/></joint>
</robot>
"""


#: the same arm with a light third link: 3 joints for the 2-D task (redundant by one)
ARM3 = ARM.replace("""  <link name="tool"/>""", """  <link name="hand">
    <inertial><origin xyz="0.08 0 0"/><mass value="0.4"/>
      <inertia ixx="0.0005" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/></inertial>
  </link>
  <link name="tool"/>""").replace("""  <joint name="flange" type="fixed"><parent link="fore"/><child link="tool"/><origin xyz="0.25 0 0"/></joint>""",
                                  """  <joint name="wrist" type="revolute"><parent link="fore"/><child link="hand"/>
    <origin xyz="0.25 0 0"/><axis xyz="0 0 1"/><limit lower="-2" upper="2" velocity="3" effort="5"/>
    <dynamics damping="0.1"/></joint>
  <joint name="flange" type="fixed"><parent link="hand"/><child link="tool"/><origin xyz="0.15 0 0"/></joint>""")


@pytest.fixture
def isolated(monkeypatch, tmp_path):
    """No user model paths, environment or generated root from another test; the folder to work in."""
    monkeypatch.delenv(catalogue.MODELS_ENV, raising=False)
    monkeypatch.delenv(export.GENERATED_ENV, raising=False)
    monkeypatch.setattr(catalogue, "_paths", [])
    monkeypatch.setattr(catalogue, "_user", None)
    monkeypatch.setattr(export, "_user_root", None)
    monkeypatch.chdir(tmp_path)
    yield tmp_path
    for name in [n for n in catalogue._cache if n not in catalogue.CATALOGUE]:
        del catalogue._cache[name]


def _urdf(tmp_path: Path, text: str, name: str = "arm.urdf") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def test_new_build_run_check_on_a_urdf_written_here(isolated, capsys):
    """`safegen new cl_blf` on a URDF of this test, then build, run and check with no edit: no violation,
    check passing; the generated code goes to ./generated, not into the package."""
    urdf = _urdf(isolated, ARM)
    assert main(["new", "cl_blf", "--urdf", str(urdf), "--name", "my_arm", "--out", "mine"]) == 0
    decl = isolated / "mine" / "my_arm.py"
    text = decl.read_text()
    assert "MODELS = {NAME: model}" in text and "Q_AMP" in text and "#: frequencies" in text
    assert main(["--models", "mine", "build", "my_arm"]) == 0
    assert (isolated / "generated" / "my_arm" / "manifest.json").exists()
    assert not (export.GENERATED / "my_arm").exists()
    assert main(["run", "my_arm", "--models", "mine", "--set", "duration=4", "--out", "run"]) == 0   # after the command
    summary = json.loads((isolated / "run" / "summary.json").read_text())
    assert summary["status"] == "ok"
    assert summary["metrics"]["performance_violations"] == 0 and summary["metrics"]["safety_violations"] == 0
    assert main(["--models", "mine", "check", "my_arm", "--set", "duration=1"]) == 0
    # the same URDF as a MuJoCo plant: its dynamics equal the declared plant's, the loop the harness's
    assert main(["--models", "mine", "check", "my_arm", "--plant", "mujoco"]) == 0
    capsys.readouterr()
    assert main(["--models", "mine", "list"]) == 0
    assert "my_arm" in capsys.readouterr().out


def test_new_iss_blf_tracks_its_circle_on_a_urdf_written_here(isolated):
    """`safegen new iss_blf` on the same arm (planar: 2 joints, task x-y): the circle in the safe set with
    no edit, C against Python passing."""
    urdf = _urdf(isolated, ARM)
    assert main(["new", "iss_blf", "--urdf", str(urdf), "--ee", "tool", "--name", "my_iss", "--out", "mine",
                 "--duration", "5"]) == 0
    assert main(["--models", "mine", "run", "my_iss", "--out", "run"]) == 0
    summary = json.loads((isolated / "run" / "summary.json").read_text())
    assert summary["status"] == "ok" and summary["steps"] == 5000
    assert summary["metrics"]["safety_violations"] == 0 and summary["metrics"]["safety_margin"] > 0.009
    assert main(["--models", "mine", "check", "my_iss", "--set", "duration=1"]) == 0


def test_new_iss_blf_on_a_redundant_arm_has_the_posture_task(isolated):
    """`safegen new iss_blf` on a 3-joint arm for a 2-D task: the null-space posture task on (measurement
    [p, p', p'', q, q'], rest posture = start, gains from M(q0)), and its generated C matches the Python
    reference (`safegen check`)."""
    urdf = _urdf(isolated, ARM3)
    assert main(["new", "iss_blf", "--urdf", str(urdf), "--ee", "tool", "--name", "my_redundant", "--out", "mine",
                 "--duration", "1"]) == 0
    catalogue.add_path(isolated / "mine")
    m = catalogue.load("my_redundant")
    v = m.resolve()
    c = m.controller
    assert c.posture and (c.m, c.nu, c.nmeas) == (2, 3, 12)
    np.testing.assert_allclose(v["q_rest"], v["q0"])
    assert np.all(v["posture_kp"] > 0) and np.all(v["posture_kd"] > 0)
    assert main(["--models", "mine", "build", "my_redundant"]) == 0
    assert main(["--models", "mine", "check", "my_redundant", "--set", "duration=0.3"]) == 0


def test_a_joint_that_does_not_move_the_end_effector_gets_a_zero_g_bar_column(isolated):
    """The chapter-3 recipe on the 3-joint arm with a roll joint about the tool's axis (it turns the tool, not
    its point; its mass off the axis couples it to the others, so g = J M^-1 has a column there): that
    joint's g_bar column is 0 (the increments never command it), the others are not, and the posture task
    holds it (N has its unit vector)."""
    from safegen.models.iss_blf_robots import chapter3_model
    from safegen.rigidbody import robots

    roll = ARM3.replace("""  <joint name="flange" type="fixed"><parent link="hand"/><child link="tool"/><origin xyz="0.15 0 0"/></joint>""",
                        """  <link name="flange_link">
    <inertial><origin xyz="0 0.03 0"/><mass value="0.1"/>
      <inertia ixx="0.0002" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0001"/></inertial>
  </link>
  <joint name="roll" type="revolute"><parent link="hand"/><child link="flange_link"/>
    <origin xyz="0.15 0 0"/><axis xyz="1 0 0"/><limit lower="-3" upper="3" velocity="3" effort="2"/>
    <dynamics damping="0.01"/></joint>
  <joint name="flange" type="fixed"><parent link="flange_link"/><child link="tool"/></joint>""")
    urdf = _urdf(isolated, roll, "roll.urdf")
    m = chapter3_model("my_roll", robots.load_robot(str(urdf)), "tool", duration=1.0)
    v = m.resolve()
    G = v["gbar"].reshape(m.controller.m, m.controller.nu)
    assert m.controller.nu == 4 and m.controller.posture
    assert np.all(G[:, 3] == 0.0) and np.all(np.linalg.norm(G[:, :3], axis=0) > 0)
    N = np.eye(4) - np.linalg.pinv(G) @ G
    np.testing.assert_allclose(N[:, 3], np.eye(4)[3], atol=1e-12)


def test_new_iadp_track_on_a_urdf_written_here(isolated):
    """`safegen new iadp_track` on the same arm: tracks its reference inside the joint limits with no edit,
    C against Python passing."""
    urdf = _urdf(isolated, ARM)
    assert main(["new", "iadp_track", "--urdf", str(urdf), "--name", "my_iadp", "--out", "mine",
                 "--duration", "5"]) == 0
    assert main(["--models", "mine", "run", "my_iadp", "--out", "run"]) == 0
    summary = json.loads((isolated / "run" / "summary.json").read_text())
    assert summary["status"] == "ok" and summary["steps"] == 5000
    assert summary["metrics"]["safety_violations"] == 0
    assert max(summary["metrics"]["max_abs_tracking_error"]) < 0.01
    assert main(["--models", "mine", "check", "my_iadp", "--set", "duration=1"]) == 0


def test_iadp_track_bounds_each_joints_learned_acceleration_as_printed(isolated, capsys):
    """The recipe's beta_i g_bar_i is the printed beta times the printed g_bar for every joint (a single beta
    lets a light wrist's learned increment accelerate it hundreds of times more than the printed arm's);
    the notes `safegen new` prints name the declaration it wrote, not a temporary file."""
    from safegen.models import iadp_track_robots as rec

    urdf = _urdf(isolated, ARM)
    assert main(["new", "iadp_track", "--urdf", str(urdf), "--name", "my_beta", "--out", "mine"]) == 0
    out = capsys.readouterr().out
    notes = next(line for line in out.splitlines() if "notes:" in line)
    assert "user model from mine/my_beta.py" in notes and ".my_beta-" not in out
    assert main(["--models", "mine", "show", "my_beta", "--full"]) == 0     # registers the folder
    capsys.readouterr()
    model = catalogue.load("my_beta")
    values = model.resolve({})
    assert np.allclose(values["beta"] * values["gbar"], rec.PRINTED_BETA * rec.PRINTED_GBAR_MAX, rtol=1e-6)
    assert np.all(model.resolve({"beta": 0.1})["beta"] == 0.1)     # a scalar sets every joint's


def test_new_cl_blf_with_coulomb_friction_learns_a_column_per_joint(isolated, capsys):
    """`safegen new cl_blf --friction viscous+coulomb`: the regressor gains a smoothed Coulomb column per
    joint, Y(q, q', q'') theta_b equals Pinocchio's RNEA plus fv q' + fc tanh(q' / v) at random points,
    and the generated C passes `safegen check` (per function and in closed loop)."""
    import pinocchio as pin

    from safegen.models import blf_cl_robots as rec

    urdf = _urdf(isolated, ARM.replace('<dynamics damping="0.1"/>', '<dynamics damping="0.1" friction="0.3"/>'))
    assert main(["new", "cl_blf", "--urdf", str(urdf), "--name", "my_dry", "--out", "mine",
                 "--friction", "viscous+coulomb", "--duration", "2"]) == 0
    assert main(["--models", "mine", "show", "my_dry"]) == 0
    capsys.readouterr()
    model = catalogue.load("my_dry")
    robot = pin.buildModelFromUrdf(str(urdf))
    _, manip, base, theta_b = rec.robot_dynamics("my_dry", robot, "viscous+coulomb")
    n = robot.nv
    assert [nm for nm in base.names if nm.startswith("fc")] == ["fc1", "fc2"]
    assert model.plant.params[0].size == manip.m == len(base.names)
    qdd = ca.SX.sym("qdd", n)
    f = ca.Function("Ytheta", [manip.q, manip.qd, qdd, manip.theta], [manip.Y(qdd) @ manip.theta])
    rng = np.random.default_rng(3)
    data = robot.createData()
    for _ in range(5):
        q, qd, a = (rng.uniform(-1, 1, n) for _ in range(3))
        expected = pin.rnea(robot, data, q, qd, a) + 0.1 * qd + 0.3 * np.tanh(qd / rec.COULOMB_SMOOTHING)
        assert np.allclose(np.asarray(f(q, qd, a, theta_b)).ravel(), expected, rtol=1e-10, atol=1e-12)
    assert main(["--models", "mine", "check", "my_dry", "--set", "duration=0.5", "--samples", "20"]) == 0
    assert main(["new", "iss_blf", "--urdf", str(urdf), "--ee", "tool", "--name", "x", "--out", "mine",
                 "--friction", "viscous+coulomb"]) == 2
    assert "only cl_blf learns its friction" in capsys.readouterr().err


@pytest.mark.slow
def test_new_iadp_track_on_a_seven_joint_arm(isolated):
    """xarm7 with all 7 joints: `safegen new iadp_track` runs with no edit and no violation (20 s)."""
    assert main(["new", "iadp_track", "--urdf", "xarm7", "--out", "mine", "--duration", "20"]) == 0
    assert main(["--models", "mine", "run", "iadp_track_xarm7", "--out", "run"]) == 0
    summary = json.loads((isolated / "run" / "summary.json").read_text())
    assert summary["status"] == "ok" and summary["metrics"]["safety_violations"] == 0


def test_user_models_from_the_environment_and_an_entry_point(isolated, monkeypatch, capsys):
    """SAFEGEN_MODELS finds a file; the entry-point group finds a package's models; clashes are refused."""
    f = isolated / "extra.py"
    f.write_text(textwrap.dedent("""
        import dataclasses
        import safegen.models as catalogue

        def small():
            return dataclasses.replace(catalogue.load("blf_cl_2dof"), name="blf_small_copy")

        MODELS = {"blf_small_copy": small}
    """))
    monkeypatch.setenv(catalogue.MODELS_ENV, str(f))
    assert "blf_small_copy" in catalogue.names() and catalogue.is_user_model("blf_small_copy")
    assert catalogue.load("blf_small_copy").name == "blf_small_copy"
    assert export.root_for("single", "blf_small_copy") == isolated / "generated" / "single"
    assert export.root_for("double", "blf_cl_2dof") == export.GENERATED
    # an installed package's entry point (a dist-info on sys.path)
    pkg = isolated / "site"
    (pkg / "thirdparty_models").mkdir(parents=True)
    (pkg / "thirdparty_models" / "__init__.py").write_text(f.read_text().replace("blf_small_copy", "blf_pkg_copy"))
    dist = pkg / "thirdparty_models-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: thirdparty-models\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[safegen.models]\nthirdparty = thirdparty_models\n")
    monkeypatch.syspath_prepend(str(pkg))
    monkeypatch.setattr(catalogue, "_user", None)
    assert {"blf_small_copy", "blf_pkg_copy"} <= set(catalogue.names())
    # a model with a catalogue name is refused by name
    f.write_text("MODELS = {'blf_cl_2dof': lambda: None}\n")
    monkeypatch.setattr(catalogue, "_user", None)
    with pytest.raises(Exception, match="name of a catalogue model"):
        catalogue.names()
    f.write_text("X = 1\n")
    monkeypatch.setattr(catalogue, "_user", None)
    assert main(["list"]) == 2
    assert "defines no MODELS" in capsys.readouterr().err


BROKEN = {
    "not xml": ("<robot name='x'><link name='a'>", "not well-formed XML"),
    "floating base": (ARM.replace('type="revolute"><parent link="base"/>', 'type="floating"><parent link="base"/>', 1),
                      "floating or planar base"),
    "closed chain": (ARM.replace('<joint name="flange" type="fixed"><parent link="fore"/>',
                                 '<joint name="loop" type="fixed"><parent link="base"/><child link="fore"/></joint>'
                                 '<joint name="flange" type="fixed"><parent link="fore"/>'), "closed kinematic chain"),
    "mimic": (ARM.replace('<dynamics damping="0.1"/></joint>\n  <joint name="flange"',
                          '<mimic joint="shoulder"/><dynamics damping="0.1"/></joint>\n  <joint name="flange"'),
              "mimic joints are not supported"),
    "massless moving link": (ARM.replace('<mass value="0.8"/>\n      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.005" '
                                         'iyz="0" izz="0.005"/>', '<mass value="0"/>'), "mass matrix would be singular"),
    "negative mass": (ARM.replace('<mass value="0.8"/>', '<mass value="-0.8"/>'), "mass must be positive"),
    "non-PSD inertia": (ARM.replace('ixx="0.001" ixy="0"', 'ixx="-0.001" ixy="0"'), "not positive semi-definite"),
    "triangle inequality": (ARM.replace('ixx="0.002" ixy="0" ixz="0" iyy="0.012" iyz="0" izz="0.012"',
                                        'ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.012"'),
                            "triangle inequality"),
    "no limits": (ARM.replace('<limit lower="-2" upper="2" velocity="3" effort="10"/>', ''), "no finite position limits"),
    "no velocity limit": (ARM.replace('velocity="3" effort="10"', 'effort="10"'), "no positive velocity limit"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_a_urdf_the_methods_cannot_use_gives_one_clear_error_and_writes_nothing(isolated, capsys, case):
    text, message = BROKEN[case]
    urdf = _urdf(isolated, text)
    with pytest.raises(DeclarationError, match=message):
        urdf_check.check_urdf(urdf)
    assert main(["new", "cl_blf", "--urdf", str(urdf), "--out", "mine"]) == 2
    errors = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("safegen: error:")]
    assert len(errors) == 1 and message in errors[0]
    assert not (isolated / "mine").exists() or not any((isolated / "mine").iterdir())


def test_new_refuses_what_it_cannot_write(isolated, capsys):
    urdf = _urdf(isolated, ARM)
    assert main(["new", "iss_blf", "--urdf", str(urdf)]) == 2
    assert "give --ee FRAME" in capsys.readouterr().err
    assert main(["new", "cl_blf", "--urdf", str(urdf), "--name", "blf_cl_2dof"]) == 2
    assert "catalogue model" in capsys.readouterr().err
    assert main(["new", "cl_blf", "--urdf", str(urdf), "--ee", "nope"]) == 2
    assert "no such frame" in capsys.readouterr().err
    assert main(["new", "cl_blf", "--urdf", "no_such_robot"]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["--models", "missing_dir", "list"]) == 2
    assert not (isolated / "models").exists()


def test_every_example_robot_data_arm_passes_or_is_refused_by_name():
    """The checker on the robots safegen ships access to: the arms the catalogue uses pass; what fails
    names the rule (mimic fingers, continuous-joint-free pendulums without limits, a base without joints)."""
    from safegen.rigidbody import robots

    ok, refused = [], {}
    for name, path in sorted(robots.available_robots().items()):
        try:
            urdf_check.check_urdf(path)
            urdf_check.check_mass_matrix(robots.load_robot(name), name)
            ok.append(name)
        except DeclarationError as exc:
            refused[name] = str(exc)
    assert {"ur5", "xarm7", "kinova", "lsr_3dof", "z1"} <= set(ok)
    assert "mimic" in refused["panda"] and "no joint moves" in refused["hector"]


@pytest.mark.slow
def test_new_build_run_check_from_a_non_editable_install(tmp_path):
    """The same from `pip install .` (not editable) into a fresh virtual environment: the harness ships in
    the package, every model is generated into ./generated, nothing is written into site-packages."""
    import subprocess
    import sys

    root = Path(__file__).resolve().parent.parent
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py = venv / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "-q", str(root)], check=True, capture_output=True)
    work = tmp_path / "work"
    work.mkdir()
    urdf = _urdf(work, ARM)
    safegen = [str(venv / "bin" / "safegen")]

    def sg(*args):
        res = subprocess.run(safegen + list(args), cwd=work, capture_output=True, text=True)
        assert res.returncode == 0, res.stderr
        return res.stdout

    sg("new", "cl_blf", "--urdf", str(urdf), "--name", "my_arm", "--out", "mine")
    sg("--models", "mine", "build", "my_arm")
    sg("--models", "mine", "run", "my_arm", "--set", "duration=4", "--out", "run")
    summary = json.loads((work / "run" / "summary.json").read_text())
    assert summary["status"] == "ok" and summary["metrics"]["safety_violations"] == 0
    sg("--models", "mine", "check", "my_arm", "--set", "duration=1")
    site = subprocess.run([str(py), "-c", "import safegen, pathlib; print(pathlib.Path(safegen.__file__).parent)"],
                          capture_output=True, text=True, check=True).stdout.strip()
    assert (work / "generated" / "my_arm").is_dir() and not (Path(site) / "generated").exists()
