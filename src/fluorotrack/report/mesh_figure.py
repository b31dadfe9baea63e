"""A picture of bone meshes in two views (what ``fluorotrack mesh`` writes as ``meshes.png``)."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from fluorotrack.errors import InputError

#: The two views of :func:`render_meshes_png`: (title, elevation, azimuth) in degrees for an
#: LPS world (z cranial up): seen from the front (camera at -y) and from the left (+x).
RENDER_VIEWS = (("anterior view", 0.0, -90.0), ("left lateral view", 0.0, 0.0))


def render_meshes_png(
    meshes: Mapping[str, tuple[np.ndarray, np.ndarray]],
    path: str | os.PathLike[str],
    *,
    views: Sequence[tuple[str, float, float]] = RENDER_VIEWS,
    title: str | None = None,
    dpi: int = 110,
) -> Path:
    """Draw bone meshes in two views (matplotlib 3D, Agg) and save a PNG.

    Faces are shaded by a headlight-style Lambert term so the surface shape reads; each bone
    has its own colour and a legend entry. Axes are equal in mm.

    Parameters
    ----------
    meshes : mapping of str to (vertices (N, 3), faces (M, 3))
        World mm.
    path : path-like
        Output PNG (folder created).
    views : sequence of (title, elevation, azimuth)
        Degrees, as ``Axes3D.view_init``.
    title : str, optional
        Figure title.
    dpi : int

    Returns
    -------
    Path
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    if not meshes:
        raise InputError("render: no meshes to draw")
    path = Path(path)
    allv = np.vstack([np.asarray(v, float) for v, _ in meshes.values()])
    lo, hi = allv.min(axis=0), allv.max(axis=0)
    centre, half = (lo + hi) / 2, float((hi - lo).max()) / 2 * 1.05
    palette = ["#d9a441", "#5f9ed1", "#c85a54", "#6fb07f", "#9b7fc7", "#d58cb5", "#8c8c8c"]
    fig = Figure(figsize=(5.2 * len(views), 5.6))
    handles = []
    for col, (view_title, elev, azim) in enumerate(views):
        ax = fig.add_subplot(1, len(views), col + 1, projection="3d")
        e, a = np.radians(elev), np.radians(azim)
        towards_viewer = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        light = towards_viewer + np.array([0.0, 0.0, 0.35])
        light /= np.linalg.norm(light)
        for n, (name, (v, f)) in enumerate(meshes.items()):
            tri = np.asarray(v, float)[np.asarray(f)]
            normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
            shade = 0.25 + 0.75 * np.clip(normal @ light, 0.0, 1.0)
            base = np.array(matplotlib.colors.to_rgb(palette[n % len(palette)]))
            colours = np.clip(shade[:, None] * base[None, :], 0, 1)
            poly = Poly3DCollection(tri, facecolors=colours, edgecolors="none")
            ax.add_collection3d(poly)
            if col == 0:
                handles.append(Line2D([], [], color=base, lw=6, label=name))
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_zlim(centre[2] - half, centre[2] + half)
        ax.set_proj_type("ortho")
        ax.set_box_aspect((1, 1, 1), zoom=1.25)
        ax.view_init(elev=elev, azim=azim)
        depth = int(np.argmax(np.abs(towards_viewer)))
        for axis_index, (axis, label) in enumerate(
            zip((ax.xaxis, ax.yaxis, ax.zaxis), ("x (L) mm", "y (P) mm", "z (S) mm"),
                strict=True)
        ):
            if axis_index == depth and abs(towards_viewer[depth]) > 0.9:
                axis.set_ticklabels([])  # seen end-on: its ticks would pile up
                axis.label.set_visible(False)
            else:
                axis.set_label_text(label)
        ax.set_title(view_title)
    fig.subplots_adjust(left=0.02, right=0.98, bottom=0.08, top=0.9, wspace=0.05)
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), frameon=False)
    if title:
        fig.suptitle(title)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path
