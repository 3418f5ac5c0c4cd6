"""The plant side of a closed loop: what the simulator advances between control samples.

The simulator (``safegen.simulate``) owns time; a plant is one interchangeable side of the loop:

* :class:`~safegen.plants.generated.GeneratedPlant` -- the declaration's own dynamics ``xdot = f(x, u, p)``
  (CasADi), integrated by RK4; what ``safegen run`` uses by default and what the C harness implements;
* a MuJoCo model of the same system (``--plant mujoco``), with model mismatch the controller does not
  know, built by the backend module the declaration names (:func:`mujoco_backend`):
  :class:`~safegen.plants.mujoco_arm.MujocoArmPlant` for a serial arm from its URDF,
  :class:`~safegen.plants.mujoco_planar.MujocoPlanarPlant` for the planar mobile robot among the
  scenario's obstacles (with MuJoCo's own ray-cast lidar and distance monitor),
  :class:`~safegen.plants.mujoco_quadrotor.MujocoQuadrotorPlant` for a quadrotor as a free body.

Every plant offers the same five operations, in the declared state layout::

    plant.reset(x0)                   # initial state
    plant.x                           # the current state
    plant.hold(u)                     # the command for the coming control period (zero-order hold)
    plant.substep(hs)                 # advance by one integration sub-step with the held command
    plant.measure(t, sp, w)           # the scenario's sensor at the current state (None: no sensor)
    plant.set_param(name, value)      # a scenario event changes a plant parameter
"""

import importlib
from types import ModuleType
from typing import Mapping

#: the plants ``safegen run/check --plant`` accepts
KINDS = ("generated", "mujoco")


def mujoco_backend(model) -> ModuleType:
    """The module of ``safegen.plants`` that builds ``model``'s MuJoCo plant (``spec.MujocoPlant.backend``).

    Every backend module offers the same names: ``mismatch_params(decl)`` (its ``mj_*`` parameters),
    ``PRESETS`` (named mismatch presets), ``split_overrides(model, overrides)``, ``resolve(model, values,
    overrides, preset)``, ``describe(model, mj)`` (for summary.json), ``check_dynamics(model, values, mj,
    samples, seed)`` (``safegen check --plant mujoco``) and the loop plant class ``Plant(model, values, mj)``.
    """
    from ..errors import ParameterError

    if model.mujoco is None:
        with_one = ", ".join(mujoco_models()) or "none"
        raise ParameterError(f"{model.name} has no MuJoCo plant (models with one: {with_one})")
    return importlib.import_module(f".{model.mujoco.backend}", __name__)


def mujoco_models() -> list[str]:
    """The catalogue's models that declare a MuJoCo plant."""
    from .. import models as catalogue

    return [n for n in catalogue.names() if catalogue.load(n).mujoco is not None]


def mujoco_presets() -> dict[str, str]:
    """Every backend's named mismatch presets (``--mismatch NAME``) with what each applies."""
    out: dict[str, str] = {}
    for backend in MUJOCO_BACKENDS:
        for name, text in importlib.import_module(f".{backend}", __name__).PRESETS.items():
            out[name] = text if name not in out else f"{out[name]}; {text}"
    return out


#: the modules implementing a kind of MuJoCo plant (``spec.MujocoPlant.backend``)
MUJOCO_BACKENDS = ("mujoco_arm", "mujoco_planar", "mujoco_quadrotor")


def mismatch_values(params, mj: Mapping[str, object]) -> dict:
    """The ``mj_*`` values of ``params`` for summary.json: scalars as numbers, vectors as lists, choices by
    name (every backend's ``describe``)."""
    import numpy as np

    out = {}
    for prm in params:
        v = np.asarray(mj[prm.name]).reshape(-1)
        if prm.choices:
            out[prm.name] = dict((c, n) for n, c in prm.choices)[int(v[0])]
        elif prm.integer:
            out[prm.name] = int(v[0]) if v.size == 1 else [int(x) for x in v]
        else:
            out[prm.name] = float(v[0]) if prm.size == 1 else [float(x) for x in v]
    return out


def make(model, kind: str, overrides: Mapping[str, object], precision: str = "double",
         preset: str | None = None) -> tuple[dict, object, dict]:
    """``(values, plant, info)`` for a run of ``model`` on the plant ``kind``.

    ``overrides`` are ``--set`` values: the model's parameters and, for ``mujoco``, the MuJoCo plant's
    ``mj_*`` mismatch parameters (``preset`` first applies a named mismatch preset of the model's MuJoCo
    backend); ``info`` is the summary's ``plant`` section.
    """
    from ..errors import ParameterError
    from .generated import GeneratedPlant

    if kind not in KINDS:
        raise ParameterError(f"--plant {kind}: expected one of {', '.join(KINDS)}")
    if kind == "generated":
        mj = sorted(k for k in overrides if k.startswith("mj_"))
        if mj or preset:
            raise ParameterError(f"{', '.join(mj) or '--mismatch'}: MuJoCo plant settings need --plant mujoco")
        values = model.resolve(overrides, precision)
        return values, GeneratedPlant(model, values), {"kind": "generated"}
    backend = mujoco_backend(model)
    rest, mine = backend.split_overrides(model, overrides)
    values = model.resolve(rest, precision)
    mj = backend.resolve(model, values, mine, preset)
    plant = backend.Plant(model, values, mj)
    info = {"kind": "mujoco", "source": model.mujoco.source, "preset": preset,
            "mismatch": backend.describe(model, mj)}
    if hasattr(model.mujoco, "urdf"):
        info["urdf"] = str(model.mujoco.urdf)
    return values, plant, info
