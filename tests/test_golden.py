"""Every method's image and counting statistics, bit for bit against values recorded earlier.

A restructuring of the code (new modules, stages, option objects) must not change a single bit of
any result. The references live in `tests/golden/<scene>_<method>.npz`; after a change that is
*meant* to change results, re-record them and say why in the commit:

    JAXCUTS_RECORD_GOLDEN=1 python -m pytest tests/test_golden.py

The comparison is exact where the references were recorded on the same kind of machine and builds
(`_fingerprint`: CPU model and flags, JAX, jaxlib, Embree binding and numpy versions, stored with them):
timings (`*_s`) and strings are not compared, every other number in `stats` is. Elsewhere bits cannot
match (Embree's and XLA's kernels differ between instruction sets, and a ray that grazes an edge moves
a VPL), so the test compares what a researcher would: the image mean within 1 % and the mean cut,
steps and rays within 3 % (measured between an Intel recording and an AMD EPYC run: at most 0.4 % and
1.2 %).
"""

import os
import platform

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
            and not k.startswith(("time_", "param_", "peak_rss_")) and not k.endswith(("_s", "_per_s"))
            and k not in ("workers", "parallel_efficiency")}  # measured, or the same at any worker count


def _fingerprint() -> str:
    """What bit-exact results depend on besides the code: the CPU (model and instruction-set
    flags) and the numeric builds."""
    import hashlib

    import embreex
    import jax
    import jaxlib

    cpu = ""
    try:
        with open("/proc/cpuinfo") as f:
            cpu = "".join(sorted({ln for ln in f if ln.startswith(("model name", "flags"))}))
    except OSError:
        cpu = platform.processor()
    ver = getattr(embreex, "__version__", "")
    text = "|".join([platform.machine(), cpu, jax.__version__, jaxlib.__version__, ver, np.__version__])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


# the statistics compared where the bits cannot be (relative tolerance)
NEAR_STATS = ("cut_size_mean", "search_steps_mean", "shadow_rays_mean")


@pytest.fixture(scope="module", params=["cornell", "study"])
def scene(request, scenes_dir):
    # the VPL bound off and the environment hidden give the images recorded before either existed
    # (docs/design.md §1): a scene file's own bound is turned off here
    return jc.load_scene(os.path.join(scenes_dir, f"{request.param}.toml"), ["light.vpl.min_distance=0"],
                         width=SIZE[0], height=SIZE[1])


@pytest.mark.parametrize("workers", [1, 2])  # a render's parts do not depend on it (docs/design.md §8)
@pytest.mark.parametrize("method", METHODS)
def test_results_are_bit_for_bit_the_recorded_ones(scene, method, workers):
    res = jc.render(scene, method, seed=1, workers=workers, hide_emitters=True)
    path = os.path.join(GOLDEN, f"{scene.name}_{method}.npz")
    nums = _numbers(res.stats)
    maps = {f"map_{k}": np.asarray(v) for k, v in res.maps.items()}
    if RECORD:
        os.makedirs(GOLDEN, exist_ok=True)
        np.savez_compressed(path, image=res.image, stat_keys=np.array(sorted(nums)),
                            stat_values=np.array([float(nums[k]) for k in sorted(nums)]),
                            fingerprint=np.array(_fingerprint()), **maps)
        pytest.skip(f"recorded {path}")
    ref = np.load(path)
    recorded = dict(zip(ref["stat_keys"].tolist(), ref["stat_values"].tolist()))
    assert set(recorded) <= set(nums), set(recorded) - set(nums)
    if "fingerprint" not in ref.files or str(ref["fingerprint"]) != _fingerprint():
        # another machine or build: close, not equal (see the module's docstring)
        mean, want = float(res.image.mean()), float(ref["image"].mean())
        assert abs(mean - want) <= 0.01 * want, (mean, want)
        for k in NEAR_STATS:
            if k in recorded:
                assert abs(float(nums[k]) - recorded[k]) <= 0.03 * recorded[k], (k, nums[k], recorded[k])
        return
    np.testing.assert_array_equal(res.image, ref["image"])
    for key in ref.files:
        if key.startswith("map_"):
            np.testing.assert_array_equal(maps[key], ref[key], err_msg=key)
    assert {k: float(nums[k]) for k in recorded} == recorded
