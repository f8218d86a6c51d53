"""Scenes: meshes, materials, the pinhole camera and the container that ties them to lights.

Everything here is plain numpy on the way in and out (docs/design.md §6-7). A `Scene` also carries
caches (Embree scene, light tree, compiled functions) so that a second render of the same scene
with other parameters rebuilds nothing; the caches are keyed by what they depend on.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from typing import Any

import numpy as np

from ._errors import SceneError  # noqa: F401  (re-exported: jaxcuts.SceneError)


def _fail(field: str, msg: str, source: str | None = None) -> SceneError:
    where = f"{source}: " if source else ""
    return SceneError(f"{where}{field}: {msg}")


def _rgb(value: Any, field: str, *, source: str | None = None, allow_zero: bool = True) -> np.ndarray:
    """A non-negative finite RGB triple (a scalar is broadcast to grey)."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise _fail(field, f"expected a number or an RGB triple, got {value!r}", source) from None
    if arr.ndim == 0:
        arr = np.repeat(arr, 3)
    if arr.shape != (3,):
        raise _fail(field, f"expected an RGB triple, got shape {arr.shape}", source)
    if not np.all(np.isfinite(arr)):
        raise _fail(field, f"values must be finite, got {arr.tolist()}", source)
    if np.any(arr < 0):
        raise _fail(field, f"values must be non-negative, got {arr.tolist()}", source)
    return arr.astype(np.float32)


@dataclasses.dataclass(frozen=True)
class Diffuse:
    """Lambertian reflector: ``f = albedo / pi``."""

    albedo: tuple[float, float, float] = (0.8, 0.8, 0.8)

    def __post_init__(self):
        a = _rgb(self.albedo, "albedo")
        if np.any(a > 1):
            raise _fail("albedo", f"must be in [0, 1] (energy conservation), got {a.tolist()}")
        object.__setattr__(self, "albedo", tuple(float(x) for x in a))


@dataclasses.dataclass(frozen=True)
class BlinnPhong:
    """Diffuse plus a normalised Blinn-Phong lobe (docs/design.md §1).

    ``f = albedo/pi + specular * (exponent + 8) / (8 pi) * max(0, n.h)^exponent``.
    """

    albedo: tuple[float, float, float] = (0.5, 0.5, 0.5)
    specular: tuple[float, float, float] = (0.3, 0.3, 0.3)
    exponent: float = 32.0

    def __post_init__(self):
        a = _rgb(self.albedo, "albedo")
        s = _rgb(self.specular, "specular")
        if np.any(a > 1) or np.any(s > 1):
            raise _fail("albedo/specular", "must be in [0, 1]")
        e = float(self.exponent)
        if not (math.isfinite(e) and 0 <= e <= 1e5):
            raise _fail("exponent", f"must be a finite number in [0, 1e5], got {self.exponent!r}")
        object.__setattr__(self, "albedo", tuple(float(x) for x in a))
        object.__setattr__(self, "specular", tuple(float(x) for x in s))
        object.__setattr__(self, "exponent", e)


Material = Diffuse | BlinnPhong


@dataclasses.dataclass(frozen=True)
class MaterialTable:
    """Materials as flat arrays indexed by material id (what the JAX kernels consume).

    A diffuse material has ``specular = 0`` and ``exponent = 0``; ``glossy`` marks BlinnPhong.
    ``group`` is the material each entry belongs to: itself, except for a textured mesh's texel
    entries (`Mesh.texture`), which belong to the mesh's material. The paper's clustering asks for
    "the same material" by group, so a texture does not split its surface into one cluster per
    texel (docs/design.md §4).
    """

    albedo: np.ndarray  # (K, 3) float32
    specular: np.ndarray  # (K, 3) float32
    exponent: np.ndarray  # (K,) float32
    glossy: np.ndarray  # (K,) bool
    group: np.ndarray | None = None  # (K,) int32; None: every entry its own group

    def __post_init__(self):
        if self.group is None:
            object.__setattr__(self, "group", np.arange(len(self.exponent), dtype=np.int32))

    @staticmethod
    def from_materials(materials: list[Material]) -> "MaterialTable":
        k = len(materials)
        albedo = np.zeros((k, 3), np.float32)
        specular = np.zeros((k, 3), np.float32)
        exponent = np.zeros((k,), np.float32)
        glossy = np.zeros((k,), bool)
        for i, m in enumerate(materials):
            albedo[i] = m.albedo
            if isinstance(m, BlinnPhong):
                specular[i] = m.specular
                exponent[i] = m.exponent
                glossy[i] = bool(np.any(specular[i] > 0))
        return MaterialTable(albedo, specular, exponent, glossy)


class Mesh:
    """A triangle mesh with one material.

    **Arguments:**

    - `vertices`: `(V, 3)` positions.
    - `faces`: `(F, 3)` vertex indices.
    - `material`: a `Diffuse` or `BlinnPhong`.
    - `normals`: optional `(V, 3)` per-vertex shading normals (interpolated); geometric normals
      are used when absent.
    - `name`: for messages.
    - `texture`, `uv`: optional `(H, W, 3)` albedo texels in [0, 1] and `(V, 2)` texture
      coordinates: the albedo at a hit is the texel under its interpolated ``(u, v)`` (nearest
      texel, wrapping; row 0 at ``v = 0``, Mitsuba's bitmap convention), replacing the material's
      albedo (docs/design.md §9). Each texel is a diffuse entry of the scene's
      material table, so every renderer reads it as it reads any material.

    NaN/inf vertices are an error; degenerate (zero-area) triangles are dropped with a warning.
    """

    def __init__(self, vertices, faces, material: Material | None = None, normals=None,
                 name: str = "mesh", source: str | None = None, *, texture=None, uv=None):
        self.name = name
        field = f"mesh {name!r}"
        try:
            v = np.asarray(vertices, dtype=np.float64)
            f = np.asarray(faces)
        except (TypeError, ValueError) as e:
            raise _fail(field, f"vertices/faces are not numeric arrays ({e})", source) from None
        if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
            raise _fail(field, f"vertices must have shape (V, 3), got {v.shape}", source)
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise _fail(field, f"faces must have shape (F, 3), got {f.shape}", source)
        if not np.issubdtype(f.dtype, np.integer):
            if not np.all(np.isfinite(f)) or np.any(f != np.round(f)):
                raise _fail(field, "faces must be integer vertex indices", source)
            f = f.astype(np.int64)
        if not np.all(np.isfinite(v)):
            bad = int(np.count_nonzero(~np.all(np.isfinite(v), axis=1)))
            raise _fail(field, f"{bad} vertices are NaN or infinite", source)
        if f.min() < 0 or f.max() >= len(v):
            raise _fail(field, f"face indices out of range [0, {len(v)})", source)
        tri = v[f]
        area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        scale = max(float(np.ptp(v, axis=0).max()), 1e-30)
        good = area2 > 1e-12 * scale * scale
        if not np.all(good):
            dropped = int(np.count_nonzero(~good))
            warnings.warn(f"{source + ': ' if source else ''}{field}: dropped {dropped} degenerate "
                          f"triangle(s)", stacklevel=2)
            f = f[good]
            if len(f) == 0:
                raise _fail(field, "every triangle is degenerate", source)
        self.vertices = v.astype(np.float32)
        self.faces = f.astype(np.int32)
        if normals is not None:
            nrm = np.asarray(normals, dtype=np.float64)
            if nrm.shape != v.shape or not np.all(np.isfinite(nrm)):
                raise _fail(field, "normals must be finite and shaped like vertices", source)
            length = np.linalg.norm(nrm, axis=1, keepdims=True)
            nrm = np.where(length > 0, nrm / np.maximum(length, 1e-30), 0.0)
            self.normals = nrm.astype(np.float32)
        else:
            self.normals = None
        self.material = material if material is not None else Diffuse()
        if not isinstance(self.material, (Diffuse, BlinnPhong)):
            raise _fail(field, f"material must be Diffuse or BlinnPhong, got {type(material).__name__}",
                        source)
        self.texture = self.uv = None
        if (texture is None) != (uv is None):
            raise _fail(field, "texture and uv go together", source)
        if texture is not None:
            tex = np.asarray(texture, dtype=np.float32)
            coords = np.asarray(uv, dtype=np.float32)
            if tex.ndim != 3 or tex.shape[2] != 3 or tex.size == 0 or not np.all(np.isfinite(tex)) \
                    or tex.min() < 0 or tex.max() > 1:
                raise _fail(field, "texture must be (H, W, 3) texels in [0, 1]", source)
            if coords.shape != (len(v), 2) or not np.all(np.isfinite(coords)):
                raise _fail(field, f"uv must be finite and shaped ({len(v)}, 2)", source)
            self.texture, self.uv = tex, coords

    @property
    def triangles(self) -> np.ndarray:
        """`(F, 3, 3)` float32 triangle corners."""
        return self.vertices[self.faces]

    def __repr__(self):
        return f"Mesh({self.name!r}, {len(self.vertices)} vertices, {len(self.faces)} faces)"


@dataclasses.dataclass(frozen=True)
class Camera:
    """A pinhole camera. `fov_deg` is the vertical field of view; pixel (0, 0) is the top-left."""

    eye: tuple[float, float, float] = (0.0, 1.0, 5.0)
    target: tuple[float, float, float] = (0.0, 1.0, 0.0)
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    fov_deg: float = 60.0
    width: int = 640
    height: int = 480

    def __post_init__(self):
        for name in ("eye", "target", "up"):
            val = np.asarray(getattr(self, name), dtype=np.float64)
            if val.shape != (3,) or not np.all(np.isfinite(val)):
                raise _fail(f"camera.{name}", f"must be a finite 3-vector, got {getattr(self, name)!r}")
            object.__setattr__(self, name, tuple(float(x) for x in val))
        if not (0 < float(self.fov_deg) < 180):
            raise _fail("camera.fov_deg", f"must be in (0, 180), got {self.fov_deg!r}")
        for name in ("width", "height"):
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or not 1 <= val <= 16384:
                raise _fail(f"camera.{name}", f"must be an integer in [1, 16384], got {val!r}")
            object.__setattr__(self, name, int(val))
        forward = np.subtract(self.target, self.eye)
        if np.linalg.norm(forward) == 0:
            raise _fail("camera.target", "must differ from camera.eye")
        if np.linalg.norm(np.cross(forward, self.up)) < 1e-9 * np.linalg.norm(forward) * np.linalg.norm(self.up):
            raise _fail("camera.up", "must not be parallel to the viewing direction")

    def with_resolution(self, width: int | None = None, height: int | None = None) -> "Camera":
        return dataclasses.replace(self, width=self.width if width is None else width,
                                   height=self.height if height is None else height)

    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Orthonormal (right, up, forward) of the camera."""
        fwd = np.subtract(self.target, self.eye).astype(np.float64)
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, self.up)
        right /= np.linalg.norm(right)
        up = np.cross(right, fwd)
        return right, up, fwd

    def generate_rays(self, spp: int = 1, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Camera rays for every pixel, `spp` per pixel, in scan order (pixel-major).

        With `spp == 1` the ray passes through the pixel centre. Otherwise the pixel is split into
        `ceil(sqrt(spp))^2` strata, `spp` of them are used (row-major), each jittered uniformly
        (seeded): a box filter. Returns origins and unit directions, `(H*W*spp, 3)` float32.
        """
        if not isinstance(spp, (int, np.integer)) or spp < 1:
            raise SceneError(f"spp: must be a positive integer, got {spp!r}")
        w, h = self.width, self.height
        if spp == 1:
            offsets = np.full((1, 2), 0.5)
            jitter = np.zeros((h * w, 1, 2))
            cell = 1.0
        else:
            side = math.ceil(math.sqrt(spp))
            cell = 1.0 / side
            k = np.arange(spp)
            offsets = np.stack([(k % side) * cell, (k // side) * cell], axis=1)
            rng = np.random.default_rng(seed)
            jitter = rng.random((h * w, spp, 2)) * cell
        ys, xs = np.mgrid[0:h, 0:w]
        base = np.stack([xs.ravel(), ys.ravel()], axis=1)[:, None, :].astype(np.float64)
        sample = base + offsets[None] + jitter  # (HW, spp, 2) in pixel units
        sample = sample.reshape(-1, 2)
        right, up, fwd = self.frame()
        tan_half = math.tan(math.radians(self.fov_deg) / 2)
        aspect = w / h
        sx = (2 * sample[:, 0] / w - 1) * tan_half * aspect
        sy = (1 - 2 * sample[:, 1] / h) * tan_half
        d = fwd[None] + sx[:, None] * right[None] + sy[:, None] * up[None]
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        o = np.broadcast_to(np.asarray(self.eye), d.shape)
        return o.astype(np.float32), d.astype(np.float32)


class Scene:
    """Meshes, lights and a camera: everything a render needs.

    **Arguments:**

    - `meshes`: list of `Mesh`.
    - `lights`: a `Lights` (point lights of the three kinds; see `jaxcuts.Lights`).
    - `camera`: a `Camera`.
    - `name`, `source`: for messages and statistics.
    - `environments`: what camera rays that miss see (`jaxcuts._background.EnvironmentMap`s; the
      loader adds one per environment light; default none: black).
    - `emitters`: the area emitters' surfaces that camera rays see (`jaxcuts._background.AreaEmitter`s,
      their radiance shown where a camera ray hits their emitting side; the loaders add one per
      area emitter; default none). They are not geometry: nothing else sees them.

    The scene caches derived structures (Embree scene, light tree, compiled search functions) in
    `scene.cache`; they are rebuilt only when what they depend on changes (seed of the tree, ...).
    """

    def __init__(self, meshes, lights, camera: Camera | None = None, name: str = "scene",
                 source: str | None = None, info: dict | None = None, *, environments=(), emitters=()):
        from ._lights import Lights

        self.environments = tuple(environments)
        self.emitters = tuple(emitters)
        self.name = name
        self.source = source
        meshes = list(meshes)
        if not meshes:
            raise _fail("meshes", "a scene needs at least one mesh", source)
        for m in meshes:
            if not isinstance(m, Mesh):
                raise _fail("meshes", f"expected Mesh objects, got {type(m).__name__}", source)
        self.meshes = meshes
        if not isinstance(lights, Lights):
            raise _fail("lights", f"expected a jaxcuts.Lights, got {type(lights).__name__}", source)
        if len(lights) == 0:
            raise _fail("lights", "the scene has no lights", source)
        self.lights = lights
        self.camera = camera if camera is not None else Camera()
        self.info = dict(info or {})
        self.cache: dict = {}
        # Materials are deduplicated by value so that ids are stable and compact.
        mats: list[Material] = []
        index: dict = {}
        self.mesh_material = []
        for m in meshes:
            if m.material not in index:
                index[m.material] = len(mats)
                mats.append(m.material)
            self.mesh_material.append(index[m.material])
        self.materials = mats
        table = MaterialTable.from_materials(mats)
        # A textured mesh's texels follow the materials, one diffuse entry each (Mesh.texture).
        self.texture_base = []
        rows = [table.albedo]
        groups = [table.group]
        start = len(mats)
        for m, base in zip(meshes, self.mesh_material):
            self.texture_base.append(start if m.texture is not None else -1)
            if m.texture is not None:
                texels = m.texture.shape[0] * m.texture.shape[1]
                rows.append(m.texture.reshape(-1, 3))
                groups.append(np.full(texels, base, np.int32))
                start += texels
        if start > len(mats):
            extra = start - len(mats)
            table = MaterialTable(np.concatenate(rows).astype(np.float32),
                                  np.concatenate([table.specular, np.zeros((extra, 3), np.float32)]),
                                  np.concatenate([table.exponent, np.zeros(extra, np.float32)]),
                                  np.concatenate([table.glossy, np.zeros(extra, bool)]),
                                  np.concatenate(groups))
        self.material_table = table
        self._geometry = None
        self._texels = None

    # -- geometry, concatenated once -------------------------------------------------------
    def geometry(self):
        """Concatenated triangles as (triangles (F,3,3) f32, material id per face (F,), vertex
        normals per corner (F,3,3) f32 or None)."""
        if self._geometry is None:
            tris, mat, nrm = [], [], []
            any_normals = any(m.normals is not None for m in self.meshes)
            for m, mid in zip(self.meshes, self.mesh_material):
                t = m.triangles
                tris.append(t)
                mat.append(np.full(len(t), mid, np.int32))
                if any_normals:
                    if m.normals is not None:
                        nrm.append(m.normals[m.faces])
                    else:
                        e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
                        g = np.cross(e1, e2)
                        g /= np.linalg.norm(g, axis=1, keepdims=True)
                        nrm.append(np.repeat(g[:, None, :], 3, axis=1))
            self._geometry = (np.concatenate(tris).astype(np.float32), np.concatenate(mat),
                              np.concatenate(nrm).astype(np.float32) if any_normals else None)
        return self._geometry

    def texel_material(self, prim: np.ndarray, u: np.ndarray, v: np.ndarray,
                       material: np.ndarray) -> np.ndarray:
        """`material` with each hit on a textured mesh replaced by its texel's material id.

        `prim`, `u`, `v`: the hits' triangles (indices into `geometry`) and barycentrics (Embree's:
        the point is ``(1 - u - v) p0 + u p1 + v p2``). Untextured scenes return `material`.
        """
        if all(b < 0 for b in self.texture_base):
            return material
        if self._texels is None:
            face_mesh = np.concatenate([np.full(len(m.faces), k, np.int32) for k, m in enumerate(self.meshes)])
            corner_uv = np.concatenate([m.uv[m.faces] if m.uv is not None else np.zeros((len(m.faces), 3, 2), np.float32)
                                        for m in self.meshes])
            dims = np.array([m.texture.shape[:2] if m.texture is not None else (1, 1) for m in self.meshes])
            self._texels = (face_mesh, corner_uv, np.asarray(self.texture_base, np.int64), dims)
        face_mesh, corner_uv, base, dims = self._texels
        k = face_mesh[prim]
        textured = (base[k] >= 0) & (material >= 0)
        if not np.any(textured):
            return material
        c = corner_uv[prim[textured]]
        w0 = (1 - u[textured] - v[textured])[:, None]
        st = w0 * c[:, 0] + u[textured][:, None] * c[:, 1] + v[textured][:, None] * c[:, 2]
        st = st - np.floor(st)  # wrap (Mitsuba's default "repeat")
        h, w = dims[k[textured], 0], dims[k[textured], 1]
        col = np.minimum((st[:, 0] * w).astype(np.int64), w - 1)
        row = np.minimum((st[:, 1] * h).astype(np.int64), h - 1)
        out = material.copy()
        out[textured] = (base[k[textured]] + row * w + col).astype(out.dtype)
        return out

    @property
    def num_triangles(self) -> int:
        return int(sum(len(m.faces) for m in self.meshes))

    @property
    def bbox(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds of the geometry (float64)."""
        lo = np.min([m.vertices.min(axis=0) for m in self.meshes], axis=0).astype(np.float64)
        hi = np.max([m.vertices.max(axis=0) for m in self.meshes], axis=0).astype(np.float64)
        return lo, hi

    @property
    def diagonal(self) -> float:
        lo, hi = self.bbox
        return float(np.linalg.norm(hi - lo))

    @property
    def ray_epsilon(self) -> float:
        """Shadow-ray offset, ``1e-4 * scene diagonal`` (docs/design.md §1)."""
        return 1e-4 * self.diagonal

    def with_camera(self, camera: Camera) -> "Scene":
        """A shallow copy with another camera that shares the geometry caches."""
        other = object.__new__(Scene)
        other.__dict__.update(self.__dict__)
        other.camera = camera
        return other

    def with_lights(self, lights) -> "Scene":
        """A shallow copy with other lights (light-dependent caches are dropped)."""
        other = object.__new__(Scene)
        other.__dict__.update(self.__dict__)
        other.lights = lights
        other.cache = {k: v for k, v in self.cache.items() if k == "embree"}
        return other

    def __repr__(self):
        return (f"Scene({self.name!r}, {self.num_triangles} triangles, {len(self.lights)} lights, "
                f"{self.camera.width}x{self.camera.height})")
