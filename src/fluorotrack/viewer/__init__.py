"""``fluorotrack view``: a review-and-correct viewer of a trial and its result, in the browser.

A layer above ``pipeline`` (it runs registration and tracking through
:mod:`.compute`) and below ``cli``:

- :mod:`.result`   the result folder as the viewer edits it: ``poses.csv`` rows replaced by
  corrections, the rows they replace kept in ``poses.replaced.csv``;
- :mod:`.frames`   frames windowed to 8 bits and encoded as JPEG, cached and prefetched;
- :mod:`.compute`  "register from here" and "track from here" (the only module that calls
  the registration and tracking layers);
- :mod:`.jobs`     one background worker for those runs, with progress and cancellation;
- :mod:`.session`  the state of one viewed trial: poses, contours, nudges, plots' series,
  landmark picks (written with :mod:`fluorotrack.io.picks`);
- :mod:`.server`   the Starlette application and :func:`~.server.serve` (uvicorn);
- ``static/``      the page: plain JavaScript, no build step.

See ``docs/viewer.md``.
"""
