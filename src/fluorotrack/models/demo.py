"""Bone models written to disk, and the demo vertebrae of the real CT.

:func:`build_bone_model` runs the whole pipeline for one bone mask -- mesh
(:func:`~fluorotrack.models.meshing.mesh_from_mask`), quality
(:func:`~fluorotrack.models.meshing.mesh_quality`), anatomical frame
(:mod:`fluorotrack.models.anatomy`) -- and writes ``<out>/<name>.<fmt>`` plus
``<out>/<name>.frame.json``. :func:`demo_meshes` does it for T11, T12, L1 and L2 of the real
CT (:func:`fluorotrack.data.fetch_ct`) and re-uses earlier outputs found in the folder.

The meshes are in CT world mm (LPS) as the CT file defines it, so a bone at its CT position
has ``tf_world_bone = identity`` when the world frame is the CT's frame. The CT's field of
view ends at the caudal part of L2 (label voxels on the first slice); its mesh is capped
there.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.models.anatomy import (
    VERTEBRA_REFERENCE_LPS,
    inertia_frame,
    landmark_frame,
    mesh_centroid,
)
from fluorotrack.models.meshing import (
    DEFAULT_TARGET_FACES,
    mesh_from_mask_with_info,
    mesh_quality,
)

#: Bump when the meshing method changes: cached demo outputs of another version are rebuilt.
DEMO_VERSION = "demo-meshes/1"
#: Manifest written beside the demo meshes.
MANIFEST_NAME = "demo-meshes.json"
#: Mesh formats written.
FORMATS = ("stl", "ply", "obj")


@dataclass
class BoneMeshResult:
    """What :func:`build_bone_model` wrote and measured for one bone.

    Attributes
    ----------
    name : str
    mesh_path, frame_path : Path
    quality : dict
        :func:`~fluorotrack.models.meshing.mesh_quality` plus the meshing record
        (``sigma_mm``, ``volume_offset_mm``, ...).
    tf_model_anat : (4, 4) array
    method : str
        ``"inertia"`` or ``"landmarks"``.
    """

    name: str
    mesh_path: Path
    frame_path: Path
    quality: dict[str, Any]
    tf_model_anat: np.ndarray
    method: str
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """Return a JSON-ready summary."""
        return {
            "name": self.name,
            "mesh": str(self.mesh_path),
            "frame": str(self.frame_path),
            "method": self.method,
            "tf_model_anat": np.asarray(self.tf_model_anat).tolist(),
            "quality": self.quality,
        }


def build_bone_model(
    mask: np.ndarray,
    affine: np.ndarray,
    name: str,
    out_dir: str | os.PathLike[str],
    *,
    target_faces: int = DEFAULT_TARGET_FACES,
    fmt: str = "stl",
    reference: np.ndarray | None = None,
    landmarks: Mapping[str, np.ndarray] | None = None,
    recipe: str | None = None,
    provenance: Mapping[str, Any] | None = None,
) -> BoneMeshResult:
    """Mesh one bone mask, measure it, build its frame and write both files.

    Parameters
    ----------
    mask : (I, J, K) array of bool
        The bone's voxels.
    affine : (4, 4) array of float
        Index-to-world map of the mask (the mesh is written in that world frame).
    name : str
        Bone name: the file stem and the frame file's ``bone``.
    out_dir : path-like
        Output folder (created).
    target_faces : int
        Decimation target.
    fmt : str
        ``"stl"``, ``"ply"`` or ``"obj"``.
    reference : (3, 3) array, optional
        Reference directions for the inertia frame (see
        :func:`~fluorotrack.models.anatomy.inertia_frame`).
    landmarks : mapping of str to (3,), optional
        Named landmarks (world mm); with ``recipe`` they define the frame instead of the
        principal axes.
    recipe : str, optional
        Landmark recipe name (:data:`fluorotrack.models.anatomy.RECIPES`).
    provenance : mapping, optional
        Extra keys stored in the frame file (source CT, label...).

    Returns
    -------
    BoneMeshResult
    """
    from fluorotrack.io.meshes import frame_file_for, write_frame_file, write_mesh

    fmt = fmt.lower()
    if fmt not in FORMATS:
        raise InputError(f"format: unknown {fmt!r} (use {', '.join(FORMATS)})")
    vertices, faces, info = mesh_from_mask_with_info(mask, affine, target_faces=target_faces)
    quality: dict[str, Any] = dict(mesh_quality(vertices, faces, mask, affine))
    quality.update(info)
    if landmarks is not None:
        if recipe is None:
            raise InputError(f"{name}: landmarks given without a recipe")
        tf = landmark_frame(landmarks, recipe, mesh_centroid(vertices, faces))
        method = "landmarks"
    else:
        tf = inertia_frame(vertices, faces, reference=reference)
        method = "inertia"
    out_dir = Path(out_dir)
    mesh_path = write_mesh(out_dir / f"{name}.{fmt}", vertices, faces)
    extra: dict[str, Any] = {"quality": quality}
    if method == "landmarks":
        extra["recipe"] = recipe
    elif reference is not None:
        extra["reference_axes"] = np.asarray(reference, dtype=float).tolist()
    extra.update(dict(provenance or {}))
    frame_path = write_frame_file(
        frame_file_for(mesh_path),
        bone=name,
        tf_model_anat=tf,
        method=method,
        landmarks=None if landmarks is None else dict(landmarks),
        extra=extra,
    )
    return BoneMeshResult(
        name=name,
        mesh_path=mesh_path,
        frame_path=frame_path,
        quality=quality,
        tf_model_anat=tf,
        method=method,
    )


def _manifest_key(target_faces: int, fmt: str) -> dict[str, Any]:
    from fluorotrack.data import CT_FILES, VERTEBRAE

    return {
        "version": DEMO_VERSION,
        "target_faces": int(target_faces),
        "format": fmt,
        "bones": dict(VERTEBRAE),
        "mask_sha256": CT_FILES["mask.nii.gz"][1],
    }


def _cached_results(out_dir: Path, key: dict[str, Any]) -> dict[str, BoneMeshResult] | None:
    manifest = out_dir / MANIFEST_NAME
    try:
        doc = json.loads(manifest.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("key") != key:
        return None
    results = {}
    for item in doc.get("bones", []):
        res = BoneMeshResult(
            name=item["name"],
            mesh_path=out_dir / item["mesh"],
            frame_path=out_dir / item["frame"],
            quality=item["quality"],
            tf_model_anat=np.asarray(item["tf_model_anat"], dtype=float),
            method=item["method"],
        )
        if not (res.mesh_path.is_file() and res.frame_path.is_file()):
            return None
        results[res.name] = res
    if set(results) != set(key["bones"]):
        return None
    return results


def demo_results(
    out_dir: str | os.PathLike[str],
    *,
    target_faces: int = DEFAULT_TARGET_FACES,
    fmt: str = "stl",
    quiet: bool = True,
) -> dict[str, BoneMeshResult]:
    """Build (or re-use) the demo vertebrae and return their full records.

    See :func:`demo_meshes`; this variant also returns the quality figures.
    """
    from fluorotrack.data import VERTEBRAE, fetch_ct
    from fluorotrack.models.volume import read_volume

    out_dir = Path(out_dir)
    key = _manifest_key(target_faces, fmt)
    cached = _cached_results(out_dir, key)
    if cached is not None:
        return cached
    paths = fetch_ct(quiet=quiet)
    labels = read_volume(paths.mask)
    results: dict[str, BoneMeshResult] = {}
    for name, label in VERTEBRAE.items():
        results[name] = build_bone_model(
            labels.data == label,
            labels.affine,
            name,
            out_dir,
            target_faces=target_faces,
            fmt=fmt,
            reference=VERTEBRA_REFERENCE_LPS,
            provenance={
                "source": "diffdrr 0.6.1 chest CT (MIT), mask.nii.gz",
                "label": int(label),
                "world": "CT LPS mm",
            },
        )
    entries = []
    for res in results.values():
        entry = res.to_json()
        entry["mesh"], entry["frame"] = res.mesh_path.name, res.frame_path.name
        entries.append(entry)
    doc = {"key": key, "bones": entries}
    tmp = out_dir / (MANIFEST_NAME + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, out_dir / MANIFEST_NAME)
    return results


def demo_meshes(
    out_dir: str | os.PathLike[str],
    *,
    target_faces: int = DEFAULT_TARGET_FACES,
    fmt: str = "stl",
    quiet: bool = True,
) -> dict[str, Path]:
    """Mesh T11, T12, L1 and L2 of the real CT into ``out_dir``.

    Writes ``out_dir/<name>.<fmt>`` (CT world mm, LPS), ``out_dir/<name>.frame.json``
    (inertia frame, x anterior, y left, z cranial; quality figures and provenance) and a
    manifest ``demo-meshes.json``. When the manifest matches this version, the face target
    and the format, and the files exist, nothing is rebuilt.

    Parameters
    ----------
    out_dir : path-like
        Output folder (created).
    target_faces : int
        Faces per mesh.
    fmt : str
        ``"stl"``, ``"ply"`` or ``"obj"``.
    quiet : bool
        Passed to :func:`fluorotrack.data.fetch_ct`.

    Returns
    -------
    dict of str to Path
        Bone name -> mesh file, in the order T11, T12, L1, L2.
    """
    results = demo_results(out_dir, target_faces=target_faces, fmt=fmt, quiet=quiet)
    return {name: res.mesh_path for name, res in results.items()}
