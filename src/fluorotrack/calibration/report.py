"""Output of a calibration: trial cameras, XMALab DLT, MayaCam, report, overlay images.

:func:`write_outputs` writes into one folder::

    cameras.toml              [cameras.NAME] projection (+ trapezoid), ready for a trial
    dlt.csv                   XMALab DLT CSV of the raw images, one column per camera
    mayacam/<cam>.txt         MayaCam 2.0 of the raw images
    report.md, report.json    figures (reprojection px, 3D bead error mm, hold-out)
    overlays/<cam>/<placement>.png
                              detected beads (green circles) and model beads projected
                              through the raw P (red crosses: matched; yellow: unmatched)
"""

from __future__ import annotations

import json
import math
import os
from datetime import UTC, datetime
from pathlib import Path

import cv2
import numpy as np

from fluorotrack.calibration.solve import CalibrationResult, load_image
from fluorotrack.geometry.camera import decompose_projection, project_points
from fluorotrack.imaging.edges import to_8bit
from fluorotrack.io._files import atomic_path, atomic_write_text
from fluorotrack.io.mayacam import write_mayacam
from fluorotrack.io.xmalab import write_dlt_csv

__all__ = ["cameras_toml", "report_markdown", "write_outputs", "write_overlay"]

_GREEN = (60, 220, 60)
_RED = (40, 40, 255)
_YELLOW = (0, 220, 255)
_SHIFT = 4  # sub-pixel drawing: coordinates in 1/16 px


def cameras_toml(result: CalibrationResult) -> str:
    """Return the ``[cameras.*]`` TOML block of a calibration (with a comment header)."""
    from fluorotrack.io.cameras import CameraEntry, dumps_cameras_toml

    entries = [CameraEntry(name, cam.projection, trapezoid=cam.trapezoid)
               for name, cam in result.cameras.items()]
    header = (
        f"fluorotrack calibrate {result.layout.root}\n"
        f"{datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC')}\n"
        "Paste into trial.toml and add images = \"<frames of this camera>\" per camera.\n"
        "projection: world mm -> pixels of the images registration uses (corrected by\n"
        "trapezoid, raw -> corrected pixels, where that key is present).\n"
    )
    return dumps_cameras_toml(entries, header=header)


def _fmt(value: float | None, digits: int = 3) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def report_markdown(result: CalibrationResult) -> str:
    """Return the human report of a calibration (Markdown)."""
    s = result.summary()
    lines = [
        "# Calibration report",
        "",
        f"Folder: `{result.layout.root}`, {len(result.layout.placements)} placements, "
        f"objects {', '.join(sorted(result.layout.objects))}, {s['seconds']:.1f} s.",
        "",
        "## Cameras",
        "",
        "| camera | beads | rejected | reprojection RMS px | max px | raw RMS px | tilt deg "
        "| trapezoid | source (mm) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, c in s["cameras"].items():
        src = ", ".join(f"{x:.1f}" for x in c["source_position_mm"])
        lines.append(
            f"| {name} | {c['n_beads']} | {c['n_rejected']} | {c['reprojection_rms_px']:.3f} "
            f"| {c['reprojection_max_px']:.3f} | {c['reprojection_rms_raw_px']:.3f} "
            f"| {c['tilt_deg']:.3f} | {'yes' if c['trapezoid'] else 'no'} | {src} |"
        )
    hold = s["holdout"]
    lines += [
        "",
        "## Calibration error (3D reconstruction of beads)",
        "",
        f"- All beads seen by two cameras ({s['n_beads_3d']}): "
        f"{_fmt(s['bead_error_mean_mm'])} +- {_fmt(s['bead_error_sd_mm'])} mm "
        f"(max {_fmt(s['bead_error_max_mm'])} mm).",
        f"- Hold-out ({hold['folds']}-fold, seed {hold['seed']}, {hold['n']} beads each "
        f"triangulated with cameras fitted without it): {_fmt(hold['mean_mm'])} +- "
        f"{_fmt(hold['sd_mm'])} mm (max {_fmt(hold['max_mm'])} mm).",
        "",
        "## Placements",
        "",
        "| placement | object | " + " | ".join(f"{c} matched/beads (detected)"
                                             for c in result.cameras) + " |",
        "|---|---|" + "---|" * len(result.cameras),
    ]
    for pl in result.layout.placements:
        cells = []
        for cam in result.cameras:
            e = s["placements"][pl.name].get(cam)
            cells.append("-" if e is None else f"{e['matched']}/{e['beads']} ({e['detected']})")
        lines.append(f"| {pl.name} | {pl.object} | " + " | ".join(cells) + " |")
    if s["notes"]:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in s["notes"]]
    return "\n".join(lines) + "\n"


def _point(uv: np.ndarray) -> tuple[int, int]:
    return int(round(uv[0] * (1 << _SHIFT))), int(round(uv[1] * (1 << _SHIFT)))


def write_overlay(
    path: str | os.PathLike[str],
    image: np.ndarray,
    detected: np.ndarray,
    projected: np.ndarray,
    matched: np.ndarray,
    *,
    radius_px: float = 6.0,
) -> Path:
    """Draw detected beads and projected model beads on an image; write a PNG.

    Parameters
    ----------
    path : path-like
        Output ``.png``.
    image : (H, W) array
        The raw frame (windowed to 8 bits for display).
    detected : (K, 2) array
        Detected bead centres (green circles).
    projected : (M, 2) array
        Model beads projected through the camera (crosses).
    matched : (M,) array of bool
        Which model beads were used (red) or not (yellow).
    radius_px : float
        Circle radius, pixels.

    Returns
    -------
    Path
    """
    path = Path(path)
    rgb = cv2.cvtColor(to_8bit(image), cv2.COLOR_GRAY2BGR)
    thick = max(1, int(round(min(image.shape) / 700)))
    r = int(round(radius_px * (1 << _SHIFT)))
    for uv in np.asarray(detected).reshape(-1, 2):
        cv2.circle(rgb, _point(uv), r, _GREEN, thick, cv2.LINE_AA, _SHIFT)
    arm = radius_px * 0.8
    for uv, used in zip(np.asarray(projected).reshape(-1, 2), matched, strict=True):
        if not np.all(np.isfinite(uv)):
            continue
        colour = _RED if used else _YELLOW
        for du, dv in ((arm, 0.0), (0.0, arm)):
            a = _point(uv - [du, dv])
            b = _point(uv + [du, dv])
            cv2.line(rgb, a, b, colour, thick, cv2.LINE_AA, _SHIFT)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), rgb):
            raise OSError(f"{path}: could not write the PNG")
    return path


def write_outputs(
    result: CalibrationResult, out_dir: str | os.PathLike[str], *, overlays: bool = True
) -> dict[str, Path | list[Path]]:
    """Write every output of a calibration into ``out_dir``.

    Parameters
    ----------
    result : CalibrationResult
    out_dir : path-like
        Created if missing; files of the same names are replaced.
    overlays : bool
        Also write one PNG per image.

    Returns
    -------
    dict
        Paths written: ``cameras``, ``dlt``, ``mayacam`` (list), ``report_md``,
        ``report_json``, ``overlays`` (list).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path | list[Path]] = {}
    cams_path = out / "cameras.toml"
    atomic_write_text(cams_path, cameras_toml(result))
    paths["cameras"] = cams_path
    cams = list(result.cameras.values())
    paths["dlt"] = write_dlt_csv(
        out / "dlt.csv", [c.projection_raw for c in cams], [c.height for c in cams]
    )
    paths["mayacam"] = [
        write_mayacam(out / "mayacam" / f"{c.name}.txt", c.camera_raw, version=2) for c in cams
    ]
    summary = result.summary()
    summary["outputs"] = {
        "cameras": "cameras.toml", "dlt": "dlt.csv",
        "mayacam": [f"mayacam/{c.name}.txt" for c in cams],
    }
    json_path = out / "report.json"
    md_path = out / "report.md"
    atomic_write_text(md_path, report_markdown(result))
    paths["report_md"] = md_path
    pngs: list[Path] = []
    if overlays:
        diameter = result.layout.bead_diameter_mm
        for cam in cams:
            used = {(int(k), int(b)) for k, b in cam.observations}
            K, _, _ = decompose_projection(cam.projection_raw)
            focal = math.sqrt(K[0, 0] * K[1, 1])
            for k, pl in enumerate(result.layout.placements):
                if pl.name not in result.detections.get(cam.name, {}):
                    continue
                world = result.layout.world_beads(pl)
                proj = project_points(cam.projection_raw, world)
                matched = np.array([(k, b) in used for b in range(len(world))])
                radius = 6.0
                if diameter is not None:
                    depth = np.abs(cam.projection_raw[2, :3] @ world.mean(axis=0)
                                   + cam.projection_raw[2, 3])
                    radius = max(3.0, 0.5 * diameter * focal / depth + 3.0)
                pngs.append(write_overlay(
                    out / "overlays" / cam.name / f"{pl.name}.png",
                    load_image(pl.images[cam.name]), result.detections[cam.name][pl.name],
                    proj, matched, radius_px=radius,
                ))
        summary["outputs"]["overlays"] = [str(p.relative_to(out)) for p in pngs]
    paths["overlays"] = pngs
    atomic_write_text(json_path, json.dumps(summary, indent=1) + "\n")
    paths["report_json"] = json_path
    return paths
