"""Every broken scene file raises `jaxcuts.SceneError` with one line naming the file and the field."""

import textwrap

import pytest

import jaxcuts as jc
from jaxcuts._loader import load_scene

GOOD = {
    "camera": """
        [camera]
        eye = [0.0, 1.0, 4.0]
        target = [0.0, 1.0, 0.0]
        fov_deg = 45.0
        width = 16
        height = 12
    """,
    "materials": """
        [materials.m]
        type = "diffuse"
        albedo = 0.5
    """,
    "mesh": """
        [[mesh]]
        shape = "plane"
        size = [4.0, 4.0]
        material = "m"
    """,
    "light": """
        [[light]]
        type = "omni"
        position = [0.0, 2.0, 0.0]
        intensity = 1.0
    """,
}


def scene_text(**replace):
    """The good scene with some sections replaced (a value of None drops the section)."""
    parts = dict(GOOD, **replace)
    return "\n".join(textwrap.dedent(v) for v in parts.values() if v is not None)


RECT = """
    [[light]]
    type = "rectangle"
    center = [0.0, 2.0, 0.0]
    edge_u = [0.5, 0.0, 0.0]
    edge_v = [0.0, 0.0, 0.5]
    radiance = {radiance}
    count = {count}
"""

CASES = {
    # syntax and structure
    "syntax": (scene_text(light="[[light]]\ntype = \"omni\nposition = [0, 1, 0]\n"), "line"),
    "unknown section": (scene_text() + "\n[render]\nspp = 4\n", "render"),
    "missing camera": (scene_text(camera=None), "camera"),
    "missing eye": (scene_text(camera="[camera]\ntarget = [0.0, 0.0, 0.0]\n"), "camera.eye"),
    "unknown camera field": (scene_text(camera=GOOD["camera"] + "fov = 30\n"), "camera.fov"),
    "fov zero": (scene_text(camera=GOOD["camera"].replace("fov_deg = 45.0", "fov_deg = 0")), "fov_deg"),
    "fov 180": (scene_text(camera=GOOD["camera"].replace("fov_deg = 45.0", "fov_deg = 180.0")), "fov_deg"),
    "fov string": (scene_text(camera=GOOD["camera"].replace("fov_deg = 45.0", 'fov_deg = "wide"')), "fov_deg"),
    "width zero": (scene_text(camera=GOOD["camera"].replace("width = 16", "width = 0")), "width"),
    "width huge": (scene_text(camera=GOOD["camera"].replace("width = 16", "width = 100000")), "width"),
    "width float": (scene_text(camera=GOOD["camera"].replace("width = 16", "width = 16.5")), "width"),
    "eye not vector": (scene_text(camera=GOOD["camera"].replace("eye = [0.0, 1.0, 4.0]", "eye = [0.0, 1.0]")),
                       "camera.eye"),
    "eye string": (scene_text(camera=GOOD["camera"].replace("eye = [0.0, 1.0, 4.0]", 'eye = "here"')),
                   "camera.eye"),
    "eye equals target": (scene_text(camera=GOOD["camera"].replace("[0.0, 1.0, 4.0]", "[0.0, 1.0, 0.0]")),
                          "camera"),
    "scene seed negative": (scene_text() + "\n[scene]\nseed = -1\n", "scene.seed"),
    # materials
    "material type": (scene_text(materials="[materials.m]\ntype = \"glass\"\n"), "materials.m.type"),
    "material missing type": (scene_text(materials="[materials.m]\nalbedo = 0.5\n"), "materials.m.type"),
    "material unknown field": (scene_text(materials=GOOD["materials"] + "roughness = 0.2\n"), "roughness"),
    "albedo string": (scene_text(materials="[materials.m]\ntype = \"diffuse\"\nalbedo = \"red\"\n"), "albedo"),
    "albedo above one": (scene_text(materials="[materials.m]\ntype = \"diffuse\"\nalbedo = 1.5\n"), "albedo"),
    "albedo negative": (scene_text(materials="[materials.m]\ntype = \"diffuse\"\nalbedo = [0.5, -0.1, 0.5]\n"),
                        "albedo"),
    "exponent negative": (scene_text(materials="[materials.m]\ntype = \"blinnphong\"\nexponent = -3\n"),
                          "exponent"),
    # meshes
    "no mesh": (scene_text(mesh=None), "mesh"),
    "unknown shape": (scene_text(mesh="[[mesh]]\nshape = \"torus\"\nmaterial = \"m\"\n"), "shape"),
    "file and shape": (scene_text(mesh="[[mesh]]\nshape = \"box\"\nfile = \"a.obj\"\nmaterial = \"m\"\n"),
                       "mesh.0"),
    "unknown material": (scene_text(mesh="[[mesh]]\nshape = \"box\"\nmaterial = \"gold\"\n"), "material"),
    "missing material": (scene_text(mesh="[[mesh]]\nshape = \"box\"\n"), "mesh.0.material"),
    "unknown mesh field": (scene_text(mesh="[[mesh]]\nshape = \"box\"\nradius = 2.0\nmaterial = \"m\"\n"),
                           "radius"),
    "missing mesh file": (scene_text(mesh="[[mesh]]\nfile = \"models/nowhere.obj\"\nmaterial = \"m\"\n"),
                          "nowhere.obj"),
    "sphere radius negative": (scene_text(mesh="[[mesh]]\nshape = \"sphere\"\nradius = -1.0\nmaterial = \"m\"\n"),
                               "radius"),
    "segments string": (scene_text(mesh="[[mesh]]\nshape = \"sphere\"\nsegments = \"many\"\nmaterial = \"m\"\n"),
                        "segments"),
    "box size zero": (scene_text(mesh="[[mesh]]\nshape = \"box\"\nsize = [1.0, 0.0, 1.0]\nmaterial = \"m\"\n"),
                      "size"),
    "transform key": (scene_text(mesh=GOOD["mesh"] + "transform = { rotate = 30 }\n"), "transform.rotate"),
    "transform scale zero": (scene_text(mesh=GOOD["mesh"] + "transform = { scale = 0.0 }\n"), "scale"),
    "unknown generator": (scene_text(mesh="[[mesh]]\nshape = \"procedural\"\ngenerator = \"castle\"\n"),
                          "generator"),
    "unknown generator param": (scene_text(mesh="[[mesh]]\nshape = \"procedural\"\ngenerator = \"temple\"\n"
                                                "params = { towers = 3 }\n"), "towers"),
    "generator param type": (scene_text(mesh="[[mesh]]\nshape = \"procedural\"\ngenerator = \"temple\"\n"
                                             "params = { columns_x = \"six\" }\n"), "columns_x"),
    # lights
    "no lights": (scene_text(light=None), "light"),
    "unknown light type": (scene_text(light="[[light]]\ntype = \"laser\"\n"), "type"),
    "unknown light field": (scene_text(light=GOOD["light"] + "power = 3.0\n"), "power"),
    "missing light type": (scene_text(light="[[light]]\nposition = [0.0, 1.0, 0.0]\n"), "light.0.type"),
    "negative intensity": (scene_text(light=GOOD["light"].replace("intensity = 1.0", "intensity = -1.0")),
                           "intensity"),
    "intensity string": (scene_text(light=GOOD["light"].replace("intensity = 1.0", 'intensity = "bright"')),
                         "intensity"),
    "missing position": (scene_text(light="[[light]]\ntype = \"omni\"\nintensity = 1.0\n"), "position"),
    "directional zero": (scene_text(light="[[light]]\ntype = \"directional\"\ndirection = [0.0, 0.0, 0.0]\n"
                                          "irradiance = 1.0\n"), "direction"),
    "negative radiance": (scene_text(light=RECT.format(radiance="[1.0, -2.0, 1.0]", count=16)), "radiance"),
    "count zero": (scene_text(light=RECT.format(radiance=1.0, count=0)), "count"),
    "count negative": (scene_text(light=RECT.format(radiance=1.0, count=-5)), "count"),
    "count float": (scene_text(light=RECT.format(radiance=1.0, count=1.5)), "count"),
    "count string": (scene_text(light=RECT.format(radiance=1.0, count='"many"')), "count"),
    "count huge": (scene_text(light=RECT.format(radiance=1.0, count=10 ** 9)), "count"),
    "rectangle degenerate": (scene_text(light=RECT.format(radiance=1.0, count=4).replace(
        "edge_v = [0.0, 0.0, 0.5]", "edge_v = [1.0, 0.0, 0.0]")), "edge"),
    "sphere emitter radius": (scene_text(light="[[light]]\ntype = \"sphere\"\ncenter = [0.0, 1.0, 0.0]\n"
                                               "radius = 0.0\nradiance = 1.0\ncount = 8\n"), "radius"),
    "missing environment": (scene_text(light="[[light]]\ntype = \"environment\"\nfile = \"maps/sky.exr\"\n"
                                             "count = 16\n"), "sky.exr"),
    "environment file and sky": (scene_text(light="[[light]]\ntype = \"environment\"\nfile = \"a.exr\"\n"
                                                  "sky = {}\ncount = 16\n"), "sky"),
    "sky unknown param": (scene_text(light="[[light]]\ntype = \"environment\"\nsky = { clouds = 0.5 }\n"
                                           "count = 16\n"), "clouds"),
    "sky below horizon": (scene_text(light="[[light]]\ntype = \"environment\"\n"
                                           "sky = { sun_direction = [0.0, -1.0, 0.0] }\ncount = 16\n"),
                          "sun_direction"),
    "sky turbidity string": (scene_text(light="[[light]]\ntype = \"environment\"\n"
                                              "sky = { turbidity = \"hazy\" }\ncount = 16\n"), "turbidity"),
    "environment scale": (scene_text(light="[[light]]\ntype = \"environment\"\nsky = {}\ncount = 16\n"
                                           "scale = -1.0\n"), "scale"),
    "vpl only": (scene_text(light="[[light]]\ntype = \"vpl\"\nphotons = 10\n"), "light.0"),
    "vpl photons zero": (scene_text() + "\n[[light]]\ntype = \"vpl\"\nphotons = 0\n", "photons"),
    "vpl photons missing": (scene_text() + "\n[[light]]\ntype = \"vpl\"\n", "photons"),
    "vpl clamp": (scene_text() + "\n[[light]]\ntype = \"vpl\"\nphotons = 10\nclamp = -2.0\n", "clamp"),
    "vpl bounces": (scene_text() + "\n[[light]]\ntype = \"vpl\"\nphotons = 10\nbounces = 0\n", "bounces"),
}


@pytest.mark.parametrize("name", list(CASES))
def test_bad_scene_file(tmp_path, name):
    text, field = CASES[name]
    path = tmp_path / "broken_scene.toml"
    path.write_text(text)
    with pytest.raises(jc.SceneError) as info:
        load_scene(path)
    msg = str(info.value)
    assert "\n" not in msg, msg
    assert "broken_scene.toml" in msg, msg
    assert field.lower() in msg.lower(), msg
    assert isinstance(info.value, ValueError)


def test_nan_vertices_name_both_files(tmp_path):
    (tmp_path / "bad.obj").write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    path = tmp_path / "broken_scene.toml"
    path.write_text(scene_text(mesh="[[mesh]]\nfile = \"bad.obj\"\nmaterial = \"m\"\n"))
    with pytest.raises(jc.SceneError) as info:
        load_scene(path)
    msg = str(info.value)
    assert "\n" not in msg and "broken_scene.toml" in msg and "bad.obj" in msg and "NaN" in msg, msg


def test_unreadable_mesh_file(tmp_path):
    (tmp_path / "junk.ply").write_bytes(b"\x00\x01 not a ply file at all")
    path = tmp_path / "broken_scene.toml"
    path.write_text(scene_text(mesh="[[mesh]]\nfile = \"junk.ply\"\nmaterial = \"m\"\n"))
    with pytest.raises(jc.SceneError) as info:
        load_scene(path)
    msg = str(info.value)
    assert "\n" not in msg and "broken_scene.toml" in msg and "junk.ply" in msg, msg


def test_unreadable_environment_file(tmp_path):
    (tmp_path / "sky.exr").write_bytes(b"not an exr")
    path = tmp_path / "broken_scene.toml"
    path.write_text(scene_text(light="[[light]]\ntype = \"environment\"\nfile = \"sky.exr\"\ncount = 8\n"))
    with pytest.raises(jc.SceneError) as info:
        load_scene(path)
    msg = str(info.value)
    assert "\n" not in msg and "broken_scene.toml" in msg and "sky.exr" in msg, msg


def test_missing_scene_file(tmp_path):
    with pytest.raises(jc.SceneError, match="nothing_here.toml"):
        load_scene(tmp_path / "nothing_here.toml")


@pytest.mark.parametrize("override, field", [
    ("render.spp=4", "render"),
    ("camera.fov=30", "camera.fov"),
    ("camera.width=0", "width"),
    ("camera.width=\"wide\"", "width"),
    ("light.3.count=10", "light.3"),
    ("light.rectangle.count=10", "rectangle"),
    ("light.0.power=3", "power"),
    ("mesh.0.radius=2", "radius"),
    ("materials.nope.albedo=0.5", "materials.nope"),
    ("materials.m.shine=0.5", "shine"),
    ("camera", "camera"),
    ("light.0.intensity=-1", "intensity"),
])
def test_bad_overrides(tmp_path, override, field):
    path = tmp_path / "broken_scene.toml"
    path.write_text(scene_text())
    with pytest.raises(jc.SceneError) as info:
        load_scene(path, [override])
    msg = str(info.value)
    assert "\n" not in msg and "broken_scene.toml" in msg and field in msg, msg
