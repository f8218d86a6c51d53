"""Small scenes built through the public API, shared by several test files."""

import numpy as np
import trimesh

import jaxcuts as jc


def quad(center, half, normal_axis=1, flip=False):
    """A square quad perpendicular to an axis (y by default), as (vertices, faces)."""
    c = np.asarray(center, float)
    a, b = [i for i in range(3) if i != normal_axis]
    v = np.zeros((4, 3)) + c
    v[:, a] += np.array([-1, 1, 1, -1]) * half
    v[:, b] += np.array([-1, -1, 1, 1]) * half
    f = np.array([[0, 1, 2], [0, 2, 3]])
    return v, (f[:, ::-1] if flip else f)


def plane_scene(lights, *, occluder=False, material=None, size=64, camera_height=3.0, eye=None):
    """A 4x4 floor at y=0 seen from straight above, optionally a small occluder quad at y=1."""
    v, f = quad((0, 0, 0), 2.0)
    meshes = [jc.Mesh(v, f, material=material or jc.Diffuse((0.5, 0.5, 0.5)), name="floor")]
    if occluder:
        ov, of = quad((0, 1.0, 0), 0.5)
        meshes.append(jc.Mesh(ov, of, material=jc.Diffuse((0.2, 0.2, 0.2)), name="occluder"))
    cam = jc.Camera(eye=eye or (0, camera_height, 0), target=(0, 0, 0), up=(0, 0, -1), fov_deg=60.0,
                    width=size, height=size)
    return jc.Scene(meshes=meshes, lights=lights, camera=cam)


def three_kinds_scene(seed=0, size=(40, 30), counts=(15, 25, 8), sphere_subdivisions=2):
    """A floor, a box and a glossy ball lit by random omni, oriented and directional lights.

    `counts` = (omni, oriented, directional). Returns ``(scene, meshes)``.
    """
    rng = np.random.default_rng(seed)
    fv, ff = quad((0, 0, 0), 3.0)
    box = trimesh.creation.box(extents=(1, 1, 1))
    box.apply_translation((0.4, 0.5, -0.3))
    sph = trimesh.creation.icosphere(subdivisions=sphere_subdivisions, radius=0.6)
    sph.apply_translation((-1.0, 0.6, 0.5))
    meshes = [
        jc.Mesh(fv, ff, material=jc.Diffuse((0.6, 0.55, 0.5)), name="floor"),
        jc.Mesh(box.vertices, box.faces, material=jc.Diffuse((0.2, 0.5, 0.8)), name="box"),
        jc.Mesh(sph.vertices, sph.faces, material=jc.BlinnPhong((0.5, 0.2, 0.2), (0.4, 0.4, 0.4), 30.0),
                name="ball"),
    ]
    n_omni, n_oriented, n_dir = counts
    n = n_omni + n_oriented
    pos = rng.uniform((-2.5, 1.5, -2.5), (2.5, 3.0, 2.5), (n, 3))
    nrm = rng.normal(size=(n, 3))
    nrm[:, 1] = -np.abs(nrm[:, 1]) - 0.5
    dirs = rng.normal(size=(n_dir, 3))
    dirs[:, 1] = np.abs(dirs[:, 1]) + 0.2
    lights = jc.Lights.concat([
        jc.Lights.omni(pos[:n_omni], rng.uniform(0.2, 1.0, (n_omni, 3))),
        jc.Lights.oriented(pos[n_omni:], nrm[n_omni:], rng.uniform(0.2, 1.0, (n_oriented, 3))),
        jc.Lights.directional(dirs, rng.uniform(0.05, 0.2, (n_dir, 3))),
    ])
    cam = jc.Camera(eye=(3.5, 3.0, 4.5), target=(0, 0.4, 0), width=size[0], height=size[1], fov_deg=50)
    return jc.Scene(meshes=meshes, lights=lights, camera=cam), meshes


def covers_each_light_once(tree, nodes) -> bool:
    """The node ids `nodes` (a cut, possibly padded at its end with -1) cover every light of
    `tree` exactly once, and the padding is only at the end."""
    nodes = np.asarray(nodes).ravel()
    valid = nodes[nodes >= 0]
    if not np.all(nodes[len(valid):] < 0):
        return False  # a -1 in the middle: not a packed cut
    count = np.zeros(tree.num_lights, int)
    for v in valid:
        count[tree.lights_of(int(v))] += 1
    return bool(np.all(count == 1))


def is_below(tree, a, b) -> bool:
    """Node `a` is `b` or a descendant of `b`."""
    while a >= 0:
        if a == b:
            return True
        a = int(tree.parent[a])
    return False
