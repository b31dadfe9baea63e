"""Run the rows of a manifest as Dask tasks (``fluorotrack batch``).

:func:`run_batch` reads the manifest (:mod:`fluorotrack.pipeline.batch_manifest`), plans
each row (loads its trial, counts its frames), and submits its tasks
(:mod:`fluorotrack.pipeline.batch_tasks`) to a Dask cluster: a :class:`distributed.LocalCluster`
of ``workers`` processes with one task thread each and ``NUMBA_NUM_THREADS`` (and the
BLAS/OpenMP thread counts) set to ``cpus // workers``, so workers' numba threads do not
oversubscribe the cores; or an existing scheduler given by address. ``track`` and ``report``
are one task per trial, ``register`` one task per chunk of frames plus a merge.

Each trial's files land in ``OUT/<trial folder name>/`` as its tasks finish. The batch's
own ledger ``OUT/batch.json`` (``fluorotrack-batch/1``) records every finished or failed
trial, rewritten as each one ends; ``OUT`` is locked while a batch runs
(:class:`~fluorotrack.io.run_folder.OutputLock`). With ``resume`` the trials the ledger
lists as done are skipped and the others run again with their command's resume: tracking
continues after its last complete frame (:class:`~fluorotrack.tracking.output.TrackOutput`),
register keeps its finished chunks. A trial that raises is recorded with its one-line error;
the others go on.
"""

from __future__ import annotations

import os
import queue
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fluorotrack.errors import FluorotrackError, InputError
from fluorotrack.pipeline.batch_manifest import BatchItem, read_manifest
from fluorotrack.pipeline.progress import Reporter

#: Format tag of ``OUT/batch.json``.
BATCH_FORMAT = "fluorotrack-batch/1"
LEDGER_NAME = "batch.json"

#: Default frames per register task.
CHUNK_FRAMES = 4

#: How long to wait for a scheduler given by address to answer.
CONNECT_TIMEOUT_S = 20.0


@dataclass(frozen=True)
class BatchOptions:
    """What ``fluorotrack batch`` lets a user choose.

    Attributes
    ----------
    scheduler : str or None
        Address of a running Dask scheduler (``tcp://host:8786``); None: a local cluster.
    workers : int or None
        Worker processes of the local cluster; None: one per core, at most one per task.
    resume : bool
        Continue the batch in the output folder: skip its finished trials.
    chunk_frames : int
        Frames per ``register`` task.
    """

    scheduler: str | None = None
    workers: int | None = None
    resume: bool = False
    chunk_frames: int = CHUNK_FRAMES


@dataclass
class TrialOutcome:
    """How one manifest row ended.

    Attributes
    ----------
    trial : str
        The trial folder's name (its output is ``OUT/<trial>``).
    command : str
    status : str
        ``done``, ``failed`` or ``skipped`` (done by an earlier run of the batch).
    frames : int or None
        Frames in the trial's result.
    failed : int or None
        Frames where a bone failed (``track``) or that did not end ``ok`` (``register``).
    seconds : float
        Wall time of the trial's tasks on the workers (summed over register chunks).
    error : str or None
        The one-line error of a failed trial.
    resumed : int
        Frames that an earlier, killed run of the batch had finished (kept, not redone).
    """

    trial: str
    command: str
    status: str
    frames: int | None = None
    failed: int | None = None
    seconds: float = 0.0
    error: str | None = None
    resumed: int = 0

    def to_json(self) -> dict[str, Any]:
        """Plain-JSON form (a ``trials`` entry of ``batch.json`` and of ``--json``)."""
        return {"trial": self.trial, "command": self.command, "status": self.status,
                "frames": self.frames, "failed": self.failed,
                "seconds": round(self.seconds, 3), "error": self.error,
                "resumed": self.resumed}


@dataclass
class BatchRun:
    """What :func:`run_batch` did.

    Attributes
    ----------
    manifest, output : Path
    outcomes : list of TrialOutcome
        One per manifest row, in manifest order.
    scheduler : str
        The scheduler's address.
    dashboard : str or None
        The Dask dashboard's address.
    workers : int
        Workers the scheduler had when the batch began.
    seconds : float
        Wall time of the whole batch.
    """

    manifest: Path
    output: Path
    outcomes: list[TrialOutcome] = field(default_factory=list)
    scheduler: str = ""
    dashboard: str | None = None
    workers: int = 0
    seconds: float = 0.0

    def count(self, status: str) -> int:
        """Return how many trials ended with ``status``."""
        return sum(o.status == status for o in self.outcomes)

    def to_json(self) -> dict[str, Any]:
        """Return the summary ``fluorotrack batch --json`` prints."""
        return {
            "manifest": str(self.manifest), "output": str(self.output),
            "scheduler": self.scheduler, "dashboard": self.dashboard, "workers": self.workers,
            "done": self.count("done"), "failed": self.count("failed"),
            "skipped": self.count("skipped"), "seconds": round(self.seconds, 3),
            "trials": [o.to_json() for o in self.outcomes],
        }


class BatchReporter(Reporter):
    """Receives a batch's progress per trial; this base class drops it (see :class:`Reporter`)."""

    def batch_started(self, run: BatchRun, totals: dict[str, int | None]) -> None:
        """Take the start of the tasks; ``totals``: each trial's frame count (None: unknown)."""

    def trial_advanced(self, trial: str, frames: int) -> None:
        """Take ``frames`` more finished frames of ``trial``."""

    def trial_finished(self, outcome: TrialOutcome) -> None:
        """Take the end of a trial (done, failed or skipped)."""


def one_line_error(exc: BaseException) -> str:
    """Return an exception as one line: the message of an expected failure, else its type too."""
    text = " ".join(str(exc).split())
    if isinstance(exc, FluorotrackError | OSError) and text:
        return text
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def local_cluster_size(workers: int | None, tasks: int, cpus: int | None = None
                       ) -> tuple[int, int]:
    """Return (worker processes, numba threads per worker) of a local cluster.

    Parameters
    ----------
    workers : int or None
        Requested workers; None: one per core, no more than ``tasks``.
    tasks : int
        Tasks that can run at once.
    cpus : int, optional
        Cores available (default: those this process may use).
    """
    if cpus is None:
        cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (
            os.cpu_count() or 1)
    n = workers if workers is not None else max(1, min(cpus, tasks))
    if n < 1:
        raise InputError(f"--workers {n}: must be at least 1")
    return n, max(1, cpus // n)


def thread_environment(threads: int) -> dict[str, str]:
    """Return the environment that caps numba's, OpenMP's and BLAS's threads at ``threads``."""
    value = str(threads)
    return {name: value for name in ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS",
                                     "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}


def _chunks(frames: list[int], size: int) -> list[list[int]]:
    return [frames[i:i + size] for i in range(0, len(frames), size)]


def _plan(item: BatchItem, chunk_frames: int) -> tuple[int | None, list[list[int]]]:
    """Return (frames, register chunks) of a row; load its trial (raises on a bad one)."""
    if item.command == "register":
        from fluorotrack.pipeline.register import register_settings

        frames = register_settings(item.trial, item.options)[1]
        return len(frames), _chunks(frames, chunk_frames)
    from fluorotrack.io.trial import load_trial

    trial = load_trial(item.trial)
    if item.command == "report":
        return None, []
    from fluorotrack.tracking.loop import parse_frames

    start, stop = parse_frames(item.options.frames, trial.n_frames)
    return stop - start, []


def _read_ledger(path: Path) -> dict[str, dict[str, Any]]:
    import json

    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: unreadable ({exc}); use another output folder") from None
    if not isinstance(doc, dict) or doc.get("format") != BATCH_FORMAT:
        raise InputError(f"{path}: not a {BATCH_FORMAT} file; use another output folder")
    return {t["trial"]: t for t in doc.get("trials", []) if isinstance(t, dict)}


def _connect(options: BatchOptions, tasks: int) -> tuple[Any, Any]:
    """Return (client, local cluster or None)."""
    import logging

    from distributed import Client, LocalCluster

    if options.scheduler:
        try:
            return Client(options.scheduler, timeout=CONNECT_TIMEOUT_S), None
        except OSError as exc:
            raise InputError(f"{options.scheduler}: no Dask scheduler answers there "
                             f"({one_line_error(exc)})") from None
    workers, threads = local_cluster_size(options.workers, tasks)
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address="127.0.0.1:0", host="127.0.0.1",
                           env=thread_environment(threads), silence_logs=logging.CRITICAL)
    return Client(cluster), cluster


def run_batch(
    manifest: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    options: BatchOptions | None = None,
    *,
    reporter: BatchReporter | None = None,
) -> BatchRun:
    """Run every row of ``manifest`` on Dask, writing ``OUT/<trial>/`` as each one finishes.

    Parameters
    ----------
    manifest : path-like
        The manifest CSV (:func:`~fluorotrack.pipeline.batch_manifest.read_manifest`).
    out_dir : path-like
        The batch's output folder.
    options : BatchOptions, optional
    reporter : BatchReporter, optional
        Receives the messages and each trial's progress.

    Returns
    -------
    BatchRun
        Every row's outcome; a failed trial is an outcome, never an exception.

    Raises
    ------
    InputError
        A bad manifest, an output folder holding another batch (without ``resume``) or in
        use, an unreachable scheduler.
    """
    from fluorotrack.io._files import atomic_write_json
    from fluorotrack.io.run_folder import OutputLock, prepare_output_folder

    options = options or BatchOptions()
    if options.chunk_frames < 1:
        raise InputError(f"--chunk-frames {options.chunk_frames}: must be at least 1")
    reporter = reporter or BatchReporter()
    started = time.perf_counter()
    items = read_manifest(manifest)
    out = prepare_output_folder(out_dir)
    run = BatchRun(Path(manifest), out)
    ledger_path = out / LEDGER_NAME
    with OutputLock(out, "batch"):
        done: dict[str, dict[str, Any]] = {}
        if ledger_path.exists():
            if not options.resume:
                raise InputError(f"{out}: already holds a batch ({LEDGER_NAME}); use --resume "
                                 "to continue it, or another output folder")
            done = {k: v for k, v in _read_ledger(ledger_path).items()
                    if v.get("status") == "done"}
        outcomes: dict[str, TrialOutcome] = {}

        def record(outcome: TrialOutcome) -> None:
            outcomes[outcome.trial] = outcome
            atomic_write_json(ledger_path, {
                "format": BATCH_FORMAT, "manifest": str(Path(manifest).resolve()),
                "trials": [outcomes[i.name].to_json() for i in items if i.name in outcomes]})
            reporter.trial_finished(outcome)

        todo: list[tuple[BatchItem, int | None, list[list[int]]]] = []
        for item in items:
            prior = done.get(item.name)
            if prior is not None and prior.get("command") == item.command:
                record(TrialOutcome(item.name, item.command, "skipped", prior.get("frames"),
                                    prior.get("failed"), float(prior.get("seconds") or 0.0)))
                continue
            try:
                frames, chunks = _plan(item, options.chunk_frames)
            except Exception as exc:  # a broken trial is an outcome; the others go on
                record(TrialOutcome(item.name, item.command, "failed",
                                    error=one_line_error(exc)))
                continue
            todo.append((item, frames, chunks))
        if not todo:
            run.outcomes = [outcomes[i.name] for i in items]
            run.seconds = time.perf_counter() - started
            return run
        parallel = sum(max(1, len(chunks)) for _, _, chunks in todo)
        client, cluster = _connect(options, parallel)
        try:
            _run_tasks(client, todo, out, options, reporter, record, run)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    run.outcomes = [outcomes[i.name] for i in items]
    run.seconds = time.perf_counter() - started
    return run


def _submit(client: Any, item: BatchItem, chunks: list[list[int]], out: Path,
            resume: bool) -> Any:
    """Submit a row's tasks; return the future of its last one."""
    from fluorotrack.pipeline import batch_tasks

    folder = str(out / item.name)
    key = f"{item.command}-{item.name}-{time.time_ns()}"
    if item.command == "track":
        return client.submit(batch_tasks.track_task, item, folder, resume, key=key, pure=False)
    if item.command == "report":
        return client.submit(batch_tasks.report_task, item, folder, key=key, pure=False)
    parts = [client.submit(batch_tasks.register_chunk_task, item, folder, frames,
                           key=f"{key}-{frames[0]}", pure=False) for frames in chunks]
    return client.submit(batch_tasks.register_merge_task, item, folder, chunks, resume, *parts,
                         key=f"{key}-merge", pure=False)


def _run_tasks(client: Any, todo: list[tuple[BatchItem, int | None, list[list[int]]]],
               out: Path, options: BatchOptions, reporter: BatchReporter, record: Any,
               run: BatchRun) -> None:
    """Submit the planned rows, relay the workers' progress, record each trial as it ends."""
    from distributed import wait

    from fluorotrack.pipeline.batch_tasks import TOPIC

    run.scheduler = client.scheduler.address
    run.dashboard = client.dashboard_link
    run.workers = len(client.scheduler_info().get("workers", {}))
    events: queue.Queue[Any] = queue.Queue()
    client.subscribe_topic(TOPIC, events.put)
    reporter.message(f"{len(todo)} trial(s) on {run.workers} Dask worker(s) at {run.scheduler}; "
                     f"dashboard: {run.dashboard}")
    reporter.batch_started(run, {item.name: frames for item, frames, _ in todo})
    pending = {_submit(client, item, chunks, out, options.resume): item
               for item, _, chunks in todo}

    def drain() -> None:
        while True:
            try:
                event = events.get_nowait()
            except queue.Empty:
                return
            message = event[1] if isinstance(event, tuple) else event
            if isinstance(message, dict) and "trial" in message:
                reporter.trial_advanced(message["trial"], int(message.get("n", 1)))

    while pending:
        try:
            finished = wait(list(pending), timeout=0.25, return_when="FIRST_COMPLETED").done
        except TimeoutError:
            finished = set()
        drain()
        for future in finished:
            item = pending.pop(future)
            if future.status == "finished":
                result = future.result()
                record(TrialOutcome(item.name, item.command, "done", result.get("frames"),
                                    result.get("failed"), float(result.get("seconds", 0.0)),
                                    resumed=int(result.get("resumed") or 0)))
            else:
                exc = future.exception()
                record(TrialOutcome(item.name, item.command, "failed",
                                    error=one_line_error(exc) if exc else future.status))
    time.sleep(0.1)  # the last frames' events may arrive just after their task's result
    drain()
    client.unsubscribe_topic(TOPIC)
