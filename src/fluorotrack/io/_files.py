"""Durable file writes, JSON-safe values and source hashes, shared by every writer.

- :func:`atomic_write_text`, :func:`atomic_write_bytes`, :func:`atomic_write_json`: write a
  whole file so that a reader (or a run killed half-way) sees either the old file or the new
  one, never a part: the data goes to a temporary file in the same folder, is fsynced,
  renamed over the target, and the folder is fsynced so that the rename itself is durable.
- :func:`atomic_writer` (an open file) and :func:`atomic_path` (a temporary path, for
  libraries that write by name: OpenCV, tifffile, numpy) do the same for other writers.
- :func:`json_safe` / :func:`dumps_json`: numpy values, paths and tuples turned into plain
  JSON; NaN and infinities become ``null``, so the text is valid JSON (RFC 8259).
- :func:`source_hash`: a short hash of the source files of modules and of every
  ``fluorotrack`` module they import (numba kernel modules included), for cache keys and
  run fingerprints; :func:`file_sha256` hashes one file.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import json
import math
import os
import secrets
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType
from typing import IO, Any

import numpy as np

#: The package whose modules :func:`source_hash` follows through imports.
PACKAGE = "fluorotrack"


def fsync_folder(folder: str | os.PathLike[str]) -> None:
    """Flush a folder's entries (a rename or a new file in it) to disk.

    Parameters
    ----------
    folder : path-like
        The folder. Systems that cannot open a folder (Windows) are skipped silently.
    """
    try:
        fd = os.open(os.fspath(folder), os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def temp_path_for(path: str | os.PathLike[str]) -> Path:
    """Return a fresh temporary path beside ``path``, with the same suffix.

    The name starts with a dot and holds the process id and a random token, so two writers
    never share a temporary file and a library that picks the format by suffix still works.
    """
    path = Path(path)
    token = f"{os.getpid()}-{secrets.token_hex(4)}"
    return path.with_name(f".{path.stem}.tmp-{token}{path.suffix}")


def _replace(tmp: Path, path: Path) -> None:
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    fsync_folder(path.parent if str(path.parent) else ".")


@contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path to write ``path`` through; on success it replaces ``path``.

    Parameters
    ----------
    path : path-like
        The final file. Its folder must exist.

    Yields
    ------
    Path
        A temporary file name in the same folder and with the same suffix. Whatever the
        caller writes there is fsynced and renamed over ``path`` when the block ends without
        an exception; on an exception the temporary file is removed and ``path`` is untouched.
    """
    path = Path(path)
    tmp = temp_path_for(path)
    try:
        yield tmp
        if not tmp.exists():
            raise FileNotFoundError(f"{tmp}: the writer of {path.name} wrote nothing")
        _replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


@contextmanager
def atomic_writer(
    path: str | os.PathLike[str],
    mode: str = "w",
    *,
    encoding: str | None = "utf-8",
    newline: str | None = "",
) -> Iterator[IO[Any]]:
    """Yield an open temporary file that replaces ``path`` atomically when the block ends.

    Parameters
    ----------
    path : path-like
        The final file.
    mode : {"w", "wb"}
        Text or binary.
    encoding, newline : str or None
        For text mode (ignored in binary mode). ``newline=""`` writes line ends as given.
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_writer: mode must be 'w' or 'wb', not {mode!r}")
    with atomic_path(path) as tmp:
        if mode == "wb":
            fh: IO[Any] = open(tmp, "wb")
        else:
            fh = open(tmp, "w", encoding=encoding, newline=newline)
        with fh:
            yield fh


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (temporary file, fsync, rename, folder fsync)."""
    with atomic_writer(path, "wb") as fh:
        fh.write(data)


def atomic_write_text(
    path: str | os.PathLike[str], text: str, *, encoding: str = "utf-8"
) -> None:
    """Write ``text`` to ``path`` atomically; line ends are written exactly as given."""
    with atomic_writer(path, "w", encoding=encoding, newline="") as fh:
        fh.write(text)


def json_safe(obj: Any) -> Any:
    """Return ``obj`` as plain JSON values.

    numpy arrays become lists, numpy scalars Python numbers, paths strings, tuples and sets
    lists, mapping keys strings; NaN and infinite floats become ``None``.

    Raises
    ------
    TypeError
        A value that has no JSON form.
    """
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        return json_safe(obj.item())
    if isinstance(obj, Mapping):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set, frozenset)):
        items = sorted(obj, key=repr) if isinstance(obj, (set, frozenset)) else obj
        return [json_safe(v) for v in items]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def dumps_json(obj: Any, *, indent: int | None = None, sort_keys: bool = False) -> str:
    """Return valid JSON text of ``obj`` (through :func:`json_safe`: no NaN, no infinity)."""
    return json.dumps(json_safe(obj), indent=indent, sort_keys=sort_keys, allow_nan=False)


def atomic_write_json(
    path: str | os.PathLike[str], obj: Any, *, indent: int | None = 2, sort_keys: bool = False
) -> None:
    """Write ``obj`` as JSON (NaN/inf as null) to ``path`` atomically, with a final newline."""
    atomic_write_text(path, dumps_json(obj, indent=indent, sort_keys=sort_keys) + "\n")


def file_sha256(path: str | os.PathLike[str], *, chunk: int = 1 << 20) -> str:
    """Return the SHA-256 (hex) of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def _module_file(name: str) -> Path | None:
    """Return the source file of a ``fluorotrack`` module, found without importing it."""
    root = Path(__file__).resolve().parent.parent  # the fluorotrack package folder
    parts = name.split(".")
    if parts[0] != PACKAGE:
        return None
    base = root.joinpath(*parts[1:])
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _imported_modules(name: str, path: Path) -> set[str]:
    """Names of the ``fluorotrack`` modules imported anywhere in a source file."""
    tree = ast.parse(path.read_bytes(), filename=str(path))
    is_package = path.name == "__init__.py"
    package_parts = name.split(".") if is_package else name.split(".")[:-1]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package_parts[: len(package_parts) - node.level + 1]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)
    return {m for m in found if m == PACKAGE or m.startswith(PACKAGE + ".")}


@functools.cache
def _closure(names: tuple[str, ...]) -> tuple[tuple[str, Path], ...]:
    seen: dict[str, Path] = {}
    todo = list(names)
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        path = _module_file(name)
        if path is None:
            continue
        seen[name] = path
        todo.extend(_imported_modules(name, path) - seen.keys())
        parent = name.rpartition(".")[0]
        if parent and parent not in seen:
            todo.append(parent)
    return tuple(sorted(seen.items()))


def source_files(*modules: str | ModuleType) -> list[Path]:
    """Return the source files of ``modules`` and of every ``fluorotrack`` module they import.

    Imports are followed transitively, including imports inside functions, so a wrapper's
    numba kernel module (``imaging/_drr_kernels.py`` beside ``imaging/drr.py``) is included.
    Names that are no module file of the package (an imported class, say) are skipped.
    """
    names = tuple(sorted(m.__name__ if isinstance(m, ModuleType) else str(m) for m in modules))
    return [path for _, path in _closure(names)]


def source_hash(*modules: str | ModuleType, length: int = 16) -> str:
    """Return a short SHA-256 of the sources of ``modules`` and the modules they import.

    Parameters
    ----------
    *modules : str or module
        Dotted names (``"fluorotrack.registration.solve"``) or module objects; a package's
        ``__init__`` counts as a module (pass its submodules to cover them).
    length : int
        Number of hex digits returned.

    Returns
    -------
    str
        Hash of the module names and file bytes, changing when any of those files changes.
    """
    names = tuple(sorted(m.__name__ if isinstance(m, ModuleType) else str(m) for m in modules))
    digest = hashlib.sha256()
    for name, path in _closure(names):
        digest.update(name.encode() + b"\0")
        digest.update(path.read_bytes())
        digest.update(b"\0")
    return digest.hexdigest()[:length]
