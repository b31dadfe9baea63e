import shutil
import tomllib

import numpy as np
import pytest
import tomli_w

from fluorotrack.calibration.layout import read_calibration, read_references
from fluorotrack.errors import InputError


def copy_with(folder, tmp_path, edit):
    """Copy a calibration folder and edit its calibration.toml document."""
    dst = tmp_path / "calibration"
    shutil.copytree(folder, dst)
    doc = tomllib.loads((dst / "calibration.toml").read_text())
    edit(doc)
    (dst / "calibration.toml").write_text(tomli_w.dumps(doc))
    return dst


def test_reads_objects_placements_and_world_beads(calib_folder, synth):
    layout = read_calibration(calib_folder)
    assert layout.cameras == ["cam1", "cam2"]
    assert layout.bead_diameter_mm == 2.0
    assert set(layout.objects) == {"lframe", "bar"}
    assert layout.objects["lframe"].bead_names[0] == "L01"
    assert [p.name for p in layout.placements] == [p[0] for p in synth.PLACEMENTS]
    pl = layout.placements[0]
    assert set(pl.images) == {"cam1", "cam2"} and set(pl.references) == {"cam1", "cam2"}
    pts = layout.objects["lframe"].points
    tf = pl.tf_world_object
    np.testing.assert_allclose(layout.world_beads(pl), pts @ tf[:3, :3].T + tf[:3, 3])
    assert read_calibration(calib_folder / "calibration.toml", cameras=["cam2"]).cameras == [
        "cam2"
    ]


def test_units_scale_object_files(calib_folder, tmp_path):
    mm = read_calibration(calib_folder)
    cm = read_calibration(calib_folder, units="cm")
    np.testing.assert_allclose(cm.objects["bar"].points, 10.0 * mm.objects["bar"].points)


def test_object_override(calib_folder, tmp_path, synth):
    from fluorotrack.io.xmalab import write_frame_spec

    pts, names = synth.objects()["bar"]
    other = write_frame_spec(tmp_path / "bar2.csv", pts * 2.0, names)
    layout = read_calibration(calib_folder, objects={"bar": other})
    np.testing.assert_allclose(layout.objects["bar"].points, 2.0 * pts)
    with pytest.raises(InputError, match="does not exist"):
        read_calibration(calib_folder, objects={"bar": tmp_path / "missing.csv"})


@pytest.mark.parametrize(
    ("edit", "text"),
    [
        (lambda d: d.update(format="other/1"), "format must be"),
        (lambda d: d.update(units="inch"), "units must be one of"),
        (lambda d: d.update(cameras=[]), "cameras must be a non-empty list"),
        (lambda d: d["placements"][0].update(object="cube"), "unknown object 'cube'"),
        (lambda d: d["placements"][0]["tf_world_object"][0].__setitem__(0, 2.0),
         "not a rigid transform"),
        (lambda d: d["placements"][0]["images"].update(cam1="images/cam1/nope.tif"),
         "nope.tif does not exist"),
        (lambda d: d["placements"][1].update(name=d["placements"][0]["name"]),
         "name must be a unique string"),
        (lambda d: d["placements"][0]["images"].update(cam3="x.tif"), "camera 'cam3'"),
        (lambda d: d.pop("placements"), "no \\[\\[placements\\]\\]"),
        (lambda d: d["placements"][0].pop("tf_world_object"), "tf_world_object"),
    ],
)
def test_bad_folders_say_which_file_and_what(calib_folder, tmp_path, edit, text):
    folder = copy_with(calib_folder, tmp_path, edit)
    with pytest.raises(InputError, match=text) as info:
        read_calibration(folder)
    assert "calibration.toml" in str(info.value) or ".tif" in str(info.value)
    assert "\n" not in str(info.value)


def test_missing_folder_and_unknown_camera(tmp_path, calib_folder):
    with pytest.raises(InputError, match="no calibration.toml"):
        read_calibration(tmp_path)
    with pytest.raises(InputError, match="camera 'cam9' is not in"):
        read_calibration(calib_folder, cameras=["cam9"])


def test_read_references(tmp_path):
    path = tmp_path / "refs.csv"
    path.write_text("name,u,v\nL01,10.5,20.25\nL02,30,40\n")
    refs = read_references(path)
    assert list(refs) == ["L01", "L02"]
    np.testing.assert_allclose(refs["L01"], [10.5, 20.25])
    path.write_text("name,x,y\nL01,1,2\n")
    with pytest.raises(InputError, match="name,u,v"):
        read_references(path)
    path.write_text("name,u,v\nL01,1,2\nL01,3,4\n")
    with pytest.raises(InputError, match="clicked twice"):
        read_references(path)
    path.write_text("name,u,v\nL01,one,2\n")
    with pytest.raises(InputError, match="line 2"):
        read_references(path)
    with pytest.raises(InputError, match="cannot read"):
        read_references(tmp_path / "none.csv")
