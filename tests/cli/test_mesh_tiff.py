"""``fluorotrack mesh`` on a TIFF stack: the voxel size must be given (--spacing)."""

import json

import numpy as np
import tifffile

from fluorotrack.cli import main


def _ellipsoid_stack(path):
    # pages x rows x columns, Autoscoper layout; 12-bit values like a partial volume
    p, r, c = np.meshgrid(np.arange(20), np.arange(24), np.arange(22), indexing="ij")
    inside = ((c - 11) / 7.0) ** 2 + ((r - 12) / 8.0) ** 2 + ((p - 10) / 6.0) ** 2 <= 1
    pages = np.where(inside, 2400, 0).astype(np.uint16)
    tifffile.imwrite(path, pages, photometric="minisblack", resolution=(72, 72))
    return path


def test_tiff_stack_without_spacing_stops_with_one_line(capsys, tmp_path):
    tif = _ellipsoid_stack(tmp_path / "bone.tif")
    code = main(["mesh", str(tif), "--threshold", "1000", "--seed", "5,5,-6", "-o",
                 str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2
    assert "bone.tif" in err and "explicit voxel size" in err
    assert not (tmp_path / "out" / "bone.stl").exists()


def test_tiff_stack_with_spacing_is_meshed_in_volume_coordinates(capsys, tmp_path):
    tif = _ellipsoid_stack(tmp_path / "bone.tif")
    # the ellipsoid's centre: column 11, row 12, page 10 -> Autoscoper coordinates
    centre = [0.5 * 11.5, 0.5 * (24 - 12 - 0.5), -1.0 * 10.5]
    code = main(["mesh", str(tif), "--spacing", "0.5,0.5,1", "--threshold", "1000", "--seed",
                 "bone=" + ",".join(f"{x:g}" for x in centre), "-o", str(tmp_path / "out"),
                 "--json"])
    out = capsys.readouterr().out
    assert code == 0
    (bone,) = json.loads(out)["bones"]
    from fluorotrack.io.meshes import read_mesh

    vertices, _ = read_mesh(tmp_path / "out" / "bone.stl")
    np.testing.assert_allclose(vertices.mean(axis=0), centre, atol=0.3)
    assert np.ptp(vertices[:, 1]) > np.ptp(vertices[:, 0])  # rows (8) longer than columns (7)
    assert bone["quality"]["watertight"]
    bad = main(["mesh", str(tif), "--spacing", "0.5,x,1", "--threshold", "1000", "--seed",
                "1,1,1", "-o", str(tmp_path / "o2")])
    assert bad == 2 and "--spacing 0.5,x,1" in capsys.readouterr().err
