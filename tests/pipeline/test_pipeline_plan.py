import numpy as np
import pytest

from rus_gym.errors import DegenerateInputError
from rus_gym.geometry import invert
from rus_gym.pipeline import PlanParams, plan_cardiac
from rus_gym.pipeline.synthetic import SyntheticTorso, synthetic_views


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(7)
    views, kp, truth = synthetic_views(rng, n_views=2, points_per_view=150_000)
    return views, kp, truth, plan_cardiac(views, kp, PlanParams(n_paths=4))


def test_plan_geometry(scene):
    views, kp, truth, plan = scene
    torso = SyntheticTorso()
    assert len(plan.paths) == 4
    E = plan.view_transforms[1] @ invert(truth[1])
    assert np.linalg.norm(E[:3, 3]) < 2e-3
    # ROI on the subject's left chest, below the shoulders
    c = plan.corners
    assert np.all(c[:, 0] > -0.01) and np.all(c[:, 1] < -0.1) and np.all(c[:, 1] > -0.3)
    for p in plan.paths:
        pos = p.poses.positions
        z_true = torso.surface_z(pos[:, 0], pos[:, 1])
        np.testing.assert_allclose(pos[:, 2], z_true, atol=2.5e-3)  # on the skin
        h = 1e-4
        gx = (torso.surface_z(pos[:, 0] + h, pos[:, 1]) - torso.surface_z(pos[:, 0] - h, pos[:, 1])) / (2 * h)
        gy = (torso.surface_z(pos[:, 0], pos[:, 1] + h) - torso.surface_z(pos[:, 0], pos[:, 1] - h)) / (2 * h)
        n_true = np.column_stack([-gx, -gy, np.ones(len(pos))])
        n_true /= np.linalg.norm(n_true, axis=1, keepdims=True)
        beam = p.poses.T_ref_probe[:, :3, 2]
        cos = np.einsum("ij,ij->i", beam, -n_true)
        assert np.all(cos > np.cos(np.deg2rad(12))) and np.median(cos) > np.cos(np.deg2rad(5))
        assert p.errors.rmse < 2e-3
    # boustrophedon: the end of path k is near the start of path k+1
    for a, b in zip(plan.paths[:-1], plan.paths[1:]):
        gap = np.linalg.norm(a.poses.positions[-1] - b.poses.positions[0])
        assert gap < 0.04
    js = plan.to_json()
    assert js["units"] == {"length": "m", "angle": "deg"} and len(js["paths"]) == 4


def test_plan_with_view_priors(scene):
    views, kp, truth, _ = scene
    from rus_gym.geometry import rotation_about, transform

    # view 1 recorded in its own camera frame: 40 cm away and turned by 170° (nearly the symmetric flip)
    T_cam1 = transform(rotation_about([0, 0, 1], np.deg2rad(170)), [0.1, -0.3, 0.4])
    v1 = (views[1] - T_cam1[:3, 3]) @ T_cam1[:3, :3]  # points in the camera-1 frame
    plan = plan_cardiac([views[0], v1], kp, PlanParams(n_paths=2), view_priors=[None, T_cam1])
    E = plan.view_transforms[1] @ invert(T_cam1) @ invert(truth[1])
    assert np.linalg.norm(E[:3, 3]) < 2e-3
    assert np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1)) < np.deg2rad(0.5)
    with pytest.raises(ValueError, match="view_priors"):
        plan_cardiac(views, kp, view_priors=[None])


def test_plan_errors(scene):
    views, kp, _, _ = scene
    with pytest.raises(DegenerateInputError, match="views"):
        plan_cardiac([], kp)
    with pytest.raises(ValueError, match="not on the body cloud"):
        plan_cardiac(views[:1], kp + np.array([0.0, 0.0, 0.3]))
    bad = views[0].copy()
    bad[5] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        plan_cardiac([bad], kp)
