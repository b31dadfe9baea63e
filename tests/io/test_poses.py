from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from fluorotrack.errors import InputError
from fluorotrack.io.poses import (
    POSES_HEADER,
    PoseCsvAppender,
    PoseRow,
    poses_by_bone,
    read_complete_frames,
    read_poses_csv,
    rows_from_poses,
    write_poses_csv,
)


def random_pose(rng: np.random.Generator) -> np.ndarray:
    tf = np.eye(4)
    tf[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    tf[:3, 3] = rng.normal(0, 100, 3)
    return tf


def make_rows(n_frames: int, bones=("T12", "L1"), seed: int = 0) -> list[PoseRow]:
    rng = np.random.default_rng(seed)
    return [
        PoseRow(f, b, random_pose(rng), {"score": float(rng.random()), "status": "ok"})
        for f in range(n_frames)
        for b in bones
    ]


def test_header_constant():
    assert POSES_HEADER[:2] == ["frame", "bone"]
    assert POSES_HEADER[2:] == [f"m{r}{c}" for r in range(3) for c in range(4)]


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_frames=st.integers(0, 5),
    status=st.text(alphabet=st.characters(blacklist_categories=["Cs", "Cc"]), max_size=8),
)
def test_round_trip_exact(tmp_path_factory, seed, n_frames, status):
    path = tmp_path_factory.mktemp("p") / "poses.csv"
    rows = make_rows(n_frames, seed=seed)
    for row in rows:
        row.extra["note"] = status
    write_poses_csv(path, rows, ["score", "status", "note"])
    back = read_poses_csv(path)
    assert len(back) == len(rows)
    for a, b in zip(rows, back, strict=True):
        assert (a.frame, a.bone) == (b.frame, b.bone)
        np.testing.assert_array_equal(a.tf_world_bone, b.tf_world_bone)
        assert b.extra["score"] == a.extra["score"]
        assert b.extra["status"] == "ok"
        if status.strip() == "":
            assert b.extra["note"] == status
        else:
            expected = status
            try:
                expected = float(status)
            except ValueError:
                pass
            if isinstance(expected, float) and np.isnan(expected):
                assert np.isnan(b.extra["note"])
            else:
                assert b.extra["note"] == expected


def test_header_and_layout(tmp_path: Path):
    tf = np.eye(4)
    tf[:3, 3] = [1.5, -2.0, 3.25]
    write_poses_csv(tmp_path / "p.csv", [PoseRow(3, "L1", tf, {"score": 1.0})])
    lines = (tmp_path / "p.csv").read_text().splitlines()
    assert lines[0] == ",".join(POSES_HEADER) + ",score"
    assert lines[1] == "3,L1,1.0,0.0,0.0,1.5,0.0,1.0,0.0,-2.0,0.0,0.0,1.0,3.25,1.0"


def test_extra_keys_not_listed_are_kept(tmp_path: Path):
    write_poses_csv(tmp_path / "p.csv", [PoseRow(0, "L1", np.eye(4), {"iterations": 12})])
    (row,) = read_poses_csv(tmp_path / "p.csv")
    assert row.extra == {"iterations": 12.0}


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        ("a,b\n", "header must start"),
        (",".join(POSES_HEADER) + "\nx,L1" + ",0" * 12 + "\n", "not an integer"),
        (",".join(POSES_HEADER) + "\n-1,L1,1,0,0,0,0,1,0,0,0,0,1,0\n", "negative"),
        (",".join(POSES_HEADER) + "\n0,L1,1,0,0\n", "5 values, expected 14"),
        (",".join(POSES_HEADER) + "\n0,L1,2,0,0,0,0,1,0,0,0,0,1,0\n", "not a proper rotation"),
        (
            ",".join(POSES_HEADER)
            + "\n0,L1,1,0,0,0,0,1,0,0,0,0,1,0\n0,L1,1,0,0,0,0,1,0,0,0,0,1,0\n",
            "appears twice",
        ),
        (",".join(POSES_HEADER) + "\n0,L1,nan,0,0,0,0,1,0,0,0,0,1,0\n", "finite"),
        ("", "empty file"),
    ],
)
def test_bad_files(tmp_path: Path, content: str, fragment: str):
    path = tmp_path / "p.csv"
    path.write_text(content)
    with pytest.raises(InputError, match=fragment) as info:
        read_poses_csv(path)
    assert str(path) in str(info.value)
    assert "\n" not in str(info.value)


def test_missing_file(tmp_path: Path):
    with pytest.raises(InputError, match="no such file"):
        read_poses_csv(tmp_path / "none.csv")
    assert read_complete_frames(tmp_path / "none.csv") == []


def test_appender_writes_and_resumes(tmp_path: Path):
    path = tmp_path / "out" / "poses.csv"
    rows = make_rows(4)
    with PoseCsvAppender(path, ["score", "status"]) as out:
        for f in range(2):
            out.append([r for r in rows if r.frame == f])
    # cut the file in the middle of frame 1's second row
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 20])
    kept = read_complete_frames(path)
    assert [r.frame for r in kept] == [0, 0]
    with PoseCsvAppender(path, ["score", "status"]) as out:
        assert [r.frame for r in out.existing] == [0, 0]
        for f in range(1, 4):
            out.append([r for r in rows if r.frame == f])
    back = read_poses_csv(path)
    assert [(r.frame, r.bone) for r in back] == [(r.frame, r.bone) for r in rows]
    for a, b in zip(rows, back, strict=True):
        np.testing.assert_array_equal(a.tf_world_bone, b.tf_world_bone)


def test_truncated_line_of_a_new_frame_keeps_previous(tmp_path: Path):
    path = tmp_path / "poses.csv"
    rows = make_rows(2, bones=("L1",))
    write_poses_csv(path, rows, ["score", "status"])
    with open(path, "a") as fh:
        fh.write("2,L1,0.99")
    assert [r.frame for r in read_complete_frames(path)] == [0, 1]
    with pytest.raises(InputError):
        read_poses_csv(path)


def test_appender_header_mismatch(tmp_path: Path):
    path = tmp_path / "poses.csv"
    write_poses_csv(path, make_rows(1), ["score", "status"])
    with pytest.raises(InputError, match="extra columns"):
        PoseCsvAppender(path, ["score"])
    out = PoseCsvAppender(path, ["score"], overwrite=True)
    out.close()
    assert read_poses_csv(path) == []


def test_appender_rejects_unknown_extra(tmp_path: Path):
    with PoseCsvAppender(tmp_path / "p.csv", ["score"]) as out:
        with pytest.raises(ValueError, match="no column"):
            out.append([PoseRow(0, "L1", np.eye(4), {"other": 1.0})])


def test_poses_by_bone_and_back():
    rows = make_rows(3)
    grouped = poses_by_bone(rows)
    assert list(grouped) == ["T12", "L1"]
    assert list(grouped["L1"]) == [0, 1, 2]
    nan = np.full((4, 4), np.nan)
    grouped["L1"][5] = nan
    back = rows_from_poses(grouped)
    assert [(r.frame, r.bone) for r in back] == [(r.frame, r.bone) for r in rows]
