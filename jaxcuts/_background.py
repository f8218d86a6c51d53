"""What a camera ray sees directly: the scene's environment where it misses every surface, and the
area emitters it hits on their emitting side (docs/design.md §1).

An environment light (an HDR lat-long map or a procedural sky) lights the scene through the
directional lights sampled from it (`jaxcuts._sources.environment_lights`); its map is also what
the camera sees where its rays escape, as Mitsuba and pbrt show it. The scene keeps each
environment as an `EnvironmentMap` (`Scene.environments`; the loader fills it from every
``type = "environment"`` entry) and `add_background` adds their radiance, looked up in the camera
ray's direction, to the image's missed camera samples after a method has shaded the hits.

Area emitters show their radiance the same way. An emitter lights the scene through its point
samples (oriented lights, `jaxcuts._sources.rectangle_emitter` ...); the scene also keeps its
emitting surface as triangles with its radiance, an `AreaEmitter` (`Scene.emitters`; the TOML
loader adds one per rectangle / sphere / cylinder / mesh emitter, `jaxcuts.from_mitsuba` one per
``area`` emitter on a shape). `add_background` traces every camera ray against these surfaces
alone (an Embree scene of their own, `jaxcuts._embree.SurfaceTracer`) and adds ``L_e / spp`` where
the nearest one is hit on its emitting side (its winding's normal, the side its samples face; either
side when two-sided) no farther than the geometry's hit, within a relative `DEPTH_TOLERANCE` (an
emitter imported from Mitsuba is also the geometry, at the same distance). Emitters are still not
geometry: they occlude no shadow ray and no other camera sample.

Neither is a light path: no method sees them, so no cut, bound, estimate or statistic changes (the
error statistics are over hit pixels, the emitters' rays are not counted); ``render(...,
hide_emitters=True)`` (the CLI's ``--hide-emitters``, Mitsuba's integrator option of that name)
leaves the misses black and the emitters unseen, as every image was before. Several environments
add up, as their lights do.
"""

from __future__ import annotations

import dataclasses

import numpy as np

DEPTH_TOLERANCE = 1e-4  # an emitter hit at most this much farther (relative) than the geometry shows
TESSELLATION = 64  # segments around a sphere / cylinder emitter's surface (rings: half of it)


@dataclasses.dataclass(frozen=True, eq=False)
class EnvironmentMap:
    """An environment as the camera sees it: ``scale * L(R^T w)`` with `L` the lat-long `image`
    (nearest pixel) and `R` the map's frame (`jaxcuts._sources.environment_frame`: ``+y`` of
    the map onto `up`, then `rotation_deg` about `up`), the same radiance its lights sample."""

    image: np.ndarray  # (H, W, 3) float32 lat-long radiance, row 0 at the zenith
    scale: float = 1.0
    rotation_deg: float = 0.0
    up: tuple = (0.0, 1.0, 0.0)

    def radiance(self, directions) -> np.ndarray:
        """``(n, 3)`` float32 radiance towards world `directions` ``(n, 3)`` (from the camera)."""
        from ._sources import environment_lookup

        return (self.scale * environment_lookup(self.image, directions, rotation_deg=self.rotation_deg,
                                                up=self.up)).astype(np.float32)


def background_radiance(scene, directions) -> np.ndarray:
    """Summed radiance ``(n, 3)`` of the scene's environments towards `directions` (zero when it
    has none)."""
    out = np.zeros((len(directions), 3), np.float32)
    for env in getattr(scene, "environments", ()):
        out += env.radiance(directions)
    return out


@dataclasses.dataclass(frozen=True, eq=False)
class AreaEmitter:
    """An area emitter as the camera sees it: `triangles` ``(F, 3, 3)`` emitting `radiance`
    ``L_e`` (RGB) from their front side, the side of ``(v1 - v0) x (v2 - v0)`` that the emitter's
    point samples face, or from both sides when `two_sided`."""

    triangles: np.ndarray  # (F, 3, 3) float32
    radiance: np.ndarray  # (3,) float32
    two_sided: bool = False

    def __post_init__(self):
        tris = np.asarray(self.triangles, np.float32)
        if tris.ndim != 3 or tris.shape[1:] != (3, 3):
            raise ValueError(f"AreaEmitter.triangles: expected (F, 3, 3), got {tris.shape}")
        object.__setattr__(self, "triangles", tris)
        le = np.broadcast_to(np.asarray(self.radiance, np.float32), (3,)).copy()
        object.__setattr__(self, "radiance", le)
        object.__setattr__(self, "two_sided", bool(self.two_sided))

    @classmethod
    def rectangle(cls, center, edge_u, edge_v, radiance, *, two_sided=False) -> "AreaEmitter":
        """`jaxcuts._sources.rectangle_emitter`'s surface: two triangles facing ``edge_u x edge_v``."""
        c, u, v = (np.asarray(x, np.float64) for x in (center, edge_u, edge_v))
        p = [c - u / 2 - v / 2, c + u / 2 - v / 2, c + u / 2 + v / 2, c - u / 2 + v / 2]
        return cls(np.array([[p[0], p[1], p[2]], [p[0], p[2], p[3]]]), radiance, two_sided)

    @classmethod
    def sphere(cls, center, radius, radiance) -> "AreaEmitter":
        """`jaxcuts._sources.sphere_emitter`'s surface, tessellated, facing outwards."""
        from ._procedural import uv_sphere

        v, f = uv_sphere(center, radius, segments=TESSELLATION, rings=TESSELLATION // 2)
        return cls(np.asarray(v, np.float64)[np.asarray(f)], radiance)

    @classmethod
    def cylinder(cls, base, axis, radius, height, radiance) -> "AreaEmitter":
        """`jaxcuts._sources.cylinder_emitter`'s lateral surface, tessellated, facing outwards."""
        from ._procedural import _orient_outward, cylinder

        a = np.asarray(axis, np.float64)
        a = a / np.linalg.norm(a)
        v, f = cylinder(base, a, radius, height, segments=TESSELLATION, caps=False)
        v = np.asarray(v, np.float64)
        f = _orient_outward(v, np.asarray(f), np.asarray(base, np.float64) + 0.5 * height * a)
        return cls(v[f], radiance)

    @classmethod
    def meshes(cls, meshes, radiance, *, two_sided=False) -> "AreaEmitter":
        """`jaxcuts._assets.mesh_emitter`'s surface: the triangles of `meshes` as they wind."""
        from ._scene import Mesh

        meshes = [meshes] if isinstance(meshes, Mesh) else list(meshes)
        return cls(np.concatenate([m.vertices[m.faces].astype(np.float64) for m in meshes]), radiance,
                   two_sided)


def _emitter_tracer(scene):
    """``(SurfaceTracer over every emitter's triangles, radiance per triangle (F, 3), two-sided
    per triangle (F,))``, cached in `scene.cache`."""
    cached = scene.cache.get("emitter_embree")
    if cached is None or cached[0] is not scene.emitters:
        from ._embree import SurfaceTracer

        ems = scene.emitters
        tris = np.concatenate([e.triangles for e in ems])
        le = np.concatenate([np.broadcast_to(e.radiance, (len(e.triangles), 3)) for e in ems])
        two = np.concatenate([np.full(len(e.triangles), e.two_sided) for e in ems])
        cached = (ems, SurfaceTracer(tris), le.astype(np.float32), two)
        scene.cache["emitter_embree"] = cached
    return cached[1:]


def emitter_radiance(scene, origins, directions, tmax, *, threads: int | None = None) -> np.ndarray:
    """Radiance ``(n, 3)`` float32 of the scene's area emitters seen along rays ``origins +
    t directions`` no farther than `tmax` ``(n,)`` (the geometry's hit, in the units of
    `directions`; ``inf`` for a miss) times ``1 + DEPTH_TOLERANCE``: the nearest emitter's
    ``L_e`` where its emitting side is hit, zero elsewhere (and everywhere when the scene has no
    emitter). `threads`: Embree threads (default: `jaxcuts._embree.num_threads`)."""
    n = len(origins)
    out = np.zeros((n, 3), np.float32)
    if not getattr(scene, "emitters", ()) or n == 0:
        return out
    tracer, le, two = _emitter_tracer(scene)
    from ._embree import num_threads

    tracer.set_threads(num_threads() if threads is None else threads)
    d = np.asarray(directions, np.float32)
    hits = tracer.intersect(origins, d)
    prim = np.maximum(hits.prim, 0)
    front = np.einsum("ij,ij->i", tracer.face_normal[prim], d) < 0
    tmax = np.asarray(tmax, np.float64)
    seen = hits.hit & (front | two[prim]) & (hits.t <= tmax * (1 + DEPTH_TOLERANCE))
    out[seen] = le[prim[seen]]
    return out


def add_background(scene, image, wo, hit, pixel, spp: int, *, subset=None, hide: bool = False,
                   origins=None, t=None, threads: int | None = None):
    """`image` ``(H, W, 3)`` with the environments' radiance added at the missed camera samples
    and the area emitters' at the samples that see one.

    **Arguments:** `wo` ``(P, 3)`` (towards the camera, so the ray's direction is ``-wo``), `hit`
    ``(P,)`` and `pixel` ``(P,)`` of every camera sample (`jaxcuts._render.gbuffer`'s points, misses
    included); `spp`: samples per pixel (each sample adds ``L / spp``: the box filter of the
    hits'); `subset`: the flat indices of the rendered pixels (None: all); `hide`: return `image`
    unchanged (``hide_emitters``); `origins` ``(P, 3)`` and `t` ``(P,)``: the camera rays' origins
    and their geometry hits' distances along ``-wo`` (``inf`` for a miss), without which no
    emitter is shown; `threads`: for `emitter_radiance`. The image is returned as it is when the
    scene has neither an environment nor an emitter.
    """
    from ._options import check_bool

    envs = bool(getattr(scene, "environments", ()))
    ems = bool(getattr(scene, "emitters", ())) and origins is not None and t is not None
    if check_bool("hide_emitters", hide) or not (envs or ems):
        return image
    hit = np.asarray(hit, bool)
    rendered = np.ones(len(hit), bool)
    if subset is not None:
        keep = np.zeros(image.shape[0] * image.shape[1], bool)
        keep[subset] = True
        rendered = keep[pixel]
    flat = None
    miss = ~hit & rendered
    if envs and miss.any():
        radiance = background_radiance(scene, -np.asarray(wo, np.float64)[miss]) / spp
        flat = image.reshape(-1, 3).astype(np.float64)
        np.add.at(flat, pixel[miss], radiance)
    if ems and rendered.any():
        sel = np.flatnonzero(rendered)
        le = emitter_radiance(scene, np.asarray(origins)[sel], -np.asarray(wo, np.float32)[sel],
                              np.asarray(t)[sel], threads=threads)
        seen = le.any(axis=1)
        if seen.any():
            if flat is None:
                flat = image.reshape(-1, 3).astype(np.float64)
            np.add.at(flat, pixel[sel[seen]], le[seen].astype(np.float64) / spp)
    if flat is None:
        return image
    return flat.astype(np.float32).reshape(image.shape)
