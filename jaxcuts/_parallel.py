"""One render split into parts over worker processes or a Dask cluster (docs/design.md §8).

`jaxcuts.render(..., workers=N, scheduler=ADDR)` hands the method's work to `run_method`:

1. **Plan** (`plan_parts`, in the calling process): the shading points are split into parts that
   depend on the input alone (the points, the method and its options, `part_points`), never on
   `workers` or on timing: `PART_STRIPES` runs of points in scan order (image strips) a part,
   dealt to the parts in turn, for ``exact`` and ``lightcuts``; whole clusters, striped the same
   way, for ``spatial`` (the grid and the clustering are computed
   once here and each part gets its clusters, `RenderContext.hints["clustering"]`); bands of
   whole image blocks for ``reconstruction`` (``block_size``) and ``coherent`` (``max_block``).
   There are ``max(1, n // part_points)`` parts of about equal size (points; clusters are
   whole, so a spatial part may be larger).
2. **Run** every part as the method itself on `ShadingPoints.subset` of its points
   (`run_part`): in this process one after the other (``workers=1``, or a single part), on a
   pool of persistent worker processes (started once, reused by later renders; one Embree
   thread and a single-threaded XLA each; every worker loads the scene once per scene and
   builds its Embree scene and light tree once), or on an existing Dask cluster. Parts are
   handed out largest first, as workers free up.
3. **Assemble** in part order (`merge_outputs`): per-point arrays scattered back to the render's
   point order, stats merged by fixed rules (`merge_stats`). The result therefore does not
   depend on `workers`, on the scheduler or on which part finished first: ``workers=N`` is bit
   for bit ``workers=1`` (image, maps, every count), since ``workers=1`` runs the same parts.

A part's result is the method's `MethodOutput` on its points and nothing else (each point's cut
search is independent of the other points in its batch; docs/design.md §8 has the check), so
an image of one part is the image of a render without parts.
"""

from __future__ import annotations

import atexit
import collections
import contextlib
import dataclasses
import os
import pickle
import resource
import shutil
import sys
import tempfile
import threading
import time
import uuid

import numpy as np

from ._config import usable_cores  # the default `workers` (re-exported for callers)
from ._errors import SceneError

#: Shading points per part at least (`plan_parts`): a part pays the search's fixed cost per pass
#: (some 0.1 s on the study at 320x240, docs/design.md §8), so parts are not made smaller.
PART_POINTS = 16384
#: The spatial method's parts are twice as large: each part runs its own series of passes for the
#: representatives and for each wave, so its fixed cost per part is larger than Lightcuts'. On two
#: workers, alternating, medians of 3-5: the pavilion at 640x480 7.63 s in 17 parts against 7.03 s
#: in 8 (Lightcuts 9.83 against 9.74 s: no gain there), the study at 320x240 2.91 against 2.45 s,
#: the pavilion 2.26 against 2.18 s (docs/experiments.md, *A render in parts*).
SPATIAL_PART_POINTS = 32768


def method_part_points(method: str, points: int) -> int:
    """The default points per part of `method` for an image of `points` shading points:
    `PART_POINTS`; for ``spatial`` `SPATIAL_PART_POINTS`, but half the image, at least
    `PART_POINTS`, where that is smaller. So an image of 32,768 to
    65,535 points is two spatial parts, as it is two or three Lightcuts parts, instead of one
    threaded part: on two workers at 320x240 the temple's spatial render took 4.92 s against
    6.09 s as one part, the market's 9.69 against 11.52 s, the Cornell box's 1.26 against 1.81 s
    (docs/experiments.md, *A render in parts*)."""
    if method != "spatial":
        return PART_POINTS
    return max(PART_POINTS, min(SPATIAL_PART_POINTS, int(points) // 2))


# --------------------------------------------------------------------------------------------
# Plan
# --------------------------------------------------------------------------------------------

@dataclasses.dataclass
class Part:
    """One part: the rows `index` (sorted) of the render's points, its cost estimate (points) and
    what the parent computed for it (`hints`, given to the method as `RenderContext.hints`;
    `labels`: per label key, the render-wide id of each of the part's own ids)."""

    index: np.ndarray
    cost: float
    hints: dict = dataclasses.field(default_factory=dict)
    labels: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class Plan:
    parts: list
    stats: dict  # the planning's own times (serial: ``time_grid_s``, ``time_clustering_s``)


#: Stripes a part is dealt (`_striped_groups`): 8 stripes of consecutive points (or clusters)
#: spread over the image, so that parts of different costs average out. Contiguous parts left
#: a worker idle at the end: at 320x240 on two workers (4 parts) the conference room's spatial
#: parts ran at a parallel efficiency of 0.85 (0.99 striped, 7.37 -> 6.80 s), Lightcuts' at
#: 0.92 (0.97, 7.13 -> 6.72 s), the temple's spatial parts at 0.76 (0.97, 5.47 -> 4.51 s); the
#: stripes' lost locality cost 0-15 % more CPU (docs/experiments.md, *A render in parts*).
PART_STRIPES = 8


def _striped_groups(weight: np.ndarray, k: int) -> np.ndarray:
    """Group ids (k groups at most) of items in order: ``k * PART_STRIPES`` stripes of
    consecutive items with about equal sums of `weight` (`_groups_by_weight`), stripe ``j`` in
    group ``j mod k``."""
    return _groups_by_weight(weight, k * PART_STRIPES) % k


def _even_runs(n: int, k: int) -> list[np.ndarray]:
    """`k` parts of about ``n / k`` of the points ``0..n-1``, each the union of its stripes
    (`_striped_groups`), sorted."""
    group = _striped_groups(np.ones(n), k)
    return [idx for idx in (np.nonzero(group == g)[0] for g in range(k)) if len(idx)]


def _groups_by_weight(weight: np.ndarray, k: int) -> np.ndarray:
    """Group ids (k groups at most) of consecutive items with about equal sums of `weight`."""
    c = np.cumsum(weight, dtype=np.float64)
    total = c[-1] if len(c) else 0.0
    if total <= 0:
        return np.zeros(len(weight), np.int64)
    start = c - weight  # the weight before each item
    return np.minimum((start * k / total).astype(np.int64), k - 1)


def plan_parts(method: str, scene, points, options, *, part_points: int = PART_POINTS) -> Plan:
    """The parts of a render of `points` with `method` (see the module's docstring)."""
    n = len(points)
    k = max(1, n // int(part_points))
    stats: dict = {}
    if method == "spatial":
        from ._spatial.grid import Clustering, cluster_points, make_grid

        t0 = time.perf_counter()
        grid = make_grid(scene.bbox, int(options.grid_res))
        cell = grid.cell_of(points.position)
        t1 = time.perf_counter()
        cl = cluster_points(cell, points.normal, scene.material_table.group[points.material],
                            float(options.angle_deg))  # as the spatial search clusters
        stats.update(time_grid_s=t1 - t0, time_clustering_s=time.perf_counter() - t1)
        group = _striped_groups(cl.size.astype(np.float64), k)  # whole clusters, by points
        part_of_point = group[cl.cluster] if n else np.zeros(0, np.int64)
        parts = []
        for g in range(k):
            idx = np.nonzero(part_of_point == g)[0]
            if not len(idx):
                continue
            gids = np.nonzero(group == g)[0]  # increasing: the part's clusters in global order
            local = Clustering(cluster=np.searchsorted(gids, cl.cluster[idx]).astype(np.int32),
                               representative=np.searchsorted(idx, cl.representative[gids]).astype(np.int64),
                               cell=cl.cell[gids], size=cl.size[gids], rounds=cl.rounds)
            parts.append(Part(idx, float(len(idx)), hints=dict(clustering=local),
                              labels=dict(cluster=gids)))
        return Plan(parts, stats)
    if method in ("reconstruction", "coherent") and k > 1:
        block = int(options.block_size if method == "reconstruction" else options.max_block)
        cam = scene.camera
        row = points.pixel // cam.width
        band_rows = max(1, -(-cam.height // k))
        band_rows = -(-band_rows // block) * block  # whole blocks
        if method == "reconstruction":
            # the last block row also takes the image's last pixel row (`pixel_blocks`)
            from ._coherence.reconstruction import block_corners

            rows, _ = block_corners(cam.height, cam.width, block)
            brow = np.minimum(np.searchsorted(rows, row, side="right") - 1, max(len(rows) - 2, 0))
            band = (brow * block) // band_rows
        else:
            band = row // band_rows
        return Plan([Part(idx, float(len(idx))) for idx in
                     (np.nonzero(band == b)[0] for b in range(int(band.max()) + 1 if n else 0))
                     if len(idx)], stats)
    return Plan([Part(idx, float(len(idx))) for idx in _even_runs(n, k)], stats)


# --------------------------------------------------------------------------------------------
# Run one part (any process)
# --------------------------------------------------------------------------------------------

@dataclasses.dataclass
class PartResult:
    """A part's `MethodOutput` and where and how long it ran."""

    output: object  # MethodOutput
    seconds: float
    embree_seconds: float
    rays_traced: int
    pid: int
    peak_rss_mb: float


def peak_rss_mb() -> float:
    """This process's peak resident memory so far (MB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_part(fn, scene, tracer, points, options, part: Part) -> PartResult:
    """The method `fn` on the part's points (already `ShadingPoints.subset` of them), with the
    part's ids of `Part.labels` mapped to the render's."""
    from ._render import RenderContext

    rays0, sec0 = tracer.rays_traced, tracer.seconds
    t0 = time.perf_counter()
    out = fn(RenderContext(scene, tracer, points, options, False, hints=part.hints))
    seconds = time.perf_counter() - t0
    for key, ids in part.labels.items():
        if key in out.per_point:
            out.per_point[key] = np.asarray(ids)[np.asarray(out.per_point[key])]
    return PartResult(out, seconds, tracer.seconds - sec0, tracer.rays_traced - rays0, os.getpid(),
                      peak_rss_mb())


# the worker side: scenes by token, loaded once (the last two kept)
_SCENES: collections.OrderedDict = collections.OrderedDict()
_SCENES_LOCK = threading.Lock()
_KEEP_SCENES = 2


def _worker_scene(token: str, source):
    """The scene of `token`, unpickled from `source` (a file path, or the bytes themselves) on
    first use in this process."""
    with _SCENES_LOCK:
        scene = _SCENES.get(token)
        if scene is None:
            if isinstance(source, (bytes, bytearray)):
                scene = pickle.loads(source)
            else:
                with open(source, "rb") as f:
                    scene = pickle.load(f)
            _SCENES[token] = scene
            while len(_SCENES) > _KEEP_SCENES:
                _SCENES.popitem(last=False)
        _SCENES.move_to_end(token)
        return scene


def worker_task(token: str, source, camera, method: str, options, points, part: Part) -> PartResult:
    """A part in a worker process (local pool or Dask): the scene of `token` with the render's
    `camera`, its cached tracer and tree (built on the first part of the scene)."""
    from ._config import maybe_enable_compilation_cache
    from ._embree import tracer_for
    from ._render import get_method

    maybe_enable_compilation_cache()
    scene = _worker_scene(token, source).with_camera(camera)
    fn, _ = get_method(method)
    return run_part(fn, scene, tracer_for(scene), points, options, part)


# --------------------------------------------------------------------------------------------
# Where parts run: this process, a local pool, a Dask cluster
# --------------------------------------------------------------------------------------------

def _scene_token(scene) -> str:
    """A token naming the scene's geometry and lights (kept in `scene.cache`, which copies with
    another camera share and copies with other lights do not)."""
    tok = scene.cache.get("parallel_token")
    if tok is None:
        tok = scene.cache["parallel_token"] = uuid.uuid4().hex
    return tok


def _scene_bytes(scene) -> bytes:
    from ._scene import Scene

    bare = object.__new__(Scene)
    bare.__dict__.update(scene.__dict__)
    bare.cache = {}  # Embree scenes, trees and kernels are rebuilt by each worker
    return pickle.dumps(bare, protocol=pickle.HIGHEST_PROTOCOL)


def _worker_env() -> dict:
    """One core per worker: one Embree thread, a single-threaded XLA (as `jaxcuts batch` sets its
    workers up, `jaxcuts._batch.engines`)."""
    from ._config import worker_env

    return worker_env(1)


@contextlib.contextmanager
def _main_not_rerun():
    """Start ``spawn`` workers without running the caller's main script again in them: a script
    that calls `render` at its top level, with no ``if __name__ == "__main__"`` guard, would
    otherwise render in every worker it starts (the workers need only `jaxcuts`)."""
    main = sys.modules.get("__main__")
    saved = {k: main.__dict__[k] for k in ("__file__", "__spec__") if main is not None and k in main.__dict__}
    try:
        for k in saved:
            if k == "__file__":
                del main.__dict__[k]
            else:
                main.__dict__[k] = None
        yield
    finally:
        if main is not None:
            main.__dict__.update(saved)


class _LocalPool:
    """Persistent worker processes (``spawn``), reused by every render of this process with the
    same number of workers; scenes reach them as pickle files in a private directory."""

    def __init__(self, workers: int):
        import concurrent.futures as cf
        import multiprocessing

        from ._batch.engines import _worker_init

        self.workers = workers
        self.dir = tempfile.mkdtemp(prefix="jaxcuts-parts-")
        self.files: dict = {}
        ctx = multiprocessing.get_context("spawn")
        self.env = _worker_env()
        self.pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_init,
                                           initargs=(self.env, os.getpid()))

    def source(self, scene) -> tuple[str, str]:
        token = _scene_token(scene)
        path = self.files.get(token)
        if path is None:
            path = os.path.join(self.dir, f"{token}.pkl")
            with open(path, "wb") as f:
                f.write(_scene_bytes(scene))
            self.files[token] = path
        return token, path

    def submit(self, *args):
        from ._batch.engines import _sigint_ignored, _spawn_env

        # the pool spawns its workers inside submit(), with their environment from the start
        with _sigint_ignored(), _spawn_env(self.env), _main_not_rerun():
            return self.pool.submit(worker_task, *args)

    def close(self):
        procs = list(getattr(self.pool, "_processes", {}).values())
        self.pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            try:
                p.terminate()
                p.join(5)
            except Exception:  # pragma: no cover - already gone
                pass
        shutil.rmtree(self.dir, ignore_errors=True)


def _same(x):
    return x


class _DaskCluster:
    """A client of an existing Dask cluster; each scene is sent once, as the result of a task that
    its parts depend on (workers fetch it from one another)."""

    def __init__(self, address: str):
        try:
            from distributed import Client
        except ImportError:
            raise SceneError("scheduler: needs dask[distributed]: pip install 'dask[distributed]'") from None
        try:
            self.client = Client(address, timeout="30s")
        except (OSError, TimeoutError, ValueError) as e:
            raise SceneError(f"scheduler: cannot connect to {address} ({e})") from None
        self.address = address
        self.scattered: dict = {}

    @property
    def workers(self) -> int:
        info = self.client.scheduler_info(n_workers=-1) if _takes_n_workers(self.client) \
            else self.client.scheduler_info()
        return max(1, sum(int(w.get("nthreads", 1)) for w in info.get("workers", {}).values()))

    def source(self, scene):
        token = _scene_token(scene)
        fut = self.scattered.get(token)
        if fut is None:
            # a task, not scattered data: the cluster computes it again when the worker holding it
            # dies (scattered data would be lost with it, and a broadcast's copies are trimmed by
            # Dask's memory manager)
            fut = self.client.submit(_same, _scene_bytes(scene), key=f"jaxcuts-scene-{token}-{uuid.uuid4().hex[:8]}",
                                     pure=False)
            self.scattered = {token: fut}  # the last scene only
        return token, fut

    def submit(self, token, source, *args):
        return self.client.submit(worker_task, token, source, *args, pure=False,
                                  key=f"jaxcuts-part-{uuid.uuid4().hex}")

    def close(self):
        try:
            self.client.close(timeout=10)
        except Exception:  # pragma: no cover - the cluster may be gone
            pass


def _takes_n_workers(client) -> bool:
    import inspect

    try:
        return "n_workers" in inspect.signature(client.scheduler_info).parameters
    except (TypeError, ValueError):  # pragma: no cover
        return False


_POOLS: dict = {}
_POOLS_LOCK = threading.Lock()


def _local_pool(workers: int) -> _LocalPool:
    with _POOLS_LOCK:
        pool = _POOLS.get("local")
        if pool is None or pool.workers != workers:
            if pool is not None:
                pool.close()
            pool = _POOLS["local"] = _LocalPool(workers)
        return pool


def _dask(address: str) -> _DaskCluster:
    with _POOLS_LOCK:
        key = ("dask", address)
        c = _POOLS.get(key)
        if c is None:
            c = _POOLS[key] = _DaskCluster(address)
        return c


def shutdown():
    """Stop the worker processes and close the Dask clients this process started (also at exit)."""
    with _POOLS_LOCK:
        for pool in _POOLS.values():
            pool.close()
        _POOLS.clear()


atexit.register(shutdown)


# --------------------------------------------------------------------------------------------
# Assemble
# --------------------------------------------------------------------------------------------

#: Stats that are the same in every part (the first part's is kept).
SAME_STATS = ("tree_nodes", "grid_cells", "clustering_rounds", "capacities", "grid_shape")
#: Means over something else than the part's points: the stat that counts it.
MEAN_WEIGHTS = {"initial_cut_size_mean": "clusters", "initial_cut_steps_mean": "clusters",
                "leaf_pixels_mean": "leaves"}


def merge_stats(stats: list[dict], points: list[int]) -> dict:
    """The stats of the parts as one render's: counts and times summed; means (``*_mean``,
    ``*_fraction``) weighted by the part's points or by the count `MEAN_WEIGHTS` names;
    `SAME_STATS`, strings, flags and ``param_*`` from the first part. One part: its stats as
    they are."""
    if len(stats) == 1:
        return dict(stats[0])
    out: dict = {}
    keys = list(dict.fromkeys(k for s in stats for k in s))
    for key in keys:
        vals = [(s[key], p, s) for s, p in zip(stats, points) if key in s]
        first = vals[0][0]
        if (key in SAME_STATS or key.startswith("param_") or isinstance(first, (str, bool))
                or not isinstance(first, (int, float, np.integer, np.floating))):
            out[key] = first
        elif key.endswith(("_mean", "_fraction")):
            wkey = MEAN_WEIGHTS.get(key)
            w = np.array([float(s.get(wkey, 0)) if wkey else float(p) for _, p, s in vals])
            v = np.array([float(x) for x, _, _ in vals])
            out[key] = float((w * v).sum() / w.sum()) if w.sum() > 0 else float(v.mean())
        elif all(isinstance(x, (int, np.integer)) for x, _, _ in vals):
            out[key] = int(sum(int(x) for x, _, _ in vals))
        else:
            out[key] = float(sum(float(x) for x, _, _ in vals))
    if "points_per_cluster_mean" in out and out.get("clusters"):
        out["points_per_cluster_mean"] = float(sum(points) / out["clusters"])
    return out


def merge_outputs(results: list[PartResult], parts: list[Part], points):
    """One `MethodOutput` of the parts' (in part order): per-point arrays and radiance scattered to
    the render's point order, stats by `merge_stats`, cuts padded to the widest."""
    from ._render import CutSet, MethodOutput

    outs = [r.output for r in results]
    if len(outs) == 1 and len(parts[0].index) == len(points):
        return outs[0]
    n = len(points)
    radiance = np.zeros((n, 3), np.float32)
    per_point: dict = {}
    for part, out in zip(parts, outs):
        radiance[part.index] = np.asarray(out.radiance, np.float32)
        for key, val in out.per_point.items():
            val = np.asarray(val)
            if key not in per_point:
                per_point[key] = np.zeros((n,) + val.shape[1:], val.dtype)
            per_point[key][part.index] = val
    stats = merge_stats([o.stats for o in outs], [len(p.index) for p in parts])
    cuts = None
    if all(o.cuts is not None for o in outs) and outs:
        width = max(o.cuts.nodes.shape[1] for o in outs)
        nodes = np.full((n, width), -1, np.int32)
        visible = np.zeros((n, width), bool)
        for part, o in zip(parts, outs):
            nodes[part.index, :o.cuts.nodes.shape[1]] = o.cuts.nodes
            if o.cuts.visible is not None:
                visible[part.index, :o.cuts.visible.shape[1]] = o.cuts.visible
        cuts = CutSet(points=points, nodes=nodes, visible=visible, tree=outs[0].cuts.tree)
    return MethodOutput(radiance=radiance, per_point=per_point, stats=stats, cuts=cuts,
                        labels=outs[0].labels, stages=outs[0].stages)


# --------------------------------------------------------------------------------------------
# The entry point of `render`
# --------------------------------------------------------------------------------------------

def run_method(fn, method: str, scene, tracer, points, options, *, workers: int, scheduler: str | None,
               part_points: int | None, progress: bool):
    """The method's output over every part, and the parallel stats: ``workers``, ``parts``,
    ``time_parts_wall_s`` (the parts' phase, wall), ``time_parts_sum_s`` (the parts' own times
    summed), ``parallel_efficiency`` (their ratio over the workers), ``peak_rss_mb_parent``,
    ``peak_rss_mb_workers`` (per worker process, its peak so far, comma separated),
    ``peak_rss_mb_worker_max`` and ``peak_rss_mb_total`` (the parent's and the workers' peaks
    summed: an upper bound of the whole)."""
    if part_points is None:
        part_points = method_part_points(method, len(points))
    plan = plan_parts(method, scene, points, options, part_points=part_points)
    parts = plan.parts
    t0 = time.perf_counter()
    bar = None
    if progress and (len(parts) > 1 or scheduler):
        from tqdm.auto import tqdm

        bar = tqdm(total=len(parts), desc=method, unit="part", leave=False)
    if not parts:
        out0 = fn(_context(scene, tracer, points, options, progress, {}))
        return out0, _parallel_stats(plan, [], workers, time.perf_counter() - t0)
    in_process = scheduler is None and (workers == 1 or len(parts) == 1)
    results: list = [None] * len(parts)
    if in_process:
        for i, part in enumerate(parts):
            if len(parts) == 1:  # the method's own progress bar, as without parts
                results[i] = _run_single(fn, scene, tracer, points, options, part, progress)
            else:
                results[i] = run_part(fn, scene, tracer, points.subset(part.index), options, part)
            if bar is not None:
                bar.update(1)
        used = 1 if len(parts) > 1 else workers
    else:
        runner = _dask(scheduler) if scheduler else _local_pool(workers)
        used = runner.workers if scheduler else workers
        token, source = runner.source(scene)
        futures = {}
        order = sorted(range(len(parts)), key=lambda i: -parts[i].cost)  # largest first
        for i in order:
            futures[runner.submit(token, source, scene.camera, method, options,
                                  points.subset(parts[i].index), parts[i])] = i
        results = _collect(futures, parts, bar, scheduler is not None)
        for r in results:  # the render's Embree totals include the workers'
            tracer.seconds += r.embree_seconds
            tracer.rays_traced += r.rays_traced
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - t0
    out = merge_outputs(results, parts, points)
    if "time_clustering_s" in plan.stats:  # computed once, here
        out.stats.update(plan.stats)
    return out, _parallel_stats(plan, results, used, wall)


def _context(scene, tracer, points, options, progress, hints):
    from ._render import RenderContext

    return RenderContext(scene, tracer, points, options, progress, hints=hints)


def _run_single(fn, scene, tracer, points, options, part, progress) -> PartResult:
    """The only part of a render in this process: the method on every point, with its bar."""
    t0 = time.perf_counter()
    out = fn(_context(scene, tracer, points, options, progress, part.hints))
    for key, ids in part.labels.items():
        if key in out.per_point:
            out.per_point[key] = np.asarray(ids)[np.asarray(out.per_point[key])]
    return PartResult(out, time.perf_counter() - t0, 0.0, 0, os.getpid(), peak_rss_mb())


def _collect(futures: dict, parts, bar, dask: bool) -> list:
    """Exactly one result per part, in part order, whatever order they finish in."""
    results: list = [None] * len(parts)
    if dask:
        from distributed import as_completed
    else:
        from concurrent.futures import as_completed
    try:
        for fut in as_completed(list(futures)):
            i = futures[fut]
            res = fut.result()
            if results[i] is not None:  # pragma: no cover - a scheduler reporting a part twice
                continue
            results[i] = res
            if bar is not None:
                bar.update(1)
    except BaseException:
        for fut in futures:
            fut.cancel()
        if not dask:
            from concurrent.futures.process import BrokenProcessPool

            exc = sys.exc_info()[1]
            if isinstance(exc, BrokenProcessPool):  # a dead worker: the next render starts afresh
                with _POOLS_LOCK:
                    pool = _POOLS.pop("local", None)
                if pool is not None:
                    pool.close()
        raise
    assert all(r is not None for r in results)
    return results


def _parallel_stats(plan: Plan, results: list, workers: int, wall: float) -> dict:
    busy = float(sum(r.seconds for r in results))
    peaks: dict = {}
    for r in results:
        peaks[r.pid] = max(peaks.get(r.pid, 0.0), r.peak_rss_mb)
    parent = peak_rss_mb()
    own = peaks.pop(os.getpid(), None)
    worker_peaks = [peaks[p] for p in sorted(peaks)]
    return dict(workers=int(workers), parts=len(plan.parts), time_parts_wall_s=float(wall),
                time_parts_sum_s=busy,
                parallel_efficiency=float(busy / (max(workers, 1) * wall)) if wall > 0 else 1.0,
                peak_rss_mb_parent=float(max(parent, own or 0.0)),
                peak_rss_mb_workers=",".join(f"{p:.0f}" for p in worker_peaks),
                peak_rss_mb_worker_max=float(max(worker_peaks, default=0.0)),
                peak_rss_mb_total=float(parent + sum(worker_peaks)))


def default_workers() -> int:
    """The worker processes of a render that names none of `workers`, `scheduler`, `part_points`:
    every usable core (`usable_cores`) as far as the memory available holds them
    (`_workers_memory_allows`), or 1 -- one part in this process, threaded -- where
    ``$JAXCUTS_THREADS`` is set (a worker of a render or of a sweep, or a user's explicit thread
    count) or this process is itself a `multiprocessing` child (a Dask or pool worker: no nested
    pools).

    Worker processes are the default because they were faster than the threaded single part on
    every render measured on the 2-core development machine, warm and one-shot, with an empty
    compilation cache too: a thread's search shares the GIL with the other's host side, a
    worker's does not (docs/design.md §8 has the numbers)."""
    import multiprocessing

    if os.environ.get("JAXCUTS_THREADS") or multiprocessing.parent_process() is not None:
        return 1
    pool = _POOLS.get("local")
    if pool is not None and pool.workers <= usable_cores():  # keep the running pool (its memory
        return pool.workers                                   # is no longer available)
    return max(1, min(usable_cores(), _workers_memory_allows()))


def _workers_memory_allows() -> int:
    """How many workers the memory available now holds, each priced at twice this process's
    resident memory (a worker holds the scene, its Embree scene and light tree as the parent
    does, and a search's pools: the hall at 320x240 had workers of 1.60 GB beside a 1.04 GB
    parent, docs/benchmarks.md, *Workers*). Without ``/proc/meminfo``: no limit."""
    try:
        with open("/proc/meminfo") as f:
            avail = next(int(line.split()[1]) for line in f if line.startswith("MemAvailable:"))
        with open("/proc/self/statm") as f:
            rss = int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") // 1024
    except (OSError, StopIteration, ValueError, IndexError):
        return sys.maxsize
    return int(avail // max(2 * rss, 1))


def default_part_threads(points: int, method: str = "spatial") -> int:
    """The threads each part of a default render of `points` shading points with `method`
    searches with: 1 where it runs on `default_workers` processes (more than one, and at least
    two parts), else the threaded single part's (``$JAXCUTS_THREADS`` or every usable core). The
    tuner prices a render with the cost model of that thread count
    (`jaxcuts._tune.machine_cost_model`)."""
    from ._config import env_threads

    if default_workers() > 1 and points // method_part_points(method, points) >= 2:
        return 1
    return env_threads()


def check_settings(workers, scheduler, part_points, method: str = "lightcuts") -> tuple[int, str | None, int | None]:
    """`render`'s `workers` (None: `default_workers`), `scheduler` and `part_points` (None:
    `method_part_points` of `method` and the image, which `run_method` takes), checked (a
    `SceneError` naming the parameter).

    With none of the three given and `default_workers` 1, the render is one part in this
    process, its search, Embree and XLA threaded over ``$JAXCUTS_THREADS`` (or every usable
    core); otherwise its parts (`method_part_points` points at least, so an image below 32,768
    points is still one part here) run on `default_workers` processes."""
    from ._options import check_int

    default = workers is None and scheduler is None and part_points is None
    if workers is None:
        workers = default_workers()  # reads the memory available: once
        if default and workers == 1:  # one part: the threaded in-process render
            from ._config import env_threads

            return env_threads(), None, sys.maxsize
    else:
        workers = check_int("workers", workers, 1, 4096)
    if part_points is not None:  # None: `method_part_points` of the image, in `run_method`
        part_points = check_int("part_points", part_points, 1)
    if scheduler is not None:
        if not isinstance(scheduler, str) or "://" not in scheduler:
            raise SceneError(f"scheduler: expected an address such as tcp://host:8786, got {scheduler!r}")
    return workers, scheduler, part_points
