"""Differentiable shading with the cuts held fixed (docs/design.md §3, §6).

A render with Lightcuts (or the spatial method) chooses, per shading point `x`, a cut of the light
tree and traces one shadow ray per cut node. Holding those discrete choices fixed -- the cut's nodes
and the visibility of each node's representative -- the image is a smooth function of the lights'
intensities and positions and of the materials:

$$ L(x) = \\sum_{C \\in \\mathrm{cut}(x)} f_{m(x)}(\\omega_i, \\omega_o)\\, \\max(0, n \\cdot \\omega_i)\\,
   G_C(x)\\, V_C(x)\\, I_C, \\qquad I_C = \\sum_{j \\in C} I_j, $$

evaluated at the representative light of `C` (Walter et al., "Lightcuts", SIGGRAPH 2005, §3), with
`f`, `G` from `jaxcuts._radiometry.contribution` (the same function the renderers call, so the
image reproduces `result.image` rendered with ``hide_emitters=True``: the environment and the area
emitters the camera sees directly, `jaxcuts._background`, are added to an image after the
shading, and are not part of it; render a target for `fit_intensities` the same way, or `mask`
those pixels). `shading_function` returns this image as a pure JAX function of a
params pytree, so `jax.grad`, `jax.jvp` and `jax.vmap` work through it.

Memory: the fixed data are one flat list of the (point, node) pairs whose representative is
*visible* (an invisible node contributes nothing, nor does its gradient), 8 bytes a pair; the image
is accumulated by a `lax.scan` over chunks of `chunk` pairs whose body is `jax.checkpoint`-ed, so
reverse mode stores one image-sized carry per chunk instead of the per-pair intermediates. The node
sums `I_C` are computed bottom-up through `tree.levels` (``O(nodes)``, never a dense
nodes x lights matrix).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from ._radiometry import contribution

DEFAULT_CHUNK = 1 << 17


# --------------------------------------------------------------------------------------------
# Fixed cuts
# --------------------------------------------------------------------------------------------

def cut_set(scene, points, nodes, *, tree=None, seed: int = 0, visible=None, ray_batch: int = 1 << 21):
    """A `CutSet` from explicit cuts: visibility of each node's representative traced with Embree.

    Useful to differentiate through cuts of your own (the exact sum is the cut of all leaves) or
    through a render whose method keeps no cuts.

    **Arguments:**

    - `scene`: the `Scene`; `points`: its `ShadingPoints` (e.g. of `jaxcuts._render.gbuffer`).
    - `nodes`: int array ``(n, K)`` of node ids per point, padded with -1; each row must be a cut
      (every light covered once; not checked here, see `check_cuts`).
    - `tree`: the light tree (default ``tree_for(scene, seed)``).
    - `visible`: ``(n, K)`` bool to use instead of tracing.
    - `ray_batch`: shadow rays per Embree call.

    **Returns:** a `jaxcuts._render.CutSet`.
    """
    from ._embree import tracer_for
    from ._render import CutSet
    from ._tree import tree_for

    tree = tree_for(scene, seed) if tree is None else tree
    nodes = np.asarray(nodes, np.int32)
    if nodes.ndim != 2 or nodes.shape[0] != len(points):
        raise ValueError(f"nodes: expected ({len(points)}, K), got {nodes.shape}")
    if visible is None:
        pi, si = np.nonzero(nodes >= 0)
        vis = np.zeros(nodes.shape, bool)
        tracer = tracer_for(scene)
        rep = np.asarray(tree.rep)
        for a in range(0, len(pi), ray_batch):  # bounded memory: ~100 bytes a ray in flight
            p, s = pi[a:a + ray_batch], si[a:a + ray_batch]
            vis[p, s] = tracer.visible(points.position[p], points.normal[p], scene.lights,
                                       rep[nodes[p, s]])
        visible = vis
    return CutSet(points=points, nodes=nodes, visible=np.asarray(visible, bool), tree=tree)


def ensure_cuts(scene, result):
    """`result` with its `cuts` filled: as is when it has them, otherwise (a ``"lightcuts"``
    result of a build whose renderer keeps no cuts, or an ``"exact"`` one) recomputed.

    Lightcuts: the same deterministic search (`jaxcuts._cuts.search` with ``return_cut=True``) over
    the same shading points, visibility traced again with `cut_set` (the same rays, so the same
    answers). Exact: the cut of every leaf (``points x lights`` pairs: small scenes only).

    **Returns:** a `RenderResult` (a copy when cuts were added).
    """
    if getattr(result, "cuts", None) is not None:
        return result
    from ._cuts import search
    from ._embree import tracer_for
    from ._render import gbuffer
    from ._tree import tree_for

    opts = dict(result.options or {})
    h, w = result.image.shape[:2]
    sc = scene.with_camera(scene.camera.with_resolution(w, h))
    spp = int(opts.get("spp", 1))
    _, pts, hit, _ = gbuffer(sc, spp=spp, seed=int(opts.get("seed", 0)))
    sel = hit
    if result.pixels is not None:
        mask = np.zeros(h * w, bool)
        mask[result.pixels] = True
        sel = hit & mask[pts.pixel]
    pts = pts.subset(np.nonzero(sel)[0])
    tree = tree_for(sc, int(opts.get("seed", 0)))
    if result.method == "exact":
        nodes = leaf_cut(tree, len(pts))
    elif result.method == "lightcuts":
        tracer = tracer_for(sc)
        res = search(tree, sc.lights, pts, sc.material_table,
                     lambda x, n, li: tracer.visible(x, n, sc.lights, li),
                     error_ratio=float(opts.get("error_ratio", 0.02)),
                     max_cut=int(opts.get("max_cut", 1000)), return_cut=True,
                     **({"split_fraction": float(opts["split_fraction"])} if "split_fraction" in opts else {}))
        nodes = res.cut
    else:
        raise ValueError(f"ensure_cuts: cannot recompute the cuts of a {result.method!r} result")
    return dataclasses.replace(result, cuts=cut_set(sc, pts, nodes, tree=tree))


def leaf_cut(tree, num_points: int) -> np.ndarray:
    """The exact cut (every leaf) for `num_points` points, ``(n, N)`` int32."""
    return np.broadcast_to(np.arange(tree.num_lights, dtype=np.int32), (num_points, tree.num_lights)).copy()


def coarse_cut(tree, max_leaves: int) -> np.ndarray:
    """A horizontal cut: the highest nodes holding at most `max_leaves` lights (``(k,)`` int32).

    Every light lies under exactly one of them (a node qualifies when it is small enough and its
    parent is not, or it is a small root).
    """
    nl = np.asarray(tree.num_leaves)
    parent = np.asarray(tree.parent)
    small = nl <= max_leaves
    parent_big = np.where(parent >= 0, ~small[np.maximum(parent, 0)], True)
    return np.nonzero(small & parent_big)[0].astype(np.int32)


def check_cuts(tree, nodes) -> bool:
    """True when every row of `nodes` (padded with -1) covers each light of `tree` exactly once."""
    nodes = np.asarray(nodes)
    nl = np.asarray(tree.num_leaves)
    start = np.asarray(tree.start)
    for row in nodes:
        row = row[row >= 0]
        cover = np.zeros(tree.num_lights, np.int32)
        for c in row:
            cover[np.asarray(tree.leaf_order)[start[c]:start[c] + nl[c]]] += 1
        if not np.all(cover == 1):
            return False
    return True


# --------------------------------------------------------------------------------------------
# The differentiable image
# --------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class _Kernel:
    """The static part of a shading function (hashable: the jit cache key)."""

    height: int
    width: int
    spp: int
    num_lights: int
    num_nodes: int
    levels: tuple  # ((first, stop), ...) bottom-up ranges of internal nodes

    def __call__(self, data, params):
        return _image(self, data, params)


def node_intensity(intensity, left, right, levels, num_nodes: int):
    """Summed intensity ``I_C`` of every tree node, bottom-up through `levels` (JAX).

    Leaves are nodes ``0..N-1`` (leaf `j` holds light `j`); each range of `levels` holds internal
    nodes whose children lie below it, so one gather-add per range suffices. Cost ``O(nodes)``;
    linear in `intensity`, so gradients flow back to every light.

    **Arguments:** `intensity` ``(N, 3)``; `left`, `right` ``(M,)`` int32 children; `levels` the
    tree's static ``(first, stop)`` ranges; `num_nodes` ``M``.

    **Returns:** ``(M, 3)``.
    """
    n = intensity.shape[0]
    out = jnp.zeros((num_nodes,) + intensity.shape[1:], intensity.dtype)
    out = out.at[:n].set(intensity)
    for first, stop in levels:
        out = out.at[first:stop].set(out[left[first:stop]] + out[right[first:stop]])
    return out


def _image(k: _Kernel, data, params):
    node_i = node_intensity(params["intensity"], data["left"], data["right"], k.levels, k.num_nodes)
    albedo, specular, exponent = params["albedo"], params["specular"], params["exponent"]
    lpos_all, lnormal_all = params["position"], data["light_normal"]
    kind_all, rep_all = data["kind"], data["rep"]
    px, pn, pwo, pmat, ppix = data["x"], data["n"], data["wo"], data["material"], data["pixel"]

    @jax.checkpoint
    def body(img, chunk):
        pt, node = chunk
        valid = node >= 0
        c = jnp.maximum(node, 0)
        rep = rep_all[c]
        m = pmat[pt]
        min_d2 = data["light_min_d2"][rep] if "light_min_d2" in data else None  # the VPL bound
        est = contribution(px[pt], pn[pt], pwo[pt], albedo[m], specular[m], exponent[m], kind_all[c],
                           lpos_all[rep], lnormal_all[rep], node_i[c], 1.0, min_d2)
        est = jnp.where(valid[:, None], est, 0.0)
        img = img.at[ppix[pt]].add(est)
        return img, None

    img0 = jnp.zeros((k.height * k.width, 3), node_i.dtype)
    img, _ = jax.lax.scan(body, img0, (data["pair_point"], data["pair_node"]))
    return (img / k.spp).reshape(k.height, k.width, 3)


_image = jax.jit(_image, static_argnums=0)


def shading_function(scene, result, *, chunk: int = DEFAULT_CHUNK):
    """The image of `result` as a pure JAX function of lights and materials, cuts held fixed.

    **Arguments:**

    - `scene`: the `Scene` that was rendered (its lights and materials give the initial params).
    - `result`: a `RenderResult` whose `cuts` is a `CutSet` (render with ``keep_cuts=True``; a
      ``"lightcuts"`` result without them is searched again, deterministically; for other methods
      build one with `cut_set` and ``dataclasses.replace(result, cuts=...)``).
    - `chunk`: (point, node) pairs per step of the scan (memory ~ 0.4 kB per pair of chunk under
      `jax.grad`).

    **Returns:** ``(f, params)``:

    - `params`: a dict of float32 arrays, the scene's values: ``"intensity"`` ``(N, 3)`` the lights'
      RGB intensities (irradiance for directional lights), ``"position"`` ``(N, 3)`` the lights'
      positions (unused by directional lights), ``"albedo"`` ``(K, 3)``, ``"specular"`` ``(K, 3)``
      and ``"exponent"`` ``(K,)`` per material (Blinn-Phong; 0 for diffuse ones).
    - `f(params) -> (H, W, 3)`: the image (the box filter over the camera samples of `result`,
      zero at pixels that were not rendered), equal to `result.image` up to float32 rounding at
      the original params when `result` was rendered with ``hide_emitters=True`` (else it lacks
      the emitters and the environment the camera sees). `f` is a `jax.tree_util.Partial` whose leaves are the fixed cut data:
      call it directly (it is jit-compiled inside), or pass it *as an argument* to your own
      `jax.jit` function (closing over it inside a `jit` would embed the data as constants).

    Choices: light normals, the representatives and visibility stay fixed; moving a light moves
    the representative's position only (the tree's boxes are not rebuilt), which is the derivative
    of the fixed-cut estimate, not of the exact image.
    """
    if getattr(result, "cuts", None) is None and getattr(result, "method", None) == "lightcuts":
        result = ensure_cuts(scene, result)  # a render without keep_cuts=True: search again
    cuts = getattr(result, "cuts", None)
    if cuts is None:
        raise ValueError(f"shading_function: the {getattr(result, 'method', '?')!r} result has no cuts "
                         "(render with method 'lightcuts' or 'spatial', or attach a CutSet built with "
                         "jaxcuts._shading.cut_set)")
    if chunk < 1:
        raise ValueError(f"chunk: must be positive, got {chunk}")
    tree = cuts.tree
    pts = cuts.points
    h, w = result.image.shape[:2]
    spp = int(result.options.get("spp", 1)) if getattr(result, "options", None) else 1
    nodes = np.asarray(cuts.nodes)
    keep = (nodes >= 0) & np.asarray(cuts.visible, bool)
    pair_point, slot = np.nonzero(keep)
    pair_node = nodes[pair_point, slot]
    npairs = len(pair_node)
    chunk = int(min(chunk, max(1, npairs)))
    steps = max(1, math.ceil(npairs / chunk))
    pad = steps * chunk - npairs
    pair_point = np.concatenate([pair_point.astype(np.int32), np.zeros(pad, np.int32)])
    pair_node = np.concatenate([pair_node.astype(np.int32), np.full(pad, -1, np.int32)])
    lights = scene.lights
    mt = scene.material_table
    mat = np.asarray(pts.material)
    if mat.size and mat.min() < 0:
        raise ValueError("shading_function: cut points must all hit a surface (material >= 0)")
    data = dict(
        pair_point=jnp.asarray(pair_point.reshape(steps, chunk)),
        pair_node=jnp.asarray(pair_node.reshape(steps, chunk)),
        x=jnp.asarray(pts.position, jnp.float32), n=jnp.asarray(pts.normal, jnp.float32),
        wo=jnp.asarray(pts.wo, jnp.float32), material=jnp.asarray(mat, jnp.int32),
        pixel=jnp.asarray(pts.pixel, jnp.int32),
        left=jnp.asarray(tree.left, jnp.int32), right=jnp.asarray(tree.right, jnp.int32),
        kind=jnp.asarray(tree.kind, jnp.int32), rep=jnp.asarray(tree.rep, jnp.int32),
        light_normal=jnp.asarray(lights.normal, jnp.float32),
    )
    if lights.bounded:  # the lights' bound distances (docs/design.md §1), held fixed like normals
        data["light_min_d2"] = jnp.asarray(np.square(lights.min_distance.astype(np.float64)), jnp.float32)
    kernel = _Kernel(height=int(h), width=int(w), spp=spp, num_lights=int(tree.num_lights),
                     num_nodes=int(tree.num_nodes),
                     levels=tuple((int(a), int(b)) for a, b in tree.levels))
    params = dict(
        intensity=jnp.asarray(lights.intensity, jnp.float32),
        position=jnp.asarray(lights.position, jnp.float32),
        albedo=jnp.asarray(mt.albedo, jnp.float32),
        specular=jnp.asarray(mt.specular, jnp.float32),
        exponent=jnp.asarray(mt.exponent, jnp.float32),
    )
    return jax.tree_util.Partial(kernel, data), params


# --------------------------------------------------------------------------------------------
# Demo: recover light intensities from an image
# --------------------------------------------------------------------------------------------

@dataclasses.dataclass
class FitResult:
    """What `fit_intensities` found.

    - `scale` ``(G, 3)``: RGB factor per light group; `groups` ``(N,)`` the group of each light;
      `group_names`: a label per group.
    - `intensity` ``(N, 3)``: the fitted intensities (``base * scale[groups]``).
    - `loss`: final ``0.5 * sum(residual^2)``; `initial_loss`; `steps`: solver steps;
      `result`: optimistix's `RESULTS` message.
    """

    scale: np.ndarray
    intensity: np.ndarray
    groups: np.ndarray
    group_names: list
    loss: float
    initial_loss: float
    steps: int
    result: str


def light_groups(lights) -> tuple[np.ndarray, list]:
    """Group lights by origin (explicit, area, environment, VPL): ``(groups (N,), names)``."""
    from ._lights import ORIGIN_NAMES

    origin = np.asarray(lights.origin)
    present = np.unique(origin)
    groups = np.searchsorted(present, origin).astype(np.int32)
    return groups, [ORIGIN_NAMES[int(o)] for o in present]


def fit_intensities(scene, result, target_image, *, groups=None, init=None, mask=None,
                    rtol: float = 1e-6, atol: float = 1e-8, max_steps: int = 50,
                    chunk: int = DEFAULT_CHUNK) -> FitResult:
    """Fit one RGB scale factor per group of lights so that the fixed-cut image matches a target.

    Solves, with `optimistix.least_squares` (Levenberg-Marquardt),

    $$ \\min_{s \\in \\mathbb{R}^{G \\times 3}} \\tfrac12 \\sum_{p} \\big\\| f(I_0 \\odot s_{g})(p) -
       T(p) \\big\\|^2, $$

    with `f` the `shading_function` of `result`, `I_0` the scene's intensities, `g` each light's
    group and `T` the target image. The image is linear in `s`, so the solver converges in a step
    or two; with a target rendered from the same cuts the true factors are recovered to float32
    accuracy (exactly the inverse-rendering check of the tests), with an exact target to about the
    cut's error.

    **Arguments:**

    - `scene`, `result`: as for `shading_function`; `target_image`: ``(H, W, 3)``.
    - `groups`: ``(N,)`` int group per light (default: by origin, see `light_groups`).
    - `init`: initial scale ``(G, 3)`` (default ones); `mask`: ``(H, W)`` bool pixels to fit
      (default: the rendered, hit ones).
    - `rtol`, `atol`, `max_steps`: solver settings.

    **Returns:** a `FitResult`.
    """
    import optimistix as optx

    f, params = shading_function(scene, result, chunk=chunk)
    if groups is None:
        groups, names = light_groups(scene.lights)
    else:
        groups = np.asarray(groups, np.int32)
        if groups.shape != (len(scene.lights),) or groups.min(initial=0) < 0:
            raise ValueError(f"groups: expected ({len(scene.lights)},) non-negative ints")
        names = [f"group {g}" for g in range(int(groups.max(initial=-1)) + 1)]
    ng = len(names)
    target = jnp.asarray(target_image, jnp.float32)
    if target.shape != result.image.shape:
        raise ValueError(f"target_image: expected {result.image.shape}, got {target.shape}")
    if mask is None:
        mask = np.asarray(result.gbuffer.hit, bool)
        if result.pixels is not None:
            sub = np.zeros(mask.size, bool)
            sub[result.pixels] = True
            mask = mask & sub.reshape(mask.shape)
    wmask = jnp.asarray(np.asarray(mask, bool)[..., None], jnp.float32)
    base = params["intensity"]
    gidx = jnp.asarray(groups)
    y0 = jnp.ones((ng, 3), jnp.float32) if init is None else jnp.asarray(init, jnp.float32)

    def residual(scale, args):
        fn, p = args
        p = dict(p, intensity=base * scale[gidx])
        return (fn(p) - target) * wmask

    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    r0 = residual(y0, (f, params))
    sol = optx.least_squares(residual, solver, y0, args=(f, params), max_steps=max_steps, throw=False)
    r1 = residual(sol.value, (f, params))
    scale = np.asarray(sol.value)
    return FitResult(scale=scale, intensity=np.asarray(base) * scale[groups], groups=np.asarray(groups),
                     group_names=names, loss=float(0.5 * jnp.sum(r1 ** 2)),
                     initial_loss=float(0.5 * jnp.sum(r0 ** 2)), steps=int(sol.stats["num_steps"]),
                     result=str(sol.result))
