"""RusForensic-v0 specifics (MORUSS): the base driven to b*, coverage along the paper's scan, fixed bases,
residual vs absolute, lifts between lines; the boustrophedon planner and the forensic metrics on synthetic
data with known answers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from eval.rollout import episode_metrics
from policies.baselines import make_baseline
from rus_gym.anatomy import subject_ids
from rus_gym.envs.base import ActionMode
from rus_gym.envs.forensic import ForensicEnv
from rus_gym.errors import DegenerateInputError, UnknownNameError
from rus_gym.pipeline import forensic_metrics as fm
from rus_gym.pipeline.boustrophedon import (
    boustrophedon_path,
    lift_transition,
    line_spacing,
    off_arms,
    target_roi,
)
from rus_gym.pipeline.reconstruct import VoxelGrid

SUBJECT = subject_ids("test")[0]
TARGET = "liver"  # the paper's hardest target (Table 3); an episode runs in a few seconds


def _run(env, policy_name, seed=0, options=None):
    obs, info0 = env.reset(seed=seed, options=options)
    u = env.unwrapped
    info0 = {**info0, "goal": u.goal_pose, "base": u.base_pose, "q_base": u.task.scene.q[:3].copy(),
             "b_star": u.task.plan(u.target).b_star.copy(), "base_joints": u._base_joints(u.base_pose)}
    policy = make_baseline(policy_name, env, seed=seed)
    infos, rewards = [], []
    done = False
    while not done:
        action, _ = policy.predict(obs)
        obs, r, term, trunc, info = env.step(action)
        infos.append(info)
        rewards.append(r)
        done = term or trunc
    return info0, infos, rewards, term


@pytest.fixture(scope="module")
def moruss():
    env = ForensicEnv(subjects=[SUBJECT], targets=(TARGET,), obs_mode="dict")
    out = _run(env, "moruss")
    yield env, out
    env.close()


@pytest.fixture(scope="module")
def fixed():
    out = {}
    for side in ("fixed_left", "fixed_right"):
        env = ForensicEnv(subjects=[SUBJECT], targets=(TARGET,), obs_mode="features", base_placement=side)
        out[side] = (env, _run(env, side))
    yield out
    for env, _ in out.values():
        env.close()


def test_the_force_abort_costs_w_abort_once():
    env = ForensicEnv(subjects=[SUBJECT], targets=(TARGET,), obs_mode="features", force_abort=2.0, w_abort=7.0)
    env.reset(seed=0)
    press = np.array([0.0, 0.0, 1.0], np.float32)  # the full depth offset presses past 2 N within a few steps
    for _ in range(50):
        _, r, term, _, info = env.step(press)
        if term:
            break
    assert term and info["termination"] == "force_abort" and info["force"] > 2.0
    assert info["reward_abort"] == -7.0
    env.close()


def test_reset_drives_the_base_near_b_star(moruss):
    _, (info0, _, _, _) = moruss
    goal, base = info0["goal"], info0["base"]
    np.testing.assert_allclose(goal, info0["b_star"])
    # the navigator's 5 mm tolerance plus the drawn 5 mm (σ) localisation error per axis, 1° in yaw
    assert np.hypot(*(base[:2] - goal[:2])) < 0.03
    assert abs((base[2] - goal[2] + np.pi) % (2 * np.pi) - np.pi) < np.deg2rad(5)
    assert info0["base_error"] == pytest.approx(np.hypot(*(base[:2] - goal[:2])))
    # the robot's base stands where the episode says it does
    np.testing.assert_allclose(info0["q_base"], info0["base_joints"], atol=2e-3)


def test_coverage_rises_along_the_moruss_scan_and_the_terms_sum_to_the_reward(moruss):
    env, (_, infos, rewards, _) = moruss
    cov = np.array([i["coverage"] for i in infos])
    assert np.all(np.diff(cov) >= 0)
    assert cov[-1] > 0.2 and infos[-1]["final_coverage"] == pytest.approx(cov[-1])
    # the paper's C_i (target voxels in the coupled field of view) holds every visibly imaged voxel
    assert infos[-1]["final_fov_coverage"] >= cov[-1]
    for info, r in zip(infos, rewards):
        terms = {k: v for k, v in info.items() if k.startswith("reward_")}
        assert set(terms) == {"reward_coverage", "reward_quality", "reward_force", "reward_action", "reward_abort"}
        assert r == pytest.approx(sum(terms.values()), abs=1e-9)
        assert info["reward_abort"] == 0.0  # the paper's scan never reaches 15 N
    # the coverage term counts the target's voxels: its sum is the final coverage in percentage points
    assert sum(i["reward_coverage"] for i in infos) == pytest.approx(100 * env.w["coverage"] * cov[-1], rel=1e-6)
    # the P law holds the force near 2.5 N on the lines
    f = np.array([i["force"] for i in infos if i["on_line"] and i["in_contact"]])
    assert abs(np.median(f) - 2.5) < 0.75


def test_image_quality_is_the_target_seen_not_a_clear_frame(moruss):
    """``image_quality`` counts the field of view's pixels showing the true target visibly; a clear frame
    without the target scores 0 (``visible_fov`` reports the clear share)."""
    _, (_, infos, _, _) = moruss
    q = np.array([i["image_quality"] for i in infos])
    fov = np.array([i["visible_fov"] for i in infos])
    new = np.array([i["new_target_voxels"] for i in infos])
    assert np.all(q <= fov + 1e-12)
    assert np.all(q[new > 0] > 0)  # a frame that adds target voxels shows the target
    clear_no_target = (fov > 0.3) & (q == 0)
    assert clear_no_target.any()  # clear frames beside the target exist, and score nothing
    assert q[new > 0].mean() > 3 * q[new == 0].mean()


def test_lifting_between_lines_does_not_end_the_episode(moruss):
    _, (_, infos, _, terminated) = moruss
    lifted = [i for i in infos if not i["on_line"] and not i["in_contact"]]
    assert lifted, "the path has no lift between lines"
    assert not terminated and "termination" not in infos[-1]
    assert infos[-1]["progress"] == pytest.approx(1.0, abs=0.01)


def test_a_lift_brings_the_probe_upright_and_ignores_the_action(moruss):
    """The agent tilts and presses on the lines only: on a lift (planned for the upright probe) the tilts fall
    back by the tilt rate limit per step and the depth is the law's, whatever the action."""
    env = moruss[0]
    _, info = env.reset(seed=2)
    step = env._cmd.max_tilt_step
    rows = []
    while True:
        on_line, law = info["on_line"], env._law_depth
        hold = abs(info["tilt_in"]) >= np.deg2rad(6.0)
        a = np.array([0.0 if hold else 1.0, 0.0 if hold else -1.0, 0.3])
        _, _, term, trunc, info = env.step(a)
        rows.append((on_line, info["tilt_in"], info["tilt_out"], info["depth_offset"], law))
        after = next((i for i, row in enumerate(reversed(rows)) if not row[0]), len(rows))
        if term or trunc or (after >= 8 and after < len(rows)):
            break  # 8 steps on the line after the first lift
    r = np.array(rows)
    lift = r[:, 0] == 0
    assert lift.any() and (~lift).any() and not term
    on = r[~lift]
    assert np.all(on[:, 3] == pytest.approx(on[:, 4] + 0.3 * env.max_depth, abs=1e-12))  # lines: law + action
    assert np.all(r[lift, 3] == r[lift, 4])  # lifts: the law's depth alone
    first, last = int(np.argmax(lift)), len(r) - 1 - int(np.argmax(lift[::-1]))
    assert lift[first : last + 1].all() and last - first > 8  # one lift, longer than the way back upright
    prev = r[first - 1, 1:3]
    assert np.abs(prev).min() >= np.deg2rad(6.0) - step  # tilted when the lift began
    for k in range(first, last + 1):
        prev = prev - np.clip(prev, -step, step)
        assert r[k, 1:3] == pytest.approx(prev, abs=1e-12)
    assert np.all(r[last, 1:3] == 0.0)  # upright at the end of the lift
    assert np.abs(r[-1, 1:3]).min() >= np.deg2rad(6.0) - step  # and tilted again on the next line


def test_fanning_moves_the_servo_targets_smoothly(moruss, monkeypatch):
    """Fanned 12° out of plane the arm's configuration is 0.4 rad (wrist) away from the planned one that seeds
    each period's IK. The servo targets must still change by a chunk's share of the period's motion: when the
    seed was also the interpolation's start, the command jumped 0.25 rad at every period's first chunk."""
    env = moruss[0]
    env.reset(seed=0)
    sc = env.task.scene
    ctrls = []
    step = sc.step_control_period

    def recording(n_substeps=None):
        ctrls.append(sc.data.ctrl.copy())
        step(n_substeps=n_substeps)

    monkeypatch.setattr(sc, "step_control_period", recording)
    for _ in range(12):
        env.step(np.array([0.0, 1.0, 0.0]))
    assert env._cmd.tilt_out == pytest.approx(np.deg2rad(12.0))
    jumps = np.abs(np.diff(np.array(ctrls), axis=0)).max(axis=1)
    assert jumps.max() < 0.06, jumps.round(3)


def test_fixed_left_and_right_change_the_base_pose_and_the_coverage(fixed, moruss):
    envL, (i0L, infL, _, _) = fixed["fixed_left"]
    envR, (i0R, infR, _, _) = fixed["fixed_right"]
    gL, gR = i0L["goal"], i0R["goal"]
    T = envL.task.scene.T_world_body
    xL, xR = ((g[:2] - T[:2, 3]) @ T[:2, 0] for g in (gL, gR))
    assert xL > 0.3 and xR < -0.3  # the subject's left is body +x
    assert gL[1] == pytest.approx(gR[1])  # both at the couch's longitudinal midpoint
    hm = envL.task.scene.heightmap
    assert gL[1] == pytest.approx(T[1, 3] + hm.y0 + hm.size_xy[1] / 2)
    # the liver (right of the midline) from the contralateral (left) base: the paper's Table 3 finding; b*
    # covers more than either stationary base
    assert infL[-1]["final_coverage"] < 0.05
    assert max(infL[-1]["final_coverage"], infR[-1]["final_coverage"]) < moruss[1][1][-1]["final_coverage"]


def test_reachable_coverage_is_the_papers_c_i_at_the_goal_and_bounds_the_scan(fixed, moruss):
    """``reachable_coverage()`` (the paper's Table 3 C_i(b): the true target inside the US windows the arm reaches
    from the pose the base was sent to) is at least what the executed scan imaged, and is 1 at b* for the liver of
    this subject. The contralateral base reaches less than b* (liver on the right, base on the left); it still
    reaches far more than the paper's 11 % here, because this couch is as wide as the body (the fixed base stands
    BASE_CLEARANCE from the body's outline)."""
    env, (_, infos, _, _) = moruss
    c = env.reachable_coverage()
    assert c == pytest.approx(1.0, abs=0.02) and c >= infos[-1]["final_fov_coverage"]
    assert env.reachable_coverage(env.goal_pose) == c
    envL, (_, infL, _, _) = fixed["fixed_left"]
    cL = envL.reachable_coverage()
    assert infL[-1]["final_fov_coverage"] <= cL <= c
    with pytest.raises(RuntimeError, match="before reset"):
        ForensicEnv(subjects=[SUBJECT], targets=(TARGET,)).reachable_coverage()


def test_absolute_mode_replaces_the_law_and_residual_adds_to_it(moruss):
    env = moruss[0]  # its task is built; switching the mode between episodes avoids building another
    depth = {}
    for mode in (ActionMode.RESIDUAL, ActionMode.ABSOLUTE):
        env.action_mode = mode
        env.reset(seed=1)
        for _ in range(15):
            law = env._law_depth  # the law's offset the step is commanded with
            _, _, _, _, info = env.step(np.zeros(3))
        depth[mode.value] = (info["depth_offset"], law)
    env.action_mode = ActionMode.RESIDUAL
    assert depth["absolute"][0] == 0.0  # a zero action commands no offset without the law
    assert depth["residual"][0] != 0.0
    assert depth["residual"][0] == pytest.approx(depth["residual"][1], abs=1e-15)  # the law's offset, added


def test_the_scripted_fan_sweep_fans_between_its_limits_and_covers_more_than_moruss():
    """``scripted:fan_sweep`` (policies.scripted): on the lines the out-of-plane tilt sweeps between ±amp and
    turns at both limits; from the same base (seed 0) it images more of the liver than the paper's scan at a
    lower force error. On the second test subject: on the first (1100) the paper's scan has seen the liver
    well since the supine breast falls laterally (anatomy-8: 0.48 against the sweep's 0.46)."""
    from policies.registry import resolve_policy

    env = ForensicEnv(subjects=[subject_ids("test")[1]], targets=(TARGET,), obs_mode="dict")
    try:
        _, law_infos, _, _ = _run(env, "moruss")
        policy = resolve_policy("scripted:fan_sweep", env, "RusForensic-v0")
        obs, _ = env.reset(seed=0)
        tilts, infos, done = [], [], False
        while not done:
            action, _ = policy.predict(obs)
            obs, _, term, trunc, info = env.step(action)
            infos.append(info)
            if info["on_line"]:
                tilts.append(np.rad2deg(env._cmd.tilt_out))
            done = term or trunc
        assert not term
        tilts = np.array(tilts)
        limit = np.rad2deg(env.max_tilt) * policy.limit
        assert tilts.max() == pytest.approx(limit, abs=0.6) and tilts.min() == pytest.approx(-limit, abs=0.6)
        steps = np.sign(np.diff(tilts))
        steps = steps[steps != 0]
        assert np.sum(steps[1:] != steps[:-1]) >= 6  # it sweeps back and forth, not once to a limit
        gain = infos[-1]["final_coverage"] - law_infos[-1]["final_coverage"]
        assert gain > 0.10  # 22 points here (1101, 0.36 → 0.59)

        def rmse(run):  # the force RMSE eval.compare reports (force_error: f − f_target on the lines, 0 on a lift)
            return episode_metrics([0.0] * len(run), run, False, True)["force_rmse"]

        assert rmse(infos) < rmse(law_infos)
    finally:
        env.close()


def test_the_fan_sweeps_force_guard_tilts_back_toward_upright_above_guard_n(moruss):
    """Above ``guard_n`` the sweep turns toward upright at ``guard_rate`` whatever its direction; below it the
    sweep goes on; ``guard_n=None`` never turns for the force."""
    from policies.scripted import FanSweep

    env = moruss[0]
    names = list(env.feature_names)
    policy = FanSweep(env, guard_n=5.0, guard_rate=1.0)
    free = FanSweep(env, guard_n=None)
    x = np.zeros((4, len(names)))
    x[:, names.index("tilt_out")] = [0.5, 0.5, -0.5, -0.5]
    x[:, names.index("tilt_rate_1")] = [0.3, 0.3, -0.3, -0.3]  # each sweeping away from upright
    x[:, names.index("force_error")] = [0.9, 1.1, 0.9, 1.1]  # 4.75 N and 5.25 N at f_target 2.5 N
    tilt = policy.actions(x)[:, 1]
    np.testing.assert_allclose(tilt, [0.5, -1.0, -0.5, 1.0])
    np.testing.assert_allclose(free.actions(x)[:, 1], [0.5, 0.5, -0.5, -0.5])
    np.testing.assert_array_equal(policy.actions(x)[:, 2], free.actions(x)[:, 2])  # the depth term is unchanged


def test_the_scripted_fan_sweep_needs_the_residual_mode_and_valid_parameters(moruss):
    from policies.scripted import FanSweep

    env = moruss[0]
    with pytest.raises(ValueError, match="amp_deg=20"):
        FanSweep(env, amp_deg=20.0)
    with pytest.raises(ValueError, match="rate=0"):
        FanSweep(env, rate=0.0)
    with pytest.raises(ValueError, match="features of shape"):
        FanSweep(env).actions(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="guard_n=2"):
        FanSweep(env, guard_n=2.0)  # at or below f_target the guard would always hold
    with pytest.raises(ValueError, match=r"guard_rate=1\.5"):
        FanSweep(env, guard_rate=1.5)
    env.action_mode = ActionMode.ABSOLUTE
    try:
        with pytest.raises(ValueError, match="action_mode='absolute'"):
            FanSweep(env)
    finally:
        env.action_mode = ActionMode.RESIDUAL


def test_bad_arguments_name_the_value():
    with pytest.raises(UnknownNameError, match="spleen"):
        ForensicEnv(subjects=[SUBJECT], targets=("liver", "spleen"))
    with pytest.raises(UnknownNameError, match="middle"):
        ForensicEnv(subjects=[SUBJECT], base_placement="middle")
    with pytest.raises(UnknownNameError, match="ct"):
        ForensicEnv(subjects=[SUBJECT], registration="ct")
    with pytest.raises(ValueError, match="targets"):
        ForensicEnv(subjects=[SUBJECT], targets=())
    with pytest.raises(ValueError, match="base_error_mm"):
        ForensicEnv(subjects=[SUBJECT], base_error_mm=-1.0)


# --- boustrophedon on a synthetic body ---------------------------------------------------------------------
def _dome(step=0.004):
    """A 40 × 30 cm cylinder-topped slab: z = 0.1 + sqrt(0.3² − x²) − 0.3 over |x| ≤ 0.2, |y| ≤ 0.15."""
    x, y = np.meshgrid(np.arange(-0.2, 0.2 + 1e-9, step), np.arange(-0.15, 0.15 + 1e-9, step))
    z = 0.1 + np.sqrt(0.3**2 - x**2) - 0.3
    n = np.stack([x / 0.3, np.zeros_like(x), np.sqrt(0.3**2 - x**2) / 0.3], axis=-1)
    return np.stack([x, y, z], axis=-1).reshape(-1, 3), n.reshape(-1, 3)


def test_roi_and_boustrophedon_over_a_synthetic_target():
    skin, normals = _dome()
    g = np.stack(np.meshgrid(np.linspace(-0.03, 0.03, 7), np.linspace(-0.04, 0.04, 9), np.linspace(0.0, 0.02, 3)),
                 axis=-1).reshape(-1, 3)
    roi = target_roi(skin, g, 0.15, skin_normals=normals)
    # the visible region against a brute-force check: the beam (inward normal, 15 cm, every 0.5 mm) within the
    # 6 mm hit radius of a target point
    ts = np.arange(0.0, 0.15, 0.0005)
    beams = skin[:, None, :] - ts[None, :, None] * normals[:, None, :]
    d = cKDTree(g).query(beams.reshape(-1, 3))[0].reshape(len(skin), -1).min(axis=1)
    brute = d <= 0.006
    assert brute.sum() > 50
    assert np.mean(roi.visible == brute) > 0.99
    uv = np.stack([skin[brute, 0], skin[brute, 1]], axis=1)
    np.testing.assert_allclose(roi.lo, uv.min(axis=0), atol=0.0041)  # one 4 mm grid step
    np.testing.assert_allclose(roi.hi, uv.max(axis=0), atol=0.0041)
    path = boustrophedon_path(roi, 0.045)
    assert path.spacing == pytest.approx(line_spacing(0.045)) == pytest.approx(0.036)
    assert path.n_lines == int(np.ceil((roi.hi[1] - roi.lo[1]) / 0.036 - 1e-9))
    on = path.poses[path.line >= 0]
    # probe orthogonal to the skin: the beam is the inward normal of the dome
    p = on[:, :3, 3]
    n_true = np.stack([p[:, 0] / 0.3, np.zeros(len(p)), np.sqrt(0.3**2 - p[:, 0] ** 2) / 0.3], axis=1)
    assert np.all(np.einsum("ij,ij->i", on[:, :3, 2], -n_true) > np.cos(np.deg2rad(3)))
    # on the skin, the array across the lines, lines alternate direction
    np.testing.assert_allclose(p[:, 2], 0.1 + np.sqrt(0.3**2 - p[:, 0] ** 2) - 0.3, atol=1e-3)
    assert np.all(np.abs(on[:, 1, 0]) > 0.99)
    d0 = path.line_poses(0)[-1, 0, 3] - path.line_poses(0)[0, 0, 3]
    d1 = path.line_poses(1)[-1, 0, 3] - path.line_poses(1)[0, 0, 3]
    assert d0 * d1 < 0
    steps = np.linalg.norm(np.diff(path.line_poses(0)[:, :3, 3], axis=0), axis=1)
    np.testing.assert_allclose(steps[:-1], 0.001, atol=2e-4)  # equal arc length; the line's end point closes it
    assert 0.00025 <= steps[-1] <= 0.0012
    # the lifts leave the skin
    lift = path.poses[path.line < 0, :3, 3]
    assert lift[:, 2].max() > p[:, 2].max() + 0.015


def test_roi_errors_are_clear():
    skin, normals = _dome()
    with pytest.raises(DegenerateInputError, match="no skin point sees the target"):
        target_roi(skin, np.array([[0.0, 0.0, -0.5]]), 0.15, skin_normals=normals)
    with pytest.raises(ValueError, match="skin_points"):
        target_roi(np.zeros((5, 2)), np.zeros((1, 3)), 0.15)
    with pytest.raises(ValueError, match="d_scan"):
        target_roi(skin, np.zeros((1, 3)), 0.15, skin_normals=normals, d_scan=(0, 0, 1))


def test_skin_on_the_arms_is_no_window():
    """An arm lying against the trunk (a 2.5-D skin without a gap) is told apart by the keypoints' arm axis."""
    x = np.arange(-0.25, 0.1501, 0.004)
    X, Y = np.meshgrid(x, np.arange(-0.3, 0.0001, 0.004))
    Z = np.maximum(np.where(np.abs(X) < 0.15, 0.2 * np.sqrt(np.clip(1 - (X / 0.16) ** 8, 0, 1)), 0.0),
                   np.where((X > -0.23) & (X < -0.15), 0.09, 0.0))  # a trunk and, touching it, an arm
    keep = Z > 0.005
    skin = np.stack([X[keep], Y[keep], Z[keep]], axis=1)
    kp = np.full((17, 3), np.nan)
    kp[6], kp[8], kp[10] = [-0.19, 0.1, 0.045], [-0.2, -0.2, 0.045], [-0.2, -0.45, 0.045]  # the right arm's axis
    free = off_arms(skin, kp)
    assert not free[(np.abs(skin[:, 0] + 0.2) < 0.02) & (skin[:, 1] < -0.05)].any()  # the arm's top
    assert free[np.abs(skin[:, 0]) < 0.1].all()  # the trunk's top stays
    kp[8] = np.nan  # no elbow: that arm is not ruled out
    assert off_arms(skin, kp).all()
    with pytest.raises(ValueError, match="keypoints"):
        off_arms(skin, kp[:10])


def test_a_lift_backs_off_along_the_beam_before_it_rises():
    A = np.eye(4)
    A[:3, :3] = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # beam along +x: a steep flank
    B = A.copy()
    B[:3, 3] = [0.0, 0.036, 0.0]
    tr = lift_transition(A, B, 0.02, 0.001, retreat=0.01)
    first = tr[:10, :3, 3]
    np.testing.assert_allclose(first[:, 1:], 0.0, atol=1e-12)  # straight back along −beam …
    np.testing.assert_allclose(first[-1, 0], -0.01, atol=1e-3)
    assert tr[:, 2, 3].max() == pytest.approx(0.02)  # … then up
    np.testing.assert_allclose(tr[-5:, :3, 3][:, 1:], [[0.036, 0.0]] * 5, atol=1e-9)  # lands along B's beam
    plain = lift_transition(A, B, 0.02, 0.001)
    assert plain[0, 2, 3] > 0 and np.allclose(plain[0, :2, 3], 0)  # without a retreat: straight up
    with pytest.raises(ValueError, match="retreat"):
        lift_transition(A, B, 0.02, 0.001, retreat=-0.01)


def test_face_fits_and_clearance_on_a_cliff():
    """The face sits on smooth skin, not across a cliff (the trunk's edge above the couch); its clearance is its
    height above the skin."""
    from types import SimpleNamespace

    from rus_gym.anatomy.volume import HeightMap
    from rus_gym.envs.plans.moruss import face_clearance, face_fits
    from rus_gym.world.surface import SkinSurface

    x = np.arange(-0.2, 0.2001, 0.002)
    y = np.arange(-0.2, 0.2001, 0.002)
    X, _ = np.meshgrid(x, y)
    hm = HeightMap(z=np.where(np.abs(X) < 0.1, 0.1, 0.0), x0=-0.2, y0=-0.2, dx=0.002, dy=0.002)
    scene = SimpleNamespace(T_body_world=np.eye(4), surface=SkinSurface.of(hm))

    def pose(px: float, z: float) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # the beam down, the array along x
        T[:3, 3] = [px, 0.0, z]
        return T

    P = np.stack([pose(0.0, 0.1), pose(0.095, 0.1), pose(0.0, 0.12)])
    assert face_fits(scene, P).tolist() == [True, False, True]  # the second straddles the edge at x = 0.1
    c = face_clearance(scene, P)
    assert c[0] == pytest.approx(0.0, abs=1e-9) and c[2] == pytest.approx(0.02, abs=1e-9)


# --- metrics -----------------------------------------------------------------------------------------------
def test_esf_known_answers():
    assert fm.esf([0, 0], [2, 2], [0.5, 0.5], [1.5, 1.5]) == pytest.approx(0.5)
    assert fm.esf([0, 0], [2, 2], [0, 0], [2, 2]) == pytest.approx(1.0)
    assert fm.esf([0, 0], [2, 2], [1, 1], [4, 1.5]) == pytest.approx(3.0)  # x: 3 from the centre, half 1
    with pytest.raises(DegenerateInputError):
        fm.esf([0, 0], [0, 2], [0, 0], [1, 1])


def test_imaged_volume_interpolates_between_frames():
    grid = VoxelGrid(np.zeros(3), 0.001, (40, 40, 40))
    masks = np.ones((2, 10, 10), bool)
    T = np.tile(np.eye(4), (2, 1, 1))
    T[:, :3, 3] = [[0.005, 0.005, 0.005], [0.005, 0.005, 0.025]]  # 20 mm apart along z, planes parallel to x-y
    alone = fm.imaged_volume(masks, T, (0.001, 0.001), grid, interpolate=False)
    filled = fm.imaged_volume(masks, T, (0.001, 0.001), grid)
    assert alone.sum() == 200 and filled.sum() == 100 * 21
    target = np.zeros(grid.shape, bool)
    target[5:15, 5:15, 5:30] = True  # 25 mm deep, of which 21 imaged
    assert fm.coverage(filled, target) == pytest.approx(21 / 25)
    assert fm.coverage(alone, target) == pytest.approx(2 / 25)


def test_segmentation_metrics_against_a_consensus():
    a = np.zeros((30, 30, 30), bool)
    a[5:15, 5:15, 5:15] = True
    b = np.roll(a, 2, axis=0)
    c = np.roll(a, 1, axis=0)
    cons = fm.consensus([a, c, c])
    np.testing.assert_array_equal(cons, c)
    assert fm.dice(a, a) == 1.0 and fm.dice(a, b) == pytest.approx(0.8)
    # a 2-voxel shift: the faces normal to it move by 2 voxels, the others stay within one
    assert fm.hd95(a, b, 0.001) == pytest.approx(0.002, abs=1e-9)
    assert 0.0 < fm.assd(a, b, 0.001) < 0.002 and fm.assd(a, a, 0.001) == 0.0
    moved = fm.icp_align(b, a, 0.001)
    assert fm.dice(moved, a) > 0.95


def test_snr_and_cnr_known_answers():
    img = np.zeros((4, 4))
    sig = np.zeros((4, 4), bool)
    sig[:2] = True
    img[:2] = [[10, 10, 30, 30], [10, 10, 30, 30]]  # μ 20, σ 10
    img[2:] = [[0, 0, 10, 10], [0, 0, 10, 10]]  # μ 5, σ 5
    assert fm.snr(img, sig) == pytest.approx(20 * np.log10(2.0))
    assert fm.cnr(img, sig, ~sig) == pytest.approx(15 / np.sqrt(125))
    with pytest.raises(DegenerateInputError):
        fm.snr(np.ones((4, 4)), sig)


def test_plan_keeps_to_the_skin_the_base_reaches(moruss, monkeypatch):
    """REACH_FILTER: the ROI is drawn from the skin the arm reaches from b* — every line pose is reachable by the
    capability map, the path is shorter than over the unfiltered ROI, and the ESF stays the unfiltered ROI's (< 1)."""
    import rus_gym.envs.plans.moruss as M
    from rus_gym.pipeline.csa import capability_map, reachable_from_base

    task = moruss[0].task
    plan = M.plan_target(task.scene, task.subject, TARGET, "oracle")
    P = plan.poses[plan.line >= 0]
    ok, _ = reachable_from_base(capability_map("ur3_mobile"), plan.b_star, P[:, :3, 3], P[:, :3, 2])
    assert ok.mean() > 0.97
    monkeypatch.setattr(M, "REACH_FILTER", False)
    full = M.plan_target(task.scene, task.subject, TARGET, "oracle")
    assert full.esf == plan.esf < 1.0  # the ESF is the paper's ROI's, which encloses the target
    Q = full.poses[full.line >= 0]
    ok_full, _ = reachable_from_base(capability_map("ur3_mobile"), full.b_star, Q[:, :3, 3], Q[:, :3, 2])
    assert ok_full.mean() < 0.8 and (plan.line >= 0).sum() < (full.line >= 0).sum()


def test_oracle_registration_plans_on_the_true_structure(moruss):
    """The ``registration="oracle"`` ablation: the target estimate is the subject's true structure."""
    from rus_gym.envs.plans.moruss import _world, plan_target, true_structure_points

    env = moruss[0]
    task = env.task
    plan = plan_target(task.scene, task.subject, TARGET, "oracle")
    np.testing.assert_allclose(plan.estimate, _world(task.scene, true_structure_points(task.subject, TARGET)))
    assert plan.assd == 0.0
    atlas_plan = task.plan(TARGET)
    assert atlas_plan.assd > 0.0  # the registered atlas is not the subject
    # the oracle base stands beside the couch on the target's side, level with the target
    T = task.scene.T_world_body
    x = (plan.b_star[:2] - T[:2, 3]) @ T[:2, 0]
    assert x < -0.3  # the liver lies right of the midline: the right side (body −x)
    assert plan.b_star[1] == pytest.approx(plan.estimate[:, 1].mean(), abs=1e-9)


@pytest.mark.slow
def test_the_papers_scan_runs_to_the_end_and_sees_the_liver_on_train_subjects():
    """The plan's and scan's failure modes found on train subjects, each one subject: a lift across the gap
    between trunk and arm (0: 57 N), a line ending at the rim of the reach (1: 8 of 11 lines lost), a path on
    the arm (2 and 5: liver coverage 0), a vertical lift off a steep flank (5: the 15 N abort). Under the
    paper's law every scan runs to its end and images a tenth of the liver or more."""
    env = ForensicEnv(subjects=[0, 1, 2, 5], targets=("liver",), obs_mode="features")
    try:
        for sid in (0, 1, 2, 5):
            _, infos, _, terminated = _run(env, "moruss", options={"subject": sid})
            assert not terminated, f"subject {sid}: {infos[-1].get('termination')}"
            assert infos[-1]["progress"] == pytest.approx(1.0, abs=0.01)
            assert infos[-1]["final_coverage"] > 0.1, f"subject {sid}"
    finally:
        env.close()
