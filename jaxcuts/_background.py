"""What a camera ray that misses every surface sees: the scene's environment (docs/design.md §1).

An environment light (an HDR lat-long map or a procedural sky) lights the scene through the
directional lights sampled from it (`jaxcuts._sources.environment_lights`); its map is also what
the camera sees where its rays escape, as Mitsuba and pbrt show it. The scene keeps each
environment as an `EnvironmentMap` (`Scene.environments`; the loader fills it from every
``type = "environment"`` entry) and `add_background` adds their radiance, looked up in the camera
ray's direction, to the image's missed camera samples after a method has shaded the hits.

It is not a light path: no method sees it, so no cut, bound, estimate or statistic changes (the
error statistics are over hit pixels); ``render(..., hide_environment=True)`` (the CLI's
``--hide-environment``) leaves the misses black, as every image was before. Several environments
add up, as their lights do. Area emitters are lights, not geometry, and are not shown.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True, eq=False)
class EnvironmentMap:
    """An environment as the camera sees it: ``scale * L(R^T w)`` with `L` the lat-long `image`
    (nearest pixel) and `R` the map's frame (`jaxcuts._sources.environment_frame`: ``+y`` of
    the map onto `up`, then `rotation_deg` about `up`), the same radiance its lights sample."""

    image: np.ndarray  # (H, W, 3) float32 lat-long radiance, row 0 at the zenith
    scale: float = 1.0
    rotation_deg: float = 0.0
    up: tuple = (0.0, 1.0, 0.0)

    def radiance(self, directions) -> np.ndarray:
        """``(n, 3)`` float32 radiance towards world `directions` ``(n, 3)`` (from the camera)."""
        from ._sources import environment_lookup

        return (self.scale * environment_lookup(self.image, directions, rotation_deg=self.rotation_deg,
                                                up=self.up)).astype(np.float32)


def background_radiance(scene, directions) -> np.ndarray:
    """Summed radiance ``(n, 3)`` of the scene's environments towards `directions` (zero when it
    has none)."""
    out = np.zeros((len(directions), 3), np.float32)
    for env in getattr(scene, "environments", ()):
        out += env.radiance(directions)
    return out


def add_background(scene, image, wo, hit, pixel, spp: int, *, subset=None, hide: bool = False):
    """`image` ``(H, W, 3)`` with the environments' radiance added at the missed camera samples.

    **Arguments:** `wo` ``(P, 3)`` (towards the camera, so the ray's direction is ``-wo``), `hit`
    ``(P,)`` and `pixel` ``(P,)`` of every camera sample (`jaxcuts._render.gbuffer`'s points, misses
    included); `spp`: samples per pixel (each missed sample adds ``L / spp``: the box filter of the
    hits'); `subset`: the flat indices of the rendered pixels (None: all); `hide`: return `image`
    unchanged. The image is returned as it is when the scene has no environment.
    """
    from ._options import check_bool

    if check_bool("hide_environment", hide) or not getattr(scene, "environments", ()):
        return image
    miss = ~np.asarray(hit, bool)
    if subset is not None:
        keep = np.zeros(image.shape[0] * image.shape[1], bool)
        keep[subset] = True
        miss &= keep[pixel]
    if not miss.any():
        return image
    radiance = background_radiance(scene, -np.asarray(wo, np.float64)[miss]) / spp
    flat = image.reshape(-1, 3).astype(np.float64)
    np.add.at(flat, pixel[miss], radiance)
    return flat.astype(np.float32).reshape(image.shape)
