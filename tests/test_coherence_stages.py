"""The stages of the image-coherence baselines (`jaxcuts._coherence`), each called alone on a tiny
Cornell box, and their composition against the whole method (docs/design.md §5)."""

import os

import numpy as np
import pytest

import jaxcuts as jc
from helpers import covers_each_light_once, is_below
from jaxcuts._coherence import coherent as CO
from jaxcuts._coherence import reconstruction as RC
from jaxcuts._coherence.common import _LUMA, PointValues, Samples

W, H = 32, 24


@pytest.fixture(scope="module")
def scene(scenes_dir):
    return jc.load_scene(os.path.join(scenes_dir, "cornell.toml"), width=W, height=H)


def make_ctx(scene, method, pixels=None, **kw):
    """The `RenderContext` that `jc.render(scene, method, pixels=pixels, **kw)` hands the method."""
    from jaxcuts._embree import tracer_for
    from jaxcuts._render import RenderContext, gbuffer, method_options

    opts = method_options(method, **kw)
    _, pts, hit, _ = gbuffer(scene, spp=opts.spp, seed=opts.seed)
    sel = hit
    if pixels is not None:
        mask = np.zeros(W * H, bool)
        mask[pixels] = True
        sel = hit & mask[pts.pixel]
    return RenderContext(scene, tracer_for(scene), pts.subset(np.nonzero(sel)[0]), opts, False)


def tree_of(ctx):
    from jaxcuts._tree import tree_for

    return tree_for(ctx.scene, int(ctx.options.seed))


# --------------------------------------------------------------------------------------------
# Reconstruction cuts
# --------------------------------------------------------------------------------------------

class Recon:
    """The reconstruction stages run one after the other, as the driver does (block_size 4)."""

    def __init__(self, scene, pixels=None):
        self.ctx = ctx = make_ctx(scene, "reconstruction", pixels, block_size=4)
        self.tree = tree_of(ctx)
        self.tol = RC.Tolerances.from_options(ctx.options)
        self.eye = np.asarray(scene.camera.eye, np.float64)
        self.block_of_pixel, self.corner_pix, _ = RC.pixel_blocks(H, W, 4)
        self.samples = Samples(ctx)
        self.acc = {}
        self.point_block = self.block_of_pixel[ctx.points.pixel]
        used = np.unique(self.point_block)
        self.corners = RC.corner_cuts(ctx, self.tree, self.samples,
                                      np.unique(self.corner_pix[used].ravel()), self.acc)
        self.own = RC.corner_samples(ctx.points, self.corners)
        self.blocks = RC.block_test(self.corners, self.corner_pix, self.eye, self.tol)
        rest = np.setdiff1d(np.arange(len(ctx.points)), self.own.index)
        ok = RC.point_test(ctx.points.subset(rest), self.point_block[rest], self.blocks, self.eye, self.tol)
        self.ip, self.sp = rest[ok], rest[~ok]


@pytest.fixture(scope="module")
def recon(scene):
    return Recon(scene)


@pytest.fixture(scope="module")
def recon_render(scene):
    return jc.render(scene, "reconstruction", block_size=4, hide_emitters=True)  # the stages' light only


def test_corner_cuts_are_cuts_with_their_own_visibility(recon):
    c, tree = recon.corners, recon.tree
    k = len(c.pixel)
    assert k > 0 and len(c.points) == k and c.cut.shape[0] == k
    assert np.all(c.row_of_pixel[c.pixel] == np.arange(k))
    assert (c.row_of_pixel >= 0).sum() == k
    assert len(c.pair_row) == len(c.pair_node) == len(c.visible) == (c.cut >= 0).sum()
    assert c.retraced == 0  # the search's own visibility, no second rays
    for i in range(k):
        assert covers_each_light_once(tree, c.cut[i][c.cut[i] >= 0])
    assert np.array_equal(np.bincount(c.pair_row, minlength=k), c.result.cut_size)
    assert 0 < c.visible.mean() <= 1


def test_corner_samples_take_their_search_and_orphans_appear_on_subsets(scene, recon):
    own, pts = recon.own, recon.ctx.points
    assert np.all(pts.sample[own.index] == 0)
    assert np.array_equal(recon.corners.pixel[own.row], pts.pixel[own.index])
    assert own.orphan_steps == own.orphan_rays == 0  # a full render: every corner is a point
    sub = Recon(scene, pixels=np.arange(1, W * H, 5))
    assert sub.samples.extra_camera_rays > 0 and sub.own.orphan_steps > 0


def test_block_test_needs_four_hits_of_one_material(recon):
    b = recon.blocks
    nb = len(recon.corner_pix)
    assert b.agree.shape == (nb,) and b.row.shape == (nb, 4) and b.distance.shape == (nb, 4)
    assert 0 < b.agree.mean() < 1
    assert not np.any(b.agree & np.any(b.row < 0, axis=1))
    assert np.all(b.material[b.agree] == b.material[b.agree][:, :1])
    ratio = b.distance.max(1) / b.distance.min(1)
    assert np.all(ratio[b.agree] <= 1 + recon.tol.depth + 1e-9)


def test_point_test_only_passes_points_of_agreeing_blocks(recon):
    pts = recon.ctx.points
    assert len(recon.ip) and len(recon.sp)
    assert np.all(recon.blocks.agree[recon.point_block[recon.ip]])
    assert np.all(pts.material[recon.ip] == recon.blocks.material[recon.point_block[recon.ip], 0])
    # the corners themselves would pass their own block's test
    agree = np.nonzero(recon.blocks.agree)[0]
    rows = recon.blocks.row[agree, 0]
    assert np.all(RC.point_test(recon.corners.points.subset(rows), agree, recon.blocks, recon.eye, recon.tol))


def test_refined_cuts_refine_every_corner_cut(recon):
    tree, c, b = recon.tree, recon.corners, recon.blocks
    pb = recon.point_block[recon.ip[:40]]
    ref = RC.refined_cuts(tree, c, b, pb)
    assert ref.nodes.shape == ref.cls.shape and len(ref.size) == len(pb)
    assert set(np.unique(ref.cls)) <= {0, 1, 2} and np.all(ref.cls[ref.nodes < 0] == 0)
    for i in range(len(pb)):
        nodes = ref.nodes[i][ref.nodes[i] >= 0]
        assert len(nodes) == ref.size[i] and covers_each_light_once(tree, nodes)
        for a in range(4):
            cut = c.cut[b.row[pb[i], a]]
            cut = cut[cut >= 0]
            assert len(nodes) >= len(cut)
            assert all(any(is_below(tree, int(v), int(u)) for u in cut) for v in nodes)


def test_interpolate_traces_only_mixed_nodes_and_matches_the_method(recon, recon_render):
    pts = recon.ctx.points
    acc = {}
    got = RC.interpolate(recon.ctx, recon.tree, recon.corners, recon.blocks, pts.subset(recon.ip),
                         recon.point_block[recon.ip], acc)
    assert got.radiance.shape == (len(recon.ip), 3) and np.all(got.radiance >= 0)
    assert np.array_equal(got.shadow_rays, got.mixed)
    assert np.all(got.culled >= 0) and np.all(got.culled + got.mixed <= got.cut_size)
    assert acc["time_shading_s"] > 0
    image = recon_render.image.reshape(-1, 3)
    np.testing.assert_array_equal(got.radiance, image[pts.pixel[recon.ip]])
    np.testing.assert_array_equal(recon_render.maps["interpolated"].ravel()[pts.pixel[recon.ip]], 1)
    empty = RC.interpolate(recon.ctx, recon.tree, recon.corners, recon.blocks, pts.subset(recon.ip[:0]),
                           recon.point_block[:0], {})
    assert empty.radiance.shape == (0, 3)


def test_coarse_frontiers_coarsen_the_corner_cuts(recon):
    tree, c, b = recon.tree, recon.corners, recon.blocks
    blocks = np.unique(recon.point_block[recon.sp])[:20]
    fr = RC.coarse_frontiers(tree, c, b, blocks)
    assert fr.shape[0] == len(blocks) and fr.dtype == np.int32
    for i, blk in enumerate(blocks):
        nodes = fr[i][fr[i] >= 0]
        assert np.all(fr[i][:len(nodes)] >= 0)  # packed to the left
        assert covers_each_light_once(tree, nodes)
        for a in range(4):
            if b.row[blk, a] >= 0:
                cut = c.cut[b.row[blk, a]]
                assert len(nodes) <= (cut >= 0).sum()


def test_restricted_search_matches_the_method(recon, recon_render):
    pts = recon.ctx.points
    out = RC.restricted_search(recon.ctx, recon.tree, recon.corners, recon.blocks, pts.subset(recon.sp),
                               recon.point_block[recon.sp], {})
    assert out["radiance"].shape == (len(recon.sp), 3) and np.all(out["cut_size"] > 0)
    assert np.all(out["search_steps"] >= out["cut_size"] - len(np.asarray(recon.tree.roots)))
    image = recon_render.image.reshape(-1, 3)
    np.testing.assert_array_equal(out["radiance"], image[pts.pixel[recon.sp]])


def test_reconstruction_stats_count_blocks_and_corners(recon, recon_render):
    n = len(recon.ctx.points)
    interp = np.zeros(n, bool)
    interp[recon.ip] = True
    used = np.unique(recon.point_block)
    st = RC.reconstruction_stats(dict(recon.acc), total=1.0, samples=recon.samples, corners=recon.corners,
                                 interp_seconds=0.0, used_blocks=used, blocks=recon.blocks,
                                 interpolated=interp, rays=np.ones(n), block_size=4, tree=recon.tree)
    for key in ("blocks", "blocks_agreeing", "corner_points", "interpolated_fraction",
                "shadow_rays_corner_retrace", "extra_camera_rays"):
        assert st[key] == recon_render.stats[key], key
    assert st["shadow_rays"] == n and 0 <= st["time_overhead_s"] <= 1.0


# --------------------------------------------------------------------------------------------
# Coherent lightcuts
# --------------------------------------------------------------------------------------------

class Coh:
    """The coherent-lightcuts stages up to the quadtree (max_block 8, min_block 2)."""

    def __init__(self, scene, pixels=None):
        self.ctx = ctx = make_ctx(scene, "coherent", pixels, max_block=8, min_block=2)
        self.tree = tree_of(ctx)
        self.acc = {}
        self.samples = Samples(ctx)
        self.cuts = CO.SampleCuts(ctx, self.tree, self.samples, self.acc)
        self.qt = CO.quadtree(ctx, self.cuts, max_block=8, min_block=2, cos_max=np.cos(np.radians(25.0)),
                              similarity=0.5)
        self.charge = CO.charge_sample_searches(ctx.points, self.cuts)


@pytest.fixture(scope="module")
def coh(scene):
    return Coh(scene)


@pytest.fixture(scope="module")
def coh_render(scene):
    return jc.render(scene, "coherent", max_block=8, min_block=2, hide_emitters=True)  # the stages' light only


@pytest.fixture(scope="module")
def coh_blocks(coh):
    return CO.block_cuts(coh.ctx, coh.tree, coh.cuts, coh.qt.leaves[coh.qt.block_leaves], {})


def test_sample_cuts_are_searched_once_and_cached(coh):
    cuts = coh.cuts
    rows = np.array(list(cuts.result)[:6], np.int64)
    before = dict(coh.acc)
    cuts.ensure(np.concatenate([rows, [-1]]))  # cached (and a miss): no new search
    assert coh.acc == before
    for r in rows.tolist():
        assert covers_each_light_once(coh.tree, cuts.cut[r]) and len(cuts.cut[r]) == cuts.result[r][1]
        assert cuts.luminance[r] == pytest.approx(float(cuts.result[r][0] @ _LUMA))


def test_block_coherence_of_single_pixels_and_of_an_edge(coh):
    pts = coh.ctx.points
    cuts = CO.SampleCuts(coh.ctx, coh.tree, coh.samples, {})  # its own cache: `coh`'s stays the method's
    r, c = np.divmod(pts.pixel[:30], W)
    ok = CO.block_coherence(cuts, r, r + 1, c, c + 1, cos_max=0.9, similarity=1.0)
    assert ok.shape == (30,) and np.all(ok)  # five times the same sample: identical cuts
    assert len(cuts.result) == 30
    # the whole image is one block: walls of different colours, so not coherent
    assert not CO.block_coherence(cuts, np.array([0]), np.array([H]), np.array([0]), np.array([W]),
                                  cos_max=0.9, similarity=0.5)[0]


def test_quadtree_covers_every_point_once(coh):
    qt, n = coh.qt, len(coh.ctx.points)
    cover = np.zeros((H, W), int)
    for r0, r1, c0, c1 in qt.leaves:
        cover[r0:r1, c0:c1] += 1
    assert np.all(cover == 1)
    sides = np.maximum(qt.leaves[:, 1] - qt.leaves[:, 0], qt.leaves[:, 3] - qt.leaves[:, 2])
    assert np.all(sides[qt.forced] <= 2) and np.all(sides <= 8)
    assert len(qt.forced_points) and len(qt.block_points)
    both = np.concatenate([qt.forced_points, qt.block_points])
    assert np.array_equal(np.sort(both), np.arange(n))
    assert np.array_equal(qt.block_leaves[qt.block_of_point], qt.point_leaf[qt.block_points])
    assert not np.any(qt.forced[qt.block_leaves])


def test_block_sample_rows_scale_to_the_centre(coh):
    leaves = coh.qt.leaves[coh.qt.block_leaves]
    pix = CO.block_sample_pixels(leaves[:, 0], leaves[:, 1], leaves[:, 2], leaves[:, 3], W)
    rows = coh.samples.index(pix.ravel()).reshape(pix.shape)
    extra = CO.block_sample_rows(coh.cuts, rows)
    assert extra.shape == (len(leaves), 5, 10) and extra.dtype == np.float32
    scale = extra[:, :, 9]
    assert np.all((scale == 0) | ((scale >= 1 / CO.SCALE_CAP) & (scale <= CO.SCALE_CAP)))
    dup = np.array([[rows[i, k] in rows[i, :k] for k in range(5)] for i in range(len(rows))])
    assert np.array_equal(scale == 0, dup)
    np.testing.assert_array_equal(extra[:, :, 0:3], coh.samples.points.position[rows])


def test_block_cuts_are_cuts_charged_per_sample(coh, coh_blocks):
    bc, tree = coh_blocks, coh.tree
    assert bc.cut.shape[0] == len(coh.qt.block_leaves) == len(bc.search_steps) == len(bc.shadow_rays)
    for row in bc.cut:
        assert covers_each_light_once(tree, row[row >= 0])
    assert np.all(bc.search_steps >= (bc.cut >= 0).sum(1))


def test_shade_blocks_spreads_each_block_search_over_its_points(coh, coh_blocks, coh_render):
    qt, pts = coh.qt, coh.ctx.points
    acc = {}
    got = CO.shade_blocks(coh.ctx, coh.tree, pts.subset(qt.block_points), qt.block_of_point, coh_blocks, acc)
    assert got.radiance.shape == (len(qt.block_points), 3)
    np.testing.assert_array_equal(got.cut_size, (coh_blocks.cut >= 0).sum(1)[qt.block_of_point])
    nb = len(coh_blocks.cut)
    np.testing.assert_allclose(np.bincount(qt.block_of_point, got.search_steps, nb), coh_blocks.search_steps)
    np.testing.assert_allclose(np.bincount(qt.block_of_point, got.shadow_rays, nb), coh_blocks.shadow_rays)
    image = coh_render.image.reshape(-1, 3)
    np.testing.assert_array_equal(got.radiance, image[pts.pixel[qt.block_points]])


def test_forced_leaf_search_reuses_sample_searches(coh, coh_render):
    pts, fp = coh.ctx.points, coh.qt.forced_points
    got = CO.forced_leaf_search(coh.ctx, coh.tree, coh.cuts, pts, fp, coh.charge.point_of_row, {})
    assert isinstance(got, PointValues) and got.radiance.shape == (len(fp), 3)
    reused = np.array([int(coh.samples.first[pts.pixel[p]]) in coh.cuts.result for p in fp])
    assert reused.any() and np.all(got.search_steps[reused] == 0) and np.all(got.search_steps[~reused] > 0)
    image = coh_render.image.reshape(-1, 3)
    np.testing.assert_array_equal(got.radiance, image[pts.pixel[fp]])


def test_charge_sample_searches_keeps_the_totals(scene, coh):
    ch, cuts = coh.charge, coh.cuts
    total = sum(v[2] for v in cuts.result.values())
    assert ch.steps.sum() + ch.orphan_steps == total and ch.orphan_steps == 0
    assert len(np.unique(ch.point)) == len(ch.point) == len(cuts.result)
    sub = Coh(scene, pixels=np.arange(0, W * H, 4))
    assert sub.charge.orphan_steps > 0
    assert sub.charge.steps.sum() + sub.charge.orphan_steps == sum(v[2] for v in sub.cuts.result.values())


def test_coherent_stats_count_leaves(coh, coh_render):
    n = len(coh.ctx.points)
    st = CO.coherent_stats(dict(coh.acc), total=1.0, samples=coh.samples, cuts=coh.cuts, qt=coh.qt,
                           per_pixel=np.isin(np.arange(n), coh.qt.forced_points), rays=np.ones(n),
                           opts=coh.ctx.options, tree=coh.tree)
    for key in ("leaves", "leaves_forced", "leaf_pixels_mean", "sample_points", "per_pixel_fraction",
                "extra_camera_rays"):
        assert st[key] == coh_render.stats[key], key
    assert st["shadow_rays"] == n
