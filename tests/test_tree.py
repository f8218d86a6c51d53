"""Tests of the light tree (docs/design.md §2): structure, bounds, representatives, build quality."""

import math

import numpy as np
import pytest

import jaxcuts as jc
from jaxcuts._tree import (LUMA, _cone_union, build_tree, build_tree_greedy, draw_representatives,
                           tree_for, tree_stats)

DIAG = 6.0


# --------------------------------------------------------------------------------------------
# Inputs
# --------------------------------------------------------------------------------------------

def _room_vpls(n, rng):
    """Oriented lights on the 6 faces of a 4 x 2 x 4 box room, normals pointing inwards."""
    face = rng.integers(0, 6, n)
    u = rng.random((n, 3)) * np.array([4.0, 2.0, 4.0])
    pos = u.copy()
    nor = np.zeros((n, 3))
    axis, value, sign = face // 2, np.array([0.0, 1.0])[face % 2], 1.0 - 2.0 * (face % 2)
    extent = np.array([4.0, 2.0, 4.0])
    pos[np.arange(n), axis] = value * extent[axis]
    nor[np.arange(n), axis] = sign
    inten = rng.gamma(1.0, 1.0, (n, 1)) * rng.random((n, 3))
    return jc.Lights.oriented(pos, nor, inten)


def _sphere_vpls(n, rng):
    p = rng.normal(size=(n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    return jc.Lights.oriented(2.0 * p, -p, rng.random((n, 3)))


def _mixed(n, rng, zero_fraction=0.0):
    """Oriented, omni and directional lights, interleaved (not sorted by kind)."""
    k = rng.integers(0, 3, n)
    pos = rng.random((n, 3)) * 4.0
    nor = rng.normal(size=(n, 3))
    nor /= np.linalg.norm(nor, axis=1, keepdims=True)
    inten = rng.random((n, 3)) * rng.gamma(0.5, 1.0, (n, 1))
    inten[rng.random(n) < zero_fraction] = 0.0
    parts = []
    for i in range(n):
        if k[i] == 0:
            parts.append(jc.Lights.omni(pos[i], inten[i]))
        elif k[i] == 1:
            parts.append(jc.Lights.oriented(pos[i], nor[i], inten[i]))
        else:
            parts.append(jc.Lights.directional(nor[i], inten[i]))
    return jc.Lights.concat(parts)


def _leaf_sets(tree):
    """Lights under every node, by an explicit walk (independent of `start` / `leaf_order`)."""
    sets = [None] * tree.num_nodes
    for i in range(tree.num_nodes):  # children have smaller ids
        if tree.left[i] < 0:
            sets[i] = frozenset([int(tree.light[i])])
        else:
            sets[i] = sets[tree.left[i]] | sets[tree.right[i]]
    return sets


def _check_structure(tree, lights):
    """Every invariant of the flat arrays, vectorized (usable on large trees)."""
    n, m = len(lights), tree.num_nodes
    kinds = np.unique(lights.kind)
    assert tree.num_lights == n
    assert m == 2 * n - len(kinds)
    # Leaves 0..N-1 hold lights 0..N-1, internal nodes follow.
    np.testing.assert_array_equal(tree.light[:n], np.arange(n))
    assert np.all(tree.light[n:] == -1)
    assert np.all(tree.left[:n] == -1) and np.all(tree.right[:n] == -1)
    ids = np.arange(n, m)
    assert np.all(tree.left[n:] >= 0) and np.all(tree.right[n:] >= 0)
    assert np.all(tree.left[n:] < ids) and np.all(tree.right[n:] < ids)
    # Parents: each non-root node is the child of exactly one node.
    children = np.concatenate([tree.left[n:], tree.right[n:]])
    assert len(np.unique(children)) == len(children) == m - len(tree.roots)
    np.testing.assert_array_equal(tree.parent[tree.left[n:]], ids)
    np.testing.assert_array_equal(tree.parent[tree.right[n:]], ids)
    np.testing.assert_array_equal(np.sort(np.nonzero(tree.parent == -1)[0]), np.sort(tree.roots))
    # One root per kind present, in kind order.
    np.testing.assert_array_equal(tree.kind[tree.roots], kinds)
    np.testing.assert_array_equal(tree.kind[:n], lights.kind)
    np.testing.assert_array_equal(tree.kind[tree.left[n:]], tree.kind[n:])
    np.testing.assert_array_equal(tree.kind[tree.right[n:]], tree.kind[n:])
    # Leaf ranges: a permutation, children partition their parent's range.
    np.testing.assert_array_equal(np.sort(tree.leaf_order), np.arange(n))
    np.testing.assert_array_equal(tree.leaf_order[tree.start[:n]], np.arange(n))
    assert np.all(tree.num_leaves[:n] == 1)
    lft, rgt = tree.left[n:], tree.right[n:]
    np.testing.assert_array_equal(tree.num_leaves[n:], tree.num_leaves[lft] + tree.num_leaves[rgt])
    np.testing.assert_array_equal(tree.start[lft], tree.start[n:])
    np.testing.assert_array_equal(tree.start[rgt], tree.start[n:] + tree.num_leaves[lft])
    assert tree.num_leaves[tree.roots].sum() == n
    np.testing.assert_array_equal(tree.depth[tree.roots], 0)
    np.testing.assert_array_equal(tree.depth[lft], tree.depth[n:] + 1)
    # Levels: bottom-up ranges covering the internal nodes.
    covered = np.concatenate([np.arange(a, b) for a, b in tree.levels]) if tree.levels else []
    np.testing.assert_array_equal(covered, ids)
    # Intensities sum (float32 storage, float64 sums in the build).
    np.testing.assert_allclose(tree.intensity[n:], tree.intensity[lft] + tree.intensity[rgt],
                               rtol=1e-5, atol=1e-6 * float(tree.intensity.max()))
    np.testing.assert_array_equal(tree.intensity[:n], lights.intensity)
    # Boxes contain the children's boxes (exact: min/max of float32 values).
    for child in (lft, rgt):
        assert np.all(tree.bbox_min[n:] <= tree.bbox_min[child])
        assert np.all(tree.bbox_max[n:] >= tree.bbox_max[child])
    pts = np.where((lights.kind == jc.DIRECTIONAL)[:, None], lights.normal, lights.position)
    np.testing.assert_array_equal(tree.bbox_min[:n], pts)
    np.testing.assert_array_equal(tree.bbox_max[:n], pts)
    # Cones: oriented nodes contain their children's cones; others carry the neutral cone.
    ori = tree.kind == jc.ORIENTED
    assert np.all(tree.cone_cos[~ori] == 1.0) and np.all(tree.cone_axis[~ori] == 0.0)
    np.testing.assert_allclose(np.linalg.norm(tree.cone_axis[ori], axis=1), 1.0, atol=1e-6)
    assert np.all((tree.cone_cos >= -1.0) & (tree.cone_cos <= 1.0))
    half = np.arccos(tree.cone_cos.astype(np.float64))
    io = ids[ori[n:]]
    for child in (tree.left[io], tree.right[io]):
        pa = tree.cone_axis[io].astype(np.float64)
        ca = tree.cone_axis[child].astype(np.float64)
        phi = np.arctan2(np.linalg.norm(np.cross(pa, ca), axis=1), np.einsum("ij,ij->i", pa, ca))
        whole = tree.cone_cos[io] == -1.0
        assert np.all(whole | (phi + half[child] <= half[io] + 1e-5))
    # Representatives: parent's is one of its children's; leaves are themselves.
    np.testing.assert_array_equal(tree.rep[:n], np.arange(n))
    assert np.all((tree.rep[n:] == tree.rep[lft]) | (tree.rep[n:] == tree.rep[rgt]))
    # The size metric agrees with its definition.
    d = tree.bbox_max.astype(np.float64) - tree.bbox_min
    one_minus_cos = np.where(ori, 1.0 - tree.cone_cos, 0.0)
    metric = (tree.intensity.astype(np.float64) @ LUMA) * (
        np.einsum("ij,ij->i", d, d) + DIAG ** 2 * one_minus_cos ** 2)
    np.testing.assert_allclose(tree.metric[n:], metric[n:], rtol=1e-3,
                               atol=1e-6 * float(metric.max()))


def _check_against_lights(tree, lights):
    """Per node, against the explicit set of lights under it (small trees)."""
    sets = _leaf_sets(tree)
    for i in range(tree.num_nodes):
        members = np.array(sorted(sets[i]))
        np.testing.assert_array_equal(np.sort(tree.lights_of(i)), members)
        assert tree.rep[i] in sets[i]
        np.testing.assert_allclose(tree.intensity[i], lights.intensity[members].sum(0),
                                   rtol=1e-5, atol=1e-6)
        kind = tree.kind[i]
        assert np.all(lights.kind[members] == kind)
        pts = lights.normal[members] if kind == jc.DIRECTIONAL else lights.position[members]
        assert np.all(pts >= tree.bbox_min[i]) and np.all(pts <= tree.bbox_max[i])
        if kind == jc.ORIENTED:
            cos = lights.normal[members].astype(np.float64) @ tree.cone_axis[i].astype(np.float64)
            assert np.all(cos >= tree.cone_cos[i] - 1e-6), (i, cos.min(), tree.cone_cos[i])
    # Every light is under exactly one leaf, and the roots partition all lights.
    assert sorted(len(sets[r]) for r in tree.roots) == sorted(
        np.count_nonzero(lights.kind == k) for k in np.unique(lights.kind))
    assert frozenset().union(*(sets[r] for r in tree.roots)) == frozenset(range(len(lights)))


# --------------------------------------------------------------------------------------------
# Structure and bounds
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("make", [_room_vpls, _sphere_vpls, _mixed])
def test_structure_small(make):
    rng = np.random.default_rng(7)
    lights = make(300, rng)
    tree = build_tree(lights, scene_diagonal=DIAG, seed=3)
    _check_structure(tree, lights)
    _check_against_lights(tree, lights)


def test_greedy_reference_is_a_valid_tree():
    lights = _mixed(120, np.random.default_rng(2))
    tree = build_tree_greedy(lights, scene_diagonal=DIAG, seed=1)
    _check_structure(tree, lights)
    _check_against_lights(tree, lights)


def test_large_build_20k():
    rng = np.random.default_rng(0)
    lights = jc.Lights.concat([_room_vpls(16000, rng),
                               jc.Lights.omni(rng.random((2000, 3)) * 4, rng.random((2000, 3))),
                               jc.Lights.directional(rng.normal(size=(2000, 3)),
                                                     rng.random((2000, 3)))])
    tree = build_tree(lights, scene_diagonal=DIAG)
    assert tree.build_seconds < 20.0
    _check_structure(tree, lights)
    # Lights inside the boxes and cones, vectorized through the leaf ranges.
    for i in rng.choice(np.arange(len(lights), tree.num_nodes), 200, replace=False):
        members = tree.lights_of(i)
        kind = tree.kind[i]
        pts = lights.normal[members] if kind == jc.DIRECTIONAL else lights.position[members]
        assert np.all(pts >= tree.bbox_min[i]) and np.all(pts <= tree.bbox_max[i])
        assert tree.rep[i] in members
        if kind == jc.ORIENTED:
            cos = lights.normal[members].astype(np.float64) @ tree.cone_axis[i].astype(np.float64)
            assert np.all(cos >= tree.cone_cos[i] - 1e-6)
    stats = tree_stats(tree)
    # A balanced-ish tree: depth within a small multiple of log2 of the kind's size.
    assert stats["oriented_depth_max"] <= 3 * math.log2(16000)
    assert stats["depth_mean"] < 2 * math.log2(16000)


def test_cone_union_cases():
    x, y, z = np.eye(3)
    axes_a = np.array([x, x, x, x, x, x])
    th_a = np.array([0.5, 0.0, 0.0, 0.1, 0.5, 3.0])
    axes_b = np.array([x, -x, y, -x, (x + y) / np.sqrt(2), -x])
    th_b = np.array([0.2, 0.0, 0.0, 0.1, 0.1, 3.0])
    axis, theta = _cone_union(axes_a, th_a, axes_b, th_b)
    np.testing.assert_allclose(np.linalg.norm(axis, axis=1), 1.0, atol=1e-12)
    # 0: b inside a -> a unchanged.
    np.testing.assert_allclose(axis[0], x, atol=1e-12)
    assert theta[0] == pytest.approx(0.5)
    # 1: opposite point cones -> half-angle pi/2 around a perpendicular axis.
    assert theta[1] == pytest.approx(np.pi / 2)
    assert abs(axis[1] @ x) < 1e-12
    # 2: x and y -> half-angle pi/4 around their bisector.
    assert theta[2] == pytest.approx(np.pi / 4)
    np.testing.assert_allclose(axis[2], (x + y) / np.sqrt(2), atol=1e-12)
    # 3: opposite cones of half-angle 0.1 -> pi/2 + 0.1.
    assert theta[3] == pytest.approx(np.pi / 2 + 0.1)
    # 4: b's cone sticks out of a's: theta = (pi/4 + 0.5 + 0.1) / 2.
    assert theta[4] == pytest.approx((np.pi / 4 + 0.6) / 2)
    # 5: too wide -> the whole sphere.
    assert theta[5] == pytest.approx(np.pi)
    # Containment of both input cones in every case.
    for k in range(6):
        for ax, th in ((axes_a[k], th_a[k]), (axes_b[k], th_b[k])):
            phi = np.arccos(np.clip(ax @ axis[k], -1, 1))
            assert phi + th <= theta[k] + 1e-9 or theta[k] >= np.pi


def test_opposite_normals_tree():
    """Lights facing each other at the same points: cones must still contain every normal."""
    rng = np.random.default_rng(4)
    p = rng.random((50, 3))
    n = np.tile([0.0, 0.0, 1.0], (50, 1))
    lights = jc.Lights.oriented(np.concatenate([p, p]), np.concatenate([n, -n]),
                                rng.random((100, 3)))
    tree = build_tree(lights, scene_diagonal=DIAG)
    _check_structure(tree, lights)
    _check_against_lights(tree, lights)
    root = tree.roots[0]
    assert tree.cone_cos[root] <= 1e-6  # a cone around +z and -z spans at least a half-sphere


# --------------------------------------------------------------------------------------------
# Special inputs
# --------------------------------------------------------------------------------------------

def test_single_light():
    for lights in (jc.Lights.omni([1.0, 2.0, 3.0], 1.0),
                   jc.Lights.oriented([1.0, 2.0, 3.0], [0.0, 1.0, 0.0], [1.0, 0.5, 0.0]),
                   jc.Lights.directional([0.0, 1.0, 0.0], 0.0)):
        tree = build_tree(lights, scene_diagonal=DIAG)
        assert tree.num_nodes == 1
        np.testing.assert_array_equal(tree.roots, [0])
        assert tree.rep[0] == 0 and tree.light[0] == 0 and tree.parent[0] == -1
        assert tree.left[0] == -1 and tree.depth[0] == 0
        _check_structure(tree, lights)
        assert tree_stats(tree)["metric_sum"] == 0.0


def test_mixed_kinds_one_root_per_kind():
    rng = np.random.default_rng(1)
    lights = _mixed(90, rng)
    tree = build_tree(lights, scene_diagonal=DIAG)
    assert len(tree.roots) == 3
    np.testing.assert_array_equal(tree.kind[tree.roots], [jc.OMNI, jc.ORIENTED, jc.DIRECTIONAL])
    for root, k in zip(tree.roots, range(3)):
        assert tree.num_leaves[root] == np.count_nonzero(lights.kind == k)
    # Two kinds only, one of them a single light.
    two = jc.Lights.concat([jc.Lights.directional(rng.normal(size=(5, 3)), rng.random((5, 3))),
                            jc.Lights.omni([0.0, 0.0, 0.0], 1.0)])
    tree = build_tree(two, scene_diagonal=DIAG)
    np.testing.assert_array_equal(tree.kind[tree.roots], [jc.OMNI, jc.DIRECTIONAL])
    assert tree.roots[0] == 5  # the omni light's leaf is its own root
    _check_structure(tree, two)
    _check_against_lights(tree, two)


def test_zero_intensity_lights():
    rng = np.random.default_rng(5)
    lights = _mixed(200, rng, zero_fraction=0.4)
    tree = build_tree(lights, scene_diagonal=DIAG)
    _check_structure(tree, lights)
    _check_against_lights(tree, lights)
    lum = lights.intensity.astype(np.float64) @ LUMA
    node_lum = tree.intensity.astype(np.float64) @ LUMA
    # A node with light never has a black representative.
    bright = node_lum > 0
    assert np.all(lum[tree.rep[bright]] > 0)
    # All black: the tree still forms; metric 0; clustered by geometry all the same.
    black = jc.Lights.oriented(rng.random((300, 3)), np.tile([0.0, 1.0, 0.0], (300, 1)), 0.0)
    tree = build_tree(black, scene_diagonal=DIAG)
    _check_structure(tree, black)
    assert tree_stats(tree)["metric_sum"] == 0.0
    assert tree_stats(tree)["depth_max"] <= 3 * math.log2(300)


def test_duplicate_lights_do_not_stall():
    """Thousands of identical lights give equal costs everywhere: the tie-break keeps the rounds
    merging many pairs, so the tree stays shallow."""
    lights = jc.Lights.omni(np.ones((4000, 3)), 1.0)
    tree = build_tree(lights, scene_diagonal=DIAG)
    _check_structure(tree, lights)
    assert len(tree.levels) < 100
    assert tree_stats(tree)["depth_max"] <= 3 * math.log2(4000)


# --------------------------------------------------------------------------------------------
# Representatives and determinism
# --------------------------------------------------------------------------------------------

def test_representative_marginal_is_proportional_to_luminance():
    """Over 4000 seeds, each node's representative is light j with probability Y_j / Y_node.

    Per (node, light) pair the count is binomial; we require |z| < 4.5 for every pair (about 60
    pairs, so a false alarm has probability below 1e-3), and the black light is never drawn."""
    rng = np.random.default_rng(11)
    inten = rng.random((12, 3)) * rng.gamma(0.7, 1.0, (12, 1))
    inten[3] = 0.0
    lights = jc.Lights.omni(rng.random((12, 3)), inten)
    tree = build_tree(lights, scene_diagonal=DIAG)
    seeds = 4000
    reps = np.stack([draw_representatives(tree, s).rep for s in range(seeds)])
    lum = inten.astype(np.float32).astype(np.float64) @ LUMA
    for node in range(12, tree.num_nodes):
        members = tree.lights_of(node)
        p = lum[members] / lum[members].sum()
        counts = np.array([np.count_nonzero(reps[:, node] == j) for j in members])
        assert counts.sum() == seeds
        sd = np.sqrt(seeds * p * (1 - p))
        z = np.where(sd > 0, (counts - seeds * p) / np.maximum(sd, 1e-12), counts - seeds * p)
        assert np.all(np.abs(z) < 4.5), (node, counts, seeds * p)
    assert np.all(reps[:, tree.roots[0]] != 3)


def test_black_node_representative_is_uniform():
    lights = jc.Lights.omni(np.random.default_rng(0).random((5, 3)), 0.0)
    tree = build_tree(lights, scene_diagonal=DIAG)
    root = tree.roots[0]
    counts = np.bincount([draw_representatives(tree, s).rep[root] for s in range(2500)],
                         minlength=5)
    # Binomial(2500, 0.2): sd 20; 5 sd.
    assert np.all(np.abs(counts - 500) < 100), counts


def test_determinism():
    lights = _mixed(200, np.random.default_rng(9))
    a = build_tree(lights, scene_diagonal=DIAG, seed=5)
    b = build_tree(lights, scene_diagonal=DIAG, seed=5)
    c = build_tree(lights, scene_diagonal=DIAG, seed=6)
    for name in ("kind", "bbox_min", "bbox_max", "cone_axis", "cone_cos", "intensity", "rep",
                 "left", "right", "parent", "light", "roots", "depth", "leaf_order"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
        if name != "rep":  # the structure does not depend on the seed
            np.testing.assert_array_equal(getattr(a, name), getattr(c, name), err_msg=name)
    assert np.any(a.rep != c.rep)
    np.testing.assert_array_equal(draw_representatives(c, 5).rep, a.rep)


def test_tree_for_caches_per_seed():
    mesh = jc.Mesh(np.array([[0, 0, 0], [4, 0, 0], [0, 2, 4]], float), np.array([[0, 1, 2]]))
    lights = _room_vpls(500, np.random.default_rng(3))
    scene = jc.Scene([mesh], lights)
    t0 = tree_for(scene, seed=0)
    assert tree_for(scene, seed=0) is t0
    assert scene.cache[("tree", 0)] is t0
    t1 = tree_for(scene, seed=1)
    assert scene.cache[("tree", 1)] is t1
    np.testing.assert_array_equal(t0.left, t1.left)
    assert t1.seed == 1 and np.any(t0.rep != t1.rep)
    assert t0.scene_diagonal == pytest.approx(scene.diagonal)
    fresh = build_tree(lights, scene_diagonal=scene.diagonal, seed=1)
    np.testing.assert_array_equal(fresh.rep, t1.rep)


# --------------------------------------------------------------------------------------------
# Build quality
# --------------------------------------------------------------------------------------------

@pytest.mark.parametrize("make,seed", [(_room_vpls, 0), (_room_vpls, 1), (_sphere_vpls, 2),
                                       (_mixed, 3)])
def test_metric_close_to_exact_greedy(make, seed):
    """The locally-ordered build's summed metric is within 20 % of the exact greedy build's
    (measured: within about 5 % either way; greedy is not optimal for the sum)."""
    lights = make(200, np.random.default_rng(seed))
    fast = tree_stats(build_tree(lights, scene_diagonal=DIAG))
    exact = tree_stats(build_tree_greedy(lights, scene_diagonal=DIAG))
    assert fast["metric_sum"] <= 1.2 * exact["metric_sum"], (fast, exact)
    # And not absurdly different per kind either.
    for key in exact:
        if key.endswith("_metric_sum") and exact[key] > 0:
            assert fast[key] <= 1.3 * exact[key], (key, fast[key], exact[key])


def test_metric_much_better_than_arbitrary_tree():
    """Sanity of the metric: a tree over lights in random order pairs far-apart lights and must
    score far worse than the built tree (guards against a build that ignores the metric)."""
    rng = np.random.default_rng(8)
    lights = _room_vpls(1024, rng)
    built = tree_stats(build_tree(lights, scene_diagonal=DIAG))
    # Balanced tree over a random permutation, via the greedy's algebra on a fixed pairing.
    from jaxcuts._tree import _Clusters, _finish
    c = _Clusters(lights, DIAG)
    level = rng.permutation(1024)
    while len(level) > 1:
        level = c.merge(level[0::2], level[1::2])
    arbitrary = tree_stats(_finish(c, [int(level[0])], DIAG, 0, 0.0))
    # Measured: 0.26 (the sum is dominated by the few room-sized nodes near the roots).
    assert built["metric_sum"] < 0.4 * arbitrary["metric_sum"], (built, arbitrary)


def test_tree_stats_keys():
    lights = _mixed(60, np.random.default_rng(0))
    stats = tree_stats(build_tree(lights, scene_diagonal=DIAG))
    for key in ("num_lights", "num_nodes", "num_roots", "depth_max", "depth_mean", "metric_sum",
                "build_seconds", "omni_lights", "oriented_metric_sum", "directional_depth_max"):
        assert key in stats
    assert stats["num_lights"] == 60 and stats["num_roots"] == 3
    assert stats["metric_sum"] == pytest.approx(
        stats["omni_metric_sum"] + stats["oriented_metric_sum"] + stats["directional_metric_sum"])
