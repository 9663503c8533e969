import numpy as np
import pytest

from rus_gym.geometry import euler_zyx_from_matrix, matrix_from_euler_zyx, rotation_about
from rus_gym.pipeline import probe_poses, surface_normals


def _tilted_plane(rng, n=5000):
    R = rotation_about([1.0, 0.5, 0.0], 0.4)
    local = np.column_stack([rng.uniform(-0.1, 0.1, n), rng.uniform(-0.1, 0.1, n), np.zeros(n)])
    return local @ R.T, R[:, 2]


def test_normals_are_plane_normal_towards_viewpoint():
    rng = np.random.default_rng(0)
    pts, n = _tilted_plane(rng)
    q = pts[:10]
    up = surface_normals(q, pts, viewpoint=2 * n)
    np.testing.assert_allclose(up, np.tile(n, (10, 1)), atol=1e-9)
    down = surface_normals(q, pts, viewpoint=-2 * n)
    np.testing.assert_allclose(down, -up, atol=1e-9)  # Eq. 10 decides the side


def test_probe_frames():
    rng = np.random.default_rng(1)
    pts, n = _tilted_plane(rng)
    R = rotation_about([1.0, 0.5, 0.0], 0.4)
    line = np.column_stack([np.linspace(-0.05, 0.05, 11), np.zeros(11), np.zeros(11)]) @ R.T
    line[:, :] += 1e-4 * n  # slightly off the surface, as a fitted curve would be
    pp = probe_poses(line, pts, viewpoint=n)
    tangent = R[:, 0]
    for i in range(11):
        Rt = pp.R_tang[i]
        np.testing.assert_allclose(Rt.T @ Rt, np.eye(3), atol=1e-12)
        assert np.linalg.det(Rt) == pytest.approx(1.0)
        np.testing.assert_allclose(Rt[:, 2], n, atol=1e-9)  # Z = outward normal
        np.testing.assert_allclose(Rt[:, 1], tangent, atol=1e-9)  # Y along the path
        # Eq. 3-4 round trip
        np.testing.assert_allclose(matrix_from_euler_zyx(*pp.pose6[i, 3:]), Rt, atol=1e-12)
        assert tuple(pp.pose6[i, 3:]) == pytest.approx(euler_zyx_from_matrix(Rt))
        T = pp.T_ref_probe[i]
        np.testing.assert_allclose(T[:3, 2], -n, atol=1e-9)  # beam into the body
        np.testing.assert_allclose(T[:3, 0], tangent, atol=1e-9)  # array along the path
        np.testing.assert_allclose(T[:3, 1], Rt[:, 0], atol=1e-12)  # image normal = Tang's X
        np.testing.assert_allclose(T[:3, 3], line[i])


def test_probe_pose_errors():
    rng = np.random.default_rng(2)
    pts, n = _tilted_plane(rng, 200)
    with pytest.raises(ValueError, match="viewpoint"):
        surface_normals(pts[:3], pts, viewpoint=[np.nan, 0, 0])
    with pytest.raises(ValueError, match="path_points"):
        probe_poses(np.zeros((2, 2)), pts, n)
