"""The on-disk cache of a bone's signed distance field and attenuation points."""

import numpy as np
import pytest

from fluorotrack.models.bone_volume import bone_attenuation
from fluorotrack.models.sdf import SignedDistanceField
from fluorotrack.models.volume import Volume
from fluorotrack.registration import model_cache
from fluorotrack.registration.model_cache import (
    cached_bone_attenuation,
    cached_bone_sdf,
    entry_path,
)

SETTINGS = {"spacing_mm": 1.0, "margin_mm": 0.0, "taper_mm": 0.5, "soft_tissue_hu": 0.0}


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("FLUOROTRACK_CACHE", str(tmp_path))
    return tmp_path / model_cache.SUBDIR


def fresh(phantoms):
    """A new bone object (nothing in ``extra``) with the same mesh every time."""
    return phantoms.make_bone("a")


@pytest.fixture(scope="module")
def volume(phantoms):
    """A textured CT of the bone on a 1.5 mm grid."""
    bone = phantoms.make_bone("a")
    sdf = SignedDistanceField.from_mesh(bone.vertices, bone.faces, spacing=1.5, margin=4.0)
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in sdf.shape], indexing="ij"), -1)
    pts = sdf.origin + 1.5 * idx
    hu = np.where(sdf.values <= 0, 600.0 + 200.0 * np.sin(pts[..., 0] / 3.0), 40.0)
    affine = np.diag([1.5, 1.5, 1.5, 1.0])
    affine[:3, 3] = sdf.origin
    return Volume(data=hu.astype(np.float32), affine=affine)


def direct(bone, volume, **settings):
    return bone_attenuation(bone, volume, **{**SETTINGS, **settings})


def cached(bone, volume, **settings):
    return cached_bone_attenuation(bone, volume, source="test", **{**SETTINGS, **settings})


def files(folder):
    return sorted(p.name for p in folder.glob("*.npz"))


def test_a_second_process_reads_what_the_first_computed_bit_for_bit(phantoms, volume, cache,
                                                                     monkeypatch):
    want = direct(fresh(phantoms), volume)
    first = cached(fresh(phantoms), volume)
    assert len(files(cache / "attenuation")) == 1 and len(files(cache / "sdf")) == 1

    def never(*args, **kwargs):
        raise AssertionError("computed again")

    monkeypatch.setattr(model_cache, "bone_attenuation", never)
    monkeypatch.setattr(SignedDistanceField, "from_mesh", never)
    bone = fresh(phantoms)
    again = cached(bone, volume)
    for got in (first, again):
        assert np.array_equal(got.points, want.points)
        assert np.array_equal(got.weights, want.weights)
        assert (got.spacing_mm, got.margin_mm, got.taper_mm) == (1.0, 0.0, 0.5)
    assert cached_bone_sdf(bone, 0.5) is bone.extra["sdf"]


def test_every_input_of_the_points_is_in_the_key(phantoms, volume, cache):
    cached(fresh(phantoms), volume)
    changed = Volume(data=volume.data.copy(), affine=volume.affine.copy())
    changed.data[tuple(s // 2 for s in changed.shape)] += 500.0
    shifted = Volume(data=volume.data, affine=volume.affine.copy())
    shifted.affine[0, 3] += 0.5
    moved = fresh(phantoms)
    moved.vertices[0] += 0.01
    for bone, vol, settings in [(fresh(phantoms), changed, {}), (fresh(phantoms), shifted, {}),
                                (moved, volume, {}),
                                (fresh(phantoms), volume, {"spacing_mm": 1.25}),
                                (fresh(phantoms), volume, {"margin_mm": 0.5}),
                                (fresh(phantoms), volume, {"taper_mm": 1.0}),
                                (fresh(phantoms), volume, {"soft_tissue_hu": -100.0})]:
        before = len(files(cache / "attenuation"))
        got = cached(bone, vol, **settings)
        want = direct(bone, vol, **settings)
        assert len(files(cache / "attenuation")) == before + 1
        assert np.array_equal(got.points, want.points)
        assert np.array_equal(got.weights, want.weights)
    assert len(files(cache / "sdf")) == 2  # the mesh and the moved mesh


def _rewrite(path, **change):
    with np.load(path) as stored:
        arrays = {n: stored[n] for n in stored.files}
    arrays.update(change)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


@pytest.mark.parametrize("damage", ["truncated", "value changed", "other key", "empty"])
def test_a_damaged_entry_is_computed_again_and_written_over(phantoms, volume, cache, damage):
    want = direct(fresh(phantoms), volume)
    cached(fresh(phantoms), volume)
    (path,) = (cache / "attenuation").glob("*.npz")
    if damage == "truncated":
        path.write_bytes(path.read_bytes()[:-100])
    elif damage == "value changed":
        with np.load(path) as stored:
            weights = stored["weights"].copy()
        weights[3] *= 1.5  # the stored digest no longer matches
        _rewrite(path, weights=weights)
    elif damage == "other key":
        _rewrite(path, _key=np.array("0" * 64))
    else:
        path.write_bytes(b"")
    got = cached(fresh(phantoms), volume)
    assert np.array_equal(got.weights, want.weights) and np.array_equal(got.points, want.points)
    assert model_cache._read(path, "attenuation", path.stem) is not None  # whole again


def test_a_damaged_field_is_computed_again(phantoms, cache):
    want = SignedDistanceField.from_mesh(fresh(phantoms).vertices, fresh(phantoms).faces,
                                         spacing=0.5)
    cached_bone_sdf(fresh(phantoms), 0.5)
    (path,) = (cache / "sdf").glob("*.npz")
    with np.load(path) as stored:
        values = stored["values"].copy()
    values[0, 0, 0] = -1.0
    _rewrite(path, values=values)
    got = cached_bone_sdf(fresh(phantoms), 0.5)
    assert np.array_equal(got.values, want.values) and np.array_equal(got.origin, want.origin)
    assert (got.spacing, got.margin) == (want.spacing, want.margin)


def test_the_folder_keeps_the_most_recently_used_files_within_its_bytes(phantoms, volume,
                                                                       cache, monkeypatch):
    bone = fresh(phantoms)
    cached(bone, volume, spacing_mm=1.0)
    first = files(cache / "attenuation")
    size = entry_path("attenuation", first[0][:-4]).stat().st_size
    monkeypatch.setattr(model_cache, "FOLDER_BYTES", int(2.5 * size))
    cached(bone, volume, spacing_mm=1.01)
    cached(bone, volume, spacing_mm=1.0)  # read: now the most recently used
    cached(bone, volume, spacing_mm=1.02)
    kept = files(cache / "attenuation")
    assert len(kept) == 2 and first[0] in kept


def test_an_unwritable_cache_still_gives_the_points(phantoms, volume, tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("FLUOROTRACK_CACHE", str(blocker))
    got = cached(fresh(phantoms), volume)
    want = direct(fresh(phantoms), volume)
    assert np.array_equal(got.weights, want.weights)
