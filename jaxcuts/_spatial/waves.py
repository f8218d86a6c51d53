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


def _width_groups(size: np.ndarray, max_cut: int) -> list[tuple[int, np.ndarray]]:
    """The frontier groups of one wave: ``(width, positions)`` per group, from the start cuts'
    sizes, the narrowest first.

    A group pads its start rows to one width (a power of two, at least 8). The search runs its
    points in pools of growing capacity (`jaxcuts._cuts._capacities`, from twice the width), and
    one call takes every group: a wider group's points join the narrower ones' at its own first
    capacity, so the passes from there on are shared (`jaxcuts._cuts._rounds`). Widths whose
    first capacity is the same would start in separate series of passes, so they are one group,
    padded to the widest (padding costs the frontier's memory, not its work: empty slots are not
    evaluated).
    """
    from .._cuts import _capacities

    width = np.maximum(8, 1 << np.ceil(np.log2(np.maximum(size, 1))).astype(np.int64))
    groups: dict[int, tuple[int, list]] = {}
    for wdt in np.unique(width):
        first = _capacities(int(wdt), max_cut)[0]
        _, sels = groups.get(first, (0, []))
        groups[first] = (int(wdt), sels + [np.nonzero(width == wdt)[0]])
    return [(wdt, np.concatenate(sels)) for wdt, sels in groups.values()]


def _search_from_cuts(tree, lights, points, materials, visibility_fn, idx, cuts: InitialCuts,
                      cluster, *, error_ratio, max_cut, over_split: bool, keep_cuts: bool,
                      progress: bool, acc: dict):
    """Per-point searches of the points `idx`, each from its cluster's cut (docs/design.md §4.4).
    `over_split`: count both over-splits (`over_split_counts`); `keep_cuts`: return the final
    cuts, as ``(point ids, cuts)`` per call.

    Points are grouped by the width of their frontier (powers of two, `_width_groups`) so that
    the frontiers are not padded to the widest cut of the image, and the groups share one `search`
    call (`_search_calls`: a list of frontiers, one per width). The calls (parts of bounded memory,
    or one per thread) run concurrently on `jaxcuts._embree.num_threads` threads, the largest
    first: a call too small for the search's own split would otherwise leave a core idle. A
    point's cut depends on no other point, so the result does not depend on the threads.
    Returns per-point arrays for `idx`.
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
        sel = np.concatenate([g for _, g in task])
        # only each group's `wdt` columns are gathered (a row holds at most `wdt` nodes,
        # packed to the left): a gather of the full width (up to `max_cut`) was 5.7 % of a
        # warm temple render at 640x480
        starts = []
        for wdt, g in task:
            rows = cuts.cut[:, :wdt][cid[g]]
            if rows.shape[1] < wdt:
                rows = np.pad(rows, ((0, 0), (0, wdt - rows.shape[1])), constant_values=-1)
            starts.append(rows)
        pts = points.subset(idx[sel])
        res = search(tree, lights, pts, materials, visibility_fn, error_ratio=error_ratio,
                     max_cut=max_cut, initial_frontier=starts,
                     return_cut="nodes" if keep_cuts or over_split else False,
                     progress=progress, threads=1)
        for k in ("radiance", "cut_size", "search_steps", "shadow_rays", "error_bound"):
            out[k][sel] = getattr(res, k)
        t_over = 0.0
        if over_split:
            t0 = time.perf_counter()
            a = 0
            for (_, g), rows in zip(task, starts):
                b = a + len(g)
                paper, every = over_split_counts(tree, lights, points.subset(idx[g]), materials,
                                                 res.cut[a:b], res.radiance[a:b], error_ratio,
                                                 start=rows, every=True)
                out["over_split"][g] = paper
                out["over_split_all"][g] = every
                a = b
            t_over = time.perf_counter() - t0
        part = (idx[sel], res.cut) if keep_cuts else None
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


def _search_calls(size: np.ndarray, threads: int, max_cut: int) -> list[list[tuple[int, np.ndarray]]]:
    """The search calls of a wave, the largest first, each a list of ``(width, positions)``
    groups (`_width_groups` of the start cuts' sizes), which one `search` takes as one series of
    passes (`jaxcuts._cuts._rounds`). Each call holds at most 2^23 frontier slots (at least 4,096
    points) and, with several threads, the calls are cut in a part per thread where they are large
    enough, each part a share of every group."""
    from .._cuts import PARALLEL_MIN_POINTS

    calls: list[list] = [[]]
    slots = 0
    for wdt, group_sel in _width_groups(size, max_cut):
        # bounded memory: the final cuts and the over-split count hold (points, max cut) arrays
        # (int64 temporaries)
        step = max(4096, (1 << 23) // int(wdt))
        for a in range(0, len(group_sel), step):
            piece = group_sel[a:a + step]
            if calls[-1] and slots + len(piece) * int(wdt) > max(1 << 23, 4096 * int(wdt)):
                calls.append([])
                slots = 0
            calls[-1].append((int(wdt), piece))
            slots += len(piece) * int(wdt)
    tasks = []
    for call in calls:
        n = sum(len(g) for _, g in call)
        parts = max(1, min(threads, n // PARALLEL_MIN_POINTS)) if threads > 1 else 1
        for j in range(parts):
            task = [(wdt, np.array_split(g, parts)[j]) for wdt, g in call]
            task = [(wdt, g) for wdt, g in task if len(g)]
            if task:
                tasks.append(task)
    tasks.sort(key=lambda t: -sum(len(g) * wdt for wdt, g in t))  # the largest first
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
