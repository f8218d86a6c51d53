"""The reference: Walter's sequential max-heap refinement, one point at a time, for tests.

It uses the vectorized search's own bound and estimate (`jaxcuts._kernels.evaluate_nodes`), so
the two differ only in the order of the splits (docs/design.md §3).
"""

from __future__ import annotations

import functools
import heapq
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ._bounds import PointData
from ._kernels import TreeArrays, evaluate_nodes, tree_arrays
from ._radiometry import LUMA

_LUMA = np.asarray(LUMA)


# --------------------------------------------------------------------------------------------
# The max-heap reference (Walter et al. 2005), one point at a time
# --------------------------------------------------------------------------------------------

@functools.partial(jax.jit, static_argnames=("bound_fn",))
def _evaluate_single(tree: TreeArrays, node, pt: PointData, vis, *, bound_fn=None):
    return evaluate_nodes(tree, node, PointData(*(a[None] for a in pt)), vis, bound_fn)


def _material_params(material, materials=None):
    """(albedo, specular, exponent) float32 from a material object, a triple, or an id + table."""
    if hasattr(material, "albedo"):
        alb = np.asarray(material.albedo, np.float32)
        spec = np.asarray(getattr(material, "specular", (0.0, 0.0, 0.0)), np.float32)
        expo = np.float32(getattr(material, "exponent", 0.0))
        return alb, spec, expo
    if np.ndim(material) == 0:
        i = max(int(material), 0)
        return (np.asarray(materials.albedo[i], np.float32), np.asarray(materials.specular[i], np.float32),
                np.float32(materials.exponent[i]))
    alb, spec, expo = material
    return np.asarray(alb, np.float32), np.asarray(spec, np.float32), np.float32(expo)


def heap_cut(tree, lights, x, n, wo, material, visibility_fn: Callable, *, error_ratio: float = 0.02,
             max_cut: int = 1000, materials=None, initial_cut=None, bound_fn=None,
             use_visibility: bool = True, point_extra=None) -> dict:
    """The lightcut of one shading point by Walter's max-heap refinement (Lightcuts §4).

    Start from the roots (or `initial_cut`); repeatedly pop the node of largest error bound and
    replace it by its children, until the largest bound is at most ``error_ratio * Y(estimate)`` or
    the cut holds `max_cut` nodes. The child holding the parent's representative reuses its
    visibility; the other traces one shadow ray. Bounds and estimates are those of the vectorized
    search (`evaluate_nodes`, called on two nodes at a time), so the two differ only in the order of
    the splits. Plain Python and slow: a reference for tests.

    **Arguments:** `x`, `n`, `wo` (3,); `material`: a `Diffuse`/`BlinnPhong`, an
    ``(albedo, specular, exponent)`` triple, or a material id with `materials` (a `MaterialTable`);
    `visibility_fn(x (k,3), n (k,3), light_index (k,)) -> bool (k,)`; `point_extra`: this
    point's row of the `point_extra` of `search` (its `pt.extra` for `bound_fn`; default a (1,)
    zero, as `search` gives).

    **Returns:** a dict with `radiance` (3,), `cut` (node ids), `cut_size`, `search_steps`,
    `shadow_rays`, `error_bound` (sum of the cut's bounds, luminance).
    """
    tarr = tree_arrays(tree, lights)
    alb, spec, expo = _material_params(material, materials)
    pt = PointData(jnp.asarray(x, jnp.float32), jnp.asarray(n, jnp.float32), jnp.asarray(wo, jnp.float32),
                   jnp.asarray(alb), jnp.asarray(spec), jnp.float32(expo),
                   jnp.zeros(1, jnp.float32) if point_extra is None else jnp.asarray(point_extra))
    xs = np.asarray(x, np.float32)[None]
    ns = np.asarray(n, np.float32)[None]
    rep = np.asarray(tree.rep)
    rays = 0

    def visible(light):
        nonlocal rays
        if not use_visibility:
            return True
        rays += 1
        return bool(visibility_fn(xs, ns, np.array([light]))[0])

    def evaluate(nodes, vis):
        nodes = list(nodes) + [-1] * (2 - len(nodes))
        vis = list(vis) + [True] * (2 - len(vis))
        b, e = _evaluate_single(tarr, jnp.asarray(nodes, jnp.int32), pt, jnp.asarray(vis),
                                bound_fn=bound_fn)
        return np.asarray(b), np.asarray(e, np.float64)

    start = list(np.asarray(tree.roots if initial_cut is None else initial_cut, np.int64))
    start = [int(s) for s in start if s >= 0]
    cut: dict[int, tuple[float, np.ndarray, bool]] = {}
    heap: list[tuple[float, int]] = []
    steps = 0
    for i in range(0, len(start), 2):
        nodes = start[i:i + 2]
        vs = [visible(int(rep[c])) for c in nodes]
        b, e = evaluate(nodes, vs)
        for j, c in enumerate(nodes):
            cut[c] = (float(b[j]), e[j], vs[j])
            heapq.heappush(heap, (-float(b[j]), c))
        steps += len(nodes)
    total = np.sum([v[1] for v in cut.values()], axis=0)
    left, right = np.asarray(tree.left), np.asarray(tree.right)
    while heap and len(cut) < max_cut:
        top_bound = -heap[0][0]
        if not top_bound > error_ratio * float(total @ _LUMA):
            break
        _, node = heapq.heappop(heap)
        _, e_parent, v_parent = cut.pop(node)
        lc, rc = int(left[node]), int(right[node])
        if rep[lc] == rep[node]:
            vs = [v_parent, visible(int(rep[rc]))]
        else:
            vs = [visible(int(rep[lc])), v_parent]
        b, e = evaluate([lc, rc], vs)
        steps += 2
        total = total - e_parent + e[0] + e[1]
        for j, c in enumerate((lc, rc)):
            cut[c] = (float(b[j]), e[j], vs[j])
            heapq.heappush(heap, (-float(b[j]), c))
    radiance = np.sum([v[1] for v in cut.values()], axis=0)
    return dict(radiance=radiance.astype(np.float32), cut=np.array(sorted(cut), np.int64),
                cut_size=len(cut), search_steps=steps, shadow_rays=rays,
                error_bound=float(np.sum([v[0] for v in cut.values()])))
