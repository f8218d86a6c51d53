"""The host side of a Lightcuts pass, compiled with numba: selection and compaction of the slots to
split, and the scatter of the children into the frontiers.

The frontiers of a pool (`jaxcuts._cuts._Rows`) are ``(rows, cap)`` arrays; one pass of the
vectorized search (`jaxcuts._cuts._run_pool`) is

1. `select_pass`: per row, the threshold ``error_ratio * Y(total)`` and the slots to split
   (bound above the threshold and at least ``split_fraction`` times the row's largest bound; the
   fraction is raised 0.75, 0.9, 0.97, 1 where that would pass `max_cut`, and the first slots in
   slot order are kept up to `max_cut`), the children of each split (the child holding the parent's
   representative keeps its visibility), and where each child goes;
2. the JAX kernel (`_cuts._apply`) and Embree, on the pairs it returned;
3. `apply_pass`: the children's bounds, estimates (zeroed where blocked) and node ids written into
   the frontiers, and the running totals updated.

These were numpy before: some twenty whole-array fancy-indexing operations per pass, plus three
scans of all ``rows * cap`` slots for the selection. As loops they read each filled slot a few
times and write each split once: a warm temple render (320x240, one core) went from 14.5-15.4 s
to 7.6-8.0 s, the time outside the kernels, Embree and the selection from 6.5 s to 0.9 s. The
arithmetic is that of the numpy code it replaces, in the same order (float32 thresholds, float64
sums per row in pair order), so the images are the same bit for bit.

The loops are compiled on first use and cached on disk (`jaxcuts._config.njit`); they release
the GIL, so the search's threads run them in parallel. They allocate nothing: the public functions
here allocate with numpy and hand the arrays to the loops, since numba compiles its own
``np.zeros`` / ``np.empty`` for every dtype and rank a loop allocates (on the study at 160x120,
7.4 s of numba compilation in a first Lightcuts render with them, 3.4 s without).
"""

from __future__ import annotations

import numpy as np

from ._config import njit
from ._radiometry import LUMA

_LADDER = (0.75, 0.9, 0.97, 1.0)


def select_pass(bound, count, total, pid, point_glossy, node_f, vis_f, left, right, rep,
                error_ratio, split_fraction, max_cut):
    """Selection and compaction of one pass (see the module docstring).

    **Arguments:** `bound` ``(rows, cap)`` float32 (free slots: 0); `count` ``(rows,)`` int32 (0:
    free row); `total` ``(3, rows)`` float64; `pid` ``(rows,)`` the rows' points and
    `point_glossy` ``(n,)`` per point (diffuse rows' pairs come first); `node_f`, `vis_f` the flat
    frontier node ids and visibilities; `left`, `right`, `rep` the tree; `error_ratio`,
    `split_fraction` float32; `max_cut` int.

    **Returns:** ``(src, dst, pb, children, parent, vis_keep, n_diffuse, nrow, any_cand, over)``:
    per pair the flat slot split and the flat slot of its second child, its row, the children
    ``(2, m)`` int32 (the one keeping the parent's representative first), the parent and the
    visibility of the kept child; the number of pairs of diffuse rows (they come first); per row
    the number of splits, whether a node is over the threshold, and whether the splits would
    overflow the capacity (those rows split nothing).

    Two loops, `_select_rows` then `_compact`, fill the arrays allocated here (module docstring).
    """
    rows = bound.shape[0]
    thr = np.zeros(rows, np.float32)
    lo = np.zeros(rows, np.float32)
    nrow = np.zeros(rows, np.int32)
    any_cand = np.zeros(rows, np.bool_)
    over = np.zeros(rows, np.bool_)
    m, m_diffuse = _select_rows(bound, count, total, pid, point_glossy, error_ratio,
                                split_fraction, max_cut, thr, lo, nrow, any_cand, over)
    src, dst, pb = np.empty(m, np.int64), np.empty(m, np.int64), np.empty(m, np.int64)
    children = np.empty((2, m), np.int32)
    parent = np.empty(m, np.int32)
    vis_keep = np.empty(m, np.bool_)
    _compact(bound, count, pid, point_glossy, node_f, vis_f, left, right, rep, thr, lo, nrow,
             m_diffuse, src, dst, pb, children, parent, vis_keep)
    return src, dst, pb, children, parent, vis_keep, m_diffuse, nrow, any_cand, over


@njit
def _select_rows(bound, count, total, pid, point_glossy, error_ratio, split_fraction, max_cut,
                 thr, lo, nrow, any_cand, over):
    """The per-row part of `select_pass`: fills `thr`, `lo`, `nrow`, `any_cand`, `over` (zeroed
    by the caller). **Returns:** ``(m, m_diffuse)``, the pairs in all and of diffuse rows."""
    rows, cap = bound.shape
    f32 = np.float32
    l0, l1, l2 = f32(LUMA[0]), f32(LUMA[1]), f32(LUMA[2])
    m = 0
    m_diffuse = 0
    for r in range(rows):
        c = count[r]
        if c <= 0:
            continue
        y = f32(total[0, r]) * l0 + f32(total[1, r]) * l1 + f32(total[2, r]) * l2
        t = error_ratio * y
        lo_r, nsel = _row_selection(bound[r], c, t, split_fraction, max_cut)
        if nsel < 0:  # nothing over the threshold
            continue
        any_cand[r] = True
        take = min(nsel, max(max_cut - c, 0))
        if c + take > cap:
            over[r] = True
            take = 0
        thr[r], lo[r], nrow[r] = t, lo_r, take
        m += take
        if not point_glossy[pid[r]]:
            m_diffuse += take
    return m, m_diffuse


@njit
def _row_selection(bound_r, c, t, split_fraction, max_cut):
    """One row's split rule: ``(lo, nsel)``, the bound a slot needs (beside exceeding `t`) and
    how many slots qualify; ``nsel = -1`` when no bound exceeds `t`. Where the splits would take
    the cut past `max_cut`, the fraction climbs `_LADDER` (the largest bounds first)."""
    f32 = np.float32
    maxb = f32(0.0)
    for j in range(c):
        if bound_r[j] > maxb:
            maxb = bound_r[j]
    if not maxb > t:
        return f32(0.0), -1
    lo_r = split_fraction * maxb
    nsel = 0
    for j in range(c):
        b = bound_r[j]
        if b > t and b >= lo_r:
            nsel += 1
    budget = max_cut - c
    if nsel > budget:
        for frac in _LADDER:
            if frac <= split_fraction:
                continue
            lo_r = f32(frac) * maxb
            nsel = 0
            for j in range(c):
                b = bound_r[j]
                if b > t and b >= lo_r:
                    nsel += 1
            if nsel <= budget:
                break
    return lo_r, nsel


@njit
def _compact(bound, count, pid, point_glossy, node_f, vis_f, left, right, rep, thr, lo, nrow,
             m_diffuse, src, dst, pb, children, parent, vis_keep):
    """The selected slots as flat pairs, diffuse rows' first, written into `src` ... `vis_keep`
    (see `select_pass`)."""
    cap = bound.shape[1]
    i_diffuse, i_glossy = 0, m_diffuse
    for r in range(bound.shape[0]):
        take = nrow[r]
        if take == 0:
            continue
        glossy = point_glossy[pid[r]]
        i = i_glossy if glossy else i_diffuse
        t, lo_r, c = thr[r], lo[r], count[r]
        k = 0
        for j in range(c):
            if k == take:
                break
            b = bound[r, j]
            if b > t and b >= lo_r:
                s = r * cap + j
                p = node_f[s]
                lc, rc = left[p], right[p]
                src[i] = s
                dst[i] = r * cap + c + k
                pb[i] = r
                if rep[lc] == rep[p]:
                    children[0, i], children[1, i] = lc, rc
                else:
                    children[0, i], children[1, i] = rc, lc
                parent[i] = p
                vis_keep[i] = vis_f[s]
                i += 1
                k += 1
        if glossy:
            i_glossy = i
        else:
            i_diffuse = i


def apply_pass(node_f, bound_f, est_f, vis_f, total, count, steps, rays, src, dst, pb, children,
               est, bnd, vis_keep, vis_new, nrow, count_rays):
    """Write the children of one pass into the frontiers: `_apply_rows`, its per-row sums
    allocated here (module docstring)."""
    _apply_rows(node_f, bound_f, est_f, vis_f, total, count, steps, rays, src, dst, pb, children,
                est, bnd, vis_keep, vis_new, nrow, count_rays, np.zeros(total.shape, np.float64))


@njit
def _apply_rows(node_f, bound_f, est_f, vis_f, total, count, steps, rays, src, dst, pb, children,
                est, bnd, vis_keep, vis_new, nrow, count_rays, acc):
    """Write the children of one pass into the frontiers (see the module docstring).

    `est` ``(2, 3, m)`` and `bnd` ``(2, m)`` are the kernel's estimates (as visible) and bounds of
    the kept and the new child; `vis_keep`, `vis_new` their visibilities. Updates `node_f`,
    `bound_f`, `est_f` ``(3, rows * cap)``, `vis_f`, `total` ``(3, rows)`` (float64: per row, the
    sum in pair order of ``e_keep + e_new - e_parent``, then added), `count`, `steps` (2 per
    split) and, with `count_rays`, `rays` (1 per split) in place. `acc` ``(3, rows)`` float64,
    zeroed: the per-row sums.
    """
    rows = total.shape[1]
    f32 = np.float32
    for i in range(len(src)):
        s, d, r = src[i], dst[i], pb[i]
        vk = f32(1.0) if vis_keep[i] else f32(0.0)
        vn = f32(1.0) if vis_new[i] else f32(0.0)
        for ch in range(3):
            e0 = est[0, ch, i] * vk
            e1 = est[1, ch, i] * vn
            acc[ch, r] += (np.float64(e0) + np.float64(e1)) - np.float64(est_f[ch, s])
            est_f[ch, s] = e0
            est_f[ch, d] = e1
        node_f[s] = children[0, i]
        node_f[d] = children[1, i]
        bound_f[s] = bnd[0, i]
        bound_f[d] = bnd[1, i]
        vis_f[d] = vis_new[i]
    for r in range(rows):
        for ch in range(3):
            total[ch, r] += acc[ch, r]
        k = nrow[r]
        count[r] += k
        steps[r] += 2 * k
        if count_rays:
            rays[r] += k


@njit
def scatter_initial(bound_f, est_f, vis_f, flat, bnd, est, vis):
    """Write evaluated initial-frontier pairs into the flat frontier arrays: ``bound_f[flat] =
    bnd``, ``est_f[:, flat] = est * vis`` (blocked estimates are 0), ``vis_f[flat] = vis``;
    `est` ``(3, m)`` as visible."""
    f32 = np.float32
    for i in range(len(flat)):
        s = flat[i]
        v = f32(1.0) if vis[i] else f32(0.0)
        bound_f[s] = bnd[i]
        for ch in range(3):
            est_f[ch, s] = est[ch, i] * v
        vis_f[s] = vis[i]


def initial_pairs(frontier, fr, glossy):
    """The initial frontiers of a chunk of points as dense rows and flat (point, node) pairs.

    **Arguments:** `frontier` ``(n, k)`` int32 node ids, -1 padded anywhere; `fr` ``(n, kpad)``
    int32, ``kpad >= k``: the rows to write (overwritten; a buffer reused between chunks);
    `glossy` ``(n,)`` per point. **Returns:** ``(fr, count, prow, flat, node, n_diffuse)``: `fr`
    with each row's nodes first (in their order), -1 after them, their `count`; per filled slot
    its row, flat slot index ``row * kpad + slot`` and node, the pairs of diffuse points first
    (each point's in slot order), and how many those are. Two loops, `_dense_rows` then
    `_flat_pairs`, the pairs' arrays allocated between them (module docstring).
    """
    count = np.zeros(frontier.shape[0], np.int32)
    m, n_diffuse = _dense_rows(frontier, fr, glossy, count)
    prow, flat, node = np.empty(m, np.int32), np.empty(m, np.int64), np.empty(m, np.int32)
    _flat_pairs(fr, glossy, count, n_diffuse, prow, flat, node)
    return fr, count, prow, flat, node, n_diffuse


@njit
def _dense_rows(frontier, fr, glossy, count):
    """`initial_pairs`' first loop: `fr` and `count` written. **Returns:** ``(m, n_diffuse)``,
    the filled slots in all and of diffuse points."""
    n, k = frontier.shape
    m = 0
    n_diffuse = 0
    for i in range(n):
        c = 0
        for j in range(k):
            nd = frontier[i, j]
            if nd >= 0:
                fr[i, c] = nd
                c += 1
        for j in range(c, fr.shape[1]):
            fr[i, j] = -1
        count[i] = c
        m += c
        if not glossy[i]:
            n_diffuse += c
    return m, n_diffuse


@njit
def _flat_pairs(fr, glossy, count, n_diffuse, prow, flat, node):
    """`initial_pairs`' second loop: the pairs written into `prow`, `flat`, `node`."""
    kpad = fr.shape[1]
    a, b = 0, n_diffuse
    for i in range(fr.shape[0]):
        p = b if glossy[i] else a
        for j in range(count[i]):
            prow[p] = i
            flat[p] = i * kpad + j
            node[p] = fr[i, j]
            p += 1
        if glossy[i]:
            b = p
        else:
            a = p
