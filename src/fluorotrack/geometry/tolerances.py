"""The numerical tolerances of the package, in one place.

Every reader that accepts a rigid transform (``trial.toml`` poses, ``poses.csv`` rows, frame
files, MayaCam rotations, calibration placements) checks it with
:func:`fluorotrack.geometry.transforms.rigidity_problem` and these bounds, so a pose accepted
in one file is accepted in every other.
"""

from __future__ import annotations

#: Largest ``max |R^T R - I|`` of the rotation block of an accepted rigid transform: loose
#: enough for matrices written with 6 significant digits by other programs, tight enough to
#: reject any scale or shear that matters (1e-4 is a 0.01 % scale).
ROTATION_TOLERANCE = 1e-4

#: Largest deviation of the last row of a 4x4 rigid transform from ``[0, 0, 0, 1]``.
LAST_ROW_TOLERANCE = 1e-9
