"""Shared pieces of the benchmarks: scene paths, Markdown tables, error statistics, JSON output."""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np

# The shipped scenes live in the repository, not in the installed package: look in ./scenes first
# (the README runs everything from the repository root), then beside an editable install.
SCENES_DIRS = (Path.cwd() / "scenes", Path(__file__).resolve().parents[2] / "scenes")
PAPER_SCENES = ("temple", "conference", "hall")


def scene_path(name: str) -> Path:
    """A shipped scene by name (``temple``, ``cbox.xml``) or a path to any scene file (TOML or
    Mitsuba 3 XML)."""
    p = Path(name)
    if p.suffix in (".toml", ".xml") and p.exists():
        return p
    for d in SCENES_DIRS:
        for cand in (d / f"{name}.toml", d / name):
            if cand.suffix in (".toml", ".xml") and cand.exists():
                return cand
    raise SystemExit(f"jaxcuts bench: no scene {name!r} (looked in {', '.join(map(str, SCENES_DIRS))}; "
                     f"run from the repository root or pass a path)")


def parser(prog: str, description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=f"jaxcuts bench {prog}", description=description)
    p.add_argument("--scenes", nargs="+", default=list(PAPER_SCENES), help="scene names or files")
    p.add_argument("--out", help="write the results as JSON here (Markdown goes to stdout)")
    return p


def markdown_table(rows: list[dict], columns: list[tuple[str, str, str]]) -> str:
    """`columns`: (key, header, format) triples; missing values print as a dash."""
    head = "| " + " | ".join(h for _, h, _ in columns) + " |"
    sep = "| " + " | ".join("---" for _ in columns) + " |"
    lines = [head, sep]
    for r in rows:
        cells = []
        for key, _, fmt in columns:
            v = r.get(key)
            cells.append("-" if v is None else format(v, fmt) if fmt else str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def error_stats(approx: np.ndarray, exact: np.ndarray) -> dict:
    """Relative luminance error per pixel over pixels with non-zero exact luminance (docs/design.md §3)."""
    from .._radiometry import LUMA

    luma = np.asarray(LUMA)
    ya = np.asarray(approx, np.float64) @ luma
    ye = np.asarray(exact, np.float64) @ luma
    keep = ye > 0
    s = (ya[keep] - ye[keep]) / ye[keep]
    a = np.abs(s)
    if not len(a):
        return dict(err_pixels=0)
    return dict(err_mean=float(a.mean()), err_p95=float(np.percentile(a, 95)), err_max=float(a.max()),
                err_signed_mean=float(s.mean()), err_pixels=int(len(a)))


def sample_pixels(gbuffer, count: int, seed: int = 0) -> np.ndarray:
    """`count` distinct hit pixels (flat indices, sorted), drawn uniformly with a seed."""
    hit = np.flatnonzero(np.asarray(gbuffer.hit).ravel())
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(hit, size=min(count, len(hit)), replace=False))


def write_results(path, payload: dict):
    if not path:
        return
    from .._io import write_json

    payload = dict(payload, machine=platform.platform(), python=platform.python_version(),
                   date=time.strftime("%Y-%m-%d %H:%M:%S"))
    write_json(path, payload)


def add_render_args(p: argparse.ArgumentParser, *, quick_pixels: int, repeats: int = 1):
    """The options every rendering benchmark shares (resolution, repeats, accuracy pixels, seed)."""
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--repeats", type=int, default=repeats, help="timed renders per method (median)")
    p.add_argument("--pixels", type=int, default=1000, help="pixels checked against exact (0: none)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true",
                   help=f"a smoke run: 160x120, one repeat, {quick_pixels} pixels")
    p.set_defaults(quick_pixels=quick_pixels)


def apply_quick(args):
    if args.quick:
        args.width, args.height, args.repeats = 160, 120, 1
        args.pixels = min(args.pixels, args.quick_pixels)
    return args


def loaded_scenes(args):
    """Load each of `args.scenes` at the benchmark's resolution (with the compilation cache on)."""
    from .._config import maybe_enable_compilation_cache
    from .._loader import load_scene

    maybe_enable_compilation_cache()
    for name in args.scenes:
        t0 = time.perf_counter()
        scene = load_scene(scene_path(name), width=args.width, height=args.height)
        print(f"  {scene.name}: loaded in {time.perf_counter() - t0:.1f} s", flush=True)
        yield scene
