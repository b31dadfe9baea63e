import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.models.segmentation import (
    closing,
    fill_holes,
    largest_component,
    mask_from_label,
    mask_from_threshold,
    read_structures,
)
from fluorotrack.models.volume import Volume, index_to_world

AFFINE = np.diag([0.7, 0.7, 2.5, 1.0])


def _phantom():
    """A CT-like phantom: two 'bones' (cortical shell 1000 HU, marrow 150 HU) in 0 HU."""
    shape = (60, 40, 16)
    i, j, k = np.meshgrid(*[np.arange(n) for n in shape], indexing="ij")
    xyz = np.stack([i * 0.7, j * 0.7, k * 2.5], -1)
    ct = np.zeros(shape, np.float32)
    labels = np.zeros(shape, np.uint8)
    for n, centre in enumerate([np.array([10.0, 14.0, 20.0]), np.array([30.0, 14.0, 20.0])]):
        r = np.linalg.norm(xyz - centre, axis=-1)
        ct[r <= 8.0] = 1000.0
        ct[r <= 5.0] = 150.0  # the shell is >= 2.5 mm thick: it closes across slices
        labels[r <= 8.0] = n + 1
    return Volume(ct, AFFINE), Volume(labels, AFFINE)


def test_largest_component_and_fill():
    m = np.zeros((12, 12, 12), bool)
    m[2:8, 2:8, 2:8] = True
    m[4:6, 4:6, 4:6] = False  # an enclosed cavity
    m[10, 10, 10] = True  # a speck
    out = largest_component(m)
    assert not out[10, 10, 10] and out[2, 2, 2]
    filled = fill_holes(out)
    assert filled[4:6, 4:6, 4:6].all() and filled.sum() == 216


def test_fill_keeps_open_canal():
    # A ring (like a vertebral foramen) open at both ends must not be filled.
    yy, xx = np.mgrid[-10:11, -10:11]
    ring2d = (np.hypot(yy, xx) <= 8) & (np.hypot(yy, xx) >= 4)
    m = np.repeat(ring2d[:, :, None], 6, axis=2)
    assert fill_holes(m).sum() == m.sum()


def test_closing_anisotropic():
    m = np.zeros((20, 20, 9), bool)
    m[5:15, 5:15, 2:7] = True
    m[9:11, 5:15, 2:7] = False  # a 1.4 mm gap in-plane
    closed = closing(m, 1.0, np.array([0.7, 0.7, 2.5]))
    assert closed[9:11, 6:14, 3:6].all()
    assert closed.shape == m.shape
    assert not closed[:, :, 0].any()  # nothing grows through the 2.5 mm slices


def test_mask_from_label():
    _, labels = _phantom()
    m = mask_from_label(labels, 2)
    assert m.dtype == bool and m.sum() == (labels.data == 2).sum()
    with pytest.raises(InputError, match="label 7: not in the label map"):
        mask_from_label(labels, 7)


def test_mask_from_threshold_seed_selects_one_bone():
    ct, labels = _phantom()
    seed = np.array([30.0, 14.0, 20.0])  # centre of the second bone: marrow, below 400 HU
    m = mask_from_threshold(ct, 400.0, seed)
    truth = labels.data == 2
    # Shell + filled marrow = the whole second bone, nothing of the first.
    assert (m & (labels.data == 1)).sum() == 0
    assert (m & truth).sum() / truth.sum() > 0.97
    assert (m & ~truth).sum() / truth.sum() < 0.03


def test_mask_from_threshold_errors():
    ct, _ = _phantom()
    with pytest.raises(InputError, match="outside the CT"):
        mask_from_threshold(ct, 400.0, np.array([500.0, 0.0, 0.0]))
    far = index_to_world(ct, np.array([50.0, 35.0, 2.0]))
    with pytest.raises(InputError, match="no voxel >= 400 HU within 5 mm"):
        mask_from_threshold(ct, 400.0, far, search_radius_mm=5.0)


def test_read_structures(tmp_path):
    p = tmp_path / "structures.csv"
    p.write_text("group,original_idx,structure,id\nvertebrae,7,vertebrae_L1,31\n")
    assert read_structures(p) == {"vertebrae_L1": 31}
    p.write_text("a,b\n1,2\n")
    with pytest.raises(InputError, match="structure"):
        read_structures(p)
