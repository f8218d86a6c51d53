"""Radiance ``.hdr`` (RGBE) images: read and write, in numpy.

The format (Greg Ward, "Real Pixels", Graphics Gems II, 1991; the Radiance file-format notes):
a text header (``#?RADIANCE`` or ``#?RGBE``, ``FORMAT=32-bit_rle_rgbe``, optional ``EXPOSURE=``),
a blank line, a resolution line (``-Y H +X W`` for the usual top-to-bottom, left-to-right order),
then ``H`` scanlines of ``W`` pixels of four bytes ``(r, g, b, e)`` meaning

.. math::  (R, G, B) = \\frac{(r, g, b) + 1/2}{256} \\, 2^{e - 128}, \\qquad e = 0 \\Rightarrow 0.

A scanline is either *flat* (``4 W`` bytes) or *new-style run-length encoded*: the bytes
``2, 2, W >> 8, W & 255`` and then each of the four channels in turn as runs (a count byte
``> 128`` repeats the next byte ``count - 128`` times; otherwise ``count`` literal bytes follow).

Choices where the format leaves room (written down as docs/design.md asks):

- decoding adds the half-step (``+ 0.5``) as Radiance's ``colr_color`` does, so that a
  round trip is unbiased; the error of a component is at most ``2^-8`` times the largest
  component of its pixel (half a step of the shared exponent's 8-bit mantissa);
- ``EXPOSURE=`` values multiply: stored = radiance * exposure, so the reader divides by their
  product (Radiance's convention), giving back radiance;
- all eight orientations of the resolution line are accepted and returned as ``(H, W, 3)``
  top-to-bottom, left-to-right; the old-style run-length scheme (``1, 1, 1, n`` repeat pixels,
  from before 1991) is not decoded; files that use it are rare and are read as flat.

Errors are `jaxcuts.SceneError` with a one-line message that names the file.
"""

from __future__ import annotations

import os
import re

import numpy as np

from ._scene import SceneError

_RES = re.compile(rb"^([-+])([XY]) +(\d+) +([-+])([XY]) +(\d+)$")


def _err(path, msg) -> SceneError:
    return SceneError(f"{os.fspath(path)}: {msg}")


def rgbe_to_float(rgbe: np.ndarray) -> np.ndarray:
    """Decode ``(..., 4)`` uint8 RGBE pixels to ``(..., 3)`` float32 (see module docstring)."""
    e = rgbe[..., 3].astype(np.int32)
    scale = np.where(e > 0, np.ldexp(np.float32(1.0), e - (128 + 8)), 0.0).astype(np.float32)
    return (rgbe[..., :3].astype(np.float32) + 0.5) * scale[..., None]


def float_to_rgbe(image: np.ndarray) -> np.ndarray:
    """Encode ``(..., 3)`` non-negative floats as ``(..., 4)`` uint8 RGBE (Radiance ``setcolr``).

    With ``v = max(R, G, B) = m 2^x`` (``0.5 <= m < 1``): ``e = x + 128`` and each byte is
    ``floor(c * 256 / 2^x)``; values below ``1e-32`` become zero, values too large to represent
    (``> 2^127``) are clipped.
    """
    rgb = np.asarray(image, dtype=np.float64)
    v = rgb.max(axis=-1)
    m, x = np.frexp(v)
    x = np.minimum(x, 127)
    ok = v > 1e-32
    scale = np.where(ok, np.ldexp(256.0, -x), 0.0)
    c = np.clip(np.floor(rgb * scale[..., None]), 0, 255)
    out = np.zeros(rgb.shape[:-1] + (4,), np.uint8)
    out[..., :3] = c.astype(np.uint8)
    out[..., 3] = np.where(ok, x + 128, 0).astype(np.uint8)
    return out


def _decode_rle_line(buf: memoryview, pos: int, width: int, line: np.ndarray) -> int:
    """Decode one new-style RLE scanline (after its 4-byte marker) into ``line[4, W]``."""
    end = len(buf)
    for c in range(4):
        row = line[c]
        x = 0
        while x < width:
            if pos >= end:
                raise ValueError("truncated run-length data")
            count = buf[pos]
            pos += 1
            if count > 128:
                count -= 128
                if pos >= end:
                    raise ValueError("truncated run-length data")
                if x + count > width:
                    raise ValueError("bad run-length data (run overflows the scanline)")
                row[x:x + count] = buf[pos]
                pos += 1
            else:
                if count == 0 or x + count > width:
                    raise ValueError("bad run-length data (literal overflows the scanline)")
                if pos + count > end:
                    raise ValueError("truncated run-length data")
                row[x:x + count] = np.frombuffer(buf[pos:pos + count], np.uint8)
                pos += count
            x += count
    return pos


def read_hdr(path) -> np.ndarray:
    """Read a Radiance RGBE ``.hdr`` file as linear RGB.

    **Arguments:**

    - `path`: the file.

    **Returns:** `(H, W, 3)` float32 radiance, row 0 at the top (see the module docstring for
    the decoding formula, orientations and ``EXPOSURE``).

    Raises `SceneError` naming the file when it is missing, not RGBE, or truncated.
    """
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as e:
        raise _err(path, f"cannot read HDR image ({e.strerror or e})") from None
    if not (data.startswith(b"#?RADIANCE") or data.startswith(b"#?RGBE")):
        raise _err(path, "not a Radiance HDR file (missing '#?RADIANCE' header)")
    # Header lines up to the blank line, then the resolution line.
    pos = 0
    exposure = 1.0
    fmt = None
    while True:
        nl = data.find(b"\n", pos)
        if nl < 0:
            raise _err(path, "truncated header (no blank line before the resolution)")
        line = data[pos:nl].strip()
        pos = nl + 1
        if not line:
            break
        if line.startswith(b"FORMAT="):
            fmt = line[7:].strip()
        elif line.startswith(b"EXPOSURE="):
            try:
                exposure *= float(line[9:])
            except ValueError:
                raise _err(path, f"bad EXPOSURE line {line.decode(errors='replace')!r}") from None
    if fmt is not None and fmt != b"32-bit_rle_rgbe":
        raise _err(path, f"unsupported FORMAT={fmt.decode(errors='replace')} (only 32-bit_rle_rgbe)")
    nl = data.find(b"\n", pos)
    if nl < 0:
        raise _err(path, "truncated header (no resolution line)")
    res_line = data[pos:nl].strip()
    res = _RES.match(res_line)
    pos = nl + 1
    if res is None or res.group(2) == res.group(5):
        raise _err(path, f"bad resolution line {res_line[:40].decode(errors='replace')!r}")
    s1, a1, n1, s2, a2, n2 = res.groups()
    n1, n2 = int(n1), int(n2)
    if n1 <= 0 or n2 <= 0:
        raise _err(path, "empty image")
    buf = memoryview(data)
    out = np.empty((n1, n2, 4), np.uint8)
    line = np.empty((4, n2), np.uint8)
    try:
        for y in range(n1):
            if (8 <= n2 < 0x8000 and pos + 4 <= len(data) and data[pos] == 2 and data[pos + 1] == 2
                    and data[pos + 2] < 128):
                if (data[pos + 2] << 8 | data[pos + 3]) != n2:
                    raise ValueError(f"scanline {y} says its width is "
                                     f"{data[pos + 2] << 8 | data[pos + 3]}, not {n2}")
                pos = _decode_rle_line(buf, pos + 4, n2, line)
                out[y] = line.T
            else:
                if pos + 4 * n2 > len(data):
                    raise ValueError("truncated pixel data")
                out[y] = np.frombuffer(buf[pos:pos + 4 * n2], np.uint8).reshape(n2, 4)
                pos += 4 * n2
    except ValueError as e:
        raise _err(path, f"{e} (scanline {y} of {n1})") from None
    image = rgbe_to_float(out)
    # Orientation: the first axis is the slow one. Return rows top-down, columns left-right.
    if a1 == b"X":
        image = image.transpose(1, 0, 2)
        flip_rows, flip_cols = s2 == b"+", s1 == b"-"
    else:
        flip_rows, flip_cols = s1 == b"+", s2 == b"-"
    if flip_rows:
        image = image[::-1]
    if flip_cols:
        image = image[:, ::-1]
    if exposure != 1.0 and exposure > 0:
        image = image / np.float32(exposure)
    return np.ascontiguousarray(image, dtype=np.float32)


def _encode_rle_channel(values: np.ndarray) -> bytes:
    """Run-length encode one channel of one scanline (runs of >= 4 equal bytes become runs)."""
    n = len(values)
    change = np.flatnonzero(np.diff(values.astype(np.int16)) != 0) + 1
    starts = np.concatenate([[0], change])
    lengths = np.diff(np.concatenate([starts, [n]]))
    out = bytearray()
    literal_start = None

    def flush_literal(a, b):
        while a < b:
            k = min(128, b - a)
            out.append(k)
            out.extend(values[a:a + k].tobytes())
            a += k

    for s, length in zip(starts.tolist(), lengths.tolist()):
        if length >= 4:
            if literal_start is not None:
                flush_literal(literal_start, s)
                literal_start = None
            v = int(values[s])
            while length > 0:
                k = min(127, length)
                if k < 4 and length < 4:  # a short tail goes out as a literal
                    flush_literal(s, s + k)
                else:
                    out.append(128 + k)
                    out.append(v)
                s += k
                length -= k
        elif literal_start is None:
            literal_start = s
    if literal_start is not None:
        flush_literal(literal_start, n)
    return bytes(out)


def write_hdr(path, image, *, rle: bool = True) -> None:
    """Write linear RGB as a Radiance ``.hdr`` file (``-Y H +X W``, row 0 at the top).

    **Arguments:**

    - `path`: the file to write.
    - `image`: `(H, W, 3)` (or `(H, W)`, grey) non-negative finite floats.
    - `rle`: new-style run-length encoding (smaller; needs ``8 <= W < 32768``, otherwise the
      scanlines are written flat, as the format requires).
    """
    img = np.asarray(image, dtype=np.float64)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] != 3 or img.shape[0] == 0 or img.shape[1] == 0:
        raise _err(path, f"expected an (H, W, 3) image, got shape {img.shape}")
    if not np.all(np.isfinite(img)) or np.any(img < 0):
        raise _err(path, "image values must be finite and non-negative for RGBE")
    h, w, _ = img.shape
    rgbe = float_to_rgbe(img)
    parts = [b"#?RADIANCE\n# written by jaxcuts\nFORMAT=32-bit_rle_rgbe\n\n",
             f"-Y {h} +X {w}\n".encode()]
    if rle and 8 <= w < 0x8000:
        marker = bytes([2, 2, w >> 8, w & 255])
        for y in range(h):
            parts.append(marker)
            for c in range(4):
                parts.append(_encode_rle_channel(rgbe[y, :, c]))
    else:
        parts.append(rgbe.tobytes())
    try:
        with open(path, "wb") as f:
            f.write(b"".join(parts))
    except OSError as e:
        raise _err(path, f"cannot write HDR image ({e.strerror or e})") from None
