"""The runner: run the jobs of a sweep that have no row yet, on an engine, into the results store.

Interrupts: SIGINT (Ctrl-C) or SIGTERM stops submitting, writes the rows of jobs already finished,
abandons the running ones (their workers are terminated) and returns with ``interrupted`` set; the
message says how many jobs finished and how to resume (run the same command again). Worker
processes ignore SIGINT (inherited from the runner, which ignores it while it spawns them) so
that a Ctrl-C in a terminal reaches only the runner.
"""

from __future__ import annotations

import collections
import signal
import sys
import threading
import time
from pathlib import Path

from .engines import _Crash, _make_engine
from .jobs import _now, _resolve_ref
from .store import RESULTS, _drop_failed, _Lock, _ResultsWriter, _save_images, read_results
from .sweep import SweepError, load_sweep, select_jobs


def run_sweep(sweep_path, out_dir, *, workers: int = 1, scheduler: str | None = None,
              engine: str = "auto", progress: bool = True, retry_failed: bool = False,
              only: dict | None = None) -> dict:
    """Run the jobs of a sweep that have no row in ``DIR/results.jsonl`` yet.

    **Arguments:**

    - `sweep_path`: the sweep TOML (format in `jaxcuts._batch.sweep`).
    - `out_dir`: the output directory (created); holds ``results.jsonl``, ``images/``, ``.lock``.
    - `workers`: worker processes (local pool or LocalCluster).
    - `scheduler`: address of an existing Dask scheduler (``tcp://host:port``).
    - `engine`: ``"auto"``, ``"local"``, ``"dask"`` or ``"inline"``.
    - `progress`: a tqdm bar across jobs on stderr.
    - `retry_failed`: rerun jobs whose row has ``status = "error"`` (their old rows move to
      ``failed.jsonl``).
    - `only`: run a subset (see `select_jobs`); job ids do not change, so a later full run
      skips what the subset finished.

    **Returns:** a summary dict: ``jobs`` (in the sweep), ``already_done``, ``submitted``, ``ok``,
    ``failed`` (this run), ``remaining``, ``interrupted`` (the signal's name or ``None``),
    ``elapsed_s``, ``jobs_per_s``, ``message``, ``results`` (the path), ``engine``, ``workers``.

    Raises `SweepError` for a broken sweep file and `BatchLockedError` when another run holds
    the directory.
    """
    stop: dict = {"signal": None}

    def on_signal(signum, frame):
        if stop["signal"] is None:
            stop["signal"] = signal.Signals(signum).name
        else:  # a second interrupt while shutting down: give up at once
            raise KeyboardInterrupt

    old_handlers: dict = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old_handlers[sig] = signal.signal(sig, on_signal)
    try:
        return _run(stop, sweep_path, out_dir, workers=workers, scheduler=scheduler, engine=engine,
                    progress=progress, retry_failed=retry_failed, only=only)
    finally:
        for sig, h in old_handlers.items():
            signal.signal(sig, h)


def _run(stop: dict, sweep_path, out_dir, *, workers, scheduler, engine, progress, retry_failed, only) -> dict:
    """The body of `run_sweep` (which owns the signal handlers): load and select the jobs, lock
    the directory, skip the jobs that have a row, run the rest, summarise."""
    t_start = time.perf_counter()
    sweep = _selected_sweep(sweep_path, workers, only)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    lock = _Lock(out)
    writer = bar = run = None
    try:
        ids = {j["job_id"] for j in sweep["jobs"]}
        todo, done = _pending_jobs(out, sweep["jobs"], ids, retry_failed)
        already = len(sweep["jobs"]) - len(todo)
        writer = _ResultsWriter(out, done)
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=len(sweep["jobs"]), initial=already, unit="job", desc=sweep["name"],
                       dynamic_ncols=True, file=sys.stderr)
        run = _Run(stop, sweep, out, writer, bar)
        if todo and stop["signal"] is None:
            run.execute(todo, _make_engine(engine, workers, scheduler))
    finally:
        if run is not None:  # an exception or a second interrupt: do not leave workers behind
            run.abandon_engine()
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
        lock.release()
    finished = len(writer.written & ids)
    return _summary(stop, sweep, out, run, finished=finished, already=already,
                    elapsed=time.perf_counter() - t_start, engine=engine, scheduler=scheduler, workers=workers)


def _selected_sweep(sweep_path, workers, only) -> dict:
    """The sweep, its jobs cut down to `only`; a `SweepError` for bad arguments or no job left."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise SweepError(f"workers: must be a positive integer, got {workers!r}")
    sweep = load_sweep(sweep_path)
    sweep["jobs"] = select_jobs(sweep["jobs"], only)
    if not sweep["jobs"]:
        raise SweepError(f"only: no job of {sweep['path']} matches {only}")
    return sweep


def _pending_jobs(out: Path, jobs: list[dict], ids: set, retry_failed: bool):
    """Under the lock: cut a truncated last row, move the error rows of `ids` aside when retrying,
    and return ``(jobs with no row yet, as a deque; the job ids that have a row)``."""
    read_results(out, repair=True)
    if retry_failed:
        _drop_failed(out, ids)
    done = {r["job_id"] for r in read_results(out)}
    return collections.deque(j for j in jobs if j["job_id"] not in done), done


def _error_result(job: dict, msg: str) -> dict:
    """The result of a job that the engine could not run (its worker died, Dask gave up)."""
    from .. import __version__

    return dict(images=None, row=dict(
        job_id=job["job_id"], status="error", scene_name=job["scene_name"],
        method=job["params"]["method"], params=job["params"], jaxcuts_version=__version__,
        error=msg, traceback=None, stats=None, accuracy=None, finished_at=_now()))


class _Run:
    """One run's jobs on one engine: submits them, writes each finished row once, blames worker
    crashes, and on an interrupt keeps what finished and abandons the rest."""

    def __init__(self, stop: dict, sweep: dict, out: Path, writer: _ResultsWriter, bar):
        self.stop, self.sweep, self.out, self.writer, self.bar = stop, sweep, out, writer, bar
        self.base = str(Path(sweep["path"]).parent)
        self.ok = self.failed = self.submitted = 0
        self.crashes: collections.Counter = collections.Counter()
        self.eng = None

    @property
    def stopping(self) -> bool:
        return self.stop["signal"] is not None

    def execute(self, todo: collections.deque, eng) -> None:
        """Keep the engine full until every job has finished or a signal came; then close it."""
        self.eng = eng
        inflight: dict = {}
        while (todo or inflight) and not self.stopping:
            self._submit(todo, inflight)
            for fut in eng.wait(list(inflight), 0.2):
                job = inflight.pop(fut)
                try:
                    self.finish(job, eng.outcome(fut))
                except _Crash as e:
                    self._blame_crash(job, e, inflight, todo)
                    break
                except Exception as e:  # the engine could not run it (e.g. KilledWorker)
                    self.finish(job, _error_result(job, f"{type(e).__name__}: {e}"))
        if self.stopping:
            # Keep what has already finished; abandon the rest.
            for fut in [f for f in inflight if f.done()]:
                try:
                    self.finish(inflight.pop(fut), eng.outcome(fut))
                except Exception:
                    pass
        eng.close(abandon=self.stopping, pending=list(inflight))
        self.eng = None

    def _submit(self, todo: collections.deque, inflight: dict) -> None:
        while todo and len(inflight) < self.eng.capacity and not self.stopping:
            job = todo.popleft()
            kind = self.sweep["scenes"][job["scene_name"]]["kind"]
            payload = dict(job, target=_resolve_ref(job["params"]["scene"], kind, self.base), kind=kind)
            inflight[self.eng.submit(payload)] = job
            self.submitted += 1

    def _blame_crash(self, job: dict, crash: _Crash, inflight: dict, todo: collections.deque) -> None:
        """A worker died under `job`: let every in-flight job settle, then blame them all once.
        A job blamed a second time becomes an error row; the others go back to the front of
        `todo`, and the engine restarts."""
        eng = self.eng
        settled = eng.wait(list(inflight), 30, all_completed=True) if inflight else set()
        suspects = [(job, str(crash))]
        for f2 in list(settled):
            j2 = inflight.pop(f2)
            try:
                self.finish(j2, eng.outcome(f2))
            except _Crash as e2:
                suspects.append((j2, str(e2)))
        for j2 in inflight.values():  # still running on a broken pool: requeue
            suspects.append((j2, str(crash)))
        inflight.clear()
        for j2, msg in reversed(suspects):
            self.crashes[j2["job_id"]] += 1
            if self.crashes[j2["job_id"]] >= 2:
                self.finish(j2, _error_result(j2, f"WorkerCrash: the worker process died twice while this job was in flight ({msg})"))
            else:
                todo.appendleft(j2)
        eng.restart()

    def finish(self, job: dict, result: dict) -> None:
        """Save the job's images, write its row (once), count it."""
        row = result["row"]
        if self.stopping and row["status"] != "ok":
            return  # an error seen while stopping may be an artefact of the interrupt
        row["sweep"] = self.sweep["name"]
        if self.crashes[job["job_id"]]:
            row["worker_crashes"] = self.crashes[job["job_id"]]
        if result.get("images") is not None:
            try:
                row["images"] = _save_images(self.out, job, result["images"])
            except OSError as e:
                row["images"] = None
                row["images_error"] = str(e)
        if self.writer.append(row):
            if row["status"] == "ok":
                self.ok += 1
            else:
                self.failed += 1
            if self.bar is not None:
                self.bar.update(1)
                if self.failed:
                    self.bar.set_postfix(failed=self.failed)

    def abandon_engine(self) -> None:
        """Close an engine that `execute` did not get to close, killing its workers."""
        if self.eng is not None:
            try:
                self.eng.close(abandon=True)
            except BaseException:
                pass


def _summary(stop: dict, sweep: dict, out: Path, run: _Run, *, finished: int, already: int, elapsed: float,
             engine: str, scheduler, workers: int) -> dict:
    """The dict `run_sweep` returns, with its one-line ``message``."""
    ok, failed = run.ok, run.failed
    remaining = len(sweep["jobs"]) - finished
    if stop["signal"]:
        message = (f"jaxcuts batch: interrupted ({stop['signal']}): {finished} of {len(sweep['jobs'])} jobs "
                   f"finished ({ok + failed} in this run), {remaining} left; run the same command again "
                   f"to resume (results in {out / RESULTS})")
    else:
        message = (f"jaxcuts batch: {finished} of {len(sweep['jobs'])} jobs finished ({ok} ok, {failed} failed "
                   f"in this run, {already} already done) in {elapsed:.1f} s; results in {out / RESULTS}")
    return dict(sweep=sweep["name"], jobs=len(sweep["jobs"]), already_done=already, submitted=run.submitted,
                ok=ok, failed=failed, remaining=remaining, interrupted=stop["signal"], elapsed_s=elapsed,
                jobs_per_s=(ok + failed) / elapsed if elapsed > 0 else 0.0, message=message,
                results=str(out / RESULTS), engine=(engine if engine != "auto" else ("dask" if scheduler else "local")),
                workers=workers)
