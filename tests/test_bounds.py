"""Error bounds of light clusters (jaxcuts._bounds): they must bound every light's true contribution.

The reference is the radiometry itself (`jaxcuts._radiometry.contribution`, unshadowed): for every
internal node C of a tree over random lights and every shading point x, the bound must be at least
``Y(f_i(x) G_i(x) cos_i(x) I_C)`` for every light i of C -- the quantity the cut estimate uses when i
is the representative. Brute-force sampling checks the cosine bounds on boxes directly.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcuts as jc
from jaxcuts._bounds import (G_upper, M_upper, error_bound, error_bound_rgb, max_cos_box,
                             max_cos_half, max_cos_receiver)
from jaxcuts._radiometry import LUMA, contribution
from jaxcuts._tree import build_tree

RTOL = 1e-5  # float32 rounding where a bound is tight (the bound has a 2^-12 safety factor)


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _lights(kind, n, rng):
    pos = rng.uniform(-1.0, 1.0, (n, 3))
    inten = rng.uniform(0.0, 1.0, (n, 3))
    inten[: n // 10] = 0.0  # some black lights
    if kind == jc.OMNI:
        return jc.Lights.omni(pos, inten)
    if kind == jc.ORIENTED:
        nrm = rng.normal(size=(n, 3))
        nrm[: n // 2, 1] = -np.abs(nrm[: n // 2, 1]) - 1.0  # half of them roughly facing down
        return jc.Lights.oriented(pos, nrm, inten)
    d = rng.normal(size=(n, 3))
    d[: n // 2, 1] = np.abs(d[: n // 2, 1]) + 0.5  # half of them from above
    return jc.Lights.directional(d, inten)


def _points(p, rng, inside=False):
    lo, hi = (-1.0, 1.0) if inside else (-2.5, 2.5)
    x = rng.uniform(lo, hi, (p, 3)).astype(np.float32)
    n = _unit(rng.normal(size=(p, 3)))
    n[:6] = [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]  # axis normals
    wo = _unit(rng.normal(size=(p, 3)))
    wo = np.where(np.sum(wo * n, axis=1, keepdims=True) < 0, -wo, wo)
    return x, n.astype(np.float32), wo.astype(np.float32)


_bound = jax.jit(error_bound)


def _check_tree(lights, x, n, wo, albedo, specular, exponent):
    """Every internal node's bound >= Y(f G cos I_C) of each of its lights, at every point."""
    tree = build_tree(lights, scene_diagonal=3.5)
    p = len(x)
    b = np.asarray(_bound(x[:, None], n[:, None], wo[:, None], albedo[:, None], specular[:, None],
                          exponent[:, None], tree.kind[None], tree.bbox_min[None], tree.bbox_max[None],
                          tree.cone_axis[None], tree.cone_cos[None], tree.intensity[None]))
    assert not np.any(np.isnan(b))
    assert np.all(b >= 0)
    unit = np.ones((1, len(lights), 3), np.float32)
    per_light = np.asarray(contribution(x[:, None], n[:, None], wo[:, None], albedo[:, None],
                                        specular[:, None], exponent[:, None], lights.kind[None],
                                        lights.position[None], lights.normal[None], unit))
    luma = np.asarray(LUMA, np.float64)
    checked = 0
    for node in range(tree.num_lights, tree.num_nodes):
        ls = tree.lights_of(node)
        true = (per_light[:, ls].astype(np.float64) * tree.intensity[node].astype(np.float64)) @ luma
        worst = true.max(axis=1)
        assert np.all(worst <= b[:, node] * (1 + RTOL) + 1e-30), (
            f"node {node}: bound {b[:, node][worst > b[:, node]]} < {worst[worst > b[:, node]]}")
        checked += int(np.count_nonzero(worst > 0))
    assert checked > p  # the test is not vacuous
    return tree, b


@pytest.mark.parametrize("kind", [jc.OMNI, jc.ORIENTED, jc.DIRECTIONAL])
@pytest.mark.parametrize("glossy", [False, True])
def test_bound_is_an_upper_bound(kind, glossy):
    rng = np.random.default_rng(10 * kind + glossy)
    lights = _lights(kind, 160, rng)
    p = 96
    x, n, wo = _points(p, rng)
    albedo = rng.uniform(0.0, 1.0, (p, 3)).astype(np.float32)
    specular = (rng.uniform(0.0, 1.0, (p, 3)) if glossy else np.zeros((p, 3))).astype(np.float32)
    exponent = (rng.choice([0.0, 1.0, 8.0, 48.0, 400.0], p) if glossy else np.zeros(p)).astype(np.float32)
    _check_tree(lights, x, n, wo, albedo, specular, exponent)


def test_bound_points_among_the_lights():
    """Shading points inside the lights' boxes: infinite bounds there, valid bounds elsewhere."""
    rng = np.random.default_rng(3)
    lights = jc.Lights.concat([_lights(jc.OMNI, 60, rng), _lights(jc.ORIENTED, 60, rng)])
    p = 64
    x, n, wo = _points(p, rng, inside=True)
    albedo = np.full((p, 3), 0.5, np.float32)
    spec = np.full((p, 3), 0.3, np.float32)
    expo = np.full(p, 20.0, np.float32)
    tree, b = _check_tree(lights, x, n, wo, albedo, spec, expo)
    root = tree.roots[0]
    inside = np.all((x >= tree.bbox_min[root]) & (x <= tree.bbox_max[root]), axis=1)
    assert inside.sum() > p // 2 and np.all(np.isinf(b[inside, root]))
    assert np.all(np.isfinite(b[~inside, root]))


def test_bound_tightness_on_a_single_light():
    """A node reduced to one light: the bound equals its contribution (up to the safety factor)."""
    rng = np.random.default_rng(4)
    x, n, wo = _points(50, rng)
    p = rng.uniform(-1, 1, (50, 3)).astype(np.float32) + 3.0
    m = _unit(x - p).astype(np.float32)  # facing the points
    inten = rng.uniform(0.1, 1.0, (50, 3)).astype(np.float32)
    alb = np.full((50, 3), 0.7, np.float32)
    z = np.zeros((50, 3), np.float32)
    for kind, nrm in ((jc.OMNI, z), (jc.ORIENTED, m)):
        k = np.full(50, kind, np.int32)
        b = np.asarray(error_bound(x, n, wo, alb, z, np.zeros(50, np.float32), k, p, p, nrm,
                                   np.ones(50, np.float32), inten))
        c = np.asarray(contribution(x, n, wo, alb, z, np.zeros(50, np.float32), k, p, nrm, inten)) @ LUMA
        lit = c > 0
        assert lit.sum() > 5
        np.testing.assert_allclose(b[lit], c[lit], rtol=1e-3)
        assert np.all(b[~lit] <= 1e-3 * b.max())  # behind the surface: (almost) nothing


def test_robustness_no_nan():
    """Degenerate inputs: zero distance, zero extent, zero intensity, boxes behind, axis normals."""
    f = np.float32
    x = np.zeros((6, 3), f)
    n = np.array([[0, 0, 1], [0, 0, -1], [0, 0, 1], [0, 1, 0], [1, 0, 0], [0, 0, 1]], f)
    wo = n.copy()
    lo = np.array([[0, 0, 0], [0, 0, 1], [-1, -1, -3], [0, 0, 0], [-1, -1, -1], [0, 0, 0]], f)
    hi = np.array([[0, 0, 0], [1, 1, 2], [1, 1, -2], [0, 0, 0], [1, 1, 1], [0, 0, 0]], f)
    inten = np.array([[1, 1, 1], [1, 1, 1], [1, 1, 1], [0, 0, 0], [1, 1, 1], [1, 1, 1]], f)
    alb = np.full((6, 3), 0.5, f)
    spec = np.full((6, 3), 0.5, f)
    expo = np.array([0, 10, 100, 1, 0, 1e4], f)
    axis = np.array([[0, 0, 1]] * 6, f)
    ccos = np.array([1, -1, 0.5, 1, -1, 1], f)
    for kind in (jc.OMNI, jc.ORIENTED, jc.DIRECTIONAL):
        k = np.full(6, kind, np.int32)
        b = np.asarray(error_bound(x, n, wo, alb, spec, expo, k, lo, hi, axis, ccos, inten))
        brgb = np.asarray(error_bound_rgb(x, n, wo, alb, spec, expo, k, lo, hi, axis, ccos, inten))
        m = np.asarray(M_upper(x, n, wo, alb, spec, expo, k, lo, hi))
        g = np.asarray(G_upper(x, k, lo, hi, axis, ccos))
        for a in (b, brgb, m, g):
            assert not np.any(np.isnan(a)), (kind, a)
        assert b[3] == 0.0  # zero intensity
        assert b[2] == 0.0  # box entirely behind the surface (z <= -2, normal along +z)
        if kind != jc.DIRECTIONAL:
            assert np.isinf(b[4])  # x inside the box
            # lights exactly at x contribute nothing (radiometry: G = 0 at d = 0), nor may the bound
            assert b[0] == 0.0
        else:
            assert np.all(g == 1.0)


def test_directional_box_containing_the_origin():
    """A box of direction vectors around the origin spans every direction: cosine bound 1."""
    lo = np.array([[-0.5, -0.5, -0.5]], np.float32)
    hi = np.array([[0.5, 0.5, 0.5]], np.float32)
    n = np.array([[0.0, 1.0, 0.0]], np.float32)
    c = np.asarray(max_cos_receiver(np.zeros((1, 3), np.float32), n, np.full(1, jc.DIRECTIONAL),
                                    lo, hi))
    assert c[0] == pytest.approx(1.0)


def _box_samples(lo, hi, k, rng):
    """Points of a box: its 8 corners, face samples and interior samples."""
    u = rng.uniform(0, 1, (k, 3))
    face = rng.integers(0, 3, k)
    u[np.arange(k), face] = rng.integers(0, 2, k)  # half on the faces
    u[k // 2:] = rng.uniform(0, 1, (k - k // 2, 3))
    corners = np.array([[(i >> j) & 1 for j in range(3)] for i in range(8)], float)
    u = np.concatenate([corners, u])
    return lo + u * (hi - lo)


def test_max_cos_box_against_sampling():
    rng = np.random.default_rng(5)
    worst_gap = []
    for _ in range(300):
        c = rng.normal(size=3) * 2
        e = np.abs(rng.normal(size=3)) * rng.choice([0.01, 0.3, 1.0])
        lo, hi = c - e, c + e
        z = _unit(rng.normal(size=3))
        v = _box_samples(lo, hi, 400, rng)
        true = np.max(np.maximum(0, _unit(v) @ z))
        b = float(max_cos_box(jnp.asarray(z, jnp.float32), jnp.asarray(lo, jnp.float32),
                              jnp.asarray(hi, jnp.float32)))
        assert b >= true - 1e-5
        assert b <= 1.0 + 1e-6
        worst_gap.append(b - true)
    assert np.median(worst_gap) < 0.1  # and reasonably tight


def test_half_vector_bound_against_sampling():
    rng = np.random.default_rng(6)
    f32 = np.float32
    for _ in range(300):
        x = rng.normal(size=3)
        c = rng.normal(size=3) * 3
        e = np.abs(rng.normal(size=3)) * rng.choice([0.05, 0.5, 2.0])
        lo, hi = c - e, c + e
        n = _unit(rng.normal(size=3))
        wo = _unit(rng.normal(size=3))
        wo = wo if wo @ n > 0 else -wo
        kind = int(rng.choice([jc.OMNI, jc.DIRECTIONAL]))
        p = _box_samples(lo, hi, 400, rng)
        wi = _unit(p if kind == jc.DIRECTIONAL else p - x)
        h = _unit(wi + wo)
        true = np.max(np.maximum(0, h @ n))
        b = float(max_cos_half(x.astype(f32), n.astype(f32), wo.astype(f32), np.int32(kind),
                               lo.astype(f32), hi.astype(f32)))
        assert b >= true - 1e-5


def test_component_form_and_specialisations_agree():
    """`error_bound_components` (the kernels' form) equals `error_bound`; its static shortcuts
    (no glossy material, no oriented node) change nothing where they apply."""
    from jaxcuts._bounds import error_bound_components

    rng = np.random.default_rng(7)
    k = 400
    x, n, wo = _points(k, rng)
    kind = rng.integers(0, 3, k).astype(np.int32)
    lo = rng.uniform(-1, 1, (k, 3)).astype(np.float32)
    hi = lo + rng.uniform(0, 1, (k, 3)).astype(np.float32)
    ax = _unit(rng.normal(size=(k, 3))).astype(np.float32)
    cc = rng.uniform(-1, 1, k).astype(np.float32)
    inten = rng.uniform(0, 1, (k, 3)).astype(np.float32)
    alb = rng.uniform(0, 1, (k, 3)).astype(np.float32)
    spec = rng.uniform(0, 1, (k, 3)).astype(np.float32)
    expo = rng.uniform(0, 100, k).astype(np.float32)

    def comp(a):
        return tuple(a[:, i] for i in range(3))

    def both(spec, kind, **flags):
        ref = np.asarray(error_bound(x, n, wo, alb, spec, expo, kind, lo, hi, ax, cc, inten))
        c = np.asarray(error_bound_components(comp(x), comp(n), comp(wo), comp(alb), comp(spec), expo,
                                              kind, comp(lo), comp(hi), comp(ax), cc, comp(inten),
                                              **flags))
        return ref, c

    ref, c = both(spec, kind)
    np.testing.assert_allclose(c, ref, rtol=1e-6)
    ref, c = both(np.zeros_like(spec), kind, glossy=False)
    np.testing.assert_allclose(c, ref, rtol=1e-6)
    no_ori = np.where(kind == jc.ORIENTED, jc.OMNI, kind).astype(np.int32)
    ref, c = both(spec, no_ori, oriented=False)
    np.testing.assert_allclose(c, ref, rtol=1e-6)
