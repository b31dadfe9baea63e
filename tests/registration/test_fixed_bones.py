"""Fixed bones of a registration: not optimised, returned unchanged, obstacles of the penalty.

Two touching phantom bones; the images show ``a`` moved 5 mm into ``b``'s place, ``b`` where
it is. Registered alone, ``a`` follows its image into ``b``; registered with ``b`` fixed, the
penetration penalty keeps it out, on every solver path (finite differences, the analytic
``pathlength`` and ``drr`` solves).
"""

from __future__ import annotations

import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.models.sdf import penetration_depth
from fluorotrack.registration.solve import FrameRegistrar, RegistrationOptions

PATHS = [("paper", "fd"), ("pathlength", "fd"), ("pathlength", "analytic"), ("drr", "fd"),
         ("drr", "analytic")]


@pytest.fixture(scope="module")
def scene(phantoms):  # noqa: ANN001, ANN201
    cameras = phantoms.make_cameras(size=(200, 200), pixel=1.0)
    bones = {"a": phantoms.make_bone("a", offset=(0.0, -15.5, 0.0)),
             "b": phantoms.make_bone("b", offset=(0.0, 15.5, 0.0))}
    into_b = np.eye(4)
    into_b[1, 3] = 5.0
    images = phantoms.render_images(cameras, bones, {"a": into_b, "b": np.eye(4)}, seed=2)
    log_images = phantoms.log_converted(images)  # the pathlength mode's frames
    volumes = {n: phantoms.hu_volume(b, texture=0.0) for n, b in bones.items()}
    return cameras, bones, images, log_images, volumes


def _registrar(scene, similarity, optimizer, names):  # noqa: ANN001, ANN202
    cameras, bones, images, log_images, volumes = scene
    opts = RegistrationOptions(similarity=similarity, optimizer=optimizer, min_contour_px=10.0,
                               drr_coarse_pixel_mm=0.0, steps=(2.0, 1.0, 0.5))
    registrar = FrameRegistrar(cameras, {n: bones[n] for n in names}, options=opts,
                               volumes={n: volumes[n] for n in names})
    frames = log_images if similarity == "pathlength" else images
    return registrar, registrar.prepare(frames, frame=0)


@pytest.mark.parametrize(("similarity", "optimizer"), PATHS)
def test_a_moving_bone_is_not_pushed_into_a_fixed_one(scene, similarity, optimizer):  # noqa: ANN001
    bones = scene[1]
    start = {"a": np.eye(4), "b": np.eye(4)}
    alone, prepared = _registrar(scene, similarity, optimizer, ["a"])
    free = alone.register(prepared, {"a": start["a"]}).poses["a"]
    # the images pull `a` into `b`'s place (the test can fail)
    assert penetration_depth(bones["a"], free, bones["b"], start["b"]) > 2.0
    registrar, prepared = _registrar(scene, similarity, optimizer, ["a", "b"])
    res = registrar.register(prepared, start, frame=3, fixed=["b"])
    assert np.array_equal(res.poses["b"], start["b"])  # returned unchanged, bit for bit
    assert res.poses["b"] is not start["b"]
    depth = penetration_depth(bones["a"], res.poses["a"], bones["b"], res.poses["b"])
    assert depth < 0.6, depth  # the penalty's 0 mm tolerance plus its last step's slack
    assert res.poses["a"][1, 3] > 0.2  # `a` did move towards its image, up to `b` (gap < 1.5)
    assert set(res.penetration) == {"a|b"} and res.frame == 3


def test_fixed_bones_are_checked(scene):  # noqa: ANN001
    registrar, prepared = _registrar(scene, "pathlength", "fd", ["a", "b"])
    start = {"a": np.eye(4), "b": np.eye(4)}
    with pytest.raises(InputError, match="no bone named c"):
        registrar.register(prepared, start, fixed=["c"])
    with pytest.raises(InputError, match="every bone is fixed"):
        registrar.register(prepared, start, fixed=["a", "b"])
