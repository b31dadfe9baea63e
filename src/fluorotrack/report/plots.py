"""Report figures (matplotlib, Agg backend), each saved as PNG and SVG.

- :func:`plot_joint`: a joint's three angles and three translations over time, with the
  truth dashed when known (the paper's Fig. 3d);
- :func:`plot_scores`: the per-frame score ``S_i`` of each bone and its status;
- :func:`plot_errors`: the error-vector length and rotation angle of each bone per frame.

Figures are built on :class:`matplotlib.figure.Figure` directly (no pyplot state), so that
they are safe to make from any thread and never open a window.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from fluorotrack.evaluation.errors import ErrorTable, is_failed_status
from fluorotrack.io._files import atomic_path
from fluorotrack.report.kinematics import JointKinematics

#: Colours of the bones (matplotlib's tab10), shared with the overlays.
BONE_COLOURS: tuple[str, ...] = (
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd",
    "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf",
)  # fmt: skip


def bone_colour(index: int) -> str:
    """Return the colour (hex) of the ``index``-th bone of a trial."""
    return BONE_COLOURS[index % len(BONE_COLOURS)]


def save_figure(fig: Figure, base: str | os.PathLike[str]) -> list[Path]:
    """Save ``fig`` as ``<base>.png`` (150 dpi) and ``<base>.svg``; return both paths."""
    base = Path(base)
    base.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    paths = [base.with_suffix(".png"), base.with_suffix(".svg")]
    with atomic_path(paths[0]) as png, atomic_path(paths[1]) as svg:
        fig.savefig(png, dpi=150)
        fig.savefig(svg)
    return paths


def _time_axis(frames: np.ndarray, frame_rate: float | None) -> tuple[np.ndarray, str]:
    if frame_rate:
        return np.asarray(frames) / frame_rate, "time (s)"
    return np.asarray(frames, dtype=np.float64), "frame"


def _with_gaps(x: np.ndarray, frames: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
    """Insert NaN between non-consecutive frames so that lines break at missing frames."""
    gaps = np.flatnonzero(np.diff(frames) != 1) + 1
    if gaps.size == 0:
        return x, y
    x = np.insert(np.asarray(x, dtype=np.float64), gaps, np.nan)
    y = np.insert(np.asarray(y, dtype=np.float64), gaps, np.nan, axis=0)
    return x, y


def plot_joint(
    joint: JointKinematics,
    base: str | os.PathLike[str],
    *,
    truth: JointKinematics | None = None,
    frame_rate: float | None = None,
) -> list[Path]:
    """Plot a joint's angles and translations over time.

    Parameters
    ----------
    joint : JointKinematics
        The measured joint.
    base : path-like
        Output path without suffix.
    truth : JointKinematics, optional
        The same joint computed from truth poses, drawn dashed.
    frame_rate : float, optional
        Frames per second (time axis in seconds); frames otherwise.

    Returns
    -------
    list of Path
        The PNG and the SVG.
    """
    fig = Figure(figsize=(8, 6), layout="constrained")
    ax_r, ax_t = fig.subplots(2, 1, sharex=True)
    labels = (("θ (x)", "φ (y)", "ψ (z)"), ("x", "y", "z"))
    colours = ("#d62728", "#2ca02c", "#1f77b4")
    for ax, values, truth_values, names, unit in (
        (ax_r, joint.angles_deg, truth.angles_deg if truth else None, labels[0], "deg"),
        (ax_t, joint.translation_mm, truth.translation_mm if truth else None, labels[1], "mm"),
    ):
        x, y = _with_gaps(_time_axis(joint.frames, frame_rate)[0], joint.frames, values)
        for c in range(3):
            ax.plot(x, y[:, c], color=colours[c], marker=".", ms=3, label=f"{names[c]}")
        if truth is not None and truth_values is not None:
            xt, yt = _with_gaps(_time_axis(truth.frames, frame_rate)[0], truth.frames, truth_values)
            for c in range(3):
                ax.plot(xt, yt[:, c], color=colours[c], ls="--", lw=1.0, label=f"{names[c]} truth")
        ax.set_ylabel(unit)
        ax.grid(True, alpha=0.3)
        ax.legend(ncol=2 if truth is None else 3, fontsize="small", loc="best")
    zero = f", zero at frame {joint.zero_frame}" if joint.zero_frame is not None else ""
    filt = f", low-pass {joint.cutoff_hz:g} Hz" if joint.cutoff_hz else ""
    ax_r.set_title(f"{joint.name}: {joint.moving} relative to {joint.reference}{zero}{filt}")
    ax_t.set_xlabel(_time_axis(joint.frames, frame_rate)[1])
    if not frame_rate:
        ax_t.xaxis.set_major_locator(MaxNLocator(integer=True))
    return save_figure(fig, base)


def plot_scores(
    scores: Mapping[str, Mapping[int, float]],
    status: Mapping[tuple[int, str], str],
    base: str | os.PathLike[str],
    *,
    bone_order: list[str] | None = None,
) -> list[Path]:
    """Plot each bone's score per frame with its status.

    Parameters
    ----------
    scores : mapping of bone name to mapping of frame to float
        Score ``S_i`` (Eq. 1) per frame.
    status : mapping of (frame, bone) to str
        Status per frame and bone (``ok``, ``low-score``, ``failed``, ...).
    base : path-like
        Output path without suffix.
    bone_order : list of str, optional
        Bone order (sets the colours); default the order of ``scores``.

    Returns
    -------
    list of Path
        The PNG and the SVG.
    """
    bones = bone_order or list(scores)
    fig = Figure(figsize=(8, 5), layout="constrained")
    ax_s, ax_st = fig.subplots(2, 1, sharex=True, height_ratios=(3, 1))
    for i, bone in enumerate(bones):
        per = scores.get(bone, {})
        frames = np.array(sorted(per), dtype=np.int64)
        if frames.size:
            x, y = _with_gaps(frames.astype(float), frames, np.array([per[k] for k in frames]))
            ax_s.plot(x, y, color=bone_colour(i), marker=".", ms=3, label=bone)
        st = sorted((k, s) for (k, b), s in status.items() if b == bone)
        low = [k for k, s in st if s == "low-score"]
        bad = [k for k, s in st if is_failed_status(s)]
        good = [k for k, s in st if k not in set(low) | set(bad)]
        ax_st.scatter(good, [i] * len(good), s=8, color="#2ca02c", marker="s")
        ax_st.scatter(low, [i] * len(low), s=14, color="#ff7f0e", marker="s")
        ax_st.scatter(bad, [i] * len(bad), s=18, color="#d62728", marker="x")
    ax_s.set_ylabel("score S_i")
    ax_s.grid(True, alpha=0.3)
    if bones:
        ax_s.legend(fontsize="small", ncol=min(len(bones), 4))
    ax_s.set_title("Per-frame score; status: green ok, orange low-score, red failed")
    ax_st.set_yticks(range(len(bones)), bones)
    ax_st.set_ylim(-0.5, max(len(bones), 1) - 0.5)
    ax_st.set_xlabel("frame")
    ax_st.xaxis.set_major_locator(MaxNLocator(integer=True))
    return save_figure(fig, base)


def plot_errors(table: ErrorTable, base: str | os.PathLike[str]) -> list[Path]:
    """Plot each bone's error-vector length (mm) and rotation error (deg) per frame.

    Returns
    -------
    list of Path
        The PNG and the SVG.
    """
    fig = Figure(figsize=(8, 5), layout="constrained")
    ax_t, ax_r = fig.subplots(2, 1, sharex=True)
    for i, bone in enumerate(table.bone_names):
        mask = table.select([bone])
        frames = table.frames[mask]
        order = np.argsort(frames)
        frames = frames[order]
        for ax, values in ((ax_t, table.distance_mm), (ax_r, table.angle_deg)):
            x, y = _with_gaps(frames.astype(float), frames, values[mask][order])
            ax.plot(x, y, color=bone_colour(i), marker=".", ms=3, label=bone)
    ax_t.set_ylabel("translation error (mm)")
    ax_r.set_ylabel("rotation error (deg)")
    ax_r.set_xlabel("frame")
    ax_r.xaxis.set_major_locator(MaxNLocator(integer=True))
    for ax in (ax_t, ax_r):
        ax.grid(True, alpha=0.3)
        ax.set_ylim(bottom=0)
    if table.bone_names:
        ax_t.legend(fontsize="small", ncol=min(len(table.bone_names), 4))
    ax_t.set_title("Registration error per frame (length of (dx, dy, dz); angle of R_true^T R_est)")
    return save_figure(fig, base)
