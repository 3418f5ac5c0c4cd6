"""Shared declaration pieces of the chapter-5 scenarios (risk-sensitive single-critic RL, Sec. 5.3).

Regulation scenarios have no reference: the controller gets a one-entry constant reference (the
harness's arrays cannot be empty) and measures the full state; tracking scenarios stack the
reference trajectory, a prescribed-performance function and their first derivatives.
"""
from __future__ import annotations

from typing import Sequence

import casadi as ca

from safegen.params import Param
from safegen.spec import InputRanges, Monitor, Scenario, standard_scenario_params

#: the 2-DoF arm of Sec. 2.5.1 (Sec. 5.3.2, 5.3.3): joint angles within one turn either way [rad]
ARM_ANGLE_RANGE = 2 * 3.141592653589793
#: its joint velocities [rad/s]: what |u_j| <= 3 N m (5.2) gives from rest within 1 s,
#: sqrt(2) 3 / lambda_min(M) = 29.1 (lambda_min(M) = 0.1457 over q2), rounded up
ARM_VELOCITY_RANGE = 30.0


def regulation_ranges(meas_bounds: Sequence[float], doc: str) -> InputRanges:
    """Input ranges of a regulation scenario: |meas_i| <= meas_bounds_i and the unused constant
    reference entry (always 0) within [-1, 1]."""
    return InputRanges.symmetric(meas_bounds, [1.0], doc + "; the reference entry is unused (always 0)")


def regulation_scenario(name: str, x: ca.SX, *, x0: Sequence[float], duration: float, section: str,
                        control_period: float = 1e-3, signals=(), monitors: Sequence[Monitor] = (),
                        extra: Sequence[Param] = (), x0_doc: str = "initial state x(0)") -> Scenario:
    t = ca.SX.sym("t")
    ref = ca.SX.sym("ref", 1)
    params = standard_scenario_params(duration, control_period, substeps=2, log_every=10) + [
        Param("x0", tuple(x0), "mixed", x0_doc, section, role="scenario", size=x.numel()), *extra]
    return Scenario(name=name, t=t, reference=ca.SX.zeros(1, 1), ref_order=0, ref_p=(), ref_p_names=(),
                    initial_state=("x0",), params=tuple(params), x_sym=x, signals=tuple(signals),
                    monitors=tuple(monitors), ref_names=("ref_unused",), ref_sym=ref)
