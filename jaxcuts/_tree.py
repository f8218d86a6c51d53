"""The light tree: a forest of binary trees of point lights in flat arrays (docs/design.md §2).

A node is a *cluster* of lights of one kind. Each node stores what the cut search needs to bound and
estimate the cluster's contribution (Walter et al., "Lightcuts", SIGGRAPH 2005, §4):

- an axis-aligned box of the lights' positions (omni, oriented) or of their direction vectors `w`
  (directional; Lightcuts bounds directional lights by the box of their directions);
- for oriented lights, a *normal cone* (unit axis, cosine of the half-angle) that contains every
  emission normal of the cluster;
- the summed RGB intensity;
- a *representative* light, drawn with probability proportional to luminance, such that a parent's
  representative is one of its children's (so splitting a node needs one new shadow ray).

Node ids: leaves are nodes ``0..N-1`` and leaf `j` holds light `j`; internal nodes follow
(``N..M-1``), every child id is smaller than its parent's; ``M = 2N - R`` for `R` roots, one root per
light kind present, in kind order (`roots`).

The tree is built bottom-up by agglomerative clustering on the Lightcuts size metric
(Lightcuts §4.1)

$$ d(C) = I_C \\, \\big(\\alpha_C^2 + c^2 (1 - \\cos\\beta_C)^2\\big) $$

(`I_C`: luminance of the summed intensity; `alpha_C`: diagonal of the box; `beta_C`: half-angle of
the normal cone, oriented lights only; `c`: the scene's bounding-box diagonal). The greedy algorithm
(merge the pair of least `d` until one cluster is left) is O(N^2) or worse; `build_tree` uses the
*parallel locally-ordered clustering* of Meister and Bittner ("Parallel locally-ordered clustering for
bounding volume hierarchy construction", IEEE TVCG 2018), itself a parallel form of Walter et al.'s
locally-ordered agglomerative clustering ("Fast agglomerative clustering for rendering", IRT 2008):
clusters sit in a Morton order; each round, every cluster looks for the partner of least merged
metric among its `radius` neighbours on either side, mutual best pairs merge (the merged cluster takes
the left one's place), and the order is compacted. Every round is a handful of numpy operations over
all clusters; tens of rounds build a tree of 500k lights in seconds. `build_tree_greedy` is the exact
greedy builder, for tests on small inputs.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ._lights import DIRECTIONAL, KIND_NAMES, OMNI, ORIENTED, Lights

LUMA = np.array([0.2126, 0.7152, 0.0722])

# Small relative luminance given to every light for the *metric* only (see `build_tree`).
_EPS_LUMINANCE = 1e-6


@dataclasses.dataclass(frozen=True, eq=False)
class LightTree:
    """A forest of binary light trees (one per light kind present), in flat structure-of-arrays.

    Node ids: leaves are nodes ``0..N-1`` and leaf `j` holds light `j`; internal nodes follow
    (``N..M-1``); a child's id is always smaller than its parent's.

    Fields (M nodes, N lights, R roots):

    - `kind` (M,) int8: light kind of every light under the node.
    - `bbox_min`, `bbox_max` (M, 3) float32: bounds of the positions (omni, oriented) or of the
      direction vectors `w` (directional).
    - `cone_axis` (M, 3) float32: oriented: unit axis of the normal cone; others ``(0, 0, 0)``.
    - `cone_cos` (M,) float32: oriented: cosine of the cone's half-angle (-1: the whole sphere),
      rounded down so that the stored cone contains the children's; others 1.
    - `intensity` (M, 3) float32: summed RGB intensity of the node's lights.
    - `rep` (M,) int32: representative light index.
    - `left`, `right` (M,) int32: children, -1 for leaves.
    - `parent` (M,) int32: -1 for roots.
    - `light` (M,) int32: light index for leaves, -1 for internal nodes.
    - `roots` (R,) int32: one root per light kind present, in kind order.
    - `depth` (M,) int32: 0 at the roots.
    - `height` (M,) int32: 0 at the leaves, ``1 + max(children's)`` above.
    - `num_leaves` (M,) int32: number of lights under the node.
    - `start` (M,) int32 and `leaf_order` (N,) int32: the lights under node `i` are
      ``leaf_order[start[i] : start[i] + num_leaves[i]]``.
    - `metric` (M,) float32: the Lightcuts size metric ``I (alpha^2 + c^2 (1 - cos beta)^2)`` of the
      node (0 at the leaves).
    - `levels`: tuple of ``(first, stop)`` ranges of internal node ids, bottom-up; the children of
      the nodes of a range all lie in earlier ranges or are leaves, so a bottom-up pass can be
      vectorized per range.
    - `num_lights`, `scene_diagonal`, `seed`, `build_seconds` (the clustering's wall time; the
      representatives' draw is not included).
    """

    kind: np.ndarray
    bbox_min: np.ndarray
    bbox_max: np.ndarray
    cone_axis: np.ndarray
    cone_cos: np.ndarray
    intensity: np.ndarray
    rep: np.ndarray
    left: np.ndarray
    right: np.ndarray
    parent: np.ndarray
    light: np.ndarray
    roots: np.ndarray
    num_lights: int
    build_seconds: float
    depth: np.ndarray
    height: np.ndarray
    num_leaves: np.ndarray
    start: np.ndarray
    leaf_order: np.ndarray
    metric: np.ndarray
    levels: tuple
    scene_diagonal: float
    seed: int

    @property
    def num_nodes(self) -> int:
        return int(self.kind.shape[0])

    @property
    def luminance(self) -> np.ndarray:
        """(M,) float32 luminance of each node's summed intensity."""
        return (self.intensity.astype(np.float64) @ LUMA).astype(np.float32)

    def lights_of(self, node: int) -> np.ndarray:
        """Indices of the lights under `node` (a view into `leaf_order`)."""
        s = int(self.start[node])
        return self.leaf_order[s:s + int(self.num_leaves[node])]

    def __repr__(self):
        return (f"LightTree({self.num_lights} lights, {self.num_nodes} nodes, "
                f"{len(self.roots)} roots, depth {int(self.depth.max()) if self.num_nodes else 0}, "
                f"built in {self.build_seconds:.2f} s)")


# --------------------------------------------------------------------------------------------
# Cluster algebra (float64 internally)
# --------------------------------------------------------------------------------------------

def _cone_union_angle(axis_a, th_a, axis_b, th_b):
    """Half-angle of the smallest cone containing two cones (vectorized; angles in radians).

    With ``phi`` the angle between the axes and ``th_a >= th_b``: if ``phi + th_b <= th_a`` the
    larger cone already contains the smaller; otherwise ``theta = min(pi, (phi + th_a + th_b) / 2)``.
    """
    dots = np.einsum("ij,ij->i", axis_a, axis_b)
    phi = np.arccos(np.clip(dots, -1.0, 1.0))
    big = np.maximum(th_a, th_b)
    small = np.minimum(th_a, th_b)
    return np.where(phi + small <= big, big, np.minimum(np.pi, 0.5 * (phi + big + small)))


def _cone_union(axis_a, th_a, axis_b, th_b):
    """Axis and half-angle of the smallest cone containing cones a and b (Lightcuts; pbrt-v4's
    ``Union(DirectionCone, DirectionCone)``).

    The new axis lies in the plane of the two axes, rotated from the wider cone's axis towards the
    other's by ``theta - th_wide``. Opposite axes have no such plane: any direction perpendicular
    to the wide axis is used (a valid, if not unique, choice). ``theta = pi`` is the whole sphere.
    """
    swap = th_b > th_a
    a1 = np.where(swap[:, None], axis_b, axis_a)
    a2 = np.where(swap[:, None], axis_a, axis_b)
    t1 = np.where(swap, th_b, th_a)
    t2 = np.where(swap, th_a, th_b)
    cross = np.cross(a1, a2)
    dots = np.einsum("ij,ij->i", a1, a2)
    phi = np.arctan2(np.linalg.norm(cross, axis=1), dots)
    contained = phi + t2 <= t1
    theta = np.where(contained, t1, np.minimum(np.pi, 0.5 * (phi + t1 + t2)))
    # Direction in the plane of a1, a2, perpendicular to a1.
    ortho = a2 - dots[:, None] * a1
    on = np.linalg.norm(ortho, axis=1)
    degenerate = on < 1e-12
    if np.any(degenerate):
        ad = a1[degenerate]
        pick = np.argmin(np.abs(ad), axis=1)
        e = np.zeros_like(ad)
        e[np.arange(len(ad)), pick] = 1.0
        perp = np.cross(ad, e)
        ortho[degenerate] = perp
        on[degenerate] = np.linalg.norm(perp, axis=1)
    ortho /= on[:, None]
    rot = np.where(contained | (theta >= np.pi), 0.0, theta - t1)
    axis = np.cos(rot)[:, None] * a1 + np.sin(rot)[:, None] * ortho
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    return axis, theta


class _Clusters:
    """Working arrays of the build, indexed by node id (float64), and the merge operation."""

    def __init__(self, lights: Lights, scene_diagonal: float):
        n = len(lights)
        kinds = np.unique(lights.kind)
        m = 2 * n - len(kinds)
        self.n, self.m = n, m
        self.c2 = float(scene_diagonal) ** 2
        self.kind = np.zeros(m, np.int8)
        self.kind[:n] = lights.kind
        pts = np.where((lights.kind == DIRECTIONAL)[:, None], lights.normal, lights.position)
        self.bmin = np.zeros((m, 3))
        self.bmax = np.zeros((m, 3))
        self.bmin[:n] = pts
        self.bmax[:n] = pts
        self.axis = np.zeros((m, 3))
        self.axis[:n] = np.where((lights.kind == ORIENTED)[:, None], lights.normal, 0.0)
        self.theta = np.zeros(m)
        self.rgb = np.zeros((m, 3))
        self.rgb[:n] = lights.intensity
        self.lum = np.zeros(m)
        self.lum[:n] = self.rgb[:n] @ LUMA
        # Luminance used by the metric: the true one plus a tiny amount per light, so that clusters
        # of dark lights are still grouped by geometry (their metric would be 0 otherwise).
        self.ymetric = np.zeros(m)
        self.count = np.zeros(m, np.int64)
        self.count[:n] = 1
        self.left = np.full(m, -1, np.int32)
        self.right = np.full(m, -1, np.int32)
        self.next_id = n
        self.levels: list[tuple[int, int]] = []
        self.roots: list[int] = []
        for k in kinds:
            sel = lights.kind == k
            mean = float(self.lum[:n][sel].mean())
            eps = _EPS_LUMINANCE * (mean if mean > 0 else 1.0)
            self.ymetric[:n][sel] = self.lum[:n][sel] + eps

    def cost(self, a, b, kind):
        """Metric of the union of clusters `a` and `b` (id arrays, all of one `kind`)."""
        return _pair_cost(self.bmin[a], self.bmax[a], self.axis[a], self.theta[a], self.ymetric[a],
                          self.bmin[b], self.bmax[b], self.axis[b], self.theta[b], self.ymetric[b],
                          kind, self.c2)

    def merge(self, a, b):
        """Create one new node per pair ``(a[i], b[i])``; returns the new ids (one level)."""
        k = len(a)
        new = np.arange(self.next_id, self.next_id + k)
        self.next_id += k
        self.levels.append((int(new[0]), int(new[-1]) + 1))
        self.kind[new] = self.kind[a]
        self.bmin[new] = np.minimum(self.bmin[a], self.bmin[b])
        self.bmax[new] = np.maximum(self.bmax[a], self.bmax[b])
        ori = self.kind[a] == ORIENTED
        if np.any(ori):
            ax, th = _cone_union(self.axis[a[ori]], self.theta[a[ori]],
                                 self.axis[b[ori]], self.theta[b[ori]])
            self.axis[new[ori]] = ax
            self.theta[new[ori]] = th
        self.rgb[new] = self.rgb[a] + self.rgb[b]
        self.lum[new] = self.rgb[new] @ LUMA
        self.ymetric[new] = self.ymetric[a] + self.ymetric[b]
        self.count[new] = self.count[a] + self.count[b]
        self.left[new] = a
        self.right[new] = b
        return new


def _pair_cost(lo_a, hi_a, ax_a, th_a, y_a, lo_b, hi_b, ax_b, th_b, y_b, kind, c2):
    """``I (alpha^2 + c^2 (1 - cos beta)^2)`` of the union of clusters a and b (vectorized)."""
    d = np.maximum(hi_a, hi_b) - np.minimum(lo_a, lo_b)
    size = np.einsum("ij,ij->i", d, d)
    if kind == ORIENTED:
        th = _cone_union_angle(ax_a, th_a, ax_b, th_b)
        one_minus_cos = 2.0 * np.sin(0.5 * th) ** 2
        size = size + c2 * one_minus_cos ** 2
    return (y_a + y_b) * size


# --------------------------------------------------------------------------------------------
# Morton order
# --------------------------------------------------------------------------------------------

def _morton(coords: np.ndarray, bits: int) -> np.ndarray:
    """Morton (Z-order) codes of points already quantized to ``[0, 2^bits)`` per dimension."""
    q = coords.astype(np.uint64)
    dims = q.shape[1]
    code = np.zeros(len(q), np.uint64)
    for bit in range(bits):
        for d in range(dims):
            code |= ((q[:, d] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(bit * dims + d)
    return code


def _sort_key(c: _Clusters, ids: np.ndarray, kind: int, normal_weight: float) -> np.ndarray:
    """Morton order of the lights `ids` of one kind.

    omni: 3-D code of positions; directional: 3-D code of directions; oriented: 6-D code of
    ``(p, normal_weight * L * n)`` with `L` the largest side of the lights' box, every dimension
    quantized with the same cell size (10 bits for the widest), so position and normal differences
    weigh alike up to `normal_weight`.
    """
    pts = c.bmin[ids]
    if kind == ORIENTED:
        ext = float(np.max(pts.max(0) - pts.min(0)))
        ext = ext if ext > 0 else 1.0
        pts = np.concatenate([pts, normal_weight * ext * c.axis[ids]], axis=1)
        bits = 10
    else:
        bits = 21
    lo = pts.min(0)
    span = float(np.max(pts.max(0) - lo))
    scale = ((1 << bits) - 1) / span if span > 0 else 0.0
    q = np.clip(np.floor((pts - lo) * scale), 0, (1 << bits) - 1)
    return np.argsort(_morton(q, bits), kind="stable")


def _pair_jitter(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A hash of the (unordered) node pair in [0, 1): breaks ties between equal costs consistently."""
    lo = np.minimum(a, b).astype(np.uint64)
    hi = np.maximum(a, b).astype(np.uint64)
    h = lo * np.uint64(0x9E3779B97F4A7C15) ^ (hi + np.uint64(0x632BE59BD9B4E019)) * np.uint64(
        0xC2B2AE3D27D4EB4F)
    h ^= h >> np.uint64(31)
    h *= np.uint64(0xBF58476D1CE4E5B9)
    h ^= h >> np.uint64(29)
    return (h >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53))


def _ploc(c: _Clusters, ids: np.ndarray, kind: int, radius: int, normal_weight: float,
          bar=None) -> int:
    """Parallel locally-ordered clustering of the lights `ids` (one kind); returns the root id."""
    act = ids[_sort_key(c, ids, kind, normal_weight)].astype(np.int64)
    while len(act) > 1:
        n = len(act)
        r = min(radius, n - 1)
        lo, hi, ax, th, y = c.bmin[act], c.bmax[act], c.axis[act], c.theta[act], c.ymetric[act]
        # cost[i, d-1]: merging act[i] with act[i+d]; +inf past the end.
        fwd = np.full((n, r), np.inf)
        for d in range(1, r + 1):
            cost = _pair_cost(lo[:-d], hi[:-d], ax[:-d], th[:-d], y[:-d],
                              lo[d:], hi[d:], ax[d:], th[d:], y[d:], kind, c.c2)
            # A consistent total order on pairs: equal costs (grids, duplicates) are broken by a
            # hash of the pair, so that the mutual-nearest test always finds many pairs.
            jit = _pair_jitter(act[:-d], act[d:])
            fwd[:-d, d - 1] = cost * (1.0 + 1e-9 * jit) + 1e-300 * jit
        bwd = np.full((n, r), np.inf)
        for d in range(1, r + 1):
            bwd[d:, d - 1] = fwd[:-d, d - 1]
        both = np.concatenate([fwd, bwd], axis=1)
        best = np.argmin(both, axis=1)
        offset = np.where(best < r, best + 1, -(best - r + 1))
        partner = np.arange(n) + offset
        mutual = partner[partner] == np.arange(n)
        first = mutual & (offset > 0)
        i = np.nonzero(first)[0]
        j = partner[i]
        new = c.merge(act[i], act[j])
        keep = np.ones(n, bool)
        keep[j] = False
        act[i] = new
        act = act[keep]
        if bar is not None:
            bar.update(len(i))
    return int(act[0])


def _greedy(c: _Clusters, ids: np.ndarray, kind: int) -> int:
    """Exact greedy clustering: repeatedly merge the globally cheapest pair (O(n^2) memory)."""
    act = list(int(i) for i in ids)
    n = len(act)
    arr = np.array(act)
    ia, ib = np.triu_indices(n, 1)
    cost = np.full((n, n), np.inf)
    cost[ia, ib] = c.cost(arr[ia], arr[ib], kind)
    alive = np.ones(n, bool)
    slot = arr.copy()  # node id in each slot
    for _ in range(n - 1):
        flat = int(np.argmin(cost))
        p, q = divmod(flat, n)
        new = int(c.merge(np.array([slot[p]]), np.array([slot[q]]))[0])
        slot[p] = new
        alive[q] = False
        cost[q, :] = np.inf
        cost[:, q] = np.inf
        others = np.nonzero(alive)[0]
        others = others[others != p]
        if len(others):
            row = c.cost(np.full(len(others), new), slot[others], kind)
            cost[p, :] = np.inf
            cost[:, p] = np.inf
            lo_ = np.minimum(others, p)
            hi_ = np.maximum(others, p)
            cost[lo_, hi_] = row
    return int(slot[np.nonzero(alive)[0][0]])


# --------------------------------------------------------------------------------------------
# Finishing: topology, representatives, float32 arrays
# --------------------------------------------------------------------------------------------

def _cos_down(theta: np.ndarray) -> np.ndarray:
    """float32 cosines rounded down (a conservative, i.e. wider, stored cone)."""
    cos = np.cos(theta).astype(np.float32)
    inner = theta > 0
    cos[inner] = np.nextafter(np.cos(np.minimum(theta[inner] + 1e-6, np.pi)).astype(np.float32),
                              np.float32(-2.0))
    return np.maximum(cos, np.float32(-1.0))


def draw_representatives(tree: LightTree, seed: int) -> LightTree:
    """The same tree with representatives drawn anew from `seed`.

    Bottom-up, each internal node keeps its left child's representative with probability
    ``Y_left / (Y_left + Y_right)`` (luminance sums) and its right child's otherwise; if both
    children are black, the weights are the children's numbers of lights. By telescoping, the
    representative of a node is light `j` with probability ``Y_j / Y_node`` (uniform over a black
    node's lights), and a parent's representative is always one of its children's (Lightcuts §4).
    The draw uses ``np.random.default_rng(seed)``: one uniform per node, in node-id order.
    """
    lum = tree.intensity.astype(np.float64) @ LUMA
    count = tree.num_leaves.astype(np.float64)
    u = np.random.default_rng(seed).random(tree.num_nodes)
    rep = np.full(tree.num_nodes, -1, np.int32)
    n = tree.num_lights
    rep[:n] = np.arange(n, dtype=np.int32)
    for first, stop in tree.levels:
        lft, rgt = tree.left[first:stop], tree.right[first:stop]
        wl, wr = lum[lft], lum[rgt]
        black = wl + wr <= 0
        wl = np.where(black, count[lft], wl)
        wr = np.where(black, count[rgt], wr)
        rep[first:stop] = np.where(u[first:stop] * (wl + wr) < wl, rep[lft], rep[rgt])
    return dataclasses.replace(tree, rep=rep, seed=int(seed))


def _finish(c: _Clusters, roots: list[int], scene_diagonal: float, seed: int,
            seconds: float) -> LightTree:
    m, n = c.m, c.n
    assert c.next_id == m, (c.next_id, m)
    parent = np.full(m, -1, np.int32)
    internal = np.arange(n, m)
    parent[c.left[n:]] = internal
    parent[c.right[n:]] = internal
    light = np.full(m, -1, np.int32)
    light[:n] = np.arange(n, dtype=np.int32)
    height = np.zeros(m, np.int32)
    for first, stop in c.levels:
        height[first:stop] = 1 + np.maximum(height[c.left[first:stop]], height[c.right[first:stop]])
    depth = np.zeros(m, np.int32)
    start = np.zeros(m, np.int64)
    roots_arr = np.array(roots, np.int32)
    start[roots_arr] = np.concatenate([[0], np.cumsum(c.count[roots_arr])[:-1]])
    for first, stop in reversed(c.levels):
        nodes = np.arange(first, stop)
        lft, rgt = c.left[first:stop], c.right[first:stop]
        depth[lft] = depth[nodes] + 1
        depth[rgt] = depth[nodes] + 1
        start[lft] = start[nodes]
        start[rgt] = start[nodes] + c.count[lft]
    leaf_order = np.zeros(n, np.int32)
    leaf_order[start[:n]] = np.arange(n, dtype=np.int32)
    ori = c.kind == ORIENTED
    cone_cos = np.ones(m, np.float32)
    cone_cos[ori] = _cos_down(c.theta[ori])
    cone_axis = np.where(ori[:, None], c.axis, 0.0).astype(np.float32)
    d = c.bmax - c.bmin
    one_minus_cos = np.where(ori, 2.0 * np.sin(0.5 * c.theta) ** 2, 0.0)
    metric = c.lum * (np.einsum("ij,ij->i", d, d) + c.c2 * one_minus_cos ** 2)
    metric[:n] = 0.0
    tree = LightTree(
        kind=c.kind.copy(), bbox_min=c.bmin.astype(np.float32), bbox_max=c.bmax.astype(np.float32),
        cone_axis=cone_axis, cone_cos=cone_cos, intensity=c.rgb.astype(np.float32),
        rep=np.zeros(m, np.int32), left=c.left.copy(), right=c.right.copy(), parent=parent,
        light=light, roots=roots_arr, num_lights=n, build_seconds=float(seconds), depth=depth,
        height=height, num_leaves=c.count.astype(np.int32), start=start.astype(np.int32),
        leaf_order=leaf_order, metric=metric.astype(np.float32), levels=tuple(c.levels),
        scene_diagonal=float(scene_diagonal), seed=int(seed))
    return draw_representatives(tree, seed)


def _build(lights: Lights, scene_diagonal: float, seed: int, cluster, progress: bool) -> LightTree:
    if not isinstance(lights, Lights):
        raise TypeError(f"expected a jaxcuts.Lights, got {type(lights).__name__}")
    if len(lights) == 0:
        raise ValueError("cannot build a light tree over no lights")
    t0 = time.perf_counter()
    c = _Clusters(lights, scene_diagonal)
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=c.m - c.n, desc="light tree", unit="merge")
    roots = []
    for k in (OMNI, ORIENTED, DIRECTIONAL):
        ids = np.nonzero(lights.kind == k)[0]
        if len(ids) == 0:
            continue
        roots.append(int(ids[0]) if len(ids) == 1 else cluster(c, ids, k, bar))
    if bar is not None:
        bar.close()
    return _finish(c, roots, scene_diagonal, seed, time.perf_counter() - t0)


def build_tree(lights: Lights, *, scene_diagonal: float, seed: int = 0, progress: bool = False,
               radius: int = 8, normal_weight: float = 1.0) -> LightTree:
    """Build the light forest of `lights` bottom-up on the Lightcuts size metric (docs/design.md §2).

    **Arguments:**

    - `lights`: a `jaxcuts.Lights`; one tree is built per light kind present.
    - `scene_diagonal`: `c` in the metric (the scene's bounding-box diagonal).
    - `seed`: seed of the representatives (the tree's structure does not depend on it).
    - `progress`: show a tqdm bar of the merges.
    - `radius`: neighbours searched on either side in the Morton order (PLOC's `r`). With 8, the
      metric sum is within a few per cent of the exact greedy build's and the mean cut size
      (diffuse, error ratio 0.02) within 1-3 % of it on 2000 lights; 16 costs twice the time for
      no measurable gain.
    - `normal_weight`: weight of the normal against the position in the 6-D Morton order of
      oriented lights (the normals are scaled to ``normal_weight`` times the lights' extent; 1
      measured best or near-best on VPLs on planes and on a sphere).

    **Returns:** a `LightTree`.

    Algorithm (parallel locally-ordered clustering, Meister & Bittner 2018): sort each kind's
    lights by Morton code (omni: position; oriented: position and normal; directional: direction);
    then, per round, every cluster finds the neighbour among its `radius` predecessors and
    successors whose union has the least metric ``I (alpha^2 + c^2 (1 - cos beta)^2)``; pairs that
    choose each other merge, the new cluster taking the left one's place. Equal costs are broken by
    a hash of the pair, so the choice is consistent and deterministic.

    Choices where docs/design.md is silent: the metric's `I` adds ``1e-6`` times the kind's mean light
    luminance per light (so black lights still cluster by geometry; the stored `metric` uses the
    true luminance); directional lights use ``I alpha^2`` on the box of their directions; the
    merged cone is the smallest cone containing both children's cones (the union of pbrt-v4's
    `DirectionCone`), its stored cosine rounded down.
    """
    def cluster(c, ids, k, bar):
        return _ploc(c, ids, k, radius, normal_weight, bar)
    return _build(lights, scene_diagonal, seed, cluster, progress)


def build_tree_greedy(lights: Lights, *, scene_diagonal: float, seed: int = 0) -> LightTree:
    """The exact greedy build (always merge the globally cheapest pair): a reference for tests.

    Memory O(N^2) and time O(N^3) in numpy terms: use it for a few hundred lights at most.
    Same metric and conventions as `build_tree`.
    """
    if len(lights) > 3000:
        raise ValueError("build_tree_greedy is a reference for small inputs (<= 3000 lights)")
    return _build(lights, scene_diagonal, seed, lambda c, ids, k, bar: _greedy(c, ids, k), False)


def tree_for(scene, seed: int = 0) -> LightTree:
    """The light tree of `scene` with representatives from `seed`, cached on
    ``scene.cache[("tree", seed)]``.

    The structure does not depend on the seed: a tree cached for another seed is reused and only its
    representatives are drawn again.
    """
    key = ("tree", int(seed))
    tree = scene.cache.get(key)
    if tree is None:
        other = next((v for k, v in scene.cache.items()
                      if isinstance(k, tuple) and len(k) == 2 and k[0] == "tree"
                      and isinstance(v, LightTree)), None)
        if other is not None and other.num_lights == len(scene.lights):
            tree = draw_representatives(other, seed)
        else:
            tree = build_tree(scene.lights, scene_diagonal=scene.diagonal, seed=seed)
        scene.cache[key] = tree
    return tree


def node_minimum(tree: LightTree, values) -> np.ndarray:
    """Per node, the least of `values` ``(N,)`` (one per light) over the node's lights: ``(M,)``,
    bottom-up through `LightTree.levels` (one vectorized step per range).

    The node's bound distance for ``G_upper`` is the least `Lights.min_distance` of its lights
    (docs/design.md §3): a node mixing bounded and unbounded lights gets 0, the unbounded bound.
    """
    values = np.asarray(values)
    out = np.zeros(tree.num_nodes, values.dtype)
    out[:tree.num_lights] = values
    for first, stop in tree.levels:
        out[first:stop] = np.minimum(out[tree.left[first:stop]], out[tree.right[first:stop]])
    return out


def tree_stats(tree: LightTree) -> dict:
    """Summary numbers of a tree: sizes, leaf depths, the summed Lightcuts metric.

    **Returns:** a dict with `num_lights`, `num_nodes`, `num_roots`, `depth_max`, `depth_mean`
    (over the leaves), `metric_sum` (sum of the size metric over internal nodes), `build_seconds`,
    and per kind present `<kind>_lights`, `<kind>_depth_max`, `<kind>_metric_sum`.
    """
    n = tree.num_lights
    leaf_depth = tree.depth[:n]
    out = {
        "num_lights": n,
        "num_nodes": tree.num_nodes,
        "num_roots": int(len(tree.roots)),
        "depth_max": int(leaf_depth.max()),
        "depth_mean": float(leaf_depth.mean()),
        "metric_sum": float(tree.metric.astype(np.float64).sum()),
        "build_seconds": float(tree.build_seconds),
    }
    for k in np.unique(tree.kind[:n]):
        name = KIND_NAMES[int(k)]
        sel = tree.kind == k
        out[f"{name}_lights"] = int(np.count_nonzero(sel[:n]))
        out[f"{name}_depth_max"] = int(tree.depth[:n][sel[:n]].max())
        out[f"{name}_metric_sum"] = float(tree.metric[sel].astype(np.float64).sum())
    return out
