"""`jaxcuts bench tune`: the tuner's pick against the fastest point of a 5x5 grid, and its cost.

For each scene, in one process on the same scene object:

1. **The grid.** Lightcuts and the spatial method at every point of a K x K grid over the tuning
   box (`jaxcuts._tune.design_points`, ``gridK``: `grid_res` log-spaced over 10-120, `angle_deg`
   even over 2-40 degrees; the paper's default (40, 10) added) render in `--repeats` rounds,
   after one warm-up render of each method (the first render compiles; the others reuse its
   kernels), in which every configuration renders once, in an order shuffled per round
   (a change of load hits all of them). Times are medians of the rounds (``time_total_s``). Each
   configuration's counting statistics are kept (they do not depend on the round), which is what
   ``jaxcuts tune --calibrate`` fits the cost model to.
2. **The tuner.** ``jc.tune(scene)`` at the same size, warm, in `--tuner-repeats` rounds beside
   the renders that judge it: its pick, the grid's fastest point (from step 1), the defaults and
   Lightcuts, in an order shuffled per round. Its cost is the median tuning time over the
   default render's median; the pick, the fastest point, the defaults and Lightcuts are compared
   by their medians in these rounds (the grid's fastest point of step 1 is the minimum of many
   noisy medians, so it is timed again beside the pick).

``--grid-json FILE`` reuses the grids (and the tuner rows) of an earlier run for the scenes it
has; the JSON (``--out``) is written after every scene, so a run that dies keeps what it finished.
"""

from __future__ import annotations

import json
import random
import statistics
import time

from ._common import add_render_args, apply_quick, loaded_scenes, markdown_table, parser, write_results

COUNT_KEYS = ("points", "search_steps_mean", "search_steps_points_mean", "shadow_rays", "clusters",
              "passes", "initial_passes", "fallback_points", "cut_size_mean", "initial_cut_steps_total",
              "initial_cut_size_mean", "points_per_cluster_mean")


def _stats_row(stats: dict) -> dict:
    keep = {k: stats[k] for k in COUNT_KEYS if k in stats}
    keep.update({k: v for k, v in stats.items() if k.startswith("time_") and isinstance(v, float)})
    return keep


def _render(scene, cfg, seed: int):
    """The render of a configuration ``(method, grid_res, angle_deg)`` (Lightcuts: None, None)."""
    import jaxcuts as jc

    m, g, a = cfg
    return jc.render(scene, m, seed=seed, **({} if m == "lightcuts" else dict(grid_res=g, angle_deg=a)))


def measure_grid(scene, points, *, repeats: int, seed: int, log=print) -> list[dict]:
    """Lightcuts and the spatial method at `points` ``(m, 2)``: one row each (times of every round,
    their median, the counts)."""
    configs = [("lightcuts", None, None)] + [("spatial", int(g), float(a)) for g, a in points]

    t0 = time.perf_counter()
    for cfg in configs[:2]:  # warm-up: compilation (one render of each method compiles its kernels)
        _render(scene, cfg, seed)
    log(f"  {scene.name}: warm-up {time.perf_counter() - t0:.1f} s")
    times = {c: [] for c in configs}
    stats = {}
    rng = random.Random(seed)
    for r in range(repeats):
        order = list(configs)
        rng.shuffle(order)
        t0 = time.perf_counter()
        for cfg in order:
            res = _render(scene, cfg, seed)
            times[cfg].append(res.stats["time_total_s"])
            stats[cfg] = _stats_row(res.stats)
        log(f"  {scene.name}: round {r + 1}/{repeats} {time.perf_counter() - t0:.1f} s")
    rows = []
    for cfg in configs:
        m, g, a = cfg
        rows.append(dict(scene=scene.name, method=m, grid_res=g, angle_deg=a, times=times[cfg],
                         time_s=statistics.median(times[cfg]), stats=stats[cfg]))
    return rows


def measure_tuner(scene, grid: list[dict], *, repeats: int, seed: int, log=print) -> dict:
    """``jc.tune`` and, side by side with it in `repeats` rounds (warm, shuffled), the renders
    that judge its pick: the pick, the grid's fastest point, the defaults and Lightcuts."""
    import jaxcuts as jc
    from .._tune import DEFAULT_PARAMS

    w, h = scene.camera.width, scene.camera.height
    res = jc.tune(scene, width=w, height=h, seed=seed)  # warm-up
    sp = [r for r in grid if r["method"] == "spatial"]
    best = min(sp, key=lambda r: r["time_s"])
    configs = [("lightcuts", None, None)] + list(dict.fromkeys(
        [("spatial", res.grid_res, res.angle_deg), ("spatial", best["grid_res"], best["angle_deg"]),
         ("spatial", *DEFAULT_PARAMS)]))
    times = {c: [] for c in configs}
    t_tune = []
    rng = random.Random(seed + 1)
    for _ in range(repeats):
        order = ["tune"] + list(configs)
        rng.shuffle(order)
        for cfg in order:
            if cfg == "tune":
                t0 = time.perf_counter()
                res = jc.tune(scene, width=w, height=h, seed=seed)
                t_tune.append(time.perf_counter() - t0)
                continue
            times[cfg].append(_render(scene, cfg, seed).stats["time_total_s"])
    med = {c: statistics.median(v) for c, v in times.items()}
    pick = med[("spatial", res.grid_res, res.angle_deg)]
    fastest = med[("spatial", best["grid_res"], best["angle_deg"])]
    default = med[("spatial", *DEFAULT_PARAMS)]
    lc = med[("lightcuts", None, None)]
    out = dict(scene=scene.name, tune_times=t_tune, tune_s=statistics.median(t_tune), grid_res=res.grid_res,
               angle_deg=res.angle_deg, method=res.method, pick_s=pick, best_s=fastest, default_s=default,
               lightcuts_s=lc, best=[best["grid_res"], best["angle_deg"]],
               times={f"{m} {g} {a}": v for (m, g, a), v in times.items()}, result=res.to_dict())
    log(f"  {scene.name}: tune {out['tune_s']:.2f} s = {out['tune_s'] / default:.2f} default renders; "
        f"pick ({res.grid_res}, {res.angle_deg:g}) {pick:.2f} s, fastest ({best['grid_res']}, "
        f"{best['angle_deg']:g}) {fastest:.2f} s, default {default:.2f} s, Lightcuts {lc:.2f} s: {res.method}")
    return out


def summary(scene: str, grid: list[dict], tuner: dict | None) -> dict:
    """One check-table row: the grid's fastest point, the defaults, Lightcuts, and the pick (with
    the tuner, all from its side-by-side rounds)."""
    from .._tune import DEFAULT_PARAMS

    lc = next(r for r in grid if r["method"] == "lightcuts")
    sp = [r for r in grid if r["method"] == "spatial"]
    best = min(sp, key=lambda r: r["time_s"])
    default = next(r for r in sp if (r["grid_res"], r["angle_deg"]) == tuple(DEFAULT_PARAMS))
    row = dict(scene=scene, lightcuts_s=lc["time_s"], best=f"({best['grid_res']}, {best['angle_deg']:g})",
               best_s=best["time_s"], default_s=default["time_s"], best_over_lc=lc["time_s"] / best["time_s"],
               grid_spread=max(r["time_s"] for r in sp) / best["time_s"])
    if tuner:
        row.update(pick=f"({tuner['grid_res']}, {tuner['angle_deg']:g})", method=tuner["method"],
                   cost_renders=tuner["tune_s"] / tuner["default_s"], tune_s=tuner["tune_s"],
                   pick_s=tuner["pick_s"], best_s=tuner["best_s"], default_s=tuner["default_s"],
                   lightcuts_s=tuner["lightcuts_s"])
        row.update(pick_over_best=row["pick_s"] / row["best_s"], pick_over_default=row["pick_s"] / row["default_s"],
                   pick_over_lc=row["pick_s"] / row["lightcuts_s"])
        chosen = row["lightcuts_s"] if tuner["method"] == "lightcuts" else row["pick_s"]
        row["chosen_over_fastest"] = chosen / min(row["best_s"], row["lightcuts_s"])
    return row


COLUMNS = [("scene", "scene", ""), ("cost_renders", "tuning cost (default renders)", ".2f"),
           ("pick", "pick", ""), ("pick_s", "pick s", ".2f"), ("best", "grid's fastest", ""),
           ("best_s", "its s", ".2f"), ("pick_over_best", "pick / fastest", ".3f"),
           ("default_s", "default s", ".2f"), ("pick_over_default", "pick / default", ".3f"),
           ("lightcuts_s", "Lightcuts s", ".2f"), ("pick_over_lc", "pick / Lightcuts", ".3f"),
           ("method", "method", ""), ("chosen_over_fastest", "chosen / fastest of all", ".3f"),
           ("grid_spread", "grid's slowest / fastest", ".2f")]


def main(argv=None) -> int:
    from .._parallel import default_part_threads
    from .._tune import DEFAULT_PARAMS, design_points

    p = parser("tune", __doc__.splitlines()[0])
    add_render_args(p, quick_pixels=0, repeats=2)
    p.set_defaults(width=320, height=240, scenes=["study", "pavilion", "cornell", "temple", "conference",
                                                  "market", "hall"])
    p.add_argument("--levels", type=int, default=5, help="grid levels per parameter (default 5: 5x5)")
    p.add_argument("--grid-json", help="reuse the grids (and tuner rows) of this earlier --out")
    p.add_argument("--no-tuner", action="store_true", help="measure the grids only")
    p.add_argument("--tuner-repeats", type=int, default=3,
                   help="rounds of the tuner beside its judges: the pick, the grid's fastest, the defaults, "
                        "Lightcuts (default 3)")
    args = apply_quick(p.parse_args(argv))
    points = design_points(f"grid{args.levels}")
    if not any((int(g), float(a)) == DEFAULT_PARAMS for g, a in points):
        points = [tuple(x) for x in points] + [DEFAULT_PARAMS]
    old = json.load(open(args.grid_json)) if args.grid_json else {}
    grids = dict(old.get("grids", {}))
    tuners = dict(old.get("tuners", {}))
    rows = []
    key = f"{args.width}x{args.height}"

    def save():
        # the threads of the renders' parts: 1 where the default render runs on worker processes
        write_results(args.out, dict(benchmark="tune", threads=default_part_threads(args.width * args.height, "spatial"),
                                     width=args.width, height=args.height, repeats=args.repeats,
                                     levels=args.levels, grids=grids, tuners=tuners, rows=rows))

    for scene in loaded_scenes(args):
        name = f"{scene.name} {key}"
        if name not in grids:
            grids[name] = measure_grid(scene, points, repeats=args.repeats, seed=args.seed,
                                       log=lambda m: print(m, flush=True))
            save()
        if not args.no_tuner and name not in tuners:
            tuners[name] = measure_tuner(scene, grids[name], repeats=args.tuner_repeats, seed=args.seed,
                                         log=lambda m: print(m, flush=True))
        rows.append(summary(name, grids[name], tuners.get(name)))
        save()
        print(markdown_table(rows[-1:], COLUMNS), flush=True)
    print()
    print(markdown_table(rows, COLUMNS))
    return 0


if __name__ == "__main__":  # pragma: no cover
    import sys

    sys.exit(main(sys.argv[1:]))
