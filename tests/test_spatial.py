"""Tests of the paper's method (docs/design.md §4): grid, clustering, initial cuts, per-point cuts."""

import numpy as np
import pytest

import jaxcuts as jc
from jaxcuts._spatial import (cluster_image, cluster_points, cluster_points_sequential,
                              make_grid)
from helpers import covers_each_light_once, quad

# --------------------------------------------------------------------------------------------
# Grid
# --------------------------------------------------------------------------------------------


def test_grid_is_cubic_with_grid_res_cells_on_the_longest_side():
    g = make_grid((np.array([-1.0, 0.0, 2.0]), np.array([3.0, 1.0, 2.5])), 40)
    assert g.cell_size == pytest.approx(0.1, rel=1e-12)
    assert g.shape == (40, 10, 5)
    pts = np.array([[-1.0, 0.0, 2.0], [3.0, 1.0, 2.5], [1.05, 0.55, 2.26]])
    q = g.cell_coords(pts)
    np.testing.assert_array_equal(q, [[0, 0, 0], [39, 9, 4], [20, 5, 2]])
    flat = g.cell_of(pts)
    np.testing.assert_array_equal(g.unflatten(flat), q)
    corners = g.corners(flat[2:])
    assert corners.shape == (1, 8, 3)
    np.testing.assert_allclose(corners[0].min(0), [1.0, 0.5, 2.2], atol=1e-12)
    np.testing.assert_allclose(corners[0].max(0), [1.1, 0.6, 2.3], atol=1e-12)
    # every point lies inside (or on) its cell
    rng = np.random.default_rng(1)
    p = rng.uniform([-1, 0, 2], [3, 1, 2.5], (500, 3))
    lo, hi = g.cell_bounds(g.cell_of(p))
    assert np.all(p >= lo - 1e-12) and np.all(p <= hi + 1e-12)


# --------------------------------------------------------------------------------------------
# Clustering == the online algorithm
# --------------------------------------------------------------------------------------------


def _adversarial(rng, n):
    """Points in few cells whose normals sit on both sides of the 10-degree threshold."""
    cells = rng.integers(0, int(rng.integers(1, 6)), n) * 7
    base = rng.normal(size=(3, 3))
    base /= np.linalg.norm(base, axis=1, keepdims=True)
    pick = base[rng.integers(0, 3, n)]
    # rotate by angles around the threshold (9.9 .. 10.1 degrees) or far away, around random axes
    ang = np.radians(np.where(rng.random(n) < 0.6, rng.uniform(0, 20, n), rng.uniform(9.99, 10.01, n)))
    axis = np.cross(pick, rng.normal(size=(n, 3)))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    nrm = pick * np.cos(ang)[:, None] + np.cross(axis, pick) * np.sin(ang)[:, None]
    dup = rng.random(n) < 0.2  # exact duplicates of earlier normals
    src = rng.integers(0, np.maximum(np.arange(n), 1))
    nrm[dup] = nrm[src[dup]]
    mat = rng.integers(0, int(rng.integers(1, 4)), n)
    return cells, nrm.astype(np.float32), mat


@pytest.mark.parametrize("seed", range(8))
def test_vectorized_clustering_equals_online_on_adversarial_points(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 1500))
    cells, nrm, mat = _adversarial(rng, n)
    angle = 10.0 if seed % 2 == 0 else float(rng.uniform(0, 90))
    got = cluster_points(cells, nrm, mat, angle)
    want = cluster_points_sequential(cells, nrm, mat, angle)
    np.testing.assert_array_equal(got.cluster, want)
    # bookkeeping of the result
    assert got.num_clusters == int(want.max()) + 1
    np.testing.assert_array_equal(got.cluster[got.representative], np.arange(got.num_clusters))
    np.testing.assert_array_equal(got.size, np.bincount(want))
    np.testing.assert_array_equal(got.cell, cells[got.representative])
    assert np.all(np.diff(got.representative) > 0)


def test_clustering_corner_cases():
    # one point; all identical; angle 0 with identical normals; materials split clusters
    one = cluster_points([3], [[0, 0, 1]], [0])
    assert one.num_clusters == 1 and one.rounds == 1
    n = np.tile([[0.0, 0.0, 1.0]], (5, 1))
    same = cluster_points(np.zeros(5), n, np.zeros(5), 0.0)
    np.testing.assert_array_equal(same.cluster, 0)
    mats = cluster_points(np.zeros(5), n, [0, 1, 0, 1, 2], 10.0)
    np.testing.assert_array_equal(mats.cluster, [0, 1, 0, 1, 2])
    empty = cluster_points(np.zeros(0, int), np.zeros((0, 3)), np.zeros(0, int))
    assert empty.num_clusters == 0


def _small_scene(size=48):
    """A floor, a ball and a box under a few lights, seen obliquely (curved + flat surfaces)."""
    import trimesh

    fv, ff = quad((0, 0, 0), 2.0)
    sph = trimesh.creation.icosphere(subdivisions=3, radius=0.6)
    sph.apply_translation((-0.5, 0.6, 0.2))
    box = trimesh.creation.box(extents=(0.6, 0.8, 0.6))
    box.apply_translation((0.7, 0.4, -0.4))
    meshes = [
        jc.Mesh(fv, ff, material=jc.Diffuse((0.6, 0.6, 0.6)), name="floor"),
        jc.Mesh(sph.vertices, sph.faces, material=jc.Diffuse((0.7, 0.3, 0.2)),
                normals=sph.vertex_normals, name="ball"),
        jc.Mesh(box.vertices, box.faces, material=jc.Diffuse((0.2, 0.4, 0.7)), name="box"),
    ]
    rng = np.random.default_rng(3)
    m = 300
    pos = np.column_stack([rng.uniform(-0.6, 0.6, m), np.full(m, 2.5), rng.uniform(-0.6, 0.6, m)])
    lights = jc.Lights.concat([
        jc.Lights.oriented(pos, np.tile([0, -1, 0], (m, 1)), np.full((m, 3), 6.0 / m)),
        jc.Lights.omni([[1.5, 1.5, 1.5], [-1.5, 1.0, 1.0]], [[0.4, 0.3, 0.3], [0.2, 0.2, 0.3]]),
    ])
    cam = jc.Camera(eye=(2.5, 2.2, 3.0), target=(0, 0.4, 0), fov_deg=45, width=size, height=size)
    return jc.Scene(meshes=meshes, lights=lights, camera=cam, name="small")


def test_vectorized_clustering_equals_online_on_gbuffer_points():
    from jaxcuts._render import gbuffer

    scene = _small_scene(64)
    _, pts, hit, _ = gbuffer(scene)
    pts = pts.subset(np.nonzero(hit)[0])
    for grid_res, angle in ((40, 10.0), (8, 25.0), (80, 3.0)):
        cells = make_grid(scene.bbox, grid_res).cell_of(pts.position)
        got = cluster_points(cells, pts.normal, pts.material, angle)
        want = cluster_points_sequential(cells, pts.normal, pts.material, angle)
        np.testing.assert_array_equal(got.cluster, want)
        assert 1 < got.num_clusters < len(pts)


def test_cluster_image_colours_clusters_and_draws_cells():
    from jaxcuts._render import gbuffer

    scene = _small_scene(40)
    gb, _, _, _ = gbuffer(scene)
    grid = make_grid(scene.bbox, 8)
    img = cluster_image(gb, grid, 10.0)
    assert img.shape == (40, 40, 3) and img.dtype == np.uint8
    black = np.all(img == 0, axis=2)
    assert 0 < black.sum() < 0.5 * gb.hit.sum()  # grid lines, but not everywhere
    assert np.all(img[~gb.hit] == 255)
    assert len(np.unique(img[gb.hit & ~black].reshape(-1, 3), axis=0)) > 5


# --------------------------------------------------------------------------------------------
# Initial cuts and per-point cuts
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_run():
    """A spatial search on the small scene with big cells (many points per cluster)."""
    from jaxcuts._render import gbuffer
    from jaxcuts._spatial import spatial_search
    from jaxcuts._tree import tree_for

    scene = _small_scene(48)
    _, pts, hit, _ = gbuffer(scene)
    pts = pts.subset(np.nonzero(hit)[0])
    tree = tree_for(scene, 0)
    tracer = scene.cache["embree"]

    def vis(x, n, li):
        return tracer.visible(x, n, scene.lights, li)

    res = spatial_search(tree, scene.lights, pts, scene.material_table, vis, scene.bbox,
                         grid_res=6, angle_deg=15.0, max_cut=200, return_cut=True, over_split=True)
    return scene, pts, tree, vis, res


def test_initial_cuts_are_valid_cuts_that_meet_the_coarsened_criterion(small_run):
    import jax.numpy as jnp

    from jaxcuts._bounds import PointData
    from jaxcuts._cuts import evaluate_nodes, tree_arrays
    from jaxcuts._spatial import cell_corner_bound

    scene, pts, tree, _, res = small_run
    cl, init = res.clustering, res.initial
    assert cl.num_clusters > 10 and len(pts) / cl.num_clusters > 4
    np.testing.assert_array_equal((init.cut >= 0).sum(1), init.size)
    for k in range(cl.num_clusters):
        assert covers_each_light_once(tree, init.cut[k]), k
    # formula (4) at the representative, threshold of the unshadowed estimate (times the scale)
    tarr = tree_arrays(tree, scene.lights)
    reps = pts.subset(cl.representative)
    mt = scene.material_table
    mat = reps.material
    corners = res.grid.corners(cl.cell).astype(np.float32)
    pt = PointData(*(jnp.asarray(a)[:, None] for a in (reps.position, reps.normal, reps.wo,
                                                       mt.albedo[mat], mt.specular[mat], mt.exponent[mat],
                                                       corners)))
    node = jnp.asarray(init.cut)
    bound, est = evaluate_nodes(tarr, node, pt, jnp.ones(init.cut.shape, bool), cell_corner_bound)
    bound = np.asarray(bound)
    from jaxcuts._spatial import THRESHOLD_SCALE

    thr = 0.02 * THRESHOLD_SCALE * np.asarray(jc.luminance(np.asarray(est, np.float64).sum(1)))
    ok = (bound.max(1) <= thr * (1 + 1e-5)) | (init.size >= 200)
    searched = init.steps > 0  # the small clusters' cut is the roots (the fallback)
    assert searched.sum() > 10 and ok[searched].all()
    # coarser than the ordinary search at the representative, on average
    rep_cuts = res.cut_size[cl.representative[searched]]
    assert init.size[searched].mean() < rep_cuts.mean()


def _corner_bound_reference(pt, nd):
    """Formula (4) on ``(..., 3)`` arrays from the public bounds: ``M_upper(x_r) * min over the
    8 corners of G_upper * I_C``, luminance, with `error_bound`'s zero/infinity conventions."""
    import jax.numpy as jnp

    from jaxcuts._bounds import SAFETY, G_upper, M_upper

    m = M_upper(pt.x, pt.n, pt.wo, pt.albedo, pt.specular, pt.exponent, nd.kind, nd.bbox_min,
                nd.bbox_max)
    g = jnp.min(G_upper(pt.extra, nd.kind[..., None], nd.bbox_min[..., None, :],
                        nd.bbox_max[..., None, :], nd.cone_axis[..., None, :],
                        nd.cone_cos[..., None]), axis=-1)
    mi = jc.luminance(m * nd.intensity)
    finite = jnp.isfinite(g)
    return jnp.where(mi > 0, jnp.where(finite, mi * jnp.where(finite, g, 0.0) * SAFETY, jnp.inf), 0.0)


def test_the_corner_bound_in_component_form_is_the_same_bound():
    """The search's kernels evaluate formula (4) through `cell_corner_bound.components`, written
    on component tuples: on random points, cells and nodes of every kind it gives the array
    form's values (`_corner_bound_reference`), infinities and zeros included, and so does
    `cell_corner_bound` itself."""
    import jax.numpy as jnp

    from jaxcuts._bounds import NodeData, PointData
    from jaxcuts._spatial import cell_corner_bound

    rng = np.random.default_rng(3)
    k = 4096
    f = lambda *shape: rng.normal(size=shape).astype(np.float32)  # noqa: E731
    unit = lambda v: v / np.linalg.norm(v, axis=-1, keepdims=True)  # noqa: E731
    lo = f(k, 3)
    hi = lo + np.abs(f(k, 3)) * rng.choice([0.0, 1.0], size=(k, 1)).astype(np.float32)
    x = f(k, 3) * 2
    corners = (x[:, None, :] + 0.3 * f(k, 8, 3)).astype(np.float32)
    corners[:64] = (lo[:64] + hi[:64])[:, None] / 2  # cells inside their node's box: +inf
    spec = np.abs(f(k, 3)) * rng.choice([0.0, 1.0], size=(k, 1)).astype(np.float32)
    pt = PointData(jnp.asarray(x), jnp.asarray(unit(f(k, 3))), jnp.asarray(unit(f(k, 3))),
                   jnp.asarray(np.abs(f(k, 3))), jnp.asarray(spec),
                   jnp.asarray(rng.choice([0.0, 1.0, 20.0], size=k).astype(np.float32)),
                   jnp.asarray(corners))
    nd = NodeData(jnp.asarray(rng.integers(0, 3, size=k).astype(np.int32)), jnp.asarray(lo),
                  jnp.asarray(hi), jnp.asarray(unit(f(k, 3))),
                  jnp.asarray(rng.uniform(-1, 1, size=k).astype(np.float32)),
                  jnp.asarray(np.abs(f(k, 3))))
    comp = lambda v: tuple(v[..., i] for i in range(3))  # noqa: E731
    want = np.asarray(_corner_bound_reference(pt, nd))
    got = np.asarray(cell_corner_bound.components(
        comp(pt.x), comp(pt.n), comp(pt.wo), comp(pt.albedo), comp(pt.specular), pt.exponent,
        nd.kind, comp(nd.bbox_min), comp(nd.bbox_max), comp(nd.cone_axis), nd.cone_cos,
        comp(nd.intensity), pt.extra))
    assert np.isinf(want).sum() > 10 and (want == 0).sum() > 10 and np.isfinite(want).sum() > k // 2
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=0)
    np.testing.assert_allclose(np.asarray(cell_corner_bound(pt, nd)), want, rtol=1e-6, atol=0)


def test_small_clusters_fall_back_to_the_roots(small_run, monkeypatch):
    """Clusters under `MIN_CLUSTER` points search no representative and start their points from
    the roots, in the first wave (beside the samples, never samples themselves): their cuts are
    Lightcuts' exactly, the other clusters' initial cuts are what they would be without the
    fallback, and every cut still meets the criterion."""
    from jaxcuts._cuts import search
    from jaxcuts._spatial import MIN_CLUSTER, driver, spatial_search

    scene, pts, tree, vis, res = small_run
    monkeypatch.setattr(driver, "MIN_CLUSTER", 0)  # the threshold of `searched_clusters`: none
    base = spatial_search(tree, scene.lights, pts, scene.material_table, vis, scene.bbox,
                          grid_res=6, angle_deg=15.0, max_cut=200)
    assert base.stats["fallback_points"] == 0
    cl, init = res.clustering, res.initial
    searched = cl.size >= MIN_CLUSTER
    assert searched.any() and (~searched).any()
    k = len(tree.roots)
    np.testing.assert_array_equal(init.cut[~searched, :k], np.broadcast_to(tree.roots, ((~searched).sum(), k)))
    np.testing.assert_array_equal(init.steps[~searched], 0)
    np.testing.assert_array_equal(init.cut[searched], base.initial.cut[searched, :init.cut.shape[1]])
    fb = ~searched[res.cluster]
    assert res.stats["fallback_points"] == int(fb.sum())
    assert np.all(res.wave[fb] == 0) and np.all(res.start_size[fb] == k)
    lc = search(tree, scene.lights, pts.subset(np.nonzero(fb)[0]), scene.material_table, vis, max_cut=200)
    np.testing.assert_array_equal(res.cut_size[fb], lc.cut_size)
    np.testing.assert_array_equal(res.search_steps[fb], lc.search_steps)
    np.testing.assert_allclose(res.radiance[fb], lc.radiance, rtol=1e-6)
    _assert_cuts_meet_the_criterion(scene, pts, tree, vis, res)
    # every point in the fallback: Lightcuts
    monkeypatch.setattr(driver, "MIN_CLUSTER", 10 ** 6)
    all_fb = spatial_search(tree, scene.lights, pts, scene.material_table, vis, scene.bbox,
                            grid_res=6, angle_deg=15.0, max_cut=200)
    lc = search(tree, scene.lights, pts, scene.material_table, vis, max_cut=200)
    np.testing.assert_array_equal(all_fb.cut_size, lc.cut_size)
    assert all_fb.stats.get("initial_passes", 0) == 0 and all_fb.initial.steps.sum() == 0


def _assert_cuts_meet_the_criterion(scene, pts, tree, vis, res, max_cut=200):
    """Every final cut covers each light once (on a sample of points), the radiance is the sum of
    its nodes' estimates, and every node's ordinary bound is within the final threshold."""
    from jaxcuts._radiometry import contribution
    from jaxcuts._spatial import node_bounds_at

    cut = res.cut
    np.testing.assert_array_equal((cut >= 0).sum(1), res.cut_size)
    lights = scene.lights
    mt = scene.material_table
    rng = np.random.default_rng(0)
    check = rng.choice(len(pts), size=min(200, len(pts)), replace=False)
    for i in check:
        assert covers_each_light_once(tree, cut[i]), i
    # bounds of every node of every cut (ordinary bound, leaves 0) against the final threshold
    bound = node_bounds_at(tree, lights, pts, mt, cut)
    rows, cols = np.nonzero(cut >= 0)
    node = cut[rows, cols]
    rep = tree.rep[node]
    m = pts.material[rows]
    v = vis(pts.position[rows], pts.normal[rows], rep)
    c = np.asarray(contribution(pts.position[rows], pts.normal[rows], pts.wo[rows], mt.albedo[m],
                                mt.specular[m], mt.exponent[m], lights.kind[rep], lights.position[rep],
                                lights.normal[rep], tree.intensity[node], v.astype(np.float32)))
    est = np.zeros((len(pts), 3))
    np.add.at(est, rows, c)
    np.testing.assert_allclose(res.radiance, est, rtol=2e-4, atol=1e-7)
    thr = 0.02 * np.asarray(jc.luminance(est))
    ok = (bound.max(1) <= thr * (1 + 1e-4) + 1e-12) | (res.cut_size >= max_cut)
    assert ok.all(), np.nonzero(~ok)[0][:10]


def test_every_final_cut_is_valid_and_meets_the_lightcuts_criterion(small_run):
    scene, pts, tree, vis, res = small_run
    _assert_cuts_meet_the_criterion(scene, pts, tree, vis, res)
    # over-split statistic: non-negative, at most the cut, and present
    assert np.all(res.over_split >= 0) and np.all(res.over_split <= res.cut_size)
    # the per-point steps: the nodes of the cut the point started from, plus two per split
    size0 = res.start_size
    first = res.wave == 0  # the first wave starts from the representative's cut
    np.testing.assert_array_equal(size0[first], res.initial.size[res.cluster[first]])
    steps = res.search_steps
    assert np.all(steps >= size0)
    assert np.all((steps - size0) % 2 == 0)
    np.testing.assert_array_equal(res.cut_size, size0 + (steps - size0) // 2)
    assert res.wave.max() == 1
    assert res.over_split_all is not None and np.all(res.over_split <= res.over_split_all)


def test_spatial_matches_exact_on_cornell_within_lightcuts_tolerance(scenes_dir, tmp_path):
    import os

    from conftest import relative_luminance_error
    from jaxcuts._loader import load_scene
    from jaxcuts._spatial import write_cluster_png

    path = os.path.join(scenes_dir, "cornell.toml")
    if not os.path.exists(path):
        pytest.skip("scenes/cornell.toml not written yet")
    from jaxcuts.bench._common import sample_pixels

    scene = load_scene(path, width=64, height=48)
    exact = None
    # the defaults (small clusters fall back to the roots), big clusters
    for grid_res in (40, 8):
        r = jc.render(scene, "spatial", grid_res=grid_res, count_over_split=True)
        if exact is None:  # the exact sum on 600 hit pixels (the slow part of this test)
            px = sample_pixels(r.gbuffer, 600, seed=0)
            exact = jc.render(scene, "exact", pixels=px).pixel_values
        err, signed = relative_luminance_error(r.image.reshape(-1, 3)[px], exact, floor=1e-6)
        assert err.mean() <= 0.022 and np.percentile(err, 95) <= 0.055, (grid_res, err.mean())
        s = r.stats
        assert s["clusters"] >= 1 and s["search_steps_mean"] >= s["search_steps_points_mean"]
        assert "over_split_mean" in s and s["points_per_cluster_mean"] >= 1
    assert s["points_per_cluster_mean"] > 5  # grid_res 8: big clusters
    png = write_cluster_png(tmp_path / "clusters.png", r, scene)
    assert png.stat().st_size > 0


# --------------------------------------------------------------------------------------------
# The progressive update by refinement: the meet of cuts, spread samples
# --------------------------------------------------------------------------------------------


def _random_cut(tree, rng, splits):
    cut = [int(r) for r in tree.roots]
    for _ in range(splits):
        i = int(rng.integers(len(cut)))
        nd = cut[i]
        if tree.left[nd] >= 0:
            cut[i:i + 1] = [int(tree.left[nd]), int(tree.right[nd])]
    return cut


def _strict_ancestors(tree, nodes):
    out = set()
    for nd in nodes:
        p = int(tree.parent[nd])
        while p >= 0 and p not in out:
            out.add(p)
            p = int(tree.parent[p])
    return out


def test_meet_of_cuts_is_the_boundary_of_the_nodes_every_cut_split(small_run):
    from jaxcuts._spatial import meet_of_cuts

    _, _, tree, _, _ = small_run
    rng = np.random.default_rng(5)
    cuts = [_random_cut(tree, rng, int(rng.integers(0, 80))) for _ in range(12)]
    group = np.array([0, 0, 0, 1, 1, 2, 2, 2, 2, 4, 4, 4])  # group 3 is empty
    arr = np.full((len(cuts), max(map(len, cuts))), -1, np.int32)
    for i, c in enumerate(cuts):
        arr[i, :len(c)] = c
    meet = meet_of_cuts(tree, arr, group, 5)
    assert meet.shape[0] == 5
    for g in range(5):
        row = [int(x) for x in meet[g] if x >= 0]
        assert covers_each_light_once(tree, row), g
        members = [cuts[i] for i in range(len(cuts)) if group[i] == g]
        if not members:
            assert sorted(row) == sorted(int(r) for r in tree.roots)
            continue
        common = set.intersection(*[_strict_ancestors(tree, c) for c in members])
        for nd in row:  # not split by all, its parent split by all
            assert nd not in common and (tree.parent[nd] < 0 or int(tree.parent[nd]) in common)
        # coarser than (or equal to) every member: each member node lies at or below the meet
        for c in members:
            assert all(nd in row or _strict_ancestors(tree, [nd]) & set(row) for nd in c)
    # the meet of one cut is that cut
    one = meet_of_cuts(tree, arr[:1], np.zeros(1, int), 1)
    assert sorted(int(x) for x in one[0] if x >= 0) == sorted(cuts[0])


def test_spread_rank_takes_evenly_spaced_points_first():
    from jaxcuts._spatial import _spread_rank

    cluster = np.array([0] * 10 + [1] * 3 + [2])
    rank = np.array(list(range(10)) + [0, 1, 2, 0])
    size = np.array([10] * 10 + [3] * 3 + [1])
    got = _spread_rank(rank, size, cluster, 4)
    # cluster 0: ranks 0, 2, 5, 7 first (floor(j * 10 / 4)), then the rest in scan order
    np.testing.assert_array_equal(got[:10], [0, 4, 1, 5, 6, 2, 7, 3, 8, 9])
    np.testing.assert_array_equal(got[10:], [0, 1, 2, 0])


def test_refine_later_waves_start_from_the_meet_of_the_first(small_run):
    from jaxcuts._spatial import MIN_CLUSTER, meet_of_cuts

    scene, pts, tree, _, res = small_run
    first = res.wave == 0
    later_cut = res.cuts_used[1]
    size = res.clustering.size
    samples = np.nonzero(first & (size[res.cluster] >= MIN_CLUSTER))[0]  # not the fallback's
    uc, grp = np.unique(res.cluster[samples], return_inverse=True)
    meet = meet_of_cuts(tree, res.cut[samples], grp, len(uc))
    assert len(uc) > 4
    for j, k in enumerate(uc[::4]):
        want = sorted(int(x) for x in meet[4 * j] if x >= 0)
        assert sorted(int(x) for x in later_cut.cut[k] if x >= 0) == want
    # the representative is in the first wave; its size per cluster: an eighth of the cluster, 4
    # to 16 points (the whole cluster where it is smaller, or falls back)
    assert np.all(res.wave[res.clustering.representative] == 0)
    want = np.minimum(size, np.clip(np.ceil(size / 8), 4, 16))
    want = np.where(size >= MIN_CLUSTER, want, size)
    np.testing.assert_array_equal(np.bincount(res.cluster[first], minlength=len(size)), want)
    assert np.any(res.wave == 1) and np.any(want < np.minimum(size, 16))


def test_local_meets_are_the_meets_of_the_nearest_samples(small_run):
    from jaxcuts._spatial import LOCAL_CHOICES, _local_meets, meet_of_cuts

    _, pts, tree, _, res = small_run
    samples = np.nonzero(res.wave == 0)[0]
    later = np.nonzero(res.wave == 1)[0]
    rows, group, kp = _local_meets(tree, pts.position, res.cluster, later, samples, res.cut[samples])
    # each cluster's number of samples, by leave-one-out
    assert np.all(np.isin(kp, LOCAL_CHOICES)) and len(np.unique(kp)) > 1
    assert group.shape == later.shape and rows.shape[0] == group.max() + 1
    rng = np.random.default_rng(1)
    for i in rng.choice(len(later), size=min(25, len(later)), replace=False):
        p = later[i]
        same = samples[res.cluster[samples] == res.cluster[p]]
        d = np.linalg.norm(pts.position[same].astype(np.float64) - pts.position[p], axis=1)
        near = same[np.argsort(d, kind="stable")[:kp[i]]]
        want = meet_of_cuts(tree, res.cut[near], np.zeros(len(near), int), 1)[0]
        assert sorted(int(x) for x in rows[group[i]] if x >= 0) == sorted(int(x) for x in want if x >= 0)
        # finer than (or equal to) the meet of all the cluster's samples
        allm = meet_of_cuts(tree, res.cut[same], np.zeros(len(same), int), 1)[0]
        assert (rows[group[i]] >= 0).sum() >= (allm >= 0).sum()


def test_leave_one_out_over_split_and_local_sizes(small_run):
    """`_loo_over_split` counts the nodes of the meet of the other samples' cuts strictly below
    the left-out sample's cut (a plain parent walk as the reference); `_local_sizes` gives each
    cluster the smallest choice within the budget."""
    from jaxcuts._spatial import (LOCAL_CHOICES, _group_rows, _local_sizes, _loo_over_split,
                                  meet_of_cuts)

    scene, pts, tree, vis, res = small_run
    left, right = np.asarray(tree.left, np.int32), np.asarray(tree.right, np.int32)
    roots, nn = np.asarray(tree.roots, np.int32), int(tree.num_nodes)
    parent = np.asarray(tree.parent)
    rng = np.random.default_rng(3)
    samples = np.nonzero(res.wave == 0)[0]
    cuts = np.ascontiguousarray(res.cut[samples], np.int32)
    members = np.stack([rng.permutation(len(samples))[:3] for _ in range(40)])
    members[::5, 2] = -1
    own = rng.integers(0, len(samples), 40)
    got = _loo_over_split(left, right, roots, nn, cuts[np.r_[own, np.arange(len(samples))]],
                          np.where(members >= 0, members + 40, -1))
    for g in range(40):
        mem = members[g][members[g] >= 0]
        meet = meet_of_cuts(tree, cuts[mem], np.zeros(len(mem), int), 1)[0]
        mine = set(int(x) for x in cuts[own[g]] if x >= 0)
        want = 0
        for nd in meet[meet >= 0]:
            up = parent[nd]
            while up >= 0 and int(up) not in mine:
                up = parent[up]
            want += up >= 0
        assert got[g] == want
    # sizes: with an infinite budget the smallest choice, with a negative one... (none fits)
    uc, scl = np.unique(res.cluster[samples], return_inverse=True)
    table = _group_rows(scl, len(uc))
    pos = pts.position[samples].astype(np.float64)
    many = np.bincount(scl) > 1
    k_inf = _local_sizes(tree, pos, scl, table, res.cut[samples], 8, np.inf)
    assert np.all(k_inf[many] == LOCAL_CHOICES[0]) and np.all(k_inf[~many] == 8)
    assert np.all(_local_sizes(tree, pos, scl, table, res.cut[samples], 8, -1.0) == 8)


def test_over_split_counts_equal_a_plain_count(small_run):
    """`over_split_counts` (distinct parents, stamps) against the plain count: every cut node's
    parent bound at the point against the final threshold, and membership in the start rows by
    sets."""
    from jaxcuts._spatial import count_over_split, node_bounds_at, over_split_counts

    scene, pts, tree, _, res = small_run
    rng = np.random.default_rng(11)
    cut = res.cut.copy()
    cut[rng.random(cut.shape) < 0.05] = -1  # holes: rows need not be packed
    start = np.where(rng.random(cut.shape) < 0.5, cut, rng.integers(-1, tree.num_nodes, cut.shape))
    parent = np.where(cut >= 0, np.asarray(tree.parent)[np.maximum(cut, 0)], -1)
    bound = node_bounds_at(tree, scene.lights, pts, scene.material_table, parent)
    thr = (0.02 * np.asarray(jc.luminance(res.radiance.astype(np.float64)))).astype(np.float32)
    ok = (parent >= 0) & (bound <= thr[:, None])
    inside = np.array([[c in set(start[i][start[i] >= 0].tolist()) for c in cut[i]]
                       for i in range(len(cut))]) & (cut >= 0)
    paper, every = over_split_counts(tree, scene.lights, pts, scene.material_table, cut,
                                     res.radiance, 0.02, start=start)
    np.testing.assert_array_equal(every, ok.sum(1))
    np.testing.assert_array_equal(paper, (ok & inside).sum(1))
    assert every.sum() > paper.sum() > 0
    only, none = over_split_counts(tree, scene.lights, pts, scene.material_table, cut,
                                   res.radiance, 0.02, start=start, every=False)
    assert none is None
    np.testing.assert_array_equal(only, paper)
    np.testing.assert_array_equal(
        count_over_split(tree, scene.lights, pts, scene.material_table, cut, res.radiance, 0.02),
        every)


def test_meets_split_over_threads_are_the_one_thread_ones(small_run, monkeypatch):
    """The meets' loops split their rows over threads (`_in_threads`): every value is the one a
    single thread computes, whatever the number of threads and the split."""
    from jaxcuts._config import render_threads
    from jaxcuts._spatial import _loo_over_split, _meet_rows, _nearest_slots, meets

    scene, pts, tree, vis, res = small_run
    walk = (np.asarray(tree.left, np.int32), np.asarray(tree.right, np.int32),
            np.asarray(tree.roots, np.int32), int(tree.num_nodes))
    rng = np.random.default_rng(5)
    cuts = np.ascontiguousarray(res.cut, np.int32)
    members = rng.integers(-1, len(cuts), (257, 5))
    pos = pts.position.astype(np.float64)
    cand = rng.integers(-1, len(pos), (301, 9))

    def run():
        return (_meet_rows(*walk, cuts, members, True), _loo_over_split(*walk, cuts, members),
                _nearest_slots(pos[:301], pos, cand, 4, rng_k))

    rng_k = rng.integers(1, 5, 301)
    with render_threads(1):
        one = run()
    monkeypatch.setattr(meets, "MIN_THREAD_ROWS", 7)  # many uneven shares
    for threads in (2, 3, 8):
        with render_threads(threads):
            got = run()
        for a, b in zip(one[0], got[0]):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(one[1], got[1])
        np.testing.assert_array_equal(one[2], got[2])
