"""Algorithm 4's prioritised search spread over control steps (``alg4_slice``, codegen/methods/rsrl.py):
the decision is the one the printed same-step search makes for the sample of the step the search started,
made ceil(search_units / alg4_slice) steps later; on the emulated Cortex-M7 the tracking models' worst
step then stays within 240,000 instructions (the 1 ms period at 480 MHz and 2 cycles per instruction)."""
from __future__ import annotations

import numpy as np
import pytest

import safegen.models as catalogue
from safegen import pil, status
from safegen.methods.rsrl import search_units
from safegen.params import parse_assignments

from conftest import require_tool


def _changed_slots(a, b):
    return [int(j) for j in np.flatnonzero(np.any(a.bF != b.bF, axis=1))]


@pytest.mark.parametrize("alg4_data", [1, 0])
def test_sliced_search_makes_the_same_step_decision_of_its_first_step(alg4_data):
    m = catalogue.load("rsrl_orp_alg4")
    ctrl = m.controller
    N, P = ctrl.N, int(m.resolve()["P"][0])
    U = search_units(N, P)
    k = 3
    D = -(-U // k)                                             # steps a search takes
    printed = ctrl.python_runtime(m.resolve({"alg4_data": alg4_data}))
    sliced = ctrl.python_runtime(m.resolve({"alg4_data": alg4_data, "alg4_slice": k}))
    assert D > 1 and printed.init() == status.OK and sliced.init() == status.OK
    rng = np.random.default_rng(3)
    ref = np.zeros(ctrl.nref)
    meas = [rng.uniform(-1.0, 1.0, ctrl.nmeas) for _ in range(400)]
    t, searches, replaced = 0, 0, 0
    while t < len(meas) - D:
        printed.step(meas[t], ref)
        t += 1
        if printed.state.count < P:
            continue
        # from the printed runtime's state: one printed step and D sliced steps from the same inputs
        sliced.state = printed.state.copy()
        once = ctrl.python_runtime(printed.v)
        once.state = printed.state.copy()
        before = printed.state.copy()
        assert once.step(meas[t], ref)[0] == status.OK
        if once.state.replay_mode != 1:
            continue
        searches += 1
        want = _changed_slots(before, once.state)
        for d in range(D):
            assert sliced.step(meas[t + d], ref)[0] == status.OK
            assert sliced.state.replay_mode == 1
            assert sliced.state.pend_active == (d < D - 1)
            if d < D - 1:
                assert _changed_slots(before, sliced.state) == []   # nothing is replaced while it runs
        got = _changed_slots(before, sliced.state)
        assert got == want
        if got:
            replaced += 1
            j = got[0]   # the stored terms are the first step's sample (the one the printed step stores)
            np.testing.assert_array_equal(sliced.state.bF[j], once.state.bF[j])
            np.testing.assert_array_equal(sliced.state.bK[j], once.state.bK[j])
        t += D
        if searches >= 12:
            break
    assert searches >= 12 and 0 < replaced


def test_search_units_and_the_domain_of_alg4_slice():
    m = catalogue.load("rsrl_pp_otcp_2dof")
    ctrl = m.controller
    p = next(q for q in ctrl.params if q.name == "alg4_slice")
    assert (p.low, p.high) == (1, search_units(ctrl.N, ctrl.P_max)) == (1, ctrl.N - 2 + 2 + ctrl.P_max)
    assert int(m.resolve()["alg4_slice"][0]) == 2                  # the tracking models slice
    orp = catalogue.load("rsrl_orp_alg4")
    assert int(orp.resolve()["alg4_slice"][0]) == orp.controller.units_max   # the printed same-step search


@pytest.mark.parametrize("name", ["rsrl_pp_otcp_2dof", "rsrl_otcp_2dof_quadratic"])
def test_tracking_models_worst_step_fits_the_period_on_the_m7(name, tmp_path):
    """0.2 s: the 46 fill steps and four complete searches (35 steps each); the worst step <= 240,000
    instructions (1 ms at 480 MHz and 2 cycles per instruction)."""
    require_tool("qemu-system-arm")
    require_tool("arm-none-eabi-gcc")
    m = catalogue.load(name)
    res = pil.run_pil(m, m.resolve(parse_assignments(["duration=0.2"])), "cortex-m7", "double", out_dir=tmp_path)
    assert res.status == "ok" and res.steps == 200
    assert res.extra["target"]["instructions_per_step"]["max"] <= 240_000
    assert set(np.unique(res.col("replay_mode")).astype(int)) == {0, 1}
