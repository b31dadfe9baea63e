from pathlib import Path

import cv2
import numpy as np
import pytest
import tifffile

from fluorotrack.errors import InputError
from fluorotrack.io.images import open_frames, write_tiff16


def ramp(k: int, dtype=np.uint16) -> np.ndarray:
    img = (np.arange(12 * 17).reshape(12, 17) * 37 + k * 1000) % 60000
    return img.astype(dtype)


def test_folder_of_tiffs_natural_order(tmp_path: Path):
    for k in (1, 2, 10):
        write_tiff16(tmp_path / f"frame{k}.tif", ramp(k))
    (tmp_path / "._frame1.tif").write_bytes(b"macOS resource fork")  # hidden: ignored
    frames = open_frames(tmp_path)
    assert frames.n_frames == len(frames) == 3
    assert frames.shape == (12, 17)
    assert frames.names == ["frame1.tif", "frame2.tif", "frame10.tif"]
    img = frames.read(2)
    assert img.dtype == np.uint16
    np.testing.assert_array_equal(img, ramp(10))
    with pytest.raises(IndexError):
        frames.read(3)


def test_folder_of_pngs_8_and_16_bit(tmp_path: Path):
    cv2.imwrite(str(tmp_path / "a.png"), ramp(0, np.uint8))
    cv2.imwrite(str(tmp_path / "b.png"), ramp(1, np.uint8))
    frames = open_frames(tmp_path)
    assert frames.read(1).dtype == np.uint8
    np.testing.assert_array_equal(frames.read(1), ramp(1, np.uint8))
    p16 = tmp_path / "sixteen"
    p16.mkdir()
    cv2.imwrite(str(p16 / "a.png"), ramp(3))
    np.testing.assert_array_equal(open_frames(p16).read(0), ramp(3))


def test_colour_png_is_converted_to_gray(tmp_path: Path):
    rgb = np.zeros((5, 6, 3), np.uint8)
    rgb[..., 0] = 200  # blue in OpenCV's BGR order
    cv2.imwrite(str(tmp_path / "c.png"), rgb)
    img = open_frames(tmp_path / "c.png").read(0)
    assert img.shape == (5, 6)
    assert img.dtype == np.uint8
    assert abs(int(img[0, 0]) - round(0.114 * 200)) <= 1


def test_multipage_tiff(tmp_path: Path):
    path = tmp_path / "stack.tif"
    with tifffile.TiffWriter(path) as tif:
        for k in range(4):
            tif.write(ramp(k).astype(np.float32), photometric="minisblack")
    frames = open_frames(path)
    assert frames.n_frames == 4
    assert frames.names[3] == "stack.tif#3"
    img = frames.read(3)
    assert img.dtype == np.float32
    np.testing.assert_array_equal(img, ramp(3).astype(np.float32))


def test_video(tmp_path: Path):
    path = tmp_path / "v.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (32, 24))
    for k in range(5):
        writer.write(np.full((24, 32, 3), 40 * k, np.uint8))
    writer.release()
    frames = open_frames(path)
    assert frames.n_frames == 5
    assert frames.shape == (24, 32)
    img = frames.read(3)
    assert img.dtype == np.uint8
    assert abs(float(img.mean()) - 120) < 3
    # forwards, backwards, forwards again
    means = [float(frames.read(k).mean()) for k in (0, 1, 4, 2, 3)]
    np.testing.assert_allclose(means, [0, 40, 160, 80, 120], atol=3)
    frames.close()
    assert abs(float(frames.read(1).mean()) - 40) < 3
    frames.close()


def test_dicom_folder(tmp_path: Path):
    import SimpleITK as sitk

    for k in range(2):
        sitk.WriteImage(sitk.GetImageFromArray(ramp(k)), str(tmp_path / f"{k}.dcm"))
    frames = open_frames(tmp_path)
    assert frames.shape == (12, 17)
    np.testing.assert_array_equal(frames.read(1), ramp(1))


def test_multiframe_dicom(tmp_path: Path):
    import SimpleITK as sitk

    stack = np.stack([ramp(k) for k in range(3)])
    sitk.WriteImage(sitk.GetImageFromArray(stack), str(tmp_path / "multi.dcm"))
    frames = open_frames(tmp_path / "multi.dcm")
    assert frames.n_frames == 3 and frames.shape == (12, 17)
    for k in (2, 0, 1):
        np.testing.assert_array_equal(frames.read(k), ramp(k))


def test_write_tiff16_float_and_range(tmp_path: Path):
    img = np.array([[-5.0, 0.4, 65535.7], [1.5, 2.5, 100.0]])
    back = tifffile.imread(write_tiff16(tmp_path / "f.tif", img))
    assert back.dtype == np.uint16
    np.testing.assert_array_equal(back, [[0, 0, 65535], [2, 2, 100]])
    with pytest.raises(ValueError, match="outside"):
        write_tiff16(tmp_path / "g.tif", np.array([[70000]]))
    with pytest.raises(ValueError, match="2D"):
        write_tiff16(tmp_path / "h.tif", np.zeros((2, 2, 2)))


def test_corrupt_image_names_the_file(tmp_path: Path):
    write_tiff16(tmp_path / "0001.tif", ramp(0))
    write_tiff16(tmp_path / "0002.tif", ramp(1))
    bad = tmp_path / "0002.tif"
    bad.write_bytes(bad.read_bytes()[:60])
    frames = open_frames(tmp_path)
    frames.read(0)
    with pytest.raises(InputError, match="0002.tif") as info:
        frames.read(1)
    assert "\n" not in str(info.value)


def test_corrupt_png_names_the_file(tmp_path: Path):
    (tmp_path / "x.png").write_bytes(b"not a png at all")
    with pytest.raises(InputError, match="x.png"):
        open_frames(tmp_path)


def test_frame_of_other_size(tmp_path: Path):
    write_tiff16(tmp_path / "a.tif", ramp(0))
    write_tiff16(tmp_path / "b.tif", np.zeros((3, 3)))
    with pytest.raises(InputError, match="b.tif: frame is 3x3"):
        open_frames(tmp_path).read(1)


def test_bad_sources(tmp_path: Path):
    with pytest.raises(InputError, match="no such"):
        open_frames(tmp_path / "none")
    with pytest.raises(InputError, match="no images"):
        open_frames(tmp_path)
    (tmp_path / "x.txt").write_text("x")
    with pytest.raises(InputError, match="unsupported"):
        open_frames(tmp_path / "x.txt")
    write_tiff16(tmp_path / "a.tif", ramp(0))
    cv2.imwrite(str(tmp_path / "b.png"), ramp(0, np.uint8))
    with pytest.raises(InputError, match="mixes"):
        open_frames(tmp_path)


def test_real_wrist_frames():
    folder = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "autoscoper-wrist"
    folder = folder / "XMA_UND" / "xr_data_wrist_cam01"
    if not folder.is_dir():
        pytest.skip(f"real wrist sample not present at {folder.resolve()}")
    frames = open_frames(folder)
    assert frames.n_frames == 3
    assert frames.shape == (1760, 1760)
    img = frames.read(0)
    assert img.dtype == np.uint8
    assert img.shape == (1760, 1760)
