"""A bone's signed distance field and attenuation points, kept on disk between processes.

Every registration process used to compute, per bone, the mesh's signed distance field
(:func:`fluorotrack.models.sdf.bone_sdf`) and the CT's attenuation points at each level's
spacing (:func:`fluorotrack.models.bone_volume.bone_attenuation`): 18 s of the 68 s of the
hook's one-frame ``register`` command on the foreign trial at load ~11, 1.6 s when read
from here (docs/registration.md, "Set-up cached on disk"). They depend only on the mesh,
the volume and a few settings, so they are stored under ``cache_dir() / "registration"``
(:func:`fluorotrack.data.cache_dir`), one ``.npz`` file per content key: the SHA-256 of the
arrays' bytes (vertices, faces, the volume's voxels and affine, the field's values), the
settings, the source hash of the code that computes them and the numpy and scipy versions.
A file is written atomically (:mod:`fluorotrack.io._files`), values as
they were (float64, uncompressed). A file is used only when it holds the names and shapes
its kind needs, its own key and the SHA-256 of its arrays as written; anything else (a
truncated or foreign file, a changed byte) is computed again and written over.
Each kind's folder keeps its most recently used files up to :data:`FOLDER_BYTES`
(a file read is touched), older ones are removed when a new one is written.
"""

from __future__ import annotations

import functools
import hashlib
import os
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import scipy

from fluorotrack.data import cache_dir
from fluorotrack.io._files import atomic_path, source_hash
from fluorotrack.models.bone import BoneModel
from fluorotrack.models.bone_volume import BoneAttenuation, bone_attenuation
from fluorotrack.models.sdf import DEFAULT_BONE_SDF_SPACING, SignedDistanceField
from fluorotrack.models.volume import Volume

#: Sub-folder of :func:`~fluorotrack.data.cache_dir`.
SUBDIR = "registration"

#: Most bytes of files kept in each kind's folder (the newest used ones are kept).
FOLDER_BYTES = 1 << 30

#: The arrays of each kind (name: number of dimensions).
_LAYOUT = {"sdf": {"values": 3, "origin": 1, "scalars": 1},
           "attenuation": {"points": 2, "weights": 1}}


@functools.lru_cache(maxsize=1)
def _code() -> str:
    return (f"{source_hash('fluorotrack.models.bone_volume', 'fluorotrack.models.sdf')}"
            f" numpy {np.__version__} scipy {scipy.__version__}")


def _digest(arrays: list[np.ndarray], head: str = "") -> str:
    digest = hashlib.sha256(head.encode())
    for a in arrays:
        a = np.ascontiguousarray(a)
        digest.update(f"{a.dtype.str}{a.shape}".encode())
        digest.update(a.tobytes())
    return digest.hexdigest()


def content_key(kind: str, arrays: list[np.ndarray], settings: tuple) -> str:
    """Return the hex SHA-256 of a cache entry's content.

    ``kind``, the arrays (dtype, shape, bytes), the settings and the code's source hash.
    """
    return _digest(arrays, f"{kind}\0{_code()}\0{settings!r}\0")


def entry_path(kind: str, key: str) -> Path:
    """Return the file of one entry (``kind``: ``"sdf"`` or ``"attenuation"``)."""
    return cache_dir() / SUBDIR / kind / f"{key}.npz"


def _read(path: Path, kind: str, key: str) -> dict[str, np.ndarray] | None:
    """Return the entry's arrays, or None unless the file is whole and is this key's."""
    layout = _LAYOUT[kind]
    try:
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as stored:
            if sorted(stored.files) != sorted([*layout, "_key", "_sha256"]):
                return None
            arrays = {name: stored[name] for name in layout}
            own_key, sha = str(stored["_key"]), str(stored["_sha256"])
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile):
        return None
    if own_key != key or sha != _digest(list(arrays.values())):
        return None
    if any(arrays[n].ndim != d or arrays[n].dtype != np.float64 for n, d in layout.items()):
        return None
    return arrays


def _prune(folder: Path) -> None:
    files = []
    for p in folder.glob("*.npz"):
        if not p.name.startswith("."):
            try:
                st = p.stat()
            except OSError:
                continue
            files.append((st.st_mtime, st.st_size, p))
    total = 0
    for _, size, p in sorted(files, key=lambda f: f[0], reverse=True):
        total += size
        if total > FOLDER_BYTES:
            p.unlink(missing_ok=True)


def _cached(kind: str, key: str, compute: Callable[[], dict[str, np.ndarray]]
            ) -> dict[str, np.ndarray]:
    path = entry_path(kind, key)
    arrays = _read(path, kind, key)
    if arrays is not None:
        try:
            os.utime(path)  # most recently used: the last to be pruned
        except OSError:
            pass
        return arrays
    arrays = {n: np.ascontiguousarray(a, dtype=np.float64) for n, a in compute().items()}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            np.savez(tmp, _key=np.array(key), _sha256=np.array(_digest(list(arrays.values()))),
                     **arrays)
        _prune(path.parent)
    except OSError:
        pass  # a read-only or full cache costs time, not results
    return arrays


def cached_bone_sdf(bone: BoneModel, spacing: float) -> SignedDistanceField:
    """Return the bone's signed distance field, from ``bone.extra``, the disk or computed.

    The same field :func:`fluorotrack.models.sdf.bone_sdf` computes (stored in
    ``bone.extra["sdf"]`` like it).
    """
    sdf = bone.extra.get("sdf")
    if isinstance(sdf, SignedDistanceField):
        return sdf
    key = content_key("sdf", [bone.vertices, bone.faces], (float(spacing),))

    def compute() -> dict[str, np.ndarray]:
        field = SignedDistanceField.from_mesh(bone.vertices, bone.faces, spacing=spacing)
        return {"values": field.values, "origin": field.origin,
                "scalars": np.array([field.spacing, field.margin])}

    arrays = _cached("sdf", key, compute)
    sdf = SignedDistanceField(values=arrays["values"], origin=arrays["origin"],
                              spacing=float(arrays["scalars"][0]),
                              margin=float(arrays["scalars"][1]))
    bone.extra["sdf"] = sdf
    return sdf


def _memo_digest(bone: BoneModel, name: str, obj: object, arrays: list[np.ndarray]) -> str:
    """Return the digest of ``obj``'s ``arrays`` (field or volume), once per object."""
    memo = bone.extra.get(name)
    if memo is None or memo[0] is not obj:
        memo = (obj, _digest(arrays))
        bone.extra[name] = memo
    return memo[1]


def cached_bone_attenuation(bone: BoneModel, volume: Volume, *, spacing_mm: float,
                            margin_mm: float, taper_mm: float, soft_tissue_hu: float,
                            source: str) -> BoneAttenuation:
    """Return the bone's attenuation points, from the disk or computed.

    :func:`~fluorotrack.models.bone_volume.bone_attenuation` with the bone's signed distance
    field (``bone.extra["sdf"]``, else :func:`cached_bone_sdf`); the key holds the field's
    values and the volume's voxels, whose digests are kept on the bone for its next spacing.
    """
    sdf = bone.extra.get("sdf")
    if not isinstance(sdf, SignedDistanceField):
        sdf = cached_bone_sdf(bone, DEFAULT_BONE_SDF_SPACING)
    field = _memo_digest(bone, "sdf_sha256", sdf,
                         [sdf.values, sdf.origin, np.array([sdf.spacing, sdf.margin])])
    voxels = _memo_digest(bone, "volume_sha256", volume, [volume.data, volume.affine])
    settings = (float(spacing_mm), float(margin_mm), float(taper_mm), float(soft_tissue_hu),
                field, voxels)
    key = content_key("attenuation", [bone.vertices, bone.faces], settings)

    def compute() -> dict[str, np.ndarray]:
        att = bone_attenuation(bone, volume, spacing_mm=spacing_mm, margin_mm=margin_mm,
                               taper_mm=taper_mm, soft_tissue_hu=soft_tissue_hu,
                               source=source)
        return {"points": att.points, "weights": att.weights}

    arrays = _cached("attenuation", key, compute)
    return BoneAttenuation(points=arrays["points"], weights=arrays["weights"],
                           spacing_mm=float(spacing_mm), margin_mm=float(margin_mm),
                           taper_mm=float(taper_mm))
