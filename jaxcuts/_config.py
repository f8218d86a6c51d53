"""Process-wide settings: the user cache directory and JAX's persistent compilation cache."""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir() -> Path:
    """``$JAXCUTS_CACHE`` or ``~/.cache/jaxcuts`` (generated meshes, fetched assets, compiled code)."""
    env = os.environ.get("JAXCUTS_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "jaxcuts"


_enabled = False


def enable_compilation_cache() -> Path | None:
    """Turn on JAX's persistent compilation cache under `cache_dir()/jax` so that repeated runs of the
    CLI or the tests do not recompile. Safe to call more than once; returns the directory."""
    global _enabled
    import jax

    path = cache_dir() / "jax"
    if _enabled:
        return path
    try:
        path.mkdir(parents=True, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", str(path))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    except (OSError, AttributeError):  # read-only home or an old JAX: run without the cache
        return None
    _enabled = True
    return path


def njit(fn):
    """``numba.njit(cache=True, nogil=True)`` with the compiled code cached under
    `cache_dir()/numba` (unless ``$NUMBA_CACHE_DIR`` says otherwise), next to JAX's: the host-side
    loops of the search (`jaxcuts._frontier`, the meets of `jaxcuts._spatial`) compile once per
    machine, in a second or two each, and release the GIL for the search's threads."""
    import numba

    if not os.environ.get("NUMBA_CACHE_DIR"):
        numba.config.CACHE_DIR = str(cache_dir() / "numba")
    return numba.njit(cache=True, nogil=True)(fn)
