"""The manifest of ``fluorotrack batch``: one CSV row per trial and command.

The file is CSV with a header line. Two columns are required:

``trial``
    The trial folder (or its ``trial.toml``), relative to the manifest's folder.
``command``
    ``track``, ``register`` or ``report``.

Further columns hold options of the row's command; an empty cell keeps the command's
default. :data:`OPTION_COLUMNS` lists the columns each command takes (the same options as
the single commands' flags; paths relative to the manifest's folder):

=============== ==================== ===================================================
column          commands             value
=============== ==================== ===================================================
frames          track, register      ``A:B`` frame range (as ``--frames``)
initial         track, register      a poses.csv of starting poses (``--initial``)
reverse         track                ``true``/``false`` (``--reverse``)
predictor       track                ``template``, ``velocity`` or ``previous``
similarity      register             ``paper``, ``gaussian``, ``gradient``, ``pathlength``, ``drr``
penalty         register             ``true``/``false`` (``false``: ``--no-penalty``)
result          report (required)    the result folder or poses.csv to report
truth           report               a truth poses.csv (``--truth``)
zero_frame      report               frame of zero joint angles (``--zero-frame``)
lowpass         report               low-pass cut-off in Hz (``--lowpass``)
overlay_every   report               overlay every N-th frame (``--overlay-every``)
gif             report               ``true``/``false`` (``--gif``)
=============== ==================== ===================================================

Results go to ``OUT/<trial folder name>/``, so two rows may not share a trial folder name.
A problem with the manifest itself (its header, a column, a value, a repeated name) stops
the batch before anything runs, with one line naming the manifest's line.
"""

from __future__ import annotations

import csv
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fluorotrack.errors import InputError

COMMANDS = ("track", "register", "report")

#: The option columns each command takes.
OPTION_COLUMNS: dict[str, tuple[str, ...]] = {
    "track": ("frames", "initial", "reverse", "predictor"),
    "register": ("frames", "initial", "similarity", "penalty"),
    "report": ("result", "truth", "zero_frame", "lowpass", "overlay_every", "gif"),
}

_CHOICES = {
    "predictor": ("template", "velocity", "previous"),
    "similarity": ("paper", "gaussian", "gradient", "pathlength", "drr"),
}
_PATHS = ("initial", "result", "truth")
_BOOLS = {"true": True, "yes": True, "1": True, "false": False, "no": False, "0": False}


@dataclass(frozen=True)
class BatchItem:
    """One row of a manifest.

    Attributes
    ----------
    name : str
        The trial folder's name: the row's output is ``OUT/<name>/``.
    trial : Path
        The trial folder or ``trial.toml`` (absolute).
    command : str
        ``track``, ``register`` or ``report``.
    options : TrackOptions, RegisterOptions or ReportOptions
        The command's options from the row.
    result : Path or None
        For ``report``: the result to report.
    line : int
        The row's line in the manifest.
    """

    name: str
    trial: Path
    command: str
    options: Any
    result: Path | None
    line: int


def trial_name(trial: Path) -> str:
    """Return a trial's folder name (``trial`` is the folder or its ``trial.toml``)."""
    return trial.parent.name if trial.suffix == ".toml" else trial.name


def _value(column: str, text: str, where: str) -> Any:
    if column in _PATHS or column == "frames":
        return text
    if column in _CHOICES:
        if text not in _CHOICES[column]:
            raise InputError(f"{where}: {column} {text!r} is not one of "
                             f"{', '.join(_CHOICES[column])}")
        return text
    if column in ("reverse", "penalty", "gif"):
        if text.lower() not in _BOOLS:
            raise InputError(f"{where}: {column} {text!r} is not true or false")
        return _BOOLS[text.lower()]
    try:
        number: int | float = float(text) if column == "lowpass" else int(text)
    except ValueError:
        raise InputError(f"{where}: {column} {text!r} is not a number") from None
    if column == "overlay_every" and number < 1:
        raise InputError(f"{where}: overlay_every must be at least 1")
    return number


def _options(command: str, values: dict[str, Any], base: Path, where: str) -> tuple[Any, Any]:
    """Return (options object, result path or None) of one row."""
    def path(key: str) -> Path | None:
        return (base / values[key]).resolve() if key in values else None

    if command == "track":
        from fluorotrack.pipeline.track import TrackOptions

        return TrackOptions(frames=values.get("frames"), reverse=values.get("reverse", False),
                            predictor=values.get("predictor"), initial=path("initial")), None
    if command == "register":
        from fluorotrack.pipeline.register import RegisterOptions

        return RegisterOptions(frames=values.get("frames"), initial=path("initial"),
                               similarity=values.get("similarity"),
                               use_penalty=values.get("penalty", True)), None
    from fluorotrack.pipeline.report import ReportOptions

    if "result" not in values:
        raise InputError(f"{where}: a report row needs a result (the column `result`)")
    return ReportOptions(truth=path("truth"), zero_frame=values.get("zero_frame"),
                         lowpass_hz=values.get("lowpass"), gif=values.get("gif", False),
                         overlay_every=values.get("overlay_every", 1)), path("result")


def read_manifest(path: str | os.PathLike[str]) -> list[BatchItem]:
    """Read a batch manifest (see the module's documentation).

    Parameters
    ----------
    path : path-like
        The manifest CSV.

    Returns
    -------
    list of BatchItem
        One per row, in file order.

    Raises
    ------
    InputError
        The file is missing or unreadable, its header lacks ``trial`` or ``command`` or has
        an unknown column, a value is not valid, a row gives an option its command does not
        take, or two rows share a trial folder name.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a folder; give the manifest CSV (trial,command,...)")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputError(f"{path}: no such manifest") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: unreadable ({exc})") from None
    try:
        rows = list(csv.reader(text.splitlines()))
    except csv.Error as exc:
        raise InputError(f"{path}: not a CSV file ({exc})") from None
    if not rows:
        raise InputError(f"{path}: empty; expected a header line trial,command[,options]")
    header = [h.strip() for h in rows[0]]
    known = {"trial", "command"} | {c for cols in OPTION_COLUMNS.values() for c in cols}
    for col in ("trial", "command"):
        if col not in header:
            raise InputError(f"{path}: line 1: no `{col}` column; the header must hold "
                             "trial,command and optional option columns")
    unknown = [h for h in header if h not in known]
    if unknown or len(set(header)) != len(header):
        what = f"unknown column(s) {', '.join(unknown)}" if unknown else "a repeated column"
        raise InputError(f"{path}: line 1: {what}; known: {', '.join(sorted(known))}")
    base = path.parent.resolve()
    items: list[BatchItem] = []
    seen: dict[str, int] = {}
    for number, row in enumerate(rows[1:], start=2):
        if not any(cell.strip() for cell in row):
            continue
        where = f"{path}: line {number}"
        if len(row) != len(header):
            raise InputError(f"{where}: {len(row)} cells, the header has {len(header)}")
        cells = {h: c.strip() for h, c in zip(header, row, strict=True)}
        command = cells.pop("command")
        if command not in COMMANDS:
            raise InputError(f"{where}: command {command!r} is not one of {', '.join(COMMANDS)}")
        trial_text = cells.pop("trial")
        if not trial_text:
            raise InputError(f"{where}: empty trial")
        values = {}
        for column, text in cells.items():
            if not text:
                continue
            if column not in OPTION_COLUMNS[command]:
                raise InputError(f"{where}: column {column} does not apply to {command}")
            values[column] = _value(column, text, where)
        trial = (base / trial_text).resolve()
        name = trial_name(trial)
        if name in seen:
            raise InputError(f"{where}: trial folder name {name!r} is also on line "
                             f"{seen[name]}; both would write OUT/{name}")
        seen[name] = number
        options, result = _options(command, values, base, where)
        items.append(BatchItem(name, trial, command, options, result, number))
    if not items:
        raise InputError(f"{path}: no rows after the header")
    return items
