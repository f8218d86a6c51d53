"""`method="exact"` against an independent brute-force sum (numpy radiometry, trimesh ray tests)."""

import numpy as np
import trimesh
from trimesh.ray.ray_triangle import RayMeshIntersector

import jaxcuts as jc
from conftest import relative_luminance_error
from helpers import three_kinds_scene


def _scene(seed=0):
    return three_kinds_scene(seed)


def _brute_force(meshes, lights, p, n, wo, mats, diag):
    """The docs/design.md §1 table in float64 numpy, visibility by trimesh's own ray-triangle test."""
    tris = np.concatenate([m.vertices[m.faces] for m in meshes]).astype(np.float64)
    mesh = trimesh.Trimesh(tris.reshape(-1, 3), np.arange(len(tris) * 3).reshape(-1, 3), process=False)
    rmi = RayMeshIntersector(mesh)
    eps = 1e-4 * diag
    out = np.zeros((len(p), 3))
    for i in range(len(p)):
        x, nn, w, m = p[i], n[i], wo[i], mats[i]
        for k in range(len(lights)):
            kind = lights.kind[k]
            if kind == jc.DIRECTIONAL:
                wi = lights.normal[k].astype(np.float64)
                g, dist = 1.0, np.inf
            else:
                to = lights.position[k] - x
                dist = np.linalg.norm(to)
                wi = to / dist
                g = 1.0 / dist**2
                if kind == jc.ORIENTED:
                    g *= max(0.0, -np.dot(lights.normal[k], wi))
            cos = max(0.0, np.dot(nn, wi))
            if cos * g == 0:
                continue
            h = (wi + w) / np.linalg.norm(wi + w)
            f = np.asarray(m.albedo) / np.pi
            if isinstance(m, jc.BlinnPhong):
                f = f + np.asarray(m.specular) * (m.exponent + 8) / (8 * np.pi) * max(0, np.dot(nn, h)) ** m.exponent
            o = x + eps * nn
            to_l = lights.position[k] - o
            ray_d = wi if kind == jc.DIRECTIONAL else to_l / np.linalg.norm(to_l)
            tmax = np.inf if kind == jc.DIRECTIONAL else np.linalg.norm(to_l) - eps
            locs, _, _ = rmi.intersects_location(o[None], ray_d[None], multiple_hits=True)
            if len(locs) and np.min(np.linalg.norm(locs - o, axis=1)) < tmax:
                continue
            out[i] += f * cos * g * lights.intensity[k]
    return out


def test_exact_matches_independent_brute_force():
    scene, meshes = _scene()
    rng = np.random.default_rng(1)
    res_full = jc.render(scene, method="exact")
    gb = res_full.gbuffer
    hit = np.flatnonzero(gb.hit.ravel())
    pix = np.sort(rng.choice(hit, size=60, replace=False))
    res = jc.render(scene, method="exact", pixels=pix)
    # The subset render equals the full render on those pixels and is zero elsewhere.
    np.testing.assert_array_equal(res.pixel_values, res_full.image.reshape(-1, 3)[pix])
    assert np.count_nonzero(res.image.reshape(-1, 3)[np.setdiff1d(np.arange(gb.hit.size), pix)]) == 0
    material_of_pixel = {}
    for m in meshes:
        material_of_pixel[m.material] = m.material
    mats = [scene.materials[i] for i in gb.material.ravel()[pix]]
    ref = _brute_force(meshes, scene.lights, gb.position.reshape(-1, 3)[pix].astype(np.float64),
                       gb.normal.reshape(-1, 3)[pix].astype(np.float64),
                       gb.wo.reshape(-1, 3)[pix].astype(np.float64), mats, scene.diagonal)
    err, _ = relative_luminance_error(res.pixel_values, ref)
    assert len(err) > 40
    assert np.percentile(err, 95) <= 2e-3, np.percentile(err, 95)


def test_exact_counts_shadow_rays_and_is_deterministic():
    scene, _ = _scene()
    a = jc.render(scene, method="exact", width=20, height=15)
    b = jc.render(scene, method="exact", width=20, height=15)
    np.testing.assert_array_equal(a.image, b.image)
    assert 0 < a.stats["shadow_rays"] <= a.stats["points"] * len(scene.lights)
    assert a.image.dtype == np.float32 and a.image.shape == (15, 20, 3)
