"""Jitted kernels whose compiled executables persist across processes (docs/design.md §6, "Caches").

JAX's persistent compilation cache saves XLA's compile, but a new process still traces each kernel
and lowers it to StableHLO to find its cache key: for the search kernels (`_apply`,
`_evaluate_frontier`) that is 0.2-0.5 s a variant, seconds per render. `kernel` wraps a function
like ``jax.jit`` and, while jaxcuts' compilation cache is on, stores each compiled variant as a
serialized executable keyed by what ``jit`` itself dispatches on (the static arguments, and the
pytree structure, shapes and dtypes of the others). A later process deserializes it in a few
milliseconds, without tracing. A variant is compiled once per process (under one lock), only a
fresh compile is stored (`_compile_fresh`), and a loaded variant's first call must run to
completion before it is kept (`Kernel._first_call`): a bad file costs a compile, not a render.

The store is ``cache_dir()/kernels/<fingerprint>``; the fingerprint hashes the JAX and jaxlib
versions, the backend, the CPU, ``XLA_FLAGS``, the settings that change tracing, and the source
of the jaxcuts package (less the command line, benchmarks and sweeps, which no kernel traces), so
an edit of the code starts a fresh store (the four most recent are kept). Calls under a JAX
transformation (tracers among the arguments), static arguments that do not name themselves across
processes (closures, objects), or the cache off all go through the plain ``jax.jit`` function.
"""

from __future__ import annotations

import functools
import hashlib
import os
import pickle
import platform
import shutil
import threading
from pathlib import Path

import jax

from . import _config

#: Fingerprint directories kept, the current one included (older ones are removed).
_KEEP = 4

#: Variants this process loaded from the store, compiled, wrote to it, and loaded but found not
#: to run (for tests and reports).
COUNTS = {"loaded": 0, "compiled": 0, "stored": 0, "rejected": 0}

#: Parts of the package that no kernel traces (the command line, benchmarks, sweeps): editing
#: them keeps the store.
_UNTRACED = ("bench", "_batch", "cli.py", "__main__.py", "_parallel.py")

_store_dir: Path | None = None
_store_checked = False


def _fingerprint() -> str:
    h = hashlib.sha256()
    import jaxlib

    device = jax.devices()[0]
    parts = [jax.__version__, jaxlib.__version__, platform.machine(), os.environ.get("XLA_FLAGS", ""),
             device.client.platform, device.client.platform_version, device.device_kind]
    # the settings that change what tracing emits
    parts += [str(getattr(jax.config, name, None)) for name in (
        "jax_enable_x64", "jax_default_matmul_precision", "jax_numpy_dtype_promotion",
        "jax_default_prng_impl", "jax_threefry_partitionable")]
    try:  # the host CPU's feature flags: XLA:CPU code is compiled for them
        with open("/proc/cpuinfo") as f:
            parts += [line for line in f if line.startswith(("flags", "model name"))][:2]
    except OSError:
        pass
    for p in parts:
        h.update(p.encode() + b"\0")
    root = Path(__file__).parent
    for src in sorted(root.rglob("*.py")):
        rel = src.relative_to(root)
        if rel.parts[0] not in _UNTRACED:
            h.update(str(rel).encode() + b"\0" + src.read_bytes())
    return h.hexdigest()[:20]


def _store() -> Path | None:
    """This process's store directory, or None while jaxcuts' compilation cache is off."""
    global _store_dir, _store_checked
    if _store_checked:
        return _store_dir
    if not _config.compilation_cache_enabled():
        return None  # not decided yet: `render` may still turn the cache on
    _store_checked = True
    root = _config.cache_dir() / "kernels"
    try:
        path = root / _fingerprint()
        path.mkdir(parents=True, exist_ok=True)
        os.utime(path)
        old = sorted((p for p in root.iterdir() if p.is_dir() and p != path),
                     key=lambda p: p.stat().st_mtime, reverse=True)
        for p in old[_KEEP - 1:]:
            shutil.rmtree(p, ignore_errors=True)
    except OSError:
        return None
    _store_dir = path
    return path


def _portable(value) -> bool:
    """Whether a static argument means the same in another process: plain values, or a function
    reachable by its module and qualified name."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return True
    if isinstance(value, tuple):
        return all(_portable(v) for v in value)
    name = getattr(value, "__qualname__", "")
    return callable(value) and "<" not in name and hasattr(value, "__module__")


def _static_key(value):
    """A static argument as the same text in every process (functions by name)."""
    if isinstance(value, tuple):
        return tuple(_static_key(v) for v in value)
    if callable(value):
        return f"{value.__module__}.{value.__qualname__}"
    return value


class Kernel:
    """``jax.jit(fn, static_argnames=..., donate_argnums=...)`` whose compiled variants are also
    kept on disk (module docstring). Static arguments are passed by keyword."""

    def __init__(self, fn, static_argnames=(), donate_argnums=()):
        self.jitted = jax.jit(fn, static_argnames=static_argnames, donate_argnums=donate_argnums)
        self.name = f"{fn.__module__}.{fn.__qualname__}"
        self._static = frozenset(static_argnames)
        self._donate = tuple(donate_argnums)
        self._compiled: dict = {}
        functools.update_wrapper(self, fn)

    def _cache_size(self) -> int:
        """Grows whenever a call compiled or loaded a variant (as ``jit``'s `_cache_size` does):
        `jaxcuts._cuts._Clock` books such calls as compile time."""
        return len(self._compiled) + self.jitted._cache_size()

    def __call__(self, *args, **kwargs):
        store = _store()
        if store is None:
            return self.jitted(*args, **kwargs)
        static = tuple(sorted((k, v) for k, v in kwargs.items() if k in self._static))
        dynamic = {k: v for k, v in kwargs.items() if k not in self._static}
        leaves, treedef = jax.tree_util.tree_flatten((args, dynamic))
        avals = tuple((x.shape, x.dtype, getattr(x, "weak_type", False)) if hasattr(x, "dtype") else type(x)
                      for x in leaves)
        key = (treedef, avals, static)
        compiled = self._compiled.get(key)
        if compiled is not None:
            return compiled(*args, **dynamic)
        if any(isinstance(x, jax.core.Tracer) for x in leaves) or not all(_portable(v) for _, v in static):
            return self.jitted(*args, **kwargs)
        with _compile_lock:  # one compile per variant, whichever thread asks first
            compiled = self._compiled.get(key)
            if compiled is not None:
                return compiled(*args, **dynamic)
            path = store / f"{self.name}-{_digest(self.name, key)}.bin"
            loaded = _load(path)
            if loaded is not None:
                out = self._first_call(loaded, path, args, dynamic)
                if out is not None:
                    self._compiled[key] = loaded
                    return out
            self._compiled[key] = compiled = self._compile_and_store(path, args, kwargs)
        return compiled(*args, **dynamic)

    def _first_call(self, loaded, path: Path, args, dynamic):
        """Run a loaded executable once, to completion, on copies of the donated arguments:
        its result, or None (and the file removed) when it does not run, so that a bad file
        costs a compile, never a render."""
        copy = functools.partial(jax.tree_util.tree_map, lambda x: jax.device_put(x, may_alias=False))
        trial = tuple(copy(a) if i in self._donate else a for i, a in enumerate(args))
        try:
            return jax.block_until_ready(loaded(*trial, **dynamic))
        except Exception:  # noqa: BLE001 - e.g. "Function ... not found": compile it again
            COUNTS["rejected"] += 1
            path.unlink(missing_ok=True)
            return None

    def _compile_and_store(self, path: Path, args, kwargs):
        from jax.experimental import serialize_executable as se

        compiled, fresh = _compile_fresh(self.jitted.lower(*args, **kwargs))
        COUNTS["compiled"] += 1
        if not fresh:
            return compiled
        try:
            blob = pickle.dumps(se.serialize(compiled))
            tmp = path.with_suffix(f".tmp{os.getpid()}-{threading.get_ident()}")
            tmp.write_bytes(blob)
            os.replace(tmp, path)
            COUNTS["stored"] += 1
        except (OSError, ValueError, NotImplementedError, pickle.PicklingError):
            pass  # an executable that cannot be serialized still runs
        return compiled


def _digest(name: str, key) -> str:
    treedef, avals, static = key
    return hashlib.sha256(repr((name, str(treedef), [str(a) for a in avals],
                                [(k, _static_key(v)) for k, v in static])).encode()).hexdigest()[:24]


def _load(path: Path):
    """The executable stored at `path`, or None (missing, truncated, foreign)."""
    from jax.experimental import serialize_executable as se

    if not path.exists():
        return None
    try:
        payload, in_tree, out_tree = pickle.loads(path.read_bytes())
        compiled = se.deserialize_and_load(payload, in_tree, out_tree)
    except Exception:  # noqa: BLE001 - compile it again
        return None
    COUNTS["loaded"] += 1
    return compiled


_compile_lock = threading.RLock()


def _compile_fresh(lowered):
    """``lowered.compile()`` with JAX's persistent cache bypassed, and whether that worked:
    ``(compiled, fresh)``. An XLA:CPU executable that JAX loaded from its cache serializes
    without its object code (running the copy fails with "Function ... not found"), so only a
    fresh compile may enter the store. Without the private switch (another JAX version) the
    result is used but not stored."""
    try:
        from jax._src import compilation_cache as cc

        cc.is_cache_used(jax.devices()[0].client)
        cc._cache_used  # noqa: B018 - the switch must exist
    except (ImportError, AttributeError):
        return lowered.compile(), False
    with _compile_lock:  # reentrant: `Kernel.__call__` holds it too
        used = cc._cache_used
        cc._cache_used = False
        try:
            return lowered.compile(), True
        finally:
            cc._cache_used = used


def kernel(fn=None, *, static_argnames=(), donate_argnums=()):
    """Decorator form of `Kernel`: ``@kernel`` or ``@kernel(static_argnames=(...))``."""
    if fn is None:
        return functools.partial(kernel, static_argnames=static_argnames, donate_argnums=donate_argnums)
    return Kernel(fn, static_argnames=static_argnames, donate_argnums=donate_argnums)
