"""The planner's programs kept across processes: JAX's persistent compilation cache for the compiled
programs, and the traced and lowered programs themselves (``jax.export``) beside it."""
from __future__ import annotations

import functools
import hashlib
import os
import tempfile
from pathlib import Path


def enable_compilation_cache() -> str:
    """Turn on JAX's persistent compilation cache; returns its folder.

    The folder is ``$TOTGC_CACHE_DIR`` if set, else ``~/.cache/totgc_jax/jax`` (under
    ``$XDG_CACHE_HOME`` when set). A later process planning the same problem shape (number of
    waypoints, intervals per segment, batch size, RMS keys) loads the solver from there instead
    of tracing and compiling it again (tens of seconds on a small CPU). The CLI calls it on start;
    call it once from Python before the first `totgc_jax.plan`.

    Returns:
        The cache folder (str).
    """
    import jax

    folder = os.environ.get("TOTGC_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "totgc_jax", "jax")
    os.makedirs(folder, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return folder


_LOADED = {}  # key -> the jitted call of an exported program, once per process


@functools.lru_cache(maxsize=None)
def _source_digest() -> str:
    """SHA-256 of the package's source files, once per process."""
    h = hashlib.sha256()
    for path in sorted(Path(__file__).parent.rglob("*.py")):
        h.update(path.read_bytes())
    return h.hexdigest()


def _folder():
    """The compilation cache's folder, None while it is off."""
    import jax

    return jax.config.jax_compilation_cache_dir


def exported_call(name: str, fn, static: tuple, *args) -> list:
    """The leaves of ``fn(*args)``, its program traced once per problem shape and kept on disk.

    ``fn`` is a pure function of the array pytrees ``args``; ``static`` whatever else its program
    depends on (options, grid). With the compilation cache on (:func:`enable_compilation_cache`),
    the program is exported (``jax.export``) to the cache folder the first time, keyed by ``name``,
    ``static``, the arguments' structure, shapes and dtypes, the platform, and the versions of JAX
    and of this package's source; a later process loads it instead of tracing ``fn`` again (seconds
    for the solver), and its compiled code from the compilation cache. Without the cache, or with
    traced arguments (``fn`` under a transformation), it calls ``fn``.
    """
    import jax

    if not _folder() or any(isinstance(a, jax.core.Tracer) for a in jax.tree_util.tree_leaves(args)):
        return jax.tree_util.tree_leaves(fn(*args))
    call, leaves = exported_program(name, fn, static, *args)
    return list(call(*leaves))


def exported_program(name: str, fn, static: tuple, *args):
    """(call, leaves): the jitted exported program of :func:`exported_call` (saved or loaded on the
    first use in a process) and the arguments' leaves it takes; ``call.lower(*leaves).compile()``
    compiles it ahead of time, into the compilation cache. Needs the compilation cache on."""
    import jax

    leaves, tree = jax.tree_util.tree_flatten(args)
    leaves = [jax.numpy.asarray(a) for a in leaves]
    key = hashlib.sha256(repr((name, static, str(tree), [(a.shape, str(a.dtype)) for a in leaves],
                               jax.default_backend(), jax.__version__, _source_digest())).encode()).hexdigest()
    call = _LOADED.get(key)
    if call is None:
        path = Path(_folder()) / "exported" / f"{name}-{key[:40]}.bin"
        if path.exists():
            exported = jax.export.deserialize(bytearray(path.read_bytes()))
        else:
            flat = jax.jit(lambda *xs: jax.tree_util.tree_leaves(fn(*jax.tree_util.tree_unflatten(tree, xs))))
            exported = jax.export.export(flat)(*[jax.ShapeDtypeStruct(a.shape, a.dtype) for a in leaves])
            data = exported.serialize()
            path.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.NamedTemporaryFile(dir=path.parent, delete=False) as f:  # whole file or none
                f.write(data)
            os.chmod(f.name, 0o644)
            os.replace(f.name, path)
        call = _LOADED[key] = jax.jit(exported.call)
    return call, leaves
