"""`jaxcuts bench fig6`: speed-up over Lightcuts against image coherence, over a camera sequence.

The paper's figures 5 and 6 (§4.2): a sequence of images from near to far over the temple and hall
scenes; for each frame its *image coherence* -- the visible triangles' total area over their total
projected area (`jaxcuts._coherence.image_coherence`; the larger, the more scene per pixel and the
less coherent the image) -- and, for the spatial method, reconstruction cuts and coherent
lightcuts, the search-step saving ``(c - d) / d`` and the speed-up ``(a - b) / b`` over Lightcuts
(docs/design.md §4; times are `jaxcuts.bench.fig4.method_seconds`).

Choices:

- The sequence dollies the scene file's camera along its line of sight: frame `k` has
  ``eye_k = target + s_k (eye - target)`` with ``s_k`` in ``--scales`` (default
  ``0.3 0.45 0.6 0.8 1.0``: from close to the target out to the file's own view); the field of view
  and resolution stay fixed.
- Lights: the files' own, with the VPL photon count overridden by ``--photons`` (default: 2000 for
  the temple, 4000 for the hall, instead of 46k / 260k) so that the whole figure runs in minutes on
  two cores; area, sky and window lights are unchanged.
- Each frame is rendered by each method ``--repeat`` times (default 2), the last timed.
- Default resolution 80x60 (the full figure: 623 s on the project's 2-core machine);
  ``--quick``: 24x18, three frames, the temple only, one repeat, 300 photons (a smoke test: its
  times include compilation; about 15 s with a warm compilation cache).
- ``--from-json FILE`` redraws the plot of an earlier run; ``--error-images DIR`` instead writes
  the baselines' error images against exact (`error_images`: Cornell box, 128x96, about 2 min).

The coherence reported is ``mode="triangles"`` (the paper's, in scene units squared per pixel) and
``mode="pixels"`` (visible footprint per pixel) beside it.
"""

from __future__ import annotations

import time

import numpy as np

from ._common import markdown_table, scene_path, write_results
from .fig4 import method_seconds, run_methods, speedups

METHODS = ("spatial", "reconstruction", "coherent")
PHOTONS = {"temple": 2000, "hall": 4000}


def camera_sequence(camera, scales):
    """Cameras dollied along the view line: ``eye = target + s (eye - target)`` for each `s`."""
    import dataclasses

    eye = np.asarray(camera.eye, float)
    target = np.asarray(camera.target, float)
    return [dataclasses.replace(camera, eye=tuple(target + s * (eye - target))) for s in scales]


def main(argv=None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="jaxcuts bench fig6", description=__doc__.splitlines()[0])
    p.add_argument("--scenes", nargs="+", default=["temple", "hall"])
    p.add_argument("--scales", nargs="+", type=float, default=[0.3, 0.45, 0.6, 0.8, 1.0])
    p.add_argument("--methods", nargs="+", default=list(METHODS))
    p.add_argument("--width", type=int, default=80)
    p.add_argument("--height", type=int, default=60)
    p.add_argument("--photons", type=int, default=None, help="VPL photons (default per scene)")
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--out", default=None, help="JSON results (default: fig6.json)")
    p.add_argument("--plot", default=None, help="PNG plot (default: fig6.png)")
    p.add_argument("--from-json", default=None, help="only redraw the plot of a results JSON written before")
    p.add_argument("--error-images", default=None, metavar="DIR",
                   help="instead: write error_<method>.png of the baselines vs exact (cornell 128x96) in DIR")
    args = p.parse_args(argv)
    if args.from_json:
        import json

        d = json.load(open(args.from_json))
        _plot(d["rows"], d["methods"], d["width"], d["height"], args.plot or "fig6.png")
        return 0
    if args.error_images:
        from pathlib import Path

        from .._config import maybe_enable_compilation_cache

        Path(args.error_images).mkdir(parents=True, exist_ok=True)

        maybe_enable_compilation_cache()
        rep = error_images(out_dir=args.error_images)
        write_results(f"{args.error_images}/error_images.json", dict(benchmark="error_images", scene="cornell",
                                                                      width=128, height=96, report=rep))
        for m, r in rep.items():
            print(f"  {m:15s} " + ", ".join(f"{k}: mean {v['mean']:.2%} p95 {v['p95']:.2%} ({v['pixels']} px)"
                                            for k, v in r.items() if isinstance(v, dict)), flush=True)
        return 0
    if args.quick:
        args.width, args.height = 24, 18
        args.scales = [0.3, 0.6, 1.0]
        args.scenes = ["temple"]
        args.repeat = 1
        args.photons = args.photons or 300
    out = args.out or "fig6.json"
    plot = args.plot or "fig6.png"
    from .._coherence import image_coherence
    from .._config import maybe_enable_compilation_cache
    from .._loader import load_scene

    maybe_enable_compilation_cache()
    methods = ["lightcuts"] + [m for m in args.methods if m != "lightcuts"]
    rows = []
    t_all = time.perf_counter()
    for name in args.scenes:
        t0 = time.perf_counter()
        photons = args.photons or PHOTONS.get(name, 4000)
        base = load_scene(scene_path(name), overrides={"light.vpl.photons": photons}, width=args.width,
                          height=args.height)
        print(f"  {name}: {base.num_triangles:,} triangles, {len(base.lights):,} lights, loaded in "
              f"{time.perf_counter() - t0:.1f} s", flush=True)
        for k, cam in enumerate(camera_sequence(base.camera, args.scales)):
            scene = base.with_camera(cam)
            coh = image_coherence(scene)
            coh_px = image_coherence(scene, mode="pixels")
            for _ in range(max(1, args.repeat)):
                stats, _ = run_methods(scene, methods)
            row = dict(scene=name, frame=k, scale=args.scales[k], coherence=coh, coherence_pixels=coh_px,
                       hit_fraction=stats["lightcuts"]["points"] / (args.width * args.height),
                       **{f"{m}_time_s": method_seconds(s) for m, s in stats.items()},
                       **{f"{m}_steps": s["search_steps_mean"] for m, s in stats.items()},
                       **{f"{m}_rays": s["shadow_rays_mean"] for m, s in stats.items()},
                       **speedups(stats))
            rows.append(row)
            print(f"  {name} frame {k} (s={args.scales[k]}, coherence {coh:.3g}): " + ", ".join(
                f"{m} steps {row.get(m + '_steps_saved', 0) * 100:+.0f}% time {row.get(m + '_speedup', 0) * 100:+.0f}%"
                for m in methods[1:] if f"{m}_speedup" in row), flush=True)
    cols = [("scene", "scene", ""), ("frame", "frame", "d"), ("scale", "s", ".2f"),
            ("coherence", "area ratio", ".3g"), ("lightcuts_time_s", "LC s", ".2f"),
            ("lightcuts_steps", "LC steps", ".1f")]
    for m in methods[1:]:
        cols += [(f"{m}_steps_saved", f"{m} steps saved", ".1%"), (f"{m}_speedup", f"{m} speed-up", ".1%")]
    print()
    print(markdown_table(rows, cols))
    print(f"\n{args.width}x{args.height}, total {time.perf_counter() - t_all:.0f} s; area ratio = visible "
          "triangles' world area / projected area (scene units^2 per pixel).")
    write_results(out, dict(benchmark="fig6", width=args.width, height=args.height, methods=methods,
                            scales=args.scales, rows=rows))
    _plot(rows, methods, args.width, args.height, plot)
    return 0


def _plot(rows, methods, width, height, path):
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # pragma: no cover
        print("matplotlib is not installed: no plot", flush=True)
        return
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    fig, axes = plt.subplots(2, len(scenes), figsize=(5.5 * len(scenes), 7), squeeze=False)
    for j, name in enumerate(scenes):
        rr = sorted((r for r in rows if r["scene"] == name), key=lambda r: r["coherence"])
        x = [r["coherence"] for r in rr]
        for m in methods[1:]:
            if not all(f"{m}_speedup" in r for r in rr):
                continue
            axes[0, j].plot(x, [100 * r[f"{m}_steps_saved"] for r in rr], "o-", label=m)
            axes[1, j].plot(x, [100 * r[f"{m}_speedup"] for r in rr], "o-", label=m)
        for i, lab in enumerate(("search-step saving (%)", "speed-up over Lightcuts (%)")):
            ax = axes[i, j]
            ax.axhline(0, color="grey", lw=0.8)
            ax.set_xscale("log")
            ax.set_xlabel("visible area / projected area (scene units² per pixel)")
            ax.set_ylabel(lab)
            ax.set_title(f"{name} ({width}x{height})")
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print(f"plot: {path}", flush=True)



# --------------------------------------------------------------------------------------------
# Error images of the baselines against exact (where they are worse: edges, shadow boundaries)
# --------------------------------------------------------------------------------------------

def pixel_classes(gbuffer, exact, eye, *, angle_deg: float = 25.0, depth_tol: float = 0.05,
                  light_tol: float = 0.25):
    """Label each pixel ``0`` elsewhere, ``1`` geometric edge, ``2`` shadow/lighting boundary.

    A pixel is a *geometric edge* when one of its 8 neighbours differs from it in hit/miss, in
    albedo, in normal by more than `angle_deg`, or in eye distance by more than `depth_tol`
    (relative). It is a *shadow boundary* when it is no edge but the exact luminance of one of its
    8 neighbours on the same surface differs from its own by more than `light_tol` relative to the
    larger of the two (a penumbra or a sharp shadow crossing one surface; smooth fall-off at these
    resolutions stays well below 25 % per pixel).

    **Returns:** ``(h, w)`` int8; misses are labelled ``-1``.
    """
    from .._radiometry import LUMA

    hit = np.asarray(gbuffer.hit)
    h, w = hit.shape
    nrm = np.asarray(gbuffer.normal, np.float64)
    alb = np.asarray(gbuffer.albedo, np.float64)
    dist = np.linalg.norm(np.asarray(gbuffer.position, np.float64) - np.asarray(eye, np.float64), axis=-1)
    y = np.asarray(exact, np.float64) @ np.asarray(LUMA, np.float64)
    cos_max = np.cos(np.radians(angle_deg))
    edge = np.zeros((h, w), bool)
    light = np.zeros((h, w), bool)
    pad = lambda a, v: np.pad(a, [(1, 1), (1, 1)] + [(0, 0)] * (a.ndim - 2), constant_values=v)
    P = dict(hit=pad(hit, False), nrm=pad(nrm, 0.0), alb=pad(alb, -1.0), dist=pad(dist, 0.0), y=pad(y, 0.0))
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di == dj == 0:
                continue
            sl = (slice(1 + di, 1 + di + h), slice(1 + dj, 1 + dj + w))
            hb, nb, ab, db, yb = (P[k][sl] for k in ("hit", "nrm", "alb", "dist", "y"))
            inside = (np.arange(h)[:, None] + di >= 0) & (np.arange(h)[:, None] + di < h) & \
                     (np.arange(w)[None] + dj >= 0) & (np.arange(w)[None] + dj < w)
            e = (hb != hit) | np.any(np.abs(ab - alb) > 1e-6, axis=-1) \
                | (np.einsum("ijk,ijk->ij", nb, nrm) < cos_max) \
                | (np.abs(db - dist) > depth_tol * np.maximum(dist, 1e-12))
            edge |= inside & e
            same = inside & ~e & hb & hit
            light |= same & (np.abs(yb - y) > light_tol * np.maximum(np.maximum(yb, y), 1e-30))
    out = np.zeros((h, w), np.int8)
    out[light & ~edge] = 2
    out[edge] = 1
    out[~hit] = -1
    return out


CLASS_NAMES = {0: "elsewhere", 1: "geometric edges", 2: "shadow boundaries"}


def error_images(scene_name: str = "cornell", *, width: int = 128, height: int = 96,
                 methods=("reconstruction", "coherent"), out_dir: str = ".", vmax: float = 0.1,
                 options: dict | None = None) -> dict:
    """Per-pixel relative luminance error against exact of each method beside Lightcuts' (PNG).

    Writes ``error_<method>.png`` in `out_dir`: the exact image (with the pixel classes of
    `pixel_classes` outlined), Lightcuts' error and the method's error
    ``|Y - Y_exact| / Y_exact`` in false colour on one scale (0 to `vmax`, clipped), with a colour
    bar. **Returns:** ``{method: {class: {mean, p95, pixels}}}`` (Lightcuts included) and the
    overall error statistics.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import jaxcuts as jc
    from .._io import tonemap
    from .._loader import load_scene
    from .._radiometry import LUMA

    options = options or {}
    scene = load_scene(scene_path(scene_name), width=width, height=height)
    exact = jc.render(scene, "exact")
    cls = pixel_classes(exact.gbuffer, exact.image, scene.camera.eye)
    luma = np.asarray(LUMA, np.float64)
    ye = exact.image.astype(np.float64) @ luma
    valid = (cls >= 0) & (ye > 0)
    errs, report = {}, {}
    for m in ("lightcuts",) + tuple(methods):
        r = jc.render(scene, m, **options.get(m, {}))
        e = np.where(valid, np.abs(r.image.astype(np.float64) @ luma - ye) / np.maximum(ye, 1e-30), np.nan)
        errs[m] = e
        rep = {"all": dict(mean=float(np.nanmean(e)), p95=float(np.nanpercentile(e, 95)), pixels=int(valid.sum()))}
        for c, cname in CLASS_NAMES.items():
            sel = valid & (cls == c)
            if sel.any():
                rep[cname] = dict(mean=float(e[sel].mean()), p95=float(np.percentile(e[sel], 95)),
                                  pixels=int(sel.sum()))
        if "interpolated" in r.maps:  # reconstruction cuts: interpolated pixels vs searched ones
            interp = np.asarray(r.maps["interpolated"]).reshape(valid.shape) > 0.5
            for cname, sel in (("interpolated", valid & interp), ("searched", valid & ~interp)):
                if sel.any():
                    rep[cname] = dict(mean=float(e[sel].mean()), p95=float(np.percentile(e[sel], 95)),
                                      pixels=int(sel.sum()))
        report[m] = rep
    for m in methods:
        fig, axes = plt.subplots(1, 3, figsize=(13.5, 3.9))
        axes[0].imshow(tonemap(exact.image))
        axes[0].contour(cls == 1, levels=[0.5], colors="cyan", linewidths=0.6)
        axes[0].contour(cls == 2, levels=[0.5], colors="magenta", linewidths=0.6)
        axes[0].set_title("exact (cyan: geometric edges, magenta: shadow boundaries)", fontsize=8)
        for ax, name in zip(axes[1:], ("lightcuts", m)):
            cmap = matplotlib.colormaps["inferno"].copy()
            cmap.set_bad("0.75")  # misses and pixels with Y_exact = 0 (grey)
            im = ax.imshow(np.clip(errs[name], 0, vmax), cmap=cmap, vmin=0, vmax=vmax)
            rp = report[name]
            ax.set_title(f"{name}: |Y - Y_exact| / Y_exact\nmean {rp['all']['mean']:.2%}, p95 "
                         f"{rp['all']['p95']:.2%} (edges {rp.get('geometric edges', {}).get('mean', float('nan')):.2%}, "
                         f"shadow bd. {rp.get('shadow boundaries', {}).get('mean', float('nan')):.2%})", fontsize=8)
        for ax in axes:
            ax.set_xticks([])
            ax.set_yticks([])
        cb = fig.colorbar(im, ax=list(axes[1:]), fraction=0.025, pad=0.02)
        cb.set_label(f"relative luminance error (clipped at {vmax:.0%})")
        fig.suptitle(f"{scene_name} {width}x{height}, error_ratio 0.02: {m} vs Lightcuts", fontsize=10)
        fig.savefig(f"{out_dir}/error_{m}.png", dpi=110, bbox_inches="tight")
        plt.close(fig)
    return report


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
