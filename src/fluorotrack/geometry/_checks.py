"""Shape checks shared by the geometry modules (the public boundary checks its inputs once)."""

from __future__ import annotations

import numpy as np

from fluorotrack.errors import InputError


def _shape_text(shape: tuple[int, ...]) -> str:
    return "(" + ", ".join(str(s) for s in shape) + ")"


def as_array(
    value: object,
    name: str,
    trailing: tuple[int | None, ...],
    *,
    min_ndim: int | None = None,
    max_ndim: int | None = None,
    finite: bool = True,
) -> np.ndarray:
    """Return ``value`` as a float64 array whose last dimensions match ``trailing``.

    Parameters
    ----------
    value : array_like
        The input.
    name : str
        Name used in the error message (e.g. ``"points"``).
    trailing : tuple of int or None
        Required sizes of the last ``len(trailing)`` dimensions; ``None`` accepts any size.
    min_ndim, max_ndim : int, optional
        Bounds on the number of dimensions (default: exactly ``len(trailing)`` at least).
    finite : bool
        Reject NaN and infinite values.

    Returns
    -------
    ndarray of float64

    Raises
    ------
    InputError
        If the shape does not match or a value is not finite.
    """
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: not a numeric array ({exc})") from None
    lo = len(trailing) if min_ndim is None else min_ndim
    want = "(..., " + ", ".join("n" if t is None else str(t) for t in trailing) + ")"
    if max_ndim == len(trailing):
        want = "(" + ", ".join("N" if t is None else str(t) for t in trailing) + ")"
    if arr.ndim < lo or (max_ndim is not None and arr.ndim > max_ndim):
        raise InputError(f"{name}: expected shape {want}, got {_shape_text(arr.shape)}")
    tail = arr.shape[arr.ndim - len(trailing) :]
    for got, req in zip(tail, trailing, strict=True):
        if req is not None and got != req:
            raise InputError(f"{name}: expected shape {want}, got {_shape_text(arr.shape)}")
    if finite and not np.all(np.isfinite(arr)):
        raise InputError(f"{name}: contains NaN or infinite values")
    return arr
