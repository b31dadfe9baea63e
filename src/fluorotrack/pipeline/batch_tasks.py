"""The Dask tasks of ``fluorotrack batch``: each runs on a worker and writes its own files.

Each task calls the same pipeline function as the single command (:func:`track_trial`,
:func:`register_trial`, :func:`build_report`), so a trial's files are those the command
would write. A task returns a small plain dict (``frames``, ``failed``, ``seconds``); it
reports its frames to the client as Dask events on :data:`TOPIC`.

``register`` runs as one task per frame chunk, each registering its frames into
``OUT/<trial>/.chunks/<a>-<b>/`` with :func:`register_trial`, then one merge task that
joins the chunks' ``poses.csv`` and ``frames.jsonl`` in frame order into ``OUT/<trial>/``
under the ``run.json`` a single ``register`` of all the frames writes
(:func:`~fluorotrack.pipeline.register.register_fingerprint` of the chunks' initial poses),
and deletes the chunks. Frames are registered independently of each other (a bone without
an ``initial_pose`` is searched for in each frame on its own), so the poses are those of
one run.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Any

from fluorotrack.pipeline.batch_manifest import BatchItem
from fluorotrack.pipeline.progress import Advance, Reporter

#: Dask event topic of the frames finished on the workers: ``{"trial": name, "n": frames}``.
TOPIC = "fluorotrack-batch-progress"

#: Subfolder of a trial's output holding its register chunks until they are merged.
CHUNKS_NAME = ".chunks"


class EventReporter(Reporter):
    """A reporter on a Dask worker that sends each finished frame to the client."""

    def __init__(self, trial: str) -> None:
        self.trial = trial

    def send(self, n: int) -> None:
        """Tell the client that ``n`` more frames of the trial are done."""
        try:
            from distributed import get_worker

            get_worker().log_event(TOPIC, {"trial": self.trial, "n": int(n)})
        except ValueError:  # not on a worker (called directly): nothing to send
            pass

    @contextmanager
    def progress(self, description: str, total: int | None, *,
                 unit: str = "frames") -> Iterator[Advance]:
        """Yield ``advance(n=1)``, which logs ``{"trial", "n"}`` on :data:`TOPIC`."""
        def advance(n: int = 1, **fields: Any) -> None:
            self.send(n)

        yield advance


def track_task(item: BatchItem, out: str, resume: bool) -> dict[str, Any]:
    """Track one trial into ``out`` (resuming what a killed batch left there)."""
    from fluorotrack.pipeline.track import track_trial

    start = time.perf_counter()
    summary = track_trial(item.trial, out, replace(item.options, resume=resume),
                          reporter=EventReporter(item.name))
    failed = {f for frames in summary.failed_frames.values() for f in frames}
    return {"frames": summary.done, "failed": len(failed), "resumed": summary.resumed,
            "seconds": time.perf_counter() - start}


def chunk_folder(out: Path, frames: list[int]) -> Path:
    """Return the folder of the register chunk of ``frames`` (consecutive) of a trial."""
    return out / CHUNKS_NAME / f"{frames[0]}-{frames[-1]}"


def _finished_chunk(item: BatchItem, folder: Path, options: Any) -> dict[str, Any] | None:
    """Return the initial poses of a chunk a killed batch finished on the same inputs, or None.

    A chunk is finished when its ``poses.csv`` and ``frames.jsonl`` are both there (register
    writes them atomically at its end) under a ``run.json`` whose fingerprint is this run's.
    """
    from fluorotrack.io.run_folder import fingerprint_changes
    from fluorotrack.pipeline.register import (
        initial_poses,
        register_fingerprint,
        register_settings,
    )

    if not ((folder / "poses.csv").is_file() and (folder / "frames.jsonl").is_file()):
        return None
    try:
        owner = json.loads((folder / "run.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    trial, frames, reg_options = register_settings(item.trial, options)
    initial = initial_poses(trial, frames, options.initial, picks=options.picks)
    fingerprint = register_fingerprint(trial, frames, reg_options, initial)
    if fingerprint_changes(owner.get("fingerprint") or {}, fingerprint):
        return None
    return initial


def register_chunk_task(item: BatchItem, out: str, frames: list[int]) -> dict[str, Any]:
    """Register the consecutive ``frames`` of a trial into their chunk folder.

    A chunk already finished by a killed batch, on the same inputs, is kept; an unfinished
    one is done again (its folder replaced). Returns, besides the counts, the chunk's
    initial poses (for the merged ``run.json``).
    """
    from fluorotrack.pipeline.register import register_trial

    start = time.perf_counter()
    options = replace(item.options, frames=f"{frames[0]}:{frames[-1] + 1}", overwrite=True)
    folder = chunk_folder(Path(out), frames)
    initial = _finished_chunk(item, folder, options)
    if initial is not None:
        EventReporter(item.name).send(len(frames))
        return {"frames": len(frames), "seconds": 0.0, "resumed": len(frames),
                "initial": initial}
    run = register_trial(item.trial, folder, options, reporter=EventReporter(item.name))
    return {"frames": len(run.results), "resumed": 0, "initial": run.initial,
            "seconds": time.perf_counter() - start}


def register_merge_task(item: BatchItem, out: str, chunks: list[list[int]], resume: bool,
                        *results: dict[str, Any]) -> dict[str, Any]:
    """Join a trial's register chunks into ``out`` as one ``register`` run would write it.

    Parameters
    ----------
    item : BatchItem
        The manifest row.
    out : str
        The trial's output folder.
    chunks : list of list of int
        The chunks' frames, in frame order.
    resume : bool
        The batch resumes: results of a merge cut short in ``out`` are replaced.
    *results : dict
        The chunk tasks' results, in the order of ``chunks``.
    """
    from fluorotrack.io._files import atomic_write_text
    from fluorotrack.io.frame_records import read_frame_records
    from fluorotrack.io.run_folder import RunFolder
    from fluorotrack.pipeline.register import register_fingerprint, register_settings

    folder = Path(out)
    trial, frames, reg_options = register_settings(item.trial, item.options)
    initial = {f: poses for r in results for f, poses in r["initial"].items()}
    fingerprint = register_fingerprint(trial, frames, reg_options, initial)
    poses: list[str] = []
    lines: list[str] = []
    for chunk_frames in chunks:
        chunk = chunk_folder(folder, chunk_frames)
        text = (chunk / "poses.csv").read_text(encoding="utf-8").splitlines(keepends=True)
        poses += text if not poses else text[1:]
        lines.append((chunk / "frames.jsonl").read_text(encoding="utf-8"))
    with RunFolder(folder, "register", fingerprint, overwrite=resume):
        atomic_write_text(folder / "frames.jsonl", "".join(lines))
        atomic_write_text(folder / "poses.csv", "".join(poses))
    shutil.rmtree(folder / CHUNKS_NAME, ignore_errors=True)
    records = read_frame_records(folder / "frames.jsonl")
    return {"frames": len(records),
            "failed": sum(1 for r in records if not _all_ok(r.get("status"))),
            "resumed": sum(r.get("resumed", 0) for r in results),
            "seconds": sum(r["seconds"] for r in results)}


def _all_ok(status: Any) -> bool:
    """Whether a frame record's status (per bone, or one for the frame) is ``ok`` throughout."""
    if isinstance(status, dict):
        return all(s == "ok" for s in status.values())
    return status == "ok"


@contextmanager
def _may_start_processes() -> Iterator[None]:
    """Let a daemonic process (a Dask worker's) start child processes while the block runs.

    The C3D export of a report writes from a fresh interpreter (``fluorotrack.io.c3d``), and
    multiprocessing refuses children to daemonic processes, which Dask workers are by
    default. The child is joined before the export returns, so none outlives the task.
    """
    import multiprocessing

    process = multiprocessing.current_process()
    daemonic = process.daemon
    if daemonic:
        process.daemon = False
    try:
        yield
    finally:
        if daemonic:
            process.daemon = True


def report_task(item: BatchItem, out: str) -> dict[str, Any]:
    """Write the report of one trial's result into ``out``."""
    from fluorotrack.pipeline.report import build_report

    start = time.perf_counter()
    with _may_start_processes():
        build_report(item.trial, item.result, out, item.options,
                     reporter=EventReporter(item.name))
    return {"frames": None, "failed": None, "resumed": 0,
            "seconds": time.perf_counter() - start}
