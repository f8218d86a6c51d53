"""`jaxcuts bench fig4`: speed-up over Lightcuts against the number and shape of area lights.

The paper's figure 4 (§4.1): the conference and hall scenes lit only by `N` area lights
(1 to 32) of one shape -- planar (rectangles), cylindrical or spherical, in increasing order of the
spread of their point lights' directions -- each sampled by point lights. For each configuration
the scene is rendered with Lightcuts and with the spatial method (and, with ``--methods``, the
image-coherence baselines), and the speed-up ``(a - b) / b`` of the cut stage is reported
(`a`, `b`: Lightcuts' and the method's time, docs/design.md §4), with the search-step saving
``(c - d) / d``.

Choices (the paper gives no placement):

- The geometry is the scene file's (its own lights are dropped: the file is loaded with one VPL
  photon and its lights replaced).
- The `N` emitters sit on a near-square grid under the ceiling, inset by 15 % of the room's
  extent, 0.4 m below the top of the bounding box (conference) / 2 m (hall); rectangles face down
  (``1.2 x 0.6`` m conference, ``3 x 1.5`` m hall), cylinders hang vertically (radius 0.15 / 0.4,
  height 0.8 / 2), spheres have radius 0.25 / 0.6. Radiance is scaled with ``1 / N`` so the image
  keeps its brightness.
- ``--total-samples`` (default 4096) point lights in all, split evenly across the emitters, so
  the light tree keeps one size (and the compiled search is reused); ``--samples-per-light K``
  instead gives every emitter `K` samples (the light count then grows with `N`).
- Times are each render's seconds after its camera rays (`method_seconds`: search, visibility,
  shading, bookkeeping), after a warm-up render of each method at the first configuration
  and with ``--repeat`` renders per configuration of which the last is timed (default 2, so that
  shape buckets compiled by the first are not timed; with 3 or more, each method's median of all
  but the first, the methods alternating); all methods render the same pixels.

Full run (defaults: 96x72, N in 1 2 4 8 16 32, three shapes, two scenes, lightcuts + spatial):
about 15 minutes on the project's 2-core machine; ``--counts 1 4 16 32`` (the figure in the README)
took 593 s, and 64x48 with those counts 223 s. ``--quick``: 24x18, N in 1 4, conference only,
planar and spherical, one repeat (so its times include compilation: a smoke test, not a
measurement; about 13 s with a warm compilation cache). ``--from-json FILE`` redraws the plot of
an earlier run.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ._common import markdown_table, scene_path, write_results

SHAPES = ("planar", "cylindrical", "spherical")
GEOMETRY = {
    # scene: (drop below the top, rectangle edges, cylinder radius/height, sphere radius, radiance)
    "conference": dict(drop=0.4, rect=(1.2, 0.6), cyl=(0.15, 0.8), sph=0.25, radiance=60.0),
    "hall": dict(drop=2.0, rect=(3.0, 1.5), cyl=(0.4, 2.0), sph=0.6, radiance=200.0),
}


def emitter_grid(lo, hi, n: int, drop: float):
    """`n` centres on a near-square grid under the ceiling of the box ``[lo, hi]``."""
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    ext = hi - lo
    nx = max(1, int(round(math.sqrt(n * ext[0] / max(ext[2], 1e-9)))))
    nx = min(nx, n)
    nz = math.ceil(n / nx)
    xs = lo[0] + ext[0] * (0.15 + 0.7 * (np.arange(nx) + 0.5) / nx)
    zs = lo[2] + ext[2] * (0.15 + 0.7 * (np.arange(nz) + 0.5) / nz)
    gx, gz = np.meshgrid(xs, zs, indexing="ij")
    pts = np.stack([gx.ravel(), np.full(gx.size, hi[1] - drop), gz.ravel()], axis=1)
    return pts[:n]


def area_lights(scene, name: str, shape: str, n: int, samples: int, seed: int = 0):
    """The `Lights` of `n` emitters of `shape` for the scene analogue `name`."""
    import jaxcuts as jc

    g = GEOMETRY.get(name, GEOMETRY["conference"])
    lo, hi = scene.bbox
    centres = emitter_grid(lo, hi, n, g["drop"])
    radiance = g["radiance"] / n
    parts = []
    for i, c in enumerate(centres):
        s = seed * 1000 + i
        if shape == "planar":
            parts.append(jc.rectangle_emitter(c, (g["rect"][0], 0, 0), (0, 0, g["rect"][1]), radiance,
                                              samples, seed=s))
        elif shape == "cylindrical":
            r, hgt = g["cyl"]
            parts.append(jc.cylinder_emitter(c - np.array([0, hgt / 2, 0]), (0, 1, 0), r, hgt, radiance,
                                             samples, seed=s))
        elif shape == "spherical":
            parts.append(jc.sphere_emitter(c, g["sph"], radiance, samples, seed=s))
        else:
            raise ValueError(f"shape: {shape!r}")
    return jc.Lights.concat(parts)


def run_methods(scene, methods, *, pixels=None, options=None):
    """Render `scene` with each method; returns ``{method: stats}`` (and the images).

    The spatial method's over-split count (a statistic: it evaluates every cut node's parent at the
    point again) is switched off, so the timed render is the method's own work, as in Table 2.
    """
    import jaxcuts as jc
    from jaxcuts._scene import SceneError

    out, images = {}, {}
    for m in methods:
        opts = dict(count_over_split=False) if m == "spatial" else {}
        opts.update((options or {}).get(m, {}))
        try:
            r = jc.render(scene, m, pixels=pixels, **opts)
        except SceneError as e:
            if "not available" in str(e):
                continue
            raise
        out[m] = r.stats
        images[m] = r.image
    return out, images


def method_seconds(stats: dict) -> float:
    """Seconds of a render after its camera rays: ``time_total_s - time_camera_s -
    time_embree_build_s`` (cut search, visibility, shading, bookkeeping; the same for every
    method, whatever stage times it reports)."""
    return float(stats["time_total_s"] - stats.get("time_camera_s", 0.0)
                 - stats.get("time_embree_build_s", 0.0))


def speedups(stats: dict, base: str = "lightcuts") -> dict:
    """Speed-up ``(a - b) / b`` of the cut stage and search-step saving ``(c - d) / d`` of every
    method over `base` (docs/design.md §4), and the plain ratios."""
    b = stats[base]
    row = {}
    for m, s in stats.items():
        if m == base:
            continue
        ta, tb = method_seconds(b), method_seconds(s)
        ca, cb = b["search_steps_mean"], s["search_steps_mean"]
        row[f"{m}_speedup"] = (ta - tb) / tb
        row[f"{m}_time_ratio"] = ta / tb
        row[f"{m}_steps_saved"] = (ca - cb) / cb
        row[f"{m}_steps_ratio"] = ca / cb
    return row


def main(argv=None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="jaxcuts bench fig4", description=__doc__.splitlines()[0])
    p.add_argument("--scenes", nargs="+", default=["conference", "hall"])
    p.add_argument("--shapes", nargs="+", default=list(SHAPES), choices=SHAPES)
    p.add_argument("--counts", nargs="+", type=int, default=[1, 2, 4, 8, 16, 32])
    p.add_argument("--methods", nargs="+", default=["spatial"],
                   help="methods compared with lightcuts (spatial, reconstruction, coherent)")
    p.add_argument("--width", type=int, default=96)
    p.add_argument("--height", type=int, default=72)
    p.add_argument("--total-samples", type=int, default=4096)
    p.add_argument("--samples-per-light", type=int, default=None)
    p.add_argument("--repeat", type=int, default=2,
                   help="renders per configuration: the last is timed; 3 or more: the median of all but the first")
    p.add_argument("--quick", action="store_true", help="24x18, N in 1 4, conference, planar+spherical")
    p.add_argument("--out", default=None, help="JSON results (default: fig4.json)")
    p.add_argument("--plot", default=None, help="PNG plot (default: fig4.png)")
    p.add_argument("--from-json", default=None, help="only redraw the plot of a results JSON written before")
    args = p.parse_args(argv)
    if args.from_json:
        import json

        d = json.load(open(args.from_json))
        _plot(d["rows"], d["methods"], d["width"], d["height"], args.plot or "fig4.png")
        return 0
    if args.quick:
        args.width, args.height = 24, 18
        args.counts = [1, 4]
        args.scenes = ["conference"]
        args.shapes = ["planar", "spherical"]
        args.total_samples = min(args.total_samples, 512)
        args.repeat = 1
    out = args.out or "fig4.json"
    plot = args.plot or "fig4.png"
    from .._config import maybe_enable_compilation_cache
    from .._loader import load_scene

    maybe_enable_compilation_cache()
    methods = ["lightcuts"] + [m for m in args.methods if m != "lightcuts"]
    rows = []
    t_all = time.perf_counter()
    for name in args.scenes:
        t0 = time.perf_counter()
        base = load_scene(scene_path(name), overrides={"light.vpl.photons": 1}, width=args.width,
                          height=args.height)
        print(f"  {name}: loaded in {time.perf_counter() - t0:.1f} s", flush=True)
        warmed = False
        for shape in args.shapes:
            for n in args.counts:
                k = args.samples_per_light or max(1, args.total_samples // n)
                scene = base.with_lights(area_lights(base, name, shape, n, k))
                if not warmed:  # compile outside the measurements
                    run_methods(scene, methods)
                    warmed = True
                # the first repeat compiles new shape buckets; with three or more, each method's
                # median render of the later ones is kept (the methods alternate, side by side)
                runs = [run_methods(scene, methods)[0] for _ in range(max(1, args.repeat))]
                later = runs[1:] if len(runs) > 2 else runs[-1:]
                stats = {m: sorted((r[m] for r in later), key=method_seconds)[len(later) // 2]
                         for m in later[0]}
                row = dict(scene=name, shape=shape, emitters=n, lights=len(scene.lights),
                           **{f"{m}_time_s": method_seconds(s) for m, s in stats.items()},
                           **{f"{m}_steps": s["search_steps_mean"] for m, s in stats.items()},
                           **{f"{m}_cut": s["cut_size_mean"] for m, s in stats.items()},
                           **speedups(stats))
                rows.append(row)
                print(f"  {name} {shape:11s} N={n:2d}: " + ", ".join(
                    f"{m} {row.get(m + '_speedup', 0) * 100:+.1f}%" for m in methods[1:]), flush=True)
    cols = [("scene", "scene", ""), ("shape", "shape", ""), ("emitters", "N", "d"), ("lights", "lights", ",")]
    cols += [("lightcuts_time_s", "LC s", ".2f"), ("lightcuts_steps", "LC steps", ".1f")]
    for m in methods[1:]:
        cols += [(f"{m}_time_s", f"{m} s", ".2f"), (f"{m}_steps", f"{m} steps", ".1f"),
                 (f"{m}_steps_saved", f"{m} steps saved", ".1%"), (f"{m}_speedup", f"{m} speed-up", ".1%")]
    print()
    print(markdown_table(rows, cols))
    print(f"\n{args.width}x{args.height}, total {time.perf_counter() - t_all:.0f} s; speed-up = (a - b) / b of "
          "the cut stage, steps saved = (c - d) / d (docs/design.md §4).")
    payload = dict(benchmark="fig4", width=args.width, height=args.height, methods=methods,
                   total_samples=args.total_samples, samples_per_light=args.samples_per_light, rows=rows)
    write_results(out, payload)
    _plot(rows, methods, args.width, args.height, plot)
    return 0


def _plot(rows, methods, width, height, path):
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        import matplotlib.ticker
    except ImportError:  # pragma: no cover - plotting is optional
        print("matplotlib is not installed: no plot", flush=True)
        return
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    shapes = [s for s in SHAPES if any(r["shape"] == s for r in rows)]
    fig, axes = plt.subplots(2, len(scenes), figsize=(5.5 * len(scenes), 7.5), squeeze=False)
    styles = {"planar": "o-", "cylindrical": "s--", "spherical": "^:"}
    colours = {"spatial": "C0", "reconstruction": "C1", "coherent": "C2"}
    for j, name in enumerate(scenes):
        lights = sorted({r["lights"] for r in rows if r["scene"] == name})
        for i, (key, lab) in enumerate((("speedup", "speed-up over Lightcuts (%)"),
                                        ("steps_saved", "search-step saving over Lightcuts (%)"))):
            ax = axes[i, j]
            for m in methods[1:]:
                for shape in shapes:
                    rr = [r for r in rows if r["scene"] == name and r["shape"] == shape and f"{m}_{key}" in r]
                    if not rr:
                        continue
                    ax.plot([r["emitters"] for r in rr], [100 * r[f"{m}_{key}"] for r in rr],
                            styles[shape], color=colours.get(m), label=f"{m}, {shape}")
            ax.axhline(0, color="grey", lw=0.8)
            ax.set_xscale("log", base=2)
            ax.set_xticks(sorted({r["emitters"] for r in rows}))
            ax.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
            ax.set_xlabel("number of area lights N")
            ax.set_ylabel(lab)
            pl = f"{lights[0]:,} point lights" if len(lights) == 1 else f"{lights[0]:,}-{lights[-1]:,} point lights"
            ax.set_title(f"{name} ({width}x{height}, {pl})", fontsize=10)
            ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print(f"plot: {path}", flush=True)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
