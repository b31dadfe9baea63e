"""The limb's axis where it runs out of a round field (``[init] limb_axis``)."""

import cv2
import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.geometry.transforms import params_to_transform
from fluorotrack.initialization.limb import (
    axis_orientations,
    cut_end,
    limb_axis,
    limb_line_2d,
    long_axis,
)
from fluorotrack.initialization.search import super_fibonacci
from fluorotrack.registration.contours import project
from fluorotrack.registration.solve import FrameRegistrar, RegistrationOptions

#: The limb: from the hand at the origin down and out of both fields.
DIRECTION = np.array([0.15, 0.1, -1.0]) / np.linalg.norm([0.15, 0.1, -1.0])


def _frame(cam, *, limb=True):
    """A round field with radial vignetting and air, a wide limb, a finger, a rim sliver."""
    h, w = cam.height, cam.width
    yy, xx = np.mgrid[:h, :w]
    r = np.hypot(xx - w / 2, yy - h / 2) / (0.45 * w)
    air = 50000.0 * (1.0 - 0.45 * r ** 2)
    absorb = np.zeros((h, w), np.uint8)
    if limb:
        a, b = project(cam.P, np.array([[0.0, 0.0, 0.0], 300.0 * DIRECTION]))
        cv2.line(absorb, tuple(int(v) for v in a), tuple(int(v) for v in b), 1, 44)
        cv2.circle(absorb, tuple(int(v) for v in a), 34, 1, -1)  # the hand
        c = project(cam.P, np.array([[0.0, 0.0, 200.0]]))[0]  # a finger up to the rim
        cv2.line(absorb, tuple(int(v) for v in a), tuple(int(v) for v in c), 1, 6)
    sliver = (r > 0.93) & (xx > w / 2)  # a darker screen band along one side of the rim
    raw = air * np.where(absorb > 0, 0.45, 1.0) * np.where(sliver, 0.75, 1.0)
    raw[r > 1.0] = 300.0
    return np.clip(raw, 0, 65535).astype(np.uint16)


def _angle_deg(a, b):
    return float(np.degrees(np.arccos(np.clip(abs(np.dot(a, b)), -1.0, 1.0))))


def test_the_limb_is_told_from_a_finger_and_a_rim_band(cameras):
    cam = cameras["cam1"]
    att = -_frame(cam).astype(np.float32)
    field = _frame(cam) > 1000
    point, direction, half = limb_line_2d(att, field)
    a, b = project(cam.P, np.array([[0.0, 0.0, 0.0], 300.0 * DIRECTION]))
    along = (a - b) / np.linalg.norm(a - b)  # into the field, towards the hand
    assert np.dot(direction, along) > np.cos(np.radians(4.0))
    # the crossing lies on the limb's line where it meets the rim (the bottom)
    offset = point - b
    assert abs(offset[0] * along[1] - offset[1] * along[0]) < 6.0
    assert point[1] > 0.8 * cam.height
    # the limb is drawn 44 px wide: its half-width, not the hand's or the finger's
    assert 17.0 < half < 27.0


def test_the_views_lines_meet_in_the_limbs_3d_axis(phantoms, cameras):
    registrar = FrameRegistrar(cameras, {"lump": phantoms.make_bone()})
    images = {c: _frame(cam) for c, cam in cameras.items()}
    axis = limb_axis(registrar, images, np.zeros(3))
    assert _angle_deg(axis.direction, DIRECTION) < 3.0
    assert np.dot(axis.direction, DIRECTION) < 0  # from the rim inwards
    off = axis.point - np.dot(axis.point, DIRECTION) * DIRECTION
    assert np.linalg.norm(off) < 5.0
    assert set(axis.lines) == {"cam1", "cam2"}
    # 44 px wide in both views: the tube holds the axis's points and not those 30 mm off
    across = np.cross(DIRECTION, np.asarray(cameras["cam1"].source_position, float))
    across /= np.linalg.norm(across)  # across the limb, in cam1's image plane
    a, b = project(cameras["cam1"].P, np.array([np.zeros(3), 10.0 * across]))
    assert abs(axis.radius_mm - 22.0 / (np.linalg.norm(b - a) / 10.0)) < 3.0
    assert axis.inside(np.array([axis.point, axis.point - 50.0 * DIRECTION])).all()
    assert not axis.inside((axis.point + 30.0 * across)[None]).any()
    # [init] limb_tube widens or narrows the tube: a point at 1.1 half-widths
    edge = (axis.point + 1.1 * axis.radius_mm * across)[None]
    assert axis.inside(edge).all() and axis.inside(edge, 1.25).all()
    assert not axis.inside(edge, 1.0).any() and axis.inside(edge, 1.2).all()


def test_no_limb_is_a_one_line_error(phantoms, cameras):
    registrar = FrameRegistrar(cameras, {"lump": phantoms.make_bone()})
    images = {c: _frame(cam, limb=False) for c, cam in cameras.items()}
    with pytest.raises(InputError, match="limb_axis"):
        limb_axis(registrar, images, np.zeros(3))


def test_axis_orientations_keep_the_long_axis_along_the_limb_either_way():
    rotations = super_fibonacci(4000).as_matrix()
    model = long_axis(np.c_[np.linspace(-40, 40, 50), np.zeros(50), np.zeros(50)]
                      + np.random.default_rng(0).normal(0, 1, (50, 3)))
    world = np.array([0.0, 0.0, 1.0])
    kept = axis_orientations(rotations, model, world, 20.0)
    angles = [_angle_deg(R @ model, world) for R in kept]
    assert max(angles) <= 20.0 + 1e-9
    # either way along the axis: both ends' cones, 1 - cos(20 deg) of SO(3) in all
    assert abs(len(kept) / len(rotations) - (1 - np.cos(np.radians(20.0)))) < 0.01
    ups = sum(np.dot(R @ model, world) > 0 for R in kept)
    assert 0.4 < ups / len(kept) < 0.6


def _shaft(top_flat=True, bottom_flat=False):
    """Points of a 6 mm-radius shaft along z (-30..30 mm): a flat cap or a cone's tip."""
    ang = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    ring = np.c_[6 * np.cos(ang), 6 * np.sin(ang)]
    pts = [np.c_[ring, np.full(48, z)] for z in np.linspace(-30, 30, 31)]
    for z, flat, sign in ((30.0, top_flat, 1.0), (-30.0, bottom_flat, -1.0)):
        for f in np.linspace(0.1, 1.0, 8):
            # a cap across the shaft, or a cone narrowing to a tip 15 mm beyond the end
            pts.append(np.c_[f * ring, np.full(48, z if flat else z + sign * 15 * (1 - f))])
    return np.concatenate(pts)


def test_the_cut_end_is_the_flat_one():
    pts = _shaft()
    axis = long_axis(pts)
    assert abs(axis[2]) > 0.99
    assert cut_end(pts, axis) == int(np.sign(axis[2]))  # the top's flat cap
    assert cut_end(pts, -axis) == -int(np.sign(axis[2]))
    assert cut_end(_shaft(bottom_flat=True), axis) == 0  # cut at both ends: no sign
    assert cut_end(_shaft(top_flat=False), axis) == 0  # two tips


def test_a_cut_end_keeps_only_the_orientations_with_it_towards_the_rim():
    rotations = super_fibonacci(4000).as_matrix()
    model, inward = np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])
    both = axis_orientations(rotations, model, inward, 20.0)
    out = axis_orientations(rotations, model, inward, 20.0, cut=1)
    assert 0.4 < len(out) / len(both) < 0.6
    assert all(np.dot(R @ model, inward) <= -np.cos(np.radians(20.0)) + 1e-9 for R in out)
    back = axis_orientations(rotations, model, inward, 20.0, cut=-1)
    assert all(np.dot(R @ model, inward) >= np.cos(np.radians(20.0)) - 1e-9 for R in back)


def test_the_shift_search_keeps_to_the_allowed_region(phantoms, cameras):
    from fluorotrack.initialization.coarse import coarse_views
    from fluorotrack.initialization.search import BoneGroup, InitOptions, scan_orientations
    from fluorotrack.registration.options import RECOMMENDED_SETTINGS

    bone = phantoms.make_bone()
    truth = params_to_transform(np.array([3.0, -2.0, 2.0, 0.05, -0.03, 0.04]), bone.centroid)
    images = phantoms.render_images(cameras, {"lump": bone}, {"lump": truth}, seed=2)
    images = phantoms.log_converted(images)
    registrar = FrameRegistrar(cameras, {"lump": bone},
                               options=RegistrationOptions.from_mapping(RECOMMENDED_SETTINGS))
    group = BoneGroup(["lump"], [bone], [np.eye(4)])
    centre = group.centre_world(truth)
    views = coarse_views(registrar, images, cameras, centre, 1.0, mask_mm=-1.0)
    opts = InitOptions(orientation_deg=0.0, local_seeds=0)
    free = scan_orientations(views, group, truth, opts).candidates
    assert np.linalg.norm(group.centre_world(free[0].tf_world_group) - centre) < 2.0

    def far(points):  # a tube that leaves the bone's true place out
        return np.linalg.norm(points - centre, axis=1) > 12.0

    kept = scan_orientations(views, group, truth, opts, allowed=far).candidates
    assert kept
    assert far(np.array([group.centre_world(c.tf_world_group) for c in kept])).all()
