"""Bone models written to disk, and the demo vertebrae of the real CT (pipeline layer).

:func:`build_bone_model` runs the whole pipeline for one bone mask -- mesh
(:func:`~fluorotrack.models.meshing.mesh_from_mask`), quality
(:func:`~fluorotrack.models.meshing.mesh_quality`), anatomical frame
(:mod:`fluorotrack.models.anatomy`) -- and writes ``<out>/<name>.<fmt>`` plus
``<out>/<name>.frame.json``. :func:`demo_meshes` does it for T11, T12, L1 and L2 of the real
CT (:func:`fluorotrack.data.fetch_ct`) and re-uses earlier outputs found in the folder;
it also writes each bone's CT volume ``<out>/<name>.nii.gz``
(:func:`~fluorotrack.models.volume.crop_to_mask`: the plain CT in HU on its own grid, the
bone's label box plus ``BONE_VOLUME_MARGIN_MM``, in the meshes' coordinates).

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
from fluorotrack.pipeline.progress import SILENT, Reporter

#: Bump when the meshing method changes: cached demo outputs of another version are rebuilt.
DEMO_VERSION = "demo-meshes/2"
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


def _code_hash() -> str:
    """Short hash of the sources that shape the demo meshes (so stale caches rebuild).

    The modules that read, segment and mesh the CT, compute the frames and write the files
    (:func:`fluorotrack.io._files.source_hash`: with what they import, numba kernels
    included) and this file itself, but not the modules this file imports only to report or
    draw: the key changes with the meshes, not with every edit of the pipeline layer (the
    test cache of the meshes is shared by every checkout of the machine).
    """
    import hashlib

    from fluorotrack.io._files import file_sha256, source_hash

    shaping = source_hash("fluorotrack.models.volume", "fluorotrack.models.segmentation",
                          "fluorotrack.models.meshing", "fluorotrack.models.anatomy",
                          "fluorotrack.io.meshes")
    return hashlib.sha256((shaping + file_sha256(__file__)).encode()).hexdigest()[:16]


def _manifest_key(target_faces: int, fmt: str) -> dict[str, Any]:
    from fluorotrack.data import CT_FILES, VERTEBRAE

    return {
        "version": DEMO_VERSION,
        "code": _code_hash(),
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


def bone_volume_path(mesh_path: str | os.PathLike[str]) -> Path:
    """Return where a bone's CT volume lies beside its mesh: ``<folder>/<bone>.nii.gz``."""
    from fluorotrack.models.volume import BONE_VOLUME_SUFFIX

    mesh_path = Path(mesh_path)
    return mesh_path.with_name(mesh_path.stem + BONE_VOLUME_SUFFIX)


def write_volume_beside_mesh(ct: Any, mask: np.ndarray, mesh_path: str | os.PathLike[str]
                             ) -> Path:
    """Write the CT around one bone's mask beside its mesh (see :func:`bone_volume_path`).

    Parameters
    ----------
    ct : Volume
        The CT the mask was made on (values in HU, written unchanged).
    mask : (I, J, K) array of bool
        The bone's voxels on the CT's grid.
    mesh_path : path-like
        The bone's mesh file.

    Returns
    -------
    Path
    """
    from fluorotrack.models.volume import crop_to_mask, write_bone_volume

    return write_bone_volume(bone_volume_path(mesh_path), crop_to_mask(ct, mask))


def _write_demo_volumes(results: Mapping[str, BoneMeshResult], quiet: bool, *,
                        missing_only: bool) -> None:
    from fluorotrack.data import VERTEBRAE, fetch_ct
    from fluorotrack.models.segmentation import mask_from_label
    from fluorotrack.models.volume import read_volume

    if missing_only and all(bone_volume_path(r.mesh_path).is_file() for r in results.values()):
        return
    paths = fetch_ct(quiet=quiet)
    ct, labels = read_volume(paths.ct), read_volume(paths.mask)
    for name, res in results.items():
        write_volume_beside_mesh(ct, mask_from_label(labels, VERTEBRAE[name]), res.mesh_path)


def demo_results(
    out_dir: str | os.PathLike[str],
    *,
    target_faces: int = DEFAULT_TARGET_FACES,
    fmt: str = "stl",
    quiet: bool = True,
    volumes: bool = True,
) -> dict[str, BoneMeshResult]:
    """Build (or re-use) the demo vertebrae and return their full records.

    See :func:`demo_meshes`; this variant also returns the quality figures. ``volumes``:
    write (or keep) each bone's CT volume beside its mesh.
    """
    from fluorotrack.data import VERTEBRAE, fetch_ct
    from fluorotrack.models.segmentation import mask_from_label
    from fluorotrack.models.volume import read_volume

    out_dir = Path(out_dir)
    key = _manifest_key(target_faces, fmt)
    cached = _cached_results(out_dir, key)
    if cached is not None:
        if volumes:
            _write_demo_volumes(cached, quiet, missing_only=True)
        return cached
    paths = fetch_ct(quiet=quiet)
    labels = read_volume(paths.mask)
    results: dict[str, BoneMeshResult] = {}
    for name, label in VERTEBRAE.items():
        results[name] = build_bone_model(
            mask_from_label(labels, label),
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
    if volumes:
        _write_demo_volumes(results, quiet, missing_only=False)
    entries = []
    for res in results.values():
        entry = res.to_json()
        entry["mesh"], entry["frame"] = res.mesh_path.name, res.frame_path.name
        entries.append(entry)
    doc = {"key": key, "bones": entries}
    from fluorotrack.io._files import atomic_write_text

    atomic_write_text(out_dir / MANIFEST_NAME, json.dumps(doc, indent=2) + "\n")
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
    (inertia frame, x anterior, y left, z cranial; quality figures and provenance), the
    bone's CT volume ``out_dir/<name>.nii.gz`` and a manifest ``demo-meshes.json``. When
    the manifest matches this version, the face target and the format, and the files exist,
    nothing is rebuilt (missing volumes are written).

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


@dataclass
class MeshRun:
    """What :func:`mesh_demo` or :func:`mesh_bones` wrote.

    Attributes
    ----------
    output : Path
    png : Path
        The picture of the meshes (two views).
    results : dict of str to BoneMeshResult
    volumes : dict of str to Path
        The bone CT volumes written beside the meshes (bones without one are absent).
    """

    output: Path
    png: Path
    results: dict[str, BoneMeshResult]
    volumes: dict[str, Path] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """Return the summary ``fluorotrack mesh --json`` prints."""
        return {"output": str(self.output), "png": str(self.png),
                "bones": [{**res.to_json(), "volume": str(self.volumes[name])
                           if name in self.volumes else None}
                          for name, res in self.results.items()]}


def _with_png(out_dir: Path, results: dict[str, BoneMeshResult], title: str,
              volumes: bool) -> MeshRun:
    from fluorotrack.io.meshes import read_mesh
    from fluorotrack.report.mesh_figure import render_meshes_png

    png = render_meshes_png({name: read_mesh(res.mesh_path) for name, res in results.items()},
                            out_dir / "meshes.png", title=title)
    paths = {name: bone_volume_path(res.mesh_path) for name, res in results.items()}
    paths = {name: path for name, path in paths.items() if volumes and path.is_file()}
    return MeshRun(out_dir, png, results, paths)


def mesh_demo(
    out_dir: str | os.PathLike[str],
    *,
    target_faces: int = DEFAULT_TARGET_FACES,
    fmt: str = "stl",
    volumes: bool = True,
    reporter: Reporter = SILENT,
) -> MeshRun:
    """Mesh (or re-use) T11, T12, L1, L2 of the real CT into ``out_dir``, with their picture.

    See :func:`demo_meshes` for the files and the cache; ``volumes``: also each bone's CT
    volume beside its mesh.
    """
    out = Path(out_dir)
    reporter.message(f"meshing T11, T12, L1, L2 of the real CT into {out}")
    results = demo_results(out, target_faces=target_faces, fmt=fmt, quiet=False,
                           volumes=volumes)
    return _with_png(out, results, "fluorotrack demo vertebrae (diffdrr 0.6.1 chest CT)",
                     volumes)


@dataclass(frozen=True)
class MeshOptions:
    """How :func:`mesh_bones` finds and meshes the bones of a CT.

    Either ``labels`` with ``bones`` (name -> label), or ``threshold`` with ``seeds``
    (name -> world point in the bone).

    Attributes
    ----------
    labels : Path or None
        Label map on the CT's grid.
    bones : mapping of str to int
    threshold : float or None
        Lower HU threshold.
    upper : float or None
        Upper HU threshold.
    seeds : mapping of str to (3,) array
    landmarks : mapping
        Bone -> ``{"recipe": str, "points": {name: (3,) array}}``: a landmark frame instead
        of the inertia frame.
    reference : (3, 3) array or None
        Sign/order rule of the inertia frame
        (:data:`~fluorotrack.models.anatomy.VERTEBRA_REFERENCE_LPS`), None: principal axes.
    target_faces : int
    fmt : str
    spacing : (3,) tuple of float, optional
        Voxel size (mm) of a TIFF-stack CT, which holds none.
    volumes : bool
        Also write each bone's CT volume ``<bone>.nii.gz`` beside its mesh.
    """

    labels: Path | None = None
    bones: Mapping[str, int] = field(default_factory=dict)
    threshold: float | None = None
    upper: float | None = None
    seeds: Mapping[str, np.ndarray] = field(default_factory=dict)
    landmarks: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    reference: np.ndarray | None = None
    target_faces: int = DEFAULT_TARGET_FACES
    fmt: str = "stl"
    spacing: tuple[float, float, float] | None = None
    volumes: bool = True


def _mask_jobs(ct_path: Path, options: MeshOptions
               ) -> tuple[np.ndarray, list[tuple[str, Any]], Any]:
    """Return the affine, ``(name, make_mask)`` per bone and the CT for the bone volumes.

    Everything is checked before any meshing; the CT is None without ``options.volumes``.
    """
    from fluorotrack.models.segmentation import mask_from_label, mask_from_threshold
    from fluorotrack.models.volume import read_volume, world_to_index

    jobs: list[tuple[str, Any]] = []
    if options.labels is not None:
        labels = read_volume(options.labels, spacing=options.spacing)
        affine = labels.affine
        ct = None
        if options.volumes:
            ct = read_volume(ct_path, spacing=options.spacing)
            if ct.shape != labels.shape or not np.allclose(ct.affine, affine, atol=1e-3):
                raise InputError(f"{options.labels}: not on the grid of the CT {ct_path} "
                                 "(shape or geometry differ); the bone volumes need both "
                                 "on one grid (or --no-volume)")
        for name, label in options.bones.items():  # fail before any work is done
            if not np.any(labels.data == label):
                raise InputError(f"{options.labels}: label {label} of bone {name} is not in "
                                 "the label map")
        for name, label in options.bones.items():
            jobs.append((name, lambda label=label: mask_from_label(labels, label)))
        return affine, jobs, ct
    ct = read_volume(ct_path, spacing=options.spacing)
    for name, seed in options.seeds.items():
        ijk = np.rint(world_to_index(ct, seed))
        if np.any(ijk < 0) or np.any(ijk >= np.asarray(ct.shape)):
            raise InputError(f"--seed {name}: {seed.tolist()} is outside the CT {ct_path}")
    for name, seed in options.seeds.items():
        jobs.append((name, lambda seed=seed: mask_from_threshold(
            ct, options.threshold, seed, upper=options.upper)))
    return ct.affine, jobs, ct if options.volumes else None


def mesh_bones(
    ct_path: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    options: MeshOptions,
    *,
    landmarks_source: str | os.PathLike[str] | None = None,
    reporter: Reporter = SILENT,
) -> MeshRun:
    """Mesh the bones of a CT into ``out_dir`` (meshes, frame files, volumes, ``meshes.png``).

    Parameters
    ----------
    ct_path : path-like
        The CT volume.
    out_dir : path-like
        Output folder (created).
    options : MeshOptions
    landmarks_source : path-like, optional
        Where ``options.landmarks`` came from (named in the error about unknown bones).
    reporter : Reporter
        Receives the progress of the bones.
    """
    ct_path, out = Path(ct_path), Path(out_dir)
    affine, jobs, volume_ct = _mask_jobs(ct_path, options)
    unknown = set(options.landmarks) - {name for name, _ in jobs}
    if unknown:
        raise InputError(f"{landmarks_source}: landmarks for unknown bone(s) "
                         f"{', '.join(sorted(unknown))}")
    results = {}
    with reporter.progress("meshing", len(jobs), unit="bones") as advance:
        for name, make_mask in jobs:
            lm = options.landmarks.get(name)
            mask = make_mask()
            results[name] = build_bone_model(
                mask, affine, name, out, target_faces=options.target_faces,
                fmt=options.fmt, reference=options.reference,
                landmarks=None if lm is None else lm["points"],
                recipe=None if lm is None else lm["recipe"],
                provenance={"source": str(options.labels or ct_path)},
            )
            if volume_ct is not None:
                write_volume_beside_mesh(volume_ct, mask, results[name].mesh_path)
            advance()
    return _with_png(out, results, f"bone models of {ct_path.name}", options.volumes)
