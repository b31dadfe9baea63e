"""Output folders of ``register`` and ``track``: a lock, an owner and a fingerprint.

A run's output folder holds, besides its results, two small files:

``.fluorotrack.lock``
    Present while a run writes into the folder: the holder's command, process id, host and
    process start time (JSON). A second run on the same folder is refused while the holder
    lives; a lock whose holder is gone (killed with SIGKILL, say) on this host is stale and
    is taken over with a note.
``run.json``
    Which command's results the folder holds (``fluorotrack-run/1``) and the *fingerprint*
    of everything they depend on: the code version, the trial file, the cameras, the
    meshes' bytes, the volumes' and images' names, sizes and modification stamps, and the
    options. A
    resume recomputes it and refuses, listing what changed, when it differs; ``register``
    and ``track`` refuse to replace a folder's results without ``overwrite``.

See ``docs/reliability.md``.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import socket
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import fluorotrack
from fluorotrack.errors import InputError
from fluorotrack.io._files import atomic_write_json, dumps_json, file_sha256, temp_path_for

LOCK_NAME = ".fluorotrack.lock"
RUN_NAME = "run.json"
RUN_FORMAT = "fluorotrack-run/1"

#: Result files a run may leave in its folder (any of them makes the folder "taken").
RESULT_NAMES = ("poses.csv", "frames.jsonl", "track.json", RUN_NAME)


def prepare_output_folder(folder: str | os.PathLike[str]) -> Path:
    """Create an output folder, or say in one line why it cannot be one.

    Raises
    ------
    InputError
        ``folder`` is a file, lies under a file, or cannot be created or written.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"{folder}: is a file, not a folder; give a folder for the output")
    for parent in folder.parents:
        if parent.exists() and not parent.is_dir():
            raise InputError(f"{folder}: cannot be created, {parent} is a file")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{folder}: cannot be created ({exc.strerror or exc})") from None
    probe = temp_path_for(folder / "write-test")
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise InputError(f"{folder}: cannot write there ({exc.strerror or exc})") from None
    return folder


def _process_start(pid: int) -> str | None:
    """Start time of a process (Linux ``/proc``), to tell a reused pid from the holder."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[-1].split()[19]


def _alive(pid: int) -> bool:
    """Whether a process lives (a zombie, killed but not yet reaped, does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[-1].split()[0]
    except (OSError, IndexError):
        return True
    return state not in ("Z", "X")


def _create_exclusively(source: Path, target: Path) -> None:
    """Give ``target`` the content of ``source``; FileExistsError if ``target`` exists.

    A hard link is atomic and never leaves a half-written lock; a file system without hard
    links gets an exclusive create and one write instead.
    """
    try:
        os.link(source, target)
        return
    except FileExistsError:
        raise
    except OSError:
        pass
    fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    try:
        os.write(fd, source.read_bytes())
        os.fsync(fd)
    finally:
        os.close(fd)


class OutputLock:
    """An exclusive lock on an output folder (a context manager).

    Parameters
    ----------
    folder : path-like
        The output folder (must exist).
    command : str
        The command taking the lock (shown to a run that is refused).

    Attributes
    ----------
    stale : dict or None
        The stale lock that was taken over, if any.
    """

    def __init__(self, folder: str | os.PathLike[str], command: str) -> None:
        self.path = Path(folder) / LOCK_NAME
        self.command = command
        self.stale: dict[str, Any] | None = None
        self._token: str | None = None

    def _holder(self) -> dict[str, Any] | None:
        try:
            doc = json.loads(self.path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return None
        except (OSError, ValueError):
            return {}
        return doc if isinstance(doc, dict) else {}

    def _is_stale(self, holder: Mapping[str, Any]) -> bool:
        if holder.get("host") != socket.gethostname():
            return False
        pid = holder.get("pid")
        if not isinstance(pid, int):
            return False
        if not _alive(pid):
            return True
        started = holder.get("started")
        return started is not None and _process_start(pid) not in (None, started)

    def acquire(self) -> OutputLock:
        """Take the lock; a stale one is taken over.

        Raises
        ------
        InputError
            Another live run holds the folder (or a lock that cannot be judged stale).
        """
        pid = os.getpid()
        self._token = f"{pid}-{time.time_ns()}"
        doc = {"command": self.command, "pid": pid, "host": socket.gethostname(),
               "started": _process_start(pid), "since": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
               "token": self._token}
        tmp = temp_path_for(self.path)
        tmp.write_text(json.dumps(doc) + "\n", encoding="utf-8")
        try:
            for _ in range(3):
                try:
                    _create_exclusively(tmp, self.path)
                    return self
                except FileExistsError:
                    holder = self._holder()
                    if holder is None:
                        continue  # released meanwhile
                    if not holder or not self._is_stale(holder):
                        raise InputError(self._refusal(holder)) from None
                    self.stale = holder
                    with contextlib.suppress(FileNotFoundError):
                        self.path.unlink()
            raise InputError(self._refusal(self._holder() or {}))
        finally:
            tmp.unlink()

    def _refusal(self, holder: Mapping[str, Any]) -> str:
        if not holder:
            return (f"{self.path}: the folder is locked by a run whose lock cannot be read; "
                    "if no run uses the folder, delete the lock file")
        who = f"`fluorotrack {holder.get('command', '?')}` (pid {holder.get('pid')} on " \
              f"{holder.get('host')}, since {holder.get('since')})"
        return (f"{self.path}: the folder is in use by {who}; wait for it to end or use "
                "another output folder (delete the lock file only if that run is gone)")

    def release(self) -> None:
        """Remove the lock if it is still this run's."""
        holder = self._holder()
        if holder and holder.get("token") == self._token:
            with contextlib.suppress(FileNotFoundError):
                self.path.unlink()
        self._token = None

    def __enter__(self) -> OutputLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


# -- fingerprints ----------------------------------------------------------------------------
def _digest(obj: Any) -> str:
    return hashlib.sha256(dumps_json(obj, sort_keys=True).encode()).hexdigest()[:16]


def _stamp(path: Path) -> str:
    st = path.stat()
    return f"{path.name}:{st.st_size}:{st.st_mtime_ns}"


def image_files(source: Any) -> list[Path]:
    """Return the files a frame source reads (a folder's images, else the one file)."""
    files = getattr(source, "files", None)
    return [Path(f) for f in files] if files else [Path(source.path)]


def trial_fingerprint(trial: Any, settings: Mapping[str, Any], *, code: str) -> dict[str, Any]:
    """Return the fingerprint of a run on ``trial`` with ``settings`` (see module docs).

    Parameters
    ----------
    trial : Trial
        The loaded trial.
    settings : mapping
        The run's options (JSON-serialisable), compared as a whole.
    code : str
        A hash of the code that computes the result (:func:`fluorotrack.io._files.source_hash`).

    Returns
    -------
    dict
        ``code``, ``trial``, ``cameras``, ``meshes`` (SHA-256), ``volumes`` (size and
        modification stamp), ``images`` (names, sizes, stamps), ``options``: plain JSON.
    """
    images = {}
    for name, source in trial.frames.items():
        stamps = [_stamp(p) for p in image_files(source)]
        images[name] = {"files": len(stamps), "digest": _digest(stamps), "stamps": stamps}
    meshes = {}
    for name, bone in trial.bones.items():
        mesh = Path(bone.mesh)
        meshes[name] = {"file": str(mesh), "sha256": file_sha256(mesh)}
        frame_json = mesh.with_name(mesh.stem + ".frame.json")
        if frame_json.is_file():
            meshes[name]["frame_sha256"] = file_sha256(frame_json)
    volumes = {name: {"file": str(bone.volume), "stamp": _stamp(Path(bone.volume))}
               for name, bone in trial.bones.items() if getattr(bone, "volume", None)}
    cameras = {name: _digest(getattr(cam, "P", None)) for name, cam in trial.cameras.items()}
    return {
        "code": {"version": fluorotrack.__version__, "sources": code},
        "trial": {"file": str(trial.path), "sha256": file_sha256(trial.path)},
        "cameras": cameras,
        "meshes": meshes,
        "volumes": volumes,
        "images": images,
        "options": _digest(settings),
    }


def _changed_stamps(old: Iterable[str], new: Iterable[str]) -> str:
    old_l, new_l = list(old), list(new)
    if len(old_l) != len(new_l):
        return f"{len(old_l)} -> {len(new_l)} files"
    names = [n.split(":", 1)[0] for o, n in zip(old_l, new_l, strict=True) if o != n]
    more = f" and {len(names) - 3} more" if len(names) > 3 else ""
    return f"{len(names)} file(s) changed: {', '.join(names[:3])}{more}"


def fingerprint_changes(old: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    """Return what differs between two fingerprints, one short phrase per change."""
    changes = []
    if old.get("code") != new.get("code"):
        changes.append("the code version")
    if old.get("trial") != new.get("trial"):
        changes.append(f"the trial file ({new.get('trial', {}).get('file')})")
    if old.get("options") != new.get("options"):
        changes.append("the options")
    for key, what in (("cameras", "camera"), ("meshes", "mesh of"), ("volumes", "volume of"),
                      ("images", "images of")):
        a, b = old.get(key) or {}, new.get(key) or {}
        for name in sorted(set(a) | set(b)):
            if name not in a or name not in b:
                changes.append(f"{what} {name} ({'added' if name in b else 'removed'})")
            elif a[name] != b[name]:
                detail = ""
                if key == "images":
                    detail = f" ({_changed_stamps(a[name].get('stamps', []), b[name]['stamps'])})"
                elif key in ("meshes", "volumes"):
                    detail = f" ({b[name]['file']})"
                changes.append(f"{what} {name}{detail}")
    if not changes and dict(old) != dict(new):
        changes.append("the fingerprint's layout")
    return changes


class RunFolder:
    """The output folder of one ``register`` or ``track`` run (a context manager).

    Entering it prepares the folder, takes its lock, and checks that the run may write
    there: a new run needs a folder without results (or ``overwrite``, which deletes them);
    a resume needs the same command's results with the same fingerprint. ``run.json`` is
    written before any result, so a folder never holds results without an owner.

    Parameters
    ----------
    folder : path-like
        The output folder.
    command : str
        ``"register"`` or ``"track"``.
    fingerprint : dict
        :func:`trial_fingerprint` of this run.
    resume : bool
        Continue the results already there.
    overwrite : bool
        Replace results already there.
    """

    def __init__(self, folder: str | os.PathLike[str], command: str, fingerprint: Mapping[str, Any],
                 *, resume: bool = False, overwrite: bool = False) -> None:
        self.folder = Path(folder)
        self.command = command
        self.fingerprint = json.loads(dumps_json(fingerprint))
        self.resume = resume
        self.overwrite = overwrite
        self.run_path = self.folder / RUN_NAME
        self.lock: OutputLock | None = None
        self.resuming = False

    def _owner(self) -> dict[str, Any] | None:
        if not self.run_path.exists():
            return None
        try:
            doc = json.loads(self.run_path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise InputError(f"{self.run_path}: unreadable ({exc}); use --overwrite") from None
        if not isinstance(doc, dict) or doc.get("format") != RUN_FORMAT:
            raise InputError(f"{self.run_path}: not a {RUN_FORMAT} file; use --overwrite")
        return doc

    def _check(self) -> bool:
        """Check the folder; return True when the run resumes the results there."""
        results = [n for n in RESULT_NAMES if (self.folder / n).exists()]
        if not results or self.overwrite:
            for name in results:
                (self.folder / name).unlink()
            return False
        owner = self._owner()
        if not self.resume:
            what = f"a `{owner['command']}` run" if owner else f"results ({', '.join(results)})"
            hint = ("use --resume to continue it, "
                    if owner and owner.get("command") == self.command == "track" else "")
            raise InputError(f"{self.folder}: already holds {what}; {hint}use --overwrite to "
                             "replace it, or another output folder")
        if owner is None:
            raise InputError(f"{self.folder}: holds {', '.join(results)} but no {RUN_NAME} "
                             "(made by another version, or not by this command), so it cannot "
                             "be resumed; use --overwrite or another output folder")
        if owner.get("command") != self.command:
            raise InputError(f"{self.run_path}: the folder holds a `{owner.get('command')}` run, "
                             f"not a `{self.command}` run; use --overwrite or another folder")
        changes = fingerprint_changes(owner.get("fingerprint") or {}, self.fingerprint)
        if changes:
            raise InputError(f"{self.run_path}: cannot resume, changed since the run began: "
                             f"{'; '.join(changes)}; use --overwrite or another output folder")
        return True

    def lock_folder(self) -> RunFolder:
        """Prepare the folder and take its lock (first half of entering)."""
        prepare_output_folder(self.folder)
        self.lock = OutputLock(self.folder, self.command).acquire()
        return self

    def claim(self) -> bool:
        """Check the folder (see the class) and write ``run.json`` for a new run.

        Returns
        -------
        bool
            True when the run resumes the results there.
        """
        self.resuming = self._check()
        if not self.resuming:
            atomic_write_json(self.run_path, {"format": RUN_FORMAT, "command": self.command,
                                              "fingerprint": self.fingerprint})
        return self.resuming

    def release(self) -> None:
        """Release the lock."""
        if self.lock is not None:
            self.lock.release()
            self.lock = None

    def __enter__(self) -> RunFolder:
        self.lock_folder()
        try:
            self.claim()
        except BaseException:
            self.release()
            raise
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        try:
            others = [n for n in RESULT_NAMES if n != RUN_NAME and (self.folder / n).exists()]
            if exc_type is not None and not self.resuming and not others:
                with contextlib.suppress(FileNotFoundError):  # a failed run left no result
                    self.run_path.unlink()
        finally:
            self.release()
