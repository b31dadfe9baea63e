"""MayaCam camera files (Autoscoper, XMALab), versions 1.0 and 2.0.

MayaCam 2.0 (text, what XMALab's "export MayaCam 2.0" writes and Autoscoper reads)::

    image size
    W,H

    camera matrix
    fx,s,cx
    0,fy,cy
    0,0,1

    rotation
    r11,r12,r13
    r21,r22,r23
    r31,r32,r33

    translation
    tx
    ty
    tz

OpenCV convention: ``x_cam = R X + t`` (camera x right, y down, z forward), pixels 0-based
from the centre of the top-left pixel (the fluorotrack convention), so ``P = K [R | t]``.

MayaCam 1.0 (five lines of three comma-separated numbers; a Maya camera)::

    Cx,Cy,Cz          camera (X-ray source) position, world units
    rx,ry,rz          rotation of the camera in degrees: R_world_cam = Rz(rz) Ry(ry) Rx(rx),
                      camera axes x right, y up, looking down -z (Maya/OpenGL)
    px,py,pz          image-plane position in the camera frame (derived; ignored on read)
    u0,v0,Z           principal point in XMALab pixels (1-based, y up: u0 = cx + 1,
                      v0 = H - cy) and Z = -(principal distance in pixels)
    scale,W,H         image-plane scale (derived; ignored), image width and height (0 = 1024)

This reading follows Autoscoper's ``Camera::loadMayaCam1`` and XMALab's
``Camera::getMayaCam`` (which writes ``scale = 0.1`` and ``(px, py, pz) = ((W/2 - u0),
(H/2 - v0), Z) * scale``). MayaCam 1.0 has one principal distance and no skew: writing a
camera with ``fx != fy`` or a skew needs ``approximate=True`` (the mean of ``fx`` and ``fy``
is written and the skew dropped, as XMALab does).

Lengths (source position, translation) are in the calibration's world units; use
``length_scale`` (mm per file unit, e.g. 10 for cm) when they are not mm.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from fluorotrack.errors import InputError
from fluorotrack.geometry.camera import Camera, decompose_projection, projection_from_krt
from fluorotrack.io._files import atomic_write_text

#: Relative tolerance under which ``fx`` and ``fy`` count as equal (MayaCam 1.0).
FOCAL_TOLERANCE = 1e-9
_FLIP_YZ = np.diag([1.0, -1.0, -1.0])


def _lines(path: Path) -> list[str]:
    if not path.is_file():
        raise InputError(f"{path}: no such MayaCam file")
    try:
        return path.read_text(encoding="utf-8-sig").splitlines()
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file") from None


def mayacam_version(path: str | os.PathLike[str]) -> int:
    """Return 2 when the file starts with ``image size`` (MayaCam 2.0), else 1."""
    path = Path(path)
    lines = [ln.strip() for ln in _lines(path) if ln.strip()]
    if not lines:
        raise InputError(f"{path}: empty MayaCam file")
    return 2 if lines[0].lower() == "image size" else 1


def _numbers(text: str, count: int, path: Path, what: str) -> np.ndarray:
    cells = [c for c in text.replace(",", " ").split()]
    try:
        values = np.array([float(c) for c in cells])
    except ValueError:
        raise InputError(f"{path}: {what}: not numbers: {text.strip()!r}") from None
    if values.size != count or not np.all(np.isfinite(values)):
        raise InputError(f"{path}: {what}: expected {count} finite numbers, got {text.strip()!r}")
    return values


def _check_rotation(R: np.ndarray, path: Path) -> np.ndarray:
    from fluorotrack.geometry.transforms import rotation_problem

    if rotation_problem(R) is not None:
        raise InputError(f"{path}: rotation: not a rotation matrix (R^T R != I or det R < 0)")
    return R


def _size(values: np.ndarray, path: Path) -> tuple[int, int]:
    w, h = values
    if w <= 0 or h <= 0 or w != int(w) or h != int(h):
        raise InputError(f"{path}: image size: must be two positive integers, got {w:g},{h:g}")
    return int(w), int(h)


def _read_v2(path: Path, lines: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    sections: dict[str, list[str]] = {}
    current: str | None = None
    for line in lines:
        text = line.strip()
        if text == "":
            continue
        key = text.lower()
        if key in ("image size", "camera matrix", "rotation", "translation"):
            current = key
            sections[current] = []
        elif current is None:
            raise InputError(f"{path}: unexpected line {text!r} before 'image size'")
        else:
            sections[current].append(text)
    expected = {"image size": 1, "camera matrix": 3, "rotation": 3, "translation": 3}
    for key, n in expected.items():
        if len(sections.get(key, [])) != n:
            raise InputError(
                f"{path}: {key}: expected {n} line(s), found {len(sections.get(key, []))}"
            )
    width, height = _size(_numbers(sections["image size"][0], 2, path, "image size"), path)
    K = np.array([_numbers(r, 3, path, "camera matrix") for r in sections["camera matrix"]])
    if (
        np.max(np.abs(K[2] - [0, 0, 1])) > 1e-12
        or abs(K[1, 0]) > 1e-12
        or K[0, 0] <= 0
        or K[1, 1] <= 0
    ):
        raise InputError(f"{path}: camera matrix: must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
    R = _check_rotation(
        np.array([_numbers(r, 3, path, "rotation") for r in sections["rotation"]]), path
    )
    t = np.array([_numbers(r, 1, path, "translation")[0] for r in sections["translation"]])
    return K, R, t, width, height


def _read_v1(path: Path, lines: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int]:
    rows = [ln for ln in lines if ln.strip()]
    if len(rows) != 5:
        raise InputError(f"{path}: MayaCam 1.0 has 5 lines of 3 numbers, found {len(rows)} lines")
    labels = ("position", "rotation", "image plane", "principal point", "image size")
    vals = [_numbers(r, 3, path, f"line {i + 1} ({labels[i]})") for i, r in enumerate(rows)]
    centre, angles = vals[0], vals[1]
    u0, v0, z = vals[3]
    width = int(vals[4][1]) if vals[4][1] != 0 else 1024
    height = int(vals[4][2]) if vals[4][2] != 0 else 1024
    _size(np.array([width, height], dtype=float), path)
    if z >= 0:
        raise InputError(f"{path}: line 4: Z must be negative (-principal distance), got {z:g}")
    rot_world_cam_gl = Rotation.from_euler("ZYX", [angles[2], angles[1], angles[0]], degrees=True)
    R = _FLIP_YZ @ rot_world_cam_gl.as_matrix().T
    t = -R @ centre
    f = -z
    K = np.array([[f, 0.0, u0 - 1.0], [0.0, f, height - v0], [0.0, 0.0, 1.0]])
    return K, R, t, width, height


def read_mayacam(path: str | os.PathLike[str], name: str, *, length_scale: float = 1.0) -> Camera:
    """Read a MayaCam 1.0 or 2.0 file (the version is detected from the first line).

    Parameters
    ----------
    path : path-like
        The camera file.
    name : str
        Camera name.
    length_scale : float
        mm per length unit of the file (1 for mm, 10 for cm).

    Returns
    -------
    Camera
        ``P = K [R | t]`` in fluorotrack pixels (imaged points have ``w > 0``), with the
        file's image size.

    Raises
    ------
    InputError
        Missing or malformed file, a non-rotation, a non-positive focal length.
    """
    path = Path(path)
    lines = _lines(path)
    version = mayacam_version(path)
    with np.errstate(over="ignore", invalid="ignore"):
        K, R, t, width, height = (_read_v2 if version == 2 else _read_v1)(path, lines)
        P = projection_from_krt(K, R, np.asarray(t) * float(length_scale))
    if not np.all(np.isfinite(P)):
        raise InputError(f"{path}: numbers too large: the camera's projection overflows")
    return Camera(name=name, P=P, width=width, height=height)


def _fmt(x: float) -> str:
    return repr(float(x))


def write_mayacam(
    path: str | os.PathLike[str],
    camera: Camera,
    version: int = 2,
    *,
    length_scale: float = 1.0,
    approximate: bool = False,
) -> Path:
    """Write a camera as a MayaCam 2.0 (default) or 1.0 file.

    Parameters
    ----------
    path : path-like
        Output file.
    camera : Camera
        The camera; its image size is written.
    version : {1, 2}
        MayaCam version.
    length_scale : float
        mm per length unit of the file.
    approximate : bool
        MayaCam 1.0 only: allow ``fx != fy`` or a skew (written as the mean focal length
        without skew, which moves reprojections).

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    InputError
        A mirrored camera (no proper ``R`` with imaged points in front), or MayaCam 1.0 for
        a camera it cannot represent without ``approximate``.
    """
    path = Path(path)
    if version not in (1, 2):
        raise ValueError(f"{path}: MayaCam version must be 1 or 2, got {version!r}")
    K, R, t = decompose_projection(camera.P)
    centre = camera.source_position
    probe = centre + R[2]  # one mm in front of the source along the principal axis
    w = camera.P[2, :3] @ probe + camera.P[2, 3]
    if w <= 0:
        raise InputError(
            f"camera {camera.name}: mirrored projection (image seen from behind the detector); "
            "MayaCam needs x_cam = R X + t with imaged points at z_cam > 0"
        )
    K = np.array([[K[0, 0], K[0, 1], K[0, 2]], [0.0, K[1, 1], K[1, 2]], [0.0, 0.0, 1.0]])
    t = t / float(length_scale)
    width, height = camera.width, camera.height
    path.parent.mkdir(parents=True, exist_ok=True)
    if version == 2:
        lines = ["image size", f"{width},{height}", "", "camera matrix"]
        lines += [",".join(_fmt(x) for x in row) for row in K]
        lines += ["", "rotation"]
        lines += [",".join(_fmt(x) for x in row) for row in R]
        lines += ["", "translation"]
        lines += [_fmt(x) for x in t]
        atomic_write_text(path, "\n".join(lines) + "\n")
        return path
    fx, fy, skew = K[0, 0], K[1, 1], K[0, 1]
    exact = abs(fx - fy) <= FOCAL_TOLERANCE * fx and abs(skew) <= FOCAL_TOLERANCE * fx
    if not exact and not approximate:
        raise InputError(
            f"camera {camera.name}: MayaCam 1.0 stores one principal distance and no skew "
            f"(fx={fx:.6g}, fy={fy:.6g}, skew={skew:.3g}); write version 2 or allow the "
            "approximation (approximate=True, --approximate)"
        )
    f = 0.5 * (fx + fy)
    rot_world_cam_gl = R.T @ _FLIP_YZ
    rz, ry, rx = Rotation.from_matrix(rot_world_cam_gl).as_euler("ZYX", degrees=True)
    u0 = K[0, 2] + 1.0
    v0 = height - K[1, 2]
    z = -f
    scale = 0.1
    centre_file = centre / float(length_scale)
    rows = [
        centre_file,
        [rx, ry, rz],
        [(0.5 * width - u0) * scale, (0.5 * height - v0) * scale, z * scale],
        [u0, v0, z],
        [scale, width, height],
    ]
    text = [",".join(_fmt(x) for x in row) for row in rows[:4]]
    text.append(f"{_fmt(scale)},{width},{height}")
    atomic_write_text(path, "\n".join(text) + "\n")
    return path
