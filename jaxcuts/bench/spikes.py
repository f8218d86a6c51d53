"""`jaxcuts bench spikes`: the VPL spikes of the shipped scenes, without and with the VPL bound.

A *spike* is a hit pixel whose luminance exceeds `factor` (3) times the median luminance of its
`size` x `size` (5 x 5) neighbourhood (`spike_count`); the classic artefact of unbounded virtual
point lights is a scatter of such pixels where a VPL sits close to the surface it lights
(docs/design.md §1, *the VPL bound*). Per scene the image is rendered twice with the same method,
``light.vpl.min_distance=0`` (no bound) and the scene file's own value (or ``--min-distance``), and
both counts are printed with the energy the bound removed (``vpl_bound_removed_image``,
``vpl_bound_removed``: `jaxcuts._vpl_bound`). ``--crops DIR`` also writes each pair of images as
PNG (tone-mapped alike, side by side) for a look.
"""

from __future__ import annotations

import time

import numpy as np

from ._common import markdown_table, parser, scene_path, write_results

COLUMNS = [("scene", "scene", ""), ("size", "size", ""), ("method", "method", ""),
           ("min_distance", "min_distance", "g"), ("hit_pixels", "hit pixels", "d"),
           ("spikes_off", "spikes, no bound", "d"), ("spikes_on", "spikes, bound", "d"),
           ("removed_image", "light removed (image)", ".3%"),
           ("removed_vpl", "VPL light removed", ".3%"), ("cut_off", "cut, no bound", ".1f"),
           ("cut_on", "cut, bound", ".1f")]


def spike_count(image, hit, *, factor: float = 3.0, size: int = 5) -> int:
    """Hit pixels whose luminance exceeds `factor` times the median luminance of their
    `size` x `size` neighbourhood (edges: the nearest pixels repeated; misses count as 0, so a
    background added on misses does not change the count: only `hit` pixels' own values matter
    when `image` is the render without it)."""
    from scipy.ndimage import median_filter

    from .._radiometry import luminance

    y = np.where(np.asarray(hit, bool), luminance(np.asarray(image, np.float64)), 0.0)
    med = median_filter(y, size=size, mode="nearest")
    return int(np.count_nonzero(np.asarray(hit, bool) & (y > factor * med)))


def _scene_min_distance(path) -> float:
    import tomllib

    with open(path, "rb") as f:
        data = tomllib.load(f)
    return max((float(e.get("min_distance", 0.0)) for e in data.get("light", []) if e.get("type") == "vpl"),
               default=0.0)


def _png_pair(path, a, b, hit, crop=None, zoom: int = 3):
    """Two renders side by side, one exposure (the 99th percentile of the first's hit pixels);
    with `crop` ``(x0, y0, x1, y1)`` only that box of each, enlarged `zoom` times (nearest)."""
    from .._io import write_png
    from .._radiometry import luminance

    y = luminance(np.asarray(a, np.float64))[np.asarray(hit, bool)]
    scale = 1.0 / max(float(np.percentile(y, 99)) if y.size else 1.0, 1e-12)
    if crop is not None:
        x0, y0, x1, y1 = crop
        a, b = (np.repeat(np.repeat(im[y0:y1, x0:x1], zoom, 0), zoom, 1) for im in (a, b))
    gap = np.ones((a.shape[0], 4, 3), np.float32) / scale
    write_png(path, np.concatenate([a, gap, b], axis=1) * scale, exposure=0.9)


def measure(name: str, *, method: str, width: int, height: int, min_distance: float | None,
            crops: str | None = None, boxes=()) -> dict:
    import jaxcuts as jc

    path = scene_path(name)
    md = _scene_min_distance(path) if min_distance is None else float(min_distance)
    row = dict(scene=name, size=f"{width}x{height}", method=method, min_distance=md)
    images = []
    for label, value in (("off", 0.0), ("on", md)):
        scene = jc.load_scene(path, [f"light.vpl.min_distance={value}"], width=width, height=height)
        t0 = time.perf_counter()
        res = jc.render(scene, method, count_vpl_bound=True)
        row[f"time_{label}_s"] = time.perf_counter() - t0
        row[f"spikes_{label}"] = spike_count(res.image, res.gbuffer.hit)
        row[f"cut_{label}"] = res.stats.get("cut_size_mean")
        row["hit_pixels"] = int(np.count_nonzero(res.gbuffer.hit))
        if label == "on":
            row["removed_image"] = res.stats.get("vpl_bound_removed_image", 0.0)
            row["removed_vpl"] = res.stats.get("vpl_bound_removed", 0.0)
        images.append((res.image, res.gbuffer.hit))
    if crops:
        from pathlib import Path

        Path(crops).mkdir(parents=True, exist_ok=True)
        _png_pair(Path(crops) / f"spikes_{name}_{method}.png", images[0][0], images[1][0], images[0][1])
        for i, box in enumerate(boxes):
            _png_pair(Path(crops) / f"spikes_{name}_{method}_crop{i}.png", images[0][0], images[1][0],
                      images[0][1], crop=box)
    return row


def main(argv=None) -> int:
    p = parser("spikes", __doc__.splitlines()[0])
    p.set_defaults(scenes=["cornell", "temple"])
    p.add_argument("--method", default="lightcuts")
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--min-distance", type=float, default=None,
                   help="the bound to compare with (default: each scene file's light.vpl.min_distance)")
    p.add_argument("--crops", help="write the two images of each scene side by side as PNG here")
    p.add_argument("--crop", nargs=4, type=int, action="append", default=[], metavar=("X0", "Y0", "X1", "Y1"),
                   help="with --crops, also this pixel box of both images, enlarged 3x (repeatable)")
    args = p.parse_args(argv)
    rows = [measure(s, method=args.method, width=args.width, height=args.height,
                    min_distance=args.min_distance, crops=args.crops, boxes=args.crop) for s in args.scenes]
    print(markdown_table(rows, COLUMNS))
    write_results(args.out, dict(rows=rows, args=vars(args)))
    return 0
