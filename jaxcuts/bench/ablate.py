"""`jaxcuts bench ablate`: variants of the spatial method against Lightcuts, in wall time.

For each scene, Lightcuts (at its defaults) and each variant of the spatial method (a named set of
its options on top of the defaults: `grid_res`, `angle_deg`, or a common option such as
`error_ratio`, which then differs from Lightcuts') are rendered in one process on the same scene
object: one warm-up render each (compilation), then `--repeats` rounds in which every
configuration renders once, in turn, so that a change of machine load hits all of them. Times are
medians of the rounds (``time_total_s``); ``a/b`` is Lightcuts' median over the variant's.
Accuracy (``--pixels`` > 0): mean and p95 relative luminance error against the exact sum on the
same sampled hit pixels for every configuration. (The search's own mechanisms were measured this
way while they were options, and fixed where they paid: docs/experiments.md.)

Variants are given as ``NAME:key=value,key=value`` (``default`` alone: the defaults), e.g.
``--variants default g20:grid_res=20 a20:angle_deg=20``. A variant with
``count_over_split=true`` also reports its over-split (nodes a point, the statistic
``over_split_mean``); that count runs inside its timed render, so compare such variants' times
only with each other. ``--stages`` also prints every configuration's stage times (the medians
of the rounds: search, visibility, shading, overhead, coarsen, initial cuts, grid, clustering,
camera, image, total), the spatial method's fixed costs beside Lightcuts' search.
"""

from __future__ import annotations

import ast
import statistics
import time

from ._common import (add_render_args, apply_quick, error_stats, loaded_scenes, markdown_table, parser,
                      sample_pixels, write_results)


def parse_variant(text: str) -> tuple[str, dict]:
    """``"name:a=1,b=false"`` -> ``("name", {"a": 1, "b": False})``; values are Python literals
    (``true``/``false``/``none`` also accepted), anything else stays a string."""
    name, _, rest = text.partition(":")
    opts = {}
    for item in filter(None, rest.split(",")):
        key, eq, val = item.partition("=")
        if not eq:
            raise SystemExit(f"jaxcuts bench ablate: variant {text!r}: {item!r} is not key=value")
        low = val.strip().lower()
        if low in ("true", "false", "none"):
            opts[key.strip()] = {"true": True, "false": False, "none": None}[low]
            continue
        try:
            opts[key.strip()] = ast.literal_eval(val.strip())
        except (ValueError, SyntaxError):
            opts[key.strip()] = val.strip()
    return name, opts


def measure_scene(scene, variants: list[tuple[str, dict]], *, repeats: int = 3, pixels: int = 0,
                  seed: int = 0, log=print) -> list[dict]:
    """Rows (Lightcuts first, then every variant) for one scene."""
    import jaxcuts as jc

    configs = [("lightcuts", "lightcuts", {})] + [(n, "spatial", o) for n, o in variants]
    times: dict[str, list[float]] = {n: [] for n, _, _ in configs}
    stage_runs: dict[str, list[dict]] = {n: [] for n, _, _ in configs}
    last = {}
    for n, m, o in configs:  # warm-up: compile
        t0 = time.perf_counter()
        last[n] = jc.render(scene, m, seed=seed, **o)
        log(f"  {scene.name}: {n} warm-up {time.perf_counter() - t0:.1f} s")
    for r in range(repeats):
        for n, m, o in configs:
            last[n] = jc.render(scene, m, seed=seed, **o)
            times[n].append(last[n].stats["time_total_s"])
            stage_runs[n].append({k: v for k, v in last[n].stats.items() if k.startswith("time_")})
        log(f"  {scene.name}: round {r + 1}/{repeats}: "
            + ", ".join(f"{n} {times[n][-1]:.2f}" for n, _, _ in configs))
    exact = px = None
    if pixels > 0:
        px = sample_pixels(last["lightcuts"].gbuffer, pixels, seed)
        exact = jc.render(scene, "exact", pixels=px).pixel_values
    a = statistics.median(times["lightcuts"]) if repeats else last["lightcuts"].stats["time_total_s"]
    rows = []
    for n, m, o in configs:
        res = last[n]
        t = statistics.median(times[n]) if repeats else res.stats["time_total_s"]
        row = dict(scene=scene.name, resolution=f"{scene.camera.width}x{scene.camera.height}",
                   variant=n, options=o, time_s=t, times=times[n], a_over_b=a / t,
                   steps=res.stats["search_steps_mean"], cut=res.stats["cut_size_mean"],
                   clusters=res.stats.get("clusters"), over_split=res.stats.get("over_split_mean"),
                   stages=_median_stages(stage_runs[n]) if repeats else
                   {k: v for k, v in res.stats.items() if k.startswith("time_")})
        if exact is not None:
            e = error_stats(res.image.reshape(-1, 3)[px], exact)
            row.update(err=e.get("err_mean"), p95=e.get("err_p95"))
        rows.append(row)
    return rows


def _median_stages(runs: list[dict]) -> dict:
    """Each ``time_*`` statistic's median over the rounds (a stage a round lacks counts 0)."""
    keys = sorted({k for r in runs for k in r})
    return {k: statistics.median(r.get(k, 0.0) for r in runs) for k in keys}


# the stages of a render (docs/design.md §3-4), seconds: `--stages` prints them beside Lightcuts'
STAGES = [("time_search_s", "search"), ("time_visibility_s", "visibility"), ("time_shading_s", "shading"),
          ("time_overhead_s", "overhead"), ("time_coarsen_s", "coarsen"), ("time_initial_cuts_s", "initial cuts"),
          ("time_grid_s", "grid"), ("time_clustering_s", "clustering"), ("time_camera_s", "camera"),
          ("time_image_s", "image"), ("time_total_s", "total")]


def stage_rows(rows: list[dict]) -> list[dict]:
    """One row per configuration with its median stage times (`STAGES`)."""
    return [dict(scene=r["scene"], resolution=r["resolution"], variant=r["variant"],
                 **{name: r["stages"].get(key) for key, name in STAGES}) for r in rows]


STAGE_COLUMNS = [("scene", "scene", ""), ("resolution", "size", ""), ("variant", "variant", "")] + [
    (name, f"{name} s", ".3f") for _, name in STAGES]


COLUMNS = [("scene", "scene", ""), ("resolution", "size", ""), ("variant", "variant", ""),
           ("time_s", "s (median)", ".3f"), ("a_over_b", "LC s / s", ".3f"), ("steps", "steps", ".1f"),
           ("cut", "cut", ".1f"), ("over_split", "over-split", ".2f"), ("err", "err", ".2%"),
           ("p95", "p95", ".2%")]


def main(argv=None) -> int:
    p = parser("ablate", __doc__.splitlines()[0])
    add_render_args(p, quick_pixels=0, repeats=3)
    p.set_defaults(pixels=0)
    p.add_argument("--variants", nargs="+", default=["default"],
                   help="spatial variants NAME[:key=value,...] (default: the defaults)")
    p.add_argument("--stages", action="store_true",
                   help="also print each configuration's stage times (medians of the rounds)")
    args = apply_quick(p.parse_args(argv))
    variants = [parse_variant(v) for v in args.variants]
    rows = []
    for scene in loaded_scenes(args):
        rows += measure_scene(scene, variants, repeats=args.repeats, pixels=args.pixels, seed=args.seed,
                              log=lambda m: print(m, flush=True))
        print(markdown_table([r for r in rows if r["scene"] == scene.name], COLUMNS), flush=True)
    print()
    print(markdown_table(rows, COLUMNS))
    if args.stages:
        print()
        print(markdown_table(stage_rows(rows), STAGE_COLUMNS))
    write_results(args.out, dict(benchmark="ablate", width=args.width, height=args.height,
                                 repeats=args.repeats, variants=args.variants, rows=rows))
    return 0


if __name__ == "__main__":  # pragma: no cover
    import sys

    sys.exit(main(sys.argv[1:]))
