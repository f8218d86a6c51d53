"""Mitsuba 3 scenes in and out (docs/design.md §9).

`from_mitsuba` reads a scene *through Mitsuba's own parser and objects* (``mi.load_file`` /
``mi.load_dict``, then ``scene.shapes()``, ``shape.bsdf()``, ``shape.emitter()``, the mesh buffers,
``sensor.world_transform()`` and each object's parameters from its ``traverse``), so every XML
feature Mitsuba resolves (``$param`` defaults, ``ref``, includes, ``to_world`` chains, obj / ply /
serialized files) is resolved the same way here. Each plugin category is a registry: a dict from
Mitsuba's class name to one small function; a class that is not there is the error, naming the
plugin and the shape. The table in docs/design.md is these dicts.

`to_mitsuba` goes the other way: a complete Mitsuba scene dict whose ``direct`` integrator
integrates docs/design.md §1's contribution table for the scene's point lights, so that
``mi.render(mi.load_dict(jc.to_mitsuba(scene)))`` and ``jc.render(scene, method="exact", spp>1)``
agree within Mitsuba's noise (tests/test_mitsuba.py measures it).

Mitsuba is an optional dependency (``pip install 'jaxcuts[mitsuba]'``), imported lazily. When no
Mitsuba variant is set yet, ``scalar_rgb`` is chosen (it needs no LLVM); a variant the caller set
is kept.
"""

from __future__ import annotations

import math
import time
import warnings
from pathlib import Path

import numpy as np

from . import _procedural as proc
from ._lights import DIRECTIONAL, ENVIRONMENT, OMNI, ORIENTED, Lights
from ._loader_fields import (LIGHT_FIELDS, MAX_BOUNCES, MAX_PHOTONS, _check_fields, _context, _count,
                             _Err, _one_line, apply_overrides, parse_overrides)
from ._scene import BlinnPhong, Diffuse, Mesh, Scene, SceneError

__all__ = ["from_mitsuba", "to_mitsuba", "load_mitsuba_file", "AREA_COUNT", "ENVIRONMENT_COUNT",
           "VPL_PHOTONS"]

AREA_COUNT = 1024  # default `light.area.count`: oriented lights over all area emitters together
ENVIRONMENT_COUNT = 1024  # default `light.environment.count`: directions per envmap / constant
VPL_PHOTONS = 10_000  # default `light.vpl.photons` unless the file's integrator is `direct`
TESSELLATION = 64  # segments around a tessellated sphere / disk / cylinder (rings: half of it)
SMOOTH_EXPONENT = 10_000.0  # Blinn-Phong exponent of a smooth (alpha = 0) plastic / conductor


# ----------------------------------------------------------------------------------------------
# Mitsuba itself
# ----------------------------------------------------------------------------------------------
def _mi():
    """The `mitsuba` module with a variant set (``scalar_rgb`` unless the caller chose one)."""
    try:
        import mitsuba as mi
    except ImportError:
        raise SceneError("Mitsuba 3 scenes need the mitsuba package: pip install 'jaxcuts[mitsuba]'") from None
    if mi.variant() is None:
        mi.set_variant("scalar_rgb")
    return mi


def _children(obj) -> dict:
    """The objects and values `obj` hands to Mitsuba's traversal, by name (one level deep)."""
    mi = _mi()

    class Put(mi.TraversalCallback):
        def __init__(self):
            super().__init__()
            self.items = {}

        def put(self, name, value, flags, cpptype=None):
            self.items[name] = value

    cb = Put()
    obj.traverse(cb)
    return cb.items


def _objects(obj) -> dict:
    mi = _mi()
    return {k: v for k, v in _children(obj).items() if isinstance(v, mi.Object)}


def _params(obj):
    return _mi().traverse(obj)


def _array(x) -> np.ndarray:
    return np.array(x, dtype=np.float64)


def _scalar(x) -> float:
    """A Mitsuba number (a Python float, or a one-entry JIT array in the llvm / cuda variants)."""
    return float(np.array(x, dtype=np.float64).ravel()[0])


def _matrix(t) -> np.ndarray:
    """A Mitsuba (scalar or JIT) 4x4 transform as a float64 numpy array."""
    m = np.array(t.matrix if hasattr(t, "matrix") else t, dtype=np.float64)
    return m.reshape(4, 4) if m.size == 16 else m.reshape(-1, 4, 4)[0]


def _name(obj, fallback: str) -> str:
    i = obj.id() if hasattr(obj, "id") else ""
    return i or fallback


def _one(e: BaseException) -> str:
    """A Mitsuba exception as one line, its ``[file.cpp:123]`` locations dropped."""
    import re

    return re.sub(r"\[[\w./]+\.(cpp|h):\d+\]\s*", "", _one_line(e))


# ----------------------------------------------------------------------------------------------
# Spectra and textures
# ----------------------------------------------------------------------------------------------
def _rgb_of(tex, what: str) -> np.ndarray:
    """A constant spectrum's RGB (``rgb`` / ``spectrum`` / a number). A texture is an error."""
    cls = tex.class_name()
    p = _params(tex)
    if "value" not in p:
        raise _Err(f"{what}: a {cls} is not supported here (only a constant rgb or number)")
    v = _array(p["value"]).ravel()
    return np.repeat(v, 3) if v.size == 1 else v[:3]


def _bitmap(tex, what: str) -> np.ndarray:
    """A ``bitmap`` texture's texels, ``(H, W, 3)`` float64 linear RGB, row 0 at ``v = 0``;
    bilinear ones upsampled so that a nearest-texel lookup stays within 1/8 texel of Mitsuba's."""
    p = _params(tex)
    data = _array(p["data"])
    if data.ndim == 2:
        data = data[..., None]
    data = data[..., :3] if data.shape[2] >= 3 else np.repeat(data[..., :1], 3, axis=2)
    to_uv = np.array(p["to_uv"].matrix, dtype=np.float64) if "to_uv" in p else np.eye(3)
    if not np.allclose(to_uv, np.eye(len(to_uv)), atol=1e-6):
        raise _Err(f"{what}: a bitmap with a to_uv transform is not supported")
    if not _looks_up_nearest(tex, data):
        factor = max(1, min(4, 512 // max(data.shape[:2])))
        if factor > 1:
            data = _bilinear_upsample(data, factor)
    return np.clip(data, 0.0, 1.0)


def _looks_up_nearest(tex, data: np.ndarray) -> bool:
    """Whether Mitsuba's own ``tex.eval`` returns the nearest texel (``filter_type`` "nearest",
    which the bitmap does not report): probed a quarter texel off a few texel centres."""
    mi = _mi()
    h, w = data.shape[:2]
    rng = np.random.default_rng(0)
    for _ in range(8):
        i, j = int(rng.integers(h)), int(rng.integers(w))
        si = mi.SurfaceInteraction3f()
        si.uv = mi.Point2f((j + 0.25) / w, (i + 0.75) / h)
        got = _array(tex.eval(si)).ravel()[:3]
        if not np.allclose(got, data[i, j, :3].ravel()[: got.size], atol=1e-5):
            return False
    return True


def _bilinear_upsample(img: np.ndarray, k: int) -> np.ndarray:
    """Mitsuba's bilinear lookup (texel centres at ``(i + 1/2) / n``, wrapping) sampled at the
    centres of a `k` times finer grid."""
    h, w = img.shape[:2]

    def axis(n):
        x = (np.arange(n * k) + 0.5) / k - 0.5
        i0 = np.floor(x).astype(np.int64)
        return i0 % n, (i0 + 1) % n, x - i0

    r0, r1, fr = axis(h)
    c0, c1, fc = axis(w)
    top = img[r0][:, c0] * (1 - fc)[None, :, None] + img[r0][:, c1] * fc[None, :, None]
    bot = img[r1][:, c0] * (1 - fc)[None, :, None] + img[r1][:, c1] * fc[None, :, None]
    return top * (1 - fr)[:, None, None] + bot * fr[:, None, None]


def _reflectance(tex, what: str):
    """``(albedo RGB, texture or None)`` of a reflectance: a constant, or a ``bitmap``."""
    if tex.class_name().startswith("BitmapTexture"):
        img = _bitmap(tex, what)
        return img.reshape(-1, 3).mean(axis=0), img
    return np.clip(_rgb_of(tex, what), 0.0, 1.0), None


# ----------------------------------------------------------------------------------------------
# BSDFs: class name -> (bsdf, where) -> (material, texture or None)
# ----------------------------------------------------------------------------------------------
def _f0_dielectric(eta: float) -> float:
    return ((eta - 1.0) / (eta + 1.0)) ** 2


def _exponent(alpha: float) -> float:
    """Beckmann roughness -> Blinn-Phong exponent ``2 / alpha^2 - 2`` (Walter et al. 2007,
    "Microfacet models for refraction"),
    at most `SMOOTH_EXPONENT` (a smooth surface, alpha = 0)."""
    if alpha <= 0:
        return SMOOTH_EXPONENT
    return float(min(SMOOTH_EXPONENT, max(0.0, 2.0 / (alpha * alpha) - 2.0)))


def _alpha(p) -> float:
    for key in ("alpha", "alpha.value"):
        if key in p:
            return float(np.mean(_array(p[key])))
    if "alpha_u.value" in p or "alpha_u" in p:  # anisotropic: the geometric mean
        au = float(np.mean(_array(p["alpha_u.value" if "alpha_u.value" in p else "alpha_u"])))
        av = float(np.mean(_array(p["alpha_v.value" if "alpha_v.value" in p else "alpha_v"])))
        return math.sqrt(au * av)
    return 0.1  # Mitsuba's default roughness


def _diffuse(b, where):
    albedo, tex = _reflectance(_objects(b)["reflectance"], f"{where}: reflectance")
    return Diffuse(albedo=tuple(albedo)), tex


def _plastic(b, where, rough: bool = False):
    p = _params(b)
    objs = _objects(b)
    albedo, tex = _reflectance(objs["diffuse_reflectance"], f"{where}: diffuse_reflectance")
    if tex is not None:
        raise _Err(f"{where}: a textured plastic is not supported (only diffuse takes a bitmap)")
    eta = float(np.mean(_array(p["eta"]))) if "eta" in p else 1.49
    spec_r = _rgb_of(objs["specular_reflectance"], f"{where}: specular_reflectance") \
        if "specular_reflectance" in objs else np.ones(3)
    f0 = _f0_dielectric(eta)
    return BlinnPhong(albedo=tuple(np.clip(albedo * (1 - f0), 0, 1)), specular=tuple(np.clip(f0 * spec_r, 0, 1)),
                      exponent=_exponent(_alpha(p) if rough else 0.0)), None


def _conductor(b, where, rough: bool = False):
    p = _params(b)
    objs = _objects(b)
    eta = _rgb_of(objs["eta"], f"{where}: eta") if "eta" in objs else np.zeros(3)
    k = _rgb_of(objs["k"], f"{where}: k") if "k" in objs else np.ones(3)
    spec_r = _rgb_of(objs["specular_reflectance"], f"{where}: specular_reflectance") \
        if "specular_reflectance" in objs else np.ones(3)
    f0 = ((eta - 1) ** 2 + k ** 2) / ((eta + 1) ** 2 + k ** 2)
    return BlinnPhong(albedo=(0.0, 0.0, 0.0), specular=tuple(np.clip(f0 * spec_r, 0, 1)),
                      exponent=_exponent(_alpha(p) if rough else 0.0)), None


def _twosided(b, where):
    objs = _objects(b)
    front, back = objs.get("brdf_0"), objs.get("brdf_1")
    if back is not None and front is not None and back.ptr != front.ptr and str(back) != str(front):
        raise _Err(f"{where}: a twosided BSDF with two different sides is not supported "
                   f"(jaxcuts surfaces are the same on both sides)")
    return _bsdf_of(front, where)


BSDFS = {
    "SmoothDiffuse": _diffuse,
    "TwoSidedBRDF": _twosided,
    "SmoothPlastic": _plastic,
    "RoughPlastic": lambda b, w: _plastic(b, w, rough=True),
    "SmoothConductor": _conductor,
    "RoughConductor": lambda b, w: _conductor(b, w, rough=True),
}


def _bsdf_of(b, where: str):
    cls = b.class_name()
    fn = BSDFS.get(cls)
    if fn is None:
        raise _Unsupported(f"{where}: BSDF {cls} is not supported (supported: diffuse, twosided, "
                           f"plastic, roughplastic, conductor, roughconductor; approximate=True or "
                           f"-D mitsuba.approximate=true substitutes its diffuse reflectance)", cls)
    return fn(b, where)


class _Unsupported(_Err):
    def __init__(self, msg, cls):
        super().__init__(msg)
        self.cls = cls


def _approximate(b, where: str, src: str):
    """Another BSDF's diffuse reflectance (``eval_diffuse_reflectance``-like: the first
    reflectance-like parameter), announced by a warning."""
    p = _params(b)
    albedo = None
    for key in ("reflectance.value", "diffuse_reflectance.value", "base_color.value", "brdf_0.reflectance.value"):
        if key in p:
            v = _array(p[key]).ravel()
            albedo = np.repeat(v, 3) if v.size == 1 else v[:3]
            break
    albedo = np.full(3, 0.5) if albedo is None else np.clip(albedo, 0, 1)
    warnings.warn(f"{src}: {where}: BSDF {b.class_name()} approximated by a diffuse of albedo "
                  f"{np.round(albedo, 4).tolist()}", stacklevel=4)
    return Diffuse(albedo=tuple(albedo)), None


# ----------------------------------------------------------------------------------------------
# Shapes: class name -> (shape) -> (vertices, faces, normals or None, uv or None) in world space
# ----------------------------------------------------------------------------------------------
def _mesh_buffers(shape):
    v = _array(shape.vertex_positions_buffer()).reshape(-1, 3)
    f = np.array(shape.faces_buffer(), dtype=np.int64).reshape(-1, 3)
    n = _array(shape.vertex_normals_buffer()).reshape(-1, 3) if shape.has_vertex_normals() else None
    uv = _array(shape.vertex_texcoords_buffer()).reshape(-1, 2) if shape.has_vertex_texcoords() else None
    return v, f, n, uv


def _transformed(v, f, to_world, smooth: bool, uv=None):
    m = _matrix(to_world)
    vw = v @ m[:3, :3].T + m[:3, 3]
    if np.linalg.det(m[:3, :3]) < 0:
        f = f[:, ::-1].copy()
    return vw, f, (proc.vertex_normals(vw, f) if smooth else None), uv


def _sphere(shape):
    v, f = proc.uv_sphere((0.0, 0.0, 0.0), 1.0, segments=TESSELLATION, rings=TESSELLATION // 2)
    return _transformed(np.asarray(v, np.float64), np.asarray(f), _params(shape)["to_world"], True)


def _disk(shape):
    k = TESSELLATION
    phi = 2 * np.pi * np.arange(k) / k
    v = np.concatenate([[[0.0, 0.0, 0.0]], np.stack([np.cos(phi), np.sin(phi), np.zeros(k)], 1)])
    f = np.stack([np.zeros(k, np.int64), 1 + np.arange(k), 1 + (np.arange(k) + 1) % k], 1)  # faces +z
    return _transformed(v, f, _params(shape)["to_world"], False)


def _cylinder(shape):
    v, f = proc.cylinder((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 1.0, 1.0, segments=TESSELLATION, caps=False)
    return _transformed(np.asarray(v, np.float64), np.asarray(f), _params(shape)["to_world"], True)


SHAPES = {
    # Mitsuba already tessellates these and applies their to_world (obj, ply, serialized,
    # rectangle and cube are all meshes).
    "Mesh": _mesh_buffers, "OBJMesh": _mesh_buffers, "PLYMesh": _mesh_buffers,
    "SerializedMesh": _mesh_buffers, "Rectangle": _mesh_buffers, "Cube": _mesh_buffers,
    "Sphere": _sphere, "Disk": _disk, "Cylinder": _cylinder,
}


def _flatten(mscene) -> list:
    """``(shape, extra 4x4 or None, name)`` for every shape; an ``instance`` is replaced by the
    shapes of its ``shapegroup`` moved by its ``to_world``."""
    out = []
    groups = [o for o in _objects(mscene).values() if o.class_name().startswith("ShapeGroup")]
    for k, shape in enumerate(mscene.shapes()):
        name = _name(shape, f"shape {k}")
        if shape.class_name() != "Instance":
            out.append((shape, None, name))
            continue
        m = _matrix(_params(shape)["to_world"])
        group = _group_of(shape, m, groups, name)
        for j, member in enumerate(s for s in _objects(group).values() if s.class_name() != "ShapeGroupPlugin"):
            if hasattr(member, "is_mesh"):
                out.append((member, m, f"{name}/{_name(member, f'shape {j}')}"))
    return out


def _group_of(instance, m, groups, name):
    """The shapegroup an instance refers to: Mitsuba does not hand out the link, so it is the one
    group whose bounding box, moved by the instance's ``to_world``, is the instance's."""
    bb = instance.bbox()
    lo, hi = _array(bb.min), _array(bb.max)
    match = []
    for g in groups:
        gb = g.bbox() if hasattr(g, "bbox") else None
        if gb is None:
            continue
        glo, ghi = _array(gb.min), _array(gb.max)
        corners = np.array([[x, y, z] for x in (glo[0], ghi[0]) for y in (glo[1], ghi[1]) for z in (glo[2], ghi[2])])
        wc = corners @ m[:3, :3].T + m[:3, 3]
        tol = 1e-4 * max(1.0, float(np.abs(wc).max()))
        if np.allclose(wc.min(0), lo, atol=tol) and np.allclose(wc.max(0), hi, atol=tol):
            match.append(g)
    if len(match) != 1:
        raise _Err(f"shape {name!r} (instance): cannot tell which shapegroup it instances "
                   f"({len(match)} groups match its bounds)")
    return match[0]


def _shape_mesh(shape, extra, name, src, approximate):
    """A `Mesh` (with `texture` / `uv` when its reflectance is a bitmap) for one Mitsuba shape."""
    cls = shape.class_name()
    fn = SHAPES.get(cls, _mesh_buffers if shape.is_mesh() else None)  # any other mesh plugin too
    where = f"shape {name!r} ({cls})"
    if fn is None:
        raise _Err(f"{where}: shape plugin {cls} is not supported (supported: obj, ply, serialized, "
                   f"rectangle, cube, sphere, disk, cylinder, instance)")
    with _context(where):
        v, f, n, uv = fn(shape)
    if extra is not None:
        v = v @ extra[:3, :3].T + extra[:3, 3]
        if n is not None:
            n = n @ np.linalg.inv(extra[:3, :3])
        if np.linalg.det(extra[:3, :3]) < 0:
            f = f[:, ::-1].copy()
    b = shape.bsdf()
    if b is None:
        material, tex = Diffuse(albedo=(0.5, 0.5, 0.5)), None
    else:
        try:
            material, tex = _bsdf_of(b, where)
        except _Unsupported:
            if not approximate:
                raise
            material, tex = _approximate(b, where, src)
    if tex is not None and uv is None:
        raise _Err(f"{where}: a bitmap reflectance needs texture coordinates and the mesh has none")
    with _context(where):
        mesh = Mesh(v, f, material=material, normals=n, name=name, source=src,
                    texture=tex, uv=uv if tex is not None else None)
    return mesh, where


# ----------------------------------------------------------------------------------------------
# Emitters: class name -> (emitter, ctx) -> Lights (area emitters are done with their shapes)
# ----------------------------------------------------------------------------------------------
def _point(e, ctx):
    p = _params(e)
    return Lights.omni(_array(p["position"]).reshape(1, 3), _rgb_of(_objects(e)["intensity"], ctx.where)[None])


def _directional(e, ctx):
    p = _params(e)
    m = _matrix(p["to_world"])
    travel = m[:3, :3] @ np.array([0.0, 0.0, 1.0])
    irradiance = _rgb_of(_objects(e)["irradiance"], ctx.where)
    return Lights.directional(-travel[None] / np.linalg.norm(travel), irradiance[None])


def _rotation_of(m: np.ndarray, where: str) -> np.ndarray:
    lin = m[:3, :3]
    scale = np.cbrt(abs(np.linalg.det(lin)))
    r = lin / max(scale, 1e-300)
    if not np.allclose(r @ r.T, np.eye(3), atol=1e-4) or np.linalg.det(r) < 0:
        raise _Err(f"{where}: to_world must be a rotation (no shear, mirror or non-uniform scale)")
    return r


# Mitsuba's lat-long map is `(sin t sin p, cos t, -sin t cos p)` in its own frame, jaxcuts'
# (jaxcuts._sources) `(sin t cos p, cos t, sin t sin p)`: the first is the second turned +90
# degrees about +y.
_MITSUBA_FROM_JAXCUTS_MAP = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])


class _Background:
    """What a camera ray that misses sees of an ``envmap`` / ``constant``: ``scale L(R^T w)``
    (`jaxcuts._background`'s interface; `R` a general rotation, Mitsuba's ``to_world`` after its
    lat-long frame, which `EnvironmentMap`'s ``up`` / ``rotation_deg`` cannot all express)."""

    def __init__(self, image, scale: float, frame: np.ndarray):
        self.image = np.asarray(image, np.float32)
        self.scale = float(scale)
        self.frame = np.asarray(frame, np.float64)

    def radiance(self, directions) -> np.ndarray:
        from ._sources import environment_lookup

        local = np.asarray(directions, np.float64).reshape(-1, 3) @ self.frame  # R^T w, row-wise
        return (self.scale * environment_lookup(self.image, local)).astype(np.float32)


def _envmap(e, ctx):
    from . import _sources as src

    p = _params(e)
    data = _array(p["data"])
    img = data[..., :3] if data.shape[-1] >= 3 else np.repeat(data[..., :1], 3, axis=-1)
    if img.shape[1] == 0:
        raise _Err(f"{ctx.where}: empty environment map")
    # Mitsuba stores the map with its first column repeated at the end (for wrapping lookups).
    if img.shape[1] > 1 and np.array_equal(img[:, 0], img[:, -1]):
        img = img[:, :-1]
    scale = _scalar(p["scale"]) if "scale" in p else 1.0
    frame = _rotation_of(_matrix(p["to_world"]), ctx.where) @ _MITSUBA_FROM_JAXCUTS_MAP
    with _context(ctx.where):
        lights = src.environment_lights(img, ctx.environment_count, seed=ctx.seed(), scale=scale)
    ctx.backgrounds.append(_Background(img, scale, frame))
    return Lights.directional(lights.normal.astype(np.float64) @ frame.T, lights.intensity, origin=ENVIRONMENT)


def _constant(e, ctx):
    from . import _sources as src

    rgb = _rgb_of(_objects(e)["radiance"], ctx.where)
    if float(np.max(rgb)) <= 0:
        return Lights.empty()
    image = np.broadcast_to(rgb, (16, 32, 3)).copy()
    ctx.backgrounds.append(_Background(image, 1.0, np.eye(3)))
    with _context(ctx.where):
        return src.environment_lights(image, ctx.environment_count, seed=ctx.seed())


def _spot(e, ctx):
    raise _Err(f"{ctx.where}: spot lights are not supported (jaxcuts' light tree bounds omni, "
               f"oriented and directional lights only)")


EMITTERS = {
    "PointLight": _point,
    "DirectionalEmitter": _directional,
    "EnvironmentMapEmitter": _envmap,
    "ConstantBackgroundEmitter": _constant,
    "SpotLight": _spot,
    # "AreaLight": sampled with its shape (`_area_lights`).
}


def _area_lights(items: list, total: int, seed_of) -> list[Lights]:
    """Stratified samples by area on every emitting shape (`jaxcuts._assets.mesh_emitter`), the
    budget `total` split in proportion to emitted power ``Y(Le) A`` (largest remainders; at least
    one each, so more than `total` only when there are more emitters than that)."""
    from ._assets import mesh_emitter
    from ._sources import _luminance

    power = np.array([float(_luminance(le)) * a for _, le, a, _ in items])
    share = power / power.sum() if power.sum() > 0 else np.full(len(items), 1 / len(items))
    counts = np.maximum(1, np.floor(share * total).astype(np.int64))
    left = total - int(counts.sum())  # largest remainders first, so the budget is met exactly
    if left > 0:
        counts[np.argsort(-(share * total - np.floor(share * total)), kind="stable")[:left]] += 1
    out = []
    for j, ((mesh, le, area, where), n) in enumerate(zip(items, counts)):
        with _context(where):
            lights = mesh_emitter([mesh], le, int(n), seed=seed_of(j))
        tri = mesh.triangles.astype(np.float64)
        tess = 0.5 * float(np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
        if area > 0 and tess > 0 and abs(tess - area) > 1e-6 * area:  # a tessellated analytic shape
            lights = lights.with_intensity(lights.intensity * (area / tess))
        out.append(lights)
    return out


# ----------------------------------------------------------------------------------------------
# Sensors: class name -> (sensor, where) -> camera table (the TOML [camera] fields) + spp
# ----------------------------------------------------------------------------------------------
def _perspective(sensor, where, thin_lens=False):
    if thin_lens:
        warnings.warn(f"{where}: thinlens camera rendered as a pinhole (no depth of field)", stacklevel=5)
    p = _params(sensor)
    film = sensor.film()
    size = np.array(film.size(), dtype=np.int64)
    crop = np.array(film.crop_size(), dtype=np.int64)
    offset = np.array(film.crop_offset(), dtype=np.int64)
    for key in ("principal_point_offset_x", "principal_point_offset_y"):
        if key in p and abs(_scalar(p[key])) > 1e-9:
            raise _Err(f"{where}: an off-centre principal point is not supported")
    if np.any(2 * offset + crop != size):
        raise _Err(f"{where}: film crop {crop.tolist()} at {offset.tolist()} is not centred on the "
                   f"{size.tolist()} film (only a centred crop is supported)")
    x_fov = math.radians(_scalar(p["x_fov"]))
    tan_y = math.tan(x_fov / 2) * size[1] / size[0] * crop[1] / size[1]
    m = _matrix(sensor.world_transform())
    eye = m[:3, 3]
    fwd = m[:3, :3] @ np.array([0.0, 0.0, 1.0])
    up = m[:3, :3] @ np.array([0.0, 1.0, 0.0])
    left = m[:3, :3] @ np.array([1.0, 0.0, 0.0])
    if np.dot(np.cross(up, fwd), left) <= 0:
        raise _Err(f"{where}: a mirrored camera to_world is not supported")
    fwd = fwd / np.linalg.norm(fwd)
    cam = dict(eye=eye.tolist(), target=(eye + fwd).tolist(), up=(up / np.linalg.norm(up)).tolist(),
               fov_deg=math.degrees(2 * math.atan(tan_y)), width=int(crop[0]), height=int(crop[1]))
    return cam, int(sensor.sampler().sample_count())


SENSORS = {
    "PerspectiveCamera": _perspective,
    "ThinLensCamera": lambda s, w: _perspective(s, w, thin_lens=True),
}


def _sensor(mscene, src):
    sensors = mscene.sensors()
    if not sensors:
        raise _Err("sensor: the scene has no sensor (add a perspective sensor)")
    sensor = sensors[0]
    cls = sensor.class_name()
    where = f"sensor {_name(sensor, '0')!r} ({cls})"
    fn = SENSORS.get(cls)
    if fn is None:
        raise _Err(f"{where}: sensor plugin {cls} is not supported (supported: perspective, thinlens)")
    return fn(sensor, where)


# ----------------------------------------------------------------------------------------------
# Import
# ----------------------------------------------------------------------------------------------
_AREA_FIELDS = ("type", "count", "seed")
_ENV_FIELDS = ("type", "count", "seed")
_OWN_KEYS = ("approximate",)


class _Ctx:
    """What an emitter function needs: where it stands, its light budget, its seed."""

    def __init__(self, where, environment_count, seed_fn, backgrounds: list):
        self.where = where
        self.environment_count = environment_count
        self.seed = seed_fn
        self.backgrounds = backgrounds  # what missed camera rays see (envmap, constant)


def _integrator_defaults(mscene) -> tuple[int, int]:
    """``(photons, bounces)`` by the file's integrator: ``direct`` (or ``max_depth`` 2) renders
    direct light only, 0 photons; otherwise `VPL_PHOTONS` with ``max_depth - 2`` bounces (2 when
    unbounded)."""
    integ = mscene.integrator()
    if integ is None:
        return VPL_PHOTONS, 2
    cls = integ.class_name()
    if cls.startswith("Direct"):
        return 0, 2
    depth = None
    for key in ("max_depth",):
        try:
            p = _params(integ)
            depth = int(_scalar(p[key])) if key in p else None
        except Exception:  # noqa: BLE001 - integrators expose few parameters
            depth = None
    if depth is None:
        text = str(integ)
        import re

        found = re.search(r"max_depth\s*=\s*(-?\d+)", text)
        depth = int(found.group(1)) if found else -1
    if 0 <= depth <= 2:
        return 0, 2
    return VPL_PHOTONS, 2 if depth < 0 else min(depth - 2, MAX_BOUNCES)


def _split_overrides(overrides):
    """``(Mitsuba XML parameters, jaxcuts overrides, own options)``: a key without a dot is a
    Mitsuba ``$param``; ``mitsuba.approximate`` an option of this importer; the rest jaxcuts'."""
    mitsuba_params, ours, own = {}, [], {}
    for key, value in parse_overrides(overrides):
        if "." not in key:
            mitsuba_params[key] = value if isinstance(value, str) else str(value).lower() \
                if isinstance(value, bool) else str(value)
        elif key.startswith("mitsuba."):
            opt = key[len("mitsuba."):]
            if opt not in _OWN_KEYS:
                raise SceneError(f"override {key!r}: unknown option (allowed: mitsuba.approximate)")
            if not isinstance(value, bool):
                raise SceneError(f"override {key!r}: expected true or false, got {value!r}")
            own[opt] = value
        else:
            head = key.split(".")[0]
            if head not in ("scene", "camera", "light", "lights"):
                raise SceneError(f"override {key!r}: a Mitsuba scene takes scene.seed, camera.*, "
                                 f"light.area.*, light.environment.*, light.vpl.* and XML $params (KEY=VALUE)")
            ours.append((key, value))
    return mitsuba_params, ours, own


def from_mitsuba(x, overrides=None, *, approximate: bool = False, width: int | None = None,
                 height: int | None = None, progress: bool = False, source: str | None = None) -> Scene:
    r"""A jaxcuts `Scene` from a Mitsuba 3 scene: a loaded ``mi.Scene``, a scene dict (as for
    ``mi.load_dict``) or the path of an XML file (docs/design.md §9).

    **Arguments:**

    - `x`: the scene.
    - `overrides`: as for `jaxcuts.load_scene`, on the settings a Mitsuba scene does not carry:
      ``scene.seed``; ``camera.width`` / ``camera.height`` / ``camera.fov_deg`` / ``camera.eye`` ...
      (the sensor's values by default); ``light.area.count`` (oriented lights over all area
      emitters together, split by emitted power, default `AREA_COUNT`); ``light.environment.count``
      (directions per ``envmap`` / ``constant``, default `ENVIRONMENT_COUNT`); ``light.vpl.photons``
      (0: direct light only, the default when the file's integrator is ``direct``; else
      `VPL_PHOTONS`), ``light.vpl.bounces`` (default: the integrator's ``max_depth - 2``),
      ``light.vpl.clamp`` ...; ``mitsuba.approximate``; a key without a dot is an XML ``$param``
      passed to ``mi.load_file``.
    - `approximate`: substitute a diffuse for an unsupported BSDF (with a warning for each) instead
      of raising.
    - `width`, `height`: the resolution (after `overrides`); `progress`: stage times on stderr;
      `source`: the name in messages.

    **Returns:** a `Scene`; ``scene.info["spp"]`` is the sensor's sample count.

    Every problem raises `jaxcuts.SceneError` with one line naming the shape, BSDF, emitter or
    sensor and its Mitsuba plugin.
    """
    mitsuba_params, ours, own = _split_overrides(overrides)
    approximate = approximate or own.get("approximate", False)
    mi = _mi()
    src = source
    t0 = time.perf_counter()
    if isinstance(x, (str, Path)):
        src = src or str(x)
        path = Path(x)
        if not path.is_file():
            raise SceneError(f"{src}: scene file not found")
        try:
            mscene = mi.load_file(str(path), **mitsuba_params)
        except Exception as e:  # noqa: BLE001 - Mitsuba raises RuntimeError for every parse problem
            raise SceneError(f"{src}: Mitsuba cannot load it: {_one(e)}") from None
    elif isinstance(x, dict):
        src = src or "<mitsuba dict>"
        try:
            mscene = mi.load_dict(x)
        except Exception as e:  # noqa: BLE001
            raise SceneError(f"{src}: Mitsuba cannot load it: {_one(e)}") from None
    elif hasattr(x, "shapes") and hasattr(x, "sensors"):
        src = src or "<mitsuba scene>"
        mscene = x
    else:
        raise SceneError(f"from_mitsuba: expected an mi.Scene, a scene dict or an XML path, got {type(x).__name__}")
    if mitsuba_params and not isinstance(x, (str, Path)):
        raise SceneError(f"{src}: override {next(iter(mitsuba_params))!r}: XML $params apply to XML files only")
    t_parse = time.perf_counter() - t0
    try:
        return _build(mscene, ours, approximate, src, width, height, progress, t_parse)
    except SceneError as e:
        msg = _one_line(e)
        raise SceneError(msg if msg.startswith(f"{src}:") else f"{src}: {msg}") from None


def load_mitsuba_file(path, overrides=None, *, width=None, height=None, progress=False,
                      approximate: bool = False) -> Scene:
    """`jaxcuts.load_scene` for a ``.xml`` file: `from_mitsuba` on the path."""
    return from_mitsuba(path, overrides, approximate=approximate, width=width, height=height,
                        progress=progress, source=str(path))


def _settings(mscene, overrides) -> tuple[dict, int]:
    """The TOML-shaped settings (scene, camera, light budgets) with the overrides applied."""
    camera, spp = _sensor(mscene, None)
    photons, bounces = _integrator_defaults(mscene)
    data = {"scene": {"seed": 0}, "camera": camera,
            "light": [{"type": "area", "count": AREA_COUNT},
                      {"type": "environment", "count": ENVIRONMENT_COUNT},
                      {"type": "vpl", "photons": photons, "bounces": bounces}]}
    apply_overrides(data, dict(overrides))  # (path, value) pairs, already parsed
    area, env, vpl = data["light"]
    _check_fields(area, _AREA_FIELDS, "light.area")
    _check_fields(env, _ENV_FIELDS, "light.environment")
    _check_fields(vpl, LIGHT_FIELDS["vpl"], "light.vpl")
    return data, spp


def _build(mscene, overrides, approximate, src, width, height, progress, t_parse) -> Scene:
    from ._background import AreaEmitter
    from ._loader import _camera, _derived_seed, _log, _scene_table, _with_vpls

    data, spp = _settings(mscene, overrides)
    _, scene_seed = _scene_table(data, src)
    camera = _camera(data, width, height)
    area_t, env_t, vpl_t = data["light"]
    t0 = time.perf_counter()
    meshes, emitting, surfaces = [], [], []
    for shape, extra, name in _flatten(mscene):
        mesh, where = _shape_mesh(shape, extra, name, src, approximate)
        meshes.append(mesh)
        e = shape.emitter()
        if e is not None:
            le = _rgb_of(_objects(e)["radiance"], f"{where}: area emitter radiance")
            em = mesh
            if shape.has_flipped_normals():
                em = Mesh(mesh.vertices, mesh.faces[:, ::-1], material=mesh.material, name=name)
            area = _scalar(shape.surface_area()) if extra is None else 0.0
            emitting.append((em, le, area, f"{where}: area emitter"))
            surfaces.append(AreaEmitter.meshes(em, le))  # one-sided, as Mitsuba's area lights
    if not meshes:
        raise _Err("shapes: the scene has no shapes")
    t_geometry = time.perf_counter() - t0
    _log(progress, f"{src}: {sum(len(m.faces) for m in meshes):,} triangles in {len(meshes)} shapes "
                   f"({t_geometry:.2f} s, Mitsuba's parse {t_parse:.2f} s)")
    t0 = time.perf_counter()
    area_seed = area_t.get("seed")
    env_seed = env_t.get("seed")
    parts, info = [], []
    if emitting:
        total = _count(area_t, "count", "light.area")
        lights = _area_lights(emitting, total, lambda j: (area_seed + j) if area_seed is not None
                              else _derived_seed(scene_seed, 0, j))
        parts.extend(lights)
        info.append(dict(entry="light.area", type="area", lights=sum(len(x) for x in lights)))
    env_count = _count(env_t, "count", "light.environment")
    k_env = 0
    backgrounds: list = []
    for k, e in enumerate(mscene.emitters()):
        cls = e.class_name()
        if cls == "AreaLight":
            continue
        where = f"emitter {_name(e, str(k))!r} ({cls})"
        fn = EMITTERS.get(cls)
        if fn is None:
            raise _Err(f"{where}: emitter plugin {cls} is not supported (supported: area, point, "
                       f"directional, envmap, constant)")
        j = k_env

        def seed(j=j):
            return (env_seed + j) if env_seed is not None else _derived_seed(scene_seed, 1, j)

        lights = fn(e, _Ctx(where, env_count, seed, backgrounds))
        if cls in ("EnvironmentMapEmitter", "ConstantBackgroundEmitter"):
            k_env += 1
        if len(lights):
            parts.append(lights)
            info.append(dict(entry=where, type=cls, lights=len(lights)))
    primary = Lights.concat(parts) if parts else Lights.empty()
    if len(primary) == 0:
        raise _Err("emitters: the scene has no emitters (add an area, point, directional, envmap or "
                   "constant emitter)")
    t_lights = time.perf_counter() - t0
    with _context("scene"):
        scene = Scene(meshes, primary, camera, name=Path(src).stem if not src.startswith("<") else "mitsuba",
                      source=src, environments=backgrounds, emitters=surfaces)
    _log(progress, f"{src}: {len(primary):,} lights sampled ({t_lights:.2f} s)")
    photons = _count(vpl_t, "photons", "light.vpl", lo=0, hi=MAX_PHOTONS)
    t_embree = t_vpl = 0.0
    if photons > 0:
        seed = vpl_t.get("seed", _derived_seed(scene_seed, 2, 0))
        scene, t_embree, t_vpl = _with_vpls(scene, primary, [(len(info), vpl_t, "light.vpl", seed)], info,
                                            src, progress)
    integrator = mscene.integrator()
    if integrator is not None and bool(getattr(integrator, "hide_emitters", False)):
        scene.info["hide_emitters"] = True  # `render`'s default for the scene (the file's integrator)
    scene.info.update(file=src, seed=scene_seed, spp=spp, light_entries=info,
                      light_counts=scene.lights.counts(), time_geometry_s=t_geometry,
                      time_lights_s=t_lights, time_embree_build_s=t_embree, time_vpl_s=t_vpl,
                      time_load_s=t_parse + t_geometry + t_lights + t_vpl)
    return scene


# ----------------------------------------------------------------------------------------------
# Export
# ----------------------------------------------------------------------------------------------
def _look_at(eye, target, up) -> list:
    mi = _mi()
    return mi.ScalarTransform4f().look_at(origin=list(map(float, eye)), target=list(map(float, target)),
                                          up=list(map(float, up)))


def _disk_to_world(p, m, r):
    """The 4x4 taking Mitsuba's unit disk (z = 0, normal +z) to radius `r` at `p` facing `m`."""
    from ._sources import _frame

    t, b = _frame(np.asarray(m, np.float64))
    if np.dot(np.cross(t, b), m) < 0:
        t, b = b, t
    out = np.eye(4)
    out[:3, 0], out[:3, 1], out[:3, 2], out[:3, 3] = r * t, r * b, r * np.asarray(m), p
    return out


def _mesh_object(mesh: Mesh, k: int, bsdf):
    mi = _mi()
    has_n = mesh.normals is not None
    has_uv = mesh.texture is not None
    obj = mi.Mesh(f"mesh_{k}", len(mesh.vertices), len(mesh.faces), has_vertex_normals=has_n,
                  has_vertex_texcoords=has_uv)
    p = mi.traverse(obj)
    # The buffers' own types (dynamic arrays of the variant: scalar or JIT).
    p["vertex_positions"] = type(p["vertex_positions"])(np.asarray(mesh.vertices, np.float32).ravel())
    p["faces"] = type(p["faces"])(np.asarray(mesh.faces, np.uint32).ravel())
    if has_n:
        p["vertex_normals"] = type(p["vertex_normals"])(np.asarray(mesh.normals, np.float32).ravel())
    if has_uv:
        p["vertex_texcoords"] = type(p["vertex_texcoords"])(np.asarray(mesh.uv, np.float32).ravel())
    p.update()
    obj.set_bsdf(mi.load_dict(bsdf))
    return obj


def to_mitsuba(scene: Scene, *, spp: int = 16, seed: int = 0, disk_radius: float | None = None) -> dict:
    r"""A complete Mitsuba 3 scene dict with this scene's radiometry (docs/design.md §9).

    ``mi.load_dict(to_mitsuba(scene))`` holds: each mesh (a ``mi.Mesh`` of the current variant,
    with its shading normals) with a ``twosided`` ``diffuse`` of the material's albedo (or of its
    texture: a ``bitmap``, ``nearest``, with the mesh's texture coordinates; a
    `BlinnPhong` has no exact Mitsuba counterpart: its diffuse part is exported and a warning says
    so); each omni light as a ``point`` (``intensity`` I), each directional one as a
    ``directional`` (``direction`` -w, ``irradiance`` E), each oriented one as a one-sided ``area``
    emitter on a ``disk`` of radius ``r`` facing m, ``radiance`` ``I / (pi r^2)`` (so its intensity
    along m is I with a cosine falloff), its centre ``r`` off the light along m (off the surface a
    VPL or an area sample lies on); every emitter's ``sampling_weight`` is its emitted power, so
    Mitsuba's emitter sampling picks lights as a many-light renderer would. The sensor is the
    camera (``perspective``, ``fov_axis`` "y", an ``hdrfilm`` of its size, ``box`` filter, an
    ``independent`` sampler of `spp` samples and `seed`); the integrator ``direct`` with
    ``hide_emitters`` (a camera ray that hits a tiny disk would otherwise add its huge radiance),
    otherwise Mitsuba's defaults (one emitter and one BSDF sample per hit: with Mitsuba 3.9.1,
    ``emitter_samples`` 4 gives a 4 times brighter image, two point lights over a plane at 16 spp
    included; docs/experiments.md).

    **Arguments:** `scene`; `spp`, `seed` (the sampler); `disk_radius` (default ``1e-4`` of the
    scene's diagonal).

    **Returns:** the dict (for the Mitsuba variant current at the call).
    """
    mi = _mi()
    if not isinstance(scene, Scene):
        raise SceneError(f"to_mitsuba: expected a jaxcuts.Scene, got {type(scene).__name__}")
    diag = scene.diagonal
    r = float(disk_radius) if disk_radius is not None else 1e-4 * diag
    cam = scene.camera
    d: dict = {
        "type": "scene",
        "integrator": {"type": "direct", "hide_emitters": True},
        "sensor": {"type": "perspective", "fov_axis": "y", "fov": float(cam.fov_deg),
                   "to_world": _look_at(cam.eye, cam.target, cam.up),
                   "film": {"type": "hdrfilm", "width": cam.width, "height": cam.height,
                            "rfilter": {"type": "box"}, "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": int(spp), "seed": int(seed)}},
    }
    glossy = sorted({m.name for m in scene.meshes if isinstance(m.material, BlinnPhong)
                     and any(s > 0 for s in m.material.specular)})
    if glossy:
        warnings.warn(f"to_mitsuba: Blinn-Phong has no Mitsuba equivalent; {len(glossy)} mesh(es) "
                      f"({', '.join(glossy[:3])}{', ...' if len(glossy) > 3 else ''}) exported with "
                      f"their diffuse part only", stacklevel=2)
    for k, mesh in enumerate(scene.meshes):
        reflectance = {"type": "rgb", "value": [float(a) for a in mesh.material.albedo]}
        if mesh.texture is not None:  # its texels, looked up as jaxcuts does (nearest, wrapping)
            reflectance = {"type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(mesh.texture)),
                           "filter_type": "nearest", "raw": True}
        bsdf = {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": reflectance}}
        d[f"mesh_{k}"] = _mesh_object(mesh, k, bsdf)
    L = scene.lights
    bounded = int(np.count_nonzero(np.asarray(L.min_distance) > 0))
    if bounded:
        warnings.warn(f"to_mitsuba: {bounded} light(s) bound their 1/d^2 (Lights.min_distance); Mitsuba "
                      f"has no such bound: exported unbounded", stacklevel=2)
    lum = np.asarray([0.2126, 0.7152, 0.0722])
    radius = 0.5 * diag
    for i in range(len(L)):
        kind = int(L.kind[i])
        inten = [float(x) for x in L.intensity[i]]
        y = float(np.dot(lum, L.intensity[i]))
        if y <= 0:
            continue
        if kind == OMNI:
            d[f"light_{i}"] = {"type": "point", "position": [float(x) for x in L.position[i]],
                               "intensity": {"type": "rgb", "value": inten},
                               "sampling_weight": 4 * math.pi * y}
        elif kind == DIRECTIONAL:
            d[f"light_{i}"] = {"type": "directional", "direction": [-float(x) for x in L.normal[i]],
                               "irradiance": {"type": "rgb", "value": inten},
                               "sampling_weight": math.pi * radius * radius * y}
        elif kind == ORIENTED:
            m = L.normal[i].astype(np.float64)
            p = L.position[i].astype(np.float64) + r * m
            scale = 1.0 / (math.pi * r * r)
            d[f"light_{i}"] = {
                "type": "disk", "to_world": mi.ScalarTransform4f(_disk_to_world(p, m, r).tolist()),
                "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}},
                "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [x * scale for x in inten]},
                            "sampling_weight": math.pi * y}}
    if not any(k.startswith("light_") for k in d):
        raise SceneError("to_mitsuba: the scene's lights are all black")
    return d
