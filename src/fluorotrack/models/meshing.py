"""Closed bone surface meshes from binary masks, and their measured quality.

:func:`mesh_from_mask` turns one bone's mask into a watertight, manifold triangle mesh with
outward normals, in world millimetres:

1. **Crop** the mask to its bounding box plus a margin (zeros beyond the volume's edge, so a
   bone cut by the field of view is capped there).
2. **Shape-based interpolation** (Raya & Udupa 1990) of the mask on a near-isotropic grid:
   a signed distance (mm, negative inside; zero half-way between an inside and an outside
   voxel centre) is computed *within each slice* (2D Euclidean distance transform) when the
   slice spacing exceeds 1.5 x the in-plane spacing, else in 3D; it is clamped to
   +-2 x the largest voxel size (a slice without the bone next to one with it takes the
   neighbour's absolute distances, which puts end caps half-way between the slices, as in
   the label) and linearly interpolated between slices (each index axis
   refined by ``ceil(spacing / min(spacing))``: 2.5 mm slices of a 0.70 mm CT become
   0.625 mm). Between two slices the surface then moves linearly from one slice's outline
   to the next instead of forming a flat terrace at mid-slab, which is what makes 2.5 mm
   slices give no staircase. (``method="indicator"`` interpolates the 0/1 indicator
   instead: terraces remain under the smoothing; kept for comparison.)
3. **Gaussian smoothing** of that field with a standard deviation in mm per axis (default
   half the smallest voxel size on every axis): removes the in-plane pixel steps.
4. **Marching cubes** (scikit-image, Lewiner) at the zero level (0.5 for the indicator);
   the largest connected surface is kept (one bone, one surface).
5. **Taubin smoothing** (``trimesh.smoothing.filter_taubin``, lambda 0.5, mu -0.53), a
   low-pass filter that does not shrink the mesh the way Laplacian smoothing does.
6. **Decimation** to ``target_faces`` with quadric edge collapse (fast-simplification), in
   checked stages that keep the topology (:func:`decimate`).
7. **Volume restoration**: the smoothing steps still lose a little volume at thin, curved
   parts and at the caps of the first and last slices; every vertex is moved along its
   area-weighted normal by one common offset ``(V_label - V_mesh) / A_mesh`` (twice, each
   step at most half the smallest voxel size), which restores the label's voxel volume. The
   offset (about 0.13 mm for the demo vertebrae) is returned in the quality record.
8. **Checks**: every edge shared by exactly two faces with opposite orientation, every
   vertex a single fan of faces (no pinches), positive enclosed volume (outward normals).
   A mesh failing a check raises :class:`~fluorotrack.errors.InputError` naming the problem.

:func:`mesh_quality` measures a mesh against the mask it came from (see its docstring for
the definition of the label boundary).
"""

from __future__ import annotations

import numpy as np
import scipy.ndimage as ndi
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from fluorotrack.errors import InputError
from fluorotrack.models.mesh_checks import MeshChecks, check_mesh, signed_volume, surface_area

__all__ = ["MeshChecks", "check_mesh", "decimate", "label_boundary_mesh", "mesh_from_mask",
           "mesh_from_mask_with_info", "mesh_quality", "signed_volume", "surface_area"]

#: Taubin smoothing parameters (pass-band ~0.1): lambda, mu, iterations.
TAUBIN_LAMBDA = 0.5
TAUBIN_MU = -0.53
TAUBIN_ITERATIONS = 10
#: Iso-level of the (smoothed) indicator, just off 0.5 so that no sample equals it.
ISO_LEVEL = 0.5 + 1e-9
#: Default decimation target (faces).
DEFAULT_TARGET_FACES = 8000
#: Default Gaussian standard deviation as a fraction of the smallest voxel size.
SIGMA_FRACTION = 0.5
#: Slice spacing / in-plane spacing above which distances are computed per slice.
SLICEWISE_RATIO = 1.5
#: The signed distance is clamped to +- this factor x the largest voxel size.
SDF_CLAMP_FACTOR = 2.0
#: Interpolation methods of :func:`mesh_from_mask`.
METHODS = ("shape", "indicator")


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Return unit area-weighted vertex normals, (N, 3)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    tri = vertices[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # length = 2 * area
    normals = np.zeros_like(vertices)
    for c in range(3):
        np.add.at(normals, faces[:, c], fn)
    norm = np.linalg.norm(normals, axis=1, keepdims=True)
    return normals / np.where(norm > 0, norm, 1.0)


def remove_unused_vertices(
    vertices: np.ndarray, faces: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Drop vertices no face uses and renumber the faces."""
    used, new_faces = np.unique(faces, return_inverse=True)
    return np.ascontiguousarray(vertices[used]), new_faces.reshape(-1, 3).astype(np.int64)


def largest_component(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Keep the connected piece (by shared vertices) with the most faces."""
    n_vert = vertices.shape[0]
    rows = np.concatenate([faces[:, 0], faces[:, 1]])
    cols = np.concatenate([faces[:, 1], faces[:, 2]])
    graph = sp.coo_matrix((np.ones(rows.size), (rows, cols)), shape=(n_vert, n_vert))
    _, labels = connected_components(graph, directed=False)
    face_label = labels[faces[:, 0]]
    counts = np.bincount(face_label)
    if np.count_nonzero(counts) > 1:
        faces = faces[face_label == int(np.argmax(counts))]
    return remove_unused_vertices(vertices, faces)


def count_surfaces(faces: np.ndarray) -> int:
    """Return the number of pieces of a mesh (faces joined by shared vertices)."""
    faces = np.asarray(faces, dtype=np.int64)
    n_vert = int(faces.max()) + 1
    rows = np.concatenate([faces[:, 0], faces[:, 1]])
    cols = np.concatenate([faces[:, 1], faces[:, 2]])
    graph = sp.coo_matrix((np.ones(rows.size), (rows, cols)), shape=(n_vert, n_vert))
    _, labels = connected_components(graph, directed=False)
    return int(np.unique(labels[faces[:, 0]]).size)


#: Aggressiveness values of fast-simplification tried in turn for one decimation stage.
DECIMATION_AGGRESSIVENESS = (7.0, 5.0, 3.0)
#: Face-count fractions tried in turn for one stage (of the stage's input).
DECIMATION_STAGES = (0.5, 0.75, 0.9)


def _same_topology(checks: MeshChecks, reference: MeshChecks) -> bool:
    return (
        checks.closed
        and checks.oriented
        and checks.vertex_manifold
        and checks.n_components == reference.n_components
        and checks.euler == reference.euler
    )


def decimate(
    vertices: np.ndarray, faces: np.ndarray, target_faces: int
) -> tuple[np.ndarray, np.ndarray]:
    """Reduce a closed mesh towards ``target_faces`` faces without changing its topology.

    Quadric edge collapse (fast-simplification) knows nothing of topology: at a thin part it
    can join two sheets into non-manifold edges or close a handle. The reduction is therefore
    done in stages (at most halving the faces per stage), each checked with
    :func:`check_mesh`: closed, oriented, vertex-manifold, and the same number of pieces
    and Euler characteristic (genus) as the input. A stage that fails is re-run more gently
    (:data:`DECIMATION_STAGES`, :data:`DECIMATION_AGGRESSIVENESS`); when no gentler stage
    passes either, the last valid mesh is returned, so the result is always valid and may
    keep more faces than asked.

    Parameters
    ----------
    vertices : (N, 3) array of float
    faces : (M, 3) array of int
        Closed, oriented mesh.
    target_faces : int

    Returns
    -------
    vertices, faces : arrays
        The reduced mesh (unused vertices removed).
    """
    import fast_simplification

    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    reference = check_mesh(vertices, faces)
    while faces.shape[0] > target_faces:
        n = faces.shape[0]
        accepted = None
        for fraction in DECIMATION_STAGES:
            stage_target = max(int(target_faces), int(fraction * n))
            if stage_target >= n:
                break
            for agg in DECIMATION_AGGRESSIVENESS:
                v, f = fast_simplification.simplify(
                    vertices, faces.astype(np.int32), target_count=stage_target, agg=agg
                )
                v, f = remove_unused_vertices(np.asarray(v, np.float64), np.asarray(f, np.int64))
                if f.shape[0] >= n or f.shape[0] > 1.05 * stage_target:
                    continue  # this aggressiveness stops early
                if _same_topology(check_mesh(v, f), reference):
                    accepted = (v, f)
                    break
            if accepted is not None:
                break
        if accepted is None:
            break
        vertices, faces = accepted
    return vertices, faces


def _crop_with_margin(
    mask: np.ndarray, margin: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Return the bounding box of ``mask`` grown by ``margin`` (zero padded) and its start."""
    nz = np.nonzero(mask.any(axis=(1, 2)))[0], np.nonzero(mask.any(axis=(0, 2)))[0], np.nonzero(
        mask.any(axis=(0, 1))
    )[0]
    lo = np.array([a[0] for a in nz]) - margin
    hi = np.array([a[-1] for a in nz]) + margin + 1
    shape = hi - lo
    out = np.zeros(tuple(shape), dtype=np.float64)
    src_lo = np.maximum(lo, 0)
    src_hi = np.minimum(hi, mask.shape)
    dst_lo = src_lo - lo
    dst_hi = dst_lo + (src_hi - src_lo)
    out[dst_lo[0]:dst_hi[0], dst_lo[1]:dst_hi[1], dst_lo[2]:dst_hi[2]] = mask[
        src_lo[0]:src_hi[0], src_lo[1]:src_hi[1], src_lo[2]:src_hi[2]
    ]
    return out, lo


def _upsample_linear(field: np.ndarray, factors: np.ndarray) -> np.ndarray:
    """Refine each axis by an integer factor with linear interpolation (samples kept)."""
    for axis, f in enumerate(factors):
        if f <= 1:
            continue
        n = field.shape[axis]
        pos = np.arange((n - 1) * f + 1) / f
        i0 = np.minimum(np.floor(pos).astype(np.int64), n - 2)
        t = pos - i0
        shape = [1, 1, 1]
        shape[axis] = t.size
        t = t.reshape(shape)
        field = np.take(field, i0, axis=axis) * (1 - t) + np.take(field, i0 + 1, axis=axis) * t
    return field


def _indicator_grid(
    mask: np.ndarray, affine: np.ndarray, margin_mm: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Crop and resample a mask's indicator near-isotropically.

    Returns the refined float64 indicator, its (4, 4) index-to-world affine and the original
    voxel spacing.
    """
    spacing = np.linalg.norm(affine[:3, :3], axis=0)
    margin = np.ceil(margin_mm / spacing).astype(np.int64) + 2
    crop, lo = _crop_with_margin(mask, margin)
    factors = _refine_factors(spacing)
    return _upsample_linear(crop, factors), _fine_affine(affine, lo, factors), spacing


def _check_mask(mask: np.ndarray, affine: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mask = np.asarray(mask)
    affine = np.asarray(affine, dtype=np.float64)
    if mask.ndim != 3:
        raise InputError(f"mask: must be 3D, got shape {mask.shape}")
    if affine.shape != (4, 4) or abs(np.linalg.det(affine[:3, :3])) < 1e-12:
        raise InputError("affine: must be an invertible (4, 4) matrix")
    mask = mask.astype(bool, copy=False)
    if not mask.any():
        raise InputError("mask: is empty (no voxel of the bone)")
    return mask, affine


def default_sigma_mm(spacing: np.ndarray) -> np.ndarray:
    """Return the default Gaussian standard deviation per index axis, mm."""
    spacing = np.asarray(spacing, float)
    return np.full(3, SIGMA_FRACTION * float(spacing.min()))


def _refine_factors(spacing: np.ndarray) -> np.ndarray:
    return np.maximum(1, np.ceil(spacing / spacing.min() - 1e-6)).astype(np.int64)


def _fine_affine(affine: np.ndarray, lo: np.ndarray, factors: np.ndarray) -> np.ndarray:
    fine_affine = affine @ np.diag([1 / factors[0], 1 / factors[1], 1 / factors[2], 1.0])
    fine_affine[:3, 3] = affine[:3, :3] @ lo + affine[:3, 3]
    return fine_affine


def shape_distance_grid(
    mask: np.ndarray, affine: np.ndarray, margin_mm: float
) -> tuple[np.ndarray, np.ndarray]:
    """Crop a mask and return its shape-interpolated signed distance on a near-isotropic grid.

    See step 2 of the module docstring. Returns the field (mm, negative inside) and its
    (4, 4) index-to-world affine.
    """
    spacing = np.linalg.norm(affine[:3, :3], axis=0)
    clamp = SDF_CLAMP_FACTOR * float(spacing.max())
    margin = np.ceil(margin_mm / spacing).astype(np.int64) + 2
    crop, lo = _crop_with_margin(mask, margin)
    inside = crop > 0.5
    sampling = spacing.copy()
    coarse = int(np.argmax(spacing))
    others = [a for a in range(3) if a != coarse]
    slicewise = bool(spacing[coarse] > SLICEWISE_RATIO * spacing[others].max())
    if slicewise:
        # Distances within each slice: a prohibitive step across slices.
        sampling[coarse] = 1e6 * float(spacing.max()) * max(crop.shape)
    d_in = ndi.distance_transform_edt(inside, sampling=sampling)
    d_out = ndi.distance_transform_edt(~inside, sampling=sampling)
    sdf = np.clip(np.where(inside, -d_in, d_out), -clamp, clamp)
    if slicewise:
        # A slice without the bone next to one with it: mirror the neighbour's distances,
        # so the end cap sits half-way between the slices, as the label's own boundary.
        sdf = np.moveaxis(sdf, coarse, 0)
        occupied = np.moveaxis(inside, coarse, 0).any(axis=(1, 2))
        capped = sdf.copy()
        for k in np.nonzero(~occupied)[0]:
            for nb in (k - 1, k + 1):
                if 0 <= nb < sdf.shape[0] and occupied[nb]:
                    capped[k] = np.minimum(capped[k], np.abs(sdf[nb]))
        sdf = np.moveaxis(capped, 0, coarse)
    factors = _refine_factors(spacing)
    return _upsample_linear(sdf, factors), _fine_affine(affine, lo, factors)


def mesh_from_mask(
    mask: np.ndarray,
    affine: np.ndarray,
    *,
    target_faces: int = DEFAULT_TARGET_FACES,
    smooth_sigma_mm: float | tuple[float, float, float] | None = None,
    taubin_iterations: int = TAUBIN_ITERATIONS,
    restore_volume: bool = True,
    method: str = "shape",
) -> tuple[np.ndarray, np.ndarray]:
    """Build a watertight surface mesh of a binary mask, in world mm.

    Parameters
    ----------
    mask : (I, J, K) array of bool
        The bone's voxels, ``mask[i, j, k]``.
    affine : (4, 4) array of float
        Index-to-world map of the mask's grid (any spacing, direction or flip).
    target_faces : int
        Face count after decimation (no decimation when the mesh is already smaller).
    smooth_sigma_mm : float or (3,) floats, optional
        Gaussian standard deviation per index axis in mm; default
        :func:`default_sigma_mm` of the voxel size.
    taubin_iterations : int
        Taubin smoothing iterations (0 turns it off).
    restore_volume : bool
        Apply the final common normal offset that restores the label's voxel volume.
    method : str
        ``"shape"`` (shape-based interpolation of a signed distance, the default) or
        ``"indicator"`` (linear interpolation of the 0/1 mask).

    Returns
    -------
    vertices : (N, 3) array of float64
        World mm (the affine's frame).
    faces : (M, 3) array of int64
        Counter-clockwise seen from outside (outward normals).

    Raises
    ------
    InputError
        Empty or non-3D mask, bad affine, a too small ``target_faces``, or a surface that
        fails the watertight / manifold checks.
    """
    vertices, faces, _ = mesh_from_mask_with_info(
        mask,
        affine,
        target_faces=target_faces,
        smooth_sigma_mm=smooth_sigma_mm,
        taubin_iterations=taubin_iterations,
        restore_volume=restore_volume,
        method=method,
    )
    return vertices, faces


def _smoothed_grid(mask: np.ndarray, affine: np.ndarray, sigma_mm: np.ndarray, method: str
                   ) -> tuple[np.ndarray, np.ndarray, float, str]:
    """Return the smoothed grid that marching cubes meshes, its affine, level and direction.

    ``shape``: the shape-based interpolated distance (inside negative); ``indicator``: the
    mask's indicator. Raises :class:`~fluorotrack.errors.InputError` when nothing is
    inside the level after smoothing.
    """
    margin_mm = 4.0 * float(sigma_mm.max())
    if method == "shape":
        fine, fine_affine = shape_distance_grid(mask, affine, margin_mm)
        # Inside is negative: level 0 (just off it, see ISO_LEVEL), outside values beyond.
        level, direction, cval = ISO_LEVEL - 0.5, "ascent", float(fine.max())
    else:
        fine, fine_affine, _ = _indicator_grid(mask, affine, margin_mm)
        level, direction, cval = ISO_LEVEL, "descent", 0.0
    fine_spacing = np.linalg.norm(fine_affine[:3, :3], axis=0)
    if np.any(sigma_mm > 0):
        fine = ndi.gaussian_filter(fine, sigma_mm / fine_spacing, mode="constant", cval=cval)
    inside_any = fine.min() < level if method == "shape" else fine.max() > level
    if not inside_any:
        raise InputError("mask: too thin to mesh after smoothing (no value inside the level)")
    return fine, fine_affine, level, direction


def _restore_volume(vertices: np.ndarray, faces: np.ndarray, mask: np.ndarray,
                    affine: np.ndarray) -> tuple[np.ndarray, float]:
    """Offset the surface along its normals to the mask's volume (two steps).

    Returns the moved vertices and the total offset, mm.
    """
    spacing = np.linalg.norm(affine[:3, :3], axis=0)
    offset_total = 0.0
    target = float(mask.sum()) * abs(float(np.linalg.det(affine[:3, :3])))
    # At most half the smallest voxel size per step: a few-voxel mask gives a tiny
    # surface whose volume cannot be restored by a small offset.
    limit = 0.5 * float(spacing.min())
    for _ in range(2):
        delta = (target - signed_volume(vertices, faces)) / surface_area(vertices, faces)
        delta = float(np.clip(delta, -limit, limit))
        vertices = vertices + delta * vertex_normals(vertices, faces)
        offset_total += delta
    return vertices, offset_total


def _require_watertight(vertices: np.ndarray, faces: np.ndarray) -> None:
    """Raise :class:`~fluorotrack.errors.InputError` unless the mesh is closed and manifold."""
    checks = check_mesh(vertices, faces)
    problems = []
    if not checks.closed:
        problems.append("open edges or edges shared by more than two faces")
    if not checks.oriented:
        problems.append("inconsistent face orientation")
    if not checks.vertex_manifold:
        problems.append("pinched (non-manifold) vertices")
    if checks.volume <= 0:
        problems.append("non-positive enclosed volume")
    if problems:
        raise InputError(
            "mask: the surface mesh is not watertight ("
            + "; ".join(problems)
            + "); try a larger target_faces or a smaller smooth_sigma_mm"
        )


def mesh_from_mask_with_info(
    mask: np.ndarray,
    affine: np.ndarray,
    *,
    target_faces: int = DEFAULT_TARGET_FACES,
    smooth_sigma_mm: float | tuple[float, float, float] | None = None,
    taubin_iterations: int = TAUBIN_ITERATIONS,
    restore_volume: bool = True,
    method: str = "shape",
) -> tuple[np.ndarray, np.ndarray, dict[str, float | int]]:
    """Do :func:`mesh_from_mask` and also return a record of the steps.

    Returns
    -------
    vertices, faces : arrays
        As :func:`mesh_from_mask`.
    info : dict
        ``sigma_mm`` (3 floats), ``faces_marching_cubes``, ``faces``,
        ``dropped_components`` (small separate surfaces discarded), ``volume_offset_mm``
        (the common normal offset applied by the volume restoration).
    """
    import trimesh
    from skimage.measure import marching_cubes

    mask, affine = _check_mask(mask, affine)
    if int(target_faces) < 100:
        raise InputError(f"target_faces: must be at least 100, got {target_faces}")
    spacing = np.linalg.norm(affine[:3, :3], axis=0)
    if smooth_sigma_mm is None:
        sigma_mm = default_sigma_mm(spacing)
    else:
        sigma_mm = np.broadcast_to(np.asarray(smooth_sigma_mm, dtype=np.float64), (3,)).copy()
        if np.any(sigma_mm < 0):
            raise InputError(f"smooth_sigma_mm: must be >= 0, got {smooth_sigma_mm}")
    if method not in METHODS:
        raise InputError(f"method: unknown {method!r} (use {', '.join(METHODS)})")
    fine, fine_affine, level, direction = _smoothed_grid(mask, affine, sigma_mm, method)
    # A sample exactly at the level makes marching cubes emit degenerate, unclosed pieces;
    # the level is offset by 1e-9 (a shift of the surface by ~1e-9 voxel or mm).
    verts_idx, faces, _, _ = marching_cubes(
        fine, level=level, gradient_direction=direction, allow_degenerate=False
    )
    vertices = verts_idx.astype(np.float64) @ fine_affine[:3, :3].T + fine_affine[:3, 3]
    faces = faces.astype(np.int64)
    n_mc_faces = int(faces.shape[0])
    n_pieces_dropped = count_surfaces(faces) - 1
    vertices, faces = largest_component(vertices, faces)
    if signed_volume(vertices, faces) < 0:
        faces = faces[:, ::-1].copy()
    if taubin_iterations > 0:
        tm = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
        trimesh.smoothing.filter_taubin(
            tm, lamb=TAUBIN_LAMBDA, nu=TAUBIN_MU, iterations=int(taubin_iterations)
        )
        vertices = np.array(tm.vertices, dtype=np.float64)
    if faces.shape[0] > target_faces:
        vertices, faces = decimate(vertices, faces, int(target_faces))
    offset_total = 0.0
    if restore_volume:
        vertices, offset_total = _restore_volume(vertices, faces, mask, affine)
    _require_watertight(vertices, faces)
    info: dict[str, float | int] = {
        "sigma_mm": [float(s) for s in sigma_mm],  # type: ignore[dict-item]
        "faces_marching_cubes": n_mc_faces,
        "faces": int(faces.shape[0]),
        "dropped_components": n_pieces_dropped,
        "volume_offset_mm": float(offset_total),
    }
    return np.ascontiguousarray(vertices), np.ascontiguousarray(faces), info


def label_boundary_mesh(mask: np.ndarray, affine: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the label's reference boundary as a fine triangle mesh, in world mm.

    The boundary is the 0.5 iso-surface of the mask's unsmoothed indicator, trilinearly
    interpolated between voxel centres. It is extracted by marching cubes on the indicator
    refined near-isotropically by linear interpolation (which samples the trilinear
    interpolant exactly), so on thick slices it keeps the terraces of the data.
    """
    from skimage.measure import marching_cubes

    mask, affine = _check_mask(mask, affine)
    fine, fine_affine, _ = _indicator_grid(mask, affine, margin_mm=0.0)
    # Samples half-way between voxel centres are exactly 0.5: ISO_LEVEL avoids the
    # degenerate triangles they would give.
    verts_idx, faces, _, _ = marching_cubes(fine, level=ISO_LEVEL, allow_degenerate=False)
    vertices = verts_idx.astype(np.float64) @ fine_affine[:3, :3].T + fine_affine[:3, 3]
    faces = faces.astype(np.int64)
    tri = vertices[faces]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    return vertices, faces[area2 > 1e-12]


def boundary_distances(
    vertices: np.ndarray, faces: np.ndarray, mask: np.ndarray, affine: np.ndarray
) -> np.ndarray:
    """Return each mesh vertex's distance to the label boundary, mm, (N,).

    See :func:`label_boundary_mesh` for the boundary's definition; the distance is to the
    nearest point of its triangles (``trimesh.proximity.closest_point``).
    """
    import trimesh

    ref_v, ref_f = label_boundary_mesh(mask, affine)
    ref = trimesh.Trimesh(vertices=ref_v, faces=ref_f, process=False)
    _, distance, _ = trimesh.proximity.closest_point(ref, np.asarray(vertices, dtype=np.float64))
    return np.asarray(distance, dtype=np.float64)


def mesh_quality(
    vertices: np.ndarray, faces: np.ndarray, mask: np.ndarray, affine: np.ndarray
) -> dict[str, float | int | bool]:
    """Measure a bone mesh against the mask it represents.

    Parameters
    ----------
    vertices : (N, 3) array of float
        World mm.
    faces : (M, 3) array of int
    mask : (I, J, K) array of bool
        The bone's label.
    affine : (4, 4) array of float
        Index-to-world map of the mask.

    Returns
    -------
    dict
        ``n_vertices``, ``n_faces``; ``watertight`` (closed, oriented, vertex-manifold,
        positive volume), ``n_components``, ``euler``; ``volume_mm3`` (mesh),
        ``label_volume_mm3`` (voxel count x voxel volume), ``volume_ratio`` (their ratio);
        ``mean_boundary_distance_mm``, ``p95_boundary_distance_mm``,
        ``max_boundary_distance_mm``: distances from the mesh vertices to the label
        boundary, the 0.5 iso-surface of the trilinearly interpolated unsmoothed indicator
        (:func:`label_boundary_mesh`); ``in_plane_voxel_mm`` (the smaller of the first two
        voxel sizes), the scale of the distance bound.
    """
    mask, affine = _check_mask(mask, affine)
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    checks = check_mesh(vertices, faces)
    label_volume = float(mask.sum()) * abs(float(np.linalg.det(affine[:3, :3])))
    distance = boundary_distances(vertices, faces, mask, affine)
    spacing = np.linalg.norm(affine[:3, :3], axis=0)
    return {
        "n_vertices": int(vertices.shape[0]),
        "n_faces": int(faces.shape[0]),
        "watertight": bool(checks.watertight),
        "n_components": checks.n_components,
        "euler": checks.euler,
        "volume_mm3": checks.volume,
        "label_volume_mm3": label_volume,
        "volume_ratio": checks.volume / label_volume,
        "mean_boundary_distance_mm": float(distance.mean()),
        "p95_boundary_distance_mm": float(np.percentile(distance, 95)),
        "max_boundary_distance_mm": float(distance.max()),
        "in_plane_voxel_mm": float(min(spacing[0], spacing[1])),
    }
