"""Point lights of three kinds, as flat structure-of-arrays (docs/design.md §1).

| kind | `position` | `normal` | `intensity` |
| --- | --- | --- | --- |
| `OMNI` (0) | p | 0 | I (RGB) |
| `ORIENTED` (1) | p | m (unit emission normal) | I along m (cosine falloff) |
| `DIRECTIONAL` (2) | 0 | w (unit, from the scene towards the light) | irradiance E |

`origin` records where a light came from (explicit, area-light sample, environment direction or
VPL), for statistics only: the renderer treats every light by its kind alone.

`min_distance` (0: none) bounds a point light's geometric term: its ``1 / d^2`` becomes
``1 / max(d^2, min_distance^2)`` (docs/design.md §1, *the VPL bound*; `jaxcuts._radiometry`).
Instant radiosity sets it on its VPLs when asked (``light.vpl.min_distance``); any point light may
carry one.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ._errors import SceneError

OMNI, ORIENTED, DIRECTIONAL = 0, 1, 2
KIND_NAMES = ("omni", "oriented", "directional")
EXPLICIT, AREA, ENVIRONMENT, VPL = 0, 1, 2, 3
ORIGIN_NAMES = ("explicit", "area", "environment", "vpl")


def _array(value, shape_tail, field, dtype=np.float32):
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise SceneError(f"lights.{field}: not a numeric array") from None
    if arr.ndim == 1 and shape_tail == (3,) and arr.shape == (3,):
        arr = arr[None]
    if arr.shape[1:] != shape_tail:
        raise SceneError(f"lights.{field}: expected shape (N, {', '.join(map(str, shape_tail))}), "
                         f"got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise SceneError(f"lights.{field}: contains NaN or infinite values")
    return arr.astype(dtype)


def _unit(value, field):
    arr = _array(value, (3,), field, np.float64)
    length = np.linalg.norm(arr, axis=1, keepdims=True)
    if np.any(length < 1e-12):
        raise SceneError(f"lights.{field}: zero-length direction")
    return (arr / length).astype(np.float32)


def _intensity(value, n, field):
    # A scalar or an RGB triple (3,) applies to every light; per-light greys are (N,) or (N, 1).
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise SceneError(f"lights.{field}: not a numeric array") from None
    if arr.ndim == 0:
        arr = np.full((n, 3), float(arr))
    elif arr.shape == (3,):
        arr = np.broadcast_to(arr, (n, 3))
    elif arr.ndim == 1 and arr.shape[0] == n:
        arr = np.repeat(arr[:, None], 3, axis=1)
    elif arr.ndim == 2 and arr.shape == (n, 1):
        arr = np.repeat(arr, 3, axis=1)
    arr = _array(arr, (3,), field, np.float64)
    if len(arr) != n:
        raise SceneError(f"lights.{field}: expected {n} rows, got {len(arr)}")
    if np.any(arr < 0):
        raise SceneError(f"lights.{field}: negative intensities are not allowed")
    return arr.astype(np.float32)


@dataclasses.dataclass(frozen=True, eq=False)
class Lights:
    """A set of point lights (see the module docstring for the meaning of each field).

    Build with `Lights.omni`, `Lights.oriented`, `Lights.directional` and `Lights.concat`.
    """

    kind: np.ndarray  # (N,) int8
    position: np.ndarray  # (N, 3) float32
    normal: np.ndarray  # (N, 3) float32
    intensity: np.ndarray  # (N, 3) float32
    origin: np.ndarray  # (N,) int8
    min_distance: np.ndarray | None = None  # (N,) float32, 0 = unbounded; None: all 0

    def __post_init__(self):
        if self.min_distance is None:
            object.__setattr__(self, "min_distance", np.zeros(len(self.kind), np.float32))

    def __len__(self) -> int:
        return int(self.kind.shape[0])

    @staticmethod
    def empty() -> "Lights":
        z3 = np.zeros((0, 3), np.float32)
        return Lights(np.zeros(0, np.int8), z3, z3.copy(), z3.copy(), np.zeros(0, np.int8))

    @staticmethod
    def omni(positions, intensities, *, origin: int = EXPLICIT) -> "Lights":
        """Omni lights: ``I / d^2`` with no emission cosine."""
        p = _array(positions, (3,), "position")
        i = _intensity(intensities, len(p), "intensity")
        return Lights(np.full(len(p), OMNI, np.int8), p, np.zeros_like(p), i,
                      np.full(len(p), origin, np.int8))

    @staticmethod
    def oriented(positions, normals, intensities, *, origin: int = EXPLICIT) -> "Lights":
        """Oriented lights: ``max(0, -m.wi) I / d^2`` (a cosine emitter with normal m)."""
        p = _array(positions, (3,), "position")
        m = _unit(normals, "normal")
        if len(m) != len(p):
            raise SceneError(f"lights.normal: expected {len(p)} rows, got {len(m)}")
        i = _intensity(intensities, len(p), "intensity")
        return Lights(np.full(len(p), ORIENTED, np.int8), p, m, i, np.full(len(p), origin, np.int8))

    @staticmethod
    def directional(directions, irradiances, *, origin: int = EXPLICIT) -> "Lights":
        """Directional lights: irradiance E from unit direction w (towards the light)."""
        w = _unit(directions, "direction")
        e = _intensity(irradiances, len(w), "irradiance")
        return Lights(np.full(len(w), DIRECTIONAL, np.int8), np.zeros_like(w), w, e,
                      np.full(len(w), origin, np.int8))

    @staticmethod
    def concat(parts) -> "Lights":
        parts = [p for p in parts if p is not None]
        if not parts:
            return Lights.empty()
        return Lights(*(np.concatenate([getattr(p, f.name) for p in parts])
                        for f in dataclasses.fields(Lights)))

    def subset(self, index) -> "Lights":
        return Lights(*(getattr(self, f.name)[index] for f in dataclasses.fields(Lights)))

    def with_intensity(self, intensity) -> "Lights":
        return dataclasses.replace(self, intensity=np.asarray(intensity, np.float32))

    def with_min_distance(self, min_distance, where=None) -> "Lights":
        """A copy whose lights `where` (a bool mask or indices; default all) have the bound
        distance `min_distance` (a length >= 0, one value or one per selected light; 0 removes
        the bound). Directional lights have no distance: selecting one is an error."""
        sel = np.ones(len(self), bool) if where is None else np.zeros(len(self), bool)
        if where is not None:
            sel[where] = True
        value = _array(np.broadcast_to(np.asarray(min_distance, np.float64), (int(sel.sum()),)),
                       (), "min_distance") if sel.any() else np.zeros(0, np.float32)
        if np.any(value < 0):
            raise SceneError("lights.min_distance: must be >= 0")
        if np.any((value > 0) & (self.kind[sel] == DIRECTIONAL)):
            raise SceneError("lights.min_distance: directional lights have no distance to bound")
        out = self.min_distance.copy()
        out[sel] = value
        return dataclasses.replace(self, min_distance=out)

    @property
    def bounded(self) -> bool:
        """Whether any light has a bound distance (`min_distance` > 0)."""
        return bool(np.any(self.min_distance > 0))

    def counts(self) -> dict:
        """Numbers of lights by kind and by origin (for statistics)."""
        out = {f"kind_{name}": int(np.count_nonzero(self.kind == k)) for k, name in enumerate(KIND_NAMES)}
        out.update({f"origin_{name}": int(np.count_nonzero(self.origin == k))
                    for k, name in enumerate(ORIGIN_NAMES)})
        out["total"] = len(self)
        return out

    def __repr__(self):
        c = self.counts()
        return (f"Lights({len(self)}: {c['kind_omni']} omni, {c['kind_oriented']} oriented, "
                f"{c['kind_directional']} directional)")
