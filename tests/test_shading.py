"""Differentiable shading with fixed cuts: it reproduces the renders, and its gradients are right.

Gradients are checked against central finite differences of a loss that is quadratic in the
intensities and albedos (so central differences are exact up to float32 rounding); positions and
exponents, nonlinear, use a step chosen for float32.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcuts as jc
from helpers import three_kinds_scene
from jaxcuts import _shading as sh
from jaxcuts._radiometry import contribution
from jaxcuts._render import gbuffer
from jaxcuts._tree import tree_for


def _scene(seed=0, size=(24, 18)):
    return three_kinds_scene(seed, size, counts=(16, 32, 6), sphere_subdivisions=1)[0]


def _points(scene, spp=1):
    _, pts, hit, _ = gbuffer(scene, spp=spp)
    return pts.subset(np.nonzero(hit)[0])


def _random_cuts(tree, n, rng, splits=12):
    """`n` random valid cuts: from the roots, split a random internal node `splits` times."""
    rows = []
    for _ in range(n):
        cut = list(np.asarray(tree.roots))
        for _ in range(splits):
            inner = [i for i, c in enumerate(cut) if tree.left[c] >= 0]
            if not inner:
                break
            i = inner[rng.integers(len(inner))]
            c = cut.pop(i)
            cut += [int(tree.left[c]), int(tree.right[c])]
        rows.append(cut)
    k = max(map(len, rows))
    return np.array([r + [-1] * (k - len(r)) for r in rows], np.int32)


@pytest.fixture(scope="module")
def setup():
    scene = _scene()
    tree = tree_for(scene)
    pts = _points(scene)
    rng = np.random.default_rng(1)
    cuts = sh.cut_set(scene, pts, _random_cuts(tree, len(pts), rng), tree=tree)
    base = jc.render(scene, "exact")
    result = dataclasses.replace(base, method="lightcuts", cuts=cuts)
    f, params = sh.shading_function(scene, result, chunk=1024)
    return scene, tree, pts, cuts, result, f, params


def test_node_sums_match_tree(setup):
    scene, tree, *_ = setup
    got = sh.node_intensity(jnp.asarray(scene.lights.intensity), jnp.asarray(tree.left),
                            jnp.asarray(tree.right), tree.levels, tree.num_nodes)
    np.testing.assert_allclose(np.asarray(got), tree.intensity, rtol=1e-5, atol=1e-6)


def test_random_cuts_are_cuts(setup):
    _, tree, _, cuts, *_ = setup
    assert sh.check_cuts(tree, cuts.nodes[:20])
    assert sh.check_cuts(tree, sh.coarse_cut(tree, 4)[None])
    bad = cuts.nodes[:1].copy()
    bad[0, 0] = bad[0, 1]
    assert not sh.check_cuts(tree, bad)


def test_exact_cut_reproduces_exact_render():
    scene = _scene(seed=3, size=(20, 16))
    tree = tree_for(scene)
    ref = jc.render(scene, "exact", spp=2)
    pts = _points(scene, spp=2)
    cuts = sh.cut_set(scene, pts, sh.leaf_cut(tree, len(pts)), tree=tree)
    f, params = sh.shading_function(scene, dataclasses.replace(ref, cuts=cuts), chunk=4096)
    img = np.asarray(f(params))
    assert img.shape == ref.image.shape
    np.testing.assert_allclose(img, ref.image, rtol=1e-5, atol=1e-6 * ref.image.max())


def test_random_cut_matches_direct_estimate(setup):
    """The image equals the per-point sum over the cut of `contribution` at the representatives
    with the tree's stored node intensities (an independent evaluation, numpy-side gathers)."""
    scene, tree, pts, cuts, result, f, params = setup
    mt = scene.material_table
    nodes = cuts.nodes
    ok = nodes >= 0
    c = np.maximum(nodes, 0)
    rep = tree.rep[c]
    m = pts.material[:, None]
    est = contribution(pts.position[:, None], pts.normal[:, None], pts.wo[:, None], mt.albedo[m],
                       mt.specular[m], mt.exponent[m], tree.kind[c].astype(np.int32),
                       scene.lights.position[rep], scene.lights.normal[rep], tree.intensity[c],
                       (cuts.visible & ok).astype(np.float32))
    rad = np.asarray(est, np.float64).sum(1)
    h, w = result.image.shape[:2]
    img = np.zeros((h * w, 3))
    np.add.at(img, pts.pixel, rad)
    np.testing.assert_allclose(np.asarray(f(params)), img.reshape(h, w, 3), rtol=1e-5,
                               atol=1e-6 * img.max())


def _loss_fn(f, target):
    def loss(p):
        return 0.5 * jnp.sum((f(p) - target) ** 2)
    return loss


def _fd_check(loss, params, key, direction, h):
    g = jax.grad(loss)(params)[key]
    analytic = float(jnp.sum(g * direction))
    up = loss(dict(params, **{key: params[key] + h * direction}))
    dn = loss(dict(params, **{key: params[key] - h * direction}))
    numeric = float(up - dn) / (2 * h)
    return analytic, numeric


@pytest.mark.parametrize("key, h", [("intensity", 0.05), ("albedo", 0.05), ("position", 2e-3),
                                    ("exponent", 0.5)])
def test_gradients_match_finite_differences(setup, key, h):
    scene, tree, pts, cuts, result, f, params = setup
    rng = np.random.default_rng({"intensity": 2, "albedo": 3, "position": 4, "exponent": 5}[key])
    target = jnp.asarray(np.asarray(f(params)) * rng.uniform(0.5, 1.5, result.image.shape), jnp.float32)
    # Perturb the starting point so the loss is not at a special point.
    start = dict(params, intensity=params["intensity"] * jnp.asarray(rng.uniform(0.7, 1.3, (len(scene.lights), 1)),
                                                                     jnp.float32))
    loss = _loss_fn(f, target)
    for trial in range(3):
        d = jnp.asarray(rng.normal(size=params[key].shape), jnp.float32)
        if key == "exponent":
            d = d * jnp.asarray(mt_glossy(scene), jnp.float32)
        a, n = _fd_check(loss, start, key, d, h)
        assert abs(a) > 0
        rel = abs(a - n) / abs(a)
        assert rel < 1e-2, (key, trial, a, n, rel)


def mt_glossy(scene):
    return scene.material_table.glossy.astype(np.float32)


def test_single_light_gradients(setup):
    """Per-coordinate check for a few random lights (the gradient of one light's intensity is the
    image it lights, as seen through its cut nodes)."""
    scene, tree, pts, cuts, result, f, params = setup
    rng = np.random.default_rng(7)
    target = jnp.zeros(result.image.shape, jnp.float32)
    loss = _loss_fn(f, target)
    g = jax.grad(loss)(params)["intensity"]
    for j in rng.choice(len(scene.lights), 4, replace=False):
        for ch in range(3):
            e = jnp.zeros_like(params["intensity"]).at[j, ch].set(1.0)
            h = 0.05 * float(params["intensity"][j, ch])
            up = loss(dict(params, intensity=params["intensity"] + h * e))
            dn = loss(dict(params, intensity=params["intensity"] - h * e))
            num = float(up - dn) / (2 * h)
            a = float(g[j, ch])
            assert abs(a - num) <= 1e-2 * abs(a) + 1e-6 * float(loss(params)), (j, ch, a, num)


def test_jvp_and_vmap(setup):
    scene, tree, pts, cuts, result, f, params = setup
    rng = np.random.default_rng(9)
    d = jnp.asarray(rng.normal(size=params["intensity"].shape), jnp.float32)
    out, tang = jax.jvp(lambda i: f(dict(params, intensity=i)), (params["intensity"],), (d,))
    # Linear in the intensities: the tangent is the image of the direction.
    np.testing.assert_allclose(np.asarray(tang), np.asarray(f(dict(params, intensity=d))), rtol=1e-4,
                               atol=1e-6 * float(jnp.abs(tang).max()))
    scales = jnp.asarray([0.5, 1.0, 2.0], jnp.float32)
    batched = jax.vmap(lambda s: f(dict(params, albedo=params["albedo"] * s, specular=params["specular"] * s)))(scales)
    np.testing.assert_allclose(np.asarray(batched[2]), 2 * np.asarray(out), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(np.asarray(batched[0]), 0.5 * np.asarray(out), rtol=1e-5, atol=1e-7)


def test_f_as_jit_argument(setup):
    *_, f, params = setup
    loss = jax.jit(lambda fn, p: jnp.sum(fn(p)))
    np.testing.assert_allclose(float(loss(f, params)), float(jnp.sum(f(params))), rtol=1e-6)


def test_fit_intensities_recovers_scales(setup):
    scene, tree, pts, cuts, result, f, params = setup
    # Two groups: omni lights and the rest; the target comes from the same cuts.
    groups = (scene.lights.kind != jc.OMNI).astype(np.int32)
    true = np.array([[1.6, 0.8, 1.2], [0.6, 1.4, 0.9]], np.float32)
    target = f(dict(params, intensity=params["intensity"] * jnp.asarray(true)[groups]))
    fit = sh.fit_intensities(scene, result, target, groups=groups, chunk=1024)
    np.testing.assert_allclose(fit.scale, true, rtol=1e-3)
    assert fit.loss < 1e-6 * fit.initial_loss


def test_no_cuts_is_an_error():
    scene = _scene(size=(8, 6))
    r = jc.render(scene, "exact")
    with pytest.raises(ValueError, match="no cuts"):
        sh.shading_function(scene, r)


def test_lightcuts_result_is_reproduced():
    """Once `render(..., "lightcuts")` fills `result.cuts`, the fixed-cut image is the render."""
    scene = _scene(seed=5, size=(16, 12))
    r = jc.render(scene, "lightcuts", keep_cuts=True)
    assert r.cuts is not None
    f, params = sh.shading_function(scene, r)
    np.testing.assert_allclose(np.asarray(f(params)), r.image, rtol=1e-4, atol=1e-5 * r.image.max())
    # Without keep_cuts the cuts are searched again, with the same result.
    r2 = jc.render(scene, "lightcuts")
    assert r2.cuts is None
    f2, params2 = sh.shading_function(scene, r2)
    np.testing.assert_array_equal(np.asarray(f2(params2)), np.asarray(f(params)))
