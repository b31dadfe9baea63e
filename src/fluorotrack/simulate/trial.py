"""Render a complete simulated trial folder (``fluorotrack-trial/1``) from the real CT.

:func:`simulate` is what ``fluorotrack simulate`` runs. The folder it writes::

    trial.toml                cameras (true P), bones, truth, [simulation] settings
    images/<cam>/NNNN.tif     16-bit frames, bone dark
    meshes/<bone>.stl         bone models (model coordinates = CT mm) + <bone>.frame.json
    truth/poses.csv           true tf_world_bone per frame and bone
    truth/cameras.toml        true P per camera
    initial/poses.csv         every frame's truth perturbed by an independent seeded error
    markers/<bone>.csv        bead model coordinates (XMALab frame-spec), with --markers
    calibration/              fluorotrack-calibration/1 (L-frame, bar, cube placements)
    simulation.json           settings, seed, interpenetration, window, timings
    preview.png               frame 0 of both views with the truth mesh outlines

The background line integrals of each camera are rendered once and cached (``.npz`` under
``<cache>/simulate/backgrounds``, keyed by the CT, the scene and geometry settings and the
renderer's source code).
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import shutil
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
import tomli_w

import fluorotrack
from fluorotrack.data import CT_FILES, VERTEBRAE, cache_dir, fetch_ct
from fluorotrack.errors import InputError
from fluorotrack.imaging.drr import MU_STEEL_60KEV, RayGeometry, render_drr, render_spheres
from fluorotrack.io.images import write_tiff16
from fluorotrack.io.meshes import frame_file_for, load_bone_model
from fluorotrack.io.poses import PoseRow, write_poses_csv
from fluorotrack.io.trial import write_trial
from fluorotrack.io.xmalab import write_frame_spec
from fluorotrack.models.bone import BoneModel
from fluorotrack.models.volume import read_volume
from fluorotrack.simulate.formation import FormationSettings, form_image, window_for
from fluorotrack.simulate.geometry import BiplaneGeometry, camera_rays, cameras_from_rays
from fluorotrack.simulate.motion import MotionSettings, make_motion, perturb_pose
from fluorotrack.simulate.objects import bone_markers, calibration_objects, calibration_placements
from fluorotrack.simulate.presets import SPINE4, Preset, get_preset
from fluorotrack.simulate.volumes import BoneVolume, Scene, build_scene

BEAD_DIAMETER_MM = 2.0
MARKER_DIAMETER_MM = 1.5
REFERENCE_CLICK_SIGMA_PX = 0.35  # per axis: ~0.5 px radial, like a human click


@dataclass(frozen=True)
class SimulationOptions:
    """Everything that defines a simulated trial (besides the CT).

    Parameters
    ----------
    preset : str
        Preset name (see :data:`fluorotrack.simulate.presets.PRESETS`).
    frames : int, optional
        Number of frames (default: the preset's).
    seed : int
        Seed of the motion, the noise and the initial errors.
    initial_error : (float, float)
        Error of the initial poses: translation mm, rotation degrees.
    fov : str, optional
        ``limb`` or ``thorax`` (default: the preset's).
    limb_radius_mm : float
        Tissue kept around the bones in the ``limb`` field.
    bone_gain : float
        Bone gain of :func:`fluorotrack.imaging.drr.hu_to_mu` (contrast of bone).
    markers : bool
        Fix 4 steel beads on every moving bone.
    calibration : bool
        Write the calibration folder.
    geometry : BiplaneGeometry
    formation : FormationSettings
    motion : MotionSettings
    meshes : str, optional
        Folder with ``<bone>.stl`` meshes in CT mm (default: the ``mesh_paths`` given to
        :func:`simulate`; :func:`fluorotrack.pipeline.simulate.simulate_trial` gives the demo
        meshes, cached).
    """

    preset: str = "spine4-static"
    frames: int | None = None
    seed: int = 0
    initial_error: tuple[float, float] = (2.0, 2.0)
    fov: str | None = None
    limb_radius_mm: float = 40.0
    bone_gain: float = 3.0
    markers: bool = False
    calibration: bool = True
    geometry: BiplaneGeometry = field(default_factory=BiplaneGeometry)
    formation: FormationSettings = field(default_factory=FormationSettings)
    motion: MotionSettings = field(default_factory=MotionSettings)
    meshes: str | None = None

    def to_dict(self) -> dict:
        """Return the options as plain JSON-able values."""
        d = asdict(self)
        d["geometry"] = self.geometry.to_dict()
        d["formation"] = self.formation.to_dict()
        d["motion"] = {k: (list(v) if isinstance(v, tuple) else v)
                       for k, v in asdict(self.motion).items()}
        d["initial_error"] = list(self.initial_error)
        return d


def soft_organ_labels(structures: Path, groups: tuple[str, ...] = ("organs", "cardiac")
                      ) -> list[int]:
    """Labels of the given groups (default organs and vessels) of the CT's ``structures.csv``."""
    out = []
    with open(structures, encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            if row.get("group") in groups:
                out.append(int(row["id"]))
    return out


def code_version() -> str:
    """Return a short hash of the simulator's and renderer's source (for cache keys)."""
    here = Path(__file__).resolve().parent
    files = sorted(here.glob("*.py")) + sorted((here.parent / "imaging").glob("*drr*.py"))
    digest = hashlib.sha256(fluorotrack.__version__.encode())
    for path in files:
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _key(obj: object) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:20]


def _rays_record(rays: RayGeometry) -> list:
    return [rays.source.round(9).tolist(), rays.pixel_to_ray.round(9).tolist(),
            rays.width, rays.height]


#: Most files kept in each cache folder (older ones are removed when a new one is written).
CACHE_KEEP = 12


def _prune(folder: Path, keep: int = CACHE_KEEP) -> None:
    files = sorted((p for p in folder.glob("*.npz") if not p.name.startswith(".")),
                   key=lambda p: p.stat().st_mtime, reverse=True)
    for old in files[keep:]:
        old.unlink(missing_ok=True)


def cached_scene(ct_path: Path, mask_path: Path, key: str, **kwargs: object) -> Scene:
    """Return :func:`build_scene` of the CT, from ``<cache>/simulate/scenes/<key>.npz`` if there."""
    folder = cache_dir() / "simulate" / "scenes"
    path = folder / f"{key}.npz"
    if path.is_file():
        with np.load(path, allow_pickle=False) as data:
            meta = json.loads(str(data["meta"]))
            bones = {
                n: BoneVolume(n, data[f"mu_{n}"], data[f"affine_{n}"], meta["fill_hu"][n])
                for n in meta["bones"]
            }
            return Scene(data["background_mu"], data["background_affine"], bones,
                         data["isocentre_ct"], data["tf_world_ct"], meta["settings"])
    scene = build_scene(read_volume(ct_path), read_volume(mask_path), **kwargs)
    folder.mkdir(parents=True, exist_ok=True)
    arrays = {"background_mu": scene.background_mu, "background_affine": scene.background_affine,
              "isocentre_ct": scene.isocentre_ct, "tf_world_ct": scene.tf_world_ct}
    for n, b in scene.bones.items():
        arrays[f"mu_{n}"] = b.mu
        arrays[f"affine_{n}"] = b.affine
    meta = {"bones": list(scene.bones), "settings": scene.settings,
            "fill_hu": {n: b.fill_hu for n, b in scene.bones.items()}}
    tmp = folder / f".{key}.{os.getpid()}.tmp.npz"
    np.savez_compressed(tmp, meta=np.array(json.dumps(meta)), **arrays)
    tmp.replace(path)
    _prune(folder)
    return scene


def attach_cached_sdf(bone: BoneModel, mesh_path: Path) -> None:
    """Give ``bone`` its signed distance field from the cache (computed and stored if absent).

    The field is the registration layer's :func:`fluorotrack.models.sdf.bone_sdf`, stored in
    ``<cache>/simulate/sdf/`` keyed by the mesh file's and sdf module's content.
    """
    from fluorotrack.models import sdf as sdf_module

    digest = hashlib.sha256(Path(mesh_path).read_bytes())
    digest.update(Path(sdf_module.__file__).read_bytes())
    path = cache_dir() / "simulate" / "sdf" / f"{digest.hexdigest()[:20]}.npz"
    if path.is_file():
        with np.load(path) as data:
            bone.extra["sdf"] = sdf_module.SignedDistanceField(
                data["values"], data["origin"], float(data["spacing"]), float(data["margin"])
            )
        return
    field_ = sdf_module.bone_sdf(bone)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
    np.savez_compressed(tmp, values=field_.values, origin=field_.origin,
                        spacing=field_.spacing, margin=field_.margin)
    tmp.replace(path)
    _prune(path.parent)


def load_scene(
    preset: str, *, fov: str | None = None, limb_radius_mm: float = 40.0,
    bone_gain: float = 3.0,
) -> tuple[Scene, str]:
    """Return the real CT's scene for a preset (cached) and its cache key.

    Parameters
    ----------
    preset : str
        Preset name: its moving and hidden bones (``calibration``: T11-L2 at rest).
    fov : {"limb", "thorax"}, optional
        Default: the preset's.
    limb_radius_mm, bone_gain : float
        See :func:`fluorotrack.simulate.volumes.build_scene`.

    Returns
    -------
    scene : Scene
    key : str
    """
    p = get_preset(preset)
    ct_paths = fetch_ct(quiet=True)
    moving = p.moving if p.moving else SPINE4
    scene_args = {
        "moving": {n: VERTEBRAE[n] for n in moving},
        "hidden": {n: VERTEBRAE[n] for n in p.hidden},
        "no_contrast": soft_organ_labels(ct_paths.structures),
        "bone_labels": soft_organ_labels(ct_paths.structures, ("vertebrae", "ribs", "skeleton")),
        "fov": fov or p.fov,
        "limb_radius_mm": float(limb_radius_mm),
        "bone_gain": float(bone_gain),
    }
    key = _key([CT_FILES["cxr.nii.gz"][1], CT_FILES["mask.nii.gz"][1], scene_args,
                code_version()])
    return cached_scene(ct_paths.ct, ct_paths.mask, key, **scene_args), key


def background_line_integrals(
    scene: Scene, rays: dict[str, RayGeometry], *, scene_key: str
) -> tuple[dict[str, np.ndarray], dict[str, float], bool]:
    """Render (or load from the cache) each camera's background line integrals.

    Parameters
    ----------
    scene : Scene
    rays : dict of str to RayGeometry
    scene_key : str
        Identifies the CT and the scene settings.

    Returns
    -------
    images : dict of str to (H, W) float64 array
    seconds : dict of str to float
        Render time per camera (0 when loaded from the cache).
    cached : bool
        True when every camera came from the cache.
    """
    folder = cache_dir() / "simulate" / "backgrounds"
    folder.mkdir(parents=True, exist_ok=True)
    out: dict[str, np.ndarray] = {}
    seconds: dict[str, float] = {}
    all_cached = True
    for name, r in rays.items():
        key = _key([scene_key, _rays_record(r), code_version()])
        path = folder / f"{name}-{key}.npz"
        if path.is_file():
            with np.load(path) as data:
                out[name] = data["line_integrals"].astype(np.float64)
            seconds[name] = 0.0
            continue
        all_cached = False
        t0 = time.perf_counter()
        img = render_drr(scene.background_mu, scene.background_affine, r,
                         tf_world_volume=scene.tf_world_ct)
        seconds[name] = time.perf_counter() - t0
        tmp = folder / f".{name}-{key}.{os.getpid()}.tmp.npz"
        img32 = img.astype(np.float32)
        np.savez_compressed(tmp, line_integrals=img32)
        tmp.replace(path)
        _prune(folder, keep=4 * CACHE_KEEP)
        out[name] = img32.astype(np.float64)  # as a later cached run reads it
    return out, seconds, all_cached


def render_bones(
    scene: Scene,
    rays: RayGeometry,
    poses: dict[str, np.ndarray],
    out: np.ndarray,
) -> np.ndarray:
    """Add each moving bone's line integrals at its pose (bone model -> world) to ``out``."""
    for name, tf in poses.items():
        bone = scene.bones[name]
        render_drr(bone.mu, bone.affine, rays, tf_world_volume=tf, out=out)
    return out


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
        grey = (small.astype(np.float64) / 65535.0 * 255.0).astype(np.uint8)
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


def _load_meshes(names: tuple[str, ...], meshes: str | None,
                 mesh_paths: Mapping[str, Path] | None) -> dict[str, Path]:
    if meshes is not None:
        folder = Path(meshes)
        out = {n: folder / f"{n}.stl" for n in names}
        for n, p in out.items():
            if not p.is_file():
                raise InputError(f"{p}: mesh of bone {n} not found")
        return out
    if mesh_paths is None:
        raise InputError("meshes: no folder of <bone>.stl given (SimulationOptions.meshes); "
                         "fluorotrack.pipeline.simulate_trial uses the demo meshes")
    missing = [n for n in names if n not in mesh_paths]
    if missing:
        raise InputError(f"demo meshes: no mesh for {', '.join(missing)}")
    return {n: Path(mesh_paths[n]) for n in names}


def _write_frame_spec(path: Path, points: np.ndarray, names: list[str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_frame_spec(path, points, names)


def _matrix(tf: np.ndarray) -> list[list[float]]:
    return [[float(x) for x in row] for row in np.asarray(tf)]


def _penetration_function(bones: list[BoneModel], tf_rest: np.ndarray) -> Callable:
    from fluorotrack.models.sdf import penetration_depth

    def depth(motions: np.ndarray) -> float:
        worst = 0.0
        for a in range(len(bones)):
            for b in range(a + 1, len(bones)):
                d = penetration_depth(bones[a], motions[a] @ tf_rest, bones[b],
                                      motions[b] @ tf_rest)
                worst = max(worst, d)
        return worst

    return depth


def write_calibration(
    folder: Path,
    rays: dict[str, RayGeometry],
    rest_integrals: dict[str, np.ndarray],
    windows: dict[str, tuple[float, float]],
    formation: FormationSettings,
    pitch_mm: float,
    rng: np.random.Generator,
    progress: Callable[[int], None] | None = None,
) -> dict:
    """Write a ``fluorotrack-calibration/1`` folder; return a summary."""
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
            line = rest_integrals[cam].copy()
            render_spheres(world, BEAD_DIAMETER_MM / 2, MU_STEEL_60KEV, r, out=line)
            img = form_image(line, settings=formation, pitch_mm=pitch_mm,
                             window=windows[cam], rng=rng)
            rel = f"images/{cam}/{pname}.tif"
            write_tiff16(folder / rel, img)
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
                (folder / rel_ref).write_text("\n".join(rows) + "\n", encoding="utf-8")
                entry["references"][cam] = rel_ref
                n_refs.append(len(pick))
        if not entry["references"]:
            del entry["references"]
        placements.append(entry)
        if progress is not None:
            progress(1)
    doc["placements"] = placements
    (folder / "calibration.toml").write_bytes(tomli_w.dumps(doc).encode("utf-8"))
    return {"placements": len(placements), "min_references": min(n_refs) if n_refs else 0}


def _cameras_toml(cameras: dict) -> dict:
    return {"cameras": {n: {"projection": _matrix(c.P), "width": int(c.width),
                            "height": int(c.height)} for n, c in cameras.items()}}


def n_steps(options: SimulationOptions) -> int:
    """Return the number of progress steps of :func:`simulate` (frames + placements)."""
    preset = get_preset(options.preset)
    frames = preset.n_frames if options.frames is None else options.frames
    if not preset.moving:
        frames = 0
    cal = len(calibration_placements()) if (options.calibration or not preset.moving) else 0
    return frames + cal


def simulate(
    out_dir: str | Path,
    options: SimulationOptions,
    *,
    progress: Callable[[int], None] | None = None,
    mesh_paths: Mapping[str, Path] | None = None,
) -> dict:
    """Render a simulated trial into ``out_dir``; return the summary (also in simulation.json).

    Parameters
    ----------
    out_dir : path-like
        Output folder (created; existing files of the same names are overwritten).
    options : SimulationOptions
    progress : callable, optional
        Called with ``1`` after each frame and each calibration placement.
    mesh_paths : mapping of str to Path, optional
        Bone name -> mesh file, used when ``options.meshes`` is None.

    Returns
    -------
    dict
        Summary: preset, frames, bones, cameras, max interpenetration (mm), timings (s),
        paths.
    """
    t_start = time.perf_counter()
    preset: Preset = get_preset(options.preset)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fov = options.fov or preset.fov
    n_frames = preset.n_frames if options.frames is None else int(options.frames)
    calibration_only = not preset.moving
    if not calibration_only and n_frames < 1:
        raise InputError(f"frames: need at least 1, got {n_frames}")
    moving = preset.moving if preset.moving else SPINE4
    t0 = time.perf_counter()
    scene, scene_key = load_scene(preset.name, fov=fov, limb_radius_mm=options.limb_radius_mm,
                                  bone_gain=options.bone_gain)
    t_scene = time.perf_counter() - t0
    rays = camera_rays(options.geometry)
    cameras = cameras_from_rays(rays)
    pitch = options.geometry.pitch_mm
    background, bg_seconds, bg_cached = background_line_integrals(scene, rays,
                                                                  scene_key=scene_key)
    rng_noise = np.random.default_rng([options.seed, 1])
    rng_init = np.random.default_rng([options.seed, 2])
    tf_rest = scene.tf_world_ct

    rest_integrals = {}
    for cam, r in rays.items():
        rest_integrals[cam] = render_bones(scene, r, {n: tf_rest for n in moving},
                                           background[cam].copy())
    windows = {cam: window_for(rest_integrals[cam], options.formation) for cam in rays}

    summary: dict = {
        "format": "fluorotrack-simulation/1",
        "preset": preset.name,
        "description": preset.description,
        "seed": options.seed,
        "options": options.to_dict(),
        "fov": fov,
        "code_version": code_version(),
        "isocentre_ct_mm": scene.isocentre_ct.tolist(),
        "tf_world_ct": _matrix(tf_rest),
        "scene": scene.settings,
        "windows": {c: list(w) for c, w in windows.items()},
        "cameras": {n: {"projection": _matrix(c.P), "width": c.width, "height": c.height,
                        "source_mm": rays[n].source.tolist()} for n, c in cameras.items()},
        "seconds": {"scene": t_scene, "background": bg_seconds},
        "background_cached": bg_cached,
    }
    truth_dir = out / "truth"
    truth_dir.mkdir(parents=True, exist_ok=True)
    (truth_dir / "cameras.toml").write_bytes(tomli_w.dumps(_cameras_toml(cameras)).encode())

    if not calibration_only:
        summary.update(_simulate_frames(out, options, preset, scene, rays, cameras, background,
                                        windows, n_frames, rng_noise, rng_init, progress,
                                        mesh_paths))
    if options.calibration or calibration_only:
        t0 = time.perf_counter()
        summary["calibration"] = write_calibration(
            out / "calibration", rays, rest_integrals, windows, options.formation, pitch,
            np.random.default_rng([options.seed, 3]), progress,
        )
        summary["seconds"]["calibration"] = time.perf_counter() - t0
    summary["seconds"]["total"] = time.perf_counter() - t_start
    (out / "simulation.json").write_text(json.dumps(summary, indent=2), encoding="utf-8")
    summary["output"] = str(out)
    return summary


def _simulate_frames(
    out: Path, options: SimulationOptions, preset: Preset, scene: Scene,
    rays: dict[str, RayGeometry], cameras: dict, background: dict[str, np.ndarray],
    windows: dict[str, tuple[float, float]], n_frames: int, rng_noise: np.random.Generator,
    rng_init: np.random.Generator, progress: Callable[[int], None] | None,
    mesh_paths: Mapping[str, Path] | None = None,
) -> dict:
    names = preset.moving
    tf_rest = scene.tf_world_ct
    mesh_src = _load_meshes(names, options.meshes, mesh_paths)
    mesh_dir = out / "meshes"
    mesh_dir.mkdir(parents=True, exist_ok=True)
    bones: dict[str, BoneModel] = {}
    for n in names:
        dst = mesh_dir / f"{n}.stl"
        shutil.copyfile(mesh_src[n], dst)
        if frame_file_for(mesh_src[n]).is_file():
            shutil.copyfile(frame_file_for(mesh_src[n]), frame_file_for(dst))
        bones[n] = load_bone_model(dst, n)
        if len(names) > 1:
            attach_cached_sdf(bones[n], dst)
    centroids = np.array([tf_rest[:3, :3] @ bones[n].centroid + tf_rest[:3, 3] for n in names])
    t0 = time.perf_counter()
    depth_fn = _penetration_function([bones[n] for n in names], tf_rest)
    motions, depths, motion_info = make_motion(
        preset.motion, n_frames, centroids, seed=options.seed, settings=options.motion,
        penetration=depth_fn,
    )
    t_motion = time.perf_counter() - t0
    poses = motions @ tf_rest  # (F, B, 4, 4) tf_world_bone

    markers: dict[str, np.ndarray] = {}
    if options.markers:
        for b, n in enumerate(names):
            markers[n] = bone_markers(bones[n], radius_mm=MARKER_DIAMETER_MM / 2,
                                      seed=options.seed * 100 + b)
            _write_frame_spec(out / "markers" / f"{n}.csv", markers[n],
                              [f"{n}_{i + 1}" for i in range(len(markers[n]))])

    for cam in rays:  # a re-run into the same folder must not leave frames of a longer trial
        for old in (out / "images" / cam).glob("[0-9][0-9][0-9][0-9].tif"):
            old.unlink()
    t_render = []
    first_frames: dict[str, np.ndarray] = {}
    pitch = options.geometry.pitch_mm
    for f in range(n_frames):
        t0 = time.perf_counter()
        frame_poses = {n: poses[f, b] for b, n in enumerate(names)}
        for cam, r in rays.items():
            line = render_bones(scene, r, frame_poses, background[cam].copy())
            if markers:
                centres = np.concatenate([
                    markers[n] @ frame_poses[n][:3, :3].T + frame_poses[n][:3, 3] for n in names
                ])
                render_spheres(centres, MARKER_DIAMETER_MM / 2, MU_STEEL_60KEV, r, out=line)
            img = form_image(line, settings=options.formation, pitch_mm=pitch,
                             window=windows[cam], rng=rng_noise)
            write_tiff16(out / "images" / cam / f"{f:04d}.tif", img)
            if f == 0:
                first_frames[cam] = img
        t_render.append(time.perf_counter() - t0)
        if progress is not None:
            progress(1)

    truth_rows = [PoseRow(f, n, poses[f, b]) for f in range(n_frames) for b, n in enumerate(names)]
    write_poses_csv(out / "truth" / "poses.csv", truth_rows)
    err_mm, err_deg = options.initial_error
    initial = np.empty_like(poses)
    for f in range(n_frames):
        for b, n in enumerate(names):
            initial[f, b] = perturb_pose(poses[f, b], bones[n].centroid, err_mm, err_deg,
                                         rng_init)
    write_poses_csv(out / "initial" / "poses.csv",
                    [PoseRow(f, n, initial[f, b]) for f in range(n_frames)
                     for b, n in enumerate(names)])

    spec = {
        "format": "fluorotrack-trial/1",
        "name": f"simulated {preset.name}",
        "description": preset.description + f" (fluorotrack simulate, seed {options.seed})",
        "frame_rate": preset.frame_rate,
        "truth": "truth/poses.csv",
        "cameras": {
            n: {"images": f"images/{n}", "projection": _matrix(c.P)} for n, c in cameras.items()
        },
        "bones": {},
        "simulation": {
            "preset": preset.name, "seed": options.seed, "frames": n_frames, "fov": fov_of(scene),
            "initial_error_mm_deg": [float(err_mm), float(err_deg)],
            "photons": options.formation.photons, "binning": options.geometry.binning,
            "tilt_deg": options.geometry.tilt_deg, "code_version": code_version(),
            "max_penetration_mm": float(depths.max()) if len(depths) else 0.0,
        },
    }
    for b, n in enumerate(names):
        entry = {"mesh": f"meshes/{n}.stl", "initial_pose": _matrix(initial[0, b])}
        if options.markers:
            entry["markers"] = f"markers/{n}.csv"
        spec["bones"][n] = entry
    write_trial(out, spec)
    write_preview(out / "preview.png", first_frames, bones,
                  {n: poses[0, b] for b, n in enumerate(names)}, cameras)
    return {
        "frames": n_frames,
        "bones": list(names),
        "max_penetration_mm": float(depths.max()) if len(depths) else 0.0,
        "penetration_mm": depths.tolist(),
        "motion": motion_info,
        "markers": bool(options.markers),
        "seconds_per_frame": float(np.median(t_render)) if t_render else 0.0,
        "seconds_motion": t_motion,
    }


def fov_of(scene: Scene) -> str:
    """Return the field of view a scene was built with."""
    return str(scene.settings["fov"])


def with_overrides(options: SimulationOptions, **overrides: object) -> SimulationOptions:
    """Return ``options`` with top-level or nested (``geometry``, ``formation``) fields replaced.

    Keys of :class:`BiplaneGeometry` (``binning``, ``tilt_deg``, ``sid_mm``...) and of
    :class:`FormationSettings` (``photons``, ``blur_mm``...) may be given directly.
    """
    top = {k: v for k, v in overrides.items() if k in SimulationOptions.__dataclass_fields__}
    geo = {k: v for k, v in overrides.items() if k in BiplaneGeometry.__dataclass_fields__}
    form = {k: v for k, v in overrides.items() if k in FormationSettings.__dataclass_fields__}
    mot = {k: v for k, v in overrides.items() if k in MotionSettings.__dataclass_fields__}
    unknown = set(overrides) - set(top) - set(geo) - set(form) - set(mot)
    if unknown:
        raise InputError(f"simulation options: unknown {', '.join(sorted(unknown))}")
    options = replace(options, **top)
    if geo:
        options = replace(options, geometry=replace(options.geometry, **geo))
    if form:
        options = replace(options, formation=replace(options.formation, **form))
    if mot:
        options = replace(options, motion=replace(options.motion, **mot))
    return options
