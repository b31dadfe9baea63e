"""Helpers shared by the commands: JSON output, progress bars, stderr messages."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from fluorotrack.io._files import dumps_json
from fluorotrack.pipeline.progress import Reporter

#: Human-readable output: always stderr, so that ``--json`` keeps stdout clean.
console = Console(stderr=True, highlight=False)


def positive_int(text: str) -> int:
    """Parse an integer of at least 1 (an argparse ``type``)."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError("must be at least 1")
    return value


def emit_json(obj: Any) -> None:
    """Print ``obj`` as one valid JSON object on stdout (NaN and infinities as ``null``)."""
    sys.stdout.write(dumps_json(obj) + "\n")
    sys.stdout.flush()


def info(message: str) -> None:
    """Print a human message on stderr."""
    console.print(message)


@contextmanager
def progress(description: str, total: int | None, *, unit: str = "frames") -> Iterator[Any]:
    """Yield a function ``advance(n=1, **fields)`` that moves a rich progress bar on stderr.

    The bar shows the count, the rate in ``unit``/s and the ETA. On a terminal it is redrawn
    live; when stderr is not a terminal, rich prints only the bar's final state once.
    """
    columns = [
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TaskProgressColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
    ]
    with Progress(*columns, console=console, transient=False) as bar:
        task = bar.add_task(description, total=total, rate="")

        def advance(n: int = 1, **fields: Any) -> None:
            bar.advance(task, n)
            speed = bar.tasks[0].finished_speed or bar.tasks[0].speed
            rate = f"{speed:.2f} {unit}/s" if speed else ""
            bar.update(task, rate=rate, **fields)

        yield advance


class ConsoleReporter(Reporter):
    """A :class:`~fluorotrack.pipeline.progress.Reporter` printing on stderr (:func:`info`)."""

    def message(self, text: str) -> None:
        """Print ``text`` with :func:`info`."""
        info(text)

    def progress(self, description: str, total: int | None, *, unit: str = "frames"):
        """Return the rich progress bar of :func:`progress`."""
        return progress(description, total, unit=unit)
