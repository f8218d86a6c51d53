"""Images and statistics on disk: OpenEXR (linear float32), PFM, PNG previews, JSON.

The output format of a render follows the file's extension (`OUTPUT_FORMATS`): ``.exr`` (linear,
with the per-pixel maps and the statistics), ``.hdr`` (Radiance RGBE, linear; `jaxcuts._hdr`),
``.pfm`` (portable float map, linear float32) and ``.png`` (the tone-mapped 8-bit preview).

EXR files carry the linear RGB image as channels R, G, B and may carry extra single-channel
layers (e.g. ``error_bound.Y``, ``cut_size``); render metadata (method, render time, sample
count, error figures) goes into the header as string/float attributes prefixed ``jaxcuts:``,
like Mitsuba writes its render statistics.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from ._scene import SceneError


def _header_value(v):
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, (int, np.integer)):
        return float(v) if abs(int(v)) >= 2**31 else int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(float(v)) else str(v)
    return str(v)


def write_exr(path, image, *, channels: dict | None = None, metadata: dict | None = None) -> Path:
    """Write a linear float32 RGB image `(H, W, 3)` to an OpenEXR file (ZIP compression).

    **Arguments:**

    - `channels`: extra `(H, W)` float layers, written under their names.
    - `metadata`: header attributes (numbers or strings), stored as ``jaxcuts:<key>``.
    """
    import OpenEXR

    img = np.asarray(image, np.float32)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"write_exr: expected an (H, W, 3) image, got {img.shape}")
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for k, v in (metadata or {}).items():
        header[f"jaxcuts:{k}"] = _header_value(v)
    chans = {"RGB": np.ascontiguousarray(img)}
    for name, layer in (channels or {}).items():
        layer = np.asarray(layer, np.float32)
        if layer.shape != img.shape[:2]:
            raise ValueError(f"write_exr: channel {name!r} has shape {layer.shape}, expected {img.shape[:2]}")
        chans[name] = np.ascontiguousarray(layer)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.exr")
    with OpenEXR.File(header, chans) as f:
        f.write(str(tmp))
    os.replace(tmp, path)
    return path


def read_exr(path, *, with_channels: bool = False):
    """Read an EXR file's RGB image as `(H, W, 3)` float32 (a single Y channel is broadcast to grey).

    With `with_channels=True` returns ``(rgb, channels, header)`` where `channels` holds every
    other layer. A missing or unreadable file raises `SceneError` naming the path.
    """
    import OpenEXR

    p = Path(path)
    if not p.is_file():
        raise SceneError(f"{p}: file not found")
    try:
        with OpenEXR.File(str(p)) as f:
            header = dict(f.header())
            chans = {k: np.asarray(c.pixels) for k, c in f.channels().items()}
    except Exception as e:  # OpenEXR raises plain exceptions with long messages
        raise SceneError(f"{p}: not a readable OpenEXR file ({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None
    rgb = None
    for key in ("RGB", "RGBA"):
        if key in chans:
            rgb = chans.pop(key)[..., :3]
            break
    if rgb is None and all(c in chans for c in "RGB"):
        rgb = np.stack([chans.pop(c) for c in "RGB"], axis=-1)
    if rgb is None:
        for key in ("Y", "L"):
            if key in chans:
                rgb = np.repeat(chans.pop(key)[..., None], 3, axis=-1)
                break
    if rgb is None:
        raise SceneError(f"{p}: no RGB or Y channels (found {', '.join(chans) or 'none'})")
    rgb = np.asarray(rgb, np.float32)
    if with_channels:
        return rgb, chans, header
    return rgb


def write_pfm(path, image) -> Path:
    """Write a linear float32 RGB image `(H, W, 3)` as a portable float map (``PF``, little-endian).

    PFM stores rows bottom to top; the file is written in that order, so `read_pfm` (and any PFM
    viewer) gives back row 0 at the top.
    """
    img = np.asarray(image, np.float32)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"write_pfm: expected an (H, W, 3) image, got {img.shape}")
    h, w, _ = img.shape
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(f"PF\n{w} {h}\n-1.0\n".encode("ascii"))  # negative scale: little-endian
        f.write(np.ascontiguousarray(img[::-1]).astype("<f4").tobytes())
    os.replace(tmp, path)
    return path


def read_pfm(path) -> np.ndarray:
    """Read a portable float map (colour ``PF`` or grey ``Pf``, either byte order) as `(H, W, 3)`
    float32, row 0 at the top (grey is broadcast). Errors are `SceneError` naming the file."""
    p = Path(path)
    if not p.is_file():
        raise SceneError(f"{p}: file not found")
    data = p.read_bytes()
    fields, pos = [], 0
    while len(fields) < 4:  # magic, width, height, scale: whitespace-separated ASCII
        while pos < len(data) and data[pos:pos + 1].isspace():
            pos += 1
        end = pos
        while end < len(data) and not data[end:end + 1].isspace():
            end += 1
        if end == pos:
            raise SceneError(f"{p}: not a PFM file (truncated header)")
        fields.append(data[pos:end].decode("ascii", "replace"))
        pos = end
    pos += 1  # the single whitespace byte after the scale
    magic, w, h, scale = fields
    if magic not in ("PF", "Pf"):
        raise SceneError(f"{p}: not a PFM file (magic {magic!r})")
    try:
        w, h, scale = int(w), int(h), float(scale)
    except ValueError:
        raise SceneError(f"{p}: not a PFM file (bad size or scale)") from None
    ch = 3 if magic == "PF" else 1
    dtype = "<f4" if scale < 0 else ">f4"
    n = w * h * ch
    if len(data) - pos < 4 * n:
        raise SceneError(f"{p}: truncated PFM data ({len(data) - pos} of {4 * n} bytes)")
    img = np.frombuffer(data, dtype, count=n, offset=pos).astype(np.float32).reshape(h, w, ch)[::-1]
    return np.ascontiguousarray(np.repeat(img, 3, axis=2) if ch == 1 else img)


def tonemap(image, *, exposure: float | None = None) -> np.ndarray:
    """Linear RGB -> 8-bit sRGB. Exposure defaults to mapping the 99th luminance percentile of lit
    pixels to 0.9 (a robust auto-exposure), then a Reinhard-free clip and the sRGB curve."""
    img = np.asarray(image, np.float64)
    if exposure is None:
        y = img @ np.array([0.2126, 0.7152, 0.0722])
        lit = y[np.isfinite(y) & (y > 0)]
        exposure = 0.9 / np.percentile(lit, 99) if lit.size else 1.0
    x = np.clip(np.nan_to_num(img * exposure), 0, 1)
    srgb = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return (srgb * 255 + 0.5).astype(np.uint8)


def write_png(path, image, *, exposure: float | None = None) -> Path:
    """Tone-mapped sRGB PNG preview of a linear image."""
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(tonemap(image, exposure=exposure)).save(path)
    return path


def write_false_colour(path, values, *, mask=None, label: str = "", vmax: float | None = None) -> Path:
    """A false-colour PNG of a per-pixel scalar map (e.g. cut size) with a colour bar."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    v = np.asarray(values, np.float64)
    if mask is not None:
        v = np.where(mask, v, np.nan)
    h, w = v.shape
    fig, ax = plt.subplots(figsize=(max(3.0, w / 100 + 1.2), max(2.0, h / 100)), dpi=100)
    im = ax.imshow(v, cmap="inferno", vmin=0, vmax=vmax if vmax is not None else np.nanmax(v) if np.isfinite(v).any() else 1)
    ax.set_axis_off()
    fig.colorbar(im, ax=ax, label=label, fraction=0.046, pad=0.04)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def write_json(path, data) -> Path:
    """Write `data` as indented JSON atomically (numpy scalars and arrays are converted)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=_json_default, sort_keys=True) + "\n")
    os.replace(tmp, path)
    return path


#: Output formats of `save_result` (and ``jaxcuts render -o``), by extension.
OUTPUT_FORMATS = {
    ".exr": "OpenEXR, linear float32, with the per-pixel maps as extra channels and the stats in the header",
    ".hdr": "Radiance RGBE, linear",
    ".pfm": "portable float map, linear float32",
    ".png": "8-bit sRGB, tone-mapped (the preview)",
}


def output_format(path) -> str:
    """The format of an output file by its extension (case-insensitive), e.g. ``".exr"``.

    **Raises:** `SceneError` (one line) for an extension outside `OUTPUT_FORMATS`, so that a caller
    can refuse it before rendering.
    """
    ext = Path(path).suffix.lower()
    if ext not in OUTPUT_FORMATS:
        names = ", ".join(OUTPUT_FORMATS)
        what = f"extension {ext!r}" if ext else "no extension"
        raise SceneError(f"{path}: unsupported output format ({what}; use one of {names})")
    return ext


def save_result(result, path, *, png: bool = True, maps: bool = True) -> dict:
    """Write a `RenderResult` in the format of `path`'s extension (`OUTPUT_FORMATS`).

    ``.exr`` carries the per-pixel maps as extra channels and the stats in the header; ``.hdr``
    and ``.pfm`` the linear image only; ``.png`` the tone-mapped preview. With `png`, a PNG
    preview is written beside an HDR file, and a false-colour cut-size PNG (``NAME_cutsize.png``)
    beside any of them when the result has a cut-size map.

    **Returns:** the paths written, by role (``"image"``, ``"png"``, ``"cut_size_png"``; the
    EXR is also under ``"exr"``).
    """
    path = Path(path)
    fmt = output_format(path)
    written = {}
    if fmt == ".exr":
        extra = {}
        if maps:
            for k, v in result.maps.items():
                v = np.asarray(v)
                if v.ndim == 2:
                    extra[k] = v
                elif v.ndim == 3 and v.shape[2] == 3:
                    for c, name in enumerate("RGB"):
                        extra[f"{k}.{name}"] = v[..., c]
        meta = {k: v for k, v in result.stats.items() if isinstance(v, (int, float, str, bool, np.generic))}
        written["image"] = written["exr"] = write_exr(path, result.image, channels=extra, metadata=meta)
    elif fmt == ".hdr":
        from ._hdr import write_hdr

        path.parent.mkdir(parents=True, exist_ok=True)
        write_hdr(path, result.image)
        written["image"] = path
    elif fmt == ".pfm":
        written["image"] = write_pfm(path, result.image)
    else:
        written["image"] = write_png(path, result.image)
    if png:
        if fmt != ".png":
            written["png"] = write_png(path.with_suffix(".png"), result.image)
        if "cut_size" in result.maps and result.method != "exact":
            written["cut_size_png"] = write_false_colour(path.with_name(path.stem + "_cutsize.png"),
                                                         result.maps["cut_size"], mask=result.gbuffer.hit,
                                                         label="cut size (nodes)")
    return written
