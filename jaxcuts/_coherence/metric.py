"""The paper's measure of image coherence (its figure 6, docs/design.md §5.3)."""

from __future__ import annotations

import math

import numpy as np


def _camera_prims(scene):
    from .._embree import tracer_for

    o, d = scene.camera.generate_rays(spp=1)
    return tracer_for(scene).intersect(o, d).prim, o, d


def focal_pixels(camera) -> float:
    """The pinhole's focal length in pixels: ``(height / 2) / tan(fov_deg / 2)`` (square pixels)."""
    return 0.5 * camera.height / math.tan(math.radians(camera.fov_deg) / 2)


def image_coherence(scene, prims=None, *, mode: str = "triangles") -> float:
    r"""The paper's measure of image (in)coherence: visible world area over projected area.

    $$ \rho = \frac{\sum_{t \in T_{vis}} A_{world}(t)}{\sum_{t \in T_{vis}} A_{image}(t)} $$

    (paper §4.2: "the ratio of the sum of the areas of all visible triangles to the sum of their
    projected areas"; a larger ratio means more scene per pixel, i.e. less image coherence).

    - ``mode="triangles"`` (the paper's): `T_vis` are the triangles hit by at least one camera ray
      through a pixel centre; each is clipped to the view frustum (near plane at ``1e-4`` of the
      scene diagonal) and `A_world` is the clipped polygon's area in scene units squared, `A_image`
      the area of its perspective projection on the image plane in **pixels squared** (focal
      length `focal_pixels`). Parts hidden behind other surfaces count (as in the paper); parts
      off screen do not -- without the clipping, a few big triangles (a ground plane) crossing the
      camera plane or leaving the screen dominate both sums and the ratio jumps by orders of
      magnitude between frames. Units: scene units squared per pixel.
    - ``mode="pixels"``: a finer estimate over what is actually visible: the mean world footprint of
      a pixel, ``t^2 cos^3(theta) / (f^2 |n . d|)`` per hit pixel (`t`: hit distance, `theta`: angle
      of the ray to the optical axis, `n`: geometric normal, `d`: ray direction), i.e. visible
      world area over visible projected area. Both agree on a quad facing the camera:
      ``(distance / f)^2``.

    **Arguments:** `scene`; `prims`: optional ``(H*W,)`` hit primitive per pixel (-1 miss) of the
    scene's camera (traced when omitted); `mode`.

    **Returns:** the ratio (float; ``nan`` when nothing is visible).
    """
    if prims is None or mode == "pixels":
        prims, o, d = _camera_prims(scene)
    prims = np.asarray(prims).ravel()
    if mode == "pixels":
        return _pixel_footprint(scene, prims, o, d)
    if mode != "triangles":
        raise ValueError(f"mode: expected 'triangles' or 'pixels', got {mode!r}")
    return _triangle_ratio(scene, prims)


def _pixel_footprint(scene, prims, o, d) -> float:
    """``mode="pixels"`` of `image_coherence`: the mean world footprint of a hit pixel."""
    from .._embree import tracer_for

    cam = scene.camera
    f = focal_pixels(cam)
    hit = prims >= 0
    if not hit.any():
        return float("nan")
    tracer = tracer_for(scene)
    hits = tracer.intersect(o[hit], d[hit])
    _, _, fwd = cam.frame()
    dd = d[hit].astype(np.float64)
    cos_theta = dd @ fwd
    ng = tracer.face_normal[hits.prim].astype(np.float64)
    cos_n = np.abs(np.einsum("ij,ij->i", ng, dd))
    t = hits.t.astype(np.float64)
    foot = t * t * cos_theta ** 3 / (f * f * np.maximum(cos_n, 1e-12))
    return float(foot.mean())


def _triangle_ratio(scene, prims) -> float:
    """``mode="triangles"`` of `image_coherence`: the visible triangles, clipped to the frustum."""
    from .._embree import tracer_for

    cam = scene.camera
    f = focal_pixels(cam)
    tris = tracer_for(scene).triangles.astype(np.float64)
    vis = np.unique(prims[prims >= 0])
    if not len(vis):
        return float("nan")
    t = tris[vis]
    right, up, fwd = cam.frame()
    rel = t - np.asarray(cam.eye, np.float64)
    cam_xyz = np.stack([rel @ right, rel @ up, rel @ fwd], axis=-1)  # (k, 3, 3)
    near = 1e-4 * scene.diagonal
    ty = math.tan(math.radians(cam.fov_deg) / 2)
    tx = ty * cam.width / cam.height
    # the view frustum as half-spaces a . p >= b (camera space)
    planes = [(np.array([0.0, 0.0, 1.0]), near), (np.array([-1.0, 0.0, tx]), 0.0),
              (np.array([1.0, 0.0, tx]), 0.0), (np.array([0.0, -1.0, ty]), 0.0),
              (np.array([0.0, 1.0, ty]), 0.0)]
    world = proj = 0.0
    for tri in cam_xyz:
        poly = _clip(list(tri), planes)
        if len(poly) < 3:
            continue
        p = np.array(poly)
        world += 0.5 * float(np.linalg.norm(np.cross(p - p[0], np.roll(p, -1, axis=0) - p[0]).sum(0)))
        u = f * p[:, 0] / p[:, 2]
        v = f * p[:, 1] / p[:, 2]
        proj += 0.5 * abs(float(np.dot(u, np.roll(v, -1)) - np.dot(v, np.roll(u, -1))))
    return float(world / proj) if proj > 0 else float("nan")


def _clip(poly, planes):
    """Sutherland-Hodgman clipping of a convex polygon (list of 3-vectors) by half-spaces
    ``a . p >= b``."""
    for a, b in planes:
        out = []
        for i in range(len(poly)):
            p, q = poly[i], poly[(i + 1) % len(poly)]
            dp, dq = float(a @ p) - b, float(a @ q) - b
            if dp >= 0:
                out.append(p)
            if (dp >= 0) != (dq >= 0):
                out.append(p + (dp / (dp - dq)) * (q - p))
        poly = out
        if len(poly) < 3:
            return []
    return poly
