"""The environment on the camera's misses (`jaxcuts._background`): the map's radiance in the ray's
direction where nothing is hit, black with ``hide_environment``, and nothing else changes."""

import os

import numpy as np
import pytest

import jaxcuts as jc
from helpers import quad
from jaxcuts._background import EnvironmentMap
from jaxcuts._sources import environment_lights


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
    hidden = jc.render(scene, "lightcuts", workers=1, hide_environment=True)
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
    hid = jc.render(scene, "exact", spp=4, workers=1, hide_environment=True)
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
    with pytest.raises(jc.SceneError, match="hide_environment"):
        jc.render(scene, "lightcuts", hide_environment="yes")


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
