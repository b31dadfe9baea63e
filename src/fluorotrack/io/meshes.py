"""Triangle meshes (STL, PLY, OBJ) and bone frame files (``fluorotrack-frame/1``).

A bone model is a closed triangle mesh in model coordinates (mm). Its anatomical frame is
stored beside it in ``<mesh without suffix>.frame.json``::

    {
      "format": "fluorotrack-frame/1",
      "bone": "L1",
      "method": "inertia",            # or "landmarks"
      "tf_model_anat": [[...4...], [...4...], [...4...], [0, 0, 0, 1]],
      "origin": [x, y, z],            # = tf_model_anat[:3, 3], the mesh centroid
      "landmarks": {"name": [x, y, z], ...} or null,
      ...                             # any further keys (provenance), kept as they are
    }

:func:`load_bone_model` reads the mesh and its frame file; without a frame file the model
computes its inertia frame (:meth:`fluorotrack.models.bone.BoneModel.from_mesh`): this module
reads and writes files only. :func:`read_landmark_file` reads the landmarks JSON of
``fluorotrack mesh --landmarks``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.io._files import atomic_path, atomic_write_text
from fluorotrack.models.bone import BoneModel

#: Format string of frame files.
FRAME_FORMAT = "fluorotrack-frame/1"
#: Mesh suffixes read and written.
MESH_SUFFIXES = (".stl", ".ply", ".obj")


def _mesh_suffix(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES and path.is_symlink():  # a link named without a suffix
        suffix = path.resolve().suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise InputError(f"{path}: unsupported mesh format (use {', '.join(MESH_SUFFIXES)})")
    return suffix


def _check_stl(path: Path) -> None:
    """Refuse a file that is neither a binary STL (size matching its count) nor ASCII STL."""
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(84)
        if len(head) == 84 and size == 84 + 50 * int.from_bytes(head[80:84], "little"):
            return
        start = head + fh.read(4096 - len(head))
    text = start.lstrip().lower()
    if text.startswith(b"solid") and (b"facet" in text or size < 4096 or b"endsolid" in text):
        try:
            start.decode("ascii")
            return
        except UnicodeDecodeError:
            pass
    count = int.from_bytes(head[80:84], "little") if len(head) == 84 else 0
    raise InputError(
        f"{path}: not an STL file (a binary STL of {size} bytes would need 84 + 50 x its "
        f"triangle count {count} bytes, and it is not ASCII 'solid ... facet' text)"
    )


def read_mesh(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh.

    STL stores each triangle's corners separately; identical corners are merged so that the
    mesh is indexed (and closed when it is). PLY and OBJ keep their vertex order.

    Parameters
    ----------
    path : path-like
        ``.stl``, ``.ply`` or ``.obj`` file.

    Returns
    -------
    vertices : (N, 3) array of float64
        Vertex positions, mm.
    faces : (M, 3) array of int64
        Triangles (vertex indices).

    Raises
    ------
    InputError
        Missing or unreadable file, unsupported suffix, no triangles.
    """
    import trimesh

    path = Path(path)
    suffix = _mesh_suffix(path)
    if not path.is_file():
        raise InputError(f"{path}: no such mesh file")
    if suffix == ".stl":
        _check_stl(path)
    try:
        mesh = trimesh.load_mesh(path, file_type=suffix[1:], process=False)
    except Exception as exc:  # trimesh raises many types for malformed files
        raise InputError(f"{path}: cannot read mesh: {exc}") from None
    if not isinstance(mesh, trimesh.Trimesh):
        raise InputError(f"{path}: not a single triangle mesh")
    if suffix == ".stl":
        mesh.merge_vertices(merge_tex=True, merge_norm=True)
    vertices = np.array(mesh.vertices, dtype=np.float64)
    faces = np.array(mesh.faces, dtype=np.int64)
    if faces.ndim != 2 or faces.shape[0] == 0 or faces.shape[1] != 3:
        raise InputError(f"{path}: mesh has no triangles")
    if not np.all(np.isfinite(vertices)):
        raise InputError(f"{path}: mesh has non-finite vertex coordinates")
    return vertices, faces


def write_mesh(path: str | os.PathLike[str], vertices: np.ndarray, faces: np.ndarray) -> Path:
    """Write a triangle mesh; the format follows the suffix (binary STL/PLY, text OBJ).

    Parameters
    ----------
    path : path-like
        ``.stl``, ``.ply`` or ``.obj``; its folder is created if needed.
    vertices : (N, 3) array of float
        Vertex positions, mm (STL stores float32).
    faces : (M, 3) array of int
        Triangles.

    Returns
    -------
    Path
        The file written.
    """
    import trimesh

    path = Path(path)
    suffix = _mesh_suffix(path)
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"{path}: vertices must be (N, 3), got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"{path}: faces must be (M, 3), got {faces.shape}")
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".obj":
        data = trimesh.exchange.obj.export_obj(
            mesh, include_normals=False, include_texture=False, digits=10
        )
        atomic_write_text(path, data)
    else:
        with atomic_path(path) as tmp:
            mesh.export(tmp, file_type=suffix[1:])
    return path


def frame_file_for(mesh_path: str | os.PathLike[str]) -> Path:
    """Return the frame file that belongs to a mesh: ``<mesh without suffix>.frame.json``."""
    mesh_path = Path(mesh_path)
    return mesh_path.with_suffix(".frame.json")


def _check_rigid(tf: np.ndarray, where: str) -> np.ndarray:
    if tf.shape != (4, 4) or not np.all(np.isfinite(tf)):
        raise InputError(f"{where}: must be a finite 4x4 matrix")
    from fluorotrack.geometry.transforms import rigidity_problem

    if rigidity_problem(tf) is not None:
        raise InputError(f"{where}: not a rigid transform (rotation + translation)")
    return tf


def write_frame_file(
    path: str | os.PathLike[str],
    *,
    bone: str,
    tf_model_anat: np.ndarray,
    method: str,
    landmarks: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write a bone's anatomical frame as JSON (``fluorotrack-frame/1``).

    Parameters
    ----------
    path : path-like
        Output file, normally :func:`frame_file_for` of the mesh.
    bone : str
        Bone name.
    tf_model_anat : (4, 4) array of float
        Rigid transform from the anatomical frame to model coordinates; its translation is
        the origin (the mesh centroid).
    method : str
        How the frame was built: ``"inertia"`` or ``"landmarks"``.
    landmarks : dict of str to (3,) array, optional
        The landmarks used (model mm).
    extra : dict, optional
        Further JSON-serialisable keys (provenance); may not replace the keys above.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    tf = _check_rigid(np.asarray(tf_model_anat, dtype=np.float64), f"{path}: tf_model_anat")
    doc: dict[str, Any] = {
        "format": FRAME_FORMAT,
        "bone": str(bone),
        "method": str(method),
        "tf_model_anat": tf.tolist(),
        "origin": tf[:3, 3].tolist(),
        "landmarks": (
            None
            if landmarks is None
            else {
                str(k): np.asarray(v, dtype=np.float64).reshape(3).tolist()
                for k, v in landmarks.items()
            }
        ),
    }
    for key, value in (extra or {}).items():
        if key in doc:
            raise ValueError(f"{path}: extra key {key!r} would replace a frame-file key")
        doc[key] = value
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(doc, indent=2, default=_json_default) + "\n")
    return path


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def read_frame_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a frame file.

    Parameters
    ----------
    path : path-like
        A ``fluorotrack-frame/1`` JSON file.

    Returns
    -------
    dict
        The document, with ``tf_model_anat`` as a (4, 4) array, ``origin`` as a (3,) array
        and ``landmarks`` as ``{name: (3,) array}`` or None; other keys as stored.

    Raises
    ------
    InputError
        Missing file, invalid JSON, wrong format string, missing keys or a non-rigid frame.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such frame file")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: invalid JSON: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != FRAME_FORMAT:
        raise InputError(f"{path}: format: expected {FRAME_FORMAT!r}")
    for key in ("bone", "method", "tf_model_anat"):
        if key not in doc:
            raise InputError(f"{path}: {key}: missing")
    try:
        tf = np.asarray(doc["tf_model_anat"], dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{path}: tf_model_anat: must be a 4x4 list of numbers") from None
    doc["tf_model_anat"] = _check_rigid(tf, f"{path}: tf_model_anat")
    doc["origin"] = doc["tf_model_anat"][:3, 3].copy()
    landmarks = doc.get("landmarks")
    if landmarks is not None:
        if not isinstance(landmarks, dict):
            raise InputError(f"{path}: landmarks: must be an object name -> [x, y, z] or null")
        parsed = {}
        for name, value in landmarks.items():
            point = np.asarray(value, dtype=np.float64)
            if point.shape != (3,) or not np.all(np.isfinite(point)):
                raise InputError(f"{path}: landmarks.{name}: must be [x, y, z]")
            parsed[name] = point
        doc["landmarks"] = parsed
    else:
        doc["landmarks"] = None
    return doc


def read_landmark_file(path: str | os.PathLike[str]) -> dict[str, dict[str, Any]]:
    """Read a landmarks JSON file of ``fluorotrack mesh --landmarks``.

    Parameters
    ----------
    path : path-like
        ``{bone: {"recipe": ..., "points": {name: [x, y, z]}}}`` (world mm).

    Returns
    -------
    dict
        Per bone ``{"recipe": str, "points": {name: (3,) array}}``.

    Raises
    ------
    InputError
        An unreadable file, invalid JSON, or an entry of another shape.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    except ValueError as exc:
        raise InputError(f"{path}: invalid JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise InputError(f"{path}: expected an object bone -> {{recipe, points}}")
    out = {}
    for bone, entry in doc.items():
        if not isinstance(entry, dict) or "recipe" not in entry or "points" not in entry:
            raise InputError(f"{path}: {bone}: expected {{\"recipe\": ..., \"points\": {{...}}}}")
        points = {}
        for name, value in dict(entry["points"]).items():
            p = np.asarray(value, dtype=float)
            if p.shape != (3,) or not np.all(np.isfinite(p)):
                raise InputError(f"{path}: {bone}.points.{name}: must be [x, y, z]")
            points[str(name)] = p
        out[str(bone)] = {"recipe": str(entry["recipe"]), "points": points}
    return out


def load_bone_model(mesh_path: str | os.PathLike[str], name: str) -> BoneModel:
    """Load a bone model: its mesh and its anatomical frame.

    Parameters
    ----------
    mesh_path : path-like
        The mesh (STL/PLY/OBJ), model coordinates in mm.
    name : str
        Bone name for the model.

    Returns
    -------
    BoneModel
        ``tf_model_anat`` from the frame file beside the mesh when present, otherwise the
        inertia frame of the mesh. ``extra["frame_file"]`` holds the frame file's path (or
        None) and ``extra["frame_method"]`` how the frame was built.
    """
    mesh_path = Path(mesh_path)
    vertices, faces = read_mesh(mesh_path)
    frame_path = frame_file_for(mesh_path)
    if frame_path.is_file():
        doc = read_frame_file(frame_path)
        tf_model_anat = doc["tf_model_anat"]
        method = str(doc["method"])
        landmarks = doc["landmarks"]
        source: Path | None = frame_path
    else:
        tf_model_anat = None  # the model computes its inertia frame
        method = "inertia"
        landmarks = None
        source = None
    bone = BoneModel.from_mesh(name, vertices, faces, tf_model_anat)
    bone.extra["frame_file"] = source
    bone.extra["frame_method"] = method
    bone.extra["anatomical_landmarks"] = landmarks
    bone.extra["mesh_path"] = mesh_path
    return bone
