"""Upper bounds of a light cluster's contribution at a shading point (Lightcuts §4.1), in JAX.

A cluster `C` of lights (a node of the light tree) seen from a shading point `x` contributes
``sum_{i in C} M_i G_i V_i I_i`` and is estimated by its representative as ``M_r G_r V_r I_C``.
Both lie in ``[0, M_upper G_upper I_C]`` (visibility bounded by 1), so the *error bound* of the node
is (Walter et al., "Lightcuts: a scalable approach to illumination", SIGGRAPH 2005, §4.1)

$$ E_C(x) = M^{up}_C(x) \\; G^{up}_C(x) \\; I_C, $$

with, for the bounding box `B` of the cluster (positions, or direction vectors `w` for directional
lights) and the directions `wi` from `x` into `B`:

- ``G_upper``: omni ``1 / dmin^2`` (`dmin`: distance from `x` to `B`); oriented ``cos_e / dmin^2``
  with `cos_e` an upper bound of the emission cosine ``max(0, -m . wi)`` over every normal `m` of
  the cluster's normal cone and every `wi`; directional ``1``. Lights with a bound distance
  (`Lights.min_distance`, docs/design.md §1) have ``G_i <= cos_e / max(d_i^2, r_i^2)``, so with
  ``r_C`` the least `r_i` of the cluster (`NodeData.min_d2` holds ``r_C^2``) ``dmin^2`` becomes
  ``max(dmin^2, r_C^2)``: still an upper bound, finite even for a point inside the box when
  ``r_C > 0``, and the unbounded one wherever the cluster holds an unbounded light.
- ``M_upper``: the BRDF times the receiver cosine, bounded over `wi`: diffuse
  ``albedo / pi * maxcos`` with ``maxcos >= max(0, n . wi)``; Blinn-Phong adds
  ``specular (e + 8) / (8 pi) maxcos_h^e maxcos`` with ``maxcos_h >= n . h``,
  ``h = normalize(wi + wo)``.

All functions broadcast over leading axes (points x nodes), take vectors on the last axis, are pure
`jax.numpy` (jit- and vmap-friendly) and never produce NaN: a point inside a box gets an infinite
bound (so the node is refined), a box entirely behind the surface gets 0, and degenerate boxes,
normals along an axis, zero distances and zero intensities are handled explicitly.

Choices where docs/design.md is silent:

- *Cosine over a box* (`max_cos_box`): the minimum of two valid upper bounds, (a) Lightcuts' trick:
  the box, expressed in an orthonormal frame with `z` along the axis, is bounded by its rotated
  axis-aligned box ``[c' - |R| e, c' + |R| e]`` and ``z / |(x, y, z)|`` is maximised over that box
  in closed form; (b) a cone bound: the cone around the box centre's direction whose half-angle is
  the largest angle to the 8 corners (exact for a convex box that lies in front of its centre's
  half-space: ``{v : a.v >= t |v|}`` is convex for ``t >= 0``), from which
  ``cos(max(0, angle(z, a) - half))``.
- *Emission cosine* of oriented clusters: ``cos(max(0, gamma - theta_m))`` with `gamma` the least
  angle between the normal cone's axis and the directions from the box to `x` (bounded with
  `max_cos_box`) and `theta_m` the cone's half-angle. This is the pbrt/Lightcuts bound, tighter than a
  bounding sphere.
- *Half vectors* of Blinn-Phong: the unit directions `wi` of a cone (axis `a`, half-angle
  ``theta <= 90``) lie in the ball of centre ``cos(theta) a`` and radius ``sin(theta)``, so
  ``wi + wo`` lies in that ball moved by `wo`; the directions of a ball (centre `c`, radius `r`,
  ``|c| > r``) form a cone of half-angle ``asin(r / |c|)``; wider cones give ``maxcos_h = 1``.
- A relative safety factor ``1 + 2^-12`` absorbs float32 rounding where a bound is tight (a
  cluster of coincident lights); it changes cuts imperceptibly.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ._lights import DIRECTIONAL, ORIENTED
from ._radiometry import LUMA, bounded_distance2

SAFETY = 1.0 + 2.0 ** -12


class PointData(NamedTuple):
    """Shading-point attributes a bound may use (arrays broadcast against the nodes').

    `extra` is an optional per-point array supplied by the caller of the cut search (e.g. the
    shading point's grid cell, for the spatial method's bound); the default bound ignores it.
    """

    x: jnp.ndarray  # (..., 3) position
    n: jnp.ndarray  # (..., 3) unit normal facing the camera
    wo: jnp.ndarray  # (..., 3) unit direction towards the camera
    albedo: jnp.ndarray  # (..., 3)
    specular: jnp.ndarray  # (..., 3)
    exponent: jnp.ndarray  # (...,)
    extra: jnp.ndarray | None = None


class NodeData(NamedTuple):
    """Light-tree node attributes a bound uses (see `jaxcuts._tree.LightTree`)."""

    kind: jnp.ndarray  # (...,) int
    bbox_min: jnp.ndarray  # (..., 3)
    bbox_max: jnp.ndarray  # (..., 3)
    cone_axis: jnp.ndarray  # (..., 3)
    cone_cos: jnp.ndarray  # (...,)
    intensity: jnp.ndarray  # (..., 3) summed RGB
    min_d2: jnp.ndarray | None = None  # (...,) least squared bound distance; None: unbounded scene


# Minimum and maximum as selects: XLA:CPU lowers jnp.minimum / jnp.maximum to NaN-propagating
# operations (several instructions each on x86), and these bounds never see a NaN. As selects
# the whole bound runs about 8 % faster (temple render, same image).

def _fmin(a, b):
    return jnp.where(a < b, a, b)


def _fmax(a, b):
    return jnp.where(a > b, a, b)


# Vectors are handled as tuples of their three components: every operation is then elementwise and
# XLA fuses a whole bound into one loop (a reduction over a size-3 axis would split it into dozens).

def _v(a):
    return (a[..., 0], a[..., 1], a[..., 2])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _scale(a, s):
    return (a[0] * s, a[1] * s, a[2] * s)


def _vabs(a):
    return (jnp.abs(a[0]), jnp.abs(a[1]), jnp.abs(a[2]))


def _where(c, a, b):
    return (jnp.where(c, a[0], b[0]), jnp.where(c, a[1], b[1]), jnp.where(c, a[2], b[2]))


def _sqrt0(v):
    return jnp.sqrt(_fmax(v, 0.0))


def _frame(z):
    """Two unit vectors `t`, `b` completing unit `z` (a component tuple) to an orthonormal frame.

    Branch-free and stable for every unit vector, including the axes (Duff et al., "Building an
    orthonormal basis, revisited", JCGT 2017).
    """
    sign = jnp.where(z[2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + z[2])
    b = z[0] * z[1] * a
    t = (1.0 + sign * z[0] * z[0] * a, sign * b, -sign * z[0])
    bt = (b, sign + z[1] * z[1] * a, -z[1])
    return t, bt


def orthonormal_frame(z):
    """`_frame` on arrays with vectors on the last axis: returns `t`, `b` (..., 3)."""
    t, b = _frame(_v(z))
    return jnp.stack(t, axis=-1), jnp.stack(b, axis=-1)


def _cos_minus(cos_a, cos_b):
    """``cos(max(0, a - b))`` for angles ``a, b in [0, pi]`` given by their cosines."""
    sin_a = _sqrt0(1.0 - cos_a * cos_a)
    sin_b = _sqrt0(1.0 - cos_b * cos_b)
    return jnp.where(cos_a >= cos_b, 1.0, cos_a * cos_b + sin_a * sin_b)


def _box_cone(lo, hi):
    c = _scale(_add(lo, hi), 0.5)
    c2 = _dot(c, c)
    ok = c2 > 0
    # min over the corners of |c|^2 cos_i |cos_i| = (v.c) |v.c| / |v|^2: the same order as cos_i,
    # without a square root per corner.
    t = c2
    for i in range(8):
        corner = tuple(hi[k] if (i >> k) & 1 else lo[k] for k in range(3))
        d = _dot(corner, c)
        l2 = _dot(corner, corner)
        pos = l2 > 0
        t = _fmin(t, jnp.where(pos, d * jnp.abs(d) / jnp.where(pos, l2, 1.0), c2))
    c2safe = jnp.where(ok, c2, 1.0)
    axis = _scale(c, jax.lax.rsqrt(c2safe))
    cos_half = _fmin(jnp.sqrt(_fmax(t, 0.0) / c2safe), 1.0)
    valid = ok & (t > 0)
    return axis, jnp.where(valid, cos_half, -1.0)


def box_cone(lo, hi):
    """A cone containing the directions of the vectors of the box ``[lo, hi]``.

    **Returns:** ``(axis (..., 3), cos_half (...,))``: the unit direction of the box centre and the
    cosine of the largest angle between it and the 8 corners; ``cos_half = -1`` (the whole sphere)
    when the box reaches behind its centre's half-space (then the set of directions is not convex)
    or its centre is the origin.
    """
    axis, cos_half = _box_cone(_v(lo), _v(hi))
    return jnp.stack(axis, axis=-1), cos_half


def _max_cos_box(z, lo, hi, cone=None):
    c = _scale(_add(lo, hi), 0.5)
    e = _scale(_sub(hi, lo), 0.5)
    t, b = _frame(z)
    cz, ez = _dot(z, c), _dot(_vabs(z), e)
    ct, et = _dot(t, c), _dot(_vabs(t), e)
    cb, eb = _dot(b, c), _dot(_vabs(b), e)
    zmax = cz + ez
    rt = _fmax(jnp.abs(ct) - et, 0.0)
    rb = _fmax(jnp.abs(cb) - eb, 0.0)
    r2 = rt * rt + rb * rb
    above = zmax > 0
    zsafe = jnp.where(above, zmax, 1.0)
    cos_box = jnp.where(above, zsafe / jnp.sqrt(r2 + zsafe * zsafe), 0.0)
    axis, cos_half = _box_cone(lo, hi) if cone is None else cone
    cos_cone = _fmax(_cos_minus(_dot(z, axis), cos_half), 0.0)
    return _fmin(cos_box, cos_cone)


def max_cos_box(z, lo, hi):
    """Upper bound of ``max(0, z . v / |v|)`` over the vectors `v` of the box ``[lo, hi]``.

    `z` is a unit vector. The minimum of the rotated-box bound of Lightcuts and the corner cone
    bound (see the module docstring). A box containing the origin gives 1 (when it reaches above the
    plane ``z . v = 0``); a box entirely in ``z . v <= 0`` gives 0.
    """
    return _max_cos_box(_v(z), _v(lo), _v(hi))


def _direction_box(x, kind, bbox_min, bbox_max):
    """The box of vectors `wi` (unnormalised) from `x` into the cluster: ``B - x``, or the box of
    direction vectors itself for directional clusters."""
    directional = kind == DIRECTIONAL
    return (_where(directional, bbox_min, _sub(bbox_min, x)),
            _where(directional, bbox_max, _sub(bbox_max, x)))


def _distance2_to_box(x, lo, hi):
    d = tuple(_fmax(_fmax(lo[k] - x[k], x[k] - hi[k]), 0.0) for k in range(3))
    return _dot(d, d)


def distance2_to_box(x, bbox_min, bbox_max):
    """Squared distance from `x` to the box (0 inside)."""
    return _distance2_to_box(_v(x), _v(bbox_min), _v(bbox_max))


def _G_upper(x, kind, lo, hi, cone_axis, cone_cos, min_d2=None):
    d2 = bounded_distance2(_distance2_to_box(x, lo, hi), min_d2)
    # Directions from the lights to x: the box x - B; the emission cosine is m . (x - p) / |x - p|
    # with m within the cone's half-angle of its axis.
    cos_gamma = _max_cos_box(cone_axis, _sub(x, hi), _sub(x, lo))
    emission = jnp.where(kind == ORIENTED, _fmax(_cos_minus(cos_gamma, cone_cos), 0.0), 1.0)
    inside = d2 <= 0
    g = jnp.where(inside, jnp.inf, emission / jnp.where(inside, 1.0, d2))
    return jnp.where(kind == DIRECTIONAL, 1.0, g)


def G_upper(x, kind, bbox_min, bbox_max, cone_axis, cone_cos, min_d2=None):
    """Upper bound of the geometric term `G` over a cluster (Lightcuts §4.1).

    omni ``1 / dmin^2``; oriented ``cos_e / dmin^2``; directional ``1``; ``+inf`` for a point
    inside (or on) the box of a point-light cluster. With `min_d2` (the cluster's least squared
    bound distance, see the module docstring) ``dmin^2`` is ``max(dmin^2, min_d2)``.

    **Arguments:** `x` (..., 3); the node's `kind`, box, normal cone (axis, cosine of the
    half-angle; -1 is the whole sphere); `min_d2` (...,) or None.

    **Returns:** (...,) float32.
    """
    return _G_upper(_v(x), kind, _v(bbox_min), _v(bbox_max), _v(cone_axis), cone_cos, min_d2)


def _cosines(x, n, wo, kind, bbox_min, bbox_max, glossy=True):
    """Bounds of ``max(0, n . wi)`` and of ``max(0, n . h)`` over the cluster (component tuples);
    the second is None when not `glossy`."""
    lo, hi = _direction_box(x, kind, bbox_min, bbox_max)
    axis, cos_half = _box_cone(lo, hi)
    cos = _max_cos_box(n, lo, hi, cone=(axis, cos_half))
    if not glossy:
        return cos, None
    narrow = cos_half >= 0
    sin_half = _sqrt0(1.0 - cos_half * cos_half)
    # wi lies in the ball (centre cos(theta) a, radius sin(theta)); wi + wo in the same ball + wo.
    centre = _add(wo, _scale(axis, jnp.where(narrow, cos_half, 0.0)))
    radius = jnp.where(narrow, sin_half, 1.0)
    clen = jnp.sqrt(_dot(centre, centre))
    cone_ok = clen > radius * SAFETY
    csafe = jnp.where(cone_ok, clen, 1.0)
    h_axis = _scale(centre, 1.0 / csafe)
    ratio = radius / csafe
    h_cos_half = _sqrt0(1.0 - ratio * ratio)
    cos_h = _fmax(_cos_minus(_dot(n, h_axis), h_cos_half), 0.0)
    return cos, jnp.where(cone_ok, cos_h, 1.0)


def max_cos_receiver(x, n, kind, bbox_min, bbox_max):
    """Upper bound of ``max(0, n . wi)`` over the directions from `x` into the cluster."""
    lo, hi = _direction_box(_v(x), kind, _v(bbox_min), _v(bbox_max))
    return _max_cos_box(_v(n), lo, hi)


def max_cos_half(x, n, wo, kind, bbox_min, bbox_max):
    """Upper bound of ``max(0, n . h)``, ``h = normalize(wi + wo)``, over the cluster's `wi`."""
    return _cosines(_v(x), _v(n), _v(wo), kind, _v(bbox_min), _v(bbox_max))[1]


def _M_upper(x, n, wo, albedo, specular, exponent, kind, bbox_min, bbox_max, glossy=True):
    cos, cos_h = _cosines(x, n, wo, kind, bbox_min, bbox_max, glossy)
    if not glossy:  # every material diffuse (zero specular): the lobe term vanishes
        return tuple(albedo[k] / jnp.pi * cos for k in range(3))
    lobe = jnp.where(cos_h > 0, jnp.exp(exponent * jnp.log(_fmax(cos_h, 1e-30))),
                     jnp.where(exponent == 0, 1.0, 0.0))
    has_lobe = (specular[0] > 0) | (specular[1] > 0) | (specular[2] > 0)
    lobe = jnp.where(has_lobe, lobe, 0.0) * ((exponent + 8.0) / (8.0 * jnp.pi))
    return tuple((albedo[k] / jnp.pi + specular[k] * lobe) * cos for k in range(3))


def M_upper(x, n, wo, albedo, specular, exponent, kind, bbox_min, bbox_max):
    """Upper bound (RGB) of ``f(wi, wo) max(0, n . wi)`` over the cluster's directions `wi`.

    Diffuse ``albedo / pi * maxcos``; Blinn-Phong
    ``(albedo / pi + specular (e + 8) / (8 pi) maxcos_h^e) maxcos`` (docs/design.md §1 materials).

    **Returns:** (..., 3) float32.
    """
    m = _M_upper(_v(x), _v(n), _v(wo), _v(albedo), _v(specular), exponent, kind, _v(bbox_min),
                 _v(bbox_max))
    return jnp.stack(jnp.broadcast_arrays(*m), axis=-1)


def _bound_channels(x, n, wo, albedo, specular, exponent, kind, bbox_min, bbox_max, cone_axis,
                    cone_cos, intensity, min_d2=None):
    x, n, wo = _v(x), _v(n), _v(wo)
    lo, hi = _v(bbox_min), _v(bbox_max)
    m = _M_upper(x, n, wo, _v(albedo), _v(specular), exponent, kind, lo, hi)
    g = _G_upper(x, kind, lo, hi, _v(cone_axis), cone_cos, min_d2)
    inten = _v(intensity)
    return tuple(m[k] * inten[k] for k in range(3)), g


def error_bound_components(x, n, wo, albedo, specular, exponent, kind, bbox_min, bbox_max,
                           cone_axis, cone_cos, intensity, *, glossy: bool = True,
                           oriented: bool = True, min_d2=None):
    """`error_bound` with every vector given as a tuple of its three components.

    The form the cut search's kernels use: on flat 1-D components XLA:CPU fuses the whole bound
    into a few vectorized loops (arrays of shape (..., 3), broadcasting or strided columns make it
    several times slower). Static flags drop work that cannot matter: ``glossy=False`` when every
    material has zero specular (the lobe term vanishes), ``oriented=False`` when no node is
    oriented (the emission cosine is 1). With both True it equals `error_bound` exactly.
    `min_d2`: the nodes' least squared bound distance (`NodeData.min_d2`), None when unbounded.
    """
    m = _M_upper(x, n, wo, albedo, specular, exponent, kind, bbox_min, bbox_max, glossy)
    if oriented:
        g = _G_upper(x, kind, bbox_min, bbox_max, cone_axis, cone_cos, min_d2)
    else:
        d2 = bounded_distance2(_distance2_to_box(x, bbox_min, bbox_max), min_d2)
        inside = d2 <= 0
        g = jnp.where(inside, jnp.inf, 1.0 / jnp.where(inside, 1.0, d2))
        g = jnp.where(kind == DIRECTIONAL, 1.0, g)
    y = sum(LUMA[k] * (m[k] * intensity[k]) for k in range(3))
    return _times_g(y, g)


def _times_g(mi, g):
    finite = jnp.isfinite(g)
    gsafe = jnp.where(finite, g, 0.0)
    return jnp.where(mi > 0, jnp.where(finite, mi * gsafe * SAFETY, jnp.inf), 0.0)


def error_bound_rgb(x, n, wo, albedo, specular, exponent, kind, bbox_min, bbox_max, cone_axis,
                    cone_cos, intensity, min_d2=None):
    """``M_upper * G_upper * I_C`` per channel (RGB), `+inf` where `G_upper` is infinite and the
    cluster can contribute, 0 where it cannot (no NaN). Leaves are *not* special-cased here.
    `min_d2`: see `G_upper`."""
    mi, g = _bound_channels(x, n, wo, albedo, specular, exponent, kind, bbox_min, bbox_max,
                            cone_axis, cone_cos, intensity, min_d2)
    return jnp.stack(jnp.broadcast_arrays(*(_times_g(c, g) for c in mi)), axis=-1)


def error_bound(x, n, wo, albedo, specular, exponent, kind, bbox_min, bbox_max, cone_axis, cone_cos,
                intensity, min_d2=None):
    """The luminance of `error_bound_rgb`: the quantity compared with
    ``error_ratio * Y(estimate)`` by the cut search. Leaves are not special-cased here.
    `min_d2`: see `G_upper`."""
    mi, g = _bound_channels(x, n, wo, albedo, specular, exponent, kind, bbox_min, bbox_max,
                            cone_axis, cone_cos, intensity, min_d2)
    y = LUMA[0] * mi[0] + LUMA[1] * mi[1] + LUMA[2] * mi[2]
    return _times_g(y, g)


def node_error_bound(pt: PointData, nd: NodeData):
    """The default per-(point, node) bound of the cut search: `error_bound` (luminance).

    A replacement (the `bound_fn` of `jaxcuts._cuts.search`) has the same signature and returns
    an upper bound in luminance; the search sets it to 0 at the leaves itself.
    """
    return error_bound(pt.x, pt.n, pt.wo, pt.albedo, pt.specular, pt.exponent, nd.kind, nd.bbox_min,
                       nd.bbox_max, nd.cone_axis, nd.cone_cos, nd.intensity, nd.min_d2)
