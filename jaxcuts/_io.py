"""Images and statistics on disk: OpenEXR (linear float32), PNG previews, JSON.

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


def save_result(result, path, *, png: bool = True, maps: bool = True) -> dict:
    """Write a `RenderResult`: EXR (with per-pixel maps as extra channels and the stats in the
    header), a PNG preview beside it and, when present, a false-colour cut-size PNG.
    Returns the paths written."""
    path = Path(path)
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
    written = {"exr": write_exr(path, result.image, channels=extra, metadata=meta)}
    if png:
        written["png"] = write_png(path.with_suffix(".png"), result.image)
        if "cut_size" in result.maps and result.method != "exact":
            written["cut_size_png"] = write_false_colour(path.with_name(path.stem + "_cutsize.png"),
                                                         result.maps["cut_size"], mask=result.gbuffer.hit,
                                                         label="cut size (nodes)")
    return written
