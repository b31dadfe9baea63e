"""The exposed field of a radiograph: the image intensifier's circle, not its dark surround.

An image-intensifier frame shows the body inside a (roughly) circular field; outside it the
detector saw nothing and the frame holds a constant fill, usually 0 (raw frames and the
undistorted frames XMALab writes, whose circle the undistortion also bends). Within a few
per cent of the radius of the field's edge the brightness falls steeply to that fill
(vignetting, the intensifier's edge). Both are the strongest "structures" of such a frame,
far stronger than a bone's edges, and have nothing to do with the bones: a similarity
measured over them is dominated by them (a bone's truncated end or its shaft edge is pulled
onto the field edge). :func:`exposed_field` finds the pixels worth comparing.

Rule: the *surround* is every pixel at or below ``dark_fraction`` of the frame's full scale
that is connected (8-neighbours) to the image border; the frame has a surround only when it
covers at least ``min_surround`` of the image (an intensifier's corners are about 21 % of a
square frame; a dark bone or a clipped background of a flat-panel frame does not reach the
border in such an amount). The field is the rest, eroded by ``margin_frac`` of the frame's
larger side (the vignetting band). Frames with no surround have no mask (``None``): every
pixel counts, as before.
"""

from __future__ import annotations

import cv2
import numpy as np

#: Level (fraction of the full scale) at or below which a border pixel is the surround.
DARK_FRACTION = 0.02
#: Smallest share of the image the surround must cover to count as one.
MIN_SURROUND = 0.05
#: Band at the field's edge left out, as a fraction of the frame's larger side.
MARGIN_FRACTION = 0.02


def exposed_field(
    image: np.ndarray,
    *,
    full_scale: float | None = None,
    dark_fraction: float = DARK_FRACTION,
    min_surround: float = MIN_SURROUND,
    margin_frac: float = MARGIN_FRACTION,
) -> np.ndarray | None:
    """Return the mask of a frame's exposed field, or None when it has no dark surround.

    Parameters
    ----------
    image : (H, W) array
        A raw frame (any numeric type).
    full_scale : float, optional
        The frame's full scale (default: its integer type's maximum, else its maximum).
    dark_fraction : float, optional
        Surround level as a fraction of the full scale.
    min_surround : float, optional
        Smallest fraction of the image the border-connected dark region must cover.
    margin_frac : float, optional
        Erosion of the field, as a fraction of ``max(H, W)``.

    Returns
    -------
    (H, W) bool array or None
        True where the pixel lies inside the field and at least the margin from its edge.
    """
    image = np.asarray(image)
    if image.ndim != 2 or image.size == 0:
        return None
    if full_scale is None:
        full_scale = (float(np.iinfo(image.dtype).max) if np.issubdtype(image.dtype, np.integer)
                      else float(np.nanmax(image)))
    dark = (np.nan_to_num(image.astype(np.float32), nan=0.0)
            <= dark_fraction * full_scale).astype(np.uint8)
    n, labels = cv2.connectedComponents(dark, connectivity=8)
    if n <= 1:
        return None
    border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    border = border[border > 0]
    is_surround = np.zeros(n, dtype=bool)
    is_surround[border] = True
    surround = is_surround[labels]
    if surround.mean() < min_surround:
        return None
    inside = (~surround).astype(np.uint8)
    margin = margin_frac * max(image.shape)
    distance = cv2.distanceTransform(inside, cv2.DIST_L2, 5)
    return distance > margin
