"""What a simulated trial holds besides its frames: preview, calibration folder, images.

:func:`write_preview` draws the truth outlines of the meshes (every projected triangle
filled, then ``cv2.findContours``: independent of the registration's contour code);
:func:`write_calibration` writes the ``fluorotrack-calibration/1`` folder from a renderer
of the rest scene with beads in it, so both the plain and the ``-real`` image chains use it.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import tifffile
import tomli_w

from fluorotrack.imaging.drr import RayGeometry
from fluorotrack.io._files import atomic_path, atomic_write_bytes, atomic_write_text
from fluorotrack.io.images import write_tiff16
from fluorotrack.io.xmalab import write_frame_spec
from fluorotrack.models.bone import BoneModel
from fluorotrack.simulate.objects import calibration_objects, calibration_placements

BEAD_DIAMETER_MM = 2.0
REFERENCE_CLICK_SIGMA_PX = 0.35  # per axis: ~0.5 px radial, like a human click


def write_frame_image(path: Path, image: np.ndarray) -> Path:
    """Write a frame: 16-bit TIFF (:func:`write_tiff16`), or 8-bit TIFF for a uint8 image."""
    if image.dtype == np.uint8:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            tifffile.imwrite(tmp, image, photometric="minisblack", compression="zlib")
        return path
    return write_tiff16(path, image)


def _write_frame_spec(path: Path, points: np.ndarray, names: list[str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_frame_spec(path, points, names)


def _matrix(tf: np.ndarray) -> list[list[float]]:
    return [[float(x) for x in row] for row in np.asarray(tf)]


def outline_mask(bone: BoneModel, tf_world_bone: np.ndarray, P: np.ndarray,
                 width: int, height: int) -> np.ndarray:
    """Silhouette (uint8 0/255) of a posed mesh, by filling every projected triangle."""
    v = bone.vertices @ tf_world_bone[:3, :3].T + tf_world_bone[:3, 3]
    h = np.column_stack([v, np.ones(len(v))]) @ P.T
    uv = h[:, :2] / h[:, 2:3]
    tris = np.rint(uv[bone.faces] * 16.0).astype(np.int32)  # 4 fractional bits
    mask = np.zeros((height, width), dtype=np.uint8)
    for tri in tris:  # one by one: fillPoly of all would apply the even-odd rule
        cv2.fillConvexPoly(mask, tri, 255, lineType=cv2.LINE_8, shift=4)
    return mask


_COLOURS = [(255, 80, 80), (80, 220, 80), (80, 160, 255), (255, 200, 0), (220, 80, 255)]


def write_preview(path: Path, frames: dict[str, np.ndarray], bones: dict[str, BoneModel],
                  poses: dict[str, np.ndarray], cameras: dict, *, max_width: int = 900) -> Path:
    """Write frame 0 of every view side by side with the truth outlines of the meshes."""
    panels = []
    for name, img in frames.items():
        cam = cameras[name]
        scale = min(1.0, max_width / img.shape[1])
        small = cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        top = 255.0 if img.dtype == np.uint8 else 65535.0
        grey = (small.astype(np.float64) / top * 255.0).astype(np.uint8)
        rgb = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
        for b, (bone_name, tf) in enumerate(poses.items()):
            mask = outline_mask(bones[bone_name], tf, np.asarray(cam.P), cam.width, cam.height)
            contours, _ = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
            scaled = [np.rint((c.astype(np.float64) + 0.5) * scale - 0.5).astype(np.int32)
                      for c in contours]
            colour = _COLOURS[b % len(_COLOURS)]
            cv2.drawContours(rgb, scaled, -1, colour[::-1], 1, lineType=cv2.LINE_AA)
        cv2.putText(rgb, name, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (0, 255, 255), 2)
        panels.append(rgb)
    height = max(p.shape[0] for p in panels)
    panels = [np.pad(p, ((0, height - p.shape[0]), (0, 4), (0, 0))) for p in panels]
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.hstack(panels))
    return path


def write_calibration(
    folder: Path,
    rays: dict[str, RayGeometry],
    render: Callable[[str, np.ndarray, np.random.Generator], np.ndarray],
    rng: np.random.Generator,
    progress: Callable[[int], None] | None = None,
) -> dict:
    """Write a ``fluorotrack-calibration/1`` folder; return a summary.

    ``render(camera, bead_centres_world, rng)`` returns that camera's image of the scene at
    rest with the beads (``BEAD_DIAMETER_MM`` steel spheres) in it; ``rng`` draws its noise
    and the clicks.
    """
    objects = calibration_objects()
    folder.mkdir(parents=True, exist_ok=True)
    doc: dict = {"format": "fluorotrack-calibration/1", "units": "mm",
                 "cameras": list(rays), "bead_diameter_mm": BEAD_DIAMETER_MM, "objects": {}}
    for name, (pts, names) in objects.items():
        _write_frame_spec(folder / "objects" / f"{name}.csv", pts, names)
        doc["objects"][name] = {"beads": f"objects/{name}.csv"}
    placements = []
    n_refs = []
    for pname, obj, tf in calibration_placements():
        pts, names = objects[obj]
        world = pts @ tf[:3, :3].T + tf[:3, 3]
        entry = {"name": pname, "object": obj, "tf_world_object": _matrix(tf),
                 "images": {}, "references": {}}
        for cam, r in rays.items():
            img = render(cam, world, rng)
            rel = f"images/{cam}/{pname}.tif"
            write_frame_image(folder / rel, img)
            entry["images"][cam] = rel
            uv = r.project(world)
            inside = np.all((uv > 8) & (uv < [r.width - 9, r.height - 9]), axis=1)
            gaps = np.linalg.norm(uv[:, None] - uv[None], axis=2) + np.eye(len(uv)) * 1e9
            alone = inside & (gaps.min(axis=1) > 10.0)
            idx = np.flatnonzero(alone)
            if len(idx) >= 4:
                pick = idx[np.unique(np.linspace(0, len(idx) - 1, min(len(idx), 5)).round()
                                     .astype(int))]
                clicks = uv[pick] + rng.normal(0.0, REFERENCE_CLICK_SIGMA_PX, (len(pick), 2))
                rel_ref = f"references/{cam}/{pname}.csv"
                (folder / rel_ref).parent.mkdir(parents=True, exist_ok=True)
                rows = ["name,u,v"] + [f"{names[i]},{c[0]:.3f},{c[1]:.3f}"
                                       for i, c in zip(pick, clicks, strict=True)]
                atomic_write_text(folder / rel_ref, "\n".join(rows) + "\n")
                entry["references"][cam] = rel_ref
                n_refs.append(len(pick))
        if not entry["references"]:
            del entry["references"]
        placements.append(entry)
        if progress is not None:
            progress(1)
    doc["placements"] = placements
    atomic_write_bytes(folder / "calibration.toml", tomli_w.dumps(doc).encode("utf-8"))
    return {"placements": len(placements), "min_references": min(n_refs) if n_refs else 0}
