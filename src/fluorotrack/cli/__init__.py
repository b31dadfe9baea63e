"""The ``fluorotrack`` command line.

Each sub-command lives in its own module of this package and exposes ``NAME``, ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``. :data:`COMMANDS` lists the modules of
commands that work; ``fluorotrack --help`` shows exactly those.

The error policy (``docs/reliability.md``) lives in :func:`main`: an expected failure (bad
input, an operating-system error such as a missing, unreadable or unwritable file, a run
stopped by Ctrl-C or SIGTERM) prints one line naming the file and the cause and exits with
status 2; with ``--json`` it also prints ``{"error": ..., "file": ...}`` on stdout. Any other
exception is a bug: one line and exit status 1, the traceback only with ``--debug``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import re
import signal
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from types import FrameType
from typing import NoReturn

from fluorotrack import __version__
from fluorotrack.errors import FluorotrackError, RunInterrupted

#: Exit status of an expected failure: bad input, an OS error, an interrupted run.
EXIT_FAILURE = 2
#: Exit status of an unexpected exception (a bug): see ``--debug``.
EXIT_BUG = 1

#: Modules (in ``fluorotrack.cli``) of the commands shown by ``--help``, in tour order.
COMMANDS: tuple[str, ...] = (
    "info", "convert", "import_", "mesh", "simulate", "calibrate", "init", "register", "track",
    "evaluate", "report", "export", "view", "batch", "demo",
)


class UsageError(Exception):
    """A command line argparse rejects (raised instead of exiting, so ``--json`` can answer)."""

    def __init__(self, parser: argparse.ArgumentParser, message: str) -> None:
        super().__init__(message)
        self.parser = parser


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise UsageError(self, message)


def build_parser() -> argparse.ArgumentParser:
    """Return the top-level parser with every working sub-command."""
    parser = _Parser(
        prog="fluorotrack",
        description="3D bone kinematics from biplanar X-ray fluoroscopy.",
    )
    parser.add_argument("--version", action="version", version=f"fluorotrack {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name in COMMANDS:
        module = importlib.import_module(f"fluorotrack.cli.{module_name}")
        cmd = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        cmd.add_argument(
            "--json",
            action="store_true",
            help="print one JSON object on stdout (human text goes to stderr); a failure "
            'prints {"error": ..., "file": ...}',
        )
        cmd.add_argument(
            "--debug",
            action="store_true",
            help="show the Python traceback of an unexpected error",
        )
        module.add_arguments(cmd)
        cmd.set_defaults(_run=module.run)
    return parser


def _file_of(message: str) -> str | None:
    """Return the file a ``"path: what is wrong"`` message starts with, if it names one."""
    head = message.split(": ", 1)[0].strip()
    if not head or head == message or " " in head.strip("'\""):
        return None
    looks_like_path = "/" in head or "\\" in head or re.fullmatch(r".+\.[A-Za-z0-9]{1,6}", head)
    return head if looks_like_path or Path(head).exists() else None


def describe_failure(exc: BaseException) -> tuple[str, str | None]:
    """Return ``(one-line message, file or None)`` of an expected failure.

    Parameters
    ----------
    exc : BaseException
        A :class:`~fluorotrack.errors.FluorotrackError`, an :class:`OSError` or a
        :class:`KeyboardInterrupt`.
    """
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted (Ctrl-C)", None
    if isinstance(exc, OSError) and not isinstance(exc, FluorotrackError):
        cause = exc.strerror or str(exc) or type(exc).__name__
        if exc.filename is None:
            return " ".join(cause.split()), None
        file = os.fsdecode(exc.filename)
        if exc.filename2 is not None:
            return f"{file} -> {os.fsdecode(exc.filename2)}: {cause}", file
        return f"{file}: {cause}", file
    message = " ".join(str(exc).split()) or type(exc).__name__
    file = getattr(exc, "file", None) or _file_of(message)
    return message, file


@contextmanager
def _signals_interrupt() -> Iterator[None]:
    """Turn SIGTERM and SIGHUP into :class:`RunInterrupted` while a command runs."""
    def handler(signum: int, frame: FrameType | None) -> None:
        raise RunInterrupted(f"interrupted by {signal.Signals(signum).name}")

    previous = {}
    try:
        for sig in (signal.SIGTERM, getattr(signal, "SIGHUP", None)):
            if sig is not None:
                previous[sig] = signal.signal(sig, handler)
    except ValueError:  # not the main thread: leave the signals alone
        pass
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def _report(args: argparse.Namespace, message: str, file: str | None,
            extra: dict[str, object] | None = None) -> None:
    sys.stderr.write(f"fluorotrack {args.command}: error: {message}\n")
    sys.stderr.flush()
    if getattr(args, "json", False):
        doc: dict[str, object] = {"error": message, "file": file, **(extra or {})}
        try:
            sys.stdout.write(json.dumps(doc) + "\n")
            sys.stdout.flush()
        except OSError:  # stdout itself is gone (a closed pipe)
            pass


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit status (0, 2 for a failure, 1 for a bug)."""
    parser = build_parser()
    words = list(sys.argv[1:] if argv is None else argv)
    try:
        args = parser.parse_args(words)
    except UsageError as exc:
        exc.parser.print_usage(sys.stderr)
        message = " ".join(str(exc).split())
        sys.stderr.write(f"{exc.parser.prog}: error: {message}\n")
        if "--json" in words:
            sys.stdout.write(json.dumps({"error": message, "file": None}) + "\n")
            sys.stdout.flush()
        return EXIT_FAILURE
    if getattr(args, "_run", None) is None:
        parser.print_help(sys.stderr)
        return EXIT_FAILURE
    try:
        with _signals_interrupt():
            return int(args._run(args) or 0)
    except (KeyboardInterrupt, RunInterrupted) as exc:
        message, file = describe_failure(exc)
        _report(args, message, file, {"interrupted": True})
        return EXIT_FAILURE
    except (FluorotrackError, OSError) as exc:
        message, file = describe_failure(exc)
        _report(args, message, file)
        return EXIT_FAILURE
    except Exception as exc:
        if getattr(args, "debug", False):
            raise
        cause = " ".join(str(exc).split())
        message = (f"unexpected {type(exc).__name__}{': ' + cause if cause else ''} "
                   "(a bug; run again with --debug for the traceback)")
        _report(args, message, None, {"bug": True})
        return EXIT_BUG


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
