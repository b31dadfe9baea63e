import numpy as np
import trimesh

from fluorotrack.geometry.camera import Camera, projection_from_krt
from fluorotrack.models.bone import BoneModel
from fluorotrack.report.overlays import overlay_frame, write_overlays


def _camera(size=200):
    k = np.array([[1600.0, 0, size / 2], [0, 1600.0, size / 2], [0, 0, 1]])
    return Camera("cam1", projection_from_krt(k, np.eye(3), np.array([0.0, 0.0, 800.0])),
                  size, size)


def _sphere(radius):
    s = trimesh.creation.icosphere(subdivisions=4)
    return BoneModel("S", s.vertices * radius, s.faces, np.eye(4))


def test_contour_drawn_on_the_projected_outline(tmp_path):
    cam = _camera()
    bone = _sphere(10.0)
    pose = np.eye(4)
    pose[:3, 3] = [5.0, -3.0, 0.0]
    image = np.full((200, 200), 1000, np.uint16)
    rgb = overlay_frame({"cam1": image}, {"cam1": cam}, {"S": bone}, {"S": pose})
    assert rgb.shape == (200, 200, 3)
    coloured = (np.ptp(rgb.astype(int), axis=2) > 60)
    coloured[:30] = False  # the title text
    v, u = np.nonzero(coloured)
    centre = cam.project(pose[:3, 3][None])[0]
    # a sphere of radius r at distance d projects to a circle of radius f r / sqrt(d^2 - r^2)
    expected = 1600.0 * 10.0 / np.sqrt(800.0**2 - 10.0**2)
    dist = np.hypot(u - centre[0], v - centre[1])
    near = np.abs(dist - expected) < 1.5
    assert near.sum() > 100
    # the whole outline is drawn: every 10-degree sector holds contour pixels on the circle
    sector = (np.degrees(np.arctan2(v - centre[1], u - centre[0])) // 10).astype(int) % 36
    assert len(set(sector[near])) == 36
    # and apart from the bone's name label (above-left of the outline) nothing else is drawn
    inside = dist < expected - 3.0
    assert not inside.any()


def test_write_overlays_pngs_and_gif(tmp_path):
    cam = _camera(120)
    bone = _sphere(8.0)
    poses = {"S": {k: np.eye(4) for k in range(3)}}
    image = np.linspace(0, 4000, 120 * 120).reshape(120, 120).astype(np.uint16)
    out = write_overlays(tmp_path, [0, 1, 2], lambda k: {"cam1": image}, {"cam1": cam},
                         {"S": bone}, poses, gif=True, frame_rate=5.0)
    assert sorted(out["png"]) == [0, 1, 2]
    assert all(p.is_file() for p in out["png"].values())
    assert out["gif"].is_file()
    from PIL import Image

    with Image.open(out["gif"]) as gif:
        assert gif.n_frames == 3
