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

Each step calls the pipeline function of its command (:mod:`fluorotrack.pipeline`:
``mesh_demo``, ``simulate_trial``, ``calibrate_folder``, ``register_trial``, ``track_trial``,
``evaluate_result``, ``build_report``) with the options the command's defaults give, and keeps
the same summary the command prints with ``--json``. A command whose pipeline module is not in
this version is reported as not available; the steps that need it are skipped and everything
else still runs.

Finished steps are recorded in ``DIR/steps.json`` by the step cache of
:mod:`fluorotrack.pipeline.steps`: a step whose key matches and whose outputs exist is not run
again (the demo says so); a changed setting or changed code re-runs that step and everything
after it. The index page and the tables on screen are built by
:mod:`fluorotrack.pipeline.demo_index`.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path

from fluorotrack.io._files import atomic_write_text
from fluorotrack.pipeline.demo_steps import (
    QUICK,
    TRIALS,
    DemoRun,
    DemoSettings,
    calibrate_step,
    calibrated_step,
    command_available,
    evaluate_step,
    fetch_step,
    mesh_step,
    register_step,
    report_step,
    simulate_step,
    track_step,
)
from fluorotrack.pipeline.progress import SILENT, Reporter
from fluorotrack.pipeline.steps import Step, StepStore, run_steps

__all__ = ["QUICK", "DemoRun", "DemoSettings", "build_steps", "run_demo"]


def build_steps(out_dir: Path, settings: DemoSettings, reporter: Reporter = SILENT) -> list[Step]:
    """Return the demo's steps writing into ``out_dir``; they report through ``reporter``."""
    meshes = out_dir / "meshes"
    trials = out_dir / "trials"
    results = out_dir / "results"
    reports = out_dir / "reports"
    cal_dir = out_dir / "calibration"
    s = settings
    steps = [
        Step("fetch", "fetch the real CT (diffdrr 0.6.1 chest CT, cached)", fetch_step),
        Step("mesh", "mesh T11, T12, L1, L2 with anatomical frames",
             lambda: mesh_step(meshes, reporter), {}, ["fetch"]),
    ]
    frames = {"calibration": None, "static": s.static_frames, "dynamic": s.dynamic_frames,
              "single": s.single_frames}
    for role, preset in TRIALS.items():
        steps.append(Step(
            f"simulate-{role}", f"simulate {preset}",
            lambda p=preset, r=role: simulate_step(p, trials / p, meshes, frames[r], s, reporter),
            {"preset": preset, "frames": frames[role], "binning": s.binning, "seed": s.seed},
            ["mesh"], [trials / preset]))
    steps.append(Step(
        "calibrate", "calibrate both cameras from the calibration images",
        lambda: calibrate_step(trials / "calibration" / "calibration", cal_dir, reporter),
        {}, ["simulate-calibration"], [cal_dir]))
    for role in ("static", "dynamic", "single"):
        preset = TRIALS[role]
        steps.append(Step(
            f"cameras-{role}", f"use the calibrated cameras in {preset}",
            lambda p=preset: calibrated_step(trials / p, cal_dir / "cameras.demo.json"),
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
            lambda p=preset: register_step(calibrated(p), trials / p / "initial" / "poses.csv",
                                       results / p, reporter),
            {"cameras": cameras}, needs(role), [results / preset]))
    steps.append(Step(
        "track-dynamic", f"track {TRIALS['dynamic']} frame by frame ({cameras} cameras)",
        lambda: track_step(calibrated(TRIALS["dynamic"]), results / TRIALS["dynamic"], reporter),
        {"cameras": cameras}, needs("dynamic"), [results / TRIALS["dynamic"]]))
    for role, table, unart, run in (("static", 1, [], "register-static"),
                                    ("single", 1, ["L1"], "register-single"),
                                    ("dynamic", 2, [], "track-dynamic")):
        preset = TRIALS[role]
        steps.append(Step(
            f"evaluate-{role}", f"evaluate {preset} against truth",
            lambda p=preset, t=table, u=unart: evaluate_step(calibrated(p), results / p, t, u,
                                                         reporter),
            {"table": table, "unarticulated": unart}, [run]))
    for role, run in (("dynamic", "track-dynamic"), ("static", "register-static")):
        preset = TRIALS[role]
        steps.append(Step(
            f"report-{role}", f"report {preset}: joint angles, plots, overlays",
            lambda p=preset: report_step(calibrated(p), results / p, reports / p,
                                     s.overlay_every, reporter),
            {"overlay_every": s.overlay_every}, [run], [reports / preset]))
    return steps


def run_demo(
    out_dir: str | os.PathLike[str],
    settings: DemoSettings | None = None,
    *,
    force: bool = False,
    log: Callable[[str], None] = print,
    reporter: Reporter = SILENT,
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
    reporter : Reporter
        Receives the messages and progress of the steps' pipeline functions (default: none).
    """
    from fluorotrack.pipeline.demo_index import write_demo_index

    out = Path(out_dir).resolve()
    settings = settings or DemoSettings()
    out.mkdir(parents=True, exist_ok=True)
    store = StepStore(out / "steps.json")
    t0 = time.perf_counter()
    outcomes = run_steps(build_steps(out, settings, reporter), store, force=force, log=log)
    run = DemoRun(out, settings, outcomes, time.perf_counter() - t0)
    for role in ("static", "single", "dynamic"):
        o = outcomes.get(f"evaluate-{role}")
        if o is not None and o.ok and o.outputs and Path(o.outputs[0]).is_file():
            run.tables[role] = Path(o.outputs[0]).read_text(encoding="utf-8")
    run.index = write_demo_index(run)
    atomic_write_text(out / "demo.json", json.dumps(run.to_json(), indent=2) + "\n")
    return run
