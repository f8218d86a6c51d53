"""The VPL bound (docs/design.md §1): ``1 / d^2`` becomes ``1 / max(d^2, r^2)`` for lights with a
bound distance `r` (`Lights.min_distance`), in the one radiometry every part shares.

Checked here: ``G_upper`` stays an upper bound with the node's least `r` (random lights and
points, points inside the boxes included); `exact` equals a hand-written float64 sum; every method
keeps its accuracy against `exact` and its certified error bound; the differentiable image matches
the render and its position gradient finite differences; the removed-energy statistic equals a
brute-force sum; the loader reads ``light.vpl.min_distance``. That 0 means today's images bit for
bit is `tests/test_golden.py` (it renders with the bound off).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcuts as jc
from conftest import relative_luminance_error
from helpers import quad
from jaxcuts._bounds import error_bound
from jaxcuts._radiometry import LUMA, contribution
from jaxcuts._tree import build_tree, node_minimum

RTOL = 1e-5


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_bounded_G_upper_is_an_upper_bound():
    """For every internal node and point: bound (node's least r) >= Y(f G_i cos I_C) with each
    light's own r, over random omni and oriented lights, a third unbounded, points among them."""
    rng = np.random.default_rng(0)
    n = 150
    pos = rng.uniform(-1, 1, (n, 3))
    inten = rng.uniform(0, 1, (n, 3))
    lights = jc.Lights.concat([jc.Lights.omni(pos[:50], inten[:50]),
                               jc.Lights.oriented(pos[50:], rng.normal(size=(100, 3)), inten[50:])])
    r = rng.uniform(0.05, 0.6, n) * (rng.random(n) > 0.33)
    lights = lights.with_min_distance(r)
    tree = build_tree(lights, scene_diagonal=3.5)
    node_r2 = node_minimum(tree, np.square(r).astype(np.float32))
    for node in range(tree.num_lights, tree.num_nodes):  # the per-node minimum, by brute force
        assert node_r2[node] == np.square(r[tree.lights_of(node)]).astype(np.float32).min()
    p = 120
    x = np.concatenate([rng.uniform(-1, 1, (60, 3)), rng.uniform(-2.5, 2.5, (60, 3))]).astype(np.float32)
    nrm = _unit(rng.normal(size=(p, 3))).astype(np.float32)
    wo = _unit(rng.normal(size=(p, 3)))
    wo = np.where(np.sum(wo * nrm, 1, keepdims=True) < 0, -wo, wo).astype(np.float32)
    albedo = rng.uniform(0, 1, (p, 3)).astype(np.float32)
    spec = rng.uniform(0, 0.5, (p, 3)).astype(np.float32)
    expo = rng.choice([0.0, 8.0, 60.0], p).astype(np.float32)
    args = (x[:, None], nrm[:, None], wo[:, None], albedo[:, None], spec[:, None], expo[:, None],
            tree.kind[None], tree.bbox_min[None], tree.bbox_max[None], tree.cone_axis[None],
            tree.cone_cos[None], tree.intensity[None])
    bounded = np.asarray(jax.jit(error_bound)(*args, node_r2[None]))
    free = np.asarray(jax.jit(error_bound)(*args))
    per_light = np.asarray(contribution(x[:, None], nrm[:, None], wo[:, None], albedo[:, None],
                                        spec[:, None], expo[:, None], lights.kind[None],
                                        lights.position[None], lights.normal[None],
                                        np.ones((1, n, 3), np.float32), 1.0,
                                        np.square(r).astype(np.float32)[None]), np.float64)
    assert not np.any(np.isnan(bounded)) and np.all(bounded <= free * (1 + 1e-6))
    checked = 0
    for node in range(tree.num_lights, tree.num_nodes):
        ls = tree.lights_of(node)
        true = (per_light[:, ls] * tree.intensity[node].astype(np.float64)) @ np.asarray(LUMA)
        worst = true.max(axis=1)
        assert np.all(worst <= bounded[:, node] * (1 + RTOL) + 1e-30), node
        checked += int(np.count_nonzero(worst > 0))
    assert checked > p
    # the bound is tighter where it matters: a point inside a box of bounded lights is finite
    inside = np.isinf(free) & np.isfinite(bounded) & (bounded > 0)
    assert inside.sum() > 5


def _near_scene(size=(32, 24), seed=3):
    """A floor and a box lit by oriented lights 1-30 cm above the floor, facing it (the geometry
    of VPLs lighting their neighbourhood), half of them bounded at r = 0.15, and two unbounded
    omni lights."""
    import trimesh

    rng = np.random.default_rng(seed)
    fv, ff = quad((0, 0, 0), 3.0)
    box = trimesh.creation.box(extents=(1, 1, 1))
    box.apply_translation((0.3, 0.5, -0.4))
    meshes = [jc.Mesh(fv, ff, material=jc.Diffuse((0.6, 0.55, 0.5))),
              jc.Mesh(box.vertices, box.faces, material=jc.BlinnPhong((0.3, 0.4, 0.6), (0.3, 0.3, 0.3), 20.0))]
    k = 120
    pos = np.c_[rng.uniform(-1.4, 1.4, k), rng.uniform(0.01, 0.3, k), rng.uniform(-1.4, 1.4, k)]
    out = np.any(np.abs(pos - (0.3, 0.5, -0.4)) > 0.55, axis=1)
    pos = pos[out]
    down = np.c_[rng.normal(0, 0.4, len(pos)), -np.ones(len(pos)), rng.normal(0, 0.4, len(pos))]
    vpl = jc.Lights.oriented(pos, down,
                             rng.uniform(0.001, 0.01, (len(pos), 3)), origin=jc.VPL)
    vpl = vpl.with_min_distance(0.15, np.arange(len(pos)) % 2 == 0)
    lamps = jc.Lights.omni([[1.0, 2.5, 1.0], [-1.5, 2.0, 0.5]], 0.8)
    cam = jc.Camera(eye=(2.5, 2.2, 3.0), target=(0, 0.2, 0), width=size[0], height=size[1], fov_deg=50)
    return jc.Scene(meshes=meshes, lights=jc.Lights.concat([lamps, vpl]), camera=cam)


def test_exact_with_the_bound_is_the_hand_sum():
    """`exact` on a floor lit from above (everything visible) equals the float64 sum of
    ``albedo/pi cos max(0, -m.wi) I / max(d^2, r^2)``."""
    fv, ff = quad((0, 0, 0), 4.0)
    lights = jc.Lights.concat([
        jc.Lights.oriented([[0.0, 0.05, 0.0], [0.5, 0.3, -0.2], [-0.6, 0.02, 0.4]],
                           [[0.2, -1, 0], [0, -1, 0], [0, -1, 0.3]], [[0.3, 0.2, 0.1]] * 3),
        jc.Lights.omni([[0.3, 0.1, 0.3]], 0.05),
    ]).with_min_distance([0.2, 0.1, 0.0, 0.25])
    albedo = np.array([0.7, 0.6, 0.5])
    scene = jc.Scene(meshes=[jc.Mesh(fv, ff, material=jc.Diffuse(albedo))], lights=lights,
                     camera=jc.Camera(eye=(0, 1.2, 1.2), target=(0, 0, 0), width=40, height=30))
    res = jc.render(scene, "exact", workers=1)
    hit = res.gbuffer.hit.ravel()
    x = res.gbuffer.position.reshape(-1, 3)[hit].astype(np.float64)
    ref = np.zeros((len(x), 3))
    for i in range(len(lights)):
        to = lights.position[i] - x
        d2 = np.sum(to * to, 1)
        wi = to / np.sqrt(d2)[:, None]
        g = np.maximum(wi[:, 1], 0) / np.maximum(d2, float(lights.min_distance[i]) ** 2)
        if lights.kind[i] == jc.ORIENTED:
            g *= np.maximum(-wi @ lights.normal[i], 0)
        ref += albedo / np.pi * g[:, None] * lights.intensity[i]
    np.testing.assert_allclose(res.image.reshape(-1, 3)[hit], ref, rtol=2e-5)
    free = jc.render(scene.with_lights(lights.with_min_distance(0.0)), "exact", workers=1)
    y = lambda im: im.reshape(-1, 3)[hit].astype(np.float64) @ np.asarray(LUMA)  # noqa: E731
    assert np.count_nonzero(y(free.image) > 1.5 * y(res.image)) >= 3  # the bound did something


@pytest.fixture(scope="module")
def near():
    scene = _near_scene()
    return scene, jc.render(scene, "exact", workers=1)


@pytest.mark.parametrize("method", ["lightcuts", "spatial", "reconstruction", "coherent"])
def test_methods_keep_their_accuracy_with_the_bound(near, method):
    scene, exact = near
    res = jc.render(scene, method, workers=1, count_vpl_bound=True,
                    **({"grid_res": 8} if method == "spatial" else {}))
    err, signed = relative_luminance_error(res.image, exact.image)
    assert np.mean(err) < 0.03 and abs(np.mean(signed)) < 0.01, (np.mean(err), np.mean(signed))
    if method == "lightcuts":  # the certified error image still bounds the error
        y = lambda im: im.astype(np.float64) @ np.asarray(LUMA)  # noqa: E731
        gap = np.abs(y(res.image) - y(exact.image))
        assert np.all(gap <= res.maps["error_bound"] * (1 + 1e-4) + 1e-7)
    assert 0 < res.stats["vpl_bound_removed_image"] < res.stats["vpl_bound_removed"] < 1


def test_shading_function_and_gradients_with_the_bound(near):
    scene, _ = near
    res = jc.render(scene, "lightcuts", keep_cuts=True, workers=1)
    f, params = jc.shading_function(scene, res)
    np.testing.assert_allclose(np.asarray(f(params)), res.image, rtol=1e-4, atol=1e-6 * res.image.max())
    loss = lambda p: 0.5 * jnp.sum(f(p) ** 2)  # noqa: E731
    d = jnp.asarray(np.random.default_rng(5).normal(size=params["position"].shape), jnp.float32)
    g = float(jnp.sum(jax.grad(loss)(params)["position"] * d))
    h = 1e-3
    fd = float(loss(dict(params, position=params["position"] + h * d))
               - loss(dict(params, position=params["position"] - h * d))) / (2 * h)
    assert abs(g - fd) < 2e-2 * abs(g), (g, fd)


def test_removed_energy_is_the_brute_force_sum(near):
    """`vpl_bound_removed_image`'s numerator, from the k-d tree's close pairs, equals the sum
    over every (point, bounded light) pair of the exact images' difference."""
    from jaxcuts._embree import tracer_for
    from jaxcuts._render import gbuffer
    from jaxcuts._vpl_bound import removed_energy

    scene, exact = near
    free = jc.render(scene.with_lights(scene.lights.with_min_distance(0.0)), "exact", workers=1)
    _, pts, hit, _ = gbuffer(scene)
    removed, rays = removed_energy(scene, tracer_for(scene), pts.subset(np.nonzero(hit)[0]))
    y = lambda im: float(np.sum(im.astype(np.float64) @ np.asarray(LUMA)))  # noqa: E731
    assert rays > 0
    np.testing.assert_allclose(removed, y(free.image) - y(exact.image), rtol=1e-3)


def test_unbounded_render_has_no_bound_stats(near):
    scene, _ = near
    res = jc.render(scene.with_lights(scene.lights.with_min_distance(0.0)), "lightcuts", workers=1,
                    count_vpl_bound=True)
    assert not any(k.startswith("vpl_bound") for k in res.stats)
    res = jc.render(scene, "lightcuts", workers=1)  # bounded, but the statistic was not asked for
    assert not any(k.startswith("vpl_bound") for k in res.stats)


def test_loader_reads_min_distance(scenes_dir):
    import os

    path = os.path.join(scenes_dir, "cornell.toml")
    s = jc.load_scene(path, ["light.vpl.min_distance=0.07", "light.vpl.photons=40"], width=8, height=6)
    vpl = s.lights.origin == jc.VPL
    assert vpl.any() and np.all(s.lights.min_distance[vpl] == np.float32(0.07))
    assert np.all(s.lights.min_distance[~vpl] == 0)
    with pytest.raises(jc.SceneError, match="min_distance"):
        jc.load_scene(path, ["light.vpl.min_distance=-1"], width=8, height=6)
    with pytest.raises(jc.SceneError, match="directional"):
        jc.Lights.directional([[0, 1, 0]], 1.0).with_min_distance(0.1)


def test_heap_and_vectorized_search_agree_with_the_bound(near):
    """The max-heap reference (`heap_cut`, through `evaluate_nodes`) and the vectorized search
    (through the component kernels) read the same bound: similar cuts, estimates within their
    certified bounds of each other."""
    from jaxcuts._cuts import heap_cut, search
    from jaxcuts._embree import tracer_for
    from jaxcuts._render import gbuffer
    from jaxcuts._tree import tree_for

    scene, _ = near
    tracer = tracer_for(scene)
    vis = lambda x, n, li: tracer.visible(x, n, scene.lights, li)  # noqa: E731
    _, pts, hit, _ = gbuffer(scene)
    pts = pts.subset(np.nonzero(hit)[0][::23])
    tree = tree_for(scene, 0)
    res = search(tree, scene.lights, pts, scene.material_table, vis)
    heap = [heap_cut(tree, scene.lights, pts.position[i], pts.normal[i], pts.wo[i], pts.material[i],
                     vis, materials=scene.material_table) for i in range(len(pts))]
    hc = np.array([h["cut_size"] for h in heap], float)
    assert len(pts) > 20 and abs(res.cut_size.mean() / hc.mean() - 1) <= 0.05
    yv = jc.luminance(res.radiance)
    yh = jc.luminance(np.array([h["radiance"] for h in heap]))
    assert np.all(np.abs(yv - yh) <= res.error_bound + np.array([h["error_bound"] for h in heap]) + 1e-6)
