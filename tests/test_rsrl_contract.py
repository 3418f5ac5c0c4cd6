"""Chapter-5 controller contract: bad declarations are refused, a bad measurement returns a status and
leaves the state unchanged (C and Python), init rejects parameters it cannot run with."""
import casadi as ca
import numpy as np
import pytest
from cdriver import controller_assignments, run_driver

import safegen.models as catalogue
from safegen import status
from safegen.errors import DeclarationError, ParameterError
from safegen.params import Param
from safegen.symbolic.critic import Critic, quadratic_basis

DRIVER = r"""
#include <math.h>
#include <stddef.h>
#include <stdio.h>
#include <string.h>
#include "{m}_controller.h"
static {m}_params_t P;
static {m}_state_t S, S0;
int main(void) {{
    double meas[{M}_NMEAS] = {{ {meas} }}, ref[{M}_NREF] = {{ 0.0 }}, cmd[{M}_NU], first[{M}_NU];
    const size_t keep = offsetof({m}_state_t, work); /* the state without its scratch space */
    int st, i;
{assign}
    P.control_period = {h};
    st = {m}_step(&P, &S, meas, ref, cmd);
    printf("not_init %d\n", st);
    P.P = {M}_P_MAX + 1;
    printf("bad_params %d\n", {m}_init(&P, &S));
    P.P = {Pdef};
    P.Gamma[0] = -1.0;
    printf("bad_gamma %d\n", {m}_init(&P, &S));
    P.Gamma[0] = 1.0;
    printf("init %d\n", {m}_init(&P, &S));
    st = {m}_step(&P, &S, meas, ref, cmd);
    memcpy(first, cmd, sizeof(cmd));
    printf("ok %d %d\n", st, isfinite(cmd[0]) && isfinite(cmd[1]));
    memcpy(&S0, &S, sizeof(S));
    meas[2] = NAN;
    st = {m}_step(&P, &S, meas, ref, cmd);
    printf("nan %d held %d unchanged %d\n", st, !memcmp(cmd, first, sizeof(cmd)), !memcmp(&S0, &S, keep));
    meas[2] = INFINITY;
    st = {m}_step(&P, &S, meas, ref, cmd);
    printf("inf %d held %d unchanged %d\n", st, !memcmp(cmd, first, sizeof(cmd)), !memcmp(&S0, &S, keep));
    meas[2] = 0.0;
    meas[0] = 0.9; meas[1] = 0.5; /* x1^2 + x2^2 = 1.06 > 1 */
    st = {m}_step(&P, &S, meas, ref, cmd);
    printf("outside %d held %d unchanged %d\n", st, !memcmp(cmd, first, sizeof(cmd)), !memcmp(&S0, &S, keep));
    for (i = 0; i < {M}_NU; ++i) if (!isfinite(cmd[i])) return 3;
    return 0;
}}
"""


@pytest.fixture(scope="module")
def crsp():
    return catalogue.load("rsrl_crsp_2dof")


@pytest.fixture(scope="module")
def driver_output(crsp, tmp_path_factory):
    m = crsp
    values = m.resolve()
    d = tmp_path_factory.mktemp("rsrl_drv")
    meas = [0.5, 0.2, 0.0, 0.0]
    src = DRIVER.format(m=m.name, M=m.name.upper(), meas=", ".join(map(str, meas)),
                        assign=controller_assignments(m, values), h=repr(float(values["control_period"][0])),
                        Pdef=int(values["P"][0]))
    return run_driver(m, src, d), values, meas


def test_c_status_codes(driver_output):
    out, *_ = driver_output
    assert out["not_init"] == [status.NOT_INITIALISED]
    assert out["bad_params"] == [status.BAD_PARAMS]
    assert out["bad_gamma"] == [status.BAD_PARAMS]
    assert out["init"] == [status.OK]
    assert out["ok"] == [status.OK, 1]
    assert out["nan"] == [status.NONFINITE_INPUT, 1, 1]
    assert out["inf"] == [status.NONFINITE_INPUT, 1, 1]
    assert out["outside"] == [status.OUTSIDE_SET, 1, 1]


def test_python_reference_same_contract(crsp, driver_output):
    _, values, meas = driver_output
    rt = crsp.controller.python_runtime(values)
    ref = np.zeros(1)
    assert rt.step(np.array(meas), ref)[0] == status.NOT_INITIALISED
    assert rt.init() == status.OK
    code, first = rt.step(np.array(meas), ref)
    assert code == status.OK and np.all(np.isfinite(first))
    W, k, bY = rt.state.W.copy(), rt.state.k, rt.state.bY.copy()
    for bad_val in (np.nan, np.inf):
        bad = np.array(meas)
        bad[2] = bad_val
        code, cmd = rt.step(bad, ref)
        assert code == status.NONFINITE_INPUT and np.array_equal(cmd, first)
    out = np.array([0.9, 0.5, 0.0, 0.0])
    code, cmd = rt.step(out, ref)
    assert code == status.OUTSIDE_SET and np.array_equal(cmd, first)
    assert np.array_equal(rt.state.W, W) and rt.state.k == k and np.array_equal(rt.state.bY, bY)
    assert np.all(np.isfinite(rt.state.W))


def test_declaration_errors(crsp):
    with pytest.raises(DeclarationError, match="outside the constraint set"):
        crsp.resolve({"x0": [0.9, 0.5, 0.0, 0.0]})
    with pytest.raises(DeclarationError, match="Assumption 5.5"):
        crsp.resolve({"P": 5})
    orp = catalogue.load("rsrl_orp")
    with pytest.raises(DeclarationError, match="prod\\(grid_count\\)"):
        orp.resolve({"P": 50})
    with pytest.raises(ParameterError):
        orp.resolve({"replay": 6})
    with pytest.raises(ParameterError):
        crsp.resolve({"replay": 5})     # no Algorithm-5 grid declared for this model
    pp = catalogue.load("rsrl_pp_otcp_2dof")
    with pytest.raises(DeclarationError, match="outside the constraint set"):
        pp.resolve({"x0_pp": [0.8, 1.0, 0.0, 0.0]})   # |e1| > alpha1 rho(0)


def test_critic_declaration_is_checked():
    s = ca.SX.sym("s", 2)
    basis = quadratic_basis(s)
    R = ca.SX.sym("R")
    ok = dict(name="c", s=s, aux=ca.SX(0, 1), basis=basis, f=-s, g=ca.SX.ones(2, 1), h=None, L=ca.dot(s, s),
              rd=ca.SX(0.0), R=R, beta=None, rho=None, params=(Param("R", 1.0, "-", "r", positive=True),),
              p_syms=(R,))
    Critic(**ok)
    with pytest.raises(DeclarationError, match="f must be"):
        Critic(**dict(ok, f=ca.vertcat(s, s)))
    with pytest.raises(DeclarationError, match="undeclared symbols"):
        Critic(**dict(ok, L=ca.dot(s, s) * ca.SX.sym("q")))
    with pytest.raises(DeclarationError, match="needs rho"):
        Critic(**dict(ok, h=ca.SX.ones(2, 1)))
    with pytest.raises(DeclarationError, match="linearly dependent"):
        from safegen.symbolic.critic import monomial_basis

        monomial_basis(s, [(1, (2, 0)), (2, (2, 0))])


@pytest.mark.parametrize("name,overrides", [
    ("rsrl_orp_alg4", {"probe_amp": 1.0, "probe_decay": 0.2, "duration": 1.0}),   # exploration signal
    ("rsrl_orp_alg4", {"alg4_data": 0, "xi_rate": 0, "duration": 1.0}),           # Alg. 4, literal reading
    ("rsrl_crsp_2dof", {"x0": [0.0, 0.8, 0.0, 0.0], "delta": [1.0, 1.0], "duration": 0.6}),  # pd_guard acting
])
def test_options_closed_loop_c_matches_python(name, overrides):
    """The non-default chapter-5 options, C vs Python closed loop (strict, as tests/test_c_vs_reference.py)."""
    from safegen import check

    m = catalogue.load(name)
    values = m.resolve(overrides)
    lc, rc, rp = check.check_loop(m, values, floor=False)
    assert rc.status == rp.status == "ok" and rc.steps == rp.steps
    assert lc.ok, [(c, d, t) for c, d, t, _ in lc.worst if d > t]
    if name == "rsrl_crsp_2dof":
        assert rp.col("pd_scale").min() < 1.0      # the safeguard did act in this window
