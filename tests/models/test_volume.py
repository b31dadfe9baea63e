import locale

import numpy as np
import pytest
import SimpleITK as sitk
from scipy.spatial.transform import Rotation

from fluorotrack.errors import InputError
from fluorotrack.models.volume import (
    Volume,
    crop_to_mask,
    index_to_world,
    read_bone_volume,
    read_volume,
    volume_from_sitk,
    volume_to_sitk,
    world_to_index,
    write_bone_volume,
)

SPACING = (0.8, 1.1, 2.5)
ORIGIN = (-12.5, 40.0, 7.25)


def _image(direction: np.ndarray, shape=(6, 5, 4)) -> tuple[sitk.Image, np.ndarray]:
    """A volume whose voxel (i, j, k) holds 100 i + 10 j + k."""
    i, j, k = np.meshgrid(*[np.arange(n) for n in shape], indexing="ij")
    data_ijk = (100 * i + 10 * j + k).astype(np.int16)
    image = sitk.GetImageFromArray(data_ijk.transpose(2, 1, 0).copy())
    image.SetSpacing(SPACING)
    image.SetOrigin(ORIGIN)
    image.SetDirection(tuple(np.asarray(direction, float).ravel()))
    return image, data_ijk


OBLIQUE = Rotation.from_euler("zyx", [25.0, -15.0, 10.0], degrees=True).as_matrix()
FLIPPED = np.diag([-1.0, 1.0, -1.0])  # a proper rotation: two axes reversed
MIRRORED = np.diag([1.0, -1.0, 1.0])  # det -1, as the real CT (LPS with j anterior)

GEOMETRIES = {"identity": np.eye(3), "oblique": OBLIQUE, "flipped": FLIPPED, "mirrored": MIRRORED}


@pytest.mark.parametrize("suffix", [".nii.gz", ".nrrd", ".mha"])
@pytest.mark.parametrize("geometry", list(GEOMETRIES))
def test_voxel_world_positions(tmp_path, suffix, geometry):
    direction = GEOMETRIES[geometry]
    image, data_ijk = _image(direction)
    path = tmp_path / f"vol{suffix}"
    sitk.WriteImage(image, str(path))
    vol = read_volume(path)
    assert vol.shape == data_ijk.shape
    np.testing.assert_array_equal(vol.data, data_ijk)
    np.testing.assert_allclose(vol.spacing, SPACING, atol=1e-5)
    np.testing.assert_allclose(vol.origin, ORIGIN, atol=1e-4)
    np.testing.assert_allclose(vol.direction, direction, atol=1e-5)
    # Specific voxels: the world position expected from the geometry written.
    for ijk in [(0, 0, 0), (5, 0, 0), (0, 4, 0), (0, 0, 3), (3, 2, 1), (5, 4, 3)]:
        expected = np.asarray(ORIGIN) + direction @ (np.asarray(SPACING) * np.asarray(ijk))
        np.testing.assert_allclose(index_to_world(vol, np.asarray(ijk, float)), expected,
                                   atol=1e-4)
        np.testing.assert_allclose(
            expected, image.TransformIndexToPhysicalPoint(tuple(int(a) for a in ijk)), atol=1e-4
        )
        assert vol.data[ijk] == 100 * ijk[0] + 10 * ijk[1] + ijk[2]


def test_world_to_index_round_trip():
    image, _ = _image(OBLIQUE)
    vol = volume_from_sitk(image)
    rng = np.random.default_rng(0)
    ijk = rng.uniform(-2, 8, size=(20, 3))
    xyz = index_to_world(vol, ijk)
    np.testing.assert_allclose(world_to_index(vol, xyz), ijk, atol=1e-9)
    # Matches SimpleITK's own continuous-index mapping.
    for p, q in zip(xyz[:5], ijk[:5], strict=True):
        np.testing.assert_allclose(image.TransformPhysicalPointToContinuousIndex(tuple(p)), q,
                                   atol=1e-6)


def test_sitk_round_trip():
    image, data_ijk = _image(FLIPPED)
    back = volume_to_sitk(volume_from_sitk(image))
    assert back.GetSize() == image.GetSize()
    np.testing.assert_allclose(back.GetDirection(), image.GetDirection())
    np.testing.assert_allclose(back.GetOrigin(), image.GetOrigin())
    np.testing.assert_array_equal(sitk.GetArrayFromImage(back), sitk.GetArrayFromImage(image))


def test_dicom_series(tmp_path):
    # GDCM's DICOM writer resets the process locale to "C"; put it back so later tests keep UTF-8.
    saved_locale = locale.setlocale(locale.LC_ALL)
    try:
        _check_dicom_series(tmp_path)
    finally:
        locale.setlocale(locale.LC_ALL, saved_locale)


def _check_dicom_series(tmp_path):
    direction = OBLIQUE
    image, data_ijk = _image(direction, shape=(8, 7, 5))
    writer = sitk.ImageFileWriter()
    writer.KeepOriginalImageUIDOn()
    series_uid = "1.2.826.0.1.3680043.2.1125.1.1"
    col_row = np.asarray(direction)[:, :2].T.ravel()
    for k in range(image.GetDepth()):
        sl = image[:, :, k]
        pos = image.TransformIndexToPhysicalPoint((0, 0, k))
        for tag, value in [
            ("0008|0060", "CT"),
            ("0020|000e", series_uid),
            ("0020|000d", "1.2.826.0.1.3680043.2.1125.1.2"),
            ("0008|0018", f"1.2.826.0.1.3680043.2.1125.1.3.{k}"),
            ("0020|0013", str(k)),
            ("0020|0032", "\\".join(f"{c:.6f}" for c in pos)),
            ("0020|0037", "\\".join(f"{c:.6f}" for c in col_row)),
            ("0018|0050", f"{SPACING[2]:.6f}"),
            ("0028|0030", f"{SPACING[1]:.6f}\\{SPACING[0]:.6f}"),
        ]:
            sl.SetMetaData(tag, value)
        writer.SetFileName(str(tmp_path / f"slice{k:03d}.dcm"))
        writer.Execute(sl)
    vol = read_volume(tmp_path)
    np.testing.assert_array_equal(vol.data, data_ijk)
    np.testing.assert_allclose(vol.direction, direction, atol=1e-5)
    np.testing.assert_allclose(index_to_world(vol, np.array([7.0, 6.0, 4.0])),
                               image.TransformIndexToPhysicalPoint((7, 6, 4)), atol=1e-3)


def test_read_errors(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        read_volume(tmp_path / "missing.nii.gz")
    bad = tmp_path / "bad.nii.gz"
    bad.write_bytes(b"not a nifti")
    with pytest.raises(InputError, match="bad.nii.gz: cannot read"):
        read_volume(bad)
    with pytest.raises(InputError, match="no DICOM series"):
        read_volume(tmp_path)
    flat = tmp_path / "flat.mha"
    sitk.WriteImage(sitk.Image(4, 4, sitk.sitkUInt8), str(flat))
    with pytest.raises(InputError, match="flat.mha: expected a 3D image"):
        read_volume(flat)
    with pytest.raises(InputError):
        Volume(np.zeros((2, 2)), np.eye(4))


@pytest.mark.slow
def test_real_ct_geometry(real_ct):
    mask = read_volume(real_ct.mask)
    assert mask.shape == (512, 512, 133)
    np.testing.assert_allclose(mask.spacing, [0.703125, 0.703125, 2.5])
    # LPS, i towards the left, j anterior (flipped), k cranial.
    np.testing.assert_allclose(mask.direction, np.diag([1.0, -1.0, 1.0]))
    np.testing.assert_allclose(mask.origin, [-166.0, 187.596878, -340.0], atol=1e-5)
    assert set(np.unique(mask.data)) >= {30, 31, 32, 33}
    # The CT has the same grid (header only: reading its 35 MB of voxels adds nothing here).
    reader = sitk.ImageFileReader()
    reader.SetFileName(str(real_ct.ct))
    reader.ReadImageInformation()
    assert reader.GetSize() == (512, 512, 133)
    np.testing.assert_allclose(reader.GetSpacing(), mask.spacing)
    np.testing.assert_allclose(reader.GetOrigin(), mask.origin)
    np.testing.assert_allclose(np.reshape(reader.GetDirection(), (3, 3)), mask.direction)


def test_crop_to_mask_keeps_world_positions_and_writes(tmp_path):
    image, _ = _image(OBLIQUE, shape=(12, 10, 8))
    vol = volume_from_sitk(image)
    mask = np.zeros(vol.shape, bool)
    mask[5:7, 4, 3:5] = True
    crop = crop_to_mask(vol, mask, margin_mm=1.0)
    step = np.ceil(1.0 / vol.spacing).astype(int)
    assert crop.shape == tuple(int(x) for x in np.array([2, 1, 2]) + 2 * step)
    for ijk in np.ndindex(*crop.shape):
        world = index_to_world(crop, np.array(ijk, float))
        src = np.rint(world_to_index(vol, world)).astype(int)
        assert crop.data[ijk] == vol.data[tuple(src)]
    back = read_bone_volume(write_bone_volume(tmp_path / "crop.nii.gz", crop))
    np.testing.assert_allclose(back.affine, crop.affine, atol=1e-5)
    np.testing.assert_array_equal(back.data, crop.data)
    with pytest.raises(InputError, match="mask is empty"):
        crop_to_mask(vol, np.zeros(vol.shape, bool))
    with pytest.raises(InputError, match="not the volume's"):
        crop_to_mask(vol, np.zeros((3, 3, 3), bool))
