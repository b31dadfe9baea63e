"""The ``fluorotrack`` command line.

Each sub-command lives in its own module of this package and exposes ``NAME``, ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``. :data:`COMMANDS` lists the modules of
commands that work; ``fluorotrack --help`` shows exactly those.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from fluorotrack import __version__
from fluorotrack.errors import FluorotrackError

#: Modules (in ``fluorotrack.cli``) of the commands shown by ``--help``, in tour order.
COMMANDS: tuple[str, ...] = (
    "info", "convert", "mesh", "simulate", "calibrate", "register", "track", "evaluate", "report",
    "demo",
)


def build_parser() -> argparse.ArgumentParser:
    """Return the top-level parser with every working sub-command."""
    parser = argparse.ArgumentParser(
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
            help="print one JSON object on stdout (human text goes to stderr)",
        )
        module.add_arguments(cmd)
        cmd.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "_run", None) is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args._run(args) or 0)
    except FluorotrackError as exc:
        message = " ".join(str(exc).split())
        sys.stderr.write(f"fluorotrack {args.command}: error: {message}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write(f"fluorotrack {args.command}: interrupted\n")
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
