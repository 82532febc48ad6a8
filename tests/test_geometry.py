"""SE(3)/SO(3) helpers: property tests for inverse, composition and round trips."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from agrt.errors import GeometryError
from agrt.geometry import (
    T_to_pose9, exp_SO3, interpolate_T, inv_T, is_rigid, log_SO3, make_T, matrix_to_quat, matrix_to_rot6d,
    matrix_to_rpy, pose9_to_T, pose_error, quat_to_matrix, rot6d_to_matrix, rpy_to_matrix, slerp,
    transform_points,
)

angles = st.floats(-np.pi, np.pi, allow_nan=False)
vec3 = st.tuples(*[st.floats(-2, 2, allow_nan=False)] * 3)
rotvec = st.tuples(*[st.floats(-3.0, 3.0, allow_nan=False)] * 3)


def _T(w, p):
    return make_T(exp_SO3(np.array(w)), np.array(p))


@settings(max_examples=200, deadline=None)
@given(rotvec, vec3)
def test_inverse_composes_to_identity(w, p):
    T = _T(w, p)
    assert is_rigid(T)
    np.testing.assert_allclose(T @ inv_T(T), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(inv_T(T) @ T, np.eye(4), atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(rotvec, vec3, rotvec, vec3)
def test_composition_maps_points_like_chained_transforms(w1, p1, w2, p2):
    T_a_b, T_b_c = _T(w1, p1), _T(w2, p2)
    pts = np.array([[0.1, -0.2, 0.3], [1.0, 0.0, -1.0]])
    np.testing.assert_allclose(transform_points(T_a_b @ T_b_c, pts),
                               transform_points(T_a_b, transform_points(T_b_c, pts)), atol=1e-12)
    np.testing.assert_allclose(inv_T(T_a_b @ T_b_c), inv_T(T_b_c) @ inv_T(T_a_b), atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(rotvec)
def test_rot6d_round_trip(w):
    R = exp_SO3(np.array(w))
    np.testing.assert_allclose(rot6d_to_matrix(matrix_to_rot6d(R)), R, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.tuples(*[st.floats(-5, 5, allow_nan=False)] * 6))
def test_rot6d_gram_schmidt_gives_a_rotation(r6):
    r6 = np.array(r6)
    a, b = r6[:3], r6[3:]
    na = np.linalg.norm(a)
    ortho = np.linalg.norm(b - (b @ a) * a / na**2) if na > 0 else 0.0  # part of b off a's line
    assume(not (1e-7 < na < 1e-5) and not (1e-7 < ortho < 1e-5))  # skip the threshold band
    if na < 1e-6 or ortho < 1e-6:
        with pytest.raises(GeometryError):
            rot6d_to_matrix(r6)
        return
    R = rot6d_to_matrix(r6)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
    assert abs(np.linalg.det(R) - 1) < 1e-9
    np.testing.assert_allclose(R[:, 0], a / np.linalg.norm(a), atol=1e-9)  # first column kept


@settings(max_examples=200, deadline=None)
@given(rotvec)
def test_quaternion_round_trip(w):
    R = exp_SO3(np.array(w))
    q = matrix_to_quat(R)
    assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
    np.testing.assert_allclose(quat_to_matrix(q), R, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(angles, st.floats(-1.5, 1.5), angles)
def test_rpy_round_trip(r, p, y):
    R = rpy_to_matrix([r, p, y])
    np.testing.assert_allclose(rpy_to_matrix(matrix_to_rpy(R)), R, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(rotvec)
def test_log_exp_round_trip(w):
    R = exp_SO3(np.array(w))
    np.testing.assert_allclose(exp_SO3(log_SO3(R)), R, atol=1e-7)


@settings(max_examples=100, deadline=None)
@given(rotvec, vec3, rotvec, vec3, st.floats(0, 1))
def test_interpolation_endpoints_and_geodesic(w0, p0, w1, p1, s):
    T0, T1 = _T(w0, p0), _T(w1, p1)
    np.testing.assert_allclose(interpolate_T(T0, T1, 0.0), T0, atol=1e-7)
    np.testing.assert_allclose(interpolate_T(T0, T1, 1.0), T1, atol=1e-6)
    Ts = interpolate_T(T0, T1, s)
    _, a01 = pose_error(T0, T1)
    _, a0s = pose_error(T0, Ts)
    if np.pi - a01 > 1e-3:  # the geodesic is unique away from a half turn
        assert abs(a0s - s * a01) < 1e-6
    np.testing.assert_allclose(slerp(T0[:3, :3], T1[:3, :3], s), Ts[:3, :3], atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(rotvec, vec3)
def test_pose9_round_trip(w, p):
    T = _T(w, p)
    np.testing.assert_allclose(pose9_to_T(T_to_pose9(T)), T, atol=1e-12)


def test_degenerate_inputs_raise():
    with pytest.raises(GeometryError, match="non-finite"):
        rot6d_to_matrix([np.nan, 0, 0, 0, 1, 0])
    with pytest.raises(GeometryError, match="parallel"):
        rot6d_to_matrix([1, 0, 0, 2, 0, 0])
    with pytest.raises(GeometryError, match="last axis of 9"):
        pose9_to_T(np.zeros(7))
    with pytest.raises(GeometryError, match="zero or non-finite norm"):
        quat_to_matrix([0, 0, 0, 0])
    assert not is_rigid(np.diag([1, 1, 2, 1.0]))
