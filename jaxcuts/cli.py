"""The `jaxcuts` command line.

    jaxcuts render SCENE [-o out.exr|.hdr|.pfm|.png] [--method M] [--width W --height H] [--seed S]
                         [--spp N] [--stats out.json] [--quiet] [--hide-emitters] [-D key=value ...]
                         [--workers N] [--scheduler tcp://HOST:PORT]
    jaxcuts bench {build,workers,lightcuts,table2,fig4,fig6,pareto,ablate,compile,notebooks,spikes,peers,tune} [...]
    jaxcuts fetch [NAME ...] [--list]
    jaxcuts batch SWEEP --out DIR [--workers N] [--scheduler ADDRESS]
    jaxcuts report DIR
    jaxcuts tune SCENE

Bad input (a broken scene, an invalid parameter, an output extension outside ``.exr``, ``.hdr``,
``.pfm``, ``.png``) prints one line ``jaxcuts: error: ...`` and exits with status 2, without a
traceback, before any rendering.

JAX's persistent compilation cache is on under ``$JAXCUTS_CACHE/jax`` (``~/.cache/jaxcuts/jax``)
unless ``JAXCUTS_COMPILE_CACHE=0`` or a JAX cache directory of the user's is configured
(`jaxcuts._config.maybe_enable_compilation_cache`).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
import time
from pathlib import Path

from ._scene import SceneError


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse's default prints the usage too)
        self.exit(2, f"{self.prog}: error: {message}\n")


def _add_render_args(p: argparse.ArgumentParser):
    p.add_argument("scene", help="scene file (TOML, or Mitsuba 3 XML: pip install 'jaxcuts[mitsuba]')")
    p.add_argument("-o", "--output",
                   help="output image, format by extension: .exr (linear, with per-pixel maps), .hdr, .pfm "
                        "(linear) or .png (tone-mapped); default SCENE_NAME.exr; a PNG preview and a cut-size "
                        "map are written beside it unless --no-png")
    p.add_argument("-m", "--method", default="lightcuts",
                   help="exact | lightcuts | spatial | reconstruction | coherent (default: lightcuts)")
    p.add_argument("--width", type=int, help="image width (overrides the scene camera)")
    p.add_argument("--height", type=int, help="image height (overrides the scene camera)")
    p.add_argument("--seed", type=int, default=0, help="seed of representatives and camera jitter (default 0)")
    p.add_argument("--spp", type=int, help="camera samples per pixel (default: a Mitsuba sensor's sample "
                                           "count, else 1: pixel centres)")
    p.add_argument("--error-ratio", type=float, default=0.02, help="Lightcuts error ratio (default 0.02)")
    p.add_argument("--max-cut", type=int, default=1000, help="largest cut (default 1000)")
    p.add_argument("--grid-res", type=int, default=None,
                   help="spatial method: grid cells along the longest side (default: 40 from 320x240 "
                        "camera samples and 16,384 lights up, coarser below, to 10 at 160x120 or 1,024 "
                        "lights)")
    p.add_argument("--angle-deg", type=float, default=10.0, help="spatial method: normal angle threshold")
    p.add_argument("--stats", help="write the statistics as JSON to this file")
    p.add_argument("--no-png", action="store_true", help="do not write PNG previews")
    p.add_argument("--hide-emitters", action="store_true", default=None,
                   help="black where camera rays miss, instead of the scene's environment map or sky, "
                        "and area emitters not shown where camera rays hit them (default: shown, "
                        "unless a Mitsuba file's integrator sets hide_emitters)")
    p.add_argument("--threads", type=int,
                   help="render in this process with this many threads (sets JAXCUTS_THREADS; "
                        "default: worker processes, below)")
    p.add_argument("--workers", type=int,
                   help="worker processes the render is split over (1: this process on one core; "
                        "default: one per core, or one part in this process, threaded, for an "
                        "image under two parts: 32,768 points); the image "
                        "does not depend on it")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the render's parts on an existing Dask cluster (tcp://host:port)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar or summary")
    p.add_argument("-D", dest="defines", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene field, e.g. -D camera.fov_deg=45 -D light.vpl.photons=2000")


def _cmd_render(args) -> int:
    import os

    if args.threads is not None:
        if args.threads < 1:
            raise SceneError(f"--threads: must be at least 1, got {args.threads}")
        os.environ["JAXCUTS_THREADS"] = str(args.threads)
    from ._io import output_format, save_result, write_json

    out = Path(args.output) if args.output else Path(f"{Path(args.scene).stem}.exr")
    output_format(out)  # an unsupported extension fails here, before anything is loaded
    _check_writable(out, "output")  # and an unwritable path (docs/design.md §8)
    if args.stats:
        _check_writable(Path(args.stats), "--stats")
    if args.workers is not None:
        if args.workers < 1:
            raise SceneError(f"--workers: must be at least 1, got {args.workers}")
        if args.workers == 1 and "jax" not in sys.modules:  # one core: XLA too, before JAX starts
            from ._parallel import _worker_env

            os.environ.update({k: v for k, v in _worker_env().items() if k == "XLA_FLAGS"})
    from ._config import maybe_enable_compilation_cache

    maybe_enable_compilation_cache()
    from ._loader import load_scene
    from ._render import check_options, get_method, render

    # Validate every parameter before the (possibly long) scene load.
    check_options(dict(error_ratio=args.error_ratio, max_cut=args.max_cut, grid_res=args.grid_res,
                       angle_deg=args.angle_deg, seed=args.seed), spp=1 if args.spp is None else args.spp, width=args.width,
                  height=args.height)
    get_method(args.method)
    t0 = time.perf_counter()
    scene = load_scene(args.scene, overrides=args.defines, progress=not args.quiet)
    t_load = time.perf_counter() - t0
    result = render(scene, args.method, error_ratio=args.error_ratio, max_cut=args.max_cut,
                    grid_res=args.grid_res, angle_deg=args.angle_deg, seed=args.seed,
                    spp=scene.info.get("spp", 1) if args.spp is None else args.spp,
                    width=args.width, height=args.height, progress=not args.quiet, workers=args.workers,
                    scheduler=args.scheduler, hide_emitters=args.hide_emitters)
    result.stats["time_scene_load_s"] = t_load
    written = save_result(result, out, png=not args.no_png)
    if args.stats:
        write_json(args.stats, result.stats)
    if not args.quiet:
        s = result.stats
        parts = [f"{s['width']}x{s['height']} {args.method}", f"{s['time_total_s']:.2f} s render",
                 f"{t_load:.2f} s load"]
        if "cut_size_mean" in s and args.method != "exact":
            parts.append(f"cut {s['cut_size_mean']:.1f}")
        if "search_steps_mean" in s:
            parts.append(f"steps {s['search_steps_mean']:.1f}")
        parts.append(f"{s.get('shadow_rays', 0):,} shadow rays")
        print("jaxcuts: " + ", ".join(parts), file=sys.stderr)
        print("jaxcuts: wrote " + ", ".join(str(p) for p in dict.fromkeys(written.values())), file=sys.stderr)
    return 0


_BENCHES = ("build", "workers", "lightcuts", "table2", "fig4", "fig6", "pareto", "ablate", "compile", "notebooks",
            "spikes", "peers", "tune")


def _check_writable(path: Path, what: str):
    """A `SceneError` (one line, exit 2) before any work when `path` cannot be written: its
    directory missing or read-only (``/proc``), a directory in its place. A file that did not
    exist is removed again."""
    if path.is_dir():
        raise SceneError(f"{what}: {path} is a directory")
    existed = path.exists()
    try:
        with open(path, "ab"):
            pass
    except OSError as e:
        raise SceneError(f"{what}: cannot write {path} ({e.strerror or e})") from None
    if not existed:
        path.unlink(missing_ok=True)


def _cmd_bench(args) -> int:
    mod = importlib.import_module(f"jaxcuts.bench.{args.which}")
    return int(mod.main(args.rest) or 0)


def _lazy(module: str, fn: str):
    def run(args):
        return int(getattr(importlib.import_module(module), fn)(args) or 0)
    return run


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    p = _Parser(prog="jaxcuts", description="Lightcuts and spatially clustered lightcuts in JAX + Embree.")
    p.add_argument("--version", action="version", version=f"jaxcuts {__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    r = sub.add_parser("render", help="render a scene to EXR, HDR, PFM or PNG (+ PNG preview)")
    _add_render_args(r)
    r.set_defaults(func=_cmd_render)

    b = sub.add_parser("bench", help="benchmarks and the paper's experiments")
    b.add_argument("which", choices=_BENCHES)
    b.add_argument("rest", nargs=argparse.REMAINDER, help="options of the benchmark (see jaxcuts bench NAME --help)")
    b.set_defaults(func=_cmd_bench)

    for name, (module, fn, helptext, setup) in _EXTRA_COMMANDS.items():
        sp = sub.add_parser(name, help=helptext)
        importlib.import_module(module)  # cheap modules only: they import heavy parts lazily
        getattr(importlib.import_module(module), setup)(sp)
        sp.set_defaults(func=_lazy(module, fn))
    return p


# name -> (module, run function, help, parser setup function); registered when the module exists.
_EXTRA_COMMANDS: dict = {}


def _register_extra():
    candidates = {
        "fetch": ("jaxcuts._fetch", "cli_main", "download real assets into the cache", "cli_setup"),
        "batch": ("jaxcuts._batch", "cli_main", "run a parameter sweep (resumable; local or Dask)", "cli_setup"),
        "report": ("jaxcuts._report", "cli_main", "summarise a sweep's results", "cli_setup"),
        "tune": ("jaxcuts._tune", "cli_main", "choose grid_res, angle_deg and the method for a scene (or --calibrate the cost model)", "cli_setup"),
    }
    for name, spec in candidates.items():
        if importlib.util.find_spec(spec[0]) is not None:
            _EXTRA_COMMANDS[name] = spec


def main(argv=None) -> int:
    try:
        _register_extra()
        args = build_parser().parse_args(argv)
        return args.func(args)
    except SceneError as e:
        print(f"jaxcuts: error: {str(e).splitlines()[0] if str(e) else type(e).__name__}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jaxcuts: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except OSError as e:  # unwritable output, full disk: say which file, keep it to one line
        print(f"jaxcuts: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
