"""Topology and size of triangle meshes: closed, oriented, manifold, volume, area."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components


@dataclass(frozen=True)
class MeshChecks:
    """Topology of a triangle mesh.

    Attributes
    ----------
    closed : bool
        Every edge is used by exactly two faces.
    oriented : bool
        Every interior edge is traversed in opposite directions by its two faces.
    vertex_manifold : bool
        The faces around every vertex form a single fan (no pinched vertices).
    n_components : int
        Connected pieces (by shared edges).
    volume : float
        Signed enclosed volume (mm^3); positive for outward normals.
    euler : int
        Euler characteristic V - E + F (2 for a closed surface of genus 0 per piece).
    """

    closed: bool
    oriented: bool
    vertex_manifold: bool
    n_components: int
    volume: float
    euler: int

    @property
    def watertight(self) -> bool:
        """Closed, consistently oriented, vertex-manifold and enclosing a positive volume."""
        return self.closed and self.oriented and self.vertex_manifold and self.volume > 0


def signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Return the signed volume enclosed by a closed triangle mesh (divergence theorem)."""
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)


def surface_area(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Return the total area of a triangle mesh, mm^2."""
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    return float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]),
                                      axis=1).sum())


def check_mesh(vertices: np.ndarray, faces: np.ndarray) -> MeshChecks:
    """Check that a triangle mesh is a closed, oriented 2-manifold.

    Parameters
    ----------
    vertices : (N, 3) array of float
    faces : (M, 3) array of int

    Returns
    -------
    MeshChecks
    """
    faces = np.asarray(faces, dtype=np.int64)
    n_faces = faces.shape[0]
    n_vert = int(faces.max()) + 1 if faces.size else 0
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    # Edges as single int64 keys (fast 1D unique).
    lo_hi = np.sort(directed, axis=1)
    _, inverse, counts = np.unique(
        lo_hi[:, 0] * n_vert + lo_hi[:, 1], return_inverse=True, return_counts=True
    )
    inverse = inverse.ravel()
    closed = bool(np.all(counts == 2))
    # Oriented: each directed edge appears once (its twin runs the other way).
    _, dcounts = np.unique(directed[:, 0] * n_vert + directed[:, 1], return_counts=True)
    oriented = bool(np.all(dcounts == 1))
    # Face connectivity through shared edges.
    owner = np.tile(np.arange(n_faces), 3)
    order = np.argsort(inverse, kind="stable")
    inv_sorted, own_sorted = inverse[order], owner[order]
    same = inv_sorted[1:] == inv_sorted[:-1]
    a, b = own_sorted[:-1][same], own_sorted[1:][same]
    graph = sp.coo_matrix((np.ones(a.size), (a, b)), shape=(n_faces, n_faces))
    n_components, _ = connected_components(graph, directed=False)
    # Vertex fans: nodes are (vertex, neighbour) pairs; in face (a, b, c) the corner at a
    # joins the pairs (a, b) and (a, c). One connected component per fan.
    corners = np.concatenate([faces, faces[:, [1, 2, 0]], faces[:, [2, 0, 1]]])
    pair_keys = np.concatenate(
        [corners[:, 0] * n_vert + corners[:, 1], corners[:, 0] * n_vert + corners[:, 2]]
    )
    uniq_pairs, pair_idx = np.unique(pair_keys, return_inverse=True)
    pair_idx = pair_idx.ravel()
    n_corner = corners.shape[0]
    link = sp.coo_matrix(
        (np.ones(n_corner), (pair_idx[:n_corner], pair_idx[n_corner:])),
        shape=(uniq_pairs.size, uniq_pairs.size),
    )
    n_fans, _ = connected_components(link, directed=False)
    n_used = np.unique(faces).size
    vertex_manifold = bool(n_fans == n_used)
    n_edges = counts.size
    return MeshChecks(
        closed=closed,
        oriented=oriented,
        vertex_manifold=vertex_manifold,
        n_components=int(n_components),
        volume=signed_volume(vertices, faces),
        euler=int(n_used - n_edges + n_faces),
    )
