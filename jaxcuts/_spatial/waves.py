"""The points' searches from their start cuts, in waves (docs/design.md §4, steps 4-5): which
points go in which wave, the search calls of a wave by width, and the searches themselves."""

from __future__ import annotations

import time

import numpy as np

from .counts import over_split_counts
from .initial import InitialCuts


_TIME_KEYS = ("time_search_s", "time_visibility_s", "time_shading_s", "compile_s", "time_overhead_s")


def _add_stats(acc: dict, st: dict, prefix: str = ""):
    for k in _TIME_KEYS + ("passes",):
        if k in st:
            acc[prefix + k] = acc.get(prefix + k, 0) + st[k]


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


def _parse_waves(waves) -> tuple[int, ...]:
    if isinstance(waves, str):
        waves = [int(w) for w in waves.replace(",", " ").split()]
    waves = tuple(int(w) for w in waves)
    if any(w < 1 for w in waves):
        raise ValueError(f"waves: sizes must be positive, got {waves}")
    return waves


def _width_groups(size: np.ndarray, max_cut: int) -> list[tuple[int, np.ndarray]]:
    """The search calls of one wave: ``(width, positions)`` per call, from the start cuts' sizes.

    A call pads its start rows to one width (a power of two, at least 8), and every call is its
    own series of passes, whose fixed cost (kernel dispatch, selection, an Embree batch: about
    3 ms, `jaxcuts._tune.COST_MODEL`) is paid per pass whatever the points in it. So neighbouring
    groups by width are merged, the narrower padded to the wider, while their points fit in one
    pool of the wider capacity: without a queue the merged call takes the passes of its longest
    search, not their sum. Beyond a pool a merge costs more than it saves (the wider pool holds
    fewer rows): on the conference room at 160x120 (one core) the small clusters' 4,668 points
    merged with 2,951 samples into one 512-slot pool took 2.17 s, in their own calls 1.83 s.
    """
    from .._cuts import POOL_SLOTS, _capacities

    width = np.maximum(8, 1 << np.ceil(np.log2(np.maximum(size, 1))).astype(np.int64))
    groups: list[tuple[int, np.ndarray]] = []
    for wdt in np.unique(width):
        sel = np.nonzero(width == wdt)[0]
        if groups:
            _, sel0 = groups[-1]
            rows = POOL_SLOTS // _capacities(int(wdt), max_cut)[0]  # the search's first pool
            if len(sel0) + len(sel) <= rows:
                groups[-1] = (int(wdt), np.concatenate([sel0, sel]))
                continue
        groups.append((int(wdt), sel))
    return groups


def _search_from_cuts(tree, lights, points, materials, visibility_fn, idx, cuts: InitialCuts,
                      cluster, *, error_ratio, max_cut, split_fraction, over_split: bool,
                      return_cut: bool | str, progress: bool, acc: dict):
    """Per-point searches of the points `idx`, each from its cluster's cut (docs/design.md §4.4).
    `over_split`: count both over-splits (`over_split_counts`).

    Points are grouped by the width of their frontier (powers of two, `_width_groups`) so that
    the frontiers of a call are not padded to the widest cut of the image. The groups (a large one split in parts)
    are independent `search` calls of one thread each, run concurrently on
    `jaxcuts._embree.num_threads` threads, the largest first: a group too small for the search's
    own split would otherwise leave a core idle. A point's cut depends on no other point, so the
    result does not depend on the threads. Returns per-point arrays for `idx`.
    """
    from .._cuts import search, tree_arrays
    from .._embree import num_threads

    m = len(idx)
    out = dict(radiance=np.zeros((m, 3), np.float32), cut_size=np.zeros(m, np.int32),
               search_steps=np.zeros(m, np.int32), shadow_rays=np.zeros(m, np.int32),
               error_bound=np.zeros(m, np.float32), over_split=np.zeros(m, np.int32),
               over_split_all=np.zeros(m, np.int32))
    if m == 0:
        return out, []
    cid = cluster[idx]
    threads = num_threads()
    tasks = _search_calls(cuts.size[cid], threads, max_cut)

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
            paper, every = over_split_counts(tree, lights, pts, materials, res.cut, res.radiance,
                                             error_ratio, start=rows, every=True)
            out["over_split"][sel] = paper
            out["over_split_all"][sel] = every
            t_over = time.perf_counter() - t0
        part = (idx[sel], res.cut, res.cut_bound) if return_cut else None
        return res.stats, t_over, part

    t0 = time.perf_counter()
    if threads > 1 and len(tasks) > 1:
        from concurrent.futures import ThreadPoolExecutor

        tree_arrays(tree, lights)  # the cached device arrays, before the threads race for them
        with ThreadPoolExecutor(min(threads, len(tasks))) as pool:
            done = list(pool.map(one, tasks))
    else:
        done = [one(t) for t in tasks]
    _merge_call_stats(acc, done, time.perf_counter() - t0, threads, over_split)
    return out, [part for _, _, part in done if part is not None]


def _search_calls(size: np.ndarray, threads: int, max_cut: int) -> list[tuple[int, np.ndarray]]:
    """The search calls of a wave, ``(width, positions)`` each, the largest first: the width
    groups of the start cuts' sizes (`_width_groups`), each cut in parts of bounded memory and,
    with several threads, in a part per thread where the group is large enough."""
    from .._cuts import PARALLEL_MIN_POINTS

    tasks = []
    for wdt, group_sel in _width_groups(size, max_cut):
        # bounded memory: the final cuts and the over-split count hold (points, max cut) arrays
        # (int64 temporaries), so a call takes at most 2^23 frontier slots' worth of points
        step = max(4096, (1 << 23) // int(wdt))
        if threads > 1:  # parts for every thread where the group is large enough
            parts = max(1, min(threads, len(group_sel) // PARALLEL_MIN_POINTS))
            step = min(step, -(-len(group_sel) // parts))
        tasks += [(int(wdt), group_sel[a:a + step]) for a in range(0, len(group_sel), step)]
    tasks.sort(key=lambda t: -len(t[1]) * t[0])  # the largest first
    return tasks


def _merge_call_stats(acc: dict, done: list, wall: float, threads: int, over_split: bool):
    """Add the calls' ``(stats, over-split seconds, part)`` to `acc`: the stage times as shares of
    the `wall` time, in proportion to the calls' seconds (as `search` does)."""
    busy = sum(st["time_cuts_total_s"] + t_over for st, t_over, _ in done)
    share = wall / busy if busy > 0 and len(done) > 1 and threads > 1 else 1.0
    for st, t_over, _ in done:
        _add_stats(acc, {k: v * share if k in _TIME_KEYS else v for k, v in st.items()})
        if over_split:
            acc["time_over_split_s"] = acc.get("time_over_split_s", 0.0) + t_over * share
