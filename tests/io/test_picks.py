from pathlib import Path

import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.io.picks import PICKS_HEADER, Pick, group_picks, read_picks_csv, write_picks_csv


def _picks() -> list[Pick]:
    rng = np.random.default_rng(3)
    out = []
    for name in ("a", "b", "c"):
        point = rng.normal(0, 20, 3)
        for cam in ("cam1", "cam2"):
            out.append(Pick(2, "L1", name, point, cam, rng.uniform(0, 600, 2)))
    out.append(Pick(2, "L1", "d", np.array([1.0, 2.0, 3.0]), "cam1", np.array([5.5, 6.25])))
    return out


def test_round_trip_is_exact_and_groups_by_bone(tmp_path: Path) -> None:
    picks = _picks()
    path = write_picks_csv(tmp_path / "picks.csv", picks)
    assert path.read_text().splitlines()[0] == ",".join(PICKS_HEADER)
    back = read_picks_csv(path)
    assert len(back) == len(picks)
    for a, b in zip(picks, back, strict=True):
        assert (a.frame, a.bone, a.landmark, a.camera) == (b.frame, b.bone, b.landmark, b.camera)
        assert np.array_equal(a.model_point, b.model_point) and np.array_equal(a.uv, b.uv)
    grouped = group_picks(back, ["cam1", "cam2"])
    bone = grouped[(2, "L1")]
    assert bone.landmarks == ["a", "b", "c", "d"]
    assert bone.seen_in(2).tolist() == [True, True, True, False]
    assert np.isnan(bone.pixels["cam2"][3]).all()


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("frame,bone,u,v\n", "not a picks.csv"),
        ("frame,bone,landmark,x,y,z,camera,u,v\n0,L1,a,1,2,3,cam1,4\n", "8 values, expected 9"),
        ("frame,bone,landmark,x,y,z,camera,u,v\nx,L1,a,1,2,3,cam1,4,5\n", "not an integer"),
        ("frame,bone,landmark,x,y,z,camera,u,v\n0,L1,a,1,2,z,cam1,4,5\n", "z 'z' is not a number"),
        ("frame,bone,landmark,x,y,z,camera,u,v\n0,L1,a,1,2,3,cam1,4,5\n0,L1,a,1,2,3,cam1,4,5\n",
         "given twice"),
        ("frame,bone,landmark,x,y,z,camera,u,v\n0,L1,a,1,2,3,cam1,4,5\n0,L1,a,1,2,4,cam2,4,5\n",
         "another model point"),
    ],
)
def test_bad_files_fail_with_one_line_naming_the_file(tmp_path: Path, body: str,
                                                      message: str) -> None:
    path = tmp_path / "p.csv"
    path.write_text(body)
    with pytest.raises(InputError, match=message) as err:
        read_picks_csv(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)
