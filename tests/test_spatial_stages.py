"""The stages of the spatial method (`jaxcuts._spatial.driver`), each called alone on a tiny
Cornell box, and their composition against the whole method (docs/design.md §4)."""

import os

import numpy as np
import pytest

import jaxcuts as jc
from helpers import covers_each_light_once
from jaxcuts._spatial import driver as D
from jaxcuts._spatial import (LOCAL, LOCAL_CHOICES, MAX_SAMPLES, MIN_CLUSTER, MIN_SAMPLES,
                              SAMPLE_SHARE, cluster_points, make_grid)

W, H = 32, 24
GRID_RES = 3  # big cells for a 32x24 image: clusters both under and over `MIN_CLUSTER`


@pytest.fixture(scope="module")
def setup(scenes_dir):
    """The scene, the problem `spatial_search` solves for it, and the clustering."""
    from jaxcuts._embree import LightVisibility, tracer_for
    from jaxcuts._render import gbuffer
    from jaxcuts._tree import tree_for

    scene = jc.load_scene(os.path.join(scenes_dir, "cornell.toml"), width=W, height=H)
    _, pts, hit, _ = gbuffer(scene)
    pts = pts.subset(np.nonzero(hit)[0])
    tree = tree_for(scene, 0)
    vis = LightVisibility(tracer_for(scene), scene.lights)
    pb = D.SearchProblem(tree, scene.lights, pts, scene.material_table, vis, 0.02, 1000,
                         return_cut=True)
    grid = make_grid(scene.bbox, GRID_RES)
    clustering = cluster_points(grid.cell_of(pts.position), pts.normal, pts.material, 10.0)
    return scene, pb, grid, clustering


@pytest.fixture(scope="module")
def staged(setup):
    """The driver's loop run by hand, stage by stage, keeping what each stage returned."""
    scene, pb, grid, clustering = setup
    waves = D.assign_waves(clustering)
    initial, _ = D.representative_cuts(pb, grid, clustering, waves.searched)
    st = D.WaveState.start(initial, len(pb.points))
    rec = dict(waves=waves, initial=initial, st=st, starts=[], parts=[], samples=[])
    last = int(waves.wave.max())
    for w in range(last + 1):
        idx = np.nonzero(waves.wave == w)[0]
        st.used.append(st.cuts)
        starts = D.wave_starts(pb, st, clustering.cluster, idx, w > 0)
        parts = D.search_wave(pb, st, idx, starts, True)
        rec["starts"].append((idx, starts))
        rec["parts"].append(parts)
        if w < last:
            D.update_cluster_cuts(pb, st, clustering.cluster, idx, waves.fallback, parts)
            rec["samples"].append((st.samples.copy(), st.sample_cut.copy()))
    rec["result"] = D.finish(pb, st, grid, clustering, initial, waves, {})
    return rec


def test_clustering_puts_every_point_in_one_cluster_of_its_cell(setup):
    _, pb, grid, cl = setup
    n = len(pb.points)
    assert cl.cluster.shape == (n,) and cl.size.sum() == n
    assert np.array_equal(np.bincount(cl.cluster, minlength=cl.num_clusters), cl.size)
    # a representative is the first point of its cluster in scan order, in its cluster's cell
    assert np.array_equal(cl.cluster[cl.representative], np.arange(cl.num_clusters))
    first = np.full(cl.num_clusters, n)
    np.minimum.at(first, cl.cluster, np.arange(n))
    assert np.array_equal(first, cl.representative)
    assert np.array_equal(grid.cell_of(pb.points.position)[cl.representative], cl.cell)


def test_assign_waves_sizes_the_samples_and_sends_small_clusters_first(setup):
    _, _, _, cl = setup
    w = D.assign_waves(cl)
    assert w.wave.shape == cl.cluster.shape and set(np.unique(w.wave)) == {0, 1}
    assert np.array_equal(w.searched, cl.size >= MIN_CLUSTER)
    assert np.array_equal(w.searched, D.searched_clusters(cl))
    assert w.fallback.any() and w.searched.any()  # both kinds in this fixture
    assert np.array_equal(w.fallback, ~w.searched[cl.cluster])
    assert np.all(w.wave[w.fallback] == 0)
    first = np.bincount(cl.cluster[w.wave == 0], minlength=cl.num_clusters)
    want = np.clip(np.ceil(SAMPLE_SHARE * cl.size), MIN_SAMPLES, MAX_SAMPLES)
    want = np.where(w.searched, np.minimum(want, cl.size), cl.size)
    assert np.array_equal(first, want)
    assert np.all(w.wave[cl.representative] == 0)  # spread: the representative first


def test_representative_cuts_cover_every_light_once(setup, staged):
    _, pb, _, cl = setup
    init, waves = staged["initial"], staged["waves"]
    assert init.cut.shape[0] == init.size.shape[0] == cl.num_clusters
    assert np.array_equal((init.cut >= 0).sum(1), init.size)
    for row in init.cut:
        assert covers_each_light_once(pb.tree, row)
    roots = np.sort(np.asarray(pb.tree.roots))
    for k in np.nonzero(~waves.searched)[0]:  # not searched: the roots, for free
        assert np.array_equal(np.sort(init.cut[k][init.cut[k] >= 0]), roots) and init.steps[k] == 0
    assert np.all(init.steps[waves.searched] > 0)


def test_wave_starts_are_the_clusters_cuts_then_local_meets(setup, staged):
    _, pb, _, cl = setup
    (idx0, s0), (idx1, s1) = staged["starts"]
    assert s0.cuts is staged["initial"] and s0.of is cl.cluster  # the first wave: the cluster's cut
    assert len(s1.cuts.cut) <= len(idx1) and s1.of[idx1].max() < len(s1.cuts.cut)
    for row in s1.cuts.cut:  # local meets: valid cuts
        assert covers_each_light_once(pb.tree, row)
    st = staged["st"]
    assert min(LOCAL_CHOICES) <= st.local_k_mean <= LOCAL
    assert np.array_equal(st.start_size[idx1], s1.cuts.size[s1.of[idx1]])


def test_search_wave_gives_every_point_a_full_cut(setup, staged):
    _, pb, _, _ = setup
    st = staged["st"]
    for (idx, _), parts in zip(staged["starts"], staged["parts"]):
        ids = np.concatenate([p[0] for p in parts])
        assert np.array_equal(np.sort(ids), idx)  # every point of the wave, once
        for ids, cut in parts:
            for i, row in zip(ids[:50], cut[:50]):
                assert covers_each_light_once(pb.tree, row) and (row >= 0).sum() == st.out["cut_size"][i]
    assert np.all(st.out["cut_size"] > 0) and np.all(st.out["search_steps"] > 0)
    assert np.isfinite(st.out["radiance"]).all()


def test_wave_samples_are_the_first_waves_searched_points(setup, staged):
    _, pb, _, _ = setup
    waves, res = staged["waves"], staged["result"]
    samples, sample_cut = staged["samples"][0]
    want = np.nonzero((waves.wave == 0) & ~waves.fallback)[0]
    assert np.array_equal(np.sort(samples), want)  # the fallback's points are no samples
    np.testing.assert_array_equal(sample_cut[:, :res.cut.shape[1]],
                                  res.cut[samples][:, :sample_cut.shape[1]])
    assert np.all(sample_cut[:, res.cut.shape[1]:] < 0)


def test_update_cluster_cuts_makes_the_meets_of_the_samples(setup, staged):
    from jaxcuts._spatial import meet_of_cuts

    _, pb, _, cl = setup
    st, res = staged["st"], staged["result"]
    assert len(st.used) == 2 and st.used[0] is staged["initial"]
    samples, _ = staged["samples"][0]
    uc, grp = np.unique(cl.cluster[samples], return_inverse=True)
    meets = meet_of_cuts(pb.tree, res.cut[samples], grp, len(uc))
    got = st.cuts.cut[uc]
    np.testing.assert_array_equal(got[:, :meets.shape[1]], meets)
    for row in st.cuts.cut:
        assert covers_each_light_once(pb.tree, row)


def test_the_stages_compose_to_the_whole_method(setup, staged):
    """The loop by hand is `spatial_search`, bit for bit, and `jc.render` shades the same."""
    scene, pb, _, _ = setup
    whole = D.spatial_search(pb.tree, pb.lights, pb.points, pb.materials, pb.visibility_fn,
                             scene.bbox, grid_res=GRID_RES, return_cut=True)
    mine = staged["result"]
    for key in ("radiance", "cut_size", "search_steps", "shadow_rays", "start_size", "wave"):
        np.testing.assert_array_equal(getattr(mine, key), getattr(whole, key), err_msg=key)
    np.testing.assert_array_equal(mine.cut, whole.cut)
    for key in ("clusters", "initial_cut_steps_total", "local_k_mean", "shadow_rays", "passes"):
        assert mine.stats[key] == whole.stats[key], key
    r = jc.render(scene, "spatial", grid_res=GRID_RES)
    assert r.stats["fallback_points"] == whole.stats["fallback_points"]
    per_pixel = np.asarray(r.maps["cut_size"]).reshape(-1)[np.asarray(pb.points.pixel)]
    np.testing.assert_array_equal(per_pixel, whole.cut_size)


def test_a_textured_surface_clusters_as_one_material():
    """Texels are material-table entries of their own (`Mesh.texture`); the paper's "same
    material" is the mesh's material, so a texture leaves the clustering as it is without one."""
    rng = np.random.default_rng(0)
    v = np.array([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]], np.float32)
    f = np.array([[0, 2, 1], [0, 3, 2]], np.int32)
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
    texture = rng.uniform(0.2, 0.8, (8, 8, 3)).astype(np.float32)
    lights = jc.Lights.oriented(rng.uniform([-1, 1.5, -1], [1, 1.6, 1], (64, 3)),
                                np.tile([0.0, -1.0, 0.0], (64, 1)), np.full((64, 3), 0.05))
    cam = jc.Camera(eye=(0, 2, 2), target=(0, 0, 0), up=(0, 1, 0), fov_deg=50, width=24, height=18)
    maps = []
    for tex in (None, texture):
        mesh = jc.Mesh(v, f, material=jc.Diffuse(albedo=(0.5, 0.5, 0.5)),
                       texture=tex, uv=None if tex is None else uv)
        scene = jc.Scene(meshes=[mesh], lights=lights, camera=cam)
        res = jc.render(scene, method="spatial", grid_res=4, angle_deg=10.0)
        maps.append(res.maps["cluster"])
    assert len(np.unique(maps[1][maps[1] >= 0])) > 0
    np.testing.assert_array_equal(maps[0], maps[1])
