"""Bone masks from a CT: one label of a label map, or a HU threshold grown from a seed.

Both routes end with the same clean-up, so that a mask is one solid piece:

* **largest connected component** (26-connectivity) -- a label map's stray specks, or the
  threshold region holding the seed;
* **hole filling** in 3D: cavities not connected to the outside are filled. (No
  slice-by-slice filling: it would fill the vertebral foramen and any other ring-shaped
  part.) The threshold route first closes small gaps of a thin cortex with a morphological
  closing (``closing_mm``, default 1 mm), so that the low-HU cancellous interior becomes a
  cavity and is filled.

Thresholding separates bones only where they are not connected above the threshold; for
articulated bones (vertebrae, tarsals) a label map is the reliable route. ``HU`` values are
the CT's stored values (DiffDRR's chest CT stores Hounsfield units).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import scipy.ndimage as ndi

from fluorotrack.errors import InputError
from fluorotrack.models.volume import Volume, world_to_index

_STRUCT_26 = np.ones((3, 3, 3), dtype=bool)


def largest_component(mask: np.ndarray) -> np.ndarray:
    """Return the largest 26-connected component of a boolean mask (empty stays empty)."""
    mask = np.asarray(mask, dtype=bool)
    labels, n = ndi.label(mask, structure=_STRUCT_26)
    if n <= 1:
        return mask.copy()
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    return labels == int(np.argmax(sizes))


def fill_holes(mask: np.ndarray) -> np.ndarray:
    """Fill the cavities of a mask that are not connected to the outside (3D)."""
    return ndi.binary_fill_holes(np.asarray(mask, dtype=bool))


def closing(mask: np.ndarray, radius_mm: float, spacing: np.ndarray) -> np.ndarray:
    """Morphological closing with an ellipsoidal element of ``radius_mm`` (anisotropic voxels).

    The mask is padded first, so that nothing sticks to the volume's edge.
    """
    spacing = np.asarray(spacing, dtype=np.float64)
    r = np.floor(radius_mm / spacing + 1e-9).astype(np.int64)
    if not np.any(r > 0):
        return np.asarray(mask, dtype=bool).copy()
    grid = np.meshgrid(*[np.arange(-n, n + 1) * s for n, s in zip(r, spacing, strict=True)],
                       indexing="ij")
    element = sum(g**2 for g in grid) <= radius_mm**2 + 1e-9
    pad = [(int(n), int(n)) for n in r]
    padded = np.pad(np.asarray(mask, dtype=bool), pad)
    closed = ndi.binary_closing(padded, structure=element)
    return closed[tuple(slice(p[0], p[0] + n) for p, n in zip(pad, mask.shape, strict=True))]


def clean_mask(mask: np.ndarray, *, keep_largest: bool = True, holes: bool = True) -> np.ndarray:
    """Largest component then hole filling, as both segmentation routes do."""
    out = np.asarray(mask, dtype=bool)
    if keep_largest:
        out = largest_component(out)
    if holes:
        out = fill_holes(out)
    return out


def mask_from_label(
    labels: Volume | np.ndarray,
    label: int,
    *,
    keep_largest: bool = True,
    holes: bool = True,
) -> np.ndarray:
    """Return the cleaned mask of one label of a label map.

    Parameters
    ----------
    labels : Volume or (I, J, K) array of int
        The label map.
    label : int
        The bone's label value.
    keep_largest, holes : bool
        Apply :func:`largest_component` / :func:`fill_holes`.

    Returns
    -------
    (I, J, K) array of bool

    Raises
    ------
    InputError
        The label does not occur.
    """
    data = labels.data if isinstance(labels, Volume) else np.asarray(labels)
    mask = data == label
    if not mask.any():
        present = np.unique(data)
        shown = ", ".join(str(int(v)) for v in present[:20])
        raise InputError(f"label {label}: not in the label map (labels present: {shown})")
    # Clean inside the bounding box (plus one voxel): far cheaper than on the whole CT.
    nz = np.nonzero(mask)
    lo = np.maximum(np.array([a.min() for a in nz]) - 1, 0)
    hi = np.minimum(np.array([a.max() for a in nz]) + 2, mask.shape)
    box = tuple(slice(int(a), int(b)) for a, b in zip(lo, hi, strict=True))
    out = np.zeros_like(mask)
    out[box] = clean_mask(mask[box], keep_largest=keep_largest, holes=holes)
    return out


def mask_from_threshold(
    volume: Volume,
    threshold: float,
    seed_world: np.ndarray,
    *,
    upper: float | None = None,
    search_radius_mm: float = 15.0,
    closing_mm: float = 1.0,
    holes: bool = True,
) -> np.ndarray:
    """Return the connected region above a threshold that holds a seed point.

    Parameters
    ----------
    volume : Volume
        The CT.
    threshold : float
        Lower threshold (HU): voxels ``>= threshold`` (and ``<= upper`` when given).
    seed_world : (3,) array of float
        A point in the bone, world mm. When its voxel is below the threshold (a seed in the
        marrow of a bone with a thin cortex), the nearest voxel above it within
        ``search_radius_mm`` is used instead.
    upper : float, optional
        Upper threshold (HU), e.g. to exclude metal.
    search_radius_mm : float
        How far to look for a voxel above the threshold around the seed.
    closing_mm : float
        Radius of the morphological closing applied to the seed's region (0: none).
    holes : bool
        Fill holes (:func:`fill_holes`).

    Returns
    -------
    (I, J, K) array of bool

    Raises
    ------
    InputError
        The seed lies outside the volume or no voxel near it passes the threshold.
    """
    seed_world = np.asarray(seed_world, dtype=np.float64).reshape(3)
    above = volume.data >= threshold
    if upper is not None:
        above &= volume.data <= upper
    ijk = np.rint(world_to_index(volume, seed_world)).astype(np.int64)
    if np.any(ijk < 0) or np.any(ijk >= np.asarray(volume.shape)):
        raise InputError(
            f"seed {seed_world.tolist()}: outside the CT (voxel {ijk.tolist()}, grid "
            f"{list(volume.shape)})"
        )
    if not above[tuple(ijk)]:
        spacing = volume.spacing
        r = np.ceil(search_radius_mm / spacing).astype(np.int64)
        lo = np.maximum(ijk - r, 0)
        hi = np.minimum(ijk + r + 1, volume.shape)
        box = above[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
        cand = np.argwhere(box) + lo
        if cand.size:
            d = np.linalg.norm((cand - ijk) * spacing, axis=1)
            best = int(np.argmin(d))
            if d[best] > search_radius_mm:
                cand = cand[:0]
            else:
                ijk = cand[best]
        if not cand.size:
            raise InputError(
                f"seed {seed_world.tolist()}: no voxel >= {threshold:g} HU within "
                f"{search_radius_mm:g} mm"
            )
    labels, _ = ndi.label(above, structure=_STRUCT_26)
    region = labels == labels[tuple(ijk)]
    if closing_mm > 0:
        region = closing(region, closing_mm, volume.spacing)
    return fill_holes(region) if holes else region


def read_structures(path: str | Path) -> dict[str, int]:
    """Read a ``structures.csv`` (columns ``structure`` and ``id``) into name -> label."""
    path = Path(path)
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from exc
    if not rows or "structure" not in rows[0] or "id" not in rows[0]:
        raise InputError(f"{path}: expected a CSV with columns 'structure' and 'id'")
    out = {}
    for row in rows:
        try:
            out[row["structure"]] = int(row["id"])
        except (TypeError, ValueError):
            raise InputError(f"{path}: id {row['id']!r} of {row['structure']!r} is not an "
                             "integer") from None
    return out
