"""Input plausibility and actuator limits: the guards every generated step applies.

A controller on hardware receives measurements from sensors that fail (a flipped bit, a cable
glitch, an encoder overflow) and references from software that has bugs.  A learning controller is
especially exposed: one absurd sample enters its estimate (theta_hat, critic weights, history stack)
and poisons every later step.  Two declarations of a model guard against this:

* :class:`safegen.spec.InputRanges` -- the *physically possible* range of every measurement and
  reference entry (joint positions within the joint limits plus a margin, velocities within what the
  plant can reach, lidar ranges within the sensor's range).  It is not the safe set: a controller
  must keep acting when the plant is outside its safe set.  A step with an entry outside its range
  returns ``implausible_input``, holds the command and leaves the state unchanged (like a non-finite
  input), so no learned quantity is ever updated from it.
* :class:`safegen.spec.CommandLimits` -- actuator limits.  The step saturates the command, stores the
  saturated (applied) value wherever the method remembers its command, and returns the advisory
  status ``command_limited``; the run metrics count those steps.

Both become controller parameters (``meas_min``/``meas_max``/``ref_min``/``ref_max`` and
``cmd_min``/``cmd_max``), listed by ``safegen show`` and settable by ``--set``; their C twins are the
``sg_inputs_plausible`` and ``sg_limit_command`` functions of ``templates/common.j2``.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from .params import Param


def range_params(ranges, nmeas: int, nref: int) -> tuple[Param, ...]:
    """The controller parameters of an :class:`InputRanges` declaration."""
    doc = f" ({ranges.doc})" if ranges.doc else ""
    return (
        Param("meas_min", tuple(ranges.meas_min), "as meas", "lowest physically possible measurement" + doc,
              "plausibility", size=nmeas),
        Param("meas_max", tuple(ranges.meas_max), "as meas", "highest physically possible measurement",
              "plausibility", size=nmeas, require=(("meas_min < meas_max", "an empty measurement range"),)),
        Param("ref_min", tuple(ranges.ref_min), "as ref", "lowest plausible reference entry",
              "plausibility", size=nref),
        Param("ref_max", tuple(ranges.ref_max), "as ref", "highest plausible reference entry",
              "plausibility", size=nref, require=(("ref_min < ref_max", "an empty reference range"),)),
    )


def limit_params(limits, nu: int) -> tuple[Param, ...]:
    """The controller parameters of a :class:`CommandLimits` declaration."""
    doc = f" ({limits.doc})" if limits.doc else ""
    return (
        Param("cmd_min", tuple(limits.cmd_min), limits.unit, "lower actuator limit" + doc, "actuator limits",
              size=nu),
        Param("cmd_max", tuple(limits.cmd_max), limits.unit, "upper actuator limit", "actuator limits", size=nu,
              require=(("cmd_min < cmd_max", "an empty actuator range"),)),
    )


def inputs_plausible(values: Mapping[str, np.ndarray], meas: np.ndarray, ref: np.ndarray) -> bool:
    """Python twin of ``sg_inputs_plausible``: every entry inside its declared physical range
    (always true for a model that declares no ranges).  Call after the finiteness check."""
    if "meas_min" not in values:
        return True
    return bool(np.all(meas >= values["meas_min"]) and np.all(meas <= values["meas_max"])
                and np.all(ref >= values["ref_min"]) and np.all(ref <= values["ref_max"]))


def limit_command(values: Mapping[str, np.ndarray], u: np.ndarray) -> tuple[np.ndarray, bool]:
    """Python twin of ``sg_limit_command``: ``(saturated u, whether an entry was clipped)``."""
    if "cmd_min" not in values:
        return u, False
    lo, hi = np.asarray(values["cmd_min"], float), np.asarray(values["cmd_max"], float)
    out = np.where(u > hi, hi, np.where(u < lo, lo, u))
    return out, bool(np.any(out != u))


def project_box(x: np.ndarray, lo, hi) -> tuple[np.ndarray, bool]:
    """Componentwise clipping of a learned quantity into [lo, hi]: ``(x projected, whether an entry moved)``.

    For a diagonal adaptation gain Gamma this is the projection in the Gamma^-1 metric, so with the true
    value inside the box it never increases the estimation-error term of a Lyapunov function
    ``1/2 x~' Gamma^-1 x~``.  A NaN stays NaN, so the step's finiteness check still refuses the update."""
    x = np.asarray(x, float)
    out = np.where(x > hi, hi, np.where(x < lo, lo, x))
    return out, bool(np.any(out != x))
