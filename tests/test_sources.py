"""Area emitters, environments and instant radiosity turned into point lights (jaxcuts._sources)."""

import math

import numpy as np
import pytest

import jaxcuts as jc
from jaxcuts._embree import Tracer
from jaxcuts._lights import AREA, DIRECTIONAL, ENVIRONMENT, ORIENTED, VPL
from jaxcuts._sources import (cylinder_emitter, environment_frame, environment_lights,
                              environment_lookup, environment_pdf, instant_radiosity,
                              pixel_solid_angles, read_environment, rectangle_emitter, sky_image,
                              sphere_emitter, stratum_index)

LUMA = np.array([0.2126, 0.7152, 0.0722])
LE = np.array([1.0, 2.0, 0.5])


def irradiance(lights, x, n):
    """Unshadowed irradiance at point x with normal n from oriented / directional lights (float64)."""
    x, n = np.asarray(x, float), np.asarray(n, float)
    pos = lights.position.astype(float)
    m = lights.normal.astype(float)
    inten = lights.intensity.astype(float)
    out = np.zeros(3)
    ori = lights.kind == ORIENTED
    to = pos[ori] - x
    d2 = np.sum(to * to, axis=1)
    wi = to / np.sqrt(d2)[:, None]
    g = np.maximum(0, wi @ n) * np.maximum(0, -np.sum(m[ori] * wi, axis=1)) / d2
    out += g @ inten[ori]
    dirl = lights.kind == DIRECTIONAL
    out += np.maximum(0, m[dirl] @ n) @ inten[dirl]
    return out


# -- area emitters ----------------------------------------------------------------------------------

def test_rectangle_power_surface_and_strata():
    c, u, v = np.array([0.5, 2.0, -1.0]), np.array([2.0, 0.0, 0.0]), np.array([0.0, 0.0, -1.0])
    count = 37
    lights = rectangle_emitter(c, u, v, LE, count, seed=3)
    area = 2.0
    assert len(lights) == count
    assert np.all(lights.kind == ORIENTED) and np.all(lights.origin == AREA)
    np.testing.assert_allclose(lights.intensity.sum(0), LE * area, rtol=1e-5)
    np.testing.assert_allclose(lights.normal, np.broadcast_to([0, 1, 0], (count, 3)), atol=1e-6)
    rel = lights.position - c
    s, t = rel @ u / 4.0 + 0.5, rel @ v / 1.0 + 0.5
    np.testing.assert_allclose(rel[:, 1], 0, atol=1e-6)
    assert s.min() >= 0 and s.max() <= 1 and t.min() >= 0 and t.max() <= 1
    strata = stratum_index(np.stack([s, t], 1), count, 2.0)
    assert sorted(strata.tolist()) == list(range(count))  # exactly one sample per stratum


def test_rectangle_two_sided():
    lights = rectangle_emitter((0, 0, 0), (1, 0, 0), (0, 1, 0), 2.0, 9, two_sided=True)
    up = lights.normal[:, 2] > 0
    assert up.sum() == 5 and (~up).sum() == 4
    np.testing.assert_allclose(lights.intensity[up].sum(0), [2, 2, 2], rtol=1e-5)
    np.testing.assert_allclose(lights.intensity[~up].sum(0), [2, 2, 2], rtol=1e-5)


def test_cylinder_power_surface_and_strata():
    base, axis, r, h = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 2.0]), 0.3, 1.5
    count = 50
    lights = cylinder_emitter(base, axis, r, h, LE, count, seed=1)
    np.testing.assert_allclose(lights.intensity.sum(0), LE * 2 * math.pi * r * h, rtol=1e-5)
    rel = lights.position - base
    z = rel[:, 2]
    radial = rel - z[:, None] * np.array([0, 0, 1.0])
    np.testing.assert_allclose(np.linalg.norm(radial, axis=1), r, rtol=1e-5)
    assert z.min() >= 0 and z.max() <= h + 1e-6
    np.testing.assert_allclose(lights.normal, radial / r, atol=1e-5)  # outward
    # Invert the parameterisation through the same tangent frame the emitter uses.
    from jaxcuts._sources import _frame
    t, b = _frame(np.array([0, 0, 1.0]))
    phi = np.mod(np.arctan2(radial @ b, radial @ t), 2 * math.pi)
    st = np.stack([phi / (2 * math.pi), z / h], 1)
    strata = stratum_index(st, count, 2 * math.pi * r / h)
    assert sorted(strata.tolist()) == list(range(count))


def test_sphere_power_surface_and_strata():
    c, r, count = np.array([0.0, 1.0, 2.0]), 0.25, 64
    lights = sphere_emitter(c, r, LE, count, seed=5)
    np.testing.assert_allclose(lights.intensity.sum(0), LE * 4 * math.pi * r * r, rtol=1e-5)
    rel = lights.position - c
    np.testing.assert_allclose(np.linalg.norm(rel, axis=1), r, rtol=1e-5)
    np.testing.assert_allclose(lights.normal, rel / r, atol=1e-5)
    st = np.stack([np.mod(np.arctan2(rel[:, 2], rel[:, 0]), 2 * math.pi) / (2 * math.pi),
                   (1 - rel[:, 1] / r) / 2], 1)
    strata = stratum_index(st, count, math.pi)
    assert sorted(strata.tolist()) == list(range(count))


def test_far_point_irradiance_matches_small_source():
    # Rectangle: E = Le A cos_e cos_r / d^2.
    lights = rectangle_emitter((0, 0, 0), (0.2, 0, 0), (0, 0.1, 0), LE, 64)
    x = np.array([3.0, 0.0, 20.0])
    d = np.linalg.norm(x)
    w = x / d
    expected = LE * 0.02 * w[2] * 1.0 / d ** 2  # receiver faces the source
    np.testing.assert_allclose(irradiance(lights, x, -w), expected, rtol=2e-3)
    # Sphere: E = pi Le (r / D)^2 exactly, for a receiver facing the centre.
    lights = sphere_emitter((0, 0, 0), 0.1, LE, 1024)
    x = np.array([0.0, 0.0, 5.0])
    np.testing.assert_allclose(irradiance(lights, x, [0, 0, -1]), math.pi * LE * (0.1 / 5) ** 2,
                               rtol=1e-2)
    # Cylinder seen side-on: projected area 2 r h.
    lights = cylinder_emitter((0, 0, -0.1), (0, 0, 1), 0.05, 0.2, LE, 1024)
    x = np.array([8.0, 0.0, 0.0])
    np.testing.assert_allclose(irradiance(lights, x, [-1, 0, 0]), LE * 2 * 0.05 * 0.2 / 64,
                               rtol=1e-2)


def test_large_rectangle_form_factor():
    """Point under the centre of a 2x2 rectangle at height 0.5: four corner form factors."""
    a = b = 1.0
    c = 0.5
    A, B = a / c, b / c
    corner = (A / math.sqrt(1 + A * A) * math.atan(B / math.sqrt(1 + A * A))
              + B / math.sqrt(1 + B * B) * math.atan(A / math.sqrt(1 + B * B))) / (2 * math.pi)
    expected = LE * math.pi * 4 * corner
    lights = rectangle_emitter((0, c, 0), (2.0, 0, 0), (0, 0, 2.0), LE, 4096, seed=2)
    assert lights.normal[0, 1] < -0.99  # faces down, towards the point
    np.testing.assert_allclose(irradiance(lights, [0, 0, 0], [0, 1, 0]), expected, rtol=0.02)


@pytest.mark.parametrize("call, field", [
    (lambda: rectangle_emitter((0, 0, 0), (1, 0, 0), (0, 1, 0), -1.0, 4), "radiance"),
    (lambda: rectangle_emitter((0, 0, 0), (1, 0, 0), (2, 0, 0), 1.0, 4), "edge_u"),
    (lambda: rectangle_emitter((0, 0, 0), (1, 0, 0), (0, 1, 0), 1.0, 0), "count"),
    (lambda: rectangle_emitter((0, 0, 0), (1, 0, 0), (0, 1, 0), 1.0, 1, two_sided=True), "count"),
    (lambda: rectangle_emitter((np.nan, 0, 0), (1, 0, 0), (0, 1, 0), 1.0, 4), "center"),
    (lambda: cylinder_emitter((0, 0, 0), (0, 1, 0), 0.0, 1.0, 1.0, 4), "radius"),
    (lambda: cylinder_emitter((0, 0, 0), (0, 0, 0), 1.0, 1.0, 1.0, 4), "axis"),
    (lambda: cylinder_emitter((0, 0, 0), (0, 1, 0), 1.0, np.inf, 1.0, 4), "height"),
    (lambda: sphere_emitter((0, 0, 0), -1.0, 1.0, 4), "radius"),
    (lambda: sphere_emitter((0, 0, 0), 1.0, (1, 1, 1), True), "count"),
    (lambda: environment_lights(np.zeros((4, 8, 3)), 16), "image"),
    (lambda: environment_lights(-np.ones((4, 8, 3)), 16), "image"),
    (lambda: environment_lights(np.ones((4, 8)), 16), "image"),
    (lambda: environment_lights(np.ones((4, 8, 3)), 16, scale=0), "scale"),
    (lambda: sky_image((0, -1, 0)), "sun_direction"),
    (lambda: sky_image(turbidity=50), "turbidity"),
])
def test_validation(call, field):
    with pytest.raises(jc.SceneError, match=field):
        call()


# -- environments -----------------------------------------------------------------------------------

def test_constant_environment_irradiance():
    L = np.array([0.5, 1.0, 2.0])
    img = np.broadcast_to(L, (32, 64, 3)).astype(np.float32)
    lights = environment_lights(img, 4096, seed=0)
    assert len(lights) == 4096 and np.all(lights.origin == ENVIRONMENT)
    assert np.all(lights.kind == DIRECTIONAL)
    for n in ([0, 1, 0], [0, -1, 0], [1, 0, 0], np.array([1, 1, 1]) / math.sqrt(3)):
        np.testing.assert_allclose(irradiance(lights, [0, 0, 0], n), math.pi * L, rtol=0.02)
    np.testing.assert_allclose(lights.intensity.sum(0), 4 * math.pi * L, rtol=1e-4)


def test_environment_pdf_and_estimator_consistency():
    rng = np.random.default_rng(0)
    img = rng.random((16, 32, 3)).astype(np.float32) ** 3
    img[3, 5] = 0.0  # a black pixel gets no samples
    h, w = img.shape[:2]
    theta = (np.arange(h) + 0.5) * math.pi / h
    phi = (np.arange(w) + 0.5) * 2 * math.pi / w
    d = np.stack(np.broadcast_arrays(np.sin(theta)[:, None] * np.cos(phi), np.cos(theta)[:, None],
                                     np.sin(theta)[:, None] * np.sin(phi)), -1).reshape(-1, 3)
    for rot, up in ((0.0, (0, 1, 0)), (30.0, (0, 0, 1))):
        frame = environment_frame(rot, up)
        world = d @ frame.T
        pdf = environment_pdf(img, world, rotation_deg=rot, up=up)
        np.testing.assert_allclose(np.sum(pdf * pixel_solid_angles(h, w).ravel()), 1.0, rtol=1e-6)
        np.testing.assert_allclose(environment_lookup(img, world, rotation_deg=rot, up=up),
                                   img.reshape(-1, 3))
        lights = environment_lights(img, 2000, seed=1, rotation_deg=rot, up=up, scale=2.0)
        p = environment_pdf(img, lights.normal, rotation_deg=rot, up=up)
        radiance = environment_lookup(img, lights.normal, rotation_deg=rot, up=up)
        np.testing.assert_allclose(lights.intensity * (2000 * p)[:, None], 2.0 * radiance, rtol=1e-4)
        assert np.all(radiance.max(axis=1) > 0)


def test_environment_irradiance_of_nonconstant_map():
    """The sampled irradiance of a sky matches the exact per-pixel integral of cos(theta)."""
    img = sky_image((0.5, 0.6, -0.3), width=64, height=32).astype(np.float64)
    h, w = img.shape[:2]
    edges = np.arange(h + 1) * math.pi / h
    # Exact: sum_ij L_ij (2 pi / W) int_pixel max(0, cos) sin dtheta.
    s2 = np.sin(np.minimum(edges, math.pi / 2)) ** 2
    weight = (s2[1:] - s2[:-1]) / 2 * 2 * math.pi / w
    exact = np.einsum("i,ijk->k", weight, img)
    lights = environment_lights(img, 4096, seed=4)
    np.testing.assert_allclose(irradiance(lights, [0, 0, 0], [0, 1, 0]), exact, rtol=0.02)


def test_bright_pixel_gets_most_samples():
    img = np.ones((16, 32, 3), np.float32)
    img[4, 20] = 1e4
    lights = environment_lights(img, 1000, seed=0)
    lum = environment_lookup(img, lights.normal) @ LUMA
    omega = pixel_solid_angles(16, 32)
    p_bright = 1e4 * omega[4, 20] / (omega.sum() + (1e4 - 1) * omega[4, 20])
    frac = np.mean(lum > 100)
    assert p_bright > 0.9
    assert abs(frac - p_bright) < 0.002  # stratified inversion: within one sample of N p


def test_environment_rotation_convention():
    np.testing.assert_allclose(environment_frame(90.0) @ [1, 0, 0], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(environment_frame(0.0, up=(0, 0, 1)) @ [0, 1, 0], [0, 0, 1],
                               atol=1e-12)
    np.testing.assert_allclose(environment_frame(0.0, up=(0, -1, 0)) @ [0, 1, 0], [0, -1, 0],
                               atol=1e-12)
    # Row 0 is the zenith: a map bright only in its top row lights an upward plane, not a downward one.
    img = np.zeros((8, 16, 3), np.float32)
    img[0] = 1.0
    lights = environment_lights(img, 256)
    assert np.all(lights.normal[:, 1] > math.cos(math.pi / 8) - 1e-6)


def test_sky_image_energy_and_ground():
    sun = np.array([0.3, 0.8, 0.2])
    a = sky_image(sun, sun_radiance=0.0, width=128, height=64).astype(np.float64)
    b = sky_image(sun, sun_radiance=(1e4, 2e4, 3e4), sun_radius_deg=1.0, width=128,
                  height=64).astype(np.float64)
    assert np.array_equal(b, sky_image(sun, sun_radiance=(1e4, 2e4, 3e4), sun_radius_deg=1.0,
                                       width=128, height=64))
    omega = pixel_solid_angles(64, 128)
    sun_energy = np.einsum("ij,ijk->k", omega[:32], b[:32] - a[:32])
    omega_sun = 2 * math.pi * (1 - math.cos(math.radians(1.0)))
    np.testing.assert_allclose(sun_energy, np.array([1e4, 2e4, 3e4]) * omega_sun, rtol=1e-5)
    # The ground is a constant diffuse plane lit by the upper hemisphere.
    theta = (np.arange(64) + 0.5) * math.pi / 64
    e_h = np.einsum("ij,ijk->k", omega[:32] * np.cos(theta[:32])[:, None], b[:32])
    np.testing.assert_allclose(b[32:], np.broadcast_to(0.3 * e_h / math.pi, b[32:].shape), rtol=1e-5)
    assert np.all(a[:32] > 0)  # the sky itself is lit everywhere


def test_read_environment_round_trip(tmp_path):
    import OpenEXR

    rng = np.random.default_rng(0)
    img = (rng.random((6, 12, 3)) * 10).astype(np.float32)
    path = tmp_path / "env.exr"
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {"RGB": img}) as f:
        f.write(str(path))
    np.testing.assert_array_equal(read_environment(path), img)
    path2 = tmp_path / "env_sep.exr"
    with OpenEXR.File(header, {c: np.ascontiguousarray(img[..., i]) for i, c in enumerate("RGB")}) as f:
        f.write(str(path2))
    np.testing.assert_array_equal(read_environment(str(path2)), img)
    with pytest.raises(jc.SceneError, match="missing.exr"):
        read_environment(tmp_path / "missing.exr")
    bad = tmp_path / "bad.exr"
    bad.write_bytes(b"not an exr file")
    with pytest.raises(jc.SceneError, match="bad.exr"):
        read_environment(bad)


# -- instant radiosity ------------------------------------------------------------------------------

def box_scene(albedo, lights):
    """A closed unit box [0, 1]^3 (12 triangles, outward winding) of uniform diffuse albedo."""
    v = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    mesh = jc.Mesh(v, f, material=jc.Diffuse(albedo=albedo))
    return jc.Scene(meshes=[mesh], lights=lights,
                    camera=jc.Camera(eye=(0.5, 0.5, 0.9), target=(0.5, 0.5, 0.0), width=8, height=8))


def vpl_power(lights):
    return math.pi * float(lights.intensity.astype(float).sum(0) @ LUMA)


@pytest.mark.parametrize("bounces", [1, 3])
def test_instant_radiosity_energy_closed_box(bounces):
    albedo = np.array([0.8, 0.5, 0.3])
    emitters = jc.Lights.concat([
        rectangle_emitter((0.5, 0.95, 0.5), (0.2, 0, 0), (0, 0, 0.2), 10.0, 16),  # faces down
        jc.Lights.omni([[0.3, 0.4, 0.6]], [[1.0, 1.0, 1.0]]),
    ])
    scene = box_scene(tuple(albedo), emitters)
    tracer = Tracer(scene)
    photons = 20000
    vpls = instant_radiosity(scene, tracer, emitters, photons=photons, bounces=bounces, seed=0)
    assert np.all(vpls.origin == VPL) and np.all(vpls.kind == ORIENTED)
    assert len(vpls) == photons * bounces  # closed box: every photon hits every time
    phi_total = math.pi * 10.0 * 0.04 * np.ones(3) + 4 * math.pi * np.ones(3)
    expected = float((phi_total * sum(albedo ** k for k in range(1, bounces + 1))) @ LUMA)
    assert vpl_power(vpls) == pytest.approx(expected, rel=0.01)
    inside = vpls.position.min() >= -1e-4 and vpls.position.max() <= 1 + 1e-4
    assert inside
    to_centre = 0.5 - vpls.position
    assert np.all(np.sum(vpls.normal * to_centre, axis=1) > 0)  # normals face the interior


def test_instant_radiosity_directional_and_clamp():
    emitters = jc.Lights.directional([[0, 1, 0]], [[2.0, 2.0, 2.0]])
    scene = box_scene((0.5, 0.5, 0.5), emitters)
    tracer = Tracer(scene)
    vpls = instant_radiosity(scene, tracer, emitters, photons=40000, bounces=2, seed=1)
    # Only the top face is lit; reflected photons leave the scene: power = a * E * (face area 1).
    assert vpl_power(vpls) == pytest.approx(0.5 * 2.0, rel=0.03)
    np.testing.assert_allclose(vpls.position[:, 1], 1.0, atol=1e-4)
    np.testing.assert_allclose(vpls.normal, np.broadcast_to([0, 1, 0], vpls.normal.shape), atol=1e-5)
    clamped = instant_radiosity(scene, tracer, emitters, photons=40000, bounces=2, seed=1, clamp=0.5)
    y = clamped.intensity.astype(float) @ LUMA
    y_mean = (vpls.intensity.astype(float) @ LUMA).mean()
    assert y.max() <= 0.5 * y_mean * (1 + 1e-5)
    assert len(instant_radiosity(scene, tracer, emitters, photons=0)) == 0


def test_determinism_by_seed():
    a = rectangle_emitter((0, 0, 0), (1, 0, 0), (0, 1, 0), 1.0, 20, seed=7)
    b = rectangle_emitter((0, 0, 0), (1, 0, 0), (0, 1, 0), 1.0, 20, seed=7)
    c = rectangle_emitter((0, 0, 0), (1, 0, 0), (0, 1, 0), 1.0, 20, seed=8)
    assert np.array_equal(a.position, b.position) and not np.array_equal(a.position, c.position)
    img = sky_image(width=32, height=16)
    e1, e2 = environment_lights(img, 64, seed=3), environment_lights(img, 64, seed=3)
    assert np.array_equal(e1.normal, e2.normal) and np.array_equal(e1.intensity, e2.intensity)
    assert not np.array_equal(e1.normal, environment_lights(img, 64, seed=4).normal)
    emitters = jc.Lights.omni([[0.5, 0.5, 0.5]], [[1.0, 1.0, 1.0]])
    scene = box_scene((0.7, 0.7, 0.7), emitters)
    tracer = Tracer(scene)
    v1 = instant_radiosity(scene, tracer, emitters, photons=500, bounces=2, seed=5)
    v2 = instant_radiosity(scene, tracer, emitters, photons=500, bounces=2, seed=5)
    v3 = instant_radiosity(scene, tracer, emitters, photons=500, bounces=2, seed=6)
    assert np.array_equal(v1.position, v2.position) and np.array_equal(v1.intensity, v2.intensity)
    assert not np.array_equal(v1.position, v3.position)
