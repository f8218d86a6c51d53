"""The initial cuts at the clusters' representatives: the unshadowed threshold and the corner bound
of formula (4) (docs/design.md §4, step 3), and the padded rows that hold one cut per cluster."""

from __future__ import annotations

import dataclasses

import numpy as np

from .grid import Clustering, Grid

# the representative's criterion at 1.5 times `error_ratio`: 1 leaves the points brighter than
# their representative over-split, 2 cut the conference room's over-split from 4.1 to 0.79 nodes
# but its samples paid 414 steps instead of 360 (320x240, docs/design.md §4)
THRESHOLD_SCALE = 1.5


def cell_corner_bound(pt, nd):
    """The paper's coarsened bound, formula (4): ``M_upper(x_r) * min_{p in GV} G_upper(p) * I_C``.

    A `bound_fn` of `jaxcuts._cuts.search`: `pt` is the representative (`x_r`, its normal and
    material: `M_upper` is unchanged, since the points of a cluster share the material and have
    similar normals) and ``pt.extra`` holds the 8 corners ``(..., 8, 3)`` of its grid cell, at which
    `G_upper` (the part that depends on the distance and direction to the cluster) is evaluated;
    the smallest is used. Same zero/infinity conventions as `jaxcuts._bounds.error_bound`: a node
    whose box contains all 8 corners (point lights) gets an infinite bound and is refined.

    One implementation, in component form (`_cell_corner_components`, also the function's
    ``components`` attribute, which the search's kernels call: see
    `jaxcuts._kernels._evaluate_flat`); this is its `PointData` / `NodeData` entry.

    **Returns:** the luminance bound, shaped like the node arrays.
    """
    comp = lambda v: tuple(v[..., k] for k in range(3))  # noqa: E731
    return _cell_corner_components(comp(pt.x), comp(pt.n), comp(pt.wo), comp(pt.albedo),
                                   comp(pt.specular), pt.exponent, nd.kind, comp(nd.bbox_min),
                                   comp(nd.bbox_max), comp(nd.cone_axis), nd.cone_cos,
                                   comp(nd.intensity), pt.extra, min_d2=nd.min_d2)


def _cell_corner_components(x, n, wo, albedo, specular, exponent, kind, bbox_min, bbox_max,
                            cone_axis, cone_cos, intensity, corners, min_d2=None):
    """`cell_corner_bound` with every vector a tuple of its components (the form of
    `jaxcuts._bounds.error_bound_components`, which XLA:CPU fuses into a few vectorized loops)
    and `corners` ``(..., 8, 3)``, against which `G_upper` runs on a last axis of 8. In the
    kernels the representatives' searches take less than half the time of the array form they
    replaced (`M_upper` and `G_upper` on ``(..., 3)`` arrays; study, 320x240: 0.19 s against
    0.43-0.53 s); unrolled over the corners it compiled twice as long (docs/experiments.md,
    *Compilation*). `min_d2`: the nodes' least squared bound distance (`jaxcuts._bounds.G_upper`),
    None when no light is bounded."""
    import jax.numpy as jnp

    from .._bounds import _G_upper, _M_upper, _times_g
    from .._radiometry import LUMA

    m = _M_upper(x, n, wo, albedo, specular, exponent, kind, bbox_min, bbox_max)
    last = lambda v: tuple(c[..., None] for c in v)  # noqa: E731 - against the corners' axis
    g = jnp.min(_G_upper(tuple(corners[..., k] for k in range(3)), kind[..., None],
                         last(bbox_min), last(bbox_max), last(cone_axis), cone_cos[..., None],
                         None if min_d2 is None else min_d2[..., None]),
                axis=-1)
    mi = ((m[0] * intensity[0]) * LUMA[0] + (m[1] * intensity[1]) * LUMA[1]
          + (m[2] * intensity[2]) * LUMA[2])
    return _times_g(mi, g)


cell_corner_bound.components = _cell_corner_components


@dataclasses.dataclass
class InitialCuts:
    """One cut per cluster, as rows of node ids packed to the left and padded with -1.

    - `cut` (k, w) int32; `size` (k,) int32 nodes per cut; `steps` (k,) int32 node evaluations of
      the representative's coarsened search.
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


def _replace_rows(cut: np.ndarray, which: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """A copy of the padded cuts `cut` whose rows `which` are replaced by `rows` (widened as needed)."""
    out = np.full((len(cut), max(cut.shape[1], rows.shape[1])), -1, np.int32)
    out[:, :cut.shape[1]] = cut
    out[which] = -1
    out[which, :rows.shape[1]] = rows
    return out


def initial_cuts(tree, lights, points, materials, grid: Grid, clustering: Clustering, *,
                 error_ratio: float = 0.02, max_cut: int = 1000, searched: np.ndarray | None = None,
                 progress: bool = False, corners: np.ndarray | None = None):
    """The initial cut of every cluster, searched at its representative (docs/design.md §4.3).

    The shared vectorized search (`jaxcuts._cuts.search`) from the roots, with the paper's two
    coarsening measures:

    - *threshold as if everything were visible* (measure 1 in its limit: the paper raises the
      threshold whenever a later point sees a node the representative does not; we count every node
      as visible from the start): ``use_visibility=False``, so the estimate -- and the threshold
      ``error_ratio * Y(estimate)`` -- is unshadowed, and no shadow ray is traced;
    - *formula (4)*: the bound `cell_corner_bound`, `G_upper` minimised over the cell's 8 corners;
    - (ours) the threshold multiplied by `THRESHOLD_SCALE` (``error_ratio * THRESHOLD_SCALE``): the
      two measures above do not cover points of the cluster *brighter* than the representative,
      whose own threshold is higher (docs/design.md §4 has the measurements).

    **Arguments:** the `tree` and its `lights`; `points`: all shading points (`ShadingPoints`);
    `materials`: the scene's `MaterialTable`; `grid`, `clustering`; the criterion; `searched`
    (k,) bool: the clusters whose representative is searched (default: all); the others get the
    tree's roots as their cut, at no cost (the fallback of small clusters,
    `driver.searched_clusters`); `corners` (k, 8, 3): every cluster's cell corners, instead of
    `grid`'s (the tuner's probe searches clusters of several grids at once, `probe`).

    **Returns:** ``(InitialCuts, stats)`` (`stats` of the search).
    """
    from .._cuts import search

    k = clustering.num_clusters
    sel = np.arange(k) if searched is None else np.flatnonzero(searched)
    roots = np.asarray(tree.roots, np.int32)
    size = np.full(k, len(roots), np.int32)
    steps = np.zeros(k, np.int32)
    stats: dict = {}
    rows = np.zeros((0, 1), np.int32)
    if len(sel):
        reps = points.subset(clustering.representative[sel])
        box = (grid.corners(clustering.cell[sel]) if corners is None else corners[sel]).astype(np.float32)
        res = search(tree, lights, reps, materials, _no_visibility,
                     error_ratio=error_ratio * THRESHOLD_SCALE,
                     max_cut=max_cut, bound_fn=cell_corner_bound, use_visibility=False,
                     point_extra=box, return_cut="nodes", progress=progress)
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
