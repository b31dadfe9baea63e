"""The pipeline layer: typed functions that run one whole step on files.

Each function takes paths and an options object and returns a result object (with
``to_json()`` for the command line's ``--json``); none parses arguments or prints. The command
line (:mod:`fluorotrack.cli`), the demo and any program call these, never each other's
internals. The layer sits above every algorithm layer and below :mod:`fluorotrack.cli`
(the declared order is in ``docs/architecture.md``).
"""
