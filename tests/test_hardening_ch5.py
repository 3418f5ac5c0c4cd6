"""Chapter-5 controllers (template rsrl_controller.c.j2): parameter domains, plausibility of the inputs,
actuator limits and the critic-weight bound, in C and in the Python reference.

The C drivers are compiled here against the committed generated/<model>/ sources (the files the
tests in test_acceptance_ch5.py run), the controller with ``-O3 -ffast-math`` where finiteness matters.
"""
import math
import subprocess

import numpy as np
import pytest
from cdriver import controller_assignments

import safegen.models as catalogue
from safegen import export, status
from safegen.params import first_violation as first_bad_param

MODELS = ("rsrl_orp", "rsrl_orp_alg4", "rsrl_crsp_2dof", "rsrl_pp_otcp_2dof", "rsrl_otcp_2dof_quadratic",
          "zsadp_pendulum", "tadp_pendulum")
FAST_MATH = ("-O3", "-ffast-math")
INT_MIN, INT_MAX = -2 ** 31, 2 ** 31 - 1


def _model(name):
    m = catalogue.load(name)
    assert not export.stale_files(m), f"generated/{name} is out of date: run `safegen build {name}`"
    return m


def _compile(m, source, tmp, flags=("-O0",), plant=False):
    """drv.c + the generated controller (and plant) sources, strict flags plus ``flags``."""
    gen = export.GENERATED / m.name
    srcs = [gen / f"{m.name}_controller.c", gen / f"{m.name}_controller_kernels.c"]
    if plant:
        srcs += [gen / f"{m.name}_plant.c", gen / f"{m.name}_plant_kernels.c"]
    (tmp / "drv.c").write_text(source)
    exe = tmp / "drv"
    subprocess.run(["cc", "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", *flags, f"-I{gen}",
                    str(tmp / "drv.c"), *map(str, srcs), "-lm", "-o", str(exe)], check=True)
    return exe


def _run(exe):
    proc = subprocess.run([str(exe)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc.stdout.splitlines()


def _checked(m):
    """The parameters <model>_param_check walks, in its order."""
    return [*m.controller_params, m.param_set["control_period"]]


def _c_value(v):
    if isinstance(v, float) and math.isnan(v):
        return "NAN"
    if isinstance(v, float) and math.isinf(v):
        return "INFINITY" if v > 0 else "-INFINITY"
    if isinstance(v, int):
        return "INT_MIN" if v == INT_MIN else "INT_MAX" if v == INT_MAX else str(v)
    return repr(float(v))


PARAM_DRIVER = r"""
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "{m}_controller.h"
static {m}_params_t P, P0;
static {m}_state_t S;
int main(void) {{
    int idx;
{assign}
    P.control_period = {h};
    memcpy(&P0, &P, sizeof(P));
    printf("defaults %d %d\n", {m}_param_check(&P), {m}_init(&P, &S));
{cases}
    return 0;
}}
"""

CASE = """    memcpy(&P, &P0, sizeof(P));
    {lhs} = {val};
    idx = {m}_param_check(&P);
    printf("case{k} %d %d %s\\n", idx, {m}_init(&P, &S), {m}_param_name(idx));"""


def _param_cases(m, values, names=None):
    """(lhs, value, expected index) per parameter (entry 0): NaN, +-Inf; integers INT_MIN/MAX, 0, -1."""
    params = _checked(m)
    out = []
    for p in params:
        if names is not None and p.name not in names:
            continue
        bad = (INT_MIN, INT_MAX, 0, -1) if p.integer else (math.nan, math.inf, -math.inf)
        for v in bad:
            vals = {k: np.array(a, float).copy() for k, a in values.items()}
            vals[p.name].reshape(-1)[0] = v
            exp = first_bad_param(params, vals)
            lhs = ("P." + p.name) if p.size == 1 else f"P.{p.name}[0]"
            out.append((lhs, v, exp))
    return out


def _param_driver(m, values, cases):
    body = "\n".join(CASE.format(lhs=lhs, val=_c_value(v), m=m.name, k=k) for k, (lhs, v, _) in enumerate(cases))
    return PARAM_DRIVER.format(m=m.name, assign=controller_assignments(m, values),
                               h=repr(float(values["control_period"][0])), cases=body)


def _parse_cases(lines):
    out = {}
    for ln in lines:
        f = ln.split()
        out[f[0]] = (int(f[1]), int(f[2]), f[3] if len(f) > 3 else "")
    return out


def test_every_parameter_domain_rsrl_orp(tmp_path):
    """(a) rsrl_orp, exhaustively: every controller parameter (and control_period) set to NaN, +Inf, -Inf
    (integers: INT_MIN, INT_MAX, 0, -1) in its first entry: <model>_param_check returns the index of the first
    parameter outside its declared domain -- the same one the Python twin (first_bad_param over the same
    declarations) finds -- <model>_param_name its name, and init refuses with BAD_PARAMS exactly then.
    Compiled with -O3 -ffast-math: the finiteness tests survive it."""
    m = _model("rsrl_orp")
    values = m.resolve()
    cases = _param_cases(m, values)
    out = _parse_cases(_run(_compile(m, _param_driver(m, values, cases), tmp_path, FAST_MATH)))
    assert out["defaults"][:2] == (-1, status.OK)
    params = _checked(m)
    refused = 0
    for k, (lhs, v, exp) in enumerate(cases):
        idx, st, name = out[f"case{k}"]
        assert idx == exp, (lhs, v, idx, exp)
        if exp >= 0:
            refused += 1
            assert st == status.BAD_PARAMS and name == params[exp].name, (lhs, v, st, name)
        else:
            assert st == status.OK, (lhs, v)
    # every non-integer entry is refused for NaN/Inf; the integers whose domain contains 0 accept 0
    assert refused == len(cases) - sum(1 for lhs, v, exp in cases if exp < 0)
    assert all(exp >= 0 for lhs, v, exp in cases if not isinstance(v, int))


@pytest.mark.parametrize("name", MODELS)
def test_defaults_accepted_and_nan_refused(name, tmp_path):
    """(a) every model built by the template: the defaults pass <model>_param_check and init; NaN in the
    first entry of Gamma and W0 and +Inf in W_max are refused with their own index."""
    m = _model(name)
    values = m.resolve()
    cases = _param_cases(m, values, {"Gamma", "W0", "W_max"})
    cases = [c for c in cases if not (c[0] == "P.W_max" and c[1] != math.inf)]
    out = _parse_cases(_run(_compile(m, _param_driver(m, values, cases), tmp_path)))
    assert out["defaults"][:2] == (-1, status.OK)
    names = [p.name for p in _checked(m)]
    for k, (lhs, v, exp) in enumerate(cases):
        assert exp >= 0 and out[f"case{k}"] == (exp, status.BAD_PARAMS, names[exp]), (lhs, v, out[f"case{k}"])


DEFECT_DRIVER = r"""
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "{m}_controller.h"
static {m}_params_t P, P0;
static {m}_state_t S;
#define TRY(label, stmt) do {{ memcpy(&P, &P0, sizeof(P)); stmt; \
    printf("%s %d %s\n", label, {m}_init(&P, &S), {m}_param_name({m}_param_check(&P))); }} while (0)
int main(void) {{
    double meas[{M}_NMEAS] = {{ 0.5, 0.5 }}, ref[{M}_NREF] = {{ 0.0 }}, cmd[{M}_NU];
    int st;
{assign}
    P.control_period = {h};
    memcpy(&P0, &P, sizeof(P));
    TRY("gamma_inf", P.Gamma[1] = INFINITY);
    TRY("gamma_nan", P.Gamma[2] = NAN);
    TRY("w0_nan", P.W0[1] = NAN);
    TRY("w0_inf", P.W0[2] = -INFINITY);
    TRY("kc_nan", P.kc = NAN);
    TRY("ke_inf", P.ke = INFINITY);
    TRY("xi_nan", P.xi = NAN);
    TRY("grid_nan", P.grid_upper[0] = NAN);
    TRY("grid_inf", P.grid_lower[1] = -INFINITY);
    TRY("grid_swapped", (P.grid_lower[0] = 2.0, P.grid_upper[0] = -2.0));
    TRY("xi_rate_7", P.xi_rate = 7);
    TRY("replay_0", P.replay = 0);
    TRY("replace_every_neg", P.replace_every = -1);
    TRY("replace_every_max", P.replace_every = INT_MAX);
    TRY("grid_count_0", P.grid_count[0] = 0);
    TRY("grid_count_max", (P.grid_count[0] = INT_MAX, P.grid_count[1] = INT_MAX));
    TRY("P_0", P.P = 0);
    TRY("P_neg", P.P = INT_MIN);
    TRY("grid_product", P.grid_count[0] = 5);
    /* a step on a never-initialised state with parameters that would divide by zero: refused first */
    memset(&S, 0, sizeof(S));
    memcpy(&P, &P0, sizeof(P));
    P.P = 0; P.replace_every = 0; P.grid_count[0] = 0; P.grid_count[1] = 0;
    st = {m}_step(&P, &S, meas, ref, cmd);
    printf("step_uninit %d %d\n", st, S.initialised);
    return 0;
}}
"""


def test_specific_defects_are_refused(tmp_path):
    """(b) rsrl_orp, controller compiled with -O3 -ffast-math.  Fails on the main branch, passes now: init
    accepted Gamma = +Inf (only `Gamma > 0` was tested), NaN/Inf in kc, ke, xi (not tested at all), W0 = NaN
    (isfinite() is folded to 1 under -ffast-math), swapped grid bounds (never compared), xi_rate = 7 and
    replace_every = -1 or INT_MAX (integer codes never range-checked).  Each is now refused by
    <model>_param_check, which names the parameter.  Held on main too and kept as regressions: P = 0 /
    INT_MIN and grid_count = 0 or products overflowing int (P is the modulus of Alg. 4's sequential
    slot and Alg. 5's replacement, grid_count the divisor of the grid index, both now bounded to
    [1, P_MAX]), prod(grid_count) != P (structural, in init), and a step on an uninitialised state
    returns NOT_INITIALISED before it touches any of them."""
    m = _model("rsrl_orp")
    values = m.resolve()
    src = DEFECT_DRIVER.format(m=m.name, M=m.name.upper(), assign=controller_assignments(m, values),
                               h=repr(float(values["control_period"][0])))
    out = {ln.split()[0]: ln.split()[1:] for ln in _run(_compile(m, src, tmp_path, FAST_MATH))}
    expect = {"gamma_inf": "Gamma", "gamma_nan": "Gamma", "w0_nan": "W0", "w0_inf": "W0", "kc_nan": "kc",
              "ke_inf": "ke", "xi_nan": "xi", "grid_nan": "grid_upper", "grid_inf": "grid_lower",
              "grid_swapped": "grid_upper", "xi_rate_7": "xi_rate", "replay_0": "replay",
              "replace_every_neg": "replace_every", "replace_every_max": "replace_every",
              "grid_count_0": "grid_count", "grid_count_max": "grid_count", "P_0": "P", "P_neg": "P"}
    for label, pname in expect.items():
        assert out[label] == [str(status.BAD_PARAMS), pname], (label, out[label])
    # prod(grid_count) = 50 != P = 100: every parameter inside its domain, the structure refused by init
    assert out["grid_product"][0] == str(status.BAD_PARAMS) and len(out["grid_product"]) == 1
    assert out["step_uninit"] == [str(status.NOT_INITIALISED), "0"]


# ------------------------------------------------------------------ closed loops with an outlier
LOOP_DRIVER = r"""
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "{m}_controller.h"
#include "{m}_plant.h"
static {m}_params_t P;
static {m}_state_t S;
static {m}_plant_params_t PP;
static {m}_plant_work_t PW;
static void rk4(double *x, const double *u, double h)
{{
    double k1[{NX}], k2[{NX}], k3[{NX}], k4[{NX}], xt[{NX}];
    int i;
    {m}_plant_deriv(&PP, &PW, x, u, k1);
    for (i = 0; i < {NX}; ++i) xt[i] = x[i] + 0.5 * h * k1[i];
    {m}_plant_deriv(&PP, &PW, xt, u, k2);
    for (i = 0; i < {NX}; ++i) xt[i] = x[i] + 0.5 * h * k2[i];
    {m}_plant_deriv(&PP, &PW, xt, u, k3);
    for (i = 0; i < {NX}; ++i) xt[i] = x[i] + h * k3[i];
    {m}_plant_deriv(&PP, &PW, xt, u, k4);
    for (i = 0; i < {NX}; ++i) x[i] += (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
}}
int main(void) {{
    double x[{NX}] = {{ {x0} }}, meas[{M}_NMEAS], ref[{M}_NREF] = {{ 0.0 }}, u[{M}_NU];
    double r2max = 0.0, umax = 0.0, wmax = 0.0;
    long k, bad = 0, limited = 0, first_ok_after = -1;
    int i, j, st;
{assign}
{passign}
    P.control_period = {h};
    if ({m}_init(&P, &S) != 0) return 2;
    for (k = 0; k < {steps}; ++k) {{
        memcpy(meas, x, sizeof(meas));
        if (k == {k_out}) meas[{entry}] = {outlier};
        st = {m}_step(&P, &S, meas, ref, u);
        if (st == {M}_STATUS_COMMAND_LIMITED) limited += 1;
        else if (st != 0) bad += 1;
        if (st == 0 && k > {k_out} && first_ok_after < 0) first_ok_after = k;
        if (st != 0 && st != {M}_STATUS_IMPLAUSIBLE_INPUT && st != {M}_STATUS_COMMAND_LIMITED) return 10 + st;
        if (k < {trace}) {{
            printf("s %ld %d", k, st);
            for (i = 0; i < {M}_NMEAS; ++i) printf(" %.17g", meas[i]);
            for (i = 0; i < {M}_NU; ++i) printf(" %.17g", u[i]);
            for (i = 0; i < {M}_NB; ++i) printf(" %.17g", S.W[i]);
            printf("\n");
        }}
        if (x[0] * x[0] + x[1] * x[1] > r2max) r2max = x[0] * x[0] + x[1] * x[1];
        for (i = 0; i < {M}_NU; ++i) if (fabs(u[i]) > umax) umax = fabs(u[i]);
        for (i = 0; i < {M}_NB; ++i) if (fabs(S.W[i]) > wmax) wmax = fabs(S.W[i]);
        for (j = 0; j < {nsub}; ++j) rk4(x, u, {h} / {nsub});
    }}
    printf("summary %ld %ld %ld %.17g %.17g %.17g %ld %ld\n", bad, limited, first_ok_after, r2max, umax, wmax,
           S.input_violations, S.weight_projections);
    printf("W");
    for (i = 0; i < {M}_NB; ++i) printf(" %.17g", S.W[i]);
    printf("\nx");
    for (i = 0; i < {NX}; ++i) printf(" %.17g", x[i]);
    printf("\n");
    return 0;
}}
"""


def _loop(name, tmp_path, overrides=None, k_out=-1, entry=1, outlier=1e29, trace=0):
    """C closed loop (RK4, the harness's substeps) with meas[entry] = outlier at step k_out: the status
    counts and extremes, the final W and x, and the first ``trace`` steps (status, meas, command, W)."""
    m = _model(name)
    values = m.resolve(overrides)
    pas = "\n".join(f"    PP.{p.name}{'' if p.size == 1 else f'[{i}]'} = {float(v)!r};" for p in m.plant.params
                    for i, v in enumerate(np.asarray(values[p.name]).reshape(-1)))
    nx = m.plant.nx
    src = LOOP_DRIVER.format(m=m.name, M=m.name.upper(), NX=nx, x0=", ".join(repr(float(v)) for v in m.initial_state(values)),
                             assign=controller_assignments(m, values), passign=pas,
                             h=repr(float(values["control_period"][0])), steps=m.scenario.steps(values),
                             nsub=int(values["substeps"][0]), k_out=k_out, entry=entry, outlier=repr(outlier),
                             trace=trace)
    lines = _run(_compile(m, src, tmp_path, ("-O2",), plant=True))
    rows = [ln.split()[1:] for ln in lines if ln.startswith("s ")]
    tr = dict(k=np.array([int(r[0]) for r in rows]), st=np.array([int(r[1]) for r in rows]),
              data=np.array([[float(v) for v in r[2:]] for r in rows]))
    summ = next(ln.split()[1:] for ln in lines if ln.startswith("summary"))
    W = np.array([float(v) for v in next(ln for ln in lines if ln.startswith("W ")).split()[1:]])
    x = np.array([float(v) for v in next(ln for ln in lines if ln.startswith("x ")).split()[1:]])
    out = dict(bad=int(summ[0]), limited=int(summ[1]), first_ok_after=int(summ[2]), r2max=float(summ[3]),
               umax=float(summ[4]), wmax=float(summ[5]), input_violations=int(summ[6]),
               weight_projections=int(summ[7]), W=W, x=x, trace=tr)
    return m, values, out


def _python_on_same_inputs(m, values, tr):
    """The Python reference fed the C loop's measurements: statuses equal, commands and W within 1e-9."""
    rt = m.controller.python_runtime(values)
    assert rt.init() == status.OK
    nm, nu, N = m.controller.nmeas, m.controller.nu, m.controller.N
    ref = np.zeros(m.controller.nref)
    for row, st in zip(tr["data"], tr["st"]):
        meas, u_c, W_c = row[:nm], row[nm:nm + nu], row[nm + nu:nm + nu + N]
        code, u = rt.step(meas, ref)
        assert code == st
        np.testing.assert_allclose(u, u_c, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(rt.state.W, W_c, rtol=1e-9, atol=1e-12)
    return rt


def test_outlier_rsrl_orp(tmp_path):
    """(c) rsrl_orp: meas[1] = 1e29 at step 200 returns implausible_input (command held, nothing learned),
    the next step is ok, and the run keeps its acceptance (max|W - W*| <= 1e-3 at 10 s); the Python
    reference on the same inputs returns the same statuses and commands.  Without the plausibility
    test the sample enters the whole Alg.-5 update."""
    m, values, out = _loop("rsrl_orp", tmp_path, k_out=200, entry=1, trace=215)
    st = out["trace"]["st"]
    assert st[200] == status.IMPLAUSIBLE_INPUT and out["bad"] == 1
    assert 200 < out["first_ok_after"] <= 210
    W = out["trace"]["data"][:, 3:6]
    assert np.array_equal(W[200], W[199])          # the outlier step learned nothing
    assert np.max(np.abs(out["W"] - np.array(m.controller.weights_reference))) <= 1e-3
    _python_on_same_inputs(m, values, out["trace"])


def test_outlier_rsrl_crsp_2dof(tmp_path):
    """(c) rsrl_crsp_2dof (default start, delta = [1, 1]): qd2 = 1e29 at step 300 returns implausible_input,
    ok again at the next step; the 20 s run keeps its acceptance (x1^2 + x2^2 < 1 at every sample, no input
    violation, ||x(20)|| <= 0.05); Python equals C on the same inputs."""
    m, values, out = _loop("rsrl_crsp_2dof", tmp_path, k_out=300, entry=3, trace=310)
    st = out["trace"]["st"]
    assert st[300] == status.IMPLAUSIBLE_INPUT and out["bad"] == 1 and out["limited"] == 0
    assert 300 < out["first_ok_after"] <= 310
    assert out["r2max"] < 1.0 and out["input_violations"] == 0 and np.linalg.norm(out["x"]) <= 0.05
    _python_on_same_inputs(m, values, out["trace"])


def test_actuator_limits_rsrl_crsp_2dof(tmp_path):
    """(d) tight actuator limits |u_j| <= 0.3 N m (the policy asks up to 2.7): command_limited, the command
    inside the limits, Python equals C (status and the saturated command) on the same inputs."""
    lim = {"cmd_min": [-0.3, -0.3], "cmd_max": [0.3, 0.3], "duration": 0.3}
    m, values, out = _loop("rsrl_crsp_2dof", tmp_path, overrides=lim, trace=300)
    st = out["trace"]["st"]
    assert out["limited"] > 0 and np.any(st == status.COMMAND_LIMITED) and out["bad"] == 0
    assert out["umax"] <= 0.3
    _python_on_same_inputs(m, values, out["trace"])


def test_weight_bound_rsrl_orp(tmp_path):
    """(e) W_max = 1.2 on rsrl_orp (W0 = [1, 1, 1]; the nominal run peaks at max|W_i| = 1.31): every
    weight stays within the bound, the projection is counted, and Python equals C on the same inputs."""
    m, values, out = _loop("rsrl_orp", tmp_path, overrides={"W_max": 1.2, "duration": 0.3}, trace=300)
    W = out["trace"]["data"][:, 3:6]
    assert np.abs(W).max() <= 1.2 and out["weight_projections"] > 0 and np.abs(W).max() == 1.2
    rt = _python_on_same_inputs(m, values, out["trace"])
    assert rt.state.weight_projections == out["weight_projections"]
