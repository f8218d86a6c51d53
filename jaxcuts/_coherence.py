"""Baselines that exploit *image* coherence: reconstruction cuts and coherent lightcuts (docs/design.md §5).

The paper compares its spatial clustering (docs/design.md §4) with two methods that share cut-search work
between neighbouring *pixels* rather than neighbouring points in space (its §2 and §4.2, figure 6):

- **Reconstruction cuts** (Walter et al., "Lightcuts", SIGGRAPH 2005, §5; the paper's [2]):
  full cuts at the corners of image blocks; inside a block, a pixel reuses the corners' cuts and
  their visibility (`render_reconstruction`).
- **Coherent lightcuts** (the paper's [3]): the image plane is subdivided progressively until the
  pixels of a block have similar cuts; one cut is searched for each block and every pixel of the
  block is shaded with it, with its own visibility (`render_coherent`).

Both are methods of `jaxcuts.render` (``method="reconstruction"`` / ``"coherent"``). Every search
is the shared vectorized one of `jaxcuts._cuts.search` (never a fork): a restricted search is an
``initial_frontier``, the block bound of coherent lightcuts a ``bound_fn``.

`image_coherence` is the paper's measure of image coherence (figure 6): the visible triangles'
total area over their total projected area.

Conventions shared by the two methods (choices where docs/design.md is silent):

- *Pixels and samples.* The block structure lives on pixels. A block's corner (or centre) *sample*
  is the first camera sample of that pixel (the pixel centre when ``spp == 1``); every shading point
  (all samples of all pixels) is then handled with its pixel's block. When a render asks for a
  pixel subset, the corner pixels that are not in it are traced here (counted in
  ``extra_camera_rays``); their radiance is not returned.
- *Statistics* follow Lightcuts (docs/design.md §3): per point ``cut_size``, ``search_steps`` (node bound
  evaluations, plus, for reconstruction cuts, the nodes of the merged corner cuts a pixel takes
  over: see `render_reconstruction`), ``shadow_rays``; work shared by several points (a corner's
  search, a block's search) is charged to the points it serves as described in each method, so the
  means over points are the totals over the number of points.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from ._cuts import SPLIT_FRACTION
from ._options import Options, check_float, check_int
from ._radiometry import LUMA, contribution


@dataclasses.dataclass(frozen=True)
class ReconstructionOptions(Options):
    """`method="reconstruction"` (reconstruction cuts): the common options and

    - `block_size`: the side in pixels of the blocks whose corners are searched (8).
    - `block_angle_deg`: the corners' normals must lie within this angle of each other (25).
    - `depth_tolerance`: and their depths within this share of each other (0.3).
    - `split_fraction`: of the searches (Lightcuts' `SPLIT_FRACTION`).
    """

    block_size: int = 8
    block_angle_deg: float = 25.0
    depth_tolerance: float = 0.3
    split_fraction: float = SPLIT_FRACTION

    def __post_init__(self):
        super().__post_init__()
        check_int("block_size", self.block_size, 1, 4096)
        check_float("block_angle_deg", self.block_angle_deg, 0.0, 180.0)
        check_float("depth_tolerance", self.depth_tolerance, 0.0, 1e30)
        check_float("split_fraction", self.split_fraction, 0.0, 1.0)


@dataclasses.dataclass(frozen=True)
class CoherentOptions(Options):
    """`method="coherent"` (coherent lightcuts): the common options and

    - `max_block`, `min_block`: the quadtree's first and smallest blocks, in pixels (16, 2).
    - `similarity`: the least mean Jaccard index of the samples' cuts for a block to be a leaf (0.5).
    - `block_angle_deg`: the samples' normals must lie within this angle of each other (25).
    - `split_fraction`: of the searches (Lightcuts' `SPLIT_FRACTION`).
    """

    max_block: int = 16
    min_block: int = 2
    similarity: float = 0.5
    block_angle_deg: float = 25.0
    split_fraction: float = SPLIT_FRACTION

    def __post_init__(self):
        super().__post_init__()
        check_int("max_block", self.max_block, 1, 4096)
        check_int("min_block", self.min_block, 1, 4096)
        check_float("similarity", self.similarity, 0.0, 1.0)
        check_float("block_angle_deg", self.block_angle_deg, 0.0, 180.0)
        check_float("split_fraction", self.split_fraction, 0.0, 1.0)

_LUMA = np.asarray(LUMA, np.float64)
_SHADE_SLOTS = 1 << 17
SCALE_CAP = 16.0


# --------------------------------------------------------------------------------------------
# Shared pieces: first samples of pixels, cut algebra, shading with fixed cuts
# --------------------------------------------------------------------------------------------

class _Samples:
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
        from ._render import ShadingPoints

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


def _concat_points(a, b):
    import dataclasses

    from ._render import ShadingPoints

    return ShadingPoints(*(np.concatenate([getattr(a, f.name), getattr(b, f.name)])
                           for f in dataclasses.fields(ShadingPoints)))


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


@functools.partial(jax.jit)
def _shade_tile(tarr, node, vis, x, n, wo, albedo, specular, exponent):
    """Radiance ``(T, 3)`` of fixed cuts ``node (T, K)`` (-1 empty) with visibility ``vis``."""
    i = jnp.maximum(node, 0)
    est = contribution(x[:, None], n[:, None], wo[:, None], albedo[:, None], specular[:, None],
                       exponent[:, None], tarr.kind[i], tarr.lpos[i], tarr.lnormal[i],
                       tarr.intensity[i], (vis & (node >= 0)).astype(jnp.float32))
    return jnp.sum(est, axis=1)


def shade_cuts(tree, lights, points, materials, nodes, visible) -> np.ndarray:
    """Radiance of fixed cuts: ``sum_C f G V I_C`` at each node's representative (docs/design.md §3).

    **Arguments:** `points` (n shading points); `nodes` (n, K) int node ids, -1 empty; `visible`
    (n, K) bool. Evaluated in JAX in tiles of static, power-of-two shape.

    **Returns:** (n, 3) float32.
    """
    from ._cuts import _pad_rows, _pow2, tree_arrays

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
        args = [jnp.asarray(_pad_rows(a[s:e], tile)) for a in attrs]
        r = _shade_tile(tarr, jnp.asarray(_pad_rows(nodes[s:e], tile, -1)),
                        jnp.asarray(_pad_rows(visible[s:e], tile, False)), *args)
        out[s:e] = np.asarray(r)[:e - s]
    return out


def _search(ctx, tree, points, **kw):
    from ._cuts import search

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


_TIME_KEYS = ("time_search_s", "time_visibility_s", "time_shading_s", "compile_s", "time_overhead_s")


def _acc(acc: dict, st: dict):
    for k in _TIME_KEYS + ("passes",):
        if k in st:
            acc[k] = acc.get(k, 0) + st[k]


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


def _normals_agree(na, nb, cos_max):
    return np.einsum("...i,...i->...", na, nb) >= cos_max


def _coplanar(x, xa, na, sin_max):
    """`x` lies near the tangent plane of `(xa, na)`: ``|na . (x - xa)| <= sin_max |x - xa|``
    (a surface whose normals turn by at most the angle stays within it; a step between parallel
    surfaces -- a box top over the floor -- does not)."""
    d = np.asarray(x, np.float64) - xa
    return np.abs(np.einsum("...i,...i->...", na, d)) <= sin_max * np.linalg.norm(d, axis=-1) + 1e-12


# --------------------------------------------------------------------------------------------
# Reconstruction cuts (Walter et al. 2005, §5)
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


def render_reconstruction(ctx):
    r"""`method="reconstruction"`: reconstruction cuts (Walter et al., "Lightcuts", 2005, §5).

    The image is cut into blocks of ``block_size`` pixels (option, default 8) whose corners lie on
    every ``block_size``-th row and column (and the last ones, `pixel_blocks`).

    1. **Corners.** A full Lightcuts search (`jaxcuts._cuts.search`, from the roots) at the first
       sample of every corner pixel; the visibility of each of its cut nodes' representatives is
       kept (`CutResult.cut_visible`: the rays the search traced, no new ones).
    2. **Agreement.** A block *agrees* when its four corners hit the same material, their normals
       are pairwise within ``block_angle_deg`` (option, default 25), each lies near the others'
       tangent planes (``|n_a . (x_b - x_a)| <= sin(block_angle_deg) |x_b - x_a|``: no step between
       parallel surfaces) and their distances to the eye are within a factor
       ``1 + depth_tolerance`` (option, default 0.3). A shading point of the block is
       *interpolated* when the block agrees and the point itself also has that material, a normal
       within ``block_angle_deg`` of every corner's, lies near their tangent planes and has a
       distance within the corners' range widened by the same factor.
       The corners' own first samples take their Lightcuts result.
    3. **Interpolation** (Walter's reconstruction cut, with the local tree made of the corners'
       cuts). The point takes the *common refinement* `L` of the four corner cuts (`merge_cuts`:
       each light goes to the deepest corner node above it; ``|L| >= `` every corner's cut). For
       each node ``C`` of `L`, each corner classifies it by the visibility of its own cut node that
       contains ``C``: all four occluded -- ``C`` is culled (no ray, no shading); all four visible
       -- ``C`` is shaded at the point with ``V = 1`` and no shadow ray; otherwise one shadow ray
       is traced from the point to ``C``'s representative. Shading evaluates
       ``f G V I_C`` of the representative at the point itself, so only *visibility* is interpolated
       (exact in the BRDF and geometry; interpolating the corners' radiance bilinearly would also
       skip this evaluation but blurs highlights and fall-off).
    4. **Otherwise** (a disagreeing block, or a point unlike its corners: edges, other objects) a
       restricted Lightcuts search at the point, starting from the *common coarsening* of the cuts
       of the block's corners that hit (the roots when none does), refined with the point's own
       bounds and visibility -- it meets the Lightcuts criterion exactly.

    **Where it approximates more than Lightcuts.** An interpolated point never checks its own
    criterion: its cut is the corners' (refined, never coarser than any corner's), and the
    visibility of nodes the four corners agree on is assumed, so a shadow boundary (or a small
    occluder) that passes between the corners without touching them is missed -- the error is at
    penumbrae inside blocks; blocks across geometric edges fall back to searches and are exact in
    the Lightcuts sense.

    **Statistics.** Per point: ``cut_size`` (``|L|`` or the searched cut); ``search_steps``: bound
    evaluations of the searches, and for an interpolated point the ``|L|`` nodes it takes over and
    evaluates (as docs/design.md §4 counts the nodes of an initial cut); ``shadow_rays``. A corner's
    search is charged to its own first sample. ``interpolated`` (0/1), ``culled`` and
    ``mixed_visibility`` (node counts) per point; stats ``blocks``, ``blocks_agreeing``,
    ``interpolated_fraction``, ``corner_points``, ``shadow_rays_corner_retrace`` (0 now; with a
    `search` that does not return ``cut_visible`` the corners' visibility is traced a second time,
    and those rays are reported here, not in ``shadow_rays``) and stage times.
    """
    from ._render import MethodOutput
    from ._tree import tree_for

    t_start = time.perf_counter()
    scene, opts = ctx.scene, ctx.options
    block_size = int(opts.block_size)
    angle = math.radians(float(opts.block_angle_deg))
    cos_max, sin_max = math.cos(angle), math.sin(angle)
    depth_tol = float(opts.depth_tolerance)
    tree = tree_for(scene, int(opts.seed))
    lights = scene.lights
    materials = scene.material_table
    cam = scene.camera
    h, w = cam.height, cam.width
    eye = np.asarray(cam.eye, np.float64)
    pts = ctx.points
    n = len(pts)
    acc: dict = {}
    t_vis_extra = 0.0

    radiance = np.zeros((n, 3), np.float32)
    cut_size = np.zeros(n, np.int32)
    steps = np.zeros(n, np.float64)
    rays = np.zeros(n, np.float64)
    interp = np.zeros(n, bool)
    culled = np.zeros(n, np.int32)
    mixed = np.zeros(n, np.int32)

    block_of_pixel, corner_pix, _ = pixel_blocks(h, w, block_size)
    nb = len(corner_pix)
    samples = _Samples(ctx)
    point_block = block_of_pixel[pts.pixel]
    used_blocks = np.unique(point_block)
    # ---- 1. corner searches ------------------------------------------------------------------
    cpix = np.unique(corner_pix[used_blocks].ravel())
    cidx = samples.index(cpix)
    allp = samples.points
    hit_c = cidx >= 0
    cpix_hit, cidx_hit = cpix[hit_c], cidx[hit_c]
    corner_pts = allp.subset(cidx_hit)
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
    retrace = 0
    if cvis_rows is not None:
        cvis_flat = cvis_rows[ccut >= 0]
    elif len(cr):  # an older `search` without `cut_visible`: trace the corners' visibility again
        t0 = time.perf_counter()
        cvis_flat = ctx.tracer.visible(corner_pts.position[cr], corner_pts.normal[cr], lights,
                                       np.asarray(tree.rep)[cn])
        t_vis_extra += time.perf_counter() - t0
        retrace = len(cr)
    else:
        cvis_flat = np.zeros(0, bool)
    # corner lookup: flat pixel -> row in the corner arrays (-1: miss / none)
    crow_of_pix = np.full(h * w, -1, np.int64)
    crow_of_pix[cpix_hit] = np.arange(len(cpix_hit))
    # the corners' own first samples
    own = np.nonzero((pts.sample == 0) & (crow_of_pix[pts.pixel] >= 0))[0]
    own_row = crow_of_pix[pts.pixel[own]]
    radiance[own] = res.radiance[own_row]
    cut_size[own] = res.cut_size[own_row]
    steps[own] = res.search_steps[own_row]
    rays[own] = res.shadow_rays[own_row]
    done = np.zeros(n, bool)
    done[own] = True
    # corner searches of pixels that are not among the points (subset renders) still cost
    orphan = np.setdiff1d(np.arange(len(cpix_hit)), own_row)
    orphan_steps = int(res.search_steps[orphan].sum())
    orphan_rays = int(res.shadow_rays[orphan].sum())

    # ---- 2. agreement -----------------------------------------------------------------------
    crow = crow_of_pix[corner_pix]  # (nb, 4) rows in the corner arrays
    all_hit = np.all(crow >= 0, axis=1)
    cr0 = np.maximum(crow, 0)
    cmat = corner_pts.material[cr0] if len(cidx_hit) else np.zeros((nb, 4), np.int32)
    cnrm = corner_pts.normal[cr0] if len(cidx_hit) else np.zeros((nb, 4, 3), np.float32)
    cpos = corner_pts.position[cr0] if len(cidx_hit) else np.zeros((nb, 4, 3), np.float32)
    cdist = np.linalg.norm(cpos - eye, axis=-1)
    agree = all_hit & np.all(cmat == cmat[:, :1], axis=1)
    for a in range(4):
        for b in range(a + 1, 4):
            agree &= _normals_agree(cnrm[:, a], cnrm[:, b], cos_max)
    agree &= cdist.max(1) <= (1 + depth_tol) * np.maximum(cdist.min(1), 1e-30)
    for a in range(4):
        for b in range(4):
            if a != b:
                agree &= _coplanar(cpos[:, b], cpos[:, a], cnrm[:, a], sin_max)

    rest = np.nonzero(~done)[0]
    pb = point_block[rest]
    ok = agree[pb] & (pts.material[rest] == cmat[pb, 0])
    pn = pts.normal[rest]
    pdist = np.linalg.norm(pts.position[rest] - eye, axis=-1)
    for a in range(4):
        ok &= _normals_agree(pn, cnrm[pb, a], cos_max)
    ok &= (pdist <= (1 + depth_tol) * cdist[pb].min(1)) & (pdist * (1 + depth_tol) >= cdist[pb].max(1))
    for a in range(4):
        ok &= _coplanar(pts.position[rest], cpos[pb, a], cnrm[pb, a], sin_max)
    ip = rest[ok]
    sp = rest[~ok]

    # ---- 3. interpolated points ----------------------------------------------------------------
    t_interp = 0.0
    if len(ip):
        t0 = time.perf_counter()
        blocks = np.unique(point_block[ip])
        bloc = np.searchsorted(blocks, point_block[ip])
        # (block, node) pairs of the four corner cuts, merged into the common refinement
        g, nodes = [], []
        for a in range(4):
            rows = crow[blocks, a]
            r, j = np.nonzero(ccut[rows] >= 0)
            g.append(r)
            nodes.append(ccut[rows][r, j])
        gb, nodes_l = merge_cuts(tree, np.concatenate(g), np.concatenate(nodes), mode="fine")
        # each corner's classification of each node of L: its cut node containing L's start
        start_l, _ = _intervals(tree, nodes_l)
        nleaf = int(np.asarray(tree.leaf_order).shape[0]) + 1
        cs, _ = _intervals(tree, cn)
        keys = cr.astype(np.int64) * nleaf + cs
        order = np.argsort(keys, kind="stable")
        keys_sorted, vis_sorted = keys[order], cvis_flat[order]
        vcount = np.zeros(len(nodes_l), np.int32)
        for a in range(4):
            q = crow[blocks[gb], a] * nleaf + start_l
            k = np.searchsorted(keys_sorted, q, side="right") - 1
            vcount += vis_sorted[k]
        cls = np.where(vcount == 0, 0, np.where(vcount == 4, 2, 1))  # 0 culled, 1 mixed, 2 visible
        lrows, lcount = _rows(gb, nodes_l, len(blocks))
        crows_, _ = _rows(gb, cls, len(blocks), fill=0, dtype=np.int8)
        node_rows = lrows[bloc]  # (m, K)
        cls_rows = crows_[bloc]
        vis = cls_rows == 2
        mi, mj = np.nonzero(cls_rows == 1)
        t_interp += time.perf_counter() - t0
        if len(mi):
            t0 = time.perf_counter()
            vis[mi, mj] = ctx.tracer.visible(pts.position[ip[mi]], pts.normal[ip[mi]], lights,
                                             np.asarray(tree.rep)[node_rows[mi, mj]])
            acc["time_visibility_s"] = acc.get("time_visibility_s", 0.0) + time.perf_counter() - t0
        t0 = time.perf_counter()
        node_rows = np.where(cls_rows == 0, -1, node_rows)
        radiance[ip] = shade_cuts(tree, lights, pts.subset(ip), materials, node_rows, vis)
        acc["time_shading_s"] = acc.get("time_shading_s", 0.0) + time.perf_counter() - t0
        cut_size[ip] = lcount[bloc]
        steps[ip] = lcount[bloc]
        rays[ip] = (cls_rows == 1).sum(1)
        culled[ip] = (cls_rows == 0).sum(1) - (lrows[bloc] < 0).sum(1)
        mixed[ip] = (cls_rows == 1).sum(1)
        interp[ip] = True
        done[ip] = True

    # ---- 4. restricted searches ---------------------------------------------------------------
    if len(sp):
        blocks = np.unique(point_block[sp])
        bloc = np.searchsorted(blocks, point_block[sp])
        g, nodes = [], []
        for a in range(4):
            rows = crow[blocks, a]
            has = rows >= 0
            r, j = np.nonzero(ccut[np.maximum(rows, 0)] >= 0)
            keep = has[r]
            g.append(r[keep])
            nodes.append(ccut[np.maximum(rows, 0)][r, j][keep])
        gb, nodes_c = merge_cuts(tree, np.concatenate(g), np.concatenate(nodes), mode="coarse")
        crows_c, ccount = _rows(gb, nodes_c, len(blocks))
        roots = np.asarray(tree.roots, np.int32)
        none = ccount == 0
        if np.any(none):
            width = max(crows_c.shape[1], len(roots))
            crows_c = np.pad(crows_c, ((0, 0), (0, width - crows_c.shape[1])), constant_values=-1)
            crows_c[none] = -1
            crows_c[np.ix_(np.nonzero(none)[0], np.arange(len(roots)))] = roots
        out = _search_from(ctx, tree, pts.subset(sp), crows_c[bloc], acc)
        radiance[sp] = out["radiance"]
        cut_size[sp] = out["cut_size"]
        steps[sp] = out["search_steps"]
        rays[sp] = out["shadow_rays"]
        done[sp] = True
    assert np.all(done)

    # orphan corner searches (pixel subsets): spread over the points so totals stay right
    if n and (orphan_steps or orphan_rays):
        steps += orphan_steps / n
        rays += orphan_rays / n
    total = time.perf_counter() - t_start
    stats = {k: float(v) for k, v in acc.items()}
    stats["time_visibility_s"] = stats.get("time_visibility_s", 0.0) + t_vis_extra
    stats["time_interpolation_s"] = t_interp
    stats["time_camera_extra_s"] = samples.seconds
    stats.update(time_cuts_total_s=total, shadow_rays=int(round(rays.sum())),
                 shadow_rays_corner_retrace=int(retrace), extra_camera_rays=int(samples.extra_camera_rays),
                 blocks=int(len(used_blocks)), blocks_agreeing=int(agree[used_blocks].sum()),
                 corner_points=int(len(cidx_hit)),
                 interpolated_fraction=float(interp.mean()) if n else 0.0,
                 param_block_size=block_size, tree_nodes=int(tree.num_nodes))
    stats["time_overhead_s"] = max(0.0, total - sum(stats.get(k, 0.0) for k in _TIME_KEYS
                                                     if k != "time_overhead_s")
                                   - t_interp - samples.seconds)
    per_point = dict(cut_size=cut_size, search_steps=steps, shadow_rays=rays,
                     interpolated=interp.astype(np.float32), culled=culled, mixed_visibility=mixed)
    return MethodOutput(radiance=radiance, per_point=per_point, stats=stats)


# --------------------------------------------------------------------------------------------
# Coherent lightcuts: progressive subdivision of the image plane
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
    from ._bounds import error_bound

    ex = pt.extra
    xs, ns, wos, scale = ex[..., 0:3], ex[..., 3:6], ex[..., 6:9], ex[..., 9]
    b = error_bound(xs, ns, wos, pt.albedo[..., None, :], pt.specular[..., None, :],
                    pt.exponent[..., None], nd.kind[..., None], nd.bbox_min[..., None, :],
                    nd.bbox_max[..., None, :], nd.cone_axis[..., None, :], nd.cone_cos[..., None],
                    nd.intensity[..., None, :])
    return jnp.max(jnp.where(scale > 0, b, 0.0) * scale, axis=-1)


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


def render_coherent(ctx):
    r"""`method="coherent"`: coherent lightcuts (the paper's [3]): one cut per image block.

    1. **Subdivision** (`subdivide`): the image starts as tiles of ``max_block`` pixels (option,
       default 16) and a block is split in four until it is *coherent* or has sides of at most
       ``min_block`` (option, default 2). Coherence is tested on five samples (first camera
       samples of the four corner pixels and the centre pixel, `block_sample_pixels`), each with its
       own Lightcuts cut (searched once per pixel and reused by every block that samples it):
       the block is coherent when all five hit the same material, their normals are within
       ``block_angle_deg`` (option, default 25) of the centre's, and the cuts are *similar*: the
       mean Jaccard index of the corners' node sets with the centre's is at least ``similarity``
       (option, default 0.5; `cut_similarity`). On the Cornell box at 128x96 the median Jaccard
       index of two pixels' cuts is 0.92 one pixel apart, 0.73 four apart, 0.54 eight apart.
    2. **One cut per coherent block**: a Lightcuts search at the centre sample from the roots
       whose node bound is `block_bound`, the largest over the five samples of their own bound
       rescaled to the centre's threshold (``scale`` capped at 16 for dark samples), so the cut
       meets each sample's criterion.
    3. **Shading**: every shading point of the block is shaded with the block's cut, with its own
       visibility (one shadow ray per cut node and point) and its own BRDF and geometry.
       Points of a *forced* leaf (minimum size, not coherent) have each their own Lightcuts search
       (those that were samples reuse it).

    **Where it approximates more than Lightcuts.** The block bound is maximised over the five
    samples, not over every pixel, so a point between them may get a node whose bound at the
    point exceeds its own threshold (the block cut is usually *finer* than the pixel's own cut, as
    it must satisfy the most demanding sample, which is where most of its cost goes: it saves
    search work, not shading or shadow rays -- the paper's §4.2).

    **Statistics.** ``search_steps``: a sample's Lightcuts search is charged to the sample's own
    first sample; a block search's node evaluations count once per sample in its bound (5 bounds
    per node) and are spread evenly over the block's points. ``shadow_rays``: the point's own
    shading rays plus, likewise, its share of the sample and block searches. ``cut_size``: the
    cut the point is shaded with. Stats: ``leaves``, ``leaves_forced``, ``leaf_pixels_mean``,
    ``sample_points``, stage times.
    """
    from ._render import MethodOutput
    from ._tree import tree_for

    t_start = time.perf_counter()
    scene, opts = ctx.scene, ctx.options
    max_block = int(opts.max_block)
    min_block = int(opts.min_block)
    similarity = float(opts.similarity)
    cos_max = math.cos(math.radians(float(opts.block_angle_deg)))
    tree = tree_for(scene, int(opts.seed))
    lights = scene.lights
    materials = scene.material_table
    cam = scene.camera
    h, w = cam.height, cam.width
    pts = ctx.points
    n = len(pts)
    acc: dict = {}
    samples = _Samples(ctx)

    # cuts of sample pixels, searched on demand and cached (row = index in samples.points)
    cache_cut: dict[int, np.ndarray] = {}
    cache_y: dict[int, float] = {}
    cache_res: dict[int, tuple] = {}
    covered = np.zeros(h * w, bool)
    covered[pts.pixel] = True

    def ensure(rows):
        rows = np.unique(rows[rows >= 0])
        new = np.array([r for r in rows.tolist() if r not in cache_cut], np.int64)
        if not len(new):
            return
        res = _search(ctx, tree, samples.points.subset(new), return_cut=True)
        _acc(acc, res.stats)
        for i, r in enumerate(new.tolist()):
            c = res.cut[i]
            cache_cut[r] = c[c >= 0]
            cache_y[r] = float(res.radiance[i] @ _LUMA)
            cache_res[r] = (res.radiance[i], int(res.cut_size[i]), int(res.search_steps[i]),
                            int(res.shadow_rays[i]))

    def coherent(r0, r1, c0, c1):
        pix = block_sample_pixels(r0, r1, c0, c1, w)
        # blocks without any of the render's points need no work: call them leaves
        rows = samples.index(pix.ravel()).reshape(pix.shape)
        ensure(rows.ravel())
        ok = np.all(rows >= 0, axis=1)
        sp = samples.points
        rr = np.maximum(rows, 0)
        mat = sp.material[rr]
        nrm = sp.normal[rr]
        ok &= np.all(mat == mat[:, 4:5], axis=1)
        ok &= np.all(_normals_agree(nrm, nrm[:, 4:5], cos_max), axis=1)
        for i in np.nonzero(ok)[0]:
            ok[i] = cut_similarity([cache_cut[int(r)] for r in rows[i]]) >= similarity
        return ok

    def is_leaf(r0, r1, c0, c1):
        # blocks that hold none of the render's points are leaves at once (nothing to shade)
        empty = np.array([not covered[a * w:(b - 1) * w + w].reshape(b - a, w)[:, c:d].any()
                          for a, b, c, d in zip(r0, r1, c0, c1)], bool)
        out = empty.copy()
        todo = np.nonzero(~empty)[0]
        if len(todo):
            out[todo] = coherent(r0[todo], r1[todo], c0[todo], c1[todo])
        return out

    t0 = time.perf_counter()
    leaves, forced = subdivide(h, w, max_block, min_block, is_leaf)
    t_subdiv = time.perf_counter() - t0
    # leaf of every pixel
    leaf_of_pixel = np.full(h * w, -1, np.int64)
    for i, (a, b, c, d) in enumerate(leaves):
        leaf_of_pixel[(np.arange(a, b)[:, None] * w + np.arange(c, d)[None, :]).ravel()] = i
    point_leaf = leaf_of_pixel[pts.pixel]
    assert np.all(point_leaf >= 0)
    used = np.unique(point_leaf)

    radiance = np.zeros((n, 3), np.float32)
    cut_size = np.zeros(n, np.int32)
    steps = np.zeros(n, np.float64)
    rays = np.zeros(n, np.float64)
    per_pixel_lc = np.zeros(n, bool)

    # sample searches: charged to the sample's own first sample (or spread when not a point)
    sample_steps_orphan = 0
    sample_rays_orphan = 0
    point_of_row = {}
    s0 = np.nonzero(pts.sample == 0)[0]
    row_of_s0 = samples.first[pts.pixel[s0]]
    for p, r in zip(s0.tolist(), row_of_s0.tolist()):
        point_of_row[r] = p
    for r, (_, _, st, ry) in cache_res.items():
        p = point_of_row.get(r)
        if p is None:
            sample_steps_orphan += st
            sample_rays_orphan += ry
        else:
            steps[p] += st
            rays[p] += ry

    # ---- forced leaves: a Lightcuts search per point (samples reuse theirs) ------------------
    fl = np.zeros(len(leaves), bool)
    fl[used] = forced[used]
    fpts = np.nonzero(fl[point_leaf])[0]
    if len(fpts):
        reuse = np.array([point_of_row.get(int(samples.first[pts.pixel[p]]), -1) == p
                          and int(samples.first[pts.pixel[p]]) in cache_res for p in fpts], bool)
        for p in fpts[reuse]:
            rad, cs, _, _ = cache_res[int(samples.first[pts.pixel[p]])]
            radiance[p] = rad
            cut_size[p] = cs
        todo = fpts[~reuse]
        if len(todo):
            res = _search(ctx, tree, pts.subset(todo))
            _acc(acc, res.stats)
            radiance[todo] = res.radiance
            cut_size[todo] = res.cut_size
            steps[todo] += res.search_steps
            rays[todo] += res.shadow_rays
        per_pixel_lc[fpts] = True

    # ---- coherent leaves: one cut each ----------------------------------------------------
    cl = np.zeros(len(leaves), bool)
    cl[used] = ~forced[used]
    # leaves that hold points
    cleaves = np.nonzero(cl)[0]
    nsamp = 5
    if len(cleaves):
        lv = leaves[cleaves]
        pix = block_sample_pixels(lv[:, 0], lv[:, 1], lv[:, 2], lv[:, 3], w)
        rows = samples.index(pix.ravel()).reshape(pix.shape)
        sp = samples.points
        centre = sp.subset(rows[:, 4])
        yc = np.array([cache_y[int(r)] for r in rows[:, 4]])
        extra = np.zeros((len(cleaves), nsamp, 10), np.float32)
        for k in range(nsamp):
            rk = rows[:, k]
            yk = np.array([cache_y[int(r)] for r in rk])
            scale = np.where(yk > 0, yc / np.maximum(yk, 1e-30), SCALE_CAP)
            scale = np.where(yc > 0, scale, 1.0)
            # duplicated samples (thin blocks) count once
            dup = np.zeros(len(rk), bool)
            for j in range(k):
                dup |= rows[:, j] == rk
            extra[:, k, 0:3] = sp.position[rk]
            extra[:, k, 3:6] = sp.normal[rk]
            extra[:, k, 6:9] = sp.wo[rk]
            extra[:, k, 9] = np.where(dup, 0.0, np.clip(scale, 1.0 / SCALE_CAP, SCALE_CAP))
        nvalid = (extra[:, :, 9] > 0).sum(1)
        res = _search(ctx, tree, centre, bound_fn=block_bound, point_extra=extra, return_cut=True)
        _acc(acc, res.stats)
        bcut = _pack_left(res.cut)
        lidx = np.full(len(leaves), -1, np.int64)
        lidx[cleaves] = np.arange(len(cleaves))
        cp = np.nonzero(cl[point_leaf])[0]
        li = lidx[point_leaf[cp]]
        npts_leaf = np.bincount(li, minlength=len(cleaves)).astype(np.float64)
        # shading with the block cut, own visibility
        node_rows = bcut[li]
        vi, vj = np.nonzero(node_rows >= 0)
        t0 = time.perf_counter()
        vis = np.zeros(node_rows.shape, bool)
        if len(vi):
            vis[vi, vj] = ctx.tracer.visible(pts.position[cp[vi]], pts.normal[cp[vi]], lights,
                                             np.asarray(tree.rep)[node_rows[vi, vj]])
        acc["time_visibility_s"] = acc.get("time_visibility_s", 0.0) + time.perf_counter() - t0
        t0 = time.perf_counter()
        radiance[cp] = shade_cuts(tree, lights, pts.subset(cp), materials, node_rows, vis)
        acc["time_shading_s"] = acc.get("time_shading_s", 0.0) + time.perf_counter() - t0
        cs = (node_rows >= 0).sum(1)
        cut_size[cp] = cs
        rays[cp] += cs
        block_steps = res.search_steps.astype(np.float64) * nvalid
        steps[cp] += block_steps[li] / npts_leaf[li]
        rays[cp] += res.shadow_rays[li] / npts_leaf[li]

    if n and (sample_steps_orphan or sample_rays_orphan):
        steps += sample_steps_orphan / n
        rays += sample_rays_orphan / n
    total = time.perf_counter() - t_start
    sizes = (leaves[used, 1] - leaves[used, 0]) * (leaves[used, 3] - leaves[used, 2])
    stats = {k: float(v) for k, v in acc.items()}
    stats.update(time_cuts_total_s=total, time_subdivision_s=t_subdiv,
                 time_camera_extra_s=samples.seconds, shadow_rays=int(round(rays.sum())),
                 extra_camera_rays=int(samples.extra_camera_rays), leaves=int(len(used)),
                 leaves_forced=int(forced[used].sum()), leaf_pixels_mean=float(sizes.mean()) if len(sizes) else 0.0,
                 sample_points=int(len(cache_res)), per_pixel_fraction=float(per_pixel_lc.mean()) if n else 0.0,
                 tree_nodes=int(tree.num_nodes), param_max_block=max_block, param_min_block=min_block,
                 param_similarity=similarity)
    stats["time_overhead_s"] = max(0.0, total - sum(stats.get(k, 0.0) for k in _TIME_KEYS
                                                     if k != "time_overhead_s") - samples.seconds)
    per_point = dict(cut_size=cut_size, search_steps=steps, shadow_rays=rays,
                     per_pixel_lightcuts=per_pixel_lc.astype(np.float32))
    return MethodOutput(radiance=radiance, per_point=per_point, stats=stats)


# --------------------------------------------------------------------------------------------
# Image coherence (the paper's figure 6)
# --------------------------------------------------------------------------------------------

def _camera_prims(scene):
    from ._embree import tracer_for

    o, d = scene.camera.generate_rays(spp=1)
    return tracer_for(scene).intersect(o, d).prim, o, d


def focal_pixels(camera) -> float:
    """The pinhole's focal length in pixels: ``(height / 2) / tan(fov_deg / 2)`` (square pixels)."""
    return 0.5 * camera.height / math.tan(math.radians(camera.fov_deg) / 2)


def image_coherence(scene, prims=None, *, mode: str = "triangles") -> float:
    r"""The paper's measure of image (in)coherence: visible world area over projected area.

    $$ \rho = \frac{\sum_{t \in T_{vis}} A_{world}(t)}{\sum_{t \in T_{vis}} A_{image}(t)} $$

    (paper §4.2: "the ratio of the sum of the areas of all visible triangles to the sum of their
    projected areas"; a larger ratio means more scene per pixel, i.e. less image coherence).

    - ``mode="triangles"`` (the paper's): `T_vis` are the triangles hit by at least one camera ray
      through a pixel centre; each is clipped to the view frustum (near plane at ``1e-4`` of the
      scene diagonal) and `A_world` is the clipped polygon's area in scene units squared, `A_image`
      the area of its perspective projection on the image plane in **pixels squared** (focal
      length `focal_pixels`). Parts hidden behind other surfaces count (as in the paper); parts
      off screen do not -- without the clipping, a few big triangles (a ground plane) crossing the
      camera plane or leaving the screen dominate both sums and the ratio jumps by orders of
      magnitude between frames. Units: scene units squared per pixel.
    - ``mode="pixels"``: a finer estimate over what is actually visible: the mean world footprint of
      a pixel, ``t^2 cos^3(theta) / (f^2 |n . d|)`` per hit pixel (`t`: hit distance, `theta`: angle
      of the ray to the optical axis, `n`: geometric normal, `d`: ray direction), i.e. visible
      world area over visible projected area. Both agree on a quad facing the camera:
      ``(distance / f)^2``.

    **Arguments:** `scene`; `prims`: optional ``(H*W,)`` hit primitive per pixel (-1 miss) of the
    scene's camera (traced when omitted); `mode`.

    **Returns:** the ratio (float; ``nan`` when nothing is visible).
    """
    from ._embree import tracer_for

    cam = scene.camera
    f = focal_pixels(cam)
    if prims is None or mode == "pixels":
        prims, o, d = _camera_prims(scene)
    tris = tracer_for(scene).triangles.astype(np.float64)
    prims = np.asarray(prims).ravel()
    if mode == "pixels":
        hit = prims >= 0
        if not hit.any():
            return float("nan")
        tracer = tracer_for(scene)
        hits = tracer.intersect(o[hit], d[hit])
        _, _, fwd = cam.frame()
        dd = d[hit].astype(np.float64)
        cos_theta = dd @ fwd
        ng = tracer.face_normal[hits.prim].astype(np.float64)
        cos_n = np.abs(np.einsum("ij,ij->i", ng, dd))
        t = hits.t.astype(np.float64)
        foot = t * t * cos_theta ** 3 / (f * f * np.maximum(cos_n, 1e-12))
        return float(foot.mean())
    if mode != "triangles":
        raise ValueError(f"mode: expected 'triangles' or 'pixels', got {mode!r}")
    vis = np.unique(prims[prims >= 0])
    if not len(vis):
        return float("nan")
    t = tris[vis]
    right, up, fwd = cam.frame()
    rel = t - np.asarray(cam.eye, np.float64)
    cam_xyz = np.stack([rel @ right, rel @ up, rel @ fwd], axis=-1)  # (k, 3, 3)
    near = 1e-4 * scene.diagonal
    ty = math.tan(math.radians(cam.fov_deg) / 2)
    tx = ty * cam.width / cam.height
    # the view frustum as half-spaces a . p >= b (camera space)
    planes = [(np.array([0.0, 0.0, 1.0]), near), (np.array([-1.0, 0.0, tx]), 0.0),
              (np.array([1.0, 0.0, tx]), 0.0), (np.array([0.0, -1.0, ty]), 0.0),
              (np.array([0.0, 1.0, ty]), 0.0)]
    world = proj = 0.0
    for tri in cam_xyz:
        poly = _clip(list(tri), planes)
        if len(poly) < 3:
            continue
        p = np.array(poly)
        world += 0.5 * float(np.linalg.norm(np.cross(p - p[0], np.roll(p, -1, axis=0) - p[0]).sum(0)))
        u = f * p[:, 0] / p[:, 2]
        v = f * p[:, 1] / p[:, 2]
        proj += 0.5 * abs(float(np.dot(u, np.roll(v, -1)) - np.dot(v, np.roll(u, -1))))
    return float(world / proj) if proj > 0 else float("nan")


def _clip(poly, planes):
    """Sutherland-Hodgman clipping of a convex polygon (list of 3-vectors) by half-spaces
    ``a . p >= b``."""
    for a, b in planes:
        out = []
        for i in range(len(poly)):
            p, q = poly[i], poly[(i + 1) % len(poly)]
            dp, dq = float(a @ p) - b, float(a @ q) - b
            if dp >= 0:
                out.append(p)
            if (dp >= 0) != (dq >= 0):
                out.append(p + (dp / (dp - dq)) * (q - p))
        poly = out
        if len(poly) < 3:
            return []
    return poly
