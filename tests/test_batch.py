"""Batch runner: sweep expansion, results file, resume after crashes and interrupts, duplicate
protection, failing jobs, Dask LocalCluster, report. Real processes throughout (no mocks)."""

import collections
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from jaxcuts import _batch as B
from jaxcuts import _report as R

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "scenes" / "sweeps" / "smoke.toml"

FACTORY = textwrap.dedent('''
    import time
    import numpy as np
    import jaxcuts as jc

    def tiny(lights=6, sleep=0.0, fail=False, size=12, marker=""):
        """A floor, a small occluder and a few omni lights; `sleep` makes loading slow; `marker`
        is a file created when loading starts (the first time only)."""
        if fail:
            raise RuntimeError("boom: this scene is broken on purpose")
        if marker:
            try:
                open(marker, "x").close()
            except FileExistsError:
                pass
        time.sleep(sleep)
        v = np.array([[-2, 0, -2], [2, 0, -2], [2, 0, 2], [-2, 0, 2]], float)
        f = np.array([[0, 2, 1], [0, 3, 2]])
        rng = np.random.default_rng(lights)
        pos = rng.uniform([-1.5, 1.5, -1.5], [1.5, 2.5, 1.5], (lights, 3))
        cam = jc.Camera(eye=(0, 3, 0.01), target=(0, 0, 0), up=(0, 0, -1), width=size, height=size)
        return jc.Scene([jc.Mesh(v, f, material=jc.Diffuse((0.5, 0.5, 0.5)), name="floor"),
                         jc.Mesh(v * 0.25 + [0, 1, 0], f, material=jc.Diffuse((0.2, 0.3, 0.2)), name="occ")],
                        jc.Lights.omni(pos, np.full((lights, 3), 1.0)), cam, name="tiny")
''')


def make_sweep(tmp_path, body: str, name="sweep.toml") -> Path:
    (tmp_path / "tiny.py").write_text(FACTORY)
    p = tmp_path / name
    p.write_text(textwrap.dedent(body))
    return p


def slow_sweep(tmp_path, n=6, sleep=0.8, marker=""):
    """`n` exact jobs whose scene takes `sleep` s to load (a distinct scene each: no cache hits)."""
    lights = ", ".join(str(4 + i) for i in range(n))
    return make_sweep(tmp_path, f"""
        name = "slow"
        method = "exact"
        [[scenes]]
        factory = "tiny.py:tiny"
        overrides = {{ sleep = {sleep}, marker = "{marker}" }}
        [grid]
        "overrides.lights" = [{lights}]
    """)


def rows_of(out):
    return B.read_results(out)


def assert_each_once(sweep, out, status="ok"):
    ids = [j["job_id"] for j in B.load_sweep(sweep)["jobs"]]
    rows = rows_of(out)
    counts = collections.Counter(r["job_id"] for r in rows)
    assert sorted(counts) == sorted(ids), "every job has a row"
    assert set(counts.values()) == {1}, f"a job was written twice: {counts}"
    if status:
        assert {r["status"] for r in rows} == {status}, [r.get("error") for r in rows]
    # every line of the file is a complete JSON object
    for line in Path(out, B.RESULTS).read_bytes().splitlines():
        json.loads(line)


def runner(sweep, out, *args, module="jaxcuts._batch", **kw):
    cmd = [sys.executable, "-m", module, *([] if module == "jaxcuts._batch" else ["batch"]),
           str(sweep), "--out", str(out), "-q", *args]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def wait_rows(out, n, proc, timeout=60):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if len(rows_of(out)) >= n:
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError(f"no {n} rows after {timeout} s")


def children(pid):
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout.split()
    kids = []
    for c in out:
        try:
            cmd = Path(f"/proc/{c}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if "spawn_main" in cmd and "resource_tracker" not in cmd:
            kids.append(int(c))
    return kids


def alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie counts as dead
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


# ----------------------------------------------------------------------------------------------
# Sweep files
# ----------------------------------------------------------------------------------------------

def test_sweep_expansion_and_stable_ids(tmp_path):
    sweep = make_sweep(tmp_path, """
        resolution = [16, 12]
        accuracy = { pixels = 8 }
        [[scenes]]
        factory = "tiny.py:tiny"
        [grid]
        method = ["exact", "lightcuts", "spatial"]
        grid_res = [10, 20]
        seed = [0, 1]
        [[jobs]]
        method = "spatial"
        angle_deg = 30
    """)
    s = B.load_sweep(sweep)
    by = collections.Counter(j["params"]["method"] for j in s["jobs"])
    # grid_res is nulled for exact and lightcuts, so their 2 grid_res values collapse to one job.
    assert by == {"exact": 2, "lightcuts": 2, "spatial": 5}
    ex = [j for j in s["jobs"] if j["params"]["method"] == "exact"][0]["params"]
    assert ex["error_ratio"] is None and ex["grid_res"] is None and ex["width"] == 16
    assert ex["accuracy"] == {"pixels": 8, "seed": 0}
    explicit = [j for j in s["jobs"] if j["params"].get("angle_deg") == 30.0]
    assert len(explicit) == 1 and explicit[0]["params"]["grid_res"] == 40  # the default, filled in
    # Ids are a pure function of the parameters: stable across loads, unaffected by save_images and
    # by spelling a default out, changed by any parameter.
    again = B.load_sweep(sweep)
    assert [j["job_id"] for j in again["jobs"]] == [j["job_id"] for j in s["jobs"]]
    p = dict(ex)
    assert B.job_id(p) == [j for j in s["jobs"] if j["params"] == ex][0]["job_id"]
    assert B.job_id(dict(p, seed=2)) != B.job_id(p)
    assert len(B.job_id(p)) == 16 and int(B.job_id(p), 16) >= 0
    sweep2 = make_sweep(tmp_path, """
        resolution = [16, 12]
        accuracy = { pixels = 8, seed = 0 }
        save_images = true
        spp = 1
        [[scenes]]
        factory = "tiny.py:tiny"
        [grid]
        method = ["exact"]
        seed = [0, 1]
    """, name="other.toml")
    ids2 = {j["job_id"] for j in B.load_sweep(sweep2)["jobs"]}
    assert ids2 == {j["job_id"] for j in s["jobs"] if j["params"]["method"] == "exact"}


@pytest.mark.parametrize("body, msg", [
    ('method = "exact"\n[[scenes]]\nfactory = "tiny.py:tiny"\n[grid]\nsed = [1]', "grid.sed: unknown key"),
    ('method = "fast"\n[[scenes]]\nfactory = "tiny.py:tiny"', "unknown method 'fast'"),
    ('method = "lightcuts"\nerror_ratio = 2.0\n[[scenes]]\nfactory = "tiny.py:tiny"', "error_ratio"),
    ('method = "exact"', "names no scenes"),
    ('method = "exact"\n[[scenes]]\nfactory = "tiny.py:tiny"\n[[jobs]]\nscene = "nope"', "no scene named 'nope'"),
])
def test_sweep_errors_are_one_line(tmp_path, body, msg):
    sweep = make_sweep(tmp_path, body)
    with pytest.raises(B.SweepError, match=msg) as e:
        B.load_sweep(sweep)
    assert "\n" not in str(e.value) and str(sweep) in str(e.value)



def test_sweep_stages_alone(tmp_path):
    """The stages of `load_sweep`, callable alone: the grid's cartesian product (an override as a
    dimension, scalars as one value), the specs in order (grid, then explicit jobs, each on the
    defaults), and `select_jobs` on a scene override."""
    from jaxcuts._batch import sweep as S

    points = S._grid_points({"method": ["exact", "lightcuts"], "seed": 3,
                             "overrides": {"light": {"n": [1, 2]}}}, "src")
    assert points == [{"method": m, "seed": 3, "overrides": {"light.n": n}}
                      for m in ("exact", "lightcuts") for n in (1, 2)]
    scenes = S._scene_entries([{"factory": "tiny.py:tiny", "name": "a"}, "b.toml"], "src")
    assert [(e["name"], e["kind"]) for e in scenes] == [("a", "factory"), ("b", "toml")]
    raw = {"method": "exact", "defaults": {"spp": 2}, "grid": {"seed": [0, 1]},
           "jobs": [{"scene": "b", "method": "lightcuts"}]}
    specs = S._job_specs(raw, scenes, "src")
    assert [(s["name"], spec["method"], spec.get("seed"), spec["spp"], where) for s, spec, where in specs] == [
        ("a", "exact", 0, 2, "grid"), ("a", "exact", 1, 2, "grid"), ("b", "exact", 0, 2, "grid"),
        ("b", "exact", 1, 2, "grid"), ("b", "lightcuts", None, 2, "jobs[0]")]
    jobs = S._unique_jobs(specs + specs[:1], scenes, "src")  # a duplicate spec is one job
    assert [j["scene_name"] for j in jobs] == ["a", "a", "b", "b", "b"]
    assert len({j["job_id"] for j in jobs}) == 5
    sweep = make_sweep(tmp_path, """
        method = "exact"
        [[scenes]]
        factory = "tiny.py:tiny"
        [grid]
        "overrides.lights" = [3, 5]
    """)
    picked = B.select_jobs(B.load_sweep(sweep)["jobs"], {"overrides.lights": ["5"], "scene": "tiny"})
    assert [j["params"]["overrides"]["lights"] for j in picked] == [5]
    with pytest.raises(B.SweepError, match="unknown key 'nope'"):
        B.select_jobs(jobs, {"nope": 1})


def test_store_keeps_finished_rows(tmp_path):
    """The results store alone: each row written once, a torn last line cut off on the next run,
    only the error rows of the sweep's jobs moved to failed.jsonl on a retry."""
    from jaxcuts._batch import runner, store

    out = tmp_path / "out"
    out.mkdir()
    w = store._ResultsWriter(out, set())
    assert w.append(dict(job_id="a", status="ok", x=float("nan")))
    assert not w.append(dict(job_id="a", status="error"))  # never a job twice
    assert w.append(dict(job_id="b", status="error"))
    assert w.append(dict(job_id="c", status="error"))
    w.close()
    with open(out / B.RESULTS, "ab") as f:
        f.write(b'{"job_id": "d", "sta')  # a torn write
    rows = B.read_results(out)
    assert [r["job_id"] for r in rows] == ["a", "b", "c"] and rows[0]["x"] is None  # strict JSON
    jobs = [dict(job_id=k) for k in "abcd"]
    todo, done = runner._pending_jobs(out, jobs, {"a", "b", "d"}, retry_failed=True)
    assert (out / B.RESULTS).read_bytes().endswith(b"\n")
    assert [j["job_id"] for j in todo] == ["b", "d"] and done == {"a", "c"}  # c is not this sweep's
    assert [json.loads(line)["job_id"] for line in (out / B.FAILED).read_text().splitlines()] == ["b"]
    todo, done = runner._pending_jobs(out, jobs, {"a", "b", "d"}, retry_failed=False)
    assert [j["job_id"] for j in todo] == ["b", "d"]

def test_relative_error_and_pixel_subset():
    y_exact = np.array([1.0, 2.0, 4.0, 0.0, 10.0])
    y = np.array([1.1, 1.8, 4.0, 3.0, 10.5])
    e = B.relative_error(y, y_exact)
    signed = np.array([0.1, -0.1, 0.0, 0.05])
    assert e["pixels"] == 4  # Y_exact = 0 is left out
    np.testing.assert_allclose(e["error_mean"], np.abs(signed).mean(), rtol=1e-12)
    np.testing.assert_allclose(e["error_signed_mean"], signed.mean(), rtol=1e-12)
    np.testing.assert_allclose(e["error_max"], 0.1, rtol=1e-12)
    np.testing.assert_allclose(e["error_p95"], np.percentile(np.abs(signed), 95), rtol=1e-12)
    hit = np.zeros((10, 10), bool)
    hit[2:8, 3:9] = True
    idx = B.accuracy_pixels(hit, 12, 3)
    assert len(idx) == 12 == len(set(idx.tolist())) and hit.ravel()[idx].all()
    assert np.array_equal(idx, B.accuracy_pixels(hit, 12, 3))
    assert len(B.accuracy_pixels(hit, 1000, 0)) == 36


def test_accuracy_reference_path(tmp_path):
    """The reference path of the accuracy figures: exact against its own subset render is exact."""
    import jaxcuts as jc

    make_sweep(tmp_path, "")
    scene = B._call_factory(f"{tmp_path / 'tiny.py'}:tiny", {"lights": 5})
    res = jc.render(scene, "exact", width=16, height=12)
    p = dict(method="pretend", accuracy={"pixels": 20, "seed": 1}, spp=1, seed=0)
    acc = B._accuracy(scene, res, p, "key")
    assert acc["reference"] == "exact" and acc["pixels_sampled"] == 20 and acc["pixels"] > 0
    assert acc["error_max"] < 1e-5
    again = B._accuracy(scene, res, p, "key")
    assert again["reference_cached"] and again["error_max"] == acc["error_max"]


# ----------------------------------------------------------------------------------------------
# Runs in real processes
# ----------------------------------------------------------------------------------------------

def test_failing_job_is_recorded_and_retry(tmp_path):
    sweep = make_sweep(tmp_path, """
        name = "fail"
        method = "exact"
        accuracy = { pixels = 16 }
        [[scenes]]
        factory = "tiny.py:tiny"
        [[scenes]]
        factory = "tiny.py:tiny"
        name = "broken"
        overrides = { fail = true }
        [grid]
        "overrides.lights" = [3, 5]
    """)
    out = tmp_path / "out"
    s = B.run_sweep(sweep, out, workers=1, engine="local", progress=False)
    assert (s["ok"], s["failed"], s["remaining"], s["interrupted"]) == (2, 2, 0, None)
    rows = rows_of(out)
    assert_each_once(sweep, out, status=None)
    bad = [r for r in rows if r["status"] == "error"]
    assert len(bad) == 2 and all(r["scene_name"] == "broken" for r in bad)
    assert all(r["error"].startswith("RuntimeError: boom") and "tiny.py" in r["traceback"] for r in bad)
    good = [r for r in rows if r["status"] == "ok"]
    for r in good:
        assert r["stats"]["cut_size_mean"] == r["params"]["overrides"]["lights"]  # exact: every light
        assert r["accuracy"]["error_max"] == 0.0 and r["jaxcuts_version"]
        assert r["pid"] != os.getpid()  # ran in a worker process
    # A rerun skips finished jobs, failed ones included.
    s2 = B.run_sweep(sweep, out, workers=1, engine="local", progress=False)
    assert (s2["submitted"], s2["already_done"]) == (0, 4) and len(rows_of(out)) == 4
    # --retry-failed reruns them; the old rows move to failed.jsonl; still one row per job.
    s3 = B.run_sweep(sweep, out, engine="inline", progress=False, retry_failed=True)
    assert (s3["submitted"], s3["failed"]) == (2, 2)
    assert_each_once(sweep, out, status=None)
    assert len(B.read_results(out, repair=False)) == 4
    assert len((out / B.FAILED).read_text().splitlines()) == 2


def test_lock_and_duplicate_protection(tmp_path):
    sweep = make_sweep(tmp_path, """
        method = "exact"
        [[scenes]]
        factory = "tiny.py:tiny"
        [grid]
        seed = [0, 1, 2]
    """)
    out = tmp_path / "out"
    out.mkdir()
    # Another process holds the directory: a second run refuses (exit status 1, one line).
    # (an independent holder: a bare flock on DIR/.lock, the protocol the runner documents)
    holder = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import fcntl, os, time
        fd = os.open({str(out / B.LOCK)!r}, os.O_RDWR | os.O_CREAT)
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.write(fd, str(os.getpid()).encode()); print("locked", flush=True); time.sleep(60)
    """)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(B.BatchLockedError, match=f"pid {holder.pid}"):
            B.run_sweep(sweep, out, engine="inline", progress=False)
        p = runner(sweep, out)
        _, err = p.communicate(timeout=60)
        assert p.returncode == 1 and "another jaxcuts batch run" in err and "Traceback" not in err
    finally:
        holder.kill()
        holder.wait()
    assert not (out / B.RESULTS).exists() or rows_of(out) == []
    # The holder was SIGKILLed: the kernel released its lock. A truncated last line (a torn write)
    # is cut off; rows already present are not rerun nor written again.
    jobs = B.load_sweep(sweep)["jobs"]
    first = B.run_job(dict(jobs[0], target=f"{tmp_path / 'tiny.py'}:tiny", kind="factory"))["row"]
    (out / B.RESULTS).write_text(json.dumps(first) + "\n" + '{"job_id": "' + jobs[1]["job_id"] + '", "sta')
    s = B.run_sweep(sweep, out, engine="inline", progress=False)
    assert (s["already_done"], s["submitted"], s["ok"]) == (1, 2, 2)
    assert_each_once(sweep, out)
    assert rows_of(out)[0]["pid"] == first["pid"]  # the old row is kept as it was


def test_resume_after_runner_sigkill(tmp_path):
    """Kill the runner with SIGKILL mid-run; its workers exit; a rerun completes each job once."""
    sweep = slow_sweep(tmp_path, n=5, sleep=0.5)
    out = tmp_path / "out"
    p = runner(sweep, out, "--workers", "2")
    wait_rows(out, 2, p)
    kids = children(p.pid)
    p.kill()
    p.wait()
    n_killed = len(rows_of(out))
    assert 2 <= n_killed < 5
    t0 = time.time()
    while any(alive(k) for k in kids) and time.time() - t0 < 10:
        time.sleep(0.1)
    assert kids and not any(alive(k) for k in kids), "orphaned workers must exit"
    s = B.run_sweep(sweep, out, engine="inline", progress=False)  # the rerun's engine is irrelevant
    assert s["already_done"] == n_killed and s["ok"] == 5 - n_killed
    assert_each_once(sweep, out)


def test_worker_killed_mid_job_is_resubmitted(tmp_path):
    marker = tmp_path / "loading"
    sweep = slow_sweep(tmp_path, n=2, sleep=1.5, marker=marker)
    out = tmp_path / "out"
    p = runner(sweep, out, "--workers", "1")
    t0 = time.time()
    while not marker.exists() and time.time() - t0 < 60:
        assert p.poll() is None, p.communicate()
        time.sleep(0.02)
    (victim,) = children(p.pid)  # it is loading the first job's scene (a 1.5 s sleep) now
    os.kill(victim, signal.SIGKILL)
    _, err = p.communicate(timeout=90)
    assert p.returncode == 0, err
    assert_each_once(sweep, out)
    crashed = [r for r in rows_of(out) if r.get("worker_crashes")]
    assert len(crashed) == 1 and crashed[0]["pid"] != victim


def test_sigint_then_rerun(tmp_path):
    """Ctrl-C (SIGINT to the whole process group, like a terminal) after a few seconds: exit 130
    with one line and no traceback; a rerun ends with every job's row exactly once."""
    sweep = slow_sweep(tmp_path, n=6, sleep=2.0)  # a wide window for the signal on a loaded machine
    out = tmp_path / "out"
    p = runner(sweep, out, "--workers", "2", start_new_session=True)
    wait_rows(out, 2, p)
    os.killpg(p.pid, signal.SIGINT)
    _, err = p.communicate(timeout=30)
    assert p.returncode == 130, err
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "interrupted (SIGINT)" in lines[0] and "run the same command again" in lines[0]
    done = len(rows_of(out))
    assert 2 <= done < 6
    s = B.run_sweep(sweep, out, engine="inline", progress=False)
    assert (s["already_done"], s["ok"]) == (done, 6 - done)
    assert_each_once(sweep, out)


def _dask_smoke(tmp_path, only):
    pytest.importorskip("distributed")
    out = tmp_path / "out"
    s = B.run_sweep(SMOKE, out, workers=2, engine="dask", progress=False, only=only)
    assert s["interrupted"] is None and s["remaining"] == 0 and s["engine"] == "dask"
    ids = [j["job_id"] for j in B.select_jobs(B.load_sweep(SMOKE)["jobs"], only)]
    rows = rows_of(out)
    assert sorted(r["job_id"] for r in rows) == sorted(ids)  # each selected job exactly once
    exact = [r for r in rows if r["method"] == "exact"]
    assert exact and all(r["status"] == "ok" for r in exact)
    assert len({r["pid"] for r in rows if r.get("pid")}) == 2, "both workers took jobs"
    assert all((out / r["images"]["exr"]).is_file() for r in exact)
    for r in rows:
        if r["status"] == "ok" and r["method"] == "lightcuts":
            # The criterion bounds each cluster at 2 %: the per-pixel error stays within a few %.
            assert r["accuracy"]["error_mean"] < 0.05 and r["stats"]["cut_size_mean"] < r["stats"]["lights"]
    text = R.report(out)
    assert (out / "report.md").read_text() == text and (out / "report.png").stat().st_size > 1000
    assert "| cornell | exact |" in text
    return rows


@pytest.mark.skipif(not SMOKE.exists(), reason="scenes/sweeps/smoke.toml missing")
def test_dask_local_cluster_runs_smoke_sweep(tmp_path):
    """The smoke sweep's exact jobs (cheap to compile) on a real 2-process LocalCluster."""
    rows = _dask_smoke(tmp_path, {"method": ["exact"]})
    assert len(rows) == 2  # 2 seeds


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("JAXCUTS_SLOW_TESTS"), reason="set JAXCUTS_SLOW_TESTS=1 (minutes on a cold cache)")
@pytest.mark.skipif(not SMOKE.exists(), reason="scenes/sweeps/smoke.toml missing")
def test_dask_local_cluster_runs_whole_smoke_sweep(tmp_path):
    """Every method of the smoke sweep (slow on a cold compilation cache)."""
    _dask_smoke(tmp_path, None)


# ----------------------------------------------------------------------------------------------
# Report
# ----------------------------------------------------------------------------------------------

def _row(method, seed, steps, time_s, cut, err=None, status="ok", **params):
    p = dict(scene="s.toml", overrides={}, method=method, error_ratio=0.02, max_cut=1000,
             grid_res=40 if method == "spatial" else None, angle_deg=10.0 if method == "spatial" else None,
             seed=seed, spp=1, width=64, height=48, options={}, accuracy=None)
    p.update(params)
    return dict(job_id=B.job_id(p), status=status, scene_name="s", method=method, params=p,
                stats=dict(search_steps_mean=steps, time_total_s=time_s, cut_size_mean=cut) if status == "ok" else None,
                accuracy=None if err is None else dict(error_mean=err, error_p95=2 * err, error_signed_mean=0.0),
                error=None if status == "ok" else "ValueError: nope", jaxcuts_version="0.1.0")


def test_report_ratios_against_lightcuts():
    rows = [_row("lightcuts", 0, 200.0, 10.0, 100.0, 0.015), _row("lightcuts", 1, 190.0, 12.0, 98.0, 0.017),
            _row("lightcuts", 2, 210.0, 11.0, 99.0, 0.016),
            _row("spatial", 0, 130.0, 8.0, 101.0), _row("spatial", 1, 140.0, 9.0, 103.0),
            _row("spatial", 2, 0, 0, 0, status="error"),
            _row("spatial", 0, 100.0, 5.0, 110.0, grid_res=20),
            _row("lightcuts", 0, 400.0, 20.0, 150.0, error_ratio=0.01)]
    groups = {(g["method"], g["params"]["grid_res"], g["params"]["error_ratio"]): g for g in R.summarise(rows)}
    lc = groups[("lightcuts", None, 0.02)]
    assert (lc["jobs"], lc["steps"], lc["time_s"], lc["error_mean"]) == (3, 200.0, 11.0, 0.016)
    sp = groups[("spatial", 40, 0.02)]
    assert (sp["jobs"], sp["ok"], sp["failed"], sp["steps"], sp["time_s"]) == (3, 2, 1, 135.0, 8.5)
    np.testing.assert_allclose(sp["steps_ratio"], 200 / 135, rtol=1e-12)   # c/d
    np.testing.assert_allclose(sp["steps_saved"], (200 - 135) / 135, rtol=1e-12)  # (c-d)/d
    np.testing.assert_allclose(sp["time_ratio"], 11 / 8.5, rtol=1e-12)    # a/b
    np.testing.assert_allclose(sp["speed_up"], (11 - 8.5) / 8.5, rtol=1e-12)
    np.testing.assert_allclose(groups[("spatial", 20, 0.02)]["steps_ratio"], 2.0, rtol=1e-12)
    assert "steps_ratio" not in groups[("lightcuts", None, 0.01)]  # no ratio against itself
    text = R.markdown(rows)
    assert "| s | spatial | er=0.02 grid=40 | 3 | 1 |" in text and "+48.1%" in text
    assert "ValueError: nope" in text
