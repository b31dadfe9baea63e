"""CT volumes: reading NIfTI, NRRD, MHA and DICOM series with their world geometry.

A :class:`Volume` holds the voxel array indexed ``data[i, j, k]`` (``i`` fastest in the file,
i.e. SimpleITK's array transposed) and a 4x4 ``affine`` that maps ``(i, j, k, 1)`` to world
millimetres in the file's physical frame (LPS, as ITK/SimpleITK). Voxel centres sit at
integer indices. The affine is ``[D diag(spacing) | origin]`` with ``D`` the direction
cosines, so oblique and flipped volumes keep every voxel at its true world position.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import SimpleITK as sitk

from fluorotrack.errors import InputError


@dataclass(eq=False)
class Volume:
    """A 3D image on a regular grid placed in world space.

    Parameters
    ----------
    data : (I, J, K) array
        Voxel values, ``data[i, j, k]``.
    affine : (4, 4) array of float
        Maps voxel indices ``(i, j, k, 1)`` to world mm (LPS).
    """

    data: np.ndarray
    affine: np.ndarray

    def __post_init__(self) -> None:
        self.data = np.asarray(self.data)
        self.affine = np.asarray(self.affine, dtype=np.float64)
        if self.data.ndim != 3:
            raise InputError(f"volume: data must be 3D, got shape {self.data.shape}")
        if self.affine.shape != (4, 4):
            raise InputError(f"volume: affine must be (4, 4), got {self.affine.shape}")

    @property
    def spacing(self) -> np.ndarray:
        """Voxel size along i, j, k in mm, (3,)."""
        return np.linalg.norm(self.affine[:3, :3], axis=0)

    @property
    def origin(self) -> np.ndarray:
        """World position of voxel (0, 0, 0)'s centre, mm, (3,)."""
        return self.affine[:3, 3].copy()

    @property
    def direction(self) -> np.ndarray:
        """Direction cosines: column ``n`` is the unit world direction of index axis ``n``."""
        return self.affine[:3, :3] / self.spacing

    @property
    def shape(self) -> tuple[int, int, int]:
        """Grid size ``(I, J, K)``."""
        return tuple(int(n) for n in self.data.shape)  # type: ignore[return-value]


def affine_from_geometry(
    spacing: np.ndarray, origin: np.ndarray, direction: np.ndarray
) -> np.ndarray:
    """Return the (4, 4) index-to-world affine of an ITK-style geometry.

    Parameters
    ----------
    spacing : (3,) array of float
        Voxel size along i, j, k in mm.
    origin : (3,) array of float
        World position of voxel (0, 0, 0), mm.
    direction : (3, 3) array of float
        Direction cosines, column ``n`` the direction of index axis ``n`` (ITK's matrix).

    Returns
    -------
    (4, 4) array of float
    """
    affine = np.eye(4)
    affine[:3, :3] = np.asarray(direction, float).reshape(3, 3) * np.asarray(spacing, float)
    affine[:3, 3] = np.asarray(origin, float)
    return affine


def volume_from_sitk(image: sitk.Image) -> Volume:
    """Convert a 3D SimpleITK image to a :class:`Volume` (array transposed to ``[i, j, k]``)."""
    if image.GetDimension() != 3:
        raise InputError(f"volume: expected a 3D image, got {image.GetDimension()}D")
    if image.GetNumberOfComponentsPerPixel() != 1:
        raise InputError("volume: expected a scalar image, got a multi-component one")
    data = np.ascontiguousarray(sitk.GetArrayFromImage(image).transpose(2, 1, 0))
    affine = affine_from_geometry(
        np.array(image.GetSpacing()),
        np.array(image.GetOrigin()),
        np.array(image.GetDirection()).reshape(3, 3),
    )
    return Volume(data=data, affine=affine)


def volume_to_sitk(volume: Volume) -> sitk.Image:
    """Convert a :class:`Volume` to a SimpleITK image with the same world geometry."""
    image = sitk.GetImageFromArray(np.ascontiguousarray(volume.data.transpose(2, 1, 0)))
    image.SetSpacing(tuple(float(s) for s in volume.spacing))
    image.SetOrigin(tuple(float(o) for o in volume.origin))
    image.SetDirection(tuple(float(d) for d in volume.direction.ravel()))
    return image


def read_volume(
    path: str | Path, *, spacing: tuple[float, float, float] | None = None
) -> Volume:
    """Read a CT (or label map) with its world geometry.

    Parameters
    ----------
    path : str or Path
        A NIfTI (``.nii``, ``.nii.gz``), NRRD, MHA/MHD or other file SimpleITK reads, a
        folder holding one DICOM series, or a multi-page TIFF (an Autoscoper partial volume,
        read by :func:`fluorotrack.models.tiff_volume.read_tiff_volume` in Autoscoper's
        volume coordinates).
    spacing : (3,) floats, optional
        Voxel size (mm) of a TIFF stack, required for one (a TIFF's resolution tags are
        never used); an error for other formats, which carry their own.

    Returns
    -------
    Volume

    Raises
    ------
    InputError
        Missing or unreadable file, a folder without a DICOM series, a non-3D image, a TIFF
        without ``spacing``, a spacing for a format that has its own.
    """
    from fluorotrack.models.tiff_volume import TIFF_SUFFIXES, read_tiff_volume

    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    if path.suffix.lower() in TIFF_SUFFIXES:
        return read_tiff_volume(path, spacing)
    if spacing is not None:
        raise InputError(f"{path}: has its own voxel size; a spacing is only for TIFF stacks")
    try:
        if path.is_dir():
            reader = sitk.ImageSeriesReader()
            series = reader.GetGDCMSeriesIDs(str(path))
            if not series:
                raise InputError(f"{path}: folder holds no DICOM series")
            if len(series) > 1:
                raise InputError(
                    f"{path}: folder holds {len(series)} DICOM series; give a folder with one"
                )
            files = reader.GetGDCMSeriesFileNames(str(path), series[0])
            reader.SetFileNames(files)
            image = reader.Execute()
        else:
            image = sitk.ReadImage(str(path))
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()
        detail = first[-1] if first else "unreadable"
        raise InputError(f"{path}: cannot read as a volume ({detail})") from exc
    try:
        return volume_from_sitk(image)
    except InputError as exc:
        raise InputError(f"{path}: {str(exc).removeprefix('volume: ')}") from exc


def index_to_world(volume: Volume, ijk: np.ndarray) -> np.ndarray:
    """Map voxel indices (fractional allowed) to world mm.

    Parameters
    ----------
    volume : Volume
    ijk : (N, 3) or (3,) array of float

    Returns
    -------
    (N, 3) or (3,) array of float
    """
    ijk = np.asarray(ijk, dtype=np.float64)
    return ijk @ volume.affine[:3, :3].T + volume.affine[:3, 3]


def world_to_index(volume: Volume, xyz: np.ndarray) -> np.ndarray:
    """Map world mm to fractional voxel indices (inverse of :func:`index_to_world`).

    Parameters
    ----------
    volume : Volume
    xyz : (N, 3) or (3,) array of float

    Returns
    -------
    (N, 3) or (3,) array of float
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    inv = np.linalg.inv(volume.affine)
    return xyz @ inv[:3, :3].T + inv[:3, 3]


#: NIfTI suffixes: their stored affine is RAS, which ITK turns into LPS on reading.
NIFTI_SUFFIXES = (".nii", ".nii.gz")


def stored_frame(path: str | Path) -> np.ndarray:
    """Return the 4x4 map from ITK's (LPS) world to the coordinates a file's affine states.

    A bone volume's affine maps voxels to the mesh's coordinates *as written in the file*:
    for NIfTI that is the stored ``sform``/``qform`` (which ITK reads as RAS and converts to
    LPS by negating x and y, so this map negates them back); for NRRD and MetaImage the
    stored origin and directions are ITK's own, so it is the identity.

    Parameters
    ----------
    path : str or Path
        The volume file (only its suffix is used).

    Returns
    -------
    (4, 4) array of float
    """
    if Path(path).name.lower().endswith(NIFTI_SUFFIXES):
        return np.diag([-1.0, -1.0, 1.0, 1.0])
    return np.eye(4)


def read_bone_volume(path: str | Path) -> Volume:
    """Read a bone's CT volume with the affine as the file states it (:func:`stored_frame`).

    Parameters
    ----------
    path : str or Path
        A NIfTI, NRRD or MHA file in HU.

    Returns
    -------
    Volume
        Whose ``affine`` maps voxel indices to the bone mesh's coordinates.
    """
    volume = read_volume(path)
    return Volume(data=volume.data, affine=stored_frame(path) @ volume.affine)


def write_bone_volume(path: str | Path, volume: Volume) -> Path:
    """Write a bone's CT volume so that :func:`read_bone_volume` gives it back.

    Parameters
    ----------
    path : str or Path
        Output file (``.nii.gz``, ``.nrrd``, ``.mha``; folders are created).
    volume : Volume
        Values in HU, ``affine`` mapping voxels to the mesh's coordinates.

    Returns
    -------
    Path
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    itk = Volume(data=volume.data, affine=np.linalg.inv(stored_frame(path)) @ volume.affine)
    sitk.WriteImage(volume_to_sitk(itk), str(path), True)
    return path


def read_volume_geometry(path: str | Path) -> tuple[tuple[int, ...], np.ndarray]:
    """Read a bone volume file's grid size and affine (as the file states it) from its header.

    Parameters
    ----------
    path : str or Path
        A NIfTI, NRRD or MHA/MHD file (anything SimpleITK reads).

    Returns
    -------
    shape : tuple of int
        The grid size, one entry per image dimension.
    affine : (4, 4) array of float
        Index-to-mesh-coordinates affine as the file states it (:func:`stored_frame`).

    Raises
    ------
    InputError
        Missing or unreadable file, not a 3-D scalar image, a singular affine.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    reader = sitk.ImageFileReader()
    reader.SetFileName(str(path))
    try:
        reader.ReadImageInformation()
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()
        detail = first[-1] if first else "unreadable"
        raise InputError(f"{path}: cannot read as a volume ({detail})") from exc
    shape = tuple(int(n) for n in reader.GetSize())
    if reader.GetDimension() != 3 or min(shape) < 1:
        raise InputError(f"{path}: not a 3-D volume (size {'x'.join(map(str, shape))})")
    if reader.GetNumberOfComponents() != 1:
        raise InputError(f"{path}: not a scalar volume ({reader.GetNumberOfComponents()} values)")
    affine = stored_frame(path) @ affine_from_geometry(
        np.array(reader.GetSpacing()),
        np.array(reader.GetOrigin()),
        np.array(reader.GetDirection()).reshape(3, 3),
    )
    linear = affine[:3, :3]
    scale = float(np.abs(linear).max())
    degenerate = scale == 0 or abs(np.linalg.det(linear)) < 1e-9 * scale**3
    if not np.all(np.isfinite(affine)) or degenerate:
        raise InputError(f"{path}: singular affine (spacing or direction degenerate)")
    return shape, affine


def world_bounds(shape: tuple[int, ...], affine: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the world-axis bounding box ``(lo, hi)`` of a grid's voxel boxes, mm.

    Parameters
    ----------
    shape : tuple of int
        Grid size (I, J, K).
    affine : (4, 4) array of float
        Index-to-world affine (voxel centres at integer indices).

    Returns
    -------
    lo, hi : (3,) arrays of float
    """
    n = np.asarray(shape[:3], dtype=np.float64)
    corners = np.array([[a, b, c] for a in (0, 1) for b in (0, 1) for c in (0, 1)], float)
    ijk = corners * n - 0.5
    xyz = ijk @ np.asarray(affine)[:3, :3].T + np.asarray(affine)[:3, 3]
    return xyz.min(axis=0), xyz.max(axis=0)


#: Tissue kept around a bone's voxels in the bone volumes written beside meshes and into
#: simulated trials, mm (neighbours and soft tissue inside it stay).
BONE_VOLUME_MARGIN_MM = 10.0
#: The name of a bone's volume beside its mesh (``<mesh folder>/<bone>.nii.gz``).
BONE_VOLUME_SUFFIX = ".nii.gz"


def crop_to_mask(volume: Volume, mask: np.ndarray, margin_mm: float = BONE_VOLUME_MARGIN_MM
                 ) -> Volume:
    """Return the part of ``volume`` around the voxels of ``mask``, on the same voxel grid.

    Parameters
    ----------
    volume : Volume
        The CT (any values; they are copied unchanged).
    mask : (I, J, K) array of bool
        The bone's voxels, on ``volume``'s grid.
    margin_mm : float
        Kept beyond the mask's bounding box along each index axis, mm (clipped at the
        volume's edge).

    Returns
    -------
    Volume
        The box's voxels, with an affine that maps them to the same world positions as in
        ``volume`` (so a mesh made from ``mask`` lies on the bone in it). Integer-valued
        data within int16 (a CT in HU) is returned as int16.

    Raises
    ------
    InputError
        ``mask`` is empty or not on the volume's grid.
    """
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != volume.shape:
        raise InputError(f"volume crop: mask shape {mask.shape} is not the volume's "
                         f"{volume.shape}")
    idx = np.nonzero(mask)
    if not idx[0].size:
        raise InputError("volume crop: the mask is empty")
    pad = np.ceil(float(margin_mm) / volume.spacing).astype(int)
    lo = [max(int(ix.min()) - p, 0) for ix, p in zip(idx, pad, strict=True)]
    hi = [min(int(ix.max()) + p + 1, n) for ix, p, n in zip(idx, pad, volume.shape, strict=True)]
    shift = np.eye(4)
    shift[:3, 3] = lo
    data = np.ascontiguousarray(volume.data[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]])
    small = np.iinfo(np.int16)
    if (data.dtype.kind == "f" and data.size and np.all(np.isfinite(data))
            and np.array_equal(data, np.rint(data))
            and data.min() >= small.min and data.max() <= small.max):
        data = data.astype(np.int16)
    return Volume(data=data, affine=volume.affine @ shift)
