"""EXR, PNG and JSON output."""

import json

import numpy as np
import pytest
from PIL import Image

import jaxcuts as jc
from jaxcuts._io import read_exr, save_result, tonemap, write_exr, write_json
from helpers import plane_scene


def test_exr_round_trip_is_bit_exact(tmp_path):
    rng = np.random.default_rng(0)
    img = (rng.random((7, 11, 3)) * 100).astype(np.float32)
    img[0, 0] = [0.0, 1e-30, 6e4]
    layer = rng.random((7, 11)).astype(np.float32)
    path = write_exr(tmp_path / "a.exr", img, channels={"cut_size": layer},
                     metadata={"method": "lightcuts", "time_total_s": 1.25, "points": 77})
    rgb, chans, header = read_exr(path, with_channels=True)
    np.testing.assert_array_equal(rgb, img)
    np.testing.assert_array_equal(chans["cut_size"], layer)
    assert header["jaxcuts:method"] == "lightcuts"
    assert header["jaxcuts:time_total_s"] == pytest.approx(1.25)
    assert header["jaxcuts:points"] == 77


def test_read_exr_errors(tmp_path):
    with pytest.raises(jc.SceneError, match="missing.exr: file not found"):
        read_exr(tmp_path / "missing.exr")
    bad = tmp_path / "bad.exr"
    bad.write_bytes(b"not an exr file at all")
    with pytest.raises(jc.SceneError, match="bad.exr: not a readable OpenEXR file"):
        read_exr(bad)


def test_tonemap_is_srgb_and_monotonic():
    ramp = np.linspace(0, 1, 64, dtype=np.float32)[None, :, None].repeat(3, axis=2)
    out = tonemap(ramp, exposure=1.0)
    assert out.dtype == np.uint8
    assert out[0, 0, 0] == 0 and out[0, -1, 0] == 255
    assert np.all(np.diff(out[0, :, 0].astype(int)) >= 0)
    # sRGB of 0.5 linear is 0.7354
    assert tonemap(np.full((1, 1, 3), 0.5, np.float32), exposure=1.0)[0, 0, 0] == round(0.7354 * 255)


def test_save_result_writes_exr_png_and_json(tmp_path):
    scene = plane_scene(jc.Lights.omni([[0, 2, 0]], [[3, 3, 3]]), size=12)
    res = jc.render(scene, method="exact")
    written = save_result(res, tmp_path / "out.exr")
    rgb = read_exr(written["exr"])
    np.testing.assert_array_equal(rgb, res.image)
    png = np.asarray(Image.open(written["png"]))
    assert png.shape == (12, 12, 3) and png.max() > 0
    write_json(tmp_path / "s.json", res.stats)
    stats = json.loads((tmp_path / "s.json").read_text())
    assert stats["method"] == "exact" and stats["points"] == res.stats["points"]
