"""safegen fuzz: every model's step contract under injected faults in the sanitizer build, a fuzzer that
can fail (a deliberately broken controller), replay of a reproducer, and the command line's errors.

The sanitizer drivers are compiled once per model into generated/MODEL/build/fuzz/ (all models in one
pool of compilers, each source only when it changed).  Budgets are in controller steps (deterministic for
a seed), never in seconds.
"""
import contextlib
import io
import shutil
import subprocess
import sys

import pytest

import safegen.models as catalogue
from safegen import fuzz
from conftest import family_params
from safegen.cli import main

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="safegen fuzz needs gcc and its sanitizers")

MODELS = catalogue.names()
SEED = 1
STEPS = 3000
#: models whose steps cost milliseconds under the sanitizers get fewer (still enough for what they find)
BUDGET = {"blf_cl_ur5": 1500, "blf_cl_panda": 1500, "rsrl_pp_otcp_2dof": 1000, "rsrl_otcp_2dof_quadratic": 1000,
          "ilcbf_outdoor": 1500, "ilcbf_maze": 1500}

@pytest.fixture(scope="module")
def drivers(request):
    """The sanitizer drivers of the models this session tests, built up front in one pool of compilers
    (the stale check of generated/ included)."""
    names = {item.callspec.params["name"] for item in request.session.items
             if getattr(item, "callspec", None) is not None and "name" in item.callspec.params}
    return fuzz.build_drivers([catalogue.load(n) for n in MODELS if n in names or not names])


@pytest.mark.parametrize("name", family_params(MODELS))
def test_step_contract_holds_under_fuzzing(drivers, name, tmp_path):
    """Zero contract violations and sanitizer reports for every model (before the parameter domains were
    generated into init, the boundary sweep found a signed overflow in the chapter-2 models'
    stack_evals, a division by zero by record_every in the chapter-7 models and a non-finite held
    thrust from T_init = +inf in iadp_track_quadrotor)."""
    m = catalogue.load(name)
    steps = BUDGET.get(name, STEPS)
    res = fuzz.fuzz(m, m.resolve(), steps=steps, seed=SEED, out=tmp_path, check_stale=False, max_violations=1)
    assert res.violations == 0, "\n".join(fuzz.format_reproducer(v) for v in res.distinct)
    assert res.steps == steps and res.episodes > 1 and res.init_trials > 1


def test_fast_math_build_runs_the_same_checks(tmp_path):
    """-O3 -ffast-math, no sanitizers: whatever it finds is reported the same way (NaN tests compiled away
    by -ffinite-math-only typically show as nonfinite_command)."""
    m = catalogue.load("issblf_tool_2dof")
    res = fuzz.fuzz(m, m.resolve(), steps=500, seed=SEED, out=tmp_path, fast_math=True, max_violations=2)
    assert res.mode == "fast-math" and res.episodes > 1
    assert fuzz.build_dir(m, fast_math=True).name == "fuzz-fast-math"
    for v in res.distinct:
        assert v.path is not None and v.path.exists() and v.kind in ("nonfinite_command", "nonfinite_held_command",
                                                                       "held_command", "state_changed", "signal")


# ------------------------------------------------------------------------- the fuzzer can fail
BROKEN = {
    # a rejected step still counts itself: the state changes on a failure status
    "state": ("if (st == {M}_STATUS_NONFINITE_INPUT) {{\n        s->k += 1;\n    }}", "state_changed (nonfinite_input)"),
    # a failed step writes one entry past the command array
    "overflow": ("if (st == {M}_STATUS_OUTSIDE_SET) {{\n        cmd[{M}_NU] = 0.0;\n    }}", "stack-buffer-overflow"),
}


@pytest.fixture(scope="module")
def broken(tmp_path_factory):
    """issblf_tool_2dof's generated controller, its step wrapped by each defect of BROKEN."""
    m = catalogue.load("issblf_tool_2dof")
    src = fuzz.export.GENERATED / m.name
    roots = {}
    for key, (code, _) in BROKEN.items():
        root = tmp_path_factory.mktemp(f"broken_{key}")
        shutil.copytree(src, root / m.name, ignore=shutil.ignore_patterns("build"))
        c = root / m.name / f"{m.name}_controller.c"
        text = c.read_text()
        assert text.count(f"int {m.name}_step(") == 1
        M = m.name.upper()
        c.write_text(text.replace(f"int {m.name}_step(", "static int sg_real_step(") + f"""
int {m.name}_step(const {m.name}_params_t *p, {m.name}_state_t *s, const double meas[{M}_NMEAS],
                  const double ref[{M}_NREF], double cmd[{M}_NU])
{{
    const int st = sg_real_step(p, s, meas, ref, cmd);
    {code.format(M=M)}
    return st;
}}
""")
        roots[key] = root
    return m, roots


@pytest.fixture(scope="module")
def broken_runs(broken, tmp_path_factory):
    """`safegen fuzz` on each broken controller: {key: (exit status, stdout, out dir)}."""
    m, roots = broken
    runs = {}
    for key, root in roots.items():
        out = tmp_path_factory.mktemp(f"out_{key}")
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            rc = main(["fuzz", m.name, "--generated", str(root), "--steps", "2000", "--seed", "3", "--out", str(out),
                       "--max-violations", "1"])
        runs[key] = rc, buf.getvalue(), out / m.name
    return runs


@pytest.mark.parametrize("key", list(BROKEN))
def test_broken_controller_is_reported_with_a_reproducer(broken, broken_runs, key):
    m, _ = broken
    rc, printed, out = broken_runs[key]
    assert rc == 1
    assert BROKEN[key][1] in printed and "1 violation" in printed and "reproducer:" in printed
    repro = (out / "repro-1.txt").read_text()
    for token in (f"model {m.name}", "seed 3", "episode ", "\nstep ", "init L1 ", "\nmeas ", "\nref ", "case-begin",
                  "param control_period "):
        assert token in repro, token
    assert BROKEN[key][1] in repro and "shrunk" in repro and (out / "summary.json").exists()


def test_replay_of_a_reproducer(broken, broken_runs, capsys):
    m, roots = broken
    repro = broken_runs["state"][2] / "repro-1.txt"
    assert main(["fuzz", m.name, "--generated", str(roots["state"]), "--replay", str(repro)]) == 1
    assert "reproduced: state_changed (nonfinite_input)" in capsys.readouterr().out
    assert main(["fuzz", "--generated", str(roots["state"]), "--replay", str(repro)]) == 1   # model from the file
    capsys.readouterr()
    assert main(["fuzz", m.name, "--replay", str(repro)]) == 0            # the real controller passes
    assert "passes" in capsys.readouterr().out


def test_ddmin_finds_the_minimal_subset():
    calls = []

    def test(sub):
        calls.append(len(sub))
        return 3 in sub and 17 in sub

    assert sorted(fuzz._ddmin(list(range(40)), test)) == [3, 17]
    assert len(calls) < 60


# ----------------------------------------------------------------------------- command line
def cli_error(capsys, *args) -> str:
    """stderr of `safegen fuzz ARGS`, which must exit with status 2."""
    try:
        rc = main(["fuzz", *args])
    except SystemExit as exc:           # argparse refuses the value
        rc = exc.code
    assert rc == 2, args
    return capsys.readouterr().err


def test_bad_input_is_a_clear_error(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    err = cli_error(capsys, "blf_cl_2dofx", "--steps", "10")
    assert "unknown model" in err and "blf_cl_2dof" in err
    for bad, msg in (("0", "must be at least 1"), ("-5", "must be at least 1"), ("abc", "not an integer")):
        err = cli_error(capsys, "blf_cl_2dof", "--steps", bad)
        assert "--steps" in err and msg in err, err
    assert "--seconds" in cli_error(capsys, "blf_cl_2dof", "--seconds", "-1")
    assert "does not exist" in cli_error(capsys, "blf_cl_2dof", "--replay", str(tmp_path / "missing.txt"))
    other = tmp_path / "other.txt"
    other.write_text("model rsrl_orp\ncase-begin\nlength 1\ncase-end\n")
    assert "reproducer for rsrl_orp" in cli_error(capsys, "blf_cl_2dof", "--replay", str(other))
    assert "exactly one MODEL" in cli_error(capsys, "blf_cl_2dof", "rsrl_orp", "--set", "kt=1")
    assert "unknown parameter" in cli_error(capsys, "blf_cl_2dof", "--set", "kq=1")
    assert not (tmp_path / "runs").exists()         # nothing written


def test_help_names_the_command():
    p = subprocess.run([sys.executable, "-m", "safegen.cli", "fuzz", "--help"], capture_output=True, text=True)
    assert p.returncode == 0 and "--replay" in p.stdout and "--fast-math" in p.stdout and "sanitizer" in p.stdout


def test_campaign_script_prints_the_table(tmp_path, capsys):
    from safegen.benchmarks import fuzz_campaign

    assert fuzz_campaign.main(["--steps", "300", "--models", "issblf_tool_2dof", "rsrl_orp", "--out",
                               str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "model" in out and "sanit." in out and "issblf_tool_2dof" in out and "total: 600 steps, 0 violations" in out
    assert (tmp_path / "campaign.json").exists() and (tmp_path / "rsrl_orp" / "summary.json").exists()
