"""`spatial_search`: the paper's algorithm as a driver over named stages (docs/design.md §4).

grid -> clusters (`make_grid`, `cluster_points`) -> waves (`assign_waves`: the samples first, the
small clusters' points beside them, `searched_clusters`) -> initial cuts at the representatives
(`representative_cuts`) -> per wave: start cuts (`wave_starts`: the cluster's cut, or the local
meets of the samples) and the searches (`search_wave`); after the first wave its points become
samples (`wave_samples`, in `update_cluster_cuts`) -> statistics and the result (`finish`).

The search's choices are fixed as measured (docs/design.md §4; docs/experiments.md has what was
tried instead): the clusters' cuts are refined, by the meets of the samples' cuts (with the
representative's cut alone a temple point saved 38.6 % of Lightcuts' steps at 320x240; merging
sibling pairs back into the meets removed almost no over-split), from one wave of samples spread
over each cluster (in scan order the later points over-split by 10-94 nodes), every later point
from the plain meet of its nearest samples (a quorum of 1/2 saved 3 % of the steps for 4.4 times
the over-split), the samples' cuts as they are (pruning them cost 1-6 % of a render and saved
none), and the search's own `SPLIT_FRACTION`. The numbers are the constants below,
`THRESHOLD_SCALE` (`initial`) and `LOCAL`, `LOCAL_BUDGET` (`meets`).

Every stage takes and returns named values (`SearchProblem`, `Waves`, `Starts`, `WaveState`), so a
test can call it alone (tests/test_spatial_stages.py).
"""

from __future__ import annotations

import dataclasses
import time
from typing import NamedTuple

import numpy as np

from .grid import Clustering, Grid, cluster_points, make_grid
from .initial import InitialCuts, initial_cuts
from .meets import _local_meets, _refine_after_wave
from .method import PAPER_GRID_RES
from .waves import _add_stats, _search_from_cuts, _spread_rank

# at most 16 samples a cluster: 8 or 4 left the temple's later points 4.1 or 8.7 over-split nodes
# instead of 2.1 (320x240, docs/design.md §4)
MAX_SAMPLES = 16
# an eighth of a cluster's points as samples: on the conference room (640x480) they fall from
# 14.7 % to 10.9 % of the points, 1.9 steps a point fewer (docs/design.md §4)
SAMPLE_SHARE = 0.125
# at least 4 samples a cluster (or all its points): the conference room's savings need meets of 4
MIN_SAMPLES = 4
# clusters of fewer points search from the roots: +2 to +8 % speed at 320x240 on five scenes, 16
# within noise or slower (docs/experiments.md)
MIN_CLUSTER = 8


@dataclasses.dataclass
class SpatialResult:
    """Everything `spatial_search` computed (numpy), per point and per cluster.

    - per point: `radiance` (n, 3), `cut_size`, `search_steps` (the point's own node evaluations:
      its initial cut evaluated at it plus two per split), `shadow_rays`, `error_bound`,
      `over_split` (or None when not counted), `cluster`, `wave`;
    - `grid`, `clustering`, `initial` (the representatives' cuts, before the meets),
      `cuts_used` (list, one `InitialCuts` per wave: the cuts the wave started from);
    - `cut` (n, w): the final cuts, padded with -1 (``return_cut=True``), else None;
    - `start_size` (n,): the size of the cut each point started from (its cluster's cut of its
      wave, or its own local meet);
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


class Waves(NamedTuple):
    """The wave of every point (`wave` (n,) int64), which points fall back to Lightcuts
    (`fallback` (n,) bool: their cluster is too small) and which clusters' representatives are
    searched (`searched` (k,) bool)."""

    wave: np.ndarray
    fallback: np.ndarray
    searched: np.ndarray


def searched_clusters(clustering: Clustering) -> np.ndarray:
    """The fallback: which clusters search their representative, ``(k,)`` bool. The points of the
    others -- clusters of fewer than `MIN_CLUSTER` points, where the representative's search and
    the samples would cost about what the later points save -- start from the tree's roots, as
    Lightcuts does, in the first wave's calls, and are never samples."""
    return clustering.size >= MIN_CLUSTER


def first_wave_sizes(size: np.ndarray) -> np.ndarray:
    """The first wave of searched clusters of `size` points: ``ceil(SAMPLE_SHARE * size)``, at
    least `MIN_SAMPLES`, at most `MAX_SAMPLES` and at most the cluster."""
    size = np.asarray(size, np.int64)
    return np.minimum(np.clip(np.ceil(SAMPLE_SHARE * size), MIN_SAMPLES, MAX_SAMPLES).astype(np.int64), size)


def assign_waves(clustering: Clustering) -> Waves:
    """Each point's wave, from its rank in its cluster's scan order: the first wave (the samples,
    ``ceil(SAMPLE_SHARE * size)`` points, at least `MIN_SAMPLES` and at most `MAX_SAMPLES`, or the
    whole cluster) spread over the cluster (`_spread_rank`), then the rest. The points of the
    clusters `searched_clusters` leaves out go in the first wave and are not samples."""
    n = len(clustering.cluster)
    order = np.argsort(clustering.cluster, kind="stable")
    first = np.concatenate([[0], np.cumsum(clustering.size)[:-1]]).astype(np.int64)
    rank = np.empty(n, np.int64)
    rank[order] = np.arange(n) - first[clustering.cluster[order]]
    csize = clustering.size[clustering.cluster]
    first = first_wave_sizes(csize)
    if clustering.num_clusters:
        rank = _spread_rank(rank, csize, clustering.cluster, first)
    wave = (rank >= first).astype(np.int64)
    searched = searched_clusters(clustering)
    fallback = ~searched[clustering.cluster] if n else np.zeros(0, bool)
    wave[fallback] = 0  # full searches like the samples', in the same calls (`_width_groups`)
    return Waves(wave, fallback, searched)


def representative_cuts(pb: SearchProblem, grid: Grid, clustering: Clustering,
                        searched: np.ndarray) -> tuple[InitialCuts, dict]:
    """The initial cut of every cluster (`initial_cuts`: formula (4), unshadowed threshold times
    `THRESHOLD_SCALE`; the roots where the representative is not searched), and its search's
    stats."""
    if not clustering.num_clusters:
        empty = InitialCuts(np.full((0, 1), -1, np.int32), np.zeros(0, np.int32), np.zeros(0, np.int32))
        return empty, {}
    return initial_cuts(pb.tree, pb.lights, pb.points, pb.materials, grid, clustering,
                        error_ratio=pb.error_ratio, max_cut=pb.max_cut, searched=searched,
                        progress=pb.progress)


@dataclasses.dataclass
class WaveState:
    """What the waves build up: the per-point arrays `out` (`radiance`, `cut_size`,
    `search_steps`, `shadow_rays`, `error_bound`, `over_split`, `over_split_all`) and
    `start_size`; the clusters' current `cuts` and those each wave started from (`used`); the
    samples (point ids `samples`, their final cuts `sample_cut`, packed rows); the final cuts'
    parts (``return_cut``); the search stats `acc`, the clusters the meets changed (`merges`) and
    the meets' time."""

    cuts: InitialCuts
    out: dict
    start_size: np.ndarray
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
        return cls(cuts=initial, out=out, start_size=np.zeros(n, np.int32))


class Starts(NamedTuple):
    """The cuts a wave's points start from: rows `cuts` and the row of every point `of` (n,)."""

    cuts: InitialCuts
    of: np.ndarray


def wave_starts(pb: SearchProblem, st: WaveState, cluster: np.ndarray, idx: np.ndarray,
                local: bool) -> Starts:
    """The start cuts of the points `idx`: their clusters' current cuts, or with `local` (the
    points after the samples) the meet of the nearest samples of each (`_local_meets`; its time
    counts in ``time_coarsen_s``, the mean number of samples a meet took in `st.local_k_mean`)."""
    if not (local and len(idx)):
        return Starts(st.cuts, cluster)
    tc = time.perf_counter()
    rows, grp, kp = _local_meets(pb.tree, pb.points.position, cluster, idx, st.samples,
                                 st.sample_cut)
    st.local_k_mean = float(kp.sum()) / len(kp)
    of = np.zeros(len(cluster), np.int64)
    of[idx] = grp
    starts = Starts(InitialCuts(rows, (rows >= 0).sum(1).astype(np.int32),
                                np.zeros(len(rows), np.int32)), of)
    st.t_coarsen += time.perf_counter() - tc
    return starts


def search_wave(pb: SearchProblem, st: WaveState, idx: np.ndarray, starts: Starts,
                keep: bool) -> list:
    """The searches of the points `idx` from `starts` (`_search_from_cuts`), written into `st`.
    `keep`: the calls return the final cuts. **Returns:** the calls' ``(ids, cuts)``."""
    res, parts = _search_from_cuts(pb.tree, pb.lights, pb.points, pb.materials, pb.visibility_fn,
                                   idx, starts.cuts, starts.of, error_ratio=pb.error_ratio,
                                   max_cut=pb.max_cut, over_split=pb.over_split, keep_cuts=keep,
                                   progress=pb.progress, acc=st.acc)
    if pb.return_cut:
        st.cut_parts.extend(parts)
    st.start_size[idx] = starts.cuts.size[starts.of[idx]]
    for k, v in res.items():
        st.out[k][idx] = v
    return parts


def wave_samples(pb: SearchProblem, st: WaveState, idx: np.ndarray, fallback: np.ndarray,
                 parts: list) -> tuple[np.ndarray, np.ndarray]:
    """The first wave's points that become samples (not the fallback's) and their final cuts
    ``(len, w)``, kept in `st.samples` / `st.sample_cut`."""
    idx = idx[~fallback[idx]]
    wave_cut = np.full((len(idx), max([c.shape[1] for _, c in parts] + [1])), -1, np.int32)
    where = np.full(len(pb.points), -1, np.int64)
    where[idx] = np.arange(len(idx))
    for ids, c in parts:
        ok = where[ids] >= 0
        wave_cut[where[ids[ok]], :c.shape[1]] = c[ok]
    st.sample_cut, st.samples = wave_cut, idx
    return idx, wave_cut


def update_cluster_cuts(pb: SearchProblem, st: WaveState, cluster: np.ndarray, idx: np.ndarray,
                        fallback: np.ndarray, parts: list):
    """After the first wave: its samples (`wave_samples`), from whose cuts the later points'
    local meets are made; with ``return_cut`` also the clusters' cuts as the meets of all their
    samples' cuts (`_refine_after_wave`), a record for `cuts_used`. Timed in `st.t_coarsen`."""
    tc = time.perf_counter()
    sidx, wave_cut = wave_samples(pb, st, idx, fallback, parts)
    if pb.return_cut:
        st.cuts, k = _refine_after_wave(pb.tree, st.cuts, cluster, sidx, wave_cut)
        st.merges += k
    st.t_coarsen += time.perf_counter() - tc


def finish(pb: SearchProblem, st: WaveState, grid: Grid, clustering: Clustering,
           initial: InitialCuts, waves: Waves, stats: dict) -> SpatialResult:
    """The statistics (added to `stats`, see `spatial_search`) and the `SpatialResult`."""
    n = len(clustering.cluster)
    if st.local_k_mean is not None:
        stats["local_k_mean"] = st.local_k_mean
    cl_steps = initial.steps  # the meets evaluate no node
    stats.update(st.acc)
    stats.update(
        clusters=clustering.num_clusters,
        points_per_cluster_mean=float(n / max(clustering.num_clusters, 1)),
        clustering_rounds=int(clustering.rounds),
        initial_cut_size_mean=float(initial.size.mean()) if len(initial.size) else 0.0,
        initial_cut_steps_mean=float(cl_steps.mean()) if len(cl_steps) else 0.0,
        initial_cut_steps_total=int(cl_steps.sum()),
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
        width = max([c.shape[1] for _, c in st.cut_parts] + [1])
        final_cut = np.full((n, width), -1, np.int32)
        for ids, c in st.cut_parts:
            final_cut[ids, :c.shape[1]] = c
    out = st.out
    return SpatialResult(radiance=out["radiance"], cut_size=out["cut_size"],
                         search_steps=out["search_steps"], shadow_rays=out["shadow_rays"],
                         error_bound=out["error_bound"],
                         over_split=out["over_split"] if pb.over_split else None,
                         over_split_all=out["over_split_all"] if pb.over_split else None,
                         cluster=clustering.cluster, wave=waves.wave, grid=grid,
                         clustering=clustering, initial=initial, cuts_used=st.used, stats=stats,
                         cut=final_cut, start_size=st.start_size)


def spatial_search(tree, lights, points, materials, visibility_fn, bbox, *, error_ratio: float = 0.02,
                   max_cut: int = 1000, grid_res: int = PAPER_GRID_RES, angle_deg: float = 10.0,
                   over_split: bool = False, return_cut: bool = False,
                   progress: bool = False, clustering: Clustering | None = None) -> SpatialResult:
    """The paper's cut search for every shading point (docs/design.md §4).

    `tree`, `lights`: the light tree and its lights; `points`: `ShadingPoints` in scan order;
    `materials`: the scene's `MaterialTable`; `visibility_fn(x, n, light_index) -> bool`: shadow
    rays; `bbox`: the scene's box for the grid; `error_ratio`, `max_cut`: the Lightcuts criterion;
    `grid_res`, `angle_deg`: the grid and the clustering (`SpatialOptions`); `over_split`: count
    the over-split nodes (``time_over_split_s``); `return_cut`: keep every final cut; `clustering`:
    the points' clusters when already made (`cluster_points` of the same grid and angle: a render
    split into parts clusters once, docs/design.md §8).

    **Returns:** a `SpatialResult`; its `stats`: ``clusters``, ``points_per_cluster_mean``,
    ``clustering_rounds``, ``fallback_points``, ``initial_cut_size_mean`` /
    ``initial_cut_steps_mean`` (per cluster), ``initial_cut_steps_total`` (the representatives'
    searches), ``coarsen_merges`` (the clusters whose cut the meets of all their samples changed,
    counted with `return_cut`), ``local_k_mean``, ``passes``, and the times ``time_grid_s``,
    ``time_clustering_s``, ``time_initial_cuts_s``, ``time_search_s``, ``time_visibility_s``,
    ``time_shading_s``, ``compile_s``, ``time_coarsen_s`` (the meets).
    """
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
    waves_ = assign_waves(clustering)  # samples first, small clusters fall back
    stats["fallback_points"] = int(waves_.fallback.sum())
    initial, st0 = representative_cuts(pb, grid, clustering, waves_.searched)  # 3. formula (4)
    st = WaveState.start(initial, len(points))
    _add_stats(st.acc, st0, "initial_")
    stats["time_initial_cuts_s"] = time.perf_counter() - t2
    last = int(waves_.wave.max()) if len(points) else -1
    for w in range(last + 1):  # 4.-5. the samples, then the later points from their meets
        idx = np.nonzero(waves_.wave == w)[0]
        st.used.append(st.cuts)
        starts = wave_starts(pb, st, clustering.cluster, idx, w > 0)
        parts = search_wave(pb, st, idx, starts, return_cut or w < last)
        if w < last:  # the samples, for the later points' meets
            update_cluster_cuts(pb, st, clustering.cluster, idx, waves_.fallback, parts)
    return finish(pb, st, grid, clustering, initial, waves_, stats)
