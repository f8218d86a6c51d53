"""Lightcuts: the vectorized cut search (JAX passes + Embree batches) and the max-heap reference.

A *cut* of the light tree at a shading point `x` is a set of nodes covering every light once; its
estimate is ``sum_C f G V I_C`` at each node's representative and each node has the error bound
``E_C = M_upper G_upper I_C`` of `jaxcuts._bounds` (leaves: 0). Refinement starts from the roots
(or from a given *initial frontier*) and replaces nodes by their children until every bound is at
most ``threshold = error_ratio * Y(estimate)`` or the cut holds `max_cut` nodes (Walter et al.,
"Lightcuts", SIGGRAPH 2005, §4; docs/design.md §3).

**The vectorized search** (`search`) keeps, for a *pool* of ``B`` shading points, a frontier of
``C`` slots: node id (-1 empty), the node's error bound (luminance), its estimate (RGB) and the
visibility of its representative. Slots ``0..count-1`` are filled; a split writes one child in the
parent's slot and the other at ``count``, so the frontier never has holes. One *pass*:

1. Selection (`jaxcuts._frontier.select_pass`, numba, on the ``(B, C)`` bounds): each point's
   threshold ``error_ratio * Y(running total)``; the slots to split are those whose bound exceeds
   ``max(threshold, split_fraction * largest bound)`` -- the nodes the heap would split next, in
   its order, unless its threshold rose above them first; with the default fraction 0.5 the cuts
   stay within 1 % of the heap's (tests: 3 %). In a pass where that would take a cut past
   `max_cut`, the fraction is raised towards 1 (the largest first) and the excess trimmed, so
   `max_cut` is exact. The same loop compacts the selection into pairs (diffuse points' first)
   and finds the children; the child holding the parent's representative keeps its cached
   visibility.
2. `_apply` (jit, two static sizes) evaluates only the ``2 S`` children: bound and estimate on
   1-D component arrays, with the tree's and the points' attributes gathered column by column
   (`TreeArrays.cols`, `Pool.point`) so that XLA:CPU vectorizes the fused arithmetic (diffuse
   points take a kernel without the glossy lobe). The same kernel builds the shadow rays of the
   new representatives (`_shadow_rays`), which go to Embree as **one batch** per pass
   (`jaxcuts._embree.Tracer.unoccluded`; a plain `visibility_fn` gets points and light indices
   instead).
3. `jaxcuts._frontier.apply_pass` (numba) zeroes the estimates of the invisible children, writes
   the children into the frontier arrays and updates the running totals.

Points whose frontier has converged (or reached `max_cut`) leave the pool and queued points take
their rows; points that would overflow the capacity move, with their frontier, to the pool of the
next capacity level (``C = 64, 256, ...`` up to `max_cut`); the last few points of a level continue
in a pool 16 times smaller. All shapes are static and bucketed (pool rows, capacity, pair counts,
node count in powers of two), so a second render compiles nothing, and the work follows the nodes
evaluated plus a selection that reads each filled slot a few times per pass.

*Where the state lives*: the frontiers are numpy arrays on the host (the JAX device here is the
same CPU); the device holds the tree (`TreeArrays`) and the pool's point attributes (`Pool`), the
kernels return the children's values and rays. The host side of a pass is two compiled loops
(`jaxcuts._frontier`): as numpy it took some twenty whole-array fancy-indexing operations per
pass and about half of a warm render.

*Memory*: a pool holds ``B * C = 2^20`` frontier slots (`POOL_SLOTS`), 21 bytes each (about 22 MB),
whatever the capacity (``B = 16384`` points at ``C = 64``, ``1024`` at ``C = 1024``); shading
points are processed in chunks of ``2^22 / k`` points (`k`: width of the initial frontier, padded
to a power of two) so that the initial frontiers stay under about 90 MB. Peak memory of a search
is therefore about 150 MB at any image size.

*Initial frontiers* (the roots, or `initial_frontier`) are evaluated as flat (point, node) pairs
of their filled slots only (`_evaluate_frontier`, the passes' column kernel, which also builds
their shadow rays): padding slots cost neither a ray nor a kernel lane. A search with a custom
`bound_fn` (the spatial method's corner bound) evaluates them with the pass kernel `_apply`
instead (`_custom_pairs`), so it compiles one kernel variant for its bound, not two. With
``return_cut=True`` the finished frontiers are kept as blocks (node ids and the visibility of
their representatives) and assembled into ``(n, max cut)`` arrays at the end (`CutResult.cut`,
`CutResult.cut_visible`); ``count_unsplit=True`` counts, per point, the splits of nodes still in
their initial-frontier slot (`CutResult.unsplit`).

**The reference** (`heap_cut`, in `jaxcuts._heap`) is Walter's sequential max-heap algorithm, one point at a time,
with the same bound and estimate functions (called on single nodes), for tests.

`render_lightcuts` is the method ``"lightcuts"`` of `jaxcuts.render`.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from typing import Callable, NamedTuple

import jax
import numpy as np

from ._frontier import apply_pass, initial_pairs, scatter_initial, select_pass
from ._heap import heap_cut  # noqa: F401  (re-exported: the reference lives beside the search)
from ._kernels import (  # noqa: F401  (TreeArrays, evaluate_nodes, ...: re-exported)
    Pool, TreeArrays, _admit, _apply, _bucket16, _empty_pool, _estimate_components,
    _evaluate_frontier, _pack_points, _pow2, _pow2_floor, evaluate_nodes, tree_arrays)
from ._lights import ORIENTED
from ._options import Options, check_bool, check_float

POOL_SLOTS = 1 << 20
CHUNK_SLOTS = 1 << 22
FIRST_CAPACITY = 64
CAPACITY_GROWTH = 4
SPLIT_FRACTION = 0.5
PAIR_CALL = 1 << 14


@dataclasses.dataclass(frozen=True)
class LightcutsOptions(Options):
    """`method="lightcuts"`: the common options and

    - `split_fraction`: a pass splits the nodes whose bound is at least this share of the point's
      largest bound above its threshold (`SPLIT_FRACTION`; 0: every node above it).
    - `keep_cuts`: return the final cuts (`RenderResult.cuts`), see `render_lightcuts`.
    """

    split_fraction: float = SPLIT_FRACTION
    keep_cuts: bool = False

    def __post_init__(self):
        super().__post_init__()
        check_float("split_fraction", self.split_fraction, 0.0, 1.0)
        check_bool("keep_cuts", self.keep_cuts)


# --------------------------------------------------------------------------------------------
# The host side of the search
# --------------------------------------------------------------------------------------------

@dataclasses.dataclass
class CutResult:
    """Per-point results of a cut search (numpy), and its statistics.

    - `radiance` (n, 3) float32: the cut's estimate (sum of its nodes' estimates).
    - `cut_size`, `search_steps` (node evaluations: the initial frontier's nodes plus two per
      split), `shadow_rays` (n,) int32.
    - `error_bound` (n,) float32: sum of the cut nodes' error bounds (luminance), a certified upper
      bound of ``|Y(radiance) - Y(exact)|`` when visibility was traced and `bound_fn` is the default.
    - `cut` (n, w) int32 node ids padded with -1 (`return_cut` True, ``"nodes"`` or
      ``"bounds"``), else None.
    - `cut_visible` (n, w) bool (``return_cut=True``): the visibility of each cut node's
      representative at the point, as the search traced it (True where `use_visibility` is False;
      False in the padding), else None.
    - `cut_bound` (n, w) float32 (``return_cut="bounds"``): each cut node's error bound at the
      point (luminance, the search's `bound_fn`; 0 in the padding), else None.
    - `unsplit` (n,) int32 (``count_unsplit=True``): how many nodes of the point's initial frontier
      are still in its final cut (never split; the roots when no frontier was given), else None.
    - `stats`: ``time_search_s`` (JAX kernels: selection, evaluation of bounds and estimates),
      ``time_visibility_s`` (`visibility_fn`, or Embree on the rays the kernels built),
      ``time_shading_s`` (summing the cut estimates into
      radiance: the estimates themselves are computed with the bounds, in the same kernels),
      ``time_overhead_s`` (host bookkeeping: compaction, mirrors, queues), ``compile_s`` (calls
      that compiled), ``passes``, ``shadow_rays``, ``points``, ``capacities``.
    """

    radiance: np.ndarray
    cut_size: np.ndarray
    search_steps: np.ndarray
    shadow_rays: np.ndarray
    error_bound: np.ndarray
    cut: np.ndarray | None
    stats: dict
    cut_visible: np.ndarray | None = None
    unsplit: np.ndarray | None = None
    cut_bound: np.ndarray | None = None


class _Clock:
    """Accumulates wall time per stage, attributing calls that compiled to ``compile_s``."""

    def __init__(self):
        self.t = dict(search=0.0, visibility=0.0, shading=0.0, compile=0.0)

    def jax(self, fn, *args, **kwargs):
        before = fn._cache_size()
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args, **kwargs))
        dt = time.perf_counter() - t0
        self.t["compile" if fn._cache_size() != before else "search"] += dt
        return out


def _capacities(k0: int, max_cut: int) -> list[int]:
    top = max(max_cut, k0)
    c = max(FIRST_CAPACITY, _pow2(2 * k0))
    caps = []
    while c < top:
        caps.append(c)
        c *= CAPACITY_GROWTH
    caps.append(top)
    return caps


def _pad_rows(a, size, value=0):
    a = np.asarray(a)
    if len(a) == size:
        return a
    out = np.full((size,) + a.shape[1:], value, a.dtype)
    out[:len(a)] = a
    return out


def _pad_cols(a, size, value=0):
    """`_pad_rows` along the last axis."""
    if a.shape[-1] == size:
        return a
    out = np.full(a.shape[:-1] + (size,), value, a.dtype)
    out[..., :a.shape[-1]] = a
    return out


@dataclasses.dataclass
class _Batch:
    """Points waiting for a pool: frontier rows of width `w` (node ids, bounds, estimates,
    visibilities) and counters (numpy)."""

    pid: np.ndarray  # (k,) point index
    node: np.ndarray  # (k, w) int32, -1 empty
    bound: np.ndarray  # (k, w) float32
    est: np.ndarray  # (3, k, w) float32: channels first (1-D fancy indexing per channel)
    vis: np.ndarray  # (k, w) bool
    count: np.ndarray  # (k,) int32
    steps: np.ndarray
    rays: np.ndarray


_SCRATCH = threading.local()


def _scratch(name: str, shape, dtype, fill=None) -> np.ndarray:
    """An array of `shape` (filled with `fill` unless None) in a buffer kept per thread under
    `name` and reused by later calls, grown when too small.

    The initial frontier of every chunk of points (`search_points`: its rows, bounds, estimates
    and visibility, up to ``CHUNK_SLOTS`` slots, 84 MB, and its pairs' kernel outputs and shadow
    rays, 132 MB more) lives only until the chunk's points are in the pools, so one buffer serves
    every chunk and every later `search`. Fresh arrays of that size cost a page fault per page
    on first touch, and on a fragmented machine a stall while the kernel compacts memory for the
    huge pages numpy asks for: freshly allocated, the initial
    frontiers took 9.4 % of a warm spatial render of the temple at 640x480 (many short `search`
    calls), the same writes into a warm buffer a fraction of that.
    """
    size = int(np.prod(shape))
    buf = getattr(_SCRATCH, name, None)
    if buf is None or buf.size < size or buf.dtype != dtype:
        buf = np.empty(max(size, 1), dtype)
        setattr(_SCRATCH, name, buf)
    out = buf[:size].reshape(shape)
    if fill is not None:
        out.fill(fill)
    return out


class _Search:
    """The state shared by the levels of one `search` call: inputs, device pool, outputs, clock."""

    def __init__(self, tree, tarr, materials, pts, extra, vis_fn, clock, error_ratio, max_cut,
                 split_fraction, bound_fn, use_visibility, return_cut, bar):
        self.tarr = tarr
        self.left = np.asarray(tree.left, np.int32)
        self.right = np.asarray(tree.right, np.int32)
        self.rep = np.asarray(tree.rep, np.int32)
        self.point = _pack_points(*pts)
        self.point_t = np.ascontiguousarray(self.point.T)  # (16, n): `_pair_columns` gathers from it
        self.pos, self.nrm = pts[0], pts[1]
        self.extra = extra
        self.vis_fn = vis_fn
        self.clock = clock
        self.error_ratio = np.float32(error_ratio)
        self.max_cut = int(max_cut)
        self.split_fraction = float(split_fraction)
        self.bound_fn = bound_fn
        # Static specialisations of the kernels (exact: the dropped terms are zero).
        self.point_glossy = np.any(pts[4] > 0, axis=1)
        if bound_fn is not None:
            # a custom bound (the spatial method's initial cuts, a few points) takes the glossy
            # kernel for every point, exact for diffuse ones too, and only the small pair calls
            # (`_pair_chunks`), its initial pairs included (`_custom_pairs`): one compilation
            # instead of eight
            self.point_glossy[:] = True
        self.oriented = bool(np.any(np.asarray(tree.kind) == ORIENTED))
        self.use_visibility = bool(use_visibility)
        if return_cut not in (False, True, "nodes", "bounds"):
            raise ValueError(f"return_cut: expected False, True, 'nodes' or 'bounds', got {return_cut!r}")
        self.return_cut = bool(return_cut)
        self.return_visible = return_cut is True
        self.return_bound = return_cut == "bounds"
        self.bar = bar
        self.pool: Pool | None = None
        n = len(self.pos)
        self.radiance = np.zeros((n, 3), np.float32)
        self.cut_size = np.zeros(n, np.int32)
        self.steps = np.zeros(n, np.int32)
        self.rays = np.zeros(n, np.int32)
        self.error_bound = np.zeros(n, np.float32)
        self.cut_parts: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]] = []
        self.unsplit: np.ndarray | None = None  # (n,) when counting (see `search`)
        self.initial: np.ndarray | None = None  # (chunk, kpad) initial frontiers, slot order
        self.chunk0 = 0  # first point of the chunk `initial` belongs to
        self.passes = 0
        # an Embree-backed visibility: the pass kernels build the shadow rays themselves
        self.tracer = getattr(vis_fn, "tracer", None) if use_visibility else None
        self.ray_eps = np.float32(getattr(vis_fn, "ray_epsilon", 0.0))

    def visible(self, pid, light):
        t0 = time.perf_counter()
        v = np.asarray(self.vis_fn(self.pos[pid], self.nrm[pid], light), bool)
        self.clock.t["visibility"] += time.perf_counter() - t0
        return v

    def unoccluded(self, origin, direction, tmax):
        """Visibility of the shadow rays the kernels built (`_apply` with a tracer)."""
        t0 = time.perf_counter()
        v = self.tracer.unoccluded(origin, direction, tmax)
        self.clock.t["visibility"] += time.perf_counter() - t0
        return v

    def ensure_pool(self, rows: int):
        if self.pool is None or self.pool.point.shape[1] < rows:
            self.pool = _empty_pool(rows, self.extra.shape[1:], self.extra.dtype)


class _Rows:
    """Host mirror of a pool of `rows` points with frontiers of capacity `cap`.

    Frontier arrays are ``(rows, cap)``; `jaxcuts._frontier.apply_pass` writes the children
    through their flat views.
    """

    def __init__(self, rows: int, cap: int):
        self.rows, self.cap = rows, cap
        self.pid = np.full(rows, -1, np.int64)
        self.node = np.full((rows, cap), -1, np.int32)
        self.bound = np.zeros((rows, cap), np.float32)
        self.est = np.zeros((3, rows, cap), np.float32)  # channels first
        self.vis = np.zeros((rows, cap), bool)
        self.node_f = self.node.reshape(-1)
        self.bound_f = self.bound.reshape(-1)
        self.est_f = self.est.reshape(3, -1)
        self.vis_f = self.vis.reshape(-1)
        self.total = np.zeros((3, rows), np.float64)
        self.count = np.zeros(rows, np.int32)
        self.steps = np.zeros(rows, np.int32)
        self.rays = np.zeros(rows, np.int32)

    def _valid(self, r, w):
        return np.arange(w)[None, :] < self.count[r][:, None]

    def take(self, r: np.ndarray) -> _Batch:
        """The frontiers of rows `r` as a `_Batch` (to move them to another pool)."""
        w = int(self.count[r].max())
        valid = self._valid(r, w)
        return _Batch(self.pid[r].copy(), np.where(valid, self.node[r, :w], -1),
                      np.where(valid, self.bound[r, :w], 0),
                      np.where(valid[None], self.est[:, r, :w], 0), self.vis[r, :w] & valid,
                      self.count[r].copy(), self.steps[r].copy(), self.rays[r].copy())

    def finish(self, s: _Search, r: np.ndarray):
        """Write the results of the converged rows `r` into the outputs."""
        t0 = time.perf_counter()
        w = int(self.count[r].max())
        valid = self._valid(r, w)
        p = self.pid[r]
        s.radiance[p] = self.total[:, r].T  # the running float64 sum of the cut's estimates
        s.error_bound[p] = np.where(valid, self.bound[r, :w], 0).sum(axis=1, dtype=np.float64)
        s.cut_size[p] = self.count[r]
        s.steps[p] = self.steps[r]
        s.rays[p] = self.rays[r]
        if s.return_cut:  # one block per call, assembled in `search` (no per-point loop)
            s.cut_parts.append((p, np.where(valid, self.node[r, :w], -1),
                                self.vis[r, :w] & valid if s.return_visible else None,
                                np.where(valid, self.bound[r, :w], 0) if s.return_bound else None))
        if s.bar is not None:
            s.bar.update(len(r))
        s.clock.t["shading"] += time.perf_counter() - t0

    def release(self, r: np.ndarray):
        self.pid[r] = -1
        self.count[r] = 0
        self.bound[r] = 0.0  # free slots hold bound 0


def _pair_chunks(m: int, big: int = PAIR_CALL, small_only: bool = False):
    """Split `m` pairs into kernel calls of two static sizes: `big` pairs, and up to 8 calls of
    ``big / 16`` for the remainder (two compiled variants per kernel, about 1 s of compilation
    each; at most ``big / 16`` padded pairs per call group, or ``big / 2`` where one big call
    replaces more than 8 small ones; `small_only`: the small calls alone, one variant). Yields
    ``(start, stop, size)``."""
    small = big // 16
    a = 0
    while m - a > 8 * small and not small_only:
        yield a, min(m, a + big), big
        a += big
    while a < m:
        yield a, min(m, a + small), small
        a += small


def _level(s: _Search, q: list[_Batch], cap: int, last: bool) -> list[_Batch]:
    """Run the pools of capacity `cap` over the queued points `q` (batches, admitted in order; a
    smaller pool takes over the last few points). **Returns:** the batches of points that outgrew
    `cap` (kept as they were taken: the next level admits from them in turn, no copy)."""
    overflow: list[_Batch] = []
    rows = min(_pow2_floor(max(16, POOL_SLOTS // cap)), _pow2(sum(len(b.pid) for b in q), 16))
    s.ensure_pool(POOL_SLOTS // FIRST_CAPACITY)
    while q:
        q = _run_pool(s, q, _Rows(rows, cap), overflow, last)
        rows = max(16, rows // 16)
    return [b for b in overflow if len(b.pid)]


def _admit_rows(h: _Rows, q: _Batch, head: int, free: np.ndarray) -> int:
    """Move queued points ``q[head:head+k]`` into the free rows ``free[:k]`` of the host frontier
    (the device pool rows follow in `_admit_points`); returns `k`."""
    k = min(len(free), len(q.pid) - head)
    r = free[:k]
    sl = slice(head, head + k)
    w = q.node.shape[1]
    h.node[r] = -1
    h.node[r, :w] = q.node[sl]
    h.bound[r, :w] = q.bound[sl]
    h.est[:, r, :w] = q.est[:, sl]
    h.vis[r, :w] = q.vis[sl]
    h.total[:, r] = q.est[:, sl].sum(axis=2, dtype=np.float64)
    h.count[r], h.steps[r], h.rays[r] = q.count[sl], q.steps[sl], q.rays[sl]
    h.pid[r] = q.pid[sl]
    return k


def _admit_points(s: _Search, h: _Rows, r: np.ndarray):
    """Write the point attributes of the newly admitted rows `r` into the device pool (one call)."""
    ids = h.pid[r]
    oob = s.pool.point.shape[1]
    kr = _bucket16(len(r), 64, oob)
    s.pool = s.clock.jax(_admit, s.pool, _pad_rows(r.astype(np.int32), kr, oob),
                         _pad_rows(s.point[ids], kr), _pad_rows(s.extra[ids], kr))


def _run_pool(s: _Search, q: list[_Batch], h: _Rows, overflow: list, last: bool) -> list[_Batch]:
    """Passes of one pool until its queue `q` is empty and few points are left.

    **Returns:** those few points (to continue in a smaller pool), or ``[]`` when all are done.
    """
    clock, cap, rows = s.clock, h.cap, h.rows
    qi, head = 0, 0  # next queued point: q[qi].pid[head]
    while True:
        free0 = free = np.nonzero(h.pid < 0)[0]
        while qi < len(q) and len(free):
            k = _admit_rows(h, q[qi], head, free)
            free, head = free[k:], head + k
            if head >= len(q[qi].pid):
                qi, head = qi + 1, 0
        if len(free) < len(free0):
            _admit_points(s, h, free0[:len(free0) - len(free)])
        active = h.pid >= 0
        n_active = int(active.sum())
        if n_active == 0:
            return []
        if qi >= len(q) and rows >= 256 and n_active <= rows // 16:
            return [h.take(np.nonzero(active)[0])]  # few points left: a smaller pool is cheaper
        # ---- select and compact (numba) -----------------------------------------------------
        t_sel = time.perf_counter()
        src, dst, pb, children, parent, vis_keep, n_diffuse, nrow, any_cand, over = select_pass(
            h.bound, h.count, h.total, h.pid, s.point_glossy, h.node_f, h.vis_f, s.left,
            s.right, s.rep, np.float32(s.error_ratio), np.float32(s.split_fraction), s.max_cut)
        clock.t["search"] += time.perf_counter() - t_sel
        s.passes += 1
        done = active & ~over & (~any_cand | (h.count >= s.max_cut))
        m = len(pb)
        if m:
            if s.unsplit is not None:  # splits of a node still in its initial-frontier slot
                pid = h.pid[pb]
                slot = src - pb * cap
                k_init = s.initial.shape[1]
                orig = slot < k_init
                orig[orig] = s.initial[pid[orig] - s.chunk0, slot[orig]] == parent[orig]
                np.subtract.at(s.unsplit, pid[orig], 1)
            # ---- evaluation (JAX) and shadow rays (Embree) --------------------------------
            # the kernels evaluate the children as visible and `apply_pass` zeroes the blocked
            # estimates (exactly what the kernel gives for V = 0: its estimate is linear in V)
            est = np.empty((2, 3, m), np.float32)  # (child, channel, pair)
            bnd = np.empty((2, m), np.float32)
            rays = s.tracer is not None
            if rays:  # the kernels build the new representatives' shadow rays
                r_org = np.empty((m, 3), np.float32)
                r_dir = np.empty((m, 3), np.float32)
                r_len = np.empty(m, np.float32)
            # diffuse rows' pairs come first: the kernel without the glossy lobe (several times
            # cheaper) takes them, the glossy one the rest, each on contiguous runs
            for flag, lo, hi in ((False, 0, n_diffuse), (True, n_diffuse, m)):
                for a, e, size in _pair_chunks(hi - lo, small_only=s.bound_fn is not None):
                    a, e, k = a + lo, e + lo, e - a
                    bb, ee, ray = clock.jax(
                        _apply, s.pool, s.tarr, _pad_rows(pb[a:e].astype(np.int32), size),
                        _pad_cols(children[:, a:e], size), s.ray_eps,
                        bound_fn=s.bound_fn, glossy=flag, oriented=s.oriented, rays=rays)
                    for c in range(3):
                        est[:, c, a:e] = np.asarray(ee[c])[:, :k]
                    bnd[:, a:e] = np.asarray(bb)[:, :k]
                    if rays:
                        r_org[a:e] = np.asarray(ray[0])[:k]
                        r_dir[a:e] = np.asarray(ray[1])[:k]
                        r_len[a:e] = np.asarray(ray[2])[:k]
            if rays:
                vis_new = s.unoccluded(r_org, r_dir, r_len)
            elif s.use_visibility:
                vis_new = s.visible(h.pid[pb], s.rep[children[1]])
            else:
                vis_new = np.ones(m, bool)
            t_app = time.perf_counter()
            apply_pass(h.node_f, h.bound_f, h.est_f, h.vis_f, h.total, h.count, h.steps, h.rays,
                       src, dst, pb, children, est, bnd, vis_keep, np.asarray(vis_new, bool),
                       nrow, s.use_visibility)
            clock.t["search"] += time.perf_counter() - t_app
        # ---- release converged and overflowing points ------------------------------------
        done_rows = np.nonzero(done)[0]
        if len(done_rows):
            h.finish(s, done_rows)
        over_rows = np.nonzero(over)[0]
        if len(over_rows):
            if last:  # pragma: no cover - the last capacity is max(max_cut, k0)
                raise AssertionError("overflow at the last capacity level")
            overflow.append(h.take(over_rows))
        h.release(done_rows)
        h.release(over_rows)


# Below this many points a search runs on one thread (the split would not pay for itself).
PARALLEL_MIN_POINTS = 4096


def search(tree, lights, points, materials, visibility_fn: Callable, *, error_ratio: float = 0.02,
           max_cut: int = 1000, initial_frontier=None, bound_fn=None, use_visibility: bool = True,
           point_extra=None, return_cut: bool | str = False, split_fraction: float = SPLIT_FRACTION,
           progress: bool = False, count_unsplit: bool = False, threads: int | None = None) -> CutResult:
    """Find the lightcut of every shading point (the vectorized search of the module docstring).

    The points are split into `threads` contiguous parts (default: one per core, see
    `jaxcuts._embree.num_threads`; one part below `PARALLEL_MIN_POINTS` points) searched on
    concurrent threads. XLA:CPU runs each small pass kernel on one core and JAX and Embree release
    the GIL, so two searches keep both cores busy where one leaves a core idle. A point's cut does
    not depend on the other points of its part, so the result is the same for any `threads`; the
    stage times are then shares of the wall time, in proportion to the threads' CPU seconds.
    All other arguments are those of `search_points`.
    """
    kwargs = dict(error_ratio=error_ratio, max_cut=max_cut, bound_fn=bound_fn,
                  use_visibility=use_visibility, return_cut=return_cut,
                  split_fraction=split_fraction, count_unsplit=count_unsplit)
    npts = len(np.asarray(points.position))
    if threads is None:
        from ._embree import num_threads
        threads = num_threads()
    parts = max(1, min(int(threads), npts // PARALLEL_MIN_POINTS))
    if parts == 1:
        return search_points(tree, lights, points, materials, visibility_fn, initial_frontier=initial_frontier,
                             point_extra=point_extra, progress=progress, **kwargs)
    from concurrent.futures import ThreadPoolExecutor

    bounds = np.linspace(0, npts, parts + 1).astype(int)
    tree_arrays(tree, lights)  # build the cached device arrays once, before the threads race for them

    def run(i):
        sl = slice(bounds[i], bounds[i + 1])
        sub = _PointRows(*(np.asarray(getattr(points, f))[sl] for f in ("position", "normal", "wo", "material")))
        return search_points(tree, lights, sub, materials, visibility_fn,
                             initial_frontier=_frontier_rows(initial_frontier, sl),
                             point_extra=None if point_extra is None else np.asarray(point_extra)[sl],
                             progress=progress and i == 0, **kwargs)

    t0 = time.perf_counter()
    with ThreadPoolExecutor(parts) as pool:
        results = list(pool.map(run, range(parts)))
    wall = time.perf_counter() - t0
    return _merge_results(results, wall)


def _frontier_rows(initial_frontier, sl: slice):
    """The rows `sl` of an `initial_frontier` (None, an array, or a list of arrays in point order)."""
    if initial_frontier is None:
        return None
    if not isinstance(initial_frontier, (list, tuple)):
        return np.asarray(initial_frontier)[sl]
    out, c0 = [], 0
    for f in initial_frontier:
        a, b = max(sl.start - c0, 0), min(sl.stop - c0, len(f))
        if a < b:
            out.append(np.asarray(f)[a:b])
        c0 += len(f)
    return out


class _PointRows(NamedTuple):
    position: np.ndarray
    normal: np.ndarray
    wo: np.ndarray
    material: np.ndarray


def _merge_results(results: list[CutResult], wall: float) -> CutResult:
    """Concatenate the parts of a threaded search (in point order)."""
    cat = lambda name: np.concatenate([getattr(r, name) for r in results])  # noqa: E731
    cut = cut_visible = cut_bound = None
    if results[0].cut is not None:
        width = max(r.cut.shape[1] for r in results)
        widen = lambda a, v=0: np.pad(a, ((0, 0), (0, width - a.shape[1])), constant_values=v)  # noqa: E731
        cut = np.concatenate([widen(r.cut, -1) for r in results])
        if results[0].cut_visible is not None:
            cut_visible = np.concatenate([widen(r.cut_visible) for r in results])
        if results[0].cut_bound is not None:
            cut_bound = np.concatenate([widen(r.cut_bound) for r in results])
    unsplit = cat("unsplit") if results[0].unsplit is not None else None
    busy = sum(r.stats["time_cuts_total_s"] for r in results)
    share = wall / busy if busy > 0 else 0.0
    stats = {k: sum(r.stats[k] for r in results) * share
             for k in ("time_search_s", "time_visibility_s", "time_shading_s", "compile_s", "time_overhead_s")}
    stats.update(time_cuts_total_s=wall, passes=int(sum(r.stats["passes"] for r in results)),
                 shadow_rays=int(sum(r.stats["shadow_rays"] for r in results)),
                 points=int(sum(r.stats["points"] for r in results)),
                 capacities=results[0].stats["capacities"], threads=len(results))
    return CutResult(cat("radiance"), cat("cut_size"), cat("search_steps"), cat("shadow_rays"),
                     cat("error_bound"), cut, stats, cut_visible=cut_visible, unsplit=unsplit,
                     cut_bound=cut_bound)


def search_points(tree, lights, points, materials, visibility_fn: Callable, *, error_ratio: float = 0.02,
                  max_cut: int = 1000, initial_frontier=None, bound_fn=None, use_visibility: bool = True,
                  point_extra=None, return_cut: bool | str = False, split_fraction: float = SPLIT_FRACTION,
                  progress: bool = False, count_unsplit: bool = False) -> CutResult:
    """Find the lightcut of every shading point on the calling thread (see `search`).

    **Arguments:**

    - `tree`: a `jaxcuts._tree.LightTree`; `lights`: the `Lights` it was built over.
    - `points`: shading points with `position`, `normal` (facing the camera), `wo`, `material`
      (e.g. `jaxcuts.ShadingPoints`); `materials`: the scene's `MaterialTable`.
    - `visibility_fn(x, n, light_index) -> bool (k,)`: one batch of shadow rays (numpy), e.g.
      ``lambda x, n, li: tracer.visible(x, n, lights, li)``; a `jaxcuts._embree.LightVisibility`
      (what the render methods pass) also lets the pass kernels build the rays themselves.
    - `error_ratio`, `max_cut`: the criterion ``E_C <= error_ratio * Y(estimate)`` for every cut node,
      or ``max_cut`` nodes.
    - `initial_frontier`: int array ``(n, k)`` of node ids, padded with -1, forming a valid cut per
      point (default: the roots). Its nodes are evaluated at each point (they count as search steps,
      their representatives as shadow rays) and refined from there (docs/design.md §4). A list of
      such arrays, whose rows in turn are the points', gives each group its own width: one call
      whose narrow groups' points start in small pools, the wider groups joining them at their
      own capacity (`_rounds`), instead of one call per width.
    - `bound_fn(pt: PointData, nd: NodeData) -> bound`: replaces the per-(point, node) bound
      (JAX, broadcasting, luminance; pass a module-level function so that it is not recompiled);
      `pt.extra` holds the rows of `point_extra` (an array ``(n, ...)``).
    - `use_visibility`: False counts every node as visible and traces no ray.
    - `return_cut`: True: also return the final cuts (`CutResult.cut`) and the visibility of each
      cut node's representative (`CutResult.cut_visible`); ``"nodes"``: the cuts only;
      ``"bounds"``: the cuts and each cut node's bound (`CutResult.cut_bound`), no visibility
      (every (points, cut) array returned is a large fresh allocation: ask only for what is used).
    - `count_unsplit`: also return, per point, the number of initial-frontier nodes that were
      never split (`CutResult.unsplit`; over-split accounting of restricted searches).
    - `split_fraction`: a pass splits the slots whose bound exceeds the threshold and
      ``split_fraction`` times the point's largest bound (1: the heap's order, one node per pass in
      general; 0: every slot over the threshold).
    - `progress`: a tqdm bar over the points.

    **Returns:** a `CutResult`.
    """
    t_start = time.perf_counter()
    clock = _Clock()
    tarr = tree_arrays(tree, lights)
    pts = _point_attributes(points, materials)
    npts = len(pts[0])
    extra = _point_extra(point_extra, npts)
    groups = _frontier_groups(tree, initial_frontier, npts)
    if count_unsplit and len(groups) > 1:
        raise ValueError("count_unsplit: needs one initial frontier, not a list")
    caps = sorted(set().union(*(_capacities(_pow2(g.shape[1]), int(max_cut)) for _, g in groups)))
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=npts, desc="lightcuts", unit="pt", leave=False)
    s = _Search(tree, tarr, materials, pts, extra, visibility_fn, clock, error_ratio, max_cut,
                split_fraction, bound_fn, use_visibility, return_cut, bar)
    if count_unsplit:
        s.unsplit = np.zeros(npts, np.int32)
    for rnd in _rounds(groups, int(max_cut)):
        q: list[_Batch] = []
        for li, cap in enumerate(caps):  # the capacity levels
            if cap in rnd:  # a group's chunk starts here, after the narrower ones' overflow
                c0, raw = rnd.pop(cap)
                q.append(_initial_batch(s, raw, c0, _pow2(raw.shape[1])))
            if q:
                q = _level(s, q, cap, li == len(caps) - 1)
        assert not q and not rnd, "points left over after the last capacity level"
    if bar is not None:
        bar.close()
    t0 = time.perf_counter()
    cut, cut_visible, cut_bound = _assemble_cuts(s, npts) if return_cut else (None, None, None)
    clock.t["shading"] += time.perf_counter() - t0
    total = time.perf_counter() - t_start
    t = clock.t
    stats = dict(time_search_s=t["search"], time_visibility_s=t["visibility"],
                 time_shading_s=t["shading"], compile_s=t["compile"],
                 time_overhead_s=max(0.0, total - sum(t.values())), time_cuts_total_s=total,
                 passes=int(s.passes), shadow_rays=int(s.rays.sum()), points=int(npts),
                 capacities=",".join(map(str, caps)))
    return CutResult(s.radiance, s.cut_size, s.steps, s.rays, s.error_bound, cut, stats,
                     cut_visible=cut_visible, unsplit=s.unsplit, cut_bound=cut_bound)


def _frontier_groups(tree, initial_frontier, npts: int) -> list[tuple[int, np.ndarray]]:
    """`search_points`' `initial_frontier` as ``(first point, rows (n, k))`` groups in point order:
    the roots, one array, or a list of arrays (each its own width)."""
    if initial_frontier is None:
        roots = np.asarray(tree.roots, np.int32)
        return [(0, np.broadcast_to(roots[None, :], (npts, len(roots))))] if npts else []
    parts = initial_frontier if isinstance(initial_frontier, (list, tuple)) else [initial_frontier]
    groups, c0 = [], 0
    for f in parts:
        f = np.asarray(f, np.int32)
        if f.ndim != 2:
            raise ValueError(f"initial_frontier: expected (n, k) arrays, got shape {f.shape}")
        groups.append((c0, f))
        c0 += len(f)
    if c0 != npts:
        raise ValueError(f"initial_frontier: expected {npts} rows in all, got {c0}")
    return [g for g in groups if len(g[1])]


def _rounds(groups, max_cut: int):
    """The chunks of points that share one series of capacity levels: per round at most one
    chunk (``CHUNK_SLOTS`` frontier slots, at least 1,024 points) of each starting capacity, as
    ``{first capacity: (first point, rows)}``. A narrow group's points start at a small capacity
    and a wide group's join them at its own, so that the passes from there on are shared:
    separate calls would each pay every pass's fixed cost."""
    pending: dict[int, list] = {}
    for g0, rows in groups:
        kpad = _pow2(max(rows.shape[1], 1))
        chunk = max(1024, CHUNK_SLOTS // kpad)
        first = _capacities(kpad, max_cut)[0]
        pending.setdefault(first, []).extend(
            (g0 + a, rows[a:a + chunk]) for a in range(0, len(rows), chunk))
    while pending:
        yield {cap: todo.pop(0) for cap, todo in pending.items()}
        pending = {cap: todo for cap, todo in pending.items() if todo}


def _point_attributes(points, materials) -> tuple:
    """Position, normal, wo and the material's albedo, specular, exponent per point (float32)."""
    mat = np.maximum(np.asarray(points.material), 0)
    return (np.asarray(points.position, np.float32), np.asarray(points.normal, np.float32),
            np.asarray(points.wo, np.float32), np.asarray(materials.albedo, np.float32)[mat],
            np.asarray(materials.specular, np.float32)[mat],
            np.asarray(materials.exponent, np.float32)[mat])


def _point_extra(point_extra, npts: int) -> np.ndarray:
    if point_extra is None:
        return np.zeros((npts, 1), np.float32)
    extra = np.asarray(point_extra)
    if extra.shape[0] != npts:
        raise ValueError(f"point_extra: expected {npts} rows, got {extra.shape[0]}")
    return extra


def _initial_batch(s: "_Search", raw: np.ndarray, c0: int, kpad: int) -> "_Batch":
    """The initial frontiers `raw` of the points ``c0, c0 + 1, ...`` evaluated at their points:
    the queued batch the first capacity level admits from.

    Filled slots first (the search keeps frontiers dense), and the flat pairs of filled slots,
    diffuse points' first: contiguous runs for the two kernels. Only the slots holding a node are
    evaluated (as visible); the kernels also build the shadow rays, and blocked estimates are
    zeroed afterwards (`scatter_initial`).
    """
    clock, use_visibility = s.clock, s.use_visibility
    nc = len(raw)
    pid = np.arange(c0, c0 + nc)
    fr, cnt0, pi, flat, node0, n_diffuse = initial_pairs(
        np.ascontiguousarray(raw, np.int32), _scratch("fr", (nc, kpad), np.int32),
        s.point_glossy[c0:c0 + nc])
    if np.any(cnt0 == 0):
        raise ValueError("initial_frontier: a point has an empty frontier")
    rays0 = cnt0.copy() if use_visibility else np.zeros(nc, np.int32)
    if s.unsplit is not None:
        s.unsplit[c0:c0 + nc] = cnt0
        s.initial, s.chunk0 = fr, c0
    b0 = _scratch("bound", (nc, kpad), np.float32, 0)
    e0 = _scratch("est", (3, nc, kpad), np.float32, 0)
    npair = len(flat)
    bp = _scratch("pair_bound", npair, np.float32)  # per pair, in the kernels' order
    ep = _scratch("pair_est", (3, npair), np.float32)
    rays = s.tracer is not None
    if rays:
        r_org = _scratch("ray_org", (npair, 3), np.float32)
        r_dir = _scratch("ray_dir", (npair, 3), np.float32)
        r_len = _scratch("ray_len", npair, np.float32)
    runs = ((False, 0, n_diffuse), (True, n_diffuse, npair))  # (glossy, first pair, end)
    if s.bound_fn is not None:  # every point glossy (`_Search`): the passes' kernel
        _custom_pairs(s, pi + c0, node0, bp, ep, (r_org, r_dir, r_len) if rays else None)
        runs = ()
    for flag, lo, hi in runs:
        for a, e, size in _pair_chunks(hi - lo, 2 * PAIR_CALL):
            a, e, k = a + lo, e + lo, e - a
            # the pairs' own point columns (gathered here): the kernel's shapes are the pair
            # chunk's alone, not the chunk of points' (one compilation per point count was
            # most of a cold spatial render's compile time)
            bb, ee, ray = clock.jax(
                _evaluate_frontier, s.tarr, _pad_rows(node0[a:e], size, -1),
                _pair_columns(s.point_t, pi[a:e] + c0, size), None, s.ray_eps,
                bound_fn=None, glossy=flag, oriented=s.oriented, rays=rays)
            bp[a:e] = np.asarray(bb)[:k]
            for c in range(3):
                ep[c, a:e] = np.asarray(ee[c])[:k]
            if rays:
                r_org[a:e] = np.asarray(ray[0])[:k]
                r_dir[a:e] = np.asarray(ray[1])[:k]
                r_len[a:e] = np.asarray(ray[2])[:k]
    v0 = _scratch("vis", fr.shape, np.bool_, False)
    if not use_visibility:
        vis = np.ones(npair, bool)
    elif rays:
        vis = s.unoccluded(r_org, r_dir, r_len)
    else:
        vis = np.asarray(s.visible(pid[pi], s.rep[node0]), bool)
    scatter_initial(b0.reshape(-1), e0.reshape(3, -1), v0.reshape(-1), flat, bp, ep, vis)
    return _Batch(pid, fr, b0, e0, v0, cnt0, cnt0.copy(), rays0)


def _pair_columns(point_t: np.ndarray, rows: np.ndarray, size: int) -> np.ndarray:
    """The point columns of a chunk of pairs, ``(16, size)`` C-contiguous as the kernel takes
    them (zero past the pairs): gathered row by row of `point_t` ``(16, n)``. A start cut has
    about 170 pairs a point; gathering rows of 16 floats (``point[rows]``) and handing the kernel
    their transpose made the kernel call copy them again (docs/design.md §3)."""
    cols = np.empty((point_t.shape[0], size), np.float32)
    np.take(point_t, rows, axis=1, out=cols[:, :len(rows)], mode="clip")
    cols[:, len(rows):] = 0
    return cols


def _custom_pairs(s: "_Search", point, node, bp, ep, rays):
    """The flat (point, node) pairs of a search with a custom bound (`point`, `node`: one entry
    per pair), evaluated by the passes' kernel `_apply` rather than `_evaluate_frontier`: its
    variant for the bound is compiled anyway, so the search compiles one variant for the bound
    instead of two (the spatial method's corner bound: about 2 s of a cold render).

    A temporary pool of the search's pool shape holds one row per pair (up to its rows at a time);
    each call evaluates ``PAIR_CALL / 16`` pairs as the second children of their rows (the first
    children are empty), so the kernel's shadow rays are the pairs' own. Writes the bounds into
    `bp`, the estimates (as visible) into `ep` and, given `rays` ``(origin, direction, length)``,
    the shadow rays into those."""
    s.ensure_pool(POOL_SLOTS // FIRST_CAPACITY)  # as `_level` does: the pool the passes use
    rows_all = s.pool.point.shape[1]
    size = PAIR_CALL // 16  # the small pair call of the passes (`_pair_chunks`, `small_only`)
    pts = np.zeros((rows_all, s.point.shape[1]), np.float32)
    extra = np.zeros((rows_all,) + s.extra.shape[1:], s.extra.dtype)
    for g0 in range(0, len(point), rows_all):
        g1 = min(len(point), g0 + rows_all)
        pts[:g1 - g0] = s.point[point[g0:g1]]
        extra[:g1 - g0] = s.extra[point[g0:g1]]
        pool = Pool(point=jax.device_put(pts.T), extra=jax.device_put(extra))
        for a in range(g0, g1, size):
            e = min(g1, a + size)
            k = e - a
            children = np.full((2, size), -1, np.int32)
            children[1, :k] = node[a:e]
            bb, ee, ray = s.clock.jax(
                _apply, pool, s.tarr, np.arange(a - g0, a - g0 + size, dtype=np.int32),
                children, s.ray_eps, bound_fn=s.bound_fn, glossy=True, oriented=s.oriented,
                rays=rays is not None)
            bp[a:e] = np.asarray(bb)[1, :k]
            for c in range(3):
                ep[c, a:e] = np.asarray(ee[c])[1, :k]
            if rays is not None:
                for out, r in zip(rays, ray):
                    out[a:e] = np.asarray(r)[:k]


def _assemble_cuts(s: "_Search", npts: int):
    """The finished frontiers kept as blocks, as ``(npts, widest cut)`` arrays: node ids (-1
    padded), and where asked the visibility and the bound of each cut node (else None)."""
    width = int(s.cut_size.max()) if npts else 0
    cut = np.full((npts, max(width, 1)), -1, np.int32)
    cut_visible = np.zeros((npts, max(width, 1)), bool) if s.return_visible else None
    cut_bound = np.zeros((npts, max(width, 1)), np.float32) if s.return_bound else None
    for p, nodes, vis, bnd in s.cut_parts:
        cut[p, :nodes.shape[1]] = nodes
        if vis is not None:
            cut_visible[p, :vis.shape[1]] = vis
        if bnd is not None:
            cut_bound[p, :bnd.shape[1]] = bnd
    s.cut_parts.clear()
    return cut, cut_visible, cut_bound


# --------------------------------------------------------------------------------------------
# The render method
# --------------------------------------------------------------------------------------------

def tree_and_visibility(ctx):
    """What every cut-based method needs from a `RenderContext`: the scene's cached light tree for
    the render's seed, the seconds it took to get it, and the Embree visibility function of
    `search` (``visibility(x, n, light_index) -> bool``)."""
    from ._tree import tree_for

    t0 = time.perf_counter()
    tree = tree_for(ctx.scene, ctx.options.seed)
    t_tree = time.perf_counter() - t0
    from ._embree import LightVisibility

    return tree, t_tree, LightVisibility(ctx.tracer, ctx.scene.lights)


def render_lightcuts(ctx):
    """`method="lightcuts"`: a full cut search per shading point (docs/design.md §3).

    Uses the scene's cached light tree (``tree_for(scene, seed)``), the vectorized `search` with
    Embree visibility, and returns the radiance, the per-point `cut_size`, `search_steps`,
    `shadow_rays`, `error_bound` (luminance) and the stage times.

    Option ``keep_cuts`` (default False; ``render(..., keep_cuts=True)``): also return the final
    cuts as a `jaxcuts._render.CutSet` (node ids and the visibility the search traced, ``(n, K)``
    with ``K`` the largest cut: about ``5 n K`` bytes, 1.5 GB for 640x480 with cuts of up to 1000
    nodes), so that `jaxcuts.shading_function` needs no second search. Without it,
    `shading_function` repeats the (deterministic) search to recover them.
    """
    from ._render import CutSet, MethodOutput

    scene = ctx.scene
    opts = ctx.options
    tree, t_tree, visibility = tree_and_visibility(ctx)
    lights = scene.lights
    keep = bool(opts.keep_cuts)

    res = search(tree, lights, ctx.points, scene.material_table, visibility,
                 error_ratio=float(opts.error_ratio), max_cut=int(opts.max_cut),
                 split_fraction=float(opts.split_fraction),
                 progress=ctx.progress, return_cut=keep)
    stats = dict(res.stats)
    stats["time_tree_s"] = t_tree
    stats["tree_nodes"] = int(tree.num_nodes)
    per_point = dict(cut_size=res.cut_size, search_steps=res.search_steps,
                     shadow_rays=res.shadow_rays, error_bound=res.error_bound)
    cuts = None
    if keep:
        cuts = CutSet(points=ctx.points, nodes=res.cut, visible=res.cut_visible, tree=tree)
    return MethodOutput(radiance=res.radiance, per_point=per_point, stats=stats, cuts=cuts)
