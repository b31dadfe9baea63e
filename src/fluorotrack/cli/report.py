"""``fluorotrack report``: joint kinematics, plots, overlays, exports and ``index.html``."""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path
from typing import Any

from fluorotrack.cli._common import emit_json, info, progress
from fluorotrack.cli.evaluate import json_clean, load_result
from fluorotrack.errors import InputError
from fluorotrack.io._files import atomic_write_text

NAME = "report"
HELP = "write joint angles, plots, contour overlays, exports and an index.html for a result"


def _joint(text: str) -> tuple[str, str, str]:
    name, sep, pair = text.partition("=")
    moving, sep2, reference = pair.partition(":")
    if not sep or not sep2 or not name or not moving or not reference:
        raise argparse.ArgumentTypeError(f"expected NAME=MOVING:REFERENCE, got {text!r}")
    if not re.fullmatch(r"[A-Za-z0-9_.+-]+", name):
        raise argparse.ArgumentTypeError(
            f"joint name {name!r}: use letters, digits and _ . + - only (it names files)"
        )
    return name, moving, reference


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError("must be at least 1")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the command's arguments."""
    parser.add_argument("trial", type=Path, help="trial folder or its trial.toml")
    parser.add_argument(
        "result", type=Path, help="result folder (with poses.csv, frames.jsonl) or a poses.csv"
    )
    parser.add_argument("-o", "--output", type=Path, required=True, help="report folder")
    parser.add_argument(
        "--joint", type=_joint, action="append", default=None, metavar="NAME=A:B",
        help="joint NAME: motion of bone A relative to bone B (repeatable; default: each "
        "bone relative to the one before it in the trial)",
    )  # fmt: skip
    parser.add_argument(
        "--zero-frame", type=int, default=None, metavar="K",
        help="frame at which joint angles and translations are zero",
    )  # fmt: skip
    parser.add_argument(
        "--lowpass", type=float, default=None, metavar="HZ",
        help="zero-phase Butterworth low-pass of the joint angles (cut-off in Hz)",
    )  # fmt: skip
    parser.add_argument("--gif", action="store_true", help="also write an animated GIF")
    parser.add_argument(
        "--overlay-every", type=_positive_int, default=1, metavar="N",
        help="draw the overlay of every N-th frame (default: every frame)",
    )  # fmt: skip
    parser.add_argument(
        "--truth", type=Path, default=None,
        help="truth poses.csv (default: the trial's `truth` key when it exists)",
    )  # fmt: skip
    parser.add_argument(
        "--unarticulated", nargs="+", default=[], metavar="BONE",
        help="bones imaged alone, for the error table",
    )  # fmt: skip
    parser.add_argument(
        "--paper-table", type=int, choices=(1, 2), default=None,
        help="show the paper's Table 1 (static) or 2 (dynamic) next to the error table",
    )  # fmt: skip


def _joints_from_args(
    args: argparse.Namespace, trial_bones: list[str], tracked: list[str]
) -> list[tuple[str, ...]]:
    if args.joint:
        for name, moving, reference in args.joint:
            for bone in (moving, reference):
                if bone not in trial_bones:
                    raise InputError(
                        f"--joint {name}: {bone} is not a bone of the trial "
                        f"({', '.join(trial_bones)})"
                    )
                if bone not in tracked:
                    raise InputError(f"--joint {name}: the result has no pose of {bone}")
        return list(args.joint)
    return [(f"{b}-{a}", b, a) for a, b in zip(tracked[:-1], tracked[1:], strict=True)]


def build_report(trial: Any, result: Any, args: argparse.Namespace) -> dict[str, Any]:
    """Write the whole report into ``args.output``; return what was written."""
    from fluorotrack.cli.evaluate import evaluate
    from fluorotrack.report.exports import export_all
    from fluorotrack.report.html import (
        Page,
        Section,
        figures_html,
        links_html,
        markdown_to_html,
        write_index,
    )
    from fluorotrack.report.kinematics import relative_kinematics
    from fluorotrack.report.overlays import write_overlays
    from fluorotrack.report.plots import plot_errors, plot_joint, plot_scores

    out: Path = args.output
    out.mkdir(parents=True, exist_ok=True)
    bones = trial.load_bones()
    tracked = [b for b in trial.bones if b in result.poses]
    if not tracked:
        raise InputError(f"{result.poses_path}: no pose of any bone of the trial")
    frame_rate = trial.frame_rate
    joints_spec = _joints_from_args(args, list(trial.bones), tracked)

    truth_path = args.truth if args.truth is not None else trial.truth
    has_truth = truth_path is not None and Path(truth_path).is_file()
    if args.truth is not None and not has_truth:
        raise InputError(f"{args.truth}: no such truth file")
    summary = table = None
    accuracy_md = ""
    if has_truth:
        eval_args = argparse.Namespace(
            truth=Path(truth_path), markers=False, unarticulated=args.unarticulated,
            paper_table=args.paper_table,
        )  # fmt: skip
        evaluation = evaluate(trial, result, eval_args, out)
        summary, table, truth_poses = evaluation.summary, evaluation.table, evaluation.truth
        accuracy_md = evaluation.markdown
    else:
        truth_poses = {}

    joints, truth_joints = [], {}
    for name, moving, reference in joints_spec:
        kwargs = dict(name=name, moving=moving, reference=reference,
                      zero_frame=args.zero_frame, cutoff_hz=args.lowpass, frame_rate=frame_rate)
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

    plots_dir = out / "plots"
    joint_figs = []
    for joint in joints:
        png, _svg = plot_joint(joint, plots_dir / f"joint_{joint.name}",
                               truth=truth_joints.get(joint.name), frame_rate=frame_rate)
        joint_figs.append((png, f"{joint.name}: {joint.moving} relative to {joint.reference}"))
    score_png, _ = plot_scores(result.scores, result.status, plots_dir / "scores",
                               bone_order=tracked)  # fmt: skip
    error_figs = []
    if table is not None:
        png, _svg = plot_errors(table, plots_dir / "errors")
        error_figs.append((png, "error per frame"))

    frames = list(range(0, trial.n_frames, args.overlay_every))
    trapezoids = {c: s.trapezoid for c, s in trial.camera_settings.items()}
    with progress("overlays", len(frames)) as advance:
        overlays = write_overlays(
            out / "overlays", frames,
            trial.read_frame,
            trial.cameras, {b: bones[b] for b in tracked}, result.poses,
            trapezoids=trapezoids, gif=args.gif, frame_rate=frame_rate, progress=advance,
        )  # fmt: skip

    exports = export_all(out / "exports", result.rows, {b: bones[b] for b in tracked},
                         {b: result.poses[b] for b in tracked}, joints,
                         n_frames=trial.n_frames, frame_rate=frame_rate)  # fmt: skip

    n_rows = len(result.rows)
    page = Page(
        title=f"fluorotrack report: {trial.name}",
        intro=[
            ("trial", str(trial.path)),
            ("result", str(result.poses_path)),
            ("frames", f"{trial.n_frames}" + (f" at {frame_rate:g} Hz" if frame_rate else "")),
            ("bones", ", ".join(tracked)),
            ("pose rows", str(n_rows)),
            ("joints", ", ".join(f"{j.name} = {j.moving} rel. {j.reference}" for j in joints)
             or "none"),
            ("zero frame", "none" if args.zero_frame is None else str(args.zero_frame)),
            ("low-pass", "none" if args.lowpass is None else f"{args.lowpass:g} Hz"),
        ],
    )  # fmt: skip
    if summary is not None:
        links = links_html(out, [(out / "evaluation.csv", "table per bone, CSV"),
                                 (out / "evaluation_frames.csv", "errors per frame, CSV"),
                                 (out / "evaluation.json", "summary, JSON")])  # fmt: skip
        page.sections.append(Section("Accuracy", markdown_to_html(accuracy_md) + links
                                     + figures_html(out, error_figs)))  # fmt: skip
    if joint_figs:
        page.sections.append(Section("Joint kinematics", figures_html(out, joint_figs)))
    page.sections.append(
        Section("Score and status per frame", figures_html(out, [(score_png, "score S_i")]))
    )
    shown = list(overlays["png"].items())
    overlay_html = figures_html(out, [(p, f"frame {k}") for k, p in shown[:1]])
    if len(shown) > 1:
        overlay_html += figures_html(out, [(p, f"frame {k}") for k, p in shown[1:]], thumbs=True)
    if overlays["gif"] is not None:
        overlay_html += figures_html(out, [(overlays["gif"], "all frames (GIF)")])
    page.sections.append(Section("Contour overlays", overlay_html))
    descriptions = {
        "poses": "poses (fluorotrack-poses/1)", "c3d": "bone origins and axis points, C3D",
        "joints": "joint angles and translations, CSV", "helical": "helical axes per step, CSV",
        "mot": "joint angles, OpenSim .mot",
    }  # fmt: skip
    files = [(p, descriptions.get(k, f"Autoscoper pose of {k[4:]}")) for k, p in exports.items()]
    page.sections.append(Section("Exports", links_html(out, files)))
    index = write_index(out / "index.html", page)
    written = {
        "index": index,
        "plots": sorted(str(p) for p in plots_dir.glob("*")),
        "overlays": [str(p) for _, p in shown],
        "gif": overlays["gif"],
        "exports": {k: str(p) for k, p in exports.items()},
        "joints": [j.name for j in joints],
    }
    if summary is not None:
        written["evaluation"] = summary
    atomic_write_text(out / "report.json", json.dumps(json_clean(written), indent=2))
    return written


def run(args: argparse.Namespace) -> int:
    """Run the command."""
    from fluorotrack.io.trial import load_trial

    trial = load_trial(args.trial)
    result = load_result(args.result)
    written = build_report(trial, result, args)
    if args.json:
        emit_json(json_clean(written))
    else:
        if "c3d" not in written["exports"]:
            info("C3D export left out: ezc3d is not installed (pip install 'fluorotrack[c3d]')")
        info(f"report written: {written['index']}")
        info(f"  {len(written['plots'])} plot files, {len(written['overlays'])} overlays, "
             f"{len(written['exports'])} exports")  # fmt: skip
    return 0
