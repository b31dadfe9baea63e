"""The simulator's cached inputs: the split scene, the mesh SDFs, background renders, the CT.

Everything here is keyed by content (CT checksums, settings, source hashes) and kept under
``<cache>/simulate/`` (``<cache>`` = :func:`fluorotrack.data.cache_dir`); each folder keeps
only its newest files.
"""

from __future__ import annotations

import csv
import functools
import hashlib
import json
import time
from pathlib import Path

import numpy as np

import fluorotrack
from fluorotrack.data import CT_FILES, VERTEBRAE, cache_dir, fetch_ct
from fluorotrack.imaging.drr import RayGeometry, render_drr
from fluorotrack.io._files import atomic_path
from fluorotrack.models.bone import BoneModel
from fluorotrack.models.volume import Volume, read_volume
from fluorotrack.simulate.presets import SPINE4, get_preset
from fluorotrack.simulate.volumes import BoneVolume, Scene, build_scene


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


def scene_code_version() -> str:
    """Return a short hash of the code that builds a scene (the cached scenes' key).

    ``volumes.py`` and the renderer's attenuation scale: other simulator edits keep them.
    """
    here = Path(__file__).resolve().parent
    digest = hashlib.sha256(fluorotrack.__version__.encode())
    for path in (here / "volumes.py", here.parent / "imaging" / "drr.py"):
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
    with atomic_path(path) as tmp:
        np.savez_compressed(tmp, meta=np.array(json.dumps(meta)), **arrays)
    _prune(folder)
    return scene


def attach_cached_sdf(bone: BoneModel, mesh_path: Path) -> None:
    """Give ``bone`` its signed distance field from the cache (computed and stored if absent).

    The field is the registration layer's :func:`fluorotrack.models.sdf.bone_sdf`, stored in
    ``<cache>/simulate/sdf/`` keyed by the mesh file's content and the sources of the sdf
    module and what it imports (its numba kernels ``_sdf_kernels.py`` included).
    """
    from fluorotrack.io._files import source_hash
    from fluorotrack.models import sdf as sdf_module

    digest = hashlib.sha256(Path(mesh_path).read_bytes())
    digest.update(source_hash(sdf_module).encode())
    path = cache_dir() / "simulate" / "sdf" / f"{digest.hexdigest()[:20]}.npz"
    if path.is_file():
        with np.load(path) as data:
            bone.extra["sdf"] = sdf_module.SignedDistanceField(
                data["values"], data["origin"], float(data["spacing"]), float(data["margin"])
            )
        return
    field_ = sdf_module.bone_sdf(bone)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        np.savez_compressed(tmp, values=field_.values, origin=field_.origin,
                            spacing=field_.spacing, margin=field_.margin)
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
                scene_code_version()])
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
        img32 = img.astype(np.float32)
        with atomic_path(path) as tmp:
            np.savez_compressed(tmp, line_integrals=img32)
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


@functools.lru_cache(maxsize=1)
def real_ct_volumes() -> tuple[Volume, Volume]:
    """Return the real CT and its label map, read once per process (treat as read-only)."""
    paths = fetch_ct(quiet=True)
    return read_volume(paths.ct), read_volume(paths.mask)
