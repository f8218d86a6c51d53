"""The jaxcuts scene format (TOML) and its loader.

A scene file is TOML (one scene per file). Tables, in the spirit of Mitsuba's XML and pbrt's scene
files but flat and typed::

    [scene]
    name = "cornell"          # optional (default: the file's stem)
    seed = 0                  # optional: base seed of every sampled light set (default 0)
    description = "..."       # optional, free text

    [camera]                  # a pinhole camera; fov_deg is the *vertical* field of view
    eye = [0, 1, 3.9]         # required
    target = [0, 1, 0]        # required
    up = [0, 1, 0]            # default +y
    fov_deg = 40              # default 60, in (0, 180)
    width = 640               # default 640, in [1, 16384]
    height = 480              # default 480

    [materials.white]         # docs/design.md §1
    type = "diffuse"          # "diffuse" | "blinnphong"
    albedo = [0.73, 0.73, 0.73]                 # RGB in [0, 1] or one grey number
    [materials.glossy]
    type = "blinnphong"
    albedo = 0.5
    specular = [0.3, 0.3, 0.3]                  # default 0.3
    exponent = 64                               # default 32

    [[mesh]]                  # a mesh file, through trimesh (OBJ, PLY, STL, GLB/GLTF, OFF, ...)
    file = "models/bunny.obj" # relative to this TOML file; a multi-mesh GLB scene is flattened
    material = "glossy"       # required (file materials and textures are ignored)
    transform = { scale = 2.0, rotate_deg = 30, axis = [0, 1, 0], translate = [0, 0.5, 0] }
    smooth = false            # interpolate area-weighted vertex normals (default: false for files)
    name = "bunny"            # optional, for messages

    [[mesh]]                  # a cached real asset (``jaxcuts fetch NAME``) with its MTL materials
    file = "asset:monastery"  # "asset:NAME" (its main file) or "asset:NAME/FILE" (jaxcuts._fetch)
    materials = "file"        # instead of `material`: one mesh per MTL material group, mapped by
                              # jaxcuts._assets.load_mesh_file (Kd -> Diffuse, Ks -> BlinnPhong)
    material_map = { "PaperLantern*" = "paper", "*Floor*" = "auto" }  # optional: glob on group
                              # names -> a [materials.NAME], "auto" or "diffuse"; first match wins
    instances = [{ translate = [4, 0, 0] }, { translate = [8, 0, 0], rotate_deg = 90 }]
                              # optional (any file or shape entry): one copy per transform table,
                              # each applied after `transform`

    [[mesh]]                  # a shape made on the fly (jaxcuts._procedural)
    shape = "box"             # center, size (3-vector or number)
    # shape = "plane"         # center, size = [su, sv], normal (default +y), subdivisions (1)
    # shape = "sphere"        # center, radius, segments (32), rings (16); smooth by default
    # shape = "cylinder"      # base (centre of the bottom), axis (+y), radius, height, segments (32),
    #                         # rings (1), caps (true); smooth sides by default
    material = "white"
    transform = { rotate_deg = 15 }             # applied after the shape: scale, rotate, translate

    [[mesh]]                  # a procedural scene (temple, conference, hall)
    shape = "procedural"
    generator = "temple"
    params = { columns_x = 6 }                  # keyword arguments of the generator (optional)
    # Its parts carry the generator's material names with default materials; a [materials.NAME]
    # table of the same name replaces the default, and may omit `type` to change single fields.

    [[light]]                 # explicit point lights: one or an array of positions
    type = "omni"             # position = [x, y, z] or [[x, y, z], ...]; intensity (RGB, W/sr)
    # type = "oriented"       # position, normal, intensity (along the normal, cosine falloff)
    # type = "directional"    # direction (towards the light), irradiance
    [[light]]                 # area emitters, sampled by `count` stratified oriented lights each
    type = "rectangle"        # center, edge_u, edge_v (full edges), radiance, count, two_sided
    # type = "cylinder"       # base, axis, radius, height, radiance, count (lateral surface)
    # type = "sphere"         # center, radius, radiance, count
    center = [0, 1.98, 0]     # an array of centres (base for cylinders) makes one emitter each,
    edge_u = [0.5, 0, 0]      # `count` samples apiece
    edge_v = [0, 0, 0.4]      # the rectangle faces cross(edge_u, edge_v)
    radiance = [17, 12, 4]
    count = 256
    seed = 3                  # optional; default derived from scene.seed and the entry's index
    [[light]]
    type = "mesh"             # an emitting mesh: the triangles of material groups of a [[mesh]]
    mesh = 0                  # the [[mesh]] entry: its index or its `name`
    groups = "PaperLantern"   # regex on group names (default: lantern|lamp|light|emit|candle|bulb)
    radiance = [20, 14, 6]    # count samples over all the matching triangles (every instance),
    count = 4096              # stratified by area; two_sided, seed as for rectangles
    [[light]]
    type = "environment"      # directions importance-sampled from a lat-long HDR map
    file = "sky.exr"          # EXR or .hdr, relative to this file, or "asset:sky_autumn" ... or:
    # sky = { sun_direction = [0.5, 0.6, 0.3], turbidity = 3.0 }   # any sky_image() argument
    count = 4096
    scale = 1.0               # radiance multiplier; rotation_deg turns the map about +y
    [[light]]
    type = "vpl"              # instant radiosity from all the non-VPL lights above
    photons = 5000            # photon paths; each leaves up to `bounces` VPLs
    bounces = 2               # default 2
    clamp = 20                # optional: VPL luminance at most clamp x the mean
    min_distance = 0.05       # optional: bound the VPLs' 1/d^2 by 1/min_distance^2 (scene units;
                              # default 0 = unbounded; docs/design.md §1, the VPL bound)
    seed = 1

Conventions and choices (docs/design.md is silent on these):

- **Emitters are not geometry.** Area emitters, environment maps and VPLs are point / directional
  lights only: they do not occlude. The camera sees an area emitter's radiance where a camera ray
  reaches its emitting side before any geometry (`Scene.emitters`), and an environment's map where
  camera rays miss (`Scene.environments`); VPLs are never seen (`jaxcuts._background`;
  ``render(..., hide_emitters=True)`` keeps both black).
- **VPLs are traced last**, after every other light exists, from all the non-VPL lights together
  (`jaxcuts._sources.instant_radiosity`), with the Embree scene that later renders reuse
  (`Scene.with_lights` keeps it).
- **Seeds.** An entry without `seed` gets one derived from ``(scene.seed, entry index, emitter index)``
  (``numpy.random.SeedSequence``), so adding a light does not reshuffle the others.
- **Overrides** (``-D key=value`` in the CLI, `overrides` here) are dotted paths into the parsed
  file, applied before anything is built; values are TOML values, and a value that does not parse
  (``mesh.0.file=other.obj``) is taken as a bare string. Paths: ``scene.seed``, ``camera.width``,
  ``materials.floor.albedo``, ``mesh.0.file``, ``light.0.count``, ``light.vpl.photons`` (an entry
  selected by its type, or a mesh by its shape / generator, when that is unique),
  ``light.2.sky.turbidity`` (into inline tables). An unknown section, entry or field is an error.
- **Errors** are `jaxcuts.SceneError` (a `ValueError`) with a one-line message
  ``FILE: FIELD: what is wrong`` (a mesh's own checks read ``FILE: mesh 'mesh.N (path)': ...``).
  Degenerate triangles are dropped with a warning; NaN/inf vertices, missing files, unknown fields or
  types, wrong value types and out-of-range numbers are errors.
"""

from __future__ import annotations

import inspect
import sys
import time
import tomllib
import warnings
from pathlib import Path

import numpy as np

from . import _procedural as proc
from ._lights import Lights
# The schema, the typed field readers and the overrides live in _loader_fields; FIELDS,
# parse_overrides and apply_overrides are re-exported here, their documented home.
from ._loader_fields import (CAMERA_FIELDS, FIELDS, LIGHT_FIELDS, MATERIAL_FIELDS, MAX_BOUNCES, MAX_PHOTONS,
                             MAX_TESSELLATION, MESH_FIELDS, SCENE_FIELDS, TOP_LEVEL, TRANSFORM_FIELDS,
                             _boolean, _check_fields, _context, _count, _Err, _number, _numeric_array,
                             _one_line, _REQUIRED, _rgb_field, _string, _vector, apply_overrides,
                             parse_overrides)
from ._scene import BlinnPhong, Camera, Diffuse, Mesh, Scene, SceneError

__all__ = ["load_scene", "build_scene", "parse_overrides", "apply_overrides", "FIELDS"]

# ----------------------------------------------------------------------------------------------
# Building
# ----------------------------------------------------------------------------------------------
def _derived_seed(*key: int) -> int:
    return int(np.random.SeedSequence([int(k) for k in key]).generate_state(1)[0] & 0x7FFFFFFF)


def _material(table: dict, where: str, default=None):
    if not isinstance(table, dict):
        raise _Err(f"{where}: expected a table, got {type(table).__name__}")
    if "type" not in table and default is not None:
        base_type = "blinnphong" if isinstance(default, BlinnPhong) else "diffuse"
    else:
        base_type = _string(table, "type", where, choices=tuple(MATERIAL_FIELDS))
    _check_fields(table, MATERIAL_FIELDS[base_type], where)
    if default is not None and (isinstance(default, BlinnPhong) == (base_type == "blinnphong")):
        base = dict(albedo=default.albedo, **({"specular": default.specular, "exponent": default.exponent}
                                              if isinstance(default, BlinnPhong) else {}))
    else:
        base = {}
    grey = (0.8, 0.8, 0.8) if base_type == "diffuse" else (0.5, 0.5, 0.5)
    albedo = _rgb_field(table, "albedo", where, default=base.get("albedo", grey))
    with _context(where):
        if base_type == "diffuse":
            return Diffuse(albedo=albedo)
        specular = _rgb_field(table, "specular", where, default=base.get("specular", (0.3, 0.3, 0.3)))
        exponent = _number(table, "exponent", where, default=base.get("exponent", 32.0), lo=0, hi=1e5)
        return BlinnPhong(albedo=albedo, specular=specular, exponent=exponent)


def _transform(mesh: dict, where: str, v: np.ndarray, f: np.ndarray):
    if "transform" not in mesh:
        return v, f
    matrix = _matrix(mesh["transform"], f"{where}.transform")
    lin = matrix[:3, :3]
    v = (np.asarray(v, np.float64) @ lin.T + matrix[:3, 3]).astype(np.float32)
    if np.linalg.det(lin) < 0:  # a mirror keeps outward normals outward
        f = f[:, ::-1].copy()
    return v, f


def _resolve_file(name: str, base_dir: Path, field: str) -> Path:
    """A file named in a scene: ``asset:NAME[/FILE]`` (the jaxcuts cache), else relative to the
    scene file. A missing asset says ``run `jaxcuts fetch NAME```."""
    if name.startswith("asset:"):
        from ._fetch import asset_path

        asset, _, member = name[len("asset:"):].partition("/")
        try:
            return asset_path(asset, member or None)
        except SceneError as e:
            raise _Err(f"{field}: {_one_line(e)}") from None
    return (base_dir / name) if not Path(name).is_absolute() else Path(name)


def _matrix(t, w: str) -> np.ndarray:
    """The 4x4 matrix of a transform table (scale, then rotate about `axis`, then translate)."""
    _check_fields(t, TRANSFORM_FIELDS, w)
    scale = _vector(t, "scale", w, default=(1.0, 1.0, 1.0), allow_scalar=True)
    if np.any(scale == 0):
        raise _Err(f"{w}.scale: must be non-zero, got {scale.tolist()}")
    angle = _number(t, "rotate_deg", w, default=0.0)
    axis = _vector(t, "axis", w, default=(0.0, 1.0, 0.0), nonzero=True)
    translate = _vector(t, "translate", w, default=(0.0, 0.0, 0.0))
    out = np.eye(4)
    out[:3, :3] = proc.rotation_matrix(axis, angle) @ np.diag(scale)
    out[:3, 3] = translate
    return out


def _instances(mesh: dict, where: str) -> list[np.ndarray] | None:
    if "instances" not in mesh:
        return None
    items = mesh["instances"]
    if not isinstance(items, list) or not items:
        raise _Err(f"{where}.instances: expected a non-empty array of transform tables")
    return [_matrix(t, f"{where}.instances.{k}") for k, t in enumerate(items)]


def _instance_copy(mesh: Mesh, matrix: np.ndarray, k: int) -> Mesh:
    """`mesh` moved by `matrix` (normals by its inverse transpose; a mirror flips the winding)."""
    lin = matrix[:3, :3]
    v = mesh.vertices.astype(np.float64) @ lin.T + matrix[:3, 3]
    f = mesh.faces[:, ::-1] if np.linalg.det(lin) < 0 else mesh.faces
    n = None if mesh.normals is None else mesh.normals.astype(np.float64) @ np.linalg.inv(lin)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the original already warned about its degenerate faces
        out = Mesh(v, f, material=mesh.material, normals=n, name=f"{mesh.name}#{k}")
    out.group = getattr(mesh, "group", None)
    return out


def _file_materials(m: dict, where: str, base_dir: Path, materials: dict, label, smooth: bool,
                    source: str) -> list[Mesh]:
    """A mesh file with ``materials = "file"``: one Mesh per MTL group (jaxcuts._assets)."""
    from ._assets import load_mesh_file

    if "material" in m:
        raise _Err(f"{where}: give either 'material' or materials = \"file\", not both")
    _string(m, "materials", where, choices=("file",))
    rules = {}
    table = m.get("material_map", {})
    if not isinstance(table, dict):
        raise _Err(f"{where}.material_map: expected a table {{ pattern = material name }}")
    for pattern, mat_name in table.items():
        if not isinstance(mat_name, str):
            raise _Err(f"{where}.material_map.{pattern}: expected a material name, got {mat_name!r}")
        if mat_name in ("auto", "diffuse"):
            rules[pattern] = mat_name
        elif mat_name in materials:
            rules[pattern] = materials[mat_name]
        else:
            known = ", ".join(sorted(materials)) or "none defined"
            raise _Err(f"{where}.material_map.{pattern}: unknown material {mat_name!r} "
                       f"(known: {known}, or 'auto', 'diffuse')")
    path = _resolve_file(_string(m, "file", where), base_dir, f"{where}.file")
    if not path.is_file():
        raise _Err(f"{where}.file: mesh file not found: {path}")
    matrix = _matrix(m["transform"], f"{where}.transform") if "transform" in m else None
    with _context(f"{where}.file"):
        parts = load_mesh_file(path, material_map=rules, transform=matrix, name=label or where)
    if smooth:
        for p in parts:
            if p.normals is None:
                p.normals = proc.vertex_normals(p.vertices, p.faces).astype(np.float32)
    return parts


def _load_mesh_file(mesh: dict, where: str, base_dir: Path):
    name = _string(mesh, "file", where)
    path = _resolve_file(name, base_dir, f"{where}.file")
    if not path.is_file():
        raise _Err(f"{where}.file: mesh file not found: {path}")
    import trimesh

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            tm = trimesh.load(str(path), force="mesh", process=False)
    except Exception as e:  # noqa: BLE001 - trimesh raises many kinds
        raise _Err(f"{where}.file: cannot read {path}: {_one_line(e) or type(e).__name__}") from None
    faces = getattr(tm, "faces", None)
    if faces is None or len(faces) == 0:
        raise _Err(f"{where}.file: {path} holds no triangles")
    return np.asarray(tm.vertices, np.float64), np.asarray(tm.faces, np.int64), path


def _shape(mesh: dict, shape: str, where: str):
    seg = dict(default=32, lo=3, hi=MAX_TESSELLATION)
    if shape == "box":
        return proc.box(_vector(mesh, "center", where, default=(0.0, 0.0, 0.0)),
                        _vector(mesh, "size", where, default=(1.0, 1.0, 1.0), positive=True,
                                allow_scalar=True))
    if shape == "plane":
        return proc.plane(_vector(mesh, "center", where, default=(0.0, 0.0, 0.0)),
                          _vector(mesh, "size", where, n=2, default=(1.0, 1.0), positive=True,
                                  allow_scalar=True),
                          normal=_vector(mesh, "normal", where, default=(0.0, 1.0, 0.0), nonzero=True),
                          subdivisions=_count(mesh, "subdivisions", where, default=1, hi=MAX_TESSELLATION))
    if shape == "sphere":
        return proc.uv_sphere(_vector(mesh, "center", where, default=(0.0, 0.0, 0.0)),
                              _number(mesh, "radius", where, default=1.0, lo=0, lo_open=True),
                              segments=_count(mesh, "segments", where, **seg),
                              rings=_count(mesh, "rings", where, default=16, lo=2, hi=MAX_TESSELLATION))
    if shape == "cylinder":
        return proc.cylinder(_vector(mesh, "base", where, default=(0.0, 0.0, 0.0)),
                             _vector(mesh, "axis", where, default=(0.0, 1.0, 0.0), nonzero=True),
                             _number(mesh, "radius", where, default=0.5, lo=0, lo_open=True),
                             _number(mesh, "height", where, default=1.0, lo=0, lo_open=True),
                             segments=_count(mesh, "segments", where, **seg),
                             rings=_count(mesh, "rings", where, default=1, hi=MAX_TESSELLATION),
                             caps=_boolean(mesh, "caps", where, default=True))
    raise AssertionError(shape)


def _meshes(data: dict, materials: dict, base_dir: Path, source: str,
            per_entry: dict | None = None) -> list[Mesh]:
    entries = data.get("mesh")
    if entries is None:
        raise _Err("mesh: the scene has no geometry (add at least one [[mesh]] table)")
    if not isinstance(entries, list) or not entries:
        raise _Err("mesh: expected a non-empty array of tables ([[mesh]])")
    out: list[Mesh] = []
    starts: list[int] = []
    for i, m in enumerate(entries):
        where = f"mesh.{i}"
        starts.append(len(out))
        if not isinstance(m, dict):
            raise _Err(f"{where}: expected a table, got {type(m).__name__}")
        if ("file" in m) == ("shape" in m):
            raise _Err(f"{where}: give exactly one of 'file' or 'shape' "
                       f"(shapes: {', '.join(k for k in MESH_FIELDS if k != 'file')})")
        shape = "file" if "file" in m else _string(m, "shape", where,
                                                    choices=tuple(k for k in MESH_FIELDS if k != "file"))
        _check_fields(m, MESH_FIELDS[shape], where)
        label = _string(m, "name", where, default=None)
        smooth = _boolean(m, "smooth", where, default=shape in ("sphere", "cylinder"))
        if shape == "file" and "materials" in m:
            out.extend(_file_materials(m, where, base_dir, materials, label, smooth, source))
            continue
        if shape == "procedural":
            gen = _string(m, "generator", where, choices=tuple(proc.GENERATORS))
            params = m.get("params", {})
            allowed = tuple(proc.generator_parameters(gen))
            _check_fields(params, allowed, f"{where}.params", "parameter")
            for k, val in params.items():
                default = proc.generator_parameters(gen)[k]
                ok = (isinstance(val, (int, float)) and not isinstance(val, bool)
                      and (isinstance(val, int) or not isinstance(default, int)))
                if not ok:
                    kind = "an integer" if isinstance(default, int) else "a number"
                    raise _Err(f"{where}.params.{k}: expected {kind}, got {val!r}")
                if val <= 0:
                    raise _Err(f"{where}.params.{k}: must be positive, got {val!r}")
            with _context(f"{where}.params"):
                parts, defaults = proc.cached_generate(gen, **params)
            for v, f, mat_name in parts:
                if mat_name in materials:
                    mat = materials[mat_name]
                else:
                    mat = defaults[mat_name]
                v, f = _transform(m, where, v, f)
                out.append(_make_mesh(v, f, mat, smooth, f"{label or where}:{mat_name}", source))
            continue
        mat_name = _string(m, "material", where)
        if mat_name not in materials:
            known = ", ".join(sorted(materials)) or "none defined"
            raise _Err(f"{where}.material: unknown material {mat_name!r} (known: {known})")
        if shape == "file":
            v, f, path = _load_mesh_file(m, where, base_dir)
            name = f"{where} ({m['file']})" if label is None else f"{label} ({m['file']})"
        else:
            with _context(where):
                v, f = _shape(m, shape, where)
            name = label or f"{where} ({shape})"
        v, f = _transform(m, where, v, f)
        out.append(_make_mesh(v, f, materials[mat_name], smooth, name, source))
    return _instances_and_entries(entries, out, starts, per_entry)


def _instances_and_entries(entries: list, out: list, starts: list, per_entry: dict | None) -> list:
    """Replace each entry's meshes by their `instances` copies; record each entry's meshes in
    `per_entry` by index and by `name` (for lights of type "mesh")."""
    result: list[Mesh] = []
    bounds = starts + [len(out)]
    for i, m in enumerate(entries):
        own = out[bounds[i]:bounds[i + 1]]
        matrices = _instances(m, f"mesh.{i}")
        if matrices is not None:
            own = [_instance_copy(p, t, k) for k, t in enumerate(matrices) for p in own]
        result.extend(own)
        if per_entry is not None:
            per_entry[i] = own
            if isinstance(m.get("name"), str):
                per_entry[m["name"]] = own
    return result


def _make_mesh(v, f, material, smooth: bool, name: str, source: str) -> Mesh:
    normals = None
    if smooth and np.all(np.isfinite(v)):
        normals = proc.vertex_normals(v, f)
    # Mesh checks NaN/inf vertices and drops degenerate triangles (with a warning naming the file).
    return Mesh(v, f, material=material, normals=normals, name=name, source=source)


def _area_emitter(light: dict, kind: str, where: str, seeds, emitters: list | None = None) -> list[Lights]:
    """An analytic emitter entry's lights, one emitter per centre; each one's surface, as the
    camera sees it, is appended to `emitters` (`jaxcuts._background.AreaEmitter`)."""
    from . import _sources as src
    from ._background import AreaEmitter

    count = _count(light, "count", where)
    radiance = _rgb_field(light, "radiance", where)
    key = "base" if kind == "cylinder" else "center"
    centres = _vector(light, key, where, many=True)
    centres = centres.reshape(-1, 3)
    out = []
    with _context(where):
        for j, c in enumerate(centres):
            seed = seeds(j)
            if kind == "rectangle":
                edge_u, edge_v = _vector(light, "edge_u", where), _vector(light, "edge_v", where)
                two_sided = _boolean(light, "two_sided", where, default=False)
                out.append(src.rectangle_emitter(c, edge_u, edge_v, radiance, count, seed=seed,
                                                 two_sided=two_sided))
                surface = AreaEmitter.rectangle(c, edge_u, edge_v, radiance, two_sided=two_sided)
            elif kind == "cylinder":
                axis = _vector(light, "axis", where, default=(0.0, 1.0, 0.0), nonzero=True)
                radius = _number(light, "radius", where, lo=0, lo_open=True)
                height = _number(light, "height", where, lo=0, lo_open=True)
                out.append(src.cylinder_emitter(c, axis, radius, height, radiance, count, seed=seed))
                surface = AreaEmitter.cylinder(c, axis, radius, height, radiance)
            else:
                radius = _number(light, "radius", where, lo=0, lo_open=True)
                out.append(src.sphere_emitter(c, radius, radiance, count, seed=seed))
                surface = AreaEmitter.sphere(c, radius, radiance)
            if emitters is not None:
                emitters.append(surface)
    return out


def _mesh_emitter(light: dict, where: str, per_entry: dict, seed: int, emitters: list | None = None) -> Lights:
    """A mesh emitter entry's lights; its triangles, as the camera sees them, are appended to
    `emitters` (`jaxcuts._background.AreaEmitter`)."""
    from ._assets import LIGHT_PATTERN, find_groups, mesh_emitter
    from ._background import AreaEmitter

    ref = light.get("mesh", _REQUIRED)
    if ref is _REQUIRED:
        raise _Err(f"{where}.mesh: missing required field (the index or name of a [[mesh]] entry)")
    if isinstance(ref, bool) or not isinstance(ref, (int, str)) or ref not in per_entry:
        names = [k for k in per_entry if isinstance(k, str)]
        raise _Err(f"{where}.mesh: no [[mesh]] entry {ref!r} (indices 0..{sum(isinstance(k, int) for k in per_entry) - 1}"
                   f"{', names: ' + ', '.join(names) if names else ''})")
    pattern = _string(light, "groups", where, default=LIGHT_PATTERN)
    with _context(f"{where}.groups"):
        chosen = find_groups(per_entry[ref], pattern)
    if not chosen:
        groups = sorted({getattr(p, "group", None) or p.name for p in per_entry[ref]})
        shown = ", ".join(groups[:8]) + (", ..." if len(groups) > 8 else "")
        raise _Err(f"{where}.groups: {pattern!r} matches no group of mesh {ref!r} (groups: {shown})")
    count = _count(light, "count", where)
    radiance = _rgb_field(light, "radiance", where)
    two_sided = _boolean(light, "two_sided", where, default=False)
    with _context(where):
        lights = mesh_emitter(chosen, radiance, count, seed=seed, two_sided=two_sided)
    if emitters is not None:
        emitters.append(AreaEmitter.meshes(chosen, radiance, two_sided=two_sided))
    return lights


def _environment(light: dict, where: str, base_dir: Path, seed: int, environments: list) -> Lights:
    """An environment entry's lights; its map, as the camera sees it, is appended to
    `environments` (`jaxcuts._background.EnvironmentMap`)."""
    from . import _sources as src
    from ._background import EnvironmentMap

    if ("file" in light) == ("sky" in light):
        raise _Err(f"{where}: give exactly one of 'file' or 'sky'")
    count = _count(light, "count", where)
    scale = _number(light, "scale", where, default=1.0, lo=0, lo_open=True)
    rotation = _number(light, "rotation_deg", where, default=0.0)
    if "file" in light:
        name = _string(light, "file", where)
        path = _resolve_file(name, base_dir, f"{where}.file")
        if not path.is_file():
            raise _Err(f"{where}.file: environment map not found: {path}")
        with _context(f"{where}.file"):
            image = src.read_environment(path)
    else:
        sky = light["sky"]
        allowed = tuple(inspect.signature(src.sky_image).parameters)
        _check_fields(sky, allowed, f"{where}.sky", "sky parameter")
        with _context(f"{where}.sky"):
            for k, val in sky.items():  # type check numbers early for a precise message
                _numeric_array(val, k, f"{where}.sky", None, allow_scalar=True)
            image = src.sky_image(**sky)
    with _context(where):
        lights = src.environment_lights(image, count, seed=seed, scale=scale, rotation_deg=rotation)
    environments.append(EnvironmentMap(np.asarray(image, np.float32), float(scale), float(rotation)))
    return lights


def _explicit(light: dict, kind: str, where: str) -> Lights:
    with _context(where):
        if kind == "directional":
            d = _vector(light, "direction", where, many=True, nonzero=True).reshape(-1, 3)
            e = _rgb_field(light, "irradiance", where, per_row=True)
            return Lights.directional(d, e)
        p = _vector(light, "position", where, many=True).reshape(-1, 3)
        i = _rgb_field(light, "intensity", where, per_row=True)
        if kind == "omni":
            return Lights.omni(p, i)
        nrm = _vector(light, "normal", where, many=True, nonzero=True).reshape(-1, 3)
        if len(nrm) == 1 and len(p) > 1:
            nrm = np.repeat(nrm, len(p), axis=0)
        return Lights.oriented(p, nrm, i)


def _log(progress: bool, msg: str):
    if progress:
        print(f"[jaxcuts] {msg}", file=sys.stderr, flush=True)


def build_scene(data: dict, *, base_dir=".", source: str | None = None, width: int | None = None,
                height: int | None = None, progress: bool = False) -> Scene:
    """Build a `Scene` from a parsed scene dict (the TOML's content, overrides applied).

    **Arguments:** `data` (see the module docstring), `base_dir` (where relative file paths start),
    `source` (the file name for messages), `width` / `height` (override the camera resolution),
    `progress` (stage timings on stderr).

    **Returns:** a `Scene` whose ``info`` holds the per-entry light counts and load timings.
    """
    src = source or "<scene>"
    try:
        return _build(data, Path(base_dir), src, width, height, progress)
    except SceneError as e:
        msg = _one_line(e)
        if not msg.startswith(f"{src}:"):
            msg = f"{src}: {msg}"
        raise SceneError(msg) from None


def _build(data, base_dir: Path, src: str, width, height, progress) -> Scene:
    """The sections in order: [scene], [camera], [materials.*], [[mesh]], [[light]] (VPLs last:
    they are traced in the scene the other lights light)."""
    t_start = time.perf_counter()
    unknown = [k for k in data if k not in TOP_LEVEL]
    if unknown:
        raise _Err(f"{unknown[0]}: unknown section (allowed: {', '.join(TOP_LEVEL)})")
    name, scene_seed = _scene_table(data, src)
    camera = _camera(data, width, height)
    materials = _materials(data)
    t0 = time.perf_counter()
    per_entry: dict = {}
    meshes = _meshes(data, materials, base_dir, src, per_entry)
    t_geometry = time.perf_counter() - t0
    n_tri = sum(len(m.faces) for m in meshes)
    _log(progress, f"{src}: {n_tri:,} triangles in {len(meshes)} meshes ({t_geometry:.2f} s)")
    t0 = time.perf_counter()
    environments: list = []  # what the camera sees on a miss (jaxcuts._background)
    emitters: list = []  # the area emitters' surfaces the camera sees (jaxcuts._background)
    primary_lights, vpl_entries, light_info = _primary_lights(data, per_entry, base_dir, scene_seed,
                                                              environments, emitters)
    t_lights = time.perf_counter() - t0
    if vpl_entries and len(primary_lights) == 0:
        raise _Err(f"{vpl_entries[0][2]}: VPLs need at least one non-VPL light to be traced from")
    with _context("scene"):
        scene = Scene(meshes, primary_lights, camera, name=name, source=src,
                      environments=environments, emitters=emitters)
    _log(progress, f"{src}: {len(primary_lights):,} lights sampled ({t_lights:.2f} s)")
    t_vpl = t_embree = 0.0
    if vpl_entries:
        scene, t_embree, t_vpl = _with_vpls(scene, primary_lights, vpl_entries, light_info, src, progress)
    scene.info.update(
        file=src, seed=scene_seed, light_entries=light_info, light_counts=scene.lights.counts(),
        time_geometry_s=t_geometry, time_lights_s=t_lights, time_embree_build_s=t_embree,
        time_vpl_s=t_vpl, time_load_s=time.perf_counter() - t_start,
    )
    return scene


def _scene_table(data: dict, src: str) -> tuple[str, int]:
    """[scene]: the name (default: the file's stem) and the base seed."""
    meta = data.get("scene", {})
    _check_fields(meta, SCENE_FIELDS, "scene")
    name = _string(meta, "name", "scene", default=Path(src).stem)
    scene_seed = _count(meta, "seed", "scene", default=0, lo=0, hi=2 ** 31 - 1)
    _string(meta, "description", "scene", default=None)
    return name, scene_seed


def _camera(data: dict, width, height) -> Camera:
    """[camera], its resolution replaced by `width` / `height` when given."""
    if "camera" not in data:
        raise _Err("camera: missing required section [camera]")
    cam = data["camera"]
    _check_fields(cam, CAMERA_FIELDS, "camera")
    w = width if width is not None else _count(cam, "width", "camera", default=640, hi=16384)
    h = height if height is not None else _count(cam, "height", "camera", default=480, hi=16384)
    with _context("camera"):
        return Camera(eye=tuple(_vector(cam, "eye", "camera")),
                      target=tuple(_vector(cam, "target", "camera")),
                      up=tuple(_vector(cam, "up", "camera", default=(0.0, 1.0, 0.0), nonzero=True)),
                      fov_deg=_number(cam, "fov_deg", "camera", default=60.0, lo=0, hi=180, lo_open=True,
                                      hi_open=True),
                      width=w, height=h)


def _materials(data: dict) -> dict:
    """[materials.*] by name; a table named like a procedural generator's material starts from
    the generator's default for it."""
    mats_t = data.get("materials", {})
    if not isinstance(mats_t, dict):
        raise _Err("materials: expected tables [materials.NAME]")
    gen_defaults: dict = {}
    for m in data.get("mesh", []) if isinstance(data.get("mesh"), list) else []:
        if isinstance(m, dict) and m.get("shape") == "procedural" and m.get("generator") in proc.GENERATORS:
            gen_defaults.update(proc.generate_materials(m["generator"]))
    materials = {}
    for mname, table in mats_t.items():
        materials[mname] = _material(table, f"materials.{mname}", gen_defaults.get(mname))
    return materials


def _primary_lights(data: dict, per_entry: dict, base_dir: Path, scene_seed: int, environments: list,
                    emitters: list | None = None):
    """[[light]] but VPLs: ``(the lights, concatenated; the VPL entries as (index, table, field,
    seed) to trace later; one info dict per non-VPL entry)``; each environment entry's map is
    appended to `environments`, each area emitter's surface to `emitters`."""
    entries = data.get("light")
    if entries is None or (isinstance(entries, list) and not entries):
        raise _Err("light: the scene has no lights (add at least one [[light]] table)")
    if not isinstance(entries, list):
        raise _Err("light: expected an array of tables ([[light]])")
    primary: list[Lights] = []
    vpl_entries = []
    light_info = []
    for i, light in enumerate(entries):
        where = f"light.{i}"
        if not isinstance(light, dict):
            raise _Err(f"{where}: expected a table, got {type(light).__name__}")
        kind = _string(light, "type", where, choices=tuple(LIGHT_FIELDS))
        _check_fields(light, LIGHT_FIELDS[kind], where)
        explicit_seed = _count(light, "seed", where, default=None, lo=0, hi=2 ** 31 - 1)

        def seeds(j, i=i, s=explicit_seed):
            return (s + j) if s is not None else _derived_seed(scene_seed, i, j)

        if kind == "vpl":
            vpl_entries.append((i, light, where, seeds(0)))
            continue
        if kind in ("omni", "oriented", "directional"):
            lights = [_explicit(light, kind, where)]
        elif kind == "mesh":
            lights = [_mesh_emitter(light, where, per_entry, seeds(0), emitters)]
        elif kind in ("rectangle", "cylinder", "sphere"):
            lights = _area_emitter(light, kind, where, seeds, emitters)
        else:
            lights = [_environment(light, where, base_dir, seeds(0), environments)]
        n = sum(len(x) for x in lights)
        primary.extend(lights)
        light_info.append(dict(entry=where, type=kind, lights=n))
    return Lights.concat(primary), vpl_entries, light_info


def _with_vpls(scene: Scene, primary_lights: Lights, vpl_entries: list, light_info: list, src: str,
               progress: bool):
    """Trace the VPL entries from the primary lights (instant radiosity) and add them; their info
    goes into `light_info` at their entries' places. Returns ``(scene, Embree build s, tracing s)``."""
    from . import _sources as sources
    from ._embree import tracer_for

    t0 = time.perf_counter()
    tracer = tracer_for(scene)
    t_embree = time.perf_counter() - t0
    t0 = time.perf_counter()
    vpls = []
    for i, light, where, seed in vpl_entries:
        photons = _count(light, "photons", where, hi=MAX_PHOTONS)
        bounces = _count(light, "bounces", where, default=2, hi=MAX_BOUNCES)
        clamp = _number(light, "clamp", where, default=None, lo=0, lo_open=True)
        min_distance = _number(light, "min_distance", where, default=0.0, lo=0)
        with _context(where):
            v = sources.instant_radiosity(scene, tracer, primary_lights, photons=photons,
                                          bounces=bounces, clamp=clamp, min_distance=min_distance,
                                          seed=seed)
        if len(v) == 0:
            # stacklevel 4 = build_scene's caller (frames: this step, _build, build_scene, it)
            warnings.warn(f"{src}: {where}: instant radiosity left no VPLs (every photon escaped)",
                          stacklevel=4)
        vpls.append(v)
        light_info.insert(i, dict(entry=where, type="vpl", lights=len(v)))
    t_vpl = time.perf_counter() - t0
    tracer.reset_stats()
    scene = scene.with_lights(Lights.concat([primary_lights, *vpls]))
    _log(progress, f"{src}: {sum(len(v) for v in vpls):,} VPLs traced (Embree build {t_embree:.2f} s, "
                   f"tracing {t_vpl:.2f} s)")
    return scene, t_embree, t_vpl


def load_scene(path, overrides: dict | list[str] | None = None, *, width: int | None = None,
               height: int | None = None, progress: bool = False) -> Scene:
    """Load a scene file (the TOML format of this module's docstring, or a Mitsuba 3 ``.xml``).

    **Arguments:**

    - `path`: the ``.toml`` file; relative mesh / map paths inside it start at its folder. A
      ``.xml`` file is a Mitsuba 3 scene, read by `jaxcuts.from_mitsuba` (its overrides there).
    - `overrides`: ``{"camera.width": 320}`` or ``["light.vpl.photons=5000", ...]``, applied to the
      parsed file before anything is built (see the module docstring).
    - `width`, `height`: override the camera resolution (after `overrides`).
    - `progress`: report the stages and their times on stderr.

    **Returns:** a `jaxcuts.Scene` (``scene.info`` has light counts per entry and load timings).

    Every problem raises `jaxcuts.SceneError` with a one-line message naming the file and the field.
    """
    p = Path(path)
    src = str(path)
    if p.suffix.lower() == ".xml":
        from ._mitsuba import load_mitsuba_file

        return load_mitsuba_file(p, overrides, width=width, height=height, progress=progress)
    if not p.is_file():
        raise SceneError(f"{src}: scene file not found")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise SceneError(f"{src}: cannot read the file ({_one_line(e)})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SceneError(f"{src}: TOML syntax error: {_one_line(e)}") from None
    try:
        apply_overrides(data, overrides)
    except SceneError as e:
        raise SceneError(f"{src}: {_one_line(e)}") from None
    return build_scene(data, base_dir=p.parent, source=src, width=width, height=height, progress=progress)
