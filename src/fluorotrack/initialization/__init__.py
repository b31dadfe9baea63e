"""Automatic initialisation: a bone group's pose found without a hand-placed start.

- :mod:`~fluorotrack.initialization.coarse`: coarse views and gradient correlation of a group.
- :mod:`~fluorotrack.initialization.search`: ``InitOptions``, ``BoneGroup``, the orientation
  scan and candidate refinement.
- :mod:`~fluorotrack.initialization.find`: ``find_poses`` (search or picks, then the
  registration), ``pose_from_picks``.

See ``docs/initialization.md``.
"""
