"""Image-coherence baselines (reconstruction cuts, coherent lightcuts) and the coherence metric."""

import dataclasses
import math
import os

import numpy as np
import pytest

import jaxcuts as jc
from jaxcuts import _coherence as C

from conftest import SCENES, relative_luminance_error
from helpers import covers_each_light_once, is_below, quad


def _random_tree(n=200, seed=0):
    rng = np.random.default_rng(seed)
    lights = jc.Lights.concat([
        jc.Lights.omni(rng.uniform(-1, 1, (n // 2, 3)), rng.uniform(0.1, 1, (n // 2, 3))),
        jc.Lights.oriented(rng.uniform(-1, 1, (n - n // 2, 3)), np.tile([0, -1.0, 0], (n - n // 2, 1)),
                           rng.uniform(0.1, 1, (n - n // 2, 3))),
    ])
    return jc.build_tree(lights, scene_diagonal=3.0, seed=seed)


def _random_cut(tree, rng, p_split=0.7):
    cut, stack = [], list(np.asarray(tree.roots))
    while stack:
        v = int(stack.pop())
        if tree.left[v] >= 0 and rng.random() < p_split:
            stack += [int(tree.left[v]), int(tree.right[v])]
        else:
            cut.append(v)
    return np.array(cut)


def test_merge_cuts_refine_and_coarsen():
    tree = _random_tree()
    rng = np.random.default_rng(1)
    cuts = [[_random_cut(tree, rng) for _ in range(4)] for _ in range(5)]
    group = np.concatenate([np.full(len(c), g) for g, cs in enumerate(cuts) for c in cs])
    nodes = np.concatenate([c for cs in cuts for c in cs])
    for mode in ("fine", "coarse"):
        gm, nm = C.merge_cuts(tree, group, nodes, mode=mode)
        for g, cs in enumerate(cuts):
            merged = nm[gm == g]
            assert covers_each_light_once(tree, merged)
            for c in cs:
                for v in merged:  # every merged node is below (fine) / above (coarse) a node of c
                    if mode == "fine":
                        assert any(is_below(tree, int(v), int(u)) for u in c)
                    else:
                        assert any(is_below(tree, int(u), int(v)) for u in c)
            sizes = [len(c) for c in cs]
            if mode == "fine":
                assert len(merged) >= max(sizes)
            else:
                assert len(merged) <= min(sizes)


def test_pixel_blocks_cover_every_pixel_once():
    for h, w, b in [(48, 64, 8), (37, 23, 8), (1, 9, 4), (10, 1, 3), (5, 5, 1)]:
        block, corners, (nbr, nbc) = C.pixel_blocks(h, w, b)
        assert block.shape == (h * w,) and len(corners) == nbr * nbc
        assert block.min() >= 0 and block.max() < len(corners)
        r, c = np.divmod(np.arange(h * w), w)
        cr, cc = np.divmod(corners[block], w)
        # each pixel lies inside the rectangle of its block's corners
        assert np.all((cr[:, 0] <= r) & (r <= cr[:, 3]) & (cc[:, 0] <= c) & (c <= cc[:, 3]))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_subdivide_terminates_and_covers_every_pixel_once(seed):
    rng = np.random.default_rng(seed)
    h, w = 45, 70
    calls = []

    def is_leaf(r0, r1, c0, c1):
        calls.append(len(r0))
        return rng.random(len(r0)) < 0.3

    leaves, forced = C.subdivide(h, w, 16, 2, is_leaf)
    cover = np.zeros((h, w), int)
    for r0, r1, c0, c1 in leaves:
        assert r1 > r0 and c1 > c0
        cover[r0:r1, c0:c1] += 1
    assert np.all(cover == 1)
    assert len(calls) <= 5  # 16 -> 8 -> 4 -> 2: at most four rounds of tests
    sizes = np.maximum(leaves[:, 1] - leaves[:, 0], leaves[:, 3] - leaves[:, 2])
    assert np.all(sizes[forced] <= 2)


def test_block_bound_is_the_largest_rescaled_sample_bound():
    import jax
    import jax.numpy as jnp

    from jaxcuts._bounds import NodeData, PointData, error_bound

    tree = _random_tree(64)
    nd = NodeData(*(jnp.asarray(a) for a in (tree.kind, tree.bbox_min, tree.bbox_max, tree.cone_axis,
                                             tree.cone_cos, tree.intensity)))
    rng = np.random.default_rng(0)
    xs = rng.uniform(-0.5, 0.5, (3, 3)).astype(np.float32) + np.array([0, -2.0, 0], np.float32)
    n = np.tile(np.array([0, 1.0, 0], np.float32), (3, 1))
    wo = n.copy()
    scale = np.array([1.0, 2.0, 0.0], np.float32)
    extra = np.concatenate([xs, n, wo, scale[:, None]], axis=1)[None]  # (1, 3, 10)
    alb = np.full((1, 3), 0.5, np.float32)
    zero = np.zeros((1, 3), np.float32)
    pt = PointData(jnp.asarray(xs[:1]), jnp.asarray(n[:1]), jnp.asarray(wo[:1]), jnp.asarray(alb),
                   jnp.asarray(zero), jnp.zeros(1, jnp.float32), jnp.asarray(extra))
    # jitted: one compilation each is much faster than op-by-op dispatch of the bounds
    got = np.asarray(jax.jit(C.block_bound)(PointData(*(a[:, None] for a in pt)),
                                            NodeData(*(a[None] for a in nd[:6]))))[0]
    bounds = np.asarray(jax.jit(jax.vmap(error_bound, in_axes=(0,) * 6 + (None,) * 6))(
        jnp.asarray(xs[:2]), jnp.asarray(n[:2]), jnp.asarray(wo[:2]), jnp.asarray(np.repeat(alb, 2, 0)),
        jnp.asarray(np.repeat(zero, 2, 0)), jnp.zeros(2, jnp.float32), *nd[:6]))  # unbounded
    want = np.zeros(len(tree.kind))
    for k in range(2):
        want = np.maximum(want, bounds[k] * scale[k])
    np.testing.assert_allclose(got, want, rtol=1e-5)


def _quad_scene(distance, side, width=64, height=48, fov=40.0):
    v, f = quad((0, 0, 0), side / 2, normal_axis=2)
    cam = jc.Camera(eye=(0, 0, distance), target=(0, 0, 0), up=(0, 1, 0), fov_deg=fov, width=width,
                    height=height)
    lights = jc.Lights.omni([[0, 0, 1.0]], [[1, 1, 1]])
    return jc.Scene([jc.Mesh(v, f, material=jc.Diffuse())], lights, cam)


@pytest.mark.parametrize("distance,side", [(5.0, 1.0), (12.0, 3.0)])
def test_image_coherence_of_a_quad_facing_the_camera(distance, side):
    scene = _quad_scene(distance, side)
    f = 0.5 * 48 / math.tan(math.radians(40.0) / 2)
    analytic = (distance / f) ** 2  # world area s^2 over projected (s f / d)^2 pixels^2
    assert C.focal_pixels(scene.camera) == pytest.approx(f)
    got = C.image_coherence(scene)
    assert got == pytest.approx(analytic, rel=1e-5)
    assert C.image_coherence(scene, mode="pixels") == pytest.approx(analytic, rel=1e-4)
    # twice as far: four times the ratio
    far = C.image_coherence(_quad_scene(2 * distance, side))
    assert far == pytest.approx(4 * got, rel=1e-5)


# --------------------------------------------------------------------------------------------
# Against exact on the Cornell box
# --------------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def cornell():
    loader = pytest.importorskip("jaxcuts._loader")
    scene = loader.load_scene(os.path.join(SCENES, "cornell.toml"), width=64, height=48)
    exact = jc.render(scene, "exact")
    lc = jc.render(scene, "lightcuts")
    hit = exact.gbuffer.hit.ravel()
    err, _ = relative_luminance_error(lc.image.reshape(-1, 3)[hit], exact.image.reshape(-1, 3)[hit])
    return scene, exact, lc, err


OPTIONS = {"reconstruction": dict(block_size=4), "coherent": dict(max_block=16, min_block=2)}


@pytest.fixture(scope="module")
def baseline(cornell):
    """Each baseline's full render of the Cornell box, rendered once for the module."""
    scene = cornell[0]
    cache = {}

    def get(method):
        if method not in cache:
            cache[method] = jc.render(scene, method, **OPTIONS[method])
        return cache[method]

    return get


@pytest.mark.parametrize("method", ["reconstruction", "coherent"])
def test_baseline_against_exact_on_cornell(cornell, baseline, method):
    scene, exact, lc, lc_err = cornell
    res = baseline(method)
    hit = exact.gbuffer.hit.ravel()
    err, signed = relative_luminance_error(res.image.reshape(-1, 3)[hit], exact.image.reshape(-1, 3)[hit])
    assert err.mean() <= 1.5 * lc_err.mean() + 1e-4
    assert np.percentile(err, 95) <= 0.08
    assert abs(signed.mean()) <= 0.02
    st = res.stats
    for key in ("cut_size_mean", "search_steps_mean", "shadow_rays_mean", "time_search_s",
                "time_visibility_s"):
        assert key in st and np.isfinite(st[key])
    if method == "reconstruction":
        assert st["search_steps_mean"] < lc.stats["search_steps_mean"]
        assert 0.1 < st["interpolated_fraction"] < 1.0
        from jaxcuts._cuts import CutResult

        if "cut_visible" in {f.name for f in dataclasses.fields(CutResult)}:
            assert st["shadow_rays_corner_retrace"] == 0  # the search's own corner visibility is reused
    else:
        # at 64x48 the Cornell box is not coherent enough for coherent lightcuts to save steps
        # (the paper's point); its blocks still share cuts
        assert st["leaves"] > 0 and st["leaf_pixels_mean"] > 2
        assert st["per_pixel_fraction"] < 0.5


def test_reconstruction_on_a_pixel_subset_matches_the_full_render(cornell, baseline):
    scene, exact, _, _ = cornell
    full = baseline("reconstruction")
    pix = np.flatnonzero(exact.gbuffer.hit.ravel())[::7]
    sub = jc.render(scene, "reconstruction", block_size=4, pixels=pix)
    assert sub.stats["extra_camera_rays"] > 0
    np.testing.assert_allclose(sub.pixel_values, full.image.reshape(-1, 3)[pix], rtol=1e-4, atol=1e-6)


# --------------------------------------------------------------------------------------------
# Smoke tests of the figures (--quick: 24x18; about 13-15 s each with a warm compilation cache)
# --------------------------------------------------------------------------------------------

@pytest.mark.slow
def test_fig4_quick(tmp_path):
    import json

    from jaxcuts.bench import fig4

    out, plot = tmp_path / "fig4.json", tmp_path / "fig4.png"
    assert fig4.main(["--quick", "--out", str(out), "--plot", str(plot)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [(r["shape"], r["emitters"]) for r in rows] == [("planar", 1), ("planar", 4), ("spherical", 1),
                                                         ("spherical", 4)]
    for r in rows:
        assert r["lights"] == 512 and r["lightcuts_steps"] > 0 and r["spatial_steps"] > 0
        assert r["lightcuts_time_s"] > 0 and r["spatial_time_s"] > 0
        assert r["spatial_speedup"] == pytest.approx(r["lightcuts_time_s"] / r["spatial_time_s"] - 1)
        assert r["spatial_steps_saved"] == pytest.approx(r["lightcuts_steps"] / r["spatial_steps"] - 1)
    assert plot.stat().st_size > 10_000


@pytest.mark.slow
def test_fig6_quick(tmp_path):
    import json

    from jaxcuts.bench import fig6

    out, plot = tmp_path / "fig6.json", tmp_path / "fig6.png"
    assert fig6.main(["--quick", "--out", str(out), "--plot", str(plot)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [r["scale"] for r in rows] == [0.3, 0.6, 1.0]
    coh = [r["coherence"] for r in rows]
    assert coh[0] < coh[1] < coh[2]  # dollying away: more scene per pixel
    for r in rows:
        for m in ("spatial", "reconstruction", "coherent"):
            assert np.isfinite(r[f"{m}_speedup"]) and r[f"{m}_steps"] > 0
    assert plot.stat().st_size > 10_000
