"""Small scenes built through the public API, shared by several test files."""

import numpy as np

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
