"""Chapters 6-7 (iadp, iadp_track, iadp_track_quadrotor): parameter domains, input plausibility, actuator
limits and the critic-weight bound, in the generated C (compiled from the committed generated/) and in the
Python reference.

One small C driver per model links the committed ``generated/<model>/<model>_controller.c`` and its kernels
(no harness build): ``params`` runs the domain cases, ``replay FILE`` steps through recorded inputs.
"""
import dataclasses
import subprocess
from pathlib import Path

import numpy as np
import pytest
from cdriver import controller_assignments

import safegen.models as catalogue
from safegen import build, export, guards, status
from safegen.params import evaluate_condition
from safegen.simulate import run_python
from safegen.spec import CommandLimits

MODELS = ("iadp_pendulum", "iadp_track_3dof", "iadp_track_quadrotor")   # one per template
INT_MIN, INT_MAX = -2147483648, 2147483647

DRIVER = r"""
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "{m}_controller.h"
static {m}_params_t P, D;
static {m}_state_t S;
static void defaults(void) {{
{assign}
    P.control_period = {h};
}}
static void report(const char *label) {{
    int chk = {m}_param_check(&P), st = {m}_init(&P, &S);
    printf("%s %d %d %s\n", label, st, chk, chk >= 0 ? {m}_param_name(chk) : "-");
}}
int main(int argc, char **argv) {{
    double meas[{M}_NMEAS] = {{0}}, ref[{M}_NREF] = {{0}}, cmd[{M}_NU];
    int st, i, n;
    defaults();
    memcpy(&D, &P, sizeof(P));
    if (argc > 1 && !strcmp(argv[1], "params")) {{
        report("defaults");
{cases}
        /* record_every = 0: refused, and a step after the refused init must not divide by it */
        memcpy(&P, &D, sizeof(P));
        P.record_every = 0;
        printf("rec0_init %d\n", {m}_init(&P, &S));
        printf("rec0_step %d\n", {m}_step(&P, &S, meas, ref, cmd));
        return 0;
    }}
    /* replay: n rows of NMEAS + NREF numbers; per step the status and the command */
    FILE *f = fopen(argv[2], "r");
    if (!f || fscanf(f, "%d", &n) != 1) return 2;
    printf("init %d\n", {m}_init(&P, &S));
    for (; n > 0; --n) {{
        for (i = 0; i < {M}_NMEAS; ++i) if (fscanf(f, "%lf", &meas[i]) != 1) return 2;
        for (i = 0; i < {M}_NREF; ++i) if (fscanf(f, "%lf", &ref[i]) != 1) return 2;
        st = {m}_step(&P, &S, meas, ref, cmd);
        printf("s %d", st);
        for (i = 0; i < {M}_NU; ++i) printf(" %.17g", cmd[i]);
        for (i = 0; i < {M}_NW; ++i) printf(" %.17g", S.W[i]);
        printf("\n");
    }}
    fclose(f);
    return 0;
}}
"""


def _bad_values(p):
    """(label, C literal) cases outside the domain of parameter p."""
    if p.integer:
        out = [("int_min", str(INT_MIN)), ("int_max", str(INT_MAX))]
        for v in (0, -1):
            if v < p.low or v > p.high:
                out.append((f"int{v}", str(v)))
        return out
    return [("nan", "NAN"), ("pinf", "INFINITY"), ("ninf", "-INFINITY")]


_LIT = {"NAN": np.nan, "INFINITY": np.inf, "-INFINITY": -np.inf}


def _py_first_bad(params, values):
    """Python twin of <model>_param_check: index of the first parameter (declaration order) outside its
    domain or failing one of its ``require`` conditions (a NaN W_max fails W0's |W0| <= W_max first)."""
    for i, p in enumerate(params):
        try:
            p.coerce(values[p.name])
        except Exception:
            return i
        if not all(np.all(evaluate_condition(e, values)) for e, _ in p.require):
            return i
    return -1


def _cases(model, params):
    lines, expect = [], {}
    defaults = model.resolve()
    for p in params:
        member = f"P.{p.name}" + ("[0]" if p.size > 1 else "")
        for lab, lit in _bad_values(p):
            key = f"{p.name}:{lab}"
            lines.append(f"        memcpy(&P, &D, sizeof(P)); {member} = {lit}; report(\"{key}\");")
            vals = {k: np.array(v, float) for k, v in defaults.items()}
            vals[p.name] = vals[p.name].copy()
            vals[p.name][0] = _LIT.get(lit, float(lit) if lit.lstrip("-").isdigit() else np.nan)
            idx = _py_first_bad(params, vals)
            expect[key] = (idx, params[idx].name)
    return "\n".join(lines), expect


_KERNEL_OBJ: dict = {}


def _kernel_object(model, gen: Path, workdir: Path) -> Path:
    """The controller kernels compiled once per generated directory (-O0: the driver tests the runtime)."""
    key = str(gen)
    if key not in _KERNEL_OBJ:
        obj = workdir / f"{model.name}_kernels.o"
        subprocess.run(["cc", "-std=c99", "-O0", "-c", f"-I{gen}", str(gen / f"{model.name}_controller_kernels.c"),
                        "-o", str(obj)], check=True)
        _KERNEL_OBJ[key] = obj
    return _KERNEL_OBJ[key]


def build_driver(model, workdir: Path, gen: Path | None = None, opt=("-O0",), values=None) -> Path:
    """Compile the driver and the controller runtime of ``gen`` (default: the committed generated/<model>) at
    ``opt`` with the strict flags, linked with the kernels."""
    gen = Path(gen or export.GENERATED / model.name)
    values = values if values is not None else model.resolve()
    params = [*model.controller_params, model.param_set["control_period"]]
    cases, _ = _cases(model, params)
    nw = sum(s.size for s in model.controller.log_signals if s.name == "W")
    src = DRIVER.format(m=model.name, M=model.name.upper(), h=repr(float(values["control_period"][0])),
                        assign=controller_assignments(model, values), cases=cases).replace(
        f"{model.name.upper()}_NW", str(nw))
    workdir.mkdir(parents=True, exist_ok=True)
    (workdir / "drv.c").write_text(src)
    exe = workdir / "drv"
    kobj = _kernel_object(model, gen, workdir)
    subprocess.run(["cc", "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", *opt, f"-I{gen}",
                    str(workdir / "drv.c"), str(gen / f"{model.name}_controller.c"), str(kobj), "-lm", "-o",
                    str(exe)], check=True)
    return exe


def parse(out: str) -> dict:
    return {ln.split()[0]: ln.split()[1:] for ln in out.splitlines()}


@pytest.fixture(scope="module", params=MODELS)
def domain_run(request, tmp_path_factory):
    m = catalogue.load(request.param)
    assert not export.stale_files(m)
    exe = build_driver(m, tmp_path_factory.mktemp(m.name))
    proc = subprocess.run([str(exe), "params"], capture_output=True, text=True, check=True)
    return m, parse(proc.stdout)


def test_every_parameter_outside_its_domain_is_refused(domain_run):
    """(a) every controller parameter (and the control period) set to NaN / +Inf / -Inf, integers to
    INT_MIN / INT_MAX (and 0 / -1 where outside the domain): init returns bad_params,
    <model>_param_check the parameter's index and <model>_param_name its name; the defaults are accepted."""
    m, out = domain_run
    params = [*m.controller_params, m.param_set["control_period"]]
    _, expect = _cases(m, params)
    assert out["defaults"][:2] == [str(status.OK), "-1"]
    assert len(expect) > 3 * len(params) - 10
    for key, (idx, name) in expect.items():
        assert out[key] == [str(status.BAD_PARAMS), str(idx), name], key


def test_record_every_zero_then_step_is_not_initialised(domain_run):
    """(b) record_every = 0 is refused and the following step returns not_initialised (at -O0 the former
    ``s->k % p->record_every`` ahead of the initialised check raised SIGFPE here)."""
    _, out = domain_run
    assert out["rec0_init"] == [str(status.BAD_PARAMS)]
    assert out["rec0_step"] == [str(status.NOT_INITIALISED)]


# names of parameters whose non-finite values the former hand-written init checks accepted (+Inf Gamma,
# beta, diff_filter; any gbar of chapter 6; NaN W0 once -ffast-math removes isfinite)
FORMERLY_ACCEPTED = {"iadp_pendulum": ("Gamma", "W0", "gbar", "beta", "u_init"),
                     "iadp_track_3dof": ("Gamma", "W0", "gbar", "beta", "diff_filter", "u_init"),
                     "iadp_track_quadrotor": ("Gamma", "W0", "gbar", "beta", "diff_filter")}


@pytest.mark.parametrize("name", ["iadp_pendulum", "iadp_track_3dof"])
def test_nonfinite_learning_parameters_refused_under_fast_math(name, tmp_path):
    """(b) NaN / +-Inf Gamma, W0, gbar, beta, diff_filter, u_init are refused by init also when the controller
    is compiled with -O3 -ffast-math (the finiteness test is on the IEEE bit pattern).  Before the domains
    drove init, +Inf Gamma / beta / diff_filter and every gbar of chapter 6 were accepted at any
    optimisation, and NaN W0 under -ffast-math."""
    m = catalogue.load(name)
    exe = build_driver(m, tmp_path, opt=("-O3", "-ffast-math"))
    out = parse(subprocess.run([str(exe), "params"], capture_output=True, text=True, check=True).stdout)
    assert out["defaults"][0] == str(status.OK)
    for pname in FORMERLY_ACCEPTED[name]:
        for lab in ("nan", "pinf", "ninf"):
            assert out[f"{pname}:{lab}"][0] == str(status.BAD_PARAMS), (pname, lab)


def test_python_validation_agrees_with_c_domains():
    """--set and the Python runtime's init refuse what the C init refuses (one declaration)."""
    m = catalogue.load("iadp_pendulum")
    v = m.resolve()
    for bad in ({"u_init": 1.0}, {"alpha": [1.0, 4.0]}, {"P": 5}, {"gbar": [0.0, 0.0]}, {"W0": 2e6}):
        with pytest.raises(Exception):
            m.resolve(bad)
        vv = dict(v)
        vv.update({k: np.atleast_1d(np.asarray(x, float)) for k, x in bad.items()})
        assert m.controller.python_runtime(vv).init() == status.BAD_PARAMS, bad


# ------------------------------------------------------------------ closed loop with one outlier
class _Injector:
    """Wraps a Python runtime: replaces meas[idx] by ``value`` at step k0, records every input and status and
    lets the loop go on after implausible_input (the held command is applied, as on hardware)."""

    def __init__(self, rt, k0, idx, value):
        self.rt, self.k0, self.idx, self.value = rt, k0, idx, value
        self.rows, self.codes, self.cmds, self.W = [], [], [], []
        self.k = 0

    def init(self):
        return self.rt.init()

    @property
    def state(self):
        return self.rt.state

    def step(self, meas, ref):
        meas = np.array(meas, float)
        if self.k == self.k0:
            meas[self.idx] = self.value
        self.k += 1
        code, u = self.rt.step(meas, ref)
        self.rows.append(np.concatenate([meas, ref]))
        self.codes.append(code)
        self.cmds.append(np.array(u, float))
        self.W.append(np.array(self.rt.state.W, float).reshape(-1))
        return (status.OK if code == status.IMPLAUSIBLE_INPUT else code), u


def _run_with_outlier(monkeypatch, m, values, k0, idx, value):
    holder = {}
    orig = type(m.controller).python_runtime

    def patched(self, vals):
        holder["inj"] = _Injector(orig(self, vals), k0, idx, value)
        return holder["inj"]

    monkeypatch.setattr(type(m.controller), "python_runtime", patched)
    res = run_python(m, values)
    monkeypatch.undo()
    return res, holder["inj"]


def _replay_c(m, values, inj, tmp_path, gen=None):
    exe = build_driver(m, tmp_path, gen=gen, values=values)
    rows = np.array(inj.rows)
    f = tmp_path / "inputs.txt"
    f.write_text(f"{rows.shape[0]}\n" + "\n".join(" ".join(repr(float(x)) for x in r) for r in rows) + "\n")
    out = subprocess.run([str(exe), "replay", str(f)], capture_output=True, text=True, check=True).stdout
    lines = [ln.split() for ln in out.splitlines()]
    assert lines[0] == ["init", str(status.OK)]
    codes = [int(ln[1]) for ln in lines[1:]]
    nums = np.array([[float(x) for x in ln[2:]] for ln in lines[1:]])
    return codes, nums[:, :m.controller.nu], nums[:, m.controller.nu:]


OUTLIER = {  # model: (overrides of a short run, step, measurement index, value)
    "iadp_pendulum": ({"duration": 0.3, "log_every": 1}, 120, 1, -6.09e29),
    "iadp_track_3dof": ({"duration": 0.25, "log_every": 1}, 100, 3, 1e29),
    "iadp_track_quadrotor": ({"duration": 0.15, "log_every": 1}, 60, 12, 1e29),
}


@pytest.mark.parametrize("name", list(OUTLIER))
def test_one_outlier_is_refused_and_the_loop_recovers(name, monkeypatch, tmp_path):
    """(c) one velocity-like measurement of 1e29 (the pendulum: meas[1] = -6.09e29) in a closed loop: that
    step returns implausible_input with the held command, the next step is ok, nothing is learned from it
    (the weights are those of the step before), the run keeps the nominal figures (pendulum: bounded,
    |u| <= beta, min_barrier >= 0; tracking: max |e1| at most 5 % above the run without the outlier, measured
    +2 % / -15 %: the step after the refused one differentiates the angles over two periods), and the C controller fed the same inputs returns the same statuses, commands and weights."""
    m = catalogue.load(name)
    ov, k0, idx, val = OUTLIER[name]
    values = m.resolve(ov)
    res, inj = _run_with_outlier(monkeypatch, m, values, k0, idx, val)
    assert res.status == "ok"
    codes = np.array(inj.codes)
    assert codes[k0] == status.IMPLAUSIBLE_INPUT
    assert all(c == status.OK or status.advisory(c) for c in np.delete(codes, k0))
    assert codes[k0 + 1] in (status.OK, status.BRAKING, status.COMMAND_LIMITED)
    assert np.array_equal(inj.cmds[k0], inj.cmds[k0 - 1]) and np.array_equal(inj.W[k0], inj.W[k0 - 1])
    met = m.controller.metrics(m, values, res)
    met0 = m.controller.metrics(m, values, build.run_c(m, values))   # the same run without the outlier
    if name == "iadp_pendulum":
        assert met["max_state_norm"] < 4.5 and met["max_abs_command"][0] <= 1.0 and met["min_barrier"] >= 0
        assert met["input_violations"] == 0
    else:
        e, e0 = np.array(met["max_abs_tracking_error"]), np.array(met0["max_abs_tracking_error"])
        # the step after the refused one differentiates over 2 h (tde_source = 1): a short transient
        assert np.all(e <= 1.05 * e0), (e, e0)
        assert met["input_violations"] == met0["input_violations"]
    ccodes, ccmd, cW = _replay_c(m, values, inj, tmp_path)
    assert ccodes == [int(c) for c in codes]
    np.testing.assert_allclose(ccmd, np.array(inj.cmds), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(cW, np.array(inj.W), rtol=1e-8, atol=1e-12)


# ------------------------------------------------------------------ saturation and the weight bound
def _short(m, overrides, steps):
    return m.resolve({"log_every": 1, **overrides,
                      "duration": steps * float(m.resolve()["control_period"][0])})


def test_tight_actuator_limits_saturate_identically(monkeypatch, tmp_path):
    """(d) iadp_track_3dof with cmd limits of +-0.01 N m: the steps that clip return command_limited, every
    command lies inside the limits, and C fed the same inputs equals Python (statuses exactly, commands 1e-9)."""
    m = catalogue.load("iadp_track_3dof")
    values = _short(m, {"cmd_min": -0.01, "cmd_max": 0.01}, 150)
    res, inj = _run_with_outlier(monkeypatch, m, values, -1, 0, 0.0)
    pu, pcodes = np.array(inj.cmds), [int(c) for c in inj.codes]
    assert status.COMMAND_LIMITED in pcodes and status.OK in pcodes
    assert np.all(np.abs(pu) <= 0.01)
    assert np.array_equal(np.array(pcodes) == status.COMMAND_LIMITED, np.any(np.abs(pu) == 0.01, axis=1))
    ccodes, cu, _ = _replay_c(m, values, inj, tmp_path)
    assert ccodes == pcodes
    np.testing.assert_allclose(cu, pu, rtol=1e-9, atol=1e-12)


def test_chapter6_saturation_is_the_applied_command(monkeypatch, tmp_path):
    """(d) the chapter-6 template with actuator limits (a variant of iadp_pendulum with |u| <= 1e-6 inside the
    law's beta = 1, far below the learned command): command_limited unless the filter's braking applies,
    |u| <= 1e-6, u_0 of the next increment is the applied command, and C equals Python."""
    base = catalogue.load("iadp_pendulum")
    m = dataclasses.replace(base, command_limits=CommandLimits((-1e-6,), (1e-6,), "N m", "test limit"))
    gen_root = tmp_path / "gen"
    export.write(m, gen_root)
    values = _short(m, {}, 200)
    res, inj = _run_with_outlier(monkeypatch, m, values, -1, 0, 0.0)
    pu, pcodes = np.array(inj.cmds), [int(c) for c in inj.codes]
    assert status.COMMAND_LIMITED in pcodes and np.all(np.abs(pu) <= 1e-6)
    ccodes, cu, _ = _replay_c(m, values, inj, tmp_path, gen=gen_root / m.name)
    assert ccodes == pcodes
    np.testing.assert_allclose(cu, pu, rtol=1e-9, atol=1e-15)


def test_critic_weights_stay_in_the_declared_box(monkeypatch, tmp_path):
    """(e) W_max bounds every weight after every step, C and Python alike: iadp_track_3dof with the
    consistent policy learns weights of ~6e-4 in its first 0.5 s (3.6e4 by the end of the nominal run); with
    W_max = 1e-7 its first 0.15 s are projected onto the box (the projection binds) and C equals Python."""
    m = catalogue.load("iadp_track_3dof")
    values = _short(m, {"policy": 1, "W_max": 1e-7}, 150)
    res, inj = _run_with_outlier(monkeypatch, m, values, -1, 0, 0.0)
    pW = np.array(inj.W)
    assert np.abs(pW).max() <= 1e-7 and np.any(np.abs(pW) == 1e-7)
    ccodes, cu, cW = _replay_c(m, values, inj, tmp_path)
    assert ccodes == [int(c) for c in inj.codes]
    assert np.abs(cW).max() <= 1e-7
    np.testing.assert_allclose(cW, pW, rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(cu, np.array(inj.cmds), rtol=1e-9, atol=1e-12)


def test_weight_projection_is_entrywise_clipping():
    """The Python twin of the C projection (NaN stays NaN, so the step refuses it)."""
    w, _ = guards.project_box(np.array([3.0, -7.0, 0.5, np.nan]), -2.0, 2.0)
    assert w[:3].tolist() == [2.0, -2.0, 0.5] and np.isnan(w[3])
