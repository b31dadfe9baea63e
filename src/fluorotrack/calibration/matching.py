"""Correspondence between detected beads and an object's known beads.

Two steps: :func:`snap_references` moves the user's reference clicks onto the detected bead
nearest to each (clicks are rough, detections sub-pixel); :func:`match_projected` pairs the
beads projected through a current estimate of ``P`` with detections one-to-one (Hungarian
assignment on pixel distance, gated).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

__all__ = ["match_projected", "min_spacing_px", "snap_references"]


def snap_references(clicks: np.ndarray, detections: np.ndarray, gate_px: float) -> np.ndarray:
    """Return the detection nearest to each click, or the click where none is within the gate.

    Parameters
    ----------
    clicks : (N, 2) array_like
        Reference clicks, pixels.
    detections : (K, 2) array_like
        Detected bead centres, pixels.
    gate_px : float
        Largest click-to-detection distance accepted.

    Returns
    -------
    (N, 2) ndarray
        Snapped positions. Two clicks never snap to the same detection: the nearer wins and
        the other keeps its click.
    """
    clicks = np.asarray(clicks, dtype=np.float64).reshape(-1, 2)
    det = np.asarray(detections, dtype=np.float64).reshape(-1, 2)
    out = clicks.copy()
    if len(det) == 0 or len(clicks) == 0:
        return out
    pairs = match_projected(clicks, det, gate_px)
    out[pairs[:, 0]] = det[pairs[:, 1]]
    return out


def match_projected(projected: np.ndarray, detections: np.ndarray, gate_px: float) -> np.ndarray:
    """Pair projected model beads with detections one-to-one within a gate.

    Parameters
    ----------
    projected : (M, 2) array_like
        Model beads projected through the current camera estimate, pixels (NaN rows skip).
    detections : (K, 2) array_like
        Detected bead centres, pixels.
    gate_px : float
        Largest distance of a pair.

    Returns
    -------
    (P, 2) ndarray of int
        ``(model index, detection index)`` of each pair, minimising the summed distance.
    """
    proj = np.asarray(projected, dtype=np.float64).reshape(-1, 2)
    det = np.asarray(detections, dtype=np.float64).reshape(-1, 2)
    ok = np.flatnonzero(np.all(np.isfinite(proj), axis=1))
    if len(ok) == 0 or len(det) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    tree = cKDTree(det)
    near = tree.query_ball_point(proj[ok], r=gate_px)
    cols = sorted({j for js in near for j in js})
    if not cols:
        return np.zeros((0, 2), dtype=np.int64)
    col_index = {j: c for c, j in enumerate(cols)}
    big = 1e6 * (1.0 + gate_px)
    cost = np.full((len(ok), len(cols)), big)
    for r, js in enumerate(near):
        for j in js:
            cost[r, col_index[j]] = np.hypot(*(proj[ok[r]] - det[j]))
    rows, cs = linear_sum_assignment(cost)
    keep = cost[rows, cs] <= gate_px
    model = ok[rows[keep]]
    found = np.asarray(cols)[cs[keep]]
    return np.column_stack([model, found]).astype(np.int64)


def min_spacing_px(uv: np.ndarray) -> float:
    """Return the smallest distance between two of the points (inf for fewer than two)."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    uv = uv[np.all(np.isfinite(uv), axis=1)]
    if len(uv) < 2:
        return float("inf")
    dist, _ = cKDTree(uv).query(uv, k=2)
    return float(dist[:, 1].min())
