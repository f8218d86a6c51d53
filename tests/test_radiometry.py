"""Radiometry of docs/design.md §1 against hand-computed cases: one light of each kind over a plane."""

import numpy as np
import pytest

import jaxcuts as jc
from helpers import plane_scene

ALBEDO = 0.5
H = 2.0  # light height above the floor


def _centre_pixels(result, radius=0.3):
    """Pixels whose floor point lies within `radius` of the origin and outside the occluder's shadow
    boundary region (kept simple: small radius around the centre)."""
    p = result.gbuffer.position
    hit = result.gbuffer.hit & (np.abs(p[..., 1]) < 1e-4)
    r = np.hypot(p[..., 0], p[..., 2])
    return hit & (r < radius)


def _expected_point(p, light_pos, intensity, albedo=ALBEDO, oriented=False):
    d = light_pos[None] - p
    dist2 = np.sum(d * d, axis=1)
    cos_surface = d[:, 1] / np.sqrt(dist2)
    cos_light = cos_surface if oriented else 1.0
    return albedo / np.pi * cos_surface * cos_light * intensity / dist2


@pytest.mark.parametrize("kind", ["omni", "oriented", "directional"])
def test_single_light_over_plane(kind):
    if kind == "omni":
        lights = jc.Lights.omni([[0, H, 0]], [[4.0, 4.0, 4.0]])
    elif kind == "oriented":
        lights = jc.Lights.oriented([[0, H, 0]], [[0, -1, 0]], [[4.0, 4.0, 4.0]])
    else:
        w = np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2])
        lights = jc.Lights.directional([w], [[2.0, 2.0, 2.0]])
    scene = plane_scene(lights)
    res = jc.render(scene, method="exact")
    mask = res.gbuffer.hit
    p = res.gbuffer.position[mask].astype(np.float64)
    if kind == "directional":
        expected = np.full(len(p), ALBEDO / np.pi * w[1] * 2.0)
    else:
        expected = _expected_point(p, np.array([0, H, 0]), 4.0, oriented=(kind == "oriented"))
    got = res.image[mask][:, 1].astype(np.float64)
    np.testing.assert_allclose(got, expected, rtol=2e-5, atol=0)
    # Normals face the camera, pixels off the floor are black.
    assert np.allclose(res.gbuffer.normal[mask], [0, 1, 0], atol=1e-6)
    assert np.all(res.image[~mask] == 0)


@pytest.mark.parametrize("kind", ["omni", "oriented", "directional"])
def test_occluder_casts_a_shadow(kind):
    if kind == "omni":
        lights = jc.Lights.omni([[0, H, 0]], [[4.0, 4.0, 4.0]])
    elif kind == "oriented":
        lights = jc.Lights.oriented([[0, H, 0]], [[0, -1, 0]], [[4.0, 4.0, 4.0]])
    else:
        lights = jc.Lights.directional([[0, 1, 0]], [[2.0, 2.0, 2.0]])
    # An oblique camera sees the floor under the occluder (a 1x1 quad at y = 1).
    scene = plane_scene(lights, occluder=True, eye=(0.0, 3.0, 3.5))
    res = jc.render(scene, method="exact")
    p = res.gbuffer.position
    on_floor = res.gbuffer.hit & (np.abs(p[..., 1]) < 1e-4)
    r_inf = np.maximum(np.abs(p[..., 0]), np.abs(p[..., 2]))
    # The shadow is |x|, |z| < 1 for the point lights at y = 2 and < 0.5 for the light from above.
    half = 0.5 if kind == "directional" else 1.0
    umbra = on_floor & (r_inf < 0.9 * half)
    lit = on_floor & (r_inf > 1.1 * half)
    assert umbra.sum() > 10 and lit.sum() > 10
    assert np.all(res.image[umbra] == 0)
    assert np.all(res.image[lit] > 0)
    # The occluder's top face, between the lights and the floor, is lit.
    top = res.gbuffer.hit & (np.abs(p[..., 1] - 1.0) < 1e-4)
    assert top.sum() > 10 and np.all(res.image[top] > 0)


def test_blinn_phong_at_mirror_configuration():
    """wi = wo = n: h = n, so f = albedo/pi + specular (e + 8) / (8 pi)."""
    mat = jc.BlinnPhong(albedo=(0.4, 0.4, 0.4), specular=(0.3, 0.3, 0.3), exponent=20.0)
    lights = jc.Lights.directional([[0, 1, 0]], [[1.0, 1.0, 1.0]])
    scene = plane_scene(lights, material=mat, size=33)
    res = jc.render(scene, method="exact")
    centre = res.image[16, 16, 0]
    wo = res.gbuffer.wo[16, 16]
    assert np.allclose(wo, [0, 1, 0], atol=1e-6)
    expected = 0.4 / np.pi + 0.3 * 28 / (8 * np.pi)
    np.testing.assert_allclose(centre, expected, rtol=1e-5)
    # Away from the centre the lobe falls off: n.h < 1 strictly.
    assert res.image[16, 2, 0] < centre


def test_camera_conventions():
    """Pixel (0, 0) is the top-left; one sample goes through the pixel centre; fov is vertical."""
    cam = jc.Camera(eye=(0, 0, 0), target=(0, 0, -1), up=(0, 1, 0), fov_deg=90.0, width=4, height=2)
    _, d = cam.generate_rays()
    d = d.reshape(2, 4, 3)
    assert d[0, 0, 0] < 0 and d[0, 0, 1] > 0  # top-left looks left and up
    # Vertical fov 90: the top edge is at 45 deg, row centres at y = +-0.5 (tan 45 = 1, half-pixel).
    np.testing.assert_allclose(d[0, 0, 1] / -d[0, 0, 2], 0.5, rtol=1e-6)
    np.testing.assert_allclose(d[0, 0, 0] / -d[0, 0, 2], -1.5, rtol=1e-6)


def test_spp_box_filter_matches_mean_of_samples():
    lights = jc.Lights.omni([[0.3, H, -0.2]], [[4.0, 4.0, 4.0]])
    scene = plane_scene(lights, size=16)
    res4 = jc.render(scene, method="exact", spp=4, seed=3)
    res1 = jc.render(scene, method="exact", spp=1)
    inner = res1.gbuffer.hit
    inner[0, :] = inner[-1, :] = inner[:, 0] = inner[:, -1] = False
    # A smooth image: the 4-sample box filter stays close to the centre sample.
    np.testing.assert_allclose(res4.image[inner], res1.image[inner], rtol=0.05)
    assert not np.array_equal(res4.image, res1.image)
