"""The image chain of the ``-real`` presets (see docs/simulator.md, "The -real presets").

:class:`RealChain` builds the scene of :mod:`fluorotrack.simulate.realistic` (the whole
body, finer and perturbed bones), casts it with the simulator's own ray caster
(:mod:`fluorotrack.simulate.raycast`) and forms images with :mod:`fluorotrack.simulate.xray`.
The trial's seed draws the look (:func:`~fluorotrack.simulate.xray.draw_look`), the bones'
boundary fields and textures, and the noise.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import replace

import numpy as np

from fluorotrack.data import VERTEBRAE, cache_dir
from fluorotrack.imaging.drr import RayGeometry
from fluorotrack.simulate.outputs import BEAD_DIAMETER_MM
from fluorotrack.simulate.presets import Preset
from fluorotrack.simulate.raycast import path_integrals, sphere_paths
from fluorotrack.simulate.realistic import FineBone, background_channels, fine_bone
from fluorotrack.simulate.scene_cache import (
    _prune,
    _rays_record,
    code_version,
    load_scene,
    real_ct_volumes,
)
from fluorotrack.simulate.xray import DetectorSettings, draw_look, fix_exposure, form_real_image

#: Diameter of the implanted steel beads carried by every bone of a ``-real`` trial, mm.
REAL_MARKER_DIAMETER_MM = 1.5
#: Ray-marching steps, mm: 0.7 of the fine bones' voxel, 0.7 of the pooled background's.
BONE_STEP_MM = 0.35
BACKGROUND_STEP_MM = 1.0


def _key(obj: object) -> str:
    import hashlib

    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:20]


class RealChain:
    """Scene, frames and calibration images of a ``-real`` trial.

    Parameters
    ----------
    options : SimulationOptions
        ``seed``, ``geometry`` and ``real_bits`` are used (the plain presets' formation and
        bone gain are not: contrast is physical here).
    preset : Preset
    rays : dict of str to RayGeometry
    """

    def __init__(self, options: object, preset: Preset, rays: dict[str, RayGeometry]) -> None:
        t0 = time.perf_counter()
        self.look = draw_look(options.seed)
        self.detector = replace(DetectorSettings(), bits=int(options.real_bits))
        self.pitch = options.geometry.pitch_mm
        self.rays = rays
        # the thorax field on the plain water scale (bone gain 1), cached by load_scene
        self.scene, scene_key = load_scene(preset.name, fov="thorax", bone_gain=1.0)
        ct, labels = real_ct_volumes()
        rng = np.random.default_rng([options.seed, 11])
        self.bones: dict[str, FineBone] = {
            n: fine_bone(n, ct, labels.data, VERTEBRAE[n], self.scene.bones[n].fill_hu,
                         self.look, rng) for n in preset.moving}
        t_scene = time.perf_counter() - t0

        folder = cache_dir() / "simulate" / "backgrounds"
        folder.mkdir(parents=True, exist_ok=True)
        self.background: dict[str, np.ndarray] = {}
        seconds: dict[str, float] = {}
        self.background_cached = True
        channels = affine = None
        for cam, r in rays.items():
            key = _key(["real", scene_key, _rays_record(r), code_version()])
            path = folder / f"real-{cam}-{key}.npz"
            if path.is_file():
                with np.load(path) as data:
                    self.background[cam] = data["paths"].astype(np.float64)
                seconds[cam] = 0.0
                continue
            self.background_cached = False
            if channels is None:
                channels, affine = background_channels(self.scene)
            t1 = time.perf_counter()
            bg = np.zeros((3, r.height, r.width), dtype=np.float64)
            path_integrals(channels, affine, r.source, r.pixel_to_ray, (r.height, r.width),
                           tf_world_volume=self.scene.tf_world_ct, step_mm=BACKGROUND_STEP_MM,
                           out=bg[:2])
            seconds[cam] = time.perf_counter() - t1
            tmp = folder / f".real-{cam}-{key}.{os.getpid()}.tmp.npz"
            np.savez_compressed(tmp, paths=bg.astype(np.float32))
            tmp.replace(path)
            _prune(folder, keep=48)
            self.background[cam] = bg.astype(np.float32).astype(np.float64)

        rest = {n: self.scene.tf_world_ct for n in self.bones}
        self.exposure = {}
        for cam, r in rays.items():
            bones_only = self._bone_paths(cam, rest, np.zeros((3, r.height, r.width)))
            mask = bones_only[1] > 0.5  # > 0.5 mm of cortical-bone equivalent
            self.rest_paths = getattr(self, "rest_paths", {})
            self.rest_paths[cam] = self.background[cam] + bones_only
            self.exposure[cam] = fix_exposure(self.rest_paths[cam], mask, self.look,
                                              self.detector, self.pitch)
        self.rng_noise = np.random.default_rng([options.seed, 1])
        self.seconds = {"scene": t_scene, "background": seconds}
        self.record = {
            "real": {
                "look": self.look.to_dict(),
                "detector": self.detector.to_dict(),
                "exposure": {c: e.to_dict() for c, e in self.exposure.items()},
                "fine_bones": {n: b.stats for n, b in self.bones.items()},
                "renderer": "fluorotrack.simulate.raycast",
            },
        }

    def _bone_paths(self, cam: str, poses: dict[str, np.ndarray], out: np.ndarray
                    ) -> np.ndarray:
        r = self.rays[cam]
        for n, tf in poses.items():
            b = self.bones[n]
            path_integrals(b.channels, b.affine, r.source, r.pixel_to_ray, (r.height, r.width),
                           tf_world_volume=tf, step_mm=BONE_STEP_MM, out=out[:2])
        return out

    def render_frame(self, poses: dict[str, np.ndarray], marker_centres: np.ndarray | None
                     ) -> dict[str, np.ndarray]:
        """Return each camera's frame with the bones at ``poses`` (tf_world_bone)."""
        out = {}
        for cam, r in self.rays.items():
            paths = self._bone_paths(cam, poses, self.background[cam].copy())
            if marker_centres is not None:
                sphere_paths(marker_centres, REAL_MARKER_DIAMETER_MM / 2, r.source,
                             r.pixel_to_ray, (r.height, r.width), out=paths[2])
            out[cam] = form_real_image(paths, self.exposure[cam], self.look, self.detector,
                                       self.pitch, self.rng_noise)
        return out

    def render_calibration(self, camera: str, beads: np.ndarray, rng: np.random.Generator
                           ) -> np.ndarray:
        """Return a camera's image of the rest scene with calibration beads (world mm)."""
        r = self.rays[camera]
        paths = self.rest_paths[camera].copy()
        sphere_paths(beads, BEAD_DIAMETER_MM / 2, r.source, r.pixel_to_ray, (r.height, r.width),
                     out=paths[2])
        return form_real_image(paths, self.exposure[camera], self.look, self.detector,
                               self.pitch, rng)
