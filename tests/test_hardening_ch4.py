"""Chapter-4 controllers (cbf_qp, ilcbf) against bad parameters, implausible inputs, actuator limits and
absurd learned barriers: generated C and the Python reference, on the same inputs.

C drivers are compiled against the generated controller only (no plant, no harness) with the strict
flags of ``cdriver.compile_driver``.
"""
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from cdriver import compile_driver, controller_assignments

from safegen import export, status
from safegen import qp as sqp
from safegen.errors import ParameterError
from safegen.params import first_violation
from safegen.spec import control_period_param


def params_in_domain(params, values):
    """The runtimes' init check: the method's parameters and the control period in their domains."""
    return first_violation([*params, control_period_param()], values) < 0
from safegen.models import ch4, ch4_ilcbf
from safegen.noise import NormalNoise
from safegen.plants.generated import GeneratedPlant, rk4_step
from safegen.spec import CommandLimits

INT_MIN, INT_MAX = -2 ** 31, 2 ** 31 - 1


@pytest.fixture(scope="module")
def ra():
    return ch4.cbf_reach_avoid()


@pytest.fixture(scope="module")
def outdoor():
    return ch4_ilcbf.ilcbf_outdoor()


def compile_controller(model, source: str, workdir: Path) -> Path:
    """``cdriver.compile_driver`` building only the controller objects (not the plant and harness)."""
    return compile_driver(model, source, workdir, controller_only=True)


# ------------------------------------------------------------------ (a), (b) parameter domains
SWEEP = r"""
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include "{m}_controller.h"
static {m}_params_t P, P0;
static {m}_state_t S;
int main(void) {{
    int st, chk;
{assign}
    P.control_period = {h};
    P0 = P;
    st = {m}_init(&P, &S);
    printf("default %d %d\n", st, {m}_param_check(&P));
{cases}
    return 0;
}}
"""


def bad_cases(model):
    """(name, entry, C literal, Python value): every controller parameter outside its domain --
    NaN, +-Inf for reals; INT_MIN, INT_MAX, 0, -1 for integers where outside [low, high]."""
    out = []
    for p in [*model.controller_params, model.param_set["control_period"]]:
        if p.integer:
            for c, x in (("INT_MIN", INT_MIN), ("INT_MAX", INT_MAX), ("0", 0), ("-1", -1)):
                if x < p.low or x > p.high:
                    out.append((p.name, p.size, c, x))
        else:
            out += [(p.name, p.size, "NAN", math.nan), (p.name, p.size, "INFINITY", math.inf),
                    (p.name, p.size, "-INFINITY", -math.inf)]
    return out


@pytest.fixture(scope="module", params=["cbf_reach_avoid", "ilcbf_outdoor"])
def sweep(request, tmp_path_factory):
    model = ch4.cbf_reach_avoid() if request.param == "cbf_reach_avoid" else ch4_ilcbf.ilcbf_outdoor()
    values = model.resolve()
    cases = bad_cases(model)
    lines = []
    for i, (name, size, lit, _) in enumerate(cases):
        lhs = f"P.{name}[0]" if size > 1 else f"P.{name}"
        lines.append(f"    P = P0; {lhs} = {lit}; st = {model.name}_init(&P, &S); chk = {model.name}_param_check(&P);\n"
                     f"    printf(\"case{i} %d %d %s\\n\", st, chk, {model.name}_param_name(chk));")
    src = SWEEP.format(m=model.name, assign=controller_assignments(model, values),
                       h=repr(float(values["control_period"][0])), cases="\n".join(lines))
    exe = compile_controller(model, src, tmp_path_factory.mktemp(model.name))
    import subprocess
    proc = subprocess.run([str(exe)], capture_output=True, text=True, check=True)
    out = {ln.split()[0]: ln.split()[1:] for ln in proc.stdout.splitlines()}
    return model, values, cases, out


def test_every_bad_parameter_is_refused_by_init_and_named(sweep):
    """(a) Each controller parameter at NaN/+-Inf (reals) or INT_MIN/INT_MAX/0/-1 outside its range
    (integers): init returns BAD_PARAMS, ``_param_check`` its index, ``_param_name`` its name; the
    same value is refused by ``--set`` (Model.resolve) and by the Python runtime's init check."""
    model, values, cases, out = sweep
    index = {r["name"]: r["index"] for r in export.param_checks(model)}
    assert out["default"] == [str(status.OK), "-1"]
    assert len(cases) > 20
    for i, (name, size, lit, x) in enumerate(cases):
        assert out[f"case{i}"] == [str(status.BAD_PARAMS), str(index[name]), name], (name, lit)
        vec = np.asarray(values[name], float).copy().reshape(-1)
        vec[0] = x
        override = vec.tolist() if size > 1 else vec[0]
        with pytest.raises(ParameterError):
            model.resolve({name: override})
        if name in {p.name for p in model.controller.params} | {"control_period"}:
            bad = dict(values)
            bad[name] = vec
            assert not params_in_domain(model.controller.params, bad), (name, lit)


#: (model, parameter, C literal) that the hand-written init of the previous release accepted
PREVIOUSLY_ACCEPTED = {
    "cbf_reach_avoid": [("alpha", "NAN"), ("alpha0", "INFINITY"), ("alpha_bar", "INFINITY"), ("u_max", "INFINITY"),
                        ("feas_tol", "NAN"), ("cbf_margin", "-INFINITY"), ("Kp", "NAN"), ("cbf_r", "INFINITY")],
    "ilcbf_outdoor": [("alpha_bar", "INFINITY"), ("u_max", "INFINITY"), ("v_max", "INFINITY"), ("P", "NAN"),
                      ("Q", "INFINITY"), ("c1", "NAN"), ("c2", "-INFINITY"), ("k_v", "NAN"), ("il_range", "NAN"),
                      ("il_fov", "INFINITY"), ("dbscan_eps", "NAN"), ("gamma_min", "NAN"), ("d_safe", "INFINITY"),
                      ("alpha0", "NAN"), ("sub_range", "NAN"), ("min_pts", "INT_MAX"), ("min_pts", "0")],
}


def test_previously_accepted_parameters_are_refused(sweep):
    """(b) Non-finite or meaningless values the previous hand-written init accepted (NaN/Inf in alpha,
    alpha_bar, u_max, v_max, the GD-CLF weights P, Q, c1, c2, the lidar/DBSCAN/IRLS settings; min_pts
    unbounded above, though DBSCAN compares counts with it): this test fails on the main branch."""
    model, values, cases, out = sweep
    keyed = {(name, lit): out[f"case{i}"] for i, (name, _, lit, _) in enumerate(cases)}
    for name, lit in PREVIOUSLY_ACCEPTED[model.name]:
        assert keyed[(name, lit)][0] == str(status.BAD_PARAMS), (name, lit)


def test_integer_divisors_moduli_and_indices_are_range_checked(sweep):
    """(b) k_max (index into the fits), degree (normal equations), n_irls (loop bound), min_pts (count
    threshold) and sub_memory (ring-buffer modulus) are bounded on both sides by the generated check:
    INT_MIN and INT_MAX are refused for each (the previous init had no upper bound on min_pts)."""
    model, values, cases, out = sweep
    names = ("alpha_mode", "alpha_guard", "sampled_row") if model.name == "cbf_reach_avoid" else \
        ("k_max", "degree", "n_irls", "min_pts", "sub_memory", "qp_fallback", "sampled_fov")
    keyed = {(name, lit): out[f"case{i}"] for i, (name, _, lit, _) in enumerate(cases)}
    for name in names:
        for lit in ("INT_MIN", "INT_MAX"):
            assert keyed[(name, lit)][:2] == [str(status.BAD_PARAMS),
                                             str({r["name"]: r["index"] for r in export.param_checks(model)}[name])]


def test_defaults_accepted_for_every_model():
    """(a) The declared defaults of all chapter-4 models lie in their domains (Python side; the C side
    is the "default" line of the sweep and every ``safegen check``)."""
    for model in (ch4.cbf_reach_avoid(), ch4_ilcbf.ilcbf_outdoor(), ch4_ilcbf.ilcbf_maze()):
        values = model.resolve()
        assert params_in_domain(model.controller.params, values)
        assert values["meas_max"].size == model.controller.nmeas


def test_alpha_lp_output_stays_in_its_box(rng=np.random.default_rng(4)):
    """The alpha LP (4.14) returns alpha in [alpha_min, alpha_bar]^2 with real negative roots, or None,
    for any (h, L_f h) including huge and tiny ones (cbf_qp has no learned quantity: this is its box)."""
    for _ in range(3000):
        h = 10.0 ** rng.uniform(-300, 300) * rng.choice([-1.0, 1.0])
        Lfh = 10.0 ** rng.uniform(-300, 300) * rng.choice([-1.0, 1.0])
        amin, abar = sorted(10.0 ** rng.uniform(-3, 3, 2))
        for guard in (False, True):
            a = sqp.alpha_lp(h, Lfh, amin, abar, guard)
            if a is not None:
                assert np.all(np.isfinite(a)) and amin <= a[0] <= abar and amin <= a[1] <= abar
                assert a[0] * a[0] >= 4.0 * a[1] * (1 - 1e-12)


# ----------------------------------------------------- closed loop with outliers, C replay of the inputs
REPLAY = r"""
#include <stdio.h>
#include "{m}_controller.h"
static {m}_params_t P;
static {m}_state_t S;
int main(int argc, char **argv) {{
    double meas[{M}_NMEAS], ref[{M}_NREF], cmd[{M}_NU], extra;
    FILE *in, *out;
    int st;
    if (argc < 3 || !(in = fopen(argv[1], "rb")) || !(out = fopen(argv[2], "wb"))) return 2;
{assign}
    P.control_period = {h};
    st = {m}_init(&P, &S);
    if (st != {M}_STATUS_OK) return 3;
    while (fread(meas, sizeof meas, 1, in) == 1 && fread(ref, sizeof ref, 1, in) == 1) {{
        st = {m}_step(&P, &S, meas, ref, cmd);
        extra = (double)({extra});
        fwrite(&st, sizeof st, 1, out);
        fwrite(cmd, sizeof cmd, 1, out);
        fwrite(&extra, sizeof extra, 1, out);
    }}
    fclose(out);
    return 0;
}}
"""


def replay_c(model, values, inputs, workdir: Path, extra: str = "0"):
    """Run the generated step on the recorded (meas, ref) sequence: (statuses, commands, extra)."""
    import subprocess
    src = REPLAY.format(m=model.name, M=model.name.upper(), assign=controller_assignments(model, values),
                        h=repr(float(values["control_period"][0])), extra=extra)
    workdir.mkdir(parents=True, exist_ok=True)
    exe = compile_controller(model, src, workdir)
    fin, fout = workdir / "in.bin", workdir / "out.bin"
    np.concatenate([np.concatenate([m, r]) for m, r in inputs]).astype("<f8").tofile(fin)
    subprocess.run([str(exe), str(fin), str(fout)], check=True)
    raw = fout.read_bytes()
    rec = np.dtype([("st", "<i4"), ("u", "<f8", (model.controller.nu,)), ("x", "<f8")])
    arr = np.frombuffer(raw, dtype=rec)
    return arr["st"], arr["u"], arr["x"]


def closed_loop(model, values, steps: int, inject=None):
    """Python closed loop (plant RK4, sensor with its noise, Python reference controller); ``inject(k, meas)``
    may corrupt a measurement.  The command of a failing step is the held one (as a real loop applies).
    Returns the recorded inputs, statuses, commands, min barrier over every RK4 sub-step, goal reached."""
    sc, sensor = model.scenario, model.sensor
    h, nsub = float(values["control_period"][0]), int(values["substeps"][0])
    ref_fn = sc.reference_function("reference")
    rp = np.concatenate([np.asarray(values[n], float).reshape(-1) for n in sc.ref_p_names])
    sig_fn = sc.signals_function("signals")
    sigp = sc.signal_param_vector(values)
    ib = [n for n, _ in sc.signals].index("barrier")
    plant = GeneratedPlant(model, values)
    p = plant.p()
    if sensor is not None:
        sensor_fn = sensor.function("sensor", model.plant)
        sp = np.concatenate([np.asarray(values[n], float).reshape(-1) for n in sensor.param_names])
        noise = NormalNoise(int(values[sensor.seed_param][0]))
    rt = model.controller.python_runtime(values)
    assert rt.init() == status.OK
    x = model.initial_state(values).astype(float)
    u = np.zeros(model.plant.nu)
    inputs, codes, cmds, refused = [], [], [], []
    hmin, goal = math.inf, False
    pd, tol = np.asarray(values["p_d"], float), float(values["goal_tol"][0])
    for k in range(steps):
        t = k * h
        ref = np.asarray(ref_fn(t, rp), float).reshape(-1)
        if sensor is None:
            meas = x.copy()
        else:
            w = np.array(noise.draw(sensor.nw))
            meas = np.asarray(sensor_fn(t, x, u, p, sp, w), float).reshape(-1)
        if inject is not None:
            meas = inject(k, meas)
        inputs.append((meas.copy(), ref.copy()))
        code, u = rt.step(meas, ref)
        codes.append(code)
        cmds.append(np.array(u, float))
        refused.append(getattr(rt.state, "fit_refused_count", 0))
        goal |= bool(np.linalg.norm(x[:2] - pd) <= tol)
        for j in range(nsub):
            x = rk4_step(plant.deriv, x, u, p, h / nsub)
            sig = np.asarray(sig_fn(t + (j + 1) * h / nsub, x, ref, sigp), float).reshape(-1)
            hmin = min(hmin, float(sig[ib]))
    return inputs, np.array(codes), np.array(cmds), np.array(refused), hmin, goal


def assert_recovers(codes, bad_steps):
    for k in bad_steps:
        assert codes[k] == status.IMPLAUSIBLE_INPUT, (k, codes[k])
    others = np.delete(codes, bad_steps)
    assert np.all((others == status.OK) | (others == status.BRAKING)), set(others.tolist())
    for k in bad_steps:                          # ok again within 10 steps
        assert codes[k + 1] in (status.OK, status.BRAKING)


def test_velocity_outlier_cbf_reach_avoid(ra, tmp_path):
    """(c) meas v_x = 1e29 at step 60: implausible_input there, ok at once after, min barrier >= 0 on every
    RK4 sub-step and the goal reached as in the nominal run; C gives the same statuses and commands."""
    values = ra.resolve()
    bad = [60]

    def inject(k, meas):
        if k in bad:
            meas[2] = 1e29
        return meas

    inputs, codes, cmds, _, hmin, goal = closed_loop(ra, values, 260, inject)
    assert_recovers(codes, bad)
    assert hmin >= 0.0 and goal                       # nominal: min_barrier 3.4e-5, goal at 24.8 s
    np.testing.assert_array_equal(cmds[bad[0]], cmds[bad[0] - 1])   # the command is held
    st, u, _ = replay_c(ra, values, inputs, tmp_path / "c")
    np.testing.assert_array_equal(st, codes)
    np.testing.assert_allclose(u, cmds, rtol=1e-9, atol=1e-12)


def test_velocity_and_range_outliers_ilcbf_outdoor(outdoor, tmp_path):
    """(c) seed 1: v_y = 1e29 at step 30 and one lidar range of 1e29 (beyond the 4 m sensor) at step 70:
    implausible_input at those steps only, 0 collisions (true signed distance > 0 on every sub-step),
    goal reached, no fitted boundary refused; C replays the inputs bit for bit."""
    values = outdoor.resolve({"seed": 1})
    bad = [30, 70]

    def inject(k, meas):
        if k == 30:
            meas[3] = 1e29
        if k == 70:
            meas[4 + 17] = 1e29
        return meas

    inputs, codes, cmds, refused, hmin, goal = closed_loop(outdoor, values, 135, inject)
    assert_recovers(codes, bad)
    assert hmin > 0.0 and goal and refused[-1] == 0   # nominal: min 0.123 m, goal at 12.3 s
    st, u, x = replay_c(outdoor, values, inputs, tmp_path / "c", extra="S.fit_refused_count")
    np.testing.assert_array_equal(st, codes)
    np.testing.assert_array_equal(u, cmds)


# ------------------------------------------------------------------------- (d) saturation
def test_command_limits_saturate_and_report(ra, tmp_path):
    """(d) a variant with |u_i| <= 0.1 (tighter than the QP box 0.3): COMMAND_LIMITED with the command
    inside the limits; an infeasible QP still reports BRAKING (the more important advisory) with the
    braking command saturated; C equals Python step by step."""
    lim = dataclasses.replace(ra, name="cbf_ra_limited", command_limits=CommandLimits((-0.1, -0.1), (0.1, 0.1)))
    values = lim.resolve()
    rt = lim.controller.python_runtime(values)
    assert rt.init() == status.OK
    ref = np.array([2.0, 1.5, 0.0, 0.0])
    inputs = [(np.array([-0.2, 0.1, 0.0, 0.0]), ref), (np.array([-0.005, 1.0, 1.0, 0.0]), ref),
              (np.array([-0.1, 0.1, 0.05, 0.0]), ref), (np.array([1.99, 1.5, 0.0, 0.0]), ref)]
    py = [rt.step(m, r) for m, r in inputs]
    codes = [c for c, _ in py]
    assert codes == [status.COMMAND_LIMITED, status.BRAKING, status.COMMAND_LIMITED, status.OK]
    assert status.advisory(status.COMMAND_LIMITED)
    for _, u in py:
        assert np.all(np.abs(u) <= 0.1)
    np.testing.assert_array_equal(py[1][1], [-0.1, 0.0])          # braking -0.3 saturated at -0.1
    np.testing.assert_array_equal(rt.state.u_last, py[-1][1])
    st, u, _ = replay_c(lim, values, inputs, tmp_path / "c")
    assert st.tolist() == codes
    np.testing.assert_allclose(u, np.array([u for _, u in py]), rtol=1e-12, atol=1e-15)


# ----------------------------------------------------------------- (e) learned-barrier bounds
def test_absurd_fits_are_refused_identically(outdoor, tmp_path):
    """(e) With zeta_max tightened so that every curved or sloped fit counts as absurd, each such fit is
    replaced by its cluster's half-plane (degree 0, zeta_0 = max eta_i: every point on the obstacle side),
    the run stays collision-free over the first 8 s, and C and Python refuse the same fits and give the
    same commands bit for bit."""
    values = outdoor.resolve({"seed": 1, "zeta_max": [0.5, 1e-9, 1e-9]})
    inputs, codes, cmds, refused, hmin, _ = closed_loop(outdoor, values, 80)
    assert refused[-1] > 0 and hmin > 0.0
    rt = outdoor.controller.python_runtime(values)
    rt.init()
    for m, r in inputs[:40]:
        rt.step(m, r)
        for f in rt.last_fits:
            assert f.deg == 0 and f.zeta[1] == 0.0 and f.zeta[2] == 0.0 and abs(f.zeta[0]) <= 0.5
    st, u, x = replay_c(outdoor, values, inputs, tmp_path / "c", extra="S.fit_refused_count")
    np.testing.assert_array_equal(st, codes)
    np.testing.assert_array_equal(u, cmds)
    np.testing.assert_array_equal(x, refused)
