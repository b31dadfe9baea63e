"""Checks shared by the tests of bone volumes (``fluorotrack mesh`` and ``simulate``).

The volume is read with nibabel, an implementation independent of the project's SimpleITK
reader. By the trial format's rule (docs/trial-format.md) the NIfTI affine as stored, which
is what nibabel reports, maps voxel indices straight to the mesh's coordinates.
"""

from __future__ import annotations

from pathlib import Path

import nibabel as nib
import numpy as np
import trimesh
from scipy import ndimage


def sample_at(path: Path, points: np.ndarray) -> np.ndarray:
    """Trilinear values of the volume file at points in mesh coordinates (NaN outside)."""
    img = nib.load(str(path))
    data = np.asarray(img.dataobj, dtype=np.float64)
    h = np.column_stack([points, np.ones(len(points))])
    ijk = (h @ np.linalg.inv(img.affine).T)[:, :3]
    inside = np.all((ijk >= 0) & (ijk <= np.array(data.shape) - 1), axis=1)
    out = ndimage.map_coordinates(data, ijk.T, order=1, mode="nearest")
    out[~inside] = np.nan
    return out


def boundary_contrast(volume: Path, mesh: Path, offset_mm: float, shift_mm=(0.0, 0.0, 0.0)
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Values ``offset_mm`` inside and outside every vertex of the mesh along its normal.

    ``shift_mm`` moves the mesh first (a control: a wrong placement loses the contrast).
    """
    m = trimesh.load(str(mesh), force="mesh")
    v = np.asarray(m.vertices, dtype=np.float64) + np.asarray(shift_mm)
    n = np.asarray(m.vertex_normals, dtype=np.float64)  # outward for a closed mesh
    return sample_at(volume, v - offset_mm * n), sample_at(volume, v + offset_mm * n)
