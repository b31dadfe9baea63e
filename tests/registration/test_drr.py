"""The ``drr`` similarity: bone attenuation, splatting, intensity handling, pose recovery.

The frames are rendered by the simulator's ray caster (``fluorotrack.imaging.drr``) from a
finer HU volume than the one the registration gets, with a smooth background and noise:
the registration's splatting renderer and coarser voxels never made them.
"""

import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.imaging.drr import render_drr
from fluorotrack.models.bone_volume import (
    MU_WATER_PER_MM,
    bone_attenuation,
    mask_weight,
)
from fluorotrack.registration.bone_status import bone_status
from fluorotrack.registration.contours import Roi
from fluorotrack.registration.drr_levels import bin_image, binned_camera
from fluorotrack.registration.drr_render import depth_projection, splat_drr
from fluorotrack.registration.drr_similarity import attenuation_candidates
from fluorotrack.registration.penalty import PenetrationPenalty
from fluorotrack.registration.solve import FrameRegistrar, RegistrationOptions


def render_frames(phantoms, cameras, bones, poses, *, seed=0, bright=False, bits=16,
                  linear=True):
    """Frames from a 0.4 mm HU volume by the simulator's ray caster, background and noise."""
    rng = np.random.default_rng(seed)
    out = {}
    for name, cam in cameras.items():
        line = np.zeros((cam.height, cam.width))
        for bname, bone in bones.items():
            fine = bone.extra.get("test_fine_hu")
            if fine is None:
                fine = phantoms.hu_volume(bone, 0.4)
                bone.extra["test_fine_hu"] = fine
            mu = (MU_WATER_PER_MM * np.maximum(fine.data - 40.0, 0) / 1000.0).astype(np.float32)
            render_drr(mu, fine.affine, phantoms.rays_of(cam), tf_world_volume=poses[bname],
                       out=line)
        v, u = np.mgrid[0:cam.height, 0:cam.width]
        line += 0.8 + 0.3 * np.sin(u / 90.0) + 0.2 * (v / cam.height)  # soft tissue
        full = 255.0 if bits == 8 else 65535.0
        if linear:
            img = np.exp(-line) * full * 1.5
        else:
            img = (3.0 - line) / 3.0 * full
        if bright:
            img = full - img
        img = img + rng.normal(0.0, 0.004 * full, img.shape)
        out[name] = np.clip(img, 0, full).astype(np.uint8 if bits == 8 else np.uint16)
    return out


@pytest.fixture(scope="module")
def drr_cameras(phantoms):
    return phantoms.make_cameras(size=(256, 256), pixel=0.75)


@pytest.fixture(scope="module")
def lump_volume(phantoms, lump):
    return phantoms.hu_volume(lump, 1.0)


def test_mask_weight_margin_and_taper():
    d = np.array([-5.0, 0.0, 1.0, 1.5, 2.0, 3.0])
    m = mask_weight(d, 1.0, 1.0)
    np.testing.assert_allclose(m[:3], 1.0)
    assert m[3] == pytest.approx(0.5) and m[4] == 0.0 and m[5] == 0.0
    assert np.all(np.diff(mask_weight(np.linspace(0, 3, 31), 1.0, 1.0)) <= 0)


def test_bone_attenuation_is_bone_minus_soft_tissue(lump, lump_volume):
    att = bone_attenuation(lump, lump_volume, spacing_mm=0.75, margin_mm=1.0, taper_mm=1.0)
    assert att.points.shape[1] == 3 and len(att.points) == len(att.weights)
    assert np.all(att.weights > 0)
    # soft tissue (40 HU) around the bone counts as what the bone displaces: ~nothing outside
    sdf = lump.extra["sdf"]
    outside = sdf.query(att.points) > 0.5
    assert att.weights[outside].sum() < 0.05 * att.total
    # the bone's integrated attenuation: (HU - 0) / 1000 * mu_water over its volume
    import trimesh

    mesh_volume = trimesh.Trimesh(lump.vertices, lump.faces).volume
    mean_hu = att.total / (MU_WATER_PER_MM / 1000.0) / mesh_volume
    assert 350 < mean_hu < 1100


def test_soft_tissue_hu_adds_a_uniform_fill_over_the_mask(lump, lump_volume):
    """A lower ``T`` adds ``-T`` HU wherever the mask holds tissue above it (the mesh's fill)."""
    base = bone_attenuation(lump, lump_volume, spacing_mm=0.75)
    filled = bone_attenuation(lump, lump_volume, spacing_mm=0.75, soft_tissue_hu=-100.0)
    assert len(filled.points) >= len(base.points)
    import trimesh

    mesh_volume = trimesh.Trimesh(lump.vertices, lump.faces).volume
    added_hu_mm3 = (filled.total - base.total) / (MU_WATER_PER_MM / 1000.0)
    # 100 HU over the mesh's inside plus half the 0.5 mm taper shell
    assert 0.95 * 100.0 * mesh_volume < added_hu_mm3 < 1.25 * 100.0 * mesh_volume
    raised = bone_attenuation(lump, lump_volume, spacing_mm=0.75, soft_tissue_hu=100.0)
    assert raised.total < base.total


def test_splat_matches_ray_casting(phantoms, drr_cameras, lump, lump_volume):
    """The splatted line integral agrees with the simulator's ray caster on the same voxels."""
    cam = drr_cameras["cam1"]
    att = bone_attenuation(lump, lump_volume, spacing_mm=0.5, margin_mm=4.0, taper_mm=0.0)
    P, area = depth_projection(cam)
    roi = Roi(0, 0, cam.width, cam.height)
    splat = splat_drr(att.points, att.weights, np.eye(4), P, area, roi, sigma=1.5)
    mu = (MU_WATER_PER_MM * np.maximum(lump_volume.data, 0) / 1000.0).astype(np.float32)
    ray = render_drr(mu, lump_volume.affine, phantoms.rays_of(cam))
    import cv2

    ray = cv2.GaussianBlur(ray.astype(np.float32), (0, 0), 1.5)
    core = ray > 0.5 * ray.max()
    ratio = splat[core].sum() / ray[core].sum()
    assert ratio == pytest.approx(1.0, abs=0.05)
    assert np.corrcoef(splat[core], ray[core])[0, 1] > 0.98


def test_binned_camera_keeps_pixel_centres(drr_cameras):
    cam = drr_cameras["cam1"]
    small = binned_camera(cam, 2)
    X = np.array([[3.0, -4.0, 5.0]])
    u, v = cam.project(X)[0]
    us, vs = small.project(X)[0]
    assert us == pytest.approx((u + 0.5) / 2 - 0.5) and vs == pytest.approx((v + 0.5) / 2 - 0.5)
    img = np.arange(36, dtype=np.float32).reshape(6, 6)
    assert bin_image(img, 2)[0, 0] == pytest.approx(img[:2, :2].mean())


def test_attenuation_candidates():
    x = np.array([[10, 200]], dtype=np.uint8)
    names = [n for n, _ in attenuation_candidates(x, "auto", full_scale=255.0)]
    assert names == ["log-dark", "log-bright", "linear-dark", "linear-bright"]
    (_, dark), (_, bright) = attenuation_candidates(x, "linear", full_scale=255.0)
    assert dark[0, 0] > dark[0, 1]  # dark pixel = more attenuation
    assert bright[0, 1] > bright[0, 0]
    with pytest.raises(ValueError):
        attenuation_candidates(x, "other", full_scale=255.0)


def _register(phantoms, cameras, bones, volumes, images, seed, **options):
    opts = RegistrationOptions(similarity="drr", steps=(2.0, 1.0, 0.5, 0.25), **options)
    registrar = FrameRegistrar(cameras, bones, options=opts, volumes=volumes)
    prepared = registrar.prepare(images, frame=0)
    rng = np.random.default_rng(seed)
    init = {n: phantoms.perturb(np.eye(4), b.centroid, rng) for n, b in bones.items()}
    return registrar.register(prepared, init, frame=0), init


def _errors(tf, centroid):
    from fluorotrack.geometry.transforms import rotation_angle_deg

    c = tf[:3, :3] @ centroid + tf[:3, 3]
    return float(np.linalg.norm(c - centroid)), float(rotation_angle_deg(tf[:3, :3]))


@pytest.mark.parametrize(
    ("bits", "bright", "linear", "intensity", "expected"),
    [
        (16, False, False, "log", "log-dark"),
        (8, True, False, "auto", "bright"),
        (16, False, True, "linear", "linear-dark"),
        (8, True, True, "auto", "bright"),
        (16, False, True, "auto", "dark"),
    ],
)
def test_drr_recovers_pose_for_every_grey_level_mapping(
    phantoms, drr_cameras, lump, lump_volume, bits, bright, linear, intensity, expected
):
    """Bone dark or bright, 8 or 16 bit, log-converted or linear; "auto" finds the polarity.

    ("auto" may read a log-converted frame as linear or the other way round: on gradient
    correlation the two differ little; the polarity is what it must get right.)
    """
    images = render_frames(phantoms, drr_cameras, {"lump": lump}, {"lump": np.eye(4)},
                           bright=bright, bits=bits, linear=linear, seed=bits)
    res, init = _register(phantoms, drr_cameras, {"lump": lump}, {"lump": lump_volume},
                          images, seed=2, drr_coarse_pixel_mm=0.0, intensity=intensity)
    t0, r0 = _errors(init["lump"], lump.centroid)
    t, r = _errors(res.poses["lump"], lump.centroid)
    assert t0 > 1.5 and r0 > 1.5
    for name in res.intensity.values():
        assert name == expected if intensity != "auto" else name.endswith(expected), res.intensity
    assert t < 0.15 and r < 0.3, (t, r)
    assert res.bone_status["lump"] == "ok" and res.status == "ok"
    assert res.scores["lump"] > res.initial_scores["lump"]


@pytest.mark.parametrize("optimizer", ["fd", "analytic"])
@pytest.mark.parametrize(
    ("options", "expected"),
    [
        ({"drr_coarse_step_mm": 0.5}, ("coarse", "coarse", "coarse", "fine")),
        ({"drr_final_pixel_mm": 0.5}, ("coarse", "coarse", "fine", "final")),
    ],
)
def test_drr_levels_follow_the_step_schedule(phantoms, drr_cameras, lump, lump_volume,
                                             options, expected, optimizer):
    """Steps of at least ``drr_coarse_step_mm`` run on the coarse level, those of at most
    ``drr_final_step_mm`` on the final level when it is on, the rest on the fine level
    (recorded per stage in ``stages``), with either optimizer; the pose is still found."""
    images = render_frames(phantoms, drr_cameras, {"lump": lump}, {"lump": np.eye(4)}, seed=3)
    res, _ = _register(phantoms, drr_cameras, {"lump": lump}, {"lump": lump_volume}, images,
                       seed=5, optimizer=optimizer, **options)
    levels = {st["step"]: st["drr_level"] for st in res.stages}
    assert levels == dict(zip((2.0, 1.0, 0.5, 0.25), expected, strict=True)), levels
    t, r = _errors(res.poses["lump"], lump.centroid)
    assert t < 0.25 and r < 0.5, (t, r)


def test_mesh_fill_is_the_final_levels_only(phantoms, drr_cameras, lump, lump_volume):
    """``drr_final_soft_tissue_hu`` < 0 adds the mesh's fill to the final level's points;
    the coarse and fine levels keep the plain CT (``T`` = 0)."""
    images = render_frames(phantoms, drr_cameras, {"lump": lump}, {"lump": np.eye(4)}, seed=3)
    opts = RegistrationOptions(similarity="drr", drr_final_pixel_mm=0.5,
                               drr_final_soft_tissue_hu=-100.0)
    registrar = FrameRegistrar(drr_cameras, {"lump": lump}, options=opts,
                               volumes={"lump": lump_volume})
    prepared = registrar.prepare(images, frame=0)
    totals = {level: registrar.similarity(prepared, [np.eye(4)], coarse=level == "coarse",
                                          final=level == "final").attenuations[0].total
              for level in ("coarse", "fine", "final")}
    plain = bone_attenuation(lump, lump_volume, spacing_mm=0.75).total
    assert totals["coarse"] == pytest.approx(plain, rel=0.05)
    assert totals["fine"] == pytest.approx(plain, rel=0.05)
    assert totals["final"] > 1.1 * totals["fine"]


def test_final_point_px_spaces_the_final_levels_points_only(phantoms, drr_cameras, lump,
                                                            lump_volume):
    """``drr_final_point_px`` sets the final level's point spacing (in its working pixels);
    the fine level keeps ``drr_point_px``; the bone's integrated attenuation stays."""
    images = render_frames(phantoms, drr_cameras, {"lump": lump}, {"lump": np.eye(4)}, seed=3)
    got = {}
    for final_px in (0.0, 2.0):
        opts = RegistrationOptions(similarity="drr", drr_final_pixel_mm=0.5,
                                   drr_final_point_px=final_px)
        registrar = FrameRegistrar(drr_cameras, {"lump": lump}, options=opts,
                                   volumes={"lump": lump_volume})
        prepared = registrar.prepare(images, frame=0)
        got[final_px] = {level: registrar.similarity(prepared, [np.eye(4)],
                                                     final=level == "final").attenuations[0]
                         for level in ("fine", "final")}
    plain, wide = got[0.0], got[2.0]
    assert wide["fine"].spacing_mm == plain["fine"].spacing_mm
    # spacings are snapped to steps of 2.5 % (drr_levels)
    assert wide["final"].spacing_mm == pytest.approx(2.0 * plain["final"].spacing_mm, rel=0.03)
    assert len(wide["final"].points) < 0.2 * len(plain["final"].points)
    assert wide["final"].total == pytest.approx(plain["final"].total, rel=0.03)


def test_drr_level_options_are_checked():
    with pytest.raises(InputError, match="drr_coarse_step_mm"):
        RegistrationOptions(similarity="drr", drr_coarse_step_mm=0.0)
    with pytest.raises(InputError, match="drr_final_pixel_mm"):
        RegistrationOptions(similarity="drr", drr_final_pixel_mm=-1.0)
    with pytest.raises(InputError, match="drr_final_point_px"):
        RegistrationOptions(similarity="drr", drr_final_point_px=-1.0)


def test_drr_two_bones_one_without_volume(phantoms, drr_cameras, lump_volume):
    """Overlapping bones in view; the one without a volume is its uniform path length."""
    a = phantoms.make_bone("a", offset=(0.0, -12.0, -14.0))
    b = phantoms.make_bone("b", offset=(0.0, 12.0, 14.0))
    bones = {"a": a, "b": b}
    truth = {"a": np.eye(4), "b": np.eye(4)}
    images = render_frames(phantoms, drr_cameras, bones, truth, seed=4)
    res, _ = _register(phantoms, drr_cameras, bones, {"a": phantoms.hu_volume(a, 1.0)}, images,
                       seed=6, drr_coarse_pixel_mm=0.0)
    t, r = _errors(res.poses["a"], a.centroid)
    assert t < 0.25 and r < 0.5, (t, r)
    t, r = _errors(res.poses["b"], b.centroid)
    assert t < 0.6 and r < 1.5, (t, r)


def test_penalty_relative_to_the_ct_arrangement(phantoms):
    a = phantoms.make_bone("a", offset=(0.0, -14.0, 0.0))
    b = phantoms.make_bone("b", offset=(0.0, 14.0, 0.0))
    penalty = PenetrationPenalty(0.5, tolerance=0.1)
    penalty.prepare([a, b])
    plain = penalty.depth(a, np.eye(4), b, np.eye(4))
    assert plain > 0.5  # the segmented meshes overlap in the CT
    reference = penalty.set_reference([a, b])
    assert reference[("a", "b")] == pytest.approx(plain + 0.1)
    assert penalty.depth(a, np.eye(4), b, np.eye(4)) == 0.0
    moved = np.eye(4)
    moved[1, 3] = -1.0  # b pushed 1 mm further into a
    assert penalty.depth(a, np.eye(4), b, moved) == pytest.approx(1.0 - 0.1, abs=0.15)


def test_bone_status_rules():
    cams = {"cam1": 0.5, "cam2": 0.4}
    assert bone_status(0.8, 0.9, cams, converged=True, lost_score=0.1,
                       drop_tolerance=0.02) == "ok"
    assert bone_status(0.8, 0.9, cams, converged=False, lost_score=0.1,
                       drop_tolerance=0.02) == "unconverged"
    assert bone_status(0.95, 0.9, cams, converged=True, lost_score=0.1,
                       drop_tolerance=0.02) == "worse"
    assert bone_status(0.8, 0.9, {"cam1": 0.85, "cam2": 0.05}, converged=True,
                       lost_score=0.1, drop_tolerance=0.02) == "lost"


def test_default_uses_drr_only_when_every_bone_has_a_volume(tmp_path):
    from types import SimpleNamespace

    from fluorotrack.registration.options import (
        RECOMMENDED_SETTINGS,
        RECOMMENDED_WITH_VOLUMES,
        recommended_settings,
    )

    with_volume = SimpleNamespace(volume=tmp_path / "a.nii.gz")
    without = SimpleNamespace(volume=None)
    both = SimpleNamespace(bones={"a": with_volume, "b": with_volume})
    one = SimpleNamespace(bones={"a": with_volume, "b": without})
    assert recommended_settings(both) == RECOMMENDED_WITH_VOLUMES
    assert recommended_settings(one) == RECOMMENDED_SETTINGS
    assert RECOMMENDED_WITH_VOLUMES["similarity"] == "drr"
    RegistrationOptions.from_mapping(RECOMMENDED_WITH_VOLUMES)  # valid settings
    # solved on the analytic gradient where every bone has a volume, else by fd
    assert RegistrationOptions.from_mapping(RECOMMENDED_WITH_VOLUMES).use_analytic([True, True])
    assert not RegistrationOptions.from_mapping(RECOMMENDED_WITH_VOLUMES).use_analytic(
        [True, False])
