"""Scenarios ``blf_cl_2dof`` (Sec. 2.5.1) and ``blf_cl_2dof_switch`` (Sec. 2.5.2).

Chapter-2 controller (TF-CL + asymmetric BLF) on the 2-DoF arm, y_d = [sin 0.5t, 2 cos 0.5t],
safety set q1 in (-1.17, 1.2), q2 in (-2.17, 2.2), performance set e1 in (-0.17, 0.2) per joint,
x1(0) = [0, 2], x2(0) = [0.5, 0], 1 kHz.  All numbers as printed in Sec. 2.5.1 / 2.5.2.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from safegen.methods.cl_blf import ClBlfController
from safegen.params import Param
from safegen.spec import Event, Model, Monitor, Scenario, standard_scenario_params

from . import arm2dof

THETA_AFTER = (4.0, 0.2, 0.3, 5.6, 0.8)


def _scenario(name: str, manip, duration: float, switch: bool) -> Scenario:
    n = manip.n
    t = ca.SX.sym("t")
    yd = ca.vertcat(ca.sin(0.5 * t), 2 * ca.cos(0.5 * t))
    x = ca.SX.sym("x", 2 * n)
    ref = ca.SX.sym("ref", 3 * n)
    params = standard_scenario_params(duration, 1e-3, substeps=2, log_every=10) + [
        Param("x1_0", (0.0, 2.0), "rad", "initial joint angles x1(0)", "Sec. 2.5.1", role="scenario", size=n),
        Param("x2_0", (0.5, 0.0), "rad/s", "initial joint velocities x2(0)", "Sec. 2.5.1", role="scenario", size=n),
        Param("kc", (-1.17, -2.17), "rad", "lower bound of the safety set: q > kc", "(2.7)", role="scenario", size=n),
        Param("kd", (1.2, 2.2), "rad", "upper bound of the safety set: q < kd", "(2.7)", role="scenario", size=n),
    ]
    if switch:
        params += [
            Param("switch_time", 50.0, "s", "time at which the true parameters jump to theta_true_after",
                  "Sec. 2.5.2", role="scenario", low=0.0),
            Param("theta_true_after", THETA_AFTER, "mixed", "true parameters after switch_time",
                  "Sec. 2.5.2", role="scenario", size=manip.m),
        ]
    return Scenario(
        name=name, t=t, reference=yd, ref_order=2, ref_p=(), ref_p_names=(),
        initial_state=("x1_0", "x2_0"), params=tuple(params), x_sym=x,
        signals=(("e1", x[:n] - ref[:n]), ("q", x[:n])),
        monitors=(
            Monitor("performance_violations", "e1", "ka", "kb", lower_sign=-1.0,
                    doc="control samples with e1 outside the performance set (2.8)"),
            Monitor("safety_violations", "q", "kc", "kd",
                    doc="control samples with q outside the safety set (2.7)"),
        ),
        events=(Event("switch_time", "theta_true", "theta_true_after"),) if switch else (),
        ref_names=("yd1", "yd2", "yd1_d", "yd2_d", "yd1_dd", "yd2_dd"), ref_sym=ref,
    ), ref


def _controller(manip) -> ClBlfController:
    return ClBlfController(manip, Gamma=1.0, kt=200.0, kh=0.001, P=7, eps=0.1, k=0.001,
                           k1=(40.0, 30.0), k2=(30.0, 40.0), ka=(0.17, 0.17), kb=(0.2, 0.2),
                           theta_hat0=(0.0, 9.0, 6.0, 0.0, 0.0))


def _check_sets(model: Model, values) -> None:
    """Refuse safety sets that the performance set cannot keep (P-bar within S-bar, Sec. 2.1)."""
    from safegen.errors import DeclarationError
    from safegen.methods.cl_blf import model_reference

    n = model.controller.n
    ts = np.linspace(0.0, float(values["duration"][0]), 2001)
    yd = np.array([model_reference(model, values, t)[:n] for t in ts])
    lo = yd.min(axis=0) - values["ka"]
    hi = yd.max(axis=0) + values["kb"]
    tol = 1e-9
    if np.any(lo < values["kc"] - tol) or np.any(hi > values["kd"] + tol):
        raise DeclarationError(
            f"{model.name}: the working space (2.9) [{np.round(lo, 4).tolist()}, {np.round(hi, 4).tolist()}] "
            f"is not inside the safety set (2.7) [kc, kd] = [{values['kc'].tolist()}, {values['kd'].tolist()}]; "
            "shrink ka/kb or widen kc/kd")
    q0 = model.initial_state(values)[:n]
    if np.any(q0 <= values["kc"]) or np.any(q0 >= values["kd"]):
        raise DeclarationError(f"{model.name}: initial angles x1_0 = {q0.tolist()} outside the safety set (2.7)")


class _Ch2Model(Model):
    def validate(self, values) -> None:
        super().validate(values)
        _check_sets(self, values)


def _model(name: str, title: str, section: str, duration: float, switch: bool) -> Model:
    manip = arm2dof.manipulator()
    scen, _ = _scenario(name, manip, duration, switch)
    return _Ch2Model(name=name, title=title, section=section, plant=arm2dof.plant(manip),
                     controller=_controller(manip), scenario=scen)


def blf_cl_2dof() -> Model:
    return _model("blf_cl_2dof", "TF-CL + asymmetric BLF on the 2-DoF arm, static parameters",
                  "Sec. 2.5.1", 100.0, switch=False)


def blf_cl_2dof_switch() -> Model:
    return _model("blf_cl_2dof_switch", "TF-CL + asymmetric BLF on the 2-DoF arm, parameters jump at t = 50 s",
                  "Sec. 2.5.2", 150.0, switch=True)
