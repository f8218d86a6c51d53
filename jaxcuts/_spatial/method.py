"""`method="spatial"` as `jaxcuts.render` calls it: its options (`SpatialOptions`: the grid and
the clustering) and `render_spatial`, the adapter from a render context to `spatial_search`."""

from __future__ import annotations

import dataclasses

import numpy as np

from .._options import Options, check_bool, check_float, check_int

# the disjoint stages of `spatial_search`'s times (`MethodOutput.stages`)
SPATIAL_STAGES = ("time_tree_s", "time_grid_s", "time_clustering_s", "time_initial_cuts_s",
                  "time_search_s", "time_visibility_s", "time_shading_s", "compile_s",
                  "time_overhead_s", "time_coarsen_s", "time_over_split_s")


#: the paper's grid, and the shading points from which it is the default (320x240, one sample)
PAPER_GRID_RES = 40
PAPER_GRID_POINTS = 320 * 240
#: the lights from which the paper's grid is the default: below them the grid is coarser
#: (`default_grid_res`; between 3,956 lights, where a coarser grid was measured faster, and
#: 23,638, where 40 was, docs/benchmarks.md *A grid for few lights*)
PAPER_GRID_LIGHTS = 16384
#: the coarsest default grid: 160x120's, where it was measured (docs/experiments.md)
MIN_DEFAULT_GRID_RES = 10


def default_grid_res(width: int, height: int, spp: int = 1, lights: int | None = None) -> int:
    """The grid of a render that does not set `grid_res`: the paper's 40 from 320x240 camera
    samples (``width * height * spp``) and `PAPER_GRID_LIGHTS` lights up, coarser below either,
    and never below 10:

        40 * min(1, samples / (320 * 240)) * min(1, sqrt(lights / 16384))

    Fewer samples: a small image's clusters at 40 hold a few points each, too few to pay for
    their representative and samples; at 160x120 grid 10 made the small rooms 16-34 % faster than
    40, the other scenes within noise (docs/benchmarks.md, *Low resolutions*, which also has the
    one it made slower: the Cornell box on both cores), while at 320x240 a grid of 20 lost on the
    scenes of many lights (docs/experiments.md, *A grid scaled with the image*).

    Fewer lights: a searched cluster costs about as much whatever the scene (its representative's
    and samples' searches, its meets: `cluster_us` of `jaxcuts._tune.COST_MODEL`, about 500
    search steps), while a later point saves a share of its Lightcuts search, which is short
    where the tree is small (316 steps a point on the pavilion's 3,956 lights, 1,920 on the
    market's 111,510). So a scene of few lights wants fewer, larger clusters: on the three
    shipped scenes under 4,000 lights a grid of 19-20 (10 for the Cornell box's 768) was as fast
    as 40 (the pavilion at 320x240 on both cores) or faster, by up to 23 %, at 320x240 and
    640x480, while on the temple, the conference room and the market (23,638 lights and more) 40
    was the fastest of the tuner's grids (docs/benchmarks.md, *A grid for few lights*).
    `lights` None: the samples' rule alone. Between 160x120 and 320x240 the grid is
    interpolated in the samples (not measured); between 4,000 and 16,384 lights it was checked on
    two rooms of our own (7,404 and 11,068 lights: grid 27 15 % faster than 40, grid 33 level)."""
    scale = min(1.0, int(width) * int(height) * int(spp) / PAPER_GRID_POINTS)
    if lights is not None:
        scale *= min(1.0, float(np.sqrt(max(int(lights), 0) / PAPER_GRID_LIGHTS)))
    return max(MIN_DEFAULT_GRID_RES, int(round(PAPER_GRID_RES * scale)))


@dataclasses.dataclass(frozen=True)
class SpatialOptions(Options):
    """`method="spatial"`: the common options and the paper's two, the grid and the clustering.

    The cut search's own choices are fixed, as measured (the constants `MAX_SAMPLES`,
    `SAMPLE_SHARE`, `MIN_CLUSTER` of `driver`, `THRESHOLD_SCALE` of `initial`, `LOCAL` and
    `LOCAL_BUDGET` of `meets`; docs/design.md §4 has the measurements behind them,
    docs/experiments.md what was tried instead and removed).

    - `grid_res`, `angle_deg`: grid cells along the scene box's longest side (the paper: 40;
      `jaxcuts.render` fills in `default_grid_res` of its image when not given), and the
      normals' angle threshold of the clustering (the paper: 10 degrees).
    - `count_over_split`: count the over-split nodes (a statistic that costs time; off).
    """

    grid_res: int = PAPER_GRID_RES
    angle_deg: float = 10.0
    count_over_split: bool = False

    def __post_init__(self):
        super().__post_init__()
        check_int("grid_res", self.grid_res, 1, 4096)
        check_float("angle_deg", self.angle_deg, 0.0, 180.0)
        check_bool("count_over_split", self.count_over_split)


def render_spatial(ctx):
    """`method="spatial"` of `jaxcuts.render` (docs/design.md §4): `spatial_search` over the hit points.

    Options (``ctx.options``, i.e. keyword arguments of `jaxcuts.render`): `error_ratio`,
    `max_cut`, `grid_res`, `angle_deg`, `seed` (the tree's representatives), and
    `count_over_split` (default False, a statistic that costs time: `over_split`, the paper's
    count of initial-cut nodes, and `over_split_all`, every cut node whose parent met the
    criterion).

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
                         grid_res=opts.grid_res, angle_deg=opts.angle_deg,
                         over_split=opts.count_over_split,
                         progress=ctx.progress, clustering=getattr(ctx, "hints", {}).get("clustering"))
    cl = res.clustering
    share = (res.initial.steps / np.maximum(cl.size, 1))[res.cluster] if cl.num_clusters else 0.0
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
