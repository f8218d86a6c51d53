"""The scene format's schema and the typed readers of its fields; ``--set`` style overrides.

Private to `jaxcuts._loader`, which documents the format (its module docstring) and builds scenes.
Every reader names the full field path (``light.2.count``) in its error, so a broken file gets a
one-line message; `_context` adds that path to errors raised deeper down (scene classes, samplers).
"""

from __future__ import annotations

import contextlib
import math
import tomllib
from typing import Any

import numpy as np

from ._scene import SceneError

_REQUIRED = object()

TOP_LEVEL = ("scene", "camera", "materials", "mesh", "light")
SCENE_FIELDS = ("name", "seed", "description")
CAMERA_FIELDS = ("eye", "target", "up", "fov_deg", "width", "height")
MATERIAL_FIELDS = {"diffuse": ("type", "albedo"),
                   "blinnphong": ("type", "albedo", "specular", "exponent")}
MESH_COMMON = ("material", "transform", "smooth", "name", "instances")
MESH_FIELDS = {
    "file": ("file", "materials", "material_map") + MESH_COMMON,
    "box": ("shape", "center", "size") + MESH_COMMON,
    "plane": ("shape", "center", "size", "normal", "subdivisions") + MESH_COMMON,
    "sphere": ("shape", "center", "radius", "segments", "rings") + MESH_COMMON,
    "cylinder": ("shape", "base", "axis", "radius", "height", "segments", "rings", "caps") + MESH_COMMON,
    "procedural": ("shape", "generator", "params", "transform", "smooth", "name"),
}
TRANSFORM_FIELDS = ("scale", "rotate_deg", "axis", "translate")
LIGHT_FIELDS = {
    "omni": ("type", "position", "intensity"),
    "oriented": ("type", "position", "normal", "intensity"),
    "directional": ("type", "direction", "irradiance"),
    "rectangle": ("type", "center", "edge_u", "edge_v", "radiance", "count", "two_sided", "seed"),
    "cylinder": ("type", "base", "axis", "radius", "height", "radiance", "count", "seed"),
    "sphere": ("type", "center", "radius", "radiance", "count", "seed"),
    "environment": ("type", "file", "sky", "count", "scale", "rotation_deg", "seed"),
    "vpl": ("type", "photons", "bounces", "clamp", "min_distance", "seed"),
    "mesh": ("type", "mesh", "groups", "radiance", "count", "two_sided", "seed"),
}
FIELDS = dict(top=TOP_LEVEL, scene=SCENE_FIELDS, camera=CAMERA_FIELDS, materials=MATERIAL_FIELDS,
              mesh=MESH_FIELDS, transform=TRANSFORM_FIELDS, light=LIGHT_FIELDS)

MAX_COUNT = 10_000_000  # samples per emitter / environment
MAX_PHOTONS = 50_000_000
MAX_BOUNCES = 64
MAX_TESSELLATION = 4096


class _Err(SceneError):
    """A loader error whose message already names its field (the file is added at the top)."""


def _one_line(msg: str) -> str:
    return " ".join(str(msg).split("\n")).strip()


@contextlib.contextmanager
def _context(field: str):
    """Prefix errors raised by the scene classes / light samplers with the entry they come from."""
    try:
        yield
    except _Err:
        raise
    except (SceneError, ValueError, TypeError, KeyError, OverflowError) as e:
        msg = _one_line(e.args[0] if isinstance(e, KeyError) and e.args else e)
        raise _Err(f"{field}: {msg}") from None


# ----------------------------------------------------------------------------------------------
# Typed field readers (each names the full field path in its error)
# ----------------------------------------------------------------------------------------------
def _check_fields(table, allowed, where: str, what: str = "field"):
    if not isinstance(table, dict):
        raise _Err(f"{where}: expected a table, got {type(table).__name__}")
    unknown = [k for k in table if k not in allowed]
    if unknown:
        raise _Err(f"{where}.{unknown[0]}: unknown {what} (allowed: {', '.join(allowed)})")


def _present(table: dict, key: str, where: str, default):
    if key in table:
        return True
    if default is _REQUIRED:
        raise _Err(f"{where}.{key}: missing required field")
    return False


def _number(table, key, where, *, default=_REQUIRED, lo=None, hi=None, lo_open=False, hi_open=False,
            integer=False):
    if not _present(table, key, where, default):
        return default
    val = table[key]
    kind = "an integer" if integer else "a number"
    if isinstance(val, bool) or not isinstance(val, (int, float)) or (integer and not isinstance(val, int)):
        raise _Err(f"{where}.{key}: expected {kind}, got {val!r}")
    if not math.isfinite(val):
        raise _Err(f"{where}.{key}: must be finite, got {val!r}")
    bad_lo = lo is not None and (val <= lo if lo_open else val < lo)
    bad_hi = hi is not None and (val >= hi if hi_open else val > hi)
    if bad_lo or bad_hi:
        left = "(" if lo_open else "["
        right = ")" if hi_open or hi is None else "]"
        rng = f"{left}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}{right}"
        raise _Err(f"{where}.{key}: must be in {rng}, got {val!r}")
    return val


def _numeric_array(val, key, where, tail: int | None = 3, *, allow_scalar=False) -> np.ndarray:
    """A float array whose last axis is `tail` (or a scalar, when allowed), every entry a number."""
    def flat(x):
        if isinstance(x, list):
            for y in x:
                yield from flat(y)
        else:
            yield x

    for x in flat(val):
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise _Err(f"{where}.{key}: expected numbers, got {x!r}")
    try:
        arr = np.asarray(val, dtype=np.float64)
    except ValueError:
        raise _Err(f"{where}.{key}: ragged array {val!r}") from None
    if arr.ndim == 0:
        if not allow_scalar:
            raise _Err(f"{where}.{key}: expected a {tail}-vector, got {val!r}")
    elif tail is not None and arr.shape[-1] != tail:
        raise _Err(f"{where}.{key}: expected {tail} components, got shape {list(arr.shape)}")
    if not np.all(np.isfinite(arr)):
        raise _Err(f"{where}.{key}: values must be finite")
    return arr


def _vector(table, key, where, *, default=_REQUIRED, n=3, nonzero=False, positive=False,
            allow_scalar=False, many=False):
    """A `n`-vector (``many``: also a list of them, returned as ``(k, n)``)."""
    if not _present(table, key, where, default):
        return None if default is None else np.asarray(default, np.float64)
    arr = _numeric_array(table[key], key, where, n, allow_scalar=allow_scalar)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.ndim > (2 if many else 1) or (arr.ndim == 2 and len(arr) == 0):
        raise _Err(f"{where}.{key}: expected a {n}-vector{' or a list of them' if many else ''}, "
                   f"got shape {list(arr.shape)}")
    if nonzero and np.any(np.linalg.norm(arr, axis=-1) < 1e-12):
        raise _Err(f"{where}.{key}: must be non-zero")
    if positive and np.any(arr <= 0):
        raise _Err(f"{where}.{key}: components must be positive, got {arr.tolist()}")
    return arr


def _rgb_field(table, key, where, *, default=_REQUIRED, per_row: bool = False):
    """A non-negative RGB (or grey number); with `per_row` also a list of RGB rows."""
    if not _present(table, key, where, default):
        return default
    arr = _numeric_array(table[key], key, where, None, allow_scalar=True)
    ok = arr.ndim == 0 or arr.shape == (3,) or (per_row and arr.ndim == 2 and arr.shape[1] == 3) \
        or (per_row and arr.ndim == 1)
    if not ok:
        raise _Err(f"{where}.{key}: expected a number or an RGB triple, got shape {list(arr.shape)}")
    if np.any(arr < 0):
        raise _Err(f"{where}.{key}: must be non-negative, got {table[key]!r}")
    return arr


def _string(table, key, where, *, default=_REQUIRED, choices=None):
    if not _present(table, key, where, default):
        return default
    val = table[key]
    if not isinstance(val, str):
        raise _Err(f"{where}.{key}: expected a string, got {val!r}")
    if choices is not None and val not in choices:
        raise _Err(f"{where}.{key}: unknown value {val!r} (allowed: {', '.join(choices)})")
    return val


def _boolean(table, key, where, *, default=_REQUIRED):
    if not _present(table, key, where, default):
        return default
    val = table[key]
    if not isinstance(val, bool):
        raise _Err(f"{where}.{key}: expected true or false, got {val!r}")
    return val


def _count(table, key, where, *, default=_REQUIRED, hi=MAX_COUNT, lo=1):
    return _number(table, key, where, default=default, lo=lo, hi=hi, integer=True)


# ----------------------------------------------------------------------------------------------
# Overrides
# ----------------------------------------------------------------------------------------------
def _parse_value(text: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text.strip()


def parse_overrides(overrides) -> list[tuple[str, Any]]:
    """Normalise overrides: a dict ``{path: value}`` (string values are parsed as TOML values) or a
    list of ``"path=value"`` strings. Returns ``[(path, value), ...]`` in order."""
    if overrides is None:
        return []
    out = []
    if isinstance(overrides, dict):
        for k, v in overrides.items():
            out.append((str(k).strip(), _parse_value(v) if isinstance(v, str) else v))
        return out
    if isinstance(overrides, str):
        overrides = [overrides]
    for item in overrides:
        if not isinstance(item, str) or "=" not in item:
            raise SceneError(f"override {item!r}: expected key=value")
        k, v = item.split("=", 1)
        if not k.strip():
            raise SceneError(f"override {item!r}: empty key")
        out.append((k.strip(), _parse_value(v.strip())))
    return out


_ALIASES = {"lights": "light", "meshes": "mesh", "material": "materials"}


def _select(entries: list, selector: str, key: str, what: str, type_keys: tuple[str, ...]) -> dict:
    if selector.lstrip("-").isdigit():
        i = int(selector)
        if not 0 <= i < len(entries):
            raise SceneError(f"override {key!r}: {what} index {i} out of range (the file has "
                             f"{len(entries)} {what} entr{'y' if len(entries) == 1 else 'ies'})")
        return entries[i]
    match = [e for e in entries if isinstance(e, dict) and any(e.get(t) == selector for t in type_keys)]
    if len(match) != 1:
        why = "no" if not match else f"{len(match)}"
        raise SceneError(f"override {key!r}: {why} {what} entries of type {selector!r} "
                         f"(select one by index)")
    return match[0]


def _table_fields(section: str, table: dict) -> tuple[str, ...] | None:
    """The allowed fields of an entry of `section` given its (current) type, or None if unknown."""
    if section == "light":
        return LIGHT_FIELDS.get(table.get("type"))
    if section == "mesh":
        if "file" in table and "shape" not in table:
            return MESH_FIELDS["file"]
        return MESH_FIELDS.get(table.get("shape"))
    return None


def apply_overrides(data: dict, overrides) -> dict:
    """Apply dotted-path overrides to a parsed scene dict in place (and return it)."""
    for key, value in parse_overrides(overrides):
        parts = key.split(".")
        if any(not p for p in parts):
            raise SceneError(f"override {key!r}: empty path component")
        head = _ALIASES.get(parts[0], parts[0])
        if head in ("scene", "camera"):
            allowed = SCENE_FIELDS if head == "scene" else CAMERA_FIELDS
            if len(parts) != 2 or parts[1] not in allowed:
                raise SceneError(f"override {key!r}: unknown field (allowed: "
                                 f"{', '.join(head + '.' + a for a in allowed)})")
            data.setdefault(head, {})[parts[1]] = value
        elif head == "materials":
            if len(parts) != 3:
                raise SceneError(f"override {key!r}: expected materials.NAME.FIELD")
            allowed = sorted({f for fs in MATERIAL_FIELDS.values() for f in fs})
            if parts[2] not in allowed:
                raise SceneError(f"override {key!r}: unknown material field (allowed: {', '.join(allowed)})")
            mats = data.setdefault("materials", {})
            if not isinstance(mats, dict):
                raise SceneError(f"override {key!r}: materials is not a table")
            mats.setdefault(parts[1], {})[parts[2]] = value
        elif head in ("mesh", "light"):
            if len(parts) < 3:
                raise SceneError(f"override {key!r}: expected {head}.INDEX.FIELD or {head}.TYPE.FIELD")
            entries = data.get(head, [])
            if not isinstance(entries, list):
                raise SceneError(f"override {key!r}: {head} is not an array of tables")
            type_keys = ("type",) if head == "light" else ("shape", "generator")
            table = _select(entries, parts[1], key, head, type_keys)
            allowed = _table_fields(head, table)
            if allowed is not None and parts[2] not in allowed:
                raise SceneError(f"override {key!r}: unknown field {parts[2]!r} "
                                 f"(allowed: {', '.join(allowed)})")
            for p in parts[2:-1]:
                sub = table.setdefault(p, {})
                if not isinstance(sub, dict):
                    raise SceneError(f"override {key!r}: {p!r} is not a table")
                table = sub
            table[parts[-1]] = value
        else:
            raise SceneError(f"override {key!r}: unknown section {parts[0]!r} (allowed: "
                             f"{', '.join(TOP_LEVEL)})")
    return data
