"""What the VPL bound removed: its share of the image's light and of the VPLs' (docs/design.md §1).

Lights with a bound distance `r_i` (`Lights.min_distance`, set on VPLs by
``light.vpl.min_distance``) contribute with ``1 / max(d^2, r_i^2)`` instead of ``1 / d^2``
(`jaxcuts._radiometry.bounded_distance2`). The energy this removes is the bias the bound accepts;
`bound_stats` measures it, and only when some light is bounded: an unbounded render runs none of
this.

The two contributions differ only where ``d < r_i``, so the removed energy is exact and cheap: a
k-d tree of the bounded lights gives every (shading point, light) pair closer than the largest
`r_i`, and for those pairs alone the unshadowed contribution is evaluated with and without the
bound (luminance `Y(u)`, `Y(b)`) and a shadow ray traced (`V`):

$$ R = \\sum_x \\sum_{i:\\, d_i(x) < r_i} V_i(x) \\big(Y(u_i) - Y(b_i)\\big). $$

- ``vpl_bound_removed_image`` ``= R / (R + sum_x Y(L(x)))``, with `L(x)` the method's radiance (its
  estimate of the bounded image): the share of all the light at the shaded points that the bound
  removed.
- ``vpl_bound_removed`` ``= R / (R + B)``: the share of the bounded lights' own (the VPLs') energy.
  Their bounded energy ``B = sum_x sum_i V_i Y(b_i)`` over every pair would cost an exact render, so
  it is estimated at `SAMPLE_POINTS` shading points evenly spaced in scan order (every bounded light,
  with visibility), scaled by the number of points: the bounded sum is smooth (that is what the
  bound is for), so a small sample estimates it well, while `R`, concentrated in a few pixels,
  is summed over all of them.
"""

from __future__ import annotations

import time

import numpy as np

from ._aot import kernel
from ._exact import LIGHT_TILE, _pad  # the exact sum's light tiles and zero padding
from ._kernels import _pow2
from ._radiometry import contribution, luminance

#: Shading points of the sample that estimates the VPLs' bounded energy.
SAMPLE_POINTS = 64


@kernel
def _luminance_pairs(x, n, wo, albedo, specular, exponent, kind, lpos, lnormal, lint, lmin_d2):
    """Unshadowed luminance of broadcasting (point, light) pairs without and with the bound."""
    args = (x, n, wo, albedo, specular, exponent, kind, lpos, lnormal, lint)
    return luminance(contribution(*args)), luminance(contribution(*args, 1.0, lmin_d2))


def sample_points(n: int, k: int = SAMPLE_POINTS) -> np.ndarray:
    """Indices of the `k` sample points among `n` (evenly spaced, deterministic)."""
    if n == 0:
        return np.zeros(0, np.int64)
    return np.unique(np.linspace(0, n - 1, min(n, k)).round().astype(np.int64))


def _point_columns(scene, points, idx):
    """The shading points `idx`'s columns, as the cut search reads them (`_point_attributes`)."""
    from ._cuts import _point_attributes

    return list(_point_attributes(points.subset(idx), scene.material_table))


def _light_columns(lights, li):
    d2 = np.square(lights.min_distance[li].astype(np.float64)).astype(np.float32)
    return [lights.kind[li], lights.position[li], lights.normal[li], lights.intensity[li], d2]


def close_pairs(lights, position) -> tuple[np.ndarray, np.ndarray]:
    """Every (point, bounded light) pair with ``|p_i - x| < r_i``: ``(point index, light index)``."""
    from scipy.spatial import cKDTree

    which = np.flatnonzero(lights.min_distance > 0)
    r = lights.min_distance[which].astype(np.float64)
    tree = cKDTree(lights.position[which].astype(np.float64))
    near = tree.query_ball_point(np.asarray(position, np.float64), float(r.max()))
    pi = np.repeat(np.arange(len(near)), [len(v) for v in near])
    lj = np.concatenate([np.asarray(v, np.int64) for v in near]) if len(pi) else np.zeros(0, np.int64)
    d = np.linalg.norm(lights.position[which[lj]].astype(np.float64) - position[pi], axis=1)
    keep = d < r[lj]
    return pi[keep], which[lj[keep]]


def removed_energy(scene, tracer, points) -> tuple[float, int]:
    """`R` of the module docstring over all `points`, and the shadow rays it traced."""
    lights = scene.lights
    pi, li = close_pairs(lights, points.position)
    if len(pi) == 0:
        return 0.0, 0
    size = _pow2(len(pi))
    cols = [_pad(a, size) for a in _point_columns(scene, points, pi) + _light_columns(lights, li)]
    free, bounded = (np.asarray(a, np.float64)[:len(pi)] for a in _luminance_pairs(*cols))
    lit = free > 0
    vis = tracer.visible(points.position[pi[lit]], points.normal[pi[lit]], lights, li[lit])
    return float(np.sum((free[lit] - bounded[lit])[vis])), int(lit.sum())


def sampled_bounded_energy(scene, tracer, points, idx) -> tuple[float, int]:
    """``sum_i V_i Y(b_i)`` over the bounded lights at the points `idx`, and its shadow rays."""
    lights = scene.lights
    which = np.flatnonzero(lights.min_distance > 0)
    m = len(idx)
    pts = [_pad(a, _pow2(m))[:, None] for a in _point_columns(scene, points, idx)]
    total = 0.0
    rays = 0
    for s in range(0, len(which), LIGHT_TILE):
        li = which[s:s + LIGHT_TILE]
        tile = [_pad(a, LIGHT_TILE)[None] for a in _light_columns(lights, li)]
        _, bounded = (np.asarray(a, np.float64)[:m, :len(li)] for a in _luminance_pairs(*pts, *tile))
        pi, lj = np.nonzero(bounded > 0)
        vis = tracer.visible(points.position[idx[pi]], points.normal[idx[pi]], lights, li[lj])
        rays += len(pi)
        total += float(np.sum(bounded[pi[vis], lj[vis]]))
    return total, rays


def bound_stats(scene, tracer, points, radiance, *, sample: int = SAMPLE_POINTS) -> dict:
    """``vpl_bound_removed``, ``vpl_bound_removed_image`` (module docstring), the pairs' and the
    sample's shadow rays (``vpl_bound_rays``, counted apart from the render's ``shadow_rays``) and
    ``time_vpl_bound_s``; an empty dict when no light of `scene` is bounded (nothing runs).

    `points` are the render's shading points and `radiance` ``(n, 3)`` the method's radiance there.
    """
    lights = scene.lights
    if not lights.bounded or len(points) == 0:
        return {}
    t0 = time.perf_counter()
    removed, rays = removed_energy(scene, tracer, points)
    idx = sample_points(len(points), sample)
    sampled, sample_rays = sampled_bounded_energy(scene, tracer, points, idx)
    bounded = sampled * len(points) / max(len(idx), 1)
    image = float(np.sum(luminance(np.asarray(radiance, np.float64))))
    return dict(vpl_bound_removed=removed / (removed + bounded) if removed + bounded > 0 else 0.0,
                vpl_bound_removed_image=removed / (removed + image) if removed + image > 0 else 0.0,
                vpl_bound_rays=int(rays + sample_rays), time_vpl_bound_s=time.perf_counter() - t0)
