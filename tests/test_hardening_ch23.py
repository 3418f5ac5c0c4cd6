"""Chapters 2 and 3 (cl_blf, iss_blf, iss_blf_quadrotor): parameter domains, input plausibility,
actuator limits and the projection of the learned estimate, in the generated C and the Python reference.

The closed-loop cases run the real harness (``harness/sg_harness.c``) compiled against a thin wrapper
of the model's ``sg_harness_config.h``: the wrapper injects one measurement outlier at a chosen step,
records every step's status and the range of every measurement and reference entry, and lets the run
go on after ``implausible_input`` (the controller has already held its command: what a supervisor on
hardware does).  Everything else -- plant, sensor, noise, monitors, metrics -- is the harness's own.
"""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
from cdriver import c_assign, controller_assignments

import safegen.models as catalogue
from safegen import build, export, status
from safegen.results import RunResult, build_summary, columns, read_csv

ROOT = Path(__file__).resolve().parents[1]
STRICT = ["cc", "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-O2"]

WRAPPER = r"""
#define sg_ctrl_step sg_ctrl_step_real
#include "{gen}/sg_harness_config.h"
#undef sg_ctrl_step
#include <stdio.h>
#include <stdlib.h>

static long sgw_k = 0;
static double sgw_mmin[SG_NMEAS], sgw_mmax[SG_NMEAS], sgw_rmin[SG_NREF], sgw_rmax[SG_NREF];

static void sgw_report(void)
{{
    int i;
    fprintf(stderr, "range meas_min");
    for (i = 0; i < SG_NMEAS; ++i) fprintf(stderr, " %.17g", sgw_mmin[i]);
    fprintf(stderr, "\nrange meas_max");
    for (i = 0; i < SG_NMEAS; ++i) fprintf(stderr, " %.17g", sgw_mmax[i]);
    fprintf(stderr, "\nrange ref_min");
    for (i = 0; i < SG_NREF; ++i) fprintf(stderr, " %.17g", sgw_rmin[i]);
    fprintf(stderr, "\nrange ref_max");
    for (i = 0; i < SG_NREF; ++i) fprintf(stderr, " %.17g", sgw_rmax[i]);
    fprintf(stderr, "\n");
}}

/* the harness's controller step with one outlier injected at step SGW_K (entry SGW_INDEX) */
static int sg_ctrl_step(const sg_params_t *p, sg_ctrl_state_t *s, const double *meas, const double *ref, double *u)
{{
    double m[SG_NMEAS];
    int st, i;
    if (sgw_k == 0) {{
        for (i = 0; i < SG_NMEAS; ++i) {{ sgw_mmin[i] = HUGE_VAL; sgw_mmax[i] = -HUGE_VAL; }}
        for (i = 0; i < SG_NREF; ++i) {{ sgw_rmin[i] = HUGE_VAL; sgw_rmax[i] = -HUGE_VAL; }}
        atexit(sgw_report);
    }}
    memcpy(m, meas, sizeof(m));
    for (i = 0; i < SG_NMEAS; ++i) {{
        if (m[i] < sgw_mmin[i]) sgw_mmin[i] = m[i];
        if (m[i] > sgw_mmax[i]) sgw_mmax[i] = m[i];
    }}
    for (i = 0; i < SG_NREF; ++i) {{
        if (ref[i] < sgw_rmin[i]) sgw_rmin[i] = ref[i];
        if (ref[i] > sgw_rmax[i]) sgw_rmax[i] = ref[i];
    }}
    if (sgw_k == {K}L) {{
        m[{index}] = {value};
    }}
    st = sg_ctrl_step_real(p, s, m, ref, u);
    if (st != 0) {{
        fprintf(stderr, "status %ld %d\n", sgw_k, st);
    }}
    ++sgw_k;
    return st == {implausible} ? 0 : st;   /* command held by the controller; the loop goes on */
}}
"""


def gen_dir(model) -> Path:
    """The committed generated/<model>/, which must be current (``safegen build`` after any change)."""
    stale = export.stale_files(model, export.GENERATED)
    assert not stale, f"generated/{model.name} is out of date: run `safegen build {model.name}`"
    return Path(export.GENERATED) / model.name


_BUILT: dict[str, Path] = {}


def build_objects(model, workdir: Path) -> Path:
    """Compile generated/<model>/ into a private build dir (the committed sources; once per model)."""
    if model.name in _BUILT:
        return _BUILT[model.name]
    b = Path(workdir) / "build"
    subprocess.run(["make", "-s", "-C", str(gen_dir(model)), f"BUILD={b}", "all",
                    f"HARNESS_DIR={Path(export.HARNESS).resolve()}"], check=True, capture_output=True)
    _BUILT[model.name] = b
    return b


def replay(model, values, workdir: Path, outlier=None):
    """Run the harness with an optional ``outlier = (step, entry, value)``; returns (RunResult, metrics,
    {step: status} of the non-ok steps, measured ranges {meas_min, meas_max, ref_min, ref_max})."""
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    b = build_objects(model, workdir)
    k, index, value = outlier if outlier is not None else (-1, 0, 0.0)
    wrap = workdir / "wrap"
    wrap.mkdir(exist_ok=True)
    (wrap / "sg_harness_config.h").write_text(WRAPPER.format(
        gen=gen_dir(model).resolve(), K=int(k), index=int(index), value=repr(float(value)),
        implausible=status.IMPLAUSIBLE_INPUT))
    name = model.name
    objs = [b / f"{name}_{part}.o" for part in ("controller", "controller_kernels", "plant", "plant_kernels",
                                                 "scenario_kernels")]
    exe = workdir / "replay"
    subprocess.run([*STRICT, f"-I{wrap}", f"-I{gen_dir(model)}", str(ROOT / "harness" / "sg_harness.c"),
                    *map(str, objs), "-lm", "-o", str(exe)], check=True)
    out = workdir / "out"
    out.mkdir(exist_ok=True)
    build.write_params_file(out / "params.txt", model, values)
    proc = subprocess.run([str(exe), "--params", str(out / "params.txt"), "--out", str(out)],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    statuses, ranges = {}, {}
    for line in proc.stderr.splitlines():
        f = line.split()
        if f[0] == "status":
            statuses[int(f[1])] = int(f[2])
        elif f[0] == "range":
            ranges[f[1]] = np.array([float(x) for x in f[2:]])
    summary = json.loads((out / "harness_summary.json").read_text())
    cols, data = read_csv(out / "trajectory.csv")
    assert cols == columns(model)
    res = RunResult(name, "c", cols, data, summary["status"], int(summary["steps"]), summary["monitors"])
    res.extra["advisory_steps"] = int(summary.get("advisory_steps", 0))
    res.extra["command_increments"] = summary.get("command_increments", {})
    return res, build_summary(model, values, res)["metrics"], statuses, ranges


def compile_controller_driver(model, source: str, workdir: Path) -> Path:
    """A driver compiled with the committed controller sources only (no plant), strict flags."""
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    g = gen_dir(model)
    (workdir / "drv.c").write_text(source)
    exe = workdir / "drv"
    subprocess.run([*STRICT, f"-I{g}", str(workdir / "drv.c"), str(g / f"{model.name}_controller.c"),
                    str(g / f"{model.name}_controller_kernels.c"), "-lm", "-o", str(exe)], check=True)
    return exe


def run_lines(exe: Path) -> list[list[str]]:
    proc = subprocess.run([str(exe)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return [line.split() for line in proc.stdout.splitlines()]


def checked_params(model):
    """The parameters of ``<model>_param_check`` in its order: controller parameters, then the period."""
    return [*model.controller_params, model.param_set["control_period"]]


def expected_index(model, values) -> int:
    from safegen.params import first_violation as domain_violation

    return domain_violation(checked_params(model), values)


SWEEP = r"""
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "{m}_controller.h"
static {m}_params_t P;
static {m}_state_t S;
static void defaults(void)
{{
    memset(&P, 0, sizeof(P));
{assign}
}}
static void report(const char *label)
{{
    int chk = {m}_param_check(&P);
    int st = {m}_init(&P, &S);
    printf("%s %d %d %s\n", label, st, chk, chk >= 0 ? {m}_param_name(chk) : "-");
}}
int main(void)
{{
    defaults();
    report("defaults");
{cases}
    return 0;
}}
"""

FLOAT_BAD = {"nan": "NAN", "pinf": "INFINITY", "ninf": "-INFINITY"}
INT_BAD = {"intmin": ("INT_MIN", -2.0**31), "intmax": ("INT_MAX", 2.0**31 - 1), "zero": ("0", 0.0),
           "minus1": ("-1", -1.0)}


def sweep_cases(model):
    """[(label, C statement, param, python value of entry 0)] for every controller parameter."""
    cases = []
    for p in checked_params(model):
        lhs = f"P.{p.name}" + ("[0]" if p.size > 1 else "")
        if p.integer:
            for tag, (c, py) in INT_BAD.items():
                cases.append((f"{p.name}:{tag}", f"{lhs} = {c};", p, py))
        else:
            for tag, c in FLOAT_BAD.items():
                cases.append((f"{p.name}:{tag}", f"{lhs} = {c};", p, float(c.replace("NAN", "nan")
                                                                              .replace("INFINITY", "inf"))))
    return cases


def sweep(model, workdir):
    values = model.resolve()
    cases = sweep_cases(model)
    body = "\n".join(f"    defaults();\n    {stmt}\n    report(\"{label}\");" for label, stmt, _, _ in cases)
    src = SWEEP.format(m=model.name, assign=controller_assignments(model, values) + "\n"
                       + c_assign(model.param_set["control_period"], values["control_period"]), cases=body)
    out = {f[0]: (int(f[1]), int(f[2]), f[3]) for f in run_lines(compile_controller_driver(model, src, workdir))}
    return values, cases, out


SWEEP_MODELS = ("blf_cl_2dof", "issblf_tool_2dof", "issblf_quadrotor")


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    return {name: sweep(catalogue.load(name), tmp_path_factory.mktemp(name)) for name in SWEEP_MODELS}


@pytest.mark.parametrize("name", SWEEP_MODELS)
def test_every_parameter_outside_its_domain_is_refused_by_init(sweeps, name):
    """(a) Each controller parameter (entry 0) set to NaN, +-Inf (integers: INT_MIN, INT_MAX, 0, -1):
    init returns bad_params exactly when the declared domain is violated, param_check names the first
    violated parameter -- the same index as the Python twin of the domains (``domain_violation``)."""
    model = catalogue.load(name)
    values, cases, out = sweeps[name]
    assert out["defaults"] == (status.OK, -1, "-")
    names = [p.name for p in checked_params(model)]
    refused = 0
    for label, _, p, py in cases:
        v = {k: np.array(a, float) for k, a in values.items()}
        v[p.name] = v[p.name].copy().reshape(-1)
        v[p.name][0] = py
        want = expected_index(model, v)
        st, chk, pname = out[label]
        assert chk == want, label
        assert st == (status.BAD_PARAMS if want >= 0 else status.OK), label
        if want >= 0:
            refused += 1
            assert pname == names[want], label
            if not p.integer:           # a non-finite entry is refused by its own parameter
                assert want == names.index(p.name), label
    assert refused >= len(cases) - 8      # the integer switches accept 0 (and nothing else of INT_BAD)


def test_cl_blf_defects_of_main_are_refused(sweeps):
    """(b) blf_cl_2dof: init on the main branch accepted NaN k1, -Inf pinv_delta, +Inf Gamma, +Inf
    control_period and any stack_evals (INT_MIN overflowed `pend_next + stack_evals`, <= 0 stalled
    Algorithm 1); each of these cases returned ok there and is refused now, naming the parameter."""
    _, _, out = sweeps["blf_cl_2dof"]
    for label, pname in (("k1:nan", "k1"), ("pinv_delta:ninf", "pinv_delta"), ("Gamma:pinf", "Gamma"),
                         ("control_period:pinf", "control_period"), ("stack_evals:intmin", "stack_evals"),
                         ("stack_evals:intmax", "stack_evals"), ("stack_evals:zero", "stack_evals"),
                         ("stack_evals:minus1", "stack_evals")):
        assert out[label][0] == status.BAD_PARAMS and out[label][2] == pname, label


def test_iss_blf_infinite_gbar_is_refused(sweeps):
    """(b) issblf_tool_2dof: init on the main branch accepted gbar = +Inf (its pseudo-inverse test does
    not see it); refused now by the domain check."""
    _, _, out = sweeps["issblf_tool_2dof"]
    for tag in ("pinf", "ninf", "nan"):
        assert out[f"gbar:{tag}"][0] == status.BAD_PARAMS and out[f"gbar:{tag}"][2] == "gbar"
    _, _, quad = sweeps["issblf_quadrotor"]
    assert quad["gbar_att:pinf"][0] == status.BAD_PARAMS and quad["gbar_att:pinf"][2] == "gbar_att"


DEFAULTS = r"""
#include <stdio.h>
#include <string.h>
#include "{m}_controller.h"
static {m}_params_t P;
static {m}_state_t S;
int main(void)
{{
{assign}
    printf("defaults %d %d\n", {m}_param_check(&P), {m}_init(&P, &S));
    return 0;
}}
"""


@pytest.mark.parametrize("name", ["blf_cl_2dof_switch", "blf_cl_3dof", "issblf_3dof",
                                  pytest.param("blf_cl_ur5", marks=pytest.mark.slow),
                                  pytest.param("blf_cl_panda", marks=pytest.mark.slow)])
def test_defaults_are_accepted(name, tmp_path):
    """(a) The declared defaults of every other model of the family pass param_check and init."""
    model = catalogue.load(name)
    values = model.resolve()
    assert expected_index(model, values) == -1
    src = DEFAULTS.format(m=model.name, assign=controller_assignments(model, values) + "\n"
                          + c_assign(model.param_set["control_period"], values["control_period"]))
    assert run_lines(compile_controller_driver(model, src, tmp_path)) == [["defaults", "-1", str(status.OK)]]


AUDIT = r"""
#include <stdio.h>
#include <string.h>
#include "{m}_controller.h"
static {m}_params_t P;
static {m}_state_t S, S0, C;
int main(void)
{{
    double meas[4] = {{ 0.0, 2.0, 0.5, 0.0 }}, bad[4] = {{ 0.0, 2.0, 0.5, 2.0971396545071385e29 }};
    double ref[6] = {{ 0.0, 2.0, 0.5, 0.0, 0.0, -0.5 }}, cmd[2], held[2], clean[2];
    long k, fails = 0, differ = 0;
    int st;
{assign}
    if ({m}_init(&P, &S) != 0 || {m}_init(&P, &C) != 0) return 2;
    {m}_step(&P, &S, meas, ref, cmd);
    {m}_step(&P, &C, meas, ref, clean);
    memcpy(held, cmd, sizeof(cmd));
    memcpy(&S0, &S, sizeof(S));
    st = {m}_step(&P, &S, bad, ref, cmd);
    printf("outlier %d held %d unchanged %d\n", st, !memcmp(cmd, held, sizeof(cmd)), !memcmp(&S0, &S, sizeof(S)));
    for (k = 0; k < 100000; ++k) {{
        st = {m}_step(&P, &S, meas, ref, cmd);
        fails += st != 0;
        {m}_step(&P, &C, meas, ref, clean);
        differ += memcmp(cmd, clean, sizeof(cmd)) != 0;
    }}
    printf("after %ld differ %ld\n", fails, differ);
    return 0;
}}
"""


def test_blf_cl_2dof_outlier_of_the_audit_changes_nothing(tmp_path):
    """(c) The measurement [0, 2, 0.5, 2.1e29] at step 1: on the main branch status ok, a command of ~1e84
    and numeric_failure for 99,992 of the next 100,000 steps.  Now: implausible_input, command held,
    state bit-identical, and the next 100,000 steps are exactly those of a controller that never saw it."""
    model = catalogue.load("blf_cl_2dof")
    values = model.resolve()
    src = AUDIT.format(m=model.name, assign=controller_assignments(model, values) + "\n"
                       + c_assign(model.param_set["control_period"], values["control_period"]))
    out = {f[0]: [int(x) for x in f[1:] if x.lstrip("-").isdigit()]
           for f in run_lines(compile_controller_driver(model, src, tmp_path))}
    assert out["outlier"] == [status.IMPLAUSIBLE_INPUT, 1, 1]
    assert out["after"] == [0, 0]
    rt = model.controller.python_runtime(values)
    assert rt.init() == status.OK
    rt.step(np.array([0.0, 2.0, 0.5, 0.0]), np.array([0.0, 2.0, 0.5, 0.0, 0.0, -0.5]))
    theta = rt.state.theta_hat.copy()
    code, _ = rt.step(np.array([0.0, 2.0, 0.5, 2.0971396545071385e29]), np.array([0.0, 2.0, 0.5, 0.0, 0.0, -0.5]))
    assert code == status.IMPLAUSIBLE_INPUT and np.array_equal(rt.state.theta_hat, theta) and rt.state.k == 1


NOMINAL: dict[str, dict] = {}


def _replay_pair(name, overrides, outlier, tmp_path):
    model = catalogue.load(name)
    values = model.resolve(overrides)
    nominal = replay(model, values, tmp_path / "nominal")
    hit = replay(model, values, tmp_path / "outlier", outlier)
    return model, values, nominal, hit


@pytest.mark.parametrize("name, outlier", [
    ("blf_cl_2dof", (50_000, 3, 1e29)),          # qd2 at t = 50 s
    pytest.param("issblf_3dof", (15_000, 2, 1e29), marks=pytest.mark.slow),        # p_x' at t = 15 s (pulse start)
    pytest.param("issblf_quadrotor", (8_000, 3, -1e29), marks=pytest.mark.slow),   # x' at t = 8 s
])
def test_one_velocity_outlier_in_a_closed_loop(name, outlier, tmp_path):
    """(c) One 1e29 velocity sample in the full scenario (real harness, see module doc): that step
    returns implausible_input, every later step is ok, and the run keeps its acceptance figures (zero
    violations; chapter 2: the estimate error as in the nominal run)."""
    over = {"disturbance_torque": [5.0, 5.0, 2.0]} if name == "issblf_3dof" else {}
    model, values, (res0, mt0, st0, _), (res, mt, st, _) = _replay_pair(name, over, outlier, tmp_path)
    assert st0 == {} and res0.status == "ok"
    assert st == {outlier[0]: status.IMPLAUSIBLE_INPUT}       # ok again from the very next step
    assert res.status == "ok" and res.steps == res0.steps
    assert mt["performance_violations"] == 0 and mt["safety_violations"] == 0
    if name == "blf_cl_2dof":
        assert mt["theta_rel_error"] <= 0.01
        assert mt["theta_rel_error"] == pytest.approx(mt0["theta_rel_error"], rel=0.05)
    elif name == "issblf_3dof":                              # test_acceptance_ch3's figure
        assert max(mt["max_abs_tracking_error"]) < 0.002
    else:
        assert max(mt["max_abs_tracking_error"]) < 0.05 and mt["goal_reached"] and mt["min_clearance"] > 0.1


def _c_and_python(model, values):
    """The C harness and the Python reference on the same values (short runs)."""
    from safegen.simulate import run_python

    return build.run_c(model, values), run_python(model, values)


def _assert_same_loop(c, py, rtol=1e-9):
    assert c.status == py.status and c.steps == py.steps
    assert c.data.shape == py.data.shape
    scale = np.maximum(np.abs(py.data).max(axis=0), 1.0)
    assert np.all(np.abs(c.data - py.data) <= rtol * scale)


# blf_cl_3dof with its sinusoid started at t = 0 (t_start = 0) needs more than 1 N m on every joint within
# 0.5 s.  Clipped at 1 N m its loop then chatters between the limits, and the C and Python loops separate at
# rounding level (a bang-bang discontinuity), so that case checks the saturation itself in both backends; the
# tool arm's loop is compared entry by entry.
@pytest.mark.parametrize("name, limit, duration, same_loop, extra", [
    ("blf_cl_3dof", 1.0, 2.0, False, {"t_start": 0.0}),
    ("issblf_tool_2dof", 5.0, 0.3, True, {})])
def test_tight_actuator_limits_saturate_in_c_and_python(name, limit, duration, same_loop, extra):
    """(d) cmd_min/cmd_max set tight: steps return command_limited (counted as advisory by the loop), every
    applied command lies inside the limits, and C and Python agree on the loop."""
    model = catalogue.load(name)
    nu = model.controller.nu
    values = model.resolve({"duration": duration, "cmd_min": [-limit] * nu, "cmd_max": [limit] * nu, **extra})
    c, py = _c_and_python(model, values)
    if same_loop:
        _assert_same_loop(c, py)
        assert c.extra["advisory_steps"] == py.extra["advisory_steps"] > 0
    else:
        assert c.status == py.status == "ok" and c.steps == py.steps
        assert c.extra["advisory_steps"] > 0 and py.extra["advisory_steps"] > 0
        up = py.data[:, [py.columns.index(n) for n in model.plant.input_names]]
        assert np.all(np.abs(up) <= limit) and np.max(np.abs(up)) == limit
    u = c.data[:, [c.columns.index(n) for n in model.plant.input_names]]
    assert np.all(np.abs(u) <= limit) and np.max(np.abs(u)) == limit


def test_tight_limits_return_command_limited_from_the_step():
    """(d) The Python step itself reports command_limited and the stored u_0 of the time-delay estimate is
    the applied (saturated) command."""
    model = catalogue.load("issblf_tool_2dof")
    # the first command from this state is [0.0235, 0.0124] N m: limits of 0.01 N m clip both entries
    values = model.resolve({"cmd_min": [-0.01, -0.01], "cmd_max": [0.01, 0.01]})
    rt = model.controller.python_runtime(values)
    assert rt.init() == status.OK
    meas = np.array([2.2, 0.05, 0.0, 0.0, 0.0, 0.0])
    ref = np.array([2.3, 0.0, 0.0, 0.1, -0.05, 0.0])
    code, u = rt.step(meas, ref)
    assert code == status.COMMAND_LIMITED and np.all(np.abs(u) <= 0.01) and np.array_equal(rt.state.u_last, u)


def test_parameter_box_projects_the_estimate_in_c_and_python():
    """(e) A box that excludes theta* (p1 = 3.47, f1 = 5.3 > 2): the estimate is projected at every step
    that would leave it, never leaves it, and C and Python agree (theta_hat, proj_count, the loop)."""
    model = catalogue.load("blf_cl_2dof")
    lo, hi = [-1.0] * 5, [2.0, 10.0, 10.0, 2.0, 2.0]
    values = model.resolve({"duration": 1.0, "theta_min": lo, "theta_max": hi})
    c, py = _c_and_python(model, values)
    _assert_same_loop(c, py)
    theta = c.block("theta_hat", 5)
    assert np.all(theta >= np.array(lo)) and np.all(theta <= np.array(hi))
    assert np.max(theta[:, 0]) == 2.0                       # p1 held at its bound
    assert c.final("proj_count", 1)[0] == py.final("proj_count", 1)[0] > 0


def test_parameter_box_does_not_bind_in_the_nominal_run(tmp_path):
    """(e) The default box never binds (proj_count stays 0 over the 100 s scenario)."""
    model = catalogue.load("blf_cl_2dof")
    res, mt, st, _ = replay(model, model.resolve(), tmp_path)
    assert res.final("proj_count", 1)[0] == 0 and st == {}


def test_box_must_contain_the_initial_estimate():
    """The parameter box is a declared domain: an initial estimate outside it is refused by --set."""
    from safegen.errors import ParameterError

    model = catalogue.load("blf_cl_2dof")
    with pytest.raises(ParameterError, match="theta_hat0"):
        model.resolve({"theta_max": [1.0, 1.0, 1.0, 1.0, 1.0]})
