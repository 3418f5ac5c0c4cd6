"""Shared fixtures: models are declared once per session (symbolic derivation takes a moment)."""
import numpy as np
import pytest

import safegen.models as catalogue


@pytest.fixture(scope="session")
def model_2dof():
    return catalogue.load("blf_cl_2dof")


@pytest.fixture(scope="session")
def model_2dof_switch():
    return catalogue.load("blf_cl_2dof_switch")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
