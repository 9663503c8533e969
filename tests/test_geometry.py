"""Round trips and conventions of rus_gym.geometry; these would catch a transposed rotation or a swapped
quaternion order."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rus_gym import geometry as g

angle = st.floats(-np.pi, np.pi, allow_nan=False)
half = st.floats(-np.pi / 2, np.pi / 2, allow_nan=False)
# neighbourhood of gimbal lock: ry within 1e-3 rad of ±π/2 (and exactly at it)
near_lock = st.one_of(
    st.floats(np.pi / 2 - 1e-3, np.pi / 2), st.floats(-np.pi / 2, -np.pi / 2 + 1e-3),
    st.sampled_from([np.pi / 2, -np.pi / 2]),
)
quat = st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(
    lambda q: np.linalg.norm(q) > 1e-3)


def random_rotation(seed: int) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=4)
    return g.matrix_from_quat(q)


def test_elementary_rotations_are_right_handed():
    # Rz(90°) maps x to y, Ry(90°) maps z to x, Rx(90°) maps y to z
    np.testing.assert_allclose(g.rotz(np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(g.roty(np.pi / 2) @ [0, 0, 1], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(g.rotx(np.pi / 2) @ [0, 1, 0], [0, 0, 1], atol=1e-12)


def test_tang_eq3_on_a_known_matrix():
    # R = Rz(30°) Ry(20°) Rx(10°); Eq. 3 with 1-based indices gives back exactly these angles.
    rx, ry, rz = np.deg2rad([10.0, 20.0, 30.0])
    R = g.rotz(rz) @ g.roty(ry) @ g.rotx(rx)
    assert np.isclose(np.arctan2(R[1, 0], R[0, 0]), rz)  # rz = atan2(R21, R11)
    assert np.isclose(-np.arcsin(R[2, 0]), ry)  # ry = -asin(R31)
    assert np.isclose(np.arctan2(R[2, 1], R[2, 2]), rx)  # rx = atan2(R32, R33)
    np.testing.assert_allclose(g.euler_zyx_from_matrix(R), (rx, ry, rz), atol=1e-12)
    # the transposed matrix is a different rotation with different angles
    assert not np.allclose(g.euler_zyx_from_matrix(R.T), (rx, ry, rz), atol=1e-3)


@given(angle, half, angle)
def test_euler_zyx_round_trip(rx, ry, rz):
    R = g.matrix_from_euler_zyx(rx, ry, rz)
    back = g.matrix_from_euler_zyx(*g.euler_zyx_from_matrix(R))
    np.testing.assert_allclose(back, R, atol=1e-9)


@given(angle, near_lock, angle)
def test_euler_zyx_round_trip_near_gimbal_lock(rx, ry, rz):
    R = g.matrix_from_euler_zyx(rx, ry, rz)
    ex = g.euler_zyx_from_matrix(R)
    np.testing.assert_allclose(g.matrix_from_euler_zyx(*ex), R, atol=1e-7)
    assert -np.pi / 2 <= ex[1] <= np.pi / 2


@given(quat)
def test_quaternion_round_trip_and_order(q):
    q = np.asarray(q) / np.linalg.norm(q)
    R = g.matrix_from_quat(q)
    q2 = g.quat_from_matrix(R)
    assert q2[3] >= 0
    np.testing.assert_allclose(np.abs(q2 @ q), 1.0, atol=1e-9)  # same rotation up to sign
    np.testing.assert_allclose(g.matrix_from_quat(q2), R, atol=1e-9)


def test_quaternion_is_xyzw():
    # 90° about z: (x, y, z, w) = (0, 0, sin45, cos45)
    s = np.sqrt(0.5)
    np.testing.assert_allclose(g.matrix_from_quat([0, 0, s, s]), g.rotz(np.pi / 2), atol=1e-12)
    np.testing.assert_allclose(g.quat_from_matrix(g.rotx(np.pi / 2)), [s, 0, 0, s], atol=1e-12)
    # the (w, x, y, z) reading of the same numbers would be a rotation about x
    assert not np.allclose(g.matrix_from_quat([s, 0, 0, s]), g.rotz(np.pi / 2))


@given(angle, half, angle)
def test_uvw_is_fixed_axis_xyz(u, v, w):
    # Huang Eq. 1: rotate about fixed X by W, then fixed Y by V, then fixed Z by U.
    R_fixed = np.eye(3)
    for step in (g.rotx(w), g.roty(v), g.rotz(u)):
        R_fixed = step @ R_fixed  # a rotation about a fixed axis multiplies from the left
    np.testing.assert_allclose(g.matrix_from_uvw(u, v, w), R_fixed, atol=1e-12)
    np.testing.assert_allclose(g.matrix_from_uvw(*g.uvw_from_matrix(R_fixed)), R_fixed, atol=1e-9)


@settings(max_examples=50)
@given(st.integers(0, 10_000), st.lists(st.floats(-2, 2), min_size=3, max_size=3))
def test_transform_inverse_and_composition(seed, t):
    T_a_b = g.transform(random_rotation(seed), t)
    T_b_c = g.transform(random_rotation(seed + 1), [0.1, -0.2, 0.3])
    np.testing.assert_allclose(g.invert(T_a_b) @ T_a_b, np.eye(4), atol=1e-12)
    p_c = np.array([0.3, 0.2, -0.1])
    p_a = g.apply(T_a_b @ T_b_c, p_c)
    np.testing.assert_allclose(p_a, g.apply(T_a_b, g.apply(T_b_c, p_c)), atol=1e-12)


@given(st.integers(0, 10_000))
def test_pose_vectors_round_trip(seed):
    T = g.transform(random_rotation(seed), [0.4, -0.1, 0.25])
    np.testing.assert_allclose(g.transform_from_pose6(g.pose6_from_transform(T)), T, atol=1e-9)
    p7 = g.pose7_from_transform(T)
    assert p7.shape == (7,)
    np.testing.assert_allclose(g.transform_from_pose7(p7), T, atol=1e-9)


def test_rotation_about_matches_elementary():
    np.testing.assert_allclose(g.rotation_about([0, 0, 2.0], 0.7), g.rotz(0.7), atol=1e-12)


@pytest.mark.parametrize(
    ("fn", "arg", "match"),
    [
        (g.as_rotation, np.eye(4), "shape"),
        (g.as_rotation, np.diag([1.0, 1.0, -1.0]), "proper rotation"),
        (g.as_rotation, 2 * np.eye(3), "proper rotation"),
        (g.matrix_from_quat, [0, 0, 0, 0], "non-zero"),
        (g.matrix_from_quat, [0, 0, 1], r"\(x, y, z, w\)"),
        (g.transform_from_pose6, [0, 0, 0, np.nan, 0, 0], "finite"),
        (g.rotation_about, [0, 0, 0], "non-zero"),
    ],
)
def test_bad_input_is_named(fn, arg, match):
    with pytest.raises(ValueError, match=match):
        fn(arg) if fn is not g.rotation_about else fn(arg, 1.0)


@given(st.integers(0, 10_000), st.floats(0.0, 1.0))
def test_interpolate_transform_is_geodesic(seed, u):
    T0 = g.transform(random_rotation(seed), [0.0, 0.0, 0.0])
    T1 = g.transform(random_rotation(seed + 7), [1.0, 2.0, 3.0])
    Tu = g.interpolate_transform(T0, T1, u)
    np.testing.assert_allclose(Tu[:3, 3], [u, 2 * u, 3 * u], atol=1e-12)
    g.as_rotation(Tu[:3, :3])
    # the angle from T0 grows linearly along the geodesic: angle(T0, Tu) = u * angle(T0, T1)
    def ang(A, B):
        return np.arccos(np.clip((np.trace(A[:3, :3].T @ B[:3, :3]) - 1) / 2, -1, 1))
    assert ang(T0, Tu) == pytest.approx(u * ang(T0, T1), abs=1e-6)
    np.testing.assert_allclose(g.interpolate_transform(T0, T1, 1.0), T1, atol=1e-9)
