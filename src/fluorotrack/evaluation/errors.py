"""Registration errors against truth, per frame and bone, and their summaries.

The error of an estimated pose is measured as in Ito et al. (2015), Tables 1 and 2:

- translation: the displacement of the bone's origin (the mesh centroid, origin of the
  anatomical frame ``tf_model_anat``) from its true position, expressed in the bone's
  *true* anatomical axes, ``(dx, dy, dz)`` in mm;
- rotation: the y-x-z Euler angles (:data:`fluorotrack.geometry.euler.PAPER_SEQUENCE`) of
  ``R_true^T R_est``, where ``R`` are the orientations of the anatomical frames in world
  (``tf_world_bone @ tf_model_anat``); reported as ``theta`` (about x), ``phi`` (about y)
  and ``psi`` (about z), degrees.

Summaries follow the paper: means and standard deviations of the *absolute* errors per bone,
grouped into articulated and unarticulated bones, plus pooled translation (``|dx|``,
``|dy|``, ``|dz|`` together) and rotation (``|theta|``, ``|phi|``, ``|psi|`` together)
statistics, the worst frame and the count of truth frames with no result or a failed one.
Standard deviations are sample standard deviations (``ddof=1``; 0 for a single value).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.geometry.euler import PAPER_SEQUENCE, euler_from_matrix
from fluorotrack.geometry.transforms import rotation_angle_deg

#: Per-axis error names in table order, with their units.
AXES: tuple[tuple[str, str], ...] = (
    ("dx", "mm"),
    ("dy", "mm"),
    ("dz", "mm"),
    ("theta", "deg"),
    ("phi", "deg"),
    ("psi", "deg"),
)

#: Status values (lower case) of ``poses.csv`` rows that mean the frame failed.
FAILED_STATUSES: frozenset[str] = frozenset({"failed", "fail", "lost", "error", "diverged"})


def anatomical_errors(
    tf_world_bone_true: np.ndarray,
    tf_world_bone_est: np.ndarray,
    tf_model_anat: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the translation and rotation errors of estimated poses.

    Parameters
    ----------
    tf_world_bone_true, tf_world_bone_est : (..., 4, 4) array of float
        True and estimated bone-model-to-world transforms.
    tf_model_anat : (4, 4) array of float
        The bone's anatomical frame in model coordinates (origin at the centroid).

    Returns
    -------
    translation : (..., 3) array of float
        ``(dx, dy, dz)``: estimated minus true origin, in the true anatomical axes, mm.
    rotation : (..., 3) array of float
        ``(theta, phi, psi)``: angles about x, y and z of the y-x-z Euler decomposition of
        ``R_true^T R_est``, degrees.
    angle_deg : (...) array of float
        Rotation angle of ``R_true^T R_est``, degrees.
    """
    true = np.asarray(tf_world_bone_true, dtype=np.float64) @ tf_model_anat
    est = np.asarray(tf_world_bone_est, dtype=np.float64) @ tf_model_anat
    r_true = true[..., :3, :3]
    r_true_t = np.swapaxes(r_true, -1, -2)
    delta = est[..., :3, 3] - true[..., :3, 3]
    translation = np.einsum("...ij,...j->...i", r_true_t, delta)
    r_err = r_true_t @ est[..., :3, :3]
    phi_theta_psi = euler_from_matrix(r_err, seq=PAPER_SEQUENCE, degrees=True)
    rotation = phi_theta_psi[..., [1, 0, 2]]
    return translation, rotation, np.asarray(rotation_angle_deg(r_err), dtype=np.float64)


@dataclass(frozen=True)
class ErrorTable:
    """Errors of every evaluated (frame, bone), in columns.

    Attributes
    ----------
    frames : (n,) array of int
        Frame index of each row.
    bones : tuple of str
        Bone name of each row.
    translation : (n, 3) array of float
        ``dx, dy, dz`` in the true anatomical axes, mm (signed).
    rotation : (n, 3) array of float
        ``theta, phi, psi``, degrees (signed).
    distance_mm : (n,) array of float
        Length of the translation error vector.
    angle_deg : (n,) array of float
        Rotation angle of ``R_true^T R_est``.
    status : tuple of str
        Status of the result row (``""`` when the result file has no status column).
    bone_names : tuple of str
        The bones of the truth, in order.
    missing : dict of str to list of int
        Per bone, the truth frames with no (finite) result.
    failed : dict of str to list of int
        Per bone, the truth frames the tracker reported as failed (with or without a row).
    """

    frames: np.ndarray
    bones: tuple[str, ...]
    translation: np.ndarray
    rotation: np.ndarray
    distance_mm: np.ndarray
    angle_deg: np.ndarray
    status: tuple[str, ...]
    bone_names: tuple[str, ...]
    missing: dict[str, list[int]] = field(default_factory=dict)
    failed: dict[str, list[int]] = field(default_factory=dict)

    def rows(self) -> list[dict[str, Any]]:
        """Return one plain dict per evaluated (frame, bone), for CSV or JSON."""
        out = []
        for n in range(len(self.bones)):
            row: dict[str, Any] = {
                "frame": int(self.frames[n]),
                "bone": self.bones[n],
                "status": self.status[n],
            }
            values = np.concatenate([self.translation[n], self.rotation[n]])
            for (name, _unit), value in zip(AXES, values, strict=True):
                row[name] = float(value)
            row["distance_mm"] = float(self.distance_mm[n])
            row["angle_deg"] = float(self.angle_deg[n])
            out.append(row)
        return out

    def select(self, bones: Iterable[str]) -> np.ndarray:
        """Return the boolean row mask of the given bones."""
        wanted = set(bones)
        return np.array([b in wanted for b in self.bones], dtype=bool)


def is_failed_status(status: str) -> bool:
    """Return True when a ``poses.csv`` status value marks a failed frame."""
    return status.strip().lower() in FAILED_STATUSES


def compute_errors(
    truth: Mapping[str, Mapping[int, np.ndarray]],
    result: Mapping[str, Mapping[int, np.ndarray]],
    anatomical_frames: Mapping[str, np.ndarray],
    *,
    status: Mapping[tuple[int, str], str] | None = None,
) -> ErrorTable:
    """Compare result poses with truth for every truth frame of every truth bone.

    Parameters
    ----------
    truth, result : mapping of bone name to mapping of frame to (4, 4) array
        ``tf_world_bone`` per bone and frame (as :func:`fluorotrack.io.poses.poses_by_bone`
        returns). Bones of the result absent from the truth are ignored.
    anatomical_frames : mapping of bone name to (4, 4) array
        ``tf_model_anat`` of each truth bone (``BoneModel.tf_model_anat``).
    status : mapping of (frame, bone) to str, optional
        Status of each (frame, bone) the tracker reported: the ``status`` column of
        ``poses.csv`` and, for frames without a row, the failures of ``frames.jsonl``.
        Frames with a failure status (:func:`is_failed_status`) are counted in ``failed``;
        those that still have a pose are evaluated too.

    Returns
    -------
    ErrorTable
        One row per truth (frame, bone) that has a finite result pose.

    Raises
    ------
    InputError
        If a truth bone has no anatomical frame or truth and result share no bone.
    """
    status = status or {}
    bone_names = tuple(truth)
    if not bone_names:
        raise InputError("truth: no poses")
    if not any(b in result for b in bone_names):
        raise InputError(
            f"result: none of the truth bones {', '.join(bone_names)} has a pose in the result"
        )
    frames: list[int] = []
    bones: list[str] = []
    trans: list[np.ndarray] = []
    rots: list[np.ndarray] = []
    angles: list[np.ndarray] = []
    statuses: list[str] = []
    missing: dict[str, list[int]] = {}
    failed: dict[str, list[int]] = {}
    for bone in bone_names:
        if bone not in anatomical_frames:
            raise InputError(f"{bone}: no anatomical frame (bone model) for this truth bone")
        tf_model_anat = np.asarray(anatomical_frames[bone], dtype=np.float64)
        est_by_frame = result.get(bone, {})
        keys = sorted(int(k) for k in truth[bone])
        have = [
            k for k in keys if k in est_by_frame and np.all(np.isfinite(est_by_frame[k]))
        ]
        have_set = set(have)
        missing[bone] = [k for k in keys if k not in have_set]
        failed[bone] = [k for k in keys if is_failed_status(status.get((k, bone), ""))]
        if not have:
            continue
        t_true = np.stack([np.asarray(truth[bone][k], dtype=np.float64) for k in have])
        t_est = np.stack([np.asarray(est_by_frame[k], dtype=np.float64) for k in have])
        d, r, angle = anatomical_errors(t_true, t_est, tf_model_anat)
        frames.extend(have)
        bones.extend([bone] * len(have))
        trans.append(d)
        rots.append(r)
        angles.append(np.atleast_1d(angle))
        statuses.extend(status.get((k, bone), "") for k in have)
    translation = np.concatenate(trans) if trans else np.zeros((0, 3))
    rotation = np.concatenate(rots) if rots else np.zeros((0, 3))
    return ErrorTable(
        frames=np.asarray(frames, dtype=np.int64),
        bones=tuple(bones),
        translation=translation,
        rotation=rotation,
        distance_mm=np.linalg.norm(translation, axis=1),
        angle_deg=np.concatenate(angles) if angles else np.zeros(0),
        status=tuple(statuses),
        bone_names=bone_names,
        missing=missing,
        failed=failed,
    )


def _mean_sd(values: np.ndarray) -> tuple[float, float]:
    values = np.asarray(values, dtype=np.float64).ravel()
    if values.size == 0:
        return float("nan"), float("nan")
    sd = float(np.std(values, ddof=1)) if values.size > 1 else 0.0
    return float(np.mean(values)), sd


def _summary_of(table: ErrorTable, mask: np.ndarray) -> dict[str, Any]:
    """Statistics of the rows in ``mask`` (absolute errors)."""
    abs_t = np.abs(table.translation[mask])
    abs_r = np.abs(table.rotation[mask])
    t_mean, t_sd = _mean_sd(abs_t)
    r_mean, r_sd = _mean_sd(abs_r)
    out: dict[str, Any] = {
        "n": int(mask.sum()),
        "translation_mean_mm": t_mean,
        "translation_sd_mm": t_sd,
        "rotation_mean_deg": r_mean,
        "rotation_sd_deg": r_sd,
    }
    columns = np.concatenate([abs_t, abs_r], axis=1) if mask.any() else np.zeros((0, 6))
    for col, (name, unit) in enumerate(AXES):
        mean, sd = _mean_sd(columns[:, col])
        out[f"{name}_mean_{unit}"] = mean
        out[f"{name}_sd_{unit}"] = sd
    idx = np.flatnonzero(mask)
    if idx.size:
        i_mm = idx[int(np.argmax(table.distance_mm[idx]))]
        i_deg = idx[int(np.argmax(table.angle_deg[idx]))]
        out["worst_mm"] = float(table.distance_mm[i_mm])
        out["worst_mm_frame"] = int(table.frames[i_mm])
        out["worst_mm_bone"] = table.bones[i_mm]
        out["worst_deg"] = float(table.angle_deg[i_deg])
        out["worst_deg_frame"] = int(table.frames[i_deg])
        out["worst_deg_bone"] = table.bones[i_deg]
    else:
        out.update(
            worst_mm=float("nan"),
            worst_mm_frame=None,
            worst_mm_bone=None,
            worst_deg=float("nan"),
            worst_deg_frame=None,
            worst_deg_bone=None,
        )
    return out


def summarize_errors(
    table: ErrorTable,
    *,
    unarticulated: Iterable[str] = (),
) -> dict[str, Any]:
    """Summarise an error table as in the paper's Tables 1 and 2.

    Parameters
    ----------
    table : ErrorTable
        Output of :func:`compute_errors`.
    unarticulated : iterable of str
        Bones imaged alone (the paper's "unarticulated bones"). A truth with a single bone
        is unarticulated whatever is given here.

    Returns
    -------
    dict
        Over all bones and frames: ``n``, ``translation_mean_mm``, ``translation_sd_mm``
        (pooled absolute ``dx, dy, dz``), ``rotation_mean_deg``, ``rotation_sd_deg``
        (pooled absolute ``theta, phi, psi``), ``<axis>_mean_<unit>`` / ``<axis>_sd_<unit>``
        per axis, ``worst_mm`` / ``worst_deg`` (largest error-vector length / rotation
        angle of any frame) with their ``_frame`` and ``_bone``, ``missing`` (truth frames
        with no result), ``failed`` (truth frames reported failed, usually also missing);
        ``bones`` maps each bone to the same statistics plus ``articulated`` (bool), ``missing`` and
        ``failed``; ``groups`` holds ``articulated`` and ``unarticulated`` summaries of the
        bones in each group (absent when the group is empty).

    Raises
    ------
    InputError
        If an ``unarticulated`` name is not a bone of the truth.
    """
    unarticulated = set(unarticulated)
    unknown = unarticulated - set(table.bone_names)
    if unknown:
        raise InputError(
            f"--unarticulated: {', '.join(sorted(unknown))} not among the truth bones "
            f"({', '.join(table.bone_names)})"
        )
    if len(table.bone_names) == 1:
        unarticulated = set(table.bone_names)
    all_rows = np.ones(len(table.bones), dtype=bool)
    summary = _summary_of(table, all_rows)
    summary["missing"] = sum(len(v) for v in table.missing.values())
    summary["failed"] = sum(len(v) for v in table.failed.values())
    bones: dict[str, Any] = {}
    for bone in table.bone_names:
        entry = _summary_of(table, table.select([bone]))
        entry["articulated"] = bone not in unarticulated
        entry["missing"] = len(table.missing.get(bone, []))
        entry["failed"] = len(table.failed.get(bone, []))
        entry["missing_frames"] = list(table.missing.get(bone, []))
        entry["failed_frames"] = list(table.failed.get(bone, []))
        bones[bone] = entry
    summary["bones"] = bones
    groups: dict[str, Any] = {}
    for group, members in (
        ("articulated", [b for b in table.bone_names if b not in unarticulated]),
        ("unarticulated", [b for b in table.bone_names if b in unarticulated]),
    ):
        if members:
            entry = _summary_of(table, table.select(members))
            entry["bones"] = members
            groups[group] = entry
    summary["groups"] = groups
    return summary
