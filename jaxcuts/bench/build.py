"""`jaxcuts bench build`: what it costs to get a scene ready.

For each scene: triangles, lights by origin and kind, and the seconds spent generating/loading the
scene (geometry + light sampling + instant radiosity), building Embree's BVH, building the light
tree, and tracing the G-buffer at the camera resolution.
"""

from __future__ import annotations

import time

from ._common import markdown_table, parser, scene_path, write_results

COLUMNS = [
    ("scene", "scene", ""), ("triangles", "triangles", ","), ("lights", "lights", ","),
    ("area", "area", ","), ("environment", "env", ","), ("vpl", "VPL", ","), ("explicit", "explicit", ","),
    ("oriented", "oriented", ","), ("directional", "directional", ","), ("omni", "omni", ","),
    ("load_s", "scene load s", ".2f"), ("embree_s", "Embree build s", ".2f"),
    ("tree_s", "light tree s", ".2f"), ("gbuffer_s", "G-buffer s", ".2f"), ("resolution", "G-buffer", ""),
]


def main(argv=None) -> int:
    p = parser("build", __doc__.splitlines()[0])
    p.add_argument("--width", type=int)
    p.add_argument("--height", type=int)
    args = p.parse_args(argv)
    from .._config import maybe_enable_compilation_cache
    from .._embree import tracer_for
    from .._loader import load_scene
    from .._render import gbuffer
    from .._tree import tree_for

    maybe_enable_compilation_cache()
    rows = []
    for name in args.scenes:
        path = scene_path(name)
        t0 = time.perf_counter()
        scene = load_scene(path, width=args.width, height=args.height)
        load_s = time.perf_counter() - t0
        # The loader may have built Embree already (instant radiosity traces photons with it).
        tracer = tracer_for(scene)
        t0 = time.perf_counter()
        tree = tree_for(scene, 0)
        tree_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        gbuffer(scene)
        gb_s = time.perf_counter() - t0
        c = scene.lights.counts()
        row = dict(scene=scene.name, triangles=scene.num_triangles, lights=len(scene.lights),
                   area=c["origin_area"], environment=c["origin_environment"], vpl=c["origin_vpl"],
                   explicit=c["origin_explicit"], oriented=c["kind_oriented"], directional=c["kind_directional"],
                   omni=c["kind_omni"], load_s=load_s, embree_s=tracer.build_seconds,
                   tree_s=getattr(tree, "build_seconds", tree_s), gbuffer_s=gb_s,
                   resolution=f"{scene.camera.width}x{scene.camera.height}",
                   load_breakdown=scene.info.get("timings", {}))
        rows.append(row)
        print(f"  {scene.name}: done in {load_s + tree_s + gb_s:.1f} s", flush=True)
    print()
    print(markdown_table(rows, COLUMNS))
    print("\nscene load includes Embree's build when the loader traced VPLs with it.")
    write_results(args.out, dict(benchmark="build", rows=rows))
    return 0
