"""Shared fixtures: the UR5, and a check that no test leaves float64 switched on globally."""
import jax
import pytest

import totgc_jax as tg


@pytest.fixture(scope="module")
def robot():
    return tg.load_robot("ur5")


@pytest.fixture(autouse=True)
def x64_stays_off():
    """Float64 is set per call (jax.enable_x64), never left on by a test."""
    yield
    assert not jax.config.jax_enable_x64
