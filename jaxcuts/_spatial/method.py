"""`method="spatial"` as `jaxcuts.render` calls it: its options (`SpatialOptions`, with the
measured defaults) and `render_spatial`, the adapter from a render context to `spatial_search`."""

from __future__ import annotations

import dataclasses

import numpy as np

from .._errors import SceneError
from .._options import Options, check_bool, check_float, check_int

COARSEN_MODES = ("none", "waves", "refine")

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
# save: the samples' pruning (`prune`: -1 to -6 %) and the over-split count (`count_over_split`,
# a statistic).
DEFAULT_COARSEN = "refine"
DEFAULT_WAVES = (16,)
DEFAULT_QUORUM = 1.0
DEFAULT_THRESHOLD_SCALE = 1.5
DEFAULT_LOCAL = 8
DEFAULT_SAMPLE_SHARE = 0.125
DEFAULT_PRUNE = False
DEFAULT_LOCAL_BUDGET = 1.5
DEFAULT_MIN_CLUSTER = 8


@dataclasses.dataclass(frozen=True)
class SpatialOptions(Options):
    """`method="spatial"`: the common options, the grid and clustering, and the cut search's
    own (the defaults are the `DEFAULT_*` constants above; docs/design.md §4 has the
    measurements behind them, docs/experiments.md what was tried instead).

    - `grid_res`, `angle_deg`: grid cells along the scene box's longest side (the paper: 40), and
      the normals' angle threshold of the clustering (the paper: 10 degrees).
    - `coarsen`: how a cluster's cut is updated as its points are processed: ``"refine"`` (the
      meets of the samples' cuts), ``"waves"`` (sibling pairs merged where every point of a wave
      allowed it) or ``"none"`` (the representative's cut only).
    - `waves`: sizes of the waves of each cluster before its last (``(16,)``: 16 points, then the
      rest; ``(1, 3)``: the representative, the next 3, the rest; default by `coarsen`).
    - `spread`: the first wave takes points spread evenly over the cluster's scan order (ranks
      ``floor(j * size / k)``, the representative first), each later wave before the last over
      the points the earlier waves left (default: with ``"refine"``).
    - `split_fraction`: passed to the search (default: the search's).
    - `quorum` (``"refine"``): a node is split in advance when at least this share of the samples
      split it (`meet_of_cuts`; 1: all of them, the meet).
    - `local` (``"refine"``): ``k > 0``: every later point starts from the meet of the `k` samples
      of its cluster nearest to it in space (`_local_meets`); 0: from the meet of all of them.
    - `local_budget` (with ``local > 0``): every cluster takes the smallest number of samples of
      `LOCAL_CHOICES` up to `local` whose leave-one-out over-split (`_local_sizes`) averages at
      most this many nodes over its samples (0: off, every cluster uses `local`).
    - `threshold_scale` (>= 1): the representative's criterion uses ``error_ratio *
      threshold_scale`` (`initial_cuts`): a coarser initial cut.
    - `sample_share` (in (0, 1]): the first wave of a cluster of ``s`` points is ``ceil(share *
      s)`` points, at least `local` (`BUDGET_MIN_SAMPLES` with a `local_budget`; or the whole
      cluster) and at most ``waves[0]``.
    - `prune` (``"refine"``): each sample's final cut is reduced to the cut it needed
      (`_needed_cuts`) before the meets; its parent evaluations count in its steps.
    - `min_cluster` (0: off): the points of clusters of fewer points search from the tree's roots,
      as Lightcuts does, in the first wave's calls; their representative is not searched.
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
        check_float("quorum", self.quorum, 0.0, 1.0, open_lo=True)
        check_int("local", self.local, 0, 64)
        check_float("local_budget", self.local_budget, 0.0, 1e30)
        check_float("threshold_scale", self.threshold_scale, 1.0, 1e30)
        check_float("sample_share", self.sample_share, 0.0, 1.0, open_lo=True)
        check_bool("prune", self.prune)
        check_int("min_cluster", self.min_cluster, 0)
        check_bool("count_over_split", self.count_over_split)


def render_spatial(ctx):
    """`method="spatial"` of `jaxcuts.render` (docs/design.md §4): `spatial_search` over the hit points.

    Options (``ctx.options``, i.e. keyword arguments of `jaxcuts.render`): `error_ratio`,
    `max_cut`, `grid_res`, `angle_deg`, `seed` (the tree's representatives), and the method's own
    `coarsen` (``"refine"`` (default) | ``"waves"`` | ``"none"``), `waves`, `spread`,
    `quorum`, `local`, `local_budget`, `threshold_scale`, `sample_share`, `prune`,
    `min_cluster` (see `SpatialOptions`), `split_fraction`, `count_over_split` (default
    False, a statistic that costs time: `over_split`, the paper's count of initial-cut nodes, and
    `over_split_all`, every cut node whose parent met the criterion).

    Per-point maps: `cut_size`, `search_steps` (the point's own steps **plus** its share of its
    cluster's initial-cut steps, ``steps(cluster) / size(cluster)``: so ``search_steps_mean`` is
    the total work per point, comparable with Lightcuts'), `search_steps_points` (the point's own
    steps only: ``search_steps_points_mean``), `shadow_rays`, `error_bound`, `over_split`,
    `cluster` (an id per point: mapped per pixel, not averaged).
    """
    from .._cuts import tree_and_visibility
    from .._render import MethodOutput
    from .driver import spatial_search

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
                         local_budget=opts.local_budget, min_cluster=opts.min_cluster, over_split=opts.count_over_split,
                         progress=ctx.progress, clustering=getattr(ctx, "hints", {}).get("clustering"))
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
