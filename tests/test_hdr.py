"""Radiance .hdr (RGBE): round trips (flat and run-length encoded), orientations, errors."""

import numpy as np
import pytest

import jaxcuts as jc
from jaxcuts._hdr import float_to_rgbe, read_hdr, rgbe_to_float, write_hdr


def _image(h=13, w=37, seed=0):
    rng = np.random.default_rng(seed)
    img = np.exp(rng.normal(0, 3, (h, w, 3))).astype(np.float32)  # 1e-5 .. 1e5: many exponents
    img[2, 3:20] = [1.5, 0.25, 7.0]  # a long run of one pixel (RLE runs)
    img[4] = 0.0  # a black scanline (e = 0)
    img[5, 0] = [1e5, 1e-3, 0.0]  # a pixel whose small components underflow to 0 in RGBE
    return img


def _check_close(back, img):
    # Half a step of the shared 8-bit mantissa: |error| <= 2^-8 * max(R, G, B) per pixel.
    bound = img.max(axis=-1, keepdims=True) * 2.0 ** -8
    assert back.shape == img.shape and back.dtype == np.float32
    assert np.all(np.abs(back - img) <= bound * (1 + 1e-6) + 1e-30)


@pytest.mark.parametrize("rle", [True, False])
def test_round_trip(tmp_path, rle):
    img = _image()
    path = tmp_path / "a.hdr"
    write_hdr(path, img, rle=rle)
    data = path.read_bytes()
    header_end = data.index(b"-Y 13 +X 37\n") + len(b"-Y 13 +X 37\n")
    # RLE scanlines start with 2 2 0 37; flat files hold exactly 4 bytes per pixel.
    if rle:
        assert data[header_end:header_end + 4] == bytes([2, 2, 0, 37])
        assert len(data) - header_end < 4 * 13 * 37
    else:
        assert len(data) - header_end == 4 * 13 * 37
    back = read_hdr(path)
    _check_close(back, img)
    np.testing.assert_array_equal(back[4], 0.0)
    # Reading is exact on a second trip: decode(encode(decode(x))) == decode(x).
    write_hdr(tmp_path / "b.hdr", back, rle=rle)
    np.testing.assert_array_equal(read_hdr(tmp_path / "b.hdr"), back)


def test_rle_and_flat_files_decode_identically(tmp_path):
    img = _image(h=9, w=300, seed=1)
    img[:, 100:260] = img[0, 100]  # runs longer than 127 and 128
    write_hdr(tmp_path / "r.hdr", img, rle=True)
    write_hdr(tmp_path / "f.hdr", img, rle=False)
    np.testing.assert_array_equal(read_hdr(tmp_path / "r.hdr"), read_hdr(tmp_path / "f.hdr"))


def test_narrow_images_are_written_flat(tmp_path):
    img = _image(h=6, w=5)
    write_hdr(tmp_path / "n.hdr", img, rle=True)  # RLE needs 8 <= W < 32768
    _check_close(read_hdr(tmp_path / "n.hdr"), img)


def test_rgbe_formula():
    # 1.0 = 0.5 * 2^1 -> bytes (128, 0, 0, 129); decoded as (128.5 / 256) * 2^1.
    rgbe = float_to_rgbe(np.array([[1.0, 0.0, 0.25]]))
    np.testing.assert_array_equal(rgbe, [[128, 0, 32, 129]])
    np.testing.assert_allclose(rgbe_to_float(rgbe), [[128.5 / 128, 0.5 / 128, 32.5 / 128]], rtol=1e-7)


def _raw(tmp_path, resolution: bytes, pixels: np.ndarray, extra=b""):
    path = tmp_path / "o.hdr"
    path.write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n" + extra + b"\n" + resolution + b"\n"
                     + float_to_rgbe(pixels).tobytes())
    return path


def test_orientations_and_exposure(tmp_path):
    img = np.arange(1, 1 + 2 * 3 * 3, dtype=np.float32).reshape(2, 3, 3)  # exactly representable
    img = np.ldexp(np.float32(1), np.round(np.log2(img)).astype(np.int32)).astype(np.float32)
    ref = read_hdr(_raw(tmp_path, b"-Y 2 +X 3", img))
    # +Y: bottom row first.
    np.testing.assert_array_equal(read_hdr(_raw(tmp_path, b"+Y 2 +X 3", img[::-1])), ref)
    # -X: right to left.
    np.testing.assert_array_equal(read_hdr(_raw(tmp_path, b"-Y 2 -X 3", img[:, ::-1])), ref)
    # +X 3 -Y 2: column-major.
    np.testing.assert_array_equal(read_hdr(_raw(tmp_path, b"+X 3 -Y 2", img.transpose(1, 0, 2).copy())), ref)
    # EXPOSURE multiplies stored values; the reader divides them out.
    np.testing.assert_allclose(read_hdr(_raw(tmp_path, b"-Y 2 +X 3", img, b"EXPOSURE=2.0\n")), ref / 2,
                               rtol=1e-7)


def test_errors_name_the_file(tmp_path):
    with pytest.raises(jc.SceneError, match="nope.hdr: cannot read"):
        read_hdr(tmp_path / "nope.hdr")
    bad = tmp_path / "bad.hdr"
    bad.write_bytes(b"P6\n1 1\n255\n\x00\x00\x00")
    with pytest.raises(jc.SceneError, match="bad.hdr: not a Radiance HDR file"):
        read_hdr(bad)
    write_hdr(tmp_path / "t.hdr", _image())
    data = (tmp_path / "t.hdr").read_bytes()
    (tmp_path / "t.hdr").write_bytes(data[:-50])
    with pytest.raises(jc.SceneError, match="t.hdr: truncated"):
        read_hdr(tmp_path / "t.hdr")
    (tmp_path / "r.hdr").write_bytes(b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y 2 -Y 3\n")
    with pytest.raises(jc.SceneError, match="r.hdr: bad resolution line '-Y 2 -Y 3'"):
        read_hdr(tmp_path / "r.hdr")
    with pytest.raises(jc.SceneError, match="non-negative"):
        write_hdr(tmp_path / "neg.hdr", -np.ones((2, 2, 3)))


def test_environment_reader_uses_hdr(tmp_path):
    from jaxcuts._sources import read_environment

    img = _image(h=8, w=16)
    write_hdr(tmp_path / "env.hdr", img)
    np.testing.assert_array_equal(read_environment(tmp_path / "env.hdr"), read_hdr(tmp_path / "env.hdr"))
