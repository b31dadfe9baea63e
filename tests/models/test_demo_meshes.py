import json

import numpy as np
import pytest

from fluorotrack.data import VERTEBRAE
from fluorotrack.io.meshes import frame_file_for, load_bone_model, read_frame_file
from fluorotrack.models.anatomy import VERTEBRA_REFERENCE_LPS
from fluorotrack.models.meshing import check_mesh, mesh_quality
from fluorotrack.models.volume import read_bone_volume, read_volume
from fluorotrack.pipeline.meshes import MANIFEST_NAME, demo_results

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def labels(real_ct):
    return read_volume(real_ct.mask)


def test_demo_meshes_files(demo_meshes):
    assert list(demo_meshes) == list(VERTEBRAE)
    for name, path in demo_meshes.items():
        assert path.is_file() and path.suffix == ".stl"
        doc = read_frame_file(frame_file_for(path))
        assert doc["bone"] == name and doc["method"] == "inertia"
        assert doc["label"] == VERTEBRAE[name]


def test_demo_meshes_quality_on_real_ct(demo_meshes, labels):
    """Acceptance: watertight, volume within 3 %, mean boundary distance < half a pixel."""
    for name, path in demo_meshes.items():
        bone = load_bone_model(path, name)  # the STL as written (float32 vertices)
        assert bone.is_closed
        checks = check_mesh(bone.vertices, bone.faces)
        assert checks.watertight and checks.n_components == 1
        assert 5000 <= bone.faces.shape[0] <= 10000
        q = mesh_quality(bone.vertices, bone.faces, labels.data == VERTEBRAE[name],
                         labels.affine)
        assert q["watertight"]
        assert abs(q["volume_ratio"] - 1.0) < 0.03, (name, q)
        assert q["mean_boundary_distance_mm"] < 0.5 * 0.703125, (name, q)


def test_demo_frames_anatomically_stable(demo_meshes, labels):
    for name, path in demo_meshes.items():
        bone = load_bone_model(path, name)
        axes = bone.tf_model_anat[:3, :3]
        # x anterior, y left, z cranial (LPS), within 35 degrees for every vertebra.
        cos = np.einsum("ij,ij->j", axes, VERTEBRA_REFERENCE_LPS)
        assert np.all(cos > np.cos(np.radians(35))), (name, cos)
        # The origin is the centroid, inside the label's bounding box.
        idx = np.argwhere(labels.data == VERTEBRAE[name])
        lo = labels.affine[:3, :3] @ idx.min(0) + labels.affine[:3, 3]
        hi = labels.affine[:3, :3] @ idx.max(0) + labels.affine[:3, 3]
        lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
        assert np.all(bone.centroid > lo) and np.all(bone.centroid < hi)


def test_demo_cache_is_reused(demo_meshes_dir):
    manifest = demo_meshes_dir / MANIFEST_NAME
    before = {p: p.stat().st_mtime_ns for p in demo_meshes_dir.iterdir()}
    results = demo_results(demo_meshes_dir)
    after = {p: p.stat().st_mtime_ns for p in demo_meshes_dir.iterdir()}
    assert before == after
    doc = json.loads(manifest.read_text())
    assert [b["name"] for b in doc["bones"]] == list(VERTEBRAE)
    assert results["L1"].quality["watertight"]


def test_demo_bone_volumes_hold_the_plain_ct_around_each_mesh(demo_meshes, real_ct,
                                                              volume_checks):
    """The CT volume beside each mesh: the plain CT's HU, the mesh on the bone's boundary."""
    ct = read_volume(real_ct.ct)
    for name, mesh in demo_meshes.items():
        path = mesh.with_name(f"{name}.nii.gz")
        vol = read_bone_volume(path)
        assert np.allclose(vol.spacing, ct.spacing)
        start = np.rint(np.linalg.solve(ct.affine, vol.affine)[:3, 3]).astype(int)
        crop = ct.data[tuple(slice(s, s + n) for s, n in zip(start, vol.shape, strict=True))]
        np.testing.assert_array_equal(vol.data, crop)
        inside, outside = volume_checks.boundary_contrast(path, mesh, 1.0)
        contrast = inside - outside
        # NaN only where L2's mesh is capped at the CT's last slice (outside its voxels)
        assert np.mean(np.isfinite(contrast)) > (0.97 if name == "L2" else 1.0 - 1e-9)
        assert np.nanmedian(contrast) > 200.0 and np.nanmean(contrast > 50.0) > 0.85
        # control: 2 mm off sideways, the boundary is lost on many vertices
        shifted = volume_checks.boundary_contrast(path, mesh, 1.0, shift_mm=(2.0, 0.0, 0.0))
        assert np.nanmedian(shifted[0] - shifted[1]) < 0.6 * np.nanmedian(contrast)
