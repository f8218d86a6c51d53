"""Command line: ``jaxcuts batch SWEEP --out DIR [--workers N] [--scheduler ADDR] [--engine E]
[--retry-failed] [--only KEY=V1[,V2]]`` (also ``python -m jaxcuts._batch``)."""

from __future__ import annotations

import signal
import sys
from pathlib import Path

from .._scene import SceneError
from .runner import run_sweep
from .store import RESULTS, BatchLockedError
from .sweep import SweepError


def cli_setup(p) -> None:
    """Add the options of ``jaxcuts batch`` to an argparse (sub)parser."""
    p.add_argument("sweep", help="sweep file (TOML)")
    p.add_argument("--out", "-o", required=True, help="output directory (results.jsonl, images/)")
    p.add_argument("--workers", "-j", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--scheduler", help="address of an existing Dask scheduler (tcp://host:port)")
    p.add_argument("--engine", choices=("auto", "local", "dask", "inline"), default="auto",
                   help="local process pool (default), Dask distributed, or inline (debugging)")
    p.add_argument("--retry-failed", action="store_true", help="rerun jobs whose rows record an error")
    p.add_argument("--only", action="append", default=[], metavar="KEY=V1[,V2]",
                   help="run only jobs with these values, e.g. --only method=exact,lightcuts --only scene=cornell")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")


def cli_main(args) -> int:
    """Run ``jaxcuts batch`` from parsed arguments. Returns the exit status: 0 when every job ran
    (failed jobs included: they are recorded), 1 when another run holds DIR, 2 for a broken sweep,
    128 + signal (130 for SIGINT) when interrupted. Prints one line at the end, no traceback."""
    only: dict = {}
    for item in getattr(args, "only", None) or []:
        key, sep, vals = item.partition("=")
        if not sep or not key:
            raise SweepError(f"--only: expected KEY=VALUE[,VALUE...], got {item!r}")
        only.setdefault(key.strip(), []).extend(v.strip() for v in vals.split(","))
    try:
        summary = run_sweep(args.sweep, args.out, workers=args.workers, scheduler=args.scheduler,
                            engine=args.engine, progress=not args.quiet, retry_failed=args.retry_failed,
                            only=only or None)
    except BatchLockedError as e:
        print(f"jaxcuts: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"jaxcuts batch: interrupted; finished rows are kept in {Path(args.out) / RESULTS}; run "
              f"the same command again to resume", file=sys.stderr)
        return 130
    print(summary["message"], file=sys.stderr)
    if summary["interrupted"]:
        return 128 + int(getattr(signal, summary["interrupted"]))
    return 0


def main(argv=None) -> int:
    """``python -m jaxcuts._batch SWEEP --out DIR ...`` (the same as ``jaxcuts batch``)."""
    import argparse

    p = argparse.ArgumentParser(prog="jaxcuts batch", description="Run a parameter sweep (resumable).")
    cli_setup(p)
    args = p.parse_args(argv)
    try:
        return cli_main(args)
    except SceneError as e:
        print(f"jaxcuts: error: {str(e).splitlines()[0]}", file=sys.stderr)
        return 2
