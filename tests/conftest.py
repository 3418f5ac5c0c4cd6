"""Shared fixtures: models are declared once per session (symbolic derivation takes a moment).

``require_tool(name)``: tests that need an OS tool (cppcheck, clang, ...) call it first.  It returns the
tool's path; when the tool is missing the test is skipped, except under ``CI=true``, where it fails (CI
installs every tool with ``.ci/install-os-packages``, so a missing one there is a broken setup, not a
reason to pass quietly).
"""
import json
import os
import shutil

import numpy as np
import pytest

import safegen.models as catalogue


#: one model of each method family: a family's C comes from the same templates and runtime, so checks that
#: cost seconds per model (cross compiles, sanitizer fuzzing, MISRA) run these by default and every model
#: with ``-m slow``
FAMILIES = ("blf_cl_2dof", "issblf_3dof", "issblf_quadrotor", "cbf_reach_avoid", "ilcbf_maze", "rsrl_orp",
            "iadp_pendulum", "iadp_track_3dof", "iadp_track_quadrotor")


def family_params(names, slow=()):
    """``names`` as pytest params, those outside :data:`FAMILIES` (and any in ``slow``) marked slow."""
    return [pytest.param(n, marks=[pytest.mark.slow] if n not in FAMILIES or n in slow else [], id=n)
            for n in names]


def require_tool(name: str) -> str:
    """Absolute path of the executable ``name``; skip the test if it is missing (fail if CI=true)."""
    path = shutil.which(name)
    if path is None:
        msg = f"{name} is not installed (`bash .ci/install-os-packages` installs the tools the tests need)"
        if os.environ.get("CI", "").strip().lower() == "true":
            pytest.fail(f"CI=true and {msg}", pytrace=False)
        pytest.skip(msg)
    return path


def run_sweep(model: str, sweep: str, out, *extra: str) -> tuple[list[dict], dict]:
    """A sweep file shipped with ``model`` through ``safegen sweep`` (two local workers): its records (one per
    run, parameters under "params", flattened metrics under "metrics") and its summary."""
    from safegen.cli import main

    assert main(["sweep", model, "--file", sweep, "--workers", "2", "--out", str(out), *extra]) == 0
    records = [json.loads(p.read_text()) for p in sorted((out / "records").glob("*.json"))]
    return records, json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="session")
def model_2dof():
    return catalogue.load("blf_cl_2dof")


@pytest.fixture(scope="session")
def model_2dof_switch():
    return catalogue.load("blf_cl_2dof_switch")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
