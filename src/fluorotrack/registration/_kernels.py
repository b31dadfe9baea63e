"""Numba kernels of the registration (loops only; wrappers in the documented modules)."""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def _find(parent: np.ndarray, a: int) -> int:
    root = a
    while parent[root] != root:
        root = parent[root]
    while parent[a] != root:
        nxt = parent[a]
        parent[a] = root
        a = nxt
    return root


@numba.njit(cache=True)
def chain_lengths(edges: np.ndarray, n_nodes: int, lengths: np.ndarray) -> np.ndarray:
    """Total length of the connected chain each edge belongs to.

    Parameters
    ----------
    edges : (K, 2) array of int64
        Node indices (0 .. n_nodes - 1) of each edge.
    n_nodes : int
        Number of nodes.
    lengths : (K,) array of float64
        Length of each edge.

    Returns
    -------
    (K,) array of float64
        For every edge, the summed length of all edges connected to it through shared
        nodes (its own included).
    """
    parent = np.arange(n_nodes)
    for e in range(edges.shape[0]):
        ra = _find(parent, edges[e, 0])
        rb = _find(parent, edges[e, 1])
        if ra != rb:
            parent[rb] = ra
    total = np.zeros(n_nodes)
    roots = np.empty(edges.shape[0], dtype=np.int64)
    for e in range(edges.shape[0]):
        r = _find(parent, edges[e, 0])
        roots[e] = r
        total[r] += lengths[e]
    out = np.empty(edges.shape[0])
    for e in range(edges.shape[0]):
        out[e] = total[roots[e]]
    return out
