"""Process-wide settings: the user cache directory and JAX's persistent compilation cache."""

from __future__ import annotations

import contextlib
import functools
import os
from pathlib import Path


def cache_dir() -> Path:
    """``$JAXCUTS_CACHE`` or ``~/.cache/jaxcuts`` (generated meshes, fetched assets, compiled code)."""
    env = os.environ.get("JAXCUTS_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "jaxcuts"


_enabled = False
_checked = False

#: Values of ``$JAXCUTS_COMPILE_CACHE`` that turn the automatic compilation cache off.
_OFF = ("0", "false", "no", "off")


def enable_compilation_cache() -> Path | None:
    """Turn on JAX's persistent compilation cache under `cache_dir()/jax` so that repeated runs do
    not recompile. Unconditional (the tests and benchmarks call it); `maybe_enable_compilation_cache`
    is the polite version that `jaxcuts.render` calls. Safe to call more than once; returns the
    directory, or None where it cannot be created."""
    global _enabled
    import jax

    path = cache_dir() / "jax"
    if _enabled:
        return path
    try:
        path.mkdir(parents=True, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", str(path))
        # every kernel, small ones too: with a 0.2 s floor a second process still compiled ~1 s of them
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    except (OSError, AttributeError):  # read-only home or an old JAX: run without the cache
        return None
    _enabled = True
    return path


def compilation_cache_enabled() -> bool:
    """Whether jaxcuts turned JAX's persistent compilation cache on in this process (its kernels'
    executables are then kept too: `jaxcuts._aot`)."""
    return _enabled


def compilation_cache_policy() -> tuple[bool, str]:
    """Whether `maybe_enable_compilation_cache` would turn the cache on, and why: ``(on, reason)``.

    Off when ``$JAXCUTS_COMPILE_CACHE`` is ``0`` (or ``false``/``no``/``off``), when the user already
    chose a JAX cache directory (``jax.config.jax_compilation_cache_dir`` or
    ``$JAX_COMPILATION_CACHE_DIR``: theirs is used, untouched), or when JAX's cache is disabled
    (``jax_enable_compilation_cache=False``)."""
    if _enabled:
        return True, f"on: {cache_dir() / 'jax'}"
    if os.environ.get("JAXCUTS_COMPILE_CACHE", "").strip().lower() in _OFF:
        return False, "off: JAXCUTS_COMPILE_CACHE=0"
    import jax

    user_dir = getattr(jax.config, "jax_compilation_cache_dir", None) or os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if user_dir:
        return False, f"off: the user's JAX cache directory is used ({user_dir})"
    if not getattr(jax.config, "jax_enable_compilation_cache", True):
        return False, "off: jax_enable_compilation_cache is False"
    return True, f"on: {cache_dir() / 'jax'}"


def maybe_enable_compilation_cache() -> Path | None:
    """Turn on the persistent compilation cache under `cache_dir()/jax` once per process, unless the
    user configured a JAX cache or opted out (see `compilation_cache_policy`).

    `jaxcuts.render` calls this first, so that a notebook or script compiles each kernel once per
    machine rather than once per process (a 160x120 Lightcuts render compiles for about 10 s).
    JAX initialises its cache at the first compilation that finds a directory set, so turning it on
    after other JAX work in the process still takes effect. Cheap after the first call.

    **Returns:** the cache directory, or None when it stays off.
    """
    global _checked
    if _enabled:
        return cache_dir() / "jax"
    if _checked:
        return None
    _checked = True
    on, _ = compilation_cache_policy()
    return enable_compilation_cache() if on else None


def njit(fn=None, *, inline: bool = False):
    """``numba.njit(cache=True, nogil=True)`` with the compiled code cached under
    `cache_dir()/numba` (unless ``$NUMBA_CACHE_DIR`` says otherwise), next to JAX's: the host-side
    loops of the search (`jaxcuts._frontier`, the meets of `jaxcuts._spatial`) compile once per
    machine, in a second or two each, and release the GIL for the search's threads.

    ``@njit(inline=True)`` for a small helper of other loops: inlined where it is called
    (numba's ``inline="always"``) instead of compiled on its own once per signature, and a call
    with a constant argument (``f(..., True)``) is a signature of its own (``Literal[bool]``): the
    meets' `_mark_group`, called with constants from two loops, compiled four times, 1.2 s."""
    import numba

    if fn is None:
        return functools.partial(njit, inline=inline)
    if not os.environ.get("NUMBA_CACHE_DIR"):
        numba.config.CACHE_DIR = str(cache_dir() / "numba")
    return numba.njit(cache=True, nogil=True, inline="always" if inline else "never")(fn)


@contextlib.contextmanager
def environ(changes: dict):
    """`os.environ` with `changes` (a value of None: the variable unset) inside, restored after."""
    old = {k: os.environ.get(k) for k in changes}
    for k, v in changes.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


_HOST_THREADS: list = []  # a render's explicit thread count (`host_threads`), innermost last


@contextlib.contextmanager
def render_threads(n: int | None):
    """Inside it, `host_threads` is `n` (None: no change): `jaxcuts.render` with ``workers=1``
    keeps its host-side loops on one thread, as its tracer."""
    if n is None:
        yield
        return
    _HOST_THREADS.append(int(n))
    try:
        yield
    finally:
        _HOST_THREADS.pop()


def host_threads() -> int:
    """Threads for the host-side loops that split over rows (the spatial meets,
    `jaxcuts._spatial.meets`): a render's ``workers`` when given, else ``$JAXCUTS_THREADS``
    (a worker process: 1), else every usable core."""
    return _HOST_THREADS[-1] if _HOST_THREADS else env_threads()


def env_threads() -> int:
    """Threads a render uses when none is given: ``$JAXCUTS_THREADS`` or every usable core."""
    env = os.environ.get("JAXCUTS_THREADS")
    return max(1, int(env)) if env else usable_cores()


def usable_cores() -> int:
    """The cores this process may run on (``len(os.sched_getaffinity(0))``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - non-Linux
        return max(1, os.cpu_count() or 1)


def worker_env(threads: int = 1) -> dict:
    """The environment of a worker process given `threads` cores: ``JAXCUTS_THREADS`` Embree
    threads and, for one, a single-threaded XLA (flags that XLA reads when JAX starts). Both a
    render's workers (`jaxcuts._parallel`) and a sweep's (`jaxcuts._batch.engines`) start so."""
    env = {"JAXCUTS_THREADS": str(threads)}
    if threads == 1:
        flags = os.environ.get("XLA_FLAGS", "")
        if "intra_op_parallelism_threads" not in flags:
            env["XLA_FLAGS"] = (flags + " --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1").strip()
    return env
