"""TIFF-stack volumes in Autoscoper's volume coordinates; no voxel size from TIFF tags."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import tifffile

from fluorotrack.errors import InputError
from fluorotrack.models.tiff_volume import autoscoper_affine, read_tiff_volume
from fluorotrack.models.volume import index_to_world, read_volume

WRIST = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "autoscoper-wrist"


def _stack(path: Path, pages: np.ndarray) -> Path:
    # resolution: a print size (dpi), never a voxel size
    tifffile.imwrite(path, pages, photometric="minisblack", resolution=(72, 72))
    return path


def _reference_centre(c, r, p, shape, spacing, flip):
    """Autoscoper's voxel centre written out case by case (module docstring's formula)."""
    w, h, d = shape
    sx, sy, sz = spacing
    cc = w - 1 - c if flip[0] else c
    rr = h - 1 - r if flip[1] else r
    pp = d - 1 - p if flip[2] else p
    return np.array([sx * (cc + 0.5), sy * (h - rr - 0.5), -sz * (pp + 0.5)])


@pytest.mark.parametrize("flip", [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1)])
def test_voxel_centres_follow_autoscoper(flip):
    shape, spacing = (5, 4, 3), (0.5, 0.25, 2.0)
    affine = autoscoper_affine(shape, spacing, tuple(bool(f) for f in flip))
    for c, r, p in [(0, 0, 0), (4, 3, 2), (1, 2, 0), (3, 0, 1)]:
        got = affine[:3, :3] @ [c, r, p] + affine[:3, 3]
        np.testing.assert_allclose(got, _reference_centre(c, r, p, shape, spacing, flip))
    # the stack fills [0, sx W] x [0, sy H] x [-sz D, 0] whatever the flips
    corners = np.array([[-0.5, -0.5, -0.5], [4.5, 3.5, 2.5]])
    xyz = corners @ affine[:3, :3].T + affine[:3, 3]
    np.testing.assert_allclose(np.sort(xyz, axis=0), [[0, 0, -6], [2.5, 1, 0]])


def test_read_keeps_values_and_layout(tmp_path):
    pages = np.arange(3 * 4 * 5, dtype=np.uint16).reshape(3, 4, 5)  # page, row, column
    path = _stack(tmp_path / "v.tif", pages)
    vol = read_tiff_volume(path, (0.5, 0.25, 2.0))
    assert vol.shape == (5, 4, 3) and vol.data.dtype == np.uint16
    assert vol.data[4, 1, 2] == pages[2, 1, 4]
    np.testing.assert_allclose(index_to_world(vol, [4, 1, 2]), [2.25, 0.625, -5.0])
    np.testing.assert_allclose(vol.spacing, [0.5, 0.25, 2.0])


def test_a_tiff_volume_needs_an_explicit_spacing(tmp_path):
    path = _stack(tmp_path / "v.tif", np.ones((3, 4, 5), np.uint16))
    with pytest.raises(InputError, match="needs an explicit voxel size"):
        read_tiff_volume(path, None)
    with pytest.raises(InputError, match="needs an explicit voxel size"):
        read_volume(path)
    assert read_volume(path, spacing=(1.0, 1.0, 2.0)).shape == (5, 4, 3)
    with pytest.raises(InputError, match="positive"):
        read_volume(path, spacing=(1.0, 0.0, 2.0))


def test_bad_tiff_volumes(tmp_path):
    with pytest.raises(InputError, match="no such TIFF volume"):
        read_tiff_volume(tmp_path / "missing.tif", (1, 1, 1))
    one = _stack(tmp_path / "one.tif", np.ones((4, 5), np.uint16))
    with pytest.raises(InputError, match="one page only"):
        read_tiff_volume(one, (1, 1, 1))
    junk = tmp_path / "junk.tif"
    junk.write_bytes(b"not a tiff at all")
    with pytest.raises(InputError, match="cannot read as a TIFF volume"):
        read_tiff_volume(junk, (1, 1, 1))


@pytest.mark.skipif(
    not WRIST.is_dir(), reason=f"real Autoscoper wrist sample not present at {WRIST.resolve()}"
)
def test_the_wrist_radius_partial_volume():
    vol = read_tiff_volume(WRIST / "Models" / "rad_dcm_cropped.tif", (0.39625, 0.39625, 0.625))
    assert vol.shape == (68, 86, 128) and vol.data.dtype == np.uint16
    assert 0 < vol.data.max() <= 4095  # 12-bit values
