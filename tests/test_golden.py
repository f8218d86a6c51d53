"""Every method's image and counting statistics, bit for bit against values recorded earlier.

A restructuring of the code (new modules, stages, option objects) must not change a single bit of
any result. The references live in `tests/golden/<scene>_<method>.npz`; after a change that is
*meant* to change results, re-record them and say why in the commit:

    JAXCUTS_RECORD_GOLDEN=1 python -m pytest tests/test_golden.py

The comparison is exact (same machine, same JAX and Embree builds); timings (`*_s`) and strings are not
compared, every other number in `stats` is.
"""

import os

import numpy as np
import pytest

import jaxcuts as jc

GOLDEN = os.path.join(os.path.dirname(os.path.abspath(__file__)), "golden")
RECORD = os.environ.get("JAXCUTS_RECORD_GOLDEN") == "1"
METHODS = ["exact", "lightcuts", "spatial", "reconstruction", "coherent"]
SIZE = (40, 30)


def _numbers(stats: dict) -> dict:
    return {k: v for k, v in stats.items()
            if isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
            and not k.startswith("time_") and not k.startswith("param_") and not k.endswith("_s") and not k.endswith("_per_s")}


@pytest.fixture(scope="module", params=["cornell", "study"])
def scene(request, scenes_dir):
    # the VPL bound off and the environment hidden give the images recorded before either existed
    # (docs/design.md §1): a scene file's own bound is turned off here
    return jc.load_scene(os.path.join(scenes_dir, f"{request.param}.toml"), ["light.vpl.min_distance=0"],
                         width=SIZE[0], height=SIZE[1])


@pytest.mark.parametrize("workers", [1, 2])  # a render's parts do not depend on it (docs/design.md §8)
@pytest.mark.parametrize("method", METHODS)
def test_results_are_bit_for_bit_the_recorded_ones(scene, method, workers):
    res = jc.render(scene, method, seed=1, workers=workers, hide_environment=True)
    path = os.path.join(GOLDEN, f"{scene.name}_{method}.npz")
    nums = _numbers(res.stats)
    maps = {f"map_{k}": np.asarray(v) for k, v in res.maps.items()}
    if RECORD:
        os.makedirs(GOLDEN, exist_ok=True)
        np.savez_compressed(path, image=res.image, stat_keys=np.array(sorted(nums)),
                            stat_values=np.array([float(nums[k]) for k in sorted(nums)]), **maps)
        pytest.skip(f"recorded {path}")
    ref = np.load(path)
    np.testing.assert_array_equal(res.image, ref["image"])
    for key in ref.files:
        if key.startswith("map_"):
            np.testing.assert_array_equal(maps[key], ref[key], err_msg=key)
    recorded = dict(zip(ref["stat_keys"].tolist(), ref["stat_values"].tolist()))
    assert set(recorded) <= set(nums), set(recorded) - set(nums)
    assert {k: float(nums[k]) for k in recorded} == recorded
