"""Shared declaration pieces of the chapter-2 scenarios (TF-CL + asymmetric BLF, Sec. 2.5-2.6).

Every chapter-2 scenario has: a joint reference y_d(t) (derivatives by CasADi), initial angles and
velocities, a safety set kc < q < kd (2.7) and a performance set -ka < e1 < kb (2.8), monitors that
count control samples outside each, and the check that the working space (2.9) lies inside the
safety set (Sec. 2.1: choose ka, kb so that P-bar is inside S-bar).
"""
from __future__ import annotations

from typing import Callable, Sequence

import casadi as ca
import numpy as np

from safegen.errors import DeclarationError
from safegen.methods.cl_blf import ClBlfController
from safegen.params import Param
from safegen.spec import Event, InputRanges, Model, Monitor, Scenario, standard_scenario_params

#: bound on |y_d''| of every chapter-2 reference [rad/s^2]: far above the references' own (<= 0.6) and
#: above the rated joint accelerations of the robots declared here (Panda: <= 20 rad/s^2)
REF_ACC_MAX = 100.0


def scenario(name: str, n: int, reference: Callable[[ca.SX, dict], ca.SX], *, duration: float,
             x1_0: Sequence[float], x2_0: Sequence[float], kc: Sequence[float], kd: Sequence[float],
             ref_params: Sequence[Param] = (), extra: Sequence[Param] = (), events: Sequence[Event] = (),
             control_period: float = 1e-3, substeps: int = 2, section: str = "") -> Scenario:
    """A chapter-2 scenario; ``reference(t, syms)`` builds y_d from ``t`` and the ref-param symbols;
    ``substeps`` RK4 steps of the plant per control period."""
    t = ca.SX.sym("t")
    syms = {p.name: ca.SX.sym(p.name, p.size) for p in ref_params}
    yd = reference(t, syms)
    x = ca.SX.sym("x", 2 * n)
    ref = ca.SX.sym("ref", 3 * n)
    params = standard_scenario_params(duration, control_period, substeps=substeps, log_every=10) + list(ref_params) + [
        Param("x1_0", tuple(x1_0), "rad", "initial joint angles x1(0)", section, role="scenario", size=n),
        Param("x2_0", tuple(x2_0), "rad/s", "initial joint velocities x2(0)", section, role="scenario", size=n),
        Param("kc", tuple(kc), "rad", "lower bound of the safety set: q > kc", "(2.7)", role="scenario", size=n),
        Param("kd", tuple(kd), "rad", "upper bound of the safety set: q < kd", "(2.7)", role="scenario", size=n),
        *extra,
    ]
    names = tuple(f"yd{i + 1}{s}" for s in ("", "_d", "_dd") for i in range(n))
    return Scenario(
        name=name, t=t, reference=yd, ref_order=2, ref_p=tuple(syms[p.name] for p in ref_params),
        ref_p_names=tuple(p.name for p in ref_params), initial_state=("x1_0", "x2_0"), params=tuple(params),
        x_sym=x, signals=(("e1", x[:n] - ref[:n]), ("q", x[:n])),
        monitors=(
            Monitor("performance_violations", "e1", "ka", "kb", lower_sign=-1.0,
                    doc="control samples with e1 outside the performance set (2.8)"),
            Monitor("safety_violations", "q", "kc", "kd", doc="control samples with q outside the safety set (2.7)"),
        ),
        events=tuple(events), ref_names=names, ref_sym=ref,
    )


class Ch2Model(Model):
    """A chapter-2 model: also refuses performance sets whose working space leaves the safety set."""

    def validate(self, values) -> None:
        super().validate(values)
        n = self.controller.n
        ts = np.linspace(0.0, float(values["duration"][0]), 2001)
        yd = self.reference_over(values, ts)[:, :n]
        lo = yd.min(axis=0) - values["ka"]
        hi = yd.max(axis=0) + values["kb"]
        tol = 1e-9
        if np.any(lo < values["kc"] - tol) or np.any(hi > values["kd"] + tol):
            raise DeclarationError(
                f"{self.name}: the working space (2.9) [{np.round(lo, 4).tolist()}, {np.round(hi, 4).tolist()}] "
                f"is not inside the safety set (2.7) [kc, kd] = [{values['kc'].tolist()}, {values['kd'].tolist()}]; "
                "shrink ka/kb or widen kc/kd")
        q0 = self.initial_state(values)[:n]
        if np.any(q0 <= values["kc"]) or np.any(q0 >= values["kd"]):
            raise DeclarationError(f"{self.name}: initial angles x1_0 = {q0.tolist()} outside the safety set (2.7)")


def joint_ranges(q_lo, q_hi, qd_max, doc: str) -> InputRanges:
    """Physical ranges of a chapter-2 controller's inputs: measurement [q, qd], reference [y_d, y_d', y_d'']
    with angles in [q_lo, q_hi], velocities |qd|, |y_d'| <= qd_max and |y_d''| <= REF_ACC_MAX (per joint)."""
    q_lo, q_hi, qd = (np.asarray(a, float).reshape(-1) for a in (q_lo, q_hi, qd_max))
    qd = np.broadcast_to(qd, q_lo.shape)
    acc = np.full(q_lo.shape, REF_ACC_MAX)
    return InputRanges(meas_min=(*q_lo, *-qd), meas_max=(*q_hi, *qd), ref_min=(*q_lo, *-qd, *-acc),
                       ref_max=(*q_hi, *qd, *acc), doc=doc)


def controller(manip, **gains) -> ClBlfController:
    return ClBlfController(manip, **gains)
