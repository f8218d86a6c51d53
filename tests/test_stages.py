"""The render's stage breakdown, and the spatial method's results independent of the threads."""

import numpy as np
import pytest

import jaxcuts as jc


@pytest.fixture(scope="module")
def cornell(scenes_dir):
    import os

    return jc.load_scene(os.path.join(scenes_dir, "cornell.toml"), width=96, height=72)


@pytest.mark.parametrize("method", ["lightcuts", "spatial", "exact"])
def test_named_stages_add_up_to_the_total(cornell, method):
    kw = dict(pixels=np.arange(0, 96 * 72, 7)) if method == "exact" else {}
    jc.render(cornell, method, **kw)  # compile
    st = jc.render(cornell, method, **kw).stats
    stages = st["stages"].split(",")
    assert "time_camera_s" in stages and "time_image_s" in stages
    assert "time_search_s" in stages or method == "exact"
    if method == "spatial":
        assert {"time_initial_cuts_s", "time_coarsen_s", "time_clustering_s"} <= set(stages)
    assert all(st[k] >= 0 for k in stages)
    named = sum(st[k] for k in stages)
    assert 0.95 * st["time_total_s"] <= named <= st["time_total_s"] * 1.001 + 1e-6, (named, st)
    np.testing.assert_allclose(st["time_other_s"], st["time_total_s"] - named, atol=1e-6)
    # a default render counts no diagnostic
    assert "time_over_split_s" not in st and "over_split_mean" not in st


def test_spatial_is_bit_for_bit_the_same_on_one_or_two_threads(cornell, monkeypatch):
    monkeypatch.setenv("JAXCUTS_THREADS", "1")
    one = jc.render(cornell, "spatial", seed=3, grid_res=12)
    monkeypatch.setenv("JAXCUTS_THREADS", "2")
    two = jc.render(cornell, "spatial", seed=3, grid_res=12)
    again = jc.render(cornell, "spatial", seed=3, grid_res=12)
    np.testing.assert_array_equal(one.image, two.image)
    np.testing.assert_array_equal(two.image, again.image)
    for key in ("cut_size", "search_steps"):
        np.testing.assert_array_equal(one.maps[key], two.maps[key])
    assert one.stats["fallback_points"] == two.stats["fallback_points"] > 0


def test_bench_ablate_measures_variants_side_by_side(tmp_path, scenes_dir, capsys):
    import json
    import os

    from jaxcuts.bench.ablate import main, parse_variant

    assert parse_variant("os:count_over_split=false,grid_res=20,angle_deg=15.5") == (
        "os", dict(count_over_split=False, grid_res=20, angle_deg=15.5))
    assert parse_variant("default") == ("default", {})
    with pytest.raises(SystemExit, match="key=value"):
        parse_variant("bad:grid_res")
    out = tmp_path / "ablate.json"
    assert main(["--scenes", os.path.join(scenes_dir, "cornell.toml"), "--width", "48", "--height", "36",
                 "--repeats", "1", "--pixels", "50", "--variants", "default", "g8:grid_res=8",
                 "--stages", "--out", str(out)]) == 0
    table = capsys.readouterr().out.split("| scene | size | variant | search s |")[-1]
    assert len([line for line in table.splitlines() if line.startswith("| cornell |")]) == 3  # --stages
    rows = json.loads(out.read_text())["rows"]
    assert [r["variant"] for r in rows] == ["lightcuts", "default", "g8"]
    assert rows[0]["a_over_b"] == 1.0 and all(r["time_s"] > 0 and len(r["times"]) == 1 for r in rows)
    assert all(0 <= r["err"] < 0.05 for r in rows)
    assert rows[2]["options"] == {"grid_res": 8}
    assert rows[2]["clusters"] < rows[1]["clusters"]  # the variant's option reached the render
    for r in rows:  # the stage medians add up to no more than the render's total
        st = r["stages"]
        assert 0 < st["time_search_s"] and st["time_search_s"] + st["time_visibility_s"] <= st["time_total_s"]
