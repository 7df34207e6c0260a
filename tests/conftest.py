"""Shared fixtures: the UR5; no test leaves float64 switched on globally, and the persistent
compilation cache that the command line turns on stays in a temporary folder and within its test."""
import os
import tempfile

import jax
import pytest
from jax._src import compilation_cache

import totgc_jax as tg

os.environ.setdefault("TOTGC_CACHE_DIR", tempfile.mkdtemp(prefix="totgc_test_cache_"))


@pytest.fixture(scope="module")
def robot():
    return tg.load_robot("ur5")


@pytest.fixture(autouse=True)
def x64_stays_off():
    """Float64 is set per call (jax.enable_x64), never left on by a test."""
    yield
    assert not jax.config.jax_enable_x64


@pytest.fixture(autouse=True)
def no_persistent_cache_after():
    """A test that ran the command line in-process (which turns the persistent cache on) leaves it off."""
    yield
    if jax.config.jax_compilation_cache_dir is not None:
        jax.config.update("jax_compilation_cache_dir", None)
        compilation_cache.reset_cache()
