"""OBJ + MTL material groups to jaxcuts meshes, group selection, and mesh emitters."""

import numpy as np
import pytest
from PIL import Image

import jaxcuts as jc
from jaxcuts._assets import (find_groups, load_mesh_file, mesh_emitter, mtl_material,
                             transform_matrix)

MTL = """\
newmtl wood
Kd 0.6 0.3 0.1
Ks 0 0 0
Ns 10
illum 2
newmtl metal
Kd 0.2 0.2 0.2
Ks 0.6 0.5 0.4
Ns 50
illum 2
newmtl hot
Kd 2.0 0.5 0.5
illum 1
newmtl blender_default
Kd 0.64 0.64 0.64
Ks 0.5 0.5 0.5
Ns 96.078431
newmtl tex
Kd 1.0 0.5 1.0
map_Kd tex.png
newmtl PaperLantern
Kd 0.9 0.8 0.6
Ke 5 4 2
"""


def _write_obj(folder):
    """Six unit squares (two triangles each) in the x-z plane, one per material, shifted along x."""
    lines = ["mtllib scene.mtl"]
    names = ["wood", "metal", "hot", "blender_default", "tex", "PaperLantern"]
    for i, _ in enumerate(names):
        x = 2.0 * i
        lines += [f"v {x} 0 0", f"v {x + 1} 0 0", f"v {x + 1} 0 1", f"v {x} 0 1"]
    lines += ["vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1"]
    for i, name in enumerate(names):
        a = 4 * i + 1
        lines += [f"usemtl {name}", f"f {a}/1 {a + 2}/3 {a + 1}/2", f"f {a}/1 {a + 3}/4 {a + 2}/3"]
    (folder / "scene.obj").write_text("\n".join(lines) + "\n")
    (folder / "scene.mtl").write_text(MTL)
    # A 2x2 texture: sRGB 255 and 0 in red, 128 everywhere in green, 255 in blue.
    texels = np.array([[[255, 128, 255], [0, 128, 255]], [[255, 128, 255], [0, 128, 255]]], np.uint8)
    Image.fromarray(texels).save(folder / "tex.png")
    return folder / "scene.obj"


def _by_group(meshes):
    return {m.group: m for m in meshes}


def test_mtl_groups_map_to_materials(tmp_path):
    meshes = load_mesh_file(_write_obj(tmp_path))
    groups = _by_group(meshes)
    assert [m.group for m in meshes] == ["wood", "metal", "hot", "blender_default", "tex", "PaperLantern"]
    assert all(len(m.faces) == 2 and len(m.vertices) == 4 for m in meshes)
    # Ks = 0: diffuse with Kd.
    assert groups["wood"].material == jc.Diffuse((0.6, 0.3, 0.1))
    # Significant Ks: Blinn-Phong with Kd, Ks, Ns (sum 0.2 + 0.6 <= 0.95: not rescaled).
    m = groups["metal"].material
    assert isinstance(m, jc.BlinnPhong)
    np.testing.assert_allclose(m.albedo, (0.2, 0.2, 0.2), rtol=1e-6)
    np.testing.assert_allclose(m.specular, (0.6, 0.5, 0.4), rtol=1e-6)
    assert m.exponent == pytest.approx(50.0)
    # Kd above 1 is clipped to 0.95; illum 1 has no highlight.
    np.testing.assert_allclose(groups["hot"].material.albedo, (0.95, 0.5, 0.5), rtol=1e-6)
    # Blender's default (0.64 + 0.5 > 0.95) is scaled to albedo + specular = 0.95.
    b = groups["blender_default"].material
    np.testing.assert_allclose(np.add(b.albedo, b.specular), 0.95, rtol=1e-6)
    np.testing.assert_allclose(np.divide(b.albedo, b.specular), 0.64 / 0.5, rtol=1e-6)
    # Texture: Kd times the texture's mean linear colour (sRGB decoded).
    lin128 = ((128 / 255 + 0.055) / 1.055) ** 2.4
    np.testing.assert_allclose(groups["tex"].material.albedo, (0.5, 0.5 * lin128, 0.95), rtol=1e-5)
    assert groups["tex"].mtl["texture"] is True
    # Emission is kept as data for the scene.
    np.testing.assert_allclose(groups["PaperLantern"].mtl["ke"], (5, 4, 2))
    assert groups["wood"].mtl["ke"] is None


def test_material_map_options(tmp_path):
    path = _write_obj(tmp_path)
    stone = jc.Diffuse((0.3, 0.3, 0.3))
    groups = _by_group(load_mesh_file(path, material_map={"*lantern*": stone, "metal": "diffuse"}))
    assert groups["PaperLantern"].material == stone
    assert groups["metal"].material == jc.Diffuse((0.2, 0.2, 0.2))  # Ks ignored
    assert isinstance(groups["blender_default"].material, jc.BlinnPhong)  # unmatched: auto
    assert all(m.material == stone for m in load_mesh_file(path, material_map=stone))
    with pytest.raises(jc.SceneError, match="material_map rule"):
        load_mesh_file(path, material_map={"*": "shiny"})


def test_find_groups(tmp_path):
    meshes = load_mesh_file(_write_obj(tmp_path))
    assert [m.group for m in find_groups(meshes)] == ["PaperLantern"]
    assert [m.group for m in find_groups(meshes, ["^wo", "METAL"])] == ["wood", "metal"]
    assert find_groups(meshes, "nothing") == []


def test_transform_and_normals(tmp_path):
    obj = tmp_path / "n.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 0 1\nvn 0 1 0\nvn 0 1 0\nvn 0 1 0\nf 1//1 3//3 2//2\n")
    m = transform_matrix(translate=(1, 2, 3), rotate_deg=(90, 0, 0), scale=2.0)
    [mesh] = load_mesh_file(obj, transform=m)
    # Rx(90) maps (x, y, z) to (x, -z, y); then scale 2 and translate.
    np.testing.assert_allclose(mesh.vertices, [[1, 2, 3], [3, 2, 3], [1, 0, 3]], atol=1e-6)
    np.testing.assert_allclose(mesh.normals, [[0, 0, 1]] * 3, atol=1e-6)
    assert mesh.mtl is None and mesh.material == jc.Diffuse((0.8, 0.8, 0.8))
    # A mirror flips the winding so the geometric normal follows the mirrored surface.
    [mirrored] = load_mesh_file(obj, transform=np.diag([1.0, -1.0, 1.0, 1.0]))
    t = mirrored.triangles[0]
    assert np.cross(t[1] - t[0], t[2] - t[0])[1] < 0


def test_errors(tmp_path):
    with pytest.raises(jc.SceneError, match="missing.obj: mesh file not found"):
        load_mesh_file(tmp_path / "missing.obj")
    (tmp_path / "empty.obj").write_text("# nothing\n")
    with pytest.raises(jc.SceneError, match="empty.obj"):
        load_mesh_file(tmp_path / "empty.obj")
    with pytest.raises(jc.SceneError, match="transform"):
        load_mesh_file(_write_obj(tmp_path), transform=np.zeros((4, 4)))


def test_mtl_material_rules():
    assert mtl_material((0.5, 0.5, 0.5), (0.01, 0.01, 0.01), 30) == jc.Diffuse((0.5, 0.5, 0.5))
    assert isinstance(mtl_material((0.5, 0.5, 0.5), (0.1, 0.1, 0.1), 30), jc.BlinnPhong)
    assert isinstance(mtl_material((0.5, 0.5, 0.5), (0.1, 0.1, 0.1), 30, illum=1), jc.Diffuse)


def test_mesh_emitter_power_and_uniformity():
    # Two triangles of areas 1 and 3: sum I = Le A, samples split 1:3, inside the triangles.
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 0, 2], [2, 0, 0], [5, 0, 0], [2, 0, 2]], float)
    f = np.array([[0, 2, 1], [3, 5, 4]])
    mesh = jc.Mesh(v, f)
    lights = mesh_emitter(mesh, (2.0, 1.0, 0.5), 4000, seed=3)
    assert len(lights) == 4000 and np.all(lights.kind == jc.ORIENTED)
    np.testing.assert_allclose(lights.intensity.astype(float).sum(axis=0), np.array([2.0, 1.0, 0.5]) * 4.0,
                               rtol=1e-5)
    np.testing.assert_allclose(lights.normal, [[0, 1, 0]] * 4000, atol=1e-6)
    first = lights.position[:, 0] < 1.5
    assert np.count_nonzero(first) == pytest.approx(1000, abs=2)  # stratified: 1/4 of the samples
    p = lights.position[first]
    assert np.all(p[:, 0] >= -1e-6) and np.all(p[:, 2] >= -1e-6)
    assert np.all(p[:, 0] + p[:, 2] / 2 <= 1 + 1e-6)
    # Uniform in the triangle: the mean is the centroid (1/3, 0, 2/3) within a few standard errors.
    np.testing.assert_allclose(p.mean(axis=0), [1 / 3, 0, 2 / 3], atol=0.03)
    two = mesh_emitter(mesh, 1.0, 1001, seed=0, two_sided=True)
    assert np.count_nonzero(two.normal[:, 1] > 0) == 501
    np.testing.assert_allclose(two.intensity.astype(float).sum(axis=0), 2 * 4.0, rtol=1e-5)
