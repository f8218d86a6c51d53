"""Ordinary bounds of given nodes at given points, and the over-split counts (docs/design.md §4,
step 4), a statistic."""

from __future__ import annotations

import numpy as np

from .._config import njit


def node_bounds_at(tree, lights, points, materials, nodes: np.ndarray, *, tile: int | None = None):
    """Ordinary error bounds (luminance) of the nodes ``nodes[i, :]`` at shading point `i`.

    `nodes` is `(n, K)` int, -1 for none (bound 0). Only the filled (point, node) pairs are
    evaluated, as flat lists of one fixed length `tile` (default: the search's large pair chunk),
    by the search's initial-frontier kernel (`jaxcuts._cuts._evaluate_frontier`) with the
    search's own static arguments, so that it reuses the search's compiled kernel (its shadow rays
    are not read). Used for the over-split counts.
    """
    from .._cuts import PAIR_CALL, _evaluate_frontier, _pack_points, _pad_rows, tree_arrays
    from .._lights import ORIENTED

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
                                     _pad_rows(packed[r[s:e]], tile).T, None, np.float32(0),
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
    from .._radiometry import LUMA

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
