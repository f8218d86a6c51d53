"""`method="spatial"`: the cut search sped up by clustering shading points in space (docs/design.md §4).

The paper (Wang, Xie and Wang, "Efficient search of lightcuts by spatial clustering", SIGGRAPH Asia
2011 Sketches; the long version is in ``paper/``, §3.2) observes that nearby shading points with
similar normals and the same material have similar light cuts. One module per stage:

- `grid`: the uniform cubic grid, the online clustering per cell (vectorized, equal to the
  sequential one) and the picture of the clusters;
- `initial`: the initial cut of each cluster at its representative (formula (4), unshadowed
  threshold), and the padded rows of cuts;
- `counts`: node bounds at points, the over-split counts;
- `waves`: the waves of each cluster's points and their searches from start cuts;
- `meets`: meets of the samples' cuts (per cluster, local, sized by leave-one-out);
- `probe`: the work of many settings counted on samples of their clusters (the tuner's);
- `driver`: `spatial_search`, a driver over those stages (the fallback of small clusters,
  `searched_clusters`), and `SpatialResult`;
- `method`: `SpatialOptions` (the grid and the clustering), and `render_spatial`.

The cut search itself is the shared vectorized one of `jaxcuts._cuts` (never a fork): the initial
cuts use its `bound_fn` / `use_visibility` options, the points its `initial_frontier`. Every name
is re-exported here (`jaxcuts._render.METHODS` names ``jaxcuts._spatial:render_spatial``).
"""

from .counts import _count_over, _cut_parents, count_over_split, node_bounds_at, over_split_counts
from .driver import (MAX_SAMPLES, MIN_CLUSTER, MIN_SAMPLES, SAMPLE_SHARE, SearchProblem,
                     SpatialResult, Starts, Waves, WaveState, assign_waves, finish, first_wave_sizes,
                     representative_cuts, search_wave, searched_clusters, spatial_search,
                     update_cluster_cuts, wave_samples, wave_starts)
from .grid import (Clustering, Grid, _cluster_colours, _cos_threshold, cluster_image, cluster_map,
                   cluster_points, cluster_points_sequential, make_grid, normals_match,
                   write_cluster_png)
from .initial import (THRESHOLD_SCALE, InitialCuts, _no_visibility, _pack_rows, _replace_rows,
                      cell_corner_bound, initial_cuts)
from .meets import (LOCAL, LOCAL_BUDGET, LOCAL_CHOICES, _group_rows, _local_meets, _local_sizes,
                    _loo_means, _loo_over_split, _mark_group, _meet_rows, _meets, _nearest_slots,
                    _push_roots, _refine_after_wave, _sort_prefix, _unique_rows, _walk_arrays,
                    meet_of_cuts)
from .method import SPATIAL_STAGES, SpatialOptions, render_spatial
from .probe import ProbeResult, ProbeSetting, probe, setting_counts
from .waves import (_TIME_KEYS, _add_stats, _merge_call_stats, _search_calls, _search_from_cuts,
                    _spread_rank, _width_groups)
