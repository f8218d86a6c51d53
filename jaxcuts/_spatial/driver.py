"""`spatial_search`: the paper's algorithm as a driver over named stages (docs/design.md §4).

grid -> clusters (`make_grid`, `cluster_points`) -> waves (`assign_waves`) -> initial cuts at the
representatives (`representative_cuts`) -> per wave: start cuts (`wave_starts`: the cluster's
cut, or the local meets of the samples) and the searches (`search_wave`); after every wave but
the last, its points become samples (`wave_samples`, pruned with `prune`) and the clusters' cuts
are updated (`update_cluster_cuts`) -> statistics and the result (`finish`).

Every stage takes and returns named values (`SearchProblem`, `SpatialSettings`, `Waves`, `Starts`,
`WaveState`), so a test can call it alone (tests/test_spatial_stages.py).
"""

from __future__ import annotations

import dataclasses
import time
from typing import NamedTuple

import numpy as np

from .._options import check_float, check_int
from .grid import Clustering, Grid, cluster_points, make_grid
from .initial import InitialCuts, initial_cuts
from .meets import BUDGET_MIN_SAMPLES, _local_meets, _refine_after_wave
from .method import (COARSEN_MODES, DEFAULT_COARSEN, DEFAULT_LOCAL, DEFAULT_LOCAL_BUDGET,
                     DEFAULT_MIN_CLUSTER, DEFAULT_PRUNE, DEFAULT_QUORUM, DEFAULT_SAMPLE_SHARE,
                     DEFAULT_THRESHOLD_SCALE, DEFAULT_WAVES)
from .prune import _coarsen_after_wave, _prune_parts
from .waves import _add_stats, _parse_waves, _search_from_cuts, _spread_rank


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


class SearchProblem(NamedTuple):
    """What every search of the method shares: the tree and its `lights`, the shading `points`,
    the `materials`, the shadow rays, the Lightcuts criterion, and what the caller asks for."""

    tree: object
    lights: object
    points: object
    materials: object
    visibility_fn: object
    error_ratio: float = 0.02
    max_cut: int = 1000
    over_split: bool = False
    return_cut: bool = False
    progress: bool = False


class SpatialSettings(NamedTuple):
    """The method's options with their defaults filled in and checked (`resolve_settings`);
    `waves` is parsed (None with ``coarsen="none"``), `local_budget` None when off."""

    coarsen: str
    waves: tuple | None
    spread: bool
    split_fraction: float
    quorum: float
    threshold_scale: float
    local: int
    sample_share: float
    prune: bool
    local_budget: float | None
    min_cluster: int


def _or(value, default, kind):
    return default if value is None else kind(value)


def resolve_settings(coarsen=None, waves=None, spread=None, split_fraction=None, quorum=None,
                     local=None, threshold_scale=None, sample_share=None, prune=None,
                     local_budget=None, min_cluster=None) -> SpatialSettings:
    """The options of `spatial_search` (None: the `DEFAULT_*`), checked with the checkers of
    `SpatialOptions` (a `SceneError`, a `ValueError`, names the option). `waves` defaults to
    `DEFAULT_WAVES` with ``"refine"``, else ``(1, 3)``; `spread` to whether `coarsen` is
    ``"refine"``."""
    from .._cuts import SPLIT_FRACTION

    coarsen = DEFAULT_COARSEN if coarsen is None else coarsen
    if waves is None:
        waves = DEFAULT_WAVES if coarsen == "refine" else (1, 3)
    if coarsen not in COARSEN_MODES:
        raise ValueError(f"coarsen: expected one of {COARSEN_MODES}, got {coarsen!r}")
    # numpy scalars are converted first, as before
    ts = check_float("threshold_scale", _or(threshold_scale, DEFAULT_THRESHOLD_SCALE, float), 1.0, 1e30)
    budget = check_float("local_budget", _or(local_budget, DEFAULT_LOCAL_BUDGET, float), 0.0, 1e30)
    share = check_float("sample_share", _or(sample_share, DEFAULT_SAMPLE_SHARE, float), 0.0, 1.0,
                        open_lo=True)
    nloc = check_int("local", _or(local, DEFAULT_LOCAL, int), 0)
    q = check_float("quorum", _or(quorum, DEFAULT_QUORUM, float), 0.0, 1.0, open_lo=True)
    min_cl = check_int("min_cluster", _or(min_cluster, DEFAULT_MIN_CLUSTER, int), 0)
    return SpatialSettings(
        coarsen=coarsen, waves=_parse_waves(waves) if coarsen in ("waves", "refine") else None,
        spread=(coarsen == "refine") if spread is None else bool(spread),
        split_fraction=SPLIT_FRACTION if split_fraction is None else float(split_fraction),
        quorum=q, threshold_scale=ts, local=nloc, sample_share=share,
        prune=DEFAULT_PRUNE if prune is None else bool(prune), local_budget=budget or None,
        min_cluster=min_cl)


class Waves(NamedTuple):
    """The wave of every point (`wave` (n,) int64), which points fall back to Lightcuts
    (`fallback` (n,) bool: their cluster is too small) and which clusters' representatives are
    searched (`searched` (k,) bool)."""

    wave: np.ndarray
    fallback: np.ndarray
    searched: np.ndarray


def assign_waves(clustering: Clustering, s: SpatialSettings) -> Waves:
    """Each point's wave, from its rank in its cluster's scan order: the first wave (the samples,
    ``ceil(sample_share * size)`` points, at least the samples a meet takes and at most
    ``waves[0]``), spread over the cluster with `spread`, then the later sizes, the rest last.
    The points of clusters under `min_cluster` go in the first wave and are not samples."""
    n = len(clustering.cluster)
    order = np.argsort(clustering.cluster, kind="stable")
    first = np.concatenate([[0], np.cumsum(clustering.size)[:-1]]).astype(np.int64)
    rank = np.empty(n, np.int64)
    rank[order] = np.arange(n) - first[clustering.cluster[order]]
    if s.waves is not None:
        sizes = s.waves
        csize = clustering.size[clustering.cluster]
        # at least the samples a later point's meet takes (with a budget: `BUDGET_MIN_SAMPLES`;
        # a cluster with fewer samples uses all of them)
        floor = (min(BUDGET_MIN_SAMPLES, s.local) if s.local_budget is not None and s.local
                 else (s.local or 1))
        first = np.clip(np.ceil(s.sample_share * csize), min(floor, sizes[0]), sizes[0]).astype(np.int64)
        if s.spread and clustering.num_clusters:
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
    searched = clustering.size >= s.min_cluster
    fallback = ~searched[clustering.cluster] if n else np.zeros(0, bool)
    wave[fallback] = 0
    return Waves(wave, fallback, searched)


def representative_cuts(pb: SearchProblem, s: SpatialSettings, grid: Grid, clustering: Clustering,
                        searched: np.ndarray) -> tuple[InitialCuts, dict]:
    """The initial cut of every cluster (`initial_cuts`: formula (4), unshadowed threshold times
    `threshold_scale`; the roots where the representative is not searched), and its search's
    stats."""
    if not clustering.num_clusters:
        empty = InitialCuts(np.full((0, 1), -1, np.int32), np.zeros(0, np.int32), np.zeros(0, np.int32))
        return empty, {}
    return initial_cuts(pb.tree, pb.lights, pb.points, pb.materials, grid, clustering,
                        error_ratio=pb.error_ratio, max_cut=pb.max_cut,
                        split_fraction=s.split_fraction, threshold_scale=s.threshold_scale,
                        searched=searched, progress=pb.progress)


@dataclasses.dataclass
class WaveState:
    """What the waves build up: the per-point arrays `out` (`radiance`, `cut_size`,
    `search_steps`, `shadow_rays`, `error_bound`, `over_split`, `over_split_all`), `start_size`
    and `prune_steps`; the clusters' current `cuts` and those each wave started from (`used`);
    the samples so far (point ids `samples`, their final cuts `sample_cut`, packed rows); the
    final cuts' parts (``return_cut``); the search stats `acc`, merges and coarsening time."""

    cuts: InitialCuts
    out: dict
    start_size: np.ndarray
    prune_steps: np.ndarray
    samples: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int64))
    sample_cut: np.ndarray = dataclasses.field(default_factory=lambda: np.full((0, 1), -1, np.int32))
    used: list = dataclasses.field(default_factory=list)
    cut_parts: list = dataclasses.field(default_factory=list)
    acc: dict = dataclasses.field(default_factory=dict)
    merges: int = 0
    t_coarsen: float = 0.0
    local_k_mean: float | None = None

    @classmethod
    def start(cls, initial: InitialCuts, n: int) -> WaveState:
        out = dict(radiance=np.zeros((n, 3), np.float32), cut_size=np.zeros(n, np.int32),
                   search_steps=np.zeros(n, np.int32), shadow_rays=np.zeros(n, np.int32),
                   error_bound=np.zeros(n, np.float32), over_split=np.zeros(n, np.int32),
                   over_split_all=np.zeros(n, np.int32))
        return cls(cuts=initial, out=out, start_size=np.zeros(n, np.int32),
                   prune_steps=np.zeros(n, np.int32))


class Starts(NamedTuple):
    """The cuts a wave's points start from: rows `cuts` and the row of every point `of` (n,)."""

    cuts: InitialCuts
    of: np.ndarray


def wave_starts(pb: SearchProblem, s: SpatialSettings, st: WaveState, cluster: np.ndarray,
                idx: np.ndarray, local: bool) -> Starts:
    """The start cuts of the points `idx`: their clusters' current cuts, or with `local` the meet
    of the nearest samples of each (`_local_meets`; its time counts in ``time_coarsen_s``, the
    mean number of samples a meet took in `st.local_k_mean`)."""
    if not (local and len(idx)):
        return Starts(st.cuts, cluster)
    tc = time.perf_counter()
    rows, grp, kp = _local_meets(pb.tree, pb.points.position, cluster, idx, st.samples,
                                 st.sample_cut, s.local, s.quorum, budget=s.local_budget)
    st.local_k_mean = float(kp.sum()) / len(kp)
    of = np.zeros(len(cluster), np.int64)
    of[idx] = grp
    starts = Starts(InitialCuts(rows, (rows >= 0).sum(1).astype(np.int32),
                                np.zeros(len(rows), np.int32)), of)
    st.t_coarsen += time.perf_counter() - tc
    return starts


def search_wave(pb: SearchProblem, s: SpatialSettings, st: WaveState, idx: np.ndarray,
                starts: Starts, keep: bool | str) -> list:
    """The searches of the points `idx` from `starts` (`_search_from_cuts`), written into `st`.
    `keep`: what of the final cuts the calls return (``"bounds"``: cuts and their nodes' bounds,
    for the pruning; ``"nodes"``; False). **Returns:** the calls' ``(ids, cuts, bounds)``."""
    res, parts = _search_from_cuts(pb.tree, pb.lights, pb.points, pb.materials, pb.visibility_fn,
                                   idx, starts.cuts, starts.of, error_ratio=pb.error_ratio,
                                   max_cut=pb.max_cut, split_fraction=s.split_fraction,
                                   over_split=pb.over_split, return_cut=keep,
                                   progress=pb.progress, acc=st.acc)
    if pb.return_cut:
        st.cut_parts.extend(parts)
    st.start_size[idx] = starts.cuts.size[starts.of[idx]]
    for k, v in res.items():
        st.out[k][idx] = v
    return parts


def wave_samples(pb: SearchProblem, s: SpatialSettings, st: WaveState, idx: np.ndarray,
                 fallback: np.ndarray, parts: list, starts: Starts) -> tuple[np.ndarray, np.ndarray]:
    """The wave's points that become samples (not the fallback's) and their final cuts
    ``(len, w)``, with `prune` first reduced to the cuts they needed (`_prune_parts`, its
    evaluations added to their steps); with `local` they join `st.samples` / `st.sample_cut`."""
    if s.prune:  # every part's cuts reduced to the needed cuts where they lie
        parts = _prune_parts(pb.tree, pb.lights, pb.points, pb.materials, parts, st.out["radiance"],
                             pb.error_ratio, starts.cuts, starts.of, st.prune_steps,
                             copy=pb.return_cut)
        st.out["search_steps"][idx] += st.prune_steps[idx]
    idx = idx[~fallback[idx]]
    wave_cut = np.full((len(idx), max([c.shape[1] for _, c, _ in parts] + [1])), -1, np.int32)
    where = np.full(len(pb.points), -1, np.int64)
    where[idx] = np.arange(len(idx))
    for ids, c, _ in parts:
        ok = where[ids] >= 0
        wave_cut[where[ids[ok]], :c.shape[1]] = c[ok]
    if s.local and len(st.samples) == 0:  # the first wave: its cuts as they are
        st.sample_cut, st.samples = wave_cut, idx
    elif s.local:
        wd = max(st.sample_cut.shape[1], wave_cut.shape[1])
        st.sample_cut = np.concatenate([
            np.pad(st.sample_cut, ((0, 0), (0, wd - st.sample_cut.shape[1])), constant_values=-1),
            np.pad(wave_cut, ((0, 0), (0, wd - wave_cut.shape[1])), constant_values=-1)])
        st.samples = np.concatenate([st.samples, idx])
    return idx, wave_cut


def update_cluster_cuts(pb: SearchProblem, s: SpatialSettings, st: WaveState, cluster: np.ndarray,
                        idx: np.ndarray, fallback: np.ndarray, parts: list, starts: Starts):
    """After a wave but the last: ``"refine"``: the samples (`wave_samples`), and the clusters'
    cuts become the meets of their samples' cuts (`_refine_after_wave`; with local meets only a
    record for `cuts_used`, made when the cuts are asked for); ``"waves"``: sibling pairs merged
    where every point of the wave allowed it (`_coarsen_after_wave`). Timed in `st.t_coarsen`."""
    tc = time.perf_counter()
    k = 0
    if s.coarsen == "refine":
        sidx, wave_cut = wave_samples(pb, s, st, idx, fallback, parts, starts)
        if pb.return_cut or not s.local:
            st.cuts, k = _refine_after_wave(pb.tree, st.cuts, cluster, sidx, wave_cut, s.quorum)
    else:
        st.cuts, k = _coarsen_after_wave(pb.tree, pb.lights, pb.points, pb.materials, st.cuts,
                                         cluster, idx, st.out["radiance"][idx], pb.error_ratio)
    st.merges += k
    st.t_coarsen += time.perf_counter() - tc


def finish(pb: SearchProblem, s: SpatialSettings, st: WaveState, grid: Grid,
           clustering: Clustering, initial: InitialCuts, waves: Waves, stats: dict) -> SpatialResult:
    """The statistics (added to `stats`, see `spatial_search`) and the `SpatialResult`."""
    n = len(clustering.cluster)
    if st.local_k_mean is not None:
        stats["local_k_mean"] = st.local_k_mean
    cl_steps = st.cuts.steps if st.used else initial.steps
    stats.update(st.acc)
    stats.update(
        clusters=clustering.num_clusters,
        points_per_cluster_mean=float(n / max(clustering.num_clusters, 1)),
        clustering_rounds=int(clustering.rounds),
        initial_cut_size_mean=float(initial.size.mean()) if len(initial.size) else 0.0,
        initial_cut_steps_mean=float(cl_steps.mean()) if len(cl_steps) else 0.0,
        initial_cut_steps_total=int(cl_steps.sum()),
        coarsen=s.coarsen,
        coarsen_merges=int(st.merges),
        time_coarsen_s=st.t_coarsen,
        grid_cells=int(grid.num_cells),
        grid_shape="x".join(map(str, grid.shape)),
    )
    stats["time_search_s"] = stats.get("time_search_s", 0.0)
    stats["time_visibility_s"] = stats.get("time_visibility_s", 0.0)
    stats["shadow_rays"] = int(st.out["shadow_rays"].sum())
    final_cut = None
    if pb.return_cut:
        width = max([c.shape[1] for _, c, _ in st.cut_parts] + [1])
        final_cut = np.full((n, width), -1, np.int32)
        for ids, c, _ in st.cut_parts:
            final_cut[ids, :c.shape[1]] = c
    out = st.out
    return SpatialResult(radiance=out["radiance"], cut_size=out["cut_size"],
                         search_steps=out["search_steps"], shadow_rays=out["shadow_rays"],
                         error_bound=out["error_bound"],
                         over_split=out["over_split"] if pb.over_split else None,
                         over_split_all=out["over_split_all"] if pb.over_split else None,
                         cluster=clustering.cluster, wave=waves.wave, grid=grid,
                         clustering=clustering, initial=initial, cuts_used=st.used, stats=stats,
                         cut=final_cut, start_size=st.start_size, prune_steps=st.prune_steps)


def spatial_search(tree, lights, points, materials, visibility_fn, bbox, *, error_ratio: float = 0.02,
                   max_cut: int = 1000, grid_res: int = 40, angle_deg: float = 10.0,
                   coarsen: str | None = None, waves=None, spread: bool | None = None,
                   split_fraction: float | None = None, quorum: float | None = None,
                   local: int | None = None, threshold_scale: float | None = None,
                   sample_share: float | None = None, prune: bool | None = None,
                   local_budget: float | None = None, min_cluster: int | None = None,
                   over_split: bool = False, return_cut: bool = False,
                   progress: bool = False, clustering: Clustering | None = None) -> SpatialResult:
    """The paper's cut search for every shading point (docs/design.md §4).

    `tree`, `lights`: the light tree and its lights; `points`: `ShadingPoints` in scan order;
    `materials`: the scene's `MaterialTable`; `visibility_fn(x, n, light_index) -> bool`: shadow
    rays; `bbox`: the scene's box for the grid; `error_ratio`, `max_cut`: the Lightcuts criterion;
    the method's options as in `SpatialOptions` (None: the `DEFAULT_*`); `over_split`: count the
    over-split nodes (``time_over_split_s``); `return_cut`: keep every final cut; `clustering`:
    the points' clusters when already made (`cluster_points` of the same grid and angle: a render
    split into parts clusters once, docs/design.md §8).

    **Returns:** a `SpatialResult`; its `stats`: ``clusters``, ``points_per_cluster_mean``,
    ``clustering_rounds``, ``fallback_points``, ``initial_cut_size_mean`` /
    ``initial_cut_steps_mean`` (per cluster), ``initial_cut_steps_total`` (the representatives'
    searches and the coarsening's parent evaluations), ``coarsen_merges``, ``local_k_mean``,
    ``passes``, and the times ``time_grid_s``, ``time_clustering_s``, ``time_initial_cuts_s``,
    ``time_search_s``, ``time_visibility_s``, ``time_shading_s``, ``compile_s``,
    ``time_coarsen_s``.
    """
    s = resolve_settings(coarsen, waves, spread, split_fraction, quorum, local, threshold_scale,
                         sample_share, prune, local_budget, min_cluster)
    pb = SearchProblem(tree, lights, points, materials, visibility_fn, error_ratio, max_cut,
                       over_split, return_cut, progress)
    t0 = time.perf_counter()
    grid = make_grid(bbox, grid_res)  # 1. the grid
    cell = grid.cell_of(points.position)
    t1 = time.perf_counter()
    if clustering is None:
        clustering = cluster_points(cell, points.normal, materials.group[points.material],
                                    angle_deg)  # 2. clusters (a texture's texels are one material)
    t2 = time.perf_counter()
    stats: dict = dict(time_grid_s=t1 - t0, time_clustering_s=t2 - t1)
    waves_ = assign_waves(clustering, s)  # samples first, small clusters fall back
    stats["fallback_points"] = int(waves_.fallback.sum())
    initial, st0 = representative_cuts(pb, s, grid, clustering, waves_.searched)  # 3. formula (4)
    st = WaveState.start(initial, len(points))
    _add_stats(st.acc, st0, "initial_")
    stats["time_initial_cuts_s"] = time.perf_counter() - t2
    last = int(waves_.wave.max()) if len(points) else -1
    for w in range(last + 1):  # 4.-5. the waves: samples, then the later points
        idx = np.nonzero(waves_.wave == w)[0]
        st.used.append(st.cuts)
        refine_next = s.coarsen == "refine" and w < last
        keep = ("bounds" if s.prune and refine_next
                else ("nodes" if return_cut or refine_next else False))
        starts = wave_starts(pb, s, st, clustering.cluster, idx,
                             bool(s.local) and s.coarsen == "refine" and w > 0)
        parts = search_wave(pb, s, st, idx, starts, keep)
        if w < last:  # the samples' meets (or merges) for the next wave
            update_cluster_cuts(pb, s, st, clustering.cluster, idx, waves_.fallback, parts, starts)
    return finish(pb, s, st, grid, clustering, initial, waves_, stats)
