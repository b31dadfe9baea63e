import json

import numpy as np
import pytest

from fluorotrack.data import VERTEBRAE
from fluorotrack.io.meshes import frame_file_for, load_bone_model, read_frame_file
from fluorotrack.models.anatomy import VERTEBRA_REFERENCE_LPS
from fluorotrack.models.meshing import check_mesh, mesh_quality
from fluorotrack.models.volume import read_volume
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
