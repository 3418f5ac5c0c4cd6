"""The plant side of a closed loop: what the simulator advances between control samples.

The simulator (``safegen.simulate``) owns time; a plant is one interchangeable side of the loop:

* :class:`~safegen.plants.generated.GeneratedPlant` -- the declaration's own dynamics ``xdot = f(x, u, p)``
  (CasADi), integrated by RK4; what ``safegen run`` uses by default and what the C harness implements;
* :class:`~safegen.plants.mujoco_arm.MujocoArmPlant` -- a MuJoCo model of the same robot built from its
  URDF (``--plant mujoco``), with model mismatch the controller does not know.

Every plant offers the same five operations, in the declared state layout::

    plant.reset(x0)                   # initial state
    plant.x                           # the current state
    plant.hold(u)                     # the command for the coming control period (zero-order hold)
    plant.substep(hs)                 # advance by one integration sub-step with the held command
    plant.measure(t, sp, w)           # the scenario's sensor at the current state (None: no sensor)
    plant.set_param(name, value)      # a scenario event changes a plant parameter
"""

from typing import Mapping

#: the plants ``safegen run/check --plant`` accepts
KINDS = ("generated", "mujoco")


def make(model, kind: str, overrides: Mapping[str, object], precision: str = "double",
         preset: str | None = None) -> tuple[dict, object, dict]:
    """``(values, plant, info)`` for a run of ``model`` on the plant ``kind``.

    ``overrides`` are ``--set`` values: the model's parameters and, for ``mujoco``, the MuJoCo plant's
    ``mj_*`` mismatch parameters (``preset`` first applies a named mismatch preset:
    :data:`safegen.plants.mujoco_arm.PRESETS`); ``info`` is the summary's ``plant`` section.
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
    from . import mujoco_arm

    rest, mine = mujoco_arm.split_overrides(model, overrides)
    values = model.resolve(rest, precision)
    mj = mujoco_arm.resolve(model, values, mine, preset)
    plant = mujoco_arm.MujocoArmPlant(model, values, mj)
    info = {"kind": "mujoco", "urdf": str(model.mujoco.urdf), "preset": preset,
            "mismatch": mujoco_arm.describe(model, mj)}
    return values, plant, info
