"""Batch evaluation: sweeps over scenes, methods and parameters; resumable; local processes or Dask.

A *sweep file* (TOML) names scenes, methods and a grid (cartesian product) or a list of parameters.
It expands into *jobs*; each job is a pure function of its parameters (`run_job`) that renders one
image and returns its statistics and, when asked, its accuracy against the exact sum on a random
pixel subset. Results go to ``DIR/results.jsonl``, one JSON line per finished job::

    jaxcuts batch scenes/sweeps/smoke.toml --out runs/smoke --workers 2
    jaxcuts report runs/smoke

The package, one module per concern (each documents its part):

- `sweep`: the sweep file format, its parsing, its expansion into jobs and their ids.
- `jobs`: what runs in a worker process: `run_job` (load or reuse the scene, render, accuracy).
- `engines`: where jobs run (local process pool, Dask, inline) and how workers start.
- `store`: the results file, its lock, failed rows, saved images (what survives a dead run).
- `runner`: `run_sweep`, the loop that feeds an engine and writes the store; interrupts.
- `cli`: ``jaxcuts batch`` (and ``python -m jaxcuts._batch``).

The names below are those the rest of jaxcuts, its tests and its users import from
``jaxcuts._batch``.
"""

from .cli import cli_main, cli_setup, main
from .jobs import _accuracy, _call_factory, accuracy_pixels, get_scene, relative_error, run_job
from .runner import run_sweep
from .store import FAILED, LOCK, RESULTS, BatchLockedError, read_results
from .sweep import (DEFAULTS, JOB_KEYS, METHOD_PARAMS, RENDER_KEYS, SweepError, canonical_json, job_id,
                    load_sweep, select_jobs)

__all__ = ["BatchLockedError", "DEFAULTS", "FAILED", "JOB_KEYS", "LOCK", "METHOD_PARAMS", "RENDER_KEYS",
           "RESULTS", "SweepError", "accuracy_pixels", "canonical_json", "cli_main", "cli_setup",
           "get_scene", "job_id", "load_sweep", "main", "read_results", "relative_error", "run_job",
           "run_sweep", "select_jobs"]
