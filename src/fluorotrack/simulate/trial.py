"""Render a complete simulated trial folder (``fluorotrack-trial/1``) from the real CT.

:func:`simulate` is what ``fluorotrack simulate`` runs. The folder it writes::

    trial.toml                cameras (true P), bones, truth, [simulation] settings
    images/<cam>/NNNN.tif     16-bit frames, bone dark
    meshes/<bone>.stl         bone models (model coordinates = CT mm) + <bone>.frame.json
    volumes/<bone>.nii.gz     the plain CT (HU) around each bone, in its mesh's coordinates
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

import json
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Protocol

import numpy as np

from fluorotrack.data import VERTEBRAE
from fluorotrack.errors import InputError
from fluorotrack.imaging.drr import MU_STEEL_60KEV, RayGeometry, render_spheres
from fluorotrack.io._files import atomic_write_text
from fluorotrack.io.cameras import CameraEntry, write_cameras_toml
from fluorotrack.io.meshes import frame_file_for, load_bone_model
from fluorotrack.io.poses import PoseRow, write_poses_csv
from fluorotrack.io.trial import write_trial
from fluorotrack.models.bone import BoneModel
from fluorotrack.simulate.formation import FormationSettings, form_image, window_for
from fluorotrack.simulate.geometry import BiplaneGeometry, camera_rays, cameras_from_rays
from fluorotrack.simulate.motion import MotionSettings, make_motion, perturb_pose
from fluorotrack.simulate.objects import bone_markers, calibration_placements
from fluorotrack.simulate.outputs import (
    BEAD_DIAMETER_MM,
    _matrix,
    _write_frame_spec,
    write_calibration,
    write_frame_image,
    write_preview,
)
from fluorotrack.simulate.presets import SPINE4, Preset, get_preset
from fluorotrack.simulate.scene_cache import (
    attach_cached_sdf,
    background_line_integrals,
    code_version,
    load_scene,
    real_ct_volumes,
    render_bones,
)
from fluorotrack.simulate.volumes import Scene

MARKER_DIAMETER_MM = 1.5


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
    real_bits : int
        Bit depth (16 or 8) of the ``-real`` presets' frames.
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
    real_bits: int = 16

    def to_dict(self) -> dict:
        """Return the options as plain JSON-able values."""
        d = asdict(self)
        d["geometry"] = self.geometry.to_dict()
        d["formation"] = self.formation.to_dict()
        d["motion"] = {k: (list(v) if isinstance(v, tuple) else v)
                       for k, v in asdict(self.motion).items()}
        d["initial_error"] = list(self.initial_error)
        return d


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


def write_bone_volumes(out: Path, names: tuple[str, ...]) -> dict[str, str]:
    """Write ``volumes/<bone>.nii.gz`` for each bone; return bone -> path relative to ``out``.

    Each is the real CT around the bone's label (the mask its demo mesh is made from),
    :func:`fluorotrack.models.volume.crop_to_mask` with its 10 mm margin: the plain CT in HU
    on its own grid (not the simulator's scene, nor the ``-real`` presets' finer bones),
    written by :func:`fluorotrack.models.volume.write_bone_volume` so that its affine maps
    voxels to the mesh's (CT mm) coordinates.
    """
    from fluorotrack.models.segmentation import mask_from_label
    from fluorotrack.models.volume import crop_to_mask, write_bone_volume

    ct, labels = real_ct_volumes()
    out_paths = {}
    for n in names:
        rel = f"volumes/{n}.nii.gz"
        write_bone_volume(out / rel, crop_to_mask(ct, mask_from_label(labels, VERTEBRAE[n])))
        out_paths[n] = rel
    return out_paths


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


class ImageChain(Protocol):
    """How a trial's images are made: a scene, its frames and its calibration images."""

    scene: Scene
    record: dict
    seconds: dict
    background_cached: bool

    def render_frame(self, poses: dict[str, np.ndarray], marker_centres: np.ndarray | None
                     ) -> dict[str, np.ndarray]:
        """Return each camera's frame with the bones at ``poses`` (tf_world_bone)."""

    def render_calibration(self, camera: str, beads: np.ndarray, rng: np.random.Generator
                           ) -> np.ndarray:
        """Return a camera's image of the rest scene with calibration beads (world mm).

        ``rng`` is the calibration folder's generator (noise and clicks share it).
        """


class PlainChain:
    """The plain presets' images: registration-style DRRs, gain, log, linear window.

    Parameters
    ----------
    options : SimulationOptions
    preset : Preset
    fov : str
    rays : dict of str to RayGeometry
    """

    def __init__(self, options: SimulationOptions, preset: Preset, fov: str,
                 rays: dict[str, RayGeometry]) -> None:
        moving = preset.moving if preset.moving else SPINE4
        t0 = time.perf_counter()
        self.scene, scene_key = load_scene(preset.name, fov=fov,
                                           limb_radius_mm=options.limb_radius_mm,
                                           bone_gain=options.bone_gain)
        t_scene = time.perf_counter() - t0
        self.rays = rays
        self.options = options
        self.background, bg_seconds, self.background_cached = background_line_integrals(
            self.scene, rays, scene_key=scene_key)
        self.rng_noise = np.random.default_rng([options.seed, 1])
        tf_rest = self.scene.tf_world_ct
        self.rest_integrals = {
            cam: render_bones(self.scene, r, {n: tf_rest for n in moving},
                              self.background[cam].copy()) for cam, r in rays.items()}
        self.windows = {cam: window_for(self.rest_integrals[cam], options.formation)
                        for cam in rays}
        self.record = {"windows": {c: list(w) for c, w in self.windows.items()}}
        self.seconds = {"scene": t_scene, "background": bg_seconds}

    def _form(self, cam: str, line: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return form_image(line, settings=self.options.formation,
                          pitch_mm=self.options.geometry.pitch_mm, window=self.windows[cam],
                          rng=rng)

    def render_frame(self, poses: dict[str, np.ndarray], marker_centres: np.ndarray | None
                     ) -> dict[str, np.ndarray]:
        """Return each camera's frame (see :class:`ImageChain`)."""
        out = {}
        for cam, r in self.rays.items():
            line = render_bones(self.scene, r, poses, self.background[cam].copy())
            if marker_centres is not None:
                render_spheres(marker_centres, MARKER_DIAMETER_MM / 2, MU_STEEL_60KEV, r,
                               out=line)
            out[cam] = self._form(cam, line, self.rng_noise)
        return out

    def render_calibration(self, camera: str, beads: np.ndarray, rng: np.random.Generator
                           ) -> np.ndarray:
        """Return a calibration image (see :class:`ImageChain`)."""
        line = self.rest_integrals[camera].copy()
        render_spheres(beads, BEAD_DIAMETER_MM / 2, MU_STEEL_60KEV, self.rays[camera], out=line)
        return self._form(camera, line, rng)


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
    rays = camera_rays(options.geometry)
    cameras = cameras_from_rays(rays)
    rng_init = np.random.default_rng([options.seed, 2])
    if preset.realistic:
        from fluorotrack.simulate.real_chain import RealChain

        chain: ImageChain = RealChain(options, preset, rays)
    else:
        chain = PlainChain(options, preset, fov, rays)
    scene = chain.scene
    tf_rest = scene.tf_world_ct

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
        **chain.record,
        "cameras": {n: {"projection": _matrix(c.P), "width": c.width, "height": c.height,
                        "source_mm": rays[n].source.tolist()} for n, c in cameras.items()},
        "seconds": dict(chain.seconds),
        "background_cached": chain.background_cached,
    }
    truth_dir = out / "truth"
    truth_dir.mkdir(parents=True, exist_ok=True)
    write_cameras_toml(truth_dir / "cameras.toml",
                       [CameraEntry(n, c.P, int(c.width), int(c.height))
                        for n, c in cameras.items()])

    if not calibration_only:
        summary.update(_simulate_frames(out, options, preset, scene, rays, cameras, chain,
                                        n_frames, rng_init, progress, mesh_paths))
    if options.calibration or calibration_only:
        t0 = time.perf_counter()
        summary["calibration"] = write_calibration(
            out / "calibration", rays, chain.render_calibration,
            np.random.default_rng([options.seed, 3]), progress)
        summary["seconds"]["calibration"] = time.perf_counter() - t0
    summary["seconds"]["total"] = time.perf_counter() - t_start
    atomic_write_text(out / "simulation.json", json.dumps(summary, indent=2))
    summary["output"] = str(out)
    return summary


def _simulate_frames(
    out: Path, options: SimulationOptions, preset: Preset, scene: Scene,
    rays: dict[str, RayGeometry], cameras: dict, chain: ImageChain, n_frames: int,
    rng_init: np.random.Generator, progress: Callable[[int], None] | None,
    mesh_paths: Mapping[str, Path] | None = None,
) -> dict:
    """Simulate the moving bones' frames; write the trial (the part of :func:`simulate`)."""
    names = preset.moving
    tf_rest = scene.tf_world_ct
    bones = _copy_bone_models(out, names, _load_meshes(names, options.meshes, mesh_paths))
    volumes = write_bone_volumes(out, names)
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
    if options.markers or preset.realistic:
        markers = _write_markers(out, names, bones, options.seed)
    t_render, first_frames = _render_frames(out, chain, rays, names, poses, markers, progress)
    initial = _write_truth_and_initial(out, names, bones, poses, options.initial_error,
                                       rng_init)
    err_mm, err_deg = options.initial_error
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
        entry = {"mesh": f"meshes/{n}.stl", "volume": volumes[n],
                 "initial_pose": _matrix(initial[0, b])}
        if markers:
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
        "markers": bool(markers),
        "seconds_per_frame": float(np.median(t_render)) if t_render else 0.0,
        "seconds_motion": t_motion,
    }


def _copy_bone_models(out: Path, names: Sequence[str],
                      mesh_src: Mapping[str, Path]) -> dict[str, BoneModel]:
    """Copy each bone's mesh (and frame file) into ``out/meshes``; return the bone models.

    Several bones get their cached signed distance fields (the motion's penetration check).
    """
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
    return bones


def _write_markers(out: Path, names: Sequence[str], bones: Mapping[str, BoneModel],
                   seed: int) -> dict[str, np.ndarray]:
    """Place the marker beads of every bone; write ``out/markers/<bone>.csv``."""
    markers: dict[str, np.ndarray] = {}
    for b, n in enumerate(names):
        markers[n] = bone_markers(bones[n], radius_mm=MARKER_DIAMETER_MM / 2,
                                  seed=seed * 100 + b)
        _write_frame_spec(out / "markers" / f"{n}.csv", markers[n],
                          [f"{n}_{i + 1}" for i in range(len(markers[n]))])
    return markers


def _render_frames(
    out: Path, chain: ImageChain, rays: Mapping[str, RayGeometry], names: Sequence[str],
    poses: np.ndarray, markers: Mapping[str, np.ndarray],
    progress: Callable[[int], None] | None,
) -> tuple[list[float], dict[str, np.ndarray]]:
    """Render and write every frame of every camera; return the seconds per frame and frame 0."""
    for cam in rays:  # a re-run into the same folder must not leave frames of a longer trial
        for old in (out / "images" / cam).glob("[0-9][0-9][0-9][0-9].tif"):
            old.unlink()
    t_render = []
    first_frames: dict[str, np.ndarray] = {}
    for f in range(len(poses)):
        t0 = time.perf_counter()
        frame_poses = {n: poses[f, b] for b, n in enumerate(names)}
        centres = None
        if markers:
            centres = np.concatenate([
                markers[n] @ frame_poses[n][:3, :3].T + frame_poses[n][:3, 3] for n in names
            ])
        for cam, img in chain.render_frame(frame_poses, centres).items():
            write_frame_image(out / "images" / cam / f"{f:04d}.tif", img)
            if f == 0:
                first_frames[cam] = img
        t_render.append(time.perf_counter() - t0)
        if progress is not None:
            progress(1)
    return t_render, first_frames


def _write_truth_and_initial(
    out: Path, names: Sequence[str], bones: Mapping[str, BoneModel], poses: np.ndarray,
    initial_error: tuple[float, float], rng: np.random.Generator,
) -> np.ndarray:
    """Write the true poses and the perturbed initial poses; return the initial ones."""
    n_frames = len(poses)
    truth_rows = [PoseRow(f, n, poses[f, b]) for f in range(n_frames) for b, n in enumerate(names)]
    write_poses_csv(out / "truth" / "poses.csv", truth_rows)
    err_mm, err_deg = initial_error
    initial = np.empty_like(poses)
    for f in range(n_frames):
        for b, n in enumerate(names):
            initial[f, b] = perturb_pose(poses[f, b], bones[n].centroid, err_mm, err_deg, rng)
    write_poses_csv(out / "initial" / "poses.csv",
                    [PoseRow(f, n, initial[f, b]) for f in range(n_frames)
                     for b, n in enumerate(names)])
    return initial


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
