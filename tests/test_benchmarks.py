"""Smoke test of the benchmark suite: ``python -m benchmarks --smoke`` runs every benchmark.

The figures of a smoke run mean nothing (tiny sizes); the test checks that every
``benchmarks/bench_*.py`` still runs through the runner's interface (``main(argv) -> dict``
accepting ``--smoke``), that the table is printed and the results file holds each benchmark.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCHES = sorted(p.stem[len("bench_"):] for p in (ROOT / "benchmarks").glob("bench_*.py"))


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_smoke_benchmarks_run_and_write_results(tmp_path: Path, real_ct) -> None:
    out = tmp_path / "results.json"
    env = dict(os.environ, PYTHONWARNINGS="error")
    proc = subprocess.run(
        [sys.executable, "-m", "benchmarks", "--smoke", "-o", str(out)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=230,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-4000:]
    doc = json.loads(out.read_text())
    assert doc["smoke"] is True
    assert sorted(doc["benchmarks"]) == BENCHES
    for name in BENCHES:
        entry = doc["benchmarks"][name]
        assert entry["wall_s"] > 0
        assert len(entry) > 1, f"{name}: main() returned no figures"
    assert doc["peak_memory_mb"] > 0
    lines = proc.stdout.splitlines()
    assert lines[0].split() == ["figure", "value"]
    assert any(line.startswith("peak_memory_mb") for line in lines)
    for name in BENCHES:
        assert any(line.startswith(f"{name}.") for line in lines), name


def test_runner_rejects_unknown_benchmark() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "benchmarks", "--smoke", "no-such-bench"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "unknown benchmark" in proc.stderr


def test_every_benchmark_exposes_main() -> None:
    import importlib

    assert BENCHES, "benchmarks/ holds no bench_*.py"
    sys.path.insert(0, str(ROOT))
    try:
        for name in BENCHES:
            module = importlib.import_module(f"benchmarks.bench_{name}")
            assert callable(getattr(module, "main", None)), name
    finally:
        sys.path.remove(str(ROOT))
