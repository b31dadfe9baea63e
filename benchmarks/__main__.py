"""Run every benchmark, print one table, write ``benchmarks/results.json``.

Each ``bench_*.py`` module in this folder exposes ``main(argv) -> dict``; every timing it
returns comes with a baseline measured in the same run (see each module). ``--smoke``
passes ``--smoke`` to every benchmark: tiny sizes, used by the test suite to keep the
benchmarks runnable; its figures mean nothing. A plain run uses :data:`DEFAULT_ARGS` (about
10 minutes on 2 cores); ``--full`` runs each benchmark at its own sizes; ``--args NAME=ARGS``
sets one benchmark's arguments. What each benchmark ran with is recorded (``argv``).
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib
import json
import os
import platform
import resource
import shlex
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

#: Sizes of a default (not ``--full``) run, chosen so that the whole suite takes about
#: 10 minutes on 2 cores: registration timed on 2 frames per trial at 1344 x 1104 px,
#: tracking on the dynamic trial at 672 x 552 px (the demo's size). ``--args`` replaces them.
DEFAULT_ARGS: dict[str, list[str]] = {
    "register": ["--frames", "2"],
    "track": ["--binning", "4", "--skip-fast"],
    # capture range: one frame per trial at 336 x 276 px (a full run is hours on 2 cores)
    "capture": ["--binning", "8", "--frames", "1"],
}


def _machine() -> dict:
    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
    }


def _flatten(prefix: str, obj, out: dict) -> None:
    if isinstance(obj, dict):
        for key, value in obj.items():
            _flatten(f"{prefix}.{key}" if prefix else str(key), value, out)
    elif isinstance(obj, int | float | str | bool) or obj is None:
        out[prefix] = obj


def main(argv: list[str] | None = None) -> int:
    """Run the benchmarks named on the command line (default: all)."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__)
    parser.add_argument("names", nargs="*", help="benchmarks to run (e.g. simulate register)")
    parser.add_argument("--smoke", action="store_true", help="tiny sizes, for the test suite")
    parser.add_argument("-o", "--output", type=Path, default=None,
                        help="results file (default benchmarks/results.json; smoke: none)")
    parser.add_argument("--full", action="store_true",
                        help="each benchmark at its own full sizes (much longer than 10 "
                        "minutes) instead of the runner's defaults")
    parser.add_argument("--args", action="append", default=[], metavar="NAME=ARGS",
                        help="extra arguments for one benchmark, e.g. 'track=--binning 4' "
                        "(repeatable; recorded in the results)")
    args = parser.parse_args(argv)
    extra: dict[str, list[str]] = {} if (args.smoke or args.full) else {
        k: list(v) for k, v in DEFAULT_ARGS.items() if (HERE / f"bench_{k}.py").is_file()}
    given: set[str] = set()
    for item in args.args:
        name, sep, rest = item.partition("=")
        if not sep or not name:
            parser.error(f"--args: expected NAME=ARGS, got {item!r}")
        if name not in given:
            extra[name] = []
            given.add(name)
        extra[name].extend(shlex.split(rest))
    available = sorted(p.stem[len("bench_"):] for p in HERE.glob("bench_*.py"))
    names = args.names or available
    unknown = [n for n in [*names, *extra] if n not in available]
    if unknown:
        print(f"python -m benchmarks: error: unknown benchmark(s) {unknown}; "
              f"available: {available}", file=sys.stderr)
        return 2
    results: dict = {
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "machine": _machine(),
        "command": " ".join(["python -m benchmarks", *map(shlex.quote, argv or sys.argv[1:])]),
        "smoke": args.smoke,
        "load_average_start": list(os.getloadavg()),
        "benchmarks": {},
    }
    t_all = time.perf_counter()
    for name in names:
        module = importlib.import_module(f"benchmarks.bench_{name}")
        print(f"== {name} ==", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        sub_argv = (["--smoke"] if args.smoke else []) + extra.get(name, [])
        res = module.main(sub_argv)
        results["benchmarks"][name] = {"wall_s": time.perf_counter() - t0, **(res or {})}
        if extra.get(name):
            results["benchmarks"][name]["argv"] = " ".join(sub_argv)
    results["peak_memory_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    results["wall_s"] = time.perf_counter() - t_all
    # other work on the machine slows every timing alike; said here, not corrected for
    results["load_average_end"] = list(os.getloadavg())
    flat: dict = {}
    _flatten("", results["benchmarks"], flat)
    width = max((len(k) for k in flat), default=10)
    print(f"{'figure':<{width}}  value")
    for key, value in flat.items():
        shown = f"{value:.4g}" if isinstance(value, float) else str(value)
        print(f"{key:<{width}}  {shown}")
    print(f"{'peak_memory_mb':<{width}}  {results['peak_memory_mb']:.1f}")
    output = args.output or (None if args.smoke else HERE / "results.json")
    if output is not None:
        output.write_text(json.dumps(results, indent=2) + "\n")
        print(f"wrote {output}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
