import math

import numpy as np
import pytest

from fluorotrack.errors import InputError
from fluorotrack.report.kinematics import helical_axes, lowpass, relative_kinematics


def rx(deg):
    a = math.radians(deg)
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


def ry(deg):
    a = math.radians(deg)
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def rz(deg):
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def tf(rot, trans):
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = trans
    return out


ANAT_A = tf(rz(10.0), [5.0, 0.0, 1.0])
ANAT_B = tf(rx(25.0), [-3.0, 2.0, 0.0])


def _joint(theta, phi, psi, trans):
    """Poses of A and B (world) for the given relative angles/translations per frame."""
    tf_world_b = tf(ry(-30.0) @ rz(50.0), [10.0, -20.0, 300.0])
    pa, pb = {}, {}
    for k, (t, p, s, d) in enumerate(zip(theta, phi, psi, trans, strict=True)):
        rel = tf(ry(p) @ rx(t) @ rz(s), d)
        pb[k] = tf_world_b
        pa[k] = tf_world_b @ ANAT_B @ rel @ np.linalg.inv(ANAT_A)
    return pa, pb


def test_relative_angles_and_zeroing():
    n = 8
    theta = np.linspace(0.0, 4.0, n)
    phi = np.linspace(10.0, -6.0, n)
    psi = np.linspace(-2.0, 2.0, n)
    trans = np.column_stack([np.linspace(0, 3, n), np.ones(n), np.zeros(n)])
    pa, pb = _joint(theta, phi, psi, trans)
    kin = relative_kinematics(pa, pb, ANAT_A, ANAT_B, name="j", moving="A", reference="B")
    np.testing.assert_allclose(kin.angles_deg, np.column_stack([theta, phi, psi]), atol=1e-9)
    np.testing.assert_allclose(kin.translation_mm, trans, atol=1e-9)
    # zeroing: a pure rotation about y on top of a fixed offset R0 reads as phi only
    r0 = ry(5.0) @ rx(7.0) @ rz(-3.0)
    tf_world_b = np.eye(4)
    pa2 = {k: ANAT_B @ tf(r0 @ ry(2.0 * k), [0, 0, k]) @ np.linalg.inv(ANAT_A) for k in range(5)}
    pb2 = {k: tf_world_b for k in range(5)}
    kin0 = relative_kinematics(pa2, pb2, ANAT_A, ANAT_B, zero_frame=2)
    expected = np.column_stack([np.zeros(5), 2.0 * (np.arange(5) - 2), np.zeros(5)])
    np.testing.assert_allclose(kin0.angles_deg, expected, atol=1e-9)
    np.testing.assert_allclose(kin0.translation_mm[:, 2], np.arange(5) - 2.0, atol=1e-9)
    with pytest.raises(InputError, match="zero-frame"):
        relative_kinematics(pa2, pb2, ANAT_A, ANAT_B, zero_frame=9)


def test_lowpass_zero_phase_and_gaps():
    fs = 100.0
    t = np.arange(200) / fs
    slow = np.sin(2 * np.pi * 1.0 * t)
    noisy = slow + 0.3 * np.sin(2 * np.pi * 30.0 * t)
    out = lowpass(noisy, np.arange(200), 5.0, fs)
    assert np.max(np.abs(out[20:-20] - slow[20:-20])) < 0.02
    frames = np.concatenate([np.arange(100), np.arange(105, 110), [120, 121]])
    vals = np.concatenate([noisy[:100], noisy[105:110], noisy[120:122]])
    out2 = lowpass(vals, frames, 5.0, fs)
    # runs are filtered separately: the first as if alone, the too-short last one not at all
    np.testing.assert_allclose(out2[:100], lowpass(vals[:100], frames[:100], 5.0, fs))
    assert not np.allclose(out2[100:105], vals[100:105])
    np.testing.assert_array_equal(out2[105:], vals[105:])
    with pytest.raises(InputError, match="frame_rate"):
        lowpass(vals, frames, 5.0, None)
    with pytest.raises(InputError, match="Nyquist"):
        lowpass(vals, frames, 60.0, fs)


def test_helical_axis_of_a_known_screw():
    n = np.array([1.0, 2.0, 2.0]) / 3.0
    point = np.array([10.0, -5.0, 3.0])
    point = point - (point @ n) * n  # closest point of the axis to the origin
    angle = 12.0
    slide = 1.5
    k = np.array([[0, -n[2], n[1]], [n[2], 0, -n[0]], [-n[1], n[0], 0]])
    a = math.radians(angle)
    rot = np.eye(3) + math.sin(a) * k + (1 - math.cos(a)) * k @ k
    step = tf(rot, point - rot @ point + slide * n)
    start = tf(rz(20.0), [1.0, 2.0, 3.0])
    tfs = np.stack([start, step @ start, step @ step @ start])
    hx = helical_axes(np.array([0, 1, 2]), tfs)
    np.testing.assert_array_equal(hx.frames, [[0, 1], [1, 2]])
    np.testing.assert_allclose(hx.angle_deg, [angle, angle], atol=1e-9)
    np.testing.assert_allclose(hx.axis, [n, n], atol=1e-9)
    np.testing.assert_allclose(hx.point, [point, point], atol=1e-8)
    np.testing.assert_allclose(hx.translation_mm, [slide, slide], atol=1e-9)
    still = helical_axes(np.array([0, 1]), np.stack([start, start]))
    assert np.all(np.isnan(still.axis))
