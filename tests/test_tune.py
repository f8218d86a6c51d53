"""The tuner: the probe's counts against the renders', the cost model's fit, `jc.tune` and its CLI."""

import argparse
import dataclasses
import json
import os

import numpy as np
import pytest

import jaxcuts as jc
from conftest import SCENES
from jaxcuts import SceneError, load_scene
from jaxcuts import _tune as tu
from jaxcuts._config import env_threads
from jaxcuts._embree import LightVisibility, tracer_for
from jaxcuts._spatial.probe import probe, setting_counts
from jaxcuts._tree import tree_for

SETTINGS = [(10, 2.0), (19, 21.0), (40, 10.0), (120, 40.0)]


def _problem(name, w, h):
    scene = load_scene(os.path.join(SCENES, f"{name}.toml"), width=w, height=h)
    points, _ = tu._points(scene)
    tree = tree_for(scene, 0)
    return scene, points, (tree, scene.lights, points, scene.material_table,
                           LightVisibility(tracer_for(scene), scene.lights), scene.bbox)


@pytest.fixture(scope="module")
def study():
    return _problem("study", 48, 36)


def test_probe_with_every_point_an_anchor_counts_the_renders_exactly(study):
    """Every point an anchor, every later point searched: the probe's steps, rays and counts are
    each render's, at every setting (so the sampled probe estimates exactly what a render does)."""
    scene, points, pb = study
    n = len(points)
    res = probe(*pb, SETTINGS, budget=10 ** 9, later=None, lc_points=n, anchors=np.arange(n))
    searched = 0
    for s in res.settings:
        r = jc.render(scene, "spatial", grid_res=s.grid_res, angle_deg=s.angle_deg)
        assert s.points == r.stats["points"] == n
        assert s.steps == pytest.approx(r.stats["search_steps_mean"], rel=1e-12)
        assert s.rays == pytest.approx(r.stats["shadow_rays"] / n, rel=1e-12)
        assert s.fallback == r.stats["fallback_points"]
        exact = setting_counts(points, scene.material_table, scene.bbox, s.grid_res, s.angle_deg)
        assert (s.clusters, s.samples, s.later, s.fallback) == (exact["clusters"], exact["samples"],
                                                                 exact["later"], exact["fallback"])
        assert s.samples + s.later + s.fallback == n
        searched += s.clusters > 0
    assert searched >= 3  # the settings exercise the clusters' path, not only the fallback
    lc = jc.render(scene, "lightcuts")
    assert res.lightcuts_steps == pytest.approx(lc.stats["search_steps_mean"], rel=1e-12)
    assert res.lightcuts_rays == pytest.approx(lc.stats["shadow_rays"] / n, rel=1e-12)


def test_probe_on_samples_estimates_the_renders_work(study):
    """The default probe searches a fraction of the points and still lands within a few per cent
    of each render's steps and rays a point."""
    scene, points, pb = _problem("cornell", 96, 72)
    res = probe(*pb, SETTINGS)
    assert res.stats["points_searched"] < 0.6 * len(points) * len(SETTINGS)
    for s in res.settings:
        r = jc.render(scene, "spatial", grid_res=s.grid_res, angle_deg=s.angle_deg)
        assert s.steps == pytest.approx(r.stats["search_steps_mean"], rel=0.06)
        assert s.rays == pytest.approx(r.stats["shadow_rays"] / len(points), rel=0.06)
        assert s.anchors >= 100
    lc = jc.render(scene, "lightcuts")
    assert res.lightcuts_steps == pytest.approx(lc.stats["search_steps_mean"], rel=0.06)


def test_design_points():
    p = tu.design_points("grid5")
    assert p.shape == (25, 2)
    assert sorted(set(p[:, 0])) == [10, 19, 35, 64, 120] and sorted(set(p[:, 1])) == [2, 11.5, 21, 30.5, 40]
    assert tu.design_points("grid3").shape == (9, 2)
    for bad in ("sobol", "grid1", "gridx"):
        with pytest.raises(ValueError):
            tu.design_points(bad)
    with pytest.raises(ValueError):
        tu.Box(50, 10, 2, 40)


def test_cost_model_prices_the_counts():
    m = tu.CostModel(step_us=2.0, lightcuts_step_us=3.0, ray_us=1.0, cluster_us=10.0, later_us=3.0,
                     point_us=0.5, base_us=0.25)
    c = argparse.Namespace(points=100, steps=50.0, rays=30.0, clusters=20, later=40)
    assert m.spatial(c) == pytest.approx(1e-6 * (100 * (100 + 30 + 0.5 + 0.25) + 200 + 120))
    assert m.lightcuts(100, 50.0, 30.0) == pytest.approx(1e-6 * 100 * (150 + 30 + 0.25))
    assert min(dataclasses.astuple(tu.COST_MODEL)[:7]) >= 0 and tu.COST_MODEL.step_us > 0


def test_calibration_recovers_known_prices():
    """Rows made from known prices, each scene at its own speed (every price of it scaled alike):
    the fit (optimistix, non-negative prices) returns the prices and the speeds' ratios."""
    rng = np.random.default_rng(1)
    true = np.array([0.2, 0.25, 0.5, 60.0, 2.0, 4.0, 8.0])
    rows = []
    speeds = {"a 10x10": 0.8, "b 10x10": 1.0, "c 10x10": 1.6}
    for scene, speed in speeds.items():
        for i in range(12):
            spatial = i > 0
            p = int(rng.integers(20_000, 80_000))
            steps = p * rng.uniform(100, 400)
            row = dict(scene=scene, points=p, steps=steps if spatial else 0.0,
                       lightcuts_steps=0.0 if spatial else steps, rays=p * rng.uniform(80, 200),
                       clusters=int(rng.integers(100, 20_000)) if spatial else 0,
                       later=int(p * rng.uniform(0.3, 0.9)) if spatial else 0,
                       spatial_points=p if spatial else 0)
            x = np.array([row[k] for k in tu.COLUMNS]) * 1e-6
            rows.append(dict(row, seconds=float(speed * (x @ true))))
    model, report = tu.calibrate_cost_model(rows)
    got = np.array([model.step_us, model.lightcuts_step_us, model.ray_us, model.cluster_us, model.later_us,
                    model.point_us, model.base_us])
    scale = got[0] / true[0]  # the speeds' mean is the fit's unit
    np.testing.assert_allclose(got / scale, true, rtol=2e-2)
    s = report["speeds"]
    assert s["c 10x10"] / s["a 10x10"] == pytest.approx(2.0, rel=2e-2)
    assert report["time_error_max"] < 1e-2 and report["rows"] == 36


def test_tune_ranks_every_candidate_and_names_a_method():
    scene = load_scene(os.path.join(SCENES, "cornell.toml"))
    res = jc.tune(scene, width=64, height=48)
    assert isinstance(res, tu.TuneResult)
    assert len(res.settings) == 26  # the 5x5 grid and the defaults
    assert (res.grid_res, res.angle_deg) in [(s["grid_res"], s["angle_deg"]) for s in res.settings]
    assert res.predicted_seconds == min(s["predicted_seconds"] for s in res.settings)
    assert res.method in ("spatial", "lightcuts")
    assert (res.method == "spatial") == (res.predicted_seconds < (1 - tu.MARGIN) * res.lightcuts_seconds)
    # a machine where the spatial method's own stages cost a lot: Lightcuts, the best setting kept
    dear = dataclasses.replace(tu.COST_MODEL, point_us=1e4)
    slow = jc.tune(scene, width=64, height=48, cost_model=dear)
    assert slow.method == "lightcuts" and (slow.grid_res, slow.angle_deg) == (res.grid_res, res.angle_deg)
    # where steps are all that cost, the setting with the fewest estimated steps wins
    steps_only = tu.CostModel(step_us=1.0, lightcuts_step_us=1.0, ray_us=0.0, cluster_us=0.0, later_us=0.0,
                             point_us=0.0, base_us=0.0)
    fewest = jc.tune(scene, width=64, height=48, cost_model=steps_only)
    assert fewest.grid_res == min(fewest.settings, key=lambda s: s["steps"])["grid_res"]
    assert json.loads(json.dumps(res.to_dict()))["method"] == res.method


def test_tune_and_calibrate_through_the_cli(tmp_path, capsys, monkeypatch):
    """``jaxcuts bench tune`` measures a (2x2) grid; ``jaxcuts tune --calibrate`` fits this
    machine's model to it and keeps it; ``jaxcuts tune SCENE`` then uses it."""
    from jaxcuts.bench import tune as bench_tune

    monkeypatch.setenv("JAXCUTS_CACHE", str(tmp_path / "cache"))
    assert tu.machine_cost_model(1) is tu.COST_MODEL and tu.machine_cost_model(2) is tu.COST_MODEL_THREADED
    bench = tmp_path / "bench.json"
    assert bench_tune.main(["--scenes", "cornell", "--width", "32", "--height", "24", "--levels", "2",
                            "--repeats", "1", "--no-tuner", "--out", str(bench)]) == 0
    capsys.readouterr()
    parser = argparse.ArgumentParser()
    tu.cli_setup(parser)
    assert tu.cli_main(parser.parse_args(["--calibrate", str(bench), "-q"])) == 0
    fitted = json.loads(capsys.readouterr().out)
    assert json.loads(bench.read_text())["threads"] == env_threads()
    assert tu.cost_model_path().exists() and fitted["note"].startswith("fitted to 6 renders")
    assert tu.cost_model_path().name == f"cost_model_{env_threads()}.json"
    assert tu.machine_cost_model().step_us == pytest.approx(fitted["step_us"])
    out = tmp_path / "tune.json"
    args = parser.parse_args([os.path.join(SCENES, "cornell.toml"), "--width", "24", "--height", "18",
                              "--levels", "2", "-o", str(out), "-q"])
    assert tu.cli_main(args) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(out.read_text())
    assert printed["cost_model"]["step_us"] == pytest.approx(fitted["step_us"])
    assert len(printed["settings"]) == 5 and printed["method"] in ("spatial", "lightcuts")


def test_cli_rejects_bad_input(tmp_path):
    parser = argparse.ArgumentParser()
    tu.cli_setup(parser)
    cornell = os.path.join(SCENES, "cornell.toml")
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    other = tmp_path / "other.json"
    other.write_text(json.dumps(dict(grids={}, threads=env_threads() + 1)))
    same = tmp_path / "same.json"
    same.write_text(json.dumps(dict(grids={}, threads=env_threads())))
    for argv, match in (([str(tmp_path / "missing.toml")], "no such scene"),
                        ([cornell, "--width", "0"], "--width"),
                        ([cornell, "--levels", "1"], "grid needs at least 2"),
                        ([cornell, "--spp", "0"], "--spp"),
                        ([], "give a scene"),
                        (["--calibrate", str(bad)], "not a `jaxcuts bench tune` result"),
                        (["--calibrate", str(same), str(other)], "threads a render")):
        with pytest.raises(SceneError, match=match):
            tu.cli_main(parser.parse_args(argv))
    with pytest.raises(SceneError, match="spp"):
        tu.tune(load_scene(cornell), width=8, height=6, spp=0)
