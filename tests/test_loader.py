"""The TOML scene format: it builds what the Python API builds; overrides; primitives; mesh files;
procedural generators; the shipped scenes."""

import os
import textwrap
import time
import warnings

import numpy as np
import pytest

import jaxcuts as jc
from jaxcuts import _procedural as proc
from jaxcuts import _sources as sources
from jaxcuts._background import AreaEmitter
from jaxcuts._lights import AREA, ENVIRONMENT, VPL
from jaxcuts._loader import apply_overrides, load_scene, parse_overrides

from conftest import SCENES


def write(tmp_path, text, name="scene.toml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


CAMERA = """
[camera]
eye = [0.0, 1.0, 4.0]
target = [0.0, 1.0, 0.0]
fov_deg = 45.0
width = 32
height = 24
"""


def test_toml_and_api_build_the_same_scene(tmp_path):
    path = write(tmp_path, """
        [scene]
        name = "same"
        [materials.floor]
        type = "diffuse"
        albedo = [0.5, 0.4, 0.3]
        [materials.shiny]
        type = "blinnphong"
        albedo = 0.3
        specular = [0.2, 0.2, 0.2]
        exponent = 20
        [[mesh]]
        shape = "plane"
        size = [4.0, 4.0]
        subdivisions = 2
        material = "floor"
        [[mesh]]
        shape = "box"
        center = [0.0, 0.5, 0.0]
        size = [1.0, 1.0, 1.0]
        transform = { rotate_deg = 30.0, translate = [0.2, 0.0, 0.0] }
        material = "shiny"
        [[light]]
        type = "omni"
        position = [[0.0, 2.0, 0.0], [1.0, 2.0, 1.0]]
        intensity = [3.0, 3.0, 3.0]
        [[light]]
        type = "rectangle"
        center = [0.0, 2.5, 0.0]
        edge_u = [0.5, 0.0, 0.0]
        edge_v = [0.0, 0.0, 0.5]
        radiance = 5.0
        count = 16
        seed = 7
    """ + CAMERA)
    scene = load_scene(path)

    pv, pf = proc.plane((0, 0, 0), (4.0, 4.0), subdivisions=2)
    bv, bf = proc.box((0, 0.5, 0), (1, 1, 1))
    bv = proc.transform(bv, rotate_deg=30.0, translate=(0.2, 0, 0))
    floor = jc.Diffuse((0.5, 0.4, 0.3))
    shiny = jc.BlinnPhong(0.3, (0.2, 0.2, 0.2), 20.0)
    lights = jc.Lights.concat([
        jc.Lights.omni([[0, 2, 0], [1, 2, 1]], [3.0, 3.0, 3.0]),
        sources.rectangle_emitter((0, 2.5, 0), (0.5, 0, 0), (0, 0, 0.5), 5.0, 16, seed=7),
    ])
    cam = jc.Camera(eye=(0, 1, 4), target=(0, 1, 0), fov_deg=45.0, width=32, height=24)
    panel = AreaEmitter.rectangle((0, 2.5, 0), (0.5, 0, 0), (0, 0, 0.5), 5.0)  # what the camera sees of it
    api = jc.Scene([jc.Mesh(pv, pf, floor), jc.Mesh(bv, bf, shiny)], lights, cam, name="same", emitters=[panel])

    assert scene.name == "same" and scene.camera == api.camera
    assert scene.materials == api.materials
    for a, b in zip(scene.meshes, api.meshes):
        np.testing.assert_array_equal(a.faces, b.faces)
        np.testing.assert_allclose(a.vertices, b.vertices, rtol=0, atol=1e-6)
        assert a.material == b.material
    for field in ("kind", "position", "normal", "intensity", "origin"):
        np.testing.assert_array_equal(getattr(scene.lights, field), getattr(api.lights, field))
    # And the renders agree.
    a = jc.render(scene, "exact").image
    b = jc.render(api, "exact").image
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
    assert np.any(np.all(a == 5.0, axis=-1))  # the panel's radiance, seen from below
    assert a.max() > 0


BASE = """
[materials.floor]
type = "diffuse"
albedo = 0.5
[[mesh]]
shape = "plane"
size = [4.0, 4.0]
material = "floor"
[[mesh]]
file = "cube.obj"
material = "floor"
[[light]]
type = "rectangle"
center = [0.0, 2.0, 0.0]
edge_u = [0.5, 0.0, 0.0]
edge_v = [0.0, 0.0, 0.5]
radiance = 5.0
count = 16
[[light]]
type = "vpl"
photons = 50
"""


def _cube_files(tmp_path):
    import trimesh

    trimesh.creation.box(extents=(0.5, 0.5, 0.5)).export(tmp_path / "cube.obj")
    trimesh.creation.icosphere(subdivisions=1, radius=0.3).export(tmp_path / "ball.obj")


def test_overrides(tmp_path):
    _cube_files(tmp_path)
    path = write(tmp_path, BASE + CAMERA)
    ref = load_scene(path)
    assert ref.camera.width == 32 and len(ref.meshes[1].faces) == 12
    s = load_scene(path, ["camera.width=20", "light.0.count=40", "light.vpl.photons=80",
                          "materials.floor.albedo=[0.25, 0.5, 0.75]", "mesh.1.file=ball.obj",
                          "scene.seed=3"])
    assert s.camera.width == 20 and s.camera.height == 24
    assert np.count_nonzero(s.lights.origin == AREA) == 40
    assert 24 <= np.count_nonzero(s.lights.origin == VPL) <= 160  # an open scene: many escape
    assert s.meshes[0].material == jc.Diffuse((0.25, 0.5, 0.75))
    assert len(s.meshes[1].faces) == 80  # the icosphere
    # dict form, with values given as Python objects or TOML text
    s2 = load_scene(path, {"camera.height": 10, "light.rectangle.count": "8"})
    assert s2.camera.height == 10 and np.count_nonzero(s2.lights.origin == AREA) == 8
    # width/height keywords win over the file
    assert load_scene(path, width=8, height=6).camera.width == 8
    # the seed of the scene moves the samples, nothing else
    moved = load_scene(path, ["scene.seed=3"])
    assert not np.array_equal(moved.lights.position[:16], ref.lights.position[:16])
    again = load_scene(path)
    np.testing.assert_array_equal(again.lights.position, ref.lights.position)


def test_override_parsing():
    assert parse_overrides(["a.b=1", "c.d = [1, 2]", "e.f=x.obj", "g.h=true", "i.j=\"s\""]) == [
        ("a.b", 1), ("c.d", [1, 2]), ("e.f", "x.obj"), ("g.h", True), ("i.j", "s")]
    data = {"light": [{"type": "environment", "sky": {"turbidity": 3.0}, "count": 4}]}
    apply_overrides(data, ["light.environment.sky.turbidity=5.5", "light.0.scale=2"])
    assert data["light"][0]["sky"]["turbidity"] == 5.5 and data["light"][0]["scale"] == 2


def test_vpls_follow_the_other_lights_and_keep_embree(tmp_path):
    _cube_files(tmp_path)
    scene = load_scene(write(tmp_path, BASE + CAMERA))
    c = scene.lights.counts()
    assert c["origin_area"] == 16 and 15 <= c["origin_vpl"] <= 100
    assert "embree" in scene.cache  # the tracer built for the VPLs is reused by renders
    assert [e["type"] for e in scene.info["light_entries"]] == ["rectangle", "vpl"]
    # VPLs lie on the geometry (floor y=0 or the cube) below the emitter
    vpl = scene.lights.position[scene.lights.origin == VPL]
    assert np.all(vpl[:, 1] < 2.0) and np.all(np.abs(vpl[:, [0, 2]]) <= 2.0 + 1e-4)


@pytest.mark.parametrize("shape, params, triangles", [
    ("box", 'center = [0.0, 0.5, 0.0]\nsize = 1.0', 12),
    ("plane", 'size = [2.0, 1.0]\nnormal = [0.0, 0.0, 1.0]\nsubdivisions = 3', 18),
    ("sphere", 'center = [0.0, 1.0, 0.0]\nradius = 0.5\nsegments = 12\nrings = 6', 2 * 12 * 5),
    ("cylinder", 'radius = 0.3\nheight = 1.5\nsegments = 12\nrings = 2', 2 * 12 * 2 + 2 * 12),
])
def test_each_primitive(tmp_path, shape, params, triangles):
    path = write(tmp_path, f"""
        [materials.m]
        type = "diffuse"
        [[mesh]]
        shape = "{shape}"
        material = "m"
    """ + textwrap.dedent(params) + """
        [[light]]
        type = "omni"
        position = [0.0, 3.0, 0.0]
        intensity = 1.0
    """ + CAMERA)
    mesh = load_scene(path).meshes[0]
    assert len(mesh.faces) == triangles
    tri = mesh.triangles.astype(np.float64)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    centre = mesh.vertices.mean(axis=0)
    if shape == "plane":
        assert np.allclose(n / np.linalg.norm(n, axis=1, keepdims=True), [0, 0, 1], atol=1e-6)
        assert np.allclose(np.ptp(mesh.vertices, axis=0), [2.0, 1.0, 0.0], atol=1e-6)
    else:  # closed, outward
        assert np.all(np.einsum("ij,ij->i", n, tri.mean(axis=1) - centre) > 0)
    if shape in ("sphere", "cylinder"):  # smooth by default, unit normals
        assert mesh.normals is not None
        np.testing.assert_allclose(np.linalg.norm(mesh.normals, axis=1), 1.0, atol=1e-5)
    if shape == "sphere":
        r = np.linalg.norm(mesh.vertices - np.float32([0, 1, 0]), axis=1)
        np.testing.assert_allclose(r, 0.5, atol=1e-6)
    if shape == "cylinder":
        np.testing.assert_allclose(mesh.vertices.min(axis=0), [-0.3, 0.0, -0.3], atol=1e-6)
        np.testing.assert_allclose(mesh.vertices.max(axis=0), [0.3, 1.5, 0.3], atol=1e-6)


def test_primitive_api_shapes():
    v, f = proc.uv_sphere((1, 2, 3), 2.0, segments=8, rings=4)
    assert v.dtype == np.float32 and f.dtype == np.int32 and len(f) == 48
    np.testing.assert_allclose(np.linalg.norm(v - np.float32([1, 2, 3]), axis=1), 2.0, atol=1e-5)
    v, f = proc.cylinder((0, 0, 0), (1, 0, 0), 0.5, 2.0, segments=8)  # along +x
    np.testing.assert_allclose(v.min(axis=0), [0, -0.5, -0.5], atol=1e-6)
    np.testing.assert_allclose(v.max(axis=0), [2, 0.5, 0.5], atol=1e-6)
    v, f = proc.box(size=(1, 2, 3))
    np.testing.assert_allclose(np.ptp(v, axis=0), [1, 2, 3])
    # instancing = transforming copies one by one
    tv, tf = proc.instance((v, f), [(0, 0, 0), (5, 0, 0)], rotate_deg=[0, 90])
    np.testing.assert_allclose(tv[8:], proc.transform(v, rotate_deg=90, translate=(5, 0, 0)), atol=1e-5)
    np.testing.assert_array_equal(tf[12:], f + 8)


def test_mirror_transform_keeps_normals_outward(tmp_path):
    path = write(tmp_path, """
        [materials.m]
        type = "diffuse"
        [[mesh]]
        shape = "box"
        transform = { scale = [-1.0, 1.0, 1.0] }
        material = "m"
        [[light]]
        type = "directional"
        direction = [0.0, 1.0, 0.0]
        irradiance = 1.0
    """ + CAMERA)
    mesh = load_scene(path).meshes[0]
    tri = mesh.triangles.astype(np.float64)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(np.einsum("ij,ij->i", n, tri.mean(axis=1)) > 0)


@pytest.mark.parametrize("ext", ["obj", "ply", "stl", "glb"])
def test_mesh_files(tmp_path, ext):
    import trimesh

    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    if ext == "glb":  # a scene of two meshes, flattened with their transforms
        sc = trimesh.Scene()
        sc.add_geometry(box, node_name="a")
        sc.add_geometry(trimesh.creation.box(extents=(1.0, 1.0, 1.0)), node_name="b",
                        transform=trimesh.transformations.translation_matrix((5.0, 0.0, 0.0)))
        sc.export(tmp_path / "model.glb")
    else:
        box.export(tmp_path / f"model.{ext}")
    path = write(tmp_path, f"""
        [materials.m]
        type = "diffuse"
        [[mesh]]
        file = "model.{ext}"
        material = "m"
        transform = {{ translate = [0.0, 1.0, 0.0] }}
        [[light]]
        type = "omni"
        position = [0.0, 5.0, 0.0]
        intensity = 1.0
    """ + CAMERA)
    mesh = load_scene(path).meshes[0]
    if ext == "glb":
        assert len(mesh.faces) == 24
        np.testing.assert_allclose(mesh.vertices.max(axis=0), [5.5, 2.0, 1.5], atol=1e-5)
    else:
        assert len(mesh.faces) == 12
        np.testing.assert_allclose(mesh.vertices.min(axis=0), [-0.5, 0.0, -1.5], atol=1e-5)
        np.testing.assert_allclose(mesh.vertices.max(axis=0), [0.5, 2.0, 1.5], atol=1e-5)


def test_environment_lights_from_file_and_sky(tmp_path):
    from jaxcuts._io import write_exr

    img = np.ones((16, 32, 3), np.float32)
    img[:8] *= 2.0
    write_exr(tmp_path / "env.exr", img)
    path = write(tmp_path, """
        [materials.m]
        type = "diffuse"
        [[mesh]]
        shape = "plane"
        material = "m"
        [[light]]
        type = "environment"
        file = "env.exr"
        count = 64
        scale = 0.5
        seed = 2
        [[light]]
        type = "environment"
        sky = { sun_direction = [0.3, 0.8, 0.2], turbidity = 4.0, width = 64, height = 32 }
        count = 32
        seed = 5
    """ + CAMERA)
    scene = load_scene(path)
    assert np.count_nonzero(scene.lights.origin == ENVIRONMENT) == 96
    ref = sources.environment_lights(sources.read_environment(tmp_path / "env.exr"), 64, seed=2, scale=0.5)
    np.testing.assert_array_equal(scene.lights.intensity[:64], ref.intensity)
    sky = sources.environment_lights(sources.sky_image((0.3, 0.8, 0.2), turbidity=4.0, width=64, height=32),
                                     32, seed=5)
    np.testing.assert_array_equal(scene.lights.normal[64:], sky.normal)


def test_degenerate_triangles_are_dropped_with_a_warning(tmp_path):
    (tmp_path / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\nf 1 2 3\nf 1 2 4\n")
    path = write(tmp_path, """
        [materials.m]
        type = "diffuse"
        [[mesh]]
        file = "tri.obj"
        material = "m"
        [[light]]
        type = "omni"
        position = [0.0, 1.0, 1.0]
        intensity = 1.0
    """ + CAMERA)
    with pytest.warns(UserWarning, match="scene.toml.*degenerate"):
        scene = load_scene(path)
    assert len(scene.meshes[0].faces) == 1


def test_procedural_generators_are_deterministic_and_cached(tmp_path, monkeypatch):
    a, mats = proc.generate("temple")
    b, _ = proc.generate("temple")
    for (va, fa, na), (vb, fb, nb) in zip(a, b):
        assert na == nb and na in mats
        np.testing.assert_array_equal(va, vb)
        np.testing.assert_array_equal(fa, fb)
    monkeypatch.setenv("JAXCUTS_CACHE", str(tmp_path))
    monkeypatch.setattr(proc, "CACHE_THRESHOLD_S", 0.0)  # cache even a fast generator
    params = dict(rows=1, tables_per_row=1, chairs_per_table=2, chair_segments=8, chair_rings=4)
    first, _ = proc.cached_generate("conference", **params)
    files = list((tmp_path / "scenes").glob("conference-*.npz"))
    assert len(files) == 1
    second, _ = proc.cached_generate("conference", **params)
    assert [p[2] for p in first] == [p[2] for p in second]
    for (va, fa, _), (vb, fb, _) in zip(first, second):
        np.testing.assert_array_equal(va, vb)
        np.testing.assert_array_equal(fa, fb)


def test_procedural_mesh_with_material_override(tmp_path):
    path = write(tmp_path, """
        [materials.roof]
        albedo = [0.1, 0.2, 0.3]      # partial: keeps the generator's type
        [[mesh]]
        shape = "procedural"
        generator = "temple"
        params = { columns_x = 4, columns_z = 6 }
        [[light]]
        type = "directional"
        direction = [0.3, 1.0, 0.2]
        irradiance = 1.0
    """ + CAMERA)
    scene = load_scene(path)
    by_name = {m.name.split(":")[-1]: m for m in scene.meshes}
    assert by_name["roof"].material == jc.Diffuse((0.1, 0.2, 0.3))
    assert by_name["marble"].material == proc.generate_materials("temple")["marble"]
    full = sum(len(f) for _, f, _ in proc.generate("temple")[0])
    assert scene.num_triangles < full  # fewer columns


def test_shipped_cornell(tmp_path):
    scene = load_scene(os.path.join(SCENES, "cornell.toml"))
    c = scene.lights.counts()
    assert c["origin_area"] == 256
    assert 400 <= c["origin_vpl"] <= 640
    assert c["total"] == c["origin_area"] + c["origin_vpl"]
    assert 20 <= scene.num_triangles <= 100
    assert any(isinstance(m, jc.BlinnPhong) for m in scene.materials)
    t0 = time.perf_counter()
    r = jc.render(scene, "exact", width=48, height=36)
    assert time.perf_counter() - t0 < 30
    img = r.image
    assert np.all(np.isfinite(img)) and img.mean() > 0
    # the red wall is on the left, the green one on the right
    left, right = img[10:26, 3:9].mean(axis=(0, 1)), img[10:26, 39:45].mean(axis=(0, 1))
    assert left[0] > left[1] and right[1] > right[0]


def test_shipped_temple():
    t0 = time.perf_counter()
    scene = load_scene(os.path.join(SCENES, "temple.toml"))
    assert time.perf_counter() - t0 < 10
    c = scene.lights.counts()
    assert 13_000 <= scene.num_triangles <= 17_000
    assert c["origin_area"] == 4096 and c["origin_environment"] == 4096
    assert 12_000 <= c["origin_vpl"] <= 18_000


def test_shipped_conference():
    scene = load_scene(os.path.join(SCENES, "conference.toml"))
    c = scene.lights.counts()
    assert 450_000 <= scene.num_triangles <= 550_000
    assert c["origin_area"] == 12 * 256
    assert 30_000 <= c["total"] <= 40_000


@pytest.mark.slow
def test_shipped_hall():
    scene = load_scene(os.path.join(SCENES, "hall.toml"))
    c = scene.lights.counts()
    assert 2_800_000 <= scene.num_triangles <= 3_200_000
    assert 480_000 <= c["total"] <= 540_000 and c["origin_vpl"] > 0.9 * c["total"]


def test_generators_reach_their_triangle_counts():
    counts = {}
    for name in ("temple", "conference", "hall"):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            parts, _ = proc.generate(name)
        counts[name] = sum(len(f) for _, f, _ in parts)
        for v, f, _ in parts:
            assert v.dtype == np.float32 and f.dtype == np.int32
            assert f.min() >= 0 and f.max() < len(v) and np.all(np.isfinite(v))
    assert 13_000 <= counts["temple"] <= 17_000
    assert 450_000 <= counts["conference"] <= 550_000
    assert 2_800_000 <= counts["hall"] <= 3_200_000


def test_explicit_light_arrays(tmp_path):
    path = write(tmp_path, """
        [materials.m]
        type = "diffuse"
        [[mesh]]
        shape = "plane"
        material = "m"
        [[light]]
        type = "oriented"
        position = [[0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [2.0, 1.0, 0.0]]
        normal = [0.0, -2.0, 0.0]
        intensity = [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]]
        [[light]]
        type = "directional"
        direction = [[0.0, 1.0, 0.0], [1.0, 1.0, 0.0]]
        irradiance = 2.0
    """ + CAMERA)
    lights = load_scene(path).lights
    assert lights.counts()["kind_oriented"] == 3 and lights.counts()["kind_directional"] == 2
    np.testing.assert_allclose(lights.normal[:3], [[0, -1, 0]] * 3)
    np.testing.assert_allclose(lights.intensity[:3], [[1, 2, 3], [4, 5, 6], [7, 8, 9]])
    np.testing.assert_allclose(lights.normal[4], [2 ** -0.5, 2 ** -0.5, 0], atol=1e-6)
    np.testing.assert_allclose(lights.intensity[3:], 2.0)
