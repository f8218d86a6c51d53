"""The results store: ``DIR/results.jsonl``, its lock, failed rows, saved images.

Results file
------------

Only the parent process writes ``results.jsonl``: each row is one ``os.write`` of a full line on an
``O_APPEND`` descriptor followed by ``fsync``, so a run killed at any moment keeps every finished
row and never leaves half a row (a truncated tail, possible only after a power loss or a full disk,
is cut off on the next run). A lock file (``DIR/.lock``, ``flock``: released by the kernel even
when the holder is SIGKILLed) keeps two runs from sharing a directory. A rerun reads the file, skips
every job whose ``job_id`` has a row and never writes a job twice. Rows have ``status`` ``"ok"`` or
``"error"`` (with ``error`` and ``traceback``). Failed jobs count as finished: a rerun does not
retry them unless asked (``retry_failed=True`` / ``--retry-failed``), which moves their rows to
``DIR/failed.jsonl`` (an atomic rewrite of the results file) and runs them again, so the results
file still holds each job once.
"""

from __future__ import annotations

import errno
import fcntl
import json
import math
import os
import sys
from pathlib import Path

import numpy as np

RESULTS = "results.jsonl"
FAILED = "failed.jsonl"
LOCK = ".lock"


class BatchLockedError(RuntimeError):
    """Another run holds the lock of the output directory."""


def _jsonable(v):
    """Scalars only, NaN/inf -> None (strict JSON)."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return f if math.isfinite(f) else None
    if isinstance(v, str):
        return v
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray) and v.size <= 16:
        return [_jsonable(x) for x in v.tolist()]
    return None


def read_results(out_dir, *, repair: bool = False) -> list[dict]:
    """Rows of ``DIR/results.jsonl``. Lines that do not parse (a truncated tail) are skipped; with
    `repair` (only under the lock) a truncated last line is cut off the file."""
    path = Path(out_dir, RESULTS)
    if not path.exists():
        return []
    data = path.read_bytes()
    if repair and data and not data.endswith(b"\n"):
        cut = data.rfind(b"\n") + 1
        os.truncate(path, cut)
        print(f"jaxcuts batch: dropped a truncated last line ({len(data) - cut} bytes) of {path}",
              file=sys.stderr)
        data = data[:cut]
    rows = []
    for line in data.splitlines():
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError):
            continue
        if isinstance(row, dict) and "job_id" in row:
            rows.append(row)
    return rows


class _ResultsWriter:
    """Appends rows: one ``os.write`` of a whole line on an ``O_APPEND`` fd, then ``fsync``."""

    def __init__(self, out_dir: Path, written: set):
        self.path = out_dir / RESULTS
        self.fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        self.written = written

    def append(self, row: dict) -> bool:
        if row["job_id"] in self.written:  # never write a job twice
            return False
        line = (json.dumps(_jsonable(row), sort_keys=True, allow_nan=False) + "\n").encode()
        n = os.write(self.fd, line)
        if n != len(line):  # a short write on a regular file means a full disk
            raise OSError(errno.ENOSPC, f"short write to {self.path} ({n} of {len(line)} bytes)")
        os.fsync(self.fd)
        self.written.add(row["job_id"])
        return True

    def close(self):
        os.close(self.fd)


def _fsync_dir(path: Path):
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # pragma: no cover
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _drop_failed(out_dir: Path, job_ids: set) -> int:
    """Move the error rows of `job_ids` to failed.jsonl; rewrite results.jsonl atomically."""
    rows = read_results(out_dir)
    keep, moved = [], []
    for r in rows:
        (moved if r.get("status") == "error" and r["job_id"] in job_ids else keep).append(r)
    if not moved:
        return 0
    with open(out_dir / FAILED, "a") as f:
        for r in moved:
            f.write(json.dumps(r, sort_keys=True) + "\n")
        f.flush()
        os.fsync(f.fileno())
    tmp = out_dir / (RESULTS + ".tmp")
    with open(tmp, "w") as f:
        for r in keep:
            f.write(json.dumps(r, sort_keys=True) + "\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, out_dir / RESULTS)
    _fsync_dir(out_dir)
    return len(moved)


class _Lock:
    """An exclusive, non-blocking ``flock`` on ``DIR/.lock`` (released by the kernel on death)."""

    def __init__(self, out_dir: Path):
        self.path = out_dir / LOCK
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(self.fd, 64, 0).decode(errors="replace").strip() or "?"
            os.close(self.fd)
            raise BatchLockedError(f"{out_dir}: another jaxcuts batch run (pid {holder}) is using this "
                                   f"directory; wait for it or use another --out") from None
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, f"{os.getpid()}\n".encode(), 0)

    def release(self):
        try:
            os.ftruncate(self.fd, 0)
        finally:
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)


def _save_images(out_dir: Path, job: dict, images: dict) -> dict:
    """EXR (with 2-D maps as extra channels, stats in the header) and a PNG preview; npy without
    OpenEXR."""
    d = out_dir / "images"
    d.mkdir(exist_ok=True)
    stem = f"{job['scene_name']}_{job['params']['method']}_{job['job_id']}"
    written = {}
    try:
        from .._io import write_exr, write_png
    except ImportError:
        write_exr = write_png = None
    try:
        if write_exr is None:
            raise ImportError
        p = write_exr(d / f"{stem}.exr", images["image"], channels=images["channels"],
                      metadata=images["metadata"])
        written["exr"] = str(p.relative_to(out_dir))
        written["png"] = str(write_png(d / f"{stem}.png", images["image"]).relative_to(out_dir))
    except ImportError:
        tmp = d / f"{stem}.tmp.npy"
        np.save(tmp, images["image"])
        os.replace(tmp, d / f"{stem}.npy")
        written["npy"] = f"images/{stem}.npy"
    return written
