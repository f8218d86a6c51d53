"""Batch evaluation: sweeps over scenes, methods and parameters; resumable; local processes or Dask.

A *sweep file* (TOML) names scenes, methods and a grid (cartesian product) or a list of parameters.
It expands into *jobs*; each job is a pure function of its parameters (`run_job`) that renders one
image and returns its statistics and, when asked, its accuracy against the exact sum on a random
pixel subset. Results go to ``DIR/results.jsonl``, one JSON line per finished job::

    jaxcuts batch scenes/sweeps/smoke.toml --out runs/smoke --workers 2
    jaxcuts report runs/smoke

Sweep file
----------

.. code-block:: toml

    name = "smoke"                          # optional (default: the file's stem)

    [defaults]                              # every job starts from these (top-level job keys too)
    method = "lightcuts"
    resolution = [32, 24]                   # or width = 32, height = 24 (default: the scene camera)
    spp = 1
    error_ratio = 0.02
    max_cut = 1000
    grid_res = 40
    angle_deg = 10.0
    seed = 0
    accuracy = { pixels = 256, seed = 0 }   # error vs exact on 256 random lit pixels (false: none)
    save_images = false                     # EXR (+ PNG preview) per job under DIR/images/
    options = {}                            # extra keyword arguments of the method (e.g. block_size)
    overrides = {}                          # scene overrides for every scene ({dotted.key = value})

    [[scenes]]
    path = "../cornell.toml"                # relative to this file; or factory = "pkg.mod:fn" or "file.py:fn"
    name = "cornell"                        # optional label (default: file stem / function name)
    overrides = { "light.vpl.photons" = 2000 }

    [grid]                                  # cartesian product; scalars count as one value
    method = ["exact", "lightcuts", "spatial"]
    seed = [0, 1]
    "overrides.light.vpl.photons" = [1000, 4000]   # a scene override as a dimension

    [[jobs]]                                # explicit jobs (on top of defaults), added to the grid's
    scene = "cornell"                       # a scene's name (default: every scene)
    method = "spatial"
    grid_res = 20

Job identity: ``job_id`` is the first 16 hex digits of the SHA-256 of the canonical JSON (sorted
keys, no spaces) of the job's parameters: the scene as written in the sweep (a normalised relative
path or a factory spec), the merged overrides, the method, the render parameters, the method's
options and the accuracy spec. Choices (docs/design.md is silent):

- Parameters a method ignores are set to ``null`` before hashing (exact ignores ``error_ratio``,
  ``max_cut``, ``grid_res``, ``angle_deg``; lightcuts and the image-coherence baselines ignore
  ``grid_res`` and ``angle_deg``), so a grid over ``grid_res`` does not rerun Lightcuts, and the
  report can match each method against Lightcuts of the same scene and parameters.
- ``save_images`` and the scene's label are not part of the identity: turning images on does not
  rerun finished jobs.
- A factory scene is called as ``fn(**overrides)`` (Python keyword names, not dotted keys).

Results file
------------

Only the parent process writes ``results.jsonl``: each row is one ``os.write`` of a full line on an
``O_APPEND`` descriptor followed by ``fsync``, so a run killed at any moment keeps every finished
row and never leaves half a row (a truncated tail, possible only after a power loss or a full disk,
is cut off on the next run). A lock file (``DIR/.lock``, ``flock``: released by the kernel even
when the holder is SIGKILLed) keeps two runs from sharing a directory. A rerun reads the file, skips
every job whose ``job_id`` has a row and never writes a job twice. Rows have ``status`` ``"ok"`` or
``"error"`` (with ``error`` and ``traceback``). Failed jobs count as finished: a rerun does not
retry them unless asked (``retry_failed=True`` / ``--retry-failed``), which moves their rows to
``DIR/failed.jsonl`` (an atomic rewrite of the results file) and runs them again, so the results
file still holds each job once.

Engines
-------

- ``"local"`` (the default): a `concurrent.futures.ProcessPoolExecutor` of `workers` processes
  started with ``spawn`` (JAX is not fork-safe). At most `workers` jobs are in flight, so a
  worker that dies (segfault, OOM killer, ``kill -9``) can be blamed: the jobs it may have been
  running are resubmitted on a fresh pool, and a job caught in two such crashes is recorded as an
  error. Each worker gets ``JAXCUTS_THREADS = cores // workers`` Embree threads (and a single XLA
  thread when that is 1) unless ``JAXCUTS_THREADS`` is set.
- ``"dask"``: Dask distributed. With no `scheduler`, a ``LocalCluster(n_workers=workers,
  processes=True, threads_per_worker=1)`` on loopback, its worker processes spawned
  (``distributed.worker.multiprocessing-method = "spawn"``). With ``scheduler="tcp://host:port"``,
  an existing cluster, e.g. on Slurm with dask-jobqueue::

      from dask_jobqueue import SLURMCluster
      cluster = SLURMCluster(cores=1, processes=1, memory="8GB", walltime="04:00:00",
                             job_extra_directives=["--cpus-per-task=4"],
                             worker_extra_args=["--nthreads", "1"])   # one job per worker process
      cluster.scale(jobs=32)
      print(cluster.scheduler_address)          # -> jaxcuts batch SWEEP --out DIR --scheduler ADDR

  (or ``dask scheduler`` on one node and ``dask worker tcp://HOST:8786 --nthreads 1`` in each Slurm
  job). Workers need jaxcuts installed and the scene files at the same paths (a shared filesystem);
  images travel back to the client, so ``DIR`` needs to exist on the client only.
- ``"inline"``: this process, one job at a time (debugging; no isolation).
- ``"auto"``: ``"dask"`` when a scheduler is given, else ``"local"``.

Workers cache loaded scenes (the expensive part) per process, keyed by the scene reference and its
overrides (the four most recent), and the exact references of the accuracy figures.

Interrupts: SIGINT (Ctrl-C) or SIGTERM stops submitting, writes the rows of jobs already finished,
abandons the running ones (their workers are terminated) and returns with ``interrupted`` set; the
message says how many jobs finished and how to resume (run the same command again). Worker
processes ignore SIGINT (inherited from the runner, which ignores it while it spawns them) so
that a Ctrl-C in a terminal reaches only the runner.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import contextlib
import datetime
import errno
import fcntl
import hashlib
import importlib
import importlib.util
import itertools
import json
import math
import os
import posixpath
import signal
import socket
import sys
import threading
import time
import tomllib
import traceback
from pathlib import Path
from typing import Any

import numpy as np

from ._scene import SceneError

RESULTS = "results.jsonl"
FAILED = "failed.jsonl"
LOCK = ".lock"

RENDER_KEYS = ("error_ratio", "max_cut", "grid_res", "angle_deg", "seed", "spp", "width", "height")
JOB_KEYS = frozenset(RENDER_KEYS + ("method", "resolution", "accuracy", "save_images", "options",
                                     "overrides", "scene"))
_FLOAT_KEYS = ("error_ratio", "angle_deg")
_INT_KEYS = ("max_cut", "grid_res", "seed", "spp", "width", "height")
_TUNING = ("error_ratio", "max_cut", "grid_res", "angle_deg")
# Which tuning parameters each method reads (the others are nulled in the job's identity).
METHOD_PARAMS = {
    "exact": (),
    "lightcuts": ("error_ratio", "max_cut"),
    "spatial": ("error_ratio", "max_cut", "grid_res", "angle_deg"),
    "reconstruction": ("error_ratio", "max_cut"),
    "coherent": ("error_ratio", "max_cut"),
}
DEFAULTS = dict(error_ratio=0.02, max_cut=1000, grid_res=40, angle_deg=10.0, seed=0, spp=1,
                width=None, height=None)


class SweepError(SceneError):
    """A sweep file is broken (one line, naming the file and the field)."""


class BatchLockedError(RuntimeError):
    """Another run holds the lock of the output directory."""


# ------------------------------------------------------------------------------------------------
# Sweep files
# ------------------------------------------------------------------------------------------------

def canonical_json(obj) -> str:
    """Sorted keys, no spaces, ASCII, no NaN: the text hashed into a `job_id`."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True, allow_nan=False)


def job_id(params: dict) -> str:
    """``sha256(canonical_json(params))[:16]``: a stable name for a job's parameters."""
    return hashlib.sha256(canonical_json(params).encode()).hexdigest()[:16]


def _flatten(table: dict, prefix: str = "") -> dict:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}`` (TOML turns unquoted dotted keys into tables)."""
    out = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _is_factory(ref: str) -> bool:
    if ref.endswith(".toml"):
        return False
    head, sep, fn = ref.rpartition(":")
    return bool(sep) and bool(head) and fn.isidentifier()


def _scene_entries(raw, src: str) -> list[dict]:
    if raw is None:
        raise SweepError(f"{src}: scenes: the sweep names no scenes")
    if isinstance(raw, (str, dict)):
        raw = [raw]
    entries = []
    for i, item in enumerate(raw):
        if isinstance(item, str):
            item = {"path": item}
        if not isinstance(item, dict):
            raise SweepError(f"{src}: scenes[{i}]: expected a path or a table, got {item!r}")
        unknown = set(item) - {"path", "factory", "name", "overrides"}
        if unknown:
            raise SweepError(f"{src}: scenes[{i}]: unknown key(s) {', '.join(sorted(unknown))}")
        ref = item.get("factory", item.get("path"))
        if not isinstance(ref, str) or not ref:
            raise SweepError(f"{src}: scenes[{i}]: needs a 'path' (TOML file) or a 'factory' (module:function)")
        if "factory" in item or _is_factory(ref):
            if not _is_factory(ref):
                raise SweepError(f"{src}: scenes[{i}].factory: expected 'module:function' or 'file.py:function', got {ref!r}")
            kind = "factory"
            target, fn = ref.rsplit(":", 1)
            name = item.get("name", fn)
            if target.endswith(".py"):
                target = posixpath.normpath(target)
                ref = f"{target}:{fn}"
        else:
            kind = "toml"
            ref = posixpath.normpath(ref.replace(os.sep, "/"))
            name = item.get("name", posixpath.splitext(posixpath.basename(ref))[0])
        ov = item.get("overrides", {})
        if not isinstance(ov, dict):
            raise SweepError(f"{src}: scenes[{i}].overrides: expected a table")
        entries.append(dict(ref=ref, kind=kind, name=str(name), overrides=_flatten(ov)))
    names = [e["name"] for e in entries]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise SweepError(f"{src}: scenes: duplicate name(s) {', '.join(sorted(dup))} (give each a 'name')")
    return entries


def _normalise_layer(layer: dict, field: str, src: str) -> dict:
    """Check the keys of a defaults/job table; split 'overrides.X' / 'options.X' into tables."""
    out: dict = {}
    for k, v in layer.items():
        head = k.split(".", 1)[0]
        if head in ("overrides", "options") and "." in k:
            out.setdefault(head, {})[k.split(".", 1)[1]] = v
            continue
        if k not in JOB_KEYS:
            raise SweepError(f"{src}: {field}.{k}: unknown key (expected one of {', '.join(sorted(JOB_KEYS))})")
        if k in ("overrides", "options"):
            if not isinstance(v, dict):
                raise SweepError(f"{src}: {field}.{k}: expected a table")
            out.setdefault(k, {}).update(_flatten(v) if k == "overrides" else v)
        else:
            out[k] = v
    return out


def _grid_points(grid: dict, src: str) -> list[dict]:
    dims: list[tuple[str, list]] = []
    for k, v in grid.items():
        if k in ("overrides", "options") and isinstance(v, dict):
            flat = _flatten(v) if k == "overrides" else v
            for kk, vv in flat.items():
                dims.append((f"{k}.{kk}", vv if isinstance(vv, list) else [vv]))
        else:
            dims.append((k, v if isinstance(v, list) else [v]))
    for k, vals in dims:
        if not vals:
            raise SweepError(f"{src}: grid.{k}: empty list (the grid would have no jobs)")
    return [_normalise_layer(dict(zip([k for k, _ in dims], combo)), "grid", src)
            for combo in itertools.product(*[vals for _, vals in dims])]


def _merge(*layers: dict) -> dict:
    out: dict = {}
    for layer in layers:
        for k, v in layer.items():
            if k in ("overrides", "options"):
                out[k] = {**out.get(k, {}), **v}
            else:
                out[k] = v
    return out


def _canonical_params(scene: dict, spec: dict, src: str, where: str) -> dict:
    """Fill defaults, check types and ranges, null what the method ignores."""
    from ._render import METHODS, check_options

    method = spec.get("method")
    if not isinstance(method, str):
        raise SweepError(f"{src}: {where}: no method (set 'method' in [defaults], [grid] or the job)")
    if method not in METHODS:
        raise SweepError(f"{src}: {where}.method: unknown method {method!r} (choose from {', '.join(METHODS)})")
    p: dict[str, Any] = {k: spec.get(k, DEFAULTS[k]) for k in RENDER_KEYS}
    if "resolution" in spec:
        res = spec["resolution"]
        if not (isinstance(res, list) and len(res) == 2):
            raise SweepError(f"{src}: {where}.resolution: expected [width, height], got {res!r}")
        p["width"], p["height"] = res
    for k in _FLOAT_KEYS:
        if isinstance(p[k], int) and not isinstance(p[k], bool):
            p[k] = float(p[k])
    for k in _INT_KEYS:
        v = p[k]
        if v is None and k in ("width", "height"):
            continue
        if isinstance(v, float) and v.is_integer():
            v = p[k] = int(v)
        if isinstance(v, bool) or not isinstance(v, int):
            raise SweepError(f"{src}: {where}.{k}: expected an integer, got {v!r}")
    for k in ("spp", "width", "height"):
        if p[k] is not None and not 1 <= p[k] <= 16384:
            raise SweepError(f"{src}: {where}.{k}: must be in [1, 16384], got {p[k]!r}")
    try:
        check_options({k: p[k] for k in _TUNING + ("seed",)})
    except SceneError as e:
        raise SweepError(f"{src}: {where}: {e}") from None
    used = METHOD_PARAMS.get(method, _TUNING)
    for k in _TUNING:
        if k not in used:
            p[k] = None
    acc = spec.get("accuracy", False)
    if acc is True:
        acc = {}
    if acc is False or acc is None:
        acc = None
    elif isinstance(acc, dict):
        unknown = set(acc) - {"pixels", "seed"}
        if unknown:
            raise SweepError(f"{src}: {where}.accuracy: unknown key(s) {', '.join(sorted(unknown))}")
        acc = {"pixels": acc.get("pixels", 256), "seed": acc.get("seed", 0)}
        for k, v in acc.items():
            if isinstance(v, bool) or not isinstance(v, int) or v < (1 if k == "pixels" else 0):
                raise SweepError(f"{src}: {where}.accuracy.{k}: expected a {'positive' if k == 'pixels' else 'non-negative'} integer, got {v!r}")
    else:
        raise SweepError(f"{src}: {where}.accuracy: expected a table {{pixels = N, seed = S}} or false")
    options = spec.get("options", {})
    try:
        canonical_json(options)
        canonical_json(spec.get("overrides", {}))
    except (TypeError, ValueError) as e:
        raise SweepError(f"{src}: {where}: options/overrides must be plain TOML values ({e})") from None
    p.update(scene=scene["ref"], overrides={**scene["overrides"], **spec.get("overrides", {})},
             method=method, options=options, accuracy=acc)
    return p


def load_sweep(path) -> dict:
    """Parse a sweep file and expand it into jobs.

    **Arguments:**

    - `path`: the sweep TOML (format in the module docstring).

    **Returns:** a dict with ``name``, ``path`` (absolute), ``scenes`` (name -> entry) and ``jobs``:
    a list of ``{"job_id", "params", "scene_name", "save_images"}`` in a scene-major order (so a
    worker's scene cache is hit), duplicates (same `job_id`) removed.
    """
    path = Path(path).resolve()
    src = str(path)
    if not path.is_file():
        raise SweepError(f"{src}: file not found")
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise SweepError(f"{src}: not valid TOML ({e})") from None
    except UnicodeDecodeError:
        raise SweepError(f"{src}: not a UTF-8 text file") from None
    name = raw.pop("name", path.stem)
    scenes = _scene_entries(raw.pop("scenes", None), src)
    grid = raw.pop("grid", None)
    explicit = raw.pop("jobs", None)
    defaults_tbl = raw.pop("defaults", {})
    if not isinstance(defaults_tbl, dict):
        raise SweepError(f"{src}: defaults: expected a table")
    defaults = _normalise_layer({**raw, **defaults_tbl}, "defaults", src)
    if "scene" in defaults:
        raise SweepError(f"{src}: defaults.scene: name scenes in [[scenes]]")
    by_name = {s["name"]: s for s in scenes}
    by_ref = {s["ref"]: s for s in scenes}
    specs: list[tuple[dict, dict, str]] = []  # (scene, merged spec, where)
    if grid is not None:
        if not isinstance(grid, dict):
            raise SweepError(f"{src}: grid: expected a table of lists")
        points = _grid_points(grid, src)
        if any("scene" in g for g in points):
            raise SweepError(f"{src}: grid.scene: name scenes in [[scenes]]")
        for s in scenes:
            for g in points:
                specs.append((s, _merge(defaults, g), "grid"))
    if explicit is not None:
        if isinstance(explicit, dict):
            explicit = [explicit]
        for i, j in enumerate(explicit):
            if not isinstance(j, dict):
                raise SweepError(f"{src}: jobs[{i}]: expected a table")
            j = _normalise_layer(j, f"jobs[{i}]", src)
            targets = scenes
            if "scene" in j:
                sc = j.pop("scene")
                s = by_name.get(sc) or by_ref.get(posixpath.normpath(str(sc)))
                if s is None:
                    raise SweepError(f"{src}: jobs[{i}].scene: no scene named {sc!r} in [[scenes]]")
                targets = [s]
            for s in targets:
                specs.append((s, _merge(defaults, j), f"jobs[{i}]"))
    if grid is None and explicit is None:
        specs = [(s, defaults, "defaults") for s in scenes]
    jobs, seen = [], set()
    order = {s["name"]: i for i, s in enumerate(scenes)}
    for s, spec, where in sorted(specs, key=lambda t: order[t[0]["name"]]):
        params = _canonical_params(s, spec, src, where)
        jid = job_id(params)
        if jid in seen:
            continue
        seen.add(jid)
        jobs.append(dict(job_id=jid, params=params, scene_name=s["name"],
                         save_images=bool(spec.get("save_images", False))))
    if not jobs:
        raise SweepError(f"{src}: the sweep has no jobs")
    return dict(name=str(name), path=src, scenes=by_name, jobs=jobs)


# ------------------------------------------------------------------------------------------------
# Jobs (run in worker processes)
# ------------------------------------------------------------------------------------------------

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
    from ._scene import Scene

    if not isinstance(scene, Scene):
        raise SceneError(f"{target}: the factory returned {type(scene).__name__}, not a jaxcuts.Scene")
    return scene


def _load_toml_scene(path: str, overrides: dict):
    try:
        from ._loader import load_scene
    except ImportError:
        try:
            from ._scene import load_scene  # type: ignore[attr-defined]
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
    from ._radiometry import luminance
    from ._render import render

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


def _jsonable(v):
    """Scalars only, NaN/inf -> None (strict JSON)."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, str):
        return v
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray) and v.size <= 16:
        return [_jsonable(x) for x in v.tolist()]
    return None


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
    from . import __version__

    t0 = time.perf_counter()
    p = job["params"]
    row = dict(job_id=job["job_id"], status="ok", scene_name=job["scene_name"], method=p["method"],
               params=p, jaxcuts_version=__version__, host=socket.gethostname(), pid=os.getpid(),
               started_at=_now(), worker_threads=_WORKER_INFO.get("threads"))
    images = None
    try:
        from ._render import render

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


def _quiet_locks():
    """tqdm's default lock is a multiprocessing RLock: a named semaphore that a terminated worker
    never unlinks (the resource tracker then warns about a leak). Workers use a thread lock."""
    try:
        from tqdm import tqdm

        tqdm.set_lock(threading.RLock())
    except Exception:  # pragma: no cover - tqdm missing or changed
        pass


def _worker_init(env: dict, parent_pid: int):
    """Initialiser of a local pool worker: ignore SIGINT (the parent decides), set thread counts,
    turn on the compilation cache, and exit if the parent dies (a SIGKILLed runner would otherwise
    leave its workers waiting forever)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.environ.update(env)
    _WORKER_INFO["threads"] = int(env.get("JAXCUTS_THREADS", 0)) or None
    _quiet_locks()

    def watch():
        while True:
            if os.getppid() != parent_pid:
                os._exit(1)
            time.sleep(0.5)

    threading.Thread(target=watch, daemon=True, name="jaxcuts-parent-watch").start()
    try:
        from ._config import maybe_enable_compilation_cache

        maybe_enable_compilation_cache()
    except Exception:  # pragma: no cover - a cache is an optimisation
        pass


def _dask_worker_init(env: dict):
    """Run on each LocalCluster worker: SIGINT is the client's business; set thread counts."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.environ.update(env)
    _WORKER_INFO["threads"] = int(env.get("JAXCUTS_THREADS", 0)) or None
    _quiet_locks()
    try:
        from ._config import maybe_enable_compilation_cache

        maybe_enable_compilation_cache()
    except Exception:  # pragma: no cover
        pass
    return os.getpid()


def _worker_env(workers: int) -> dict:
    if os.environ.get("JAXCUTS_THREADS"):
        return {}
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover
        cores = os.cpu_count() or 1
    threads = max(1, cores // max(1, workers))
    env = {"JAXCUTS_THREADS": str(threads)}
    if threads == 1:
        flags = os.environ.get("XLA_FLAGS", "")
        if "intra_op_parallelism_threads" not in flags:
            env["XLA_FLAGS"] = (flags + " --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1").strip()
    return env


# ------------------------------------------------------------------------------------------------
# The results file
# ------------------------------------------------------------------------------------------------

def read_results(out_dir, *, repair: bool = False) -> list[dict]:
    """Rows of ``DIR/results.jsonl``. Lines that do not parse (a truncated tail) are skipped; with
    `repair` (only under the lock) a truncated last line is cut off the file."""
    path = Path(out_dir, RESULTS)
    if not path.exists():
        return []
    data = path.read_bytes()
    if repair and data and not data.endswith(b"\n"):
        cut = data.rfind(b"\n") + 1
        os.truncate(path, cut)
        print(f"jaxcuts batch: dropped a truncated last line ({len(data) - cut} bytes) of {path}",
              file=sys.stderr)
        data = data[:cut]
    rows = []
    for line in data.splitlines():
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError):
            continue
        if isinstance(row, dict) and "job_id" in row:
            rows.append(row)
    return rows


class _ResultsWriter:
    """Appends rows: one ``os.write`` of a whole line on an ``O_APPEND`` fd, then ``fsync``."""

    def __init__(self, out_dir: Path, written: set):
        self.path = out_dir / RESULTS
        self.fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        self.written = written

    def append(self, row: dict) -> bool:
        if row["job_id"] in self.written:  # never write a job twice
            return False
        line = (json.dumps(_jsonable(row), sort_keys=True, allow_nan=False) + "\n").encode()
        n = os.write(self.fd, line)
        if n != len(line):  # a short write on a regular file means a full disk
            raise OSError(errno.ENOSPC, f"short write to {self.path} ({n} of {len(line)} bytes)")
        os.fsync(self.fd)
        self.written.add(row["job_id"])
        return True

    def close(self):
        os.close(self.fd)


def _fsync_dir(path: Path):
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _drop_failed(out_dir: Path, job_ids: set) -> int:
    """Move the error rows of `job_ids` to failed.jsonl; rewrite results.jsonl atomically."""
    rows = read_results(out_dir)
    keep, moved = [], []
    for r in rows:
        (moved if r.get("status") == "error" and r["job_id"] in job_ids else keep).append(r)
    if not moved:
        return 0
    with open(out_dir / FAILED, "a") as f:
        for r in moved:
            f.write(json.dumps(r, sort_keys=True) + "\n")
        f.flush()
        os.fsync(f.fileno())
    tmp = out_dir / (RESULTS + ".tmp")
    with open(tmp, "w") as f:
        for r in keep:
            f.write(json.dumps(r, sort_keys=True) + "\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, out_dir / RESULTS)
    _fsync_dir(out_dir)
    return len(moved)


class _Lock:
    """An exclusive, non-blocking ``flock`` on ``DIR/.lock`` (released by the kernel on death)."""

    def __init__(self, out_dir: Path):
        self.path = out_dir / LOCK
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(self.fd, 64, 0).decode(errors="replace").strip() or "?"
            os.close(self.fd)
            raise BatchLockedError(f"{out_dir}: another jaxcuts batch run (pid {holder}) is using this "
                                   f"directory; wait for it or use another --out") from None
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, f"{os.getpid()}\n".encode(), 0)

    def release(self):
        try:
            os.ftruncate(self.fd, 0)
        finally:
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)


def _save_images(out_dir: Path, job: dict, images: dict) -> dict:
    """EXR (with 2-D maps as extra channels, stats in the header) and a PNG preview; npy without
    OpenEXR."""
    d = out_dir / "images"
    d.mkdir(exist_ok=True)
    stem = f"{job['scene_name']}_{job['params']['method']}_{job['job_id']}"
    written = {}
    try:
        from ._io import write_exr, write_png
    except ImportError:
        write_exr = write_png = None
    try:
        if write_exr is None:
            raise ImportError
        p = write_exr(d / f"{stem}.exr", images["image"], channels=images["channels"],
                      metadata=images["metadata"])
        written["exr"] = str(p.relative_to(out_dir))
        written["png"] = str(write_png(d / f"{stem}.png", images["image"]).relative_to(out_dir))
    except ImportError:
        tmp = d / f"{stem}.tmp.npy"
        np.save(tmp, images["image"])
        os.replace(tmp, d / f"{stem}.npy")
        written["npy"] = f"images/{stem}.npy"
    return written


# ------------------------------------------------------------------------------------------------
# Engines
# ------------------------------------------------------------------------------------------------

@contextlib.contextmanager
def _sigint_ignored():
    """Ignore SIGINT while worker processes are created: an ignored disposition is inherited across
    fork and exec (a handler or a blocked mask is not, through multiprocessing's spawn), and a Python
    started with SIGINT ignored keeps ignoring it, so workers never see a terminal's Ctrl-C, not
    even before their initialiser runs; the runner alone decides. A Ctrl-C during the window
    itself is lost (milliseconds for the local pool; the start of a LocalCluster for Dask)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


class _Crash(Exception):
    """A worker died while the job may have been running on it."""


class _InlineEngine:
    name = "inline"
    capacity = 1

    def submit(self, job):
        f: cf.Future = cf.Future()
        f.set_result(run_job(job))
        return f

    def wait(self, futures, timeout, all_completed=False):
        return set(futures)

    def outcome(self, fut):
        return fut.result()

    def restart(self):  # pragma: no cover - nothing to restart
        pass

    def close(self, abandon: bool, pending=()):
        pass


class _LocalEngine:
    name = "local"

    def __init__(self, workers: int):
        import multiprocessing

        self.capacity = workers
        self.env = _worker_env(workers)
        self._ctx = multiprocessing.get_context("spawn")
        self._new_pool()

    def _new_pool(self):
        self.pool = cf.ProcessPoolExecutor(max_workers=self.capacity, mp_context=self._ctx,
                                           initializer=_worker_init, initargs=(self.env, os.getpid()))

    def submit(self, job):
        with _sigint_ignored():  # the pool spawns its workers inside submit()
            return self.pool.submit(run_job, job)

    def wait(self, futures, timeout, all_completed=False):
        done, _ = cf.wait(futures, timeout=timeout,
                          return_when=cf.ALL_COMPLETED if all_completed else cf.FIRST_COMPLETED)
        return done

    def outcome(self, fut):
        from concurrent.futures.process import BrokenProcessPool

        try:
            return fut.result()
        except BrokenProcessPool as e:
            raise _Crash(f"worker process died ({e})") from None

    def restart(self):
        self.close(abandon=True)
        self._new_pool()

    def close(self, abandon: bool, pending=()):
        if abandon:
            procs = list(getattr(self.pool, "_processes", {}).values())
            for p in procs:
                try:
                    p.terminate()
                except Exception:  # pragma: no cover - already gone
                    pass
            self.pool.shutdown(wait=True, cancel_futures=True)
            for p in procs:
                p.join(5)
        else:
            self.pool.shutdown(wait=True)


class _DaskEngine:
    name = "dask"

    def __init__(self, workers: int, scheduler: str | None):
        try:
            import dask
            from distributed import Client, LocalCluster
        except ImportError:
            raise SweepError("engine 'dask' needs dask[distributed]: pip install 'dask[distributed]'") from None
        self._cfg = dask.config.set({"distributed.worker.multiprocessing-method": "spawn"})
        self.cluster = None
        if scheduler:
            self.client = Client(scheduler, timeout="30s")
        else:
            import logging

            env = _worker_env(workers)
            with _sigint_ignored():  # the nannies spawn their workers while the cluster starts
                self.cluster = LocalCluster(n_workers=workers, processes=True, threads_per_worker=1,
                                            host="127.0.0.1", dashboard_address=None, env=env,
                                            silence_logs=logging.ERROR)
                self.client = Client(self.cluster)
            self.client.run(_dask_worker_init, env)
        self.capacity = 1 << 30  # the scheduler queues; submitting all lets a cluster scale up

    def submit(self, job):
        return self.client.submit(run_job, job, key=f"jaxcuts-{job['job_id']}-{os.urandom(4).hex()}",
                                  pure=False)

    def wait(self, futures, timeout, all_completed=False):
        from distributed import wait

        try:
            wait(futures, timeout=timeout, return_when="ALL_COMPLETED" if all_completed else "FIRST_COMPLETED")
        except (TimeoutError, cf.TimeoutError):
            pass
        return {f for f in futures if f.done()}

    def outcome(self, fut):
        from distributed import KilledWorker

        try:
            return fut.result()
        except KilledWorker as e:
            raise SweepError(f"KilledWorker: dask workers died running this job ({e})") from None

    def restart(self):  # pragma: no cover - dask reschedules by itself
        pass

    def close(self, abandon: bool, pending=()):
        try:
            if abandon and pending:
                self.client.cancel(list(pending))
            self.client.close(timeout=10)
            if self.cluster is not None:
                self.cluster.close(timeout=10)
        finally:
            self._cfg.__exit__(None, None, None)


def _make_engine(engine: str, workers: int, scheduler: str | None):
    if engine == "auto":
        engine = "dask" if scheduler else "local"
    if engine == "local":
        if scheduler:
            raise SweepError("--scheduler needs --engine dask")
        return _LocalEngine(workers)
    if engine == "dask":
        return _DaskEngine(workers, scheduler)
    if engine == "inline":
        return _InlineEngine()
    raise SweepError(f"engine: expected auto, local, dask or inline, got {engine!r}")


# ------------------------------------------------------------------------------------------------
# The runner
# ------------------------------------------------------------------------------------------------

def select_jobs(jobs: list[dict], only: dict | None) -> list[dict]:
    """Jobs whose parameters take one of the given values: ``only = {"method": ["exact"],
    "scene": ["cornell"], "overrides.light.vpl.photons": ["100"]}`` (values compared as text;
    ``scene`` is the scene's name)."""
    if not only:
        return jobs

    def value(job, key):
        if key == "scene":
            return job["scene_name"]
        head, _, rest = key.partition(".")
        if head in ("overrides", "options") and rest:
            return (job["params"].get(head) or {}).get(rest)
        if key not in job["params"]:
            raise SweepError(f"only: unknown key {key!r} (use a job parameter, 'scene', or 'overrides.KEY')")
        return job["params"][key]

    wanted = {k: {str(v) for v in (vals if isinstance(vals, (list, tuple, set)) else [vals])}
              for k, vals in only.items()}
    return [j for j in jobs if all(str(value(j, k)) in vs for k, vs in wanted.items())]


def run_sweep(sweep_path, out_dir, *, workers: int = 1, scheduler: str | None = None,
              engine: str = "auto", progress: bool = True, retry_failed: bool = False,
              only: dict | None = None) -> dict:
    """Run the jobs of a sweep that have no row in ``DIR/results.jsonl`` yet.

    **Arguments:**

    - `sweep_path`: the sweep TOML (see the module docstring).
    - `out_dir`: the output directory (created); holds ``results.jsonl``, ``images/``, ``.lock``.
    - `workers`: worker processes (local pool or LocalCluster).
    - `scheduler`: address of an existing Dask scheduler (``tcp://host:port``).
    - `engine`: ``"auto"``, ``"local"``, ``"dask"`` or ``"inline"``.
    - `progress`: a tqdm bar across jobs on stderr.
    - `retry_failed`: rerun jobs whose row has ``status = "error"`` (their old rows move to
      ``failed.jsonl``).
    - `only`: run a subset (see `select_jobs`); job ids do not change, so a later full run
      skips what the subset finished.

    **Returns:** a summary dict: ``jobs`` (in the sweep), ``already_done``, ``submitted``, ``ok``,
    ``failed`` (this run), ``remaining``, ``interrupted`` (the signal's name or ``None``),
    ``elapsed_s``, ``jobs_per_s``, ``message``, ``results`` (the path), ``engine``, ``workers``.

    Raises `SweepError` for a broken sweep file and `BatchLockedError` when another run holds
    the directory.
    """
    stop: dict = {"signal": None}

    def on_signal(signum, frame):
        if stop["signal"] is None:
            stop["signal"] = signal.Signals(signum).name
        else:  # a second interrupt while shutting down: give up at once
            raise KeyboardInterrupt

    old_handlers: dict = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old_handlers[sig] = signal.signal(sig, on_signal)
    try:
        return _run(stop, sweep_path, out_dir, workers=workers, scheduler=scheduler, engine=engine,
                    progress=progress, retry_failed=retry_failed, only=only)
    finally:
        for sig, h in old_handlers.items():
            signal.signal(sig, h)


def _run(stop: dict, sweep_path, out_dir, *, workers, scheduler, engine, progress, retry_failed, only) -> dict:
    t_start = time.perf_counter()
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise SweepError(f"workers: must be a positive integer, got {workers!r}")
    sweep = load_sweep(sweep_path)
    sweep["jobs"] = select_jobs(sweep["jobs"], only)
    if not sweep["jobs"]:
        raise SweepError(f"only: no job of {sweep['path']} matches {only}")
    base = str(Path(sweep["path"]).parent)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    lock = _Lock(out)
    writer = None
    eng = None
    bar = None
    ok = failed = submitted = 0
    try:
        ids = {j["job_id"] for j in sweep["jobs"]}
        read_results(out, repair=True)
        if retry_failed:
            _drop_failed(out, ids)
        rows = read_results(out)
        done = {r["job_id"] for r in rows}
        todo = collections.deque(j for j in sweep["jobs"] if j["job_id"] not in done)
        already = len(sweep["jobs"]) - len(todo)
        writer = _ResultsWriter(out, done)
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=len(sweep["jobs"]), initial=already, unit="job", desc=sweep["name"],
                       dynamic_ncols=True, file=sys.stderr)
        crashes: collections.Counter = collections.Counter()

        def finish(job, result):
            nonlocal ok, failed
            row = result["row"]
            if stop["signal"] is not None and row["status"] != "ok":
                return  # an error seen while stopping may be an artefact of the interrupt
            row["sweep"] = sweep["name"]
            if crashes[job["job_id"]]:
                row["worker_crashes"] = crashes[job["job_id"]]
            if result.get("images") is not None:
                try:
                    row["images"] = _save_images(out, job, result["images"])
                except OSError as e:
                    row["images"] = None
                    row["images_error"] = str(e)
            if writer.append(row):
                if row["status"] == "ok":
                    ok += 1
                else:
                    failed += 1
                if bar is not None:
                    bar.update(1)
                    if failed:
                        bar.set_postfix(failed=failed)

        def error_result(job, msg):
            from . import __version__

            return dict(images=None, row=dict(
                job_id=job["job_id"], status="error", scene_name=job["scene_name"],
                method=job["params"]["method"], params=job["params"], jaxcuts_version=__version__,
                error=msg, traceback=None, stats=None, accuracy=None, finished_at=_now()))

        if todo and stop["signal"] is None:
            eng = _make_engine(engine, workers, scheduler)
            inflight: dict = {}
            while (todo or inflight) and stop["signal"] is None:
                while todo and len(inflight) < eng.capacity and stop["signal"] is None:
                    job = todo.popleft()
                    payload = dict(job, target=_resolve_ref(job["params"]["scene"], sweep["scenes"][job["scene_name"]]["kind"], base),
                                   kind=sweep["scenes"][job["scene_name"]]["kind"])
                    inflight[eng.submit(payload)] = job
                    submitted += 1
                for fut in eng.wait(list(inflight), 0.2):
                    job = inflight.pop(fut)
                    try:
                        finish(job, eng.outcome(fut))
                    except _Crash as e:
                        # Let every in-flight job settle, then blame them all once.
                        settled = eng.wait(list(inflight), 30, all_completed=True) if inflight else set()
                        suspects = [(job, str(e))]
                        for f2 in list(settled):
                            j2 = inflight.pop(f2)
                            try:
                                finish(j2, eng.outcome(f2))
                            except _Crash as e2:
                                suspects.append((j2, str(e2)))
                        for j2 in inflight.values():  # still running on a broken pool: requeue
                            suspects.append((j2, str(e)))
                        inflight.clear()
                        for j2, msg in reversed(suspects):
                            crashes[j2["job_id"]] += 1
                            if crashes[j2["job_id"]] >= 2:
                                finish(j2, error_result(j2, f"WorkerCrash: the worker process died twice while this job was in flight ({msg})"))
                            else:
                                todo.appendleft(j2)
                        eng.restart()
                        break
                    except Exception as e:  # the engine could not run it (e.g. KilledWorker)
                        finish(job, error_result(job, f"{type(e).__name__}: {e}"))
            if stop["signal"] is not None:
                # Keep what has already finished; abandon the rest.
                for fut in [f for f in inflight if f.done()]:
                    try:
                        finish(inflight.pop(fut), eng.outcome(fut))
                    except Exception:
                        pass
            eng.close(abandon=stop["signal"] is not None, pending=list(inflight))
            eng = None
    finally:
        if eng is not None:  # an exception or a second interrupt: do not leave workers behind
            try:
                eng.close(abandon=True)
            except BaseException:
                pass
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
        lock.release()
    finished = len(writer.written & ids)
    remaining = len(sweep["jobs"]) - finished
    elapsed = time.perf_counter() - t_start
    if stop["signal"]:
        message = (f"jaxcuts batch: interrupted ({stop['signal']}): {finished} of {len(sweep['jobs'])} jobs "
                   f"finished ({ok + failed} in this run), {remaining} left; run the same command again "
                   f"to resume (results in {out / RESULTS})")
    else:
        message = (f"jaxcuts batch: {finished} of {len(sweep['jobs'])} jobs finished ({ok} ok, {failed} failed "
                   f"in this run, {already} already done) in {elapsed:.1f} s; results in {out / RESULTS}")
    return dict(sweep=sweep["name"], jobs=len(sweep["jobs"]), already_done=already, submitted=submitted,
                ok=ok, failed=failed, remaining=remaining, interrupted=stop["signal"], elapsed_s=elapsed,
                jobs_per_s=(ok + failed) / elapsed if elapsed > 0 else 0.0, message=message,
                results=str(out / RESULTS), engine=(engine if engine != "auto" else ("dask" if scheduler else "local")),
                workers=workers)


# ------------------------------------------------------------------------------------------------
# Command line: `jaxcuts batch SWEEP --out DIR [--workers N] [--scheduler ADDR] [--engine E] [--retry-failed]`
# ------------------------------------------------------------------------------------------------

def cli_setup(p) -> None:
    """Add the options of ``jaxcuts batch`` to an argparse (sub)parser."""
    p.add_argument("sweep", help="sweep file (TOML)")
    p.add_argument("--out", "-o", required=True, help="output directory (results.jsonl, images/)")
    p.add_argument("--workers", "-j", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--scheduler", help="address of an existing Dask scheduler (tcp://host:port)")
    p.add_argument("--engine", choices=("auto", "local", "dask", "inline"), default="auto",
                   help="local process pool (default), Dask distributed, or inline (debugging)")
    p.add_argument("--retry-failed", action="store_true", help="rerun jobs whose rows record an error")
    p.add_argument("--only", action="append", default=[], metavar="KEY=V1[,V2]",
                   help="run only jobs with these values, e.g. --only method=exact,lightcuts --only scene=cornell")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")


def cli_main(args) -> int:
    """Run ``jaxcuts batch`` from parsed arguments. Returns the exit status: 0 when every job ran
    (failed jobs included: they are recorded), 1 when another run holds DIR, 2 for a broken sweep,
    128 + signal (130 for SIGINT) when interrupted. Prints one line at the end, no traceback."""
    only: dict = {}
    for item in getattr(args, "only", None) or []:
        key, sep, vals = item.partition("=")
        if not sep or not key:
            raise SweepError(f"--only: expected KEY=VALUE[,VALUE...], got {item!r}")
        only.setdefault(key.strip(), []).extend(v.strip() for v in vals.split(","))
    try:
        summary = run_sweep(args.sweep, args.out, workers=args.workers, scheduler=args.scheduler,
                            engine=args.engine, progress=not args.quiet, retry_failed=args.retry_failed,
                            only=only or None)
    except BatchLockedError as e:
        print(f"jaxcuts: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"jaxcuts batch: interrupted; finished rows are kept in {Path(args.out) / RESULTS}; run "
              f"the same command again to resume", file=sys.stderr)
        return 130
    print(summary["message"], file=sys.stderr)
    if summary["interrupted"]:
        return 128 + int(getattr(signal, summary["interrupted"]))
    return 0


def main(argv=None) -> int:
    """``python -m jaxcuts._batch SWEEP --out DIR ...`` (the same as ``jaxcuts batch``)."""
    import argparse

    p = argparse.ArgumentParser(prog="jaxcuts batch", description="Run a parameter sweep (resumable).")
    cli_setup(p)
    args = p.parse_args(argv)
    try:
        return cli_main(args)
    except SceneError as e:
        print(f"jaxcuts: error: {str(e).splitlines()[0]}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    # Delegate to the imported module so that pickled jobs name `jaxcuts._batch.run_job`, not `__main__`.
    from jaxcuts._batch import main as _main

    sys.exit(_main())
