"""`method="spatial"`: the cut search sped up by clustering shading points in space (docs/design.md §4).

The paper (Wang, Xie and Wang, "Efficient search of lightcuts by spatial clustering", SIGGRAPH Asia
2011 Sketches; the long version is in ``paper/``, §3.2) observes that nearby shading points with
similar normals and the same material have similar light cuts (Walter et al., "Lightcuts",
SIGGRAPH 2005). It therefore

1. cuts the scene's bounding box into a uniform cubic grid (`grid_res` cells along its longest
   side; `make_grid`),
2. clusters the shading points inside each cell, online in image scan order: a point joins the
   first existing cluster of its cell whose *representative* has the same material and a normal
   within `angle_deg` of its own, or else becomes the representative of a new cluster
   (`cluster_points`, equal to the sequential `cluster_points_sequential`),
3. computes one *initial cut* per cluster at its representative, made coarser by two measures
   (`initial_cuts`): the threshold of formula (1) is computed as if every node were visible, and
   the bound is the paper's formula (4)

   $$ E^{up}_C(P) = M^{up}_C(x_r) \\; \\min_{p \\in GV} G^{up}_C(p) \\; I_C, $$

   with `GV` the 8 corners of the cluster's grid cell and `x_r` the representative,
4. starts every point of the cluster (the representative included) from that cut: its nodes are
   evaluated with the ordinary bounds of the point, the *under-split* ones are refined as in
   Lightcuts, the others are kept; a kept node is *over-split* when its parent would already have
   met the point's criterion (counted, never merged: an over-split node only makes the estimate
   more accurate),
5. updates the cluster's cut as its points are processed (the paper's progressive update,
   vectorized in *waves*): by default (``coarsen="refine"``) an eighth of the cluster (4 to 16
   *samples*, spread over it) is searched first, from the representative's cut made coarser
   still (threshold times ``threshold_scale`` 1.5: points brighter than the representative would
   otherwise inherit over-split nodes); every other point starts from the *meet* of the final cuts
   of its nearest samples (`meet_of_cuts`, `_local_meets`: the nodes that all of them split are
   split in advance; 3 to 8 samples, chosen per cluster by leave-one-out, `local_budget`), which
   saves it the parent's evaluation of every split it would make below the representative's cut,
6. falls back to Lightcuts for clusters too small to pay for a representative and samples
   (fewer than `min_cluster` = 8 points, known from the clustering alone): their points search
   from the roots, in the same search calls as the other clusters' later points.

See `spatial_search` for the options and docs/benchmarks.md for the measurements behind the
defaults (all chosen by wall time, side by side with Lightcuts).

The cut search itself is the shared vectorized one of `jaxcuts._cuts` (never a fork): the initial
cuts use its `bound_fn` / `use_visibility` options, the points its `initial_frontier`.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from ._config import njit
from ._errors import SceneError
from ._options import Options, check_bool, check_float, check_int

# --------------------------------------------------------------------------------------------
# 1. The grid
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Grid:
    """A uniform grid of cubic cells over a box.

    - `origin` (3,) float64: the box's lower corner.
    - `cell_size` float: the side of a cell (the box's longest side over `grid_res`).
    - `shape` (3,) int: cells along x, y, z (`grid_res` along the longest side, at least 1 along
      every side; the grid may stick out of the box on the shorter sides by less than a cell).

    Cells are numbered ``(ix * shape[1] + iy) * shape[2] + iz``.
    """

    origin: np.ndarray
    cell_size: float
    shape: tuple

    @property
    def num_cells(self) -> int:
        return int(np.prod(self.shape))

    def cell_coords(self, points) -> np.ndarray:
        """Integer cell coordinates `(n, 3)` of points (points outside are clamped to the grid)."""
        p = np.asarray(points, np.float64)
        q = np.floor((p - self.origin) / self.cell_size)
        return np.clip(q, 0, np.asarray(self.shape) - 1).astype(np.int64)

    def cell_of(self, points) -> np.ndarray:
        """Flat cell index `(n,)` int64 of points."""
        q = self.cell_coords(points)
        return (q[:, 0] * self.shape[1] + q[:, 1]) * self.shape[2] + q[:, 2]

    def unflatten(self, cells) -> np.ndarray:
        """Integer coordinates `(k, 3)` of flat cell indices."""
        c = np.asarray(cells, np.int64)
        iz = c % self.shape[2]
        iy = (c // self.shape[2]) % self.shape[1]
        ix = c // (self.shape[2] * self.shape[1])
        return np.stack([ix, iy, iz], axis=1)

    def cell_bounds(self, cells) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corners `(k, 3)` float64 of flat cell indices."""
        lo = self.origin + self.unflatten(cells) * self.cell_size
        return lo, lo + self.cell_size

    def corners(self, cells) -> np.ndarray:
        """The 8 corners `(k, 8, 3)` float64 of flat cell indices (corner `i` takes the upper
        coordinate along axis `a` when bit `a` of `i` is set)."""
        lo, hi = self.cell_bounds(cells)
        bits = (np.arange(8)[:, None] >> np.arange(3)[None, :]) & 1  # (8, 3)
        return np.where(bits[None].astype(bool), hi[:, None, :], lo[:, None, :])


def make_grid(bbox, grid_res: int) -> Grid:
    """The paper's grid: cubic cells, `grid_res` of them along the longest side of `bbox`.

    **Arguments:**

    - `bbox`: ``(lo, hi)`` corners of the scene's bounding box (`Scene.bbox`).
    - `grid_res`: cells along the longest side (the paper uses 40).

    **Returns:** a `Grid`. A degenerate (flat) box still gets cubic cells of the longest side's
    size; a box of a single point gets cells of size 1.
    """
    if isinstance(grid_res, bool) or int(grid_res) != grid_res or grid_res < 1:
        raise ValueError(f"grid_res: must be a positive integer, got {grid_res!r}")
    lo = np.asarray(bbox[0], np.float64)
    hi = np.asarray(bbox[1], np.float64)
    ext = hi - lo
    longest = float(ext.max())
    cell = longest / grid_res if longest > 0 else 1.0
    # ceil with a relative tolerance so that the longest side gets exactly grid_res cells.
    shape = np.maximum(1, np.ceil(ext / cell * (1 - 1e-9))).astype(np.int64)
    shape = np.minimum(shape, grid_res)
    return Grid(origin=lo, cell_size=float(cell), shape=tuple(int(s) for s in shape))


# --------------------------------------------------------------------------------------------
# 2. Clustering in a cell, online in scan order
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Clustering:
    """Clusters of shading points (docs/design.md §4.2).

    - `cluster` (n,) int32: cluster id of every point. Clusters are numbered in the scan order of
      their representatives (the order in which the online algorithm creates them).
    - `representative` (k,) int64: the point index of each cluster's representative (increasing).
    - `cell` (k,) int64: the grid cell of each cluster.
    - `size` (k,) int64: points per cluster.
    - `rounds`: passes of the vectorized algorithm (the largest number of clusters in a cell).
    """

    cluster: np.ndarray
    representative: np.ndarray
    cell: np.ndarray
    size: np.ndarray
    rounds: int

    @property
    def num_clusters(self) -> int:
        return int(len(self.representative))


def _cos_threshold(angle_deg: float) -> float:
    return math.cos(math.radians(float(angle_deg)))


def normals_match(n_rep, n_point, cos_max: float) -> np.ndarray:
    """``n_rep . n_point >= cos(angle_deg)`` elementwise, in float64 with a fixed order of the
    sums (so that the vectorized and the sequential clusterings take bit-identical decisions)."""
    a = np.asarray(n_rep, np.float64)
    b = np.asarray(n_point, np.float64)
    dot = a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]
    return dot >= cos_max


def cluster_points(cell, normal, material, angle_deg: float = 10.0) -> Clustering:
    """Cluster shading points per grid cell, online in scan order, vectorized (docs/design.md §4.2).

    A point (taken in scan order) joins the first existing cluster of its cell whose
    representative has the same material and a normal within `angle_deg` of its own
    (``n_rep . n >= cos(angle_deg)``); otherwise it founds a new cluster and is its representative.

    **Arguments:**

    - `cell` (n,) int: grid cell of every point (`Grid.cell_of`).
    - `normal` (n, 3): unit normals (facing the camera).
    - `material` (n,) int: material ids.
    - `angle_deg`: the normal angle threshold (the paper uses 10 degrees).

    **Returns:** a `Clustering`, identical to `cluster_points_sequential`.

    **Algorithm** (rounds, vectorized over cells). Points are stably sorted by cell, so each cell's
    points stay in scan order. Round `k` takes, in every cell that still has unassigned points, the
    first unassigned point `r_k` as a new representative and assigns to it every unassigned point
    of the cell after it that matches it. The number of rounds is the largest number of clusters
    in a cell; each round only touches the still unassigned points.

    *Proof that this is the online result.* Fix a cell with online representatives
    ``r_1 < r_2 < ...`` (scan order = creation order). Induction hypothesis after round ``k-1``:
    the representatives made so far are ``r_1..r_{k-1}``, and a point is assigned iff it is one of
    them or matches one of them that precedes it, in which case it is assigned to the *first* such
    (online, a point compares with the representatives created before it, in creation order, and
    these are exactly the ``r_j < p``). Round `k`: let `q` be the first unassigned point. It
    follows ``r_{k-1}`` (which was the first unassigned point of the previous round), it matches
    none of ``r_1..r_{k-1}``, and every point between ``r_{k-1}`` and `q` is assigned, hence not a
    representative online; so online `q` meets only ``r_1..r_{k-1}`` before it, matches none, and
    founds cluster `k`: ``q = r_k``. A point ``p > r_k`` still unassigned matches none of
    ``r_1..r_{k-1}``; if it matches ``r_k`` (which precedes it), its first match online is
    ``r_k``, where the round assigns it; if not, it stays unassigned, as the hypothesis requires.
    No unassigned point precedes ``r_k``. Hence the hypothesis holds after round `k`, and when no
    point is left every point sits in its online cluster. (Matching is a predicate of the pair
    (representative, point) only, so ties and non-transitivity do not matter.)
    """
    cell = np.asarray(cell, np.int64)
    n = len(cell)
    nrm = np.asarray(normal, np.float64)
    mat = np.asarray(material, np.int64)
    if nrm.shape != (n, 3) or mat.shape != (n,):
        raise ValueError(f"cluster_points: shapes do not agree: cell {cell.shape}, normal {nrm.shape}, "
                         f"material {mat.shape}")
    cos_max = _cos_threshold(angle_deg)
    order = np.argsort(cell, kind="stable")
    c = cell[order]
    ns = nrm[order]
    ms = mat[order]
    label = np.full(n, -1, np.int64)  # sorted position of the point's representative
    u = np.arange(n, dtype=np.int64)  # unassigned sorted positions, increasing
    rounds = 0
    while len(u):
        cu = c[u]
        first = np.ones(len(u), bool)
        first[1:] = cu[1:] != cu[:-1]
        reps = u[first]
        r = reps[np.cumsum(first) - 1]  # the current representative of each unassigned point's cell
        take = (u == r) | ((ms[u] == ms[r]) & normals_match(ns[r], ns[u], cos_max))
        label[u[take]] = r[take]
        u = u[~take]
        rounds += 1
    rep_sorted = label == np.arange(n)
    rep_points = np.sort(order[rep_sorted])
    rep_of_point = np.empty(n, np.int64)
    rep_of_point[order] = order[label]
    cluster = np.searchsorted(rep_points, rep_of_point).astype(np.int32)
    size = np.bincount(cluster, minlength=len(rep_points)).astype(np.int64)
    return Clustering(cluster=cluster, representative=rep_points, cell=cell[rep_points], size=size,
                      rounds=rounds)


def cluster_points_sequential(cell, normal, material, angle_deg: float = 10.0) -> np.ndarray:
    """The paper's online clustering, one point at a time (a reference for tests).

    **Returns:** (n,) int32 cluster ids, numbered in creation order.
    """
    cell = np.asarray(cell, np.int64)
    nrm = np.asarray(normal, np.float64)
    mat = np.asarray(material, np.int64)
    cos_max = _cos_threshold(angle_deg)
    reps: dict[int, list[tuple[int, int]]] = {}  # cell -> [(cluster id, representative point)]
    out = np.empty(len(cell), np.int32)
    count = 0
    for i in range(len(cell)):
        for cid, r in reps.get(int(cell[i]), ()):
            if mat[r] == mat[i] and bool(normals_match(nrm[r], nrm[i], cos_max)):
                out[i] = cid
                break
        else:
            reps.setdefault(int(cell[i]), []).append((count, i))
            out[i] = count
            count += 1
    return out


# --------------------------------------------------------------------------------------------
# Cluster visualisation (the paper's figure 2)
# --------------------------------------------------------------------------------------------


def _cluster_colours(k: int, seed: int) -> np.ndarray:
    """`(k, 3)` uint8 random bright colours."""
    rng = np.random.default_rng(seed)
    return (rng.uniform(0.25, 1.0, (k, 3)) * 255 + 0.5).astype(np.uint8)


def cluster_map(gbuffer, grid: Grid, angle_deg: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """Cluster id and grid cell per pixel of a G-buffer (-1 where nothing was hit).

    The clustering is recomputed from the G-buffer (its first camera sample per pixel), which is
    exactly the clustering of a render with one sample per pixel (the paper's setting).

    **Returns:** ``(cluster, cell)``, both `(H, W)` int64.
    """
    hit = np.asarray(gbuffer.hit)
    h, w = hit.shape
    idx = np.nonzero(hit.ravel())[0]
    pos = np.asarray(gbuffer.position).reshape(-1, 3)[idx]
    nrm = np.asarray(gbuffer.normal).reshape(-1, 3)[idx]
    mat = np.asarray(gbuffer.material).reshape(-1)[idx]
    cell = grid.cell_of(pos)
    cl = cluster_points(cell, nrm, mat, angle_deg)
    cluster_px = np.full(h * w, -1, np.int64)
    cell_px = np.full(h * w, -1, np.int64)
    cluster_px[idx] = cl.cluster
    cell_px[idx] = cell
    return cluster_px.reshape(h, w), cell_px.reshape(h, w)


def cluster_image(gbuffer, grid: Grid, angle_deg: float = 10.0, *, seed: int = 0,
                  background=(255, 255, 255)) -> np.ndarray:
    """A picture of the clusters like the paper's figure 2: a random colour per cluster, the grid
    cells' borders in black.

    **Arguments:**

    - `gbuffer`: a `GBuffer` (``result.gbuffer``).
    - `grid`: the `Grid` of the render (``make_grid(scene.bbox, grid_res)``).
    - `angle_deg`: the normal threshold of the render.
    - `seed`: seed of the colours; `background`: colour where nothing was hit.

    **Returns:** `(H, W, 3)` uint8. A pixel is drawn black when its right or lower neighbour lies
    in another grid cell (both hit), so the cells' outlines appear as in the paper.
    """
    cluster, cell = cluster_map(gbuffer, grid, angle_deg)
    h, w = cluster.shape
    img = np.empty((h, w, 3), np.uint8)
    img[:] = np.asarray(background, np.uint8)
    hit = cluster >= 0
    colours = _cluster_colours(int(cluster.max()) + 1 if hit.any() else 0, seed)
    img[hit] = colours[cluster[hit]]
    border = np.zeros((h, w), bool)
    diff_r = (cell[:, 1:] != cell[:, :-1]) & hit[:, 1:] & hit[:, :-1]
    diff_d = (cell[1:, :] != cell[:-1, :]) & hit[1:, :] & hit[:-1, :]
    border[:, :-1] |= diff_r
    border[:-1, :] |= diff_d
    img[border] = 0
    return img


def write_cluster_png(path, result, scene, *, seed: int = 0):
    """Write `cluster_image` of a spatial (or any) render result as a PNG; returns the path.

    **Arguments:** `path`; `result`: a `RenderResult` (its G-buffer and its `grid_res` /
    `angle_deg` options are used); `scene`: the scene it was rendered from (for its box).
    """
    from pathlib import Path

    from PIL import Image

    grid = make_grid(scene.bbox, int(result.options.get("grid_res", 40)))
    img = cluster_image(result.gbuffer, grid, float(result.options.get("angle_deg", 10.0)), seed=seed)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img).save(path)
    return path


# --------------------------------------------------------------------------------------------
# 3. The initial cuts: formula (4) and the threshold of an unshadowed estimate
# --------------------------------------------------------------------------------------------


def cell_corner_bound(pt, nd):
    """The paper's coarsened bound, formula (4): ``M_upper(x_r) * min_{p in GV} G_upper(p) * I_C``.

    A `bound_fn` of `jaxcuts._cuts.search`: `pt` is the representative (`x_r`, its normal and
    material: `M_upper` is unchanged, since the points of a cluster share the material and have
    similar normals) and ``pt.extra`` holds the 8 corners ``(..., 8, 3)`` of its grid cell, at which
    `G_upper` (the part that depends on the distance and direction to the cluster) is evaluated;
    the smallest is used. Same zero/infinity conventions as `jaxcuts._bounds.error_bound`: a node
    whose box contains all 8 corners (point lights) gets an infinite bound and is refined.

    **Returns:** the luminance bound, shaped like the node arrays.
    """
    import jax.numpy as jnp

    from ._bounds import SAFETY, G_upper, M_upper
    from ._radiometry import luminance

    m = M_upper(pt.x, pt.n, pt.wo, pt.albedo, pt.specular, pt.exponent, nd.kind, nd.bbox_min,
                nd.bbox_max)
    g = G_upper(pt.extra, nd.kind[..., None], nd.bbox_min[..., None, :], nd.bbox_max[..., None, :],
                nd.cone_axis[..., None, :], nd.cone_cos[..., None])
    g = jnp.min(g, axis=-1)
    mi = luminance(m * nd.intensity)
    finite = jnp.isfinite(g)
    return jnp.where(mi > 0, jnp.where(finite, mi * jnp.where(finite, g, 0.0) * SAFETY, jnp.inf), 0.0)


@dataclasses.dataclass
class InitialCuts:
    """One cut per cluster, as rows of node ids packed to the left and padded with -1.

    - `cut` (k, w) int32; `size` (k,) int32 nodes per cut; `steps` (k,) int32 node evaluations of
      the representative's coarsened search (plus, with progressive coarsening, the parents
      evaluated to decide merges).
    """

    cut: np.ndarray
    size: np.ndarray
    steps: np.ndarray


def _pack_rows(nodes: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Rows of `nodes` keeping the `keep` entries, packed to the left, padded with -1, trimmed to
    the widest row."""
    keep = keep & (nodes >= 0)
    width = max(int(keep.sum(1).max()) if len(nodes) else 0, 1)
    out = np.full((len(nodes), width), -1, np.int32)
    r, _ = np.nonzero(keep)
    pos = np.cumsum(keep, axis=1) - 1
    out[r, pos[keep]] = nodes[keep]
    return out


def initial_cuts(tree, lights, points, materials, grid: Grid, clustering: Clustering, *,
                 error_ratio: float = 0.02, max_cut: int = 1000, split_fraction: float | None = None,
                 threshold_scale: float = 1.0, searched: np.ndarray | None = None,
                 progress: bool = False):
    """The initial cut of every cluster, searched at its representative (docs/design.md §4.3).

    The shared vectorized search (`jaxcuts._cuts.search`) from the roots, with the paper's two
    coarsening measures:

    - *threshold as if everything were visible* (measure 1 in its limit: the paper raises the
      threshold whenever a later point sees a node the representative does not; we count every node
      as visible from the start): ``use_visibility=False``, so the estimate -- and the threshold
      ``error_ratio * Y(estimate)`` -- is unshadowed, and no shadow ray is traced;
    - *formula (4)*: the bound `cell_corner_bound`, `G_upper` minimised over the cell's 8 corners;
    - (ours) the threshold multiplied by `threshold_scale` (``error_ratio * threshold_scale``): the
      two measures above do not cover points of the cluster *brighter* than the representative,
      whose own threshold is higher (see `spatial_search` for the measurements).

    **Arguments:** the `tree` and its `lights`; `points`: all shading points (`ShadingPoints`);
    `materials`: the scene's `MaterialTable`; `grid`, `clustering`; the criterion;
    `threshold_scale` (>= 1 makes the cut coarser); `searched` (k,) bool: the clusters whose
    representative is searched (default: all); the others get the tree's roots as their cut, at
    no cost (the fallback of small clusters, see `spatial_search`'s `min_cluster`).

    **Returns:** ``(InitialCuts, stats)`` (`stats` of the search).
    """
    from ._cuts import SPLIT_FRACTION, search

    k = clustering.num_clusters
    sel = np.arange(k) if searched is None else np.flatnonzero(searched)
    roots = np.asarray(tree.roots, np.int32)
    size = np.full(k, len(roots), np.int32)
    steps = np.zeros(k, np.int32)
    stats: dict = {}
    rows = np.zeros((0, 1), np.int32)
    if len(sel):
        reps = points.subset(clustering.representative[sel])
        corners = grid.corners(clustering.cell[sel]).astype(np.float32)
        res = search(tree, lights, reps, materials, _no_visibility,
                     error_ratio=error_ratio * float(threshold_scale),
                     max_cut=max_cut, bound_fn=cell_corner_bound, use_visibility=False,
                     point_extra=corners, return_cut="nodes",
                     split_fraction=SPLIT_FRACTION if split_fraction is None else split_fraction,
                     progress=progress)
        rows = _pack_rows(res.cut, res.cut >= 0)
        size[sel] = res.cut_size
        steps[sel] = res.search_steps
        stats = res.stats
    if len(sel) == k:
        return InitialCuts(cut=rows, size=size, steps=steps), stats
    cut = np.full((k, max(rows.shape[1], len(roots))), -1, np.int32)
    cut[:, :len(roots)] = roots
    cut[sel] = -1
    cut[sel, :rows.shape[1]] = rows
    return InitialCuts(cut=cut, size=size, steps=steps), stats


def _no_visibility(x, n, li):  # pragma: no cover - never called: use_visibility=False
    raise AssertionError("the initial cuts trace no shadow rays")


# --------------------------------------------------------------------------------------------
# 4. Per-point searches from the cluster's cut, over-split nodes, progressive coarsening
# --------------------------------------------------------------------------------------------


def node_bounds_at(tree, lights, points, materials, nodes: np.ndarray, *, tile: int | None = None):
    """Ordinary error bounds (luminance) of the nodes ``nodes[i, :]`` at shading point `i`.

    `nodes` is `(n, K)` int, -1 for none (bound 0). Only the filled (point, node) pairs are
    evaluated, as flat lists of one fixed length `tile` (default: the search's large pair chunk),
    by the search's initial-frontier kernel (`jaxcuts._cuts._evaluate_frontier`) with the
    search's own static arguments, so that it reuses the search's compiled kernel (its shadow rays
    are not read). Used for the over-split test and for the samples' needed cuts.
    """
    import jax.numpy as jnp

    from ._cuts import PAIR_CALL, _evaluate_frontier, _pack_points, _pad_rows, tree_arrays
    from ._lights import ORIENTED

    tile = 2 * PAIR_CALL if tile is None else int(tile)
    nodes = np.asarray(nodes, np.int32)
    n, k = nodes.shape
    out = np.zeros((n, k), np.float32)
    r, c = np.nonzero(nodes >= 0)
    if len(r) == 0:
        return out
    tarr = tree_arrays(tree, lights)
    mat = np.maximum(np.asarray(points.material), 0)
    packed = _pack_points(np.asarray(points.position, np.float32), np.asarray(points.normal, np.float32),
                          np.asarray(points.wo, np.float32), np.asarray(materials.albedo, np.float32)[mat],
                          np.asarray(materials.specular, np.float32)[mat],
                          np.asarray(materials.exponent, np.float32)[mat])
    oriented = bool(np.any(np.asarray(tree.kind) == ORIENTED))
    node = nodes[r, c]
    bound = np.empty(len(r), np.float32)
    for s in range(0, len(r), tile):
        e = min(len(r), s + tile)
        b, _, _ = _evaluate_frontier(tarr, _pad_rows(node[s:e], tile, -1),
                                     _pad_rows(packed[r[s:e]], tile).T, None, jnp.float32(0),
                                     bound_fn=None, glossy=True, oriented=oriented, rays=True)
        bound[s:e] = np.asarray(b)[:e - s]
    out[r, c] = bound
    return out


def count_over_split(tree, lights, points, materials, cut: np.ndarray, radiance: np.ndarray,
                     error_ratio: float, among: np.ndarray | None = None) -> np.ndarray:
    """Over-split nodes per point: nodes of its final cut whose parent would already have met the
    point's criterion, ``E_parent(x) <= error_ratio * Y(final estimate)`` (the paper's case 3,
    §3.2; the parent's ordinary bound evaluated at the point at the end).

    **Arguments:** `cut` `(n, w)` final cut node ids padded with -1; `radiance` `(n, 3)` the final
    estimates; `among` `(n, k)` (optional): count only the cut nodes that are also in the point's
    row of `among` -- its initial cut, the paper's definition (case 3 is a case of an *initial-cut*
    node). Without it every cut node counts, including those the point's own splits made (the
    vectorized search, which splits several nodes per pass, leaves about 3 such nodes per pixel on
    the temple at ``split_fraction`` 0.5, and the max-heap order 0.2). **Returns:** `(n,)` int32.
    Both counts at once, for one evaluation of the parents: `over_split_counts`.
    """
    paper, every = over_split_counts(tree, lights, points, materials, cut, radiance, error_ratio,
                                     start=among, every=among is None)
    return every if among is None else paper


def over_split_counts(tree, lights, points, materials, cut: np.ndarray, radiance: np.ndarray,
                      error_ratio: float, start: np.ndarray | None = None, every: bool = True):
    """The over-split counts of `count_over_split`, from one evaluation of each distinct parent.

    Returns ``(paper, every)``, `(n,)` int32 each: the cut nodes also in the point's row of `start`
    whose parent meets the criterion (None without `start`), and all cut nodes whose parent does
    (None with ``every=False``: then only the parents of nodes in `start` are evaluated). A parent
    of two cut nodes -- the finest nodes of a cut come in sibling pairs -- is evaluated once, and
    the membership in `start` is a stamp per node (`_cut_parents`), not a sort: the two counts
    were 74 % of a default spatial render of the temple (70.7 of 95.1 s at 640x480, one core)
    before, most of it in a sort and a search over the (points, max cut) keys.
    """
    from ._radiometry import LUMA

    cut = np.ascontiguousarray(cut, np.int32)
    has_start = start is not None
    st = np.ascontiguousarray(start if has_start else np.full((len(cut), 1), -1), np.int32)
    parent = np.ascontiguousarray(tree.parent, np.int32)
    nn = int(tree.num_nodes)
    prow = _cut_parents(cut, st, parent, nn, has_start and not every)
    threshold = (error_ratio * (np.asarray(radiance, np.float64) @ np.asarray(LUMA))).astype(np.float32)
    bound = node_bounds_at(tree, lights, points, materials, prow)
    ok = (prow >= 0) & (bound <= threshold[:, None])
    paper, alln = _count_over(cut, st, parent, prow, ok, nn, has_start)
    return (paper if has_start else None), (alln if every else None)


@njit
def _cut_parents(cut, start, parent, num_nodes, only_start):
    """Per row ``i`` the distinct parents of the nodes of ``cut[i]`` (with `only_start`: of those
    also in ``start[i]``), packed to the left, -1 padded to the widest row."""
    n, k = cut.shape
    mark = np.zeros(num_nodes, np.int32)  # row + 1 where the node is in the row's start
    seen = np.zeros(num_nodes, np.int32)  # row + 1 where the parent is listed
    out = np.full((n, max(k, 1)), -1, np.int32)
    width = 1
    for i in range(n):
        s = i + 1
        if only_start:
            for j in range(start.shape[1]):
                c = start[i, j]
                if c >= 0:
                    mark[c] = s
        m = 0
        for j in range(k):
            c = cut[i, j]
            if c < 0 or (only_start and mark[c] != s):
                continue
            p = parent[c]
            if p < 0 or seen[p] == s:
                continue
            seen[p] = s
            out[i, m] = p
            m += 1
        width = max(width, m)
    return out[:, :width].copy()


@njit
def _count_over(cut, start, parent, prow, ok, num_nodes, has_start):
    """Per row: cut nodes whose parent is ok (``ok[i, j]`` for the parent ``prow[i, j]``), all of
    them and those also in the row of `start`."""
    n, k = cut.shape
    mark = np.zeros(num_nodes, np.int32)
    seen = np.zeros(num_nodes, np.int32)
    good = np.zeros(num_nodes, np.bool_)
    paper = np.zeros(n, np.int32)
    alln = np.zeros(n, np.int32)
    for i in range(n):
        s = i + 1
        for j in range(prow.shape[1]):
            p = prow[i, j]
            if p >= 0:
                seen[p] = s
                good[p] = ok[i, j]
        if has_start:
            for j in range(start.shape[1]):
                c = start[i, j]
                if c >= 0:
                    mark[c] = s
        for j in range(k):
            c = cut[i, j]
            if c < 0:
                continue
            p = parent[c]
            if p < 0 or seen[p] != s or not good[p]:
                continue
            alln[i] += 1
            if has_start and mark[c] == s:
                paper[i] += 1
    return paper, alln


def _replace_rows(cut: np.ndarray, which: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """A copy of the padded cuts `cut` whose rows `which` are replaced by `rows` (widened as needed)."""
    out = np.full((len(cut), max(cut.shape[1], rows.shape[1])), -1, np.int32)
    out[:, :cut.shape[1]] = cut
    out[which] = -1
    out[which, :rows.shape[1]] = rows
    return out


@dataclasses.dataclass
class SpatialResult:
    """Everything `spatial_search` computed (numpy), per point and per cluster.

    - per point: `radiance` (n, 3), `cut_size`, `search_steps` (the point's own node evaluations:
      its initial cut evaluated at it plus two per split), `shadow_rays`, `error_bound`,
      `over_split` (or None when not counted), `cluster`, `wave`;
    - `grid`, `clustering`, `initial` (the representatives' cuts, before progressive coarsening),
      `cuts_used` (list, one `InitialCuts` per wave: the cuts the wave started from);
    - `cut` (n, w): the final cuts, padded with -1 (``return_cut=True``), else None;
    - `start_size` (n,): the size of the cut each point started from (its cluster's cut of its
      wave, or with ``local`` its own local meet);
    - `prune_steps` (n,): the parents a sample evaluated for its needed cut (``prune=True``;
      included in `search_steps`, 0 elsewhere);
    - `stats`: scalars (see `spatial_search`).
    """

    radiance: np.ndarray
    cut_size: np.ndarray
    search_steps: np.ndarray
    shadow_rays: np.ndarray
    error_bound: np.ndarray
    over_split: np.ndarray | None
    cluster: np.ndarray
    wave: np.ndarray
    grid: Grid
    clustering: Clustering
    initial: InitialCuts
    cuts_used: list
    stats: dict
    cut: np.ndarray | None = None
    over_split_all: np.ndarray | None = None
    start_size: np.ndarray | None = None
    prune_steps: np.ndarray | None = None


_TIME_KEYS = ("time_search_s", "time_visibility_s", "time_shading_s", "compile_s", "time_overhead_s")


def _add_stats(acc: dict, st: dict, prefix: str = ""):
    for k in _TIME_KEYS + ("passes",):
        if k in st:
            acc[prefix + k] = acc.get(prefix + k, 0) + st[k]


MAIN_GROUP_SHARE = 0.1


def _width_groups(size: np.ndarray) -> list[tuple[int, np.ndarray]]:
    """The search calls of one wave: ``(width, positions)`` per call, from the start cuts' sizes.

    A call pads its start rows to one width (a power of two, at least 8), and every call is its
    own series of passes, whose fixed cost (kernel dispatch, selection, an Embree batch) is paid
    per pass whatever the points in it. So the groups by width are merged where padding costs
    little: every group narrower than the widest that holds `MAIN_GROUP_SHARE` of the points
    joins it (a narrow start, the roots of the small clusters' points, grows to that width
    anyway), and wider groups join
    the next while their points fit in one pool of the wider capacity (no queue). Measured on
    the study at 160x120, one core: the roots' 6,351 points in their own call took 213 passes
    and 1.16 s, the 2,589 samples 172 passes and 0.37 s; in one call, 230 passes and 1.36 s,
    and the whole render 5 % less (medians of 7, interleaved).
    """
    from ._cuts import POOL_SLOTS, _capacities

    width = np.maximum(8, 1 << np.ceil(np.log2(np.maximum(size, 1))).astype(np.int64))
    widths, counts = np.unique(width, return_counts=True)
    if len(widths) == 0:
        return []
    main = int(widths[counts >= MAIN_GROUP_SHARE * counts.sum()].max())
    width = np.maximum(width, main)
    groups: list[tuple[int, np.ndarray]] = []
    for wdt in np.unique(width):
        sel = np.nonzero(width == wdt)[0]
        if groups and int(wdt) > main:
            w0, sel0 = groups[-1]
            rows = POOL_SLOTS // _capacities(int(wdt), 1 << 30)[0]
            if w0 > main and len(sel0) + len(sel) <= rows:
                groups[-1] = (int(wdt), np.concatenate([sel0, sel]))
                continue
        groups.append((int(wdt), sel))
    return groups


def _search_from_cuts(tree, lights, points, materials, visibility_fn, idx, cuts: InitialCuts,
                      cluster, *, error_ratio, max_cut, split_fraction, over_split: bool | str,
                      return_cut: bool | str, progress: bool, acc: dict):
    """Per-point searches of the points `idx`, each from its cluster's cut (docs/design.md §4.4).
    `over_split`: count both over-splits (True), only the paper's (``"paper"``) or none.

    Points are grouped by the width of their frontier (powers of two, `_width_groups`) so that
    the frontiers of a call are not padded to the widest cut of the image. The groups (a large one split in parts)
    are independent `search` calls of one thread each, run concurrently on
    `jaxcuts._embree.num_threads` threads, the largest first: a group too small for the search's
    own split would otherwise leave a core idle. A point's cut depends on no other point, so the
    result does not depend on the threads. Returns per-point arrays for `idx`.
    """
    from ._cuts import PARALLEL_MIN_POINTS, search, tree_arrays
    from ._embree import num_threads

    m = len(idx)
    out = dict(radiance=np.zeros((m, 3), np.float32), cut_size=np.zeros(m, np.int32),
               search_steps=np.zeros(m, np.int32), shadow_rays=np.zeros(m, np.int32),
               error_bound=np.zeros(m, np.float32), over_split=np.zeros(m, np.int32),
               over_split_all=np.zeros(m, np.int32))
    cut_parts = []
    if m == 0:
        return out, cut_parts
    cid = cluster[idx]
    size = cuts.size[cid]
    threads = num_threads()
    tasks = []
    for wdt, group_sel in _width_groups(size):
        # bounded memory: the final cuts and the over-split count hold (points, max cut) arrays
        # (int64 temporaries), so a call takes at most 2^23 frontier slots' worth of points
        step = max(4096, (1 << 23) // int(wdt))
        if threads > 1:  # parts for every thread where the group is large enough
            parts = max(1, min(threads, len(group_sel) // PARALLEL_MIN_POINTS))
            step = min(step, -(-len(group_sel) // parts))
        tasks += [(int(wdt), group_sel[a:a + step]) for a in range(0, len(group_sel), step)]

    def one(task):
        wdt, sel = task
        # only the group's `wdt` columns are gathered (a row holds at most `wdt` nodes,
        # packed to the left): a gather of the full width (up to `max_cut`) was 5.7 % of a
        # warm temple render at 640x480
        rows = cuts.cut[:, :wdt][cid[sel]]
        if rows.shape[1] < wdt:
            rows = np.pad(rows, ((0, 0), (0, wdt - rows.shape[1])), constant_values=-1)
        pts = points.subset(idx[sel])
        res = search(tree, lights, pts, materials, visibility_fn, error_ratio=error_ratio,
                     max_cut=max_cut, initial_frontier=rows, split_fraction=split_fraction,
                     return_cut=return_cut or ("nodes" if over_split else False),
                     progress=progress, threads=1)
        for k in ("radiance", "cut_size", "search_steps", "shadow_rays", "error_bound"):
            out[k][sel] = getattr(res, k)
        t_over = 0.0
        if over_split:
            t0 = time.perf_counter()
            # the paper's count alone (for `over_split_target`): the points `idx[::COUNT_STRIDE]`
            pick = slice(None) if over_split is True else np.nonzero(sel % COUNT_STRIDE == 0)[0]
            paper, every = over_split_counts(tree, lights,
                                             pts if over_split is True else pts.subset(pick),
                                             materials, res.cut[pick], res.radiance[pick],
                                             error_ratio, start=rows[pick],
                                             every=over_split is True)
            out["over_split"][sel[pick]] = paper
            if every is not None:
                out["over_split_all"][sel] = every
            t_over = time.perf_counter() - t0
        part = (idx[sel], res.cut, res.cut_bound) if return_cut else None
        return res.stats, t_over, part

    tasks.sort(key=lambda t: -len(t[1]) * t[0])  # the largest first
    t0 = time.perf_counter()
    if threads > 1 and len(tasks) > 1:
        from concurrent.futures import ThreadPoolExecutor

        tree_arrays(tree, lights)  # the cached device arrays, before the threads race for them
        with ThreadPoolExecutor(min(threads, len(tasks))) as pool:
            done = list(pool.map(one, tasks))
    else:
        done = [one(t) for t in tasks]
    wall = time.perf_counter() - t0
    # stage times as shares of the wall time, in proportion to the tasks' seconds (as `search`)
    busy = sum(st["time_cuts_total_s"] + t_over for st, t_over, _ in done)
    share = wall / busy if busy > 0 and len(done) > 1 and threads > 1 else 1.0
    for st, t_over, part in done:
        _add_stats(acc, {k: v * share if k in _TIME_KEYS else v for k, v in st.items()})
        if over_split:
            acc["time_over_split_s"] = acc.get("time_over_split_s", 0.0) + t_over * share
        if part is not None:
            cut_parts.append(part)
    return out, cut_parts


def _coarsen_after_wave(tree, lights, points, materials, cuts: InitialCuts, cluster, idx,
                        radiance, error_ratio):
    """Progressive coarsening after a wave (points `idx` with final estimates `radiance`).

    For each cluster with points in the wave, the parents both of whose children lie in its cut
    are evaluated at every point of the wave (ordinary bounds); a pair is merged into its parent
    when the parent met the criterion ``E_parent(x) <= error_ratio * Y(estimate(x))`` at all of
    them. Returns the new `InitialCuts` (steps: the parent evaluations, added to the cluster) and
    the number of merges.
    """
    from ._radiometry import LUMA

    cid = cluster[idx]
    order = np.argsort(cid, kind="stable")
    idx, cid, radiance = idx[order], cid[order], radiance[order]
    uc, start = np.unique(cid, return_index=True)
    # every sibling pair of the clusters' cuts (no bound filter), merged in place in a copy
    parent, nn = np.asarray(tree.parent, np.int64), int(tree.num_nodes)
    new_rows = np.array(cuts.cut[uc], np.int32)
    everyone = np.arange(len(uc))
    no_bound = np.zeros(new_rows.shape, np.float32)
    cand = _pair_candidates(parent, new_rows, no_bound, np.ones((1, 1), np.bool_), True,
                            np.full(len(uc), np.inf, np.float32), everyone, nn)  # (u, c)
    if not np.any(cand >= 0):
        return cuts, 0
    pos = np.searchsorted(uc, cid)
    rows = cand[pos]
    bound = node_bounds_at(tree, lights, points.subset(idx), materials, rows)
    thr = (error_ratio * (np.asarray(radiance, np.float64) @ np.asarray(LUMA))).astype(np.float32)
    ok = (rows >= 0) & (bound <= thr[:, None])
    all_ok = np.logical_and.reduceat(ok, start, axis=0)
    merge = np.where(all_ok, cand, -1).astype(np.int32)
    evaluated = np.add.reduceat((rows >= 0).sum(1), start)
    has = np.any(merge >= 0, axis=1)
    _merge_pairs(parent, new_rows, no_bound, everyone[has], merge[has],
                 np.zeros(merge[has].shape, np.float32), nn)
    new_rows = new_rows[:, :_packed_width(new_rows)]
    cut = _replace_rows(cuts.cut, uc, new_rows)
    size = cuts.size.copy()
    size[uc] = (new_rows >= 0).sum(1)
    steps = cuts.steps.copy()
    steps[uc] += evaluated.astype(np.int32)
    return InitialCuts(_pack_rows(cut, cut >= 0), size, steps), int((merge >= 0).sum())


def meet_of_cuts(tree, cuts: np.ndarray, group: np.ndarray, groups: int, *,
                 quorum: float = 1.0) -> np.ndarray:
    """The finest cut coarser than (or equal to) every cut of a group: their *meet* (or, with
    ``quorum < 1``, the cut that splits every node split by at least that share of the group).

    A node is *split* by a point when it is a strict ancestor of a node of the point's cut; it is
    split by the group when every point of the group splits it. That set is closed under
    ancestors, so its boundary -- the roots it does not contain and the children of its nodes that
    it does not contain -- is a valid cut: the meet. Every node of the meet is in the cut of some
    point of the group or above it, so no point of the group had to split less than the meet
    holds, and each of them refines it exactly where it did refine (docs/design.md §4.5, the
    progressive update of the initial cut: ``coarsen="refine"``).

    With a `quorum` ``q`` in ``(0, 1]`` a node is split when at least ``ceil(q * m)`` of the
    group's `m` points split it (``q = 1``: all of them, the meet). The share of points splitting a
    node only falls down the tree, so the set is again closed under ancestors and its boundary a
    valid cut. For a later point a node split in advance costs its two children (2 evaluations)
    where splitting it itself costs 3 (the node, then its children), and a node split in advance
    that the point did not need costs 2 where 1 would have done, and leaves two over-split nodes;
    so ``q = 1/2`` minimises the steps and ``q -> 1`` the over-split.

    *Algorithm* (top-down, one group at a time in `_meet_rows`, numba): start from the roots,
    where every point of the group splits unless the root is in its cut. The points that split a
    node's parent either hold the node in their cut or split it too (their cut covers the parent's
    lights below it), so ``split(node) = split(parent) - in(node)``, ``in``: the points whose cut
    holds the node (counts marked in a per-node array by the group's cuts, cleared afterwards). A
    node with ``split >= ceil(q m)`` is replaced by its children; the others are the result. (The
    previous numpy version sorted every (group, node) key of all the groups' cuts: 4-5 s of a
    15 s temple spatial render at 320x240; this loop takes a tenth of that.)

    **Arguments:** `cuts` `(m, w)` node ids padded with -1 (valid cuts, one per point, no node twice
    in a row); `group` `(m,)` int in ``[0, groups)``; `quorum`. **Returns:** `(groups, w')` int32
    rows packed to the left (-1 padded); a group without points gets the roots.
    """
    if not 0.0 < float(quorum) <= 1.0:
        raise ValueError(f"quorum: must be in (0, 1], got {quorum!r}")
    return _meets(tree, np.asarray(cuts), _group_rows(group, groups), quorum)


def _group_rows(group, groups: int) -> np.ndarray:
    """The indices of the items of each group, in their order: ``(groups, largest group)`` int64
    rows, -1 padded (at least one column)."""
    group = np.asarray(group, np.int64)
    order = np.argsort(group, kind="stable")
    counts = np.bincount(group, minlength=groups)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    rows = np.full((groups, max(int(counts.max()) if groups else 0, 1)), -1, np.int64)
    rows[group[order], np.arange(len(order)) - start[group[order]]] = order
    return rows


def _walk_arrays(tree):
    """The tree as the numba walks (`_meet_rows`, `_loo_over_split`) take it: ``(left, right,
    roots, num_nodes)``."""
    return (np.asarray(tree.left, np.int32), np.asarray(tree.right, np.int32),
            np.asarray(tree.roots, np.int32), int(tree.num_nodes))


def _meets(tree, cuts: np.ndarray, members: np.ndarray, quorum: float,
           packed: bool = False) -> np.ndarray:
    """`meet_of_cuts` of the groups given as rows of `members` ``(groups, k)`` (row indices of
    `cuts`, -1: none), by `_meet_rows`; rows sorted by node id, packed, -1 padded. `packed`: the
    rows of `cuts` hold their nodes first, then only -1 (each row is read up to its first -1, not
    over the width of the widest cut: a third of the conference room's later-wave set-up)."""
    cuts = np.ascontiguousarray(cuts, np.int32)
    members = np.ascontiguousarray(members, np.int64)
    out, size, bad = _meet_rows(*_walk_arrays(tree), cuts, members, float(quorum), bool(packed))
    if bad:
        raise ValueError("meet_of_cuts: a leaf is in no cut of its group (invalid cuts)")
    return out[:, :max(int(size.max()) if len(size) else 0, 1)]


@njit
def _mark_group(mark, cuts, members, g, on, packed):
    """Count (``on``) or clear the nodes of the cuts of group `g` -- the rows ``members[g]`` of
    `cuts`, -1: none -- in `mark` (``mark[node]``: how many of them hold it); with `packed` each
    row is read up to its first -1. **Returns:** the number of cuts in the group."""
    m = 0
    for j in range(members.shape[1]):
        row = members[g, j]
        if row < 0:
            continue
        m += 1
        for c in range(cuts.shape[1]):
            nd = cuts[row, c]
            if nd >= 0:
                if on:
                    mark[nd] += 1
                else:
                    mark[nd] = 0
            elif packed:
                break
    return m


@njit
def _push_roots(stack_node, stack_split, roots, m):
    """Start a top-down walk of a group of `m` cuts: the roots on the stack (the first root on
    top), each split by all `m`. **Returns:** the stack's size."""
    top = 0
    for i in range(len(roots) - 1, -1, -1):
        stack_node[top] = roots[i]
        stack_split[top] = m
        top += 1
    return top


@njit
def _meet_rows(left, right, roots, num_nodes, cuts, members, quorum, packed):
    """The loop of `meet_of_cuts` (its *Algorithm*), one group at a time: the group's cuts mark
    their nodes (``in``: how many of them hold each node), then a depth-first walk from the roots
    carries ``split = split(parent) - in(node)`` and stops at the nodes split by fewer than
    ``ceil(quorum * m)`` of the group's `m` points; the marks are cleared again. Work per group:
    its cuts' nodes plus the meet and its ancestors (no sort of the whole set of keys). The meet
    of a group has at most as many nodes as its smallest cut, so rows of `cuts`'s width hold it.
    **Returns:** ``(out (groups, w) int32 sorted rows, size (groups,), bad)``; `bad`: a leaf was
    split (the cuts are not valid)."""
    groups = members.shape[0]
    w = cuts.shape[1]
    mark = np.zeros(num_nodes, np.int32)
    out = np.full((groups, max(w, len(roots))), -1, np.int32)
    size = np.zeros(groups, np.int64)
    stack_node = np.empty(num_nodes + len(roots), np.int32)
    stack_split = np.empty(num_nodes + len(roots), np.int64)
    bad = False
    for g in range(groups):
        m = _mark_group(mark, cuts, members, g, True, packed)
        need = max(1, int(math.ceil(quorum * m - 1e-9)))
        top = _push_roots(stack_node, stack_split, roots, m)
        n_out = 0
        while top > 0:
            top -= 1
            nd = stack_node[top]
            sp = stack_split[top] - mark[nd]
            if sp < need:
                if n_out == out.shape[1]:  # more nodes than a cut: the cuts are not valid
                    bad = True
                    break
                out[g, n_out] = nd
                n_out += 1
            elif left[nd] < 0:
                bad = True
            else:
                stack_node[top] = right[nd]
                stack_split[top] = sp
                stack_node[top + 1] = left[nd]
                stack_split[top + 1] = sp
                top += 2
        _sort_prefix(out[g], n_out)
        size[g] = n_out
        _mark_group(mark, cuts, members, g, False, packed)
    return out, size, bad


def _needed_cuts(tree, lights, points, materials, cut: np.ndarray, cut_bound: np.ndarray,
                 radiance: np.ndarray, error_ratio: float, start: np.ndarray | None = None,
                 levels: int = 8, copy: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The cuts the points needed: in each final cut `cut` ``(n, w)`` (packed to the left, -1
    padded; `cut_bound` its nodes' bounds), every pair of sibling nodes
    whose parent already meets the point's criterion, ``E_parent(x) <= error_ratio * Y(final
    estimate)``, is merged into the parent, level by level (a merged parent and its sibling make
    a new pair) up to `levels` times (``prune=True`` of `spatial_search`).

    A sample's final cut keeps the nodes of the cut it started from that it did not need (the
    over-split nodes, which it cannot merge back); a meet made of such cuts passes them on to every
    later point. A parent is evaluated at the point (ordinary bound) only where its children's
    bounds (`cut_bound`, the search's, at the point; then the evaluated parents') sum to at most
    the threshold: the bound of a box is at least the bounds of the boxes inside it summed (the
    intensities add; `G_upper` and `M_upper` grow with the box), so the other pairs cannot merge
    (on the conference room at 320x240, 67 of 1.04M sibling pairs of Lightcuts' cuts had a parent
    bound below that sum, at worst 0.80 of it; the filter left 48.4 of their 94.9 pairs a point
    and lost no merge). Few candidates merge: for the samples of the conference room at 320x240,
    40k of the 1.45M parents of the first level. A pair rejected at one level is not tried again.

    **Counting.** A parent strictly above the point's start cut `start` (``(n, ws)``) is a new
    node evaluation. A parent in or below it was evaluated by the point's own search when it
    split it (the vectorized search splits a few such nodes that the final estimate no longer
    needs); its bound is recomputed here instead of kept from the search, and not counted again.
    Without `start` every parent counts. **Returns:** ``(rows, evaluations)``: the merged cuts
    (packed, -1 padded) and the number of new node evaluations per point `(n,)` int32.
    """
    from ._radiometry import LUMA

    thr = (error_ratio * (np.asarray(radiance, np.float64) @ np.asarray(LUMA))).astype(np.float32)
    parent = np.asarray(tree.parent, np.int64)
    nn = int(tree.num_nodes)
    # merged in place, row by row (``copy=False``: in `cut` and `cut_bound` themselves, when they
    # are contiguous int32 and float32; a fresh copy of a large array costs more than the merge)
    as_rows = np.array if copy else np.ascontiguousarray
    rows = as_rows(cut, np.int32)
    bound = as_rows(cut_bound, np.float32)
    evals = np.zeros(len(rows), np.int32)
    start = None if start is None else np.ascontiguousarray(start, np.int32)
    active = np.arange(len(rows))  # rows that merged at the last level (all at the first)
    fresh = np.ones((1, 1), np.bool_)  # per active row: the parents merged at the last level
    for level in range(levels):
        cand = _pair_candidates(parent, rows, bound, fresh, level == 0, thr, active, nn)
        has = np.any(cand >= 0, axis=1)
        active, cand = active[has], cand[has]
        if len(active) == 0:
            break
        new = cand >= 0
        if start is not None:  # parents the point's own search evaluated are not counted again
            new &= ~_searched(parent, cand, start, active, nn)
        evals[active] += new.sum(1).astype(np.int32)
        pb = node_bounds_at(tree, lights, points.subset(active), materials, cand)
        merge = np.where((cand >= 0) & (pb <= thr[active, None]), cand, -1).astype(np.int32)
        has = np.any(merge >= 0, axis=1)
        active, merge, pb = active[has], merge[has], pb[has]
        if len(active) == 0:
            break
        fresh = _merge_pairs(parent, rows, bound, active, merge, pb, nn)
    return rows[:, :_packed_width(rows)], evals


@njit
def _packed_width(rows):
    """The most nodes in a row of `rows` (packed to the left, -1 after the last), at least 1."""
    most = 1
    for i in range(rows.shape[0]):
        k = 0
        while k < rows.shape[1] and rows[i, k] >= 0:
            k += 1
        most = max(most, k)
    return most


@njit
def _searched(parent, nodes, start, active, num_nodes):
    """``(m, k)`` bool: which `nodes` of each row ``t`` lie in or below row ``active[t]`` of
    `start` (the cut the point's search started from: it evaluated them)."""
    m, k = nodes.shape
    mark = np.zeros(num_nodes, np.bool_)
    out = np.zeros((m, k), np.bool_)
    for t in range(m):
        i = active[t]
        for j in range(start.shape[1]):
            if start[i, j] >= 0:
                mark[start[i, j]] = True
        for j in range(k):
            c = nodes[t, j]
            while c >= 0 and not mark[c]:
                c = parent[c]
            out[t, j] = c >= 0
        for j in range(start.shape[1]):
            if start[i, j] >= 0:
                mark[start[i, j]] = False
    return out


@njit
def _pair_candidates(parent, cut, bound, fresh, all_fresh, thr, active, num_nodes):
    """Per row ``active[t]`` of `cut`, the parents both of whose children are in it, one of them
    fresh (``fresh[t, slot]``, or every node with `all_fresh`: a pair not tried before), with
    bounds summing to at most the row's `thr` (in slot order of the second child).
    **Returns:** ``(len(active), c)`` int32, -1 padded, trimmed to the widest row."""
    w = cut.shape[1]
    first = np.full(num_nodes, -1, np.int64)  # slot of a parent's first child seen in the row
    out = np.full((len(active), max(w // 2, 1)), -1, np.int32)
    most = 0
    for t in range(len(active)):
        i = active[t]
        k = 0
        for j in range(w):
            c = cut[i, j]
            if c < 0:
                break
            p = parent[c]
            if p < 0:
                continue
            f = first[p]
            if f < 0:
                first[p] = j
            elif ((all_fresh or fresh[t, f] or fresh[t, j])
                  and bound[i, f] + bound[i, j] <= thr[i]):
                out[t, k] = p
                k += 1
        most = max(most, k)
        for j in range(w):
            c = cut[i, j]
            if c < 0:
                break
            if parent[c] >= 0:
                first[parent[c]] = -1
    return out[:, :max(most, 1)]


@njit
def _merge_pairs(parent, cut, bound, active, merge, merge_bound, num_nodes):
    """In place, in the rows ``active[t]`` of `cut` (packed to the left, -1 after the last node)
    and of its nodes' `bound`: the two children of every parent in ``merge[t]`` are replaced by
    the parent (at the first child's place, with its bound from ``merge_bound[t]``).
    **Returns:** `fresh` ``(len(active), w)``: the merged parents' slots."""
    w = cut.shape[1]
    fresh = np.zeros((len(active), w), np.bool_)
    slot = np.full(num_nodes, -1, np.int64)  # parent to merge: its column in `merge`
    for t in range(len(active)):
        i = active[t]
        for j in range(merge.shape[1]):
            if merge[t, j] >= 0:
                slot[merge[t, j]] = j
        k = 0
        j = 0
        while j < w and cut[i, j] >= 0:
            c = cut[i, j]
            p = parent[c]
            if p >= 0 and slot[p] >= 0:
                b = merge_bound[t, slot[p]]
                cut[i, k] = p
                bound[i, k] = b
                fresh[t, k] = True
                k += 1
                slot[p] = -2  # written: its other child is dropped
            elif p < 0 or slot[p] == -1:
                cut[i, k] = c
                bound[i, k] = bound[i, j]
                k += 1
            j += 1
        for jj in range(k, j):
            cut[i, jj] = -1
            bound[i, jj] = 0.0
        for j in range(merge.shape[1]):
            if merge[t, j] >= 0:
                slot[merge[t, j]] = -1
    return fresh


def _prune_parts(tree, lights, points, materials, parts, radiance, error_ratio, start_cuts,
                 start_of, prune_steps, copy: bool):
    """`_needed_cuts` of the cuts of a wave's search calls, call by call: `parts` is a list of
    ``(point ids, cuts, cut bounds)`` (`_search_from_cuts`), each reduced in place (``copy=False``)
    with the start rows ``start_cuts.cut[start_of[ids]]`` gathered only as wide as they are (a
    copy of the wave's cuts and bounds at the widest cut's width was most of the pruning's time).
    The evaluations go to `prune_steps` (by point id). **Returns:** the parts with the needed cuts
    (and no bounds)."""
    out = []
    for ids, c, bnd in parts:
        row = start_of[ids]
        ws = max(int(start_cuts.size[row].max()), 1) if len(ids) else 1
        need, evals = _needed_cuts(tree, lights, points.subset(ids), materials, c, bnd,
                                   radiance[ids], error_ratio, start=start_cuts.cut[:, :ws][row],
                                   copy=copy)
        prune_steps[ids] = evals
        out.append((ids, need, None))
    return out


def _refine_after_wave(tree, cuts: InitialCuts, cluster, idx, final_cut, quorum: float = 1.0):
    """`coarsen="refine"`: the cut of every cluster with points in the wave (points `idx`, final
    cuts `final_cut`) becomes the meet of those points' final cuts (`meet_of_cuts`); no node is
    evaluated for it. Returns the new `InitialCuts` and the number of clusters changed."""
    cid = cluster[idx]
    uc, grp = np.unique(cid, return_inverse=True)
    if len(uc) == 0:
        return cuts, 0
    rows = meet_of_cuts(tree, final_cut, grp, len(uc), quorum=quorum)
    cut = _replace_rows(cuts.cut, uc, rows)
    size = cuts.size.copy()
    new_size = (rows >= 0).sum(1).astype(np.int32)
    changed = int(np.sum(new_size != size[uc]))
    size[uc] = new_size
    return InitialCuts(_pack_rows(cut, cut >= 0), size, cuts.steps.copy()), changed


def _local_meets(tree, position, cluster, later, samples, sample_cut, k: int, quorum: float = 1.0,
                 budget: float | None = None, cache: dict | None = None):
    """Per later point, the meet of the final cuts of the `k` samples of its cluster nearest to it
    in space (``coarsen="refine"`` with ``local=k``).

    **Arguments:** `position` (n, 3) of all points; `cluster` (n,) their clusters; `later` (m,)
    the points to start; `samples` (s,) the points already searched, `sample_cut` (s, w) their
    final cuts (packed rows). **Returns:** ``(rows, group, k)``: the distinct meets `(g, w')`
    (packed, -1 padded), the row of each later point `(m,)` and the number of samples its meet
    was asked for `(m,)`. Points with the same nearest samples share a row; a cluster with fewer
    samples than asked uses all of them. No node is evaluated. With a `budget` every cluster asks
    for its own number, at most `k` (`_local_sizes`, with its `cache`).
    """
    pos = np.asarray(position, np.float64)
    uc, scl = np.unique(np.asarray(cluster, np.int64)[samples], return_inverse=True)
    table = _group_rows(scl, len(uc))  # sample slots (rows of `sample_cut`) per cluster
    lc = np.asarray(cluster, np.int64)[later]
    row = np.searchsorted(uc, lc)
    if np.any(uc[np.minimum(row, len(uc) - 1)] != lc):
        raise ValueError("_local_meets: a later point's cluster has no sample")
    cand = table[row]  # (m, width) sample slots
    kc = np.full(len(uc), int(k), np.int64)  # k of every cluster with samples
    if budget is not None:
        kc = _local_sizes(tree, pos[samples], scl, table, sample_cut, int(k), float(budget), cache)
    kk = max(min(int(kc.max()) if len(kc) else 1, table.shape[1]), 1)
    near = _nearest_slots(pos[later], pos[samples], cand, kk, kc[row])
    uniq, group = _unique_rows(near)
    rows = _meets(tree, sample_cut, uniq, quorum, packed=True)
    return rows, group, kc[row]


@njit
def _sort_prefix(a, n):
    """Sort ``a[:n]`` in place (Shell's sort, Ciura's gaps): numba's own ``ndarray.sort`` costs
    a quicksort compilation per dtype (about 3 s each on a cold cache) for rows of at most a cut."""
    for gap in (701, 301, 132, 57, 23, 10, 4, 1):
        for i in range(gap, n):
            v = a[i]
            j = i
            while j >= gap and a[j - gap] > v:
                a[j] = a[j - gap]
                j -= gap
            a[j] = v


def _unique_rows(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(a, axis=0, return_inverse=True)`` for a 2-D integer array, the same rows in the
    same (lexicographic) order, by `np.lexsort` on the columns: about 4x faster than the
    void-view sort of `np.unique` on the later points' nearest samples."""
    if len(a) == 0:
        return a[:0], np.zeros(0, np.int64)
    order = np.lexsort(a.T[::-1])
    s = a[order]
    new = np.ones(len(a), bool)
    new[1:] = np.any(s[1:] != s[:-1], axis=1)
    inverse = np.empty(len(a), np.int64)
    inverse[order] = np.cumsum(new) - 1
    return s[new], inverse


@njit
def _nearest_slots(pos, sample_pos, cand, kk, kr):
    """Per row ``i`` of `cand` ``(m, width)`` (sample slots, -1: none), the ``min(kk, kr[i])``
    slots whose samples (`sample_pos` by slot) are nearest to `pos` ``(m, 3)`` -- squared
    distances in float64 summed x, y, z in that order, ties to the earlier slot -- sorted
    ascending, -1 padded to `kk` columns (where a row has fewer candidates too: what a stable
    argsort of the distances, then a sort, gives)."""
    m, width = cand.shape
    out = np.full((m, kk), -1, np.int64)
    d2 = np.empty(width, np.float64)
    taken = np.zeros(width, np.bool_)
    for i in range(m):
        for j in range(width):
            c = cand[i, j]
            taken[j] = False
            if c < 0:
                d2[j] = np.inf
            else:
                dx = pos[i, 0] - sample_pos[c, 0]
                dy = pos[i, 1] - sample_pos[c, 1]
                dz = pos[i, 2] - sample_pos[c, 2]
                d2[j] = dx * dx + dy * dy + dz * dz
        for t in range(min(kk, kr[i])):
            best = -1
            for j in range(width):
                if not taken[j] and (best < 0 or d2[j] < d2[best]):
                    best = j
            taken[best] = True
            out[i, t] = cand[i, best] if d2[best] < np.inf else -1
        _sort_prefix(out[i], kk)
    return out


LOCAL_CHOICES = (3, 4, 5, 6, 8, 12, 16)
BUDGET_MIN_SAMPLES = 4  # first-wave floor with a `local_budget` (the conference room's meets)


def _local_sizes(tree, sample_pos, scl, table, sample_cut, k_max: int, budget: float,
                 cache: dict | None = None) -> np.ndarray:
    """The local meets' size per cluster (``local_budget``), chosen from the samples themselves by
    leave-one-out: for each sample, the meet of the ``k`` samples of its cluster nearest to it
    (itself left out) is the cut a later point there would start from, and the nodes of that meet
    strictly below a node of the sample's own (needed) cut are the nodes it would have over-split
    (`_loo_over_split`). Each cluster takes the smallest ``k`` of `LOCAL_CHOICES` (up to
    `k_max`) whose over-split, averaged over its samples, is at most `budget`; `k_max` where none
    is. Clusters vary: a smooth one can start its points from the meet of three or four samples,
    one with an edge across it needs more. No node is evaluated.

    **Arguments:** `sample_pos` (s, 3); `scl` (s,) each sample's cluster (index into the rows of
    `table`, the sample slots of every cluster, -1 padded); `sample_cut` (s, w) the samples' cuts;
    `cache` (optional, one per set of samples): the leave-one-out means, kept for a later call
    with the same samples and a budget at least as large (`over_split_target` asks for three).
    **Returns:** `(clusters,)` int64.
    """
    ns = len(scl)
    choices = [c for c in LOCAL_CHOICES if c < k_max] + [k_max]
    if cache is not None and cache.get("budget", np.inf) <= budget:
        means, valid = cache["means"], cache["valid"]
    else:
        means = []  # (k, mean leave-one-out over-split per cluster), smallest k first
        valid = np.zeros(len(table), bool)  # clusters of one sample keep `k_max`
        if ns:
            cand = table[scl]
            cand = np.where(cand == np.arange(ns)[:, None], -1, cand)  # every sample without itself
            cuts = np.ascontiguousarray(sample_cut, np.int32)
            walk = _walk_arrays(tree)
            n_per = np.bincount(scl, minlength=len(table)).astype(np.float64)
            valid = n_per > 1
            done = ~valid
            for k in choices[:-1]:
                near = _nearest_slots(sample_pos, sample_pos, cand, k, np.full(ns, k, np.int64))
                over = _loo_over_split(*walk, cuts, near)
                mean = np.bincount(scl, over, minlength=len(table)) / np.maximum(n_per, 1)
                means.append((k, mean))
                # a cluster chosen at this budget takes no larger k at any larger budget
                done |= mean <= budget
                if done.all():
                    break
        if cache is not None:
            cache.update(budget=budget, means=means, valid=valid)
    kc = np.full(len(table), k_max, np.int64)
    chosen = ~valid
    for k, mean in means:
        ok = ~chosen & (mean <= budget)
        kc[ok] = k
        chosen |= ok
    return kc


@njit
def _loo_over_split(left, right, roots, num_nodes, cuts, members):
    """Per row ``g`` of `members` ``(s, k)`` (rows of `cuts`, -1: none): the meet of those cuts
    (as `_meet_rows` with quorum 1) and how many of its nodes lie strictly below a node of
    ``cuts[g]`` (the cut of the sample left out), found on the meet's own top-down walk: a node
    is strictly below that cut when the walk passed through one of its nodes. The rows of `cuts`
    are packed (nodes first, then -1). **Returns:** `(s,)` int64 (0 for an empty row)."""
    groups = members.shape[0]
    w = cuts.shape[1]
    mark = np.zeros(num_nodes, np.int32)
    own = np.full(num_nodes, -1, np.int64)  # row of the left-out cut holding the node
    stack_node = np.empty(num_nodes + len(roots), np.int32)
    stack_split = np.empty(num_nodes + len(roots), np.int64)
    stack_below = np.empty(num_nodes + len(roots), np.bool_)
    res = np.zeros(groups, np.int64)
    for g in range(groups):
        m = _mark_group(mark, cuts, members, g, True, True)
        if m == 0:
            continue
        for c in range(w):
            nd = cuts[g, c]
            if nd < 0:
                break
            own[nd] = g
        top = _push_roots(stack_node, stack_split, roots, m)
        stack_below[:top] = False
        cnt = 0
        while top > 0:
            top -= 1
            nd = stack_node[top]
            below = stack_below[top]
            sp = stack_split[top] - mark[nd]
            if sp < m or left[nd] < 0:  # not split by every member: a node of the meet
                cnt += below
            else:
                below = below or own[nd] == g
                stack_node[top] = right[nd]
                stack_split[top] = sp
                stack_below[top] = below
                stack_node[top + 1] = left[nd]
                stack_split[top + 1] = sp
                stack_below[top + 1] = below
                top += 2
        res[g] = cnt
        _mark_group(mark, cuts, members, g, False, True)
    return res


def _spread_rank(rank, size, cluster, k) -> np.ndarray:
    """New ranks inside each cluster that put first `k` points evenly spread over its scan order
    (ranks ``floor(j * size / k)``, ``j < k``: the representative first), then the others in scan
    order. ``rank``, ``size`` (of the point's cluster), ``cluster``, and `k` (an int, or the first
    wave's size in the point's cluster): per point."""
    rank = np.asarray(rank, np.int64)
    size = np.asarray(size, np.int64)
    k = np.minimum(np.asarray(k, np.int64), size)
    j = -((-rank * k) // size)  # ceil(rank * k / size)
    sample = (j < k) & ((j * size) // k == rank)
    # samples first (in scan order), then the rest (in scan order)
    key = np.asarray(cluster, np.int64) * 2 + (~sample)
    order = np.lexsort((rank, key))
    n = len(rank)
    first = np.ones(n, bool)
    ck = np.asarray(cluster, np.int64)[order]
    first[1:] = ck[1:] != ck[:-1]
    start = np.maximum.accumulate(np.where(first, np.arange(n), 0))
    out = np.empty(n, np.int64)
    out[order] = np.arange(n) - start
    return out


PILOT_SHARE = 1 / 16  # each of the two pilots of `over_split_target`: this share of the later points
PILOT_MIN = 512  # ... and at least this many (a wave with fewer than 4 pilots' worth: no control)
BUDGET_MAX_FACTOR = 8.0  # the controlled budget stays within [budget, 8 * budget]
COUNT_STRIDE = 4  # the control reads every 4th sample's and pilot's over-split (all it counts without `over_split`)


def _pilot_size(m: int) -> int:
    """Points in each pilot of a last wave of `m` points (0: too few for two pilots and a rest,
    no control)."""
    p = max(int(math.ceil(m * PILOT_SHARE)), PILOT_MIN)
    return p if m >= 4 * p else 0


def _controlled_wave(run, idx, b0, target: float, measured, prior_n: int, prior_over: float,
                     count, stats: dict):
    """The last wave's points searched in three parts, the meets' `local_budget` of the third
    chosen from the over-split the first two measured (`over_split_target`).

    `run(points, budget, count)` searches `points` from their local meets sized by `budget`,
    counting their over-split (both counts with True, only the paper's with ``"paper"``, none
    with False; the pilots are counted either way); `measured(points)` is the mean paper's
    over-split of those of `points` that were counted. `prior_n` points were searched before the
    wave (the samples), with mean over-split `prior_over`. Two *pilots*, every
    ``1/PILOT_SHARE``-th later point in scan order (interleaved, so both spread over the image
    like the rest), are searched first: the first with the budget `b0`. If its mean over-split
    leaves no room under `target` -- the image's mean over all points, samples included, if the
    remaining points had the pilot's mean -- the rest use `b0` too: exactly the uncontrolled
    result. Otherwise the second pilot uses ``2 * b0``, and the rest the budget at which the
    straight line through the two pilots' (budget, over-split) reaches the over-split the target
    leaves them, clamped to ``[b0, BUDGET_MAX_FACTOR * b0]``. The line is a secant of a concave
    curve (a meet cannot take fewer than ``min(LOCAL_CHOICES)`` samples, so over-split levels off
    as the budget grows), so beyond the second pilot it tends to overrate the over-split a budget
    buys; but the means are estimates (every `COUNT_STRIDE`-th point), and the result can pass
    the target a little (conference room, 320x240: 2.15). Only the budget changes: every point
    still starts from a meet of its own cluster's samples and meets the criterion. Adds ``over_split_budget`` (the rest's budget),
    ``pilot_points`` and ``pilot_over_split`` (one or two means) to `stats`.
    """
    m = len(idx)
    total = target * (prior_n + m) - prior_over * prior_n  # over-split the wave may have
    p = _pilot_size(m)
    stats.update(over_split_budget=float(b0), pilot_points=0, pilot_over_split=[])
    if not p:
        run(idx, b0, count)
        return
    stride = m // p
    pick = np.arange(p) * stride
    rest = np.ones(m, bool)
    pilot0 = idx[pick]
    rest[pick] = False
    run(pilot0, b0, count or "paper")
    o0 = float(measured(pilot0))
    stats.update(pilot_points=p, pilot_over_split=[o0])
    if o0 >= (total - o0 * p) / (m - p):
        run(idx[rest], b0, count)
        return
    b1 = 2.0 * b0
    pilot1 = idx[pick + stride // 2]
    rest[pick + stride // 2] = False
    run(pilot1, b1, count or "paper")
    o1 = float(measured(pilot1))
    room = (total - (o0 + o1) * p) / (m - 2 * p)
    if o1 > o0 + 1e-3:
        b = b0 + (room - o0) * (b1 - b0) / (o1 - o0)
    else:  # no response: the meets are as small as they go
        b = b1 if o1 < room else b0
    b = float(np.clip(b, b0, BUDGET_MAX_FACTOR * b0))
    stats.update(over_split_budget=b, pilot_points=2 * p, pilot_over_split=[o0, o1])
    run(idx[rest], b, count)


def _parse_waves(waves) -> tuple[int, ...]:
    if isinstance(waves, str):
        waves = [int(w) for w in waves.replace(",", " ").split()]
    waves = tuple(int(w) for w in waves)
    if any(w < 1 for w in waves):
        raise ValueError(f"waves: sizes must be positive, got {waves}")
    return waves


COARSEN_MODES = ("none", "waves", "refine")


def spatial_search(tree, lights, points, materials, visibility_fn, bbox, *, error_ratio: float = 0.02,
                   max_cut: int = 1000, grid_res: int = 40, angle_deg: float = 10.0,
                   coarsen: str | None = None, waves=None, spread: bool | None = None,
                   split_fraction: float | None = None, quorum: float | None = None,
                   local: int | None = None, threshold_scale: float | None = None,
                   sample_share: float | None = None, prune: bool | None = None,
                   local_budget: float | None = None, over_split_target: float | None = None,
                   min_cluster: int | None = None, over_split: bool = False,
                   return_cut: bool = False, progress: bool = False) -> SpatialResult:
    """The paper's cut search for every shading point (docs/design.md §4).

    **Arguments:**

    - `tree`, `lights`: the light tree and its lights; `points`: `ShadingPoints` in scan order;
      `materials`: the scene's `MaterialTable`; `visibility_fn(x, n, light_index) -> bool`: shadow
      rays (numpy, one batch); `bbox`: the scene's box ``(lo, hi)`` for the grid.
    - `error_ratio`, `max_cut`: the Lightcuts criterion (docs/design.md §3).
    - `grid_res`, `angle_deg`: grid and clustering (§4.1-2).
    - `coarsen`: how the cluster's cut is updated as its points are processed (below):
      ``"refine"`` (the default, `DEFAULT_COARSEN`), ``"waves"`` (merge only) or ``"none"``.
    - `waves`: sizes of the waves of each cluster before its last (``(16,)``: 16 points, then the
      rest; ``(1, 3)``: the representative, then the next 3 points, then the rest).
    - `spread`: the first wave takes points spread evenly over the cluster's scan order (ranks
      ``floor(j * size / k)``, ``j < k``, the representative first) instead of the first `k`;
      each later wave before the last is spread the same way over the points the earlier waves
      left (before: the next points in scan order, all on the cluster's top rows).
    - `split_fraction`: passed to the search (default: the search's).
    - `quorum` (``coarsen="refine"``): a node is split in advance when at least this share of the
      samples split it (`meet_of_cuts`; 1, the default: all of them, the meet).
    - `local` (``coarsen="refine"``): ``k > 0`` (default 8, `DEFAULT_LOCAL`): every later point
      starts from the meet of the `k` samples of its cluster nearest to it in space
      (`_local_meets`; all earlier waves are samples); 0: from the meet of all of them.
    - `local_budget` (``coarsen="refine"`` with ``local=k > 0``; default 1.5,
      `DEFAULT_LOCAL_BUDGET`): every cluster picks how many samples its later points' meets
      take, the smallest of `LOCAL_CHOICES` up to `k` whose *leave-one-out* over-split -- each
      sample's own cut against the meet of the samples nearest to it, itself left out
      (`_local_sizes`) -- averages at most this many nodes over the cluster's samples (0: off,
      every cluster uses `k`; ``sample_share=1`` likewise gives every cluster 16 samples). A fixed
      `k` is a compromise between scenes: the conference room's savings need meets of 4
      samples, the hall's over-split meets of 8 (measured below); the budget lets each cluster
      find its own. No node is evaluated for it; ``stats["local_k_mean"]`` is the mean over the
      later points.
    - `over_split_target` (default 0: off, `DEFAULT_OVER_SPLIT_TARGET`; 2.0 was the default
      until its pilot searches were measured to cost more seconds than they save; needs a
      `local_budget`): the most over-split nodes per point, averaged over the image, that the
      method spends to save steps. The budget that sizes the meets is a proxy (the samples'
      leave-one-out over-split is 4.2-5.5 where the later points' measured one is 1.6-2.5), and
      its relation to the measured over-split differs from scene to scene, so it is calibrated on
      the image itself (`_controlled_wave`): two pilots, each a sixteenth of the later points,
      are searched first with `local_budget` and with twice it, and the other later points with
      the budget at which the line through the two measurements reaches what the target leaves
      them. Where the first pilot leaves no room (temple 2.41, hall 2.68 nodes at
      640x480), the result is exactly that of the fixed budget; the conference room's (1.62,
      then 2.02 at 3.0) gives a budget of 3.29 and 308.29 steps a point with 1.86 over-split
      nodes, against 310.71 / 1.58 without it (Lightcuts 537.65: 74.4 % saved instead of 73.0
      %), for about 1 s more of a 30 s render (the pilots' counts, three searches instead of
      one). 2.0 is the paper's own figure (Table 2: 2.00-2.18) and leaves room for the line's
      error under the 2.5 that Table 2's target allows. The control reads the paper's
      over-split of every `COUNT_STRIDE`-th sample and pilot, counted even with
      ``over_split=False``, so the result does not depend on `over_split`; ``stats``:
      ``over_split_budget`` (the rest's budget), ``pilot_points``, ``pilot_over_split``.
    - `threshold_scale` (>= 1, default 1.5): the representative's criterion uses
      ``error_ratio * threshold_scale`` (`initial_cuts`): a coarser initial cut.
    - `sample_share` (in (0, 1], default 0.125, `DEFAULT_SAMPLE_SHARE`; 1: every cluster's first
      wave is ``waves[0]`` points): the first wave of a cluster of ``s`` points is
      ``ceil(sample_share * s)`` points, at least `local` (4 with a `local_budget`; or the whole
      cluster) and at most ``waves[0]``; small clusters then pay fewer full searches. Measured
      on the conference room at 640x480 (defaults otherwise, without pruning):
      0.125 takes the samples from 14.7 % to 10.9 % of the points and the steps from 317.05 to
      315.14 a point (69.6 % -> 70.6 % saved), with 2.13 over-split nodes instead of 2.01: the
      later points start from coarser meets (294.1 steps each instead of 291.1).
    - `prune` (``coarsen="refine"``, default False, `DEFAULT_PRUNE`: it costs 1-6 % of a warm
      render at 320x240 and saves none of it, docs/benchmarks.md): before a wave's final cuts
      serve as samples, each is reduced to the cut the sample *needed* (`_needed_cuts`): sibling
      pairs of its cut whose parent already meets its criterion at the end are merged back, level
      by level. The parents are evaluated at the sample only where the children's bounds leave
      room; those above the cut it started from are new evaluations (counted in its
      `search_steps` and in `SpatialResult.prune_steps`). Without it the over-split nodes of the
      representative's coarsened cut pass into every meet made from the samples, and so into
      every later point.
    - `min_cluster` (default `DEFAULT_MIN_CLUSTER`; 0: off): the fallback of clusters too small to
      pay for their representative and samples. The points of a cluster of fewer points are
      searched from the tree's roots, as Lightcuts does, in the first wave's search calls beside
      the samples (`_width_groups`: no passes of their own; they are no samples), and its
      representative is not searched. Decided from the cluster
      sizes alone, before any search; ``stats["fallback_points"]`` counts those points.
    - `over_split`: count the over-split nodes (needs the final cuts and one bound per cut node
      more; its time is reported as ``time_over_split_s``).
    - `return_cut`: keep every point's final cut (`SpatialResult.cut`).

    **Progressive update by refinement** (``coarsen="refine"``, the default). After each wave but
    the last, the cut of every cluster becomes the *meet* of the final cuts of its points in the
    wave (`meet_of_cuts`): a node of the cut that every one of them split is replaced by the
    nodes below it that they all reached. A later point then pays one evaluation per node it
    needs instead of the three (parent, two children) of a split below the initial cut, which is
    where the steps go: with the representative's coarsened cut alone (``"none"``) a temple
    point at 320x240 evaluates 252 initial nodes and splits 148 more (548 steps for a 400-node
    cut), only 38.6 % fewer than Lightcuts' 796 counting the representatives' searches. Because
    the meet is as coarse as the coarsest point of the wave at every node, the wave must
    represent the cluster: taken in scan order (the first points, on the cluster's top row)
    the later points were over-split by 10-94 nodes each; spread over the cluster
    (``spread=True``) by 2.1 (``waves=(16,)``), 4.1 (8) or 8.7 (4), with savings 48 %, 55 %,
    61 % (temple 320x240; the faithful count of over-split nodes, see `count_over_split`). The
    first wave pays a full search from the representative's cut (about 685 steps per point),
    so the savings grow with the points per cluster (resolution). The meet costs no node
    evaluation; its time is ``time_coarsen_s``. With ``local=k`` (the default, 8) each later point
    starts instead from the meet of the `k` samples nearest to it (`_local_meets`, a finer cut
    where the cluster varies: fewer splits; `cuts_used` still records the meets of whole clusters,
    `SpatialResult.start_size` the size of each point's own start).

    **Where the over-split comes from, and the options measured against it** (conference,
    320x240, Lightcuts 537.8 steps; steps include the representatives' searches; over-split per
    point). The default gives 343.5 steps (56.6 % saved) and 4.1 over-split nodes, 4.6 of them
    already in the first wave, i.e. in the representative's coarsened cut, which the meet keeps
    (every sample's cut refines it). They come from points *brighter* than the representative
    (a higher threshold): ``threshold_scale=2`` drops the over-split to 0.79 (4: 0.65), but the
    first wave then pays 414 steps a point instead of 360 (357.5 steps in all). Spending that
    margin: ``quorum`` 0.9 / 0.75 / 0.5 gives 354.2 / 1.39 (scale 2) and 335.0 / 7.8, 333.0 /
    18.2 (scale 1); ``local`` 8 gives 349.6 / 0.93 (scale 2), ``local`` 5 / 3 / 2 give 331.5 /
    4.5, 327.5 / 5.1, 325.4 / 6.2 (scale 1). Local meets trade better than a quorum, but samples
    must start from the coarse cut: waves ``(4, 12)`` (the second wave from the meet of the first)
    leave 4.0-5.3 over-split nodes, because over-split nodes of a sample's cut pass into every
    meet made from it; waves ``(1, 1, 2, 4, 8)`` leave 49. Merging sibling pairs of the meet whose
    parent met the criterion at 4 or 16 samples (the ``"waves"`` rule after the meet) removed
    almost nothing (4.05 / 4.12) for 4 / 16 more steps a point: the over-split nodes are
    particular to the later points. At 640x480 (conference, Lightcuts 537.65 steps): the meet of
    all 16 samples (before) 324.1 steps (65.9 % saved), 4.58 over-split; ``threshold_scale=2,
    local=8`` 319.3 (68.4 %), 1.41; ``threshold_scale=1.5, local=5`` 311.2 (72.8 %), 2.49, with
    the error of Lightcuts (mean 1.56 %, p95 4.14 % against 1.57 %, 4.13 %). The temple (640x480,
    Lightcuts 795.4 steps) is more sensitive to fine meets: ``1.5, 5`` 471.1 (68.9 %) but 3.28
    over-split; ``2, 8`` 482.6 (64.8 %), 2.13; ``1.5, 8`` (the defaults) 479.2 (66.0 %), 2.36.

    **The samples' needed cuts** (``prune=True``; 640x480, one core each; steps per
    point with the representatives' searches and the pruning's evaluations; over-split: the
    paper's count). A sample's final cut keeps the over-split nodes of the representative's cut
    it started from, and every meet made from it passes them on: most of the hall's 4.9
    over-split nodes were there (first wave 3.87). Merging them back before the meets:

    ============  ==================  ==================  ===================
    prune         conference          temple              hall (2 cores)
    ============  ==================  ==================  ===================
    False         317.05 / 2.01       479.19 / 2.36       1038.71 / 4.90
    True          320.11 / 1.03       483.53 / 1.15       1057.16 / 2.34
    ============  ==================  ==================  ===================

    (Lightcuts: 537.65, 795.44, 1832.22 steps.) The pruning evaluates 2.3 / 3.2 / 14.6 parents a
    point of the mean (counting also the parents the samples' own searches had evaluated: 326.56 /
    493.88 / 1074.71 steps); its candidate filter (`_needed_cuts`) skips about half of the
    sibling pairs. The over-split headroom it frees buys steps elsewhere only where the hall allows:
    ``local=5`` gives 314.06 / 1.49 (conference), 475.07 / 1.83 (temple) but 2.96 on the hall.
    Several waves of samples (``waves=(4, 12)``, each spread) make the samples cheaper but
    pass more over-split on: 310.18 / 6.28 (conference), 452.99 / 11.99 (temple) without pruning,
    318.69 / 1.64, 469.88 / 2.98 and 1050.0 / 3.45 (hall) with one level of it.
    **Its cost.** At first it made the spatial method
    slower than Lightcuts in `jaxcuts bench table2` (medians of three, one core: temple 32.26
    against 31.38 s, conference room 37.40 against 35.80 s), mostly through fresh (points, max
    cut) copies of the samples' cuts and bounds, which are slow to touch on a fragmented machine.
    With the pruning done in place on each search call's cuts, the search's initial-frontier
    buffers reused, and no visibility array returned that nobody reads, a warm temple render at
    640x480 (one core, over-split not counted) takes 24.9 / 24.3 s with it against 26.1 / 22.8 s
    without it (Lightcuts 30.6 / 28.5 s), and Table 2 gives temple 24.78 against 27.83 s,
    conference room 30.11 against 31.10 s (README).
    **Finer meets against the over-split** (with pruning, 640x480, one core; steps / paper's
    over-split): conference ``sample_share=0.125`` 317.68 / 1.09, with ``local`` 6 / 5 / 4:
    312.73 / 1.41, 309.83 / 1.64, 306.50 / 2.01 (75.4 % saved: the paper's 74 % needs
    ``local=4``); hall ``local=6`` 1049.55 / 2.67 and with ``sample_share=0.125`` 1035.15 / 2.62:
    the hall's later points need the meet of 8 samples to stay under 2.5 (its 16 samples a cluster
    keep 3.5-3.9 over-split nodes each, from the representative's cut), the conference room's
    savings need 4. No one `local` meets both.

    **Progressive coarsening** (``coarsen="waves"``; the paper updates the initial cut after each
    point, which is sequential). The points of every cluster are searched in waves, by their rank
    in the cluster's scan order; all clusters' points of a wave go through the vectorized search
    together. After a wave (except the last), for each cluster, every pair of sibling nodes of its
    cut whose parent met the criterion at *every* point of the wave (ordinary bound at the point,
    final estimate of the point) is merged into the parent; the next wave starts from the coarser
    cut. This is the paper's intent -- move the cut towards coarser nodes when points show that it
    is over-split -- with a decision per wave instead of per point. (Measure 1, raising the
    threshold when a later point sees a node the representative does not, is applied in full from
    the start: the representative's threshold already counts every node as visible.) The parent
    evaluations count as search steps of the cluster.

    **Returns:** a `SpatialResult`. Its `stats`: ``clusters``, ``points_per_cluster_mean``,
    ``clustering_rounds``, ``initial_cut_size_mean`` and ``initial_cut_steps_mean`` (per cluster),
    ``initial_cut_steps_total`` (the representatives' searches and the coarsening's parent
    evaluations), ``coarsen_merges``, times ``time_grid_s``, ``time_clustering_s``,
    ``time_initial_cuts_s`` (the representatives' searches, all stages), ``time_search_s``,
    ``time_visibility_s``, ``time_shading_s``, ``compile_s``, ``time_coarsen_s``, ``passes``.
    """
    from ._cuts import SPLIT_FRACTION

    coarsen = DEFAULT_COARSEN if coarsen is None else coarsen
    if waves is None:
        waves = DEFAULT_WAVES if coarsen == "refine" else (1, 3)
    spread = (coarsen == "refine") if spread is None else bool(spread)
    if coarsen not in COARSEN_MODES:
        raise ValueError(f"coarsen: expected one of {COARSEN_MODES}, got {coarsen!r}")
    sf = SPLIT_FRACTION if split_fraction is None else float(split_fraction)
    q = DEFAULT_QUORUM if quorum is None else float(quorum)
    ts = DEFAULT_THRESHOLD_SCALE if threshold_scale is None else float(threshold_scale)
    if not ts >= 1.0:
        raise ValueError(f"threshold_scale: must be at least 1, got {threshold_scale!r}")
    nloc = DEFAULT_LOCAL if local is None else int(local)
    share = DEFAULT_SAMPLE_SHARE if sample_share is None else float(sample_share)
    prune = DEFAULT_PRUNE if prune is None else bool(prune)
    budget = DEFAULT_LOCAL_BUDGET if local_budget is None else float(local_budget)
    if budget is not None and not budget >= 0:
        raise ValueError(f"local_budget: must be a non-negative number, got {local_budget!r}")
    budget = budget or None  # 0: off
    target = DEFAULT_OVER_SPLIT_TARGET if over_split_target is None else float(over_split_target)
    if not target >= 0:
        raise ValueError(f"over_split_target: must be a non-negative number, got {over_split_target!r}")
    target = target or None  # 0: off
    if share is not None and not 0.0 < share <= 1.0:
        raise ValueError(f"sample_share: must be in (0, 1], got {sample_share!r}")
    if nloc < 0:
        raise ValueError(f"local: must be a non-negative integer, got {local!r}")
    if not 0.0 < q <= 1.0:
        raise ValueError(f"quorum: must be in (0, 1], got {quorum!r}")
    min_cl = DEFAULT_MIN_CLUSTER if min_cluster is None else int(min_cluster)
    if min_cl < 0:
        raise ValueError(f"min_cluster: must be a non-negative integer, got {min_cluster!r}")
    n = len(points)
    stats: dict = {}
    t0 = time.perf_counter()
    grid = make_grid(bbox, grid_res)
    cell = grid.cell_of(points.position)
    t1 = time.perf_counter()
    clustering = cluster_points(cell, points.normal, points.material, angle_deg)
    t2 = time.perf_counter()
    stats.update(time_grid_s=t1 - t0, time_clustering_s=t2 - t1)
    # rank of every point inside its cluster (scan order)
    order = np.argsort(clustering.cluster, kind="stable")
    first = np.concatenate([[0], np.cumsum(clustering.size)[:-1]]).astype(np.int64)
    rank = np.empty(n, np.int64)
    rank[order] = np.arange(n) - first[clustering.cluster[order]]
    if coarsen in ("waves", "refine"):
        sizes = _parse_waves(waves)
        csize = clustering.size[clustering.cluster]
        first = sizes[0]
        if share is not None:  # the first wave sized per cluster
            # at least the samples a later point's meet takes (with a budget:
            # `BUDGET_MIN_SAMPLES`; a cluster with fewer samples uses all of them)
            floor = min(BUDGET_MIN_SAMPLES, nloc) if budget is not None and nloc else (nloc or 1)
            first = np.clip(np.ceil(share * csize), min(floor, sizes[0]), sizes[0]).astype(np.int64)
        if spread and clustering.num_clusters:
            rank = _spread_rank(rank, csize, clustering.cluster, first)
            # every later wave of samples spread over the points the earlier waves left
            done = np.broadcast_to(np.asarray(first, np.int64), (n,)).copy()
            for k in sizes[1:]:
                later = rank >= done
                d = done[later]
                rank[later] = d + _spread_rank(rank[later] - d, np.maximum(csize[later] - d, 1),
                                               clustering.cluster[later], k)
                done += k
        # wave of a rank: 0 below the first wave's size, then by the later sizes
        wave = np.searchsorted(np.cumsum(sizes[1:]), rank - first, side="right") + 1
        wave = np.where(rank < first, 0, wave)
    else:
        wave = np.zeros(n, np.int64)
    # the fallback: points of small clusters start from the roots (their cluster's cut), in the
    # first wave: full searches like the samples', in the same calls (`_width_groups`), and
    # never samples themselves
    searched = clustering.size >= min_cl
    fallback = ~searched[clustering.cluster] if n else np.zeros(0, bool)
    wave[fallback] = 0
    stats["fallback_points"] = int(fallback.sum())
    # initial cuts at the representatives
    acc: dict = {}
    if clustering.num_clusters:
        initial, st = initial_cuts(tree, lights, points, materials, grid, clustering,
                                   error_ratio=error_ratio, max_cut=max_cut, split_fraction=sf,
                                   threshold_scale=ts, searched=searched, progress=progress)
    else:
        initial = InitialCuts(np.full((0, 1), -1, np.int32), np.zeros(0, np.int32), np.zeros(0, np.int32))
        st = {}
    _add_stats(acc, st, "initial_")
    t3 = time.perf_counter()
    stats["time_initial_cuts_s"] = t3 - t2
    out = dict(radiance=np.zeros((n, 3), np.float32), cut_size=np.zeros(n, np.int32),
               search_steps=np.zeros(n, np.int32), shadow_rays=np.zeros(n, np.int32),
               error_bound=np.zeros(n, np.float32), over_split=np.zeros(n, np.int32),
               over_split_all=np.zeros(n, np.int32))
    decide = np.zeros(n, bool)  # the points whose over-split the control reads
    cuts = initial
    used = []
    cut_parts: list = []
    merges = 0
    t_coarsen = 0.0
    samples = np.zeros(0, np.int64)
    sample_cut = np.full((0, 1), -1, np.int32)
    start_size = np.zeros(n, np.int32)
    prune_steps = np.zeros(n, np.int32)
    # the over-split control needs the samples' over-split (and the pilots')
    control = (target is not None and budget is not None and bool(nloc) and coarsen == "refine"
               and int(wave.max(initial=0)) > 0)
    if control and not _pilot_size(int((wave == wave.max()).sum())):
        # a last wave too small for pilots: the fixed budget, and no sample counted for nothing
        control = False
        stats.update(over_split_budget=float(budget), pilot_points=0, pilot_over_split=[])
    for w in range(int(wave.max()) + 1 if n else 0):
        idx = np.nonzero(wave == w)[0]
        used.append(cuts)
        last_wave = w == int(wave.max())
        need_cut = return_cut or (coarsen == "refine" and not last_wave)
        mode = ("bounds" if prune and coarsen == "refine" and not last_wave
                else ("nodes" if need_cut else False))
        local_w = bool(nloc) and coarsen == "refine" and w > 0

        def run(sub, b, count):
            """Search the points `sub` of this wave (from local meets sized by budget `b`)."""
            nonlocal t_coarsen
            start_cuts, start_of = cuts, clustering.cluster
            if local_w and len(sub):
                tc = time.perf_counter()
                rows, grp, kp = _local_meets(tree, points.position, clustering.cluster, sub,
                                             samples, sample_cut, nloc, q, budget=b, cache=loo)
                k_sum[0] += float(kp.sum())
                k_sum[1] += len(kp)
                start_of = np.zeros(n, np.int64)
                start_of[sub] = grp
                start_cuts = InitialCuts(rows, (rows >= 0).sum(1).astype(np.int32),
                                         np.zeros(len(rows), np.int32))
                t_coarsen += time.perf_counter() - tc
            res, parts = _search_from_cuts(tree, lights, points, materials, visibility_fn, sub,
                                           start_cuts, start_of, error_ratio=error_ratio,
                                           max_cut=max_cut, split_fraction=sf, over_split=count,
                                           return_cut=mode, progress=progress, acc=acc)
            if return_cut:
                cut_parts.extend(parts)
            start_size[sub] = start_cuts.size[start_of[sub]]
            for k, v in res.items():
                out[k][sub] = v
            if count:  # the same points whether or not the statistic is counted for all
                decide[sub[::COUNT_STRIDE]] = True
            return parts, start_cuts, start_of

        def measured(sub):
            """Mean paper's over-split of `sub`, read on every `COUNT_STRIDE`-th point of each
            search call (all that is counted without `over_split`): the control's decisions do
            not depend on whether the statistic is kept."""
            c = decide[sub]
            return float(out["over_split"][sub][c].mean()) if c.any() else 0.0

        k_sum = [0.0, 0]
        loo: dict = {}  # the samples' leave-one-out means, for every part of the wave
        if last_wave and local_w and control:
            prior = np.nonzero(wave != w)[0]
            _controlled_wave(run, idx, budget, target, measured, len(prior), measured(prior),
                             over_split, stats)
        else:
            parts, start_cuts, start_of = run(idx, budget, over_split or ("paper" if control else False))
        if k_sum[1]:
            stats["local_k_mean"] = k_sum[0] / k_sum[1]
        if not last_wave:
            tc = time.perf_counter()
            if coarsen == "refine":
                if prune:  # every part's cuts reduced to the needed cuts where they lie
                    parts = _prune_parts(tree, lights, points, materials, parts, out["radiance"],
                                         error_ratio, start_cuts, start_of, prune_steps,
                                         copy=return_cut)
                    out["search_steps"][idx] += prune_steps[idx]
                idx = idx[~fallback[idx]]  # the samples
                wave_cut = np.full((len(idx), max([c.shape[1] for _, c, _ in parts] + [1])), -1,
                                   np.int32)
                where = np.full(len(points), -1, np.int64)
                where[idx] = np.arange(len(idx))
                for ids, c, _ in parts:
                    keep = where[ids] >= 0
                    wave_cut[where[ids[keep]], :c.shape[1]] = c[keep]
                if nloc and len(samples) == 0:  # the first wave: its cuts as they are
                    sample_cut, samples = wave_cut, idx
                elif nloc:
                    wd = max(sample_cut.shape[1], wave_cut.shape[1])
                    sample_cut = np.concatenate([
                        np.pad(sample_cut, ((0, 0), (0, wd - sample_cut.shape[1])), constant_values=-1),
                        np.pad(wave_cut, ((0, 0), (0, wd - wave_cut.shape[1])), constant_values=-1)])
                    samples = np.concatenate([samples, idx])
                if return_cut or not nloc:
                    # the clusters' meets: the next wave's start without local meets; with them
                    # only a record (`cuts_used`), made when the cuts are asked for
                    cuts, k = _refine_after_wave(tree, cuts, clustering.cluster, idx, wave_cut, q)
                else:
                    k = 0
            else:
                cuts, k = _coarsen_after_wave(tree, lights, points, materials, cuts,
                                              clustering.cluster, idx, out["radiance"][idx], error_ratio)
            merges += k
            t_coarsen += time.perf_counter() - tc
    cl_steps = cuts.steps if used else initial.steps
    stats.update(acc)
    stats.update(
        clusters=clustering.num_clusters,
        points_per_cluster_mean=float(n / max(clustering.num_clusters, 1)),
        clustering_rounds=int(clustering.rounds),
        initial_cut_size_mean=float(initial.size.mean()) if len(initial.size) else 0.0,
        initial_cut_steps_mean=float(cl_steps.mean()) if len(cl_steps) else 0.0,
        initial_cut_steps_total=int(cl_steps.sum()),
        coarsen=coarsen,
        coarsen_merges=int(merges),
        time_coarsen_s=t_coarsen,
        grid_cells=int(grid.num_cells),
        grid_shape="x".join(map(str, grid.shape)),
    )
    stats["time_search_s"] = stats.get("time_search_s", 0.0)
    stats["time_visibility_s"] = stats.get("time_visibility_s", 0.0)
    stats["shadow_rays"] = int(out["shadow_rays"].sum())
    final_cut = None
    if return_cut:
        width = max([c.shape[1] for _, c, _ in cut_parts] + [1])
        final_cut = np.full((n, width), -1, np.int32)
        for ids, c, _ in cut_parts:
            final_cut[ids, :c.shape[1]] = c
    return SpatialResult(radiance=out["radiance"], cut_size=out["cut_size"],
                         search_steps=out["search_steps"], shadow_rays=out["shadow_rays"],
                         error_bound=out["error_bound"],
                         over_split=out["over_split"] if over_split else None,
                         over_split_all=out["over_split_all"] if over_split else None,
                         cluster=clustering.cluster, wave=wave, grid=grid, clustering=clustering,
                         initial=initial, cuts_used=used, stats=stats, cut=final_cut,
                         start_size=start_size, prune_steps=prune_steps)


def render_spatial(ctx):
    """`method="spatial"` of `jaxcuts.render` (docs/design.md §4): `spatial_search` over the hit points.

    Options (``ctx.options``, i.e. keyword arguments of `jaxcuts.render`): `error_ratio`,
    `max_cut`, `grid_res`, `angle_deg`, `seed` (the tree's representatives), and the method's own
    `coarsen` (``"refine"`` (default) | ``"waves"`` | ``"none"``), `waves`, `spread`,
    `quorum`, `local`, `local_budget`, `over_split_target`, `threshold_scale`, `sample_share`,
    `prune`, `min_cluster` (see `spatial_search`), `split_fraction`, `count_over_split` (default
    False, a statistic that costs time: `over_split`, the paper's count of initial-cut nodes, and
    `over_split_all`, every cut node whose parent met the criterion).

    Per-point maps: `cut_size`, `search_steps` (the point's own steps **plus** its share of its
    cluster's initial-cut steps, ``steps(cluster) / size(cluster)``: so ``search_steps_mean`` is
    the total work per point, comparable with Lightcuts'), `search_steps_points` (the point's own
    steps only: ``search_steps_points_mean``), `shadow_rays`, `error_bound`, `over_split`,
    `cluster` (an id per point: mapped per pixel, not averaged).
    """
    from ._cuts import tree_and_visibility
    from ._render import MethodOutput

    scene = ctx.scene
    opts = ctx.options
    tree, t_tree, visibility = tree_and_visibility(ctx)
    lights = scene.lights

    res = spatial_search(tree, lights, ctx.points, scene.material_table, visibility, scene.bbox,
                         error_ratio=opts.error_ratio, max_cut=opts.max_cut,
                         grid_res=opts.grid_res, angle_deg=opts.angle_deg, coarsen=opts.coarsen,
                         spread=opts.spread, waves=opts.waves, split_fraction=opts.split_fraction,
                         quorum=opts.quorum, local=opts.local, threshold_scale=opts.threshold_scale,
                         sample_share=opts.sample_share, prune=opts.prune,
                         local_budget=opts.local_budget, over_split_target=opts.over_split_target,
                         min_cluster=opts.min_cluster, over_split=opts.count_over_split,
                         progress=ctx.progress)
    cl = res.clustering
    final_steps = res.cuts_used[-1].steps if res.cuts_used else res.initial.steps
    share = (final_steps / np.maximum(cl.size, 1))[res.cluster] if cl.num_clusters else 0.0
    per_point = dict(cut_size=res.cut_size, search_steps=res.search_steps + share,
                     search_steps_points=res.search_steps, shadow_rays=res.shadow_rays,
                     error_bound=res.error_bound, cluster=res.cluster)
    if res.over_split is not None:
        per_point["over_split"] = res.over_split
        per_point["over_split_all"] = res.over_split_all
    stats = dict(res.stats)
    stats["time_tree_s"] = t_tree
    stats["tree_nodes"] = int(tree.num_nodes)
    return MethodOutput(radiance=res.radiance, per_point=per_point, stats=stats, labels=("cluster",),
                        stages=SPATIAL_STAGES)


# the disjoint stages of `spatial_search`'s times (`MethodOutput.stages`)
SPATIAL_STAGES = ("time_tree_s", "time_grid_s", "time_clustering_s", "time_initial_cuts_s",
                  "time_search_s", "time_visibility_s", "time_shading_s", "compile_s",
                  "time_overhead_s", "time_coarsen_s", "time_over_split_s")


# Defaults chosen by measurement, in wall time (docs/benchmarks.md, "Options"; `jaxcuts bench
# ablate`): an eighth of each cluster's points (4 to 16) as samples spread over it, searched from
# the representative's cut at 1.5 times the threshold; every later point starts from the meet of
# its nearest samples, how many (at most 8) chosen per cluster by leave-one-out (`local_budget`
# 1.5 nodes). Clusters of fewer than 8 points search from the roots (`min_cluster`: +2 to +8 %
# at 320x240, one core, on five scenes). Off by default because they cost more seconds than they
# save: the samples' pruning (`prune`: -1 to -6 %), the over-split target's pilots
# (`over_split_target`) and the over-split count (`count_over_split`, a statistic).
DEFAULT_COARSEN = "refine"
DEFAULT_WAVES = (16,)
DEFAULT_QUORUM = 1.0
DEFAULT_THRESHOLD_SCALE = 1.5
DEFAULT_LOCAL = 8
DEFAULT_SAMPLE_SHARE = 0.125
DEFAULT_PRUNE = False
DEFAULT_LOCAL_BUDGET = 1.5
DEFAULT_OVER_SPLIT_TARGET = 0.0
DEFAULT_MIN_CLUSTER = 8


@dataclasses.dataclass(frozen=True)
class SpatialOptions(Options):
    """`method="spatial"`: the common options, the grid and clustering, and the cut search's
    own (each as in `spatial_search`; the defaults are the `DEFAULT_*` constants above).

    - `grid_res`, `angle_deg`: grid cells along the scene box's longest side, and the normals'
      angle threshold of the clustering (docs/design.md §4).
    - `coarsen`, `waves`, `spread`, `quorum`, `local`, `local_budget`, `threshold_scale`,
      `sample_share`, `prune`, `over_split_target`, `min_cluster`, `split_fraction`: see
      `spatial_search` (`waves` and `spread` default by `coarsen`: None).
    - `count_over_split`: count the over-split nodes (a statistic that costs time; off).
    """

    grid_res: int = 40
    angle_deg: float = 10.0
    coarsen: str = DEFAULT_COARSEN
    waves: tuple | None = None
    spread: bool | None = None
    split_fraction: float | None = None
    quorum: float = DEFAULT_QUORUM
    local: int = DEFAULT_LOCAL
    local_budget: float = DEFAULT_LOCAL_BUDGET
    threshold_scale: float = DEFAULT_THRESHOLD_SCALE
    sample_share: float = DEFAULT_SAMPLE_SHARE
    prune: bool = DEFAULT_PRUNE
    over_split_target: float = DEFAULT_OVER_SPLIT_TARGET
    min_cluster: int = DEFAULT_MIN_CLUSTER
    count_over_split: bool = False

    def __post_init__(self):
        super().__post_init__()
        check_int("grid_res", self.grid_res, 1, 4096)
        check_float("angle_deg", self.angle_deg, 0.0, 180.0)
        if self.coarsen not in COARSEN_MODES:
            raise SceneError(f"coarsen: expected one of {COARSEN_MODES}, got {self.coarsen!r}")
        if self.waves is not None:
            w = (self.waves,) if isinstance(self.waves, int) else tuple(self.waves)
            for k in w:
                check_int("waves", k, 1)
            object.__setattr__(self, "waves", w)
        if self.spread is not None:
            check_bool("spread", self.spread)
        if self.split_fraction is not None:
            check_float("split_fraction", self.split_fraction, 0.0, 1.0)
        check_float("quorum", self.quorum, 0.0, 1.0)
        check_int("local", self.local, 0, 64)
        check_float("local_budget", self.local_budget, 0.0, 1e30)
        check_float("threshold_scale", self.threshold_scale, 1.0, 1e30)
        check_float("sample_share", self.sample_share, 0.0, 1.0, open_lo=True)
        check_bool("prune", self.prune)
        check_float("over_split_target", self.over_split_target, 0.0, 1e30)
        check_int("min_cluster", self.min_cluster, 0)
        check_bool("count_over_split", self.count_over_split)
