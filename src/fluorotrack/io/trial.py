"""The trial format ``fluorotrack-trial/1``: a folder with a ``trial.toml``.

A trial names its cameras (images + calibration), its bones (mesh, optional CT volume, first
pose, landmarks),
and optionally the true poses and the settings of later stages. Every path is relative to
``trial.toml``. :func:`load_trial` validates everything it can without decoding images and
rejects each problem with one line: ``<trial.toml>: [<table>] <key>: <problem>``. The full
specification with examples is ``docs/trial-format.md``.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.geometry.camera import Camera
from fluorotrack.io._files import atomic_write_text
from fluorotrack.io.images import FrameSource, open_frames
from fluorotrack.io.meshes import MESH_SUFFIXES, load_bone_model
from fluorotrack.io.poses import name_problem
from fluorotrack.io.toml_text import dumps_toml
from fluorotrack.models.bone import BoneModel

#: Format string every trial.toml starts with.
TRIAL_FORMAT = "fluorotrack-trial/1"
#: Allowed top-level keys.
TOP_KEYS = (
    "format", "name", "frame_rate", "description", "truth",
    "cameras", "bones", "registration", "tracking", "init", "simulation",
)  # fmt: skip
#: Allowed keys of a ``[cameras.NAME]`` table.
CAMERA_KEYS = (
    "images", "projection", "dlt", "mayacam", "trapezoid", "canny_low", "canny_high", "intensity",
)  # fmt: skip
#: Values of a camera's ``intensity`` (how the ``drr`` similarity reads its frames).
INTENSITY_VALUES = ("log", "linear", "auto", "log-dark", "log-bright", "linear-dark",
                    "linear-bright")
#: The keys that give a camera's calibration (exactly one per camera).
CALIBRATION_KEYS = ("projection", "dlt", "mayacam")
#: Allowed keys of a ``[bones.NAME]`` table.
BONE_KEYS = ("mesh", "volume", "initial_pose", "landmarks", "markers")
#: Volume file suffixes accepted for ``[bones.NAME] volume`` (NIfTI, NRRD, MetaImage).
VOLUME_SUFFIXES = (".nii", ".nii.gz", ".nrrd", ".nhdr", ".mha", ".mhd")
#: Allowed keys of a ``dlt`` inline table.
DLT_KEYS = ("file", "column")


@dataclass(frozen=True)
class CameraSettings:
    """Per-camera settings of a trial other than the projection itself.

    Attributes
    ----------
    images : Path
        The frame source (folder, TIFF, DICOM or video), absolute.
    canny_low, canny_high : float or None
        Canny thresholds for this camera's fluoroscopy edges (None: registration default).
    trapezoid : (3, 3) ndarray or None
        Homography from raw to corrected pixels (linear trapezoid correction).
    calibration : str
        Where the projection came from: ``"projection"``, ``"dlt:<file>#<column>"`` or
        ``"mayacam:<file>"`` (paths as written in trial.toml).
    intensity : str or None
        ``"log"``, ``"linear"`` or ``"auto"``: how the ``drr`` similarity reads this
        camera's grey levels (None: the registration option).
    """

    images: Path
    canny_low: float | None = None
    canny_high: float | None = None
    trapezoid: np.ndarray | None = None
    calibration: str = "projection"
    intensity: str | None = None


@dataclass(frozen=True)
class BoneSpec:
    """A bone as a trial declares it.

    Attributes
    ----------
    name : str
        Bone name (the ``[bones.NAME]`` key).
    mesh : Path
        Mesh file, absolute; model coordinates in mm.
    initial_pose : (4, 4) ndarray or None
        ``tf_world_bone`` at frame 0, if given.
    landmarks : (N, 3) ndarray or None
        Model points used by template tracking, if given.
    markers : Path or None
        Frame-specification CSV of bead positions in model coordinates, if given.
    volume : Path or None
        The CT around the bone (NIfTI, NRRD or MHA, values in HU), absolute, if given; its
        affine maps voxels to the mesh's model coordinates.
    """

    name: str
    mesh: Path
    initial_pose: np.ndarray | None = None
    landmarks: np.ndarray | None = None
    markers: Path | None = None
    volume: Path | None = None


@dataclass(eq=False)
class Trial:
    """A loaded, validated trial.

    Attributes
    ----------
    path : Path
        The trial.toml.
    root : Path
        Its folder (every relative path starts here).
    name : str
        Trial name (default: the folder name).
    frame_rate : float or None
        Frames per second.
    description : str
        Free text.
    cameras : dict of str to Camera
        Calibrated views in file order; image size from the frames.
    camera_settings : dict of str to CameraSettings
        Images, Canny thresholds, trapezoid and calibration source per camera.
    frames : dict of str to FrameSource
        Lazy frame access per camera.
    n_frames : int
        Frames per camera (the same for all cameras).
    bones : dict of str to BoneSpec
        Bones in file order.
    truth : Path or None
        poses.csv of the true poses, if given.
    options : dict
        ``{"registration": {...}, "tracking": {...}}`` (and ``"init"`` when the trial has
        that table): the raw tables, validated by those layers.
    simulation : dict
        The raw ``[simulation]`` table (settings of a simulated trial, for the record).
    """

    path: Path
    root: Path
    name: str
    frame_rate: float | None
    description: str
    cameras: dict[str, Camera]
    camera_settings: dict[str, CameraSettings]
    frames: dict[str, FrameSource]
    n_frames: int
    bones: dict[str, BoneSpec]
    truth: Path | None
    options: dict[str, dict[str, Any]]
    simulation: dict[str, Any] = field(default_factory=dict)
    _bone_models: dict[str, BoneModel] | None = field(default=None, repr=False)

    def load_bones(self) -> dict[str, BoneModel]:
        """Load (once) and return the bone models, in trial order.

        Returns
        -------
        dict of str to BoneModel
            Mesh plus anatomical frame (frame file beside the mesh, else the inertia frame).
        """
        if self._bone_models is None:
            self._bone_models = {
                name: load_bone_model(spec.mesh, name) for name, spec in self.bones.items()
            }
        return dict(self._bone_models)

    def read_frame(self, k: int) -> dict[str, np.ndarray]:
        """Return frame ``k`` of every camera, ``{camera: (H, W) image}``."""
        return {name: source.read(k) for name, source in self.frames.items()}


class _Context:
    """Builds one-line error messages ``<trial.toml>: [table] key: problem``."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.root = path.parent

    def error(self, where: str, problem: str) -> InputError:
        where = f" {where}:" if where else ""
        return InputError(f"{self.path}:{where} {problem}")

    def file(self, where: str, value: Any, *, kind: str = "file") -> Path:
        if not isinstance(value, str) or value.strip() == "":
            raise self.error(where, f"must be a path (string), got {value!r}")
        resolved = self.root / value
        if kind == "file" and resolved.is_dir():
            raise self.error(where, f"{value} is a folder, not a file")
        if kind == "file" and not resolved.is_file():
            raise self.error(where, f"no such file {value}")
        if not resolved.exists():
            raise self.error(where, f"no such file or folder {value}")
        return resolved.resolve()


def _where(table: str, key: str) -> str:
    return f"[{table}] {key}" if table else key


def _matrix(ctx: _Context, where: str, value: Any, shape: tuple[int, int]) -> np.ndarray:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ctx.error(where, f"must be a {shape[0]}x{shape[1]} array of numbers") from None
    if arr.shape != shape:
        got = "x".join(str(s) for s in arr.shape) if arr.ndim else "a scalar"
        raise ctx.error(where, f"must be {shape[0]}x{shape[1]}, got {got}")
    if not np.all(np.isfinite(arr)):
        raise ctx.error(where, "must contain finite numbers only")
    return arr


def _rigid(ctx: _Context, where: str, value: Any) -> np.ndarray:
    from fluorotrack.geometry.transforms import rigidity_problem

    tf = _matrix(ctx, where, value, (4, 4))
    problem = rigidity_problem(tf)
    if problem is not None and problem.startswith("last row"):
        raise ctx.error(where, "last row must be [0, 0, 0, 1]")
    if problem is not None:
        raise ctx.error(where, "not a rigid transform (its 3x3 part is not a rotation)")
    rot = tf[:3, :3]
    u, _, vt = np.linalg.svd(rot)
    tf[:3, :3] = u @ vt
    return tf


def _number(ctx: _Context, where: str, value: Any, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ctx.error(where, f"must be a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x) or (positive and x <= 0) or (not positive and x < 0):
        raise ctx.error(where, f"must be {'positive' if positive else '>= 0'}, got {value!r}")
    return x


def _table(ctx: _Context, where: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ctx.error(where, f"must be a table, got {type(value).__name__}")
    return value


def _unknown(ctx: _Context, table: str, doc: Mapping[str, Any], allowed: tuple[str, ...]) -> None:
    for key in doc:
        if key not in allowed:
            raise ctx.error(_where(table, key), f"unknown key (allowed: {', '.join(allowed)})")


def _camera(
    ctx: _Context, name: str, doc: Any, index: int
) -> tuple[np.ndarray, CameraSettings, FrameSource, tuple[int, int] | None]:
    table = f"cameras.{name}"
    doc = _table(ctx, f"[{table}]", doc)
    _unknown(ctx, table, doc, CAMERA_KEYS)
    if "images" not in doc:
        raise ctx.error(f"[{table}] images", "missing (a folder of frames, a TIFF or a video)")
    images = ctx.file(f"[{table}] images", doc["images"], kind="any")
    try:
        frames = open_frames(images)
    except InputError as exc:
        raise ctx.error(f"[{table}] images", str(exc)) from None
    given = [k for k in CALIBRATION_KEYS if k in doc]
    if len(given) != 1:
        problem = "missing" if not given else f"give only one of them, got {' and '.join(given)}"
        raise ctx.error(f"[{table}] {'/'.join(CALIBRATION_KEYS)}", problem)
    kind = given[0]
    stated_size: tuple[int, int] | None = None
    height = frames.shape[0]
    if kind == "projection":
        P = _matrix(ctx, f"[{table}] projection", doc["projection"], (3, 4))
        source = "projection"
    elif kind == "dlt":
        from fluorotrack.io.xmalab import read_dlt_column

        where = f"[{table}] dlt"
        dlt = doc["dlt"]
        if isinstance(dlt, str):
            dlt = {"file": dlt}
        dlt = _table(ctx, where, dlt)
        for key in dlt:
            if key not in DLT_KEYS:
                raise ctx.error(f"{where}.{key}", f"unknown key (allowed: {', '.join(DLT_KEYS)})")
        if "file" not in dlt:
            raise ctx.error(f"{where}.file", "missing")
        dlt_file = ctx.file(f"{where}.file", dlt["file"])
        column = dlt.get("column", index + 1)
        if isinstance(column, bool) or not isinstance(column, int) or column < 1:
            raise ctx.error(f"{where}.column", f"must be a 1-based column number, got {column!r}")
        try:
            P = read_dlt_column(dlt_file, column, height)
        except InputError as exc:
            raise ctx.error(where, str(exc)) from None
        source = f"dlt:{dlt['file']}#{column}"
    else:
        from fluorotrack.io.mayacam import read_mayacam

        where = f"[{table}] mayacam"
        cam_file = ctx.file(where, doc["mayacam"])
        try:
            cam = read_mayacam(cam_file, name)
        except InputError as exc:
            raise ctx.error(where, str(exc)) from None
        P = np.array(cam.P)
        stated_size = (cam.width, cam.height)
        source = f"mayacam:{doc['mayacam']}"
    trapezoid = None
    if "trapezoid" in doc:
        trapezoid = _matrix(ctx, f"[{table}] trapezoid", doc["trapezoid"], (3, 3))
        if abs(np.linalg.det(trapezoid)) < 1e-12 * max(np.abs(trapezoid).max(), 1e-300) ** 3:
            raise ctx.error(f"[{table}] trapezoid", "singular homography")
    low = _number(ctx, f"[{table}] canny_low", doc["canny_low"]) if "canny_low" in doc else None
    high = _number(ctx, f"[{table}] canny_high", doc["canny_high"]) if "canny_high" in doc else None
    if low is not None and high is not None and low > high:
        raise ctx.error(f"[{table}] canny_low", f"{low:g} is above canny_high {high:g}")
    intensity = doc.get("intensity")
    if intensity is not None and intensity not in INTENSITY_VALUES:
        allowed = ", ".join(INTENSITY_VALUES)
        raise ctx.error(f"[{table}] intensity", f"must be one of {allowed}, got {intensity!r}")
    settings = CameraSettings(
        images=images, canny_low=low, canny_high=high, trapezoid=trapezoid, calibration=source,
        intensity=intensity,
    )
    return P, settings, frames, stated_size


def _check_name(ctx: _Context, kind: str, name: str) -> None:
    problem = name_problem(name)
    if problem:
        raise ctx.error(f"[{kind}]", f"the name {name!r} {problem}")


def _bone(ctx: _Context, name: str, doc: Any) -> BoneSpec:
    _check_name(ctx, "bones", name)
    table = f"bones.{name}"
    doc = _table(ctx, f"[{table}]", doc)
    _unknown(ctx, table, doc, BONE_KEYS)
    if "mesh" not in doc:
        raise ctx.error(f"[{table}] mesh", "missing (a .stl, .ply or .obj file)")
    mesh = ctx.file(f"[{table}] mesh", doc["mesh"])
    if mesh.suffix.lower() not in MESH_SUFFIXES:
        raise ctx.error(f"[{table}] mesh", f"unsupported mesh format {mesh.suffix!r}")
    pose = None
    if "initial_pose" in doc:
        pose = _rigid(ctx, f"[{table}] initial_pose", doc["initial_pose"])
    landmarks = None
    if "landmarks" in doc:
        where = f"[{table}] landmarks"
        try:
            landmarks = np.array(doc["landmarks"], dtype=np.float64)
        except (TypeError, ValueError):
            raise ctx.error(where, "must be a list of [x, y, z] points") from None
        if landmarks.ndim != 2 or landmarks.shape[1] != 3 or landmarks.shape[0] == 0:
            shape = "x".join(str(s) for s in landmarks.shape) or "a scalar"
            raise ctx.error(where, f"must be N x 3 with N >= 1, got {shape}")
        if not np.all(np.isfinite(landmarks)):
            raise ctx.error(where, "must contain finite numbers only")
    markers = None
    if "markers" in doc:
        from fluorotrack.io.xmalab import read_frame_spec

        markers = ctx.file(f"[{table}] markers", doc["markers"])
        try:
            read_frame_spec(markers)
        except InputError as exc:
            raise ctx.error(f"[{table}] markers", str(exc)) from None
    volume = _volume(ctx, table, doc["volume"], mesh) if "volume" in doc else None
    return BoneSpec(
        name=name,
        mesh=mesh,
        initial_pose=pose,
        landmarks=landmarks,
        markers=markers,
        volume=volume,
    )


def _volume(ctx: _Context, table: str, value: Any, mesh: Path) -> Path:
    """Check a bone's volume from its header: 3-D, regular affine, overlapping the mesh."""
    from fluorotrack.io.meshes import read_mesh
    from fluorotrack.models.volume import read_volume_geometry, world_bounds

    where = f"[{table}] volume"
    path = ctx.file(where, value)
    if not path.name.lower().endswith(VOLUME_SUFFIXES):
        raise ctx.error(where, f"{value}: unsupported volume format (NIfTI, NRRD or MHA)")
    try:
        shape, affine = read_volume_geometry(path)
        vertices, _ = read_mesh(mesh)
    except InputError as exc:
        raise ctx.error(where, str(exc)) from None
    lo, hi = world_bounds(shape, affine)
    if np.any(vertices.max(axis=0) < lo) or np.any(vertices.min(axis=0) > hi):
        raise ctx.error(
            where,
            f"{value}: does not overlap the mesh {mesh.name} (the volume's affine must map "
            "voxels to the mesh's model coordinates)",
        )
    return path


def _check_poses_header(ctx: _Context, path: Path) -> None:
    from fluorotrack.io.poses import POSES_HEADER

    with open(path, encoding="utf-8", errors="replace") as fh:
        header = fh.readline().strip().split(",")
    if header[: len(POSES_HEADER)] != POSES_HEADER:
        raise ctx.error("truth", f"{path.name} is not a poses.csv (header frame,bone,m00,...)")


def _frames(n: int) -> str:
    return f"{n} frame" if n == 1 else f"{n} frames"


def _trial_path(path: str | os.PathLike[str]) -> Path:
    path = Path(path)
    if path.is_dir():
        path = path / "trial.toml"
    if not path.is_file():
        raise InputError(f"{path}: no such trial file (give a trial folder or its trial.toml)")
    return path.resolve()


def load_trial(path: str | os.PathLike[str]) -> Trial:
    """Load and validate a trial.

    Parameters
    ----------
    path : path-like
        The trial folder or its ``trial.toml``.

    Returns
    -------
    Trial
        Cameras, frame sources (not decoded), bones and options.

    Raises
    ------
    InputError
        One line ``<trial.toml>: [table] key: problem`` for: invalid TOML, a wrong or missing
        ``format``, unknown keys, missing files, wrong shapes (projection not 3x4,
        initial_pose not a rigid 4x4, landmarks not N x 3), fewer than two cameras, more than
        one calibration key per camera, cameras whose frame counts differ, frames whose size
        differs from the size a MayaCam file states, no bones, a bone volume that is missing,
        not 3-D, has a singular affine or does not overlap its mesh.

    Long because: it is a flat sequence of checks of the file's tables, each raising one
    clear InputError, read top to bottom like the format page.
    """
    path = _trial_path(path)
    ctx = _Context(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ctx.error("", "not a UTF-8 text file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ctx.error("", f"invalid TOML: {exc}") from None
    _unknown(ctx, "", doc, TOP_KEYS)
    if doc.get("format") != TRIAL_FORMAT:
        got = "missing" if "format" not in doc else f"{doc['format']!r}"
        raise ctx.error("format", f"must be {TRIAL_FORMAT!r}, got {got}")
    name = doc.get("name", path.parent.name)
    if not isinstance(name, str) or not name:
        raise ctx.error("name", f"must be a non-empty string, got {name!r}")
    description = doc.get("description", "")
    if not isinstance(description, str):
        raise ctx.error("description", "must be a string")
    frame_rate = None
    if "frame_rate" in doc:
        frame_rate = _number(ctx, "frame_rate", doc["frame_rate"], positive=True)
    truth = None
    if "truth" in doc:
        truth = ctx.file("truth", doc["truth"])
        _check_poses_header(ctx, truth)

    cameras_doc = _table(ctx, "[cameras]", doc.get("cameras", {}))
    if len(cameras_doc) < 2:
        raise ctx.error("[cameras]", f"at least two cameras are needed, found {len(cameras_doc)}")
    cameras: dict[str, Camera] = {}
    settings: dict[str, CameraSettings] = {}
    frames: dict[str, FrameSource] = {}
    first: str | None = None
    for index, (cam_name, cam_doc) in enumerate(cameras_doc.items()):
        _check_name(ctx, "cameras", cam_name)
        P, cam_settings, source, stated = _camera(ctx, cam_name, cam_doc, index)
        height, width = source.shape
        where = f"[cameras.{cam_name}] images"
        if stated is not None and stated != (width, height):
            raise ctx.error(
                where,
                f"frames are {width}x{height}, but the calibration states "
                f"{stated[0]}x{stated[1]} (W x H)",
            )
        if first is not None and source.n_frames != frames[first].n_frames:
            raise ctx.error(
                where,
                f"{_frames(source.n_frames)}, but {first} has {_frames(frames[first].n_frames)}",
            )
        try:
            cameras[cam_name] = Camera(name=cam_name, P=P, width=width, height=height)
        except InputError as exc:
            raise ctx.error(f"[cameras.{cam_name}]", str(exc)) from None
        settings[cam_name] = cam_settings
        frames[cam_name] = source
        first = first or cam_name

    bones_doc = _table(ctx, "[bones]", doc.get("bones", {}))
    if not bones_doc:
        raise ctx.error("[bones]", "no bones (add a [bones.NAME] table with a mesh)")
    bones = {bone: _bone(ctx, bone, bone_doc) for bone, bone_doc in bones_doc.items()}

    options = {}
    for key in ("registration", "tracking"):
        options[key] = dict(_table(ctx, f"[{key}]", doc.get(key, {})))
    if "init" in doc:
        options["init"] = dict(_table(ctx, "[init]", doc["init"]))
    simulation = dict(_table(ctx, "[simulation]", doc.get("simulation", {})))
    return Trial(
        path=path,
        root=path.parent,
        name=name,
        frame_rate=frame_rate,
        description=description,
        cameras=cameras,
        camera_settings=settings,
        frames=frames,
        n_frames=frames[first].n_frames if first else 0,
        bones=bones,
        truth=truth,
        options=options,
        simulation=simulation,
    )


def _plain(value: Any, root: Path) -> Any:
    """Turn numpy values, paths and tuples into what tomli_w writes; drop None entries."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v, root) for k, v in value.items() if v is not None}
    if isinstance(value, np.ndarray):
        return _plain(value.tolist(), root)
    if isinstance(value, list | tuple):
        return [_plain(v, root) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, os.PathLike):
        p = Path(value)
        if p.is_absolute():
            try:
                p = p.relative_to(root.resolve())
            except ValueError:
                return p.as_posix()
        return p.as_posix()
    return value


def write_trial(folder: str | os.PathLike[str], spec: Mapping[str, Any]) -> Path:
    """Write ``folder/trial.toml`` from a dict in the documented layout, then validate it.

    Parameters
    ----------
    folder : path-like
        Trial folder (created if needed).
    spec : mapping
        The trial.toml content (see ``docs/trial-format.md``). numpy arrays become nested
        lists, paths inside ``folder`` become relative POSIX paths, keys whose value is None
        are left out, and ``format`` is set when absent.

    Returns
    -------
    Path
        The trial.toml written.

    Raises
    ------
    InputError
        When the written trial does not load (the file is left in place for inspection).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    doc = _plain(spec, folder)
    doc = {"format": TRIAL_FORMAT, **{k: v for k, v in doc.items() if k != "format"}}
    if "format" in spec:
        doc["format"] = spec["format"]
    text = dumps_toml(doc)
    path = folder / "trial.toml"
    atomic_write_text(path, text)
    load_trial(path)
    return path
