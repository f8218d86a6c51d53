"""`method="exact"`: the sum over every light with visibility (the ground truth, docs/design.md §1).

Points and lights are processed in fixed-size tiles (points x lights) so memory stays bounded and
the JAX kernel compiles once: the unshadowed contributions of a tile are computed in JAX, shadow
rays are traced (only for pairs that contribute) in one Embree batch, and the visible sum is
accumulated in float64.
"""

from __future__ import annotations

import time

import numpy as np
from tqdm.auto import tqdm

from ._aot import kernel
from ._options import Options
from ._radiometry import contribution
from ._render import MethodOutput, RenderContext, _pixel_sums

POINT_TILE = 256
LIGHT_TILE = 2048


@kernel
def _tile(x, n, wo, albedo, specular, exponent, kind, lpos, lnormal, lint, lmin_d2=None):
    """Unshadowed contributions of a tile, `(points, lights, 3)`; `lmin_d2` the lights' squared
    bound distances (None: no light of the scene is bounded)."""
    return contribution(x[:, None], n[:, None], wo[:, None], albedo[:, None], specular[:, None],
                        exponent[:, None], kind[None], lpos[None], lnormal[None], lint[None],
                        1.0, None if lmin_d2 is None else lmin_d2[None])


def _pad(a, size, value=0):
    if len(a) == size:
        return a
    pad = np.full((size - len(a),) + a.shape[1:], value, a.dtype)
    return np.concatenate([a, pad])


def exact_radiance(scene, tracer, points, *, progress: bool = False) -> tuple[np.ndarray, dict]:
    """Exact radiance `(n, 3)` at `points` and the stage times / ray counts."""
    lights = scene.lights
    mt = scene.material_table
    n = len(points)
    out = np.zeros((n, 3), np.float64)
    rays = 0
    t_shade = t_vis = t_acc = 0.0
    columns = [lights.kind, lights.position, lights.normal, lights.intensity]
    if lights.bounded:  # docs/design.md §1, the VPL bound
        columns.append(np.square(lights.min_distance.astype(np.float64)).astype(np.float32))
    nc = len(columns)
    lk = [_pad(a[i:i + LIGHT_TILE], LIGHT_TILE)
          for i in range(0, len(lights), LIGHT_TILE) for a in columns]
    light_tiles = [tuple(lk[j:j + nc]) for j in range(0, len(lk), nc)]
    bar = tqdm(total=n, desc="exact", unit="pt", disable=not progress, leave=False)
    for s in range(0, n, POINT_TILE):
        e = min(s + POINT_TILE, n)
        m = e - s
        x = _pad(points.position[s:e], POINT_TILE)
        nn = _pad(points.normal[s:e], POINT_TILE)
        wo = _pad(points.wo[s:e], POINT_TILE)
        mat = np.maximum(points.material[s:e], 0)
        alb = _pad(mt.albedo[mat], POINT_TILE)
        spec = _pad(mt.specular[mat], POINT_TILE)
        expo = _pad(mt.exponent[mat], POINT_TILE)
        for li, tile in enumerate(light_tiles):
            t0 = time.perf_counter()
            c = np.asarray(_tile(x, nn, wo, alb, spec, expo, *tile))[:m]
            t_shade += time.perf_counter() - t0
            t0 = time.perf_counter()
            pi, lj = np.nonzero(c.max(axis=2) > 0)
            t_acc += time.perf_counter() - t0
            if len(pi) == 0:
                continue
            t0 = time.perf_counter()
            vis = tracer.visible(points.position[s + pi], points.normal[s + pi], lights,
                                 lj + li * LIGHT_TILE)
            t_vis += time.perf_counter() - t0
            rays += len(pi)
            t0 = time.perf_counter()
            out[s:e] += _pixel_sums(pi[vis], c[pi[vis], lj[vis]], m)  # per point, in pair order
            t_acc += time.perf_counter() - t0
        bar.update(m)
    bar.close()
    return out.astype(np.float32), dict(time_shading_s=t_shade, time_visibility_s=t_vis,
                                        time_accumulate_s=t_acc, shadow_rays=int(rays))


class ExactOptions(Options):
    """The exact sum reads none of the options (every light, every point); accepted for symmetry."""


def render_exact(ctx: RenderContext) -> MethodOutput:
    radiance, stats = exact_radiance(ctx.scene, ctx.tracer, ctx.points, progress=ctx.progress)
    n = len(ctx.points)
    return MethodOutput(radiance=radiance,
                        per_point=dict(cut_size=np.full(n, len(ctx.scene.lights), np.float32)),
                        stats=stats, stages=("time_shading_s", "time_visibility_s", "time_accumulate_s"))
