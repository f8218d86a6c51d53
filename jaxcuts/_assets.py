"""Mesh files (OBJ with MTL, PLY, ...) into `jaxcuts.Mesh` objects, one per material group.

Real assets arrive as OBJ files whose faces are grouped by ``usemtl`` material, with a ``.mtl``
file beside them. `load_mesh_file` reads them with trimesh (``group_material=True``: one trimesh
per material), keeps each group as its own `Mesh` named after its material, and maps the MTL
material to the two BRDFs of docs/design.md §1. `find_groups` picks groups by name (lanterns, lamps,
lights) so a scene can turn them into area emitters.

MTL -> jaxcuts material (``material_map="auto"``), written down as docs/design.md asks:

1. ``Kd`` (diffuse colour); when a ``map_Kd`` texture exists and loads, ``Kd`` is multiplied by
   the texture's mean colour, decoded from sRGB to linear (a texture is an sRGB image); the
   renderer has one albedo per material, so the mean is the colour that conserves the
   texture's average reflectance.
2. The lobe is kept (``BlinnPhong(albedo=Kd, specular=Ks, exponent=Ns)``) when the material asks
   for highlights (``illum`` absent or ``>= 2``), ``max(Ks) >= 0.02`` and ``Ns >= 1``; otherwise
   ``Diffuse(albedo=Kd)``. ``Ns`` is clipped to ``[1, 10000]``.
3. Energy: MTL files do not conserve energy (Blender's default export is ``Kd 0.64``, ``Ks 0.5``),
   but instant radiosity needs reflectance below one. The albedo is clipped to ``[0, 0.95]``
   and, when ``max over RGB of (albedo + specular) > 0.95``, both are scaled by the same factor
   so that the sum is 0.95 (the lobe's normalisation ``(n + 8) / (8 pi)`` makes its directional
   albedo about ``specular``).
4. ``Ke`` (emission), the MTL name and the raw values are kept in ``mesh.mtl`` (a dict) for the
   scene to use; emission is not a material here (emitters are lights, docs/design.md §1).

Groups without an MTL material (PLY and other files, OBJ without ``mtllib``, or a material with
neither ``Kd`` nor a loadable ``map_Kd``) get `default_material`.
"""

from __future__ import annotations

import fnmatch
import math
import os
import re
import warnings
from pathlib import Path

import numpy as np

from ._scene import BlinnPhong, Diffuse, Mesh, SceneError

LIGHT_PATTERN = r"lantern|lamp|light|emit|candle|bulb"
"""Default `find_groups` pattern: group names that usually are light fittings."""

MAX_REFLECTANCE = 0.95
SPECULAR_MIN = 0.02


def transform_matrix(translate=(0.0, 0.0, 0.0), rotate_deg=(0.0, 0.0, 0.0), scale=1.0) -> np.ndarray:
    """A 4x4 affine transform: scale, then rotate about X, Y, Z (degrees, in that order), then translate.

    **Arguments:**

    - `translate`: `(3,)`.
    - `rotate_deg`: `(3,)` Euler angles in degrees, applied about the fixed X, then Y, then Z axes
      (``R = Rz @ Ry @ Rx``).
    - `scale`: a number or `(3,)` per axis.

    **Returns:** `(4, 4)` float64, acting on column vectors: ``p' = M @ [p, 1]``.
    """
    s = np.broadcast_to(np.asarray(scale, np.float64), (3,))
    ax, ay, az = (math.radians(float(a)) for a in np.broadcast_to(np.asarray(rotate_deg, float), (3,)))
    cx, sx = math.cos(ax), math.sin(ax)
    cy, sy = math.cos(ay), math.sin(ay)
    cz, sz = math.cos(az), math.sin(az)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    m = np.eye(4)
    m[:3, :3] = rz @ ry @ rx @ np.diag(s)
    m[:3, 3] = np.asarray(translate, np.float64)
    return m


def _check_transform(transform, source) -> np.ndarray | None:
    if transform is None:
        return None
    m = np.asarray(transform, dtype=np.float64)
    if m.shape == (3, 4):
        m = np.vstack([m, [0, 0, 0, 1]])
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise SceneError(f"{source}: transform must be a finite 4x4 (or 3x4) matrix, got shape {m.shape}")
    if abs(np.linalg.det(m[:3, :3])) < 1e-12:
        raise SceneError(f"{source}: transform is singular")
    return m


def _srgb_to_linear(c: np.ndarray) -> np.ndarray:
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _texture_mean(image) -> np.ndarray | None:
    """Mean linear RGB of a PIL image (sRGB-decoded, alpha ignored), or None."""
    try:
        arr = np.asarray(image.convert("RGB"), dtype=np.float64) / 255.0
    except Exception:  # a texture that does not decode is not fatal: Kd alone is used
        return None
    if arr.size == 0:
        return None
    return _srgb_to_linear(arr).reshape(-1, 3).mean(axis=0)


def _floats(value, n):
    """An MTL field as floats (trimesh keeps unknown fields as lists of strings)."""
    if value is None:
        return None
    try:
        arr = np.asarray(value, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        try:
            arr = np.asarray([float(x) for x in " ".join(map(str, value)).split()])
        except ValueError:
            return None
    if arr.size == 0:
        return None
    if n == 3 and arr.size == 1:
        arr = np.repeat(arr, 3)
    return arr[:n]


def mtl_material(kd, ks=None, ns=None, illum=None, texture_mean=None):
    """The `Diffuse` or `BlinnPhong` of one MTL material (rules 1-3 of the module docstring).

    **Arguments:** `kd`, `ks`: RGB; `ns`: the MTL exponent; `illum`: the MTL illumination model;
    `texture_mean`: linear mean colour of ``map_Kd`` or None.
    """
    albedo = np.asarray(kd, np.float64)
    if texture_mean is not None:
        albedo = albedo * np.asarray(texture_mean, np.float64)
    albedo = np.clip(albedo, 0.0, MAX_REFLECTANCE)
    spec = np.zeros(3) if ks is None else np.clip(np.asarray(ks, np.float64), 0.0, 1.0)
    ns = 0.0 if ns is None else float(ns)
    glossy = (illum is None or illum >= 2) and spec.max() >= SPECULAR_MIN and ns >= 1.0
    if not glossy:
        return Diffuse(albedo=tuple(albedo))
    total = float((albedo + spec).max())
    if total > MAX_REFLECTANCE:
        albedo, spec = albedo * (MAX_REFLECTANCE / total), spec * (MAX_REFLECTANCE / total)
    return BlinnPhong(albedo=tuple(albedo), specular=tuple(spec), exponent=float(np.clip(ns, 1.0, 1e4)))


def _mtl_info(geom) -> dict | None:
    """Raw MTL fields of a trimesh geometry's material, or None when it has no MTL material.

    Only OBJ files are asked (trimesh gives PLY files with texture coordinates a placeholder
    material with a 2x2 image, which is not the file's).
    """
    visual = getattr(geom, "visual", None)
    mat = getattr(visual, "material", None)
    if mat is None:
        return None
    kw = getattr(mat, "kwargs", None) or {}
    image = getattr(mat, "image", None)
    kd = _floats(kw.get("kd"), 3)
    if kd is None and image is None:
        return None  # trimesh's placeholder material (PLY with uv, ...): no MTL data
    if kd is None:
        kd = np.ones(3)
    illum = _floats(kw.get("illum"), 1)
    return dict(name=str(getattr(mat, "name", "") or ""), kd=kd, ks=_floats(kw.get("ks"), 3),
                ns=(None if _floats(kw.get("ns"), 1) is None else float(_floats(kw.get("ns"), 1)[0])),
                illum=None if illum is None else int(illum[0]),
                ke=_floats(kw.get("ke"), 3), image=image)


def _file_order(path: Path, geoms: list) -> list:
    """Sort an OBJ's groups by the first ``usemtl`` of their material (trimesh's order is not)."""
    first: dict[str, int] = {}
    with open(path, "rb") as f:
        for i, line in enumerate(re.findall(rb"^[ \t]*usemtl[ \t]+([^\r\n]*)", f.read(), re.MULTILINE)):
            first.setdefault(line.strip().decode("utf-8", "replace"), i)

    def key(item):
        info = _mtl_info(item[1])
        return first.get(info["name"] if info else str(item[0]), len(first))

    return sorted(geoms, key=key)


def _resolve_rule(material_map, name):
    """The rule (a material, "auto" or "diffuse") for a group name."""
    if isinstance(material_map, dict):
        for pattern, rule in material_map.items():
            if fnmatch.fnmatchcase(name.lower(), str(pattern).lower()):
                return rule
        return "auto"
    return material_map


def load_mesh_file(path, *, material_map="auto", transform=None, default_material=None,
                   name: str | None = None) -> list[Mesh]:
    """Load a mesh file as one `Mesh` per material group.

    **Arguments:**

    - `path`: an OBJ (its ``mtllib`` is read from beside it), PLY, or anything trimesh loads.
    - `material_map`: how materials are chosen:
      ``"auto"`` (the MTL mapping of the module docstring), ``"diffuse"`` (the same but always
      `Diffuse`, Ks ignored), a `Diffuse`/`BlinnPhong` (for every group), or a dict
      ``{glob pattern: rule}`` matched case-insensitively against group names, first match
      wins, where a rule is a material, ``"auto"`` or ``"diffuse"``; unmatched groups: ``"auto"``.
    - `transform`: optional `(4, 4)` affine matrix applied to vertices (normals by its inverse
      transpose); see `transform_matrix`.
    - `default_material`: for groups with no MTL material (default ``Diffuse((0.8, 0.8, 0.8))``).
    - `name`: prefix for mesh names (default: the file's stem); a mesh is named
      ``"{name}:{material}"``.

    **Returns:** a list of `Mesh` in file order (of each material's first ``usemtl``); each also
    has ``mesh.group`` (the material group's name), ``mesh.dropped_triangles`` (degenerate ones)
    and ``mesh.mtl``: a dict with the MTL ``name``, ``kd``, ``ks``, ``ns``, ``illum``, ``ke``
    (None when absent) and ``texture`` (whether a ``map_Kd`` was used), or None for groups with
    no MTL material. Vertex normals are
    kept only when the file has them (OBJ ``vn``, PLY ``nx ny nz``); otherwise faces are flat.

    Raises `SceneError` naming the file when it is missing or holds no triangles.
    """
    path = Path(path)
    source = os.fspath(path)
    if not path.is_file():
        raise SceneError(f"{source}: mesh file not found")
    m = _check_transform(transform, source)
    default_material = default_material if default_material is not None else Diffuse((0.8, 0.8, 0.8))
    prefix = name if name is not None else path.stem
    is_obj = path.suffix.lower() == ".obj"
    meshes = []
    for geom_name, g, tf in _geometries(path, source, is_obj):
        full = tf if m is None else m @ tf
        verts, faces, normals = _placed(g, full)
        info = _mtl_info(g) if is_obj else None
        group = info["name"] if info and info["name"] else str(geom_name)
        material = _group_material(_resolve_rule(material_map, group), info, default_material, group, source)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # degenerate triangles of real scans: counted below
            mesh = Mesh(verts, faces, material=material, normals=normals, name=f"{prefix}:{group}",
                        source=source)
        mesh.group = group
        mesh.dropped_triangles = len(faces) - len(mesh.faces)
        if info is not None:
            mesh.mtl = dict(name=info["name"], kd=info["kd"], ks=info["ks"], ns=info["ns"],
                            illum=info["illum"], ke=info["ke"],
                            texture=info["image"] is not None)
        else:
            mesh.mtl = None
        meshes.append(mesh)
    return meshes


def _geometries(path: Path, source: str, is_obj: bool) -> list:
    """``(name, trimesh.Trimesh, 4x4 node transform)`` of every non-empty geometry of the file (a
    trimesh Scene is flattened through its graph), an OBJ's in file order."""
    import trimesh

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            loaded = trimesh.load(path, process=False, group_material=True)
    except Exception as e:  # trimesh raises many kinds for broken files
        raise SceneError(f"{source}: cannot load mesh ({type(e).__name__}: {e})") from None
    if isinstance(loaded, trimesh.Scene):
        geoms = []
        for node in loaded.graph.nodes_geometry:
            tf, geom_name = loaded.graph[node]
            g = loaded.geometry[geom_name]
            if isinstance(g, trimesh.Trimesh) and len(g.faces):
                geoms.append((geom_name, g, np.asarray(tf, np.float64)))
    elif isinstance(loaded, trimesh.Trimesh):
        geoms = [(path.stem, loaded, np.eye(4))]
    else:
        geoms = []
    if not geoms:
        raise SceneError(f"{source}: no triangles in mesh file")
    if is_obj and len(geoms) > 1:
        geoms = _file_order(path, geoms)
    return geoms


def _placed(g, full: np.ndarray):
    """A geometry's ``(vertices, faces, normals or None)`` moved by `full`: the file's own normals
    only, by the inverse transpose; a group's own vertices only."""
    verts = np.asarray(g.vertices, np.float64)
    verts = verts @ full[:3, :3].T + full[:3, 3]
    normals = None
    if "vertex_normals" in g._cache and len(g.vertex_normals) == len(verts):
        normal_matrix = np.linalg.inv(full[:3, :3]).T
        normals = np.asarray(g.vertex_normals, np.float64) @ normal_matrix.T
        if not np.all(np.isfinite(normals)) or np.any(np.linalg.norm(normals, axis=1) < 1e-12):
            normals = None
    faces = np.asarray(g.faces)
    if np.linalg.det(full[:3, :3]) < 0:
        faces = faces[:, ::-1]  # a mirror keeps the winding outward
    if verts.shape[0] > 0 and faces.size:
        used, inverse = np.unique(faces.ravel(), return_inverse=True)
        if len(used) < len(verts):  # a group of a shared vertex list: keep its own vertices
            verts, faces = verts[used], inverse.reshape(faces.shape)
            normals = None if normals is None else normals[used]
    return verts, faces, normals


def _group_material(rule, info: dict | None, default_material, group: str, source: str):
    """The material of a group under its `material_map` rule (a material, "auto" or "diffuse")."""
    if isinstance(rule, (Diffuse, BlinnPhong)):
        return rule
    if rule in ("auto", "diffuse"):
        if info is None:
            return default_material
        tex = _texture_mean(info["image"]) if info["image"] is not None else None
        return mtl_material(info["kd"], None if rule == "diffuse" else info["ks"],
                            info["ns"], info["illum"], tex)
    raise SceneError(f"{source}: material_map rule for {group!r} must be a material, "
                     f"'auto' or 'diffuse', got {rule!r}")


def find_groups(meshes, pattern=LIGHT_PATTERN) -> list[Mesh]:
    """The meshes whose group name (``mesh.group``, else ``mesh.name``) matches `pattern`.

    **Arguments:**

    - `meshes`: from `load_mesh_file`.
    - `pattern`: a regular expression, searched case-insensitively, or a list of them (any
      matches); default `LIGHT_PATTERN`
      (lantern, lamp, light, emit, candle, bulb).

    **Returns:** the matching meshes, in order (for area emitters, `jaxcuts.Lights`).
    """
    patterns = [pattern] if isinstance(pattern, str) else list(pattern)
    try:
        regexes = [re.compile(p, re.IGNORECASE) for p in patterns]
    except re.error as e:
        raise SceneError(f"find_groups: bad pattern ({e})") from None
    return [mesh for mesh in meshes
            if any(r.search(getattr(mesh, "group", None) or mesh.name) for r in regexes)]


def mesh_emitter(meshes, radiance, count, *, seed=0, two_sided=False):
    r"""Point lights for triangle meshes that emit uniform radiance (lanterns, lamp shades).

    The triangles of all `meshes` form one emitter of total area ``A``. Sample ``k`` of ``N``
    takes ``u_k = (k + xi_k) / N`` (stratified) through the CDF of the triangle areas to pick a
    triangle; the remainder of ``u_k`` inside that triangle's interval and a second uniform number
    ``r`` pick a point uniformly in it (``sqrt`` warping: barycentrics ``(1 - sqrt(s), sqrt(s) r)``),
    so each sample stands for an area ``A / N``. Each becomes an oriented light with the triangle's
    geometric normal ``m`` (from its winding: ``(v1 - v0) x (v2 - v0)``) and ``I = L_e A / N``,
    so that the emitted power is $\pi \sum_k I_k = \pi L_e A$, as for the analytic emitters of
    `jaxcuts._sources` (Lightcuts §2).

    **Arguments:**

    - `meshes`: a `Mesh` or a list of them (e.g. from `find_groups`).
    - `radiance`: ``L_e``, a non-negative number or RGB.
    - `count`: ``N >= 1`` (``>= 2`` when two-sided).
    - `seed`: for the jitter.
    - `two_sided`: emit from both faces: ``ceil(N/2)`` samples face ``+m`` and ``floor(N/2)`` face
      ``-m``, each set with ``I = L_e A / N_face`` (twice the power of a one-sided emitter).

    **Returns:** a `jaxcuts.Lights` of `count` oriented lights with ``origin = AREA``.
    """
    from ._lights import AREA, Lights
    from ._scene import _rgb

    if isinstance(meshes, Mesh):
        meshes = [meshes]
    meshes = list(meshes)
    if not meshes:
        raise SceneError("mesh emitter: no meshes (does the group pattern match any group?)")
    le = _rgb(radiance, "radiance").astype(np.float64)
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < (2 if two_sided else 1):
        raise SceneError(f"count: must be an integer >= {2 if two_sided else 1}, got {count!r}")
    tri = np.concatenate([m.vertices[m.faces].astype(np.float64) for m in meshes])
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    double_area = np.linalg.norm(cross, axis=1)
    keep = double_area > 0
    tri, cross, double_area = tri[keep], cross[keep], double_area[keep]
    if len(tri) == 0:
        raise SceneError("mesh emitter: every triangle is degenerate")
    area = 0.5 * double_area
    total = float(area.sum())
    normal = cross / double_area[:, None]
    cdf = np.cumsum(area) / total
    rng = np.random.default_rng(seed)
    count = int(count)
    sides = [(1.0, count - count // 2), (-1.0, count // 2)] if two_sided else [(1.0, count)]
    parts = []
    for sign, n in sides:
        u = (np.arange(n) + rng.random(n)) / n
        idx = np.minimum(np.searchsorted(cdf, u, side="right"), len(cdf) - 1)
        start = cdf[idx] - area[idx] / total
        s = np.clip((u - start) / (area[idx] / total), 0.0, 1.0)
        r = rng.random(n)
        sq = np.sqrt(s)
        b0, b1 = 1.0 - sq, sq * (1.0 - r)
        b2 = 1.0 - b0 - b1
        t = tri[idx]
        pos = b0[:, None] * t[:, 0] + b1[:, None] * t[:, 1] + b2[:, None] * t[:, 2]
        parts.append(Lights.oriented(pos, sign * normal[idx], np.broadcast_to(le * total / n, (n, 3)).copy(),
                                     origin=AREA))
    return Lights.concat(parts)
