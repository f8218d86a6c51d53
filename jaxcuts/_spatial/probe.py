"""`probe`: a spatial render's work at many settings, counted on samples of their clusters.

The tuner (`jaxcuts._tune`, docs/design.md §10) ranks settings of `grid_res` and `angle_deg`
without rendering them. What a setting's render costs is its counts: search steps and shadow
rays a point (which need searches), clusters, samples, later points and fallback points (which
the clustering alone gives, for all the points, in milliseconds). The probe gets the first two
from the method's own stages run on a small sample, every setting's sample in the same search
calls (one series of passes for all of them, as a render's parts share theirs):

1. **Clusters, exactly**: every setting's grid and clustering of all the points (`make_grid`,
   `cluster_points`), and its first waves' sizes as `assign_waves` makes them
   (`first_wave_sizes`).
2. **Anchors**: one random order of the points, the same for every setting (common random
   numbers: the settings are compared on the same parts of the image). A setting takes anchors
   in that order, and the cluster of each, until its sampled clusters hold `budget` points to
   search (at least `min_anchors` anchors, at most `lc_points`). An anchor drawn uniformly lands
   in a cluster with probability proportional to its size, so the mean over the anchors of their
   clusters' work *per point* is an unbiased estimate of the render's work per point.
3. **The sampled clusters' work, as the render does it**: the representatives' initial cuts
   (`initial_cuts`, each with its own grid's cell corners), the first wave (the samples, from
   their cluster's cut), the local meets (`_local_meets`) and the searches of at most `later`
   of the later points each (their mean counts for all the cluster's later points: a later
   point's search depends on the samples only). An anchor in a small cluster (the fallback)
   counts its own search from the roots, which is what such points do. A cluster that several
   settings share (the same points in a cell of the same grid) is searched once.
4. **Lightcuts**: searches from the roots at the first `lc_points` points of the order (the
   anchors among them): Lightcuts' steps and rays a point. A setting's estimate is the ratio of
   its anchors' work to Lightcuts' at the same anchors times Lightcuts' mean (a ratio estimator:
   the two works go together where the anchors fell).

With every point an anchor and `later=None` the probe's counts are the render's exactly
(tests/test_tune.py).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from .driver import first_wave_sizes, searched_clusters
from .grid import Clustering, cluster_points, make_grid
from .initial import InitialCuts, initial_cuts
from .meets import _local_meets
from .waves import _search_from_cuts, _spread_rank


@dataclasses.dataclass
class ProbeSetting:
    """One setting's counts: exact (`clusters` searched, `samples`, `later`, `fallback` points,
    `points`) and estimated per point (`steps`, the initial cuts' share included, and `rays`),
    with the `anchors` and sampled `clusters_sampled` / `points_sampled` behind the estimate."""

    grid_res: int
    angle_deg: float
    points: int
    clusters: int
    samples: int
    later: int
    fallback: int
    steps: float
    rays: float
    anchors: int
    clusters_sampled: int
    points_sampled: int


@dataclasses.dataclass
class ProbeResult:
    """`settings`: a `ProbeSetting` each; `lightcuts_steps`, `lightcuts_rays`: Lightcuts' steps and
    rays a point (`lightcuts_points` of them searched); `stats`: the searches' stage times and
    passes, ``time_clustering_s`` and ``time_probe_s``."""

    settings: list
    lightcuts_steps: float
    lightcuts_rays: float
    lightcuts_points: int
    stats: dict


def _members_of(cluster: np.ndarray, which: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The points of the clusters `which` (sorted), cluster after cluster, each in scan order, and
    where each cluster's run begins ``(len(which) + 1,)``."""
    sel = np.flatnonzero(np.isin(cluster, which))
    sel = sel[np.argsort(cluster[sel], kind="stable")]
    bounds = np.concatenate([[0], np.searchsorted(cluster[sel], which, side="right")])
    return sel, bounds


def setting_counts(points, materials, bbox, grid_res: int, angle_deg: float) -> dict:
    """The exact counts of a setting, from its clustering alone: ``points``, searched ``clusters``,
    ``samples`` (first-wave points of the searched clusters), ``later`` and ``fallback`` points."""
    cl = cluster_points(make_grid(bbox, int(grid_res)).cell_of(points.position), points.normal,
                        materials.group[points.material], float(angle_deg))
    return _counts(cl)


def _counts(cl: Clustering) -> dict:
    n = len(cl.cluster)
    searched = searched_clusters(cl)
    fallback = int(cl.size[~searched].sum())
    samples = int(first_wave_sizes(cl.size[searched]).sum())
    return dict(points=n, clusters=int(searched.sum()), samples=samples, later=n - samples - fallback,
                fallback=fallback)


def probe(tree, lights, points, materials, visibility_fn, bbox, settings, *, error_ratio: float = 0.02,
          max_cut: int = 1000, budget: int = 3000, min_anchors: int = 100, later: int | None = 8,
          lc_points: int = 2048, anchors: np.ndarray | None = None, seed: int = 0) -> ProbeResult:
    """Count the spatial method's work at every ``(grid_res, angle_deg)`` of `settings` (module
    docstring) and Lightcuts'.

    **Arguments:** the search problem as `spatial_search` takes it; `settings`: pairs; `budget`:
    sampled points a setting (first waves and later points searched) at least, and at least
    `min_anchors` anchors; `later`: later points searched a sampled cluster (None: all);
    `lc_points`: points searched from the roots for Lightcuts' counts; `anchors`: the anchor order
    (default: a random permutation of the points by `seed`).

    **Returns:** a `ProbeResult`.
    """
    t_start = time.perf_counter()
    n = len(points)
    rng = np.random.default_rng(seed)
    order_all = rng.permutation(n) if anchors is None else np.asarray(anchors, np.int64)
    lc_idx = order_all[:min(lc_points, n)]  # Lightcuts' points; a setting's anchors are a prefix
    weights = rng.integers(0, 2 ** 63, size=n, dtype=np.uint64)  # a cluster's key: its members' sum
    group = materials.group[points.material]
    grids = {}
    chosen = [_sampled(cl_g, later, budget, min_anchors, lc_idx, weights, rng)
              for cl_g in _clusterings(points, group, bbox, settings, grids)]
    t_cluster = time.perf_counter() - t_start

    # the combined problem: the sampled clusters (each once: settings that share a cluster, the
    # same points in a cell of the same grid, search it once), then Lightcuts' points
    seen = {}
    parts, corners, rep_pos, n_later = [], [], [], []
    off = 0
    for ch in chosen:
        ch["combined"] = np.empty(len(ch["sampled"]), np.int64)
        for i, key in enumerate(ch["keys"]):
            j = seen.setdefault(key, len(seen))
            ch["combined"][i] = j
            if j < len(parts):
                continue
            first, lp = ch["firsts"][i], ch["picks"][i]
            c = ch["sampled"][i]
            parts.append((first, lp))
            rep_pos.append(off + int(np.searchsorted(first, ch["cl"].representative[c])))
            corners.append(grids[ch["setting"][0]].corners(ch["cl"].cell[c:c + 1])[0])
            n_later.append(int(ch["cl"].size[c] - len(first)))
            off += len(first) + len(lp)
    kc = len(parts)
    len0 = np.array([len(f) for f, _ in parts], np.int64)
    len1 = np.array([len(lp) for _, lp in parts], np.int64)
    pt = np.concatenate([x for part in parts for x in part] + [lc_idx]).astype(np.int64)
    cluster = np.concatenate([np.repeat(np.arange(kc), len0 + len1), np.full(len(lc_idx), kc)]).astype(np.int64)
    wave = np.concatenate([np.repeat(np.tile([0, 1], kc), np.stack([len0, len1], 1).ravel()),
                           np.zeros(len(lc_idx), np.int64)]).astype(np.int64)
    sub = points.subset(pt)
    acc: dict = {}
    t0 = time.perf_counter()
    if kc:
        comb = Clustering(cluster=cluster[:off].astype(np.int32), representative=np.array(rep_pos, np.int64),
                          cell=np.zeros(kc, np.int64), size=len0 + len1, rounds=0)
        init, st0 = initial_cuts(tree, lights, sub, materials, None, comb, error_ratio=error_ratio,
                                 max_cut=max_cut, corners=np.array(corners, np.float64))
        acc["initial_passes"] = int(st0.get("passes", 0))
    else:
        init = InitialCuts(np.zeros((0, 1), np.int32), np.zeros(0, np.int32), np.zeros(0, np.int32))
    t_init = time.perf_counter() - t0
    roots = np.asarray(tree.roots, np.int32)
    rows = np.full((kc + 1, max(init.cut.shape[1], len(roots))), -1, np.int32)
    rows[:kc, :init.cut.shape[1]] = init.cut
    rows[kc, :len(roots)] = roots
    cuts = InitialCuts(rows, np.concatenate([init.size, [len(roots)]]).astype(np.int32),
                       np.concatenate([init.steps, [0]]).astype(np.int32))
    kw = dict(error_ratio=error_ratio, max_cut=max_cut, over_split=False, progress=False, acc=acc)
    steps = np.zeros(len(pt), np.float64)
    rays = np.zeros(len(pt), np.float64)
    idx0 = np.flatnonzero(wave == 0)  # the samples and Lightcuts' points
    out0, found = _search_from_cuts(tree, lights, sub, materials, visibility_fn, idx0, cuts, cluster,
                                    keep_cuts=True, **kw)
    steps[idx0] = out0["search_steps"]
    rays[idx0] = out0["shadow_rays"]
    idx1 = np.flatnonzero(wave == 1)  # the later points, from the local meets of the samples
    if len(idx1):
        samples = idx0[idx0 < off]
        where = np.full(len(pt), -1, np.int64)
        where[samples] = np.arange(len(samples))
        sample_cut = np.full((len(samples), max(c.shape[1] for _, c in found)), -1, np.int32)
        for ids, c in found:
            ok = where[ids] >= 0
            sample_cut[where[ids[ok]], :c.shape[1]] = c[ok]
        mrows, grp, _ = _local_meets(tree, sub.position, cluster, idx1, samples, sample_cut)
        of = np.zeros(len(pt), np.int64)
        of[idx1] = grp
        starts = InitialCuts(mrows, (mrows >= 0).sum(1).astype(np.int32), np.zeros(len(mrows), np.int32))
        out1, _ = _search_from_cuts(tree, lights, sub, materials, visibility_fn, idx1, starts, of,
                                    keep_cuts=False, **kw)
        steps[idx1] = out1["search_steps"]
        rays[idx1] = out1["shadow_rays"]

    # each combined cluster's work a point: its representative's initial cut, its samples', and
    # its later points' as the mean of those searched
    lc_steps = float(steps[off:].mean()) if n else 0.0
    lc_rays = float(rays[off:].mean()) if n else 0.0
    per = []
    for work, extra in ((steps, init.steps.astype(np.float64)), (rays, np.zeros(kc))):
        s0 = np.bincount(cluster[:off][wave[:off] == 0], work[:off][wave[:off] == 0], minlength=kc)
        s1 = np.bincount(cluster[:off][wave[:off] == 1], work[:off][wave[:off] == 1], minlength=kc)
        later_mean = np.divide(s1, len1, out=np.zeros(kc), where=len1 > 0)
        per.append((extra + s0 + np.array(n_later, np.float64) * later_mean)
                   / np.maximum(len0 + np.array(n_later), 1))
    lc_at = []  # Lightcuts' steps and rays at its points (so at every anchor), by point
    for work in (steps, rays):
        lc_at.append(np.zeros(n))
        lc_at[-1][pt[off:]] = work[off:]
    out = []
    for ch in chosen:
        cl, used = ch["cl"], ch["used"]
        cid = cl.cluster[used]
        fb = ~ch["searched"][cid]  # the fallback's anchors: their own Lightcuts search
        jmap = np.zeros(cl.num_clusters, np.int64)
        jmap[ch["sampled"]] = ch["combined"]
        est = []
        for lc_work, lc_mean, pc in zip(lc_at, (lc_steps, lc_rays), per):
            at = lc_work[used]
            val = np.where(fb, at, pc[jmap[cid]] if kc else 0.0)
            # the ratio to Lightcuts' work at the same anchors, times Lightcuts' work a point: a
            # setting's work goes with Lightcuts' where the anchors fell, so the estimate's
            # variance is the ratio's, not the work's
            est.append(float(val.sum() / max(at.sum(), 1e-30) * lc_mean))
        out.append(ProbeSetting(grid_res=ch["setting"][0], angle_deg=ch["setting"][1], **_counts(cl),
                                steps=est[0], rays=est[1], anchors=len(used),
                                clusters_sampled=len(ch["sampled"]),
                                points_sampled=int((len0 + len1)[np.unique(ch["combined"])].sum())))
    stats = dict(acc, time_clustering_s=t_cluster, time_initial_cuts_s=t_init,
                 time_probe_s=time.perf_counter() - t_start, points_searched=int(len(pt)),
                 representatives=int(kc))
    return ProbeResult(settings=out, lightcuts_steps=lc_steps, lightcuts_rays=lc_rays,
                       lightcuts_points=int(len(lc_idx)), stats=stats)


def _clusterings(points, group, bbox, settings, grids: dict):
    """``((grid_res, angle_deg), clustering)`` of every setting (the grids kept in `grids`)."""
    cells = {}
    for g, a in settings:
        g, a = int(g), float(a)
        if g not in cells:
            grids[g] = make_grid(bbox, g)
            cells[g] = grids[g].cell_of(points.position)
        yield (g, a), cluster_points(cells[g], points.normal, group, a)


def _sampled(setting_cl, later, budget, min_anchors, lc_idx, weights, rng) -> dict:
    """A setting's anchors (a prefix of `lc_idx` until `budget` sampled points, at least
    `min_anchors`), its sampled clusters, their first waves as `assign_waves` makes them, the
    later points searched (at most `later` each, at random) and every sampled cluster's key."""
    (g, a), cl = setting_cl
    searched = searched_clusters(cl)
    n0 = np.where(searched, first_wave_sizes(cl.size), 0)
    n1 = cl.size - n0
    cost = np.where(searched, n0 + (n1 if later is None else np.minimum(n1, later)), 0)
    cid = cl.cluster[lc_idx]  # the first time each cluster is met counts its cost
    first_seen = np.zeros(len(cid), bool)
    first_seen[np.unique(cid, return_index=True)[1]] = True
    spent = np.cumsum(np.where(first_seen, cost[cid], 0))
    m = min(max(int(np.searchsorted(spent, budget)) + 1, min_anchors), len(cid))
    used = lc_idx[:m]
    sampled = np.unique(cid[:m][searched[cid[:m]]])
    mem, bounds = _members_of(cl.cluster, sampled)
    counts = np.diff(bounds)
    which = np.repeat(np.arange(len(sampled)), counts)
    k = n0[sampled][which]
    rank = _spread_rank(np.arange(len(mem)) - bounds[:-1][which], np.repeat(counts, counts), which, k)
    sample = rank < k  # the first waves, in scan order as the render's samples are
    rest = np.flatnonzero(~sample)
    if later is not None:  # `later` later points of each cluster, at random, in scan order
        order = np.lexsort((rng.random(len(rest)), which[rest]))
        start = np.searchsorted(which[rest][order], np.arange(len(sampled)))
        keep = np.arange(len(rest)) - start[which[rest][order]] < later
        rest = np.sort(rest[order][keep])
    first_of = np.split(mem[sample], np.cumsum(np.bincount(which[sample], minlength=len(sampled)))[:-1])
    later_of = np.split(mem[rest], np.cumsum(np.bincount(which[rest], minlength=len(sampled)))[:-1])
    sums = np.add.reduceat(weights[mem], bounds[:-1]) if len(mem) else np.zeros(0, np.uint64)
    keys = [(g, int(c), int(h)) for c, h in zip(counts, sums)]
    return dict(setting=(g, a), cl=cl, searched=searched, used=used, sampled=sampled, firsts=first_of,
                picks=later_of, keys=keys)
