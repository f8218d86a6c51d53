"""The search's device side: the light tree as columns, the node evaluation and the jitted kernels.

`TreeArrays` holds the tree's node attributes column by column (and packed, `PACK_*`), so that
the kernels gather one column per attribute and XLA:CPU vectorizes the fused arithmetic;
`evaluate_nodes` is the per-(point, node) bound and estimate; `Pool` the pool's point
attributes on the device; `_apply` (a pass's children), `_admit` (new pool rows) and
`_evaluate_frontier` (initial frontiers as flat pairs) are the jitted kernels of
`jaxcuts._cuts.search` (see its module docstring, and docs/design.md §3).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ._aot import kernel
from ._bounds import NodeData, PointData, _fmax, error_bound_components, node_error_bound
from ._lights import DIRECTIONAL, ORIENTED
from ._radiometry import bounded_distance2, contribution


# --------------------------------------------------------------------------------------------
# Static-shape helpers
# --------------------------------------------------------------------------------------------

def _pow2(n: int, lo: int = 1) -> int:
    return max(lo, 1 << max(0, int(n) - 1).bit_length())


def _bucket16(n: int, lo: int, hi: int) -> int:
    """Smallest ``lo * 16^j >= n``, capped at `hi` (few shapes for rarely called kernels)."""
    b = lo
    while b < n and b < hi:
        b *= 16
    return min(b, hi)


def _pow2_floor(n: int) -> int:
    return 1 << (max(1, int(n)).bit_length() - 1)


class TreeArrays(NamedTuple):
    """The light tree on the JAX side, padded to a power-of-two node count (padding: black leaves).

    `lpos`, `lnormal`: position and normal of each node's representative light. `packed`
    ``(M, 24)`` float32 holds, per node, everything a bound and an estimate read (columns
    `PACK_*`); `cols` is its transpose ``(24, M)``, one contiguous array per column, which the
    search kernels gather from: a gather per column gives XLA:CPU 1-D operands, on which it
    vectorizes the bound (a row gather is one load per node, but the columns of the gathered rows are
    strided and the fused bound then runs scalar code: 2-3x slower, measured on the temple).

    `clamp` ``(2, M)`` float32, only when some light has a bound distance (`Lights.min_distance`,
    docs/design.md §1): per node the squared bound distance of its representative (row 0, for the
    estimate) and the least over its lights (row 1, for ``G_upper``); None otherwise, so that an
    unbounded scene's kernels are the very programs they were before the bound existed (the
    pytree's structure is part of every kernel's cache key).
    """

    kind: jnp.ndarray
    bbox_min: jnp.ndarray
    bbox_max: jnp.ndarray
    cone_axis: jnp.ndarray
    cone_cos: jnp.ndarray
    intensity: jnp.ndarray
    rep: jnp.ndarray
    left: jnp.ndarray
    right: jnp.ndarray
    lpos: jnp.ndarray
    lnormal: jnp.ndarray
    packed: jnp.ndarray
    cols: jnp.ndarray
    clamp: jnp.ndarray | None = None


# Columns of `TreeArrays.packed`.
PACK_BMIN, PACK_BMAX, PACK_AXIS, PACK_COS, PACK_I, PACK_LPOS, PACK_LNRM, PACK_KIND, PACK_LEAF = (
    0, 3, 6, 9, 10, 13, 16, 19, 20)
PACK_WIDTH = 24


def tree_arrays(tree, lights) -> TreeArrays:
    """`TreeArrays` of a `LightTree` and its `Lights` (cached on the tree object)."""
    cached = getattr(tree, "_jax_arrays", None)
    if cached is not None and cached[0] is lights:
        return cached[1]
    m = int(tree.kind.shape[0])
    size = _pow2(m, 256)

    def pad(a, value=0, dtype=None):
        a = np.asarray(a, dtype)
        out = np.full((size,) + a.shape[1:], value, a.dtype)
        out[:m] = a
        return out

    rep = np.asarray(tree.rep, np.int32)
    cols = dict(
        kind=pad(tree.kind, 0, np.int32), bbox_min=pad(tree.bbox_min, 0, np.float32),
        bbox_max=pad(tree.bbox_max, 0, np.float32), cone_axis=pad(tree.cone_axis, 0, np.float32),
        cone_cos=pad(tree.cone_cos, 1, np.float32), intensity=pad(tree.intensity, 0, np.float32),
        rep=pad(rep, 0, np.int32), left=pad(tree.left, -1, np.int32),
        right=pad(tree.right, -1, np.int32),
        lpos=pad(np.asarray(lights.position, np.float32)[rep]),
        lnormal=pad(np.asarray(lights.normal, np.float32)[rep]))
    packed = np.zeros((size, PACK_WIDTH), np.float32)
    for col, key in ((PACK_BMIN, "bbox_min"), (PACK_BMAX, "bbox_max"), (PACK_AXIS, "cone_axis"),
                     (PACK_I, "intensity"), (PACK_LPOS, "lpos"), (PACK_LNRM, "lnormal")):
        packed[:, col:col + 3] = cols[key]
    packed[:, PACK_COS] = cols["cone_cos"]
    packed[:, PACK_KIND] = cols["kind"]
    packed[:, PACK_LEAF] = cols["left"] < 0
    clamp = None
    if lights.bounded:
        from ._tree import node_minimum

        d2 = np.square(np.asarray(lights.min_distance, np.float64)).astype(np.float32)
        clamp = np.zeros((2, size), np.float32)
        clamp[0, :m] = d2[rep]
        clamp[1, :m] = node_minimum(tree, d2)
        clamp = jax.device_put(clamp)
    # `jax.device_put`, not `jnp.asarray`: with the persistent cache on, `jnp.asarray` of a numpy
    # array traces and looks up a small `jit(stage)` per shape in every new process
    arrays = TreeArrays(**{k: jax.device_put(v) for k, v in cols.items()}, packed=jax.device_put(packed),
                        cols=jax.device_put(np.ascontiguousarray(packed.T)), clamp=clamp)
    try:
        object.__setattr__(tree, "_jax_arrays", (lights, arrays))
    except (AttributeError, TypeError):  # pragma: no cover - a tree type without a __dict__
        pass
    return arrays


def evaluate_nodes(tree: TreeArrays, node, pt: PointData, visible, bound_fn=None):
    """Error bound (luminance) and estimate (RGB) of nodes at points (JAX, broadcasting).

    The estimate is `jaxcuts._radiometry.contribution` of the node's representative with the
    node's summed intensity ``I_C`` and visibility `visible`; the bound is ``bound_fn(pt, node)``
    (default `jaxcuts._bounds.node_error_bound`), 0 at the leaves and for `node < 0` (empty).
    """
    bound_fn = node_error_bound if bound_fn is None else bound_fn
    row = tree.packed[jnp.maximum(node, 0)]

    def col(c, k=3):
        return row[..., c:c + k] if k > 1 else row[..., c]

    kind = col(PACK_KIND, 1).astype(jnp.int32)
    rep_d2 = node_d2 = None
    if tree.clamp is not None:
        rep_d2, node_d2 = tree.clamp[0][jnp.maximum(node, 0)], tree.clamp[1][jnp.maximum(node, 0)]
    nd = NodeData(kind, col(PACK_BMIN), col(PACK_BMAX), col(PACK_AXIS), col(PACK_COS, 1),
                  col(PACK_I), node_d2)
    empty = node < 0
    bound = bound_fn(pt, nd)
    bound = jnp.where(empty | (col(PACK_LEAF, 1) > 0), 0.0, bound)
    est = contribution(pt.x, pt.n, pt.wo, pt.albedo, pt.specular, pt.exponent, kind, col(PACK_LPOS),
                       col(PACK_LNRM), nd.intensity, jnp.asarray(visible, jnp.float32), rep_d2)
    est = jnp.where(empty[..., None], 0.0, est)
    return bound, est


def _estimate_components(x, n, wo, albedo, specular, exponent, kind, lpos, lnormal, intensity,
                         visible, *, glossy: bool = True, min_d2=None):
    """`jaxcuts._radiometry.contribution` written on component tuples (same operations, same
    order), for the flat kernels of the search; returns the three channels.

    ``glossy=False`` (every material has zero specular) drops the lobe, which is then exactly 0.
    `min_d2`: the representative's squared bound distance, through the radiometry's own
    `jaxcuts._radiometry.bounded_distance2` (None: unbounded). Tests check that it agrees with
    `contribution` to float32 rounding, with and without the bound.
    """
    def dot(a, b):
        return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]

    to = tuple(lpos[k] - x[k] for k in range(3))
    d2 = dot(to, to)
    inv_d = jnp.where(d2 > 0, 1.0 / jnp.sqrt(_fmax(d2, 1e-30)), 0.0)
    directional = kind == DIRECTIONAL
    wi = tuple(jnp.where(directional, lnormal[k], to[k] * inv_d) for k in range(3))
    d2 = bounded_distance2(d2, min_d2)
    inv_d2 = jnp.where(d2 > 0, 1.0 / _fmax(d2, 1e-30), 0.0)
    emit = jnp.where(kind == ORIENTED, _fmax(-dot(lnormal, wi), 0.0), 1.0)
    g = jnp.where(directional, 1.0, emit * inv_d2)
    cos = _fmax(dot(n, wi), 0.0)
    factor = cos * g * visible
    if glossy:
        h = tuple(wi[k] + wo[k] for k in range(3))
        hn = _fmax(jnp.sqrt(dot(h, h)), 1e-20)
        h = tuple(h[k] / hn for k in range(3))
        cos_h = _fmax(dot(n, h), 0.0)
        lobe = jnp.where(cos_h > 0, jnp.exp(exponent * jnp.log(_fmax(cos_h, 1e-30))),
                         jnp.where(exponent == 0, 1.0, 0.0))
        lobe = (exponent + 8.0) / (8.0 * jnp.pi) * lobe
        # materialise the shared terms once: the three channels would each recompute them
        factor, lobe = jax.lax.optimization_barrier((factor, lobe))
        return tuple((albedo[k] / jnp.pi + specular[k] * lobe) * factor * intensity[k]
                     for k in range(3))
    factor = jax.lax.optimization_barrier(factor)
    return tuple((albedo[k] / jnp.pi) * factor * intensity[k] for k in range(3))


def _gather_columns(table, index, which):
    """``table[c][index]`` for each column `c` in `which` (a dict name -> column), as 1-D gathers
    of contiguous columns, kept apart from their consumers (`optimization_barrier`) so that the
    fused arithmetic reads contiguous operands and is vectorized by XLA:CPU."""
    return {k: table[c][index] for k, c in which.items()}


def _tree_columns(tree: TreeArrays, node, oriented: bool, custom: bool):
    """The tree columns a bound and an estimate read at `node` (any shape; -1 reads node 0)."""
    nd = jnp.maximum(node, 0)
    which = {f"{name}{k}": c + k for name, c in (("bmin", PACK_BMIN), ("bmax", PACK_BMAX),
                                                   ("i", PACK_I), ("lpos", PACK_LPOS),
                                                   ("lnrm", PACK_LNRM)) for k in range(3)}
    which.update(kind=PACK_KIND, leaf=PACK_LEAF)
    if oriented or custom:
        which.update({f"axis{k}": PACK_AXIS + k for k in range(3)}, cos=PACK_COS)
    cols = _gather_columns(tree.cols, nd, which)
    if tree.clamp is not None:  # the bound distances: representative's, node's least
        cols.update(_gather_columns(tree.clamp, nd, dict(rep_d2=0, node_d2=1)))
    return cols


def _evaluate_flat(tree: TreeArrays, node, pcols, extra, visible, bound_fn, glossy: bool,
                   oriented: bool, return_columns: bool = False):
    """`evaluate_nodes` on columns: `node` int (any shape S), `pcols` the 16 point columns of
    `_pack_points` (a tuple of arrays broadcasting to S), `extra` ``S + (...)`` (only for a custom
    `bound_fn`), `visible` (S,). The default bound and the estimate run on 1-D components (see
    `jaxcuts._bounds.error_bound_components`); a custom `bound_fn` gets the usual `PointData` /
    `NodeData` arrays, unless it has a ``components`` attribute: that function then gets the
    components, in `error_bound_components`' order, `extra` (the spatial method's corner
    bound, `jaxcuts._spatial.initial.cell_corner_bound`) and ``min_d2``, the nodes' least squared
    bound distance (None when no light is bounded; `TreeArrays.clamp`).

    **Returns:** bound ``S``, estimate: a tuple of three ``S`` arrays (R, G, B); with
    `return_columns`, also the dict of the tree columns gathered at `node`.
    """
    cols = _tree_columns(tree, node, oriented, bound_fn is not None)
    cols, pcols = jax.lax.optimization_barrier((cols, tuple(pcols)))
    vec = lambda name: (cols[name + "0"], cols[name + "1"], cols[name + "2"])  # noqa: E731
    pvec = lambda c: (pcols[c], pcols[c + 1], pcols[c + 2])  # noqa: E731
    kind = cols["kind"].astype(jnp.int32)
    x, n, wo, albedo, specular, exponent = (pvec(0), pvec(3), pvec(6), pvec(9), pvec(12),
                                            pcols[15])
    if bound_fn is None:
        axis = vec("axis") if oriented else (0.0, 0.0, 1.0)
        bound = error_bound_components(x, n, wo, albedo, specular, exponent, kind, vec("bmin"),
                                       vec("bmax"), axis, cols.get("cos", 1.0), vec("i"),
                                       glossy=glossy, oriented=oriented, min_d2=cols.get("node_d2"))
    elif getattr(bound_fn, "components", None) is not None:  # the same bound on components
        bound = bound_fn.components(x, n, wo, albedo, specular, exponent, kind, vec("bmin"),
                                    vec("bmax"), vec("axis"), cols["cos"], vec("i"), extra,
                                    min_d2=cols.get("node_d2"))
    else:
        shape = jnp.shape(node)
        stack = lambda v: jnp.broadcast_to(jnp.stack(jnp.broadcast_arrays(*v), -1), shape + (3,))  # noqa: E731
        pt = PointData(stack(x), stack(n), stack(wo), stack(albedo), stack(specular),
                       jnp.broadcast_to(exponent, shape), extra)
        node_d2 = cols.get("node_d2")
        nd = NodeData(kind, stack(vec("bmin")), stack(vec("bmax")), stack(vec("axis")), cols["cos"],
                      stack(vec("i")), None if node_d2 is None else jnp.broadcast_to(node_d2, shape))
        bound = bound_fn(pt, nd)
    empty = node < 0
    bound = jnp.where(empty | (cols["leaf"] > 0), 0.0, bound)
    est = _estimate_components(x, n, wo, albedo, specular, exponent, kind, vec("lpos"),
                               vec("lnrm"), vec("i"), jnp.asarray(visible, jnp.float32),
                               glossy=glossy, min_d2=cols.get("rep_d2"))
    est = tuple(jnp.where(empty, 0.0, c) for c in est)
    return (bound, est, cols) if return_columns else (bound, est)


# --------------------------------------------------------------------------------------------
# The pool (device side) and its jitted passes
# --------------------------------------------------------------------------------------------

class Pool(NamedTuple):
    """Device state of the pools: per-row point attributes, written once per admitted point.

    The frontiers themselves (node ids, bounds, estimates, visibilities, running totals, counters)
    live on the host (`_Rows`), which selects and compacts the splits (`jaxcuts._frontier`); each
    pass gets the children's bounds, estimates and shadow rays back from `_apply`.
    """

    point: jnp.ndarray  # (16, ROWS) float32 columns: x, n, wo, albedo, specular, exponent
    extra: jnp.ndarray  # (ROWS, ...) caller's per-point data for `bound_fn`


def _pack_points(x, n, wo, albedo, specular, exponent):
    """Point attributes as rows of 16 floats: x, n, wo, albedo, specular, exponent."""
    return np.concatenate([x, n, wo, albedo, specular, np.asarray(exponent)[:, None]],
                          axis=1).astype(np.float32)


def _empty_pool(rows: int, extra_shape, extra_dtype) -> Pool:
    # filled on the host and put: `jnp.zeros` is a small compiled program per shape
    return Pool(point=jax.device_put(np.zeros((16, rows), np.float32)),
                extra=jax.device_put(np.zeros((rows,) + tuple(extra_shape), extra_dtype)))


def _shadow_rays(x, n, kind, lpos, lnormal, eps):
    """`jaxcuts._embree.Tracer.shadow_rays` on component tuples (same operations): origin
    ``x + eps n``, unit direction to the light, length ``|p - origin| - eps`` (directional lights:
    their direction and an infinite length). **Returns:** origin, direction ``(K, 3)``, tmax ``(K,)``."""
    origin = tuple(n[k] * eps + x[k] for k in range(3))
    to = tuple(lpos[k] - origin[k] for k in range(3))
    dist = jnp.sqrt(to[0] * to[0] + to[1] * to[1] + to[2] * to[2])
    inv = 1.0 / jnp.maximum(dist, 1e-30)
    directional = kind == DIRECTIONAL
    direction = tuple(jnp.where(directional, lnormal[k], to[k] * inv) for k in range(3))
    tmax = jnp.where(directional, jnp.inf, dist - eps)
    return jnp.stack(origin, -1), jnp.stack(direction, -1), tmax


def _point_columns(points, row):
    """The 16 point columns (`_pack_points` order) of rows `row` of the ``(16, P)`` table."""
    return tuple(_gather_columns(points, row, dict(enumerate(range(16)))).values())


def _rays_to_representatives(pcols, cols, eps):
    """`_shadow_rays` from the points of `pcols` to the representatives of the nodes whose tree
    columns are `cols` (as `_tree_columns` gathers them)."""
    vec = lambda name: tuple(cols[f"{name}{k}"] for k in range(3))  # noqa: E731
    return _shadow_rays(pcols[0:3], pcols[3:6], cols["kind"].astype(jnp.int32), vec("lpos"),
                        vec("lnrm"), eps)


@kernel(static_argnames=("bound_fn", "glossy", "oriented", "rays"))
def _apply(pool: Pool, tree: TreeArrays, row, children, eps, *, bound_fn, glossy: bool,
           oriented: bool, rays: bool):
    """One pass, part 2: bounds ``(2, size)`` and estimates as visible (three ``(2, size)``
    channels; the host zeroes the blocked ones) of the children ``(2, size)`` of the splits at
    pool rows `row` ``(size,)``. Each split's point columns are gathered once and shared by its
    two children.

    With `rays`, also the shadow rays (`_shadow_rays`, offset `eps`) from each point to the
    representative of its second child (``children[1]``: the child whose representative is new),
    so that the host hands them to Embree as they are.
    """
    pcols = _point_columns(pool.point, row)
    extra = None
    if bound_fn is not None:
        extra = pool.extra[row]
        extra = jnp.broadcast_to(extra[None], (2,) + extra.shape)
    # the channels stay separate outputs: a stacked (3, ...) output is not vectorized by XLA:CPU
    bnd, est, cols = _evaluate_flat(tree, children, tuple(c[None, :] for c in pcols), extra, 1.0,
                                    bound_fn, glossy, oriented, return_columns=True)
    if not rays:
        return bnd, est, None
    return bnd, est, _rays_to_representatives(pcols, {k: v[1] for k, v in cols.items()}, eps)


@kernel(donate_argnums=(0,))
def _admit(pool: Pool, row, point, extra):
    """Write the attributes of admitted points (rows of 16) into pool rows `row` (out of range:
    padding)."""
    d = dict(mode="drop")
    return Pool(point=pool.point.at[:, row].set(point.T, **d), extra=pool.extra.at[row].set(extra, **d))


@kernel(static_argnames=("bound_fn", "glossy", "oriented", "rays"))
def _evaluate_frontier(tree: TreeArrays, node, points, extra, eps, *, bound_fn, glossy: bool,
                       oriented: bool, rays: bool):
    """The initial frontiers' kernel: bounds ``(K,)``, estimates as visible (three ``(K,)``
    channels) and, with `rays`, the shadow rays (`_shadow_rays`) of flat (point, node) pairs:
    `node` ``(K,)``, the pairs' point columns `points` ``(16, K)`` (`_pack_points`, transposed)
    and their `extra` ``(K, ...)`` (None without a `bound_fn`)."""
    pcols = tuple(points[i] for i in range(16))
    bnd, est, cols = _evaluate_flat(tree, node, pcols, extra, 1.0, bound_fn, glossy, oriented,
                                    return_columns=True)
    if not rays:
        return bnd, est, None
    return bnd, est, _rays_to_representatives(pcols, cols, eps)
