"""Every generated controller keeps its guards when built with ``-O3 -ffast-math``.

``-ffast-math`` (common in embedded builds) lets the compiler assume that no value is NaN or
infinite, so ``isfinite(x)`` folds to 1 and ``!(x > 0)`` tests vanish.  The generated code tests
finiteness on the IEEE bit pattern (``sg_isfinite`` in ``templates/common.j2``) instead.  For every
model a driver built with ``-O3 -ffast-math`` checks:

* init with the declared defaults succeeds; every entry of every controller parameter set to NaN,
  +Inf or -Inf (integers: INT_MIN, INT_MAX) is refused with bad_params, and
  ``<model>_param_check`` names exactly that parameter (the domains of ``safegen show``);
* a nominal step gives a finite command; every measurement and reference entry set to NaN or +Inf
  returns nonfinite_input with the command held and the state (outside its per-step scratch) unchanged;
* for models that declare input ranges, an entry of 1e29 returns implausible_input, likewise
  transactional; a nominal step afterwards gives a finite command again.
"""
import subprocess

import numpy as np
import pytest

import safegen.models as catalogue
from safegen import export, status

FLAGS = ["-std=c99", "-O3", "-ffast-math", "-Wall", "-Wextra", "-Wpedantic", "-Werror"]

DRIVER = r"""
#include <limits.h>
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>
#include "{m}_controller.h"
static {m}_params_t P, P0;
static {m}_state_t S, S0;
static double meas0[{M}_NMEAS] = {{ {meas} }}, ref0[{M}_NREF] = {{ {ref} }};
static volatile double vnan, vinf; /* volatile: the optimiser cannot assume they are finite */
#define WORK_OFFSET offsetof({m}_state_t, work)

/* step with one entry of meas (which = 0) or ref (which = 1) replaced; prints status, held, unchanged */
static void poke(const char *label, int which, int j, double v)
{{
    double meas[{M}_NMEAS], ref[{M}_NREF], cmd[{M}_NU];
    int st, k;
    memcpy(meas, meas0, sizeof(meas));
    memcpy(ref, ref0, sizeof(ref));
    if (which == 0) meas[j] = v; else ref[j] = v;
    for (k = 0; k < {M}_NU; ++k) cmd[k] = 1234.5 + k;
    memcpy(&S0, &S, sizeof(S));
    st = {m}_step(&P, &S, meas, ref, cmd);
    printf("%s %d %d %d %d\n", label, j, st, !memcmp(cmd, S.u_last, sizeof(cmd)),
           !memcmp(&S0, &S, WORK_OFFSET));
}}

static int nominal(const char *label)
{{
    double cmd[{M}_NU];
    int st, k, fin = 1;
    st = {m}_step(&P, &S, meas0, ref0, cmd);
    for (k = 0; k < {M}_NU; ++k) {{
        uint64_t bits; /* the driver is built with -ffast-math too: test the bit pattern */
        memcpy(&bits, &cmd[k], sizeof(bits));
        fin = fin && (bits & 0x7FF0000000000000ULL) != 0x7FF0000000000000ULL;
    }}
    printf("%s %d %d\n", label, st, fin);
    return st;
}}

int main(void)
{{
    int j;
    vnan = NAN;
    vinf = INFINITY;
{assign}
    P.control_period = {h};
    P0 = P;
    printf("init %d %d\n", {m}_init(&P, &S), {m}_param_check(&P));
{param_pokes}
    P = P0;
    printf("reinit %d\n", {m}_init(&P, &S));
    nominal("nominal");
    for (j = 0; j < {M}_NMEAS; ++j) {{ poke("meas_nan", 0, j, vnan); poke("meas_inf", 0, j, vinf); }}
    for (j = 0; j < {M}_NREF; ++j) {{ poke("ref_nan", 1, j, vnan); poke("ref_inf", 1, j, -vinf); }}
{range_pokes}
    nominal("after");
    return 0;
}}
"""


def _param_pokes(model) -> str:
    """C lines: each controller parameter entry set to each bad value; init status and param_check index."""
    lines = []
    for idx, p in enumerate(model.controller_params):
        bad = ("INT_MIN", "INT_MAX") if p.integer else ("vnan", "vinf", "-vinf")
        for e in range(p.size):
            lhs = f"P.{p.name}" + (f"[{e}]" if p.size > 1 else "")
            for b in bad:
                lines.append(f"    P = P0; {lhs} = {b}; "
                             f"printf(\"param {idx} {p.name} %d %d\\n\", {model.name}_init(&P, &S), "
                             f"{model.name}_param_check(&P));")
    lines.append(f"    P = P0; P.control_period = vinf; printf(\"param {len(model.controller_params)} control_period "
                 f"%d %d\\n\", {model.name}_init(&P, &S), {model.name}_param_check(&P));")
    return "\n".join(lines)


def nominal_inputs(model, values):
    """A measurement and reference at t = 0 (initial state, no noise, zero held input)."""
    x0 = model.initial_state(values)
    ref = model.reference_at(values, 0.0)
    if model.sensor is None:
        return x0, ref
    fn = model.sensor.function("sensor", model.plant)
    sp = np.concatenate([np.asarray(values[n], float).reshape(-1) for n in model.sensor.param_names]) \
        if model.sensor.param_names else np.zeros(0)
    meas = np.asarray(fn(0.0, x0, np.zeros(model.plant.nu), model.plant.p_vector(values), sp,
                         np.zeros(model.sensor.nw)), float).reshape(-1)
    return meas, ref


def _driver(model, values) -> str:
    from cdriver import controller_assignments

    meas, ref = nominal_inputs(model, values)
    pokes = ""
    if model.input_ranges is not None:
        pokes = ("    for (j = 0; j < {M}_NMEAS; ++j) poke(\"meas_big\", 0, j, 1e29);\n"
                 "    for (j = 0; j < {M}_NREF; ++j) poke(\"ref_big\", 1, j, -1e29);").replace("{M}", model.name.upper())
    return DRIVER.format(m=model.name, M=model.name.upper(), meas=", ".join(repr(float(v)) for v in meas),
                         ref=", ".join(repr(float(v)) for v in ref), assign=controller_assignments(model, values),
                         h=repr(float(values["control_period"][0])), param_pokes=_param_pokes(model),
                         range_pokes=pokes)


#: the 6- and 7-DoF arms' -O3 -ffast-math builds take most of this test's time; their code is the same
#: template as blf_cl_2dof's, so they run with -m slow
HEAVY = ("blf_cl_ur5", "blf_cl_panda")


@pytest.mark.parametrize("name", [pytest.param(n, marks=[pytest.mark.slow] if n in HEAVY else [])
                                  for n in catalogue.names()])
def test_guards_survive_fast_math(tmp_path, name):
    model = catalogue.load(name)
    values = model.resolve()
    export.write(model, tmp_path)
    gen = tmp_path / name
    (tmp_path / "drv.c").write_text(_driver(model, values))
    exe = tmp_path / "drv"
    subprocess.run(["cc", *FLAGS, f"-I{gen}", str(tmp_path / "drv.c"), str(gen / f"{name}_controller.c"),
                    str(gen / f"{name}_controller_kernels.c"), "-lm", "-o", str(exe)], check=True)
    proc = subprocess.run([str(exe)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    rows = [line.split() for line in proc.stdout.splitlines()]
    get = {r[0]: r[1:] for r in rows}
    assert get["init"] == [str(status.OK), "-1"], "the declared defaults must pass init"
    params = [r for r in rows if r[0] == "param"]
    assert params, "no parameter was poked"
    for r in params:
        idx, pname, st, chk = r[1], r[2], int(r[3]), int(r[4])
        assert st == status.BAD_PARAMS and chk == int(idx), f"{pname}: init {st}, param_check {chk} (expected {idx})"
    assert get["reinit"] == [str(status.OK)]
    for label in ("nominal", "after"):
        st, finite = int(get[label][0]), int(get[label][1])
        assert (st == status.OK or status.advisory(st)) and finite, f"{label} step: status {st}, finite {finite}"
    expect = {"meas_nan": status.NONFINITE_INPUT, "meas_inf": status.NONFINITE_INPUT,
              "ref_nan": status.NONFINITE_INPUT, "ref_inf": status.NONFINITE_INPUT,
              "meas_big": status.IMPLAUSIBLE_INPUT, "ref_big": status.IMPLAUSIBLE_INPUT}
    seen = set()
    for r in rows:
        if r[0] in expect:
            seen.add(r[0])
            j, st, held, unchanged = int(r[1]), int(r[2]), int(r[3]), int(r[4])
            assert (st, held, unchanged) == (expect[r[0]], 1, 1), \
                f"{r[0]}[{j}]: status {st} (expected {expect[r[0]]}), held {held}, state unchanged {unchanged}"
    assert {"meas_nan", "meas_inf", "ref_nan", "ref_inf"} <= seen
    if model.input_ranges is not None:
        assert {"meas_big", "ref_big"} <= seen
