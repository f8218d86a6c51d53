"""Engines: where jobs run (a local process pool, Dask, or inline), and how their workers start.

Engines
-------

- ``"local"`` (the default): a `concurrent.futures.ProcessPoolExecutor` of `workers` processes
  started with ``spawn`` (JAX is not fork-safe). At most `workers` jobs are in flight, so a
  worker that dies (segfault, OOM killer, ``kill -9``) can be blamed: the jobs it may have been
  running are resubmitted on a fresh pool, and a job caught in two such crashes is recorded as an
  error. Each worker gets ``JAXCUTS_THREADS = cores // workers`` Embree threads (and a single XLA
  thread when that is 1) unless ``JAXCUTS_THREADS`` is set.
- ``"dask"``: Dask distributed. With no `scheduler`, a ``LocalCluster(n_workers=workers,
  processes=True, threads_per_worker=1)`` on loopback, its worker processes spawned
  (``distributed.worker.multiprocessing-method = "spawn"``). With ``scheduler="tcp://host:port"``,
  an existing cluster, e.g. on Slurm with dask-jobqueue::

      from dask_jobqueue import SLURMCluster
      cluster = SLURMCluster(cores=1, processes=1, memory="8GB", walltime="04:00:00",
                             job_extra_directives=["--cpus-per-task=4"],
                             worker_extra_args=["--nthreads", "1"])   # one job per worker process
      cluster.scale(jobs=32)
      print(cluster.scheduler_address)          # -> jaxcuts batch SWEEP --out DIR --scheduler ADDR

  (or ``dask scheduler`` on one node and ``dask worker tcp://HOST:8786 --nthreads 1`` in each Slurm
  job). Workers need jaxcuts installed and the scene files at the same paths (a shared filesystem);
  images travel back to the client, so ``DIR`` needs to exist on the client only.
- ``"inline"``: this process, one job at a time (debugging; no isolation).
- ``"auto"``: ``"dask"`` when a scheduler is given, else ``"local"``.

An engine has ``capacity`` (jobs in flight at most), ``submit(job) -> future``, ``wait(futures,
timeout, all_completed=False) -> the done ones``, ``outcome(future)`` (the result of `run_job`, or
`_Crash` when a worker died under the job), ``restart()`` (a fresh pool after a crash) and
``close(abandon, pending)``.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import os
import signal
import threading
import time

from .jobs import _WORKER_INFO, run_job
from .sweep import SweepError


def _quiet_locks():
    """tqdm's default lock is a multiprocessing RLock: a named semaphore that a terminated worker
    never unlinks (the resource tracker then warns about a leak). Workers use a thread lock."""
    try:
        from tqdm import tqdm

        tqdm.set_lock(threading.RLock())
    except Exception:  # pragma: no cover - tqdm missing or changed
        pass


def _worker_init(env: dict, parent_pid: int):
    """Initialiser of a local pool worker: ignore SIGINT (the parent decides), set thread counts,
    turn on the compilation cache, and exit if the parent dies (a SIGKILLed runner would otherwise
    leave its workers waiting forever)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.environ.update(env)
    _WORKER_INFO["threads"] = int(env.get("JAXCUTS_THREADS", 0)) or None
    _quiet_locks()

    def watch():
        while True:
            if os.getppid() != parent_pid:
                os._exit(1)
            time.sleep(0.5)

    threading.Thread(target=watch, daemon=True, name="jaxcuts-parent-watch").start()
    try:
        from .._config import maybe_enable_compilation_cache

        maybe_enable_compilation_cache()
    except Exception:  # pragma: no cover - a cache is an optimisation
        pass


def _dask_worker_init(env: dict):
    """Run on each LocalCluster worker: SIGINT is the client's business; set thread counts."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    os.environ.update(env)
    _WORKER_INFO["threads"] = int(env.get("JAXCUTS_THREADS", 0)) or None
    _quiet_locks()
    try:
        from .._config import maybe_enable_compilation_cache

        maybe_enable_compilation_cache()
    except Exception:  # pragma: no cover
        pass
    return os.getpid()


def _worker_env(workers: int) -> dict:
    from .._config import usable_cores, worker_env

    if os.environ.get("JAXCUTS_THREADS"):
        return {}
    return worker_env(max(1, usable_cores() // max(1, workers)))


@contextlib.contextmanager
def _sigint_ignored():
    """Ignore SIGINT while worker processes are created: an ignored disposition is inherited across
    fork and exec (a handler or a blocked mask is not, through multiprocessing's spawn), and a Python
    started with SIGINT ignored keeps ignoring it, so workers never see a terminal's Ctrl-C, not
    even before their initialiser runs; the runner alone decides. A Ctrl-C during the window
    itself is lost (milliseconds for the local pool; the start of a LocalCluster for Dask)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def _spawn_env(env: dict):
    """`env` in this process's environment while worker processes are created (`_config.environ`):
    a ``spawn`` child starts with the parent's environment, and XLA reads ``XLA_FLAGS`` when
    jaxlib loads, which the child's unpickling of its initialiser (a `jaxcuts` function) already
    did, so `_worker_init`'s own update came too late for the flags: two render workers each ran
    a multi-threaded XLA on the two cores, their search kernels 40 % slower than one
    single-threaded process's (study, 320x240). Not thread-safe against another thread changing
    the same variables meanwhile."""
    from .._config import environ

    return environ(env)


class _Crash(Exception):
    """A worker died while the job may have been running on it."""


class _InlineEngine:
    name = "inline"
    capacity = 1

    def submit(self, job):
        f: cf.Future = cf.Future()
        f.set_result(run_job(job))
        return f

    def wait(self, futures, timeout, all_completed=False):
        return set(futures)

    def outcome(self, fut):
        return fut.result()

    def restart(self):  # pragma: no cover - nothing to restart
        pass

    def close(self, abandon: bool, pending=()):
        pass


class _LocalEngine:
    name = "local"

    def __init__(self, workers: int):
        import multiprocessing

        self.capacity = workers
        self.env = _worker_env(workers)
        self._ctx = multiprocessing.get_context("spawn")
        self._new_pool()

    def _new_pool(self):
        self.pool = cf.ProcessPoolExecutor(max_workers=self.capacity, mp_context=self._ctx,
                                           initializer=_worker_init, initargs=(self.env, os.getpid()))

    def submit(self, job):
        with _sigint_ignored(), _spawn_env(self.env):  # the pool spawns its workers inside submit()
            return self.pool.submit(run_job, job)

    def wait(self, futures, timeout, all_completed=False):
        done, _ = cf.wait(futures, timeout=timeout,
                          return_when=cf.ALL_COMPLETED if all_completed else cf.FIRST_COMPLETED)
        return done

    def outcome(self, fut):
        from concurrent.futures.process import BrokenProcessPool

        try:
            return fut.result()
        except BrokenProcessPool as e:
            raise _Crash(f"worker process died ({e})") from None

    def restart(self):
        self.close(abandon=True)
        self._new_pool()

    def close(self, abandon: bool, pending=()):
        if abandon:
            procs = list(getattr(self.pool, "_processes", {}).values())
            for p in procs:
                try:
                    p.terminate()
                except Exception:  # pragma: no cover - already gone
                    pass
            self.pool.shutdown(wait=True, cancel_futures=True)
            for p in procs:
                p.join(5)
        else:
            self.pool.shutdown(wait=True)


class _DaskEngine:
    name = "dask"

    def __init__(self, workers: int, scheduler: str | None):
        try:
            import dask
            from distributed import Client, LocalCluster
        except ImportError:
            raise SweepError("engine 'dask' needs dask[distributed]: pip install 'dask[distributed]'") from None
        self._cfg = dask.config.set({"distributed.worker.multiprocessing-method": "spawn"})
        self.cluster = None
        if scheduler:
            self.client = Client(scheduler, timeout="30s")
        else:
            import logging

            env = _worker_env(workers)
            with _sigint_ignored():  # the nannies spawn their workers while the cluster starts
                self.cluster = LocalCluster(n_workers=workers, processes=True, threads_per_worker=1,
                                            host="127.0.0.1", dashboard_address=None, env=env,
                                            silence_logs=logging.ERROR)
                self.client = Client(self.cluster)
            self.client.run(_dask_worker_init, env)
        self.capacity = 1 << 30  # the scheduler queues; submitting all lets a cluster scale up

    def submit(self, job):
        return self.client.submit(run_job, job, key=f"jaxcuts-{job['job_id']}-{os.urandom(4).hex()}",
                                  pure=False)

    def wait(self, futures, timeout, all_completed=False):
        from distributed import wait

        try:
            wait(futures, timeout=timeout, return_when="ALL_COMPLETED" if all_completed else "FIRST_COMPLETED")
        except (TimeoutError, cf.TimeoutError):
            pass
        return {f for f in futures if f.done()}

    def outcome(self, fut):
        from distributed import KilledWorker

        try:
            return fut.result()
        except KilledWorker as e:
            raise SweepError(f"KilledWorker: dask workers died running this job ({e})") from None

    def restart(self):  # pragma: no cover - dask reschedules by itself
        pass

    def close(self, abandon: bool, pending=()):
        try:
            if abandon and pending:
                self.client.cancel(list(pending))
            self.client.close(timeout=10)
            if self.cluster is not None:
                self.cluster.close(timeout=10)
        finally:
            self._cfg.__exit__(None, None, None)


def _make_engine(engine: str, workers: int, scheduler: str | None):
    if engine == "auto":
        engine = "dask" if scheduler else "local"
    if engine == "local":
        if scheduler:
            raise SweepError("--scheduler needs --engine dask")
        return _LocalEngine(workers)
    if engine == "dask":
        return _DaskEngine(workers, scheduler)
    if engine == "inline":
        return _InlineEngine()
    raise SweepError(f"engine: expected auto, local, dask or inline, got {engine!r}")
