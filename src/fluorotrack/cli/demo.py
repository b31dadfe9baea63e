"""``fluorotrack demo``: the whole pipeline on the real CT, with the paper's tables."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from fluorotrack.pipeline.demo import DemoSettings

NAME = "demo"
HELP = ("run the whole pipeline on the real CT (fetch, mesh, simulate, calibrate, register, "
        "track, evaluate, report) and print the paper-style tables")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments."""
    from fluorotrack.pipeline.demo import DemoSettings

    d = DemoSettings()
    parser.add_argument("-o", "--output", type=Path, default=Path("demo-output"),
                        help="output folder (default: demo-output); finished steps in it "
                        "are re-used")
    parser.add_argument("--binning", type=int, default=None, choices=(1, 2, 4, 8),
                        help=f"detector binning of the simulated views (default {d.binning}: "
                        "fits the 15-minute budget on 2 cores)")
    parser.add_argument("--frames", type=int, default=None, metavar="N",
                        help=f"frames of the dynamic trial (default {d.dynamic_frames})")
    parser.add_argument("--static-frames", type=int, default=None, metavar="N",
                        help=f"positions of the static trials (default {d.static_frames})")
    parser.add_argument("--seed", type=int, default=None, help="seed of the simulations")
    parser.add_argument("--quick", action="store_true",
                        help="smoke setting: binning 8, 1 static position, 3 dynamic frames "
                        "(checks that every step runs; its figures mean nothing)")
    parser.add_argument("--force", action="store_true",
                        help="run every step again, even those finished before")


def settings_from_args(args: argparse.Namespace) -> DemoSettings:
    """Return the :class:`~fluorotrack.pipeline.demo.DemoSettings` the arguments ask for."""
    from dataclasses import replace

    from fluorotrack.pipeline.demo import QUICK, DemoSettings

    settings: DemoSettings = QUICK if args.quick else DemoSettings()
    changes = {}
    if args.binning is not None:
        changes["binning"] = args.binning
    if args.frames is not None:
        changes["dynamic_frames"] = args.frames
    if args.static_frames is not None:
        changes["static_frames"] = changes["single_frames"] = args.static_frames
    if args.seed is not None:
        changes["seed"] = args.seed
    return replace(settings, **changes) if changes else settings


def run(args: argparse.Namespace) -> int:
    """Run the command."""
    from rich.markdown import Markdown
    from rich.table import Table

    from fluorotrack.cli._common import ConsoleReporter, console, emit_json, info
    from fluorotrack.pipeline.demo import run_demo
    from fluorotrack.pipeline.demo_index import summary_lines, timing_rows
    from fluorotrack.pipeline.demo_steps import BUDGET_S, TRIALS

    settings = settings_from_args(args)
    info(f"[bold]fluorotrack demo[/] into {args.output.resolve()}")
    info(f"sizes: {settings.describe()}")
    info(f"(chosen to finish within {BUDGET_S // 60} minutes on 2 cores; --quick for a smoke "
         "run, --binning/--frames for other sizes)")
    run_ = run_demo(args.output, settings, force=args.force,
                    log=lambda line: info(f"[cyan]demo[/] {line}"), reporter=ConsoleReporter())
    titles = {"static": "spine4-static (articulated) vs Ito et al. (2015) Table 1",
              "single": "single-L1 (unarticulated) vs Ito et al. (2015) Table 1",
              "dynamic": "spine4-dynamic (tracked) vs Ito et al. (2015) Table 2"}
    for role, md in run_.tables.items():
        console.rule(titles.get(role, TRIALS[role]))
        console.print(Markdown(md))
    grid = Table(title="steps", show_edge=False)
    for col in ("step", "status", "wall s", "CPU s", "note"):
        grid.add_column(col, justify="right" if col.endswith(" s") else "left")
    for row in timing_rows(run_):
        grid.add_row(*row)
    console.print(grid)
    lines = summary_lines(run_)
    if lines:
        console.rule("summary")
        console.print(Markdown("\n".join(lines)))
    total = sum(o.seconds for o in run_.outcomes.values())
    cpu = sum(o.cpu_seconds for o in run_.outcomes.values())
    reused = sum(o.status == "reused" for o in run_.outcomes.values())
    info(f"this run: {run_.seconds:.0f} s ({reused} step(s) re-used from an earlier run); "
         f"all steps together: {total:.0f} s wall, {cpu:.0f} s CPU (budget {BUDGET_S} s "
         f"on {os.cpu_count()} core(s))")
    missing = [n for n, o in run_.outcomes.items() if not o.ok]
    if missing:
        info(f"[yellow]not done:[/] {', '.join(missing)} (see the steps table)")
    info(f"results: {run_.index}")
    if args.json:
        emit_json(run_.to_json())
    failed = [n for n, o in run_.outcomes.items() if o.status == "failed"]
    return 1 if failed else 0
