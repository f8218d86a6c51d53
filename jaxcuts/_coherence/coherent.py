"""Coherent lightcuts (the paper's [3]): one cut per coherent image block.

The image plane is subdivided progressively until the pixels of a block have similar cuts; one cut
is searched for each block and every pixel of the block is shaded with it, with its own
visibility. The driver `render_coherent` runs the stages of docs/design.md §5.2 in order, each
callable alone:

1. `quadtree` (over `subdivide`, testing blocks with `block_coherence` on the cached cuts of their
   five samples, `SampleCuts`);
2. `block_cuts`: one search per coherent leaf, with the block bound `block_bound`;
3. `shade_blocks` (coherent leaves) and `forced_leaf_search` (leaves that reached the minimum size);
4. `charge_sample_searches` and `coherent_stats`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from .._options import check_float, check_int
from .common import (_LUMA, BlockOptions, PointValues, Samples, _acc, _normals_agree, _overhead, _pack_left, _search,
                     _shade_timed, _visible_timed)

SCALE_CAP = 16.0


@dataclasses.dataclass(frozen=True)
class CoherentOptions(BlockOptions):
    """`method="coherent"` (coherent lightcuts): `BlockOptions` and

    - `max_block`, `min_block`: the quadtree's first and smallest blocks, in pixels (16, 2).
    - `similarity`: the least mean Jaccard index of the samples' cuts for a block to be a leaf (0.5).
    """

    max_block: int = 16
    min_block: int = 2
    similarity: float = 0.5

    def __post_init__(self):
        super().__post_init__()
        check_int("max_block", self.max_block, 1, 4096)
        check_int("min_block", self.min_block, 1, 4096)
        check_float("similarity", self.similarity, 0.0, 1.0)


# --------------------------------------------------------------------------------------------
# Blocks, their samples and the quadtree
# --------------------------------------------------------------------------------------------

def block_sample_pixels(r0, r1, c0, c1, w: int):
    """The five samples of blocks ``[r0, r1) x [c0, c1)``: the four corner pixels and the centre
    pixel, as flat indices ``(k, 5)`` (duplicates when a block is one pixel thick)."""
    r0, r1, c0, c1 = (np.asarray(a, np.int64) for a in (r0, r1, c0, c1))
    rr = np.stack([r0, r0, r1 - 1, r1 - 1, (r0 + r1 - 1) // 2], axis=1)
    cc = np.stack([c0, c1 - 1, c0, c1 - 1, (c0 + c1 - 1) // 2], axis=1)
    return rr * w + cc


def subdivide(h: int, w: int, max_block: int, min_block: int, is_leaf):
    """Progressive quadtree subdivision of an `h` x `w` image.

    Start from tiles of ``max_block`` x ``max_block`` pixels (smaller at the right and bottom
    edges); a block for which ``is_leaf(r0, r1, c0, c1) -> bool array`` is true, or whose sides
    are both at most `min_block`, is a leaf; the others are split at their middle row and column
    (a side of one pixel is not split). Every pixel ends in exactly one leaf.

    **Returns:** ``(leaves (k, 4) int64 of (r0, r1, c0, c1), forced (k,) bool)`` -- `forced` marks
    leaves made because they reached the minimum size without passing `is_leaf`.
    """
    if max_block < 1 or min_block < 1:
        raise ValueError("max_block and min_block must be positive")
    rs = np.arange(0, h, max_block)
    cs = np.arange(0, w, max_block)
    r0, c0 = np.meshgrid(rs, cs, indexing="ij")
    r0, c0 = r0.ravel(), c0.ravel()
    blk = np.stack([r0, np.minimum(r0 + max_block, h), c0, np.minimum(c0 + max_block, w)], axis=1)
    leaves, forced = [], []
    while len(blk):
        small = ((blk[:, 1] - blk[:, 0]) <= min_block) & ((blk[:, 3] - blk[:, 2]) <= min_block)
        good = np.asarray(is_leaf(*blk.T), bool)
        leaf = good | small
        leaves.append(blk[leaf])
        forced.append(small[leaf] & ~good[leaf])
        b = blk[~leaf]
        if not len(b):
            break
        rm = np.where(b[:, 1] - b[:, 0] > 1, (b[:, 0] + b[:, 1]) // 2, b[:, 1])
        cm = np.where(b[:, 3] - b[:, 2] > 1, (b[:, 2] + b[:, 3]) // 2, b[:, 3])
        kids = np.concatenate([np.stack([b[:, 0], rm, b[:, 2], cm], 1),
                               np.stack([b[:, 0], rm, cm, b[:, 3]], 1),
                               np.stack([rm, b[:, 1], b[:, 2], cm], 1),
                               np.stack([rm, b[:, 1], cm, b[:, 3]], 1)])
        blk = kids[(kids[:, 1] > kids[:, 0]) & (kids[:, 3] > kids[:, 2])]
    return (np.concatenate(leaves) if leaves else np.zeros((0, 4), np.int64),
            np.concatenate(forced) if forced else np.zeros(0, bool))


def cut_similarity(cuts) -> float:
    """Similarity of a block's sample cuts: the mean, over the other samples, of the Jaccard index
    ``|A ∩ B| / |A ∪ B|`` of their node sets with the last (centre) sample's.

    **Arguments:** `cuts`: a list of node-id arrays (the centre's last). **Returns:** a float in
    [0, 1] (1 for identical cuts).
    """
    centre = set(np.asarray(cuts[-1]).tolist())
    vals = []
    for c in cuts[:-1]:
        a = set(np.asarray(c).tolist())
        vals.append(len(a & centre) / max(len(a | centre), 1))
    return float(np.mean(vals)) if vals else 1.0


class SampleCuts:
    """Lightcuts cuts of sample pixels, searched on demand and cached (key: row in
    ``samples.points``): a pixel sampled by several blocks (a parent's and its children's corners)
    is searched once. Per row: `cut` (node ids), `luminance` of the radiance, `result`
    ``(radiance, cut_size, search_steps, shadow_rays)``; insertion order is search order."""

    def __init__(self, ctx, tree, samples: Samples, acc: dict):
        self.ctx, self.tree, self.samples, self.acc = ctx, tree, samples, acc
        self.cut: dict[int, np.ndarray] = {}
        self.luminance: dict[int, float] = {}
        self.result: dict[int, tuple] = {}

    def ensure(self, rows):
        rows = np.unique(rows[rows >= 0])
        new = np.array([r for r in rows.tolist() if r not in self.cut], np.int64)
        if not len(new):
            return
        res = _search(self.ctx, self.tree, self.samples.points.subset(new), return_cut=True)
        _acc(self.acc, res.stats)
        for i, r in enumerate(new.tolist()):
            c = res.cut[i]
            self.cut[r] = c[c >= 0]
            self.luminance[r] = float(res.radiance[i] @ _LUMA)
            self.result[r] = (res.radiance[i], int(res.cut_size[i]), int(res.search_steps[i]),
                              int(res.shadow_rays[i]))


def block_coherence(cuts: SampleCuts, r0, r1, c0, c1, *, cos_max: float, similarity: float) -> np.ndarray:
    """Which blocks are *coherent*: their five samples (`block_sample_pixels`) all hit, with the same
    material, normals within ``acos(cos_max)`` of the centre's, and similar cuts (`cut_similarity`
    at least `similarity`). On the Cornell box at 128x96 the median Jaccard index of two pixels'
    cuts is 0.92 one pixel apart, 0.73 four apart, 0.54 eight apart. **Returns:** (k,) bool."""
    samples = cuts.samples
    pix = block_sample_pixels(r0, r1, c0, c1, samples.w)
    rows = samples.index(pix.ravel()).reshape(pix.shape)
    cuts.ensure(rows.ravel())
    ok = np.all(rows >= 0, axis=1)
    sp = samples.points
    rr = np.maximum(rows, 0)
    mat = sp.material[rr]
    nrm = sp.normal[rr]
    ok &= np.all(mat == mat[:, 4:5], axis=1)
    ok &= np.all(_normals_agree(nrm, nrm[:, 4:5], cos_max), axis=1)
    for i in np.nonzero(ok)[0]:
        ok[i] = cut_similarity([cuts.cut[int(r)] for r in rows[i]]) >= similarity
    return ok


class Quadtree(NamedTuple):
    """The leaves of the subdivision and how the render's points fall in them."""

    leaves: np.ndarray  # (k, 4) int64 (r0, r1, c0, c1)
    forced: np.ndarray  # (k,) bool: minimum size, not coherent
    point_leaf: np.ndarray  # (n,) leaf of each point
    used: np.ndarray  # sorted leaves that hold points
    forced_points: np.ndarray  # points in forced leaves
    block_leaves: np.ndarray  # coherent leaves that hold points (one block cut each)
    block_points: np.ndarray  # points in them ...
    block_of_point: np.ndarray  # ... and their row in `block_leaves`
    seconds: float


def quadtree(ctx, cuts: SampleCuts, *, max_block: int, min_block: int, cos_max: float,
             similarity: float) -> Quadtree:
    """Stage 1: `subdivide` the image until blocks pass `block_coherence`; blocks that hold none of
    the render's points are leaves at once (nothing to shade)."""
    pts = ctx.points
    h, w = cuts.samples.h, cuts.samples.w
    covered = np.zeros(h * w, bool)
    covered[pts.pixel] = True

    def is_leaf(r0, r1, c0, c1):
        empty = np.array([not covered[a * w:(b - 1) * w + w].reshape(b - a, w)[:, c:d].any()
                          for a, b, c, d in zip(r0, r1, c0, c1)], bool)
        out = empty.copy()
        todo = np.nonzero(~empty)[0]
        if len(todo):
            out[todo] = block_coherence(cuts, r0[todo], r1[todo], c0[todo], c1[todo], cos_max=cos_max,
                                        similarity=similarity)
        return out

    t0 = time.perf_counter()
    leaves, forced = subdivide(h, w, max_block, min_block, is_leaf)
    seconds = time.perf_counter() - t0
    leaf_of_pixel = np.full(h * w, -1, np.int64)
    for i, (a, b, c, d) in enumerate(leaves):
        leaf_of_pixel[(np.arange(a, b)[:, None] * w + np.arange(c, d)[None, :]).ravel()] = i
    point_leaf = leaf_of_pixel[pts.pixel]
    assert np.all(point_leaf >= 0)
    used = np.unique(point_leaf)
    fl = np.zeros(len(leaves), bool)
    fl[used] = forced[used]
    cl = np.zeros(len(leaves), bool)
    cl[used] = ~forced[used]
    cleaves = np.nonzero(cl)[0]
    lidx = np.full(len(leaves), -1, np.int64)
    lidx[cleaves] = np.arange(len(cleaves))
    cp = np.nonzero(cl[point_leaf])[0]
    return Quadtree(leaves, forced, point_leaf, used, np.nonzero(fl[point_leaf])[0], cleaves, cp,
                    lidx[point_leaf[cp]], seconds)


# --------------------------------------------------------------------------------------------
# 2. One cut per coherent block
# --------------------------------------------------------------------------------------------

def block_bound(pt, nd):
    """The bound of a node for a whole block (coherent lightcuts): the largest, over the block's
    samples, of the sample's Lightcuts bound rescaled to the block's threshold.

    A `bound_fn` of `jaxcuts._cuts.search` for the block's centre sample `pt`; ``pt.extra`` holds
    ``(..., S, 10)`` rows ``(x, n, wo, scale)`` of the samples (same material as `pt`), with
    ``scale_k = Y_c / Y_k`` the ratio of the centre's to the sample's Lightcuts luminance (0 for
    padding). ``E_k(C) * scale_k <= error_ratio * Y_c`` is the sample's own criterion
    ``E_k(C) <= error_ratio * Y_k``, so a block cut meets every sample's criterion (Lightcuts §4,
    `jaxcuts._bounds.error_bound`).
    """
    from .._bounds import error_bound

    ex = pt.extra
    xs, ns, wos, scale = ex[..., 0:3], ex[..., 3:6], ex[..., 6:9], ex[..., 9]
    b = error_bound(xs, ns, wos, pt.albedo[..., None, :], pt.specular[..., None, :],
                    pt.exponent[..., None], nd.kind[..., None], nd.bbox_min[..., None, :],
                    nd.bbox_max[..., None, :], nd.cone_axis[..., None, :], nd.cone_cos[..., None],
                    nd.intensity[..., None, :], None if nd.min_d2 is None else nd.min_d2[..., None])
    return jnp.max(jnp.where(scale > 0, b, 0.0) * scale, axis=-1)


def block_sample_rows(cuts: SampleCuts, rows) -> np.ndarray:
    """`block_bound`'s ``extra`` of blocks whose five samples are ``rows (b, 5)`` (all searched):
    ``(b, 5, 10)`` float32 rows ``(x, n, wo, scale)``, with ``scale`` clipped to
    ``[1 / SCALE_CAP, SCALE_CAP]`` (dark samples), 1 for a dark centre, 0 for a duplicate sample
    (thin blocks: it counts once)."""
    sp = cuts.samples.points
    nsamp = rows.shape[1]
    yc = np.array([cuts.luminance[int(r)] for r in rows[:, 4]])
    extra = np.zeros((len(rows), nsamp, 10), np.float32)
    for k in range(nsamp):
        rk = rows[:, k]
        yk = np.array([cuts.luminance[int(r)] for r in rk])
        scale = np.where(yk > 0, yc / np.maximum(yk, 1e-30), SCALE_CAP)
        scale = np.where(yc > 0, scale, 1.0)
        dup = np.zeros(len(rk), bool)
        for j in range(k):
            dup |= rows[:, j] == rk
        extra[:, k, 0:3] = sp.position[rk]
        extra[:, k, 3:6] = sp.normal[rk]
        extra[:, k, 6:9] = sp.wo[rk]
        extra[:, k, 9] = np.where(dup, 0.0, np.clip(scale, 1.0 / SCALE_CAP, SCALE_CAP))
    return extra


class BlockCuts(NamedTuple):
    """One cut per block (rows follow `Quadtree.block_leaves`)."""

    cut: np.ndarray  # (b, K) int32 node ids packed to the left, -1 padding
    search_steps: np.ndarray  # (b,) float64: node evaluations times the samples in the bound
    shadow_rays: np.ndarray  # (b,) of the search


def block_cuts(ctx, tree, cuts: SampleCuts, leaves, acc: dict) -> BlockCuts:
    """Stage 2: per block of `leaves` ``(b, 4)`` (coherent, sampled), a Lightcuts search at its
    centre sample from the roots whose node bound is `block_bound`, so the cut meets each sample's
    criterion. A node evaluation counts once per sample in the bound."""
    samples = cuts.samples
    pix = block_sample_pixels(leaves[:, 0], leaves[:, 1], leaves[:, 2], leaves[:, 3], samples.w)
    rows = samples.index(pix.ravel()).reshape(pix.shape)
    centre = samples.points.subset(rows[:, 4])
    extra = block_sample_rows(cuts, rows)
    nvalid = (extra[:, :, 9] > 0).sum(1)
    res = _search(ctx, tree, centre, bound_fn=block_bound, point_extra=extra, return_cut=True)
    _acc(acc, res.stats)
    return BlockCuts(_pack_left(res.cut), res.search_steps.astype(np.float64) * nvalid, res.shadow_rays)


# --------------------------------------------------------------------------------------------
# 3. Shading
# --------------------------------------------------------------------------------------------

class BlockShading(NamedTuple):
    """Per point of the coherent leaves."""

    radiance: np.ndarray  # (m, 3) float32
    cut_size: np.ndarray  # (m,) the block cut's size: also the point's own shadow rays
    search_steps: np.ndarray  # (m,) its share of the block search
    shadow_rays: np.ndarray  # (m,) likewise


def shade_blocks(ctx, tree, points, block, bc: BlockCuts, acc: dict) -> BlockShading:
    """Stage 3a: every point of `points` is shaded with the cut of its block (`block`: row in `bc`),
    with its own visibility (one shadow ray per cut node) and its own BRDF and geometry; the block
    search is spread evenly over the block's points."""
    npts_leaf = np.bincount(block, minlength=len(bc.cut)).astype(np.float64)
    node_rows = bc.cut[block]
    vi, vj = np.nonzero(node_rows >= 0)
    vis = np.zeros(node_rows.shape, bool)
    if len(vi):
        vis[vi, vj] = _visible_timed(ctx, acc, points.position[vi], points.normal[vi],
                                     np.asarray(tree.rep)[node_rows[vi, vj]])
    radiance = _shade_timed(ctx, acc, tree, points, node_rows, vis)
    cs = (node_rows >= 0).sum(1)
    return BlockShading(radiance, cs, bc.search_steps[block] / npts_leaf[block],
                        bc.shadow_rays[block] / npts_leaf[block])


class SampleCharge(NamedTuple):
    """Where the sample searches are charged: to the sample's own first sample when it is one of
    the render's points (`point`, `steps`, `rays`), else spread over all (`orphan_*`)."""

    point: np.ndarray
    steps: np.ndarray
    rays: np.ndarray
    orphan_steps: int
    orphan_rays: int
    point_of_row: dict  # sample row -> point index (first samples of the render's pixels)


def charge_sample_searches(points, cuts: SampleCuts) -> SampleCharge:
    point_of_row = {}
    s0 = np.nonzero(points.sample == 0)[0]
    row_of_s0 = cuts.samples.first[points.pixel[s0]]
    for p, r in zip(s0.tolist(), row_of_s0.tolist()):
        point_of_row[r] = p
    ps, sts, rys = [], [], []
    orphan_steps = orphan_rays = 0
    for r, (_, _, st, ry) in cuts.result.items():
        p = point_of_row.get(r)
        if p is None:
            orphan_steps += st
            orphan_rays += ry
        else:
            ps.append(p)
            sts.append(st)
            rys.append(ry)
    return SampleCharge(np.array(ps, np.int64), np.array(sts, np.float64), np.array(rys, np.float64),
                        orphan_steps, orphan_rays, point_of_row)


def forced_leaf_search(ctx, tree, cuts: SampleCuts, points, index, point_of_row: dict,
                       acc: dict) -> PointValues:
    """Stage 3b: the points `index` of forced leaves each get their own Lightcuts search; those that
    were a sample reuse its search (already charged: their steps and rays here are 0).
    **Returns:** `PointValues` of ``len(index)`` rows (steps and rays to add)."""
    out = PointValues.zeros(len(index))
    first = cuts.samples.first
    reuse = np.array([point_of_row.get(int(first[points.pixel[p]]), -1) == p
                      and int(first[points.pixel[p]]) in cuts.result for p in index], bool)
    for i in np.nonzero(reuse)[0]:
        rad, cs, _, _ = cuts.result[int(first[points.pixel[index[i]]])]
        out.radiance[i] = rad
        out.cut_size[i] = cs
    todo = np.nonzero(~reuse)[0]
    if len(todo):
        res = _search(ctx, tree, points.subset(index[todo]))
        _acc(acc, res.stats)
        out.put(todo, res.radiance, res.cut_size, res.search_steps, res.shadow_rays)
    return out


# --------------------------------------------------------------------------------------------
# 4. Statistics and the driver
# --------------------------------------------------------------------------------------------

def coherent_stats(acc, *, total, samples, cuts, qt: Quadtree, per_pixel, rays, opts, tree) -> dict:
    """The method's stats (docs/design.md §5.2): stage times, leaves, samples, rays."""
    leaves, used, forced = qt.leaves, qt.used, qt.forced
    sizes = (leaves[used, 1] - leaves[used, 0]) * (leaves[used, 3] - leaves[used, 2])
    stats = {k: float(v) for k, v in acc.items()}
    stats.update(time_cuts_total_s=total, time_subdivision_s=qt.seconds,
                 time_camera_extra_s=samples.seconds, shadow_rays=int(round(rays.sum())),
                 extra_camera_rays=int(samples.extra_camera_rays), leaves=int(len(used)),
                 leaves_forced=int(forced[used].sum()), leaf_pixels_mean=float(sizes.mean()) if len(sizes) else 0.0,
                 sample_points=int(len(cuts.result)),
                 per_pixel_fraction=float(per_pixel.mean()) if len(per_pixel) else 0.0,
                 tree_nodes=int(tree.num_nodes), param_max_block=int(opts.max_block),
                 param_min_block=int(opts.min_block), param_similarity=float(opts.similarity))
    stats["time_overhead_s"] = _overhead(stats, total, samples.seconds)
    return stats


def render_coherent(ctx):
    """`method="coherent"`: coherent lightcuts (the paper's [3]; docs/design.md §5.2).

    Quadtree subdivision -> one cut per coherent block -> shade (forced leaves: a search per point)
    -> statistics. Per point: ``cut_size`` (the cut it is shaded with), ``search_steps`` and
    ``shadow_rays`` (its own plus its share of the sample and block searches),
    ``per_pixel_lightcuts`` (0/1).
    """
    from .._render import MethodOutput
    from .._tree import tree_for

    t_start = time.perf_counter()
    scene, opts = ctx.scene, ctx.options
    tree = tree_for(scene, int(opts.seed))
    pts = ctx.points
    n = len(pts)
    acc: dict = {}
    samples = Samples(ctx)
    cuts = SampleCuts(ctx, tree, samples, acc)
    qt = quadtree(ctx, cuts, max_block=int(opts.max_block), min_block=int(opts.min_block),
                  cos_max=math.cos(math.radians(float(opts.block_angle_deg))),
                  similarity=float(opts.similarity))
    values = PointValues.zeros(n)
    per_pixel = np.zeros(n, bool)
    charge = charge_sample_searches(pts, cuts)
    values.search_steps[charge.point] += charge.steps
    values.shadow_rays[charge.point] += charge.rays

    fp = qt.forced_points
    if len(fp):
        got = forced_leaf_search(ctx, tree, cuts, pts, fp, charge.point_of_row, acc)
        values.radiance[fp] = got.radiance
        values.cut_size[fp] = got.cut_size
        values.search_steps[fp] += got.search_steps
        values.shadow_rays[fp] += got.shadow_rays
        per_pixel[fp] = True

    if len(qt.block_leaves):
        bc = block_cuts(ctx, tree, cuts, qt.leaves[qt.block_leaves], acc)
        cp = qt.block_points
        got = shade_blocks(ctx, tree, pts.subset(cp), qt.block_of_point, bc, acc)
        values.radiance[cp] = got.radiance
        values.cut_size[cp] = got.cut_size
        values.shadow_rays[cp] += got.cut_size
        values.search_steps[cp] += got.search_steps
        values.shadow_rays[cp] += got.shadow_rays

    values.spread(charge.orphan_steps, charge.orphan_rays)
    stats = coherent_stats(acc, total=time.perf_counter() - t_start, samples=samples, cuts=cuts, qt=qt,
                           per_pixel=per_pixel, rays=values.shadow_rays, opts=opts, tree=tree)
    per_point = dict(cut_size=values.cut_size, search_steps=values.search_steps,
                     shadow_rays=values.shadow_rays, per_pixel_lightcuts=per_pixel.astype(np.float32))
    return MethodOutput(radiance=values.radiance, per_point=per_point, stats=stats)
