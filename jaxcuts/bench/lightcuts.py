"""`jaxcuts bench lightcuts`: where the time of a Lightcuts render goes, and how accurate it is.

For each scene (temple, conference, hall by default; 640x480, one ray per pixel) the scene is
loaded, rendered once cold (its ``compile_s`` is the XLA compile time of that render) and then
`--repeats` times warm (times: the median repeat's). Reported per scene:

- ``cold s``, ``compile s``, ``warm s`` (``time_total_s`` of `jaxcuts.render`: camera rays, cut
  search, shadow rays, shading), and the warm render's stages: ``search`` (the JAX kernels),
  ``visibility`` (the shadow-ray batches, Python included), ``overhead`` (host bookkeeping),
  ``shading`` (summing the cut estimates);
- ``embree s``: the seconds spent inside Embree alone (camera and shadow rays,
  ``time_embree_s``), and ``warm/embree``: how many times that the whole warm render takes;
- the mean cut size, search steps (node evaluations), steps per cut node, shadow rays per pixel,
  passes of the vectorized search, and the peak resident memory of the process
  (``resource.getrusage``, MB);
- accuracy against the exact sum on `--pixels` sampled hit pixels: the relative luminance error
  (mean, p95, max, signed mean) and ``bound holds``: the fraction of those pixels whose error-bound
  image (sum of the cut nodes' bounds, luminance) is at least the true absolute luminance error
  (a certified bound: it should be 1, up to float32 rounding, tolerance ``1e-5`` relative).
"""

from __future__ import annotations

import resource
import statistics
import sys
import time

import numpy as np

from ._common import (add_render_args, apply_quick, error_stats, loaded_scenes, markdown_table, parser,
                      sample_pixels, write_results)

COLUMNS = [
    ("scene", "scene", ""), ("resolution", "size", ""), ("lights", "lights", ","),
    ("cold_s", "cold s", ".2f"), ("compile_s", "compile s", ".2f"), ("warm_s", "warm s", ".2f"),
    ("search_s", "search", ".2f"), ("visibility_s", "visibility", ".2f"),
    ("overhead_s", "overhead", ".2f"), ("shading_s", "shading", ".2f"),
    ("embree_s", "embree s", ".2f"), ("warm_over_embree", "warm/embree", ".2f"),
    ("cut", "cut", ".1f"), ("steps", "steps", ".1f"), ("steps_per_cut", "steps/cut", ".2f"),
    ("rays_per_pixel", "rays/px", ".1f"), ("passes", "passes", ""), ("peak_rss_mb", "peak MB", ".0f"),
    ("err_mean", "err mean", ".2%"), ("err_p95", "err p95", ".2%"), ("err_max", "err max", ".2%"),
    ("err_signed_mean", "signed", ".3%"), ("bound_holds", "bound holds", ".1%"),
]


def _peak_rss_mb() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return r / (1 << 20) if sys.platform == "darwin" else r / 1024.0  # bytes on macOS, KiB on Linux


def bound_check(approx, exact, bound, rtol: float = 1e-5) -> float:
    """Fraction of pixels where ``bound >= |Y(approx) - Y(exact)|`` (``rtol`` relative to the
    exact luminance absorbs float32 rounding)."""
    from .._radiometry import LUMA

    luma = np.asarray(LUMA)
    ya = np.asarray(approx, np.float64) @ luma
    ye = np.asarray(exact, np.float64) @ luma
    b = np.asarray(bound, np.float64)
    if not len(b):
        return float("nan")
    return float(np.mean(b + rtol * np.abs(ye) + 1e-12 >= np.abs(ya - ye)))


def measure_scene(scene, *, repeats: int = 1, pixels: int = 1000, seed: int = 0, log=print) -> dict:
    """One row for `scene` (its camera resolution is used)."""
    import jaxcuts as jc

    t0 = time.perf_counter()
    cold = jc.render(scene, "lightcuts", seed=seed, keep_cuts=False)
    cold_s = time.perf_counter() - t0
    log(f"  {scene.name}: cold {cold_s:.1f} s (compile {cold.stats.get('compile_s', 0):.1f} s)")
    warm = []
    for r in range(max(1, repeats)):
        res = jc.render(scene, "lightcuts", seed=seed, keep_cuts=False)
        warm.append(res)
        log(f"  {scene.name}: warm {r + 1}/{max(1, repeats)}: {res.stats['time_total_s']:.2f} s")
    times = [w.stats["time_total_s"] for w in warm]
    lc = warm[times.index(statistics.median_low(times))]
    st = lc.stats
    npx = int(st["pixels_rendered"])
    row = dict(scene=scene.name, resolution=f"{st['width']}x{st['height']}", lights=len(scene.lights),
               triangles=scene.num_triangles, cold_s=cold_s, compile_s=cold.stats.get("compile_s"),
               warm_s=st["time_total_s"], warm_times=times,
               search_s=st.get("time_search_s"), visibility_s=st.get("time_visibility_s"),
               overhead_s=st.get("time_overhead_s"), shading_s=st.get("time_shading_s"),
               camera_s=st.get("time_camera_s"), embree_s=st.get("time_embree_s"),
               cut=st.get("cut_size_mean"), steps=st.get("search_steps_mean"),
               passes=st.get("passes"), shadow_rays=st.get("shadow_rays"),
               rays_per_pixel=st.get("shadow_rays", 0) / max(npx, 1), peak_rss_mb=_peak_rss_mb(),
               stats=st)
    row["steps_per_cut"] = row["steps"] / row["cut"] if row["cut"] else None
    row["warm_over_embree"] = row["warm_s"] / row["embree_s"] if row["embree_s"] else None
    if pixels > 0:
        px = sample_pixels(lc.gbuffer, pixels, seed)
        t0 = time.perf_counter()
        ex = jc.render(scene, "exact", pixels=px).pixel_values
        log(f"  {scene.name}: exact on {len(px)} pixels {time.perf_counter() - t0:.1f} s")
        approx = lc.image.reshape(-1, 3)[px]
        row.update(error_stats(approx, ex))
        bound = lc.maps["error_bound"].reshape(-1)[px]
        row["bound_holds"] = bound_check(approx, ex, bound)
        row["peak_rss_mb"] = _peak_rss_mb()
    return row


def main(argv=None) -> int:
    p = parser("lightcuts", __doc__.splitlines()[0])
    add_render_args(p, quick_pixels=200)
    args = apply_quick(p.parse_args(argv))
    rows = [measure_scene(scene, repeats=args.repeats, pixels=args.pixels, seed=args.seed,
                          log=lambda m: print(m, flush=True))
            for scene in loaded_scenes(args)]
    print()
    print(markdown_table(rows, COLUMNS))
    write_results(args.out, dict(benchmark="lightcuts", width=args.width, height=args.height,
                                 repeats=args.repeats, pixels=args.pixels, rows=rows))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main(sys.argv[1:]))
