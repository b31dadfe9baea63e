import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.imaging.drr import (
    MU_WATER_60KEV,
    RayGeometry,
    hu_to_mu,
    render_drr,
    render_spheres,
)


def _panel(sid=1000.0, sod=700.0, width=64, height=48, pitch=0.5, tilt_deg=0.0):
    """A source on -z looking along +z through the origin; optional tilted panel."""
    source = np.array([0.0, 0.0, -sod])
    centre = source + np.array([0.0, 0.0, sid])
    au = np.array([pitch, 0.0, 0.0])
    av = np.array([0.0, pitch, 0.0])
    if tilt_deg:
        t = np.deg2rad(tilt_deg)
        rot = np.array([[np.cos(t), 0, np.sin(t)], [0, 1, 0], [-np.sin(t), 0, np.cos(t)]])
        au = rot @ au
        av = rot @ av
    first = centre - 0.5 * (width - 1) * au - 0.5 * (height - 1) * av
    return RayGeometry.from_detector(source, first, au, av, width, height)


def _affine(spacing, origin):
    a = np.diag([*spacing, 1.0])
    a[:3, 3] = origin
    return a


def _box_chords(rays, lo, hi):
    """Analytic path length of every pixel ray through the world box [lo, hi]."""
    vv, uu = np.mgrid[0 : rays.height, 0 : rays.width]
    uv = np.column_stack([uu.ravel(), vv.ravel()]).astype(float)
    d = rays.pixel_centres(uv) - rays.source
    with np.errstate(divide="ignore", invalid="ignore"):
        ta = (lo - rays.source) / d
        tb = (hi - rays.source) / d
    tn = np.clip(np.max(np.minimum(ta, tb), axis=1), 0, 1)
    tf = np.clip(np.min(np.maximum(ta, tb), axis=1), 0, 1)
    return (np.clip(tf - tn, 0, None) * np.linalg.norm(d, axis=1)).reshape(rays.height, -1)


def test_uniform_volume_gives_its_path_length():
    rays = _panel(tilt_deg=7.0)
    spacing = (0.8, 0.6, 1.1)
    shape = (30, 40, 25)
    origin = np.array([-11.0, -10.0, -12.0])
    mu = np.full(shape, 0.02, dtype=np.float32)
    drr = render_drr(mu, _affine(spacing, origin), rays)
    lo = origin - 0.5 * np.array(spacing)
    hi = lo + np.array(shape) * np.array(spacing)
    expected = 0.02 * _box_chords(rays, lo, hi)
    hit = expected > 0.02 * 5.0
    assert hit.sum() > 100
    np.testing.assert_allclose(drr[hit], expected[hit], rtol=5e-3)
    assert np.all(drr[expected == 0] == 0)


def test_cube_in_zeros_and_rotated_placement():
    rays = _panel(width=40, height=40)
    n = 40
    mu = np.zeros((n, n, n), dtype=np.float32)
    mu[10:30, 10:30, 10:30] = 1.0
    affine = _affine((0.5, 0.5, 0.5), (-9.75, -9.75, -9.75))  # volume centred on 0
    # a 30 deg rotation about z keeps the axial path length through the cube centre
    t = np.deg2rad(30)
    tf = np.eye(4)
    tf[:2, :2] = [[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]]
    drr = render_drr(mu, affine, rays, tf_world_volume=tf)
    centre_ray = drr[19:21, 19:21]
    # cube edge 20 voxels x 0.5 mm; the central rays are nearly axial (< 0.05 deg)
    np.testing.assert_allclose(centre_ray, 10.0, rtol=5e-3)


def test_missing_ray_is_zero():
    rays = _panel()
    mu = np.ones((5, 5, 5), dtype=np.float32)
    # volume far off the beam: nothing projects to the panel
    drr = render_drr(mu, _affine((1, 1, 1), (500.0, 0.0, 0.0)), rays)
    assert np.all(drr == 0)
    # and a volume partly in view leaves the other pixels exactly zero
    drr = render_drr(mu, _affine((1, 1, 1), (0.0, 0.0, 0.0)), rays)
    assert drr.max() > 0
    assert np.count_nonzero(drr) < drr.size // 4


def test_one_voxel_slab_is_hit_exactly_where_it_is():
    """A half-voxel error in the index-to-world convention moves the slab by 0.5 mm."""
    rays = _panel(sid=1e5, sod=1e5 - 20.0, width=200, height=4, pitch=0.05)  # ~parallel rays
    spacing = 1.0
    mu = np.zeros((11, 3, 11), dtype=np.float32)
    mu[6, :, :] = 1.0  # slab at i = 6
    origin = np.array([-5.3, -1.0, -5.0])
    drr = render_drr(mu, _affine((spacing,) * 3, origin), rays)
    x_slab = origin[0] + 6 * spacing
    uv = np.column_stack([np.arange(rays.width), np.full(rays.width, 1.0)])
    x_ray = rays.pixel_centres(uv)[:, 0]  # the rays are parallel to z: x is constant
    row = drr[1]
    # trilinear support of a one-voxel slab: |x - x_slab| < 1 voxel
    inside = np.abs(x_ray - x_slab) < spacing - 1e-6
    outside = np.abs(x_ray - x_slab) > spacing + 1e-6
    assert np.all(row[inside] > 0)
    assert np.all(row[outside] == 0)
    # the profile is a hat centred on the slab; its integral over x is one voxel x depth
    centroid = np.sum(row * x_ray) / np.sum(row)
    assert abs(centroid - x_slab) < 0.01
    depth = 11 * spacing
    dx = np.abs(np.diff(x_ray)).mean()
    assert depth * (1 - dx / spacing) < row.max() <= depth * (1 + 1e-3)
    np.testing.assert_allclose(row.sum() * dx, spacing * depth, rtol=1e-2)


@pytest.mark.parametrize("tilt", [0.0, 6.0])
def test_projection_matrix_matches_rays(tilt):
    rays = _panel(tilt_deg=tilt)
    P = rays.projection()
    rng = np.random.default_rng(0)
    uv = rng.uniform([0, 0], [rays.width - 1, rays.height - 1], size=(50, 2))
    ends = rays.pixel_centres(uv)
    for frac in (0.1, 0.5, 0.93, 1.0):
        pts = rays.source + frac * (ends - rays.source)
        h = np.column_stack([pts, np.ones(len(pts))]) @ P.T
        assert np.all(h[:, 2] > 0)
        back = h[:, :2] / h[:, 2:3]
        assert np.max(np.abs(back - uv)) < 1e-6


def test_sphere_chord():
    rays = _panel(width=101, height=101, pitch=0.05)
    out = render_spheres(np.array([[0.0, 0.0, 0.0]]), np.array([1.0]), np.array([0.9]), rays)
    np.testing.assert_allclose(out[50, 50], 0.9 * 2.0, rtol=1e-9)
    assert out[0, 0] == 0


def test_hu_to_mu():
    mu = hu_to_mu(np.array([-1000.0, -2048.0, 0.0, 150.0, 1150.0]), bone_gain=2.0)
    np.testing.assert_allclose(mu[:3], [0.0, 0.0, MU_WATER_60KEV], atol=1e-9)
    np.testing.assert_allclose(mu[4] - mu[3], 2.0 * MU_WATER_60KEV, rtol=1e-5)


def test_bad_volume_raises():
    with pytest.raises(InputError):
        render_drr(np.zeros((3, 3)), np.eye(4), _panel())


def test_empty_space_skipping_is_exact():
    rng = np.random.default_rng(4)
    mu = np.zeros((37, 29, 23), dtype=np.float32)
    for _ in range(12):  # sparse blobs, some at the volume's faces
        i, j, k = rng.integers(0, [37, 29, 23])
        mu[max(i - 1, 0) : i + 2, max(j - 1, 0) : j + 2, k : k + 1] = rng.uniform(0.1, 1.0)
    rays = _panel(width=50, height=40, pitch=0.6, tilt_deg=3.0)
    affine = _affine((0.7, 0.9, 1.3), (-12.0, -13.0, -14.0))
    t = np.deg2rad(17)
    tf = np.eye(4)
    tf[:3, :3] = [[np.cos(t), 0, np.sin(t)], [0, 1, 0], [-np.sin(t), 0, np.cos(t)]]
    full = np.ones((10, 8, 6), dtype=np.uint8)  # every block marked: no skipping
    a = render_drr(mu, affine, rays, tf_world_volume=tf, occupancy=full)
    b = render_drr(mu, affine, rays, tf_world_volume=tf)
    assert a.max() > 0.1
    np.testing.assert_array_equal(a, b)
