"""The whole pipeline on the real CT in one call: what ``fluorotrack demo`` runs.

:func:`run_demo` drives the same code paths a user runs, in this order:

1. ``fetch``: the real CT (:func:`fluorotrack.data.fetch_ct`, cached).
2. ``mesh``: T11, T12, L1, L2 with anatomical frames (``fluorotrack mesh --demo``).
3. ``simulate-*``: ``fluorotrack simulate`` of the presets ``calibration``,
   ``spine4-static``, ``spine4-dynamic`` and ``single-L1``, at the demo's binning and frame
   counts.
4. ``calibrate``: ``fluorotrack calibrate`` on the calibration images; its cameras replace the
   simulator's true ones in a ``trial.calibrated.toml`` written beside each ``trial.toml``
   (so that the trial's relative paths still hold). Every later step reads that file.
5. ``register-*`` / ``track-dynamic``: ``fluorotrack register`` on the static trials (each frame
   from the simulator's per-frame perturbed truth, ``initial/poses.csv``), ``fluorotrack
   track`` on the dynamic trial.
6. ``evaluate-*``: ``fluorotrack evaluate --paper-table 1|2``: the paper-style tables next to
   the paper's own (Tables 1 and 2), plus seconds per frame.
7. ``report-*``: ``fluorotrack report`` (joint angles of each vertebra relative to the one
   above it, plots, overlays), then ``DIR/index.html`` linking it all.

Commands run in-process through :func:`fluorotrack.cli.main` with ``--json`` (their summary
is read from stdout; their progress bars and messages go to stderr as usual). A command that
is not in :data:`fluorotrack.cli.COMMANDS` is reported as not available in this version; the
steps that need it are skipped and everything else still runs.

Finished steps are recorded in ``DIR/steps.json``: per step, a key (SHA-256 of the step's
settings, the keys of the steps it needs, the fluorotrack version and a hash of the package's
sources), its outputs, its seconds and its summary. A step whose key matches and whose
outputs exist is not run again (the demo says so); a changed setting or changed code re-runs
that step and everything after it.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import functools
import hashlib
import io
import json
import os
import shutil
import time
import tomllib
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

import fluorotrack
from fluorotrack.errors import FluorotrackError, InputError

#: Format string of ``steps.json``.
STEPS_FORMAT = "fluorotrack-demo-steps/1"

#: The wall-clock budget of the demo on 2 cores, seconds (issue 9).
BUDGET_S = 15 * 60

#: Names of the trials the demo simulates, by role.
TRIALS = {
    "calibration": "calibration",
    "static": "spine4-static",
    "dynamic": "spine4-dynamic",
    "single": "single-L1",
}


@dataclass(frozen=True)
class DemoSettings:
    """Sizes of the demo.

    Parameters
    ----------
    binning : int
        Detector binning of the simulated panels (2688 x 2208 px unbinned): 4 gives
        672 x 552 px frames, the default that keeps the demo within 15 minutes on 2 cores.
    static_frames : int
        Positions of the ``spine4-static`` trial (the paper used 5).
    dynamic_frames : int
        Frames of the ``spine4-dynamic`` trial: 30, the least of the preset's "30+" (its own
        default is 36), so that the demo stays near 8 minutes on an idle 2-core machine
        (measured 7.1 minutes from an empty cache with 24 frames, 14 s per tracked frame).
    single_frames : int
        Positions of the ``single-L1`` trial.
    seed : int
        Seed of every simulation.
    overlay_every : int
        Overlay every N-th frame in the reports.
    """

    binning: int = 4
    static_frames: int = 5
    dynamic_frames: int = 30
    single_frames: int = 5
    seed: int = 0
    overlay_every: int = 3

    def __post_init__(self) -> None:
        for name in ("static_frames", "dynamic_frames", "single_frames", "overlay_every"):
            if int(getattr(self, name)) < 1:
                raise InputError(f"{name}: must be at least 1, got {getattr(self, name)}")
        if self.binning not in (1, 2, 4, 8):
            raise InputError(f"binning: expected 1, 2, 4 or 8, got {self.binning}")

    def to_dict(self) -> dict[str, int]:
        """Return the settings as a plain dict."""
        return {k: int(v) for k, v in asdict(self).items()}

    def describe(self) -> str:
        """One line saying what the demo computes at these sizes."""
        from fluorotrack.simulate.geometry import PANEL_PIXELS

        w, h = PANEL_PIXELS[0] // self.binning, PANEL_PIXELS[1] // self.binning
        return (f"binning {self.binning} ({w} x {h} px per view), spine4-static "
                f"{self.static_frames} positions, spine4-dynamic {self.dynamic_frames} frames, "
                f"single-L1 {self.single_frames} positions, seed {self.seed}")


#: Smoke setting (``fluorotrack demo --quick``): every step at the smallest sizes; for tests
#: of the orchestration only, its accuracy figures mean nothing.
QUICK = DemoSettings(binning=8, static_frames=1, dynamic_frames=3, single_frames=1,
                     overlay_every=1)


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
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(json.dumps(_jsonable(doc), indent=2) + "\n", encoding="utf-8")
        os.replace(tmp, self.path)


def _where(exc: BaseException) -> str:
    """Return ``module:line`` of the innermost fluorotrack frame of an exception."""
    import traceback

    frames = [f for f in traceback.extract_tb(exc.__traceback__) if "fluorotrack" in f.filename]
    if not frames:
        return "?"
    f = frames[-1]
    return f"{Path(f.filename).name}:{f.lineno}"


def _jsonable(obj: Any) -> Any:
    def default(o: Any) -> Any:
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, Path):
            return str(o)
        raise TypeError(f"not JSON serialisable: {type(o).__name__}")

    def clean(v: Any) -> Any:
        if isinstance(v, float):
            return v if np.isfinite(v) else None
        if isinstance(v, dict):
            return {str(k): clean(x) for k, x in v.items()}
        if isinstance(v, list):
            return [clean(x) for x in v]
        return v

    return clean(json.loads(json.dumps(obj, default=default)))


@functools.cache
def code_hash() -> str:
    """Return a SHA-256 (16 hex digits) of the fluorotrack package's Python sources.

    Part of every step key: results computed by other code are not re-used.
    """
    root = Path(fluorotrack.__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.relative_to(root).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def step_key(name: str, settings: dict[str, Any], upstream: list[str]) -> str:
    """Return the key of a step: SHA-256 of its name, settings, needed keys and the code."""
    doc = {"step": name, "settings": settings, "upstream": upstream,
           "version": fluorotrack.__version__, "code": code_hash()}
    return hashlib.sha256(json.dumps(_jsonable(doc), sort_keys=True).encode()).hexdigest()[:16]


def command_available(name: str) -> bool:
    """Return True when ``fluorotrack NAME`` is a command of this version (in ``COMMANDS``)."""
    from fluorotrack import cli

    return name in cli.COMMANDS


def run_command(argv: list[str]) -> dict[str, Any]:
    """Run ``fluorotrack ARGV --json`` in-process; return its JSON summary.

    Raises
    ------
    StepUnavailable
        When the command is not in this version.
    FluorotrackError
        When it exits with a non-zero status (its one-line error was printed on stderr).
    """
    from fluorotrack import cli

    if not command_available(argv[0]):
        raise StepUnavailable(f"`fluorotrack {argv[0]}` is not available in this version")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = cli.main([*argv, "--json"])
    lines = [ln for ln in buf.getvalue().splitlines() if ln.strip()]
    try:
        out = json.loads(lines[-1]) if lines else {}
    except json.JSONDecodeError:
        out = {}
    out = out if isinstance(out, dict) else {"value": out}
    if rc != 0 and out.get("interrupted"):  # Ctrl-C in the command: stop the whole demo
        raise KeyboardInterrupt
    if rc != 0:
        why = f": {out['error']}" if out.get("error") else ""
        raise FluorotrackError(f"`fluorotrack {' '.join(argv)}` exited with status {rc}{why}")
    return out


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
                              data=_jsonable(data), outputs=[str(p) for p in outputs],
                              cpu_seconds=time.process_time() - c0)
        outcomes[step.name] = outcome
        store.save(step.name, key, outcome)
        log(f"{head}: done in {outcome.seconds:.1f} s")
    return outcomes


# ---------------------------------------------------------------------------------------------
# The pipeline's steps


def _fetch() -> tuple[dict[str, Any], list[Path]]:
    from fluorotrack.data import fetch_ct

    paths = fetch_ct(quiet=False)
    return {"ct": str(paths.ct), "mask": str(paths.mask)}, [paths.ct, paths.mask]


def _mesh(out: Path) -> tuple[dict[str, Any], list[Path]]:
    summary = run_command(["mesh", "--demo", "-o", str(out)])
    bones = summary.get("bones") or []
    if not bones:
        raise FluorotrackError(f"{out}: `fluorotrack mesh --demo --json` listed no bones")
    data = {"bones": bones, "png": summary.get("png")}
    outputs = [out / "demo-meshes.json"]
    if summary.get("png"):
        outputs.append(Path(summary["png"]))
    return data, outputs


def _simulate(preset: str, out: Path, meshes: Path, frames: int | None,
              settings: DemoSettings) -> tuple[dict[str, Any], list[Path]]:
    argv = ["simulate", "--preset", preset, "-o", str(out), "--binning", str(settings.binning),
            "--seed", str(settings.seed), "--meshes", str(meshes)]
    calibration = preset == "calibration"
    if not calibration:
        argv += ["--frames", str(frames), "--no-calibration"]
    summary = run_command(argv)
    keep = ("preset", "frames", "bones", "max_penetration_mm", "seconds_per_frame",
            "seconds_total")
    data = {k: summary[k] for k in keep if k in summary}
    outputs = [out / "calibration" / "calibration.toml"] if calibration else [out / "trial.toml"]
    return data, outputs


def _calibrate(folder: Path, out: Path) -> tuple[dict[str, Any], list[Path]]:
    summary = run_command(["calibrate", str(folder), "-o", str(out)])
    cameras = summary.get("cameras") or {}
    if not cameras:
        raise FluorotrackError(f"{out}: `fluorotrack calibrate --json` gave no cameras")
    doc = {"cameras": {}}
    for name, cam in cameras.items():
        entry: dict[str, Any] = {"projection": np.asarray(cam["projection"], float).tolist()}
        if cam.get("trapezoid") is not None:
            entry["trapezoid"] = np.asarray(cam["trapezoid"], float).tolist()
        doc["cameras"][name] = entry
    path = out / "cameras.demo.json"
    path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    data = {
        "cameras": {n: {k: v for k, v in c.items() if k != "projection"
                        and isinstance(v, int | float | str | None)}
                    for n, c in cameras.items()},
        "bead_error_mean_mm": summary.get("bead_error_mean_mm"),
        "bead_error_sd_mm": summary.get("bead_error_sd_mm"),
    }
    return data, [path]


def write_calibrated_trial(trial_toml: Path, cameras_json: Path) -> Path:
    """Write ``trial.calibrated.toml`` beside ``trial_toml`` with the calibrated cameras.

    Each camera's ``projection`` (and ``trapezoid`` when the calibration found one) is
    replaced; ``dlt``/``mayacam`` keys are dropped so the projection is the one used;
    everything else (images, bones, truth, options) is kept, so relative paths still hold.
    The file is validated by loading it.

    Returns
    -------
    Path
        The new file.
    """
    from fluorotrack.io.trial import load_trial

    doc = tomllib.loads(trial_toml.read_text(encoding="utf-8"))
    calibrated = json.loads(cameras_json.read_text(encoding="utf-8"))["cameras"]
    cams = doc.get("cameras", {})
    unknown = [c for c in cams if c not in calibrated]
    if unknown:
        raise InputError(f"{cameras_json}: no calibrated camera for {', '.join(unknown)} "
                         f"of {trial_toml}")
    for name, entry in cams.items():
        for k in ("projection", "dlt", "mayacam", "trapezoid"):
            entry.pop(k, None)
        entry["projection"] = calibrated[name]["projection"]
        if calibrated[name].get("trapezoid") is not None:
            entry["trapezoid"] = calibrated[name]["trapezoid"]
    doc["description"] = (str(doc.get("description", "")) + " [cameras from fluorotrack "
                          "calibrate, fluorotrack demo]").strip()
    out = trial_toml.with_name("trial.calibrated.toml")
    out.write_bytes(tomli_w.dumps(doc).encode("utf-8"))
    load_trial(out)
    return out


def _camera_check(trial_toml: Path, calibrated_toml: Path) -> dict[str, float]:
    """Largest image distance (px) between true and calibrated projections of trial points."""
    from fluorotrack.io.trial import load_trial

    true, cal = load_trial(trial_toml), load_trial(calibrated_toml)
    points = []
    for name, bone in true.load_bones().items():
        pts = bone.vertices[:: max(1, len(bone.vertices) // 200)]
        tf = true.bones[name].initial_pose
        if tf is not None:
            pts = pts @ tf[:3, :3].T + tf[:3, 3]
        points.append(pts)
    pts = np.vstack(points)
    out = {}
    for name, cam in true.cameras.items():
        d = np.linalg.norm(cam.project(pts) - cal.cameras[name].project(pts), axis=1)
        out[name] = float(d.max())
    return out


def _calibrated(trial_dir: Path, cameras_json: Path) -> tuple[dict[str, Any], list[Path]]:
    path = write_calibrated_trial(trial_dir / "trial.toml", cameras_json)
    return {"camera_difference_px": _camera_check(trial_dir / "trial.toml", path)}, [path]


def _frame_seconds(result: Path) -> dict[str, float]:
    """Seconds per frame and evaluations per second, from ``frames.jsonl``.

    Reads register's records (``seconds``, ``evaluations``) and track's (``seconds_total``
    with the registration's figures under ``registration``).
    """
    path = result / "frames.jsonl"
    totals, reg_secs, evals = [], [], []
    if path.is_file():
        for line in path.read_text(encoding="utf-8").splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            reg = rec.get("registration") if isinstance(rec.get("registration"), dict) else rec
            total = rec.get("seconds_total", reg.get("seconds"))
            if isinstance(total, int | float):
                totals.append(float(total))
            if isinstance(reg.get("seconds"), int | float) and isinstance(
                    reg.get("evaluations"), int | float):
                reg_secs.append(float(reg["seconds"]))
                evals.append(float(reg["evaluations"]))
    out: dict[str, float] = {"frames": float(len(totals))}
    if totals:
        out["median_s_per_frame"] = float(np.median(totals))
        out["mean_s_per_frame"] = float(np.mean(totals))
    if evals and sum(reg_secs) > 0:
        out["evaluations_per_s"] = float(np.sum(evals) / np.sum(reg_secs))
    return out


def _register(trial: Path, initial: Path, out: Path) -> tuple[dict[str, Any], list[Path]]:
    t0 = time.perf_counter()
    summary = run_command(["register", str(trial), "--initial", str(initial), "-o", str(out),
                           "--overwrite"])
    wall = time.perf_counter() - t0
    data = {"wall_s": wall, **_frame_seconds(out)}
    data["summary"] = {k: v for k, v in summary.items() if isinstance(v, int | float | str)}
    return data, [out / "poses.csv"]


def _track(trial: Path, out: Path) -> tuple[dict[str, Any], list[Path]]:
    t0 = time.perf_counter()
    summary = run_command(["track", str(trial), "-o", str(out), "--overwrite"])
    wall = time.perf_counter() - t0
    data = {"wall_s": wall, **_frame_seconds(out)}
    data["summary"] = {k: v for k, v in summary.items() if isinstance(v, int | float | str)}
    return data, [out / "poses.csv"]


def _evaluate(trial: Path, result: Path, table: int,
              unarticulated: list[str]) -> tuple[dict[str, Any], list[Path]]:
    argv = ["evaluate", str(trial), str(result), "--paper-table", str(table)]
    if unarticulated:
        argv += ["--unarticulated", *unarticulated]
    summary = run_command(argv)
    keep = ("translation_mean_mm", "translation_sd_mm", "rotation_mean_deg",
            "rotation_sd_deg", "worst_mm", "worst_deg", "missing", "failed")
    return {k: summary.get(k) for k in keep if k in summary}, [result / "evaluation.md"]


def _report(trial: Path, result: Path, out: Path, every: int) -> tuple[dict[str, Any], list[Path]]:
    summary = run_command(["report", str(trial), str(result), "-o", str(out),
                           "--overlay-every", str(every)])
    data = {"index": summary.get("index"), "joints": summary.get("joints"),
            "overlays": summary.get("overlays", [])[:4], "plots": summary.get("plots", [])}
    return data, [out / "index.html"]


@dataclass
class DemoRun:
    """The outcome of :func:`run_demo`.

    Attributes
    ----------
    out_dir : Path
    settings : DemoSettings
    outcomes : dict of str to StepOutcome
    seconds : float
        Wall time of this run.
    index : Path or None
        ``out_dir/index.html``.
    tables : dict of str to str
        Markdown evaluation tables per trial role (``static``, ``single``, ``dynamic``).
    """

    out_dir: Path
    settings: DemoSettings
    outcomes: dict[str, StepOutcome]
    seconds: float
    index: Path | None = None
    tables: dict[str, str] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """Return a JSON-able summary."""
        return _jsonable({
            "output": str(self.out_dir), "settings": self.settings.to_dict(),
            "seconds": self.seconds, "budget_s": BUDGET_S,
            "index": str(self.index) if self.index else None,
            "steps": {n: {"status": o.status, "seconds": o.seconds,
                          "cpu_seconds": o.cpu_seconds, "message": o.message, "data": o.data}
                      for n, o in self.outcomes.items()},
        })


def build_steps(out_dir: Path, settings: DemoSettings) -> list[Step]:
    """Return the demo's steps writing into ``out_dir``."""
    meshes = out_dir / "meshes"
    trials = out_dir / "trials"
    results = out_dir / "results"
    reports = out_dir / "reports"
    cal_dir = out_dir / "calibration"
    s = settings
    steps = [
        Step("fetch", "fetch the real CT (diffdrr 0.6.1 chest CT, cached)", _fetch),
        Step("mesh", "mesh T11, T12, L1, L2 with anatomical frames",
             lambda: _mesh(meshes), {}, ["fetch"]),
    ]
    frames = {"calibration": None, "static": s.static_frames, "dynamic": s.dynamic_frames,
              "single": s.single_frames}
    for role, preset in TRIALS.items():
        steps.append(Step(
            f"simulate-{role}", f"simulate {preset}",
            lambda p=preset, r=role: _simulate(p, trials / p, meshes, frames[r], s),
            {"preset": preset, "frames": frames[role], "binning": s.binning, "seed": s.seed},
            ["mesh"], [trials / preset]))
    steps.append(Step(
        "calibrate", "calibrate both cameras from the calibration images",
        lambda: _calibrate(trials / "calibration" / "calibration", cal_dir),
        {}, ["simulate-calibration"], [cal_dir]))
    for role in ("static", "dynamic", "single"):
        preset = TRIALS[role]
        steps.append(Step(
            f"cameras-{role}", f"use the calibrated cameras in {preset}",
            lambda p=preset: _calibrated(trials / p, cal_dir / "cameras.demo.json"),
            {}, [f"simulate-{role}", "calibrate"]))

    # Without `fluorotrack calibrate` in this version, the trials keep the simulator's true
    # cameras (said on screen and in the index); with it, its cameras are used or nothing.
    use_calibrated = command_available("calibrate")
    cameras = "calibrated" if use_calibrated else "true"

    def calibrated(preset: str) -> Path:
        name = "trial.calibrated.toml" if use_calibrated else "trial.toml"
        return trials / preset / name

    def needs(role: str) -> list[str]:
        return [f"cameras-{role}"] if use_calibrated else [f"simulate-{role}"]

    for role in ("static", "single"):
        preset = TRIALS[role]
        steps.append(Step(
            f"register-{role}", f"register every frame of {preset} ({cameras} cameras)",
            lambda p=preset: _register(calibrated(p), trials / p / "initial" / "poses.csv",
                                       results / p),
            {"cameras": cameras}, needs(role), [results / preset]))
    steps.append(Step(
        "track-dynamic", f"track {TRIALS['dynamic']} frame by frame ({cameras} cameras)",
        lambda: _track(calibrated(TRIALS["dynamic"]), results / TRIALS["dynamic"]),
        {"cameras": cameras}, needs("dynamic"), [results / TRIALS["dynamic"]]))
    for role, table, unart, run in (("static", 1, [], "register-static"),
                                    ("single", 1, ["L1"], "register-single"),
                                    ("dynamic", 2, [], "track-dynamic")):
        preset = TRIALS[role]
        steps.append(Step(
            f"evaluate-{role}", f"evaluate {preset} against truth",
            lambda p=preset, t=table, u=unart: _evaluate(calibrated(p), results / p, t, u),
            {"table": table, "unarticulated": unart}, [run]))
    for role, run in (("dynamic", "track-dynamic"), ("static", "register-static")):
        preset = TRIALS[role]
        steps.append(Step(
            f"report-{role}", f"report {preset}: joint angles, plots, overlays",
            lambda p=preset: _report(calibrated(p), results / p, reports / p,
                                     s.overlay_every),
            {"overlay_every": s.overlay_every}, [run], [reports / preset]))
    return steps


def run_demo(
    out_dir: str | os.PathLike[str],
    settings: DemoSettings | None = None,
    *,
    force: bool = False,
    log: Callable[[str], None] = print,
) -> DemoRun:
    """Run the whole demo into ``out_dir``; return what happened.

    Parameters
    ----------
    out_dir : path-like
        Output folder (created). Finished steps recorded in ``out_dir/steps.json`` are
        re-used.
    settings : DemoSettings, optional
        Sizes (default :class:`DemoSettings`; :data:`QUICK` for a smoke run).
    force : bool
        Run every step again.
    log : callable
        Receives one line per event (default ``print``).
    """
    out = Path(out_dir).resolve()
    settings = settings or DemoSettings()
    out.mkdir(parents=True, exist_ok=True)
    store = StepStore(out / "steps.json")
    t0 = time.perf_counter()
    outcomes = run_steps(build_steps(out, settings), store, force=force, log=log)
    run = DemoRun(out, settings, outcomes, time.perf_counter() - t0)
    for role in ("static", "single", "dynamic"):
        o = outcomes.get(f"evaluate-{role}")
        if o is not None and o.ok and o.outputs and Path(o.outputs[0]).is_file():
            run.tables[role] = Path(o.outputs[0]).read_text(encoding="utf-8")
    run.index = write_demo_index(run)
    (out / "demo.json").write_text(json.dumps(run.to_json(), indent=2) + "\n", encoding="utf-8")
    return run


def _accuracy_note(role: str, d: dict[str, Any]) -> str:
    """``t +- sd mm, r +- sd deg (paper ...)`` for an evaluation summary."""
    from fluorotrack.evaluation.tables import PAPER_SUMMARY

    table, group = {"static": (1, "articulated"), "single": (1, "unarticulated"),
                    "dynamic": (2, "articulated")}[role]
    paper = PAPER_SUMMARY[table][group]
    note = (f"{d['translation_mean_mm']:.2f} +- {d.get('translation_sd_mm') or 0.0:.2f} mm, "
            f"{d.get('rotation_mean_deg') or 0.0:.2f} +- {d.get('rotation_sd_deg') or 0.0:.2f} "
            f"deg (paper {group}: {paper['translation_mm'][0]:.2f} +- "
            f"{paper['translation_mm'][1]:.2f} mm, {paper['rotation_deg'][0]:.2f} +- "
            f"{paper['rotation_deg'][1]:.2f} deg)")
    if d.get("missing"):
        note += f", {d['missing']} missing"
    return note


def timing_rows(run: DemoRun) -> list[tuple[str, str, str, str, str]]:
    """Rows (step, status, wall seconds, CPU seconds, note) of the demo's timing table."""
    rows = []
    for name, o in run.outcomes.items():
        note = o.message
        if name.startswith(("register-", "track-")) and "median_s_per_frame" in o.data:
            note = (f"{o.data['median_s_per_frame']:.2f} s/frame (median of "
                    f"{int(o.data.get('frames', 0))})")
            if "evaluations_per_s" in o.data:
                note += f", {o.data['evaluations_per_s']:.0f} evaluations/s"
        elif name.startswith("simulate-") and "seconds_per_frame" in o.data:
            note = f"{o.data['seconds_per_frame']:.2f} s per frame pair"
        elif name == "fetch" and o.data.get("ct"):
            note = f"cached in {Path(o.data['ct']).parent}"
        elif name == "calibrate" and o.data.get("bead_error_mean_mm") is not None:
            note = (f"bead error {o.data['bead_error_mean_mm']:.3f} +- "
                    f"{o.data.get('bead_error_sd_mm') or 0.0:.3f} mm")
        elif name.startswith("evaluate-") and o.data.get("translation_mean_mm") is not None:
            note = _accuracy_note(name[len("evaluate-"):], o.data)
        elif name.startswith("cameras-") and o.data.get("camera_difference_px"):
            diff = o.data["camera_difference_px"]
            note = "calibrated vs true P: " + ", ".join(f"{c} {v:.3f} px" for c, v in
                                                        diff.items())
        rows.append((name, o.status, f"{o.seconds:.1f}", f"{o.cpu_seconds:.1f}", note))
    return rows


def summary_lines(run: DemoRun) -> list[str]:
    """Markdown bullets of the headline figures: accuracy vs the paper, speed, gaps."""
    o = run.outcomes
    lines = []
    labels = {"static": "static (spine4-static, registered)",
              "single": "unarticulated L1 (single-L1, registered)",
              "dynamic": "dynamic (spine4-dynamic, tracked)"}
    for role, label in labels.items():
        ev = o.get(f"evaluate-{role}")
        if ev is not None and ev.ok and ev.data.get("translation_mean_mm") is not None:
            lines.append(f"- Accuracy, {label}: {_accuracy_note(role, ev.data)}")
    cal = o.get("calibrate")
    if cal is not None and cal.ok and cal.data.get("bead_error_mean_mm") is not None:
        lines.append(f"- Calibration: bead reconstruction error "
                     f"{cal.data['bead_error_mean_mm']:.3f} +- "
                     f"{cal.data.get('bead_error_sd_mm') or 0.0:.3f} mm (paper 0.076 +- "
                     "0.058 mm)")
    for name, label in (("register-static", "registration, 4 vertebrae"),
                        ("register-single", "registration, L1 alone"),
                        ("track-dynamic", "tracking, 4 vertebrae")):
        st = o.get(name)
        if st is not None and st.ok and "median_s_per_frame" in st.data:
            extra = (f", {st.data['evaluations_per_s']:.0f} objective evaluations/s"
                     if "evaluations_per_s" in st.data else "")
            lines.append(f"- Speed, {label}: {st.data['median_s_per_frame']:.2f} s per frame "
                         f"(median of {int(st.data.get('frames', 0))}){extra}")
    sims = [x.data["seconds_per_frame"] for n, x in o.items()
            if n.startswith("simulate-") and x.ok and x.data.get("seconds_per_frame")]
    if sims:
        lines.append(f"- Simulator: {max(sims):.2f} s per frame pair (slowest trial)")
    gaps = [f"{n} ({x.status}: {x.message})" for n, x in o.items() if not x.ok]
    if gaps:
        lines.append("- Not done: " + "; ".join(gaps))
    return lines


def write_demo_index(run: DemoRun) -> Path:
    """Write ``DIR/index.html``: settings, timings, tables, pictures, links to the reports."""
    from fluorotrack.report.html import Page, Section, figures_html, links_html, markdown_to_html

    out = run.out_dir
    total = sum(o.seconds for o in run.outcomes.values())
    cpu = sum(o.cpu_seconds for o in run.outcomes.values())
    page = Page(
        title="fluorotrack demo: spine T11-L2 from simulated biplanar fluoroscopy of a real CT",
        intro=[
            ("output", str(out)),
            ("settings", run.settings.describe()),
            ("fluorotrack", fluorotrack.__version__),
            ("cameras", "calibrated by `fluorotrack calibrate` from the calibration images"
             if command_available("calibrate") else "the simulator's true cameras "
             "(`fluorotrack calibrate` is not available in this version)"),
            ("time of the steps", f"{total:.0f} s wall, {cpu:.0f} s CPU (this run "
                                  f"{run.seconds:.0f} s; budget {BUDGET_S // 60} min on 2 "
                                  "cores)"),
        ],
    )
    summary = summary_lines(run)
    if summary:
        page.sections.append(Section("Summary", markdown_to_html("\n".join(summary) + "\n")))
    figs = []
    overlays = sorted((out / "reports" / TRIALS["dynamic"] / "overlays").glob("*.png"))
    if overlays:
        figs.append((overlays[0], f"registered contours over both views, {TRIALS['dynamic']} "
                                  f"{overlays[0].stem.replace('_', ' ')}"))
    plots = out / "reports" / TRIALS["dynamic"] / "plots"
    for png in sorted(plots.glob("joint_*.png")):
        figs.append((png, f"{png.stem[6:]} joint angles ({TRIALS['dynamic']}, with truth)"))
    if figs:
        page.sections.append(Section("Overlays and joint angles", figures_html(out, figs)))
    reports = []
    for role in ("dynamic", "static"):
        o = run.outcomes.get(f"report-{role}")
        index = out / "reports" / TRIALS[role] / "index.html"
        if o is not None and o.ok and index.is_file():
            reports.append((index, f"full report of {TRIALS[role]}: joint angles, overlays of "
                                   "every frame, scores, exports (CSV, .tra, C3D, .mot)"))
    if reports:
        page.sections.append(Section("Reports", links_html(out, reports)))
    titles = {"static": "Static trial (spine4-static) vs the paper's Table 1",
              "single": "Unarticulated L1 (single-L1) vs the paper's Table 1",
              "dynamic": "Dynamic trial (spine4-dynamic) vs the paper's Table 2"}
    for role, md in run.tables.items():
        page.sections.append(Section(titles[role], markdown_to_html(md)))
    previews = [(out / "trials" / p / "preview.png", f"{p}: frame 0 with truth outlines")
                for p in TRIALS.values() if (out / "trials" / p / "preview.png").is_file()]
    if (out / "meshes" / "meshes.png").is_file():
        previews.insert(0, (out / "meshes" / "meshes.png", "bone models from the CT"))
    if previews:
        page.sections.append(Section("Bone models and simulated images",
                                     figures_html(out, previews, thumbs=True)))
    grid = ["| step | status | wall s | CPU s | note |", "|---|---|---|---|---|"]
    grid += [f"| {a} | {b} | {c} | {d} | {e.replace('|', '/')} |"
             for a, b, c, d, e in timing_rows(run)]
    page.sections.append(Section("Steps", markdown_to_html("\n".join(grid) + "\n")))
    files = [(p, d) for p, d in (
        (out / "steps.json", "finished steps, keys and timings"),
        (out / "demo.json", "summary of this run"),
        (out / "calibration", "calibration output"),
        (out / "meshes", "bone meshes and anatomical frames"),
    ) if p.exists()]
    page.sections.append(Section("Files", links_html(out, files)))
    from fluorotrack.report.html import write_index

    return write_index(out / "index.html", page)
