"""How a pipeline function tells its caller what it is doing, without printing itself.

A pipeline function takes a ``reporter`` (default :class:`Reporter`, which is silent) and calls
:meth:`Reporter.message` for one-line notes and :meth:`Reporter.progress` around loops. The
command line passes one that prints on stderr (:class:`fluorotrack.cli._common.ConsoleReporter`);
a program passes its own or none.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

#: ``advance(n=1, **fields)``: moves a progress bar by ``n`` steps.
Advance = Callable[..., None]


class Reporter:
    """Receives the messages and progress of pipeline functions; this base class drops them."""

    def message(self, text: str) -> None:
        """One line for the user (may hold rich markup such as ``[yellow]note:[/]``)."""

    @contextmanager
    def progress(self, description: str, total: int | None, *,
                 unit: str = "frames") -> Iterator[Advance]:
        """Yield ``advance(n=1, **fields)`` for a loop of ``total`` steps named ``description``."""

        def advance(n: int = 1, **fields: Any) -> None:
            return None

        yield advance


#: The silent reporter, the default of every pipeline function.
SILENT = Reporter()
