"""Reconstruction cuts (Walter et al., "Lightcuts", SIGGRAPH 2005, §5; the paper's [2]).

Full cuts at the corners of image blocks; inside a block whose corners agree, a point takes the
corners' merged cut and their visibility. The driver `render_reconstruction` runs the stages of
docs/design.md §5.1 in order, each callable alone:

1. `corner_cuts`: a Lightcuts search at the first sample of every corner pixel, keeping the
   visibility of its cut nodes (`corner_samples`: the corners' own samples take it);
2. `block_test` and `point_test`: which blocks agree, which of their points are like the corners;
3. `refined_cuts` and `interpolate`: those points shade the corners' common refinement with the
   corners' visibility where all four agree;
4. `coarse_frontiers` and `restricted_search`: every other point searches from the corners'
   common coarsening;
5. `reconstruction_stats`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import NamedTuple

import numpy as np

from .._options import check_float, check_int
from .common import (BlockOptions, PointValues, Samples, _acc, _coplanar, _cut_pairs, _intervals, _normals_agree,
                     _overhead, _pack_left, _rows, _search, _search_from, _shade_timed,
                     _visible_timed, merge_cuts)


@dataclasses.dataclass(frozen=True)
class ReconstructionOptions(BlockOptions):
    """`method="reconstruction"` (reconstruction cuts): `BlockOptions` (the corners' normals
    within `block_angle_deg`) and

    - `block_size`: the side in pixels of the blocks whose corners are searched (8).
    - `depth_tolerance`: the corners' depths within this share of each other (0.3).
    """

    block_size: int = 8
    depth_tolerance: float = 0.3

    def __post_init__(self):
        super().__post_init__()
        check_int("block_size", self.block_size, 1, 4096)
        check_float("depth_tolerance", self.depth_tolerance, 0.0, 1e30)


class Tolerances(NamedTuple):
    """The agreement test's limits: normals within ``acos(cos_max)`` (and near each other's tangent
    planes, ``sin_max``), distances to the eye within a factor ``1 + depth``."""

    cos_max: float
    sin_max: float
    depth: float

    @classmethod
    def from_options(cls, opts) -> "Tolerances":
        angle = math.radians(float(opts.block_angle_deg))
        return cls(math.cos(angle), math.sin(angle), float(opts.depth_tolerance))


# --------------------------------------------------------------------------------------------
# The block grid
# --------------------------------------------------------------------------------------------

def block_corners(h: int, w: int, block_size: int):
    """Corner rows and columns of the block grid: every `block_size`-th line and the last one.

    **Returns:** ``(rows, cols)``, sorted int arrays; block ``(i, j)`` spans rows
    ``rows[i] .. rows[i+1]`` and columns ``cols[j] .. cols[j+1]`` (corners inclusive). An image
    one pixel high or wide has a single degenerate block along that axis.
    """
    def lines(n):
        a = np.unique(np.append(np.arange(0, n, block_size), n - 1))
        return a if len(a) > 1 else np.array([0, 0])

    return lines(h), lines(w)


def pixel_blocks(h: int, w: int, block_size: int):
    """The block of every pixel of an `h` x `w` image (reconstruction cuts).

    Pixel ``(r, c)`` belongs to block ``(i, j)`` with ``rows[i] <= r < rows[i+1]`` (the last block
    also takes the last row), likewise for columns, so every pixel lies in exactly one block and
    inside (or on the border of) the rectangle of its four corners.

    **Returns:** ``(block (h*w,) int64 flat block index i * nbc + j, corners (nb, 4) flat corner
    pixel indices (top-left, top-right, bottom-left, bottom-right), (nbr, nbc))``.
    """
    rows, cols = block_corners(h, w, block_size)
    nbr, nbc = len(rows) - 1, len(cols) - 1
    r = np.arange(h)
    c = np.arange(w)
    bi = np.clip(np.searchsorted(rows, r, side="right") - 1, 0, nbr - 1)
    bj = np.clip(np.searchsorted(cols, c, side="right") - 1, 0, nbc - 1)
    block = (bi[:, None] * nbc + bj[None, :]).ravel().astype(np.int64)
    ii, jj = np.meshgrid(np.arange(nbr), np.arange(nbc), indexing="ij")
    ii, jj = ii.ravel(), jj.ravel()
    r0, r1, c0, c1 = rows[ii], rows[ii + 1], cols[jj], cols[jj + 1]
    corners = np.stack([r0 * w + c0, r0 * w + c1, r1 * w + c0, r1 * w + c1], axis=1).astype(np.int64)
    return block, corners, (nbr, nbc)


# --------------------------------------------------------------------------------------------
# 1. Corner cuts
# --------------------------------------------------------------------------------------------

class Corners(NamedTuple):
    """The Lightcuts search at the first sample of each corner pixel that hit (k corners)."""

    pixel: np.ndarray  # (k,) flat pixel index
    points: object  # ShadingPoints (k): the corners' first samples
    result: object  # jaxcuts._cuts.CutResult of their search
    cut: np.ndarray  # (k, K) int32 cut nodes packed to the left, -1 padding
    pair_row: np.ndarray  # (m,) corner row of every cut entry ...
    pair_node: np.ndarray  # (m,) ... and its node
    visible: np.ndarray  # (m,) bool: the corner sees the node's representative
    row_of_pixel: np.ndarray  # (h*w,) int64 row of a corner pixel here, -1 elsewhere or missed
    retraced: int  # shadow rays traced a second time for `visible` (0 with `cut_visible`)
    seconds_retrace: float


def corner_cuts(ctx, tree, samples: Samples, pixels, acc: dict) -> Corners:
    """Stage 1: a full Lightcuts search (from the roots) at the first sample of every corner pixel
    in `pixels`; the visibility of each cut node's representative is the search's own
    (`CutResult.cut_visible`: the rays it traced, no new ones)."""
    h, w = samples.h, samples.w
    cidx = samples.index(pixels)
    hit = cidx >= 0
    cpix_hit, cidx_hit = pixels[hit], cidx[hit]
    corner_pts = samples.points.subset(cidx_hit)
    res = _search(ctx, tree, corner_pts, return_cut=True)
    _acc(acc, res.stats)
    given = getattr(res, "cut_visible", None)
    if not len(cidx_hit):
        ccut, cvis_rows = np.full((0, 1), -1, np.int32), None
    elif given is not None:  # the search's own visibility of its cut nodes
        ccut, cvis_rows = _pack_left(res.cut, np.asarray(given, bool))
    else:
        ccut, cvis_rows = _pack_left(res.cut), None
    cr, cn = _cut_pairs(ccut)
    retrace, seconds = 0, 0.0
    if cvis_rows is not None:
        cvis_flat = cvis_rows[ccut >= 0]
    elif len(cr):  # an older `search` without `cut_visible`: trace the corners' visibility again
        t0 = time.perf_counter()
        cvis_flat = ctx.tracer.visible(corner_pts.position[cr], corner_pts.normal[cr], ctx.scene.lights,
                                       np.asarray(tree.rep)[cn])
        seconds = time.perf_counter() - t0
        retrace = len(cr)
    else:
        cvis_flat = np.zeros(0, bool)
    crow_of_pix = np.full(h * w, -1, np.int64)
    crow_of_pix[cpix_hit] = np.arange(len(cpix_hit))
    return Corners(cpix_hit, corner_pts, res, ccut, cr, cn, cvis_flat, crow_of_pix, retrace, seconds)


class CornerSamples(NamedTuple):
    """The render's points that are corners' first samples (they take the corner's search), and the
    cost of the corner searches that serve no point (corner pixels outside a pixel subset)."""

    index: np.ndarray  # (c,) point index
    row: np.ndarray  # (c,) its row in `Corners`
    orphan_steps: int
    orphan_rays: int


def corner_samples(points, corners: Corners) -> CornerSamples:
    own = np.nonzero((points.sample == 0) & (corners.row_of_pixel[points.pixel] >= 0))[0]
    own_row = corners.row_of_pixel[points.pixel[own]]
    orphan = np.setdiff1d(np.arange(len(corners.pixel)), own_row)
    res = corners.result
    return CornerSamples(own, own_row, int(res.search_steps[orphan].sum()),
                         int(res.shadow_rays[orphan].sum()))


# --------------------------------------------------------------------------------------------
# 2. Block test
# --------------------------------------------------------------------------------------------

class Blocks(NamedTuple):
    """Every block's four corners (top-left, top-right, bottom-left, bottom-right) and agreement."""

    row: np.ndarray  # (nb, 4) int64 row in `Corners`, -1 where the corner missed
    material: np.ndarray  # (nb, 4)
    normal: np.ndarray  # (nb, 4, 3)
    position: np.ndarray  # (nb, 4, 3)
    distance: np.ndarray  # (nb, 4) to the eye
    agree: np.ndarray  # (nb,) bool


def block_test(corners: Corners, corner_pix, eye, tol: Tolerances) -> Blocks:
    """Stage 2a: a block *agrees* when its four corners hit the same material, their normals are
    pairwise within the angle, each lies near the others' tangent planes (no step between parallel
    surfaces) and their distances to the eye are within a factor ``1 + tol.depth``."""
    nb = len(corner_pix)
    crow = corners.row_of_pixel[corner_pix]
    all_hit = np.all(crow >= 0, axis=1)
    cr0 = np.maximum(crow, 0)
    cp = corners.points
    some = len(corners.pixel) > 0
    cmat = cp.material[cr0] if some else np.zeros((nb, 4), np.int32)
    cnrm = cp.normal[cr0] if some else np.zeros((nb, 4, 3), np.float32)
    cpos = cp.position[cr0] if some else np.zeros((nb, 4, 3), np.float32)
    cdist = np.linalg.norm(cpos - eye, axis=-1)
    agree = all_hit & np.all(cmat == cmat[:, :1], axis=1)
    for a in range(4):
        for b in range(a + 1, 4):
            agree &= _normals_agree(cnrm[:, a], cnrm[:, b], tol.cos_max)
    agree &= cdist.max(1) <= (1 + tol.depth) * np.maximum(cdist.min(1), 1e-30)
    for a in range(4):
        for b in range(4):
            if a != b:
                agree &= _coplanar(cpos[:, b], cpos[:, a], cnrm[:, a], tol.sin_max)
    return Blocks(crow, cmat, cnrm, cpos, cdist, agree)


def point_test(points, point_block, blocks: Blocks, eye, tol: Tolerances) -> np.ndarray:
    """Stage 2b: which `points` (in blocks `point_block`) are *interpolated*: the block agrees and
    the point has the corners' material, a normal within the angle of every corner's, lies near
    their tangent planes and has a distance within the corners' range widened by ``1 + tol.depth``.
    **Returns:** (n,) bool."""
    pb = point_block
    ok = blocks.agree[pb] & (points.material == blocks.material[pb, 0])
    pn = points.normal
    pdist = np.linalg.norm(points.position - eye, axis=-1)
    for a in range(4):
        ok &= _normals_agree(pn, blocks.normal[pb, a], tol.cos_max)
    cdist = blocks.distance
    ok &= (pdist <= (1 + tol.depth) * cdist[pb].min(1)) & (pdist * (1 + tol.depth) >= cdist[pb].max(1))
    for a in range(4):
        ok &= _coplanar(points.position, blocks.position[pb, a], blocks.normal[pb, a], tol.sin_max)
    return ok


# --------------------------------------------------------------------------------------------
# 3. Interpolation
# --------------------------------------------------------------------------------------------

class RefinedCuts(NamedTuple):
    """Per point, the common refinement `L` of its block's four corner cuts, classified."""

    nodes: np.ndarray  # (m, K) int32 nodes of L, -1 padding
    cls: np.ndarray  # (m, K) int8: 0 all corners occluded (or padding), 1 mixed, 2 all visible
    size: np.ndarray  # (m,) |L|


def refined_cuts(tree, corners: Corners, blocks: Blocks, point_block) -> RefinedCuts:
    """Stage 3a (Walter's reconstruction cut, the local tree made of the corners' cuts): `merge_cuts`
    ``"fine"`` gives each light to the deepest corner node above it; each corner classifies each
    node ``C`` of `L` by the visibility of its own cut node that contains ``C``'s first light."""
    ublocks = np.unique(point_block)
    bloc = np.searchsorted(ublocks, point_block)
    crow, ccut = blocks.row, corners.cut
    g, nodes = [], []
    for a in range(4):
        rows = crow[ublocks, a]
        r, j = np.nonzero(ccut[rows] >= 0)
        g.append(r)
        nodes.append(ccut[rows][r, j])
    gb, nodes_l = merge_cuts(tree, np.concatenate(g), np.concatenate(nodes), mode="fine")
    start_l, _ = _intervals(tree, nodes_l)
    nleaf = int(np.asarray(tree.leaf_order).shape[0]) + 1
    cs, _ = _intervals(tree, corners.pair_node)
    keys = corners.pair_row.astype(np.int64) * nleaf + cs
    order = np.argsort(keys, kind="stable")
    keys_sorted, vis_sorted = keys[order], corners.visible[order]
    vcount = np.zeros(len(nodes_l), np.int32)
    for a in range(4):
        q = crow[ublocks[gb], a] * nleaf + start_l
        k = np.searchsorted(keys_sorted, q, side="right") - 1
        vcount += vis_sorted[k]
    cls = np.where(vcount == 0, 0, np.where(vcount == 4, 2, 1))  # 0 culled, 1 mixed, 2 visible
    lrows, lcount = _rows(gb, nodes_l, len(ublocks))
    crows_, _ = _rows(gb, cls, len(ublocks), fill=0, dtype=np.int8)
    return RefinedCuts(lrows[bloc], crows_[bloc], lcount[bloc])


class Interpolated(NamedTuple):
    """Stage 3's per-point results (m interpolated points)."""

    radiance: np.ndarray  # (m, 3) float32
    cut_size: np.ndarray  # (m,) |L|
    search_steps: np.ndarray  # (m,) the |L| nodes taken over and evaluated
    shadow_rays: np.ndarray  # (m,) one per mixed node
    culled: np.ndarray  # (m,) nodes of L all four corners find occluded
    mixed: np.ndarray  # (m,)
    seconds: float  # merging and classifying


def interpolate(ctx, tree, corners: Corners, blocks: Blocks, points, point_block, acc: dict) -> Interpolated:
    """Stage 3b: shade `points` with their `refined_cuts`: culled nodes get no ray and no shading,
    visible ones ``V = 1`` and no ray, mixed ones one shadow ray from the point. ``f G V I_C`` is
    evaluated at the point itself, so only *visibility* is interpolated (interpolating the
    corners' radiance bilinearly would also skip this evaluation but blurs highlights and
    fall-off)."""
    m = len(points)
    if not m:
        z = np.zeros(0, np.int64)
        return Interpolated(np.zeros((0, 3), np.float32), z, z, z, z, z, 0.0)
    t0 = time.perf_counter()
    ref = refined_cuts(tree, corners, blocks, point_block)
    node_rows, cls_rows = ref.nodes, ref.cls
    vis = cls_rows == 2
    mi, mj = np.nonzero(cls_rows == 1)
    seconds = time.perf_counter() - t0
    if len(mi):
        vis[mi, mj] = _visible_timed(ctx, acc, points.position[mi], points.normal[mi],
                                     np.asarray(tree.rep)[node_rows[mi, mj]])
    shaded = np.where(cls_rows == 0, -1, node_rows)
    radiance = _shade_timed(ctx, acc, tree, points, shaded, vis)
    mixed = (cls_rows == 1).sum(1)
    culled = (cls_rows == 0).sum(1) - (node_rows < 0).sum(1)
    return Interpolated(radiance, ref.size, ref.size, mixed, culled, mixed, seconds)


# --------------------------------------------------------------------------------------------
# 4. Restricted searches
# --------------------------------------------------------------------------------------------

def coarse_frontiers(tree, corners: Corners, blocks: Blocks, block_ids) -> np.ndarray:
    """Stage 4a: per block of `block_ids` (sorted, unique), the common coarsening of the cuts of its
    corners that hit (the roots when none does). **Returns:** ``(len(block_ids), K)`` int32 rows
    packed to the left, -1 padding."""
    crow, ccut = blocks.row, corners.cut
    g, nodes = [], []
    for a in range(4):
        rows = crow[block_ids, a]
        has = rows >= 0
        r, j = np.nonzero(ccut[np.maximum(rows, 0)] >= 0)
        keep = has[r]
        g.append(r[keep])
        nodes.append(ccut[np.maximum(rows, 0)][r, j][keep])
    gb, nodes_c = merge_cuts(tree, np.concatenate(g), np.concatenate(nodes), mode="coarse")
    crows_c, ccount = _rows(gb, nodes_c, len(block_ids))
    roots = np.asarray(tree.roots, np.int32)
    none = ccount == 0
    if np.any(none):
        width = max(crows_c.shape[1], len(roots))
        crows_c = np.pad(crows_c, ((0, 0), (0, width - crows_c.shape[1])), constant_values=-1)
        crows_c[none] = -1
        crows_c[np.ix_(np.nonzero(none)[0], np.arange(len(roots)))] = roots
    return crows_c


def restricted_search(ctx, tree, corners: Corners, blocks: Blocks, points, point_block, acc: dict) -> dict:
    """Stage 4b: a Lightcuts search at each of `points` from its block's `coarse_frontiers`, refined
    with the point's own bounds and visibility (it meets the Lightcuts criterion exactly).
    **Returns:** ``radiance``, ``cut_size``, ``search_steps``, ``shadow_rays`` per point."""
    if not len(points):
        return _search_from(ctx, tree, points, np.zeros((0, 1), np.int32), acc)
    ublocks = np.unique(point_block)
    bloc = np.searchsorted(ublocks, point_block)
    frontier = coarse_frontiers(tree, corners, blocks, ublocks)
    return _search_from(ctx, tree, points, frontier[bloc], acc)


# --------------------------------------------------------------------------------------------
# 5. Statistics and the driver
# --------------------------------------------------------------------------------------------

def reconstruction_stats(acc, *, total, samples, corners, interp_seconds, used_blocks, blocks,
                         interpolated, rays, block_size, tree) -> dict:
    """The method's stats (docs/design.md §5.1): stage times, the counts of rays, blocks and corners."""
    stats = {k: float(v) for k, v in acc.items()}
    stats["time_visibility_s"] = stats.get("time_visibility_s", 0.0) + corners.seconds_retrace
    stats["time_interpolation_s"] = interp_seconds
    stats["time_camera_extra_s"] = samples.seconds
    stats.update(time_cuts_total_s=total, shadow_rays=int(round(rays.sum())),
                 shadow_rays_corner_retrace=int(corners.retraced),
                 extra_camera_rays=int(samples.extra_camera_rays),
                 blocks=int(len(used_blocks)), blocks_agreeing=int(blocks.agree[used_blocks].sum()),
                 corner_points=int(len(corners.pixel)),
                 interpolated_fraction=float(interpolated.mean()) if len(interpolated) else 0.0,
                 param_block_size=block_size, tree_nodes=int(tree.num_nodes))
    stats["time_overhead_s"] = _overhead(stats, total, interp_seconds, samples.seconds)
    return stats


def render_reconstruction(ctx):
    """`method="reconstruction"`: reconstruction cuts (Walter et al. 2005, §5; docs/design.md §5.1).

    Corner cuts -> block test -> interpolate (agreeing points) or search (the others) -> statistics.
    Per point: ``cut_size``, ``search_steps`` (for an interpolated point the ``|L|`` nodes it takes
    over, as docs/design.md §4 counts an initial cut's nodes), ``shadow_rays``, ``interpolated``,
    ``culled``, ``mixed_visibility``; a corner's search is charged to its own first sample.
    """
    from .._render import MethodOutput
    from .._tree import tree_for

    t_start = time.perf_counter()
    scene, opts = ctx.scene, ctx.options
    tol = Tolerances.from_options(opts)
    tree = tree_for(scene, int(opts.seed))
    cam = scene.camera
    eye = np.asarray(cam.eye, np.float64)
    pts = ctx.points
    n = len(pts)
    values = PointValues.zeros(n)
    interp, culled, mixed = np.zeros(n, bool), np.zeros(n, np.int32), np.zeros(n, np.int32)
    block_of_pixel, corner_pix, _ = pixel_blocks(cam.height, cam.width, int(opts.block_size))
    samples, acc = Samples(ctx), {}
    point_block = block_of_pixel[pts.pixel]
    used_blocks = np.unique(point_block)

    corners = corner_cuts(ctx, tree, samples, np.unique(corner_pix[used_blocks].ravel()), acc)
    own = corner_samples(pts, corners)
    res = corners.result
    values.put(own.index, res.radiance[own.row], res.cut_size[own.row], res.search_steps[own.row],
               res.shadow_rays[own.row])
    done = np.zeros(n, bool)
    done[own.index] = True

    blocks = block_test(corners, corner_pix, eye, tol)
    rest = np.nonzero(~done)[0]
    ok = point_test(pts.subset(rest), point_block[rest], blocks, eye, tol)
    ip, sp = rest[ok], rest[~ok]

    got = interpolate(ctx, tree, corners, blocks, pts.subset(ip), point_block[ip], acc)
    values.put(ip, got.radiance, got.cut_size, got.search_steps, got.shadow_rays)
    culled[ip], mixed[ip], interp[ip] = got.culled, got.mixed, True

    out = restricted_search(ctx, tree, corners, blocks, pts.subset(sp), point_block[sp], acc)
    values.put(sp, out["radiance"], out["cut_size"], out["search_steps"], out["shadow_rays"])

    values.spread(own.orphan_steps, own.orphan_rays)
    stats = reconstruction_stats(acc, total=time.perf_counter() - t_start, samples=samples,
                                 corners=corners, interp_seconds=got.seconds, used_blocks=used_blocks,
                                 blocks=blocks, interpolated=interp, rays=values.shadow_rays,
                                 block_size=int(opts.block_size), tree=tree)
    per_point = dict(cut_size=values.cut_size, search_steps=values.search_steps,
                     shadow_rays=values.shadow_rays, interpolated=interp.astype(np.float32),
                     culled=culled, mixed_visibility=mixed)
    return MethodOutput(radiance=values.radiance, per_point=per_point, stats=stats)
