"""The radiometry of docs/design.md §1 as pure, broadcasting JAX functions.

Every renderer (exact sum, cut estimates, differentiable shading) calls `contribution`, so images,
statistics and gradients agree by construction. Visibility is an input, never computed here.
"""

from __future__ import annotations

import jax.numpy as jnp

from ._lights import DIRECTIONAL, ORIENTED

LUMA = (0.2126, 0.7152, 0.0722)


def luminance(rgb):
    """``Y = 0.2126 R + 0.7152 G + 0.0722 B`` over the last axis."""
    return rgb[..., 0] * LUMA[0] + rgb[..., 1] * LUMA[1] + rgb[..., 2] * LUMA[2]


def _dot(a, b):
    """Dot product over the last axis, written on components (``(a0 b0 + a1 b1) + a2 b2``: the
    order of the search kernels) so that XLA fuses it into its neighbours instead of emitting a
    reduction."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def brdf(n, wi, wo, albedo, specular, exponent):
    """``f(wi, wo)``: diffuse plus normalised Blinn-Phong (zero `specular` gives Lambert).

    Shapes broadcast; vectors on the last axis; returns RGB.
    """
    diffuse = albedo / jnp.pi
    h = wi + wo
    h = h / jnp.maximum(jnp.sqrt(_dot(h, h)), 1e-20)[..., None]
    cos_h = jnp.maximum(_dot(n, h), 0.0)
    # pow(0, 0) = 1 is what the formula means for exponent 0; guard log(0) for the gradient.
    lobe = jnp.where(cos_h > 0, jnp.exp(exponent * jnp.log(jnp.maximum(cos_h, 1e-30))),
                     jnp.where(exponent == 0, 1.0, 0.0))
    spec = specular * ((exponent + 8.0) / (8.0 * jnp.pi) * lobe)[..., None]
    return diffuse + spec


def bounded_distance2(d2, min_d2=None):
    """``max(d^2, dmin^2)``: the squared distance of the bounded geometric term (docs/design.md
    §1, *the VPL bound*), a select so that it costs one instruction in the fused kernels.

    The one place the bound is written: the contribution (`light_geometry`), the search kernels'
    estimate (`jaxcuts._kernels._estimate_components`) and ``G_upper`` (`jaxcuts._bounds`, with
    the node's least `min_distance`) all call it. ``min_d2=None`` (no light of the scene is
    bounded) returns `d2` itself: an unbounded scene traces the very same program as before the
    bound existed, so its images are unchanged bit for bit.
    """
    if min_d2 is None:
        return d2
    return jnp.where(d2 > min_d2, d2, min_d2)


def light_geometry(x, kind, lpos, lnormal, min_d2=None):
    """Incident direction `wi` (unit, towards the light) and the geometric factor `G`.

    omni: ``1/d^2``; oriented: ``max(0, -m.wi)/d^2``; directional: ``1`` with ``wi = w``. With
    `min_d2` (the light's squared `Lights.min_distance`, broadcasting; None: unbounded), ``d^2``
    is ``max(d^2, min_d2)`` (`bounded_distance2`); the direction `wi` is not changed.
    """
    to = lpos - x
    d2 = _dot(to, to)
    inv_d = jnp.where(d2 > 0, 1.0 / jnp.sqrt(jnp.maximum(d2, 1e-30)), 0.0)
    wi_point = to * inv_d[..., None]
    directional = kind == DIRECTIONAL
    wi = jnp.where(directional[..., None], lnormal, wi_point)
    d2 = bounded_distance2(d2, min_d2)
    inv_d2 = jnp.where(d2 > 0, 1.0 / jnp.maximum(d2, 1e-30), 0.0)
    emit = jnp.where(kind == ORIENTED, jnp.maximum(-_dot(lnormal, wi), 0.0), 1.0)
    g = jnp.where(directional, 1.0, emit * inv_d2)
    return wi, g


def contribution(x, n, wo, albedo, specular, exponent, kind, lpos, lnormal, lintensity, visible=1.0,
                 min_d2=None):
    """Radiance towards `wo` from one point light at shading point `x` (docs/design.md §1 table).

    ``f(wi, wo) * max(0, n.wi) * G * I * V``; all arguments broadcast against each other.
    `min_d2`: the light's squared bound distance (`light_geometry`), None for an unbounded scene.
    """
    wi, g = light_geometry(x, kind, lpos, lnormal, min_d2)
    cos = jnp.maximum(_dot(n, wi), 0.0)
    f = brdf(n, wi, wo, albedo, specular, exponent)
    return f * (cos * g * visible)[..., None] * lintensity
