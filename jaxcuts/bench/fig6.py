"""`jaxcuts bench fig6`: speed-up over Lightcuts against image coherence, over a camera sequence.

The paper's figures 5 and 6 (§4.2): a sequence of images from near to far over the temple and hall
scenes; for each frame its *image coherence* -- the visible triangles' total area over their total
projected area (`jaxcuts._coherence.image_coherence`; the larger, the more scene per pixel and the
less coherent the image) -- and, for the spatial method, reconstruction cuts and coherent
lightcuts, the search-step saving ``(c - d) / d`` and the speed-up ``(a - b) / b`` over Lightcuts
(DESIGN.md §4; times are `jaxcuts.bench.fig4.method_seconds`).

Choices:

- The sequence dollies the scene file's camera along its line of sight: frame `k` has
  ``eye_k = target + s_k (eye - target)`` with ``s_k`` in ``--scales`` (default
  ``0.3 0.45 0.6 0.8 1.0``: from close to the target out to the file's own view); the field of view
  and resolution stay fixed.
- Lights: the files' own, with the VPL photon count overridden by ``--photons`` (default: 2000 for
  the temple, 4000 for the hall, instead of 46k / 260k) so that the whole figure runs in minutes on
  two cores; area, sky and window lights are unchanged.
- Each frame is rendered by each method ``--repeat`` times (default 2), the last timed.
- Default resolution 80x60; ``--quick``: 24x18, three frames, the temple only, one repeat.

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
    args = p.parse_args(argv)
    if args.quick:
        args.width, args.height = 24, 18
        args.scales = [0.3, 0.6, 1.0]
        args.scenes = ["temple"]
        args.repeat = 1
        args.photons = args.photons or 300
    out = args.out or "fig6.json"
    plot = args.plot or "fig6.png"
    from .._coherence import image_coherence
    from .._config import enable_compilation_cache
    from .._loader import load_scene

    enable_compilation_cache()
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
    _plot(rows, methods, args, plot)
    return 0


def _plot(rows, methods, args, path):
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
            ax.set_title(f"{name} ({args.width}x{args.height})")
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print(f"plot: {path}", flush=True)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
