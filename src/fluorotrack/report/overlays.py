"""Overlays of registered bone contours on the fluoroscopic frames (the paper's Fig. 3a).

Each overlay shows every view of one frame side by side: the frame windowed to 8 bits
(:func:`fluorotrack.imaging.edges.to_8bit`, window = 1st-99th percentile of the region the
bones cover; trapezoid-corrected when the camera has a correction, so that it matches ``P``)
with each bone's occluding contour
(:func:`fluorotrack.registration.contours.occluding_contour_segments`, chains shorter than
the paper's 100 px at 2688 px width left out, as the registration does) drawn in the bone's
colour (:data:`fluorotrack.report.plots.BONE_COLOURS`), the bone names and the camera names.
Views are scaled down to at most ``max_view_px`` on their longer side; with ``crop_margin_px``
each view is first cut to the box of the posed bones' projections plus that margin (views with
a trapezoid correction are not cut), for large frames where the bones fill a small part.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from fluorotrack.geometry.camera import Camera
from fluorotrack.imaging.edges import PAPER_MIN_CONTOUR_PX, scaled_length, to_8bit, warp_trapezoid
from fluorotrack.io._files import atomic_path
from fluorotrack.models.bone import BoneModel
from fluorotrack.registration.contours import occluding_contour_segments
from fluorotrack.report.plots import bone_colour

#: Sub-pixel bits of OpenCV's drawing (coordinates are multiplied by ``2**SHIFT``).
SHIFT = 4


def _bgr(hex_colour: str) -> tuple[int, int, int]:
    value = hex_colour.lstrip("#")
    r, g, b = (int(value[i : i + 2], 16) for i in (0, 2, 4))
    return b, g, r


def draw_view(
    image: np.ndarray,
    camera: Camera,
    bones: Mapping[str, BoneModel],
    poses: Mapping[str, np.ndarray],
    *,
    colours: Mapping[str, str],
    scale: float = 1.0,
    trapezoid: np.ndarray | None = None,
    title: str = "",
) -> np.ndarray:
    """Draw the contours of the posed bones over one view.

    Parameters
    ----------
    image : (H, W) array
        The raw frame of this view.
    camera : Camera
        The view's camera.
    bones : mapping of str to BoneModel
        Bone models.
    poses : mapping of bone name to (4, 4) array
        ``tf_world_bone`` of the bones to draw (bones absent here are not drawn).
    colours : mapping of bone name to str
        Hex colour per bone.
    scale : float
        Output size relative to the frame.
    trapezoid : (3, 3) array, optional
        Raw-to-corrected homography of the camera.
    title : str
        Text written at the top-left corner.

    Returns
    -------
    (h, w, 3) array of uint8
        The overlay, BGR.
    """
    frame = warp_trapezoid(image, trapezoid) if trapezoid is not None else np.asarray(image)
    min_length = scaled_length(PAPER_MIN_CONTOUR_PX, frame.shape[1])
    contours = {
        name: occluding_contour_segments(bones[name], tf, camera, min_length=min_length)
        for name, tf in poses.items()
        if name in bones and np.all(np.isfinite(tf))
    }
    gray = to_8bit(frame, window=_bone_window(frame, contours))
    if scale != 1.0:
        size = (max(1, round(gray.shape[1] * scale)), max(1, round(gray.shape[0] * scale)))
        gray = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
    canvas = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    thickness = max(1, round(min(canvas.shape[:2]) / 400))
    font = 0.4 + min(canvas.shape[:2]) / 1600
    for name, segments in contours.items():
        if len(segments) == 0:
            continue
        # pixel centres sit at integer coordinates both here and in OpenCV
        pts = np.rint(((segments + 0.5) * scale - 0.5) * (1 << SHIFT)).astype(np.int32)
        colour = _bgr(colours[name])
        cv2.polylines(canvas, list(pts), False, colour, thickness, cv2.LINE_AA, SHIFT)
        anchor = pts.reshape(-1, 2).min(axis=0) / (1 << SHIFT)
        org = (int(max(anchor[0], 0)), int(max(anchor[1] - 4, 12)))
        _label(canvas, name, org, font, colour)
    if title:
        _label(canvas, title, (6, int(18 * font / 0.6)), font, (255, 255, 255))
    return canvas


def _bone_window(
    frame: np.ndarray, contours: Mapping[str, np.ndarray]
) -> tuple[float, float] | None:
    """Grey-level window of the region the bones cover (1st-99th percentile), if any."""
    segments = [c.reshape(-1, 2) for c in contours.values() if len(c)]
    return bone_region_window(frame, np.concatenate(segments) if segments else None)


def bone_region_window(frame: np.ndarray, uv: np.ndarray | None) -> tuple[float, float] | None:
    """Return the 1st-99th percentile window of the box around projected bone points.

    Parameters
    ----------
    frame : (H, W) array
        A (trapezoid-corrected) frame.
    uv : (N, 2) array or None
        Projected bone points (vertices or contour points), pixels.

    Returns
    -------
    (lo, hi) or None
        None when the box is empty or flat (then each frame uses its own percentiles).
    """
    if uv is None or len(uv) == 0:
        return None
    height, width = frame.shape
    lo = np.clip(np.floor(uv.min(axis=0)), 0, [width - 1, height - 1]).astype(int)
    hi = np.clip(np.ceil(uv.max(axis=0)) + 1, 1, [width, height]).astype(int)
    region = np.asarray(frame[lo[1] : hi[1], lo[0] : hi[0]], dtype=np.float64)
    region = region[np.isfinite(region)]
    if region.size < 16:
        return None
    low, high = np.percentile(region, (1.0, 99.0))
    return (float(low), float(high)) if high > low else None


def _label(
    canvas: np.ndarray, text: str, org: tuple[int, int], font: float, colour: tuple[int, ...]
) -> None:
    """Write ``text`` with a black outline, legible on dark and bright backgrounds."""
    for col, width in (((0, 0, 0), 3), (colour, 1)):
        cv2.putText(canvas, text, org, cv2.FONT_HERSHEY_SIMPLEX, font, col, width, cv2.LINE_AA)


def overlay_frame(
    images: Mapping[str, np.ndarray],
    cameras: Mapping[str, Camera],
    bones: Mapping[str, BoneModel],
    poses: Mapping[str, np.ndarray],
    *,
    frame: int | None = None,
    max_view_px: int = 800,
    trapezoids: Mapping[str, np.ndarray | None] | None = None,
    crop_margin_px: float | None = None,
) -> np.ndarray:
    """Return the overlay of one frame: all views side by side, RGB uint8.

    Parameters
    ----------
    images : mapping of camera name to (H, W) array
        The frame in each view.
    cameras : mapping of camera name to Camera
        The cameras (their order sets the order of the views).
    bones : mapping of str to BoneModel
        Bone models; their order sets the colours.
    poses : mapping of bone name to (4, 4) array
        Poses to draw.
    frame : int, optional
        Frame index written in each view's title.
    max_view_px : int
        Longest side of each view in the overlay.
    trapezoids : mapping of camera name to (3, 3) array or None, optional
        Raw-to-corrected homographies.
    crop_margin_px : float, optional
        Cut each view (without trapezoid) to the bones' projected box plus this margin.

    Returns
    -------
    (h, w, 3) array of uint8
        RGB image.
    """
    trapezoids = trapezoids or {}
    colours = {name: bone_colour(i) for i, name in enumerate(bones)}
    views = []
    for cam_name, camera in cameras.items():
        img = images[cam_name]
        if crop_margin_px is not None and trapezoids.get(cam_name) is None:
            img, camera = crop_to_bones(img, camera, bones, poses, crop_margin_px)
        scale = min(1.0, max_view_px / max(img.shape))
        title = cam_name if frame is None else f"{cam_name}  frame {frame}"
        views.append(
            draw_view(img, camera, bones, poses, colours=colours, scale=scale,
                      trapezoid=trapezoids.get(cam_name), title=title)
        )  # fmt: skip
    height = max(v.shape[0] for v in views)
    padded = [
        cv2.copyMakeBorder(v, 0, height - v.shape[0], 0, 4, cv2.BORDER_CONSTANT, value=0)
        for v in views
    ]
    return cv2.cvtColor(np.hstack(padded)[:, :-4], cv2.COLOR_BGR2RGB)


def crop_to_bones(
    image: np.ndarray,
    camera: Camera,
    bones: Mapping[str, BoneModel],
    poses: Mapping[str, np.ndarray],
    margin_px: float,
) -> tuple[np.ndarray, Camera]:
    """Cut a view to the box of the posed bones' projected vertices plus a margin.

    Parameters
    ----------
    image : (H, W) array
        The frame.
    camera : Camera
        Its camera.
    bones, poses
        As in :func:`overlay_frame` (bones without a finite pose are ignored).
    margin_px : float
        Margin around the box, pixels.

    Returns
    -------
    image : (h, w) array
        The cut frame (the whole frame when no bone projects into it).
    camera : Camera
        The camera of the cut frame (``P`` shifted by the cut's corner).
    """
    points = [
        np.asarray(tf)[:3, :3] @ bones[name].vertices.T + np.asarray(tf)[:3, 3:4]
        for name, tf in poses.items()
        if name in bones and np.all(np.isfinite(tf))
    ]
    if not points:
        return image, camera
    uv = camera.project(np.hstack(points).T)
    uv = uv[np.all(np.isfinite(uv), axis=1)]
    h, w = image.shape[:2]
    if len(uv) == 0:
        return image, camera
    x0 = int(np.clip(np.floor(uv[:, 0].min() - margin_px), 0, w - 1))
    y0 = int(np.clip(np.floor(uv[:, 1].min() - margin_px), 0, h - 1))
    x1 = int(np.clip(np.ceil(uv[:, 0].max() + margin_px) + 1, x0 + 1, w))
    y1 = int(np.clip(np.ceil(uv[:, 1].max() + margin_px) + 1, y0 + 1, h))
    shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
    cut = Camera(name=camera.name, P=shift @ camera.P, width=x1 - x0, height=y1 - y0)
    return image[y0:y1, x0:x1], cut


def write_png(path: str | os.PathLike[str], rgb: np.ndarray) -> Path:
    """Write an RGB uint8 image as PNG; return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
            raise OSError(f"{path}: could not write PNG")
    return path


def write_overlays(
    out_dir: str | os.PathLike[str],
    frames: Sequence[int],
    read_images: Callable[[int], Mapping[str, np.ndarray]],
    cameras: Mapping[str, Camera],
    bones: Mapping[str, BoneModel],
    poses: Mapping[str, Mapping[int, np.ndarray]],
    *,
    max_view_px: int = 800,
    trapezoids: Mapping[str, np.ndarray | None] | None = None,
    gif: bool = False,
    gif_view_px: int = 360,
    frame_rate: float | None = None,
    progress: Callable[..., Any] | None = None,
    crop_margin_px: float | None = None,
) -> dict[str, Any]:
    """Write ``overlay_NNNN.png`` for each frame, and optionally ``overlays.gif``.

    Parameters
    ----------
    out_dir : path-like
        Output folder (created).
    frames : sequence of int
        Frames to draw.
    read_images : callable
        ``read_images(k) -> {camera name: (H, W) array}``.
    cameras, bones, max_view_px, trapezoids
        As in :func:`overlay_frame`.
    poses : mapping of bone name to mapping of frame to (4, 4) array
        Poses per bone and frame; a bone without a pose in a frame is not drawn there.
    gif : bool
        Also write an animated GIF of all the frames (views of ``gif_view_px``).
    gif_view_px : int
        Longest side of each view in the GIF.
    frame_rate : float, optional
        GIF playback rate (default 10 frames per second).
    progress : callable, optional
        Called once per frame.
    crop_margin_px : float, optional
        As in :func:`overlay_frame`.

    Returns
    -------
    dict
        ``{"png": {frame: Path}, "gif": Path or None}``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    pngs: dict[int, Path] = {}
    gif_frames = []
    for k in frames:
        images = read_images(k)
        frame_poses = {b: per[k] for b, per in poses.items() if k in per}
        rgb = overlay_frame(images, cameras, bones, frame_poses, frame=k,
                            max_view_px=max_view_px, trapezoids=trapezoids,
                            crop_margin_px=crop_margin_px)  # fmt: skip
        pngs[k] = write_png(out / f"overlay_{k:04d}.png", rgb)
        if gif:
            small = min(1.0, gif_view_px * len(cameras) / rgb.shape[1])
            size = (max(1, round(rgb.shape[1] * small)), max(1, round(rgb.shape[0] * small)))
            gif_frames.append(cv2.resize(rgb, size, interpolation=cv2.INTER_AREA))
        if progress is not None:
            progress()
    gif_path = None
    if gif and gif_frames:
        from PIL import Image  # Pillow: a dependency of matplotlib

        gif_path = out / "overlays.gif"
        images = [Image.fromarray(f) for f in gif_frames]
        images[0].save(gif_path, save_all=True, append_images=images[1:], loop=0,
                       duration=round(1000.0 / (frame_rate or 10.0)))  # fmt: skip
    return {"png": pngs, "gif": gif_path}
