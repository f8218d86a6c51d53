"""Mitsuba 3 scenes in and out (docs/design.md §9): jaxcuts' `exact` against Mitsuba's `direct`.

Each comparison renders Mitsuba twice with independent seeds (``scalar_rgb``, no LLVM needed) at
the same samples per pixel as jaxcuts, both box-filtered. It then asks that

- the image means agree within 1 %, and
- jaxcuts is as close to Mitsuba as Mitsuba is to itself: the RMS over 4x4-pixel blocks of the
  luminance difference between jaxcuts and one Mitsuba half is at most `NOISE_FACTOR` times the
  RMS difference between the two halves (a wrong light, fov, transform or a missing factor of pi
  gives tens of times more).

Skipped as a whole when mitsuba is not importable.
"""

import warnings

import numpy as np
import pytest

mi = pytest.importorskip("mitsuba")

import jaxcuts as jc  # noqa: E402
from jaxcuts import SceneError  # noqa: E402
from jaxcuts.cli import main as cli_main  # noqa: E402

if mi.variant() is None:
    mi.set_variant("scalar_rgb")

SPP = 9  # per pixel, jaxcuts and each Mitsuba half (3 x 3 strata for jaxcuts)
NOISE_FACTOR = 1.5
LUMA = np.array([0.2126, 0.7152, 0.0722])


def _blocks(img, k=4):
    y = np.asarray(img, np.float64) @ LUMA
    h, w = y.shape
    return y[: h // k * k, : w // k * k].reshape(h // k, k, w // k, k).mean(axis=(1, 3))


def compare(image, mscene, *, spp=SPP, integrator=None):
    """``(mean ratio jaxcuts / Mitsuba, block RMS jaxcuts vs half a, block RMS half a vs half b)``
    for a loaded Mitsuba scene rendered twice (seeds 1 and 2) with its own or the given integrator."""
    kw = {} if integrator is None else {"integrator": mi.load_dict(integrator)}
    a = np.array(mi.render(mscene, spp=spp, seed=1, **kw), np.float64)
    b = np.array(mi.render(mscene, spp=spp, seed=2, **kw), np.float64)
    ratio = float((np.asarray(image, np.float64) @ LUMA).mean() / ((a + b) / 2 @ LUMA).mean())
    ja, ab = _blocks(image) - _blocks(a), _blocks(a) - _blocks(b)
    return ratio, float(np.sqrt(np.mean(ja ** 2))), float(np.sqrt(np.mean(ab ** 2)))


def assert_agree(image, mscene, **kw):
    ratio, err, noise = compare(image, mscene, **kw)
    print(f"mean ratio {ratio:.4f}, block RMS {err:.3g}, Mitsuba halves {noise:.3g}")
    assert abs(ratio - 1) < 0.01, f"image mean jaxcuts / Mitsuba = {ratio:.4f}"
    assert err <= NOISE_FACTOR * noise, f"4x4-block RMS {err:.3g} vs Mitsuba's own {noise:.3g}"


def diffuse_only(scene):
    """The scene with each Blinn-Phong replaced by its diffuse part (what `to_mitsuba` exports)."""
    meshes = []
    for m in scene.meshes:
        mat = m.material if isinstance(m.material, jc.Diffuse) else jc.Diffuse(albedo=m.material.albedo)
        meshes.append(jc.Mesh(m.vertices, m.faces, material=mat, normals=m.normals, name=m.name))
    direct = scene.lights.subset(np.flatnonzero(scene.lights.origin != jc.VPL))
    return jc.Scene(meshes, direct, scene.camera, name=scene.name)


def small_cornell_box():
    d = mi.cornell_box()
    d["sensor"]["film"].update(width=40, height=40, rfilter={"type": "box"})
    return d


# ----------------------------------------------------------------------------------------------
# Import
# ----------------------------------------------------------------------------------------------
def test_cornell_box_import_matches_mitsuba():
    d = small_cornell_box()
    scene = jc.from_mitsuba(d, {"light.vpl.photons": 0, "light.area.count": 256})
    assert (scene.camera.width, scene.camera.height) == (40, 40)
    assert scene.info["spp"] == 64  # the sensor's sample count
    assert len(scene.lights) == 256 and set(np.unique(scene.lights.kind)) == {jc.ORIENTED}
    image = jc.render(scene, "exact", spp=SPP, hide_emitters=True).image
    assert_agree(image, mi.load_dict(d), integrator={"type": "direct", "hide_emitters": True})


def test_cornell_box_light_seen_as_mitsuba_shows_it():
    """The ceiling light's radiance where camera rays hit it, as Mitsuba's `direct` shows it; an
    integrator's ``hide_emitters`` is the scene's default. 64 samples per pixel: the light, 18
    times brighter than the walls, covers two rows of pixels only partly, and at 9 samples their
    coverage alone moves the image's mean by 2 %."""
    d = small_cornell_box()
    spp = 64
    scene = jc.from_mitsuba(d, {"light.vpl.photons": 0, "light.area.count": 64})
    assert len(scene.emitters) == 1 and "hide_emitters" not in scene.info
    image = jc.render(scene, "exact", spp=spp).image
    assert_agree(image, mi.load_dict(d), spp=spp, integrator={"type": "direct"})
    # The rest on rows 4-7 only (the light's), at 4 samples: what hides the light, not its value.
    top = np.arange(4 * scene.camera.width, 8 * scene.camera.width)
    shown = jc.render(scene, "exact", spp=4, pixels=top).image
    hidden = jc.render(scene, "exact", spp=4, pixels=top, hide_emitters=True).image
    assert (shown - hidden).max() > 10  # the light's pixels
    d["integrator"] = {"type": "direct", "hide_emitters": True}
    hiding = jc.from_mitsuba(d, {"light.vpl.photons": 0, "light.area.count": 64})
    assert hiding.info["hide_emitters"] is True
    np.testing.assert_array_equal(jc.render(hiding, "exact", spp=4, pixels=top).image, hidden)
    np.testing.assert_array_equal(jc.render(hiding, "exact", spp=4, pixels=top, hide_emitters=False).image,
                                  shown)


def test_cornell_box_default_vpls_follow_the_integrator():
    d = small_cornell_box()  # a `path` integrator of max_depth 8: VPLs with 6 bounces
    scene = jc.from_mitsuba(d, {"light.area.count": 64, "light.vpl.photons": 200})
    assert scene.lights.counts()["origin_vpl"] > 200
    d["integrator"] = {"type": "direct"}
    assert jc.from_mitsuba(d, {"light.area.count": 64}).lights.counts()["origin_vpl"] == 0


OBJ = """\
v -0.3 0 -0.3
v 0.3 0 -0.3
v 0.3 0.6 -0.3
v -0.3 0.6 -0.3
v -0.3 0 0.3
v 0.3 0 0.3
v 0.3 0.6 0.3
v -0.3 0.6 0.3
f 1 4 3
f 1 3 2
f 5 6 7
f 5 7 8
f 1 2 6
f 1 6 5
f 4 8 7
f 4 7 3
f 1 5 8
f 1 8 4
f 2 3 7
f 2 7 6
"""

XML = """\
<scene version="3.0.0">
    <default name="res" value="40"/>
    <integrator type="direct"/>
    <sensor type="perspective">
        <float name="fov" value="50"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world">
            <lookat origin="0.4, 1.6, 3.2" target="0, 0.4, 0" up="0, 1, 0"/>
        </transform>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="30"/>
            <rfilter type="box"/>
        </film>
        <sampler type="independent"><integer name="sample_count" value="16"/></sampler>
    </sensor>
    <bsdf type="twosided" id="grey"><bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.6, 0.6"/></bsdf></bsdf>
    <bsdf type="diffuse" id="orange"><rgb name="reflectance" value="0.8, 0.4, 0.1"/></bsdf>
    <shape type="obj">
        <string name="filename" value="box.obj"/>
        <transform name="to_world"><rotate y="1" angle="25"/><translate x="-0.4"/></transform>
        <ref id="orange"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world"><rotate x="1" angle="-90"/><scale value="2"/></transform>
        <ref id="grey"/>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale x="0.3" y="0.2"/><rotate x="1" angle="90"/><translate x="0.5" y="1.5"/>
        </transform>
        <ref id="grey"/>
        <emitter type="area"><rgb name="radiance" value="6, 5, 4"/></emitter>
    </shape>
    <shape type="rectangle">
        <transform name="to_world">
            <scale value="0.15"/><rotate y="1" angle="90"/><translate x="-1.5" y="0.5"/>
        </transform>
        <ref id="grey"/>
        <emitter type="area"><rgb name="radiance" value="2, 3, 8"/></emitter>
    </shape>
    <emitter type="point">
        <point name="position" x="0.8" y="0.7" z="0.9"/>
        <rgb name="intensity" value="0.8, 0.6, 0.3"/>
    </emitter>
    <emitter type="point">
        <point name="position" x="-0.9" y="1.0" z="-0.6"/>
        <rgb name="intensity" value="0.3, 0.5, 0.9"/>
    </emitter>
    <emitter type="constant"><rgb name="radiance" value="0.15, 0.18, 0.25"/></emitter>
</scene>
"""


@pytest.fixture
def xml_scene(tmp_path):
    (tmp_path / "box.obj").write_text(OBJ)
    path = tmp_path / "room.xml"
    path.write_text(XML)
    return path


def test_xml_file_matches_mitsuba(xml_scene):
    scene = jc.load_scene(xml_scene, overrides=["light.vpl.photons=0", "light.area.count=512",
                                                "light.environment.count=512"])
    assert (scene.camera.width, scene.camera.height) == (40, 30) and scene.info["spp"] == 16
    counts = scene.lights.counts()
    assert counts["origin_area"] == 512 and counts["origin_environment"] == 512 and counts["kind_omni"] == 2
    # fov_axis x of 50 degrees on a 40 x 30 film: the vertical fov.
    assert np.isclose(scene.camera.fov_deg, np.degrees(2 * np.arctan(np.tan(np.radians(25)) * 30 / 40)), atol=1e-4)
    image = jc.render(scene, "exact", spp=SPP, hide_emitters=True).image
    assert_agree(image, mi.load_file(str(xml_scene)), integrator={"type": "direct", "hide_emitters": True})


@pytest.mark.parametrize("filter_type", ["nearest", "bilinear"])
def test_bitmap_reflectance_matches_mitsuba(tmp_path, filter_type):
    """A diffuse with a bitmap reflectance: the albedo is the texel at the hit's UV (nearest;
    a bilinear bitmap is upsampled 4 x first), not the texture's mean."""
    rng = np.random.default_rng(3)
    texels = rng.uniform(0.05, 0.95, (4, 6, 3)).astype(np.float32)
    mi.Bitmap(texels).write(str(tmp_path / "tex.exr"))
    d = {"type": "scene",
         "sensor": {"type": "perspective", "fov": 45, "to_world": mi.ScalarTransform4f().look_at(
             origin=[0.3, 2.2, 2.2], target=[0, 0, 0], up=[0, 1, 0]),
             "film": {"type": "hdrfilm", "width": 40, "height": 32, "rfilter": {"type": "box"}}},
         "floor": {"type": "rectangle", "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], -90),
                   "bsdf": {"type": "diffuse", "reflectance": {"type": "bitmap", "filename": str(tmp_path / "tex.exr"),
                                                               "filter_type": filter_type}}},
         "lamp": {"type": "point", "position": [0.2, 1.5, 0.4], "intensity": {"type": "rgb", "value": [3, 3, 3]}},
         "sky": {"type": "constant", "radiance": {"type": "rgb", "value": [0.2, 0.2, 0.2]}}}
    scene = jc.from_mitsuba(d, {"light.environment.count": 512})
    assert scene.meshes[0].texture is not None
    image = jc.render(scene, "exact", spp=SPP, hide_emitters=True).image
    assert_agree(image, mi.load_dict(d), integrator={"type": "direct", "hide_emitters": True})
    if filter_type == "nearest":  # the round trip: to_mitsuba exports the texels
        assert_agree(image, mi.load_dict(jc.to_mitsuba(scene, spp=SPP)))
        # The sky where camera rays miss, as Mitsuba shows it without hide_emitters.
        shown = jc.render(scene, "exact", spp=SPP).image
        assert (shown[0] > image[0] + 0.1).all()  # the top row is sky
        assert_agree(shown, mi.load_dict(d), integrator={"type": "direct"})


def test_analytic_shapes_and_instances_match_mitsuba():
    """sphere and cylinder tessellated, a disk area emitter, a shapegroup instanced twice."""
    tr = mi.ScalarTransform4f
    grey = {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.6, 0.6]}}
    d = {"type": "scene",
         "sensor": {"type": "perspective", "fov": 50, "to_world": tr().look_at(origin=[0, 2.5, 4], target=[0, 0.3, 0],
                                                                             up=[0, 1, 0]),
                    "film": {"type": "hdrfilm", "width": 40, "height": 30, "rfilter": {"type": "box"}}},
         "floor": {"type": "rectangle", "to_world": tr().rotate([1, 0, 0], -90).scale(3), "bsdf": grey},
         "ball": {"type": "sphere", "center": [-0.8, 0.4, 0], "radius": 0.4, "bsdf": grey},
         # An open tube: two-sided, since jaxcuts shades its inside as Mitsuba's twosided does.
         "can": {"type": "cylinder", "p0": [0.8, 0, 0], "p1": [0.8, 0.7, 0], "radius": 0.25,
                 "bsdf": {"type": "twosided", "bsdf": grey}},
         "lamp": {"type": "disk", "to_world": tr().translate([0, 1.6, 0.3]).rotate([1, 0, 0], 90).scale(0.3),
                  "bsdf": grey, "emitter": {"type": "area", "radiance": {"type": "rgb", "value": [8, 7, 6]}}},
         "group": {"type": "shapegroup", "cube": {"type": "cube", "to_world": tr().scale(0.15), "bsdf": grey}},
         "i1": {"type": "instance", "shapegroup": {"type": "ref", "id": "group"},
                "to_world": tr().translate([0, 0.15, -0.8])},
         "i2": {"type": "instance", "shapegroup": {"type": "ref", "id": "group"},
                "to_world": tr().translate([0.5, 0.15, 0.8])}}
    mscene = mi.load_dict(d)
    scene = jc.from_mitsuba(mscene, {"light.area.count": 512, "light.vpl.photons": 0})
    names = [m.name for m in scene.meshes]
    assert sorted(names) == ["ball", "can", "floor", "i1/cube", "i2/cube", "lamp"]
    cubes = [m for m in scene.meshes if m.name.endswith("/cube")]
    assert np.allclose(sorted(m.vertices.mean(axis=0)[2] for m in cubes), [-0.8, 0.8], atol=1e-5)
    image = jc.render(scene, "exact", spp=SPP, hide_emitters=True).image
    assert_agree(image, mscene, integrator={"type": "direct", "hide_emitters": True})


def test_xml_params_and_overrides(xml_scene):
    scene = jc.load_scene(xml_scene, overrides={"res": 20, "camera.height": 10, "light.vpl.photons": 0,
                                                "light.area.count": 32, "light.environment.count": 8})
    assert (scene.camera.width, scene.camera.height) == (20, 10)
    assert len(scene.lights) == 32 + 8 + 2


def test_cli_renders_xml(xml_scene, tmp_path):
    out = tmp_path / "room.exr"
    argv = ["render", str(xml_scene), "-o", str(out), "-q", "--no-png", "-D", "res=16", "-D", "camera.height=12",
            "-D", "light.area.count=64", "-D", "light.vpl.photons=100"]
    assert cli_main(argv) == 0
    image = jc.read_exr(out)
    assert image.shape == (12, 16, 3) and np.all(np.isfinite(image)) and image.mean() > 0


# ----------------------------------------------------------------------------------------------
# Export: jaxcuts scenes rendered by Mitsuba
# ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name, size", [("cornell", (40, 30)), ("study", (40, 30))])
def test_exported_scene_matches_exact(scenes_dir, name, size):
    loaded = jc.load_scene(f"{scenes_dir}/{name}.toml", width=size[0], height=size[1])
    scene = diffuse_only(loaded)
    image = jc.render(scene, "exact", spp=SPP).image
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # every material is diffuse now: nothing is approximated
        d = jc.to_mitsuba(scene, spp=SPP)
    assert d["integrator"]["hide_emitters"] is True
    assert_agree(image, mi.load_dict(d))


def test_export_maps_each_light_kind():
    mesh = jc.Mesh([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]], [[0, 2, 1], [0, 3, 2]],
                   material=jc.BlinnPhong(albedo=0.5, specular=0.2, exponent=20))
    lights = jc.Lights.concat([jc.Lights.omni([[0, 1, 0]], [[1, 2, 3]]),
                               jc.Lights.oriented([[0, 1, 0]], [[0, -1, 0]], [[2, 2, 2]]),
                               jc.Lights.directional([[0, 1, 0]], [[0.5, 0.5, 0.5]])])
    scene = jc.Scene([mesh], lights, jc.Camera(eye=(0, 1, 3), target=(0, 0, 0), width=8, height=6))
    with pytest.warns(UserWarning, match="Blinn-Phong has no Mitsuba equivalent"):
        d = jc.to_mitsuba(scene, disk_radius=0.01)
    assert d["light_0"]["type"] == "point" and d["light_0"]["intensity"]["value"] == [1, 2, 3]
    assert d["light_2"]["type"] == "directional" and d["light_2"]["direction"] == [-0.0, -1.0, -0.0]
    disk = d["light_1"]
    assert disk["type"] == "disk"
    assert np.allclose(disk["emitter"]["radiance"]["value"], 2 / (np.pi * 0.01 ** 2))
    m = np.array(disk["to_world"].matrix)
    assert np.allclose(m[:3, 2], [0, -0.01, 0], atol=1e-7) and np.allclose(m[:3, 3], [0, 0.99, 0], atol=1e-6)
    assert d["sensor"]["fov_axis"] == "y" and d["sensor"]["film"]["rfilter"]["type"] == "box"
    mi.load_dict(d)  # a complete scene


def test_peer_curve_follows_the_square_root_law(scenes_dir):
    """`jaxcuts bench peers`' Mitsuba curve: its error falls with the samples, the fit gives the
    reference's own error, and the equal-error / equal-time figures come back as numbers."""
    from jaxcuts._render import gbuffer
    from jaxcuts.bench.peers import _at, fit, mitsuba_curve

    scene = diffuse_only(jc.load_scene(f"{scenes_dir}/cornell.toml", width=24, height=18))
    px = np.flatnonzero(gbuffer(scene)[0].hit.ravel())
    rows = mitsuba_curve(scene, px, max_spp=16, reference_spp=256, log=lambda m: None)["rows"]
    errors = [r["err_mean"] for r in rows]
    assert [r["spp"] for r in rows] == [1, 2, 4, 8, 16] and errors[-1] < 0.6 * errors[0]
    curve = fit(rows, 256)
    assert 0.25 < curve["b"] < 0.75 and np.isclose(curve["reference_err"], curve["e_n"] / 4)
    assert "(extrapolated)" in _at(curve, error=0.01) and "(extrapolated)" not in _at(curve, error=errors[2])


# ----------------------------------------------------------------------------------------------
# Mapping rules
# ----------------------------------------------------------------------------------------------
def _one_shape_scene(bsdf, **extra):
    return {"type": "scene", "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 8, "height": 6}},
            "s": {"type": "rectangle", "bsdf": bsdf}, "p": {"type": "point", "position": [0, 0, 1]}, **extra}


def test_bsdf_rules():
    rough = jc.from_mitsuba(_one_shape_scene({"type": "roughplastic", "alpha": 0.1,
                                              "diffuse_reflectance": {"type": "rgb", "value": [0.5, 0.4, 0.3]}}))
    mat = rough.meshes[0].material
    f0 = ((1.49 - 1) / (1.49 + 1)) ** 2
    assert isinstance(mat, jc.BlinnPhong) and np.isclose(mat.exponent, 2 / 0.1 ** 2 - 2)
    assert np.allclose(mat.specular, f0, atol=1e-3)
    assert np.allclose(mat.albedo, np.array([0.5, 0.4, 0.3]) * (1 - f0), atol=1e-3)
    metal = jc.from_mitsuba(_one_shape_scene({"type": "roughconductor", "alpha": 0.2})).meshes[0].material
    assert metal.albedo == (0.0, 0.0, 0.0) and np.isclose(metal.exponent, 2 / 0.04 - 2) and min(metal.specular) > 0.5
    two = jc.from_mitsuba(_one_shape_scene({"type": "twosided", "bsdf": {
        "type": "diffuse", "reflectance": {"type": "rgb", "value": [0.2, 0.3, 0.4]}}})).meshes[0].material
    assert np.allclose(two.albedo, [0.2, 0.3, 0.4])
    with pytest.raises(SceneError, match=r"shape 's' .*BSDF SmoothDielectric is not supported"):
        jc.from_mitsuba(_one_shape_scene({"type": "dielectric"}))
    with pytest.warns(UserWarning, match="approximated by a diffuse"):
        jc.from_mitsuba(_one_shape_scene({"type": "dielectric"}), approximate=True)


def test_sensor_and_emitter_rules():
    d = _one_shape_scene({"type": "diffuse"})
    d["sensor"].update(fov=60, fov_axis="y", to_world=mi.ScalarTransform4f().look_at(
        origin=[1, 2, 3], target=[0, 0, 0], up=[0, 1, 0]))
    d["sensor"]["film"].update(crop_width=4, crop_height=2, crop_offset_x=2, crop_offset_y=2)
    d["sun"] = {"type": "directional", "direction": [0, -1, 0], "irradiance": {"type": "rgb", "value": [1, 1, 1]}}
    scene = jc.from_mitsuba(d)
    cam = scene.camera
    assert np.allclose(cam.eye, [1, 2, 3], atol=1e-5) and (cam.width, cam.height) == (4, 2)
    assert np.isclose(cam.fov_deg, np.degrees(2 * np.arctan(np.tan(np.radians(30)) * 2 / 6)), atol=1e-3)
    fwd = np.subtract(cam.target, cam.eye)
    assert np.allclose(fwd / np.linalg.norm(fwd), -np.array([1, 2, 3]) / np.sqrt(14), atol=1e-5)
    sun = scene.lights.subset(np.flatnonzero(scene.lights.kind == jc.DIRECTIONAL))
    assert np.allclose(sun.normal, [[0, 1, 0]], atol=1e-6)


def test_envmap_orientation_matches_mitsuba(tmp_path):
    """An environment map with one bright pixel: the directional lights point where Mitsuba's
    own envmap emitter is brightest (its lat-long convention, scale and to_world)."""
    img = np.full((16, 32, 3), 0.01, np.float32)
    img[5, 7] = 500.0
    mi.Bitmap(img).write(str(tmp_path / "sky.exr"))
    rot = mi.ScalarTransform4f().rotate([0, 1, 0], 30).rotate([1, 0, 0], 20)
    d = _one_shape_scene({"type": "diffuse"}, env={"type": "envmap", "filename": str(tmp_path / "sky.exr"),
                                                    "scale": 2.0, "to_world": rot})
    scene = jc.from_mitsuba(d, {"light.environment.count": 64})
    env = scene.lights.subset(np.flatnonzero(scene.lights.kind == jc.DIRECTIONAL))
    w = env.normal[np.argmax(env.intensity @ LUMA)].astype(np.float64)
    emitter = [e for e in mi.load_dict(d).emitters() if e.class_name() == "EnvironmentMapEmitter"][0]
    si = mi.SurfaceInteraction3f()
    si.wi = mi.Vector3f(*(-w))  # eval takes the direction *towards* the scene
    assert float(np.mean(np.array(emitter.eval(si)))) > 100  # the bright pixel, scaled


# ----------------------------------------------------------------------------------------------
# Bad input
# ----------------------------------------------------------------------------------------------
BAD = {
    "malformed xml": ('<scene version="3.0.0"><shape type="obj">', "Mitsuba cannot load it"),
    "missing mesh": ('<scene version="3.0.0"><shape type="obj"><string name="filename" value="nope.obj"/></shape>'
                     '<emitter type="constant"/></scene>', "Mitsuba cannot load it"),
    "missing texture": ('<scene version="3.0.0"><shape type="rectangle"><bsdf type="diffuse">'
                        '<texture type="bitmap" name="reflectance"><string name="filename" value="nope.png"/>'
                        '</texture></bsdf></shape><emitter type="constant"/></scene>', "Mitsuba cannot load it"),
    "unknown plugin": ('<scene version="3.0.0"><shape type="teapot"/></scene>', "teapot"),
    "unsupported bsdf": ('<scene version="3.0.0"><sensor type="perspective"/><shape type="rectangle">'
                         '<bsdf type="dielectric"/></shape><emitter type="constant"/></scene>',
                         "SmoothDielectric is not supported"),
    "unsupported emitter": ('<scene version="3.0.0"><sensor type="perspective"/><shape type="rectangle"/>'
                            '<emitter type="spot"/></scene>', "spot lights are not supported"),
    "no emitters": ('<scene version="3.0.0"><sensor type="perspective"/><shape type="rectangle"/></scene>',
                    "no emitters"),
    "orthographic": ('<scene version="3.0.0"><sensor type="orthographic"/><shape type="rectangle"/>'
                     '<emitter type="constant"/></scene>', "sensor plugin OrthographicCamera is not supported"),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_xml(tmp_path, capsys, name):
    text, needle = BAD[name]
    path = tmp_path / "bad.xml"
    path.write_text(text)
    with pytest.raises(SceneError) as e:
        jc.load_scene(path)
    msg = str(e.value)
    assert needle in msg and "\n" not in msg and msg.startswith(str(path))
    out = tmp_path / "out.exr"
    assert cli_main(["render", str(path), "-o", str(out), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"jaxcuts: error: {msg}"]
    assert list(tmp_path.iterdir()) == [path]


def test_without_mitsuba_one_line_says_how_to_install(xml_scene, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "mitsuba", None)  # `import mitsuba` raises ImportError
    needle = r"^Mitsuba 3 scenes need the mitsuba package: pip install 'jaxcuts\[mitsuba\]'$"
    with pytest.raises(SceneError, match=needle):
        jc.load_scene(xml_scene)


def test_bad_overrides(xml_scene):
    with pytest.raises(SceneError, match="light.area.bogus: unknown field"):
        jc.load_scene(xml_scene, overrides={"light.area.bogus": 1})
    with pytest.raises(SceneError, match="a Mitsuba scene takes"):
        jc.load_scene(xml_scene, overrides={"materials.m.albedo": 0.5})
    with pytest.raises(SceneError, match="light.area.count"):
        jc.load_scene(xml_scene, overrides={"light.area.count": 0})
