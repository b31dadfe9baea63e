"""Atomic writes, JSON-safe values and source hashes (``fluorotrack.io._files``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from fluorotrack.io import _files


def test_atomic_write_text_replaces_whole_file_and_leaves_no_temp(tmp_path: Path) -> None:
    target = tmp_path / "a.csv"
    target.write_text("old\n", encoding="utf-8")
    _files.atomic_write_text(target, "new\r\nline\n")
    assert target.read_bytes() == b"new\r\nline\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv"]


def test_atomic_writer_keeps_old_file_when_the_writer_fails(tmp_path: Path) -> None:
    target = tmp_path / "poses.csv"
    target.write_text("old\n", encoding="utf-8")
    with pytest.raises(RuntimeError), _files.atomic_writer(target) as fh:
        fh.write("half of the new")
        raise RuntimeError("killed")
    assert target.read_text(encoding="utf-8") == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["poses.csv"]


def test_atomic_path_keeps_suffix_and_replaces(tmp_path: Path) -> None:
    target = tmp_path / "arrays.npz"
    with _files.atomic_path(target) as tmp:
        assert tmp.suffix == ".npz" and tmp.parent == tmp_path and tmp.name.startswith(".")
        np.savez(tmp, x=np.arange(3))
    with np.load(target) as data:
        assert data["x"].tolist() == [0, 1, 2]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arrays.npz"]


def test_atomic_path_with_nothing_written_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="wrote nothing"), \
            _files.atomic_path(tmp_path / "x.png"):
        pass
    assert not (tmp_path / "x.png").exists()


def test_temp_paths_are_unique(tmp_path: Path) -> None:
    names = {_files.temp_path_for(tmp_path / "a.json").name for _ in range(50)}
    assert len(names) == 50


def test_json_safe_turns_nan_and_numpy_into_plain_json(tmp_path: Path) -> None:
    obj = {
        "nan": float("nan"), "inf": np.float64("inf"), "arr": np.array([1.0, np.nan]),
        "int": np.int32(3), "path": tmp_path, "tuple": (1, 2), 4: "key",
    }
    text = _files.dumps_json(obj)
    back = json.loads(text)
    assert back == {"nan": None, "inf": None, "arr": [1.0, None], "int": 3,
                    "path": str(tmp_path), "tuple": [1, 2], "4": "key"}
    _files.atomic_write_json(tmp_path / "a.json", obj)
    assert json.loads((tmp_path / "a.json").read_text(encoding="utf-8")) == back


def test_json_safe_rejects_unknown_objects() -> None:
    with pytest.raises(TypeError, match="object"):
        _files.json_safe(object())


def test_file_sha256_matches_hashlib(tmp_path: Path) -> None:
    import hashlib

    path = tmp_path / "b.bin"
    path.write_bytes(b"x" * 3_000_000)
    assert _files.file_sha256(path, chunk=4096) == hashlib.sha256(b"x" * 3_000_000).hexdigest()


def test_source_files_follow_imports_to_kernel_modules() -> None:
    names = {p.name for p in _files.source_files("fluorotrack.imaging.drr")}
    assert {"drr.py", "_drr_kernels.py"} <= names
    sdf = {p.relative_to(p.parents[1]).as_posix()
           for p in _files.source_files("fluorotrack.models.sdf")}
    assert "models/_sdf_kernels.py" in sdf


def test_source_hash_is_stable_and_depends_on_the_modules() -> None:
    a = _files.source_hash("fluorotrack.geometry.euler")
    assert a == _files.source_hash("fluorotrack.geometry.euler")
    assert len(a) == 16 and a != _files.source_hash("fluorotrack.geometry.transforms")
    import fluorotrack.geometry.euler as euler

    assert _files.source_hash(euler) == a


def test_source_hash_changes_with_a_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    module = tmp_path / "mod.py"
    module.write_text("x = 1\n", encoding="utf-8")
    monkeypatch.setattr(_files, "_module_file", lambda name: module if name == "m" else None)
    _files._closure.cache_clear()
    before = _files.source_hash("m")
    module.write_text("x = 2\n", encoding="utf-8")
    assert _files.source_hash("m") != before
    _files._closure.cache_clear()
