"""Overlay views cut to the bones (``crop_margin_px``): the contour keeps its place."""

import numpy as np
import trimesh

from fluorotrack.geometry.camera import Camera, projection_from_krt
from fluorotrack.models.bone import BoneModel
from fluorotrack.report.overlays import crop_to_bones, overlay_frame


def _camera(size=400):
    k = np.array([[1600.0, 0, size / 2], [0, 1600.0, size / 2], [0, 0, 1]])
    return Camera("cam1", projection_from_krt(k, np.eye(3), np.array([0.0, 0.0, 800.0])),
                  size, size)


def test_crop_keeps_the_bone_where_it_projects():
    cam = _camera()
    sphere = trimesh.creation.icosphere(subdivisions=3)
    bone = BoneModel("S", sphere.vertices * 10.0, sphere.faces, np.eye(4))
    pose = np.eye(4)
    pose[:3, 3] = [40.0, -30.0, 0.0]
    image = np.arange(400 * 400, dtype=np.uint16).reshape(400, 400)
    cut, cut_cam = crop_to_bones(image, cam, {"S": bone}, {"S": pose}, margin_px=15.0)
    centre = cam.project(pose[:3, 3][None])[0]
    centre_cut = cut_cam.project(pose[:3, 3][None])[0]
    radius = 1600.0 * 10.0 / np.sqrt(800.0**2 - 10.0**2)
    # the cut holds the projected sphere plus the margin, and pixels keep their values
    assert abs(cut.shape[1] - (2 * radius + 30)) <= 3 and abs(cut.shape[0] - (2 * radius + 30)) <= 3
    x0, y0 = np.rint(centre - centre_cut).astype(int)
    assert cut[0, 0] == image[y0, x0]
    assert (cut_cam.width, cut_cam.height) == (cut.shape[1], cut.shape[0])
    rgb = overlay_frame({"cam1": image}, {"cam1": cam}, {"S": bone}, {"S": pose},
                        crop_margin_px=15.0)
    assert rgb.shape[:2] == cut.shape
    # no bone posed: the whole view
    same, same_cam = crop_to_bones(image, cam, {"S": bone}, {}, margin_px=15.0)
    assert same.shape == image.shape and same_cam is cam
