"""The bone model: a closed triangle mesh in model coordinates and its anatomical frame."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


def edge_face_adjacency(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the unique edges of a triangle mesh and the two faces beside each.

    Parameters
    ----------
    faces : (M, 3) array of int
        Vertex indices of each triangle.

    Returns
    -------
    edges : (E, 2) array of int
        Vertex indices of each unique edge, smaller index first.
    edge_faces : (E, 2) array of int
        The faces that share each edge; ``-1`` in the second column for a boundary edge.
        For an edge shared by more than two faces (non-manifold) the first two are kept.
    """
    faces = np.asarray(faces, dtype=np.int64)
    n_faces = faces.shape[0]
    half = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=0)
    owner = np.tile(np.arange(n_faces), 3)
    half_sorted = np.sort(half, axis=1)
    # One integer key per edge: a 1-D unique is ~10x faster than unique(axis=0).
    n_vertices = int(faces.max()) + 1 if faces.size else 1
    keys = half_sorted[:, 0] * n_vertices + half_sorted[:, 1]
    unique_keys, inverse = np.unique(keys, return_inverse=True)
    edges = np.stack([unique_keys // n_vertices, unique_keys % n_vertices], axis=1)
    inverse = inverse.ravel()
    order = np.argsort(inverse, kind="stable")
    inv_sorted = inverse[order]
    owners_sorted = owner[order]
    starts = np.searchsorted(inv_sorted, np.arange(edges.shape[0]), side="left")
    counts = np.bincount(inv_sorted, minlength=edges.shape[0])
    edge_faces = np.full((edges.shape[0], 2), -1, dtype=np.int64)
    edge_faces[:, 0] = owners_sorted[starts]
    two = counts >= 2
    edge_faces[two, 1] = owners_sorted[starts[two] + 1]
    return edges, edge_faces


@dataclass(eq=False)
class BoneModel:
    """A bone's surface model.

    Parameters
    ----------
    name : str
        Bone name as used in trials and pose files.
    vertices : (N, 3) array of float
        Vertex positions in model coordinates, mm.
    faces : (M, 3) array of int
        Triangles, counter-clockwise seen from outside (outward normals).
    tf_model_anat : (4, 4) array of float
        The anatomical frame in model coordinates; its origin is the mesh centroid.

    Attributes
    ----------
    edges, edge_faces : arrays
        Edge-face adjacency (see :func:`edge_face_adjacency`), computed once.
    extra : dict
        Per-model caches that higher layers attach (e.g. a signed distance field).
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    tf_model_anat: np.ndarray
    edges: np.ndarray = field(init=False, repr=False)
    edge_faces: np.ndarray = field(init=False, repr=False)
    extra: dict[str, Any] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64)
        self.tf_model_anat = np.asarray(self.tf_model_anat, dtype=np.float64)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise ValueError(f"bone {self.name}: vertices must be (N, 3)")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise ValueError(f"bone {self.name}: faces must be (M, 3)")
        if self.tf_model_anat.shape != (4, 4):
            raise ValueError(f"bone {self.name}: tf_model_anat must be (4, 4)")
        self.edges, self.edge_faces = edge_face_adjacency(self.faces)

    @classmethod
    def from_mesh(cls, name: str, vertices: np.ndarray, faces: np.ndarray,
                  tf_model_anat: np.ndarray | None = None) -> BoneModel:
        """Return the model of a mesh; without ``tf_model_anat``, its inertia frame.

        The frame is :func:`fluorotrack.models.anatomy.inertia_frame` of the mesh (principal
        axes, origin at the centroid) when none is given: the one place a model's frame is
        computed when a file does not state it.
        """
        if tf_model_anat is None:
            from fluorotrack.models.anatomy import inertia_frame

            tf_model_anat = inertia_frame(vertices, faces)
        return cls(name=name, vertices=vertices, faces=faces, tf_model_anat=tf_model_anat)

    @property
    def centroid(self) -> np.ndarray:
        """The origin of the anatomical frame (the mesh centroid), model mm."""
        return self.tf_model_anat[:3, 3].copy()

    @property
    def face_normals(self) -> np.ndarray:
        """Unit outward normals of the faces in model coordinates, (M, 3)."""
        tri = self.vertices[self.faces]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        return n / np.where(norm > 0, norm, 1.0)

    @property
    def is_closed(self) -> bool:
        """True when every edge is shared by exactly two faces."""
        return bool(np.all(self.edge_faces[:, 1] >= 0))
