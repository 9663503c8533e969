import numpy as np
import open3d as o3d
import pytest

from rus_gym.errors import DegenerateInputError, UnknownNameError
from rus_gym.geometry import invert, rotation_about, rotz, transform
from rus_gym.pipeline import (
    passthrough,
    preprocess,
    prior_from_keypoints,
    register_views,
    remove_small_clusters,
    remove_statistical_outliers,
    to_cloud,
    to_points,
    voxel_downsample,
)
from rus_gym.pipeline.synthetic import SyntheticTorso, synthetic_views


def test_to_cloud_validation():
    with pytest.raises(DegenerateInputError):
        to_cloud(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        to_cloud(np.array([[0, 0, np.nan]]))
    with pytest.raises(ValueError, match="N×3"):
        to_cloud(np.zeros((5, 2)))


def test_passthrough_and_frame():
    p = np.array([[0, 0, 0.1], [0, 0, 0.5], [0, 0, 1.0]])
    assert len(passthrough(p, 0.2, 0.8).points) == 1
    T = transform(t=[0, 0, -0.4])  # filter frame sits 0.4 m higher
    kept = to_points(passthrough(p, 0.0, 0.2, T))
    np.testing.assert_allclose(kept, [[0, 0, 0.5]])
    with pytest.raises(DegenerateInputError, match="pass-through"):
        passthrough(p, 2.0, 3.0)
    with pytest.raises(ValueError, match="z_min"):
        passthrough(p, 1.0, 0.0)


@pytest.mark.parametrize("cluster_voxel", [None, 0.01])
def test_voxel_dbscan_sor(cluster_voxel):
    rng = np.random.default_rng(0)
    plane = np.column_stack([rng.uniform(0, 0.3, 20000), rng.uniform(0, 0.3, 20000), np.zeros(20000)])
    blob = rng.normal([0.6, 0.6, 0.2], 0.003, (60, 3))
    fliers = rng.uniform([0, 0, 0.05], [0.3, 0.3, 0.3], (15, 3))
    c = voxel_downsample(np.concatenate([plane, blob, fliers]), 0.005)
    n = len(c.points)
    assert 3000 < n < 4000
    eps = 0.0125 if cluster_voxel is None else 0.025
    c2 = to_points(remove_small_clusters(c, eps=eps, min_points=6, cluster_voxel=cluster_voxel))
    assert not np.any(np.linalg.norm(c2 - [0.6, 0.6, 0.2], axis=1) < 0.05)  # blob gone
    c3 = to_points(remove_statistical_outliers(c2, 20, 2.0))
    assert np.abs(c3[:, 2]).max() < 1e-9  # fliers gone, plane kept
    assert c3.shape[0] > 0.95 * 3600


def _err(T_est, T_true):
    E = T_est @ invert(T_true)
    return np.linalg.norm(E[:3, 3]), np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1))


def test_register_views_recovers_calibration_error():
    rng = np.random.default_rng(3)
    views, kp, truth = synthetic_views(rng, n_views=2, points_per_view=80_000)
    clean = [preprocess(v, (0.05, 0.4), 0.005) for v in views]
    r = register_views(clean[1], clean[0])
    dt, da = _err(r.T_target_source, truth[1])
    assert dt < 1.5e-3 and da < np.deg2rad(0.2)
    assert r.fitness > 0.9


def test_register_views_flip_is_ruled_out_by_prior():
    rng = np.random.default_rng(4)
    views, _, _ = synthetic_views(rng, n_views=1, points_per_view=80_000)
    tgt = preprocess(views[0], (0.05, 0.4), 0.005)
    pts = to_points(tgt)
    c = pts.mean(axis=0)
    # source = target turned by 180° about the vertical through its centre (the symmetric solution)
    T_true = transform(rotz(np.pi), c) @ transform(t=-c)
    src = to_cloud((pts - T_true[:3, 3]) @ T_true[:3, :3])  # T_true maps src onto tgt
    prior = transform(rotation_about([0, 0, 1], np.pi + 0.05), c) @ transform(t=-c)  # camera poses, 3° off
    r = register_views(src, tgt, prior=prior)
    dt, da = _err(r.T_target_source, T_true)
    assert da < np.deg2rad(1.0) and dt < 0.003
    # forcing the prior start works as well
    r2 = register_views(src, tgt, prior=prior, max_prior_angle=0.0)
    assert not r2.used_ransac
    assert _err(r2.T_target_source, T_true)[1] < np.deg2rad(1.0)
    with pytest.raises(UnknownNameError):
        register_views(src, tgt, icp="point_to_line")


def test_prior_from_keypoints():
    kp = SyntheticTorso().keypoints()
    T = transform(rotation_about([0.2, 1, 0.1], 0.7), [0.1, -0.2, 0.3])
    moved = kp @ T[:3, :3].T + T[:3, 3]
    np.testing.assert_allclose(prior_from_keypoints(kp, moved), T, atol=1e-9)


def test_open3d_cloud_is_accepted():
    c = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.random.default_rng(0).random((100, 3))))
    assert 1 < len(voxel_downsample(c, 0.5).points) <= 27  # grid anchored at the min bound


def test_fuse_views_merges_registered_views():
    from rus_gym.pipeline import fuse_views

    rng = np.random.default_rng(5)
    views, _, truth = synthetic_views(rng, n_views=2, points_per_view=60_000)
    clean = [preprocess(v, (0.05, 0.4), 0.005) for v in views]
    merged, T = fuse_views(clean)
    assert len(T) == 2 and np.allclose(T[0], np.eye(4))
    assert _err(T[1], truth[1])[0] < 2e-3
    n0 = len(clean[0].points)
    assert n0 <= len(merged.points) < n0 + len(clean[1].points)  # overlapping voxels merged
    with pytest.raises(DegenerateInputError):
        fuse_views([])


def test_synthetic_views_contract():
    views, kp, truth = synthetic_views(np.random.default_rng(0), n_views=2, points_per_view=20_000, noise=0.0)
    assert [v.shape for v in views] == [(20_000, 3), (20_000, 3)]
    t = SyntheticTorso()
    np.testing.assert_allclose(kp[:, 2], t.surface_z(kp[:, 0], kp[:, 1]))
    # without noise, mapping view 1 back with its truth puts skin points exactly on the surface
    back = views[1] @ truth[1][:3, :3].T + truth[1][:3, 3]
    sel = (np.abs(back[:, 0]) < 0.15) & (back[:, 1] < 0.0) & (back[:, 1] > -0.7) & (back[:, 2] > 0.1)
    on_skin = back[sel]
    resid = np.abs(on_skin[:, 2] - t.surface_z(on_skin[:, 0], on_skin[:, 1]))
    assert np.median(resid) < 1e-9
    with pytest.raises(ValueError, match="n_views"):
        synthetic_views(np.random.default_rng(0), n_views=0)
