"""One render split into parts (`jaxcuts._parallel`, docs/design.md §8): ``workers=2`` and a Dask
cluster give bit for bit the image, the maps and the counts of ``workers=1``; the CLI refuses an
unwritable output before any work.

The renders are small (64x48) with small parts (`part_points`), so that every method runs in
three parts; the worker pool of ``workers=2`` is started once and reused by every test.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import jaxcuts as jc
from jaxcuts import _parallel

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
METHODS = ["exact", "lightcuts", "spatial", "reconstruction", "coherent"]
SIZE = (48, 36)
PART = 450  # points per part: 3 parts of the study's 1,556 hit points at 48x36
#: stats that say how the render ran, not what it computed
HOW = ("workers", "parallel_efficiency")


def counts(stats: dict) -> dict:
    """The numbers of `stats` that must not depend on `workers` (as tests/test_golden.py picks
    them, less the run's own: times, memory, workers)."""
    return {k: v for k, v in stats.items()
            if isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
            and not k.startswith(("time_", "param_", "peak_rss")) and not k.endswith("_s")
            and k not in HOW}


def assert_same(a, b):
    np.testing.assert_array_equal(a.image, b.image)
    assert sorted(a.maps) == sorted(b.maps)
    for k in a.maps:
        np.testing.assert_array_equal(a.maps[k], b.maps[k], err_msg=k)
    assert counts(a.stats) == counts(b.stats)


@pytest.fixture(scope="module")
def study(scenes_dir):
    return jc.load_scene(os.path.join(scenes_dir, "study.toml"), width=SIZE[0], height=SIZE[1])


@pytest.fixture(scope="module")
def reference(study):
    """``workers=1`` renders of every method (parts in this process), computed once."""
    return {m: jc.render(study, m, seed=1, workers=1, part_points=PART) for m in METHODS}


@pytest.mark.parametrize("method", METHODS)
def test_two_workers_are_one_worker_bit_for_bit(study, reference, method):
    ref = reference[method]
    res = jc.render(study, method, seed=1, workers=2, part_points=PART)
    assert res.stats["parts"] >= 3 and res.stats["workers"] == 2
    assert_same(res, ref)
    # the parts ran in two worker processes, each reporting its peak memory
    assert len(res.stats["peak_rss_mb_workers"].split(",")) == 2
    assert 0.0 < res.stats["parallel_efficiency"] <= 1.0 + 1e-9
    assert res.stats["peak_rss_mb_total"] > res.stats["peak_rss_mb_worker_max"] > 0


@pytest.mark.parametrize("method", ["lightcuts", "spatial"])
def test_parts_do_not_change_a_cut(study, reference, method):
    """A point's cut does not depend on the other points of its batch: the same render in one
    part gives the same image and per-point maps (the clusters' ids excepted: the same clusters,
    numbered the same)."""
    one = jc.render(study, method, seed=1, workers=1)
    assert one.stats["parts"] == 1
    ref = reference[method]
    np.testing.assert_array_equal(one.image, ref.image)
    for k in one.maps:
        np.testing.assert_array_equal(one.maps[k], ref.maps[k], err_msg=k)
    assert one.stats["shadow_rays"] == ref.stats["shadow_rays"]


def test_spatial_parts_hold_whole_clusters(study):
    """The spatial plan: every cluster in exactly one part, the parts' points cover the render's
    once, and their cost (points) is balanced within the largest cluster."""
    from jaxcuts._render import _shaded_points, gbuffer, method_options
    from jaxcuts._spatial.grid import cluster_points, make_grid

    _, pts, hit, _ = gbuffer(study)
    _, points = _shaded_points(pts, hit, None, SIZE[1], SIZE[0])
    opts = method_options("spatial")
    plan = _parallel.plan_parts("spatial", study, points, opts, part_points=PART)
    cl = cluster_points(make_grid(study.bbox, 40).cell_of(points.position), points.normal,
                        study.material_table.group[points.material], 10.0)
    seen = np.concatenate([p.index for p in plan.parts])
    assert np.array_equal(np.sort(seen), np.arange(len(points)))
    owners = [set(cl.cluster[p.index].tolist()) for p in plan.parts]
    assert sum(len(o) for o in owners) == cl.num_clusters  # no cluster split between parts
    sizes = np.array([len(p.index) for p in plan.parts])
    assert sizes.max() - sizes.min() <= 2 * cl.size.max()
    for p in plan.parts:  # the part's own clustering is the render's, renumbered
        local = p.hints["clustering"]
        np.testing.assert_array_equal(p.labels["cluster"][local.cluster], cl.cluster[p.index])
        np.testing.assert_array_equal(p.index[local.representative],
                                      cl.representative[p.labels["cluster"]])


def test_bad_settings_are_one_line_errors(study):
    with pytest.raises(jc.SceneError, match="workers"):
        jc.render(study, "exact", workers=0)
    with pytest.raises(jc.SceneError, match="scheduler"):
        jc.render(study, "exact", scheduler="localhost")
    with pytest.raises(jc.SceneError, match="part_points"):
        jc.render(study, "exact", part_points=0)


def test_the_default_is_worker_processes_unless_a_thread_count_is_set(monkeypatch):
    """No `workers`, `scheduler` or `part_points`: the parts run on `default_workers` processes
    (one per usable core, as the memory allows), or -- with ``JAXCUTS_THREADS`` set, or in a
    worker process -- the render is one part in this process on that many threads."""
    monkeypatch.delenv("JAXCUTS_THREADS", raising=False)
    w = _parallel.default_workers()
    assert 1 <= w <= _parallel.usable_cores()
    if w > 1:
        # the parts' size is the image's (`method_part_points`), chosen by `run_method`
        assert _parallel.check_settings(None, None, None, "spatial") == (w, None, None)
    assert _parallel.check_settings(3, None, None) == (3, None, None)
    assert _parallel.check_settings(3, None, 5000) == (3, None, 5000)
    # Lightcuts: 16,384 points a part; spatial: 32,768, or half an image of 32,768-65,535 points
    assert _parallel.method_part_points("lightcuts", 57600) == _parallel.PART_POINTS
    assert _parallel.method_part_points("spatial", 73200) == _parallel.SPATIAL_PART_POINTS == 32768
    assert _parallel.method_part_points("spatial", 57600) == 28800  # 320x240 of the Cornell box: 2 parts
    assert _parallel.method_part_points("spatial", 30000) == _parallel.PART_POINTS  # one part
    monkeypatch.setenv("JAXCUTS_THREADS", "2")
    assert _parallel.default_workers() == 1
    assert _parallel.check_settings(None, None, None) == (2, None, sys.maxsize)
    monkeypatch.delenv("JAXCUTS_THREADS")
    import multiprocessing

    with multiprocessing.get_context("spawn").Pool(1) as pool:  # a child starts no pool of its own
        assert pool.apply(_parallel.default_workers) == 1


def test_a_default_render_in_parts_is_the_render_in_one_part(scenes_dir, monkeypatch):
    """An image of at least two parts (32,768 points) renders on the default workers and gives
    the image and maps of the same render in one part, threaded in this process. (On a machine
    where `default_workers` is 1 -- one usable core, or too little memory -- the default is
    that one threaded part itself.)"""
    scene = jc.load_scene(os.path.join(scenes_dir, "study.toml"), width=256, height=192)
    monkeypatch.delenv("JAXCUTS_THREADS", raising=False)
    default = jc.render(scene, "spatial")
    n = int(default.gbuffer.hit.sum())
    parts = 2 if _parallel.default_workers() > 1 else 1  # two halves of the image's points
    assert 32768 <= n < 65536 and default.stats["parts"] == parts
    assert default.stats["workers"] == _parallel.default_workers()
    monkeypatch.setenv("JAXCUTS_THREADS", "1")
    one = jc.render(scene, "spatial")
    assert one.stats["parts"] == 1
    np.testing.assert_array_equal(default.image, one.image)
    for k in one.maps:
        np.testing.assert_array_equal(default.maps[k], one.maps[k], err_msg=k)
    for k in ("shadow_rays", "cut_size_mean", "search_steps_mean", "clusters"):
        assert default.stats[k] == one.stats[k], k  # the passes differ: a series per part


def test_cli_checks_the_output_before_anything(tmp_path):
    """``-o /proc/x.exr``: one line, exit 2, before the scene is even read (a missing scene
    would be the error otherwise)."""
    missing = tmp_path / "no_such_scene.toml"
    for out in ("/proc/x.exr", str(tmp_path / "no_dir" / "x.exr"), str(tmp_path)):
        if out == str(tmp_path):
            out += "/"  # a directory in its place
        p = subprocess.run([sys.executable, "-m", "jaxcuts", "render", str(missing), "-o", out, "-q"],
                           capture_output=True, text=True, cwd=ROOT, timeout=120)
        lines = p.stderr.strip().splitlines()
        assert p.returncode == 2 and len(lines) == 1, p.stderr
        assert lines[0].startswith("jaxcuts: error:") and "no_such_scene" not in lines[0], lines[0]
    assert not (tmp_path / "no_dir").exists()


# --------------------------------------------------------------------------------------------
# A real Dask cluster on loopback
# --------------------------------------------------------------------------------------------

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """``dask scheduler`` and two ``dask worker`` processes (one thread each, one core's XLA)."""
    pytest.importorskip("distributed")
    dask = os.path.join(os.path.dirname(sys.executable), "dask")
    if not os.path.exists(dask):
        pytest.skip("the dask command is not installed")
    address = f"tcp://127.0.0.1:{_free_port()}"
    env = dict(os.environ, **_parallel._worker_env())
    log = tmp_path_factory.mktemp("dask")
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", address.rsplit(":", 1)[1],
                               "--no-dashboard"], env=env, stdout=subprocess.DEVNULL,
                              stderr=open(log / "scheduler.log", "w"), start_new_session=True)]
    from distributed import Client

    client = None
    try:
        for i in range(2):
            procs.append(subprocess.Popen([dask, "worker", address, "--nthreads", "1", "--nworkers", "1",
                                           "--no-dashboard", "--name", f"w{i}"], env=env, cwd=ROOT,
                                          stdout=subprocess.DEVNULL, stderr=open(log / f"w{i}.log", "w"),
                                          start_new_session=True))
        t0 = time.time()
        while client is None and time.time() - t0 < 60:
            try:
                client = Client(address, timeout="2s")
            except OSError:
                time.sleep(0.5)
        assert client is not None, "no scheduler"
        client.wait_for_workers(2, timeout=90)
        yield address, client
    finally:
        _parallel.shutdown()
        if client is not None:
            client.close()
        for p in procs[::-1]:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        for p in procs:
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(5)


def test_a_dask_cluster_renders_the_same_image(study, reference, cluster):
    address, _ = cluster
    res = jc.render(study, "spatial", seed=1, scheduler=address, part_points=PART)
    assert res.stats["workers"] == 2
    assert_same(res, reference["spatial"])


def test_a_worker_killed_mid_render_loses_nothing(study, reference, cluster):
    """SIGKILL the worker running a part: Dask runs its parts again elsewhere; the image and every
    count are those of ``workers=1`` (each part's result taken once)."""
    address, client = cluster
    out: dict = {}
    part = 150  # 10 parts or more: the render outlives the kill

    def run():
        try:
            out["res"] = jc.render(study, "lightcuts", seed=1, scheduler=address, part_points=part)
        except BaseException as e:  # pragma: no cover - reported below
            out["err"] = e

    ref = jc.render(study, "lightcuts", seed=1, workers=1, part_points=part)
    pids = client.run(os.getpid)  # worker address -> pid
    t = threading.Thread(target=run)
    t.start()
    victim = None
    t0 = time.time()
    while victim is None and time.time() - t0 < 120 and t.is_alive():
        busy = {w: ks for w, ks in client.processing().items()
                if any(str(k).startswith("jaxcuts-part-") for k in ks)}
        if busy:
            victim = pids[next(iter(busy))]
            os.kill(victim, signal.SIGKILL)
        time.sleep(0.05)
    t.join(300)
    assert victim is not None, "no part was seen running"
    assert "err" not in out, out.get("err")
    res = out["res"]
    assert res.stats["parts"] == ref.stats["parts"] >= 10
    assert_same(res, ref)
    assert json.dumps(counts(res.stats), sort_keys=True) == json.dumps(counts(ref.stats), sort_keys=True)
