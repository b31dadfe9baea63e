"""File formats: trial.toml, poses.csv, XMALab, MayaCam, Autoscoper, images, meshes.

- :mod:`~fluorotrack.io.trial`: ``load_trial``, ``write_trial`` (``fluorotrack-trial/1``).
- :mod:`~fluorotrack.io.poses`: poses.csv (``fluorotrack-poses/1``), durable appender.
- :mod:`~fluorotrack.io.images`: lazy frame sources (folders, TIFF, DICOM, video), 16-bit TIFF.
- :mod:`~fluorotrack.io.meshes`: STL/PLY/OBJ meshes, ``.frame.json`` anatomical frames.
- :mod:`~fluorotrack.io.xmalab`: DLT CSV, rigid-body CSV, frame-specification CSV.
- :mod:`~fluorotrack.io.mayacam`: MayaCam 1.0 and 2.0 camera files.
- :mod:`~fluorotrack.io.autoscoper`: Autoscoper ``.tra`` pose files.

Layouts and conventions: ``docs/file-formats.md``, ``docs/trial-format.md``,
``docs/conventions.md``.
"""
