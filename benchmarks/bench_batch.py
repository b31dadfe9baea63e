"""Batch benchmark: trials per hour, tracked one by one (the baseline) and by ``fluorotrack batch``.

Both sides run in the same run on the same trials, copies of ``examples/tiny-trial`` (one
ellipsoid, two 80 x 64 views, three frames), each tracked whole:

- ``sequential``: ``fluorotrack track TRIAL -o OUT`` run for each trial after the other, as
  users run them today (each a fresh process: start-up and numba compilation included);
- ``batch``: one ``fluorotrack batch MANIFEST -o OUT`` on a local Dask cluster of
  ``--workers`` processes (default: one per core), its start-up included.

Figures: wall seconds and trials per hour of each, the ratio batch / sequential, and whether
every trial's poses.csv is byte-identical between the two. On a machine whose cores other
work shares the figures move with that load; compare the two sides of one run only.
``--smoke``: 1 trial of 1 frame (its figures mean nothing).

Run: ``python benchmarks/bench_batch.py [--smoke] [--trials N] [--workers N]`` (table on
stderr, JSON on stdout) or ``python -m benchmarks batch``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "tiny-trial"
CLI = "import sys; from fluorotrack.cli import main; sys.exit(main(sys.argv[1:]))"


def _fluorotrack(*args: str) -> float:
    """Run one fluorotrack command; return its wall seconds."""
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", CLI, *map(str, args)],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"fluorotrack {' '.join(map(str, args))} failed: "
                           f"{proc.stderr.strip()[-2000:]}")
    return time.perf_counter() - start


def main(argv: list[str] | None = None) -> dict:
    """Run the benchmark; return its figures."""
    parser = argparse.ArgumentParser(prog="bench_batch", description=__doc__)
    parser.add_argument("--smoke", action="store_true", help="1 one-frame trial; meaningless")
    parser.add_argument("--trials", type=int, default=4, help="trials tracked by each side")
    parser.add_argument("--frames", default=None, metavar="A:B",
                        help="frames of each trial (default: all three)")
    parser.add_argument("--workers", type=int, default=None,
                        help="workers of the batch's local cluster (default: one per core)")
    args = parser.parse_args(argv)
    n, frames = (1, "0:1") if args.smoke else (args.trials, args.frames)
    with tempfile.TemporaryDirectory(prefix="bench-batch-") as tmp:
        root = Path(tmp)
        names = [f"trial{i:02d}" for i in range(n)]
        for name in names:
            shutil.copytree(EXAMPLE, root / "trials" / name)
        extra = ["--frames", frames] if frames else []
        sequential = 0.0
        for name in names:
            sequential += _fluorotrack("track", root / "trials" / name, "-o",
                                       root / "sequential" / name, *extra)
        manifest = root / "trials" / "manifest.csv"
        manifest.write_text("trial,command,frames\n"
                            + "".join(f"{name},track,{frames or ''}\n" for name in names))
        workers = ["--workers", str(args.workers)] if args.workers else []
        batch = _fluorotrack("batch", manifest, "-o", root / "batch", *workers)
        summary = json.loads((root / "batch" / "batch.json").read_text())
        identical = all(
            (root / "sequential" / name / "poses.csv").read_bytes()
            == (root / "batch" / name / "poses.csv").read_bytes() for name in names)
    results = {
        "trials": n,
        "frames_per_trial": frames or "all",
        "sequential_s": sequential,
        "batch_s": batch,
        "sequential_trials_per_hour": 3600.0 * n / sequential,
        "batch_trials_per_hour": 3600.0 * n / batch,
        "speedup_batch_over_sequential": sequential / batch,
        "batch_done": sum(t["status"] == "done" for t in summary["trials"]),
        "poses_identical": identical,
    }
    print(f"{n} trials: sequential {sequential:.1f} s "
          f"({results['sequential_trials_per_hour']:.0f} trials/h), batch {batch:.1f} s "
          f"({results['batch_trials_per_hour']:.0f} trials/h), "
          f"x{results['speedup_batch_over_sequential']:.2f}; "
          f"poses identical: {identical}", file=sys.stderr)
    return results


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1:]), indent=2, default=float))
