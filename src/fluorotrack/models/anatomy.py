"""Anatomical frames of bone models: principal axes of inertia or named landmarks.

Every frame is returned as ``tf_model_anat`` (4, 4): it maps anatomical-frame coordinates to
model (mesh) coordinates; its columns are the unit x, y, z axes (right-handed) and its
translation the origin, always the volumetric centroid of the closed mesh (as in Ito et al.
2015).

Inertia frame (:func:`inertia_frame`)
    The axes are the eigenvectors of the solid's inertia tensor about its centroid
    (uniform density inside the closed mesh). Which eigenvector becomes x, y or z, and its
    sign, follow one of two documented rules:

    * **with reference directions** (``reference``, columns = the wanted x, y, z directions
      in model coordinates): the eigenvectors are assigned to the reference axes by the
      permutation that maximises the summed ``|cos|`` of the pairs; each axis is signed to
      point along its reference; y is then recomputed as ``z x x`` so that the frame is
      right-handed. :data:`VERTEBRA_REFERENCE_LPS` gives x anterior, y left, z cranial for
      vertebrae in an LPS CT, which keeps the axes anatomically the same from T11 to L2
      whatever the order of their principal moments.
    * **without** (generic bones): x is the axis of the smallest moment (the long axis of
      the bone), z that of the largest; each of x and z points to the side of the
      model-frame axis it is most aligned with (a positive component on it), and
      y = z x x.

    When two principal moments are (nearly) equal the axes in their plane are not defined by
    the shape; the reference rule then still gives a definite, reproducible frame.

Landmark frame (:func:`landmark_frame`)
    From 3-4 named landmarks with a :class:`LandmarkRecipe`: a primary axis from one
    landmark (or the midpoint of several) to another, a secondary axis from a second pair,
    made orthogonal to the primary (Gram-Schmidt), the third axis completing a right-handed
    frame -- the construction of Gutekunst et al. 2013 (Ito et al. 2015, ref. 27) for tarsal
    bones. :data:`VERTEBRA_RECIPE` builds x from the spinous-process tip to the anterior
    midpoint of the vertebral body, y from the right to the left transverse-process tip,
    z = x x y (cranial).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from fluorotrack.errors import InputError

_AXES = "xyz"

#: Reference directions (columns x, y, z) of vertebral frames in an LPS CT: x anterior
#: (-y of LPS), y left (+x of LPS), z cranial (+z of LPS).
VERTEBRA_REFERENCE_LPS = np.array(
    [
        [0.0, 1.0, 0.0],
        [-1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0],
    ]
)


def _closed_mesh_arrays(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise InputError(f"mesh: vertices must be (N, 3), got {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.shape[0] < 4:
        raise InputError(f"mesh: faces must be (M, 3) with M >= 4, got {faces.shape}")
    return vertices, faces


def mass_properties(
    vertices: np.ndarray, faces: np.ndarray
) -> tuple[float, np.ndarray, np.ndarray]:
    """Return the volume, centroid and inertia tensor of the solid bounded by a closed mesh.

    Parameters
    ----------
    vertices : (N, 3) array of float
    faces : (M, 3) array of int
        Closed mesh, outward normals.

    Returns
    -------
    volume : float
        mm^3 (positive for outward normals).
    centroid : (3,) array of float
        Volumetric centroid, mm.
    inertia : (3, 3) array of float
        Inertia tensor about the centroid for unit density, mm^5.

    Raises
    ------
    InputError
        Non-positive enclosed volume (an open or inside-out mesh).
    """
    import trimesh

    vertices, faces = _closed_mesh_arrays(vertices, faces)
    # Shift to the vertex mean first: the sums are then well conditioned.
    shift = vertices.mean(axis=0)
    props = trimesh.triangles.mass_properties(vertices[faces] - shift, density=1.0)
    volume = float(props["volume"])
    if not volume > 0:
        raise InputError(
            f"mesh: encloses a non-positive volume ({volume:.3g} mm^3); it must be closed with "
            "outward normals"
        )
    centroid = np.asarray(props["center_mass"], dtype=np.float64) + shift
    inertia = np.asarray(props["inertia"], dtype=np.float64)
    return volume, centroid, inertia


def mesh_centroid(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Return the volumetric centroid of a closed mesh, (3,) mm."""
    return mass_properties(vertices, faces)[1]


def principal_axes(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the principal moments (ascending) and axes (columns) of a closed mesh's solid."""
    _, _, inertia = mass_properties(vertices, faces)
    moments, axes = np.linalg.eigh(0.5 * (inertia + inertia.T))
    return moments, axes


def _frame(axes: np.ndarray, origin: np.ndarray) -> np.ndarray:
    tf = np.eye(4)
    tf[:3, :3] = axes
    tf[:3, 3] = origin
    return tf


def _orthonormal_xz(x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Right-handed axes from x and a z nearly orthogonal to it; y = z x x."""
    x = x / np.linalg.norm(x)
    z = z - np.dot(z, x) * x
    z = z / np.linalg.norm(z)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def inertia_frame(
    vertices: np.ndarray, faces: np.ndarray, *, reference: np.ndarray | None = None
) -> np.ndarray:
    """Return the principal-axes anatomical frame of a closed mesh.

    Parameters
    ----------
    vertices : (N, 3) array of float
        Model mm.
    faces : (M, 3) array of int
        Closed mesh, outward normals.
    reference : (3, 3) array of float, optional
        Columns: the wanted directions of x, y, z in model coordinates (need not be exact
        or orthonormal). See the module docstring for the rule with and without it.

    Returns
    -------
    (4, 4) array of float
        ``tf_model_anat``, origin at the volumetric centroid.
    """
    _, centroid, inertia = mass_properties(vertices, faces)
    moments, axes = np.linalg.eigh(0.5 * (inertia + inertia.T))
    if reference is None:
        x, z = axes[:, 0].copy(), axes[:, 2].copy()
        for v in (x, z):
            k = int(np.argmax(np.abs(v)))
            if v[k] < 0:
                v *= -1.0
        return _frame(_orthonormal_xz(x, z), centroid)
    ref = np.asarray(reference, dtype=np.float64)
    if ref.shape != (3, 3) or np.any(np.linalg.norm(ref, axis=0) == 0):
        raise InputError("reference: must be (3, 3) with non-zero columns (x, y, z)")
    ref = ref / np.linalg.norm(ref, axis=0)
    cos = np.abs(axes.T @ ref)  # [eigenvector, reference axis]
    best = max(itertools.permutations(range(3)), key=lambda p: sum(cos[p[a], a] for a in range(3)))
    chosen = axes[:, list(best)].copy()
    for a in range(3):
        if np.dot(chosen[:, a], ref[:, a]) < 0:
            chosen[:, a] *= -1.0
    return _frame(_orthonormal_xz(chosen[:, 0], chosen[:, 2]), centroid)


@dataclass(frozen=True)
class LandmarkRecipe:
    """How to build an anatomical frame from named landmarks.

    Each ``*_from`` / ``*_to`` is a landmark name or a tuple of names (their midpoint).

    Attributes
    ----------
    name : str
        Recipe name (stored in the frame file).
    primary : str
        Axis ("x", "y" or "z") that runs exactly from ``primary_from`` to ``primary_to``.
    primary_from, primary_to : str or tuple of str
    secondary : str
        A second axis: the direction ``secondary_from -> secondary_to`` made orthogonal to
        the primary axis. The remaining axis completes a right-handed frame.
    secondary_from, secondary_to : str or tuple of str
    """

    name: str
    primary: str
    primary_from: str | tuple[str, ...]
    primary_to: str | tuple[str, ...]
    secondary: str
    secondary_from: str | tuple[str, ...]
    secondary_to: str | tuple[str, ...]

    def landmark_names(self) -> list[str]:
        """Return the landmark names the recipe needs, in first-use order."""
        names: list[str] = []
        for item in (self.primary_from, self.primary_to, self.secondary_from, self.secondary_to):
            for n in (item,) if isinstance(item, str) else item:
                if n not in names:
                    names.append(n)
        return names


#: Vertebra: x from the spinous-process tip to the anterior midpoint of the body (anterior),
#: y from the right to the left transverse-process tip (left), z = x x y (cranial).
VERTEBRA_RECIPE = LandmarkRecipe(
    name="vertebra",
    primary="x",
    primary_from="spinous_tip",
    primary_to="body_anterior",
    secondary="y",
    secondary_from="transverse_right",
    secondary_to="transverse_left",
)

#: Recipes known by name (the ``recipe`` key of landmark files).
RECIPES: dict[str, LandmarkRecipe] = {VERTEBRA_RECIPE.name: VERTEBRA_RECIPE}


def _point(landmarks: Mapping[str, np.ndarray], item: str | Sequence[str]) -> np.ndarray:
    names = (item,) if isinstance(item, str) else tuple(item)
    pts = []
    for n in names:
        if n not in landmarks:
            raise InputError(f"landmarks: {n}: missing (have {', '.join(sorted(landmarks))})")
        p = np.asarray(landmarks[n], dtype=np.float64).reshape(-1)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise InputError(f"landmarks: {n}: must be a finite [x, y, z]")
        pts.append(p)
    return np.mean(pts, axis=0)


def landmark_frame(
    landmarks: Mapping[str, np.ndarray],
    recipe: LandmarkRecipe | str,
    centroid: np.ndarray,
) -> np.ndarray:
    """Return an anatomical frame built from named landmarks.

    Parameters
    ----------
    landmarks : mapping of str to (3,) array
        Landmark positions in model mm.
    recipe : LandmarkRecipe or str
        The construction, or the name of one in :data:`RECIPES`.
    centroid : (3,) array of float
        The origin (the mesh centroid, :func:`mesh_centroid`).

    Returns
    -------
    (4, 4) array of float
        ``tf_model_anat``.

    Raises
    ------
    InputError
        Unknown recipe, missing landmark, coincident landmarks or parallel axes.
    """
    if isinstance(recipe, str):
        if recipe not in RECIPES:
            raise InputError(f"recipe: unknown {recipe!r} (known: {', '.join(RECIPES)})")
        recipe = RECIPES[recipe]
    if (
        recipe.primary not in _AXES
        or recipe.secondary not in _AXES
        or recipe.primary == recipe.secondary
    ):
        raise InputError(
            f"recipe {recipe.name}: primary and secondary must be two different axes of x, y, z"
        )
    a = _point(landmarks, recipe.primary_to) - _point(landmarks, recipe.primary_from)
    b = _point(landmarks, recipe.secondary_to) - _point(landmarks, recipe.secondary_from)
    na = np.linalg.norm(a)
    if na < 1e-6:
        raise InputError(f"landmarks: recipe {recipe.name}: primary landmarks coincide")
    a = a / na
    b = b - np.dot(b, a) * a
    nb = np.linalg.norm(b)
    if nb < 1e-6 * max(1.0, float(np.linalg.norm(b + np.dot(b, a) * a))):
        raise InputError(
            f"landmarks: recipe {recipe.name}: secondary direction is parallel to the primary"
        )
    b = b / nb
    i, j = _AXES.index(recipe.primary), _AXES.index(recipe.secondary)
    k = 3 - i - j
    axes = np.zeros((3, 3))
    axes[:, i] = a
    axes[:, j] = b
    # Right-handed: e_k = e_i x e_j when (i, j, k) is a cyclic order of (x, y, z).
    third = np.cross(a, b)
    axes[:, k] = third if (j - i) % 3 == 1 else -third
    centroid = np.asarray(centroid, dtype=np.float64).reshape(3)
    return _frame(axes, centroid)
