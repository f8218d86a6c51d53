"""`render()`: camera rays -> G-buffer -> a method -> image and statistics.

A *method* is a function ``method(ctx: RenderContext) -> MethodOutput`` that shades the hit
shading points of `ctx.points`; methods are registered by name in `METHODS` (lazily imported so
that `exact` needs nothing else). Everything per point is flat: ``P = pixels * spp`` points, of
which the hit ones are passed to the method in scan order (pixel-major, then sample).
"""

from __future__ import annotations

import dataclasses
import importlib
import time
from typing import Any, Callable

import numpy as np

from ._embree import tracer_for
from ._errors import SceneError
from ._options import Options, check_float, check_int, check_spp
from ._scene import Scene


@dataclasses.dataclass
class GBuffer:
    """Per-pixel surface attributes of the first camera sample (docs/design.md §7)."""

    position: np.ndarray  # (H, W, 3) float32
    normal: np.ndarray  # (H, W, 3) shading normal facing the camera
    albedo: np.ndarray  # (H, W, 3) diffuse albedo
    material: np.ndarray  # (H, W) int32, -1 where nothing was hit
    hit: np.ndarray  # (H, W) bool
    wo: np.ndarray  # (H, W, 3) unit direction towards the camera


@dataclasses.dataclass
class ShadingPoints:
    """Flat shading points handed to a method (all hit)."""

    position: np.ndarray  # (n, 3) float32
    normal: np.ndarray  # (n, 3) float32, facing the camera
    wo: np.ndarray  # (n, 3) float32, towards the camera
    material: np.ndarray  # (n,) int32
    pixel: np.ndarray  # (n,) int64 flat pixel index (row * W + col)
    sample: np.ndarray  # (n,) int32 camera sample index within the pixel

    def __len__(self):
        return int(self.position.shape[0])

    def subset(self, index) -> "ShadingPoints":
        return ShadingPoints(*(getattr(self, f.name)[index] for f in dataclasses.fields(self)))


@dataclasses.dataclass
class RenderContext:
    """What a method gets: the scene, its Embree tracer, the points and the options."""

    scene: Scene
    tracer: Any  # jaxcuts._embree.Tracer
    points: ShadingPoints
    options: Options  # the method's own subclass, validated by `render`
    progress: bool = True
    # what a render split into parts computed once for this part (`jaxcuts._parallel`):
    # ``clustering`` for the spatial method (its clusters, numbered within the part)
    hints: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class MethodOutput:
    """What a method returns.

    - `radiance`: `(n, 3)` float32 per shading point.
    - `per_point`: maps such as ``cut_size``, ``search_steps``, ``shadow_rays``, ``error_bound``
      (RGB or luminance), ``over_split``, each `(n,)` or `(n, 3)`; averaged into the stats and
      turned into per-pixel images.
    - `stats`: scalars (times in seconds as ``time_<stage>_s``, counts).
    """

    radiance: np.ndarray
    per_point: dict = dataclasses.field(default_factory=dict)
    stats: dict = dataclasses.field(default_factory=dict)
    cuts: "CutSet | None" = None
    labels: tuple = ()  # per_point keys that are ids (e.g. "cluster"): mapped, never averaged
    # the disjoint stages among the `stats` times (their sum, with the render's own stages, is
    # the render's breakdown: ``stats["time_other_s"]`` is what they leave of ``time_total_s``)
    stages: tuple = ("time_tree_s", "time_search_s", "time_visibility_s", "time_shading_s",
                     "compile_s", "time_overhead_s")


# the render's own stages, around the method's (`MethodOutput.stages`)
RENDER_STAGES = ("time_embree_build_s", "time_camera_s", "time_image_s")


@dataclasses.dataclass
class CutSet:
    """The final cuts of a render, held fixed for differentiable shading (`jaxcuts.shading_function`).

    Row i belongs to shading point i of `points`; `nodes[i]` lists its cut's node ids (padded with
    -1) in `tree`, and `visible[i]` the visibility of each node's representative at that point.
    """

    points: ShadingPoints
    nodes: np.ndarray  # (n, K) int32, -1 = empty slot
    visible: np.ndarray  # (n, K) bool
    tree: Any  # jaxcuts._tree.LightTree


@dataclasses.dataclass
class RenderResult:
    """A rendered image with its G-buffer, statistics and per-pixel maps.

    `maps` holds per-pixel images of the method's per-point outputs (e.g. ``cut_size``,
    ``error_bound``), averaged over the samples of each pixel. When only a subset of pixels was
    rendered, `pixels` lists their flat indices and the image is zero elsewhere.
    """

    image: np.ndarray
    gbuffer: GBuffer
    stats: dict
    maps: dict
    method: str
    options: dict
    pixels: np.ndarray | None = None
    cuts: CutSet | None = None

    @property
    def pixel_values(self) -> np.ndarray:
        """`(k, 3)` radiance of the rendered pixels, in increasing flat index (all pixels when no subset
        was asked)."""
        flat = self.image.reshape(-1, 3)
        return flat if self.pixels is None else flat[self.pixels]


# name -> "module:function:OptionsClass" (imported on first use; the options class, a frozen
# `jaxcuts._options.Options` subclass of the same module, is what the method reads)
METHODS: dict[str, str] = {
    "exact": "jaxcuts._exact:render_exact:ExactOptions",
    "lightcuts": "jaxcuts._cuts:render_lightcuts:LightcutsOptions",
    "spatial": "jaxcuts._spatial:render_spatial:SpatialOptions",
    "reconstruction": "jaxcuts._coherence:render_reconstruction:ReconstructionOptions",
    "coherent": "jaxcuts._coherence:render_coherent:CoherentOptions",
}

DEFAULTS = dict(error_ratio=0.02, max_cut=1000, grid_res=None, angle_deg=10.0, seed=0)


def get_method(name: str) -> tuple[Callable[[RenderContext], MethodOutput], type[Options]]:
    """The method registered as `name` and its options class (a `SceneError` if there is none)."""
    if name not in METHODS:
        raise SceneError(f"method: unknown method {name!r} (choose from {', '.join(METHODS)})")
    mod, fn, cls = METHODS[name].split(":")
    try:
        module = importlib.import_module(mod)
    except ModuleNotFoundError as e:
        if e.name == mod:
            raise SceneError(f"method: {name!r} is not available in this build") from None
        raise
    return getattr(module, fn), getattr(module, cls)


def method_options(method: str, **kwargs) -> Options:
    """The validated options object `render(scene, method, **kwargs)` passes to the method."""
    return get_method(method)[1].from_kwargs(kwargs, method)


def check_options(opts: dict, *, spp: int = 1, width: int | None = None, height: int | None = None) -> dict:
    """Validate the common render options (raises `SceneError` naming the parameter); returns `opts`.

    The checkers are the option classes' own (`jaxcuts._options`), so the CLI and sweeps can check
    before loading a scene and get the messages `render` would give."""
    check_spp(spp)
    for name, val in (("width", width), ("height", height)):
        if val is not None:
            check_int(name, val, 1, 16384)
    check_float("error_ratio", opts["error_ratio"], 0.0, 1.0, open_lo=True, open_hi=True)
    check_int("max_cut", opts["max_cut"], 1, 1_000_000)
    if opts["grid_res"] is not None:  # None: `default_grid_res` of the image, filled in by `render`
        check_int("grid_res", opts["grid_res"], 1, 4096)
    check_float("angle_deg", opts["angle_deg"], 0.0, 180.0)
    check_int("seed", opts["seed"], 0)
    return opts


def gbuffer(scene: Scene, *, spp: int = 1, seed: int = 0, rays: bool = False):
    """Trace camera rays. Returns (GBuffer of the first sample, all points incl. misses, hit mask,
    seconds), and with `rays` a fifth item ``(origins (P, 3), hit distances (P,) along the
    directions -wo, inf for a miss)``. Points are in scan order: pixel-major, then sample."""
    tracer = tracer_for(scene)
    cam = scene.camera
    t0 = time.perf_counter()
    o, d = cam.generate_rays(spp=spp, seed=seed)
    hits = tracer.intersect(o, d)
    surf = tracer.surface(o, d, hits)
    seconds = time.perf_counter() - t0
    h, w = cam.height, cam.width
    mt = scene.material_table
    mat = surf.material
    albedo = np.where(surf.hit[:, None], mt.albedo[np.maximum(mat, 0)], 0).astype(np.float32)
    wo = (-d).astype(np.float32)
    first = slice(None, None, spp)
    gb = GBuffer(
        position=surf.position[first].reshape(h, w, 3),
        normal=surf.normal[first].reshape(h, w, 3),
        albedo=albedo[first].reshape(h, w, 3),
        material=mat[first].reshape(h, w),
        hit=surf.hit[first].reshape(h, w),
        wo=wo[first].reshape(h, w, 3),
    )
    n = len(o)
    pts = ShadingPoints(surf.position, surf.normal, wo, mat,
                        np.repeat(np.arange(h * w, dtype=np.int64), spp),
                        np.tile(np.arange(spp, dtype=np.int32), h * w))
    assert len(pts) == n
    if rays:
        return gb, pts, surf.hit, seconds, (o, hits.t)
    return gb, pts, surf.hit, seconds


def _pixel_sums(pixel: np.ndarray, val: np.ndarray, n: int) -> np.ndarray:
    """Per-pixel sums (float64, ``(n,) + val.shape[1:]``) of the per-point `val`: `np.bincount`
    per channel, many times faster than ``np.add.at``."""
    val = np.asarray(val, np.float64)
    # float64 even with no points at all (bincount of empty weights is int64: a subset of misses)
    if val.ndim == 1:
        return np.bincount(pixel, val, minlength=n).astype(np.float64, copy=False)
    flat = val.reshape(len(val), int(np.prod(val.shape[1:])))
    out = np.stack([np.bincount(pixel, flat[:, c], minlength=n).astype(np.float64, copy=False)
                    for c in range(flat.shape[1])], 1)
    return out.reshape((n,) + val.shape[1:])


def _pixel_subset(pixels, h: int, w: int) -> np.ndarray:
    p = np.asarray(pixels)
    if p.ndim == 2 and p.shape[1] == 2:  # (row, col)
        if np.any((p[:, 0] < 0) | (p[:, 0] >= h) | (p[:, 1] < 0) | (p[:, 1] >= w)):
            raise SceneError("pixels: (row, col) outside the image")
        p = p[:, 0].astype(np.int64) * w + p[:, 1]
    elif p.ndim == 1:
        if np.any((p < 0) | (p >= h * w)):
            raise SceneError("pixels: flat index outside the image")
        p = p.astype(np.int64)
    else:
        raise SceneError(f"pixels: expected flat indices (k,) or (row, col) pairs (k, 2), got {p.shape}")
    return np.unique(p)


def render(scene: Scene, method: str = "lightcuts", *, error_ratio: float = 0.02, max_cut: int = 1000,
           grid_res: int | None = None, angle_deg: float = 10.0, seed: int = 0, spp: int = 1,
           width: int | None = None, height: int | None = None, pixels=None, progress: bool = False,
           workers: int | None = None, scheduler: str | None = None, part_points: int | None = None,
           hide_emitters: bool | None = None, count_vpl_bound: bool = False,
           **method_options) -> RenderResult:
    """Render `scene` with one of the methods ("exact", "lightcuts", "spatial", "reconstruction",
    "coherent").

    **Arguments:**

    - `error_ratio`, `max_cut`: the Lightcuts criterion (docs/design.md §3).
    - `grid_res`, `angle_deg`: the spatial clustering of the paper (docs/design.md §4). `grid_res`
      None (the default): the paper's 40 from 320x240 camera samples and 16,384 lights up,
      coarser below either, to 10 at 160x120 or 1,024 lights and no coarser
      (`jaxcuts._spatial.method.default_grid_res`; ``result.options["grid_res"]`` says which).
    - `seed`: representatives of the light tree and camera jitter.
    - `spp`: camera samples per pixel (1: through the pixel centre; more: stratified, jittered,
      box filter).
    - `width`, `height`: override the camera resolution.
    - `pixels`: render only these pixels (flat indices or `(row, col)` pairs); the rest of the
      image is zero. Used for ground truth on big scenes.
    - `progress`: show a tqdm bar on stderr.
    - `workers`: worker processes the render is split over (1: this process, one core). By
      default (none of `workers`, `scheduler`, `part_points` given) one per usable core
      (`jaxcuts._parallel.default_workers`: the fastest on 2 cores), for an image of at least
      two parts; a smaller one, or any render in a process with ``$JAXCUTS_THREADS`` set or in
      a worker process, is one part in this process, threaded. The parts depend on the input
      only, so the result does not depend on `workers` (docs/design.md §8). `scheduler`:
      ``"tcp://host:port"`` of a Dask cluster that runs the parts instead. `part_points`: shading
      points per part at least
      (`jaxcuts._parallel.PART_POINTS`; for ``spatial`` twice that, or half the image where that
      is less: `jaxcuts._parallel.method_part_points`; fewer points: one part, in this process).
    - `hide_emitters`: keep the camera's misses black instead of showing the scene's
      environment there, and do not show the area emitters the camera rays hit (`jaxcuts._background`,
      Mitsuba's integrator option of that name; not a light path: no cut or statistic changes).
      Default (None): the scene's ``info["hide_emitters"]`` (a Mitsuba file's integrator sets it),
      else False.
    - `count_vpl_bound`: measure the light the VPL bound removed (``vpl_bound_removed_image``,
      ``vpl_bound_removed``: `jaxcuts._vpl_bound`), when some light is bounded. A statistic that
      costs time (shadow rays of its own, 1.7 % of a temple render), so it is off, as the spatial
      method's `count_over_split` is.
    - other keyword arguments go to the method (e.g. ``block_size`` of reconstruction cuts).

    **Returns:** a `RenderResult`.
    """
    from ._config import maybe_enable_compilation_cache

    maybe_enable_compilation_cache()  # compile once per machine (docs/design.md §6)
    t_start = time.perf_counter()
    opts = check_options(dict(error_ratio=error_ratio, max_cut=max_cut, grid_res=grid_res,
                              angle_deg=angle_deg, seed=seed), spp=spp, width=width, height=height)
    fn, options_class = get_method(method)
    if width is not None or height is not None:
        scene = scene.with_camera(scene.camera.with_resolution(width, height))
    cam = scene.camera
    if opts["grid_res"] is None:  # the image's default grid (all methods record it)
        from ._spatial.method import default_grid_res

        opts["grid_res"] = default_grid_res(cam.width, cam.height, spp, len(scene.lights))
    options = options_class.from_kwargs(dict(opts, spp=spp, **method_options), method)
    from . import _parallel

    explicit_workers = workers is not None
    workers, scheduler, part_points = _parallel.check_settings(workers, scheduler, part_points, method)
    h, w = cam.height, cam.width
    t0 = time.perf_counter()
    tracer = tracer_for(scene)
    t_embree = time.perf_counter() - t0
    tracer.reset_stats()
    threads = tracer.set_threads(workers) if explicit_workers else None  # workers=1: one core
    from ._config import render_threads

    try:
        gb, pts, hit, t_camera, (ray_origin, ray_t) = gbuffer(scene, spp=spp, seed=seed, rays=True)
        subset, points = _shaded_points(pts, hit, pixels, h, w)
        camera_rays = tracer.rays_traced
        tracer.reset_stats()
        with render_threads(workers if explicit_workers else None):
            out, parallel_stats = _parallel.run_method(  # the parts (docs/design.md §8)
                fn, method, scene, tracer, points, options, workers=workers, scheduler=scheduler,
                part_points=part_points, progress=progress)
    finally:
        if threads is not None:
            tracer.set_threads(threads)
    t_image = time.perf_counter()
    image, maps, stats = _assemble(out, points, method, h, w, spp)
    from ._background import add_background  # the environment and emitters seen (docs/design.md §1)

    if hide_emitters is None:
        hide_emitters = scene.info.get("hide_emitters", False)
    image = add_background(scene, image, pts.wo, hit, pts.pixel, spp, subset=subset, hide=hide_emitters,
                           origins=ray_origin, t=ray_t, threads=workers if explicit_workers else None)
    stats["time_image_s"] = time.perf_counter() - t_image
    stats.setdefault("shadow_rays", int(tracer.rays_traced))
    if count_vpl_bound:  # the VPL bound's removed energy ({} when no light is bounded)
        from ._vpl_bound import bound_stats

        stats.update(bound_stats(scene, tracer, points, out.radiance))
    stats.update(
        method=method,
        scene=scene.name,
        width=w,
        height=h,
        spp=spp,
        points=int(len(points)),
        pixels_rendered=int(h * w if subset is None else len(subset)),
        lights=int(len(scene.lights)),
        triangles=int(scene.num_triangles),
        camera_rays=int(camera_rays),
        time_embree_build_s=float(t_embree),
        time_camera_s=float(t_camera),
        time_embree_s=float(tracer.seconds),
    )
    stats.update(parallel_stats)
    stats["time_total_s"] = float(time.perf_counter() - t_start)
    # the breakdown: disjoint named stages, and what they leave (docs/design.md §3, statistics)
    stages = [k for k in RENDER_STAGES + tuple(out.stages) if isinstance(stats.get(k), float)]
    stats["stages"] = ",".join(stages)
    stats["time_other_s"] = max(0.0, stats["time_total_s"] - sum(stats[k] for k in stages))
    result_options = dict(opts, **options.as_dict())  # grid_res, angle_deg kept for every method
    for k, v in result_options.items():
        if isinstance(v, (int, float, str, bool)):
            stats.setdefault(f"param_{k}", v)
    return RenderResult(image=image, gbuffer=gb, stats=stats, maps=maps, method=method,
                        options=result_options, pixels=subset, cuts=out.cuts)


def _shaded_points(pts: ShadingPoints, hit: np.ndarray, pixels, h: int, w: int):
    """The hit points to shade, in scan order, restricted to `pixels` when given; returns
    ``(subset, points)`` with `subset` the flat pixel indices (None: the whole image)."""
    subset = None
    sel = hit
    if pixels is not None:
        subset = _pixel_subset(pixels, h, w)
        mask = np.zeros(h * w, bool)
        mask[subset] = True
        sel = hit & mask[pts.pixel]
    return subset, pts.subset(np.nonzero(sel)[0])


def _assemble(out: MethodOutput, points: ShadingPoints, method: str, h: int, w: int, spp: int):
    """The method's per-point output as an image (box filter over each pixel's samples, misses
    black), per-pixel maps (means; ids of `out.labels` from the pixel's first sample, -1 where
    nothing was shaded) and the stats (the method's, plus ``<key>_mean`` per point)."""
    radiance = np.asarray(out.radiance, np.float32)
    if radiance.shape != (len(points), 3):
        raise RuntimeError(f"method {method!r} returned radiance of shape {radiance.shape}")
    image = (_pixel_sums(points.pixel, radiance, h * w) / spp).astype(np.float32).reshape(h, w, 3)
    maps = {}
    stats: dict = {}
    npix_points = max(len(points), 1)
    cnt = np.maximum(np.bincount(points.pixel, minlength=h * w), 1).astype(np.float64)
    for key, val in out.per_point.items():
        val = np.asarray(val)
        if key in out.labels:
            lab = np.full(h * w, -1, np.int64)
            lab[points.pixel[::-1]] = val[::-1]
            maps[key] = lab.reshape(h, w)
            continue
        per = _pixel_sums(points.pixel, val, h * w)
        per /= cnt.reshape((-1,) + (1,) * (val.ndim - 1))
        maps[key] = per.astype(np.float32).reshape((h, w) + val.shape[1:])
        if val.ndim == 1:
            stats[f"{key}_mean"] = float(val.sum() / npix_points)
    stats.update(out.stats)
    return image, maps, stats
