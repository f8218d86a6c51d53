"""Choosing the spatial method's `grid_res` and `angle_deg` for a scene, and whether to use the
method at all (docs/design.md §10).

`tune` ranks the points of a K x K grid over the tuning box (`design_points`: `grid_res`
log-spaced over 10-120, `angle_deg` even over 2-40 degrees, the paper's (40, 10) added) without
rendering them:

1. **Count** every setting's work with `jaxcuts._spatial.probe`: its clusters, samples, later
   and fallback points exactly (the clustering of all the points is milliseconds), its search
   steps and shadow rays a point from the method's own stages run on a sample of its clusters
   (all settings' samples in the same search calls), and Lightcuts' steps and rays a point from
   searches at uniform points.
2. **Price** the counts with a `CostModel`: microseconds a search step (the spatial method's and
   Lightcuts'), a shadow ray, a searched cluster, a later point (its local meet), a shading
   point of the spatial method (its stages beyond Lightcuts' whatever the setting) and a shading
   point of any method. The prices are fitted once per machine to the renders of
   ``jaxcuts bench tune`` (`calibrate_cost_model`: least squares of the relative errors with
   `optimistix`, the prices kept non-negative, a speed per scene that scales all its prices
   alike, since a glossy scene's steps cost more than a diffuse one's), one model per thread
   count of a render: `COST_MODEL` (one thread) and `COST_MODEL_THREADED` are the development
   machine's, ``jaxcuts tune --calibrate`` keeps a machine's own (`machine_cost_model`).
3. **Choose** the cheapest setting, and the method: ``"spatial"`` when that setting's predicted
   time is below Lightcuts' by more than `MARGIN` (a scene's speed cancels in the ratio), else
   ``"lightcuts"``, with the best spatial setting still returned.

The whole tuning costs the camera rays, the clustering of every setting and the probe's
searches: under two renders at the size asked for (docs/benchmarks.md, *Tuning*). The optimum
depends on the shading points per cell, so tune at the size you will render at.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from typing import Callable

import numpy as np

from ._spatial.method import PAPER_GRID_RES, SpatialOptions

GRID_RES_RANGE = (10, 120)
ANGLE_RANGE = (2.0, 40.0)
# the paper's setting (a render's default from 320x240 and 16,384 lights up)
DEFAULT_PARAMS = (PAPER_GRID_RES, SpatialOptions.angle_deg)
#: grid levels per parameter of the candidates (5: the 5x5 grid of docs/benchmarks.md)
LEVELS = 5
#: the spatial method is chosen only when predicted faster than Lightcuts by more than this share
#: (docs/benchmarks.md, *Tuning*: the model's error on the difference)
MARGIN = 0.05


# --------------------------------------------------------------------------------------------
# The cost model
# --------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class CostModel:
    """Microseconds a search step of the spatial method (`step_us`) and of Lightcuts
    (`lightcuts_step_us`: its searches from the roots run more passes on smaller frontiers), a
    shadow ray (`ray_us`), a searched cluster (`cluster_us`), a later point (`later_us`: its local
    meet and start), a shading point of the spatial method (`point_us`: its stages beyond
    Lightcuts' at any setting) and a shading point of any method (`base_us`: shading, the
    search's bookkeeping).

    The prices are those of the calibration scenes' mean speed: a scene's own speed (its
    materials, its tree) scales all of them alike (`calibrate_cost_model`), so a model ranks the
    settings of a scene and gives the ratio of two methods' times on it, not its seconds.
    """

    step_us: float
    lightcuts_step_us: float
    ray_us: float
    cluster_us: float
    later_us: float
    point_us: float
    base_us: float
    note: str = ""

    def spatial(self, c) -> float:
        """Seconds (at the calibration's speed) of a spatial render with counts `c` (a
        `jaxcuts._spatial.ProbeSetting`, or any object with ``points, steps, rays, clusters,
        later``)."""
        return 1e-6 * (c.points * (self.step_us * c.steps + self.ray_us * c.rays + self.point_us
                                   + self.base_us)
                       + self.cluster_us * c.clusters + self.later_us * c.later)

    def lightcuts(self, points: int, steps: float, rays: float) -> float:
        """Seconds (at the calibration's speed) of a Lightcuts render of `points` with `steps` and
        `rays` a point."""
        return 1e-6 * points * (self.lightcuts_step_us * steps + self.ray_us * rays + self.base_us)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


#: Fitted by ``jaxcuts tune --calibrate tune.json`` (`calibrate_cost_model`) to the 5x5 grids of
#: ``jaxcuts bench tune --no-tuner --scenes study pavilion cornell temple conference --width 320
#: --height 240 --repeats 2 --out tune.json`` (commit 29ddc3d, one core a render, the other busy
#: with the same benchmark on other scenes): 135 renders, mean relative error of a render's time
#: 2.7 % (at most 14.6 %). The hall, the market and every 640x480 render were left out of the fit,
#: to check it on scenes and a size it has not seen (docs/benchmarks.md, *Tuning*). The spatial
#: method's per-point price and the common one came out 0: what the spatial method costs beyond
#: Lightcuts' is in its clusters and its later points.
COST_MODEL = CostModel(step_us=0.187, lightcuts_step_us=0.174, ray_us=0.0973, cluster_us=91.3, later_us=7.31,
                       point_us=0.0, base_us=0.0,
                       note="fitted to 135 renders at 320x240 of conference, cornell, pavilion, study, temple "
                            "(the development machine, one core a render)")


#: The same fit to threaded renders, the default here (both cores of the development machine, no
#: `JAXCUTS_THREADS`): ``jaxcuts bench tune --no-tuner --scenes study pavilion cornell temple``
#: at 320x240 and ``--scenes study pavilion cornell --width 160 --height 120`` (commit after
#: 787989d, 189 renders), mean relative error of a render's time 5.4 % (at most 20.7 %: threaded
#: renders vary more). A step costs half its one-core price, a searched cluster more (its
#: host-side stages do not thread), a spatial shading point 3.3 us.
COST_MODEL_THREADED = CostModel(step_us=0.0835, lightcuts_step_us=0.0930, ray_us=0.117, cluster_us=153.0,
                                later_us=3.57, point_us=3.33, base_us=0.0,
                                note="fitted to 189 threaded renders (2 cores) at 320x240 and 160x120 of "
                                     "cornell, pavilion, study, temple (the development machine)")


def cost_model_path(threads: int | None = None):
    """Where ``jaxcuts tune --calibrate`` keeps this machine's model for renders of `threads`
    threads (default: a render's here, `jaxcuts._config.env_threads`): a machine's prices differ
    between one thread and many (Lightcuts' kernels gain more from XLA's threads than the spatial
    method's host stages do), so a model belongs to a thread count:
    ``cache_dir()/cost_model_<threads>.json``."""
    from ._config import cache_dir, env_threads

    return cache_dir() / f"cost_model_{threads or env_threads()}.json"


def machine_cost_model(threads: int | None = None) -> CostModel:
    """This machine's calibrated model for `threads` (`cost_model_path`) when there is one, else
    the shipped one: `COST_MODEL` for one thread, `COST_MODEL_THREADED` for more."""
    from ._config import env_threads

    threads = threads or env_threads()
    try:
        d = json.loads(cost_model_path(threads).read_text())
        return CostModel(**{f.name: d[f.name] for f in dataclasses.fields(CostModel) if f.name in d})
    except (OSError, ValueError, TypeError, KeyError):
        return COST_MODEL if threads == 1 else COST_MODEL_THREADED


def method_seconds(stats: dict) -> float:
    """Wall time of the method itself: the total minus camera rays, the Embree build, compilation
    and the (diagnostic) over-split count."""
    t = float(stats.get("time_total_s", 0.0))
    for key in ("time_camera_s", "time_embree_build_s", "compile_s", "initial_compile_s",
                "time_over_split_s"):
        t -= float(stats.get(key, 0.0))
    return max(t, 0.0)


# --------------------------------------------------------------------------------------------
# The candidates
# --------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Box:
    """The tuning box: `grid_res` in ``[g_lo, g_hi]`` (log scale), `angle_deg` in ``[a_lo, a_hi]``."""

    g_lo: float = GRID_RES_RANGE[0]
    g_hi: float = GRID_RES_RANGE[1]
    a_lo: float = ANGLE_RANGE[0]
    a_hi: float = ANGLE_RANGE[1]

    def __post_init__(self):
        if not (0 < self.g_lo < self.g_hi and 0 <= self.a_lo < self.a_hi <= 180):
            raise ValueError(f"box: need 0 < grid_res lo < hi and 0 <= angle lo < hi <= 180, got {self}")


def design_points(design: str = f"grid{LEVELS}", *, box: Box | None = None) -> np.ndarray:
    """The candidates ``(m, 2)`` = (grid_res (int), angle_deg) of a ``"gridK"`` design: K levels
    of `grid_res` log-spaced over the box and K of `angle_deg` evenly, `grid_res` rounded to an
    integer and `angle_deg` to half a degree, duplicates dropped."""
    box = box or Box()
    if not design.startswith("grid"):
        raise ValueError(f"design: expected 'gridK' (e.g. grid5), got {design!r}")
    try:
        k = int(design[4:] or LEVELS)
    except ValueError:
        raise ValueError(f"design: unknown design {design!r}") from None
    if k < 2:
        raise ValueError("design: a grid needs at least 2 levels")
    s = np.linspace(0, 1, k)
    g = np.exp(math.log(box.g_lo) + s * (math.log(box.g_hi) - math.log(box.g_lo)))
    a = box.a_lo + s * (box.a_hi - box.a_lo)
    pts = np.stack(np.meshgrid(np.round(g), np.round(a * 2) / 2, indexing="ij"), -1).reshape(-1, 2)
    _, first = np.unique(pts, axis=0, return_index=True)
    return pts[np.sort(first)]


# --------------------------------------------------------------------------------------------
# Calibration
# --------------------------------------------------------------------------------------------

def _fit_scaled(a: np.ndarray, b: np.ndarray, groups: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least squares of the relative residuals ``(s[groups] * (a @ w) - b) / b`` with ``w >= 0``
    (``w = z**2``) and a speed ``s = exp(l)`` a group (the logs summing to zero), by
    `optimistix.least_squares` (Levenberg-Marquardt), the columns scaled to unit norm.
    **Returns:** ``(w, s)``."""
    import jax.numpy as jnp
    import optimistix as optx

    scale = np.maximum(np.linalg.norm(a / b[:, None], axis=0), 1e-30)
    g = int(groups.max()) + 1
    an = jnp.asarray(a / scale / b[:, None], jnp.float32)  # rows over b: relative residuals
    gi = jnp.asarray(groups)

    def residual(theta, _):
        z, lg = theta
        lg = lg - jnp.mean(lg)
        return jnp.exp(lg)[gi] * (an @ (z * z)) - 1.0

    z0 = jnp.full(a.shape[1], 1.0, jnp.float32)
    sol = optx.least_squares(residual, optx.LevenbergMarquardt(rtol=1e-8, atol=1e-10),
                             (z0, jnp.zeros(g, jnp.float32)), max_steps=4000, throw=False)
    z, lg = (np.asarray(x, np.float64) for x in sol.value)
    return z * z / scale, np.exp(lg - lg.mean())


def calibration_rows(grids: dict, *, scenes_dir=None, log=None) -> list[dict]:
    """The fit's rows from ``jaxcuts bench tune``'s ``grids`` (``{"scene WxH": rows}``): each
    configuration's median time and its counts (the steps and rays its render reported; the
    searched clusters and later points from its clustering, recomputed exactly)."""
    from .bench._common import scene_path
    from ._loader import load_scene
    from ._spatial.probe import setting_counts

    out = []
    for key, rows in grids.items():
        name, size = key.rsplit(" ", 1)
        w, h = (int(x) for x in size.split("x"))
        scene = load_scene(scene_path(name), width=w, height=h)
        pts = _points(scene)[0]
        if log:
            log(f"  {key}: {len(pts)} points")
        for r in rows:
            st = r["stats"]
            p = int(st["points"])
            steps = float(st["search_steps_mean"]) * p
            row = dict(scene=key, method=r["method"], grid_res=r["grid_res"], angle_deg=r["angle_deg"],
                       seconds=float(r["time_s"]), points=p, steps=0.0, lightcuts_steps=steps,
                       rays=float(st["shadow_rays"]), clusters=0, later=0, spatial_points=0)
            if r["method"] == "spatial":
                c = setting_counts(pts, scene.material_table, scene.bbox, r["grid_res"], r["angle_deg"])
                row.update(steps=steps, lightcuts_steps=0.0, clusters=c["clusters"], later=c["later"],
                           spatial_points=p)
            out.append(row)
    return out


COLUMNS = ("steps", "lightcuts_steps", "rays", "clusters", "later", "spatial_points", "points")


def calibrate_cost_model(rows: list[dict]) -> tuple[CostModel, dict]:
    """Fit `CostModel`'s prices to `calibration_rows`, with a speed a scene and size that scales
    all its prices alike (`_fit_scaled`). **Returns:** ``(model, report)``: the fit's relative
    error of each time (mean, max) and the speeds."""
    a = np.array([[r[c] for c in COLUMNS] for r in rows], np.float64) * 1e-6
    b = np.array([r["seconds"] for r in rows], np.float64)
    keys = sorted({r["scene"] for r in rows})
    groups = np.array([keys.index(r["scene"]) for r in rows])
    w, speed = _fit_scaled(a, b, groups)
    pred = speed[groups] * (a @ w)
    model = CostModel(step_us=float(w[0]), lightcuts_step_us=float(w[1]), ray_us=float(w[2]),
                      cluster_us=float(w[3]), later_us=float(w[4]), point_us=float(w[5]),
                      base_us=float(w[6]), note=f"fitted to {len(rows)} renders of {', '.join(keys)}")
    rel = np.abs(pred - b) / b
    report = dict(rows=len(rows), scenes=keys, speeds=dict(zip(keys, speed.tolist())),
                  time_error_mean=float(rel.mean()), time_error_max=float(rel.max()),
                  predicted=pred.tolist())
    return model, report


# --------------------------------------------------------------------------------------------
# The tuner
# --------------------------------------------------------------------------------------------

def _points(scene, seed: int = 0, spp: int = 1):
    """The scene's shading points at its camera, as a render at `spp` shades them, and the camera
    rays' seconds."""
    from ._render import _shaded_points, gbuffer

    cam = scene.camera
    _, pts, hit, seconds = gbuffer(scene, spp=spp, seed=seed)
    return _shaded_points(pts, hit, None, cam.height, cam.width)[1], seconds


@dataclasses.dataclass
class TuneResult:
    """The outcome of `tune`.

    - `method`: ``"spatial"`` or ``"lightcuts"`` (the spatial method's best setting is not
      predicted faster than Lightcuts by more than `MARGIN`).
    - `grid_res`, `angle_deg`: the spatial method's best setting (also when `method` is Lightcuts).
    - `predicted_seconds`: that setting's predicted method time; `lightcuts_seconds`,
      `default_seconds`: Lightcuts' and the paper's (40, 10) (a render's default from 320x240
      and 16,384 lights up, `jaxcuts._spatial.method.default_grid_res`); all in the model's units (what
      the methods cost beyond what every render pays alike).
    - `settings`: one dict per candidate: grid_res, angle_deg, predicted seconds and the probe's
      counts (steps and rays a point, clusters, samples, later and fallback points, anchors).
    - `lightcuts`: Lightcuts' steps and rays a point.
    - `cost_model`, `probe_stats` (the probe's searches), `width`, `height`, `scene`, `seconds`
      (the whole tuning's wall time).
    """

    method: str
    grid_res: int
    angle_deg: float
    predicted_seconds: float
    lightcuts_seconds: float
    default_seconds: float
    settings: list
    lightcuts: dict
    cost_model: CostModel
    probe_stats: dict
    width: int
    height: int
    scene: str
    seconds: float

    def to_dict(self) -> dict:
        """A JSON-able summary (what ``jaxcuts tune`` prints)."""
        return dict(scene=self.scene, width=self.width, height=self.height, method=self.method,
                    grid_res=int(self.grid_res), angle_deg=float(self.angle_deg),
                    predicted_seconds=self.predicted_seconds, lightcuts_seconds=self.lightcuts_seconds,
                    default=dict(grid_res=DEFAULT_PARAMS[0], angle_deg=DEFAULT_PARAMS[1],
                                 predicted_seconds=self.default_seconds),
                    margin=MARGIN, settings=self.settings, lightcuts=self.lightcuts,
                    cost_model=self.cost_model.to_dict(), probe=self.probe_stats, seconds=self.seconds)


def tune(scene, *, width: int | None = None, height: int | None = None, levels: int = LEVELS,
         grid_res_range=GRID_RES_RANGE, angle_range=ANGLE_RANGE, seed: int = 0, spp: int = 1,
         error_ratio: float = 0.02, max_cut: int = 1000, cost_model: CostModel | None = None,
         progress: Callable[[str], None] | None = None) -> TuneResult:
    """Choose `grid_res`, `angle_deg` and the method for `scene` (module docstring).

    **Arguments:**

    - `scene`; `width`, `height`: the size you will render at (None: the scene camera's).
    - `levels`: candidates a parameter (the K of the K x K grid); `grid_res_range`, `angle_range`.
    - `seed`, `spp`, `error_ratio`, `max_cut`: as for `jaxcuts.render` (camera samples make
      shading points as pixels do: tune with the `spp` you render with).
    - `cost_model`: a `CostModel` (default: this machine's calibrated one, `machine_cost_model`,
      for the threads a default render's parts search with, `jaxcuts._parallel.default_part_threads`).
    - `progress`: a callable receiving a line per stage.

    **Returns:** a `TuneResult`.
    """
    from ._embree import LightVisibility, tracer_for
    from ._scene import SceneError
    from ._spatial.probe import probe
    from ._tree import tree_for

    t0 = time.perf_counter()
    try:
        box = Box(float(grid_res_range[0]), float(grid_res_range[1]), float(angle_range[0]),
                  float(angle_range[1]))
        pts = design_points(f"grid{int(levels)}", box=box)
    except (ValueError, TypeError, IndexError) as e:
        raise SceneError(f"tune: {e}") from None
    if box.g_lo < 1 or box.g_hi > 4096:
        raise SceneError(f"tune: grid_res range must lie in [1, 4096], got {grid_res_range}")
    if scene.camera is None:
        raise SceneError("tune: the scene has no camera")
    if not len(scene.lights):
        raise SceneError("tune: the scene has no lights")
    if width is not None or height is not None:
        scene = scene.with_camera(scene.camera.with_resolution(width, height))
    cands = [(int(g), float(a)) for g, a in pts]
    if DEFAULT_PARAMS not in cands:
        cands.append(DEFAULT_PARAMS)
    if isinstance(spp, bool) or not isinstance(spp, int) or spp < 1:
        raise SceneError(f"tune: spp must be a positive integer, got {spp!r}")
    points, _ = _points(scene, seed, spp)
    if not len(points):
        raise SceneError("tune: the camera sees nothing at this size")
    from ._parallel import default_part_threads

    # priced at the threads the render's parts will have (worker processes: one each)
    model = cost_model or machine_cost_model(default_part_threads(len(points)))
    tree = tree_for(scene, seed)
    visibility = LightVisibility(tracer_for(scene), scene.lights)
    if progress:
        progress(f"probe: {len(cands)} settings, {len(points)} points")
    pr = probe(tree, scene.lights, points, scene.material_table, visibility, scene.bbox, cands,
               error_ratio=error_ratio, max_cut=max_cut, seed=seed)
    rows = []
    for c in pr.settings:
        row = dataclasses.asdict(c)
        row["predicted_seconds"] = model.spatial(c)
        rows.append(row)
    lc_s = model.lightcuts(len(points), pr.lightcuts_steps, pr.lightcuts_rays)
    inside = [r for r in rows if box.g_lo <= r["grid_res"] <= box.g_hi and box.a_lo <= r["angle_deg"] <= box.a_hi]
    best = min(inside, key=lambda r: r["predicted_seconds"])  # the defaults compete when in the box
    default = next(r for r in rows if (r["grid_res"], r["angle_deg"]) == DEFAULT_PARAMS)
    method = "spatial" if best["predicted_seconds"] < (1 - MARGIN) * lc_s else "lightcuts"
    if progress:
        progress(f"best spatial setting ({best['grid_res']}, {best['angle_deg']:g}): "
                 f"{best['predicted_seconds']:.3f} s predicted, Lightcuts {lc_s:.3f} s: {method}")
    return TuneResult(method=method, grid_res=int(best["grid_res"]), angle_deg=float(best["angle_deg"]),
                      predicted_seconds=float(best["predicted_seconds"]), lightcuts_seconds=float(lc_s),
                      default_seconds=float(default["predicted_seconds"]), settings=rows,
                      lightcuts=dict(steps=pr.lightcuts_steps, rays=pr.lightcuts_rays,
                                     points=pr.lightcuts_points),
                      cost_model=model, probe_stats=pr.stats, width=int(scene.camera.width),
                      height=int(scene.camera.height), scene=str(getattr(scene, "name", "scene")),
                      seconds=time.perf_counter() - t0)


# --------------------------------------------------------------------------------------------
# Command line: jaxcuts tune SCENE, jaxcuts tune --calibrate BENCH.json
# --------------------------------------------------------------------------------------------

def cli_setup(parser) -> None:
    """Add the arguments of ``jaxcuts tune`` to an argparse (sub)parser."""
    parser.add_argument("scene", nargs="?", help="scene file (TOML or Mitsuba 3 XML)")
    parser.add_argument("--width", type=int, help="width you will render at (default: the scene's)")
    parser.add_argument("--height", type=int, help="height you will render at (default: the scene's)")
    parser.add_argument("--levels", type=int, default=LEVELS,
                        help=f"candidates a parameter, a K x K grid (default {LEVELS})")
    parser.add_argument("--grid-res-range", type=float, nargs=2, default=GRID_RES_RANGE, metavar=("LO", "HI"))
    parser.add_argument("--angle-range", type=float, nargs=2, default=ANGLE_RANGE, metavar=("LO", "HI"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--spp", type=int, default=1, help="camera samples a pixel you render with (default 1)")
    parser.add_argument("--error-ratio", type=float, default=0.02)
    parser.add_argument("--max-cut", type=int, default=1000)
    parser.add_argument("--calibrate", nargs="+", metavar="BENCH_JSON",
                        help="fit this machine's cost model to `jaxcuts bench tune --out` files and keep it "
                             "(instead of tuning a scene)")
    parser.add_argument("-o", "--output", help="also write the JSON to this file")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress lines on stderr")


def cli_main(args) -> int:
    """Run ``jaxcuts tune`` with parsed `args`; prints the `TuneResult` (or the calibrated model)
    as JSON. Returns 0."""
    import os
    import sys

    from ._config import env_threads
    from ._io import write_json
    from ._loader import load_scene
    from ._scene import SceneError

    report = None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    if args.calibrate:
        grids = {}
        threads = None  # the files' threads a render part (a model belongs to one)
        for path in args.calibrate:
            try:
                d = json.loads(open(path).read())
                grids.update(d["grids"])
            except (OSError, ValueError, KeyError) as e:
                raise SceneError(f"--calibrate: {path}: not a `jaxcuts bench tune` result ({e})") from None
            t = int(d.get("threads", env_threads()))
            if threads is not None and t != threads:
                raise SceneError(f"--calibrate: {path} was measured with {t} threads a render, "
                                 f"{args.calibrate[0]} with {threads} (fit one model at a time)")
            threads = t
        model, rep = calibrate_cost_model(calibration_rows(grids, log=report))
        out = dict(model.to_dict(), time_error_mean=rep["time_error_mean"], time_error_max=rep["time_error_max"])
        write_json(cost_model_path(threads), out)
        text = json.dumps(out, indent=2)
        print(text)
        if report:
            report(f"kept in {cost_model_path(threads)} (used by jaxcuts tune on this machine for "
                   f"renders of {threads} threads a part)")
        if args.output:
            write_json(args.output, out)
        return 0
    if not args.scene:
        raise SceneError("tune: give a scene file (or --calibrate BENCH_JSON)")
    if not os.path.exists(args.scene):
        raise SceneError(f"{args.scene}: no such scene file")
    for name in ("width", "height", "levels", "spp"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise SceneError(f"--{name}: must be positive, got {v}")
    scene = load_scene(args.scene)
    res = tune(scene, width=args.width, height=args.height, levels=args.levels,
               grid_res_range=tuple(args.grid_res_range), angle_range=tuple(args.angle_range),
               seed=args.seed, spp=args.spp, error_ratio=args.error_ratio, max_cut=args.max_cut,
               progress=report)
    text = json.dumps(res.to_dict(), indent=2)
    print(text)
    if args.output:
        with open(args.output, "w") as fh:
            fh.write(text + "\n")
    return 0
