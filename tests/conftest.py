"""Shared fixtures: the UR5, a check that no test leaves float64 switched on globally, the
compiled programs of each test module released after it, one persistent compilation cache for the
whole session, and XLA's backend optimisation off."""
import gc
import os
import tempfile

import jax
import pytest

import totgc_jax as tg


#: most of the suite's time is compilation, of small problems: XLA's backend optimisation level 0
#: (LLVM's optimisations off) made the whole suite 1.25x faster on a 2-core CPU (515 s against 410 s),
#: though a solve at 10 waypoints runs 3.5x slower. Tests check values, not speed; benchmarks/ times the
#: library as users run it (default level).
TEST_XLA_FLAGS = "--xla_backend_optimization_level=0"


def pytest_configure(config):
    """One fresh persistent compilation cache for the session, shared with the command-line, notebook
    and Ray subprocesses (they inherit TOTGC_CACHE_DIR): a program compiled once, in any of them, or
    before a module's programs were released, is loaded instead of compiled again. XLA_FLAGS gets
    TEST_XLA_FLAGS (read when JAX starts its backend, after this; subprocesses inherit it)."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_backend_optimization_level" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {TEST_XLA_FLAGS}".strip()
    if "TOTGC_CACHE_DIR" not in os.environ:
        os.environ["TOTGC_CACHE_DIR"] = tempfile.mkdtemp(prefix="totgc-test-cache-")
    tg.enable_compilation_cache()


@pytest.fixture(scope="module")
def robot():
    return tg.load_robot("ur5")


@pytest.fixture(autouse=True)
def x64_stays_off():
    """Float64 is set per call (jax.enable_x64), never left on by a test."""
    yield
    assert not jax.config.jax_enable_x64


@pytest.fixture(autouse=True, scope="module")
def release_compiled_programs():
    """Every compiled XLA program keeps ~20 memory mappings of its code; the whole suite in one process
    compiles enough of them to reach Linux's limit (vm.max_map_count, 65,530), where the next compile or
    cache write crashes the process. Each module's programs are dropped when it ends."""
    yield
    jax.clear_caches()
    gc.collect()
