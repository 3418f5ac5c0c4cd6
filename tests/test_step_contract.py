"""The generated step's contract: status codes, held command, untouched state on error.

A small C driver is compiled against generated/blf_cl_2dof with the model's default parameters;
the same cases are run on the Python reference.
"""
import numpy as np
import pytest
from cdriver import controller_assignments, run_driver

from safegen import status

DRIVER = r"""
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "{m}_controller.h"
static {m}_params_t P;
static {m}_state_t S, S0;
int main(void) {{
    double meas[{M}_NMEAS] = {{ {meas} }}, ref[{M}_NREF] = {{ {ref} }}, cmd[{M}_NU], first[{M}_NU];
    int st, i;
{assign}
    P.control_period = {h};
    st = {m}_step(&P, &S, meas, ref, cmd);            /* before init */
    printf("not_init %d\n", st);
    P.P = {M}_P_MAX + 1;
    printf("bad_params %d\n", {m}_init(&P, &S));
    P.P = {Pdef};
    printf("init %d\n", {m}_init(&P, &S));
    st = {m}_step(&P, &S, meas, ref, cmd);
    memcpy(first, cmd, sizeof(cmd));
    printf("ok %d %d\n", st, isfinite(cmd[0]) && isfinite(cmd[1]));
    memcpy(&S0, &S, sizeof(S));
    meas[2] = NAN;
    st = {m}_step(&P, &S, meas, ref, cmd);
    printf("nan %d held %d unchanged %d\n", st, !memcmp(cmd, first, sizeof(cmd)), !memcmp(&S0, &S, sizeof(S)));
    meas[2] = INFINITY;
    st = {m}_step(&P, &S, meas, ref, cmd);
    printf("inf %d held %d\n", st, !memcmp(cmd, first, sizeof(cmd)));
    meas[2] = 0.5;
    ref[0] = NAN;
    st = {m}_step(&P, &S, meas, ref, cmd);
    printf("nanref %d held %d\n", st, !memcmp(cmd, first, sizeof(cmd)));
    ref[0] = 0.0;
    meas[0] = 0.25; /* e1 = 0.25 > kb = 0.2 */
    st = {m}_step(&P, &S, meas, ref, cmd);
    printf("outside %d held %d unchanged %d\n", st, !memcmp(cmd, first, sizeof(cmd)), !memcmp(&S0, &S, sizeof(S)));
    for (i = 0; i < {M}_NU; ++i) if (!isfinite(cmd[i])) return 3;
    return 0;
}}
"""


@pytest.fixture(scope="module")
def driver_output(model_2dof, tmp_path_factory):
    m = model_2dof
    values = m.resolve()
    d = tmp_path_factory.mktemp("drv")
    meas = [0.0, 2.0, 0.5, 0.0]
    ref = [0.0, 2.0, 0.5, 0.0, 0.0, -0.5]
    src = DRIVER.format(m=m.name, M=m.name.upper(), meas=", ".join(map(str, meas)), ref=", ".join(map(str, ref)),
                        assign=controller_assignments(m, values), h=repr(float(values["control_period"][0])),
                        Pdef=int(values["P"][0]))
    return run_driver(m, src, d), values, meas, ref


def test_c_status_codes(driver_output):
    out, *_ = driver_output
    assert out["not_init"] == [status.NOT_INITIALISED]
    assert out["bad_params"] == [status.BAD_PARAMS]
    assert out["init"] == [status.OK]
    assert out["ok"] == [status.OK, 1]
    assert out["nan"] == [status.NONFINITE_INPUT, 1, 1]
    assert out["inf"] == [status.NONFINITE_INPUT, 1]
    assert out["nanref"] == [status.NONFINITE_INPUT, 1]
    assert out["outside"] == [status.OUTSIDE_SET, 1, 1]


def test_python_reference_same_contract(model_2dof, driver_output):
    _, values, meas, ref = driver_output
    rt = model_2dof.controller.python_runtime(values)
    assert rt.step(np.array(meas), np.array(ref))[0] == status.NOT_INITIALISED
    assert rt.init() == status.OK
    code, first = rt.step(np.array(meas), np.array(ref))
    assert code == status.OK and np.all(np.isfinite(first))
    theta = rt.state.theta_hat.copy()
    bad = np.array(meas)
    bad[2] = np.nan
    code, cmd = rt.step(bad, np.array(ref))
    assert code == status.NONFINITE_INPUT and np.array_equal(cmd, first)
    assert np.array_equal(rt.state.theta_hat, theta) and rt.state.k == 1
    out = np.array(meas)
    out[0] = 0.25
    code, cmd = rt.step(out, np.array(ref))
    assert code == status.OUTSIDE_SET and np.array_equal(cmd, first)
