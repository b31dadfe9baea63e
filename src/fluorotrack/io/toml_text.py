"""TOML text as fluorotrack writes it (tomli_w, with matrices one row a line) and reads it."""

from __future__ import annotations

import os
import re
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from fluorotrack.errors import InputError


def read_toml(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Parse a TOML file.

    Raises
    ------
    InputError
        ``"<path>: no such file"`` or ``"<path>: invalid TOML: ..."``.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: invalid TOML: {exc}") from None


def dumps_toml(doc: Mapping[str, Any]) -> str:
    """Serialise a TOML document with tomli_w, matrices written one row per line.

    Parameters
    ----------
    doc : mapping
        Plain TOML values (lists, not numpy arrays).

    Returns
    -------
    str
        TOML text that ``tomllib`` reads back to ``doc``.
    """
    import tomli_w

    text = tomli_w.dumps(doc)
    compact = _compact_arrays(text)
    return compact if tomllib.loads(compact) == tomllib.loads(text) else text


def _compact_arrays(text: str) -> str:
    """Put each innermost array of a tomli_w dump on one line (matrices row by row)."""

    def join(match: re.Match[str]) -> str:
        items = [ln.strip().rstrip(",") for ln in match.group(1).splitlines() if ln.strip()]
        return "[" + ", ".join(items) + "]"

    return _INNER_ARRAY.sub(join, text)


_INNER_ARRAY = re.compile(r"\[\n((?:[ \t]+[^\[\]\n\"']*,\n)+)[ \t]*\]")
