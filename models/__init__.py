"""The model catalogue, and the user's models: every entry is a factory returning a
:class:`safegen.spec.Model`.

The catalogue (``CATALOGUE``) reproduces the dissertation.  User models are found, in this order, in

* the files and folders given by ``safegen --models PATH`` (:func:`add_path`) and by the environment
  variable ``SAFEGEN_MODELS`` (paths separated by ``os.pathsep``): a Python file that defines
  ``MODELS = {"name": factory, ...}``, or a folder of such files (``safegen new`` writes one);
* the entry-point group ``safegen.models`` of installed packages: each entry point names such a dict,
  a module holding one, or a function returning one.

A user model cannot take a catalogue model's name; its generated code goes to the folder of
``safegen --generated DIR`` / ``SAFEGEN_GENERATED`` (default ``./generated``), never into the package.
"""
from __future__ import annotations

import hashlib
import importlib.util
import os
from importlib import import_module
from pathlib import Path

#: model name -> "module:factory" (imported lazily: building a model may take seconds)
CATALOGUE = {
    "blf_cl_2dof": "blf_cl_2dof:blf_cl_2dof",
    "blf_cl_2dof_switch": "blf_cl_2dof:blf_cl_2dof_switch",
    "blf_cl_3dof": "blf_cl_3dof:blf_cl_3dof",
    "blf_cl_ur5": "blf_cl_robots:blf_cl_ur5",
    "blf_cl_panda": "blf_cl_robots:blf_cl_panda",
    "issblf_tool_2dof": "issblf_tool_2dof:issblf_tool_2dof",
    "issblf_3dof": "issblf_3dof:issblf_3dof",
    "issblf_3dof_posture": "issblf_3dof:issblf_3dof_posture",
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


#: environment variable with user model files or folders (os.pathsep-separated)
MODELS_ENV = "SAFEGEN_MODELS"
#: entry-point group of packages that ship models
ENTRY_POINT_GROUP = "safegen.models"

_paths: list[Path] = []
_user: dict[str, tuple[object, str]] | None = None      # name -> (factory, where it was declared)
_cache: dict = {}


def add_path(path) -> None:
    """Look for user models in ``path`` too (a ``.py`` file with ``MODELS``, or a folder of them)."""
    global _user
    p = Path(path).expanduser()
    if not p.exists():
        from safegen.errors import SafegenError

        raise SafegenError(f"--models {path}: no such file or folder")
    _paths.append(p.resolve())
    _user = None


def _model_files() -> list[Path]:
    env = [Path(x).expanduser() for x in os.environ.get(MODELS_ENV, "").split(os.pathsep) if x.strip()]
    files = []
    for p in [*_paths, *env]:
        if p.is_dir():
            files += sorted(f for f in p.glob("*.py") if not f.name.startswith("_"))
        elif p.suffix == ".py" and p.exists():
            files.append(p)
        elif not p.exists():
            from safegen.errors import SafegenError

            raise SafegenError(f"{MODELS_ENV} names {p}, which does not exist")
    return list(dict.fromkeys(f.resolve() for f in files))


def _load_file(path: Path) -> dict:
    from safegen.errors import SafegenError

    name = "safegen_user_models_" + hashlib.sha1(str(path).encode()).hexdigest()[:12]
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except SafegenError:
        raise
    except Exception as exc:
        raise SafegenError(f"model file {path} failed to load: {type(exc).__name__}: {exc}") from exc
    table = getattr(module, "MODELS", None)
    if not isinstance(table, dict):
        raise SafegenError(f"model file {path} defines no MODELS = {{\"name\": factory, ...}}")
    return table


def _entry_point_tables() -> list[tuple[dict, str]]:
    from importlib.metadata import entry_points

    from safegen.errors import SafegenError

    out = []
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            obj = ep.load()
        except Exception as exc:
            raise SafegenError(f"entry point {ep.name} = {ep.value} ({ENTRY_POINT_GROUP}) failed to load: "
                               f"{type(exc).__name__}: {exc}") from exc
        if hasattr(obj, "MODELS"):          # a module (or object) holding the dict
            obj = obj.MODELS
        elif callable(obj):                 # a function returning it
            obj = obj()
        if not isinstance(obj, dict):
            raise SafegenError(f"entry point {ep.name} = {ep.value} ({ENTRY_POINT_GROUP}) gives no dict of models")
        out.append((obj, f"entry point {ep.value}"))
    return out


def user_models() -> dict[str, tuple[object, str]]:
    """name -> (factory, where it is declared) of every user model (files, then entry points)."""
    global _user
    if _user is None:
        from safegen.errors import SafegenError

        found: dict[str, tuple[object, str]] = {}
        tables = [(_load_file(f), str(f)) for f in _model_files()] + _entry_point_tables()
        for table, where in tables:
            for name, factory in table.items():
                if name in CATALOGUE:
                    raise SafegenError(f"{where}: model {name!r} has the name of a catalogue model; rename it")
                if name in found and found[name][1] != where:
                    raise SafegenError(f"model {name!r} is declared twice: in {found[name][1]} and in {where}")
                if not callable(factory):
                    raise SafegenError(f"{where}: MODELS[{name!r}] is not a factory (a function returning a Model)")
                found[name] = (factory, where)
        _user = found
    return _user


def is_user_model(name: str) -> bool:
    """Whether ``name`` is a user model (its generated code lives outside the package)."""
    return name not in CATALOGUE and name in user_models()


def names() -> list[str]:
    """The catalogue, then the user models."""
    return list(CATALOGUE) + [n for n in user_models() if n not in CATALOGUE]


def load(name: str):
    """The declared Model ``name`` (cached per process)."""
    from safegen.errors import SafegenError

    if name not in CATALOGUE and name not in user_models():
        import difflib

        close = difflib.get_close_matches(name, names(), n=1)
        hint = f" Did you mean {close[0]}?" if close else ""
        raise SafegenError(f"unknown model {name!r}.{hint} `safegen list` shows the catalogue and your models "
                           f"(--models PATH or {MODELS_ENV}).")
    if name not in _cache:
        if name in CATALOGUE:
            mod, fn = CATALOGUE[name].split(":")
            _cache[name] = getattr(import_module(f"{__name__}.{mod}"), fn)()
        else:
            factory, where = user_models()[name]
            try:
                model = factory()
            except SafegenError:
                raise
            except Exception as exc:
                raise SafegenError(f"model {name!r} ({where}) failed to build: {type(exc).__name__}: {exc}") from exc
            if getattr(model, "name", None) != name:
                raise SafegenError(f"{where}: MODELS[{name!r}] returned a model named "
                                   f"{getattr(model, 'name', None)!r}; the key and Model.name must agree")
            _cache[name] = model
    return _cache[name]
