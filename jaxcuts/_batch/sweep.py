"""Sweep files: their format, parsing, and expansion into jobs with stable ids.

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
- ``grid_res`` defaults to the paper's 40 at every size, so a job names its grid; a plain
  `jaxcuts.render` takes a coarser one below 320x240 or 16,384 lights
  (`jaxcuts._spatial.method.default_grid_res`).
- ``save_images`` and the scene's label are not part of the identity: turning images on does not
  rerun finished jobs.
- A factory scene is called as ``fn(**overrides)`` (Python keyword names, not dotted keys).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import posixpath
import tomllib
from pathlib import Path
from typing import Any

from .._scene import SceneError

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
    from .._render import METHODS, check_options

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


def _read_toml(path: Path) -> dict:
    """The parsed sweep file, or a one-line `SweepError`."""
    src = str(path)
    if not path.is_file():
        raise SweepError(f"{src}: file not found")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise SweepError(f"{src}: not valid TOML ({e})") from None
    except UnicodeDecodeError:
        raise SweepError(f"{src}: not a UTF-8 text file") from None


def _grid_specs(grid, scenes: list[dict], defaults: dict, src: str) -> list[tuple[dict, dict, str]]:
    """``(scene, merged spec, "grid")`` for every scene and every point of the grid."""
    if not isinstance(grid, dict):
        raise SweepError(f"{src}: grid: expected a table of lists")
    points = _grid_points(grid, src)
    if any("scene" in g for g in points):
        raise SweepError(f"{src}: grid.scene: name scenes in [[scenes]]")
    return [(s, _merge(defaults, g), "grid") for s in scenes for g in points]


def _explicit_specs(explicit, scenes: list[dict], defaults: dict, src: str) -> list[tuple[dict, dict, str]]:
    """``(scene, merged spec, "jobs[i]")`` for each ``[[jobs]]`` entry: on its ``scene`` (a name
    or a path as written in ``[[scenes]]``), or on every scene."""
    by_name = {s["name"]: s for s in scenes}
    by_ref = {s["ref"]: s for s in scenes}
    if isinstance(explicit, dict):
        explicit = [explicit]
    specs = []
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
    return specs


def _job_specs(raw: dict, scenes: list[dict], src: str) -> list[tuple[dict, dict, str]]:
    """Expand the rest of a sweep file (``raw`` without ``name`` and ``scenes``) into
    ``(scene, merged spec, where)``: the grid's points, then the explicit jobs, each on top of
    the defaults; with neither, one job per scene from the defaults alone. Top-level job keys
    count as defaults."""
    grid = raw.pop("grid", None)
    explicit = raw.pop("jobs", None)
    defaults_tbl = raw.pop("defaults", {})
    if not isinstance(defaults_tbl, dict):
        raise SweepError(f"{src}: defaults: expected a table")
    defaults = _normalise_layer({**raw, **defaults_tbl}, "defaults", src)
    if "scene" in defaults:
        raise SweepError(f"{src}: defaults.scene: name scenes in [[scenes]]")
    specs: list[tuple[dict, dict, str]] = []
    if grid is not None:
        specs += _grid_specs(grid, scenes, defaults, src)
    if explicit is not None:
        specs += _explicit_specs(explicit, scenes, defaults, src)
    if grid is None and explicit is None:
        specs = [(s, defaults, "defaults") for s in scenes]
    return specs


def _unique_jobs(specs: list[tuple[dict, dict, str]], scenes: list[dict], src: str) -> list[dict]:
    """Canonical parameters and ids of the specs, scene-major (so a worker's scene cache is hit),
    the first of each `job_id` kept."""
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
    return jobs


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
    raw = _read_toml(path)
    name = raw.pop("name", path.stem)
    scenes = _scene_entries(raw.pop("scenes", None), src)
    jobs = _unique_jobs(_job_specs(raw, scenes, src), scenes, src)
    return dict(name=str(name), path=src, scenes={s["name"]: s for s in scenes}, jobs=jobs)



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
