"""Round trips of the XMALab, MayaCam and Autoscoper formats."""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from fluorotrack.errors import InputError
from fluorotrack.geometry.camera import Camera, projection_from_krt
from fluorotrack.io.autoscoper import read_tra, write_tra
from fluorotrack.io.mayacam import mayacam_version, read_mayacam, write_mayacam
from fluorotrack.io.xmalab import (
    projection_from_xmalab,
    projection_to_xmalab,
    read_dlt_column,
    read_dlt_csv,
    read_frame_spec,
    read_rigid_body_csv,
    write_dlt_csv,
    write_frame_spec,
    write_rigid_body_csv,
)

WRIST = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "autoscoper-wrist"
CALIBRATION = WRIST / "Calibration"
needs_wrist = pytest.mark.skipif(
    not CALIBRATION.is_dir(),
    reason=f"real Autoscoper wrist calibration not present at {CALIBRATION.resolve()}",
)


def random_camera(seed: int, *, square: bool = False, name: str = "cam") -> Camera:
    rng = np.random.default_rng(seed)
    width, height = int(rng.integers(200, 2000)), int(rng.integers(200, 2000))
    f = rng.uniform(500, 8000)
    fy = f if square else f * rng.uniform(0.98, 1.02)
    skew = 0.0 if square else rng.normal(0, 1)
    K = np.array([[f, skew, rng.uniform(0, width)], [0, fy, rng.uniform(0, height)], [0, 0, 1]])
    R = Rotation.random(random_state=rng).as_matrix()
    t = np.array([*rng.normal(0, 100, 2), rng.uniform(500, 1500)])
    return Camera(name, projection_from_krt(K, R, t), width, height)


def points_in_front(camera: Camera, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed + 1)
    K, R, t = camera.krt()
    depth = t[2]
    local = np.column_stack([rng.normal(0, 50, (20, 2)), depth + rng.normal(0, 50, 20)])
    return (local - t) @ R  # world = R^T (x_cam - t)


def assert_same_projection(a: Camera, b: Camera, points: np.ndarray, atol: float) -> None:
    np.testing.assert_allclose(a.project(points), b.project(points), atol=atol)


# --- XMALab DLT ---------------------------------------------------------------------------


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 3))
def test_dlt_round_trip(tmp_path_factory, seed, n):
    cams = [random_camera(seed + i) for i in range(n)]
    path = write_dlt_csv(
        tmp_path_factory.mktemp("d") / "dlt.csv", [c.P for c in cams], [c.height for c in cams]
    )
    rows = path.read_text().splitlines()
    assert len(rows) == 11 and all(len(r.split(",")) == n for r in rows)
    back = read_dlt_csv(path, [c.height for c in cams])
    for cam, P in zip(cams, back, strict=True):
        assert_same_projection(
            cam, Camera("b", P, cam.width, cam.height), points_in_front(cam, seed), atol=1e-6
        )
        # the sign rule survives: imaged points have w > 0
        pts = points_in_front(cam, seed)
        assert np.all(pts @ P[2, :3] + P[2, 3] > 0)
    P2 = read_dlt_column(path, n, cams[-1].height)
    np.testing.assert_allclose(P2, back[-1])


def test_xmalab_pixel_convention():
    cam = random_camera(4)
    pts = points_in_front(cam, 4)
    uv = cam.project(pts)
    P_x = projection_to_xmalab(cam.P, cam.height)
    uv_x = Camera("x", P_x, cam.width, cam.height).project(pts)
    np.testing.assert_allclose(uv_x[:, 0], uv[:, 0] + 1, atol=1e-7)
    np.testing.assert_allclose(uv_x[:, 1], cam.height - uv[:, 1], atol=1e-7)
    np.testing.assert_allclose(projection_from_xmalab(P_x, cam.height), cam.P, atol=1e-9)


def test_dlt_errors(tmp_path):
    bad = tmp_path / "dlt.csv"
    bad.write_text("1,2\n" * 10)
    with pytest.raises(InputError, match="11 rows"):
        read_dlt_csv(bad, 100)
    bad.write_text("1,2\n" * 10 + "1\n")
    with pytest.raises(InputError, match="row 11 has 1 values"):
        read_dlt_csv(bad, 100)
    bad.write_text("1,2\n" * 11)
    with pytest.raises(InputError, match="2 cameras in the file, but 1 image heights"):
        read_dlt_csv(bad, [100])
    with pytest.raises(InputError, match="column 3 out of range"):
        read_dlt_column(bad, 3, 100)


# --- XMALab rigid bodies and frame specs ---------------------------------------------------


def random_poses(seed: int, n: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    tfs = np.tile(np.eye(4), (n, 1, 1))
    tfs[:, :3, :3] = Rotation.random(n, random_state=rng).as_matrix()
    tfs[:, :3, 3] = rng.normal(0, 100, (n, 3))
    return tfs


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_frames=st.integers(1, 6),
    n_bodies=st.integers(1, 3),
    header=st.booleans(),
    frame_column=st.booleans(),
)
def test_rigid_body_round_trip(tmp_path_factory, seed, n_frames, n_bodies, header, frame_column):
    bodies = {f"bone{b}": random_poses(seed + b, n_frames) for b in range(n_bodies)}
    bodies["bone0"][0] = np.nan  # untracked first frame
    path = tmp_path_factory.mktemp("r") / "rb.csv"
    write_rigid_body_csv(path, bodies, header=header, frame_column=frame_column)
    back = read_rigid_body_csv(path)
    expected = list(bodies) if header else [f"RigidBody{b + 1:03d}" for b in range(n_bodies)]
    assert list(back) == expected
    for tfs, got in zip(bodies.values(), back.values(), strict=True):
        np.testing.assert_array_equal(np.isnan(got), np.isnan(tfs))
        np.testing.assert_array_equal(got[~np.isnan(got)], tfs[~np.isnan(tfs)])


def test_rigid_body_reads_xmalab_layout(tmp_path):
    """A file as XMALab writes it: ' , ' separators, column-major values, _TY twice."""
    tf = np.eye(4)
    tf[:3, :3] = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    tf[:3, 3] = [10.0, 20.0, 30.0]
    names = [
        "R11",
        "R12",
        "R13",
        "01",
        "R21",
        "R22",
        "R23",
        "02",
        "R31",
        "R32",
        "R33",
        "03",
        "TX",
        "TY",
        "TY",
        "1",
    ]
    header = "Frame , " + " , ".join(f"rad_{n}_25Hz" for n in names)
    values = " , ".join(f"{v:.12g}" for v in tf.T.ravel())
    nan = " , ".join(["NaN"] * 16)
    (tmp_path / "x.csv").write_text(f"{header}\n1 , {values}\n2 , {nan}\n")
    back = read_rigid_body_csv(tmp_path / "x.csv")
    assert list(back) == ["rad"]
    np.testing.assert_allclose(back["rad"][0], tf, atol=1e-11)
    assert np.all(np.isnan(back["rad"][1]))
    # the translation is in values 12..14 (TX, TY, TZ)
    assert values.split(" , ")[12:15] == ["10", "20", "30"]


def test_rigid_body_errors(tmp_path):
    (tmp_path / "x.csv").write_text("1,2,3\n")
    with pytest.raises(InputError, match="16 per rigid body"):
        read_rigid_body_csv(tmp_path / "x.csv")
    (tmp_path / "y.csv").write_text(",".join(["a"] * 16) + "\n")
    with pytest.raises(InputError, match="not <body>_R11"):
        read_rigid_body_csv(tmp_path / "y.csv")


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 12), named=st.booleans())
def test_frame_spec_round_trip(tmp_path_factory, seed, n, named):
    pts = np.random.default_rng(seed).normal(0, 100, (n, 3))
    names = [f"bead{i}" for i in range(n)] if named else None
    path = write_frame_spec(tmp_path_factory.mktemp("f") / "obj.csv", pts, names)
    back, back_names = read_frame_spec(path)
    np.testing.assert_array_equal(back, pts)
    assert back_names == (names if named else [str(i + 1) for i in range(n)])


def test_frame_spec_errors(tmp_path):
    (tmp_path / "a.csv").write_text("x,y,z\n1,2\n")
    with pytest.raises(InputError, match="line 2"):
        read_frame_spec(tmp_path / "a.csv")
    (tmp_path / "b.csv").write_text("a,b,c\n1,2,3\n")
    with pytest.raises(InputError, match="header"):
        read_frame_spec(tmp_path / "b.csv")
    (tmp_path / "c.csv").write_text("1,2,3\n4,5,6\n")
    assert read_frame_spec(tmp_path / "c.csv")[0].shape == (2, 3)


# --- MayaCam ------------------------------------------------------------------------------


@needs_wrist
@pytest.mark.parametrize("index", [1, 2])
def test_read_real_mayacam2(index):
    path = CALIBRATION / f"xr_calib_wrist_cam0{index}.txt"
    assert mayacam_version(path) == 2
    cam = read_mayacam(path, f"cam{index}")
    assert (cam.width, cam.height) == (1760, 1760)
    # the file's K, R, t come back from P
    lines = [ln.strip() for ln in path.read_text().splitlines()]
    K_file = np.array([[float(v) for v in lines[i].split(",")] for i in (4, 5, 6)])
    R_file = np.array([[float(v) for v in lines[i].split(",")] for i in (9, 10, 11)])
    t_file = np.array([float(lines[i]) for i in (14, 15, 16)])
    K, R, t = cam.krt()
    np.testing.assert_allclose(K, K_file, rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(R, R_file, atol=1e-9)
    np.testing.assert_allclose(t, t_file, atol=1e-6)
    # OpenCV convention: the principal point is where the principal axis meets the image,
    # and the source sits about 1 m from the isocentre
    assert 800 < np.linalg.norm(cam.source_position) < 1300
    axis_point = cam.source_position + 500 * R[2]
    np.testing.assert_allclose(cam.project(axis_point[None])[0], K_file[:2, 2], atol=1e-6)


@needs_wrist
def test_real_mayacam_views_share_the_isocentre():
    """Both wrist views see the world origin region near their image centres."""
    cams = [read_mayacam(CALIBRATION / f"xr_calib_wrist_cam0{i}.txt", f"c{i}") for i in (1, 2)]
    for cam in cams:
        u, v = cam.project(np.zeros((1, 3)))[0]
        assert 0 < u < cam.width and 0 < v < cam.height


@needs_wrist
@pytest.mark.parametrize("version", [1, 2])
def test_real_mayacam_round_trip(tmp_path, version):
    cam = read_mayacam(CALIBRATION / "xr_calib_wrist_cam02.txt", "cam2")
    path = write_mayacam(tmp_path / "c.txt", cam, version, approximate=True)
    assert mayacam_version(path) == version
    back = read_mayacam(path, "cam2")
    pts = points_in_front(cam, 0)
    # MayaCam 1.0 has a single focal length: this file's fx, fy differ by 0.24 %, which
    # moves points 400 px from the principal point by about 1 px
    assert_same_projection(cam, back, pts, atol=1e-6 if version == 2 else 2.0)


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    version=st.sampled_from([1, 2]),
    scale=st.sampled_from([1.0, 10.0]),
)
def test_mayacam_round_trip(tmp_path_factory, seed, version, scale):
    cam = random_camera(seed, square=version == 1)
    path = write_mayacam(tmp_path_factory.mktemp("m") / "c.txt", cam, version, length_scale=scale)
    back = read_mayacam(path, "cam", length_scale=scale)
    assert (back.width, back.height) == (cam.width, cam.height)
    assert_same_projection(cam, back, points_in_front(cam, seed), atol=1e-6)
    np.testing.assert_allclose(back.source_position, cam.source_position, atol=1e-6)


def xmalab_mayacam1(K, R, t, width, height):
    """XMALab's Camera::getMayaCam, written out independently (for the test)."""
    D = np.diag([-1.0, 1.0, -1.0])
    rot = (D @ R).T
    trans = -rot @ (D @ t)
    cy = (height - 1) - K[1, 2]
    f = -0.5 * (K[0, 0] + K[1, 1])
    rx = np.degrees(np.arctan2(-rot[2, 1], rot[2, 2]))
    ry = np.degrees(np.arctan2(rot[2, 0], np.hypot(rot[2, 1], rot[2, 2])))
    rz = np.degrees(np.arctan2(-rot[1, 0], -rot[0, 0]))
    return [
        trans,
        [rx, ry, rz],
        [(0.5 * width - (K[0, 2] + 1)) * 0.1, (0.5 * height - (cy + 1)) * 0.1, 0.1 * f],
        [K[0, 2] + 1, cy + 1, f],
        [0.1, width, height],
    ]


@pytest.mark.parametrize("seed", range(5))
def test_mayacam1_matches_xmalab_writer(tmp_path, seed):
    cam = random_camera(seed, square=True)
    K, R, t = cam.krt()
    rows = xmalab_mayacam1(K, R, t, cam.width, cam.height)
    path = tmp_path / "xma.csv"
    path.write_text("\n".join(",".join(f"{v:.17g}" for v in row) for row in rows) + "\n")
    back = read_mayacam(path, "cam")
    assert_same_projection(cam, back, points_in_front(cam, seed), atol=1e-6)
    ours = [
        [float(v) for v in ln.split(",")]
        for ln in write_mayacam(tmp_path / "ours.txt", cam, 1).read_text().splitlines()
    ]
    expected = np.vstack([np.asarray(r, dtype=float) for r in rows])
    np.testing.assert_allclose(np.array(ours), expected, rtol=1e-9, atol=1e-6)


def test_mayacam1_needs_square_pixels(tmp_path):
    cam = random_camera(3)
    with pytest.raises(InputError, match="MayaCam 1.0 stores one principal distance"):
        write_mayacam(tmp_path / "c.txt", cam, 1)


def test_mayacam_errors(tmp_path):
    path = tmp_path / "c.txt"
    path.write_text("image size\n100,100\n\ncamera matrix\n1,0,0\n0,1,0\n\nrotation\n")
    with pytest.raises(InputError, match="camera matrix: expected 3"):
        read_mayacam(path, "c")
    path.write_text("1,2,3\n4,5,6\n")
    with pytest.raises(InputError, match="5 lines"):
        read_mayacam(path, "c")
    with pytest.raises(InputError, match="no such MayaCam"):
        read_mayacam(tmp_path / "none.txt", "c")


# --- Autoscoper .tra ------------------------------------------------------------------------


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 8),
    order=st.sampled_from(["row", "column"]),
    scale=st.sampled_from([1.0, 10.0]),
)
def test_tra_round_trip(tmp_path_factory, seed, n, order, scale):
    tfs = random_poses(seed, n)
    tfs[n // 2] = np.nan
    path = write_tra(tmp_path_factory.mktemp("t") / "x.tra", tfs, order=order, length_scale=scale)
    back = read_tra(path, order=order, length_scale=scale)
    np.testing.assert_array_equal(np.isnan(back), np.isnan(tfs))
    np.testing.assert_allclose(back[~np.isnan(back)], tfs[~np.isnan(tfs)], rtol=1e-14, atol=1e-12)


def test_tra_layout_and_errors(tmp_path):
    tf = np.eye(4)
    tf[:3, 3] = [1.0, 2.0, 3.0]
    path = write_tra(tmp_path / "a.tra", tf[None])
    assert path.read_text().split(",")[3] == "1.0"  # row order: m03 is 4th
    path.write_text(" ".join(repr(float(v)) for v in tf.T.ravel()) + "\n")
    with pytest.raises(InputError, match="use order='column'"):
        read_tra(path)
    np.testing.assert_array_equal(read_tra(path, order="column")[0], tf)
    path.write_text("1,2,3\n")
    with pytest.raises(InputError, match="3 values, expected 16"):
        read_tra(path)


def xmalab_dlt(K, R, t, height):
    """XMALab's Camera::getDLT, written out independently (for the test)."""
    D = np.diag([-1.0, 1.0, -1.0])
    K2 = K.copy()
    K2[1, 2] = (height - 1) - K[1, 2]
    out = (K2 @ np.column_stack([D @ R, D @ t])).ravel()
    dlt = np.empty(12)
    for i in range(4):
        dlt[i] = (out[i] + out[i + 8]) / out[11]
        dlt[i + 4] = (out[i + 4] + out[i + 8]) / out[11]
        dlt[i + 8] = out[i + 8] / out[11]
    return dlt[:11]


@pytest.mark.parametrize("seed", range(5))
def test_dlt_matches_xmalab_writer(tmp_path, seed):
    cam = random_camera(seed, square=True)  # XMALab's K has no skew
    K, R, t = cam.krt()
    expected = xmalab_dlt(K, R, t, cam.height)
    path = write_dlt_csv(tmp_path / "dlt.csv", [cam.P], [cam.height])
    ours = np.array([float(line) for line in path.read_text().splitlines()])
    np.testing.assert_allclose(ours, expected, rtol=1e-9, atol=1e-12)
    (back,) = read_dlt_csv(path, [cam.height])
    assert_same_projection(
        cam, Camera("b", back, cam.width, cam.height), points_in_front(cam, seed), atol=1e-6
    )
