"""Merging sibling pairs back into their parent: the samples' needed cuts (`prune=True`) and the
progressive coarsening of `coarsen="waves"` (docs/design.md §4, step 5)."""

from __future__ import annotations

import numpy as np

from .._config import njit
from .counts import node_bounds_at
from .initial import InitialCuts, _pack_rows, _replace_rows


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
    from .._radiometry import LUMA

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


def _coarsen_after_wave(tree, lights, points, materials, cuts: InitialCuts, cluster, idx,
                        radiance, error_ratio):
    """Progressive coarsening after a wave (points `idx` with final estimates `radiance`).

    For each cluster with points in the wave, the parents both of whose children lie in its cut
    are evaluated at every point of the wave (ordinary bounds); a pair is merged into its parent
    when the parent met the criterion ``E_parent(x) <= error_ratio * Y(estimate(x))`` at all of
    them. Returns the new `InitialCuts` (steps: the parent evaluations, added to the cluster) and
    the number of merges.
    """
    from .._radiometry import LUMA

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
