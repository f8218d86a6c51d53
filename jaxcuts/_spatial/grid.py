"""Grid and clustering (docs/design.md §4, steps 1-2), and the picture of the clusters (the paper's
figure 2)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np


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

    from .method import PAPER_GRID_RES

    grid = make_grid(scene.bbox, int(result.options.get("grid_res", PAPER_GRID_RES)))
    img = cluster_image(result.gbuffer, grid, float(result.options.get("angle_deg", 10.0)), seed=seed)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(img).save(path)
    return path
