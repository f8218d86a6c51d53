"""The only module that talks to Embree (through `embreex`).

Rays are numpy float32 arrays traced outside `jit`. embreex releases the GIL but traces one ray at
a time, so large batches are split into chunks traced on a small thread pool (one thread per core).

Conventions (docs/design.md §1): a shadow ray starts at ``x + eps n`` with ``eps = 1e-4 * scene
diagonal`` and stops ``eps`` short of the light; directional lights test the half-line.
"""

from __future__ import annotations

import dataclasses
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

from ._lights import DIRECTIONAL

_CHUNK = 1 << 15


def num_threads() -> int:
    """Threads used for tracing: ``$JAXCUTS_THREADS`` or the number of usable cores."""
    from ._config import env_threads

    return env_threads()


@dataclasses.dataclass
class Hits:
    """Closest hits of a batch of rays (`prim == -1` for a miss)."""

    t: np.ndarray  # (R,) float32
    prim: np.ndarray  # (R,) int32
    u: np.ndarray  # (R,) float32
    v: np.ndarray  # (R,) float32

    @property
    def hit(self) -> np.ndarray:
        return self.prim >= 0


@dataclasses.dataclass
class Surface:
    """Surface attributes at hit points (misses hold zeros)."""

    position: np.ndarray  # (R, 3) float32
    normal: np.ndarray  # (R, 3) shading normal, flipped to face the incoming ray
    geometric_normal: np.ndarray  # (R, 3) flipped the same way
    material: np.ndarray  # (R,) int32 (-1 for a miss)
    hit: np.ndarray  # (R,) bool


class Tracer:
    """Embree scene over a `Scene`'s triangles, with batched, threaded queries.

    Statistics (`rays_traced`, `seconds`) accumulate so that renders can report the time spent in
    Embree alone.
    """

    def __init__(self, scene):
        tris, self.face_material, self.corner_normals = scene.geometry()
        self._texel = scene.texel_material  # textured meshes: the texel under each hit (Mesh.texture)
        self.triangles = tris
        e1 = tris[:, 1] - tris[:, 0]
        e2 = tris[:, 2] - tris[:, 0]
        g = np.cross(e1, e2)
        self.face_normal = (g / np.linalg.norm(g, axis=1, keepdims=True)).astype(np.float32)
        self.eps = np.float32(scene.ray_epsilon)
        t0 = time.perf_counter()
        self._scene = rtcore_scene.EmbreeScene()
        self._mesh = TriangleMesh(self._scene, tris)
        # Commit the BVH now (embreex commits lazily on the first query).
        self._scene.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32) / np.sqrt(3, dtype=np.float32),
                        query="OCCLUDED")
        self.build_seconds = time.perf_counter() - t0
        self.threads = num_threads()
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        self.rays_traced = 0
        self.seconds = 0.0

    def __getstate__(self):  # Embree scenes do not pickle; rebuild on the other side.
        raise TypeError("Tracer cannot be pickled; build one per process")

    def _map(self, fn, n):
        starts = list(range(0, n, _CHUNK))
        if self._pool is None or len(starts) == 1:
            return [fn(s, min(s + _CHUNK, n)) for s in starts]
        return list(self._pool.map(lambda s: fn(s, min(s + _CHUNK, n)), starts))

    def intersect(self, origins: np.ndarray, directions: np.ndarray) -> Hits:
        """Closest hits of rays (directions need not be unit; `t` is in their units)."""
        o = np.array(origins, np.float32, order="C")  # embreex needs writeable buffers
        d = np.array(directions, np.float32, order="C")
        n = len(o)
        t = np.empty(n, np.float32)
        prim = np.empty(n, np.int32)
        u = np.empty(n, np.float32)
        v = np.empty(n, np.float32)

        def run(a, b):
            r = self._scene.run(o[a:b], d[a:b], output=1)
            t[a:b], prim[a:b], u[a:b], v[a:b] = r["tfar"], r["primID"], r["u"], r["v"]

        t0 = time.perf_counter()
        self._map(run, n)
        self.seconds += time.perf_counter() - t0
        self.rays_traced += n
        miss = prim < 0
        t[miss] = np.inf
        prim[miss] = -1
        return Hits(t, prim, u, v)

    def occluded(self, origins: np.ndarray, directions: np.ndarray, tmax: np.ndarray) -> np.ndarray:
        """`True` where something blocks the ray within `(0, tmax)`; `tmax` may be `inf`.

        float32 C-contiguous writeable inputs are used as they are (no copy)."""
        o = np.require(origins, np.float32, ["C", "W"])  # embreex needs writeable buffers
        d = np.require(directions, np.float32, ["C", "W"])
        n = len(o)
        tm = np.asarray(tmax, np.float32)
        if tm.shape != (n,):
            tm = np.broadcast_to(tm, (n,))
        tm = np.require(tm, np.float32, ["C", "W"])
        out = np.empty(n, bool)

        def run(a, b):
            out[a:b] = self._scene.run(o[a:b], d[a:b], query="OCCLUDED", dists=tm[a:b]) != -1

        t0 = time.perf_counter()
        if n:
            self._map(run, n)
        self.seconds += time.perf_counter() - t0
        self.rays_traced += n
        return out

    def surface(self, origins: np.ndarray, directions: np.ndarray, hits: Hits) -> Surface:
        """Position, normals (flipped towards the ray origin) and material at the hits."""
        hit = hits.hit
        prim = np.where(hit, hits.prim, 0)
        t = np.where(hit, hits.t, 0).astype(np.float32)
        pos = (origins + t[:, None] * directions).astype(np.float32)
        ng = self.face_normal[prim]
        if self.corner_normals is not None:
            cn = self.corner_normals[prim]
            w0 = (1 - hits.u - hits.v)[:, None]
            ns = w0 * cn[:, 0] + hits.u[:, None] * cn[:, 1] + hits.v[:, None] * cn[:, 2]
            length = np.linalg.norm(ns, axis=1, keepdims=True)
            ns = np.where(length > 1e-8, ns / np.maximum(length, 1e-8), ng)
        else:
            ns = ng
        facing = np.einsum("ij,ij->i", ng, directions) > 0  # geometric normal points away from the ray
        ng = np.where(facing[:, None], -ng, ng)
        ns = np.where((np.einsum("ij,ij->i", ns, directions) > 0)[:, None], -ns, ns)
        zero = ~hit[:, None]
        return Surface(
            position=np.where(zero, 0, pos).astype(np.float32),
            normal=np.where(zero, 0, ns).astype(np.float32),
            geometric_normal=np.where(zero, 0, ng).astype(np.float32),
            material=self._texel(prim, hits.u, hits.v,
                                 np.where(hit, self.face_material[prim], -1).astype(np.int32)),
            hit=hit,
        )

    def shadow_rays(self, x: np.ndarray, n: np.ndarray, kind: np.ndarray, lpos: np.ndarray,
                    lnormal: np.ndarray):
        """Shadow-ray origins, unit directions and lengths from points to lights (docs/design.md §1).

        float32 throughout, with in-place updates (a few temporaries of the batch's size)."""
        origin = np.multiply(np.asarray(n, np.float32), self.eps, dtype=np.float32)
        origin += np.asarray(x, np.float32)
        to = np.array(lpos, np.float32)  # a fresh buffer: the directions are built in it
        to -= origin
        dist = np.sqrt(np.einsum("ij,ij->i", to, to))
        directional = np.asarray(kind) == DIRECTIONAL
        # flat division by the repeated lengths: numpy's broadcast over a last axis of 3 runs
        # length-3 inner loops (several times slower); same values as ``to / dist[:, None]``
        to.reshape(-1)[:] /= np.repeat(np.maximum(dist, np.float32(1e-30)), 3)
        tmax = dist
        tmax -= self.eps
        if directional.any():
            to[directional] = np.asarray(lnormal, np.float32)[directional]
            tmax[directional] = np.inf
        return origin, to, tmax

    def _light_arrays(self, lights):
        """float32 position / normal and int kind of `lights` (cached per `Lights` object)."""
        cached = getattr(self, "_lights_cache", None)
        if cached is None or cached[0] is not lights:
            cached = (lights, np.asarray(lights.kind), np.asarray(lights.position, np.float32),
                      np.asarray(lights.normal, np.float32))
            self._lights_cache = cached
        return cached[1:]

    def visible(self, x: np.ndarray, n: np.ndarray, lights, light_index: np.ndarray) -> np.ndarray:
        """Visibility (bool) between points `x` (normals `n`) and lights `light_index` of `lights`."""
        li = np.asarray(light_index)
        kind, lpos, lnormal = self._light_arrays(lights)
        return self.unoccluded(*self.shadow_rays(x, n, kind[li], lpos[li], lnormal[li]))

    def unoccluded(self, origin: np.ndarray, direction: np.ndarray, tmax: np.ndarray) -> np.ndarray:
        """Visibility (bool) of shadow rays built as `shadow_rays` builds them (a ray of length
        ``tmax <= 0``, a light closer than ``eps``, counts as blocked)."""
        ok = tmax > 0
        if ok.all():  # the usual case: no mask copies
            return ~self.occluded(origin, direction, tmax)
        vis = np.zeros(len(ok), bool)
        vis[ok] = ~self.occluded(origin[ok], direction[ok], tmax[ok])
        return vis

    def reset_stats(self):
        self.rays_traced = 0
        self.seconds = 0.0

    def set_threads(self, threads: int) -> int:
        """Trace with `threads` threads from now on (a render with ``workers=N`` traces its camera
        rays with N, docs/design.md §8); returns the previous count."""
        old = self.threads
        threads = max(1, int(threads))
        if threads != old:
            if self._pool is not None:
                self._pool.shutdown(wait=True)
            self.threads = threads
            self._pool = ThreadPoolExecutor(threads) if threads > 1 else None
        return old


class SurfaceTracer:
    """Closest hits against triangles of their own, apart from the scene's `Tracer` (whose
    statistics it leaves alone): the area emitters the camera sees (`jaxcuts._background`).
    `face_normal` is each triangle's unit normal from its winding, ``(v1 - v0) x (v2 - v0)``."""

    def __init__(self, triangles):
        tris = np.ascontiguousarray(triangles, np.float32).reshape(-1, 3, 3)
        g = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
        self.face_normal = (g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-30)).astype(np.float32)
        self.triangles = tris
        self._scene = rtcore_scene.EmbreeScene()
        self._mesh = TriangleMesh(self._scene, tris)
        self.threads = num_threads()
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        self.rays_traced = 0
        self.seconds = 0.0

    __getstate__ = Tracer.__getstate__
    _map = Tracer._map
    intersect = Tracer.intersect
    set_threads = Tracer.set_threads


class LightVisibility:
    """``visibility(x, n, light_index) -> bool`` between shading points and the lights of `lights`
    (the `visibility_fn` of `jaxcuts._cuts.search`).

    It also exposes its `tracer`: the search then builds the shadow rays of each pass in its own
    kernels (`ray_epsilon` is the offset ``eps`` of docs/design.md §1) and hands them to
    `Tracer.unoccluded`, which skips the numpy construction of `shadow_rays`.
    """

    def __init__(self, tracer: Tracer, lights):
        self.tracer = tracer
        self.lights = lights
        self.ray_epsilon = float(tracer.eps)

    def __call__(self, x, n, light_index):
        return self.tracer.visible(x, n, self.lights, light_index)


def tracer_for(scene) -> Tracer:
    """The scene's cached `Tracer` (built on first use)."""
    tr = scene.cache.get("embree")
    if tr is None:
        tr = Tracer(scene)
        scene.cache["embree"] = tr
    return tr
