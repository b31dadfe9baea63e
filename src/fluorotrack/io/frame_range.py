"""The one parser of ``--frames`` ranges, shared by ``register``, ``track`` and the pipeline.

Syntax (Python slice rules on the frame indices ``0 .. n-1``, step 1):

- ``None``: every frame;
- ``K``: the one frame ``K`` (``0 <= K < n``);
- ``A:B``: frames ``A`` to ``B - 1``; ``A`` or ``B`` may be left out (``:B``, ``A:``), and
  negative values count from the end as in Python: ``-3:`` is the last three frames, ``:-1``
  all but the last. ``B`` past the end is cut to the end.

A range that selects no frame, a frame outside the trial or text of another form is an
:class:`~fluorotrack.errors.InputError` naming ``--frames``.
"""

from __future__ import annotations

from fluorotrack.errors import InputError


def parse_frame_range(text: str | None, n_frames: int) -> range:
    """Return the frames that ``text`` selects in a trial of ``n_frames`` frames.

    Parameters
    ----------
    text : str or None
        ``"K"``, ``"A:B"``, ``"A:"``, ``":B"`` (negative values from the end), or None for all.
    n_frames : int
        Frames in the trial.

    Returns
    -------
    range
        Increasing, step 1, not empty.

    Raises
    ------
    InputError
        When the text is malformed or selects no frame.
    """
    if text is None:
        frames = range(n_frames)
    else:
        try:
            if ":" in text:
                parts = text.split(":")
                if len(parts) != 2:
                    raise ValueError
                start = int(parts[0]) if parts[0].strip() else 0
                stop = int(parts[1]) if parts[1].strip() else n_frames
                frames = range(n_frames)[slice(start, stop)]
            else:
                k = int(text)
                if not 0 <= k < n_frames:
                    raise InputError(f"--frames: frame {k} is outside 0..{n_frames - 1}")
                frames = range(k, k + 1)
        except ValueError:
            raise InputError(f"--frames: expected A:B or K, got {text!r}") from None
    if not frames:
        raise InputError(f"--frames: {text!r} selects no frame of {n_frames}")
    return frames
