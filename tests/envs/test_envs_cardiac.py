"""RusCardiac-v0 specifics: spaces and modes, the paper's laws as baselines, vector envs, video, long runs."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import rus_gym  # noqa: F401  (registers the ids)
from policies.baselines import BASELINES, make_baseline
from rus_gym.anatomy import subject_ids
from rus_gym.envs.cardiac import FEATURE_INDEX, FEATURE_NAMES
from rus_gym.errors import UnknownNameError

TEST = subject_ids("test")
SUBJECT = [TEST[0]]


def test_spaces_by_obs_mode():
    for mode, check in (
        ("image", lambda s: s.shape == (1, 128, 128) and s.dtype == np.uint8),
        ("features", lambda s: s.shape == (len(FEATURE_NAMES),)),
        ("dict", lambda s: set(s.spaces) == {"image", "features"}),
    ):
        env = gym.make("RusCardiac-v0", subjects=SUBJECT, obs_mode=mode)
        assert check(env.observation_space), mode
        obs, _ = env.reset(seed=0)
        assert env.observation_space.contains(obs)
        env.close()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"obs_mode": "pixels"}, "obs_mode='pixels' is not known"),
        ({"action_mode": "residul"}, "did you mean 'residual'"),
        ({"subjects": "tset"}, "did you mean 'test'"),
        ({"subjects": [123456]}, "not a known subject"),
        ({"paths": "some"}, "paths='some'"),
        ({"scan_speed": -1.0}, "scan_speed"),
        ({"w_force": float("nan")}, "w_force"),
        ({"roi": "apical"}, "roi='apical' is not known"),
    ],
)
def test_bad_arguments_are_named(kwargs, match):
    with pytest.raises((ValueError, UnknownNameError, TypeError), match=match):
        gym.make("RusCardiac-v0", **kwargs)


def test_reset_subject_option_and_split_guard():
    env = gym.make("RusCardiac-v0", subjects=TEST[:2])
    _, info = env.reset(seed=0, options={"subject": TEST[1]})
    assert info["subject"] == TEST[1]
    with pytest.raises(ValueError, match="not one of this env's subjects"):
        env.reset(options={"subject": subject_ids("train")[0]})
    env.close()


def test_residual_zero_is_the_paper_law_and_absolute_replaces_it():
    """A zero residual action applies the paper's law (ISC steers, admittance moves the depth); a zero
    absolute action keeps the planned pose at the nominal depth."""
    trace = {}
    for mode in ("residual", "absolute"):
        env = gym.make("RusCardiac-v0", subjects=SUBJECT, action_mode=mode, obs_mode="features")
        env.reset(seed=1)
        tilts, depths = [], []
        for _ in range(120):
            obs, _, term, trunc, info = env.step(np.zeros(3))
            tilts.append(info["tilt_inplane"])
            depths.append(info["depth_offset"])
            if term or trunc:
                break
        trace[mode] = (np.array(tilts), np.array(depths))
        env.close()
    assert np.all(trace["absolute"][0] == 0.0) and np.all(trace["absolute"][1] == 0.0)
    assert np.any(trace["residual"][0] != 0.0), "the ISC never steered"
    assert np.any(np.abs(trace["residual"][1]) > 1e-4), "the admittance never moved the probe"


def test_baselines_predict_like_sb3_single_and_batched():
    env = gym.make("RusCardiac-v0", subjects=SUBJECT, obs_mode="dict")
    obs, _ = env.reset(seed=0)
    for name in BASELINES:
        pol = make_baseline(name, env, seed=0)
        a, state = pol.predict(obs, deterministic=True)
        assert a.shape == (3,) and a.dtype == np.float32 and state is None
        assert env.action_space.contains(a)
        batch = {k: np.stack([v, v]) for k, v in obs.items()}
        ab, _ = pol.predict(batch, episode_start=np.array([True, False]))
        assert ab.shape == (2, 3)
    iscadm, _ = make_baseline("isc_admittance", env).predict(obs)
    assert np.all(iscadm == 0)  # residual mode: the paper's system is the zero residual
    none, _ = make_baseline("none", env).predict(obs)
    f = obs["features"]
    np.testing.assert_allclose(none, [-f[FEATURE_INDEX["law_steer"]], 0.0, -f[FEATURE_INDEX["law_depth"]]],
                               atol=1e-6)
    with pytest.raises(UnknownNameError, match="did you mean 'admittance'"):
        make_baseline("admitance", env)
    env.close()
    img_env = gym.make("RusCardiac-v0", subjects=SUBJECT, obs_mode="image")
    with pytest.raises(ValueError, match="features"):
        make_baseline("none", img_env)
    img_env.close()


def _mean_mu0(policy_name: str, subjects: list[int], steps: int = 150) -> float:
    vals = []
    for sid in subjects:
        env = gym.make("RusCardiac-v0", subjects=[sid], obs_mode="features")
        pol = make_baseline(policy_name, env)
        obs, _ = env.reset(seed=0)
        for _ in range(steps):
            a, _ = pol.predict(obs)
            obs, _, term, trunc, info = env.step(a)
            vals.append(info["mu0"])
            if term or trunc:
                break
        env.close()
    return float(np.mean(vals))


def test_isc_admittance_beats_the_visual_plan_alone_on_mu0():
    """Tang Fig. 13: with ISC (and admittance) the mean grey value in Ω is higher than without."""
    subjects = TEST[:3]
    assert _mean_mu0("isc_admittance", subjects) > _mean_mu0("none", subjects)


def test_async_vector_env_and_sb3_subproc():
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    # worker processes start fresh: the "module:id" form imports rus_gym (and so registers the ids) there
    venv = gym.make_vec("rus_gym:RusCardiac-v0", num_envs=2, vectorization_mode="async", subjects=SUBJECT,
                        obs_mode="features")
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (2, len(FEATURE_NAMES))
    obs, r, term, trunc, _ = venv.step(np.zeros((2, 3)))
    assert r.shape == (2,) and np.all(np.isfinite(r))
    venv.close()
    sb = make_vec_env("rus_gym:RusCardiac-v0", n_envs=2, vec_env_cls=SubprocVecEnv,
                      env_kwargs={"subjects": SUBJECT, "obs_mode": "image"})
    o = sb.reset()
    assert o.shape == (2, 1, 128, 128)
    o, r, d, _ = sb.step(np.zeros((2, 3)))
    assert np.all(np.isfinite(r))
    sb.close()


def test_rgb_array_render_and_record_video(tmp_path):
    from gymnasium.wrappers import RecordVideo

    env = gym.make("RusCardiac-v0", subjects=SUBJECT, render_mode="rgb_array")
    env = RecordVideo(env, str(tmp_path), episode_trigger=lambda e: True, disable_logger=True)
    env.reset(seed=0)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8 and frame.std() > 5
    for _ in range(10):
        env.step(np.zeros(3))
    env.close()
    assert list(tmp_path.glob("*.mp4")), "RecordVideo wrote no video"


@pytest.mark.slow
def test_ten_thousand_random_steps_over_twenty_subjects():
    env = gym.make("RusCardiac-v0", subjects=TEST[:20], obs_mode="dict")
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    seen = set()
    for _ in range(10_000):
        obs, r, term, trunc, info = env.step(rng.uniform(-1.2, 1.2, 3))
        assert np.isfinite(r) and np.all(np.isfinite(obs["features"]))
        seen.add(info["subject"])
        if term or trunc:
            env.reset()
    env.close()
    assert len(seen) >= 10


def test_image_quality_is_the_visible_heart_area_weighted_by_centring():
    """info['image_quality'] = A (1 + c)/2 with A the visible heart area over the sector — recomputed here from
    the frame's own labels and visibility; μ0 stays reported; the quality reward term is w_quality · q."""
    from rus_gym.ultrasound.metrics import target_view

    env = gym.make("RusCardiac-v0", subjects=SUBJECT, obs_mode="features", paths="all")
    try:
        _, info = env.reset(seed=1)
        assert {"image_quality", "heart_area", "mu0", "at_tilt_limit"} <= set(info)
        u = env.unwrapped
        seen_heart = 0
        for _ in range(60):
            _, _, term, trunc, info = env.step(np.zeros(3))
            fr, task = u._frame, u.task
            view = target_view(fr.labels, fr.visible, task.heart_lut, task.apex_px, task.sim.probe.sector / 2)
            area = view.visible_px / np.count_nonzero(task.sim.fov)
            assert info["heart_area"] == pytest.approx(area)
            assert info["image_quality"] == pytest.approx(area * 0.5 * (1 + view.centring))
            assert info["reward_quality"] == pytest.approx(u.w["quality"] * info["image_quality"])
            assert 0.0 <= info["mu0"] <= 1.0 and info["at_tilt_limit"] in (0.0, 1.0)
            seen_heart += view.visible_px > 0
            if term or trunc:
                break
        assert seen_heart > 0  # the plan looks at the heart
    finally:
        env.close()


def test_roi_presets_match_the_window_volumes_and_the_paper_ratios_stay():
    from rus_gym.anatomy.subject import CARDIAC_ROI_RATIOS
    from rus_gym.pipeline.roi import G1E_RATIO, G1G3_RATIO, ROI_PRESETS, WIDTH_RATIO, roi_ratios

    assert tuple(ROI_PRESETS.values()) == CARDIAC_ROI_RATIOS
    assert roi_ratios("tang2024") == (G1E_RATIO, G1G3_RATIO, WIDTH_RATIO, 0.0) == (0.4, 0.25, 0.3, 0.0)
    with pytest.raises(UnknownNameError, match="parasternal"):
        roi_ratios("parasternl")


def test_heart_prior_is_the_plan_centroid_plus_the_offset_in_the_body_frame():
    """heart_prior: the planned positions' centroid taken into the body frame, the preset's offset added there,
    and the point brought back to the world — checked with a rotated, shifted body frame."""
    from rus_gym.envs.cardiac import HEART_PRIOR_OFFSET, heart_prior, plan_centroid

    rng = np.random.default_rng(0)
    c, s = np.cos(0.7), np.sin(0.7)
    T_body_world = np.eye(4)
    T_body_world[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T_body_world[:3, 3] = [0.3, -0.2, 0.1]
    paths = []
    for n in (5, 9):
        P = np.tile(np.eye(4), (n, 1, 1))
        P[:, :3, 3] = rng.normal(size=(n, 3))
        paths.append(P)
    allp = np.concatenate([p[:, :3, 3] for p in paths])
    centroid_body = T_body_world[:3, :3] @ allp.mean(axis=0) + T_body_world[:3, 3]
    assert plan_centroid(paths, T_body_world) == pytest.approx(centroid_body)
    for roi, off in HEART_PRIOR_OFFSET.items():
        world = heart_prior(paths, T_body_world, roi)
        back = T_body_world[:3, :3] @ world + T_body_world[:3, 3]
        assert back == pytest.approx(centroid_body + np.asarray(off))


def test_heart_prior_bearing_is_the_plan_prior_in_the_probe_frame_near_but_not_at_the_heart():
    """The features' heart_prior_bearing/distance are the plan's prior seen from the probe (recomputed here from
    the probe pose); the prior lies within a few centimetres of the true heart centre but is not it."""
    from rus_gym.anatomy import make_subject

    env = gym.make("RusCardiac-v0", subjects=SUBJECT, obs_mode="features")
    try:
        obs, _ = env.reset(seed=0)
        u = env.unwrapped
        i = FEATURE_INDEX["heart_prior_bearing_0"]
        for _ in range(3):
            T = u.task.scene.T_world_probe()
            d = T[:3, :3].T @ (u.task.heart_prior - T[:3, 3])
            assert obs[i:i + 3] == pytest.approx(d / np.linalg.norm(d), abs=1e-5)
            assert obs[FEATURE_INDEX["heart_prior_distance"]] == pytest.approx(np.linalg.norm(d) / 0.2, abs=1e-5)
            assert d[2] > 0.0  # ahead of the probe, into the body
            obs, *_ = env.step(np.zeros(3))
        subject = make_subject(SUBJECT[0])
        T_wb = np.linalg.inv(u.task.scene.T_body_world)
        heart = T_wb[:3, :3] @ subject.landmarks["heart"] + T_wb[:3, 3]
        miss = np.linalg.norm(u.task.heart_prior - heart)
        assert 1e-3 < miss < 0.045
    finally:
        env.close()


def _prior_angle(obs: np.ndarray) -> float:
    """Angle (deg) between the beam (probe +z) and the heart prior's bearing in the features."""
    i = FEATURE_INDEX["heart_prior_bearing_0"]
    return float(np.degrees(np.arccos(np.clip(obs[i + 2], -1.0, 1.0))))


def test_heart_steer_turns_each_tilt_toward_the_prior_and_cancels_part_of_the_isc():
    """``scripted:heart_steer`` (policies.scripted) on synthetic features: a prior ahead asks for no tilt (only
    the cancelled share of the ISC's increment); a prior to the probe's +x a positive in-plane tilt, to +y a
    negative out-of-plane one, each saturated at ``rate``; small errors get a proportional step."""
    from policies.scripted import HeartSteer

    env = gym.make("RusCardiac-v0", subjects=SUBJECT, obs_mode="features")
    try:
        pol = HeartSteer(env, rate=0.125, isc_keep=0.5)
        x = np.zeros((4, len(FEATURE_NAMES)))
        i, law = FEATURE_INDEX["heart_prior_bearing_0"], FEATURE_INDEX["law_steer"]
        x[:, i:i + 3] = [[0, 0, 1], [0.5, 0, 0.866], [0, 0.5, 0.866], [np.sin(0.002), 0, np.cos(0.002)]]
        x[:, law] = [0.6, 0.0, 0.0, 0.0]
        a = pol.actions(x)
        step = env.unwrapped.max_tilt_step
        np.testing.assert_allclose(a[0], [-0.3, 0.0, 0.0], atol=1e-7)  # half of the ISC's 0.6 cancelled
        np.testing.assert_allclose(a[1], [0.125, 0.0, 0.0], atol=1e-7)
        np.testing.assert_allclose(a[2], [0.0, -0.125, 0.0], atol=1e-7)
        np.testing.assert_allclose(a[3], [0.002 / step, 0.0, 0.0], rtol=1e-5)  # inside the saturation: P law
        for bad, match in (({"rate": 0.0}, "rate=0"), ({"isc_keep": 1.5}, r"isc_keep=1\.5")):
            with pytest.raises(ValueError, match=match):
                HeartSteer(env, **bad)
        with pytest.raises(ValueError, match="features of shape"):
            pol.actions(np.zeros((2, 3)))
        from policies.registry import resolve_policy

        whole = resolve_policy("scripted:heart_steer_no_isc", env, "RusCardiac-v0")
        np.testing.assert_allclose(whole.actions(x)[0], [-0.6, 0.0, 0.0], atol=1e-7)  # the ISC cancelled whole
        with pytest.raises(ValueError, match="non-finite"):
            pol.predict(np.full(len(FEATURE_NAMES), np.nan))
    finally:
        env.close()
    absolute = gym.make("RusCardiac-v0", subjects=SUBJECT, obs_mode="features", action_mode="absolute")
    try:
        with pytest.raises(ValueError, match="action_mode='absolute'"):
            HeartSteer(absolute)
    finally:
        absolute.close()


def test_heart_hold_drives_both_tilts_to_its_angle_and_cancels_the_isc():
    """``scripted:heart_hold`` on synthetic features: far from its angle each tilt moves at ``rate`` (the ISC's
    increment cancelled on top, within the ±1 action); at its angle only the ISC is cancelled; small errors get
    a proportional step; an angle beyond the limit is refused."""
    from policies.registry import resolve_policy
    from policies.scripted import HEART_HOLD_DEG, HeartHold

    env = gym.make("RusCardiac-v0", subjects=SUBJECT, obs_mode="features")
    try:
        pol = resolve_policy("scripted:heart_hold", env, "RusCardiac-v0")
        assert isinstance(pol, HeartHold) and pol.tilt_deg == HEART_HOLD_DEG
        u = env.unwrapped
        lim, step = u.max_tilt, u.max_tilt_step
        t_in, t_out = np.deg2rad(HEART_HOLD_DEG)
        x = np.zeros((3, len(FEATURE_NAMES)))
        i_in, i_out, law = FEATURE_INDEX["tilt_inplane"], FEATURE_INDEX["tilt_outplane"], FEATURE_INDEX["law_steer"]
        x[:, law] = [0.4, -0.5, 1.0]
        x[1, [i_in, i_out]] = [t_in / lim, t_out / lim]  # at its angle
        x[2, [i_in, i_out]] = [(t_in + 0.5 * step) / lim, (t_out - 0.25 * step) / lim]  # half a step past it
        a = pol.actions(x)
        np.testing.assert_allclose(a[0], [-1.0, -1.0, 0.0], atol=1e-6)  # −1 − 0.4 clipped to −1; −1 for out-of-plane
        np.testing.assert_allclose(a[1], [0.5, 0.0, 0.0], atol=1e-6)  # the ISC's −0.5 cancelled; held out of plane
        np.testing.assert_allclose(a[2], [-1.0, 0.25, 0.0], atol=1e-6)  # −0.5 − 1.0 clipped; +0.25 back
        for bad, match in (({"tilt_deg": (-20.0, 0.0)}, "within ±15"), ({"rate": 0.0}, "rate=0")):
            with pytest.raises(ValueError, match=match):
                HeartHold(env, **bad)
    finally:
        env.close()


def test_heart_steer_aims_the_beam_at_the_prior_and_sees_more_heart_than_the_paper_law():
    """On a test subject's path (seed 0) the steer turns the beam toward the plan's heart prior — the env's tilt
    signs are the ones the law assumes — and images more of the heart than ``isc_admittance`` at no more force
    error."""
    from policies.registry import resolve_policy

    runs = {}
    for name in ("isc_admittance", "scripted:heart_steer"):
        env = gym.make("RusCardiac-v0", subjects=SUBJECT, obs_mode="features")
        pol = resolve_policy(name, env, "RusCardiac-v0")
        obs, _ = env.reset(seed=0)
        angle, heart, f_err, done = [], [], [], False
        while not done:
            a, _ = pol.predict(obs)
            obs, _, term, trunc, info = env.step(a)
            angle.append(_prior_angle(obs))
            heart.append(info["heart_area"])
            f_err.append(info["force_error"])
            done = term or trunc
        env.close()
        assert not term
        runs[name] = (np.array(angle), float(np.mean(heart)), float(np.sqrt(np.mean(np.square(f_err)))))
    (a_law, h_law, f_law), (a_st, h_st, f_st) = runs["isc_admittance"], runs["scripted:heart_steer"]
    n = len(a_st) // 2
    assert np.mean(a_st[n:]) < np.mean(a_law[n:]) - 1.0  # the beam turned toward the prior (2.0° on 1100)
    assert h_st > 1.05 * h_law, (h_st, h_law)  # +9 % on 1100
    assert f_st <= f_law + 0.05, (f_st, f_law)
