"""Baselines that exploit *image* coherence: reconstruction cuts and coherent lightcuts (docs/design.md §5).

The paper compares its spatial clustering (docs/design.md §4) with two methods that share cut-search
work between neighbouring *pixels* rather than neighbouring points in space (its §2 and §4.2, figure 6):

- `reconstruction` -- **reconstruction cuts** (Walter et al., "Lightcuts", SIGGRAPH 2005, §5; the
  paper's [2]): full cuts at the corners of image blocks; inside a block, a pixel reuses the
  corners' cuts and their visibility (`render_reconstruction`).
- `coherent` -- **coherent lightcuts** (the paper's [3]): the image plane is subdivided
  progressively until the pixels of a block have similar cuts; one cut is searched for each block
  and every pixel of the block is shaded with it, with its own visibility (`render_coherent`).
- `metric` -- `image_coherence`, the paper's measure of image coherence (figure 6).
- `common` -- what the two share: first samples of pixels, cut algebra, shading with fixed cuts,
  the search wrappers.

Both are methods of `jaxcuts.render` (``method="reconstruction"`` / ``"coherent"``). Every search is
the shared vectorized one of `jaxcuts._cuts.search` (never a fork): a restricted search is an
``initial_frontier``, the block bound of coherent lightcuts a ``bound_fn``. The conventions the two
share (pixels and samples, how shared work is charged to points) are in docs/design.md §5.
"""

from .coherent import (SCALE_CAP, BlockCuts, BlockShading, CoherentOptions, Quadtree, SampleCharge,
                       SampleCuts, block_bound, block_coherence, block_cuts, block_sample_pixels,
                       block_sample_rows, charge_sample_searches, coherent_stats, cut_similarity,
                       forced_leaf_search, quadtree, render_coherent, shade_blocks, subdivide)
from .common import (_LUMA, _SHADE_SLOTS, _TIME_KEYS, PointValues, Samples, _acc, _concat_points,
                     _coplanar, _cut_pairs, _intervals, _normals_agree, _pack_left, _rows, _Samples,
                     _search, _search_from, _shade_tile, merge_cuts, shade_cuts)
from .metric import _camera_prims, _clip, focal_pixels, image_coherence
from .reconstruction import (Blocks, CornerSamples, Corners, Interpolated, ReconstructionOptions,
                             RefinedCuts, Tolerances, block_corners, block_test, coarse_frontiers,
                             corner_cuts, corner_samples, interpolate, pixel_blocks, point_test,
                             reconstruction_stats, refined_cuts, render_reconstruction,
                             restricted_search)

__all__ = [
    "render_reconstruction", "ReconstructionOptions", "render_coherent", "CoherentOptions",
    "image_coherence", "focal_pixels", "merge_cuts", "shade_cuts", "pixel_blocks", "block_corners",
    "subdivide", "block_sample_pixels", "block_bound", "cut_similarity", "SCALE_CAP",
]
