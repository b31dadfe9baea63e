"""The report of a result: joint angles, plots, overlays, exports, index.html (``report``)."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fluorotrack.errors import InputError
from fluorotrack.io._files import atomic_write_text, json_safe
from fluorotrack.pipeline.progress import SILENT, Reporter

#: Link texts of the exports in index.html.
EXPORT_DESCRIPTIONS = {
    "poses": "poses (fluorotrack-poses/1)", "c3d": "bone origins and axis points, C3D",
    "joints": "joint angles and translations, CSV", "helical": "helical axes per step, CSV",
    "mot": "joint angles, OpenSim .mot",
}  # fmt: skip


@dataclass(frozen=True)
class ReportOptions:
    """What ``fluorotrack report`` lets a user choose.

    Attributes
    ----------
    joints : tuple of (name, moving, reference), optional
        Joints to report; None: each tracked bone relative to the one before it.
    zero_frame : int or None
        Frame at which joint angles and translations are zero.
    lowpass_hz : float or None
        Cut-off of a zero-phase Butterworth low-pass of the joint angles.
    gif : bool
        Also an animated GIF of the overlays.
    overlay_every : int
        Overlay every N-th frame.
    overlay_crop_px : float or None
        Cut each overlay view to the bones plus this many pixels
        (:func:`fluorotrack.report.overlays.crop_to_bones`); None: whole views.
    truth : Path or None
        Truth poses.csv (None: the trial's ``truth`` key when the file exists).
    unarticulated : tuple of str
        Bones imaged alone, for the error table.
    paper_table : int or None
        1 or 2: the paper's Table 1 or 2 next to the error table.
    """

    joints: tuple[tuple[str, str, str], ...] | None = None
    zero_frame: int | None = None
    lowpass_hz: float | None = None
    gif: bool = False
    overlay_every: int = 1
    overlay_crop_px: float | None = None
    truth: Path | None = None
    unarticulated: tuple[str, ...] = ()
    paper_table: int | None = None


@dataclass
class ReportRun:
    """What :func:`build_report` wrote.

    Attributes
    ----------
    written : dict
        ``index``, ``plots``, ``overlays``, ``gif``, ``exports``, ``joints`` and, with
        truth, ``evaluation`` (also in ``report.json``).
    """

    written: dict[str, Any]

    def to_json(self) -> dict[str, Any]:
        """Return :attr:`written` as plain JSON values (``fluorotrack report --json``)."""
        return json_safe(self.written)


def joints_for(options: ReportOptions, trial_bones: list[str],
               tracked: list[str]) -> list[tuple[str, str, str]]:
    """Return the joints to report: the options' (checked) or consecutive tracked bones."""
    if options.joints:
        for name, moving, reference in options.joints:
            for bone in (moving, reference):
                if bone not in trial_bones:
                    raise InputError(
                        f"--joint {name}: {bone} is not a bone of the trial "
                        f"({', '.join(trial_bones)})"
                    )
                if bone not in tracked:
                    raise InputError(f"--joint {name}: the result has no pose of {bone}")
        return list(options.joints)
    return [(f"{b}-{a}", b, a) for a, b in zip(tracked[:-1], tracked[1:], strict=True)]


def _kinematics(trial: Any, result: Any, bones: dict[str, Any], options: ReportOptions,
                joints_spec: list[tuple[str, str, str]], truth_poses: dict[str, Any]
                ) -> tuple[list[Any], dict[str, Any]]:
    """Joint kinematics of the result and, where both bones have truth, of the truth."""
    from fluorotrack.report.kinematics import relative_kinematics

    joints, truth_joints = [], {}
    for name, moving, reference in joints_spec:
        kwargs = dict(name=name, moving=moving, reference=reference,
                      zero_frame=options.zero_frame, cutoff_hz=options.lowpass_hz,
                      frame_rate=trial.frame_rate)
        joint = relative_kinematics(result.poses[moving], result.poses[reference],
                                    bones[moving].tf_model_anat, bones[reference].tf_model_anat,
                                    **kwargs)  # fmt: skip
        joints.append(joint)
        if moving in truth_poses and reference in truth_poses:
            truth_kwargs = dict(kwargs, cutoff_hz=None)
            truth_joints[name] = relative_kinematics(
                truth_poses[moving], truth_poses[reference], bones[moving].tf_model_anat,
                bones[reference].tf_model_anat, **truth_kwargs,
            )  # fmt: skip
    return joints, truth_joints


def _page(out: Path, trial: Any, result: Any, tracked: list[str], joints: list[Any],
          options: ReportOptions, figures: dict[str, Any]) -> Any:
    """Return the :class:`~fluorotrack.report.html.Page` of index.html."""
    from fluorotrack.report.html import Page, Section, figures_html, links_html, markdown_to_html

    frame_rate = trial.frame_rate
    page = Page(
        title=f"fluorotrack report: {trial.name}",
        intro=[
            ("trial", str(trial.path)),
            ("result", str(result.poses_path)),
            ("frames", f"{trial.n_frames}" + (f" at {frame_rate:g} Hz" if frame_rate else "")),
            ("bones", ", ".join(tracked)),
            ("pose rows", str(len(result.rows))),
            ("joints", ", ".join(f"{j.name} = {j.moving} rel. {j.reference}" for j in joints)
             or "none"),
            ("zero frame", "none" if options.zero_frame is None else str(options.zero_frame)),
            ("low-pass", "none" if options.lowpass_hz is None else f"{options.lowpass_hz:g} Hz"),
        ],
    )  # fmt: skip
    if figures["accuracy_md"] is not None:
        links = links_html(out, [(out / "evaluation.csv", "table per bone, CSV"),
                                 (out / "evaluation_frames.csv", "errors per frame, CSV"),
                                 (out / "evaluation.json", "summary, JSON")])  # fmt: skip
        page.sections.append(Section("Accuracy", markdown_to_html(figures["accuracy_md"])
                                     + links + figures_html(out, figures["errors"])))  # fmt: skip
    if figures["joints"]:
        page.sections.append(Section("Joint kinematics", figures_html(out, figures["joints"])))
    page.sections.append(Section("Score and status per frame",
                                 figures_html(out, [(figures["score"], "score S_i")])))
    shown = figures["overlays"]
    overlay_html = figures_html(out, [(p, f"frame {k}") for k, p in shown[:1]])
    if len(shown) > 1:
        overlay_html += figures_html(out, [(p, f"frame {k}") for k, p in shown[1:]], thumbs=True)
    if figures["gif"] is not None:
        overlay_html += figures_html(out, [(figures["gif"], "all frames (GIF)")])
    page.sections.append(Section("Contour overlays", overlay_html))
    files = [(p, EXPORT_DESCRIPTIONS.get(k, f"Autoscoper pose of {k[4:]}"))
             for k, p in figures["exports"].items()]
    page.sections.append(Section("Exports", links_html(out, files)))
    return page


def _figures(out: Path, trial: Any, result: Any, bones: dict[str, Any], tracked: list[str],
             joints: list[Any], truth_joints: dict[str, Any], table: Any,
             options: ReportOptions, reporter: Reporter) -> dict[str, Any]:
    """Write the plots, the overlays and the exports; return what the page shows."""
    from fluorotrack.report.exports import export_all
    from fluorotrack.report.overlays import write_overlays
    from fluorotrack.report.plots import plot_errors, plot_joint, plot_scores

    frame_rate = trial.frame_rate
    plots_dir = out / "plots"
    figures: dict[str, Any] = {"joints": [], "errors": []}
    for joint in joints:
        png, _svg = plot_joint(joint, plots_dir / f"joint_{joint.name}",
                               truth=truth_joints.get(joint.name), frame_rate=frame_rate)
        figures["joints"].append((png, f"{joint.name}: {joint.moving} relative to "
                                       f"{joint.reference}"))
    figures["score"], _ = plot_scores(result.scores, result.status, plots_dir / "scores",
                                      bone_order=tracked)  # fmt: skip
    if table is not None:
        png, _svg = plot_errors(table, plots_dir / "errors")
        figures["errors"].append((png, "error per frame"))
    frames = list(range(0, trial.n_frames, options.overlay_every))
    trapezoids = {c: s.trapezoid for c, s in trial.camera_settings.items()}
    with reporter.progress("overlays", len(frames)) as advance:
        overlays = write_overlays(
            out / "overlays", frames,
            trial.read_frame,
            trial.cameras, {b: bones[b] for b in tracked}, result.poses,
            trapezoids=trapezoids, gif=options.gif, frame_rate=frame_rate, progress=advance,
            crop_margin_px=options.overlay_crop_px,
        )  # fmt: skip
    figures["overlays"], figures["gif"] = list(overlays["png"].items()), overlays["gif"]
    figures["exports"] = export_all(out / "exports", result.rows, {b: bones[b] for b in tracked},
                                    {b: result.poses[b] for b in tracked}, joints,
                                    n_frames=trial.n_frames, frame_rate=frame_rate)  # fmt: skip
    return figures


def build_report(
    trial_path: str | os.PathLike[str],
    result_path: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    options: ReportOptions | None = None,
    *,
    reporter: Reporter = SILENT,
) -> ReportRun:
    """Write the whole report of a result into ``out_dir``; return what was written.

    With truth (``options.truth`` or the trial's ``truth`` file) the evaluation
    (:func:`fluorotrack.pipeline.evaluate.evaluate`) is written into ``out_dir`` too.

    Parameters
    ----------
    trial_path : path-like
        Trial folder or its ``trial.toml``.
    result_path : path-like
        Result folder (``poses.csv``, ``frames.jsonl``) or a ``poses.csv``.
    out_dir : path-like
        Report folder (created).
    options : ReportOptions, optional
    reporter : Reporter
        Receives the progress of the overlays.
    """
    from fluorotrack.io.trial import load_trial
    from fluorotrack.pipeline.evaluate import EvaluateOptions, evaluate, load_result
    from fluorotrack.report.html import write_index

    options = options or ReportOptions()
    trial = load_trial(trial_path)
    result = load_result(Path(result_path))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    bones = trial.load_bones()
    tracked = [b for b in trial.bones if b in result.poses]
    if not tracked:
        raise InputError(f"{result.poses_path}: no pose of any bone of the trial")
    joints_spec = joints_for(options, list(trial.bones), tracked)

    truth_path = options.truth if options.truth is not None else trial.truth
    has_truth = truth_path is not None and Path(truth_path).is_file()
    if options.truth is not None and not has_truth:
        raise InputError(f"{options.truth}: no such truth file")
    summary = table = accuracy_md = None
    truth_poses: dict[str, Any] = {}
    if has_truth:
        eval_options = EvaluateOptions(truth=Path(truth_path),
                                       unarticulated=tuple(options.unarticulated),
                                       paper_table=options.paper_table)
        evaluation = evaluate(trial, result, eval_options, out, reporter=reporter)
        summary, table, truth_poses = evaluation.summary, evaluation.table, evaluation.truth
        accuracy_md = evaluation.markdown
    joints, truth_joints = _kinematics(trial, result, bones, options, joints_spec, truth_poses)

    figures = _figures(out, trial, result, bones, tracked, joints, truth_joints, table,
                       options, reporter)
    figures["accuracy_md"] = accuracy_md
    index = write_index(out / "index.html",
                        _page(out, trial, result, tracked, joints, options, figures))
    written = {
        "index": index,
        "plots": sorted(str(p) for p in (out / "plots").glob("*")),
        "overlays": [str(p) for _, p in figures["overlays"]],
        "gif": figures["gif"],
        "exports": {k: str(p) for k, p in figures["exports"].items()},
        "joints": [j.name for j in joints],
    }
    if summary is not None:
        written["evaluation"] = summary
    atomic_write_text(out / "report.json", json.dumps(json_safe(written), indent=2))
    return ReportRun(written)
