"""The traced programs kept on disk (totgc_jax/cache.py): loaded, not traced again, for the same key only."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from totgc_jax import cache


def f(x, p):
    return {"double": 2.0 * x, "sin": jnp.sin(x) * p["scale"]}


def traced(*args):
    raise AssertionError("traced again")


def test_exported_program_is_loaded_instead_of_traced(tmp_path, monkeypatch):
    monkeypatch.setattr(cache, "_LOADED", {})
    monkeypatch.setattr(cache, "_folder", lambda: str(tmp_path))
    x, p = jnp.arange(3.0), {"scale": jnp.asarray(0.5)}
    first = cache.exported_call("f", f, ("key",), x, p)
    assert len(list((tmp_path / "exported").glob("f-*.bin"))) == 1
    np.testing.assert_allclose(first[0], 2.0 * np.arange(3.0))  # leaves in the pytree's order: double, sin
    cache._LOADED.clear()  # a new process: only the file is left
    again = cache.exported_call("f", traced, ("key",), x, p)
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(AssertionError, match="traced again"):  # another static key, shape or dtype: traced
        cache.exported_call("f", traced, ("other key",), x, p)
    with pytest.raises(AssertionError, match="traced again"):
        cache.exported_call("f", traced, ("key",), jnp.arange(4.0), p)
    # under a transformation the function itself is called (its arguments are tracers)
    g = jax.grad(lambda s: cache.exported_call("f", f, ("key",), x, {"scale": s})[1].sum())(0.5)
    np.testing.assert_allclose(g, np.sin(np.arange(3.0)).sum(), rtol=1e-6)


def test_without_the_compilation_cache_the_function_is_called(tmp_path, monkeypatch):
    monkeypatch.setattr(cache, "_LOADED", {})
    x, p = jnp.arange(3.0), {"scale": jnp.asarray(1.0)}
    monkeypatch.setattr(cache, "_folder", lambda: str(tmp_path))
    cache.exported_call("f", f, ("key",), x, p)
    monkeypatch.setattr(cache, "_folder", lambda: None)
    with pytest.raises(AssertionError, match="traced again"):
        cache.exported_call("f", traced, ("key",), x, p)
