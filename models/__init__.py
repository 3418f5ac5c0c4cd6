"""The model catalogue: every entry is a factory returning a :class:`safegen.spec.Model`.

Add a model by writing a module here and listing its factory in ``CATALOGUE``.
"""
from __future__ import annotations

from importlib import import_module

#: model name -> "module:factory" (imported lazily: building a model may take seconds)
CATALOGUE = {
    "blf_cl_2dof": "blf_cl_2dof:blf_cl_2dof",
    "blf_cl_2dof_switch": "blf_cl_2dof:blf_cl_2dof_switch",
    "blf_cl_3dof": "blf_cl_3dof:blf_cl_3dof",
    "blf_cl_ur5": "blf_cl_robots:blf_cl_ur5",
    "blf_cl_panda": "blf_cl_robots:blf_cl_panda",
    "issblf_tool_2dof": "issblf_tool_2dof:issblf_tool_2dof",
    "issblf_3dof": "issblf_3dof:issblf_3dof",
    "issblf_quadrotor": "issblf_quadrotor:issblf_quadrotor",
    "cbf_reach_avoid": "ch4:cbf_reach_avoid",
    "ilcbf_outdoor": "ch4_ilcbf:ilcbf_outdoor",
    "ilcbf_maze": "ch4_ilcbf:ilcbf_maze",
    "rsrl_orp": "rsrl_orp:rsrl_orp",
    "rsrl_orp_alg4": "rsrl_orp:rsrl_orp_alg4",
    "rsrl_crsp_2dof": "rsrl_crsp_2dof:rsrl_crsp_2dof",
    "rsrl_pp_otcp_2dof": "rsrl_pp_otcp_2dof:rsrl_pp_otcp_2dof",
    "rsrl_otcp_2dof_quadratic": "rsrl_pp_otcp_2dof:rsrl_otcp_2dof_quadratic",
    "iadp_pendulum": "iadp_pendulum:iadp_pendulum",
    "zsadp_pendulum": "iadp_pendulum:zsadp_pendulum",
    "tadp_pendulum": "iadp_pendulum:tadp_pendulum",
    "iadp_track_3dof": "iadp_track_3dof:iadp_track_3dof",
    "iadp_circles_3dof": "iadp_circles_3dof:iadp_circles_3dof",
    "iadp_track_quadrotor": "iadp_track_quadrotor:iadp_track_quadrotor",
}


def names() -> list[str]:
    return list(CATALOGUE)


_cache: dict = {}


def load(name: str):
    """The declared Model ``name`` (cached per process)."""
    from safegen.errors import SafegenError

    if name not in CATALOGUE:
        import difflib

        close = difflib.get_close_matches(name, names(), n=1)
        hint = f" Did you mean {close[0]}?" if close else ""
        raise SafegenError(f"unknown model {name!r}.{hint} `safegen list` shows the catalogue.")
    if name not in _cache:
        mod, fn = CATALOGUE[name].split(":")
        _cache[name] = getattr(import_module(f"{__name__}.{mod}"), fn)()
    return _cache[name]
