"""The demo's settings and steps: each step calls one pipeline function.

See :mod:`fluorotrack.pipeline.demo` for the order of the steps and what they write.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import time
import tomllib
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import tomli_w

from fluorotrack.errors import FluorotrackError, InputError
from fluorotrack.io._files import atomic_write_bytes, atomic_write_text, json_safe
from fluorotrack.pipeline.progress import Reporter
from fluorotrack.pipeline.steps import StepOutcome, StepUnavailable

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


# ---------------------------------------------------------------------------------------------
# The pipeline's steps


def command_available(name: str) -> bool:
    """Return True when the pipeline module of ``fluorotrack NAME`` is in this version."""
    return importlib.util.find_spec(f"fluorotrack.pipeline.{name}") is not None


def _pipeline(name: str) -> ModuleType:
    """Return the pipeline module of ``fluorotrack NAME``; :class:`StepUnavailable` if none."""
    if not command_available(name):
        raise StepUnavailable(f"`fluorotrack {name}` is not available in this version")
    return importlib.import_module(f"fluorotrack.pipeline.{name}")


def _plain(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if hasattr(obj, "__fspath__"):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _as_printed(summary: dict[str, Any]) -> dict[str, Any]:
    """Return a command's summary as its ``--json`` line reads back (plain JSON values)."""
    return json.loads(json.dumps(summary, default=_plain))


def fetch_step() -> tuple[dict[str, Any], list[Path]]:
    """Fetch the real CT (cached); return its paths."""
    from fluorotrack.data import fetch_ct

    paths = fetch_ct(quiet=False)
    return {"ct": str(paths.ct), "mask": str(paths.mask)}, [paths.ct, paths.mask]


def mesh_step(out: Path, reporter: Reporter) -> tuple[dict[str, Any], list[Path]]:
    """Mesh the demo vertebrae into ``out`` (:func:`~fluorotrack.pipeline.meshes.mesh_demo`)."""
    from fluorotrack.pipeline.meshes import mesh_demo

    summary = _as_printed(mesh_demo(out, reporter=reporter).to_json())
    bones = summary.get("bones") or []
    if not bones:
        raise FluorotrackError(f"{out}: the demo meshing listed no bones")
    data = {"bones": bones, "png": summary.get("png")}
    outputs = [out / "demo-meshes.json"]
    if summary.get("png"):
        outputs.append(Path(summary["png"]))
    return data, outputs


def simulate_step(preset: str, out: Path, meshes: Path, frames: int | None,
              settings: DemoSettings, reporter: Reporter) -> tuple[dict[str, Any], list[Path]]:
    """Simulate ``preset`` into ``out`` with the defaults of ``fluorotrack simulate``."""
    from fluorotrack.simulate.trial import SimulationOptions, n_steps, with_overrides

    calibration = preset == "calibration"
    # the defaults of `fluorotrack simulate` with the demo's binning, seed and meshes
    overrides: dict[str, Any] = {
        "binning": settings.binning, "seed": settings.seed, "tilt_deg": 0.0,
        "separation_deg": 90.0, "sid_mm": 1300.0, "sod_mm": 1000.0, "initial_error": (2.0, 2.0),
        "markers": False, "calibration": calibration, "meshes": str(meshes),
    }
    if not calibration:
        overrides["frames"] = frames
    options = with_overrides(SimulationOptions(preset=preset), **overrides)
    with reporter.progress(f"simulate {preset}", n_steps(options), unit="images") as advance:
        run = _pipeline("simulate").simulate_trial(out, options, progress=advance)
    summary = _as_printed(run.to_json())
    keep = ("preset", "frames", "bones", "max_penetration_mm", "seconds_per_frame",
            "seconds_total")
    data = {k: summary[k] for k in keep if k in summary}
    outputs = [out / "calibration" / "calibration.toml"] if calibration else [out / "trial.toml"]
    return data, outputs


def calibrate_step(folder: Path, out: Path,
                   reporter: Reporter) -> tuple[dict[str, Any], list[Path]]:
    """Calibrate from ``folder``; write the cameras the trials use (``cameras.demo.json``)."""
    pipeline = _pipeline("calibrate")
    run = pipeline.calibrate_folder(folder, out, reporter=reporter)
    summary = _as_printed(run.to_json())
    cameras = summary.get("cameras") or {}
    if not cameras:
        raise FluorotrackError(f"{out}: the calibration gave no cameras")
    doc: dict[str, Any] = {"cameras": {}}
    for name, cam in cameras.items():
        entry: dict[str, Any] = {"projection": np.asarray(cam["projection"], float).tolist()}
        if cam.get("trapezoid") is not None:
            entry["trapezoid"] = np.asarray(cam["trapezoid"], float).tolist()
        doc["cameras"][name] = entry
    path = out / "cameras.demo.json"
    atomic_write_text(path, json.dumps(doc, indent=2) + "\n")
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
    atomic_write_bytes(out, tomli_w.dumps(doc).encode("utf-8"))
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


def calibrated_step(trial_dir: Path, cameras_json: Path) -> tuple[dict[str, Any], list[Path]]:
    """Write ``trial.calibrated.toml``; measure it against the true cameras."""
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


def register_step(trial: Path, initial: Path, out: Path,
              reporter: Reporter) -> tuple[dict[str, Any], list[Path]]:
    """Register every frame from the poses in ``initial`` (``register_trial``)."""
    pipeline = _pipeline("register")
    t0 = time.perf_counter()
    options = pipeline.RegisterOptions(initial=initial, overwrite=True)
    run = pipeline.register_trial(trial, out, options,
                                  reporter=reporter)
    summary = _as_printed(run.to_json())
    wall = time.perf_counter() - t0
    data = {"wall_s": wall, **_frame_seconds(out)}
    data["summary"] = {k: v for k, v in summary.items() if isinstance(v, int | float | str)}
    return data, [out / "poses.csv"]


def track_step(trial: Path, out: Path, reporter: Reporter) -> tuple[dict[str, Any], list[Path]]:
    """Track the trial into ``out`` (:func:`~fluorotrack.pipeline.track.track_trial`)."""
    pipeline = _pipeline("track")
    t0 = time.perf_counter()
    run = pipeline.track_trial(trial, out, pipeline.TrackOptions(overwrite=True),
                               reporter=reporter)
    summary = _as_printed(run.to_json())
    wall = time.perf_counter() - t0
    data = {"wall_s": wall, **_frame_seconds(out)}
    data["summary"] = {k: v for k, v in summary.items() if isinstance(v, int | float | str)}
    return data, [out / "poses.csv"]


def evaluate_step(trial: Path, result: Path, table: int, unarticulated: list[str],
              reporter: Reporter) -> tuple[dict[str, Any], list[Path]]:
    """Evaluate a result against truth with the paper's table ``table``."""
    pipeline = _pipeline("evaluate")
    options = pipeline.EvaluateOptions(unarticulated=tuple(unarticulated), paper_table=table)
    summary = _as_printed(pipeline.evaluate_result(trial, result, options,
                                                   reporter=reporter).to_json())
    keep = ("translation_mean_mm", "translation_sd_mm", "rotation_mean_deg",
            "rotation_sd_deg", "worst_mm", "worst_deg", "missing", "failed")
    return {k: summary.get(k) for k in keep if k in summary}, [result / "evaluation.md"]


def report_step(trial: Path, result: Path, out: Path, every: int,
            reporter: Reporter) -> tuple[dict[str, Any], list[Path]]:
    """Report a result into ``out``, overlaying every ``every``-th frame."""
    pipeline = _pipeline("report")
    run = pipeline.build_report(trial, result, out, pipeline.ReportOptions(overlay_every=every),
                                reporter=reporter)
    summary = _as_printed(run.to_json())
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
        return json_safe({
            "output": str(self.out_dir), "settings": self.settings.to_dict(),
            "seconds": self.seconds, "budget_s": BUDGET_S,
            "index": str(self.index) if self.index else None,
            "steps": {n: {"status": o.status, "seconds": o.seconds,
                          "cpu_seconds": o.cpu_seconds, "message": o.message, "data": o.data}
                      for n, o in self.outcomes.items()},
        })
