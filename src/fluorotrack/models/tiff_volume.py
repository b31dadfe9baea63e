"""Multi-page TIFF volumes (Autoscoper partial volumes) in Autoscoper's volume coordinates.

A TIFF stack stores voxel values only: the resolution tags of a TIFF page are a print size
(dpi), not a voxel size, so the spacing must always be given explicitly (an Autoscoper
``.cfg``'s ``VoxelSize``, ``fluorotrack mesh --spacing``); nothing here reads it from the
file.

Volume coordinates
------------------
Autoscoper places a volume in its own coordinates, which is the frame whose pose a ``.tra``
file holds. From Autoscoper's source (``libautoscoper/src/VolumeDescription.cpp``: flips,
crop box, ``invScale``/``invTrans``; ``gpu/opencl/kernel/RayCaster.cl``: the unit box
``[0, 1] x [0, 1] x [-1, 0]`` sampled at texture coordinate ``(x, 1 - y, -z)``), the voxel in
column ``c``, row ``r`` (from the top of the page) and page ``p`` of a stack of
``W x H`` pages and ``D`` pages with voxel size ``(sx, sy, sz)`` has its centre at::

    x =  sx (c' + 1/2)
    y =  sy (H - r' - 1/2)
    z = -sz (p' + 1/2)

where ``c' = W - 1 - c`` when ``VolumeFlip`` flips x (else ``c``), likewise ``r'`` with
``H`` for y and ``p'`` with ``D`` for z. So x runs along the columns, y up the rows, and the
pages go towards negative z; the whole stack fills ``[0, sx W] x [0, sy H] x [-sz D, 0]``.
Autoscoper's crop of zero borders changes its texture box, not these coordinates.

:func:`read_tiff_volume` returns a :class:`~fluorotrack.models.volume.Volume` with
``data[c, r, p]`` (the file's layout, no flip applied to the values) and the affine of the
formula above, flips included.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from fluorotrack.errors import InputError
from fluorotrack.models.volume import Volume

#: Suffixes read as TIFF stacks.
TIFF_SUFFIXES = (".tif", ".tiff")


def check_spacing(spacing: object, where: str) -> tuple[float, float, float]:
    """Return a voxel size as three positive floats or raise ``InputError`` naming ``where``.

    Parameters
    ----------
    spacing : sequence of 3 numbers
        ``(sx, sy, sz)`` mm.
    where : str
        The file or option the spacing belongs to (for the message).

    Returns
    -------
    tuple of float
    """
    try:
        values = tuple(float(s) for s in spacing)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise InputError(f"{where}: voxel size must be three numbers, got {spacing!r}") from None
    if len(values) != 3 or not all(np.isfinite(values)) or min(values) <= 0:
        raise InputError(f"{where}: voxel size must be three positive numbers, got {spacing!r}")
    return values  # type: ignore[return-value]


def autoscoper_affine(
    shape: tuple[int, int, int],
    spacing: tuple[float, float, float],
    flip: tuple[bool, bool, bool] = (False, False, False),
) -> np.ndarray:
    """Return the index-to-volume-coordinates affine of a TIFF stack (Autoscoper's frame).

    Parameters
    ----------
    shape : (W, H, D)
        Columns, rows and pages.
    spacing : (sx, sy, sz)
        Voxel size, mm.
    flip : (bool, bool, bool)
        ``VolumeFlip`` along x, y, z.

    Returns
    -------
    (4, 4) ndarray
        Maps ``(c, r, p, 1)`` to ``(x, y, z, 1)`` mm (see the module docstring).
    """
    w, h, d = (int(n) for n in shape)
    sx, sy, sz = (float(s) for s in spacing)
    affine = np.eye(4)
    # x = sx (c' + 1/2), c' = c or W - 1 - c
    affine[0, 0], affine[0, 3] = (-sx, sx * (w - 0.5)) if flip[0] else (sx, 0.5 * sx)
    # y = sy (H - r' - 1/2), r' = r or H - 1 - r
    affine[1, 1], affine[1, 3] = (sy, 0.5 * sy) if flip[1] else (-sy, sy * (h - 0.5))
    # z = -sz (p' + 1/2), p' = p or D - 1 - p
    affine[2, 2], affine[2, 3] = (sz, -sz * (d - 0.5)) if flip[2] else (-sz, -0.5 * sz)
    return affine


def read_tiff_volume(
    path: str | os.PathLike[str],
    spacing: tuple[float, float, float] | None,
    flip: tuple[bool, bool, bool] = (False, False, False),
) -> Volume:
    """Read a multi-page grayscale TIFF as a volume in Autoscoper's volume coordinates.

    Parameters
    ----------
    path : path-like
        The TIFF stack (one page per slice, all pages the same size).
    spacing : (sx, sy, sz) or None
        Voxel size in mm along columns, rows and pages. Required: ``None`` raises.
    flip : (bool, bool, bool)
        ``VolumeFlip`` along x, y, z.

    Returns
    -------
    Volume
        ``data[c, r, p]`` in the file's integer type, affine from :func:`autoscoper_affine`.

    Raises
    ------
    InputError
        No spacing given, missing or unreadable file, pages of different sizes, colour pages,
        a single page.
    """
    import tifffile

    path = Path(path)
    if spacing is None:
        raise InputError(
            f"{path}: a TIFF volume needs an explicit voxel size (the cfg's VoxelSize, "
            "--spacing SX,SY,SZ); its resolution tags are a print size and are not used"
        )
    spacing = check_spacing(spacing, str(path))
    if not path.is_file():
        raise InputError(f"{path}: no such TIFF volume")
    try:
        with tifffile.TiffFile(path) as tif:
            shapes = {page.shape for page in tif.pages}
            if len(shapes) != 1:
                raise InputError(f"{path}: pages of different sizes {sorted(shapes)}")
            stack = np.stack([page.asarray() for page in tif.pages])
    except InputError:
        raise
    except Exception as exc:  # tifffile raises several types for damaged files
        raise InputError(f"{path}: cannot read as a TIFF volume ({exc})") from exc
    if stack.ndim != 3:
        raise InputError(f"{path}: pages must be grayscale, got page shape {stack.shape[1:]}")
    if stack.shape[0] < 2:
        raise InputError(f"{path}: one page only; a volume needs several")
    data = np.ascontiguousarray(stack.transpose(2, 1, 0))  # [page, row, col] -> [c, r, p]
    return Volume(data=data, affine=autoscoper_affine(data.shape, spacing, flip))
