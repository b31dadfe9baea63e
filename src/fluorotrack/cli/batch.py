"""``fluorotrack batch``: run the trials of a manifest on Dask (a local cluster or a scheduler)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from fluorotrack.cli._common import positive_int

NAME = "batch"
HELP = "run many trials (track, register, report) from a manifest CSV as Dask tasks"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments."""
    parser.add_argument("manifest", type=Path,
                        help="manifest CSV: trial,command[,option columns] (docs/batch.md)")
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="OUT",
                        help="output folder: OUT/<trial folder name>/ per trial, OUT/batch.json")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="address of a running Dask scheduler (tcp://host:8786); default: "
                        "a local cluster on this machine")
    parser.add_argument("--workers", type=positive_int, default=None, metavar="N",
                        help="worker processes of the local cluster (default: one per core, "
                        "at most one per task); numba threads per worker = cores // N")
    parser.add_argument("--resume", action="store_true",
                        help="continue the batch in OUT: skip finished trials, resume the others")
    parser.add_argument("--chunk-frames", type=positive_int, default=None, metavar="K",
                        help="frames per register task (default 4)")


class _Progress:
    """A rich display on stderr: one bar per trial and one for the whole batch (frames)."""

    def __init__(self) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
        )

        from fluorotrack.cli._common import console

        self.bar = Progress(TextColumn("{task.description}"), BarColumn(),
                            MofNCompleteColumn(), TextColumn("{task.fields[state]}"),
                            TimeElapsedColumn(), console=console, transient=False)
        self.tasks: dict[str, Any] = {}
        self.overall: Any = None

    def start(self, totals: dict[str, int | None]) -> None:
        known = [t for t in totals.values() if t is not None]
        self.overall = self.bar.add_task("[bold]batch", total=sum(known) if known else None,
                                         state=f"0/{len(totals)} trials")
        for name, total in totals.items():
            self.tasks[name] = self.bar.add_task(f"  {name}", total=total, state="")
        self.bar.start()

    def advance(self, trial: str, frames: int) -> None:
        if trial in self.tasks:
            self.bar.advance(self.tasks[trial], frames)
            self.bar.advance(self.overall, frames)

    def finish(self, trial: str, state: str, ended: int, total: int) -> None:
        if trial in self.tasks:
            self.bar.update(self.tasks[trial], state=state)
            self.bar.update(self.overall, state=f"{ended}/{total} trials")

    def stop(self) -> None:
        self.bar.stop()


def _reporter() -> Any:
    from fluorotrack.cli._common import info
    from fluorotrack.pipeline.batch import BatchReporter

    class ConsoleBatchReporter(BatchReporter):
        def __init__(self) -> None:
            self.display: _Progress | None = None
            self.ended = 0
            self.total = 0

        def message(self, text: str) -> None:
            info(text)

        def batch_started(self, run: Any, totals: dict[str, int | None]) -> None:
            self.total = len(totals)
            self.display = _Progress()
            self.display.start(totals)

        def trial_advanced(self, trial: str, frames: int) -> None:
            if self.display is not None:
                self.display.advance(trial, frames)

        def trial_finished(self, outcome: Any) -> None:
            if self.display is None or outcome.status == "skipped":
                info(f"{outcome.trial}: {outcome.status}"
                     + (f" ({outcome.error})" if outcome.error else ""))
                return
            self.ended += 1
            state = "[green]done" if outcome.status == "done" else "[red]failed"
            self.display.finish(outcome.trial, state, self.ended, self.total)

    return ConsoleBatchReporter()


def run(args: argparse.Namespace) -> int:
    """Run the batch, print the summary table; exit 0 when no trial failed, else 2."""
    from rich.table import Table

    from fluorotrack.cli._common import console, emit_json, info
    from fluorotrack.pipeline.batch import CHUNK_FRAMES, BatchOptions, run_batch

    options = BatchOptions(scheduler=args.scheduler, workers=args.workers, resume=args.resume,
                           chunk_frames=args.chunk_frames or CHUNK_FRAMES)
    reporter = _reporter()
    try:
        batch = run_batch(args.manifest, args.output, options, reporter=reporter)
    finally:
        if reporter.display is not None:
            reporter.display.stop()
    table = Table(title="batch", show_edge=False)
    for col in ("trial", "command", "status", "frames", "failed", "seconds", "error"):
        table.add_column(col, justify="right" if col in ("frames", "failed", "seconds")
                         else "left", overflow="fold")
    for o in batch.outcomes:
        table.add_row(o.trial, o.command, o.status, "" if o.frames is None else str(o.frames),
                      "" if o.failed is None else str(o.failed), f"{o.seconds:.1f}",
                      o.error or "")
    console.print(table)
    info(f"{batch.count('done')} done, {batch.count('failed')} failed, "
         f"{batch.count('skipped')} skipped in {batch.seconds:.1f} s -> {batch.output}")
    if args.json:
        emit_json(batch.to_json())
    return 2 if batch.count("failed") else 0
