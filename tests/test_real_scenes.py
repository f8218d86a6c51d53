"""Scene files that use real assets: `asset:NAME`, OBJ material groups, instances, mesh emitters.

No download: a missing asset must give a one-line error that says `jaxcuts fetch NAME`, and the
asset path is exercised with a tiny wheel fetched offline (see test_fetch.py).
"""

import os

import numpy as np
import pytest

import jaxcuts as jc
from jaxcuts import _fetch
from jaxcuts._loader import load_scene

from test_fetch import _asset, _wheel

SCENES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scenes")

OBJ = """mtllib room.mtl
v 0 0 0
v 4 0 0
v 4 0 4
v 0 0 4
v 1 2 1
v 2 2 1
v 2 2 2
v 1 2 2
usemtl Floor
f 1 3 2
f 1 4 3
usemtl PaperLantern
f 5 6 7
f 5 7 8
"""
MTL = "newmtl Floor\nKd 0.5 0.5 0.5\nKs 0.3 0.3 0.3\nNs 20\nnewmtl PaperLantern\nKd 0.9 0.8 0.6\n"


@pytest.mark.parametrize("name, asset", [("monastery.toml", "monastery"), ("dragon_hall.toml", "dragon"),
                                         ("luxball.toml", "luxball")])
def test_shipped_scenes_say_what_to_fetch(tmp_path, monkeypatch, name, asset):
    monkeypatch.setenv("JAXCUTS_CACHE", str(tmp_path / "empty"))
    with pytest.raises(jc.SceneError) as info:
        load_scene(os.path.join(SCENES, name))
    msg = str(info.value)
    assert "\n" not in msg and name in msg and f"run `jaxcuts fetch {asset}`" in msg


def test_materials_from_file_instances_and_mesh_emitter(tmp_path):
    (tmp_path / "room.obj").write_text(OBJ)
    (tmp_path / "room.mtl").write_text(MTL)
    (tmp_path / "s.toml").write_text('''
[camera]
eye = [2, 1, 8]
target = [2, 1, 2]
width = 8
height = 6
[materials.paper]
type = "diffuse"
albedo = [0.8, 0.7, 0.5]
[[mesh]]
name = "room"
file = "room.obj"
materials = "file"
material_map = { "*lantern*" = "paper" }
instances = [{ translate = [0, 0, 0] }, { translate = [10, 0, 0], rotate_deg = 90 }]
[[light]]
type = "mesh"
mesh = "room"
groups = "Lantern"
radiance = 2.0
count = 64
''')
    scene = load_scene(tmp_path / "s.toml")
    assert len(scene.meshes) == 4 and scene.num_triangles == 8  # 2 groups x 2 instances
    floor = [m for m in scene.meshes if m.group == "Floor"]
    lantern = [m for m in scene.meshes if m.group == "PaperLantern"]
    assert isinstance(floor[0].material, jc.BlinnPhong)  # Ks 0.3: "auto" keeps the lobe
    assert all(m.material == jc.Diffuse((0.8, 0.7, 0.5)) for m in lantern)
    # The second instance is turned 90 degrees about +y and moved by +10 in x.
    np.testing.assert_allclose(lantern[1].vertices.min(axis=0), [11, 2, -2], atol=1e-5)
    # Mesh emitter over both lantern instances: 2 x 1 m^2, sum I = Le A.
    assert len(scene.lights) == 64 and np.all(scene.lights.kind == jc.ORIENTED)
    np.testing.assert_allclose(scene.lights.intensity.astype(float).sum(axis=0), 2.0 * 2.0, rtol=1e-5)
    # Each lantern quad faces down (its winding) and has half of the samples.
    assert np.count_nonzero(scene.lights.position[:, 0] > 5) == 32
    np.testing.assert_allclose(scene.lights.normal[:, 1], -1.0, atol=1e-6)


def test_mesh_light_errors(tmp_path):
    (tmp_path / "room.obj").write_text(OBJ)
    (tmp_path / "room.mtl").write_text(MTL)
    base = '''
[camera]
eye = [2, 1, 8]
target = [2, 1, 2]
[[mesh]]
file = "room.obj"
materials = "file"
[[light]]
type = "mesh"
radiance = 1.0
count = 4
'''
    (tmp_path / "a.toml").write_text(base + 'mesh = 3\n')
    with pytest.raises(jc.SceneError, match=r"a.toml: light.0.mesh: no \[\[mesh\]\] entry 3"):
        load_scene(tmp_path / "a.toml")
    (tmp_path / "b.toml").write_text(base + 'mesh = 0\ngroups = "candle"\n')
    with pytest.raises(jc.SceneError, match=r"b.toml: light.0.groups: 'candle' matches no group .*Floor"):
        load_scene(tmp_path / "b.toml")
    (tmp_path / "c.toml").write_text(base.replace('materials = "file"', 'materials = "file"\nmaterial = "x"')
                                     + 'mesh = 0\n')
    with pytest.raises(jc.SceneError, match="c.toml: mesh.0: give either 'material' or materials"):
        load_scene(tmp_path / "c.toml")


def test_asset_reference_resolves_through_the_cache(tmp_path, monkeypatch):
    links = tmp_path / "wheels"
    _wheel(links)
    monkeypatch.setitem(_fetch.ASSETS, "thing", _asset())
    monkeypatch.setenv("JAXCUTS_CACHE", str(tmp_path / "cache"))
    (tmp_path / "s.toml").write_text('''
[camera]
eye = [0.3, 0.3, 3]
target = [0.3, 0.3, 0]
[materials.grey]
type = "diffuse"
albedo = 0.5
[[mesh]]
file = "asset:thing"
material = "grey"
[[mesh]]
file = "asset:thing/thing.obj"
materials = "file"
[[light]]
type = "omni"
position = [0, 0, 2]
intensity = 1.0
''')
    with pytest.raises(jc.SceneError, match="run `jaxcuts fetch thing`"):
        load_scene(tmp_path / "s.toml")
    _fetch.fetch("thing", progress=False, find_links=links)
    scene = load_scene(tmp_path / "s.toml")
    assert scene.num_triangles == 2
    assert scene.meshes[1].material == jc.Diffuse((0.5, 0.5, 0.5))  # thing.mtl: Kd 0.5
