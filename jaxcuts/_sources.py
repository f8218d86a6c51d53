"""Light sources turned into point lights (docs/design.md §1, the list of light sources).

Lightcuts (Walter et al. 2005, §2) renders every kind of illumination as a large set of point
lights; this module makes them:

- **area emitters** (rectangle, cylinder, sphere) of radiance ``Le`` and area ``A``, sampled by
  ``N`` stratified points: each an oriented light with ``m`` = the emitter's outward normal and
  ``I = Le A / N`` (so ``sum I = Le A`` and the emitted power ``pi sum Y(I) = pi Y(Le) A``);
- **environments** (an HDR lat-long map, read from EXR, or a procedural sky): ``N`` directions
  importance-sampled with solid-angle pdf ``p(w)``, each a directional light with
  ``E = L(w) / (N p(w))``;
- **indirect light** by instant radiosity (Keller 1997): photon paths from the emitters traced
  with Embree, each diffuse hit with flux ``Phi`` leaves an oriented virtual point light (VPL)
  with ``m`` = the surface normal and ``I = albedo Phi / pi``.

Every function returns a `jaxcuts.Lights` whose ``origin`` is ``AREA``, ``ENVIRONMENT`` or ``VPL``.
Randomness comes from ``numpy.random.default_rng(seed)``: the same arguments give the same lights.

Lat-long (equirectangular) convention, shared by `environment_lights`, `environment_pdf`,
`environment_lookup` and `sky_image`: in the map's own frame ``+y`` is up; pixel row ``i`` of an
``(H, W, 3)`` map covers polar angle ``theta in [i pi / H, (i + 1) pi / H]`` (row 0 is the zenith,
the last row the nadir); column ``j`` covers azimuth ``phi in [2 pi j / W, 2 pi (j + 1) / W]``
(``u = phi / 2 pi``); the direction is ``(sin theta cos phi, cos theta, sin theta sin phi)``. The map
frame is turned into the world by the minimal rotation taking ``+y`` onto ``up``, followed by a
rotation of ``rotation_deg`` about ``up`` (right-hand rule: counter-clockwise seen from above).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ._lights import AREA, DIRECTIONAL, ENVIRONMENT, OMNI, ORIENTED, VPL, Lights
from ._scene import SceneError, _rgb

LUMA = np.array([0.2126, 0.7152, 0.0722])


# -- validation ----------------------------------------------------------------------------------

def _count(value, field: str, *, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise SceneError(f"{field}: must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _vec3(value, field: str, *, unit: bool = False) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise SceneError(f"{field}: expected a 3-vector, got {value!r}") from None
    if arr.shape != (3,):
        raise SceneError(f"{field}: expected a 3-vector, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise SceneError(f"{field}: values must be finite, got {arr.tolist()}")
    if unit:
        length = float(np.linalg.norm(arr))
        if length < 1e-12:
            raise SceneError(f"{field}: must not be the zero vector")
        arr = arr / length
    return arr


def _positive(value, field: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise SceneError(f"{field}: expected a number, got {value!r}") from None
    if not (math.isfinite(x) and x > 0):
        raise SceneError(f"{field}: must be a finite number > 0, got {value!r}")
    return x


def _frame(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents ``(t, b)`` with ``(t, b, n)`` right-handed orthonormal, for `(..., 3)` unit `n`.

    Duff et al. 2017, "Building an orthonormal basis, revisited" (branchless, no singularity).
    """
    x, y, z = n[..., 0], n[..., 1], n[..., 2]
    sign = np.where(z >= 0, 1.0, -1.0)
    a = -1.0 / (sign + z)
    b = x * y * a
    t = np.stack([1.0 + sign * x * x * a, sign * b, -sign * x], axis=-1)
    bb = np.stack([b, sign + y * y * a, -y], axis=-1)
    return t, bb


def _luminance(rgb) -> np.ndarray:
    return np.asarray(rgb, np.float64) @ LUMA


# -- stratification --------------------------------------------------------------------------------

def _strata_rows(count: int, aspect: float) -> np.ndarray:
    """Columns per row of exactly `count` equal-area strata of the unit square.

    The square stands for a domain ``aspect`` times as wide (u) as it is tall (v). It is cut into
    ``rows ~ sqrt(count / aspect)`` horizontal bands; band ``j`` holds ``cols_j`` cells
    (``count // rows`` or one more) and has height ``cols_j / count``, so that every cell has area
    ``1 / count`` and is close to square in world units.
    """
    rows = int(np.clip(round(math.sqrt(count / max(aspect, 1e-12))), 1, count))
    cols = np.full(rows, count // rows, np.int64)
    cols[: count % rows] += 1
    return cols


def stratified_square(count: int, aspect: float, rng) -> np.ndarray:
    """`count` jittered samples of ``[0, 1)^2``, one in each stratum of `_strata_rows` (row-major).

    **Returns:** `(count, 2)` float64 ``(s, t)``: ``s`` along the width, ``t`` along the height.
    """
    cols = _strata_rows(count, aspect)
    row = np.repeat(np.arange(len(cols)), cols)
    col = np.arange(count) - np.repeat(np.cumsum(cols) - cols, cols)
    bottom = (np.cumsum(cols) - cols) / count
    jitter = rng.random((count, 2))
    s = (col + jitter[:, 0]) / cols[row]
    t = bottom[row] + jitter[:, 1] * cols[row] / count
    return np.stack([s, np.minimum(t, np.nextafter(1.0, 0.0))], axis=1)


def stratum_index(st: np.ndarray, count: int, aspect: float) -> np.ndarray:
    """The stratum (row-major id) of `_strata_rows` that holds each sample ``(s, t)`` (for tests)."""
    cols = _strata_rows(count, aspect)
    top = np.cumsum(cols) / count
    row = np.minimum(np.searchsorted(top, st[:, 1], side="right"), len(cols) - 1)
    col = np.minimum(np.floor(st[:, 0] * cols[row]).astype(np.int64), cols[row] - 1)
    return (np.cumsum(cols) - cols)[row] + col


def _area_lights(position, normal, intensity_per_light, n) -> Lights:
    return Lights.oriented(position, normal, np.broadcast_to(intensity_per_light, (n, 3)).copy(),
                           origin=AREA)


# -- area emitters ---------------------------------------------------------------------------------

def rectangle_emitter(center, edge_u, edge_v, radiance, count, *, seed=0, two_sided=False) -> Lights:
    r"""Point lights for a rectangular (parallelogram) emitter of uniform radiance.

    The emitter is ``{center + s edge_u + t edge_v : s, t in [-1/2, 1/2]}`` (full edge vectors),
    with normal ``m = normalize(edge_u x edge_v)`` and area ``A = |edge_u x edge_v|``. Its
    parameter square is cut into exactly `count` equal-area strata on a near-square grid (in world
    units, see `stratified_square`), jittered once each; every sample becomes an oriented light
    with normal ``m`` and ``I = L_e A / N``, so that the emitted power is
    $\pi \sum_k I_k = \pi L_e A$ (Lightcuts §2: area lights as oriented point lights).

    **Arguments:**

    - `center`, `edge_u`, `edge_v`: 3-vectors.
    - `radiance`: ``L_e``, a non-negative scalar or RGB.
    - `count`: number of point lights ``N >= 1`` (``>= 2`` when two-sided).
    - `seed`: jitter seed.
    - `two_sided`: emit from both faces: ``ceil(N/2)`` samples face ``+m`` and ``floor(N/2)`` face
      ``-m``, each face stratified on its own with ``I = L_e A / N_face`` (a two-sided emitter
      radiates twice the power of a one-sided one).

    **Returns:** a `Lights` of `count` oriented lights with ``origin = AREA``.
    """
    c = _vec3(center, "center")
    u = _vec3(edge_u, "edge_u")
    v = _vec3(edge_v, "edge_v")
    le = _rgb(radiance, "radiance").astype(np.float64)
    n = _count(count, "count", minimum=2 if two_sided else 1)
    cross = np.cross(u, v)
    area = float(np.linalg.norm(cross))
    lu, lv = float(np.linalg.norm(u)), float(np.linalg.norm(v))
    if lu < 1e-12 or lv < 1e-12 or area <= 1e-9 * lu * lv:
        raise SceneError("edge_u/edge_v: rectangle is degenerate (zero-length or parallel edges)")
    m = cross / area
    rng = np.random.default_rng(seed)
    faces = [(m, n - n // 2), (-m, n // 2)] if two_sided else [(m, n)]
    parts = []
    for normal, k in faces:
        st = stratified_square(k, lu / lv, rng) - 0.5
        pos = c + st[:, :1] * u + st[:, 1:] * v
        parts.append(_area_lights(pos, np.broadcast_to(normal, (k, 3)), le * area / k, k))
    return Lights.concat(parts)


def cylinder_emitter(base_center, axis, radius, height, radiance, count, *, seed=0) -> Lights:
    r"""Point lights for the lateral surface of a cylinder, emitting outwards.

    The surface is ``base_center + h a + radius (cos(phi) t + sin(phi) b)`` for
    ``h in [0, height]``, ``phi in [0, 2 pi)`` (``a = normalize(axis)``, ``(t, b)`` a tangent frame);
    area ``A = 2 pi radius height``; the caps do not emit. ``(phi / 2 pi, h / height)`` is
    stratified into exactly `count` equal-area, near-square strata; each sample is an oriented light
    with the outward radial normal and ``I = L_e A / N``.

    **Arguments:** `base_center`, `axis` (3-vectors), `radius`, `height` (> 0), `radiance` (``L_e``,
    scalar or RGB), `count` (``N``), `seed`.

    **Returns:** a `Lights` of `count` oriented lights with ``origin = AREA``.
    """
    c = _vec3(base_center, "base_center")
    a = _vec3(axis, "axis", unit=True)
    r = _positive(radius, "radius")
    h = _positive(height, "height")
    le = _rgb(radiance, "radiance").astype(np.float64)
    n = _count(count, "count")
    area = 2 * math.pi * r * h
    t, b = _frame(a)
    st = stratified_square(n, 2 * math.pi * r / h, np.random.default_rng(seed))
    phi = 2 * math.pi * st[:, :1]
    normal = np.cos(phi) * t + np.sin(phi) * b
    pos = c + st[:, 1:] * h * a + r * normal
    return _area_lights(pos, normal, le * area / n, n)


def sphere_emitter(center, radius, radiance, count, *, seed=0) -> Lights:
    r"""Point lights for a sphere emitting outwards.

    Stratified samples ``(s, t)`` of the unit square are mapped to the sphere by Archimedes'
    area-preserving cylindrical projection ``z = 1 - 2t``, ``phi = 2 pi s`` (``z`` along world
    ``+y``), so equal-area strata of the square are equal-area strata of the sphere; the grid is
    chosen for the mapping's ``pi : 1`` aspect. Each sample is an oriented light with the outward
    normal and ``I = L_e A / N``, ``A = 4 pi radius^2``.

    **Arguments:** `center`, `radius` (> 0), `radiance` (scalar or RGB), `count` (``N``), `seed`.

    **Returns:** a `Lights` of `count` oriented lights with ``origin = AREA``.
    """
    c = _vec3(center, "center")
    r = _positive(radius, "radius")
    le = _rgb(radiance, "radiance").astype(np.float64)
    n = _count(count, "count")
    st = stratified_square(n, math.pi, np.random.default_rng(seed))
    y = 1 - 2 * st[:, 1]
    phi = 2 * math.pi * st[:, 0]
    s = np.sqrt(np.maximum(0.0, 1 - y * y))
    normal = np.stack([s * np.cos(phi), y, s * np.sin(phi)], axis=1)
    return _area_lights(c + r * normal, normal, le * 4 * math.pi * r * r / n, n)


# -- environments ----------------------------------------------------------------------------------

def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation matrix about a unit axis."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


def environment_frame(rotation_deg=0.0, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """The `(3, 3)` rotation taking map-frame directions (``+y`` up) to world directions.

    The minimal rotation taking ``+y`` onto `up`, then `rotation_deg` about `up` (right-hand rule).
    """
    u = _vec3(up, "up", unit=True)
    try:
        angle = math.radians(float(rotation_deg))
    except (TypeError, ValueError):
        raise SceneError(f"rotation_deg: expected a number, got {rotation_deg!r}") from None
    if not math.isfinite(angle):
        raise SceneError(f"rotation_deg: must be finite, got {rotation_deg!r}")
    y = np.array([0.0, 1.0, 0.0])
    axis = np.cross(y, u)
    s, c = float(np.linalg.norm(axis)), float(np.dot(y, u))
    if s < 1e-12:
        align = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])  # 180 degrees about x
    else:
        align = _rotation(axis / s, math.atan2(s, c))
    return _rotation(u, angle) @ align


def _check_map(image, field="image") -> np.ndarray:
    try:
        img = np.asarray(image, np.float64)
    except (TypeError, ValueError):
        raise SceneError(f"{field}: not a numeric array") from None
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[..., :3]
    if img.ndim != 3 or img.shape[2] != 3 or img.shape[0] < 1 or img.shape[1] < 1:
        raise SceneError(f"{field}: expected an (H, W, 3) lat-long map, got shape {img.shape}")
    if not np.all(np.isfinite(img)):
        raise SceneError(f"{field}: contains NaN or infinite values")
    if np.any(img < 0):
        raise SceneError(f"{field}: negative radiance is not allowed")
    return img


def _row_cos(h: int) -> np.ndarray:
    """``cos(theta)`` at the `h + 1` row boundaries (row 0 starts at the zenith)."""
    return np.cos(np.arange(h + 1) * math.pi / h)


def pixel_solid_angles(height: int, width: int) -> np.ndarray:
    """Solid angle of each lat-long pixel, `(H, W)`: ``(2 pi / W) (cos theta_i - cos theta_{i+1})``."""
    c = _row_cos(height)
    return np.repeat(((c[:-1] - c[1:]) * 2 * math.pi / width)[:, None], width, axis=1)


def _pixel_of(image_shape, directions, rotation_deg, up) -> tuple[np.ndarray, np.ndarray]:
    h, w = image_shape[:2]
    d = np.asarray(directions, np.float64).reshape(-1, 3)
    d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
    local = d @ environment_frame(rotation_deg, up)  # R^T d, row-wise
    theta = np.arccos(np.clip(local[:, 1], -1, 1))
    phi = np.mod(np.arctan2(local[:, 2], local[:, 0]), 2 * math.pi)
    row = np.clip((theta / math.pi * h).astype(np.int64), 0, h - 1)
    col = np.clip((phi / (2 * math.pi) * w).astype(np.int64), 0, w - 1)
    return row, col


def environment_lookup(image, directions, *, rotation_deg=0.0, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """Radiance ``L(w)`` of a lat-long map (nearest pixel) for world `directions` `(n, 3)`."""
    img = _check_map(image)
    row, col = _pixel_of(img.shape, directions, rotation_deg, up)
    return img[row, col].astype(np.float32)


def _pixel_weights(img: np.ndarray) -> tuple[np.ndarray, float]:
    weight = _luminance(img) * pixel_solid_angles(*img.shape[:2])
    return weight, float(weight.sum())


def environment_pdf(image, directions, *, rotation_deg=0.0, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    r"""Solid-angle pdf ``p(w)`` with which `environment_lights` samples world `directions`.

    A pixel is chosen with probability ``P_ij = Y_ij Omega_ij / sum(Y Omega)`` and a direction
    uniformly in its solid angle ``Omega_ij``, so ``p(w) = Y_ij / sum_kl Y_kl Omega_kl``.
    """
    img = _check_map(image)
    weight, total = _pixel_weights(img)
    if total <= 0:
        raise SceneError("image: the environment map is black (zero luminance everywhere)")
    row, col = _pixel_of(img.shape, directions, rotation_deg, up)
    return _luminance(img[row, col]) / total


def environment_lights(image, count, *, seed=0, scale=1.0, rotation_deg=0.0,
                       up=(0.0, 1.0, 0.0)) -> Lights:
    r"""Directional lights that importance-sample an HDR lat-long environment map.

    Pixels are chosen by stratified 1D inversion of the CDF of ``Y_ij Omega_ij`` (luminance times
    the pixel's exact solid angle, i.e. ``Y sin(theta)`` integrated over the pixel); the inverted
    sample's remainder places the azimuth inside the pixel and a second uniform number places
    ``cos(theta)``, so the direction is uniform in the pixel's solid angle and
    ``p(w) = Y_ij / sum(Y Omega)`` (see `environment_pdf`). Each of the ``N`` directions becomes a
    directional light with

    $$E = \mathrm{scale} \cdot L(w) / (N p(w)),$$

    an unbiased estimate of the irradiance integral
    $\int L(w) \max(0, n \cdot w) dw \approx \sum_k E_k \max(0, n \cdot w_k)$. Nothing is merged: a
    bright pixel receives many lights with distinct directions. Pixels of zero luminance (black)
    get no lights and lose nothing (their radiance is zero, as the luma weights are positive).

    Map convention: see the module docstring (``+y`` up, row 0 = zenith,
    ``w = (sin t cos p, cos t, sin t sin p)``, ``p = 2 pi u``, turned by `rotation_deg` about `up`).

    **Arguments:**

    - `image`: `(H, W, 3)` float lat-long map of radiance (an alpha channel is dropped).
    - `count`: number of lights ``N >= 1``.
    - `seed`, `scale` (> 0, multiplies the radiance), `rotation_deg`, `up`.

    **Returns:** a `Lights` of `count` directional lights with ``origin = ENVIRONMENT``.

    A black map (zero luminance everywhere) raises `SceneError`.
    """
    img = _check_map(image)
    n = _count(count, "count")
    sc = _positive(scale, "scale")
    frame = environment_frame(rotation_deg, up)
    h, w = img.shape[:2]
    weight, total = _pixel_weights(img)
    if total <= 0:
        raise SceneError("image: the environment map is black (zero luminance everywhere)")
    flat = weight.ravel()
    cdf = np.cumsum(flat) / total
    rng = np.random.default_rng(seed)
    u = (np.arange(n) + rng.random(n)) / n
    last = int(np.flatnonzero(flat > 0)[-1])
    idx = np.minimum(np.searchsorted(cdf, u, side="right"), last)
    prob = flat[idx] / total
    start = cdf[idx] - prob
    rem = np.clip((u - start) / prob, 0.0, np.nextafter(1.0, 0.0))
    row, col = np.divmod(idx, w)
    phi = 2 * math.pi * (col + rem) / w
    c = _row_cos(h)
    cos_t = c[row] - rng.random(n) * (c[row] - c[row + 1])
    sin_t = np.sqrt(np.maximum(0.0, 1 - cos_t * cos_t))
    local = np.stack([sin_t * np.cos(phi), cos_t, sin_t * np.sin(phi)], axis=1)
    direction = local @ frame.T
    radiance = img[row, col]
    pdf = _luminance(radiance) / total
    irradiance = sc * radiance / (n * pdf)[:, None]
    return Lights.directional(direction, irradiance, origin=ENVIRONMENT)


# -- procedural sky --------------------------------------------------------------------------------

_XYZ_TO_RGB = np.array([[3.2406, -1.5372, -0.4986],
                        [-0.9689, 1.8758, 0.0415],
                        [0.0557, -0.2040, 1.0570]])


def _perez(cos_theta, gamma, coeff):
    a, b, c, d, e = coeff
    return (1 + a * np.exp(b / np.maximum(cos_theta, 1e-3))) * (1 + c * np.exp(d * gamma)
                                                                 + e * np.cos(gamma) ** 2)


def _preetham(cos_theta, gamma, theta_sun, turbidity):
    """Preetham, Shirley & Smits 1999 (appendix A.2): sky xyY -> linear sRGB, luminance in kcd/m^2."""
    t = turbidity
    cy = (0.1787 * t - 1.4630, -0.3554 * t + 0.4275, -0.0227 * t + 5.3251, 0.1206 * t - 2.5771,
          -0.0670 * t + 0.3703)
    cx = (-0.0193 * t - 0.2592, -0.0665 * t + 0.0008, -0.0004 * t + 0.2125, -0.0641 * t - 0.8989,
          -0.0033 * t + 0.0452)
    cyy = (-0.0167 * t - 0.2608, -0.0950 * t + 0.0092, -0.0079 * t + 0.2102, -0.0441 * t - 1.6537,
           -0.0109 * t + 0.0529)
    ts = theta_sun
    chi = (4.0 / 9.0 - t / 120.0) * (math.pi - 2 * ts)
    y_zenith = (4.0453 * t - 4.9710) * math.tan(chi) - 0.2155 * t + 2.4192
    th = np.array([ts ** 3, ts ** 2, ts, 1.0])
    tt = np.array([t * t, t, 1.0])
    x_zenith = tt @ np.array([[0.00166, -0.00375, 0.00209, 0.0],
                              [-0.02903, 0.06377, -0.03202, 0.00394],
                              [0.11693, -0.21196, 0.06052, 0.25886]]) @ th
    yy_zenith = tt @ np.array([[0.00275, -0.00610, 0.00317, 0.0],
                               [-0.04214, 0.08970, -0.04153, 0.00516],
                               [0.15346, -0.26756, 0.06670, 0.26688]]) @ th
    def channel(zenith, coeff):
        return zenith * _perez(cos_theta, gamma, coeff) / _perez(np.array(1.0), np.array(ts), coeff)

    lum = np.maximum(channel(y_zenith, cy), 0.0)
    x = channel(x_zenith, cx)
    y = np.maximum(channel(yy_zenith, cyy), 1e-6)
    xyz = np.stack([x / y * lum, lum, (1 - x - y) / y * lum], axis=-1)
    return np.maximum(xyz @ _XYZ_TO_RGB.T, 0.0)


def sky_image(sun_direction=(0.3, 0.8, 0.2), *, turbidity=3.0, sun_radiance=None,
              sun_radius_deg=0.5, sun_color=(1.0, 0.93, 0.84), ground_albedo=0.3,
              width=256, height=128) -> np.ndarray:
    r"""A procedural HDR sky as a lat-long map (same convention as `environment_lights`).

    - **Sky** (above the horizon): the Preetham et al. 1999 analytic daylight model, a Perez
      distribution ``F(theta, gamma) = (1 + A e^{B / cos theta})(1 + C e^{D gamma} + E cos^2 gamma)``
      for each of ``Y, x, y`` scaled by the zenith values, converted xyY -> XYZ -> linear sRGB;
      luminance in kcd/m^2 (a clear midday zenith is a few units), evaluated at pixel centres.
    - **Sun**: a disk of angular radius `sun_radius_deg` (default 0.5 deg, about twice the real
      sun, which softens shadows a little) and radiance `sun_radiance` (RGB or scalar). Its energy
      is exact whatever the resolution: the pixels it covers (coverage from 16x16 sub-samples)
      receive ``L_sun Omega_sun c_ij / sum_kl c_kl Omega_kl``, so the map integrates to
      ``L_sun Omega_sun``. The default ``sun_radiance=None`` gives the sun an illuminance of
      100 (klux, the sky's units) at normal incidence, tinted by `sun_color` (normalised to unit
      luminance): a clear-sky ratio of sun to sky light.
    - **Ground** (below the horizon): a constant diffuse ground of albedo `ground_albedo` lit by
      the sky and sun, radiance ``albedo E_horizontal / pi``.

    **Arguments:** `sun_direction` (map frame, ``+y`` up; must be above the horizon),
    `turbidity` (Preetham's ``T``, in [1.7, 10]), `sun_radiance`, `sun_radius_deg` (in (0, 10]),
    `sun_color`, `ground_albedo` ([0, 1]), `width`, `height` (pixels).

    **Returns:** `(height, width, 3)` float32, deterministic.
    """
    sun = _vec3(sun_direction, "sun_direction", unit=True)
    if sun[1] <= 0:
        raise SceneError(f"sun_direction: must be above the horizon (y > 0), got {sun.tolist()}")
    t = float(turbidity)
    if not (math.isfinite(t) and 1.7 <= t <= 10):
        raise SceneError(f"turbidity: must be in [1.7, 10], got {turbidity!r}")
    w = _count(width, "width")
    h = _count(height, "height")
    rad = math.radians(_positive(sun_radius_deg, "sun_radius_deg"))
    if rad > math.radians(10):
        raise SceneError(f"sun_radius_deg: must be at most 10, got {sun_radius_deg!r}")
    alb = _rgb(ground_albedo, "ground_albedo").astype(np.float64)
    if np.any(alb > 1):
        raise SceneError(f"ground_albedo: must be in [0, 1], got {alb.tolist()}")
    omega_sun = 2 * math.pi * (1 - math.cos(rad))
    if sun_radiance is None:
        col = _rgb(sun_color, "sun_color").astype(np.float64)
        if _luminance(col) <= 0:
            raise SceneError("sun_color: must have a positive luminance")
        l_sun = col / _luminance(col) * (100.0 / omega_sun)
    else:
        l_sun = _rgb(sun_radiance, "sun_radiance").astype(np.float64)

    theta = (np.arange(h) + 0.5) * math.pi / h
    phi = (np.arange(w) + 0.5) * 2 * math.pi / w
    ct, st = np.cos(theta)[:, None], np.sin(theta)[:, None]
    dirs = np.stack(np.broadcast_arrays(st * np.cos(phi), ct, st * np.sin(phi)), axis=-1)
    gamma = np.arccos(np.clip(dirs @ sun, -1, 1))
    theta_sun = math.acos(min(1.0, sun[1]))
    above = np.broadcast_to(ct > 0, (h, w))
    img = np.zeros((h, w, 3))
    img[above] = _preetham(np.broadcast_to(ct, (h, w))[above], gamma[above], theta_sun, t)

    # Sun disk: coverage of candidate pixels by sub-sampling, then exact energy.
    omega = pixel_solid_angles(h, w)
    reach = rad + math.hypot(math.pi / h, 2 * math.pi / w)
    cand_r, cand_c = np.nonzero(gamma < reach)
    sub = 16
    g = (np.arange(sub) + 0.5) / sub
    c = _row_cos(h)
    cos_s = c[cand_r][:, None, None] - g[None, :, None] * (c[cand_r] - c[cand_r + 1])[:, None, None]
    phi_s = 2 * math.pi * (cand_c[:, None, None] + g[None, None, :]) / w
    sin_s = np.sqrt(np.maximum(0.0, 1 - cos_s ** 2))
    d_sub = np.stack(np.broadcast_arrays(sin_s * np.cos(phi_s), cos_s, sin_s * np.sin(phi_s)), -1)
    cover = np.mean(d_sub @ sun >= math.cos(rad), axis=(1, 2))
    if not np.any(cover > 0):  # a disk smaller than the sub-sample spacing: its pixel takes it all
        r0, c0 = _pixel_of((h, w), sun[None], 0.0, (0.0, 1.0, 0.0))
        cand_r, cand_c, cover = r0, c0, np.ones(1)
    share = cover * omega[cand_r, cand_c]
    img[cand_r, cand_c] += (l_sun * omega_sun)[None] * (cover / share.sum())[:, None]

    # Ground: a diffuse plane lit by everything above the horizon (sky + sun).
    c_mid = np.broadcast_to(ct, (h, w))
    e_horizontal = np.einsum("ij,ijk->k", np.where(above, omega * np.maximum(c_mid, 0), 0.0), img)
    img[~above] = alb * e_horizontal / math.pi
    return img.astype(np.float32)


# -- reading maps ----------------------------------------------------------------------------------

def read_environment(path) -> np.ndarray:
    """An environment map from disk as `(H, W, 3)` float32 (lat-long, see the module docstring).

    OpenEXR files are read with OpenEXR's `File` API (channels ``RGB``/``RGBA`` interleaved, or
    ``R``, ``G``, ``B`` separately, or a single ``Y`` broadcast to grey). Radiance ``.hdr`` files
    are handed to `jaxcuts._hdr.read_hdr` when that module exists. A missing or unreadable file
    raises `SceneError` naming the path.
    """
    p = Path(path)
    if not p.is_file():
        raise SceneError(f"{p}: environment map not found")
    if p.suffix.lower() in (".hdr", ".pic", ".rgbe"):
        try:
            from ._hdr import read_hdr
        except ImportError:
            raise SceneError(f"{p}: Radiance .hdr files need jaxcuts._hdr.read_hdr, "
                             f"which is not available") from None
        img = read_hdr(str(p))
    else:
        import OpenEXR

        try:
            with OpenEXR.File(str(p)) as f:
                chans = {k: np.asarray(c.pixels) for k, c in f.channels().items()}
        except Exception as e:  # OpenEXR raises plain exceptions with long messages
            first = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise SceneError(f"{p}: not a readable OpenEXR file ({first})") from None
        img = None
        for key in ("RGB", "RGBA"):
            if key in chans:
                img = chans[key][..., :3]
                break
        if img is None and all(k in chans for k in "RGB"):
            img = np.stack([chans[k] for k in "RGB"], axis=-1)
        if img is None:
            for key in ("Y", "L"):
                if key in chans:
                    img = np.repeat(chans[key][..., None], 3, axis=-1)
                    break
        if img is None:
            raise SceneError(f"{p}: no RGB or Y channels (found {', '.join(chans) or 'none'})")
    img = np.asarray(img, np.float32)
    if img.ndim != 3 or img.shape[2] != 3:
        raise SceneError(f"{p}: expected an (H, W, 3) image, got shape {img.shape}")
    if not np.all(np.isfinite(img)) or np.any(img < 0):
        raise SceneError(f"{p}: environment map has negative, NaN or infinite values")
    return img


# -- instant radiosity -----------------------------------------------------------------------------

def _cosine_directions(normal: np.ndarray, rng) -> np.ndarray:
    """Cosine-weighted directions about unit normals `(n, 3)` (pdf ``cos / pi``)."""
    n = len(normal)
    u1, u2 = rng.random(n), rng.random(n)
    r, phi = np.sqrt(u1), 2 * math.pi * u2
    t, b = _frame(normal)
    z = np.sqrt(np.maximum(0.0, 1 - u1))
    return (r * np.cos(phi))[:, None] * t + (r * np.sin(phi))[:, None] * b + z[:, None] * normal


def _sphere_directions(n: int, rng) -> np.ndarray:
    z = 1 - 2 * rng.random(n)
    phi = 2 * math.pi * rng.random(n)
    s = np.sqrt(np.maximum(0.0, 1 - z * z))
    return np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)


def emitted_power(lights: Lights, radius: float) -> np.ndarray:
    """RGB power `(n, 3)` float64 that each light emits into a scene of bounding radius `radius`.

    oriented: ``pi I`` (a cosine lobe); omni: ``4 pi I``; directional: ``pi R^2 E`` (the flux of its
    parallel beam through the scene's bounding sphere).
    """
    i = lights.intensity.astype(np.float64)
    factor = np.select([lights.kind == ORIENTED, lights.kind == OMNI, lights.kind == DIRECTIONAL],
                       [math.pi, 4 * math.pi, math.pi * radius * radius], 0.0)
    return i * factor[:, None]


def instant_radiosity(scene, tracer, emitters, *, photons, bounces=2, clamp=None, min_distance=0.0,
                      seed=0) -> Lights:
    r"""Virtual point lights for indirect illumination (instant radiosity, Keller 1997; Lightcuts §2).

    1. **Emission.** Photon ``k`` picks emitter ``e`` with probability ``p_e`` proportional to its
       luminance power (see `emitted_power`; stratified 1D inversion of the power CDF) and carries
       RGB flux ``Phi = P_e / (photons p_e)``. Oriented lights emit cosine-distributed about ``m``
       from ``p + eps m``; omni lights uniformly over the sphere from ``p``; a directional light
       shoots along ``-w`` from a uniform point of a disk of radius ``R`` (the bounding sphere's
       radius, centred on the bounding box) perpendicular to ``w``, placed just outside the sphere.
    2. **Bounces.** All live photons of a bounce are traced in one Embree batch. At each hit (up to
       `bounces` hits per path) the photon leaves an oriented VPL at the hit with ``m`` = the shading
       normal facing the incoming photon and ``I = rho Phi / pi`` (``rho`` = the material's diffuse
       albedo; BlinnPhong surfaces use their diffuse albedo only, the glossy lobe is ignored). The
       path then continues deterministically weighted, ``Phi <- rho Phi`` (no Russian roulette), in a
       cosine-sampled direction about the shading normal (mirrored across the geometric tangent plane
       when it points below the surface), from ``x + eps n_g``; it ends at `bounces` hits, on a miss,
       or when ``Phi`` is zero. In a closed scene of uniform albedo ``rho`` the VPLs' total power is
       therefore ``Phi_total (rho + rho^2 + ... + rho^bounces)``.
    3. **Clamping** (optional): with `clamp` = ``c``, each VPL's intensity is scaled so that its
       luminance is at most ``c`` times the mean VPL luminance. This removes energy (a bias) in
       exchange for fewer bright splotches near VPLs; ``None`` (default) keeps the estimate unbiased.
    4. **Bounded geometric term** (optional): `min_distance` ``r > 0`` is set on every VPL
       (`Lights.min_distance`), so that its ``1 / d^2`` becomes ``1 / max(d^2, r^2)`` wherever the
       renderer evaluates it (docs/design.md §1, *the VPL bound*). This removes the spikes of a VPL
       close to the surface it lights, which the intensity clamp above does not touch (it scales a
       VPL, not the singularity), at the price of the energy between ``d = 0`` and ``d = r``.

    VPLs with zero intensity (black surfaces) are dropped, so there are at most ``photons * bounces``.

    **Arguments:**

    - `scene`: the `Scene` (its bounding box and material table).
    - `tracer`: its `jaxcuts._embree.Tracer`.
    - `emitters`: a `Lights` (area samples, explicit lights, environment directions).
    - `photons`: number of photon paths (0 gives no VPLs); `bounces`: hits per path (>= 1);
      `clamp`: ``None`` or a number > 0; `min_distance`: a length >= 0 (0: unbounded); `seed`.

    **Returns:** a `Lights` of oriented lights with ``origin = VPL``.
    """
    n = _count(photons, "photons", minimum=0)
    nb = _count(bounces, "bounces")
    if clamp is not None:
        clamp = _positive(clamp, "clamp")
    min_distance = float(min_distance)
    if not (math.isfinite(min_distance) and min_distance >= 0):
        raise SceneError(f"min_distance: must be a finite length >= 0, got {min_distance!r}")
    if not isinstance(emitters, Lights):
        raise SceneError(f"emitters: expected a jaxcuts.Lights, got {type(emitters).__name__}")
    if n == 0 or len(emitters) == 0:
        return Lights.empty()
    lo, hi = scene.bbox
    center = (lo + hi) / 2
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 1e-6)
    eps = float(tracer.eps)
    power = emitted_power(emitters, radius)
    power_y = _luminance(power)
    total = float(power_y.sum())
    if total <= 0:
        return Lights.empty()
    rng = np.random.default_rng(seed)
    # One generator through every step, in this order: the draws (and so the VPLs) are those of
    # a given seed.
    origin, direction, flux = _emit_photons(emitters, power, power_y, n, rng, center, radius, eps)
    out_pos, out_nrm, out_int = _trace_bounces(scene, tracer, origin, direction, flux, nb, rng, eps)
    vpls = _vpl_lights(out_pos, out_nrm, out_int, clamp)
    return vpls.with_min_distance(min_distance) if min_distance > 0 and len(vpls) else vpls


def _emit_photons(emitters: Lights, power, power_y, n: int, rng, center, radius: float, eps: float):
    """Step 1 of `instant_radiosity`: ``(origins, directions, RGB fluxes)`` of `n` photons, their
    emitters drawn by stratified inversion of the luminance power CDF."""
    total = float(power_y.sum())
    cdf = np.cumsum(power_y) / total
    u = (np.arange(n) + rng.random(n)) / n
    last = int(np.flatnonzero(power_y > 0)[-1])
    choice = np.minimum(np.searchsorted(cdf, u, side="right"), last)
    prob = power_y[choice] / total
    flux = power[choice] / (n * prob)[:, None]
    kind = emitters.kind[choice]
    lpos = emitters.position[choice].astype(np.float64)
    lnrm = emitters.normal[choice].astype(np.float64)
    origin = lpos.copy()
    direction = np.zeros((n, 3))
    sel = kind == ORIENTED
    origin[sel] = lpos[sel] + eps * lnrm[sel]
    direction[sel] = _cosine_directions(lnrm[sel], rng)
    sel = kind == OMNI
    direction[sel] = _sphere_directions(int(sel.sum()), rng)
    sel = kind == DIRECTIONAL
    if np.any(sel):
        w = lnrm[sel]
        t, b = _frame(w)
        k = len(w)
        r = radius * np.sqrt(rng.random(k))
        a = 2 * math.pi * rng.random(k)
        origin[sel] = (center + (radius * 1.001 + 2 * eps) * w
                       + (r * np.cos(a))[:, None] * t + (r * np.sin(a))[:, None] * b)
        direction[sel] = -w
    return origin, direction, flux


def _trace_bounces(scene, tracer, origin, direction, flux, nb: int, rng, eps: float):
    """Step 2 of `instant_radiosity`: `nb` bounces, one Embree batch each; a VPL at every lit hit.
    Returns per-bounce lists of VPL positions, normals and intensities."""
    albedo_table = scene.material_table.albedo.astype(np.float64)
    out_pos, out_nrm, out_int = [], [], []
    for bounce in range(nb):
        if len(origin) == 0:
            break
        o32 = origin.astype(np.float32)
        d32 = direction.astype(np.float32)
        surf = tracer.surface(o32, d32, tracer.intersect(o32, d32))
        hit = surf.hit
        flux = flux[hit]
        pos = surf.position[hit].astype(np.float64)
        nrm = surf.normal[hit].astype(np.float64)
        ng = surf.geometric_normal[hit].astype(np.float64)
        rho = albedo_table[surf.material[hit]]
        intensity = rho * flux / math.pi
        lit = intensity.max(axis=1) > 0
        out_pos.append(pos[lit])
        out_nrm.append(nrm[lit])
        out_int.append(intensity[lit])
        if bounce == nb - 1:
            break
        flux = flux * rho
        alive = flux.max(axis=1) > 0
        flux, pos, nrm, ng = flux[alive], pos[alive], nrm[alive], ng[alive]
        direction = _cosine_directions(nrm, rng)
        below = np.einsum("ij,ij->i", direction, ng)
        direction = np.where((below < 0)[:, None], direction - 2 * below[:, None] * ng, direction)
        origin = pos + eps * ng
    return out_pos, out_nrm, out_int


def _vpl_lights(out_pos: list, out_nrm: list, out_int: list, clamp) -> Lights:
    """Step 3 of `instant_radiosity`: the VPLs as oriented lights, clamped when asked."""
    if not out_pos:
        return Lights.empty()
    position = np.concatenate(out_pos)
    if len(position) == 0:
        return Lights.empty()
    intensity = np.concatenate(out_int)
    if clamp is not None:
        y = _luminance(intensity)
        cap = clamp * float(y.mean())
        intensity = intensity * np.minimum(1.0, cap / np.maximum(y, 1e-300))[:, None]
    return Lights.oriented(position, np.concatenate(out_nrm), intensity, origin=VPL)
