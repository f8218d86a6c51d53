"""The tuner: surrogate fit and minimisation on synthetic costs, and a real tune of the cornell box."""

import argparse
import importlib.util
import json
import os

import numpy as np
import pytest

from conftest import SCENES
from jaxcuts import SceneError, load_scene
from jaxcuts import _tune as tu


def _quadratic_cost(box, u0, v0):
    """A synthetic cost with its minimum at unit coordinates (u0, v0), as a function of (g, a)."""
    def cost(g, a):
        u, v = box.to_unit(np.asarray(g, float), np.asarray(a, float))
        du, dv = u - u0, v - v0
        return 100.0 + 40.0 * du ** 2 + 25.0 * dv ** 2 + 10.0 * du * dv
    return cost


def test_box_round_trip():
    box = tu.Box()
    g, a = box.from_unit(np.array([-1.0, 0.0, 1.0]), np.array([-1.0, 0.0, 1.0]))
    np.testing.assert_allclose(g, [10, np.sqrt(10 * 120), 120], rtol=1e-12)
    np.testing.assert_allclose(a, [2, 21, 40], rtol=1e-12)
    u, v = box.to_unit(g, a)
    np.testing.assert_allclose(u, [-1, 0, 1], atol=1e-12)
    np.testing.assert_allclose(v, [-1, 0, 1], atol=1e-12)
    with pytest.raises(ValueError):
        tu.Box(50, 10, 2, 40)


def test_design_points():
    p = tu.design_points("grid3")
    assert p.shape == (9, 2)
    assert set(p[:, 0]) == {10, 35, 120} and set(p[:, 1]) == {2, 21, 40}
    lhs = tu.design_points("lhs", n=8, seed=3)
    assert len(lhs) == 8
    assert np.all((lhs[:, 0] >= 10) & (lhs[:, 0] <= 120) & (lhs[:, 1] >= 2) & (lhs[:, 1] <= 40))
    # Latin: one point per stratum of each coordinate
    u, v = tu.Box().to_unit(lhs[:, 0], lhs[:, 1])
    assert len(set(np.minimum(((u + 1) / 2 * 8).astype(int), 7))) >= 7
    assert len(set(np.minimum(((v + 1) / 2 * 8).astype(int), 7))) == 8
    with pytest.raises(ValueError):
        tu.design_points("sobol")


def test_surrogate_recovers_known_minimum():
    box = tu.Box()
    u0, v0 = 0.25, -0.4
    cost = _quadratic_cost(box, u0, v0)
    pts = tu.design_points("grid3", box=box)
    rng = np.random.default_rng(0)
    c = cost(pts[:, 0], pts[:, 1]) * (1 + 1e-3 * rng.normal(size=len(pts)))
    sur = tu.fit_surrogate(pts[:, 0], pts[:, 1], c, box=box)
    # the fitted quadratic reproduces the true one on a dense grid (the design's rounding moves
    # the points, not the function, so the fit is exact up to the noise)
    gg, aa = box.from_unit(*np.meshgrid(np.linspace(-1, 1, 7), np.linspace(-1, 1, 7)))
    np.testing.assert_allclose(sur(gg, aa), cost(gg, aa), rtol=5e-3)
    g, a, pred = tu.minimise_surrogate(sur)
    gt, at = box.from_unit(u0, v0)
    assert abs(np.log(g / gt)) < 0.03, (g, gt)
    assert abs(a - at) < 0.5, (a, at)
    assert abs(pred - 100.0) < 0.5


def test_surrogate_on_a_step_function_and_at_the_boundary():
    """A cost floored to steps (like a real render's) still gives the minimum's neighbourhood; a
    minimum outside the box ends on its boundary."""
    box = tu.Box()
    smooth = _quadratic_cost(box, -0.2, 0.3)
    step = lambda g, a: np.floor(smooth(g, a) / 2.0) * 2.0  # noqa: E731
    pts = tu.design_points("grid4", box=box)
    sur = tu.fit_surrogate(pts[:, 0], pts[:, 1], step(pts[:, 0], pts[:, 1]), box=box)
    g, a, _ = tu.minimise_surrogate(sur)
    u, v = box.to_unit(g, a)
    assert abs(u + 0.2) < 0.15 and abs(v - 0.3) < 0.15, (u, v)
    outside = _quadratic_cost(box, 1.8, -0.5)
    sur = tu.fit_surrogate(pts[:, 0], pts[:, 1], outside(pts[:, 0], pts[:, 1]), box=box)
    g, a, _ = tu.minimise_surrogate(sur)
    u, v = box.to_unit(g, a)
    assert u > 0.98 and g <= 120.0 + 1e-6, (g, a)


def test_fit_needs_six_points():
    with pytest.raises(ValueError, match="6 points"):
        tu.fit_surrogate([10, 20, 30], [2, 3, 4], [1, 2, 3])


def test_cost_model():
    m = tu.CostModel(step_us=2.0, ray_us=1.0, cluster_us=10.0, pass_us=100.0)
    stats = dict(points=100, search_steps_mean=50.0, shadow_rays=3000, clusters=20, passes=7,
                 initial_passes=3)
    assert m.cost(stats) == pytest.approx((2 * 5000 + 3000 + 200 + 100 * 10) / 100)
    assert tu.CostModel(step_us=2.0, ray_us=1.0, cluster_us=0.0).cost(stats) == pytest.approx(130.0)
    assert tu.COST_MODEL.step_us > 0 and tu.COST_MODEL.ray_us >= 0 and tu.COST_MODEL.cluster_us >= 0
    assert tu.COST_MODEL.pass_us > 0  # each pass has a fixed cost (docs/design.md §4)


def test_cli_rejects_bad_input(tmp_path):
    parser = argparse.ArgumentParser()
    tu.cli_setup(parser)
    with pytest.raises(SceneError):
        tu.cli_main(parser.parse_args([str(tmp_path / "missing.toml")]))
    with pytest.raises(SceneError):
        tu.cli_main(parser.parse_args([os.path.join(SCENES, "cornell.toml"), "--width", "0"]))


@pytest.mark.skipif(importlib.util.find_spec("jaxcuts._spatial") is None
                    or not hasattr(importlib.import_module("jaxcuts._spatial"), "render_spatial"),
                    reason="the spatial method (jaxcuts._spatial.render_spatial) is not available")
def test_tune_cornell_through_the_cli(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    tu.cli_setup(parser)
    out = tmp_path / "tune.json"
    args = parser.parse_args([os.path.join(SCENES, "cornell.toml"), "--width", "20", "--height", "15",
                              "--design", "lhs", "--points", "5", "-o", str(out), "-q"])
    assert tu.cli_main(args) == 0
    printed = json.loads(capsys.readouterr().out)
    saved = json.loads(out.read_text())
    assert printed == saved
    assert 10 <= saved["grid_res"] <= 120 and 2 <= saved["angle_deg"] <= 40
    assert isinstance(saved["grid_res"], int)
    roles = [p["role"] for p in saved["points"]]
    assert roles.count("design") == 5 and roles.count("default") == 1
    # the returned cost was measured by a render, and is never worse than the default's
    measured = {(p["grid_res"], p["angle_deg"]): p["cost"] for p in saved["points"]}
    assert saved["measured_cost"] == pytest.approx(measured[(saved["grid_res"], saved["angle_deg"])])
    assert saved["measured_cost"] <= saved["default"]["cost"] + 1e-9
    assert len(saved["surrogate"]["coefficients"]) == 6


def test_calibrate_cost_model_fits_all_four_weights_over_several_scenes():
    scene = load_scene(os.path.join(SCENES, "cornell.toml"))
    settings = [("lightcuts", 40, 10.0), ("spatial", 4, 10.0), ("spatial", 12, 10.0), ("spatial", 40, 10.0),
                ("spatial", 40, 40.0)]
    model, rows = tu.calibrate_cost_model([(scene, 24, 18), (scene, 32, 24)], settings=settings, repeats=1)
    assert len(rows) == 10 and {(r["width"], r["height"]) for r in rows} == {(24, 18), (32, 24)}
    assert min(model.step_us, model.ray_us, model.cluster_us, model.pass_us) >= 0
    assert all(r["passes"] > 0 and r["seconds"] > 0 for r in rows)
    assert rows[0]["r2"] <= 1.0 and "cornell 24x18" in model.note and "cornell 32x24" in model.note
