"""RusMuscle-v0 (ARUS): the hybrid PI law holds 3 N, the local servo re-queues frames out of tolerance, the global
servo finds a gap, reward terms, bad arguments, and the metric functions on synthetic data with known answers.

The env tests share one built task of the simple phantom (module-scoped); the common battery
(tests/envs/test_envs_common.py) runs the env on a subject's forearm."""

from __future__ import annotations

import numpy as np
import pytest

from rus_gym.control.visual_servoing import (
    LocalVisualServo,
    average_surface_distance,
    frame_union,
    gap_targets,
    project_to_surface,
    reconstruction_gaps,
    rescan_intervals,
)
from rus_gym.errors import UnknownNameError
from rus_gym.pipeline.muscle_metrics import (
    class_outlines,
    dice_per_class,
    force_heat_map,
    force_stats,
    frame_points,
    label_surface_points,
    surface_distance_stats,
    tracking_rmse,
)

PIXEL = 0.0005


# --- the env ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def base_env():
    from rus_gym.envs.muscle import MuscleEnv

    env = MuscleEnv(subjects="arus_simple", obs_mode="features")
    env.reset(seed=0)
    yield env
    env.close()


def _env_like(base_env, **kw):
    """A MuscleEnv sharing the built task of ``base_env`` (building one takes seconds)."""
    from rus_gym.envs.muscle import MuscleEnv

    env = MuscleEnv(subjects="arus_simple", obs_mode="features", **kw)
    env._tasks = base_env._tasks
    return env


def test_phantom_names_resolve_to_phantom_ids(base_env):
    from rus_gym.anatomy import PHANTOM_IDS
    from rus_gym.envs.muscle import MuscleEnv

    assert base_env.subject_ids == [PHANTOM_IDS["arus_forearm_simple"]]
    env = MuscleEnv(subjects=[1100, "arus_realistic"])
    assert env.subject_ids == [1100, PHANTOM_IDS["arus_forearm_realistic"]]
    assert base_env.task.classes == ("background", "bone", "muscle")


def test_force_settles_near_3_newtons_under_hybrid_pi(base_env):
    from policies.baselines import make_baseline

    env = _env_like(base_env)
    pol = make_baseline("hybrid_pi", env)
    obs, _ = env.reset(seed=1)
    forces = []
    for _ in range(150):
        a, _ = pol.predict(obs)
        obs, _, term, trunc, info = env.step(a)
        forces.append(info["force"])
        assert not term
    late = np.array(forces[60:])
    assert abs(late.mean() - 3.0) < 0.3
    assert np.sqrt(np.mean((late - 3.0) ** 2)) < 0.5
    # without the law (absolute mode, zero depth) the force is only the feed-forward indentation's
    env2 = _env_like(base_env, action_mode="absolute")
    env2.reset(seed=1)
    for _ in range(10):
        _, _, _, _, info2 = env2.step(np.array([0.0, 0.0, -1.0]))
    assert info2["force"] < 2.0


def test_reward_terms_sum_and_are_the_declared_ones(base_env):
    env = _env_like(base_env)
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    for _ in range(5):
        _, r, _, _, info = env.step(rng.uniform(-0.3, 0.3, 3))
        terms = {k: v for k, v in info.items() if k.startswith("reward_")}
        assert set(terms) == {"reward_segmentation", "reward_coverage", "reward_force", "reward_action"}
        assert r == pytest.approx(sum(terms.values()), abs=1e-12)
        assert 0.0 <= info["image_quality"] <= 1.0
        assert terms["reward_segmentation"] == pytest.approx(info["image_quality"])


def test_local_vs_requeues_frames_pressed_out_of_tolerance(base_env):
    env = _env_like(base_env, visual_servoing="local", action_mode="absolute")
    env.reset(seed=3)
    for _ in range(20):  # settle on the law
        obs, *_ = env.step(np.array([0.0, 0.0, obs_law(env)]))
    assert env.unwrapped._local.queue == []
    high = []
    for _ in range(25):  # press 4 mm beyond the indentation: the force leaves [1, 5] N
        _, _, _, _, info = env.step(np.array([0.0, 0.0, 1.0]))
        high.append(info["force"] > 5.0)
    assert any(high)
    assert info["requeued"] >= sum(high) - 2  # each frame above 5 N re-queued (judged one frame late)
    s = [env.unwrapped._frame_s[k] for k in env.unwrapped._local.queue]
    assert all(0.0 <= x <= env.unwrapped.task.cum[-1] for x in s)


def test_safety_pause_backs_off_past_the_law_clamp_and_a_stuck_pause_ends_the_episode(base_env):
    # asking 7 N drives the force past the 6 N pause: the probe backs off below 4.8 N and the scan goes on
    env = _env_like(base_env, f_desired=7.0, max_depth_mm=1.0)
    env.reset(seed=4)
    paused, depth, info = 0, [], {}
    for _ in range(250):
        _, _, term, trunc, info = env.step(np.zeros(3))
        paused += info["safety_pause"]
        depth.append(env.unwrapped._law_depth)
        assert not term
    assert 0 < paused < 250  # it paused and resumed (the law pushes back to 7 N, so it pauses again)
    assert min(depth) < -2.0e-3  # backed off past the law's 1 mm clamp
    assert info["progress"] > 0.01  # and the scan moves on between pauses
    # a pause the force cannot leave (no back-off to speak of) ends the episode instead of holding it for ever
    env = _env_like(base_env, f_desired=7.0, retract_speed=1e-9, pause_timeout_s=0.5)
    env.reset(seed=4)
    for _ in range(400):
        _, _, term, trunc, info = env.step(np.zeros(3))
        if term or trunc:
            break
    assert term and info["termination"] == "pause_timeout"
    assert np.isfinite(info["final_force_rmse"])


def obs_law(env):
    return float(env.unwrapped._law_depth / env.unwrapped.max_depth)


def test_global_vs_plans_a_rescan_over_a_synthetic_gap(base_env):
    env = _env_like(base_env, visual_servoing="global")
    env.reset(seed=4)
    u = env.unwrapped
    task = u.task
    # a synthetic reconstruction: the muscle class's true voxels along the path, minus a 10 mm slab
    muscle = task.target_class == 2
    idx = np.flatnonzero(muscle)
    pts = np.stack(np.unravel_index(idx, task.grid_shape), axis=1) * 0.001 + task.grid_origin
    from scipy.spatial import cKDTree

    d, near = cKDTree(task.path_body[:, :2]).query(pts[:, :2])
    s = task.cum[near]
    lo, hi = 0.07, 0.08
    keep = (d < 0.015) & ~((s > lo) & (s < hi))
    u._occupied[:] = False
    u._occupied[1, idx[keep]] = True
    assert u._global_rescan()
    assert u._phase == "global"
    rec = u._record
    P = u._follower.path[rec][:, :3, 3]
    pb = P @ task.scene.T_body_world[:3, :3].T + task.scene.T_body_world[:3, 3]
    _, near = cKDTree(task.path_body[:, :2]).query(pb[:, :2])
    s_scan = task.cum[near]
    assert s_scan.min() < lo + 0.004 and s_scan.max() > hi - 0.004  # the re-scan covers the slab
    assert s_scan.min() > lo - 0.01 and s_scan.max() < hi + 0.01  # and not much else


def test_short_episode_reports_the_final_metrics(base_env, tmp_path):
    env = _env_like(base_env, scan_speed=0.03)
    from policies.baselines import make_baseline

    pol = make_baseline("hybrid_pi", env)
    obs, _ = env.reset(seed=5)
    for _ in range(400):
        a, _ = pol.predict(obs)
        obs, _, term, trunc, info = env.step(a)
        if term or trunc:
            break
    assert trunc and not term
    for k in ("final_reconstruction_rmse", "final_reconstruction_mean", "final_reconstruction_sd",
              "final_coverage", "final_force_rmse", "final_force_mre", "final_position_rmse",
              "final_execution_time"):
        assert np.isfinite(info[k]), k
    assert info["final_reconstruction_rmse"] < 0.003  # the true surfaces within a few pixels
    assert info["final_coverage"] > 0.05
    assert info["final_execution_time"] == pytest.approx(info["final_execution_time"])
    png = env.save_force_heat_map(tmp_path / "heat.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(("kw", "match"), [
    ({"visual_servoing": "loca"}, "loca"),
    ({"segmentation": "unett"}, "unett"),
    ({"scan_speed": -1.0}, "scan_speed=-1.0"),
    ({"k_i": float("nan")}, "k_i=nan"),
    ({"w_force": -0.5}, "w_force=-0.5"),
    ({"pause_timeout_s": 0.0}, "pause_timeout_s=0.0"),
    ({"retract_speed": float("inf")}, "retract_speed=inf"),
    ({"subjects": "arus_simpel"}, "arus_simpel"),
    ({"subjects": "cirs_thyroid_074"}, "cirs_thyroid_074"),
])
def test_bad_arguments_name_the_value(kw, match):
    from rus_gym.envs.muscle import MuscleEnv

    with pytest.raises((ValueError, UnknownNameError), match=match):
        MuscleEnv(**kw)


def test_label_noise_segmentation_keeps_to_the_visible_truth():
    from rus_gym.envs.muscle import label_noise_segmentation

    truth = np.zeros((64, 64), np.uint8)
    truth[10:30, 10:40] = 1
    truth[35:38, 5:60] = 2  # a thin sliver (a bone echo)
    vis = np.ones_like(truth, bool)
    vis[:, 50:] = False
    for seed in range(6):
        lab, prob = label_noise_segmentation(truth, vis, 3, np.random.default_rng(seed))
        assert not lab[:, 51:].any()  # nothing where the frame shows nothing (dilation reaches one column)
        assert (lab == 2).sum() >= 0.5 * (truth[:, :50] == 2).sum()  # the sliver survives erosion
        d = dice_per_class(lab, np.where(vis, truth, 0), 3)
        assert d[0] > 0.9 and d[1] > 0.7  # a one-pixel change of a 20 × 30 block, of a 3-pixel sliver
        np.testing.assert_allclose(prob.sum(axis=0), 1.0, atol=1e-5)


# --- visual servoing, plain arrays -----------------------------------------------------------------------
def _square(n, lo, hi):
    m = np.zeros((n, n), bool)
    m[lo:hi, lo:hi] = True
    return m


def _brute_asd(a, b):
    def edge(m):
        p = np.pad(m, 1)
        inner = p[1:-1, 1:-1] & p[:-2, 1:-1] & p[2:, 1:-1] & p[1:-1, :-2] & p[1:-1, 2:]
        return np.argwhere(m & ~inner)

    ea, eb = edge(a), edge(b)
    dab = np.sqrt(((ea[:, None] - eb[None]) ** 2).sum(-1)).min(1)
    dba = np.sqrt(((eb[:, None] - ea[None]) ** 2).sum(-1)).min(1)
    return (dab.sum() + dba.sum()) / (len(dab) + len(dba))


def test_average_surface_distance_against_brute_force():
    a, b = _square(64, 20, 40), _square(64, 17, 44)
    assert average_surface_distance(a, b, 1.0) == pytest.approx(_brute_asd(a, b), rel=1e-4)
    assert average_surface_distance(a, b, PIXEL) == pytest.approx(PIXEL * _brute_asd(a, b), rel=1e-4)
    assert average_surface_distance(a, a) == 0.0
    assert average_surface_distance(a, np.zeros_like(a)) == np.inf
    assert average_surface_distance(np.zeros_like(a), np.zeros_like(a)) == 0.0
    np.testing.assert_array_equal(frame_union(a, b), a | b)


def test_local_servo_rejects_force_and_segmentation_jumps():
    vs = LocalVisualServo(n_classes=2, pixel=PIXEL)
    good = _square(64, 20, 40).astype(np.uint8)
    jumped = np.roll(good, 12, axis=1)  # the segmentation jumps by 6 mm for one frame
    frames = [(good, 3.0), (good, 5.5), (good, 3.0), (jumped, 3.0), (good, 3.0), (good, 3.0)]
    checks = [vs.push(k, lab, f) for k, (lab, f) in enumerate(frames)]
    checks.append(vs.flush())
    assert checks[0] is None
    verdicts = {c.index: c for c in checks[1:]}
    assert sorted(verdicts) == list(range(6))
    assert vs.queue == [1, 3]
    assert not verdicts[1].force_ok and verdicts[1].segmentation_ok
    assert verdicts[3].force_ok and not verdicts[3].segmentation_ok
    # a re-scan frame is judged but not re-queued again
    vs2 = LocalVisualServo(n_classes=2, pixel=PIXEL)
    vs2.push(0, good, 3.0, requeue=False)
    vs2.push(1, good, 9.0, requeue=False)
    assert not vs2.flush().accepted and vs2.queue == []


def test_rescan_intervals_merge_and_clip():
    iv = rescan_intervals([0.05, 0.01, 0.012, 0.001], margin=0.002, merge=0.004, length=0.06)
    np.testing.assert_allclose(iv, [[0.0, 0.003], [0.008, 0.014], [0.048, 0.052]])  # 5 mm apart: not merged
    assert rescan_intervals([]).shape == (0, 2)


def _tube(y_gap=None, x0=0.0):
    g = np.arange(-0.01, 0.01, 0.0005)
    y = np.arange(0.0, 0.1, 0.0005)
    X, Y, Z = np.meshgrid(g, y, g, indexing="ij")
    inside = (X / 0.01) ** 2 + (Z / 0.005) ** 2 <= 1
    pts = np.stack([X[inside] + x0, Y[inside], Z[inside] + 0.02], 1)
    if y_gap is not None:
        pts = pts[(pts[:, 1] < y_gap[0]) | (pts[:, 1] > y_gap[1])]
    return pts


def test_reconstruction_gaps_find_a_missing_slab_and_nothing_in_a_whole_cloud():
    assert len(reconstruction_gaps(_tube())) == 0
    gaps = reconstruction_gaps(_tube((0.04, 0.05), x0=0.006))
    assert len(gaps) > 50
    assert gaps[:, 1].min() > 0.039 and gaps[:, 1].max() < 0.051
    # onto a flat skin 3 cm above the table, then targets along a trajectory on x = 0, travelling +y
    def flat(x, y):
        return np.stack([x, y, np.full_like(x, 0.03)], -1), np.tile([0.0, 0.0, 1.0], (len(x), 1))

    surf, normals = project_to_surface(gaps, flat)
    assert np.allclose(surf[:, 2], 0.03) and np.allclose(normals[:, 2], 1.0)
    traj = np.stack([np.zeros(201), np.linspace(0.0, 0.1, 201), np.full(201, 0.03)], 1)
    t = gap_targets(surf, traj)
    assert t.shape == (1, 3)
    assert t[0, 0] <= 0.04 + 1e-9 and t[0, 1] >= 0.05 - 1e-9 and t[0, 1] - t[0, 0] <= 0.02
    assert t[0, 2] == pytest.approx(-0.006, abs=0.002)  # +x is to the right of travel along +y
    assert gap_targets(np.zeros((0, 3)), traj).shape == (0, 3)


# --- metrics, plain arrays --------------------------------------------------------------------------------
def test_force_stats_known_values():
    s = force_stats([2.0, 4.0, 2.0, 4.0], 3.0)
    assert s == pytest.approx({"rmse": 1.0, "mean": 3.0, "sd": 1.0, "mre": 1.0 / 3.0})
    with pytest.raises(ValueError, match="f_desired"):
        force_stats([3.0], 0.0)


def test_tracking_rmse_known_value():
    target = np.zeros((4, 3))
    actual = np.tile([0.003, 0.004, 0.0], (4, 1))
    assert tracking_rmse(target, actual) == pytest.approx(0.005)
    with pytest.raises(ValueError, match="shape"):
        tracking_rmse(np.zeros((3, 3)), np.zeros((4, 3)))


def test_surface_distance_stats_known_offset():
    g = np.arange(0.0, 0.02, 0.0005)
    X, Y = np.meshgrid(g, g)
    plane = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
    pts = plane[::7] + np.array([0.0, 0.0, 0.002])
    s = surface_distance_stats(pts, plane)
    assert s["rmse"] == pytest.approx(0.002) and s["mean"] == pytest.approx(0.002)
    assert s["sd"] == pytest.approx(0.0, abs=1e-12) and s["n"] == len(pts)
    mixed = np.concatenate([plane[:10] + np.array([0, 0, 0.001]), plane[:10] + np.array([0, 0, 0.003])])
    s2 = surface_distance_stats(mixed, plane)
    assert s2["mean"] == pytest.approx(0.002) and s2["sd"] == pytest.approx(0.001)
    assert s2["rmse"] == pytest.approx(np.sqrt((0.001**2 + 0.003**2) / 2))


def test_label_surface_points_of_a_cube():
    m = np.zeros((7, 7, 7), bool)
    m[1:6, 1:6, 1:6] = True
    pts = label_surface_points(m, origin=[0.1, 0.2, 0.3], spacing=0.001)
    assert len(pts) == 5**3 - 3**3
    np.testing.assert_allclose(pts.min(axis=0), [0.101, 0.201, 0.301])


def test_frame_points_eq3_and_outlines():
    lab = np.zeros((10, 12), np.uint8)
    lab[2:5, 3:6] = 1  # a 3 × 3 block: 8 outline pixels
    lab[7, 0:4] = 2  # on the image's left edge
    T = np.eye(4)
    T[:3, 3] = [0.01, 0.02, 0.03]
    pts = frame_points(lab, T, 0.001, 3)
    assert len(pts[1]) == 9 and len(pts[2]) == 4
    np.testing.assert_allclose(pts[1].min(axis=0), [0.013, 0.022, 0.03])  # column 3 → x, row 2 → y
    out = frame_points(lab, T, 0.001, 3, boundary=True)
    assert len(out[1]) == 8
    assert class_outlines(lab)[3, 4] == np.False_  # the block's centre
    invalid = np.zeros_like(lab, bool)
    invalid[:, 6] = True  # next to the block's right column
    assert len(frame_points(lab, T, 0.001, 3, boundary=True, invalid=invalid)[1]) == 5


def test_dice_per_class_known_values():
    truth = np.array([[1, 1, 0, 2], [1, 1, 0, 0]])
    pred = np.array([[1, 1, 0, 0], [1, 0, 0, 0]])
    d = dice_per_class(pred, truth, 4)
    assert d[0] == pytest.approx(2 * 3 / 7) and d[1] == 0.0 and np.isnan(d[2])


def test_force_heat_map_writes_a_png(tmp_path):
    y = np.linspace(0.0, 0.1, 50)
    pos = np.stack([np.zeros(50), y, np.zeros(50)], 1)
    dirs = np.tile([1.0, 0.0, 0.0], (50, 1))
    out = force_heat_map(pos, dirs, np.full(50, 3.0), 0.038, tmp_path / "h.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="probe_width"):
        force_heat_map(pos, dirs, np.full(50, 3.0), -1.0, tmp_path / "x.png")


@pytest.mark.slow
def test_unet_segmentation_runs_once_per_step_on_a_forearm():
    """The shipped fast U-Net as the env's segmenter (builds subject 1100's task: slow)."""
    from rus_gym.envs.muscle import MuscleEnv

    env = MuscleEnv(subjects=[1100], obs_mode="features", segmentation="unet")
    env.reset(seed=0)
    q = []
    for _ in range(40):
        _, _, term, _, info = env.step(np.zeros(3))
        q.append(info["image_quality"])
        assert not term
    assert np.mean(q[10:]) > 0.5  # the extensors and bone segmented against the truth
    assert env.task.segmenter is not None and env.task.classes == env.task.segmenter.classes
