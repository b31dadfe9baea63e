"""Background runs of the viewer: one worker thread, progress, cancellation.

"Register from here" and "track from here" take seconds to minutes; the server answers at
once with a job id and the page polls ``GET /api/jobs/ID``. One job runs at a time (they
would only compete for the same cores); later ones wait in order. A job function receives a
:class:`JobContext` to report progress and to learn that the user pressed *stop*.
"""

from __future__ import annotations

import itertools
import threading
import time
import traceback
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

QUEUED, RUNNING, DONE, FAILED, CANCELLED = "queued", "running", "done", "failed", "cancelled"


class Cancelled(Exception):
    """Raised inside a job (by :meth:`JobContext.check`) once its cancellation was asked."""


@dataclass
class Job:
    """State of one background run, as ``GET /api/jobs/ID`` shows it."""

    id: int
    kind: str
    description: str
    state: str = QUEUED
    progress: float = 0.0
    message: str = ""
    result: Any = None
    error: str = ""
    started: float | None = None
    finished: float | None = None
    cancel: threading.Event = field(default_factory=threading.Event, repr=False)

    def to_json(self) -> dict[str, Any]:
        """Plain-JSON form."""
        return {
            "id": self.id, "kind": self.kind, "description": self.description,
            "state": self.state, "progress": self.progress, "message": self.message,
            "result": self.result, "error": self.error,
            "seconds": (None if self.started is None
                        else (self.finished or time.time()) - self.started),
        }


class JobContext:
    """What a running job sees: progress reporting and cancellation."""

    def __init__(self, job: Job) -> None:
        self._job = job

    def report(self, progress: float, message: str = "") -> None:
        """Set the job's progress (0..1) and message."""
        self._job.progress = float(min(max(progress, 0.0), 1.0))
        self._job.message = message

    def check(self) -> None:
        """Raise :class:`Cancelled` when the user asked to stop the job."""
        if self._job.cancel.is_set():
            raise Cancelled()


class JobRunner:
    """Runs jobs one after another on a background thread."""

    def __init__(self) -> None:
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="viewer-job")
        self._ids = itertools.count(1)
        self.jobs: dict[int, Job] = {}
        self._lock = threading.Lock()

    def submit(self, kind: str, description: str,
               fn: Callable[[JobContext], Any]) -> Job:
        """Queue ``fn(context)``; return its job (the result is ``fn``'s return value)."""
        with self._lock:
            job = Job(id=next(self._ids), kind=kind, description=description)
            self.jobs[job.id] = job
        self._pool.submit(self._run, job, fn)
        return job

    def _run(self, job: Job, fn: Callable[[JobContext], Any]) -> None:
        if job.cancel.is_set():
            job.state = CANCELLED
            return
        job.state, job.started = RUNNING, time.time()
        try:
            job.result = fn(JobContext(job))
            job.state, job.progress, job.message = DONE, 1.0, "finished"
        except Cancelled:
            job.state = CANCELLED
        except Exception as exc:  # reported to the page, never lost
            job.state = FAILED
            job.error = " ".join(str(exc).split()) or type(exc).__name__
            job.message = traceback.format_exception_only(type(exc), exc)[-1].strip()
        finally:
            job.finished = time.time()

    def cancel(self, job_id: int) -> Job | None:
        """Ask a job to stop (it stops at its next check); return it, or None if unknown."""
        job = self.jobs.get(job_id)
        if job is not None:
            job.cancel.set()
        return job

    def busy(self) -> bool:
        """Return True while a job is queued or running."""
        return any(j.state in (QUEUED, RUNNING) for j in self.jobs.values())

    def wait(self, job_id: int, timeout: float) -> Job | None:
        """Wait until a job has finished (tests, benchmarks); return it."""
        end = time.time() + timeout
        job = self.jobs.get(job_id)
        while job is not None and job.state in (QUEUED, RUNNING) and time.time() < end:
            time.sleep(0.05)
        return job

    def close(self) -> None:
        """Cancel every job and stop the worker."""
        for job in self.jobs.values():
            job.cancel.set()
        self._pool.shutdown(wait=False, cancel_futures=True)
