"""What a new user meets first: the compilation cache of `jc.render` and the output formats of
`jaxcuts render -o` (docs/design.md §6)."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from PIL import Image

import jaxcuts as jc
from conftest import SCENES
from jaxcuts._io import OUTPUT_FORMATS, output_format, read_exr, read_pfm, save_result, write_pfm

# A process that renders a tiny scene and reports how many of its compilations the persistent
# cache answered (JAX's monitoring events) and how many kernels it loaded from, compiled for and
# wrote to jaxcuts' executable store (`jaxcuts._aot`), so a test needs no timing.
RENDER_SCRIPT = textwrap.dedent("""
    import json
    import sys
    import jax

    hits = []
    jax.monitoring.register_event_listener(
        lambda name, **kw: hits.append(name) if name.endswith("cache_hits") else None)
    import jaxcuts as jc

    plane = jc.Mesh([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]], [[0, 1, 2], [0, 2, 3]],
                    material=jc.Diffuse(albedo=(0.8, 0.8, 0.8)))
    scene = jc.Scene(meshes=[plane], lights=jc.Lights.omni([[0, 1, 0], [0.3, 1, 0.2]], [[1, 1, 1], [2, 2, 2]]),
                     camera=jc.Camera(eye=(0, 2, 2), target=(0, 0, 0), up=(0, 1, 0), fov_deg=60.0,
                                      width=8, height=6))
    result = jc.render(scene, "exact")
    assert result.image.max() > 0
    from jaxcuts._aot import COUNTS
    print("counts", json.dumps(dict(COUNTS, cache_hits=len(hits))))
""")


def _render_process(tmp_path, script=RENDER_SCRIPT, args=(), timeout=300, **env):
    """Run `script` in a new process with `$JAXCUTS_CACHE` in `tmp_path`: its printed counts."""
    full = dict(os.environ, JAX_PLATFORMS="cpu", JAXCUTS_CACHE=str(tmp_path / "cache"))
    for key in ("JAXCUTS_COMPILE_CACHE", "JAX_COMPILATION_CACHE_DIR"):
        full.pop(key, None)
    full.update(env)
    r = subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True, env=full,
                       timeout=timeout)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.split("counts")[-1])


def _files(path):
    return sorted(p for p in path.rglob("*") if p.is_file()) if path.exists() else []


def test_render_turns_on_the_compilation_cache_and_a_second_process_uses_it(tmp_path):
    jax_dir, store = tmp_path / "cache" / "jax", tmp_path / "cache" / "kernels"
    first = _render_process(tmp_path)
    assert first["cache_hits"] == 0 and first["loaded"] == 0
    assert first["stored"] == first["compiled"] >= 1
    cached, stored = _files(jax_dir), _files(store)
    assert len(stored) == first["stored"], "the first process left no kernel in $JAXCUTS_CACHE/kernels"
    second = _render_process(tmp_path)
    assert second["loaded"] == first["stored"] and second["compiled"] == 0  # every kernel came back
    assert (second["cache_hits"] > 0) == bool(cached)  # and whatever else JAX compiled, from its cache
    assert _files(jax_dir) == cached and _files(store) == stored  # and had nothing new to write


# A process that renders a shipped scene by each searching method and counts the programs JAX
# lowered (every jit or eager jnp op not yet in this process's memory lowers once, cache or not).
LOWERINGS_SCRIPT = textwrap.dedent("""
    import json
    import sys
    import jax

    lowered = []

    def listen(name, secs, **kw):
        if name.endswith("/jaxpr_to_mlir_module_duration"):
            lowered.append(name)

    jax.monitoring.register_event_duration_secs_listener(listen)
    import jaxcuts as jc

    scene = jc.load_scene(sys.argv[1], width=48, height=36)
    counts = {}
    for method in ("lightcuts", "spatial"):
        n = len(lowered)
        assert jc.render(scene, method, progress=False).image.max() > 0
        counts[method] = len(lowered) - n
    print("counts", json.dumps(counts))
""")


def test_a_second_process_lowers_no_program_at_all(tmp_path):
    """Its kernels come from the executable store, and nothing on a render's path is an eager
    `jnp` program (each would be traced and looked up again in every process)."""
    runs = [_render_process(tmp_path, LOWERINGS_SCRIPT, (os.path.join(SCENES, "study.toml"),), timeout=600)
            for _ in range(2)]
    assert runs[0]["lightcuts"] > 0 and runs[0]["spatial"] > 0  # the first process did lower its kernels
    assert runs[1] == dict(lightcuts=0, spatial=0)


@pytest.mark.parametrize("value", ["0", "off"])
def test_compile_cache_opt_out_leaves_the_cache_untouched(tmp_path, value):
    counts = _render_process(tmp_path, JAXCUTS_COMPILE_CACHE=value)
    assert counts == dict(cache_hits=0, loaded=0, compiled=0, stored=0, rejected=0)
    assert _files(tmp_path / "cache" / "jax") == [] and _files(tmp_path / "cache" / "kernels") == []


def test_a_users_own_jax_cache_directory_is_kept(tmp_path):
    theirs = tmp_path / "theirs"
    # JAX's own threshold (1 s) would skip the tiny kernel: the user's settings are theirs to choose
    _render_process(tmp_path, JAX_COMPILATION_CACHE_DIR=str(theirs), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    assert _files(tmp_path / "cache" / "jax") == [] and _files(tmp_path / "cache" / "kernels") == []
    assert _files(theirs), "the user's JAX cache directory was not used"


# --- output formats ------------------------------------------------------------------------------

def run_cli(*args):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.run([sys.executable, "-m", "jaxcuts", *args], capture_output=True, text=True, env=env,
                          timeout=300)


@pytest.mark.parametrize("name", ["out.txt", "out", "out.jpg", "out.exr.gz"])
def test_bad_output_extension_is_one_line_and_exit_2_before_rendering(tmp_path, name):
    out = tmp_path / name
    r = run_cli("render", os.path.join(SCENES, "cornell.toml"), "-o", str(out))
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    # one line and nothing else: no scene-loading progress, so nothing was loaded or rendered
    assert len(lines) == 1 and lines[0].startswith("jaxcuts: error:"), r.stderr
    assert "unsupported output format" in lines[0] and ".exr" in lines[0]
    assert list(tmp_path.iterdir()) == []


def test_output_format_by_extension():
    for ext in (".exr", ".hdr", ".pfm", ".png"):
        assert output_format(f"a/b{ext}") == ext
        assert output_format(f"a/b{ext.upper()}") == ext
    assert set(OUTPUT_FORMATS) == {".exr", ".hdr", ".pfm", ".png"}
    with pytest.raises(jc.SceneError, match="unsupported output format"):
        output_format("b.tiff")


def test_pfm_round_trip_is_bit_exact_and_top_row_first(tmp_path):
    rng = np.random.default_rng(1)
    img = rng.uniform(0, 50, (5, 7, 3)).astype(np.float32)
    img[0, 0] = (1e6, 0, 3.5)
    write_pfm(tmp_path / "a.pfm", img)
    np.testing.assert_array_equal(read_pfm(tmp_path / "a.pfm"), img)
    raw = (tmp_path / "a.pfm").read_bytes()
    assert raw.startswith(b"PF\n7 5\n-1.0\n")
    last_row_first = np.frombuffer(raw[len(b"PF\n7 5\n-1.0\n"):], "<f4").reshape(5, 7, 3)
    np.testing.assert_array_equal(last_row_first[0], img[-1])  # PFM stores the bottom row first


def test_read_pfm_errors(tmp_path):
    with pytest.raises(jc.SceneError, match="not found"):
        read_pfm(tmp_path / "none.pfm")
    (tmp_path / "bad.pfm").write_bytes(b"P6\n1 1\n255\n\0\0\0")
    with pytest.raises(jc.SceneError, match="magic"):
        read_pfm(tmp_path / "bad.pfm")
    (tmp_path / "short.pfm").write_bytes(b"PF\n2 2\n-1.0\n" + b"\0" * 8)
    with pytest.raises(jc.SceneError, match="truncated"):
        read_pfm(tmp_path / "short.pfm")


@pytest.fixture(scope="module")
def small_result():
    from helpers import plane_scene

    scene = plane_scene(jc.Lights.omni([[0, 2, 0], [0.5, 1.5, 0.2]], [[3, 3, 3], [1, 2, 1]]), size=12)
    return jc.render(scene, method="lightcuts")


def test_save_result_writes_each_format(tmp_path, small_result):
    res = small_result
    exr = save_result(res, tmp_path / "r.exr")
    np.testing.assert_array_equal(read_exr(exr["image"]), res.image)
    assert exr["png"].name == "r.png" and exr["cut_size_png"].name == "r_cutsize.png"

    pfm = save_result(res, tmp_path / "r.pfm", png=False)
    assert set(pfm) == {"image"}
    np.testing.assert_array_equal(read_pfm(pfm["image"]), res.image)

    hdr = save_result(res, tmp_path / "r.hdr", png=False)
    back = jc.read_hdr(hdr["image"])
    peak = res.image.max(axis=2, keepdims=True)
    assert np.all(np.abs(back - res.image) <= peak * 2.0**-7 + 1e-30)  # RGBE: 8-bit shared-exponent mantissa

    png = save_result(res, tmp_path / "p.png")
    assert png["image"].name == "p.png" and "png" not in png  # the image is the preview
    pix = np.asarray(Image.open(png["image"]))
    assert pix.shape == (*res.image.shape[:2], 3) and pix.dtype == np.uint8 and pix.max() > 0
    assert (tmp_path / "p_cutsize.png").exists()


def test_cli_writes_the_format_of_the_extension(tmp_path):
    out = tmp_path / "c.pfm"
    r = run_cli("render", os.path.join(SCENES, "cornell.toml"), "--method", "exact", "--width", "16",
                "--height", "12", "-o", str(out), "--no-png", "-q", "-D", "light.vpl.photons=100")
    assert r.returncode == 0, r.stderr
    img = read_pfm(out)
    assert img.shape == (12, 16, 3) and np.isfinite(img).all() and img.max() > 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.pfm"]
