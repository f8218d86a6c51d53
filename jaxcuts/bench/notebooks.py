"""`jaxcuts bench notebooks`: execute the notebooks in ``notebooks/`` and save them with their outputs.

The notebooks are committed with their outputs (images and plots) so that a forge shows them; this
regenerates those outputs. Each notebook runs top to bottom in a fresh kernel (nbclient, the
``python3`` kernel of this environment) from its own directory, at ``JAXCUTS_NOTEBOOK_SCALE=--scale``
(default 0.25 of 640x480: a few minutes for all four on one core), and is written back in place only
when every cell succeeded. Prints a table of run times and saved sizes. Run it from the repository
root (or pass `--dir`); `tests/test_notebooks.py` executes the same notebooks at scale 0.05 without
saving them.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ._common import markdown_table

COLUMNS = [("notebook", "notebook", ""), ("seconds", "s", ".1f"), ("images", "images", "d"),
           ("kilobytes", "saved KB", ".0f")]


def _default_dir() -> Path:
    for d in (Path.cwd() / "notebooks", Path(__file__).resolve().parents[2] / "notebooks"):
        if d.is_dir():
            return d
    return Path.cwd() / "notebooks"


def run_notebook(path: Path, *, scale: float, timeout: int = 900, save: bool = True) -> dict:
    """Execute `path` in a fresh kernel at `scale`; write it back with its outputs when `save`."""
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(path, as_version=4)
    from .._config import environ

    t0 = time.perf_counter()
    # MPLBACKEND unset: the kernel's inline backend, so figures become outputs
    with environ({"JAXCUTS_NOTEBOOK_SCALE": str(scale), "MPLBACKEND": None}):
        NotebookClient(nb, timeout=timeout, kernel_name="python3", record_timing=False,
                       resources={"metadata": {"path": str(path.parent)}}).execute()
    seconds = time.perf_counter() - t0
    images = sum(1 for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
                 if "image/png" in o.get("data", {}))
    if save:
        nbformat.write(nb, path)
    return dict(notebook=path.name, seconds=seconds, images=images,
                kilobytes=(path.stat().st_size if save else len(nbformat.writes(nb))) / 1024)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="jaxcuts bench notebooks", description=__doc__.splitlines()[0])
    p.add_argument("names", nargs="*", help="notebooks to run (file names or stems; default: all)")
    p.add_argument("--dir", default=None, help="the notebooks' directory (default: ./notebooks)")
    p.add_argument("--scale", type=float, default=0.25, help="JAXCUTS_NOTEBOOK_SCALE (default 0.25)")
    p.add_argument("--timeout", type=int, default=900, help="seconds per cell (default 900)")
    p.add_argument("--no-save", action="store_true", help="execute only; leave the files as they are")
    args = p.parse_args(argv)
    if not 0 < args.scale <= 4:
        p.error(f"--scale: must be in (0, 4], got {args.scale}")
    d = Path(args.dir) if args.dir else _default_dir()
    paths = sorted(d.glob("*.ipynb"))
    if args.names:
        want = {Path(n).stem for n in args.names}
        paths = [q for q in paths if q.stem in want]
        missing = want - {q.stem for q in paths}
        if missing:
            p.error(f"no such notebook in {d}: {', '.join(sorted(missing))}")
    if not paths:
        p.error(f"no notebooks in {d}")
    rows = []
    for path in paths:
        rows.append(run_notebook(path, scale=args.scale, timeout=args.timeout, save=not args.no_save))
        print(f"  {path.name}: {rows[-1]['seconds']:.1f} s, {rows[-1]['images']} images", flush=True)
    print()
    print(markdown_table(rows, COLUMNS))
    print(f"\nscale {args.scale}; total {sum(r['seconds'] for r in rows):.0f} s"
          + ("" if args.no_save else f", {sum(r['kilobytes'] for r in rows):.0f} KB saved"))
    return 0


if __name__ == "__main__":  # pragma: no cover
    import sys

    sys.exit(main(sys.argv[1:]))
