"""Options as typed, frozen objects, validated once by `render` (docs/design.md §7)."""

import dataclasses

import numpy as np
import pytest

import jaxcuts as jc
from jaxcuts._render import METHODS, get_method, method_options


@pytest.mark.parametrize("method", sorted(METHODS))
def test_every_method_has_a_frozen_options_class_with_the_common_fields(method):
    _, cls = get_method(method)
    opts = method_options(method, error_ratio=0.01, grid_res=12, angle_deg=5.0, seed=2, spp=1)
    assert isinstance(opts, cls) and opts.error_ratio == 0.01 and opts.seed == 2
    with pytest.raises(dataclasses.FrozenInstanceError):
        opts.error_ratio = 0.5


def test_method_specific_options_reach_their_method_and_typos_are_errors():
    opts = method_options("spatial", count_over_split=True, grid_res=7, angle_deg=20.0)
    assert (opts.count_over_split, opts.grid_res, opts.angle_deg) == (True, 7, 20.0)
    assert method_options("reconstruction", block_size=4).block_size == 4
    with pytest.raises(jc.SceneError, match="^grid_rez: not an option of method 'spatial'"):
        method_options("spatial", grid_rez=40)
    with pytest.raises(jc.SceneError, match="^block_size: not an option of method 'lightcuts'"):
        method_options("lightcuts", block_size=4)


@pytest.mark.parametrize("method, kw, field", [
    ("spatial", dict(grid_res=0), "grid_res"),
    ("spatial", dict(angle_deg=-1.0), "angle_deg"),
    ("spatial", dict(count_over_split="yes"), "count_over_split"),
    ("lightcuts", dict(split_fraction=2.0), "split_fraction"),
    ("lightcuts", dict(keep_cuts="yes"), "keep_cuts"),
    ("reconstruction", dict(block_size=0), "block_size"),
    ("coherent", dict(similarity=1.5), "similarity"),
    ("coherent", dict(min_block=0), "min_block"),
])
def test_bad_option_values_name_the_option(method, kw, field):
    with pytest.raises(jc.SceneError, match=f"^{field}: "):
        method_options(method, **kw)


def test_render_rejects_an_unknown_option_before_any_work(scenes_dir):
    import os

    scene = jc.load_scene(os.path.join(scenes_dir, "cornell.toml"), width=8, height=6)
    with pytest.raises(jc.SceneError, match="^treshold_scale: not an option"):
        jc.render(scene, "spatial", treshold_scale=2.0)
    # the spatial search's former options (fixed since, docs/experiments.md) are unknown names too
    for name, value in (("coarsen", "none"), ("waves", 4), ("spread", False),
                        ("split_fraction", 0.5), ("quorum", 0.5), ("local", 3),
                        ("threshold_scale", 2.0), ("sample_share", 0.25), ("prune", True),
                        ("local_budget", 0.0), ("min_cluster", 0)):
        with pytest.raises(jc.SceneError, match=f"^{name}: not an option of method 'spatial'"):
            jc.render(scene, "spatial", **{name: value})
    res = jc.render(scene, "lightcuts", keep_cuts=True)
    # grid_res: the default grid of an 8x6 image (`default_grid_res`), recorded for every method
    assert res.options["keep_cuts"] is True and res.options["grid_res"] == 10 and res.cuts is not None


def test_the_default_grid_follows_the_image(scenes_dir):
    import os

    from jaxcuts._spatial.method import default_grid_res

    # the paper's 40 from 320x240 camera samples up, in proportion below, 10 at 160x120 and under
    assert default_grid_res(640, 480) == default_grid_res(320, 240) == 40
    assert default_grid_res(160, 120, spp=4) == 40 and default_grid_res(240, 180) == 22
    assert default_grid_res(160, 120) == default_grid_res(8, 6) == 10
    # and from 16,384 lights up, in their square root below (the small rooms: 19-20), 10 at 1,024
    assert default_grid_res(640, 480, lights=16384) == default_grid_res(640, 480, lights=10 ** 6) == 40
    assert default_grid_res(640, 480, lights=3656) == 19 and default_grid_res(320, 240, lights=3956) == 20
    assert default_grid_res(640, 480, lights=1024) == default_grid_res(640, 480, lights=768) == 10
    assert default_grid_res(240, 180, lights=4096) == 11  # both rules: 40 * 0.5625 * 0.5
    # a render counts its scene's lights: the Cornell box's 768 take the coarsest grid at 16x12 x
    # 400 samples (the paper's number of samples; one pixel rendered, the grid is the image's)
    scene = jc.load_scene(os.path.join(scenes_dir, "cornell.toml"), width=16, height=12)
    assert len(scene.lights) == 768 and default_grid_res(16, 12, spp=400) == 40
    assert jc.render(scene, "spatial", spp=400, pixels=[0]).options["grid_res"] == 10
    auto = jc.render(scene, "spatial")
    assert auto.options["grid_res"] == 10
    same = jc.render(scene, "spatial", grid_res=10)
    assert np.array_equal(auto.image, same.image)
    paper = jc.render(scene, "spatial", grid_res=40)
    assert paper.options["grid_res"] == 40 and paper.stats["clusters"] > auto.stats["clusters"]
