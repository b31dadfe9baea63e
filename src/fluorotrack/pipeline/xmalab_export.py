"""Hand fluorotrack poses to XMALab: 2-D points per camera and rigid-body transformations.

Two files, in the layouts XMALab itself writes (sources in ``docs/interop.md``):

- ``<trial>_2Dpoints.csv``: XMALab's "export 2D points" (``Trial::save2dPoints``, one file,
  header row): one line per frame, for every point and camera the columns
  ``<point>_cam<k>_X,<point>_cam<k>_Y`` (points in order, cameras 1-based in the trial's
  order), ``NaN,NaN`` where the point is not known, separators ``,`` as XMALab writes them
  (:func:`read_points_csv` also reads the `` , `` of hand-edited files). One point per
  bone: its centroid (:func:`fluorotrack.models.anatomy.mesh_centroid`, the origin of its
  anatomical frame) projected into each view with the registered pose. Pixels are
  XMALab's 1-based, y-up ones (``X = u + 1``, ``Y = H - v``: the export's "offset by 1"
  and "y inverted" options), of the undistorted images.
- ``<trial>_rigidbodies.csv``: XMALab's "export rigid body transformations"
  (:func:`fluorotrack.io.xmalab.write_rigid_body_csv`): ``tf_world_bone`` per frame and bone.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fluorotrack.errors import InputError


@dataclass(frozen=True)
class XmalabExportResult:
    """What :func:`export_xmalab` wrote.

    Attributes
    ----------
    points : Path
        The 2-D point CSV.
    rigid_bodies : Path
        The rigid-body CSV.
    n_frames : int
        Lines of data per file.
    bones : list of str
        Points / bodies, in column order.
    """

    points: Path
    rigid_bodies: Path
    n_frames: int
    bones: list[str]

    def to_json(self) -> dict[str, Any]:
        """Return a JSON-ready dict."""
        return {"points": str(self.points), "rigid_bodies": str(self.rigid_bodies),
                "n_frames": self.n_frames, "bones": list(self.bones)}


def centroid_tracks(
    series: dict[str, np.ndarray], centroids: dict[str, np.ndarray], cameras: dict[str, Any]
) -> dict[str, dict[str, np.ndarray]]:
    """Project each bone's centroid into each camera, frame by frame.

    Parameters
    ----------
    series : dict of str to (F, 4, 4)
        ``tf_world_bone`` per frame (NaN where unknown).
    centroids : dict of str to (3,)
        Centroid per bone, model mm.
    cameras : dict of str to Camera
        The views, in order.

    Returns
    -------
    dict
        ``{bone: {camera: (F, 2) fluorotrack pixels}}``, NaN where the pose is unknown or the
        point falls behind the source.
    """
    out: dict[str, dict[str, np.ndarray]] = {}
    for bone, tfs in series.items():
        c = np.append(np.asarray(centroids[bone], float), 1.0)
        world = np.einsum("fij,j->fi", tfs, c)[:, :3]
        per_cam = {}
        for name, camera in cameras.items():
            uvw = np.einsum("ij,fj->fi", camera.P, np.c_[world, np.ones(len(world))])
            with np.errstate(invalid="ignore", divide="ignore"):
                uv = uvw[:, :2] / uvw[:, 2:3]
            uv[~(uvw[:, 2] > 0)] = np.nan
            per_cam[name] = uv
        out[bone] = per_cam
    return out


def write_points_csv(
    path: Path, tracks: dict[str, dict[str, np.ndarray]], heights: dict[str, int]
) -> Path:
    """Write XMALab's 2-D point CSV (header, ``,`` separators, 1-based y-up pixels).

    Parameters
    ----------
    path : Path
        Output file.
    tracks : dict
        ``{point: {camera: (F, 2) fluorotrack pixels}}`` (cameras in the same order for all).
    heights : dict of str to int
        Image height per camera.

    Returns
    -------
    Path
    """
    from fluorotrack.io._files import atomic_write_text

    names = list(tracks)
    cams = list(next(iter(tracks.values())))
    header = []
    for name in names:
        for k, _ in enumerate(cams, start=1):
            header += [f"{name}_cam{k}_X", f"{name}_cam{k}_Y"]
    n = len(next(iter(next(iter(tracks.values())).values())))
    lines = [",".join(header)]
    for f in range(n):
        cells = []
        for name in names:
            for cam in cams:
                u, v = tracks[name][cam][f]
                if np.isfinite(u) and np.isfinite(v):
                    cells += [repr(float(u + 1.0)), repr(float(heights[cam] - v))]
                else:
                    cells += ["NaN", "NaN"]
        lines.append(",".join(cells))
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def read_points_csv(path: str | os.PathLike[str], heights: list[int]) -> dict[str, np.ndarray]:
    """Read an XMALab 2-D point CSV (with header) back to fluorotrack pixels.

    Parameters
    ----------
    path : path-like
        The CSV.
    heights : list of int
        Image height per camera, in column order.

    Returns
    -------
    dict of str to (F, n_cameras, 2)
        Per point; NaN where XMALab wrote ``NaN``.

    Raises
    ------
    InputError
        No header, or a column count that is not 2 per camera and point.
    """
    path = Path(path)
    lines = [ln for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip()]
    if not lines:
        raise InputError(f"{path}: empty 2-D point file")
    header = [c.strip() for c in lines[0].split(",")]
    n_cams = len(heights)
    if len(header) % (2 * n_cams) or not header[0].endswith("_cam1_X"):
        raise InputError(f"{path}: header is not <point>_cam<k>_X,<point>_cam<k>_Y,...")
    names = [header[i][: -len("_cam1_X")] for i in range(0, len(header), 2 * n_cams)]
    data = np.array([[float(c) for c in ln.split(",")] for ln in lines[1:]], dtype=float)
    data = data.reshape(len(lines) - 1, len(names), n_cams, 2)
    out = {}
    for i, name in enumerate(names):
        xy = data[:, i].copy()
        xy[..., 0] -= 1.0
        xy[..., 1] = np.asarray(heights, float)[None, :] - xy[..., 1]
        out[name] = xy
    return out


def export_xmalab(
    result: str | os.PathLike[str],
    out: str | os.PathLike[str],
    trial: str | os.PathLike[str] | None = None,
) -> XmalabExportResult:
    """Write XMALab's 2-D point CSV (bone centroids) and rigid-body CSV from a result.

    Parameters
    ----------
    result : path-like
        A register/track output folder (its ``poses.csv``) or a poses.csv.
    out : path-like
        Output folder (created).
    trial : path-like, optional
        The trial (default: the one the result's ``track.json`` names).

    Returns
    -------
    XmalabExportResult
    """
    from fluorotrack.io.trial import load_trial
    from fluorotrack.io.xmalab import write_rigid_body_csv
    from fluorotrack.models.anatomy import mesh_centroid
    from fluorotrack.pipeline.autoscoper_export import pose_series, result_poses, result_trial

    poses_csv = result_poses(result)
    loaded = load_trial(result_trial(result, trial))
    series = pose_series(poses_csv, list(loaded.bones), loaded.n_frames)
    models = loaded.load_bones()
    centroids = {b: mesh_centroid(models[b].vertices, models[b].faces) for b in series}
    tracks = centroid_tracks(series, centroids, loaded.cameras)
    out = Path(out)
    heights = {name: cam.height for name, cam in loaded.cameras.items()}
    points = write_points_csv(out / f"{loaded.name}_2Dpoints.csv", tracks, heights)
    bodies = write_rigid_body_csv(out / f"{loaded.name}_rigidbodies.csv", series,
                                  header=True, frame_column=False)
    return XmalabExportResult(points=points, rigid_bodies=bodies, n_frames=loaded.n_frames,
                              bones=list(series))
