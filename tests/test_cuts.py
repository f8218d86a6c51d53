"""Lightcuts (jaxcuts._cuts): the vectorized search against the max-heap reference and the exact sum."""

import os

import numpy as np
import pytest
import trimesh

import jaxcuts as jc
from conftest import SCENES, relative_luminance_error
from helpers import quad
from jaxcuts._cuts import heap_cut, search
from jaxcuts._embree import tracer_for
from jaxcuts._render import gbuffer
from jaxcuts._tree import tree_for


def _scene(n=900, width=48, height=36, seed=0):
    """A floor, a box and a glossy ball under omni, oriented and directional lights (API-built)."""
    rng = np.random.default_rng(seed)
    fv, ff = quad((0, 0, 0), 3.0)
    box = trimesh.creation.box(extents=(1, 1, 1))
    box.apply_translation((0.4, 0.5, -0.3))
    sph = trimesh.creation.icosphere(subdivisions=2, radius=0.6)
    sph.apply_translation((-1.0, 0.6, 0.5))
    meshes = [
        jc.Mesh(fv, ff, material=jc.Diffuse((0.6, 0.55, 0.5))),
        jc.Mesh(box.vertices, box.faces, material=jc.Diffuse((0.2, 0.5, 0.8))),
        jc.Mesh(sph.vertices, sph.faces, material=jc.BlinnPhong((0.5, 0.2, 0.2), (0.4, 0.4, 0.4), 30.0)),
    ]
    pos = rng.uniform((-2.5, 1.5, -2.5), (2.5, 3.0, 2.5), (n, 3))
    nrm = rng.normal(size=(n, 3))
    nrm[:, 1] = -np.abs(nrm[:, 1]) - 0.5
    nd = n // 10
    dirs = rng.normal(size=(nd, 3))
    dirs[:, 1] = np.abs(dirs[:, 1]) + 0.2
    lights = jc.Lights.concat([
        jc.Lights.omni(pos[:n // 3], rng.uniform(0.2, 1, (n // 3, 3)) * 40 / n),
        jc.Lights.oriented(pos[n // 3:], nrm[n // 3:], rng.uniform(0.2, 1, (n - n // 3, 3)) * 40 / n),
        jc.Lights.directional(dirs, rng.uniform(0.05, 0.2, (nd, 3)) * 8 / nd),
    ])
    cam = jc.Camera(eye=(3.5, 3.0, 4.5), target=(0, 0.4, 0), width=width, height=height, fov_deg=50)
    return jc.Scene(meshes=meshes, lights=lights, camera=cam)


@pytest.fixture(scope="module")
def scene():
    return _scene(2000, 40, 30)


@pytest.fixture(scope="module")
def renders(scene):
    """Lightcuts with three seeds of the representatives, and the exact image."""
    return [jc.render(scene, "lightcuts", seed=s) for s in range(3)], jc.render(scene, "exact")


def _accuracy(lc, ex):
    hit = lc.gbuffer.hit
    err, signed = relative_luminance_error(lc.image[hit], ex.image[hit])
    return err.mean(), np.percentile(err, 95), signed.mean()


def _bound_holds(lc, ex):
    hit = lc.gbuffer.hit
    true_err = np.abs(jc.luminance(lc.image) - jc.luminance(ex.image))[hit]
    return np.all(lc.maps["error_bound"][hit] >= true_err * (1 - 1e-4) - 1e-7)


def test_lightcuts_against_exact(renders):
    """The accuracy target at error_ratio 0.02 (mean <= 2.2 %, p95 <= 5.5 %, |signed| <= 0.8 %).

    The error is correlated across the image because representatives are shared (docs/design.md §3): on
    this scene the signed mean of one render moves by about +-1 % with the representatives' seed,
    so the signed target is checked on the mean over three seeds (the estimator is unbiased over
    the representatives' draw), mean and p95 on every seed; seed 0 meets all three.
    """
    lcs, ex = renders
    acc = np.array([_accuracy(lc, ex) for lc in lcs])
    assert np.all(acc[:, 0] <= 0.022) and np.all(acc[:, 1] <= 0.055), acc
    assert abs(acc[:, 2].mean()) <= 0.008 and abs(acc[0, 2]) <= 0.008, acc
    for lc in lcs:
        assert _bound_holds(lc, ex)  # the certified bound holds at every pixel
        s = lc.stats
        assert s["search_steps_mean"] <= 2.2 * s["cut_size_mean"]
        assert 3 < s["cut_size_mean"] < 0.5 * s["lights"]  # far fewer nodes than lights
        assert s["shadow_rays"] == int(lc.maps["shadow_rays"][lc.gbuffer.hit].sum())


def test_cut_statistics_are_consistent(renders):
    lc = renders[0][0]
    hit = lc.gbuffer.hit
    cut, steps, rays = (lc.maps[k][hit] for k in ("cut_size", "search_steps", "shadow_rays"))
    roots = 3
    # every split adds one node and evaluates two; one new ray per split plus one per root
    np.testing.assert_array_equal(steps, roots + 2 * (cut - roots))
    np.testing.assert_array_equal(rays, cut)


def _visibility(scene):
    """The plain shadow-ray function of `search`: the tracer builds the rays."""
    tracer = tracer_for(scene)
    return lambda x, n, li: tracer.visible(x, n, scene.lights, li)


def _root_children(tree) -> np.ndarray:
    """The roots' children: a valid cut one level below the roots."""
    return np.concatenate([[tree.left[r], tree.right[r]] for r in tree.roots]).astype(np.int32)


def _sample_points(scene, k, seed=0):
    _, pts, hit, _ = gbuffer(scene)
    idx = np.nonzero(hit)[0]
    idx = np.sort(np.random.default_rng(seed).choice(idx, min(k, len(idx)), replace=False))
    return pts.subset(idx)


def test_vectorized_matches_the_heap(scene):
    tree = tree_for(scene, 0)
    vis = _visibility(scene)

    pts = _sample_points(scene, 40)
    res = search(tree, scene.lights, pts, scene.material_table, vis, error_ratio=0.02, max_cut=1000,
                 return_cut=True)
    heap = [heap_cut(tree, scene.lights, pts.position[i], pts.normal[i], pts.wo[i], pts.material[i],
                     vis, error_ratio=0.02, max_cut=1000, materials=scene.material_table)
            for i in range(len(pts))]
    hc = np.array([h["cut_size"] for h in heap], float)
    assert abs(res.cut_size.mean() / hc.mean() - 1) <= 0.03, (res.cut_size.mean(), hc.mean())
    # the heap's statistics follow the same conventions
    np.testing.assert_array_equal([h["search_steps"] for h in heap], 3 + 2 * (hc - 3))
    # both estimates are within their certified bounds of the truth, hence of each other
    yv = jc.luminance(res.radiance)
    yh = jc.luminance(np.array([h["radiance"] for h in heap]))
    eh = np.array([h["error_bound"] for h in heap])
    assert np.all(np.abs(yv - yh) <= res.error_bound + eh + 1e-6)
    assert np.mean(np.abs(yv - yh) / yh) <= 0.02
    # the cuts are valid: every light covered exactly once
    for i in range(len(pts)):
        c = res.cut[i][res.cut[i] >= 0]
        assert len(c) == res.cut_size[i]
        lights = np.concatenate([tree.lights_of(int(j)) for j in c])
        assert len(lights) == len(scene.lights) and len(np.unique(lights)) == len(lights)


def test_max_cut_is_respected(scene):
    r = jc.render(scene, "lightcuts", max_cut=20, width=24, height=18)
    cut = r.maps["cut_size"][r.gbuffer.hit]
    assert cut.max() == 20 and np.mean(cut == 20) > 0.5


def test_determinism_and_no_recompilation(scene):
    a = jc.render(scene, "lightcuts", width=24, height=18, seed=3)
    b = jc.render(scene, "lightcuts", width=24, height=18, seed=3)
    np.testing.assert_array_equal(a.image, b.image)
    assert b.stats["compile_s"] == 0.0  # compiled once per shape bucket
    c = jc.render(scene, "lightcuts", width=24, height=18, seed=4)  # other representatives
    assert not np.array_equal(a.image, c.image)
    hit = a.gbuffer.hit
    err, _ = relative_luminance_error(c.image[hit], a.image[hit])
    assert err.mean() < 0.05


def test_initial_frontier_and_no_visibility(scene):
    """A search from a given cut (the roots' children) and the unshadowed mode of the spatial method."""
    tree = tree_for(scene, 0)
    pts = _sample_points(scene, 30, seed=1)
    kids = _root_children(tree)
    frontier = np.tile(np.append(kids, -1)[None], (len(pts), 1))  # padded with -1
    vis = _visibility(scene)

    a = search(tree, scene.lights, pts, scene.material_table, vis, initial_frontier=frontier)
    b = search(tree, scene.lights, pts, scene.material_table, vis)
    assert np.all(a.search_steps == len(kids) + 2 * (a.cut_size - len(kids)))
    assert abs(a.cut_size.mean() / b.cut_size.mean() - 1) < 0.03
    np.testing.assert_allclose(jc.luminance(a.radiance), jc.luminance(b.radiance), rtol=0.05)

    def never(x, n, li):
        raise AssertionError("no ray may be traced")

    u = search(tree, scene.lights, pts, scene.material_table, never, use_visibility=False)
    assert np.all(u.shadow_rays == 0)
    assert np.all(jc.luminance(u.radiance) >= jc.luminance(b.radiance) * 0.9)  # unshadowed >= shadowed


def test_a_list_of_frontiers_is_one_call_with_the_same_cuts(scene):
    """Groups of different widths in one call (their points share the passes from the wider
    group's first capacity on) give bit for bit the cuts of one call per group."""
    tree = tree_for(scene, 0)
    pts = _sample_points(scene, 40, seed=2)
    vis = _visibility(scene)

    kids = _root_children(tree)
    narrow = np.tile(kids[None], (20, 1))
    wide = search(tree, scene.lights, pts.subset(np.arange(20, 40)), scene.material_table, vis,
                  max_cut=40, return_cut="nodes").cut  # (20, 40): its first pool is wider
    one = search(tree, scene.lights, pts, scene.material_table, vis, initial_frontier=[narrow, wide],
                 return_cut=True)
    parts = [search(tree, scene.lights, pts.subset(np.arange(a, a + 20)), scene.material_table, vis,
                    initial_frontier=f, return_cut=True) for a, f in ((0, narrow), (20, wide))]
    for name in ("radiance", "cut_size", "search_steps", "shadow_rays", "error_bound"):
        np.testing.assert_array_equal(getattr(one, name), np.concatenate([getattr(r, name) for r in parts]))
    for a, r in zip((0, 20), parts):
        np.testing.assert_array_equal(one.cut[a:a + 20, :r.cut.shape[1]], r.cut)
    assert one.stats["passes"] < sum(r.stats["passes"] for r in parts)
    from jaxcuts._cuts import _frontier_rows

    rows = _frontier_rows([narrow, wide], slice(15, 25))
    assert [len(r) for r in rows] == [5, 5] and rows[1].shape[1] == wide.shape[1]
    with pytest.raises(ValueError, match="expected 40 rows"):
        search(tree, scene.lights, pts, scene.material_table, vis, initial_frontier=[narrow])


@pytest.mark.skipif(not os.path.exists(os.path.join(SCENES, "cornell.toml")),
                    reason="scenes/cornell.toml not present")
def test_cornell_against_exact():
    from jaxcuts._loader import load_scene

    scene = load_scene(os.path.join(SCENES, "cornell.toml"), width=40, height=40)
    lc = jc.render(scene, "lightcuts")
    ex = jc.render(scene, "exact")
    mean, p95, signed = _accuracy(lc, ex)
    assert mean <= 0.022 and p95 <= 0.055 and abs(signed) <= 0.008, (mean, p95, signed)
    assert _bound_holds(lc, ex)
    assert lc.stats["search_steps_mean"] <= 2.2 * lc.stats["cut_size_mean"]


def test_kernel_estimate_equals_the_radiometry():
    """The search's component-form estimate agrees with `jaxcuts._radiometry.contribution`."""
    from jaxcuts._cuts import _estimate_components
    from jaxcuts._radiometry import contribution

    rng = np.random.default_rng(8)
    k = 500
    f = np.float32
    x = rng.normal(size=(k, 3)).astype(f)
    n = rng.normal(size=(k, 3))
    n = (n / np.linalg.norm(n, axis=1, keepdims=True)).astype(f)
    wo = rng.normal(size=(k, 3))
    wo = (wo / np.linalg.norm(wo, axis=1, keepdims=True)).astype(f)
    alb, spec, inten = (rng.uniform(0, 1, (k, 3)).astype(f) for _ in range(3))
    expo = rng.choice([0.0, 1.0, 30.0, 300.0], k).astype(f)
    kind = rng.integers(0, 3, k).astype(np.int32)
    lpos = rng.normal(size=(k, 3)).astype(f) * 2
    lnrm = rng.normal(size=(k, 3))
    lnrm = (lnrm / np.linalg.norm(lnrm, axis=1, keepdims=True)).astype(f)
    vis = (rng.random(k) < 0.8).astype(f)

    def comp(a):
        return tuple(a[:, i] for i in range(3))

    bound = rng.uniform(0, 4, k).astype(f) * (rng.random(k) < 0.5)  # the VPL bound (squared)
    for s, glossy, min_d2 in ((spec, True, None), (np.zeros_like(spec), False, None),
                              (spec, True, bound), (np.zeros_like(spec), False, bound)):
        ref = np.asarray(contribution(x, n, wo, alb, s, expo, kind, lpos, lnrm, inten, vis, min_d2))
        c = np.stack(_estimate_components(comp(x), comp(n), comp(wo), comp(alb), comp(s), expo, kind,
                                          comp(lpos), comp(lnrm), comp(inten), vis, glossy=glossy,
                                          min_d2=min_d2),
                     axis=-1)
        # rounding only: one ulp of cos_h is amplified `exponent`-fold by the lobe (300 here)
        np.testing.assert_allclose(c, ref, rtol=1e-4, atol=1e-30)
        assert np.median(np.abs(c - ref) / np.maximum(np.abs(ref), 1e-30)) < 1e-6


def _scaled_bound(pt, nd):
    """A `bound_fn` scaling the default bound by the point's ``extra[..., 0]`` (module level)."""
    from jaxcuts._bounds import node_error_bound

    return node_error_bound(pt, nd) * pt.extra[..., 0]


def test_cut_visibility_unsplit_and_padding(scene):
    """`cut_visible` is the traced visibility of each cut node's representative; `unsplit` counts
    the initial-frontier nodes left in the cut; padding slots of a frontier cost no work."""
    tree = tree_for(scene, 0)
    pts = _sample_points(scene, 30, seed=2)
    vis = _visibility(scene)

    kids = _root_children(tree)
    frontier = np.tile(np.concatenate([[-1, -1], kids, [-1]])[None], (len(pts), 1))
    a = search(tree, scene.lights, pts, scene.material_table, vis, initial_frontier=frontier,
               return_cut=True, count_unsplit=True)
    b = search(tree, scene.lights, pts, scene.material_table, vis,
               initial_frontier=np.tile(kids[None], (len(pts), 1)), return_cut=True)
    np.testing.assert_array_equal(a.radiance, b.radiance)
    np.testing.assert_array_equal(a.cut, b.cut)
    assert a.stats["shadow_rays"] == b.stats["shadow_rays"]
    assert np.all(a.search_steps == len(kids) + 2 * (a.cut_size - len(kids)))
    assert a.cut_visible.shape == a.cut.shape and not a.cut_visible[a.cut < 0].any()
    pi, si = np.nonzero(a.cut >= 0)
    traced = vis(pts.position[pi], pts.normal[pi], np.asarray(tree.rep)[a.cut[pi, si]])
    np.testing.assert_array_equal(a.cut_visible[pi, si], traced)
    assert 0 < traced.mean() < 1  # both cases occur
    expect = [np.isin(kids, a.cut[i]).sum() for i in range(len(pts))]
    np.testing.assert_array_equal(a.unsplit, expect)
    assert b.unsplit is None and (a.unsplit < len(kids)).any()


def test_return_cut_modes(scene):
    """``return_cut``: True gives the cuts and their visibility, ``"nodes"`` the cuts only,
    ``"bounds"`` the cuts and their nodes' bounds (summing to `error_bound`); the same search
    every time (the initial-frontier buffers reused between calls change nothing); a mode that
    does not exist is refused."""
    tree = tree_for(scene, 0)
    pts = _sample_points(scene, 40, seed=5)
    vis = _visibility(scene)

    runs = {m: search(tree, scene.lights, pts, scene.material_table, vis, return_cut=m)
            for m in (True, "nodes", "bounds", False)}
    full = runs[True]
    for m, r in runs.items():
        np.testing.assert_array_equal(r.radiance, full.radiance)
        np.testing.assert_array_equal(r.search_steps, full.search_steps)
        if m is not False:
            np.testing.assert_array_equal(r.cut, full.cut)
    assert runs[False].cut is None
    assert runs["nodes"].cut_visible is None and runs["nodes"].cut_bound is None
    assert runs["bounds"].cut_visible is None and full.cut_bound is None
    bnd = runs["bounds"].cut_bound
    assert bnd.shape == full.cut.shape and np.all(bnd[full.cut < 0] == 0)
    np.testing.assert_allclose(bnd.sum(1), full.error_bound, rtol=1e-5)
    with pytest.raises(ValueError, match="return_cut"):
        search(tree, scene.lights, pts, scene.material_table, vis, return_cut="visible")


def test_heap_point_extra(scene):
    """`heap_cut(point_extra=...)` reaches `bound_fn` as `pt.extra`, as in `search`."""
    tree = tree_for(scene, 0)
    pts = _sample_points(scene, 3, seed=4)
    vis = _visibility(scene)

    for i in range(len(pts)):
        args = (tree, scene.lights, pts.position[i], pts.normal[i], pts.wo[i], pts.material[i], vis)
        kw = dict(materials=scene.material_table, bound_fn=_scaled_bound)
        one = heap_cut(*args, point_extra=np.ones(1, np.float32), **kw)
        ref = heap_cut(*args, materials=scene.material_table)
        zero = heap_cut(*args, point_extra=np.zeros(1, np.float32), **kw)
        assert one["cut_size"] == ref["cut_size"]
        assert zero["cut_size"] == len(tree.roots) < ref["cut_size"]
    res = search(tree, scene.lights, pts, scene.material_table, vis, bound_fn=_scaled_bound,
                 point_extra=np.zeros((len(pts), 1), np.float32))
    assert np.all(res.cut_size == len(tree.roots))


def test_bench_bound_check():
    """`jaxcuts bench lightcuts`' check that the error-bound image covers the true error."""
    from jaxcuts.bench.lightcuts import bound_check

    exact = np.ones((4, 3))
    approx = exact * np.array([1.0, 1.1, 0.9, 1.3])[:, None]  # luminance errors 0, .1, .1, .3
    assert bound_check(approx, exact, [0.0, 0.1, 0.2, 0.2]) == 0.75
    assert bound_check(approx, exact, [0.0, 0.0, 0.0, 0.0]) == 0.25


def test_kernel_built_rays_match_the_tracer(scene):
    """With a `LightVisibility` the pass kernels build the shadow rays (`_shadow_rays`); with a plain
    function the tracer builds them from points and light indices. Same rays up to float32
    rounding: the same visibilities, cuts and images."""
    from jaxcuts._embree import LightVisibility

    tree = tree_for(scene, 0)
    tracer = tracer_for(scene)
    pts = _sample_points(scene, 300, seed=3)
    plain = search(tree, scene.lights, pts, scene.material_table,
                   lambda x, n, li: tracer.visible(x, n, scene.lights, li), return_cut=True)
    fast = search(tree, scene.lights, pts, scene.material_table, LightVisibility(tracer, scene.lights),
                  return_cut=True)
    assert np.mean(plain.cut_size == fast.cut_size) >= 0.99
    np.testing.assert_array_equal(plain.shadow_rays.sum(), fast.shadow_rays.sum())
    rel = np.abs(jc.luminance(plain.radiance) - jc.luminance(fast.radiance)) / np.maximum(
        jc.luminance(plain.radiance), 1e-12)
    assert np.median(rel) <= 1e-5 and np.mean(rel) <= 1e-3
    same = plain.cut_size == fast.cut_size
    np.testing.assert_array_equal(plain.cut_visible[same], fast.cut_visible[same])


def test_a_custom_bound_evaluates_its_initial_pairs_with_the_pass_kernel(scene, monkeypatch):
    """A search with a custom `bound_fn` evaluates its initial frontiers with the passes' kernel
    (`_custom_pairs`), in groups of its pool's rows: it never compiles `_evaluate_frontier` for
    the bound. With the default bound times one, it finds the cuts the default search finds, with
    the same shadow rays (the pairs' own, built by the kernel)."""
    from jaxcuts import _cuts
    from jaxcuts._embree import LightVisibility

    calls = []
    frontier_kernel = _cuts._evaluate_frontier

    def spy(*args, **kwargs):
        calls.append(kwargs["bound_fn"])
        return frontier_kernel(*args, **kwargs)

    spy._cache_size = frontier_kernel._cache_size
    monkeypatch.setattr(_cuts, "_evaluate_frontier", spy)
    monkeypatch.setattr(_cuts, "POOL_SLOTS", 1 << 16)  # pools of 1,024 rows: three groups of pairs
    tree = tree_for(scene, 0)
    pts = _sample_points(scene, 400, seed=6)
    vis = LightVisibility(tracer_for(scene), scene.lights)
    frontier = np.tile(_root_children(tree)[None], (len(pts), 1))
    assert frontier.size > 2 * 1024
    kw = dict(initial_frontier=frontier, return_cut=True)
    ref = search(tree, scene.lights, pts, scene.material_table, vis, **kw)
    assert calls and all(b is None for b in calls)
    calls.clear()
    res = search(tree, scene.lights, pts, scene.material_table, vis, bound_fn=_scaled_bound,
                 point_extra=np.ones((len(pts), 1), np.float32), **kw)
    assert calls == []
    np.testing.assert_array_equal(res.cut, ref.cut)
    np.testing.assert_array_equal(res.cut_visible, ref.cut_visible)
    np.testing.assert_array_equal(res.shadow_rays, ref.shadow_rays)
    np.testing.assert_allclose(res.radiance, ref.radiance, rtol=1e-6)


def test_host_loops_are_compiled_into_the_jaxcuts_cache(tmp_path):
    """The numba loops of a pass cache their machine code under ``$JAXCUTS_CACHE/numba`` (next to
    JAX's): a fresh cache directory gives a cold compile, and the README's cold timings mean it."""
    import subprocess
    import sys

    code = (
        "import numpy as np\n"
        "from jaxcuts._frontier import select_pass\n"
        "b = np.array([[0.5, 0.1, 0.0, 0.0]], np.float32)\n"
        "out = select_pass(b, np.array([2], np.int32), np.ones((3, 1)), np.array([0]),\n"
        "                  np.zeros(1, bool), np.array([0, 1, -1, -1], np.int32),\n"
        "                  np.ones(4, bool), np.array([1, -1], np.int32), np.array([0, -1], np.int32),\n"
        "                  np.array([0, 0], np.int32), np.float32(0.02), np.float32(0.5), 1000)\n"
        "print(out[0].tolist(), out[1].tolist())\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["JAXCUTS_CACHE"] = str(tmp_path)
    run = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr
    # slot 0 (bound 0.5 > 0.02 * Y(1, 1, 1)) is split; its second child goes to slot 2
    assert run.stdout.split() == ["[0]", "[2]"]
    cached = [p.name for p in (tmp_path / "numba").rglob("*") if p.is_file()]
    assert any(name.endswith(".nbi") for name in cached), cached


def test_the_default_numba_loops_allocate_nothing():
    """The host loops of a default render (`jaxcuts._frontier`, `jaxcuts._spatial.meets`) take
    their arrays from numpy: an allocation inside a numba function compiles numba's own
    ``np.zeros`` / ``np.empty`` / ``np.full`` per dtype and rank, about 4 s of a first render
    (the `jaxcuts._frontier` docstring)."""
    import inspect
    import re

    from numba.core.registry import CPUDispatcher

    import jaxcuts._frontier as frontier
    import jaxcuts._spatial.meets as meets

    loops = [(m.__name__, name, obj) for m in (frontier, meets) for name, obj in vars(m).items()
             if isinstance(obj, CPUDispatcher)]
    assert len(loops) >= 12
    alloc = re.compile(r"np\.(zeros|empty|full|ones|arange)\b|\.(copy|sum)\(|\bsorted?\(")
    bad = [(mod, name, hit.group(0)) for mod, name, obj in loops
           if (hit := alloc.search(inspect.getsource(obj.py_func).split('"""')[-1]))]
    assert not bad, bad
