import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fluorotrack.errors import InputError
from fluorotrack.models.meshing import (
    check_mesh,
    decimate,
    label_boundary_mesh,
    mesh_from_mask,
    mesh_from_mask_with_info,
    mesh_quality,
    signed_volume,
)

CT_SPACING = (0.7, 0.7, 2.5)


def _grid(shape, spacing, rotation=None, centre_world=None):
    """Affine of a grid whose centre sits at ``centre_world``; world points of all voxels."""
    rotation = np.eye(3) if rotation is None else rotation
    centre_world = np.zeros(3) if centre_world is None else centre_world
    affine = np.eye(4)
    affine[:3, :3] = rotation * np.asarray(spacing, float)
    centre_idx = (np.asarray(shape) - 1) / 2.0
    affine[:3, 3] = centre_world - affine[:3, :3] @ centre_idx
    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), -1)
    xyz = ijk.reshape(-1, 3) @ affine[:3, :3].T + affine[:3, 3]
    return affine, xyz.reshape(*shape, 3)


def sphere_mask(radius, shape, spacing, rotation=None, centre=None):
    centre = np.zeros(3) if centre is None else centre
    affine, xyz = _grid(shape, spacing, rotation, centre)
    return np.linalg.norm(xyz - centre, axis=-1) <= radius, affine


def torus_mask(big, small, shape, spacing, rotation=None):
    rotation = np.eye(3) if rotation is None else rotation
    affine, xyz = _grid(shape, spacing, rotation)
    local = xyz @ rotation  # world -> torus frame (torus axis = local z)
    rho = np.hypot(local[..., 0], local[..., 1])
    return np.hypot(rho - big, local[..., 2]) <= small, affine


OBLIQUE = Rotation.from_euler("xyz", [20.0, 30.0, -10.0], degrees=True).as_matrix()


@pytest.fixture(scope="module")
def oblique_sphere():
    mask, affine = sphere_mask(12.0, (48, 48, 16), CT_SPACING, OBLIQUE, np.array([5.0, -3, 2]))
    vertices, faces, info = mesh_from_mask_with_info(mask, affine, target_faces=3000)
    return mask, affine, vertices, faces, info


def test_sphere_quality_bounds(oblique_sphere):
    mask, affine, vertices, faces, info = oblique_sphere
    q = mesh_quality(vertices, faces, mask, affine)
    assert q["watertight"] and q["n_components"] == 1 and q["euler"] == 2
    assert q["n_faces"] == faces.shape[0] <= 3000
    assert abs(q["volume_ratio"] - 1.0) < 0.03
    assert q["mean_boundary_distance_mm"] < 0.5 * q["in_plane_voxel_mm"]
    assert q["in_plane_voxel_mm"] == pytest.approx(0.7)
    assert info["faces_marching_cubes"] > faces.shape[0]


def test_sphere_in_world_frame(oblique_sphere):
    _, _, vertices, _, _ = oblique_sphere
    centre = np.array([5.0, -3, 2])
    radial = np.linalg.norm(vertices - centre, axis=1)
    assert abs(radial.mean() - 12.0) < 0.2


def _side_radial_rms(vertices, centre, radius):
    """RMS radial error away from the two slice-wise caps (where the label ends is unknown
    within a slab; on the sides the label's outline is known in every slice)."""
    d = vertices - centre
    r = np.linalg.norm(d, axis=1)
    side = np.abs(d @ OBLIQUE[:, 2]) / r < 0.8
    return float(np.sqrt(np.mean((r[side] - radius) ** 2)))


def test_no_staircase_on_thick_slices(oblique_sphere):
    """Against the true sphere the mesh is far closer than the terraced label surface."""
    mask, affine, vertices, _, _ = oblique_sphere
    centre = np.array([5.0, -3, 2])
    terraced, _ = mesh_from_mask(
        mask, affine, target_faces=3000, smooth_sigma_mm=0.0, taubin_iterations=0,
        method="indicator",
    )
    smoothed_indicator, _ = mesh_from_mask(mask, affine, target_faces=3000, method="indicator")
    assert _side_radial_rms(terraced, centre, 12.0) > 0.3  # the 2.5 mm terraces
    assert _side_radial_rms(smoothed_indicator, centre, 12.0) < 0.2
    assert _side_radial_rms(vertices, centre, 12.0) < 0.08  # shape-based interpolation


def test_shape_interpolation_slopes_between_slices():
    # A cone sampled on 2.5 mm slices: its outline shrinks by 1 mm per slice. The mesh must
    # follow the slope, not a terrace at mid-slab: the radius of mesh vertices grows
    # linearly with depth within every slab.
    shape, spacing = (60, 60, 14), (0.5, 0.5, 2.5)
    affine, xyz = _grid(shape, spacing)
    rho = np.hypot(xyz[..., 0], xyz[..., 1])
    mask = (rho <= 12.0 - 0.4 * xyz[..., 2]) & (np.abs(xyz[..., 2]) <= 12.0)
    vertices, faces = mesh_from_mask(mask, affine, target_faces=6000)
    side = (np.abs(vertices[:, 2]) < 8.0)
    v = vertices[side]
    residual = np.hypot(v[:, 0], v[:, 1]) - (12.0 - 0.4 * v[:, 2])
    assert np.sqrt(np.mean(residual**2)) < 0.12
    terraced, _ = mesh_from_mask(mask, affine, target_faces=6000, method="indicator",
                                 smooth_sigma_mm=0.0, taubin_iterations=0)
    t = terraced[np.abs(terraced[:, 2]) < 8.0]
    res_t = np.hypot(t[:, 0], t[:, 1]) - (12.0 - 0.4 * t[:, 2])
    assert np.sqrt(np.mean(res_t**2)) > 2.0 * np.sqrt(np.mean(residual**2))


def test_flipped_grid_gives_outward_normals():
    mirror = np.diag([1.0, -1.0, 1.0])  # det -1, like the real CT
    mask, affine = sphere_mask(8.0, (30, 30, 10), CT_SPACING, mirror)
    assert np.linalg.det(affine[:3, :3]) < 0
    vertices, faces = mesh_from_mask(mask, affine, target_faces=1500)
    assert signed_volume(vertices, faces) > 0
    # Face normals point away from the centre.
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.mean(np.einsum("ij,ij->i", n, tri.mean(axis=1)) > 0) > 0.99


def test_torus_genus_and_bounds():
    mask, affine = torus_mask(14.0, 5.0, (56, 56, 18), CT_SPACING, OBLIQUE)
    vertices, faces = mesh_from_mask(mask, affine, target_faces=4000)
    q = mesh_quality(vertices, faces, mask, affine)
    assert q["watertight"] and q["euler"] == 0  # one handle
    assert abs(q["volume_ratio"] - 1.0) < 0.03
    assert q["mean_boundary_distance_mm"] < 0.35


def test_isotropic_grid_and_target():
    mask, affine = sphere_mask(6.0, (20, 20, 20), (1.0, 1.0, 1.0))
    vertices, faces = mesh_from_mask(mask, affine, target_faces=500)
    assert faces.shape[0] <= 500
    assert check_mesh(vertices, faces).watertight


def test_largest_component_kept():
    mask, affine = sphere_mask(8.0, (40, 40, 12), CT_SPACING)
    mask[1:3, 1:3, 1:3] = True  # two separate specks
    mask[1:3, -3:-1, 1:3] = True
    vertices, faces, info = mesh_from_mask_with_info(mask, affine, target_faces=2000)
    assert info["dropped_components"] == 2
    assert check_mesh(vertices, faces).n_components == 1


def test_mask_at_volume_edge_is_capped():
    mask, affine = sphere_mask(8.0, (30, 30, 10), CT_SPACING)
    cut = mask[:, :, 4:]  # the sphere runs out of the first slice
    assert cut[:, :, 0].any()
    vertices, faces = mesh_from_mask(cut, affine, target_faces=1500)
    q = mesh_quality(vertices, faces, cut, affine)
    assert q["watertight"] and abs(q["volume_ratio"] - 1) < 0.03


def test_tiny_and_thin_masks():
    affine = np.diag([0.7, 0.7, 2.5, 1.0])
    voxel = np.zeros((10, 10, 5), bool)
    voxel[5, 5, 2] = True
    v, f = mesh_from_mask(voxel, affine, target_faces=500)
    assert check_mesh(v, f).watertight
    assert np.all(np.abs(v - [3.5, 3.5, 5.0]) < 2.5)  # stays a small blob at the voxel
    plate = np.zeros((30, 30, 6), bool)
    plate[5:25, 5:25, 3] = True  # a single slice
    v, f = mesh_from_mask(plate, affine, target_faces=500)
    q = mesh_quality(v, f, plate, affine)
    assert q["watertight"] and abs(q["volume_ratio"] - 1) < 0.03
    full = np.ones((6, 6, 3), bool)  # the bone fills the whole array: capped at the edges
    v, f = mesh_from_mask(full, affine, target_faces=500)
    assert abs(mesh_quality(v, f, full, affine)["volume_ratio"] - 1) < 0.03


def test_quality_detects_offset_and_scale():
    mask, affine = sphere_mask(10.0, (40, 40, 40), (0.5, 0.5, 0.5))
    vertices, faces = mesh_from_mask(mask, affine, target_faces=3000)
    good = mesh_quality(vertices, faces, mask, affine)
    assert good["mean_boundary_distance_mm"] < 0.1
    grown = vertices * 1.1  # centred at the origin: radius 11 mm
    bad = mesh_quality(grown, faces, mask, affine)
    assert bad["volume_ratio"] == pytest.approx(1.331, rel=0.01)
    assert bad["mean_boundary_distance_mm"] == pytest.approx(1.0, abs=0.1)


def test_boundary_is_trilinear_half_level():
    # Two voxels thick slab along k on a 2.5 mm grid: the 0.5 level sits half-way between
    # the last inside and first outside slice centres.
    mask = np.zeros((8, 8, 8), bool)
    mask[2:6, 2:6, 3:5] = True
    affine = np.diag([1.0, 1.0, 2.5, 1.0])
    v, _ = label_boundary_mesh(mask, affine)
    assert v[:, 2].min() == pytest.approx(2.5 * 2.5, abs=1e-6)
    assert v[:, 2].max() == pytest.approx(2.5 * 4.5, abs=1e-6)
    assert v[:, 0].min() == pytest.approx(1.5, abs=1e-6)


def test_check_mesh_catches_defects():
    # A closed tetrahedron.
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    assert check_mesh(v, f).watertight
    assert not check_mesh(v, f[:3]).closed
    flipped = f.copy()
    flipped[0] = flipped[0, ::-1]
    assert not check_mesh(v, flipped).oriented
    assert not check_mesh(v, f[:, ::-1]).watertight  # inside out: negative volume
    # Two tetrahedra sharing one vertex: closed and oriented but pinched.
    v2 = np.vstack([v, v[1:] * -1.0])
    f2 = np.vstack([f, np.where(f == 0, 0, f + 3)])
    c = check_mesh(v2, f2)
    assert c.closed and c.oriented and not c.vertex_manifold


def test_decimate_keeps_manifold():
    mask, affine = sphere_mask(10.0, (30, 30, 30), (1.0, 1.0, 1.0))
    v, f = mesh_from_mask(mask, affine, target_faces=10**6)
    v2, f2 = decimate(v, f, 800)
    assert f2.shape[0] <= 820 and check_mesh(v2, f2).watertight


def test_input_errors():
    with pytest.raises(InputError, match="empty"):
        mesh_from_mask(np.zeros((5, 5, 5), bool), np.eye(4))
    with pytest.raises(InputError, match="3D"):
        mesh_from_mask(np.ones((5, 5), bool), np.eye(4))
    with pytest.raises(InputError, match="affine"):
        mesh_from_mask(np.ones((5, 5, 5), bool), np.zeros((4, 4)))
    with pytest.raises(InputError, match="method"):
        mesh_from_mask(np.ones((5, 5, 5), bool), np.eye(4), method="spline")
    with pytest.raises(InputError, match="target_faces"):
        mesh_from_mask(np.ones((5, 5, 5), bool), np.eye(4), target_faces=10)
