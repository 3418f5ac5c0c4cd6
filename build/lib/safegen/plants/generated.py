"""The declaration's own plant ``xdot = f(x, u, p)`` (CasADi), integrated by classical RK4.

This is the plant of ``safegen run --backend python`` and the same integration as the C harness
(``harness/sg_harness.c``): the command is held over the control period h, which is split into
``substeps`` RK4 steps of h / substeps.
"""
from __future__ import annotations

from typing import Callable, Mapping

import numpy as np


def rk4_step(f: Callable, x: np.ndarray, u: np.ndarray, p: np.ndarray, h: float) -> np.ndarray:
    """Classical 4th-order Runge-Kutta step of xdot = f(x, u, p) with u held."""
    k1 = f(x, u, p)
    k2 = f(x + 0.5 * h * k1, u, p)
    k3 = f(x + 0.5 * h * k2, u, p)
    k4 = f(x + h * k3, u, p)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


class GeneratedPlant:
    """Numeric plant of the declaration with mutable parameters (events change them during a run).

    The sensor (if the model declares one) is evaluated at the current state with the command held
    over the last period, ``y = y(t, x, u_held, p, sp, w)`` (``spec.Sensor``).
    """

    kind = "generated"

    def __init__(self, model, values: Mapping[str, np.ndarray]):
        self.model = model
        self.fn = model.plant.deriv_function("plant_deriv")
        self.pvals = {p.name: np.asarray(values[p.name], float).copy() for p in model.plant.params}
        self._p = self._pack()
        self.u = np.zeros(model.plant.nu)
        self.x = np.zeros(model.plant.nx)
        self._sensor = model.sensor.function("sensor", model.plant) if model.sensor is not None else None

    def _pack(self) -> np.ndarray:
        prm = self.model.plant.params
        return np.concatenate([self.pvals[p.name] for p in prm]) if prm else np.zeros(0)

    def p(self) -> np.ndarray:
        """The plant-parameter vector p (declaration order) with the events applied so far."""
        return self._p

    def deriv(self, x, u, p):
        return np.asarray(self.fn(x, u, p), float).reshape(-1)

    def reset(self, x0: np.ndarray) -> None:
        self.x = np.array(x0, float)
        self.u = np.zeros(self.model.plant.nu)

    def set_param(self, name: str, value) -> None:
        self.pvals[name] = np.asarray(value, float).copy()
        self._p = self._pack()

    def hold(self, u: np.ndarray) -> None:
        self.u = np.array(u, float)

    def substep(self, hs: float) -> None:
        self.x = rk4_step(self.deriv, self.x, self.u, self._p, hs)

    def measure(self, t: float, sp: np.ndarray, w: np.ndarray) -> np.ndarray | None:
        if self._sensor is None:
            return None
        return np.asarray(self._sensor(t, self.x, self.u, self._p, sp, w), float).reshape(-1)
