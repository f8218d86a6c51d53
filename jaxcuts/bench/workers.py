"""`jaxcuts bench workers`: one render on one core against the same render split over N workers.

For every scene, size and method: ``workers=1`` (the parts one after the other in this process,
one Embree thread, a single-threaded XLA) and ``workers=N`` (the same parts on N persistent worker
processes, each with one thread of each; docs/design.md §8), side by side in one process, warm
(one render of each first: compilation, the workers' start and their scene loads are outside
every number), then ``--repeats`` rounds taking turns; medians. Printed per row: both times, the
speed-up and the parallel efficiency, the serial part of the one-core render (G-buffer, Embree
build, the spatial clustering, assembly: everything outside the parts' phase) and the Amdahl
speed-up it allows at 16 and 64 cores, the parts, and the peak memory (RSS) of the parent and of
the largest worker. With Lightcuts and spatial both measured, the spatial method's lead
(Lightcuts' time over its own) on one core and on N.

XLA's thread count is fixed when JAX starts, so this command sets ``XLA_FLAGS`` (single-threaded)
and ``JAXCUTS_THREADS=1`` before importing it; started after JAX, it says so.
"""

from __future__ import annotations

import os
import statistics
import sys
import time

from ._common import markdown_table, parser, scene_path, write_results

COLUMNS = [("scene", "scene", ""), ("size", "size", ""), ("method", "method", ""),
           ("t1_s", "workers=1 s", ".2f"), ("tn_s", "workers=N s", ".2f"), ("speedup", "speed-up", ".2f"),
           ("efficiency", "parallel efficiency", ".2f"), ("parts", "parts", "d"),
           ("serial_s", "serial s (workers=1)", ".2f"), ("amdahl16", "Amdahl 16", ".1f"),
           ("amdahl64", "Amdahl 64", ".1f"), ("rss_parent_mb", "parent RSS MB", ".0f"),
           ("rss_worker_mb", "worker RSS MB (max)", ".0f")]


def _one_core_process():
    """Single-threaded XLA and Embree in this process (before JAX is imported)."""
    if "jax" in sys.modules:
        print("jaxcuts bench workers: JAX was imported before this benchmark; workers=1 may use more "
              "than one core for XLA", file=sys.stderr)
        return
    from .._parallel import _worker_env

    os.environ.update(_worker_env())


def amdahl(serial: float, total: float, cores: int) -> float:
    """Speed-up on `cores` of a render of `total` seconds on one core of which `serial` do not
    split (Amdahl's law)."""
    return total / (serial + (total - serial) / cores) if total > 0 else 1.0


def measure(scene, method: str, workers: int, repeats: int, log) -> dict:
    import jaxcuts as jc

    def run(n):
        t0 = time.perf_counter()
        r = jc.render(scene, method, workers=n, progress=False)
        return time.perf_counter() - t0, r.stats

    for n in (1, workers):  # warm: compile, start the workers, load the scene in them
        run(n)
    t1, tn, s1, sn = [], [], [], []
    for _ in range(repeats):
        a, sa = run(1)
        b, sb = run(workers)
        t1.append(a)
        tn.append(b)
        s1.append(sa)
        sn.append(sb)
    m1, mn = statistics.median(t1), statistics.median(tn)
    last1, lastn = s1[-1], sn[-1]
    serial = statistics.median(s["time_total_s"] - s["time_parts_wall_s"] for s in s1)
    row = dict(scene=scene.name, size=f"{scene.camera.width}x{scene.camera.height}", method=method,
               workers=workers, t1_s=m1, tn_s=mn, speedup=m1 / mn if mn > 0 else 0.0,
               efficiency=statistics.median(s["parallel_efficiency"] for s in sn), parts=int(lastn["parts"]),
               serial_s=serial, amdahl16=amdahl(serial, m1, 16), amdahl64=amdahl(serial, m1, 64),
               rss_parent_mb=lastn["peak_rss_mb_parent"], rss_worker_mb=lastn["peak_rss_mb_worker_max"],
               rss_total_mb=lastn["peak_rss_mb_total"], times_1=t1, times_n=tn,
               serial_stages={k: last1.get(k, 0.0) for k in ("time_camera_s", "time_embree_build_s",
                                                             "time_grid_s", "time_clustering_s",
                                                             "time_image_s")},
               same_counts=_counts(last1) == _counts(lastn))
    log(f"{row['scene']} {row['size']} {method}: workers=1 {m1:.2f} s, workers={workers} {mn:.2f} s "
        f"({row['speedup']:.2f}x, {row['parts']} parts, counts equal: {row['same_counts']})")
    return row


def _counts(stats: dict) -> dict:
    return {k: v for k, v in stats.items() if isinstance(v, (int, float)) and not isinstance(v, bool)
            and not k.startswith(("time_", "peak_rss", "param_")) and not k.endswith("_s")
            and k not in ("workers", "parallel_efficiency")}


def main(argv=None) -> int:
    _one_core_process()
    p = parser("workers", __doc__.splitlines()[0])
    p.set_defaults(scenes=["temple", "conference", "study"])
    p.add_argument("--methods", nargs="+", default=["lightcuts", "spatial"])
    p.add_argument("--sizes", nargs="+", default=["640x480", "160x120"], help="WIDTHxHEIGHT ...")
    p.add_argument("--workers", type=int, default=2, help="N (default 2)")
    p.add_argument("--repeats", type=int, default=1, help="rounds after the warm-up (median)")
    args = p.parse_args(argv)
    import jaxcuts as jc
    from .._config import enable_compilation_cache

    enable_compilation_cache()
    rows, leads = [], []
    for size in args.sizes:
        w, h = (int(v) for v in size.lower().split("x"))
        for name in args.scenes:
            scene = jc.load_scene(scene_path(name), width=w, height=h, progress=False)
            got = {m: measure(scene, m, args.workers, args.repeats, lambda m: print(m, flush=True))
                   for m in args.methods}
            rows.extend(got.values())
            if "lightcuts" in got and "spatial" in got:
                lc, sp = got["lightcuts"], got["spatial"]
                leads.append(dict(scene=scene.name, size=size, lead1=lc["t1_s"] / sp["t1_s"],
                                  leadn=lc["tn_s"] / sp["tn_s"]))
    print()
    print(f"workers=N: N = {args.workers}; medians of {args.repeats} after a warm-up; "
          f"{os.cpu_count()} cores here, load average {os.getloadavg()[0]:.1f} at the end")
    print()
    print(markdown_table(rows, COLUMNS))
    if leads:
        print()
        print(markdown_table(leads, [("scene", "scene", ""), ("size", "size", ""),
                                     ("lead1", "spatial lead, workers=1 (Lightcuts s / spatial s)", ".2f"),
                                     ("leadn", f"spatial lead, workers={args.workers}", ".2f")]))
    write_results(args.out, dict(benchmark="workers", workers=args.workers, repeats=args.repeats,
                                 rows=rows, leads=leads))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main(sys.argv[1:]))
