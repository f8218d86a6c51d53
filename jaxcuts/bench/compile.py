"""`jaxcuts bench compile`: what compilation adds to a render, per scene and method.

Each measurement is a fresh Python process that imports jax and jaxcuts, loads the scene, then
renders it ``1 + --repeats`` times and reports ``cold - warm``, the first render's time less the
median of the others: its extra seconds (tracing, XLA and numba compilation or loading their
caches, first-call set-up). Each (scene, method) gets a new,
empty cache directory (``$JAXCUTS_CACHE``: JAX's cache, the kernels' executables, numba's):

- ``first run``: a process with empty caches; ``--first-runs`` such processes, each with a cache
  of its own, the methods taking turns (one process of each method, then the next round), and
  their median (single first runs of the study moved by 3-6 s between processes on this 2-core
  machine, as much as the difference between two methods);
- ``second process``: the same render again in a new process, after the last first run filled
  its cache; ``--processes`` such processes, one after the other, and their median (a warm render
  varies by more than the loading costs on a shared machine: one process's ``cold - warm`` is
  noise of a second either way on a 5 s render).

With Lightcuts among the methods each method also gets ``first run - Lightcuts``: the median,
over the rounds, of its first run less Lightcuts' of the same round. Imports and scene loading
are outside every number. One process at a time; ``--threads`` sets ``JAXCUTS_THREADS`` for them.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import textwrap
from pathlib import Path

from ._common import markdown_table, parser, scene_path, write_results

_SCRIPT = textwrap.dedent("""
    import json, sys, time
    import jax, numba  # imports are not compilation
    import jaxcuts as jc
    from jaxcuts._aot import COUNTS
    path, method, width, height, repeats = sys.argv[1], sys.argv[2], *map(int, sys.argv[3:6])
    scene = jc.load_scene(path, width=width, height=height)
    times = []
    for _ in range(1 + repeats):
        t0 = time.perf_counter(); jc.render(scene, method, progress=False)
        times.append(time.perf_counter() - t0)
    warm = sorted(times[1:])[len(times[1:]) // 2]
    print("RESULT " + json.dumps(dict(cold=times[0], warm=warm, times=times, **COUNTS)))
""")

#: What the cache directory holds of compiled code (docs/design.md §6, "Caches").
_COMPILED = ("jax", "kernels", "numba")

COLUMNS = [("scene", "scene", ""), ("size", "size", ""), ("method", "method", ""),
           ("first_s", "first run: cold - warm s (median)", ".1f"),
           ("over_lightcuts_s", "first run - Lightcuts' s (median)", ".1f"),
           ("second_s", "second process: cold - warm s (median)", ".2f"),
           ("warm_s", "warm render s (median)", ".2f"), ("kernels", "kernels loaded", "d")]


def _empty_cache(path: Path) -> str:
    """`path` as a cache directory without compiled code: the fetched assets and generated scenes
    of the user's cache are linked in, so that a scene need not be fetched again."""
    from .._config import cache_dir

    if cache_dir().is_dir():
        for entry in cache_dir().iterdir():
            if entry.name not in _COMPILED:
                (path / entry.name).symlink_to(entry.resolve())
    return str(path)


def _process(path, method, width, height, repeats, env) -> dict:
    r = subprocess.run([sys.executable, "-c", _SCRIPT, str(path), method, str(width), str(height), str(repeats)],
                       capture_output=True, text=True, env=env)
    if r.returncode != 0:
        raise SystemExit(f"jaxcuts bench compile: {method} on {path} failed: "
                         f"{(r.stderr.strip().splitlines() or ['?'])[-1]}")
    return json.loads(r.stdout.rsplit("RESULT ", 1)[1])


def _median(values):
    """The median of `values` (the upper one of an even count, as the warm renders')."""
    v = sorted(values)
    return v[len(v) // 2]


def main(argv=None) -> int:
    p = parser("compile", __doc__.splitlines()[0])
    p.set_defaults(scenes=["study"])
    p.add_argument("--methods", nargs="+", default=["lightcuts", "spatial"])
    p.add_argument("--width", type=int, default=320)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--repeats", type=int, default=3, help="warm renders per process (their median is 'warm')")
    p.add_argument("--processes", type=int, default=3,
                   help="second processes per method (the median of their cold - warm counts; default 3)")
    p.add_argument("--first-runs", type=int, default=3,
                   help="first runs per method, each with empty caches (their median; default 3)")
    p.add_argument("--threads", type=int, help="JAXCUTS_THREADS for the processes")
    args = p.parse_args(argv)
    rows = []
    for name in args.scenes:
        path = scene_path(name)
        base = {k: v for k, v in os.environ.items()
                if k not in ("NUMBA_CACHE_DIR", "JAX_COMPILATION_CACHE_DIR", "JAXCUTS_COMPILE_CACHE")}
        if args.threads:
            base["JAXCUTS_THREADS"] = str(args.threads)
        caches: dict = {}  # method -> the cache of its last first run (the second processes use it)
        firsts: dict = {m: [] for m in args.methods}
        try:
            for _ in range(max(1, args.first_runs)):
                for method in args.methods:
                    if method in caches:
                        caches.pop(method).cleanup()
                    caches[method] = tempfile.TemporaryDirectory(prefix="jaxcuts-compile-")
                    env = dict(base, JAXCUTS_CACHE=_empty_cache(Path(caches[method].name)))
                    firsts[method].append(_process(path, method, args.width, args.height, args.repeats, env))
            for method in args.methods:
                env = dict(base, JAXCUTS_CACHE=str(caches[method].name))
                seconds = [_process(path, method, args.width, args.height, args.repeats, env)
                           for _ in range(max(1, args.processes))]
                first = [f["cold"] - f["warm"] for f in firsts[method]]
                over = None
                if "lightcuts" in firsts and method != "lightcuts":
                    over = _median([a - (b["cold"] - b["warm"]) for a, b in zip(first, firsts["lightcuts"])])
                extra = sorted(s["cold"] - s["warm"] for s in seconds)
                rows.append(dict(scene=name, size=f"{args.width}x{args.height}", method=method,
                                 first_s=_median(first), first_all_s=first, over_lightcuts_s=over,
                                 second_s=_median(extra), second_all_s=extra,
                                 warm_s=_median([s["warm"] for s in seconds]),
                                 kernels=seconds[0]["loaded"], first=firsts[method], second=seconds))
                print(f"  {name} {method}: first run +{rows[-1]['first_s']:.1f} s"
                      + ("" if over is None else f" ({over:+.1f} s against Lightcuts)")
                      + f", second process +{rows[-1]['second_s']:.2f} s", flush=True)
        finally:
            for c in caches.values():
                c.cleanup()
    print()
    print(markdown_table(rows, COLUMNS))
    write_results(args.out, dict(benchmark="compile", rows=rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
