"""Jobs, run in worker processes: load (or reuse) a job's scene, render it, measure its accuracy.

Workers cache loaded scenes (the expensive part) per process, keyed by the scene reference and its
overrides (the four most recent), and the exact references of the accuracy figures.

`run_job` is a pure function of its job's parameters; it never raises for a job's own failure.
Engines send it to workers by module path (``jaxcuts._batch.jobs.run_job``), so it stays at module
level.
"""

from __future__ import annotations

import collections
import datetime
import hashlib
import importlib
import importlib.util
import os
import socket
import sys
import time
import traceback
from pathlib import Path
from typing import Any

import numpy as np

from .._scene import SceneError
from .store import _jsonable
from .sweep import RENDER_KEYS, canonical_json

_SCENES: "collections.OrderedDict[str, Any]" = collections.OrderedDict()
_SCENE_CACHE_SIZE = 4
_REFERENCES: "collections.OrderedDict[str, Any]" = collections.OrderedDict()
_REFERENCE_CACHE_SIZE = 64
_WORKER_INFO: dict = {}


def _resolve_ref(ref: str, kind: str, base: str) -> str:
    """Absolute target of a scene reference (TOML path, 'file.py:fn' or 'pkg.mod:fn')."""
    if kind == "toml":
        return str(Path(base, ref).resolve()) if not os.path.isabs(ref) else ref
    target, fn = ref.rsplit(":", 1)
    if target.endswith(".py") and not os.path.isabs(target):
        target = str(Path(base, target).resolve())
    return f"{target}:{fn}"


def _call_factory(target: str, overrides: dict):
    mod_name, fn = target.rsplit(":", 1)
    if mod_name.endswith(".py"):
        if not os.path.isfile(mod_name):
            raise SceneError(f"{mod_name}: scene factory file not found")
        key = "_jaxcuts_factory_" + hashlib.sha256(mod_name.encode()).hexdigest()[:12]
        module = sys.modules.get(key)
        if module is None:
            spec = importlib.util.spec_from_file_location(key, mod_name)
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
            sys.modules[key] = module
    else:
        module = importlib.import_module(mod_name)
    factory = getattr(module, fn, None)
    if not callable(factory):
        raise SceneError(f"{target}: no function {fn!r} in {mod_name}")
    scene = factory(**overrides)
    from .._scene import Scene

    if not isinstance(scene, Scene):
        raise SceneError(f"{target}: the factory returned {type(scene).__name__}, not a jaxcuts.Scene")
    return scene


def _load_toml_scene(path: str, overrides: dict):
    try:
        from .._loader import load_scene
    except ImportError:
        try:
            from .._scene import load_scene  # type: ignore[attr-defined]
        except ImportError:
            raise SceneError("scene files need jaxcuts._loader.load_scene, which this build lacks") from None
    return load_scene(path, overrides=dict(overrides)) if overrides else load_scene(path)


def get_scene(target: str, kind: str, overrides: dict):
    """The scene of a job, from this process's cache (LRU of 4) or loaded now.

    **Returns:** ``(scene, seconds spent loading, whether it came from the cache)``.
    """
    key = canonical_json([kind, target, overrides])
    if key in _SCENES:
        _SCENES.move_to_end(key)
        return _SCENES[key], 0.0, True
    t0 = time.perf_counter()
    scene = _call_factory(target, overrides) if kind == "factory" else _load_toml_scene(target, overrides)
    seconds = time.perf_counter() - t0
    _SCENES[key] = scene
    while len(_SCENES) > _SCENE_CACHE_SIZE:
        _SCENES.popitem(last=False)
    return scene, seconds, False


def _render_kwargs(p: dict) -> dict:
    kw = {k: p[k] for k in RENDER_KEYS if p.get(k) is not None}
    kw.update(p.get("options") or {})
    return kw


def accuracy_pixels(hit: np.ndarray, pixels: int, seed: int) -> np.ndarray:
    """`pixels` distinct flat indices drawn uniformly (seeded) among the lit-or-hit pixels, sorted."""
    cand = np.flatnonzero(np.asarray(hit).ravel())
    if len(cand) <= pixels:
        return cand.astype(np.int64)
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(cand, size=pixels, replace=False)).astype(np.int64)


def relative_error(y: np.ndarray, y_exact: np.ndarray) -> dict:
    """Relative luminance error per pixel, ``e = (Y - Y_exact) / Y_exact`` over ``Y_exact > 0``.

    **Returns:** ``error_mean`` (mean of ``|e|``), ``error_p95``, ``error_max``, ``error_signed_mean``
    (mean of ``e``: the bias) and ``pixels`` (how many pixels had ``Y_exact > 0``); errors are
    ``None`` when no pixel qualifies.
    """
    y = np.asarray(y, np.float64)
    ye = np.asarray(y_exact, np.float64)
    keep = ye > 0
    if not np.any(keep):
        return dict(pixels=0, error_mean=None, error_p95=None, error_max=None, error_signed_mean=None)
    e = (y[keep] - ye[keep]) / ye[keep]
    a = np.abs(e)
    return dict(pixels=int(keep.sum()), error_mean=float(a.mean()), error_p95=float(np.percentile(a, 95)),
                error_max=float(a.max()), error_signed_mean=float(e.mean()))


def _accuracy(scene, result, p: dict, scene_key: str) -> dict:
    """Error of `result` against the exact sum on a seeded random subset of hit pixels.

    The subset is drawn among the pixels whose first camera sample hits geometry (misses are black
    in every method); the reference renders only those pixels, with the same resolution, `spp` and
    `seed` (so the same camera samples), and is cached per process for the other methods.
    """
    from .._radiometry import luminance
    from .._render import render

    acc = p["accuracy"]
    idx = accuracy_pixels(result.gbuffer.hit, acc["pixels"], acc["seed"])
    y = np.asarray(luminance(result.image.reshape(-1, 3)[idx].astype(np.float64)))
    if p["method"] == "exact":  # the method is its own reference
        out = relative_error(y, y)
        out.update(time_reference_s=0.0, reference="self")
        return out
    w, h = result.image.shape[1], result.image.shape[0]
    key = canonical_json([scene_key, w, h, p["spp"], p["seed"], hashlib.sha256(idx.tobytes()).hexdigest()])
    cached = key in _REFERENCES
    t0 = time.perf_counter()
    if cached:
        _REFERENCES.move_to_end(key)
        ye = _REFERENCES[key]
    else:
        ref = render(scene, "exact", seed=p["seed"], spp=p["spp"], width=w, height=h, pixels=idx)
        ye = np.asarray(luminance(ref.image.reshape(-1, 3)[idx].astype(np.float64)))
        _REFERENCES[key] = ye
        while len(_REFERENCES) > _REFERENCE_CACHE_SIZE:
            _REFERENCES.popitem(last=False)
    out = relative_error(y, ye)
    out.update(time_reference_s=float(time.perf_counter() - t0), reference="exact",
               reference_cached=bool(cached), pixels_sampled=int(len(idx)))
    return out


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def run_job(job: dict) -> dict:
    """Run one job: load (or reuse) its scene, render, measure accuracy. Never raises for a job's
    own failure: an exception becomes a row with ``status = "error"``.

    **Arguments:**

    - `job`: ``{"job_id", "params", "scene_name", "target", "kind", "save_images"}`` (`target` is
      the absolute scene file or factory; `params` as in `load_sweep`).

    **Returns:** ``{"row": <the JSON row>, "images": None | {"image", "channels", "metadata"}}``.
    """
    from .. import __version__

    t0 = time.perf_counter()
    p = job["params"]
    row = dict(job_id=job["job_id"], status="ok", scene_name=job["scene_name"], method=p["method"],
               params=p, jaxcuts_version=__version__, host=socket.gethostname(), pid=os.getpid(),
               started_at=_now(), worker_threads=_WORKER_INFO.get("threads"))
    images = None
    try:
        from .._render import render

        scene, load_s, cached = get_scene(job["target"], job["kind"], p["overrides"])
        result = render(scene, p["method"], **_render_kwargs(p))
        stats = _jsonable({k: v for k, v in result.stats.items()
                           if isinstance(v, (bool, int, float, str, np.generic))})
        stats.update(time_scene_load_s=float(load_s), scene_cached=bool(cached))
        row["stats"] = stats
        row["accuracy"] = (_accuracy(scene, result, p, canonical_json([job["kind"], job["target"], p["overrides"]]))
                           if p.get("accuracy") else None)
        if job.get("save_images"):
            chans = {k: np.asarray(v, np.float32) for k, v in result.maps.items() if np.ndim(v) == 2}
            images = dict(image=np.asarray(result.image, np.float32), channels=chans,
                          metadata={k: v for k, v in stats.items() if isinstance(v, (int, float, str))})
    except Exception as e:  # a failing job is data, not a crash of the sweep
        msg = str(e).strip() or type(e).__name__
        row.update(status="error", error=f"{type(e).__name__}: {msg}"[:2000],
                   traceback=traceback.format_exc(limit=30)[-8000:], stats=None, accuracy=None)
    row["time_job_s"] = float(time.perf_counter() - t0)
    row["finished_at"] = _now()
    return dict(row=row, images=images)
