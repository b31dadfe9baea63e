"""bench_detect's planted occluder: the silhouette box, or the silhouette itself."""

import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from fluorotrack.io.poses import poses_by_bone, read_poses_csv
from fluorotrack.io.trial import load_trial
from fluorotrack.tracking.landmarks import silhouette_mask
from fluorotrack.tracking.loop import Tracker

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def bench_detect():
    sys.path.insert(0, str(ROOT))
    try:
        from benchmarks import bench_detect
    finally:
        sys.path.remove(str(ROOT))
    return bench_detect


def test_the_silhouette_occluder_hides_the_bone_and_nothing_beyond_its_rim(
        helpers, tmp_path, bench_detect):
    truth = helpers.write_stacked_trial(tmp_path, 1, gap_mm=4.0)
    trial = load_trial(tmp_path)
    tracker = Tracker(trial)
    raw = tracker.raw_images(0)
    tf_b = poses_by_bone(read_poses_csv(trial.truth))["B"][0]
    assert np.allclose(tf_b, truth["B"][0])
    box = bench_detect._occlude(raw, tracker, "B", tf_b, list(raw), 3, "box")
    sil = bench_detect._occlude(raw, tracker, "B", tf_b, list(raw), 3, "silhouette")
    for cam in raw:
        dark = raw[cam].min()
        b = silhouette_mask(tracker.bones["B"], tf_b, tracker.cameras[cam])
        assert (box[cam][b] == dark).all() and (sil[cam][b] == dark).all()
        box_filled = box[cam] != raw[cam]
        sil_filled = sil[cam] != raw[cam]
        assert sil_filled.sum() < box_filled.sum()
        # B's silhouette grown by 3 px in every direction (a square: the disc's bound)
        near = cv2.dilate(b.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
        # the box's corners lie beyond the rim (where a neighbour's outline may be)
        assert not (sil_filled & ~near).any() and (box_filled & ~near).sum() > 100
    with pytest.raises(ValueError, match="occluder shape"):
        bench_detect._occlude(raw, tracker, "B", tf_b, list(raw), 3, "ring")
