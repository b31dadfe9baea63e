import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.io.c3d import read_c3d, write_c3d


def test_round_trip_with_missing_frames(tmp_path):
    rng = np.random.default_rng(3)
    markers = {
        "L1_origin": rng.normal(0, 100, (7, 3)),
        "L1_x": rng.normal(0, 100, (7, 3)),
    }
    markers["L1_x"][4] = np.nan
    path = write_c3d(tmp_path / "sub" / "trial.c3d", markers, 30.0)
    back = read_c3d(path)
    assert back.labels == ["L1_origin", "L1_x"]
    assert back.rate == 30.0
    assert back.units == "mm"
    assert back.points.shape == (7, 2, 3)
    got = back.as_dict()
    for name, pts in markers.items():
        # float32 storage: ~1e-7 relative
        np.testing.assert_allclose(got[name], pts, rtol=0, atol=1e-4)
    assert np.all(np.isnan(got["L1_x"][4]))
    assert np.all(np.isfinite(got["L1_x"][3]))


def test_bad_input(tmp_path):
    with pytest.raises(InputError, match="must be"):
        write_c3d(tmp_path / "a.c3d", {"a": np.zeros((3, 2))}, 10.0)
    with pytest.raises(InputError, match="rate"):
        write_c3d(tmp_path / "a.c3d", {"a": np.zeros((3, 3))}, 0.0)
    bad = tmp_path / "bad.c3d"
    bad.write_bytes(b"not a c3d file at all" * 10)
    with pytest.raises(InputError, match="bad.c3d"):
        read_c3d(bad)
    with pytest.raises(InputError, match="no such"):
        read_c3d(tmp_path / "none.c3d")


def test_round_trip_with_simpleitk_loaded(tmp_path):
    # SimpleITK's SWIG module breaks ezc3d's writer when loaded first; the writer copes
    import SimpleITK  # noqa: F401

    markers = {"a": np.arange(12.0).reshape(4, 3)}
    back = read_c3d(write_c3d(tmp_path / "x.c3d", markers, 15.0))
    np.testing.assert_allclose(back.as_dict()["a"], markers["a"], atol=1e-5)
