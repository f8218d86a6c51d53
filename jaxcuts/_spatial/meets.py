"""Meets of the samples' cuts: of whole clusters, local (the nearest samples of each later point),
and their size per cluster by leave-one-out (docs/design.md §4, step 5). No node is evaluated."""

from __future__ import annotations

import numpy as np

from .._config import njit
from .initial import InitialCuts, _pack_rows, _replace_rows


def meet_of_cuts(tree, cuts: np.ndarray, group: np.ndarray, groups: int) -> np.ndarray:
    """The finest cut coarser than (or equal to) every cut of a group: their *meet*.

    A node is *split* by a point when it is a strict ancestor of a node of the point's cut; it is
    split by the group when every point of the group splits it. That set is closed under
    ancestors, so its boundary -- the roots it does not contain and the children of its nodes that
    it does not contain -- is a valid cut: the meet. Every node of the meet is in the cut of some
    point of the group or above it, so no point of the group had to split less than the meet
    holds, and each of them refines it exactly where it did refine (docs/design.md §4.5, the
    progressive update of the initial cut). For a later point a node split in advance costs its
    two children (2 evaluations) where splitting it itself costs 3 (the node, then its children).

    *Algorithm* (top-down, one group at a time in `_meet_rows`, numba): start from the roots,
    where every point of the group splits unless the root is in its cut. The points that split a
    node's parent either hold the node in their cut or split it too (their cut covers the parent's
    lights below it), so ``split(node) = split(parent) - in(node)``, ``in``: the points whose cut
    holds the node (counts marked in a per-node array by the group's cuts, cleared afterwards). A
    node split by all ``m`` is replaced by its children; the others are the result. (The
    previous numpy version sorted every (group, node) key of all the groups' cuts: 4-5 s of a
    15 s temple spatial render at 320x240; this loop takes a tenth of that.)

    **Arguments:** `cuts` `(m, w)` node ids padded with -1 (valid cuts, one per point, no node twice
    in a row); `group` `(m,)` int in ``[0, groups)``. **Returns:** `(groups, w')` int32 rows
    packed to the left (-1 padded); a group without points gets the roots.
    """
    return _meets(tree, np.asarray(cuts), _group_rows(group, groups))


def _group_rows(group, groups: int) -> np.ndarray:
    """The indices of the items of each group, in their order: ``(groups, largest group)`` int64
    rows, -1 padded (at least one column)."""
    group = np.asarray(group, np.int64)
    order = np.argsort(group, kind="stable")
    counts = np.bincount(group, minlength=groups)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    rows = np.full((groups, max(int(counts.max()) if groups else 0, 1)), -1, np.int64)
    rows[group[order], np.arange(len(order)) - start[group[order]]] = order
    return rows


def _walk_arrays(tree):
    """The tree as the numba walks (`_meet_rows`, `_loo_over_split`) take it: ``(left, right,
    roots, num_nodes)``."""
    return (np.asarray(tree.left, np.int32), np.asarray(tree.right, np.int32),
            np.asarray(tree.roots, np.int32), int(tree.num_nodes))


def _meets(tree, cuts: np.ndarray, members: np.ndarray, packed: bool = False) -> np.ndarray:
    """`meet_of_cuts` of the groups given as rows of `members` ``(groups, k)`` (row indices of
    `cuts`, -1: none), by `_meet_rows`; rows sorted by node id, packed, -1 padded. `packed`: the
    rows of `cuts` hold their nodes first, then only -1 (each row is read up to its first -1, not
    over the width of the widest cut: a third of the conference room's later-wave set-up)."""
    cuts = np.ascontiguousarray(cuts, np.int32)
    members = np.ascontiguousarray(members, np.int64)
    out, size, bad = _meet_rows(*_walk_arrays(tree), cuts, members, bool(packed))
    if bad:
        raise ValueError("meet_of_cuts: a leaf is in no cut of its group (invalid cuts)")
    return out[:, :max(int(size.max()) if len(size) else 0, 1)]


@njit(inline=True)
def _mark_group(mark, cuts, members, g, on, packed):
    """Count (``on``) or clear the nodes of the cuts of group `g` -- the rows ``members[g]`` of
    `cuts`, -1: none -- in `mark` (``mark[node]``: how many of them hold it); with `packed` each
    row is read up to its first -1. **Returns:** the number of cuts in the group."""
    m = 0
    for j in range(members.shape[1]):
        row = members[g, j]
        if row < 0:
            continue
        m += 1
        for c in range(cuts.shape[1]):
            nd = cuts[row, c]
            if nd >= 0:
                if on:
                    mark[nd] += 1
                else:
                    mark[nd] = 0
            elif packed:
                break
    return m


@njit(inline=True)
def _push_roots(stack_node, stack_split, roots, m):
    """Start a top-down walk of a group of `m` cuts: the roots on the stack (the first root on
    top), each split by all `m`. **Returns:** the stack's size."""
    top = 0
    for i in range(len(roots) - 1, -1, -1):
        stack_node[top] = roots[i]
        stack_split[top] = m
        top += 1
    return top


MIN_THREAD_ROWS = 2048  # rows a thread takes at least in `_in_threads` (fewer: one thread)


def _in_threads(rows: int, run) -> list:
    """``run(a, b)`` over the row ranges ``[a, b)`` of `rows`, split evenly over
    `jaxcuts._config.host_threads` threads (at least `MIN_THREAD_ROWS` rows each): the meets'
    loops release the GIL (`jaxcuts._config.njit`) and each group's result depends on its own
    rows only, so the split changes no value. **Returns:** the results, in row order."""
    from concurrent.futures import ThreadPoolExecutor

    from .._config import host_threads

    t = min(host_threads(), rows // MIN_THREAD_ROWS)
    if t <= 1:
        return [run(0, rows)]
    bounds = np.linspace(0, rows, t + 1).astype(np.int64)
    with ThreadPoolExecutor(t) as ex:
        return list(ex.map(lambda i: run(int(bounds[i]), int(bounds[i + 1])), range(t)))


def _meet_rows(left, right, roots, num_nodes, cuts, members, packed):
    """The loop of `meet_of_cuts` (its *Algorithm*, `_meet_loop`), one group at a time.
    **Returns:** ``(out (groups, w) int32 sorted rows, size (groups,), bad)``; `bad`: a leaf was
    split (the cuts are not valid). The loop's arrays are allocated here, by numpy, as in
    `jaxcuts._frontier` (its docstring says why)."""
    groups = members.shape[0]
    out = np.full((groups, max(cuts.shape[1], len(roots))), -1, np.int32)
    size = np.zeros(groups, np.int64)
    stack = num_nodes + len(roots)

    def run(a, b):  # groups a..b with a workspace of their own (`_in_threads`)
        return _meet_loop(left, right, roots, cuts, members[a:b], packed, np.zeros(num_nodes, np.int32),
                          out[a:b], size[a:b], np.empty(stack, np.int32), np.empty(stack, np.int64))

    bad = any(_in_threads(groups, run))
    return out, size, bad


@njit
def _meet_loop(left, right, roots, cuts, members, packed, mark, out, size, stack_node, stack_split):
    """`_meet_rows`' loop: the group's cuts mark their nodes in `mark` (``in``: how many of them
    hold each node; zeroed), then a depth-first walk from the roots carries ``split =
    split(parent) - in(node)`` and stops at the nodes split by fewer than all ``m`` of the
    group's points (at least one); the marks are cleared again. Work per group: its cuts' nodes
    plus the meet and its ancestors (no sort of the whole set of keys). The meet of a group has at most as
    many nodes as its smallest cut, so rows of `cuts`'s width hold it. Writes the meets into
    `out` (-1 filled) and their sizes into `size`; **returns** `bad`."""
    groups = members.shape[0]
    bad = False
    for g in range(groups):
        m = _mark_group(mark, cuts, members, g, True, packed)
        need = max(1, m)
        top = _push_roots(stack_node, stack_split, roots, m)
        n_out = 0
        while top > 0:
            top -= 1
            nd = stack_node[top]
            sp = stack_split[top] - mark[nd]
            if sp < need:
                if n_out == out.shape[1]:  # more nodes than a cut: the cuts are not valid
                    bad = True
                    break
                out[g, n_out] = nd
                n_out += 1
            elif left[nd] < 0:
                bad = True
            else:
                stack_node[top] = right[nd]
                stack_split[top] = sp
                stack_node[top + 1] = left[nd]
                stack_split[top + 1] = sp
                top += 2
        _sort_prefix(out[g], n_out)
        size[g] = n_out
        _mark_group(mark, cuts, members, g, False, packed)
    return bad


def _refine_after_wave(tree, cuts: InitialCuts, cluster, idx, final_cut):
    """The cut of every cluster with points in the wave (points `idx`, final cuts `final_cut`)
    becomes the meet of those points' final cuts (`meet_of_cuts`); no node is evaluated for it.
    Returns the new `InitialCuts` and the number of clusters changed."""
    cid = cluster[idx]
    uc, grp = np.unique(cid, return_inverse=True)
    if len(uc) == 0:
        return cuts, 0
    rows = meet_of_cuts(tree, final_cut, grp, len(uc))
    cut = _replace_rows(cuts.cut, uc, rows)
    size = cuts.size.copy()
    new_size = (rows >= 0).sum(1).astype(np.int32)
    changed = int(np.sum(new_size != size[uc]))
    size[uc] = new_size
    return InitialCuts(_pack_rows(cut, cut >= 0), size, cuts.steps.copy()), changed


def _local_meets(tree, position, cluster, later, samples, sample_cut):
    """Per later point, the meet of the final cuts of the samples of its cluster nearest to it in
    space, as many as its cluster chose (`_local_sizes`: at most `LOCAL`, by `LOCAL_BUDGET`).

    **Arguments:** `position` (n, 3) of all points; `cluster` (n,) their clusters; `later` (m,)
    the points to start; `samples` (s,) the points already searched, `sample_cut` (s, w) their
    final cuts (packed rows). **Returns:** ``(rows, group, k)``: the distinct meets `(g, w')`
    (packed, -1 padded), the row of each later point `(m,)` and the number of samples its meet
    was asked for `(m,)`. Points with the same nearest samples share a row; a cluster with fewer
    samples than asked uses all of them. No node is evaluated.
    """
    pos = np.asarray(position, np.float64)
    uc, scl = np.unique(np.asarray(cluster, np.int64)[samples], return_inverse=True)
    table = _group_rows(scl, len(uc))  # sample slots (rows of `sample_cut`) per cluster
    lc = np.asarray(cluster, np.int64)[later]
    row = np.searchsorted(uc, lc)
    if np.any(uc[np.minimum(row, len(uc) - 1)] != lc):
        raise ValueError("_local_meets: a later point's cluster has no sample")
    cand = table[row]  # (m, width) sample slots
    kc = _local_sizes(tree, pos[samples], scl, table, sample_cut, LOCAL, LOCAL_BUDGET)
    kk = max(min(int(kc.max()) if len(kc) else 1, table.shape[1]), 1)
    near = _nearest_slots(pos[later], pos[samples], cand, kk, kc[row])
    uniq, group = _unique_rows(near)
    rows = _meets(tree, sample_cut, uniq, packed=True)
    return rows, group, kc[row]


@njit(inline=True)
def _sort_prefix(a, n):
    """Sort ``a[:n]`` in place (Shell's sort, Ciura's gaps): numba's own ``ndarray.sort`` costs
    a quicksort compilation per dtype (about 3 s each on a cold cache) for rows of at most a cut.
    Inlined into its two callers: compiled on its own it added about 0.15 s to a first run."""
    for gap in (701, 301, 132, 57, 23, 10, 4, 1):
        for i in range(gap, n):
            v = a[i]
            j = i
            while j >= gap and a[j - gap] > v:
                a[j] = a[j - gap]
                j -= gap
            a[j] = v


def _unique_rows(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(a, axis=0, return_inverse=True)`` for a 2-D integer array, the same rows in the
    same (lexicographic) order, by `np.lexsort` on the columns: about 4x faster than the
    void-view sort of `np.unique` on the later points' nearest samples."""
    if len(a) == 0:
        return a[:0], np.zeros(0, np.int64)
    order = np.lexsort(a.T[::-1])
    s = a[order]
    new = np.ones(len(a), bool)
    new[1:] = np.any(s[1:] != s[:-1], axis=1)
    inverse = np.empty(len(a), np.int64)
    inverse[order] = np.cumsum(new) - 1
    return s[new], inverse


def _nearest_slots(pos, sample_pos, cand, kk, kr):
    """Per row ``i`` of `cand` ``(m, width)`` (sample slots, -1: none), the ``min(kk, kr[i])``
    slots whose samples (`sample_pos` by slot) are nearest to `pos` ``(m, 3)`` -- squared
    distances in float64 summed x, y, z in that order, ties to the earlier slot -- sorted
    ascending, -1 padded to `kk` columns (where a row has fewer candidates too: what a stable
    argsort of the distances, then a sort, gives). `_nearest_loop`, its arrays allocated here
    (`_meet_rows`)."""
    width = cand.shape[1]
    out = np.full((cand.shape[0], kk), -1, np.int64)
    pos, cand, kr = np.ascontiguousarray(pos), np.ascontiguousarray(cand), np.ascontiguousarray(kr)

    def run(a, b):  # rows a..b with a workspace of their own (`_in_threads`)
        _nearest_loop(pos[a:b], sample_pos, cand[a:b], kk, kr[a:b], out[a:b], np.empty(width, np.float64),
                      np.zeros(width, np.bool_))

    _in_threads(len(out), run)
    return out


@njit
def _nearest_loop(pos, sample_pos, cand, kk, kr, out, d2, taken):
    """`_nearest_slots`' loop, into `out` (-1 filled); `d2`, `taken`: one row's workspace."""
    m, width = cand.shape
    for i in range(m):
        for j in range(width):
            c = cand[i, j]
            taken[j] = False
            if c < 0:
                d2[j] = np.inf
            else:
                dx = pos[i, 0] - sample_pos[c, 0]
                dy = pos[i, 1] - sample_pos[c, 1]
                dz = pos[i, 2] - sample_pos[c, 2]
                d2[j] = dx * dx + dy * dy + dz * dz
        for t in range(min(kk, kr[i])):
            best = -1
            for j in range(width):
                if not taken[j] and (best < 0 or d2[j] < d2[best]):
                    best = j
            taken[best] = True
            out[i, t] = cand[i, best] if d2[best] < np.inf else -1
        _sort_prefix(out[i], kk)


LOCAL_CHOICES = (3, 4, 5, 6, 8, 12, 16)

# at most 8 samples a meet: the hall's later points need meets of 8 to stay under 2.5 over-split
# nodes (meets of 6: 2.67; docs/design.md §4, docs/experiments.md)
LOCAL = 8
# each cluster's meets take the fewest samples whose leave-one-out over-split averages at most 1.5
# nodes: no fixed number serves both the conference room (4) and the hall (8); a budget of 2.5
# already left the hall 2.66 (docs/experiments.md)
LOCAL_BUDGET = 1.5


def _local_sizes(tree, sample_pos, scl, table, sample_cut, k_max: int, budget: float) -> np.ndarray:
    """The local meets' size per cluster (`LOCAL_BUDGET`), chosen from the samples themselves by
    leave-one-out: for each sample, the meet of the ``k`` samples of its cluster nearest to it
    (itself left out) is the cut a later point there would start from, and the nodes of that meet
    strictly below a node of the sample's own (needed) cut are the nodes it would have over-split
    (`_loo_over_split`). Each cluster takes the smallest ``k`` of `LOCAL_CHOICES` (up to
    `k_max`) whose over-split, averaged over its samples, is at most `budget`; `k_max` where none
    is. Clusters vary: a smooth one can start its points from the meet of three or four samples,
    one with an edge across it needs more. No node is evaluated.

    **Arguments:** `sample_pos` (s, 3); `scl` (s,) each sample's cluster (index into the rows of
    `table`, the sample slots of every cluster, -1 padded); `sample_cut` (s, w) the samples' cuts.
    **Returns:** `(clusters,)` int64.
    """
    means, valid = _loo_means(tree, sample_pos, scl, table, sample_cut, k_max, budget)
    kc = np.full(len(table), k_max, np.int64)
    chosen = ~valid
    for k, mean in means:
        ok = ~chosen & (mean <= budget)
        kc[ok] = k
        chosen |= ok
    return kc


def _loo_means(tree, sample_pos, scl, table, sample_cut, k_max: int, budget: float):
    """The mean leave-one-out over-split per cluster for each ``k`` of `LOCAL_CHOICES` below
    `k_max`, smallest first, until every cluster has one within `budget` (`_local_sizes`).
    **Returns:** ``(means, valid)``: a list of ``(k, (clusters,) float64)`` and which clusters
    have more than one sample (the others keep `k_max`)."""
    ns = len(scl)
    choices = [c for c in LOCAL_CHOICES if c < k_max] + [k_max]
    means = []  # (k, mean leave-one-out over-split per cluster), smallest k first
    valid = np.zeros(len(table), bool)  # clusters of one sample keep `k_max`
    if ns:
        cand = table[scl]
        cand = np.where(cand == np.arange(ns)[:, None], -1, cand)  # every sample without itself
        cuts = np.ascontiguousarray(sample_cut, np.int32)
        walk = _walk_arrays(tree)
        n_per = np.bincount(scl, minlength=len(table)).astype(np.float64)
        valid = n_per > 1
        done = ~valid
        for k in choices[:-1]:
            near = _nearest_slots(sample_pos, sample_pos, cand, k, np.full(ns, k, np.int64))
            over = _loo_over_split(*walk, cuts, near)
            mean = np.bincount(scl, over, minlength=len(table)) / np.maximum(n_per, 1)
            means.append((k, mean))
            # a cluster chosen at this budget takes no larger k at any larger budget
            done |= mean <= budget
            if done.all():
                break
    return means, valid


def _loo_over_split(left, right, roots, num_nodes, cuts, members):
    """Per row ``g`` of `members` ``(s, k)`` (rows of `cuts`, -1: none): the meet of those cuts
    (as `_meet_rows`) and how many of its nodes lie strictly below a node of
    ``cuts[g]`` (the cut of the sample left out), found on the meet's own top-down walk: a node
    is strictly below that cut when the walk passed through one of its nodes. The rows of `cuts`
    are packed (nodes first, then -1). **Returns:** `(s,)` int64 (0 for an empty row).
    `_loo_loop`, its arrays allocated here (`_meet_rows`)."""
    res = np.zeros(members.shape[0], np.int64)
    stack = num_nodes + len(roots)

    def run(a, b):  # rows a..b (and their left-out cuts, rows a..b of `cuts`) on their own workspace
        _loo_loop(left, right, roots, cuts, members[a:b], np.zeros(num_nodes, np.int32),
                  np.full(num_nodes, -1, np.int64), np.empty(stack, np.int32),
                  np.empty(stack, np.int64), np.empty(stack, np.bool_), res[a:b], a)

    _in_threads(len(res), run)
    return res


@njit
def _loo_loop(left, right, roots, cuts, members, mark, own, stack_node, stack_split, stack_below,
              res, g0):
    """`_loo_over_split`'s loop, into `res` (zeroed); `mark` zeroed and `own` (the row of the
    left-out cut holding each node) -1 filled on entry; row ``g`` of `members` leaves out the cut
    ``cuts[g0 + g]`` (`g0`: the first row of a thread's share)."""
    groups = members.shape[0]
    w = cuts.shape[1]
    for g in range(groups):
        m = _mark_group(mark, cuts, members, g, True, True)
        if m == 0:
            continue
        for c in range(w):
            nd = cuts[g0 + g, c]
            if nd < 0:
                break
            own[nd] = g
        top = _push_roots(stack_node, stack_split, roots, m)
        for i in range(top):
            stack_below[i] = False
        cnt = 0
        while top > 0:
            top -= 1
            nd = stack_node[top]
            below = stack_below[top]
            sp = stack_split[top] - mark[nd]
            if sp < m or left[nd] < 0:  # not split by every member: a node of the meet
                cnt += below
            else:
                below = below or own[nd] == g
                stack_node[top] = right[nd]
                stack_split[top] = sp
                stack_below[top] = below
                stack_node[top + 1] = left[nd]
                stack_split[top + 1] = sp
                stack_below[top + 1] = below
                top += 2
        res[g] = cnt
        _mark_group(mark, cuts, members, g, False, True)
