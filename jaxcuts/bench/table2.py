"""`jaxcuts bench table2`: the paper's Table 2 -- Lightcuts against the spatially clustered search.

For each scene (the temple, conference and hall analogues by default, 640x480, one ray per pixel)
Lightcuts and the spatial method are measured side by side in one process on the same scene
object (tree, Embree scene and compiled code shared): each is rendered once to warm up (compile),
then `--repeats` times; times are medians of the repeats (``time_total_s`` of `jaxcuts.render`:
camera rays, cut search, shadow rays, shading). The spatial method's timed repeats do not count
over-split nodes (a statistic that needs one more bound per cut node); the warm-up render counts
them. Accuracy: the relative luminance error against the exact sum on `--pixels` sampled hit pixels
(``jaxcuts.render(scene, "exact", pixels=...)``).

Columns as in the paper: ``steps saved = (c - d) / d`` and ``speed-up = (a - b) / b`` (c, a:
Lightcuts' search steps and seconds; d, b: the new method's), plus the plain ratios ``c/d`` and
``a/b``, and the ceiling of ``a/b`` (``ideal a/b``): the spatial method saves only the search's
non-ray work, so at best Lightcuts' time less its kernel and selection time (``time_search_s``)
scaled by the steps saved, ``a / (a - search_LC (c - d) / c)``. The spatial method's steps
include its clusters' initial-cut searches, amortised over their points (``search_steps_mean``);
``new steps (points)`` leaves them out. ``over-split`` is the
paper's count (nodes of a point's initial cut whose parent already met its criterion at the end);
``over-split (all)`` counts every cut node whose parent did, including the ones that the
vectorized search's own splits leave (several per pass; Lightcuts has about 3 per pixel of those).
"""

from __future__ import annotations

import statistics
import time


from ._common import (add_render_args, apply_quick, error_stats, loaded_scenes, markdown_table, parser,
                      sample_pixels, write_results)

# (scene, triangles, lights, LC cut, LC steps, LC s, new cut, new steps, new s, saved, over-split, speed-up)
PAPER = {
    "temple": (15e3, 23e3, 98.33, 195.66, 69.8, 100.33, 131.94, 52.6, 0.4829, 2.00, 0.3270),
    "conference": (514e3, 35e3, 281.63, 562.26, 290.7, 283.81, 323.93, 194.9, 0.7357, 2.18, 0.4915),
    "hall": (3007e3, 515e3, 310.55, 620.1, 357.6, 312.72, 373.77, 258.3, 0.6590, 2.17, 0.3844),
}

COLUMNS = [
    ("scene", "scene", ""), ("triangles", "triangles", ","), ("lights", "lights", ","),
    ("lc_cut", "LC cut", ".2f"), ("lc_steps", "LC steps (c)", ".2f"), ("lc_s", "LC s (a)", ".2f"),
    ("new_cut", "new cut", ".2f"), ("new_steps", "new steps (d)", ".2f"),
    ("new_steps_points", "new steps (points)", ".2f"), ("new_s", "new s (b)", ".2f"),
    ("steps_saved", "steps saved (c-d)/d", ".2%"), ("over_split", "over-split", ".2f"),
    ("over_split_all", "over-split (all)", ".2f"), ("speed_up", "speed-up (a-b)/b", ".2%"),
    ("c_over_d", "c/d", ".3f"), ("a_over_b", "a/b", ".3f"), ("ceiling", "ideal a/b", ".3f"),
    ("clusters", "clusters", ","), ("points_per_cluster", "pts/cluster", ".1f"),
    ("lc_err", "LC err", ".2%"), ("new_err", "new err", ".2%"),
    ("lc_p95", "LC p95", ".2%"), ("new_p95", "new p95", ".2%"),
]

PAPER_COLUMNS = [
    ("scene", "scene", ""), ("triangles", "triangles", ",.0f"), ("lights", "lights", ",.0f"),
    ("lc_cut", "LC cut", ".2f"), ("lc_steps", "LC steps", ".2f"), ("lc_s", "LC s", ".1f"),
    ("new_cut", "new cut", ".2f"), ("new_steps", "new steps", ".2f"), ("new_s", "new s", ".1f"),
    ("steps_saved", "steps saved", ".2%"), ("over_split", "over-split", ".2f"),
    ("speed_up", "speed-up", ".2%"),
]


def _paper_rows():
    keys = [k for k, _, _ in PAPER_COLUMNS[1:]]
    return [dict(scene=name, **dict(zip(keys, vals))) for name, vals in PAPER.items()]


def measure_scene(scene, *, repeats: int = 3, pixels: int = 1000, seed: int = 0, log=print) -> dict:
    """One row of the table for `scene` (its camera resolution is used)."""
    import jaxcuts as jc

    t0 = time.perf_counter()
    lc_warm = jc.render(scene, "lightcuts", seed=seed)
    log(f"  {scene.name}: lightcuts warm-up {time.perf_counter() - t0:.1f} s")
    t0 = time.perf_counter()
    sp_warm = jc.render(scene, "spatial", seed=seed, count_over_split=True)
    log(f"  {scene.name}: spatial warm-up {time.perf_counter() - t0:.1f} s")
    lc_t, sp_t = [], []
    lc = sp = None
    for r in range(repeats):  # interleaved, so that a change of machine load hits both
        lc = jc.render(scene, "lightcuts", seed=seed)
        lc_t.append(lc.stats["time_total_s"])
        sp = jc.render(scene, "spatial", seed=seed, count_over_split=False)
        sp_t.append(sp.stats["time_total_s"])
        log(f"  {scene.name}: repeat {r + 1}/{repeats}: lightcuts {lc_t[-1]:.2f} s, spatial {sp_t[-1]:.2f} s")
    lc = lc or lc_warm
    sp = sp or sp_warm
    a = statistics.median(lc_t) if lc_t else lc_warm.stats["time_total_s"]
    b = statistics.median(sp_t) if sp_t else sp_warm.stats["time_total_s"]
    c = lc.stats["search_steps_mean"]
    d = sp.stats["search_steps_mean"]
    row = dict(scene=scene.name, triangles=scene.num_triangles, lights=len(scene.lights),
               lc_cut=lc.stats["cut_size_mean"], lc_steps=c, lc_s=a,
               new_cut=sp.stats["cut_size_mean"], new_steps=d,
               new_steps_points=sp.stats["search_steps_points_mean"], new_s=b,
               steps_saved=(c - d) / d, over_split=sp_warm.stats.get("over_split_mean"),
               over_split_all=sp_warm.stats.get("over_split_all_mean"),
               speed_up=(a - b) / b, c_over_d=c / d, a_over_b=a / b,
               ceiling=a / max(a - lc.stats["time_search_s"] * max(c - d, 0.0) / c, 1e-9),
               clusters=sp.stats["clusters"], points_per_cluster=sp.stats["points_per_cluster_mean"],
               lc_times=lc_t, new_times=sp_t, resolution=f"{scene.camera.width}x{scene.camera.height}",
               lc_stats=lc.stats, new_stats=sp.stats)
    if pixels > 0:
        px = sample_pixels(lc.gbuffer, pixels, seed)
        t0 = time.perf_counter()
        ex = jc.render(scene, "exact", pixels=px).pixel_values
        log(f"  {scene.name}: exact on {len(px)} pixels {time.perf_counter() - t0:.1f} s")
        flat = lambda im: im.reshape(-1, 3)[px]  # noqa: E731
        e_lc = error_stats(flat(lc.image), ex)
        e_sp = error_stats(flat(sp.image), ex)
        row.update(lc_err=e_lc.get("err_mean"), new_err=e_sp.get("err_mean"), lc_p95=e_lc.get("err_p95"),
                   new_p95=e_sp.get("err_p95"), lc_signed=e_lc.get("err_signed_mean"),
                   new_signed=e_sp.get("err_signed_mean"), err_pixels=e_lc.get("err_pixels"))
    return row


def main(argv=None) -> int:
    p = parser("table2", __doc__.splitlines()[0])
    add_render_args(p, quick_pixels=300, repeats=3)
    args = apply_quick(p.parse_args(argv))
    rows = [measure_scene(scene, repeats=args.repeats, pixels=args.pixels, seed=args.seed,
                          log=lambda m: print(m, flush=True))
            for scene in loaded_scenes(args)]
    print()
    print(markdown_table(rows, COLUMNS))
    print("\nThe paper (C++, one core of a 2.33 GHz CPU, 640x480):\n")
    print(markdown_table(_paper_rows(), PAPER_COLUMNS))
    write_results(args.out, dict(benchmark="table2", width=args.width, height=args.height,
                                 repeats=args.repeats, rows=rows,
                                 paper=_paper_rows()))
    return 0


if __name__ == "__main__":  # pragma: no cover
    import sys

    sys.exit(main(sys.argv[1:]))
