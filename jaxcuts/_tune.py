"""Fitting the spatial method's `grid_res` and `angle_deg` to a scene (optimistix).

The cost of a spatial render (docs/design.md §4) is a step function of its two parameters: the grid
and the clustering change only when a cell boundary or an angle crosses a point. Gradient-based
search on the raw cost is meaningless, so `tune` does what a careful experimenter would:

1. **Measure** a deterministic cost at a small *design* of parameter points (a 3x3 grid by
   default, or a Latin hypercube), over ``log(grid_res)`` in ``[log 10, log 120]`` and
   ``angle_deg`` in ``[2, 40]``, always including the paper's default (40, 10°). The cost of a
   render is a linear model of counts it reports, in microseconds per shading point:

   $$ c = \\frac{w_s\\,S + w_r\\,R + w_k\\,K + w_n\\,N}{P}, $$

   with `S` the search steps (node bound evaluations, the representatives' initial-cut searches
   included), `R` the shadow rays, `K` the clusters, `N` the search passes (the
   representatives' included: each pass has a fixed cost, which is what small clusters and low
   resolutions pay) and `P` the shading points. The weights come
   from `calibrate_cost_model` (least squares of measured method time on those counts, warm
   runs); see `COST_MODEL` for the numbers and how they were obtained. Counts are deterministic,
   so the objective is reproducible and does not depend on the load of the machine.
2. **Fit** a smooth surrogate, a quadratic in ``(u, v)`` = (log grid_res, angle) scaled to
   ``[-1, 1]``, by `optimistix.least_squares` (Levenberg-Marquardt):

   $$ \\hat c(u, v) = \\theta_0 + \\theta_1 u + \\theta_2 v + \\theta_3 u^2 + \\theta_4 uv + \\theta_5 v^2. $$

3. **Minimise** it within the box with `optimistix.minimise` (BFGS) in the unconstrained
   variables ``z`` with ``(u, v) = tanh(z)``, started from every design point (the best end wins).
4. **Round** (integer `grid_res`, `angle_deg` to 0.5°) and **verify** by rendering there. If the
   verified cost is worse than the best measured design point, that point is returned instead
   (``TuneResult.source = "design"``): the tuner never returns parameters worse than what it has
   already seen, the default included.

The optimum depends on the number of shading points per cell, i.e. on the resolution: tune at the
resolution you will render at (or accept the extrapolation).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from typing import Callable

import numpy as np

GRID_RES_RANGE = (10, 120)
ANGLE_RANGE = (2.0, 40.0)
DEFAULT_PARAMS = (40, 10.0)


# --------------------------------------------------------------------------------------------
# The cost model
# --------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class CostModel:
    """Microseconds per search step, per shadow ray, per cluster and per search pass (see
    `calibrate_cost_model`).

    `cost(stats)` is the modelled method time per shading point, in microseconds.
    """

    step_us: float
    ray_us: float
    cluster_us: float
    note: str = ""
    pass_us: float = 0.0

    def cost(self, stats: dict) -> float:
        s, r, k, p = cost_features(stats)
        n = pass_count(stats)
        return float((self.step_us * s + self.ray_us * r + self.cluster_us * k + self.pass_us * n)
                     / max(p, 1))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


#: Calibrated with ``calibrate_cost_model([(load_scene("scenes/study.toml"), 160, 120),
#: (load_scene("scenes/conference.toml"), 160, 120), (load_scene("scenes/study.toml"), 320,
#: 240)], settings=[("lightcuts", 40, 10.0)] + [("spatial", g, a) for g in (10, 20, 40, 80)
#: for a in (4.0, 10.0, 25.0)])`` on the development machine (2 cores, one core per render, JAX on
#: the CPU, Embree 4 through embreex), 28 settings: non-negative least squares gave 0.117 us per
#: search step, 0.194 us per shadow ray, 40.2 us per cluster and 3.21 ms per search pass, with
#: R^2 = 0.59 (the machine was loaded: settings with identical counts differed by up to 30 %).
#: The pass and cluster terms are what the step count alone missed: at low resolution a
#: spatial render's fixed cost per pass and per cluster decides whether it beats Lightcuts
#: (the step-only model, 3.74 us per step and 0.69 per ray, ranked settings by steps alone).
COST_MODEL = CostModel(step_us=0.117, ray_us=0.194, cluster_us=40.2, pass_us=3214.0,
                       note="calibrated on study 160x120 and 320x240, conference 160x120 "
                            "(R^2 = 0.59, loaded machine); see jaxcuts._tune.COST_MODEL")


def cost_features(stats: dict) -> tuple[float, float, float, int]:
    """``(S, R, K, P)`` of a render's stats: search steps (total, the initial cuts' included), shadow
    rays, clusters (0 for Lightcuts) and shading points."""
    p = int(stats.get("points", 0))
    s = float(stats.get("search_steps_mean", 0.0)) * p
    r = float(stats.get("shadow_rays", 0))
    k = float(stats.get("clusters", 0))
    return s, r, k, p


def pass_count(stats: dict) -> int:
    """The search passes of a render, the representatives' initial-cut searches included."""
    return int(stats.get("passes", 0)) + int(stats.get("initial_passes", 0))


def method_seconds(stats: dict) -> float:
    """Wall time of the method itself: the total minus camera rays, the Embree build, compilation
    and the (diagnostic) over-split count."""
    t = float(stats.get("time_total_s", 0.0))
    for key in ("time_camera_s", "time_embree_build_s", "compile_s", "initial_compile_s",
                "time_over_split_s"):
        t -= float(stats.get(key, 0.0))
    return max(t, 0.0)


def calibrate_cost_model(scene, *, width: int = 64, height: int = 48, settings=None, repeats: int = 2,
                         seed: int = 0) -> tuple[CostModel, list[dict]]:
    """Fit the weights of `CostModel` to measured method times (non-negative least squares).

    **Arguments:**

    - `scene`: the calibration scene, or a list of scenes (one fit over all of them; a scene
      may be given as ``(scene, width, height)`` to calibrate at its own resolution);
      `width`, `height`: the resolution otherwise.
    - `settings`: a list of ``(method, grid_res, angle_deg)`` (default: lightcuts and 8 spatial
      settings spanning the tuning box).
    - `repeats`: warm renders per setting after one that also compiles (the fastest counts).

    **Returns:** ``(model, rows)``, `rows` one dict per setting with the counts, the time, the
    model's prediction; ``rows[0]["r2"]`` holds the fit's coefficient of determination.
    """
    from scipy.optimize import nnls

    from ._render import render

    settings = settings or [("lightcuts", 40, 10.0)] + [
        ("spatial", g, a) for g, a in ((10, 2.0), (10, 21.0), (20, 10.0), (40, 2.0), (40, 10.0),
                                       (40, 40.0), (80, 21.0), (120, 10.0))]
    scenes = scene if isinstance(scene, (list, tuple)) else [scene]
    rows = []
    for item in scenes:
        sc, w, h = item if isinstance(item, tuple) else (item, width, height)
        for method, g, a in settings:
            kw = dict(width=w, height=h, grid_res=int(g), angle_deg=float(a), seed=seed)
            render(sc, method, **kw)  # compiles, fills the caches
            best = None
            for _ in range(max(1, repeats)):
                r = render(sc, method, **kw)
                t = method_seconds(r.stats)
                if best is None or t < best[0]:
                    best = (t, r.stats)
            st_s, ry, k, p = cost_features(best[1])
            rows.append(dict(scene=sc.name, width=w, height=h, method=method, grid_res=int(g),
                             angle_deg=float(a), steps=st_s, rays=ry, clusters=k,
                             passes=pass_count(best[1]), points=p, seconds=best[0]))
    a = np.array([[r["steps"], r["rays"], r["clusters"], r["passes"]] for r in rows]) * 1e-6
    b = np.array([r["seconds"] for r in rows])
    wt, _ = nnls(a, b)
    pred = a @ wt
    r2 = 1.0 - float(np.sum((b - pred) ** 2) / max(np.sum((b - b.mean()) ** 2), 1e-30))
    for r, pr in zip(rows, pred):
        r["predicted_seconds"] = float(pr)
    rows[0]["r2"] = r2
    names = ", ".join(sorted({f"{r['scene']} {r['width']}x{r['height']}" for r in rows}))
    model = CostModel(step_us=float(wt[0]), ray_us=float(wt[1]), cluster_us=float(wt[2]),
                      pass_us=float(wt[3]), note=f"calibrated on {names}, R^2 = {r2:.3f}")
    return model, rows


# --------------------------------------------------------------------------------------------
# The surrogate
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

    def to_unit(self, grid_res, angle_deg):
        """``(u, v)`` in ``[-1, 1]^2``."""
        lg = (np.log(grid_res) - math.log(self.g_lo)) / (math.log(self.g_hi) - math.log(self.g_lo))
        la = (np.asarray(angle_deg, np.float64) - self.a_lo) / (self.a_hi - self.a_lo)
        return 2 * lg - 1, 2 * la - 1

    def from_unit(self, u, v):
        """``(grid_res, angle_deg)`` (floats) of unit coordinates."""
        g = np.exp(math.log(self.g_lo) + (np.asarray(u) + 1) / 2 * (math.log(self.g_hi) - math.log(self.g_lo)))
        a = self.a_lo + (np.asarray(v) + 1) / 2 * (self.a_hi - self.a_lo)
        return g, a


def _features(u, v):
    import jax.numpy as jnp

    return jnp.stack([jnp.ones_like(u), u, v, u * u, u * v, v * v], axis=-1)


@dataclasses.dataclass(frozen=True)
class Surrogate:
    """A quadratic in ``(u, v)`` = scaled (log grid_res, angle_deg); `coefficients` are
    ``(theta_0 .. theta_5)`` of the module docstring, in cost units. Callable:
    ``surrogate(grid_res, angle_deg)`` (numpy, broadcasting)."""

    coefficients: np.ndarray
    box: Box
    rms_residual: float

    def __call__(self, grid_res, angle_deg):
        u, v = self.box.to_unit(np.asarray(grid_res, np.float64), angle_deg)
        return self.unit(u, v)

    def unit(self, u, v):
        u, v = np.broadcast_arrays(np.asarray(u, np.float64), np.asarray(v, np.float64))
        phi = np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=-1)
        return phi @ self.coefficients


def fit_surrogate(grid_res, angle_deg, cost, *, box: Box | None = None) -> Surrogate:
    """Fit the quadratic surrogate to measured costs with `optimistix.least_squares`.

    The costs are divided by their mean for conditioning (the coefficients are returned in cost
    units). Needs at least 6 points not all on a conic.

    **Arguments:** `grid_res`, `angle_deg`, `cost`: arrays ``(m,)`` of the design; `box`.

    **Returns:** a `Surrogate`.
    """
    import jax.numpy as jnp
    import optimistix as optx

    box = box or Box()
    g = np.asarray(grid_res, np.float64)
    a = np.asarray(angle_deg, np.float64)
    c = np.asarray(cost, np.float64)
    if not (g.shape == a.shape == c.shape and g.ndim == 1):
        raise ValueError("fit_surrogate: grid_res, angle_deg and cost must be 1-d arrays of one length")
    if len(c) < 6:
        raise ValueError(f"fit_surrogate: a quadratic needs at least 6 points, got {len(c)}")
    scale = float(np.mean(np.abs(c))) or 1.0
    u, v = box.to_unit(g, a)
    phi = _features(jnp.asarray(u, jnp.float32), jnp.asarray(v, jnp.float32))
    target = jnp.asarray(c / scale, jnp.float32)

    def residual(theta, args):
        phi, target = args
        return phi @ theta - target

    sol = optx.least_squares(residual, optx.LevenbergMarquardt(rtol=1e-7, atol=1e-9),
                             jnp.zeros(6, jnp.float32), args=(phi, target), max_steps=100, throw=False)
    theta = np.asarray(sol.value, np.float64) * scale
    surrogate = Surrogate(coefficients=theta, box=box, rms_residual=0.0)
    rms = float(np.sqrt(np.mean((surrogate(g, a) - c) ** 2)))
    return dataclasses.replace(surrogate, rms_residual=rms)


def minimise_surrogate(surrogate: Surrogate, starts=None) -> tuple[float, float, float]:
    """Minimise the surrogate within its box with `optimistix.minimise` (BFGS).

    The box is enforced by the change of variables ``(u, v) = tanh(z)``; each start (unit
    coordinates, default the 3x3 grid of the box) is run and the lowest end is kept.

    **Returns:** ``(grid_res, angle_deg, predicted_cost)`` (continuous).
    """
    import jax.numpy as jnp
    import optimistix as optx

    theta = jnp.asarray(surrogate.coefficients / max(np.abs(surrogate.coefficients).max(), 1e-30),
                        jnp.float32)

    def objective(z, theta):
        uv = jnp.tanh(z)
        return _features(uv[0], uv[1]) @ theta

    if starts is None:
        s = np.array([-0.7, 0.0, 0.7])
        starts = np.stack(np.meshgrid(s, s, indexing="ij"), -1).reshape(-1, 2)
    best = None
    solver = optx.BFGS(rtol=1e-6, atol=1e-7)
    for st in np.asarray(starts, np.float64):
        z0 = jnp.asarray(np.arctanh(np.clip(st, -0.95, 0.95)), jnp.float32)
        sol = optx.minimise(objective, solver, z0, args=theta, max_steps=200, throw=False)
        uv = np.tanh(np.asarray(sol.value, np.float64))
        val = float(surrogate.unit(uv[0], uv[1]))
        if best is None or val < best[0]:
            best = (val, uv)
    g, a = surrogate.box.from_unit(best[1][0], best[1][1])
    return float(g), float(a), best[0]


# --------------------------------------------------------------------------------------------
# Designs and the tuner
# --------------------------------------------------------------------------------------------

def design_points(design: str = "grid3", *, n: int = 9, box: Box | None = None, seed: int = 0) -> np.ndarray:
    """Parameter points ``(m, 2)`` = (grid_res (int), angle_deg) of a design.

    - ``"gridK"`` (e.g. ``"grid3"``): a K x K grid, log-spaced in grid_res, even in angle.
    - ``"lhs"``: a Latin hypercube of `n` points (seeded), in the same scaled coordinates.

    grid_res is rounded to integers and duplicates are dropped.
    """
    box = box or Box()
    if design.startswith("grid"):
        try:
            k = int(design[4:] or 3)
        except ValueError:
            raise ValueError(f"design: unknown design {design!r}") from None
        if k < 2:
            raise ValueError("design: a grid needs at least 2 levels")
        s = np.linspace(-1, 1, k)
        uv = np.stack(np.meshgrid(s, s, indexing="ij"), -1).reshape(-1, 2)
    elif design == "lhs":
        if n < 2:
            raise ValueError("design: a Latin hypercube needs at least 2 points")
        rng = np.random.default_rng(seed)
        cols = [(rng.permutation(n) + rng.uniform(size=n)) / n for _ in range(2)]
        uv = np.stack(cols, -1) * 2 - 1
    else:
        raise ValueError(f"design: expected 'gridK' or 'lhs', got {design!r}")
    g, a = box.from_unit(uv[:, 0], uv[:, 1])
    pts = np.stack([np.round(g), np.round(a * 2) / 2], -1)
    _, first = np.unique(pts, axis=0, return_index=True)
    return pts[np.sort(first)]


@dataclasses.dataclass
class TuneResult:
    """The outcome of `tune`.

    - `grid_res`, `angle_deg`: the tuned parameters (verified by a render).
    - `source`: ``"surrogate"`` (the rounded surrogate optimum) or ``"design"`` (a measured design
      point beat the verified optimum; see the module docstring).
    - `surrogate`: the fitted `Surrogate` (callable; ``surrogate.coefficients``).
    - `surrogate_optimum`: the continuous optimum ``(grid_res, angle_deg)``.
    - `points`: one dict per measured render (design, default and verification): grid_res,
      angle_deg, cost, search_steps_mean, shadow_rays_mean, clusters, cut_size_mean, seconds.
    - `predicted_cost`: the surrogate at the returned parameters; `measured_cost`: the render's.
    - `default_cost`: the measured cost at (40, 10°); `default_search_steps`, `search_steps`: the
      search steps per point there and at the tuned parameters.
    - `cost_model`, `width`, `height`, `seconds` (tuning wall time).
    """

    grid_res: int
    angle_deg: float
    source: str
    surrogate: Surrogate
    surrogate_optimum: tuple
    points: list
    predicted_cost: float
    measured_cost: float
    default_cost: float
    default_search_steps: float
    search_steps: float
    cost_model: CostModel
    width: int
    height: int
    scene: str
    seconds: float

    def to_dict(self) -> dict:
        """A JSON-able summary (what ``jaxcuts tune`` prints)."""
        return dict(
            scene=self.scene, width=self.width, height=self.height,
            grid_res=int(self.grid_res), angle_deg=float(self.angle_deg), source=self.source,
            predicted_cost=float(self.predicted_cost), measured_cost=float(self.measured_cost),
            default=dict(grid_res=DEFAULT_PARAMS[0], angle_deg=DEFAULT_PARAMS[1],
                         cost=float(self.default_cost), search_steps=float(self.default_search_steps)),
            search_steps=float(self.search_steps),
            cost_saved=float(1 - self.measured_cost / self.default_cost) if self.default_cost else 0.0,
            surrogate=dict(kind="quadratic in (u, v) = scaled (log grid_res, angle_deg)",
                           coefficients=[float(c) for c in self.surrogate.coefficients],
                           box=dataclasses.asdict(self.surrogate.box),
                           rms_residual=float(self.surrogate.rms_residual),
                           optimum=[float(x) for x in self.surrogate_optimum]),
            cost_model=self.cost_model.to_dict(), cost_units="microseconds per shading point (modelled)",
            points=self.points, seconds=float(self.seconds),
        )


def _measure(scene, g: int, a: float, *, width, height, seed, error_ratio, max_cut, model: CostModel,
             render_options: dict, role: str) -> dict:
    from ._render import render

    r = render(scene, "spatial", width=width, height=height, grid_res=int(g), angle_deg=float(a),
               seed=seed, error_ratio=error_ratio, max_cut=max_cut, **render_options)
    st = r.stats
    p = max(int(st.get("points", 0)), 1)
    return dict(role=role, grid_res=int(g), angle_deg=float(a), cost=model.cost(st),
                search_steps_mean=float(st.get("search_steps_mean", 0.0)),
                shadow_rays_mean=float(st.get("shadow_rays", 0)) / p, clusters=int(st.get("clusters", 0)),
                cut_size_mean=float(st.get("cut_size_mean", 0.0)), seconds=method_seconds(st))


def tune(scene, *, width: int | None = 96, height: int | None = 72, design: str = "grid3",
         n_points: int = 9, grid_res_range=GRID_RES_RANGE, angle_range=ANGLE_RANGE, seed: int = 0,
         error_ratio: float = 0.02, max_cut: int = 1000, cost_model: CostModel | None = None,
         verify: bool = True, progress: Callable[[str], None] | None = None,
         **render_options) -> TuneResult:
    """Fit `grid_res` and `angle_deg` of the spatial method to `scene` (module docstring).

    **Arguments:**

    - `scene`: a `Scene`; `width`, `height`: the resolution of the measuring renders (None: the
      scene camera's). The optimum depends on the resolution.
    - `design`: ``"grid3"`` (default), ``"grid4"``, ... or ``"lhs"`` with `n_points`.
    - `grid_res_range`, `angle_range`: the box.
    - `seed`, `error_ratio`, `max_cut`: as for `jaxcuts.render`; `render_options` go to it too
      (e.g. ``spp=4``). The over-split count is switched off (a diagnostic).
    - `cost_model`: a `CostModel` (default `COST_MODEL`).
    - `verify`: render at the rounded optimum (else its cost is the surrogate's prediction).
    - `progress`: a callable receiving one line per render.

    **Returns:** a `TuneResult`.
    """
    from ._scene import SceneError

    t0 = time.perf_counter()
    try:
        box = Box(float(grid_res_range[0]), float(grid_res_range[1]), float(angle_range[0]),
                  float(angle_range[1]))
    except (ValueError, TypeError, IndexError) as e:
        raise SceneError(f"tune: bad parameter box: {e}") from None
    if box.g_lo < 1 or box.g_hi > 4096:
        raise SceneError(f"tune: grid_res range must lie in [1, 4096], got {grid_res_range}")
    model = cost_model or COST_MODEL
    if scene.camera is None and (width is None or height is None):
        raise SceneError("tune: the scene has no camera")
    w = width or scene.camera.width
    h = height or scene.camera.height
    opts = dict(render_options)
    opts.setdefault("count_over_split", False)
    kw = dict(width=w, height=h, seed=seed, error_ratio=error_ratio, max_cut=max_cut, model=model,
              render_options=opts)
    try:
        pts = design_points(design, n=n_points, box=box, seed=seed)
    except ValueError as e:
        raise SceneError(f"tune: {e}") from None
    rows = []
    seen = {}

    def measure(g, a, role):
        key = (int(g), float(a))
        if key in seen:
            return seen[key]
        row = _measure(scene, key[0], key[1], role=role, **kw)
        rows.append(row)
        seen[key] = row
        if progress:
            progress(f"{role}: grid_res={row['grid_res']} angle_deg={row['angle_deg']:g} "
                     f"cost={row['cost']:.1f} steps={row['search_steps_mean']:.1f}")
        return row

    for g, a in pts:
        measure(g, a, "design")
    default = measure(*DEFAULT_PARAMS, "default")
    if len(rows) < 6:
        raise SceneError(f"tune: the design has {len(rows)} distinct points; a quadratic needs 6")
    fit_rows = list(rows)
    sur = fit_surrogate([r["grid_res"] for r in fit_rows], [r["angle_deg"] for r in fit_rows],
                        [r["cost"] for r in fit_rows], box=box)
    starts = np.stack(box.to_unit(np.array([r["grid_res"] for r in fit_rows], float),
                                  np.array([r["angle_deg"] for r in fit_rows], float)), -1)
    g_opt, a_opt, pred = minimise_surrogate(sur, starts)
    g_round = int(min(max(round(g_opt), math.ceil(box.g_lo)), math.floor(box.g_hi)))
    a_round = float(min(max(round(a_opt * 2) / 2, box.a_lo), box.a_hi))
    if verify:
        at_opt = measure(g_round, a_round, "verify")
    else:
        at_opt = dict(grid_res=g_round, angle_deg=a_round, cost=float(sur(g_round, a_round)),
                      search_steps_mean=float("nan"))
    best_design = min(rows, key=lambda r: r["cost"])
    if verify and best_design["cost"] < at_opt["cost"]:
        chosen, source = best_design, "design"
    else:
        chosen, source = at_opt, "surrogate"
    return TuneResult(grid_res=int(chosen["grid_res"]), angle_deg=float(chosen["angle_deg"]), source=source,
                      surrogate=sur, surrogate_optimum=(g_opt, a_opt), points=rows,
                      predicted_cost=float(sur(chosen["grid_res"], chosen["angle_deg"])),
                      measured_cost=float(chosen["cost"]), default_cost=float(default["cost"]),
                      default_search_steps=float(default["search_steps_mean"]),
                      search_steps=float(chosen["search_steps_mean"]), cost_model=model, width=int(w),
                      height=int(h), scene=str(getattr(scene, "name", "scene")),
                      seconds=time.perf_counter() - t0)


# --------------------------------------------------------------------------------------------
# Command line: jaxcuts tune SCENE
# --------------------------------------------------------------------------------------------

def cli_setup(parser) -> None:
    """Add the arguments of ``jaxcuts tune SCENE`` to an argparse (sub)parser."""
    parser.add_argument("scene", help="scene file (TOML)")
    parser.add_argument("--width", type=int, default=96, help="width of the measuring renders (default 96)")
    parser.add_argument("--height", type=int, default=72, help="height of the measuring renders (default 72)")
    parser.add_argument("--design", default="grid3", help="gridK (e.g. grid3) or lhs (default grid3)")
    parser.add_argument("--points", type=int, default=9, help="points of an lhs design (default 9)")
    parser.add_argument("--grid-res-range", type=float, nargs=2, default=GRID_RES_RANGE, metavar=("LO", "HI"))
    parser.add_argument("--angle-range", type=float, nargs=2, default=ANGLE_RANGE, metavar=("LO", "HI"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--error-ratio", type=float, default=0.02)
    parser.add_argument("--max-cut", type=int, default=1000)
    parser.add_argument("--no-verify", action="store_true", help="do not render at the optimum")
    parser.add_argument("-o", "--output", help="also write the JSON to this file")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress lines on stderr")


def cli_main(args) -> int:
    """Run ``jaxcuts tune`` with parsed `args`; prints the `TuneResult` as JSON. Returns 0."""
    import os
    import sys

    from ._loader import load_scene
    from ._scene import SceneError

    if not os.path.exists(args.scene):
        raise SceneError(f"{args.scene}: no such scene file")
    for name in ("width", "height"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise SceneError(f"--{name}: must be positive, got {v}")
    scene = load_scene(args.scene)
    report = None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    res = tune(scene, width=args.width, height=args.height, design=args.design, n_points=args.points,
               grid_res_range=tuple(args.grid_res_range), angle_range=tuple(args.angle_range),
               seed=args.seed, error_ratio=args.error_ratio, max_cut=args.max_cut,
               verify=not args.no_verify, progress=report)
    text = json.dumps(res.to_dict(), indent=2)
    print(text)
    if args.output:
        with open(args.output, "w") as fh:
            fh.write(text + "\n")
    return 0
