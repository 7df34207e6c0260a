"""JAX's persistent compilation cache for the planner's compiled programs."""
from __future__ import annotations

import os


def enable_compilation_cache() -> str:
    """Turn on JAX's persistent compilation cache; returns its folder.

    The folder is ``$TOTGC_CACHE_DIR`` if set, else ``~/.cache/totgc_jax/jax`` (under
    ``$XDG_CACHE_HOME`` when set). A later process planning the same problem shape (number of
    waypoints, intervals per segment, batch size, RMS keys) loads the compiled solver from there
    instead of compiling it again (tens of seconds to minutes on a small CPU). The CLI calls it
    on start; call it once from Python before the first `totgc_jax.plan`.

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
