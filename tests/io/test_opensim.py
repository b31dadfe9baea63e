import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.io.opensim import read_mot, write_mot


def test_round_trip(tmp_path):
    time = np.arange(6) / 15.0
    cols = {
        "subtalar_theta": np.linspace(-1, 3, 6),
        "subtalar_phi": np.sin(time),
        "subtalar_tx": np.array([0.1, 0.2, np.nan, 0.4, 0.5, 0.6]),
    }
    path = write_mot(tmp_path / "j.mot", time, cols, name="subtalar")
    text = path.read_text().splitlines()
    assert text[:6] == [
        "subtalar",
        "version=1",
        "nRows=6",
        "nColumns=4",
        "inDegrees=yes",
        "endheader",
    ]
    assert text[6].split("\t") == ["time", "subtalar_theta", "subtalar_phi", "subtalar_tx"]
    motion = read_mot(path)
    assert motion.name == "subtalar"
    assert motion.in_degrees
    np.testing.assert_array_equal(motion.time, time)
    assert list(motion.columns) == list(cols)
    for k, v in cols.items():
        np.testing.assert_array_equal(motion.columns[k], v)


def test_errors(tmp_path):
    with pytest.raises(InputError, match="2 values for 3 times"):
        write_mot(tmp_path / "a.mot", np.zeros(3), {"a": np.zeros(2)})
    bad = tmp_path / "b.mot"
    bad.write_text("x\nversion=1\n")
    with pytest.raises(InputError, match="endheader"):
        read_mot(bad)
    bad.write_text("x\nendheader\ntime\ta\n0.0\t1.0\t2.0\n")
    with pytest.raises(InputError, match="line 4"):
        read_mot(bad)
