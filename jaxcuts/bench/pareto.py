"""`jaxcuts bench pareto`: accuracy against warm time for every method -- the picture to choose one by.

For each scene (`--scenes`, default the Cornell box and the temple) and each method (`--methods`,
default lightcuts, spatial, reconstruction and coherent) at each error ratio (`--ratios`, default
0.5 %, 1 %, 2 % and 4 %), one render is timed warm and its error measured against the exact sum:

- **time**: ``time_total_s`` of `jaxcuts.render` (camera rays, cut search, shadow rays, shading),
  the median of `--repeats` (default 2) timed renders. Every (method, ratio) renders once untimed
  first (compilation, caches); a timed render that still compiled (``compile_s > 0``) is rendered
  again, up to three times. Single renders on a shared machine vary by 10-30 %.
- **error**: the relative luminance error per pixel against ``jaxcuts.render(scene, "exact",
  pixels=...)`` on `--pixels` hit pixels drawn with the seed (`jaxcuts.bench._common.error_stats`,
  docs/design.md §3): its mean and 95th percentile. The same pixels serve every method and ratio.

Writes ``pareto.json`` (every row, with the render statistics) and ``pareto.png`` (one column per
scene: mean error on top, p95 below, against warm seconds, one line per method through its ratios)
into `--out` (default: the current directory), and prints the rows as a Markdown table.
``--from-json FILE`` redraws the plot of an earlier run; ``--quick`` is a smoke run (the Cornell
box at 32x24, ratios 1 % and 4 %, 50 pixels). ``--mitsuba MAX_SPP`` adds Mitsuba 3's ``direct``
on the same lights at 1, 2, 4 ... MAX_SPP samples a pixel, its error against its own 1024-spp
render on the same pixels (`jaxcuts.bench.peers.pareto_rows`).
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from ._common import error_stats, loaded_scenes, markdown_table, sample_pixels, write_results

METHODS = ("lightcuts", "spatial", "reconstruction", "coherent")
RATIOS = (0.005, 0.01, 0.02, 0.04)
COLOURS = {"lightcuts": "k", "spatial": "C0", "reconstruction": "C1", "coherent": "C2", "mitsuba": "C3"}

COLUMNS = [
    ("scene", "scene", ""), ("method", "method", ""), ("error_ratio", "error ratio", ".1%"),
    ("time_s", "warm s", ".2f"), ("err_mean", "error mean", ".2%"), ("err_p95", "error p95", ".2%"),
    ("cut", "cut", ".1f"), ("steps", "steps", ".1f"), ("rays_per_pixel", "rays/px", ".1f"),
]


def _warm_render(scene, method: str, ratio: float, *, seed: int, repeats: int, log):
    """One untimed render, then `repeats` renders that compiled nothing: the last result and the
    times."""
    import jaxcuts as jc

    jc.render(scene, method, error_ratio=ratio, seed=seed)  # compile, fill the caches
    times, result = [], None
    for _ in range(repeats):
        for _attempt in range(3):
            r = jc.render(scene, method, error_ratio=ratio, seed=seed)
            if float(r.stats.get("compile_s", 0.0)) == 0.0:
                break
            log(f"    {method} at {ratio:g}: compiled {r.stats['compile_s']:.1f} s, rendering again")
        else:
            raise RuntimeError(f"{method} at error_ratio {ratio}: every render compiled (shapes keep changing)")
        times.append(r.stats["time_total_s"])
        result = r
    return result, times


def measure_scene(scene, *, methods=METHODS, ratios=RATIOS, pixels: int = 500, repeats: int = 2, seed: int = 0,
                  log=print) -> list[dict]:
    """One row per (method, ratio) for `scene` at its camera's resolution."""
    import numpy as np

    import jaxcuts as jc

    centre = np.array([[scene.camera.height // 2, scene.camera.width // 2]])
    gbuffer = jc.render(scene, "exact", pixels=centre).gbuffer  # the whole G-buffer, one pixel shaded
    px = sample_pixels(gbuffer, pixels, seed)
    t0 = time.perf_counter()
    exact = jc.render(scene, "exact", pixels=px).pixel_values
    log(f"  {scene.name}: exact on {len(px)} pixels {time.perf_counter() - t0:.1f} s")
    rows = []
    for method in methods:
        for ratio in ratios:
            res, times = _warm_render(scene, method, ratio, seed=seed, repeats=repeats, log=log)
            err = error_stats(res.image.reshape(-1, 3)[px], exact)
            s = res.stats
            row = dict(scene=scene.name, method=method, error_ratio=ratio, time_s=statistics.median(times),
                       times=times, err_mean=err.get("err_mean"), err_p95=err.get("err_p95"),
                       err_max=err.get("err_max"), err_signed_mean=err.get("err_signed_mean"),
                       err_pixels=err.get("err_pixels"), cut=s.get("cut_size_mean"),
                       steps=s.get("search_steps_mean"),
                       rays_per_pixel=s.get("shadow_rays", 0) / max(1, s.get("points", 1)),
                       resolution=f"{scene.camera.width}x{scene.camera.height}", stats=s)
            rows.append(row)
            log(f"  {scene.name} {method:14s} {ratio:6.1%}: {row['time_s']:6.2f} s, error mean "
                f"{row['err_mean']:.2%} p95 {row['err_p95']:.2%}")
    return rows


def plot(rows: list[dict], path) -> Path | None:
    """Error (mean; p95) against warm seconds, one column per scene, one line per method."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib import ticker
    except ImportError:  # pragma: no cover - plotting is optional
        print("matplotlib is not installed: no plot", flush=True)
        return None
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    methods = list(dict.fromkeys(r["method"] for r in rows))
    fig, axes = plt.subplots(2, len(scenes), figsize=(5.2 * len(scenes), 7.2), squeeze=False)
    for j, name in enumerate(scenes):
        res = next(r["resolution"] for r in rows if r["scene"] == name)
        for i, (key, label) in enumerate((("err_mean", "mean relative error"), ("err_p95", "p95 relative error"))):
            ax = axes[i, j]
            for m in methods:
                pts = sorted((r for r in rows if r["scene"] == name and r["method"] == m and r.get(key) is not None),
                             key=lambda r: r["error_ratio"] if r["error_ratio"] is not None else -r["spp"])
                if not pts:
                    continue
                xs, ys = [r["time_s"] for r in pts], [100 * r[key] for r in pts]
                ax.plot(xs, ys, "o-", color=COLOURS.get(m), label=m, ms=4)
                for r, x, y in zip(pts, xs, ys):
                    ax.annotate(r.get("label") or f"{100 * r['error_ratio']:g}%", (x, y), textcoords="offset points",
                                xytext=(4, 3), fontsize=7, color=COLOURS.get(m))
            ax.set_xscale("log")
            ax.set_yscale("log")
            for axis in (ax.xaxis, ax.yaxis):  # plain numbers at 1, 2, 5 x 10^k
                axis.set_major_locator(ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
                axis.set_major_formatter(ticker.FuncFormatter(lambda v, _: f"{v:g}"))
                axis.set_minor_formatter(ticker.NullFormatter())
            ax.grid(True, which="both", lw=0.3)
            ax.set_xlabel("warm render time (s)")
            ax.set_ylabel(f"{label} (%)")
            ax.set_title(f"{name}, {res}" if i == 0 else None)
            if i == 0 and j == 0:
                ax.legend(fontsize=8)
    peer = ("\nmitsuba: error against its own converged render, labels: spp"
            if any(r["method"] == "mitsuba" for r in rows) else "")
    fig.suptitle(f"error against exact vs time; labels: error_ratio{peer} (lower left is better)", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="jaxcuts bench pareto", description=__doc__.splitlines()[0])
    p.add_argument("--scenes", nargs="+", default=["cornell", "temple"], help="scene names or files")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    p.add_argument("--ratios", nargs="+", type=float, default=list(RATIOS), help="error ratios (fractions)")
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--pixels", type=int, default=500, help="pixels checked against exact")
    p.add_argument("--repeats", type=int, default=2, help="timed renders per point (median; default 2)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=".", help="directory for pareto.json and pareto.png (default: .)")
    p.add_argument("--from-json", default=None, help="only redraw the plot of a pareto.json written before")
    p.add_argument("--quick", action="store_true", help="smoke run: cornell 32x24, ratios 1%% and 4%%, 50 pixels")
    p.add_argument("--mitsuba", type=int, default=0, metavar="MAX_SPP",
                   help="add Mitsuba 3's direct at 1, 2, 4 ... MAX_SPP spp, its error against its own 1024-spp "
                        "render (jaxcuts.bench.peers; labels: spp)")
    args = p.parse_args(argv)
    if any(not 0 < r < 1 for r in args.ratios):
        p.error("--ratios: each must be in (0, 1), e.g. 0.02 for 2 %")
    out = Path(args.out)
    if args.from_json:
        import json

        print(f"wrote {plot(json.loads(Path(args.from_json).read_text())['rows'], out / 'pareto.png')}")
        return 0
    if args.quick:
        args.scenes, args.width, args.height = ["cornell"], 32, 24
        args.ratios, args.pixels, args.repeats = [0.01, 0.04], min(args.pixels, 50), 1
    t_all = time.perf_counter()
    rows = []
    for scene in loaded_scenes(args):
        rows += measure_scene(scene, methods=args.methods, ratios=sorted(args.ratios), pixels=args.pixels,
                              repeats=max(1, args.repeats), seed=args.seed, log=lambda m: print(m, flush=True))
        if args.mitsuba:
            from .peers import pareto_rows

            rows += pareto_rows(scene, pixels=args.pixels, seed=args.seed, max_spp=args.mitsuba,
                                log=lambda m: print(m, flush=True))
    print()
    print(markdown_table(rows, COLUMNS))
    print(f"\n{args.width}x{args.height}, total {time.perf_counter() - t_all:.0f} s; error: relative luminance "
          f"error against exact on {args.pixels} pixels; warm s: time_total_s of a render that compiled nothing.")
    write_results(out / "pareto.json", dict(benchmark="pareto", width=args.width, height=args.height,
                                            methods=args.methods, ratios=sorted(args.ratios), pixels=args.pixels,
                                            repeats=args.repeats, rows=rows))
    written = plot(rows, out / "pareto.png")
    print(f"wrote {out / 'pareto.json'}" + (f", {written}" if written else ""))
    return 0


if __name__ == "__main__":  # pragma: no cover
    import sys

    sys.exit(main(sys.argv[1:]))
