"""What the camera sees directly (`jaxcuts._background`): the environment map's radiance in the
ray's direction where nothing is hit, an area emitter's radiance where its emitting side is hit
first, both black with ``hide_emitters``, and nothing else changes."""

import os

import numpy as np
import pytest

import jaxcuts as jc
from helpers import quad
from jaxcuts._background import AreaEmitter, EnvironmentMap
from jaxcuts._sources import environment_lights, rectangle_emitter


def _numbers(stats):
    """The counting statistics (no times, memory or parallel efficiency)."""
    return {k: v for k, v in stats.items() if isinstance(v, (int, float)) and not isinstance(v, bool)
            and not any(w in k for w in ("time", "efficiency", "rss")) and not k.endswith("_s")}


@pytest.fixture(scope="module")
def sky_scene():
    """A floor under a lat-long map whose colour changes with both angles (so a wrong lookup
    shows), half the image above the horizon."""
    h, w = 16, 32
    theta = (np.arange(h) + 0.5)[:, None] / h
    phi = (np.arange(w) + 0.5)[None, :] / w
    image = np.stack([0.2 + theta + 0 * phi, 0.5 + 0.4 * phi + 0 * theta, np.full((h, w), 0.3)], -1)
    env = EnvironmentMap(image.astype(np.float32), scale=2.0, rotation_deg=30.0)
    lights = environment_lights(image, 64, scale=2.0, rotation_deg=30.0)
    fv, ff = quad((0, 0, 0), 2.0)
    scene = jc.Scene([jc.Mesh(fv, ff, material=jc.Diffuse((0.5, 0.5, 0.5)))], lights,
                     jc.Camera(eye=(0, 0.6, 3.0), target=(0, 0.4, 0), width=24, height=18, fov_deg=70),
                     environments=[env])
    return scene, env


def test_misses_show_the_map_and_hits_are_unchanged(sky_scene):
    scene, env = sky_scene
    shown = jc.render(scene, "lightcuts", workers=1)
    hidden = jc.render(scene, "lightcuts", workers=1, hide_emitters=True)
    hit = shown.gbuffer.hit
    assert 0.2 * hit.size < hit.sum() < 0.8 * hit.size
    np.testing.assert_array_equal(shown.image[hit], hidden.image[hit])
    assert np.all(hidden.image[~hit] == 0)
    wo = shown.gbuffer.wo[~hit]
    np.testing.assert_allclose(shown.image[~hit], env.radiance(-wo), rtol=1e-6)
    assert np.ptp(shown.image[~hit][:, 0]) > 0.1 and np.ptp(shown.image[~hit][:, 1]) > 0.1
    assert _numbers(shown.stats) == _numbers(hidden.stats)
    for k in shown.maps:
        np.testing.assert_array_equal(shown.maps[k], hidden.maps[k])


def test_samples_and_pixel_subsets(sky_scene):
    """With several camera samples a pixel gets the mean over its missed samples (box filter);
    with a pixel subset only the rendered pixels get the map."""
    scene, env = sky_scene
    res = jc.render(scene, "exact", spp=4, workers=1)
    hid = jc.render(scene, "exact", spp=4, workers=1, hide_emitters=True)
    from jaxcuts._render import gbuffer

    _, pts, hit, _ = gbuffer(scene, spp=4)
    want = np.zeros((scene.camera.height * scene.camera.width, 3))
    np.add.at(want, pts.pixel[~hit], env.radiance(-pts.wo[~hit]) / 4)
    np.testing.assert_allclose((res.image - hid.image).reshape(-1, 3), want, rtol=1e-5, atol=1e-7)
    first = hit[::4]  # the first sample of each pixel
    pix = np.concatenate([np.flatnonzero(~first)[:3], np.flatnonzero(first)[:3]])
    sub = jc.render(scene, "exact", pixels=pix, workers=1)
    flat = sub.image.reshape(-1, 3)
    rest = np.setdiff1d(np.arange(want.shape[0]), pix)
    assert np.all(flat[rest] == 0) and np.all(flat[pix].max(axis=1) > 0)


def test_loader_keeps_the_environment(scenes_dir):
    path = os.path.join(scenes_dir, "temple.toml")
    scene = jc.load_scene(path, ["light.vpl.photons=50"], width=32, height=24)
    assert len(scene.environments) == 1
    res = jc.render(scene, "lightcuts", workers=1)
    sky = ~res.gbuffer.hit
    assert sky.sum() > 50 and np.all(res.image[sky].max(axis=1) > 0)
    with pytest.raises(jc.SceneError, match="hide_emitters"):
        jc.render(scene, "lightcuts", hide_emitters="yes")


@pytest.mark.parametrize("method", ["exact", "lightcuts"])
def test_a_subset_of_missed_pixels_renders_the_sky_alone(scenes_dir, method):
    """No shading point at all (every pixel asked for is a miss): the image is the environment
    there, zero elsewhere, and the maps are empty, not an error."""
    scene = jc.load_scene(os.path.join(scenes_dir, "study.toml"), width=32, height=24)
    full = jc.render(scene, "lightcuts", workers=1)
    miss = np.flatnonzero(~full.gbuffer.hit.reshape(-1))[:3]
    assert len(miss) == 3
    res = jc.render(scene, method, pixels=miss, workers=1)
    assert res.stats["points"] == 0
    flat = res.image.reshape(-1, 3)
    np.testing.assert_array_equal(flat[miss], full.image.reshape(-1, 3)[miss])
    assert np.all(flat[miss] > 0) and np.count_nonzero(flat.any(axis=1)) == 3


# ----------------------------------------------------------------------------------------------
# Area emitters seen by the camera
# ----------------------------------------------------------------------------------------------
LE = np.array([4.0, 3.0, 2.0])
EMITTER = dict(center=(0.0, 1.0, 0.0), edge_u=(0.6, 0.0, 0.0), edge_v=(0.0, 0.0, -0.6))  # faces +y
EYE = np.array([0.0, 3.0, 0.0])


def _emitter_scene(*, flip=False, two_sided=False, occluder=False, emitters=True, size=24):
    """A camera straight above a 0.6 x 0.6 rectangle emitter at y = 1 that faces it (away from it
    with `flip`), over a floor at y = 0 that covers only x > 0 (the emitter's left half is seen
    against nothing), lit by an omni light and the emitter's own samples; `occluder`: a small
    quad at y = 2 over the emitter's centre."""
    u, v = EMITTER["edge_u"], EMITTER["edge_v"]
    if flip:
        u, v = v, u
    lights = jc.Lights.concat([rectangle_emitter(EMITTER["center"], u, v, LE, 16, two_sided=two_sided),
                               jc.Lights.omni([[0.5, 2.0, 0.5]], [[3.0, 3.0, 3.0]])])
    fv, ff = quad((1.0, 0, 0), 1.0)
    meshes = [jc.Mesh(fv, ff, material=jc.Diffuse((0.5, 0.5, 0.5)), name="floor")]
    if occluder:
        ov, of = quad((0, 2.0, 0), 0.08)
        meshes.append(jc.Mesh(ov, of, material=jc.Diffuse((0.3, 0.3, 0.3)), name="occluder"))
    surface = [AreaEmitter.rectangle(EMITTER["center"], u, v, LE, two_sided=two_sided)] if emitters else []
    cam = jc.Camera(eye=tuple(EYE), target=(0, 0, 0), up=(0, 0, -1), fov_deg=60.0, width=size, height=size)
    return jc.Scene(meshes, lights, cam, emitters=surface)


def _on_emitter(directions, margin):
    """Rays from the eye that cross the emitter's square more than `margin` inside (and less than
    `margin` outside: the second mask), analytically."""
    t = (1.0 - EYE[1]) / directions[:, 1]
    p = EYE + t[:, None] * directions
    r = np.maximum(np.abs(p[:, 0]), np.abs(p[:, 2]))
    return r < 0.3 - margin, r < 0.3 + margin


@pytest.mark.parametrize("method", ["exact", "lightcuts"])
def test_a_rectangle_emitter_shows_its_radiance(method):
    scene = _emitter_scene()
    shown = jc.render(scene, method, workers=1)
    hidden = jc.render(scene, method, workers=1, hide_emitters=True)
    old = jc.render(_emitter_scene(emitters=False), method, workers=1)
    np.testing.assert_array_equal(hidden.image, old.image)  # hidden: the image before emitters were seen
    inside, near = _on_emitter(-shown.gbuffer.wo.reshape(-1, 3).astype(np.float64), 1e-3)
    assert inside.sum() >= 25
    flat, base = shown.image.reshape(-1, 3), hidden.image.reshape(-1, 3)
    np.testing.assert_allclose(flat[inside] - base[inside], np.broadcast_to(LE, (inside.sum(), 3)), rtol=1e-6)
    np.testing.assert_array_equal(flat[~near], base[~near])
    # seen against nothing (the floor covers x > 0 only): exactly L_e
    void = inside & ~shown.gbuffer.hit.reshape(-1)
    assert void.sum() >= 10
    np.testing.assert_array_equal(flat[void], np.broadcast_to(LE.astype(np.float32), (void.sum(), 3)))
    against_floor = inside & shown.gbuffer.hit.reshape(-1)
    assert against_floor.sum() >= 10 and np.all(base[against_floor] > 0)
    for res in (shown, hidden, old):  # no statistic or map changes
        assert _numbers(res.stats) == _numbers(old.stats)
        assert set(res.maps) == set(old.maps)
        for k in old.maps:
            np.testing.assert_array_equal(res.maps[k], old.maps[k])


def test_emitter_samples_and_pixel_subsets():
    """With several camera samples a pixel gets ``L_e`` times the fraction of its samples that see
    the emitter (box filter); with a pixel subset only the rendered pixels show it."""
    from jaxcuts._render import gbuffer

    scene = _emitter_scene()
    spp = 4
    res = jc.render(scene, "exact", spp=spp, workers=1)
    hid = jc.render(scene, "exact", spp=spp, workers=1, hide_emitters=True)
    _, pts, _, _ = gbuffer(scene, spp=spp)
    inside, near = _on_emitter(-pts.wo.astype(np.float64), 1e-4)
    assert np.array_equal(inside, near)  # no sample on the edge
    n = scene.camera.width * scene.camera.height
    want = np.zeros((n, 3))
    np.add.at(want, pts.pixel[inside], np.broadcast_to(LE / spp, (inside.sum(), 3)))
    assert np.any((want[:, 0] > 0) & (want[:, 0] < LE[0]))  # some pixels are partly covered
    np.testing.assert_allclose((res.image - hid.image).reshape(-1, 3), want, rtol=1e-5, atol=1e-6)
    pix = np.flatnonzero(want[:, 0] == LE[0])[:4]
    sub = jc.render(scene, "exact", spp=spp, pixels=pix, workers=1)
    flat = sub.image.reshape(-1, 3)
    np.testing.assert_allclose(flat[pix], res.image.reshape(-1, 3)[pix], rtol=1e-6)
    assert np.count_nonzero(flat.any(axis=1)) == len(pix)


def test_the_back_side_shows_nothing_unless_two_sided():
    front = jc.render(_emitter_scene(), "exact", workers=1)
    back = jc.render(_emitter_scene(flip=True), "exact", workers=1)
    hidden = jc.render(_emitter_scene(flip=True), "exact", workers=1, hide_emitters=True)
    np.testing.assert_array_equal(back.image, hidden.image)
    both = jc.render(_emitter_scene(flip=True, two_sided=True), "exact", workers=1)
    both_hidden = jc.render(_emitter_scene(flip=True, two_sided=True), "exact", workers=1, hide_emitters=True)
    np.testing.assert_allclose(both.image - both_hidden.image, front.image - jc.render(
        _emitter_scene(), "exact", workers=1, hide_emitters=True).image, rtol=1e-6, atol=1e-6)
    assert (both.image - both_hidden.image).max() == np.float32(LE.max())


def test_an_occluder_hides_the_emitter_and_emitters_occlude_nothing():
    scene = _emitter_scene(occluder=True)
    shown = jc.render(scene, "exact", workers=1)
    hidden = jc.render(scene, "exact", workers=1, hide_emitters=True)
    # the occluder's pixels (its material: the second mesh's) are unchanged, the emitter's others show it
    occ = (shown.gbuffer.material == scene.mesh_material[1]).reshape(-1)
    assert occ.sum() >= 4
    diff = (shown.image - hidden.image).reshape(-1, 3)
    assert np.all(diff[occ] == 0)
    inside, _ = _on_emitter(-shown.gbuffer.wo.reshape(-1, 3).astype(np.float64), 1e-3)
    np.testing.assert_allclose(diff[inside & ~occ], np.broadcast_to(LE, ((inside & ~occ).sum(), 3)), rtol=1e-6)
    # the emitter is not geometry: the floor under it is shaded as without it (the omni light
    # reaches it through the emitter)
    np.testing.assert_array_equal(hidden.image, jc.render(_emitter_scene(occluder=True, emitters=False),
                                                          "exact", workers=1).image)


def test_emitter_at_the_geometry_distance_shows():
    """An emitter that is also the geometry (a Mitsuba area emitter on its shape: the same
    triangles, the same distance) shows its radiance on top of the surface's shading."""
    u, v = EMITTER["edge_u"], EMITTER["edge_v"]
    tri = AreaEmitter.rectangle(EMITTER["center"], u, v, LE).triangles
    panel = jc.Mesh(tri.reshape(-1, 3), np.arange(6).reshape(2, 3), material=jc.Diffuse((0.5, 0.5, 0.5)))
    lights = jc.Lights.omni([[0.2, 2.0, 0.1]], [[3.0, 3.0, 3.0]])
    cam = jc.Camera(eye=tuple(EYE), target=(0, 0, 0), up=(0, 0, -1), fov_deg=60.0, width=24, height=24)
    scene = jc.Scene([panel], lights, cam, emitters=[AreaEmitter.meshes(panel, LE)])
    shown = jc.render(scene, "lightcuts", workers=1)
    hidden = jc.render(scene, "lightcuts", workers=1, hide_emitters=True)
    hit = shown.gbuffer.hit
    assert hit.sum() >= 25
    np.testing.assert_allclose(shown.image[hit] - hidden.image[hit], np.broadcast_to(LE, (hit.sum(), 3)),
                               rtol=1e-5)
    assert np.all(shown.image[~hit] == 0)


def test_tessellated_emitters_face_outwards():
    centre, base, axis = np.array([0.5, 1.0, -0.2]), np.array([0.1, 0.2, 0.3]), np.array([1.0, 2.0, 0.5])
    a = axis / np.linalg.norm(axis)
    for em, away in ((AreaEmitter.sphere(centre, 0.3, LE), lambda p: p - centre),
                     (AreaEmitter.cylinder(base, axis, 0.25, 0.8, LE),  # away from the axis
                      lambda p: (p - base) - ((p - base) @ a)[:, None] * a)):
        tri = em.triangles.astype(np.float64)
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        keep = np.linalg.norm(n, axis=1) > 1e-9
        assert keep.sum() > 100
        assert np.all(np.einsum("ij,ij->i", n[keep], away(tri.mean(axis=1))[keep]) > 0)


TOML_EMITTERS = """
[camera]
eye = [0, 0, 6]
target = [0, 0, 0]
fov_deg = 50
width = 48
height = 24

[materials.grey]
type = "diffuse"
albedo = [0.5, 0.5, 0.5]

[[mesh]]
shape = "plane"
center = [0, 0, -2]
size = [20, 20]
normal = [0, 0, 1]
material = "grey"

[[mesh]]
shape = "box"
name = "lamp"
center = [2.2, 0, 0]
size = [0.6, 0.6, 0.6]
material = "grey"

[[light]]
type = "rectangle"
center = [-2.2, 0, 0]
edge_u = [0.8, 0, 0]
edge_v = [0, 0.8, 0]
radiance = [5, 4, 3]
count = 16

[[light]]
type = "sphere"
center = [-0.7, 0, 0]
radius = 0.4
radiance = [1, 2, 3]
count = 16

[[light]]
type = "cylinder"
base = [0.7, -0.4, 0]
radius = 0.3
height = 0.8
radiance = [3, 1, 2]
count = 16

[[light]]
type = "mesh"
mesh = "lamp"
groups = ".*"
radiance = [2, 3, 1]
count = 16
"""


def test_loader_keeps_every_area_emitter(tmp_path):
    """Rectangle, sphere, cylinder and mesh emitters of a TOML file: the camera sees each one's
    radiance at its centre's pixel, the rest of the image as before."""
    path = tmp_path / "emitters.toml"
    path.write_text(TOML_EMITTERS)
    scene = jc.load_scene(path)
    assert len(scene.emitters) == 4 and [e.two_sided for e in scene.emitters] == [False] * 4
    shown = jc.render(scene, "lightcuts", workers=1)
    hidden = jc.render(scene, "lightcuts", workers=1, hide_emitters=True)
    diff = shown.image - hidden.image
    cam = scene.camera
    for x, le in ((-2.2, (5, 4, 3)), (-0.7, (1, 2, 3)), (0.7, (3, 1, 2)), (2.2, (2, 3, 1))):
        # the pixel column of x on the image's middle row (pinhole projection at depth 6)
        half = np.tan(np.radians(cam.fov_deg) / 2) * 6 * cam.width / cam.height
        col = int((x / half + 1) / 2 * cam.width)
        row = cam.height // 2
        np.testing.assert_allclose(diff[row, col], le, rtol=1e-6, err_msg=str(x))
    assert np.count_nonzero(diff.any(axis=-1)) < 0.5 * diff.shape[0] * diff.shape[1]
    assert _numbers(shown.stats) == _numbers(hidden.stats)
