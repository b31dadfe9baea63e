import numpy as np
import pytest

from fluorotrack.calibration.matching import match_projected, min_spacing_px, snap_references


def test_match_is_one_to_one_and_gated():
    proj = np.array([[10.0, 10.0], [20.0, 10.0], [50.0, 50.0], [np.nan, np.nan]])
    det = np.array([[10.4, 10.0], [12.0, 10.0], [20.3, 9.8], [80.0, 80.0]])
    pairs = match_projected(proj, det, gate_px=3.0)
    assert sorted(map(tuple, pairs.tolist())) == [(0, 0), (1, 2)]
    assert len(match_projected(proj, det, gate_px=0.1)) == 0
    assert match_projected(proj[:0], det, 3.0).shape == (0, 2)
    assert match_projected(proj, det[:0], 3.0).shape == (0, 2)


def test_hungarian_beats_greedy_nearest():
    # Greedy nearest would give detection 1 to model 0 and leave model 1 unmatched.
    proj = np.array([[0.0, 0.0], [2.0, 0.0]])
    det = np.array([[-1.5, 0.0], [1.2, 0.0]])
    pairs = match_projected(proj, det, gate_px=1.6)
    assert sorted(map(tuple, pairs.tolist())) == [(0, 0), (1, 1)]


def test_snap_keeps_far_clicks_and_spacing():
    clicks = np.array([[10.0, 10.0], [100.0, 100.0]])
    det = np.array([[11.0, 10.5], [10.5, 10.2], [150.0, 150.0]])
    out = snap_references(clicks, det, gate_px=3.0)
    np.testing.assert_allclose(out, [[10.5, 10.2], [100.0, 100.0]])
    assert min_spacing_px(det) == pytest.approx(np.hypot(0.5, 0.3))
    assert min_spacing_px(det[:1]) == np.inf
