"""The -real presets: images that differ from what the registration uses, varied by seed."""

import json

import numpy as np
import pytest

from fluorotrack.io.poses import read_poses_csv
from fluorotrack.io.trial import load_trial
from fluorotrack.models.volume import read_volume
from fluorotrack.simulate.outputs import outline_mask
from fluorotrack.simulate.presets import PRESETS, get_preset
from fluorotrack.simulate.raycast import path_integrals, sphere_paths
from fluorotrack.simulate.realistic import fine_bone
from fluorotrack.simulate.xray import (
    LOOK_RANGES,
    DetectorSettings,
    cortical_bone_hu,
    draw_look,
    linear_attenuation,
    materials_from_hu,
    primary_transmission,
)


def test_real_presets_exist_beside_the_old_ones():
    for name in ("spine4-static-real", "spine4-dynamic-real"):
        p = get_preset(name)
        assert p.realistic and p.fov == "thorax" and p.moving == ("T11", "T12", "L1", "L2")
    assert get_preset("spine4-static-real").n_frames == 5
    assert get_preset("spine4-dynamic-real").motion == "dynamic"
    assert not any(p.realistic for n, p in PRESETS.items() if not n.endswith("-real"))


def test_looks_are_seeded_within_their_ranges():
    a, b = draw_look(0), draw_look(1)
    assert draw_look(0) == a and a != b
    for look in (a, b, draw_look(7)):
        for key, (lo, hi) in LOOK_RANGES.items():
            assert lo <= getattr(look, key) <= hi


def test_materials_reproduce_the_ct_scale():
    hu = np.array([-1000.0, -500.0, 0.0, 40.0, 100.0, 400.0, 1200.0, cortical_bone_hu()])
    w, f = materials_from_hu(hu)
    e = np.array([70.0])
    mu = w * linear_attenuation("water", e)[0] + f * linear_attenuation("cortical_bone", e)[0]
    back = 1000.0 * (mu / linear_attenuation("water", e)[0] - 1.0)
    np.testing.assert_allclose(back, hu, atol=0.5)
    assert 1500 < cortical_bone_hu() < 1700  # ICRU cortical bone at the CT's 70 keV


def test_beam_hardening_and_physical_bone_contrast():
    look, det = draw_look(0), DetectorSettings()
    water = np.zeros((3, 1, 6))
    water[0, 0] = [0.0, 50.0, 100.0, 200.0, 300.0, 400.0]
    t = primary_transmission(water, look, det)[0]
    mu_eff = -np.diff(np.log(t)) / np.diff(water[0, 0])
    assert np.all(np.diff(mu_eff) < 0)  # harder beam: less attenuation per mm deeper in
    # 5 mm of cortical bone behind 200 mm of tissue: contrast a plain-water scale underrates
    # and a gain of 3 overstates
    paths = np.zeros((3, 1, 2))
    paths[0, 0] = [200.0, 195.0]
    paths[1, 0, 1] = 5.0
    t = primary_transmission(paths, look, det)[0]
    bone_mu = -np.log(t[1] / t[0]) / 5.0
    assert linear_attenuation("water", np.array([70.0]))[0] * 1.5 < bone_mu < 0.2


def test_own_ray_caster_path_lengths():
    # a uniform box 40 x 30 x 20 mm of 2 materials, seen along z from far away
    vol = np.zeros((42, 32, 22, 2), np.float32)
    vol[1:41, 1:31, 1:21, 0] = 1.0
    vol[1:41, 1:31, 1:21, 1] = 0.5
    affine = np.eye(4)
    affine[:3, 3] = -np.array(vol.shape[:3]) / 2 + 0.5
    source = np.array([0.0, 0.0, -2000.0])
    pixel_to_ray = np.array([[1.0, 0, -40.0], [0, 1.0, -40.0], [0, 0, 4000.0]])  # z = 2000
    out = path_integrals(vol, affine, source, pixel_to_ray, (81, 81), step_mm=0.1)
    centre = out[:, 40, 40]
    np.testing.assert_allclose(centre, [20.0, 10.0], rtol=0.02)
    assert out[0, 0, 0] == 0.0  # a ray outside the box (20 mm off in y at the box)
    # empty-space skipping changes nothing: a sparse, oblique volume cast both ways
    sparse = np.zeros((60, 50, 40, 2), np.float32)
    rng = np.random.default_rng(1)
    sparse[10:14, 20:30, 5:9] = rng.random((4, 10, 4, 2))
    sparse[40:50, 5:8, 30:38] = rng.random((10, 3, 8, 2))
    oblique = np.eye(4)
    oblique[:3, :3] = 0.5 * np.linalg.qr(rng.normal(size=(3, 3)))[0]
    oblique[:3, 3] = [-10.0, -8.0, -6.0]
    fast = path_integrals(sparse, oblique, source, pixel_to_ray, (81, 81), step_mm=0.2)
    slow = path_integrals(sparse, oblique, source, pixel_to_ray, (81, 81), step_mm=0.2,
                          skip_empty=False)
    assert fast.any() and np.array_equal(fast, slow)
    chords = sphere_paths(np.array([[0.0, 0.0, 0.0]]), 3.0, source, pixel_to_ray, (81, 81))
    assert chords[40, 40] == pytest.approx(6.0, rel=1e-3)
    assert chords[40, 52] == 0.0 and chords[40, 42] > 0  # 6 mm and 1 mm off the centre


@pytest.mark.slow
def test_rendering_bone_is_not_the_ct_bone(real_ct):
    """Finer, denser-cortex, boundary moved: not the voxels the registration is given."""
    ct, labels = read_volume(real_ct.ct), read_volume(real_ct.mask)
    from fluorotrack.data import VERTEBRAE

    look = draw_look(3)
    bone = fine_bone("L1", ct, labels.data, VERTEBRAE["L1"], 20.0, look,
                     np.random.default_rng(0))
    s = bone.stats
    assert np.linalg.norm(bone.affine[:3, :3], axis=0) == pytest.approx([0.5] * 3)
    assert s["boundary_displacement_mm_mean"] == pytest.approx(look.boundary_offset_mm, abs=0.08)
    assert s["boundary_displacement_mm_std"] == pytest.approx(look.boundary_noise_mm, rel=0.3)
    assert s["voxels_changed_fraction"] > 0.02
    # a cortex the CT does not resolve: its shell far denser than the CT's HU there
    assert s["shell_mean_hu"] > s["shell_mean_hu_ct"] + 500.0
    assert s["max_hu"] >= look.cortex_hu


@pytest.fixture(scope="module")
def real_trials(simulated_trial):
    return {seed: simulated_trial("spine4-static-real", frames=1, seed=seed, calibration=False)
            for seed in (0, 1)}


@pytest.mark.slow
def test_real_trial_loads_with_volumes_markers_and_dark_bones(real_trials):
    folder = real_trials[0]
    trial = load_trial(folder)
    sim = json.loads((folder / "simulation.json").read_text())
    assert sim["fov"] == "thorax" and sim["real"]["renderer"] == "fluorotrack.simulate.raycast"
    bones = trial.load_bones()
    truth = {r.bone: r.tf_world_bone for r in read_poses_csv(trial.truth) if r.frame == 0}
    for spec in trial.bones.values():
        assert spec.volume.is_file() and spec.markers.is_file()
    for cam in trial.cameras.values():
        raw = trial.frames[cam.name].read(0)
        assert raw.dtype == np.uint16 and raw.shape == (276, 336)
        img = raw.astype(float)
        inside = np.zeros(img.shape, bool)
        for name, tf in truth.items():
            inside |= outline_mask(bones[name], tf, np.asarray(cam.P), cam.width, cam.height) > 0
        assert 0.15 * 65535 < np.median(img[inside]) < 0.85 * 65535  # exposed for the spine
        assert np.mean(img == 65535) > 0.05  # air and lungs burn out, as on a fluoroscope


@pytest.mark.slow
def test_real_trials_are_deterministic_and_vary_with_the_seed(real_trials, simulated_trial,
                                                              tmp_path):
    from fluorotrack.simulate.trial import SimulationOptions, simulate, with_overrides

    folder = real_trials[0]
    sim = json.loads((folder / "simulation.json").read_text())
    options = with_overrides(SimulationOptions(preset="spine4-static-real",
                                               meshes=str(folder / "meshes")),
                             binning=8, frames=1, seed=0, calibration=False)
    again = simulate(tmp_path / "again", options)
    assert again["real"]["look"] == sim["real"]["look"]
    a = load_trial(folder)
    b = load_trial(tmp_path / "again")
    other = load_trial(real_trials[1])
    for cam in a.cameras:
        first, second = a.frames[cam].read(0), b.frames[cam].read(0)
        np.testing.assert_array_equal(first, second)
        third = other.frames[cam].read(0).astype(float)
        assert np.mean(np.abs(first.astype(float) - third)) > 500.0
    looks = [json.loads((f / "simulation.json").read_text())["real"]["look"]
             for f in real_trials.values()]
    assert all(looks[0][k] != looks[1][k] for k in looks[0])


def test_image_chain_grey_levels_8_and_16_bit(tmp_path):
    from fluorotrack.io.images import open_frames
    from fluorotrack.simulate.outputs import write_frame_image
    from fluorotrack.simulate.xray import fix_exposure, form_real_image

    look = draw_look(2)
    paths = np.zeros((3, 60, 80))
    paths[0] = 250.0  # the trunk
    paths[1, 20:40, 30:50] = 8.0  # a bone
    paths[2, 28:31, 38:41] = 1.5  # a steel bead
    bones = paths[1] > 0
    for bits, dtype in ((16, np.uint16), (8, np.uint8)):
        det = DetectorSettings(bits=bits)
        exposure = fix_exposure(paths, bones, look, det, 0.32)
        img = form_real_image(paths, exposure, look, det, 0.32, np.random.default_rng(0))
        assert img.dtype == dtype
        top = np.iinfo(dtype).max
        # the brightness control puts the bone at BONE_SIGNAL_LEVEL ** gamma of white
        level = np.median(img[bones]) / top
        assert level == pytest.approx(0.25 ** look.gamma, abs=0.08)
        assert img[29, 39] < np.median(img[bones])  # the bead darker than the bone
        assert np.median(img[~bones]) > np.median(img[bones])
        written = write_frame_image(tmp_path / f"{bits}.tif", img)
        np.testing.assert_array_equal(open_frames(written).read(0), img)
