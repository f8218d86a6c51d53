"""Procedural geometry: primitive shapes and the generators of the shipped scenes.

Two layers, both plain numpy (float32 vertices, int32 faces, counter-clockwise winding so that
``cross(b - a, c - a)`` points *outwards*; the renderer flips normals towards the viewer anyway, but
instant radiosity and emitters read the outward side):

- **Primitives** for the Python API and the ``shape = "..."`` meshes of a scene file:
  `box`, `plane`, `uv_sphere`, `cylinder`, `revolve`, `displaced_sphere`, plus `transform`,
  `instance` (tile a template with per-copy offsets / rotations / scales, fully vectorised) and
  `vertex_normals` (area-weighted smooth normals).
- **Generators** ``temple``, ``conference`` and ``hall``: analogues of the three scenes of the paper's
  Table 2 (about 15k, 500k and 3M triangles). Each returns ``(parts, materials)``: `parts` is a list of
  ``(vertices, faces, material_name)`` (one entry per material, so a scene stays a handful of meshes)
  and `materials` maps each name to a default `Diffuse` / `BlinnPhong`. They are deterministic (fixed
  formulas, seeded noise) and vectorised with numpy instancing; the hall's 3M triangles take about a
  second, so no on-disk cache is needed (see `cached_generate`, which caches anyway when a generator
  is slower than `CACHE_THRESHOLD_S`).

Conventions (all generators): y is up, metres, the ground / floor at ``y = 0``. The generators make
geometry only: the emitters of the shipped scenes are written out in their TOML files (the single
description of the lights), at the fixture positions that the generators build around and export as
module constants (`TEMPLE_LANTERNS`, `CONFERENCE_PANELS`, `HALL_CHANDELIERS`).
"""

from __future__ import annotations

import hashlib
import inspect
import math
import os
import pathlib
import time

import numpy as np

from ._scene import BlinnPhong, Diffuse

__all__ = ["box", "plane", "uv_sphere", "cylinder", "revolve", "displaced_sphere", "transform",
           "instance", "vertex_normals", "temple", "conference", "hall", "GENERATORS", "generate",
           "cached_generate"]

Arrays = tuple[np.ndarray, np.ndarray]


# ----------------------------------------------------------------------------------------------
# Small linear algebra
# ----------------------------------------------------------------------------------------------
def rotation_matrix(axis=(0.0, 1.0, 0.0), angle_deg: float = 0.0) -> np.ndarray:
    """Rodrigues rotation matrix (3, 3) of `angle_deg` degrees about `axis` (right-handed)."""
    a = np.asarray(axis, np.float64)
    n = np.linalg.norm(a)
    if n == 0:
        raise ValueError("rotation axis must be non-zero")
    x, y, z = a / n
    t = math.radians(float(angle_deg))
    c, s = math.cos(t), math.sin(t)
    k = np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])
    return np.eye(3) + s * k + (1 - c) * (k @ k)


def transform(vertices, *, scale=1.0, rotate_deg: float = 0.0, axis=(0.0, 1.0, 0.0),
              translate=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Scale (scalar or per-axis), then rotate `rotate_deg` about `axis` through the origin, then
    translate. Returns float32 `(V, 3)`.

    A negative determinant (mirroring scale) flips the winding; the caller flips faces if it cares
    (the loader does, see `flip_if_mirrored`).
    """
    v = np.asarray(vertices, np.float64) * np.broadcast_to(np.asarray(scale, np.float64), (3,))
    if rotate_deg:
        v = v @ rotation_matrix(axis, rotate_deg).T
    return (v + np.asarray(translate, np.float64)).astype(np.float32)


def _frame(normal) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Orthonormal (u, v, n) with ``cross(u, v) = n``; u is horizontal whenever n is not vertical."""
    n = np.asarray(normal, np.float64)
    n = n / np.linalg.norm(n)
    ref = np.array([0.0, 1.0, 0.0]) if abs(n[1]) < 0.999 else np.array([0.0, 0.0, -1.0])
    u = np.cross(ref, n)
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    return u, v, n


def _grid_faces(rows: int, cols: int, wrap: bool = False) -> np.ndarray:
    """Triangles of a ``(rows + 1) x cols'`` vertex grid (row-major), two per quad.

    With `wrap`, each row has `cols` vertices and the last column joins the first; otherwise each
    row has ``cols + 1`` vertices. A quad ``a=(k,s) b=(k,s+1) c=(k+1,s) d=(k+1,s+1)`` becomes
    ``(a, c, d), (a, d, b)``.
    """
    width = cols if wrap else cols + 1
    k, s = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    s1 = (s + 1) % width if wrap else s + 1
    a = k * width + s
    b = k * width + s1
    c = (k + 1) * width + s
    d = (k + 1) * width + s1
    f = np.stack([np.stack([a, c, d], -1), np.stack([a, d, b], -1)], axis=2)
    return f.reshape(-1, 3).astype(np.int32)


def _orient_outward(v: np.ndarray, f: np.ndarray, centre) -> np.ndarray:
    """Flip the triangles of a star-shaped closed mesh whose normal points towards `centre`."""
    tri = v[f]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    inward = np.einsum("ij,ij->i", nrm, tri.mean(axis=1) - np.asarray(centre)) < 0
    f = f.copy()
    f[inward] = f[inward][:, ::-1]
    return f


# ----------------------------------------------------------------------------------------------
# Primitives
# ----------------------------------------------------------------------------------------------
def box(center=(0.0, 0.0, 0.0), size=(1.0, 1.0, 1.0), *, rotate_deg: float = 0.0,
        axis=(0.0, 1.0, 0.0)) -> Arrays:
    """An axis-aligned box of extents `size` around `center`, optionally rotated `rotate_deg`
    about `axis` (through the centre). 8 vertices, 12 outward triangles.

    **Returns:** ``(vertices (8, 3) float32, faces (12, 3) int32)``.
    """
    corners = np.array([[x, y, z] for z in (-0.5, 0.5) for y in (-0.5, 0.5) for x in (-0.5, 0.5)])
    quads = [(0, 4, 6, 2), (1, 3, 7, 5), (0, 1, 5, 4), (2, 6, 7, 3), (0, 2, 3, 1), (4, 5, 7, 6)]
    f = np.array([[q[0], q[1], q[2]] for q in quads] + [[q[0], q[2], q[3]] for q in quads])
    v = corners * np.broadcast_to(np.asarray(size, np.float64), (3,))
    f = _orient_outward(v, f, (0, 0, 0))
    v = transform(v, rotate_deg=rotate_deg, axis=axis, translate=center)
    return v, f.astype(np.int32)


def plane(center=(0.0, 0.0, 0.0), size=(1.0, 1.0), *, normal=(0.0, 1.0, 0.0),
          subdivisions: int = 1) -> Arrays:
    """A rectangle of `size` = (extent along u, extent along v) facing `normal`.

    The in-plane frame is ``u = normalize(cross(ref, n))``, ``v = cross(n, u)`` with ``ref = +y``
    (``-z`` when the normal is vertical): a floor (normal +y) has u = +x, v = -z; a wall facing +z
    has u = +x, v = +y. `subdivisions` splits each side (``2 s^2`` triangles).
    """
    s = int(subdivisions)
    if s < 1:
        raise ValueError("subdivisions must be >= 1")
    u, v, n = _frame(normal)
    t = np.linspace(-0.5, 0.5, s + 1)
    gu, gv = np.meshgrid(t, t, indexing="xy")  # rows along v, columns along u
    su, sv = float(size[0]), float(size[1])
    pts = (np.asarray(center, np.float64) + (gu.ravel() * su)[:, None] * u
           + (gv.ravel() * sv)[:, None] * v)
    f = _grid_faces(s, s)
    # (a, c, d): a->c is +v, c->d is +u: cross(v, u) = -n, so reverse.
    return pts.astype(np.float32), f[:, ::-1].copy()


def revolve(radius, height, *, segments: int = 32, center=(0.0, 0.0, 0.0), axis=(0.0, 1.0, 0.0),
            phase: float = 0.0) -> Arrays:
    """A surface of revolution of the profile ``(radius[k], height[k])`` about `axis` through `center`.

    Profile points with zero radius at either end become a single pole vertex (no degenerate
    triangles). The normals point away from the axis when the profile runs upwards (increasing
    height); run it downwards for the inside of a bowl.

    **Returns:** ``(vertices, faces)`` with ``2 * segments`` triangles per profile interval (one per
    pole interval).
    """
    r = np.asarray(radius, np.float64)
    h = np.asarray(height, np.float64)
    if r.shape != h.shape or r.ndim != 1 or len(r) < 2:
        raise ValueError("radius and height must be 1-D arrays of the same length >= 2")
    segments = int(segments)
    theta = phase + 2 * np.pi * np.arange(segments) / segments
    ring = np.stack([np.cos(theta), np.zeros_like(theta), np.sin(theta)], axis=1)
    bottom_pole = r[0] == 0
    top_pole = r[-1] == 0
    lo = 1 if bottom_pole else 0
    hi = len(r) - 1 if top_pole else len(r)
    rings = r[lo:hi, None, None] * ring[None] + np.stack(
        [np.zeros(hi - lo), h[lo:hi], np.zeros(hi - lo)], axis=1)[:, None]
    verts = [rings.reshape(-1, 3)]
    nring = hi - lo
    faces = [_grid_faces(nring - 1, segments, wrap=True)] if nring > 1 else []
    offset = 0
    if bottom_pole:
        verts.insert(0, np.array([[0.0, h[0], 0.0]]))
        offset = 1
        faces = [f + 1 for f in faces]
        s = np.arange(segments)
        faces.append(np.stack([np.zeros(segments, int), 1 + s, 1 + (s + 1) % segments], 1))
    if top_pole:
        pole = offset + nring * segments
        verts.append(np.array([[0.0, h[-1], 0.0]]))
        s = np.arange(segments)
        base = offset + (nring - 1) * segments
        faces.append(np.stack([base + s, np.full(segments, pole), base + (s + 1) % segments], 1))
    v = np.concatenate(verts)
    f = np.concatenate(faces).astype(np.int32)
    # Local frame: y is the axis.  Rotate y onto `axis`.
    a = np.asarray(axis, np.float64)
    a = a / np.linalg.norm(a)
    y = np.array([0.0, 1.0, 0.0])
    c = float(np.dot(y, a))
    if c < 1 - 1e-12:
        if c < -1 + 1e-12:
            rot = rotation_matrix((1, 0, 0), 180.0)
        else:
            rot = rotation_matrix(np.cross(y, a), math.degrees(math.acos(c)))
        v = v @ rot.T
    return (v + np.asarray(center, np.float64)).astype(np.float32), f


def uv_sphere(center=(0.0, 0.0, 0.0), radius: float = 1.0, *, segments: int = 32,
              rings: int = 16) -> Arrays:
    """A UV sphere: `segments` around, `rings` from pole to pole; ``2 * segments * (rings - 1)``
    triangles, outward."""
    if rings < 2 or segments < 3:
        raise ValueError("a sphere needs rings >= 2 and segments >= 3")
    phi = np.linspace(0.0, np.pi, int(rings) + 1)
    r = radius * np.sin(phi)
    r[0] = r[-1] = 0.0
    return revolve(r, -radius * np.cos(phi), segments=segments, center=center)


def cylinder(base=(0.0, 0.0, 0.0), axis=(0.0, 1.0, 0.0), radius: float = 0.5, height: float = 1.0,
             *, segments: int = 32, rings: int = 1, caps: bool = True) -> Arrays:
    """A cylinder from the centre of its bottom disc `base` along `axis`; caps are separate vertex
    rings so that smooth normals stay flat on them. ``2 * segments * rings`` side triangles plus
    ``segments`` per cap."""
    rings = int(rings)
    t = np.linspace(0.0, height, rings + 1)
    rad = np.full(rings + 1, float(radius))
    parts = [revolve(rad, t, segments=segments, center=base, axis=axis)]
    if caps:
        parts.append(revolve([radius, 0.0], [height, height], segments=segments, center=base,
                             axis=axis))
        parts.append(revolve([0.0, radius], [0.0, 0.0], segments=segments, center=base, axis=axis))
    return merge(parts)


def displaced_sphere(center=(0.0, 0.0, 0.0), radius: float = 1.0, *, segments: int = 128,
                     rings: int = 64, amplitude: float = 0.15, waves: int = 6, frequency: float = 3.0,
                     seed: int = 0) -> Arrays:
    """A UV sphere whose radius is modulated by a sum of `waves` seeded plane waves on the unit sphere:
    ``r(w) = radius * (1 + amplitude * mean_k sin(frequency_k * d_k . w + phase_k))``.

    A cheap, deterministic stand-in for a sculpted ornament or statue.
    """
    v, f = uv_sphere((0, 0, 0), 1.0, segments=segments, rings=rings)
    w = v.astype(np.float64)
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(waves, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    freq = frequency * (1 + rng.random(waves))
    phase = rng.random(waves) * 2 * np.pi
    bump = np.sin((w @ d.T) * freq + phase).mean(axis=1)
    v = w * (radius * (1 + amplitude * bump))[:, None] + np.asarray(center, np.float64)
    return v.astype(np.float32), f


def merge(parts) -> Arrays:
    """Concatenate ``[(vertices, faces), ...]`` into one mesh (faces re-indexed)."""
    parts = list(parts)
    offsets = np.cumsum([0] + [len(p[0]) for p in parts[:-1]])
    v = np.concatenate([np.asarray(p[0], np.float32) for p in parts])
    f = np.concatenate([np.asarray(p[1], np.int64) + o for p, o in zip(parts, offsets)])
    return v, f.astype(np.int32)


def instance(template: Arrays, offsets, *, rotate_deg=None, axis=(0.0, 1.0, 0.0), scale=None) -> Arrays:
    """Tile `template` ``(V, F)`` at ``N`` positions, vectorised: copy ``i`` is scaled by
    ``scale[i]`` (scalar or 3-vector), rotated ``rotate_deg[i]`` about `axis` and moved by
    ``offsets[i]``.

    **Returns:** ``(N*V, 3)`` vertices and ``(N*F, 3)`` faces (copy-major).
    """
    v, f = template
    v = np.asarray(v, np.float32)
    off = np.asarray(offsets, np.float32).reshape(-1, 3)
    n = len(off)
    x = np.broadcast_to(v, (n,) + v.shape)
    if scale is not None:
        s = np.asarray(scale, np.float32)
        s = s.reshape(n, 1, -1) if s.ndim else s
        x = x * s
    if rotate_deg is not None:
        ang = np.broadcast_to(np.asarray(rotate_deg, np.float64), (n,))
        rots = np.stack([rotation_matrix(axis, a) for a in ang]).astype(np.float32)
        x = np.einsum("nij,nvj->nvi", rots, x)
    x = x + off[:, None, :]
    faces = (np.asarray(f, np.int64)[None] + (np.arange(n) * len(v))[:, None, None]).reshape(-1, 3)
    return x.reshape(-1, 3).astype(np.float32), faces.astype(np.int32)


def vertex_normals(vertices, faces) -> np.ndarray:
    """Area-weighted smooth vertex normals; vertices at the same position share one normal (so
    meshes split at UV seams still shade smoothly). Vertices of no face get ``(0, 0, 0)``."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    _, key = np.unique(v, axis=0, return_inverse=True)
    key = key.ravel()
    tri = v[f]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # length = 2 * area
    acc = np.zeros((key.max() + 1, 3))
    for k in range(3):
        np.add.at(acc, key[f[:, k]], fn)
    n = acc[key]
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return np.where(length > 0, n / np.maximum(length, 1e-300), 0.0).astype(np.float32)


# ----------------------------------------------------------------------------------------------
# A builder that groups geometry by material
# ----------------------------------------------------------------------------------------------
class _Parts:
    def __init__(self):
        self._parts: dict[str, list[Arrays]] = {}

    def add(self, material: str, mesh: Arrays):
        self._parts.setdefault(material, []).append(mesh)

    def result(self) -> list[tuple[np.ndarray, np.ndarray, str]]:
        return [(*merge(p), name) for name, p in self._parts.items()]


def _prism(profile_xy, z0: float, z1: float) -> Arrays:
    """Extrude a convex polygon given in the x-y plane (counter-clockwise) from z0 to z1, closed."""
    p = np.asarray(profile_xy, np.float64)
    k = len(p)
    v = np.concatenate([np.c_[p, np.full(k, z0)], np.c_[p, np.full(k, z1)]])
    side = []
    for i in range(k):
        j = (i + 1) % k
        side += [[i, j, k + j], [i, k + j, k + i]]
    caps = [[0, i + 1, i] for i in range(1, k - 1)] + [[k, k + i, k + i + 1] for i in range(1, k - 1)]
    f = np.array(side + caps)
    return v.astype(np.float32), _orient_outward(v, f, v.mean(axis=0)).astype(np.int32)


def _arch(center, span: float, thickness: float, depth: float, *, segments: int = 48,
          axis_x: bool = False) -> Arrays:
    """A semicircular arch (half annulus of inner radius ``span/2``, radial `thickness`, `depth`
    deep), standing on the plane ``y = center.y``, spanning along z (or x with `axis_x`)."""
    r0 = span / 2
    r1 = r0 + thickness
    t = np.linspace(0.0, np.pi, segments + 1)
    c, s = np.cos(t), np.sin(t)
    quads = []
    for a, b in zip(range(segments), range(1, segments + 1)):
        quads.append(_prism([[r1 * c[a], r1 * s[a]], [r0 * c[a], r0 * s[a]], [r0 * c[b], r0 * s[b]],
                             [r1 * c[b], r1 * s[b]]][::-1], -depth / 2, depth / 2))
    v, f = merge(quads)  # x along the span, y up, z the depth
    if not axis_x:
        v = v[:, [2, 1, 0]]
        f = f[:, ::-1]
    return (v + np.asarray(center, np.float32)).astype(np.float32), f


# ----------------------------------------------------------------------------------------------
# Generators
# ----------------------------------------------------------------------------------------------
TEMPLE_LANTERNS = dict(
    # sphere lanterns on posts in the courtyard: (x, y, z) of the glowing ball, radius 0.25
    spheres=[(-10.0, 3.3, 17.0), (10.0, 3.3, 17.0), (-10.0, 3.3, -17.0), (10.0, 3.3, -17.0)],
    # a brazier flame (cylinder) in front of the stairs: base centre, height 0.9, radius 0.35
    brazier=(0.0, 1.25, 19.5),
    # a lamp under the porch ceiling in front of the cella door, facing down
    porch=(0.0, 8.4, 11.3),
)


def temple(*, columns_x: int = 6, columns_z: int = 11, spacing: float = 2.6, segments: int = 24,
           column_rings: int = 5) -> tuple[list, dict]:
    """A peripteral temple on a stepped platform in a walled courtyard (about 15k triangles).

    Columns (surfaces of revolution with entasis, a base and a capital) stand on the perimeter of a
    ``columns_x x columns_z`` grid; inside are the cella walls with a doorway; a pitched roof with
    gables, an entablature, a paved courtyard with low walls, lantern posts and a brazier. The
    default view is from the front-right, outdoors, lit by a procedural sky.

    **Returns:** ``(parts, materials)``.
    """
    p = _Parts()
    ax = (columns_x - 1) * spacing / 2  # column axes span [-ax, ax] x [-az, az]
    az = (columns_z - 1) * spacing / 2
    p.add("ground", plane((0, 0, 0), (70.0, 70.0), subdivisions=16))
    p.add("paving", box((0, 0.05, 0), (2 * ax + 22, 0.1, 2 * az + 28)))
    # stylobate: three steps
    step_h = 0.35
    for k in range(3):
        grow = (2 - k) * 0.6
        p.add("marble", box((0, 0.1 + step_h * (k + 0.5), 0),
                            (2 * ax + 3 + 2 * grow, step_h, 2 * az + 3 + 2 * grow)))
    floor_y = 0.1 + 3 * step_h
    # columns: one template instanced on the perimeter
    shaft_h, cap_h = 6.4, 0.6
    t = np.linspace(0.0, 1.0, column_rings + 1)
    shaft = revolve(0.55 - 0.1 * t ** 1.5, 0.3 + shaft_h * t, segments=segments)
    base = merge([box((0, 0.15, 0), (1.4, 0.3, 1.4)),
                  revolve([0.7, 0.62, 0.55], [0.3, 0.38, 0.45], segments=segments)])
    capital = merge([revolve([0.45, 0.6, 0.68], [0.3 + shaft_h, 0.3 + shaft_h + 0.2, 0.3 + shaft_h + 0.35],
                             segments=segments),
                     box((0, 0.3 + shaft_h + 0.35 + 0.125, 0), (1.5, 0.25, 1.5))])
    column = merge([shaft, base, capital])
    xs = np.linspace(-ax, ax, columns_x)
    zs = np.linspace(-az, az, columns_z)
    gx, gz = np.meshgrid(xs, zs, indexing="ij")
    edge = (np.abs(gx) > ax - 1e-6) | (np.abs(gz) > az - 1e-6)
    offs = np.stack([gx[edge], np.full(edge.sum(), floor_y), gz[edge]], axis=1)
    p.add("marble", instance(column, offs))
    top = floor_y + 0.3 + shaft_h + cap_h
    # entablature and roof
    ent_h = 1.2
    p.add("stone", box((0, top + ent_h / 2, 0), (2 * ax + 1.8, ent_h, 2 * az + 1.8)))
    eave_x, ridge = ax + 1.4, 2.4
    y0 = top + ent_h
    p.add("roof", _prism([[-eave_x, y0], [eave_x, y0], [0.0, y0 + ridge]], -(az + 1.4), az + 1.4))
    # cella: side walls, back wall, front wall with a doorway
    cx, cz0, cz1, wall_t = ax - 2.6, -az + 2.6, az - 3.4, 0.6
    wall_h = top - floor_y
    wy = floor_y + wall_h / 2
    p.add("stone", box((-cx, wy, (cz0 + cz1) / 2), (wall_t, wall_h, cz1 - cz0)))
    p.add("stone", box((cx, wy, (cz0 + cz1) / 2), (wall_t, wall_h, cz1 - cz0)))
    p.add("stone", box((0, wy, cz0), (2 * cx, wall_h, wall_t)))
    door_w, door_h = 2.4, 4.5
    side_w = cx - door_w / 2
    for sx in (-1, 1):
        p.add("stone", box((sx * (door_w / 2 + side_w / 2), wy, cz1), (side_w, wall_h, wall_t)))
    p.add("stone", box((0, floor_y + door_h + (wall_h - door_h) / 2, cz1), (door_w, wall_h - door_h, wall_t)))
    # a statue base and an altar
    p.add("marble", box((0, floor_y + 0.6, cz0 + 2.5), (2.0, 1.2, 2.0)))
    p.add("bronze", displaced_sphere((0, floor_y + 2.1, cz0 + 2.5), 0.9, segments=24, rings=12,
                                     amplitude=0.2, seed=3))
    p.add("stone", box((0, 0.6, az + 10.5), (3.0, 1.0, 1.6)))
    # courtyard walls, open at the front
    hx, hz, ch = ax + 11, az + 14, 1.6
    p.add("stone", box((-hx, 0.1 + ch / 2, 0), (0.8, ch, 2 * hz)))
    p.add("stone", box((hx, 0.1 + ch / 2, 0), (0.8, ch, 2 * hz)))
    p.add("stone", box((0, 0.1 + ch / 2, -hz), (2 * hx, ch, 0.8)))
    gate = 8.0
    for sx in (-1, 1):
        p.add("stone", box((sx * (gate / 2 + (hx - gate / 2) / 2), 0.1 + ch / 2, hz),
                           (hx - gate / 2, ch, 0.8)))
    # lantern posts below the sphere lanterns, and the brazier bowl
    for (lx, ly, lz) in TEMPLE_LANTERNS["spheres"]:
        p.add("bronze", cylinder((lx, 0.1, lz), radius=0.08, height=ly - 0.35 - 0.1, segments=12))
        p.add("bronze", revolve([0.05, 0.3, 0.32], [ly - 0.45, ly - 0.3, ly - 0.28], segments=12,
                                center=(lx, 0, lz)))
    bx, by, bz = TEMPLE_LANTERNS["brazier"]
    p.add("bronze", cylinder((bx, 0.1, bz), radius=0.12, height=by - 0.35, segments=16))
    p.add("bronze", revolve([0.1, 0.55, 0.6], [by - 0.3, by - 0.05, by], segments=24, center=(bx, 0, bz)))
    materials = dict(
        ground=Diffuse((0.32, 0.34, 0.24)),
        paving=Diffuse((0.55, 0.52, 0.46)),
        marble=BlinnPhong((0.72, 0.7, 0.66), (0.12, 0.12, 0.12), 40.0),
        stone=Diffuse((0.62, 0.57, 0.5)),
        roof=Diffuse((0.55, 0.26, 0.17)),
        bronze=BlinnPhong((0.35, 0.22, 0.1), (0.4, 0.3, 0.2), 60.0),
    )
    return p.result(), materials


CONFERENCE_PANELS = dict(
    # emitter centres (just below each ceiling fixture), each 1.2 x 0.6 (x by z), facing down
    centers=[(x, 3.425, z) for z in (-4.0, 0.0, 4.0) for x in (-6.0, -2.0, 2.0, 6.0)],
    size=(1.2, 0.6),
)


def _superellipsoid(size, *, e1: float = 0.25, e2: float = 0.25, segments: int = 48,
                    rings: int = 24) -> Arrays:
    """A rounded box (superellipsoid of exponents e1 (vertical) and e2 (horizontal)) of extents
    `size` around the origin, built on a UV sphere so its topology is clean."""
    v, f = uv_sphere((0, 0, 0), 1.0, segments=segments, rings=rings)
    w = v.astype(np.float64)
    spow = lambda x, e: np.sign(x) * np.abs(x) ** e  # noqa: E731
    out = np.stack([spow(w[:, 0], e2), spow(w[:, 1], e1), spow(w[:, 2], e2)], axis=1)
    return (out * np.asarray(size) / 2).astype(np.float32), f


def conference(*, rows: int = 4, tables_per_row: int = 2, chairs_per_table: int = 6,
               chair_segments: int = 64, chair_rings: int = 40) -> tuple[list, dict]:
    """A conference room (about 500k triangles): carpet, walls, ceiling with 12 light fixtures,
    `rows` rows of tables and finely tessellated cushioned chairs facing a whiteboard (at -z).

    The chairs hold most of the triangles (rounded seat and back on UV grids, tube legs); their
    tessellation is the knob: ``chair_segments x chair_rings``.

    **Returns:** ``(parts, materials)``.
    """
    p = _Parts()
    W, D, H = 20.0, 14.0, 3.5
    p.add("carpet", plane((0, 0, 0), (W, D), subdivisions=20))
    p.add("ceiling", plane((0, H, 0), (W, D), normal=(0, -1, 0), subdivisions=20))
    p.add("wall", plane((0, H / 2, -D / 2), (W, H), normal=(0, 0, 1), subdivisions=8))
    p.add("wall", plane((0, H / 2, D / 2), (W, H), normal=(0, 0, -1), subdivisions=8))
    p.add("wall", plane((-W / 2, H / 2, 0), (D, H), normal=(1, 0, 0), subdivisions=8))
    p.add("wall", plane((W / 2, H / 2, 0), (D, H), normal=(-1, 0, 0), subdivisions=8))
    # skirting boards
    for (c, s) in [((0, 0.06, -D / 2 + 0.02), (W, 0.12, 0.04)), ((0, 0.06, D / 2 - 0.02), (W, 0.12, 0.04)),
                   ((-W / 2 + 0.02, 0.06, 0), (0.04, 0.12, D)), ((W / 2 - 0.02, 0.06, 0), (0.04, 0.12, D))]:
        p.add("wood", box(c, s))
    # whiteboard and a lectern at the front
    p.add("metal", box((0, 1.6, -D / 2 + 0.03), (6.2, 1.7, 0.06)))
    p.add("board", box((0, 1.6, -D / 2 + 0.065), (6.0, 1.5, 0.01)))
    p.add("wood", box((-5.0, 0.55, -D / 2 + 1.6), (0.8, 1.1, 0.6)))
    # ceiling fixtures: thin boxes, their bottom 5 mm above the emitter
    pw, pd = CONFERENCE_PANELS["size"]
    fixtures = [box((x, 3.465, z), (pw + 0.1, 0.07, pd + 0.1)) for (x, _, z) in CONFERENCE_PANELS["centers"]]
    p.add("fixture", merge(fixtures))
    # tables
    tw, td, th = 4.0, 1.0, 0.75
    row_z = np.linspace(-3.0, 4.5, rows)
    table_x = np.linspace(-(tables_per_row - 1) * 2.6, (tables_per_row - 1) * 2.6, tables_per_row)
    leg = cylinder((0, 0, 0), radius=0.03, height=th - 0.04, segments=16)
    table = merge([box((0, th - 0.02, 0), (tw, 0.04, td))])
    legs = instance(leg, [(sx * (tw / 2 - 0.1), 0, sz * (td / 2 - 0.1)) for sx in (-1, 1) for sz in (-1, 1)])
    t_off = np.array([(x, 0.0, z) for z in row_z for x in table_x])
    p.add("wood", instance(table, t_off))
    p.add("metal", instance(legs, t_off))
    # chairs: behind each table (at +z), facing -z
    seat = _superellipsoid((0.48, 0.09, 0.46), segments=chair_segments, rings=chair_rings)
    seat = (seat[0] + np.float32([0, 0.46, 0]), seat[1])
    back = _superellipsoid((0.46, 0.5, 0.08), segments=chair_segments, rings=chair_rings)
    back = (back[0] + np.float32([0, 0.82, 0.22]), back[1])
    cleg = cylinder((0, 0, 0), radius=0.015, height=0.42, segments=12, rings=2)
    chair_legs = instance(cleg, [(sx * 0.2, 0, sz * 0.19) for sx in (-1, 1) for sz in (-1, 1)])
    post = instance(cylinder((0, 0.42, 0.22), radius=0.012, height=0.18, segments=12),
                    [(-0.18, 0, 0), (0.18, 0, 0)])
    cushion = merge([seat, back])
    frame = merge([chair_legs, post])
    cx = (np.arange(chairs_per_table) - (chairs_per_table - 1) / 2) * (tw / chairs_per_table)
    c_off, c_rot = [], []
    rng = np.random.default_rng(7)
    for (tx, _, tz) in t_off:
        for x in cx:
            c_off.append((tx + x + rng.uniform(-0.05, 0.05), 0.0, tz + td / 2 + 0.35 + rng.uniform(0, 0.12)))
            c_rot.append(rng.uniform(-12, 12))
    p.add("fabric", instance(cushion, c_off, rotate_deg=c_rot))
    p.add("metal", instance(frame, c_off, rotate_deg=c_rot))
    materials = dict(
        carpet=Diffuse((0.3, 0.27, 0.25)),
        ceiling=Diffuse((0.8, 0.8, 0.78)),
        wall=Diffuse((0.72, 0.68, 0.6)),
        wood=BlinnPhong((0.45, 0.28, 0.15), (0.15, 0.15, 0.15), 30.0),
        metal=BlinnPhong((0.3, 0.3, 0.32), (0.5, 0.5, 0.5), 80.0),
        fabric=Diffuse((0.15, 0.22, 0.45)),
        board=BlinnPhong((0.85, 0.85, 0.85), (0.1, 0.1, 0.1), 20.0),
        fixture=Diffuse((0.85, 0.85, 0.85)),
    )
    return p.result(), materials


HALL_CHANDELIERS = dict(
    # sphere emitters hanging over the nave: centre, radius 0.6
    centers=[(0.0, 10.5, z) for z in (-24.0, -8.0, 8.0, 24.0)],
    radius=0.6,
)


def hall(*, columns: int = 14, statues: int = 40, statue_segments: int = 224,
         statue_rings: int = 112, column_segments: int = 96, column_rings: int = 48) -> tuple[list, dict]:
    """A large basilica-like hall (about 3M triangles): nave and aisles separated by two colonnades of
    fluted columns with arches, side walls pierced by tall windows, a coffered ceiling, statues
    (displaced spheres on pedestals and columns topped with ornaments) along the nave.

    Everything repeated is instanced from one template (numpy broadcasting), so generation is fast.
    Chandelier rods hang from the ceiling at `HALL_CHANDELIERS` (the scene file puts sphere emitters
    there).

    **Returns:** ``(parts, materials)``.
    """
    p = _Parts()
    W, L, H = 30.0, 70.0, 16.0
    hw, hl = W / 2, L / 2
    p.add("floor", plane((0, 0, 0), (W, L), subdivisions=24))
    p.add("ceiling", plane((0, H, 0), (W, L), normal=(0, -1, 0), subdivisions=24))
    # coffers: beams across the ceiling
    beams = instance(box((0, 0, 0), (W, 0.6, 0.5)), [(0, H - 0.3, z) for z in np.arange(-hl + 2.5, hl, 5.0)])
    p.add("stone", beams)
    # end walls (with a great rose: a displaced sphere half inside the wall)
    p.add("wall", box((0, H / 2, -hl - 0.4), (W + 1.6, H, 0.8)))
    p.add("wall", box((0, H / 2, hl + 0.4), (W + 1.6, H, 0.8)))
    # side walls with windows: bands and piers of boxes
    win_lo, win_hi, win_w = 6.0, 12.0, 2.6
    win_z = np.arange(-hl + 5.0, hl - 4.9, 5.0)
    for sx in (-1, 1):
        x = sx * (hw + 0.4)
        p.add("wall", box((x, win_lo / 2, 0), (0.8, win_lo, L)))
        p.add("wall", box((x, (win_hi + H) / 2, 0), (0.8, H - win_hi, L)))
        edges = np.concatenate([[-hl], np.ravel(np.c_[win_z - win_w / 2, win_z + win_w / 2]), [hl]])
        for a, b in edges.reshape(-1, 2):
            p.add("wall", box((x, (win_lo + win_hi) / 2, (a + b) / 2), (0.8, win_hi - win_lo, b - a)))
    # colonnades: fluted columns (revolve + radial fluting), bases and capitals
    col_h = 9.0
    t = np.linspace(0, 1, column_rings + 1)
    shaft_v, shaft_f = revolve(0.6 - 0.08 * t, 0.6 + col_h * t, segments=column_segments)
    theta = np.arctan2(shaft_v[:, 2], shaft_v[:, 0])
    flute = 1 - 0.035 * (0.5 + 0.5 * np.cos(24 * theta))
    shaft_v = shaft_v * np.stack([flute, np.ones_like(flute), flute], 1).astype(np.float32)
    base = merge([box((0, 0.3, 0), (1.6, 0.6, 1.6))])
    cap = merge([revolve([0.55, 0.75, 0.85], [col_h + 0.6, col_h + 0.9, col_h + 1.1], segments=48),
                 box((0, col_h + 1.25, 0), (1.9, 0.3, 1.9))])
    column = merge([(shaft_v, shaft_f), base, cap])
    col_z = np.linspace(-hl + 5.0, hl - 5.0, columns)
    col_x = 8.0
    offs = np.array([(sx * col_x, 0.0, z) for sx in (-1, 1) for z in col_z])
    p.add("marble", instance(column, offs))
    # arches between neighbouring columns, and the clerestory wall they carry
    spacing = col_z[1] - col_z[0]
    arch_y = col_h + 1.4
    arch = _arch((0, 0, 0), spacing - 1.9, 0.8, 1.2, segments=64)
    a_off = np.array([(sx * col_x, arch_y, (a + b) / 2) for sx in (-1, 1)
                      for a, b in zip(col_z[:-1], col_z[1:])])
    p.add("stone", instance(arch, a_off))
    for sx in (-1, 1):
        p.add("stone", box((sx * col_x, arch_y + spacing / 2 + 1.0 + (H - arch_y - spacing / 2 - 1.0) / 2, 0),
                           (1.2, H - arch_y - spacing / 2 - 1.0, L)))
    # statues: displaced spheres (a body and a head, both sculpted) on pedestals along the nave
    body = displaced_sphere((0, 0, 0), 1.0, segments=statue_segments, rings=statue_rings,
                            amplitude=0.18, waves=9, frequency=4.0, seed=11)
    body = (body[0] * np.float32([0.55, 1.15, 0.45]) + np.float32([0, 1.2 + 1.1, 0]), body[1])
    head = displaced_sphere((0, 1.2 + 2.25 + 0.3, 0), 0.36, segments=statue_segments // 2,
                            rings=statue_rings // 2, amplitude=0.1, waves=6, frequency=5.0, seed=12)
    statue = merge([body, head])
    pedestal = box((0, 0.6, 0), (1.4, 1.2, 1.4))
    n_side = statues // 2
    s_z = np.linspace(-hl + 7.5, hl - 7.5, n_side)
    s_off = np.array([(sx * 4.2, 0.0, z) for sx in (-1, 1) for z in s_z])
    rng = np.random.default_rng(5)
    s_rot = rng.uniform(0, 360, len(s_off))
    s_scale = rng.uniform(0.85, 1.15, len(s_off))
    p.add("bronze", instance(statue, s_off, rotate_deg=s_rot, scale=s_scale[:, None] * np.ones(3)))
    p.add("marble", instance(pedestal, s_off))
    # ornaments: a sculpted ball on each capital
    orn = displaced_sphere((0, col_h + 1.9, 0), 0.5, segments=96, rings=48, amplitude=0.25, waves=5,
                           frequency=6.0, seed=21)
    p.add("bronze", instance(orn, offs))
    # chandelier rods
    for (cx, cy, cz) in HALL_CHANDELIERS["centers"]:
        p.add("metal", cylinder((cx, cy + HALL_CHANDELIERS["radius"] + 0.05, cz), radius=0.04,
                                height=H - cy - HALL_CHANDELIERS["radius"] - 0.05, segments=8, caps=False))
        p.add("metal", revolve([0.9, 0.95, 0.3], [cy + 0.7, cy + 0.9, cy + 1.2], segments=32,
                               center=(cx, 0, cz)))
    materials = dict(
        floor=BlinnPhong((0.45, 0.42, 0.38), (0.08, 0.08, 0.08), 50.0),
        ceiling=Diffuse((0.7, 0.66, 0.58)),
        wall=Diffuse((0.7, 0.65, 0.56)),
        stone=Diffuse((0.6, 0.56, 0.5)),
        marble=BlinnPhong((0.78, 0.76, 0.72), (0.1, 0.1, 0.1), 40.0),
        bronze=BlinnPhong((0.4, 0.26, 0.12), (0.35, 0.28, 0.18), 50.0),
        metal=BlinnPhong((0.2, 0.2, 0.2), (0.5, 0.5, 0.5), 80.0),
    )
    return p.result(), materials


GENERATORS = {"temple": temple, "conference": conference, "hall": hall}
GENERATOR_VERSION = "1"
CACHE_THRESHOLD_S = 5.0


def generator_parameters(name: str) -> dict:
    """The keyword parameters of a generator and their defaults."""
    sig = inspect.signature(GENERATORS[name])
    return {k: v.default for k, v in sig.parameters.items()}


def generate(name: str, **params) -> tuple[list, dict]:
    """Call generator `name` (``"temple"``, ``"conference"``, ``"hall"``) with `params`."""
    if name not in GENERATORS:
        raise KeyError(name)
    return GENERATORS[name](**params)


def cache_dir() -> pathlib.Path:
    """``$JAXCUTS_CACHE/scenes`` or ``~/.cache/jaxcuts/scenes`` (see `jaxcuts._config.cache_dir`)."""
    from ._config import cache_dir as root

    return root() / "scenes"


def cached_generate(name: str, **params) -> tuple[list, dict]:
    """`generate`, with an on-disk ``.npz`` cache for generators slower than `CACHE_THRESHOLD_S`.

    The key is the generator name, its full parameter set (defaults included) and
    `GENERATOR_VERSION`; the cache is never part of the repository. Materials are not cached (they
    are cheap and are objects).
    """
    full = dict(generator_parameters(name), **params)
    key = hashlib.sha1(repr((name, sorted(full.items()), GENERATOR_VERSION)).encode()).hexdigest()[:16]
    path = cache_dir() / f"{name}-{key}.npz"
    if path.exists():
        try:
            with np.load(path, allow_pickle=False) as z:
                names = [str(s) for s in z["names"]]
                parts = [(z[f"v{i}"], z[f"f{i}"], n) for i, n in enumerate(names)]
            return parts, generate_materials(name)
        except Exception:  # noqa: BLE001 - a corrupt cache is rebuilt
            pass
    t0 = time.perf_counter()
    parts, materials = generate(name, **params)
    if time.perf_counter() - t0 > CACHE_THRESHOLD_S:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            arrays = {"names": np.array([n for _, _, n in parts])}
            for i, (v, f, _) in enumerate(parts):
                arrays[f"v{i}"], arrays[f"f{i}"] = v, f
            tmp = path.with_suffix(".tmp.npz")
            np.savez(tmp, **arrays)
            os.replace(tmp, path)
        except OSError:
            pass
    return parts, materials


_MATERIAL_CACHE: dict = {}


def generate_materials(name: str) -> dict:
    """The default materials of generator `name` (computed once by a tiny call)."""
    if name not in _MATERIAL_CACHE:
        small = dict(temple={}, conference=dict(rows=1, tables_per_row=1, chairs_per_table=1,
                                                chair_segments=8, chair_rings=4),
                     hall=dict(columns=2, statues=2, statue_segments=8, statue_rings=4,
                               column_segments=8, column_rings=2))[name]
        _MATERIAL_CACHE[name] = GENERATORS[name](**small)[1]
    return _MATERIAL_CACHE[name]
