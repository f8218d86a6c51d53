"""The command line as a user runs it: real subprocesses, real files."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import SCENES
from jaxcuts._io import read_exr


def run_cli(*args, cwd=None):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.run([sys.executable, "-m", "jaxcuts", *args], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=300)


def test_help_lists_the_commands():
    r = run_cli("--help")
    assert r.returncode == 0
    for cmd in ("render", "bench"):
        assert cmd in r.stdout


def test_render_cornell_exact_writes_exr_png_and_stats(tmp_path):
    out = tmp_path / "c.exr"
    stats = tmp_path / "c.json"
    r = run_cli("render", os.path.join(SCENES, "cornell.toml"), "--method", "exact", "--width", "48",
                "--height", "36", "-o", str(out), "--stats", str(stats), "-D", "light.vpl.photons=200")
    assert r.returncode == 0, r.stderr
    rgb, _, header = read_exr(out, with_channels=True)
    assert rgb.shape == (36, 48, 3)
    assert np.all(np.isfinite(rgb)) and rgb.max() > 0
    assert header["jaxcuts:method"] == "exact"
    assert (tmp_path / "c.png").exists()
    s = json.loads(stats.read_text())
    assert s["width"] == 48 and s["method"] == "exact" and s["time_total_s"] > 0
    assert "wrote" in r.stderr


BAD = [
    # (description, TOML text or None for a missing file, extra args, expected text in the message)
    ("missing file", None, [], "not found"),
    ("broken TOML", "[camera\nwidth = 3", [], "line"),
    ("no lights", '[camera]\neye=[0,1,3]\ntarget=[0,0,0]\n[materials.m]\ntype="diffuse"\nalbedo=0.5\n'
                  '[[mesh]]\nshape="plane"\ncenter=[0,0,0]\nsize=[1,1]\nnormal=[0,1,0]\nmaterial="m"\n', [], "light"),
    ("missing mesh file", '[camera]\neye=[0,1,3]\ntarget=[0,0,0]\n[materials.m]\ntype="diffuse"\nalbedo=0.5\n[[mesh]]\nfile="nothere.obj"\nmaterial="m"\n'
                          '[[light]]\ntype="omni"\nposition=[0,1,0]\nintensity=[1,1,1]\n', [], "nothere.obj"),
]


@pytest.mark.parametrize("desc,text,extra,needle", BAD, ids=[b[0] for b in BAD])
def test_bad_scene_gives_one_line_and_exit_2(tmp_path, desc, text, extra, needle):
    path = tmp_path / "bad.toml"
    if text is not None:
        path.write_text(text)
    r = run_cli("render", str(path), "--method", "exact", "-o", str(tmp_path / "x.exr"), *extra)
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("jaxcuts: error:")]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert needle in lines[0] and "bad.toml" in lines[0], lines[0]
    assert not (tmp_path / "x.exr").exists()


@pytest.mark.parametrize("args,needle", [
    (["--method", "nosuch"], "method"),
    (["--error-ratio", "2"], "error_ratio"),
    (["--spp", "0"], "spp"),
    (["--width", "0"], "width"),
    (["-D", "camera.nosuchfield=1"], "nosuchfield"),
])
def test_invalid_parameters_give_one_line_and_exit_2(tmp_path, args, needle):
    r = run_cli("render", os.path.join(SCENES, "cornell.toml"), "-o", str(tmp_path / "x.exr"), *args)
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert needle in lines[0], lines[0]
    assert not (tmp_path / "x.exr").exists()
