"""The demo's step cache: steps run in order, finished ones recorded and re-used.

A :class:`Step` is a name, a title, an action ``() -> (data, outputs)``, the settings its
result depends on and the steps it needs. :func:`run_steps` runs them in order and records
each finished step in a :class:`StepStore` (``DIR/steps.json``, format
:data:`STEPS_FORMAT`): per step, a key (SHA-256 of the step's name, settings, the keys of the
steps it needs, the fluorotrack version and a hash of the package's sources), its outputs, its
seconds and its data. A step whose key matches and whose outputs exist is not run again; a
changed setting or changed code re-runs that step and everything after it. A step that
raises is reported and only the steps that need it are skipped.
"""

from __future__ import annotations

import datetime as dt
import functools
import hashlib
import json
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import fluorotrack
from fluorotrack.errors import FluorotrackError
from fluorotrack.io._files import atomic_write_text, json_safe

#: Format string of ``steps.json``.
STEPS_FORMAT = "fluorotrack-demo-steps/1"


class StepUnavailable(FluorotrackError):
    """The command a step needs does not exist in this version."""


@dataclass
class StepOutcome:
    """What happened to one step.

    Attributes
    ----------
    name : str
    status : str
        ``done`` (ran now), ``reused`` (finished before, same key), ``unavailable`` (its
        command is not in this version), ``failed`` (raised or exited non-zero) or
        ``skipped`` (a step it needs did not finish).
    seconds : float
        Wall time of the run (for ``reused``: of the original run).
    cpu_seconds : float
        CPU time of this process (all threads) during the run: on a machine shared with
        other work this, divided by the cores, estimates the wall time on an idle machine.
    message : str
    data : dict
        The step's summary (JSON-able).
    outputs : list of str
        Files and folders it wrote.
    """

    name: str
    status: str
    seconds: float = 0.0
    message: str = ""
    data: dict[str, Any] = field(default_factory=dict)
    outputs: list[str] = field(default_factory=list)
    cpu_seconds: float = 0.0

    @property
    def ok(self) -> bool:
        """True when the step's outputs are there to use (``done`` or ``reused``)."""
        return self.status in ("done", "reused")


class StepStore:
    """The per-step done record, ``DIR/steps.json``.

    Parameters
    ----------
    path : Path
        The JSON file (read when it exists, rewritten atomically after every step).
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.records: dict[str, dict[str, Any]] = {}
        if self.path.is_file():
            try:
                doc = json.loads(self.path.read_text(encoding="utf-8"))
            except (OSError, json.JSONDecodeError):
                doc = {}
            if isinstance(doc, dict) and doc.get("format") == STEPS_FORMAT:
                self.records = dict(doc.get("steps") or {})

    def finished(self, name: str, key: str) -> dict[str, Any] | None:
        """Return the record of ``name`` when it finished with ``key`` and its outputs exist."""
        rec = self.records.get(name)
        if not rec or rec.get("key") != key:
            return None
        if not all(Path(p).exists() for p in rec.get("outputs", [])):
            return None
        return rec

    def save(self, name: str, key: str, outcome: StepOutcome) -> None:
        """Record ``outcome`` as the finished run of ``name`` with ``key``."""
        self.records[name] = {
            "key": key,
            "finished": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
            "seconds": outcome.seconds,
            "cpu_seconds": outcome.cpu_seconds,
            "outputs": outcome.outputs,
            "data": outcome.data,
        }
        self._write()

    def forget(self, name: str) -> None:
        """Drop the record of ``name`` (its outputs are about to be rewritten)."""
        if self.records.pop(name, None) is not None:
            self._write()

    def _write(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        doc = {"format": STEPS_FORMAT, "steps": self.records}
        atomic_write_text(self.path, json.dumps(json_safe(doc), indent=2) + "\n")


def _where(exc: BaseException) -> str:
    """Return ``module:line`` of the innermost fluorotrack frame of an exception."""
    import traceback

    frames = [f for f in traceback.extract_tb(exc.__traceback__) if "fluorotrack" in f.filename]
    if not frames:
        return "?"
    f = frames[-1]
    return f"{Path(f.filename).name}:{f.lineno}"


@functools.cache
def code_hash() -> str:
    """Return a SHA-256 (16 hex digits) of the fluorotrack package's Python sources.

    Part of every step key: results computed by other code are not re-used. Every module
    of the package counts (the demo runs them all), through
    :func:`fluorotrack.io._files.source_hash`.
    """
    from fluorotrack.io._files import source_hash

    root = Path(fluorotrack.__file__).resolve().parent
    modules = [".".join(("fluorotrack", *p.relative_to(root).with_suffix("").parts))
               for p in sorted(root.rglob("*.py"))]
    return source_hash(*(m.removesuffix(".__init__") for m in modules))


def step_key(name: str, settings: dict[str, Any], upstream: list[str]) -> str:
    """Return the key of a step: SHA-256 of its name, settings, needed keys and the code."""
    doc = {"step": name, "settings": settings, "upstream": upstream,
           "version": fluorotrack.__version__, "code": code_hash()}
    return hashlib.sha256(json.dumps(json_safe(doc), sort_keys=True).encode()).hexdigest()[:16]


@dataclass
class Step:
    """One step of the pipeline.

    Attributes
    ----------
    name : str
    title : str
        What it does, for the screen.
    action : callable
        ``action() -> (data: dict, outputs: list of Path)``; raises StepUnavailable or any
        FluorotrackError.
    settings : dict
        What its result depends on (besides the steps it needs).
    needs : list of str
        Names of the steps whose outputs it reads.
    clean : list of Path
        Outputs removed before it runs (so that a re-run starts from nothing).
    """

    name: str
    title: str
    action: Callable[[], tuple[dict[str, Any], list[Path]]]
    settings: dict[str, Any] = field(default_factory=dict)
    needs: list[str] = field(default_factory=list)
    clean: list[Path] = field(default_factory=list)


def run_steps(
    steps: list[Step],
    store: StepStore,
    *,
    force: bool = False,
    log: Callable[[str], None] = print,
) -> dict[str, StepOutcome]:
    """Run ``steps`` in order, re-using finished ones; return the outcome of each.

    A step is skipped when one it needs did not finish, re-used when ``store`` holds a
    finished run with the same key (unless ``force``), otherwise run. Errors of one step
    (a :class:`~fluorotrack.errors.FluorotrackError` or any exception) are reported and the
    other steps go on.
    """
    outcomes: dict[str, StepOutcome] = {}
    keys: dict[str, str] = {}
    for i, step in enumerate(steps, 1):
        head = f"[{i}/{len(steps)}] {step.name}"
        missing = [n for n in step.needs if n not in outcomes or not outcomes[n].ok]
        if missing:
            outcomes[step.name] = StepOutcome(step.name, "skipped",
                                              message=f"needs {', '.join(missing)}")
            log(f"{head}: skipped (needs {', '.join(missing)})")
            continue
        key = step_key(step.name, step.settings, [keys[n] for n in step.needs])
        keys[step.name] = key
        rec = None if force else store.finished(step.name, key)
        if rec is not None:
            outcomes[step.name] = StepOutcome(
                step.name, "reused", seconds=float(rec.get("seconds", 0.0)),
                cpu_seconds=float(rec.get("cpu_seconds", 0.0)),
                message=f"finished {rec.get('finished', '?')}", data=rec.get("data", {}),
                outputs=list(rec.get("outputs", [])))
            log(f"{head}: reused (finished {rec.get('finished', '?')} in "
                f"{float(rec.get('seconds', 0.0)):.1f} s, same settings)")
            continue
        log(f"{head}: {step.title}")
        store.forget(step.name)
        for path in step.clean:
            if path.is_dir():
                shutil.rmtree(path)
            elif path.exists():
                path.unlink()
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            data, outputs = step.action()
        except StepUnavailable as exc:
            outcomes[step.name] = StepOutcome(step.name, "unavailable", message=str(exc))
            log(f"{head}: {exc}; continuing without it")
            continue
        except FluorotrackError as exc:
            outcomes[step.name] = StepOutcome(step.name, "failed",
                                              seconds=time.perf_counter() - t0,
                                              message=" ".join(str(exc).split()))
            log(f"{head}: FAILED: {outcomes[step.name].message}")
            continue
        except Exception as exc:  # noqa: BLE001 - one broken step must not stop the demo
            first = (str(exc).strip().splitlines() or [""])[0][:200]
            outcomes[step.name] = StepOutcome(step.name, "failed",
                                              seconds=time.perf_counter() - t0,
                                              message=f"{type(exc).__name__}: {first} "
                                              f"(in {_where(exc)})")
            log(f"{head}: FAILED: {outcomes[step.name].message}")
            continue
        outcome = StepOutcome(step.name, "done", seconds=time.perf_counter() - t0,
                              data=json_safe(data), outputs=[str(p) for p in outputs],
                              cpu_seconds=time.process_time() - c0)
        outcomes[step.name] = outcome
        store.save(step.name, key, outcome)
        log(f"{head}: done in {outcome.seconds:.1f} s")
    return outcomes
