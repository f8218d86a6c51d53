"""Pieces shared by the two image-coherence baselines (docs/design.md §5).

- `Samples`: the first camera sample of any pixel, traced on demand when the render did not ask for
  it (blocks' corner and centre pixels of a pixel-subset render).
- Cut algebra: `merge_cuts` (common refinement / coarsening of several cuts), `_rows`, `_cut_pairs`,
  `_pack_left`.
- `shade_cuts`: radiance of fixed cuts with given visibility, in jitted tiles.
- `_search`, `_search_from`: the shared vectorized search of `jaxcuts._cuts.search` (never a fork)
  with the method's options; a restricted search is an ``initial_frontier``.
- `PointValues`: the per-point results a method fills in stage by stage.
- Geometric tests of block agreement: `_normals_agree`, `_coplanar`.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from .._aot import kernel
from .._cuts import SPLIT_FRACTION
from .._options import Options, check_float
from .._radiometry import LUMA, contribution

_LUMA = np.asarray(LUMA, np.float64)
_SHADE_SLOTS = 1 << 17
_TIME_KEYS = ("time_search_s", "time_visibility_s", "time_shading_s", "compile_s", "time_overhead_s")


@dataclasses.dataclass(frozen=True)
class BlockOptions(Options):
    """The options both image-coherence baselines share, beside the common ones:

    - `block_angle_deg`: the samples' (corners') normals must lie within this angle of each
      other (25).
    - `split_fraction`: of the searches (Lightcuts' `SPLIT_FRACTION`).
    """

    block_angle_deg: float = 25.0
    split_fraction: float = SPLIT_FRACTION

    def __post_init__(self):
        super().__post_init__()
        check_float("block_angle_deg", self.block_angle_deg, 0.0, 180.0)
        check_float("split_fraction", self.split_fraction, 0.0, 1.0)


# --------------------------------------------------------------------------------------------
# First samples of pixels
# --------------------------------------------------------------------------------------------

class Samples:
    """The first camera sample of any pixel of the image (traced on demand when missing).

    `index(pixels)` gives, for flat pixel indices, the row in `points` (the method's own shading
    points followed by those traced here) of the pixel's first sample, or -1 where the camera ray
    missed.
    """

    def __init__(self, ctx):
        self.ctx = ctx
        cam = ctx.scene.camera
        self.h, self.w = cam.height, cam.width
        pts = ctx.points
        self.first = np.full(self.h * self.w, -2, np.int64)  # -2 unknown, -1 miss
        s0 = np.nonzero(pts.sample == 0)[0]
        self.first[pts.pixel[s0]] = s0
        self.points = pts
        self.extra_camera_rays = 0
        self.seconds = 0.0

    def index(self, pixels) -> np.ndarray:
        pixels = np.asarray(pixels, np.int64)
        unknown = np.unique(pixels[self.first[pixels] == -2])
        if len(unknown):
            self._trace(unknown)
        return self.first[pixels]

    def _trace(self, pixels):
        from .._render import ShadingPoints

        t0 = time.perf_counter()
        ctx = self.ctx
        spp = int(ctx.options.spp)
        o, d = ctx.scene.camera.generate_rays(spp=spp, seed=int(ctx.options.seed))
        rows = pixels * spp
        o, d = o[rows], d[rows]
        tracer = ctx.tracer
        hits = tracer.intersect(o, d)
        surf = tracer.surface(o, d, hits)
        self.extra_camera_rays += len(pixels)
        hit = surf.hit
        self.first[pixels[~hit]] = -1
        k = int(hit.sum())
        if k:
            new = ShadingPoints(surf.position[hit], surf.normal[hit], (-d[hit]).astype(np.float32),
                                surf.material[hit], pixels[hit], np.zeros(k, np.int32))
            base = len(self.points)
            self.points = _concat_points(self.points, new)
            self.first[pixels[hit]] = base + np.arange(k)
        self.seconds += time.perf_counter() - t0


_Samples = Samples  # the name before the package split


def _concat_points(a, b):
    from .._render import ShadingPoints

    return ShadingPoints(*(np.concatenate([getattr(a, f.name), getattr(b, f.name)])
                           for f in dataclasses.fields(ShadingPoints)))


# --------------------------------------------------------------------------------------------
# Per-point results
# --------------------------------------------------------------------------------------------

@dataclasses.dataclass
class PointValues:
    """Per-point results of a method: radiance ``(n, 3)`` float32, ``cut_size`` (n,) int32,
    ``search_steps`` and ``shadow_rays`` (n,) float64 (shared work is charged in fractions)."""

    radiance: np.ndarray
    cut_size: np.ndarray
    search_steps: np.ndarray
    shadow_rays: np.ndarray

    @classmethod
    def zeros(cls, n: int) -> "PointValues":
        return cls(np.zeros((n, 3), np.float32), np.zeros(n, np.int32), np.zeros(n, np.float64),
                   np.zeros(n, np.float64))

    def put(self, index, radiance, cut_size, search_steps, shadow_rays):
        """Set the four values of the points `index`."""
        self.radiance[index] = radiance
        self.cut_size[index] = cut_size
        self.search_steps[index] = search_steps
        self.shadow_rays[index] = shadow_rays

    def spread(self, steps: float, rays: float):
        """Charge work that served no point of its own (a sample outside a pixel-subset render)
        evenly to every point, so the totals stay right."""
        n = len(self.cut_size)
        if n and (steps or rays):
            self.search_steps += steps / n
            self.shadow_rays += rays / n


# --------------------------------------------------------------------------------------------
# Cut algebra
# --------------------------------------------------------------------------------------------

def _intervals(tree, nodes):
    """Leaf-order interval ``[start, end)`` of node ids (the lights under a node are contiguous in
    ``tree.leaf_order``, and the intervals of a forest are laminar)."""
    start = np.asarray(tree.start, np.int64)[nodes]
    return start, start + np.asarray(tree.num_leaves, np.int64)[nodes]


def merge_cuts(tree, group, nodes, *, mode: str):
    """Per group, the common refinement (``"fine"``) or coarsening (``"coarse"``) of several cuts.

    A cut is a set of tree nodes whose leaf intervals partition the lights; the union of several
    cuts is a laminar family of intervals. Its *minimal* members (no other member inside) form the
    coarsest cut that refines every input cut -- each light goes to the deepest input node above
    it; its *maximal* members (no member around them) form the finest cut coarser than every input.

    **Arguments:** `group` (m,) int and `nodes` (m,) int: the pairs (group, node) of all the input
    cuts of all groups (duplicates allowed, ``node < 0`` ignored); `mode`: ``"fine"`` or ``"coarse"``.

    **Returns:** ``(group, node)`` of the merged cuts, sorted by group then leaf order.
    """
    group = np.asarray(group, np.int64)
    nodes = np.asarray(nodes, np.int64)
    ok = nodes >= 0
    group, nodes = group[ok], nodes[ok]
    m = int(np.asarray(tree.kind).shape[0])
    key = np.unique(group * m + nodes)
    group, nodes = key // m, key % m
    start, end = _intervals(tree, nodes)
    order = np.lexsort((-(end - start), start, group))
    group, nodes, start, end = group[order], nodes[order], start[order], end[order]
    if len(group) == 0:
        return group, nodes
    if mode == "fine":
        nxt_group = np.append(group[1:], -1)
        nxt_start = np.append(start[1:], np.iinfo(np.int64).max)
        keep = (nxt_group != group) | (nxt_start >= end)
    elif mode == "coarse":
        span = int(end.max()) + 1
        key_end = group * span + end
        prev = np.maximum.accumulate(np.concatenate([[-1], key_end[:-1]]))
        keep = prev <= group * span + start
    else:  # pragma: no cover - internal
        raise ValueError(f"mode: {mode!r}")
    return group[keep], nodes[keep]


def _rows(group, values, n_groups, fill=-1, dtype=np.int32):
    """Pack (group, value) pairs (sorted by group) into rows ``(n_groups, w)`` padded with `fill`."""
    counts = np.bincount(group, minlength=n_groups)
    width = max(int(counts.max()) if len(counts) else 0, 1)
    out = np.full((n_groups, width), fill, dtype)
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])
    pos = np.arange(len(group)) - first[group]
    out[group, pos] = values
    return out, counts


def _cut_pairs(cut):
    """(row, node) pairs of a padded cut array."""
    r, j = np.nonzero(cut >= 0)
    return r, cut[r, j]


def _pack_left(nodes, *companions):
    """Rows with their non-negative entries moved to the left (order kept), trimmed; each array of
    `companions` (same shape, e.g. the cut's visibility) is moved along (padding: False / 0)."""
    keep = nodes >= 0
    width = max(int(keep.sum(1).max()) if len(nodes) else 0, 1)
    out = np.full((len(nodes), width), -1, np.int32)
    r, _ = np.nonzero(keep)
    pos = np.cumsum(keep, axis=1) - 1
    out[r, pos[keep]] = nodes[keep]
    if not companions:
        return out
    moved = []
    for c in companions:
        m = np.zeros((len(nodes), width), c.dtype)
        m[r, pos[keep]] = c[keep]
        moved.append(m)
    return (out, *moved)


# --------------------------------------------------------------------------------------------
# Shading with fixed cuts
# --------------------------------------------------------------------------------------------

@kernel
def _shade_tile(tarr, node, vis, x, n, wo, albedo, specular, exponent):
    """Radiance ``(T, 3)`` of fixed cuts ``node (T, K)`` (-1 empty) with visibility ``vis``."""
    i = jnp.maximum(node, 0)
    est = contribution(x[:, None], n[:, None], wo[:, None], albedo[:, None], specular[:, None],
                       exponent[:, None], tarr.kind[i], tarr.lpos[i], tarr.lnormal[i],
                       tarr.intensity[i], (vis & (node >= 0)).astype(jnp.float32),
                       None if tarr.clamp is None else tarr.clamp[0][i])
    return jnp.sum(est, axis=1)


def shade_cuts(tree, lights, points, materials, nodes, visible) -> np.ndarray:
    """Radiance of fixed cuts: ``sum_C f G V I_C`` at each node's representative (docs/design.md §3).

    **Arguments:** `points` (n shading points); `nodes` (n, K) int node ids, -1 empty; `visible`
    (n, K) bool. Evaluated in JAX in tiles of static, power-of-two shape.

    **Returns:** (n, 3) float32.
    """
    from .._cuts import _pad_rows, _pow2, tree_arrays

    tarr = tree_arrays(tree, lights)
    n = len(points)
    out = np.zeros((n, 3), np.float32)
    if n == 0:
        return out
    k = _pow2(max(nodes.shape[1], 1), 8)
    nodes = np.pad(nodes, ((0, 0), (0, k - nodes.shape[1])), constant_values=-1)
    visible = np.pad(visible, ((0, 0), (0, k - visible.shape[1])))
    tile = max(16, _SHADE_SLOTS // k)
    tile = min(tile, _pow2(n, 16))
    mat = np.maximum(np.asarray(points.material), 0)
    attrs = (np.asarray(points.position, np.float32), np.asarray(points.normal, np.float32),
             np.asarray(points.wo, np.float32), materials.albedo[mat], materials.specular[mat],
             materials.exponent[mat])
    for s in range(0, n, tile):
        e = min(n, s + tile)
        args = [jax.device_put(_pad_rows(a[s:e], tile)) for a in attrs]
        r = _shade_tile(tarr, jax.device_put(_pad_rows(nodes[s:e], tile, -1)),
                        jax.device_put(_pad_rows(visible[s:e], tile, False)), *args)
        out[s:e] = np.asarray(r)[:e - s]
    return out


def _visible_timed(ctx, acc, position, normal, reps):
    """Shadow rays from points to light representatives, timed into ``acc["time_visibility_s"]``."""
    t0 = time.perf_counter()
    vis = ctx.tracer.visible(position, normal, ctx.scene.lights, reps)
    acc["time_visibility_s"] = acc.get("time_visibility_s", 0.0) + time.perf_counter() - t0
    return vis


def _shade_timed(ctx, acc, tree, points, nodes, visible):
    """`shade_cuts`, timed into ``acc["time_shading_s"]``."""
    t0 = time.perf_counter()
    out = shade_cuts(tree, ctx.scene.lights, points, ctx.scene.material_table, nodes, visible)
    acc["time_shading_s"] = acc.get("time_shading_s", 0.0) + time.perf_counter() - t0
    return out


# --------------------------------------------------------------------------------------------
# Searches
# --------------------------------------------------------------------------------------------

def _search(ctx, tree, points, **kw):
    from .._cuts import search

    scene = ctx.scene
    lights = scene.lights
    tracer = ctx.tracer
    opts = ctx.options
    kw.setdefault("split_fraction", float(opts.split_fraction))
    return search(tree, lights, points, scene.material_table,
                  lambda x, n, li: tracer.visible(x, n, lights, li),
                  error_ratio=float(opts.error_ratio), max_cut=int(opts.max_cut),
                  **kw)


def _search_from(ctx, tree, points, frontier, acc):
    """Searches of `points`, each from its row of `frontier` (grouped by row width, as
    `jaxcuts._spatial` does, so rows are not padded to the widest)."""
    n = len(points)
    out = dict(radiance=np.zeros((n, 3), np.float32), cut_size=np.zeros(n, np.int32),
               search_steps=np.zeros(n, np.int32), shadow_rays=np.zeros(n, np.int32))
    if n == 0:
        return out
    size = (frontier >= 0).sum(1)
    width = np.maximum(8, 1 << np.ceil(np.log2(np.maximum(size, 1))).astype(np.int64))
    for wdt in np.unique(width):
        sel = np.nonzero(width == wdt)[0]
        rows = frontier[sel]
        rows = rows[:, :wdt] if rows.shape[1] >= wdt else np.pad(
            rows, ((0, 0), (0, wdt - rows.shape[1])), constant_values=-1)
        # rows are packed to the left: keep them so
        res = _search(ctx, tree, points.subset(sel), initial_frontier=rows)
        _acc(acc, res.stats)
        for k in out:
            out[k][sel] = getattr(res, k)
    return out


def _acc(acc: dict, st: dict):
    for k in _TIME_KEYS + ("passes",):
        if k in st:
            acc[k] = acc.get(k, 0) + st[k]


def _overhead(stats: dict, total: float, *others: float) -> float:
    """What the stage times of `stats` (and `others`) leave of `total` (never negative)."""
    left = total - sum(stats.get(k, 0.0) for k in _TIME_KEYS if k != "time_overhead_s")
    for t in others:
        left -= t
    return max(0.0, left)


# --------------------------------------------------------------------------------------------
# Geometric agreement
# --------------------------------------------------------------------------------------------

def _normals_agree(na, nb, cos_max):
    return np.einsum("...i,...i->...", na, nb) >= cos_max


def _coplanar(x, xa, na, sin_max):
    """`x` lies near the tangent plane of `(xa, na)`: ``|na . (x - xa)| <= sin_max |x - xa|``
    (a surface whose normals turn by at most the angle stays within it; a step between parallel
    surfaces -- a box top over the floor -- does not)."""
    d = np.asarray(x, np.float64) - xa
    return np.abs(np.einsum("...i,...i->...", na, d)) <= sin_max * np.linalg.norm(d, axis=-1) + 1e-12
