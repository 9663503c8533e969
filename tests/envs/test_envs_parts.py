"""The shared parts environments are composed of: path follower, probe command, multi-rate loop, feature
tables, termination rules, the plan cache and the composite frame."""

from __future__ import annotations

import numpy as np
import pytest

from rus_gym.envs.base import TerminationRules
from rus_gym.envs.features import Feature, FeatureTable
from rus_gym.envs.plans import cached_paths
from rus_gym.envs.render import Label, Trace, composite_frame
from rus_gym.envs.scan import MultiRateLoop, PathFollower, ProbeCommand, clip_scalar, path_length
from rus_gym.geometry import rotx, roty, transform


def _line(n, length, y=0.0):
    """n poses along x over ``length`` m, probe looking down."""
    return np.stack([transform(rotx(np.pi), [x, y, 0.1]) for x in np.linspace(0.0, length, n)])


def test_path_follower_advances_switches_paths_and_reports_progress():
    paths = [_line(11, 0.10), _line(6, 0.05, y=0.02)]
    f = PathFollower(paths, speed=0.03, dt=1.0)
    assert f.lengths == pytest.approx([0.10, 0.05])
    f.begin([1, 0])  # the second path first (boustrophedon orders are the env's choice)
    assert f.index == 1 and f.progress() == 0.0
    f.advance()
    np.testing.assert_allclose(f.pose()[:3, 3], [0.03, 0.02, 0.1], atol=1e-12)
    assert f.progress() == pytest.approx(0.03 / 0.15)
    f.advance()
    assert f.path_done() and f.next_path() and f.index == 0 and f.s == 0.0
    assert f.progress() == pytest.approx(0.05 / 0.15)
    for _ in range(4):
        f.advance()
    assert f.path_done() and not f.next_path()
    assert f.progress() == 1.0
    np.testing.assert_allclose(f.pose()[:3, 3], [0.10, 0.0, 0.1], atol=1e-12)  # clamped at the path's end
    with pytest.raises(ValueError, match="paths=\\[\\] is empty"):
        PathFollower([], 0.01, 1 / 30)


def test_path_follower_slerps_between_poses():
    P = np.stack([transform(np.eye(3), [0, 0, 0]), transform(roty(0.4), [0.01, 0, 0])])
    f = PathFollower([P], speed=0.005, dt=1.0)
    f.begin([0])
    f.advance()
    T = f.pose()
    np.testing.assert_allclose(T[:3, :3], roty(0.2), atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [0.005, 0, 0], atol=1e-12)
    assert path_length(P) == pytest.approx(0.01)


def test_path_follower_refuses_a_path_that_is_not_rigid_poses_naming_the_path_and_pose():
    good = np.stack([transform(np.eye(3), [0, 0, 0]), transform(roty(0.4), [0.01, 0, 0])])
    sheared = good.copy()
    sheared[1, 0, 1] = 0.3
    flipped = good.copy()
    flipped[1, :3, 0] *= -1  # det −1: a reflection
    nan = good.copy()
    nan[0, 2, 3] = np.nan
    for bad, where in ((sheared, "paths\\[1\\]\\[1\\]"), (flipped, "paths\\[1\\]\\[1\\]"),
                       (nan, "paths\\[1\\]\\[0\\]")):
        with pytest.raises(ValueError, match=where + " is not a rigid transform"):
            PathFollower([good, bad], 0.01, 1 / 30)
    with pytest.raises(ValueError, match="paths\\[0\\] has shape \\(2, 3, 4\\)"):
        PathFollower([good[:, :3]], 0.01, 1 / 30)


def test_probe_command_limits_and_modes():
    c = ProbeCommand(max_tilt_step=0.1, max_tilt=0.25, max_depth=0.004)
    c.apply(np.array([1.0, -1.0, 0.5]), law_steer=0.05, law_dz=0.001, residual=True)
    assert c.tilt_in == pytest.approx(0.15) and c.tilt_out == pytest.approx(-0.1)
    assert c.depth == pytest.approx(-0.001 + 0.002)
    for _ in range(5):
        c.apply(np.array([1.0, -1.0, 0.0]), law_steer=0.05, law_dz=0.0, residual=False)
    assert c.tilt_in == 0.25 and c.tilt_out == -0.25  # the accumulated tilts stop at ±max_tilt
    np.testing.assert_allclose(c.tilt_rate, [0.0, 0.0])  # held at the limits: no change in the last step
    c.apply(np.zeros(3), law_steer=0.05, law_dz=0.001, residual=False)
    assert c.tilt_in == 0.25 and c.depth == 0.0  # absolute: the law is not applied
    c.apply(np.array([-0.5, 0.3, 0.0]), law_steer=0.0, law_dz=0.0, residual=False)
    np.testing.assert_allclose(c.tilt_rate, [-0.05, 0.03])  # the last change: fanning back, not out
    c.return_upright(0.0)
    np.testing.assert_allclose(c.tilt_rate, [-0.1, 0.1])  # back towards upright at the rate limit
    c.reset()
    np.testing.assert_allclose(c.tilt_rate, [0.0, 0.0])
    T = c.pose(transform(np.eye(3), [0, 0, 0.1]), indentation=0.003)
    np.testing.assert_allclose(T[:3, 3], [0, 0, 0.103])  # pushed along the beam (+z of the probe)
    assert clip_scalar(float("nan"), 0, 1) != clip_scalar(float("nan"), 0, 1)  # NaN kept, as np.clip


def test_multi_rate_loop_interpolates_the_joint_target_and_samples_force():
    class FakeScene:
        def __init__(self):
            self.q_target = np.zeros(2)
            self.targets, self.substeps = [], []
            self.model = type("M", (), {"opt": type("O", (), {"timestep": 0.002})()})()

        def set_probe_target(self, T):
            return type("R", (), {"q": np.array([1.0, 2.0])})()

        def set_joint_target(self, q):
            self.targets.append(q.copy())

        def servo_between(self, q_from, q_to, frac):
            self.set_joint_target(q_from + frac * (q_to - q_from))

        def step_control_period(self, n_substeps):
            self.substeps.append(n_substeps)

        def contact_force_normal(self):
            return 5.0

    sc = FakeScene()
    samples = []
    MultiRateLoop((2, 3)).run(sc, np.eye(4), lambda f, dt: samples.append((f, dt)))
    np.testing.assert_allclose(sc.targets, [[0.5, 1.0], [1.0, 2.0]])
    assert sc.substeps == [2, 3] and samples == [(5.0, 0.004), (5.0, 0.006)]
    with pytest.raises(ValueError, match="chunks"):
        MultiRateLoop(())


def test_multi_rate_loop_seeds_the_ik_without_snapping_the_servos_back_to_the_seed():
    """``ik_seed`` starts the period's IK on a planned branch; the chunk targets still run from the last period's
    joint target to the solution. Before this, RusForensic-v0 set the planned configuration as the joint target
    itself, so every period's command restarted at the plan: with the probe fanned 10° (wrist 0.4 rad off the
    plan) the servos swung 0.3 rad within each period and the force RMSE of a fan doubled (1.1 → 2.1 N)."""

    class FakeScene:
        def __init__(self):
            self.q_target = np.array([0.2, 0.2])
            self.seen_seed, self.targets = None, []
            self.model = type("M", (), {"opt": type("O", (), {"timestep": 0.002})()})()

        def set_probe_target(self, T):
            self.seen_seed = self.q_target.copy()  # the DLS warm-starts from the current joint target
            self.q_target = np.array([1.0, 2.0])
            return type("R", (), {"q": self.q_target.copy()})()

        def set_joint_target(self, q):
            self.q_target = np.asarray(q, float).copy()
            self.targets.append(self.q_target)

        def servo_between(self, q_from, q_to, frac):
            self.set_joint_target(q_from + frac * (q_to - q_from))

        def step_control_period(self, n_substeps):
            pass

    sc = FakeScene()
    MultiRateLoop((2, 3)).run(sc, np.eye(4), ik_seed=np.array([5.0, 5.0]))
    np.testing.assert_allclose(sc.seen_seed, [5.0, 5.0])  # the IK started from the seed
    np.testing.assert_allclose(sc.targets[1:], [[0.6, 1.1], [1.0, 2.0]])  # the servos from 0.2, not from 5


def _torso():
    from rus_gym.anatomy.volume import HeightMap

    x = np.arange(-0.30, 0.30 + 1e-9, 0.005)
    y = np.arange(-0.80, 0.10 + 1e-9, 0.005)
    X, Y = np.meshgrid(x, y)
    u = 1.0 - (np.abs(X / 0.17) ** 2.5 + np.abs((Y + 0.30) / 0.38) ** 4)
    z = np.where(u > 0, 0.20 * np.clip(u, 0.0, 1.0) ** (1 / 2.5), 0.0)
    return HeightMap(z=z, x0=float(x[0]), y0=float(y[0]), dx=0.005, dy=0.005)


def test_multi_rate_loop_keeps_the_panda_under_cartesian_impedance():
    """Through MultiRateLoop the Panda's probe target stays the impedance set-point (a joint target would switch
    the law off): 10 mm into the skin, tissue and the 800 N/m Cartesian spring share the offset as series
    springs (a joint servo, far stiffer, would press the probe in almost all the way)."""
    from rus_gym.world import build_scene

    scene = build_scene(_torso(), robot="panda", probe="phased", respiration_amplitude=0.0)
    assert scene.torque_controlled and scene.n_substeps == 34
    p, _ = scene.skin_surface(0.02, -0.2)
    T = scene.T_world_body @ transform(np.diag([1.0, -1.0, -1.0]), p - np.array([0.0, 0.0, 0.010]))
    loop = MultiRateLoop()
    assert loop.chunks_for(34) == (6, 6, 6, 6, 6, 4) and loop.chunks_for(17) == loop.chunks
    samples = []
    for _ in range(60):
        samples.clear()
        loop.run(scene, T, lambda f, dt: samples.append((f, dt)))
    assert len(samples) == 6 and sum(dt for _, dt in samples) == pytest.approx(1 / 30)
    gap = -float(np.mean(scene.face_gap(32)))
    k_cart, k_tissue = 800.0, scene.tissue_stiffness
    assert gap == pytest.approx(0.010 * k_cart / (k_cart + k_tissue), rel=0.25)
    assert samples[-1][0] == pytest.approx(k_tissue * gap, rel=0.15)
    # without force samples the period is one compiled call; the set-point still holds
    loop.run(scene, T)
    assert -float(np.mean(scene.face_gap(32))) == pytest.approx(gap, rel=0.05)
    assert scene.warnings() == {}


def test_feature_table_builds_the_box_and_clips_the_vector():
    class E:
        a = 0.5
        block = np.array([2.0, -3.0, 0.25])

    table = FeatureTable([
        Feature("a", 0.0, 1.0, lambda e: e.a, "a scalar"),
        Feature("b", -1.0, 1.0, lambda e: e.block, "a block", size=3),
    ])
    assert table.names == ("a", "b_0", "b_1", "b_2") and table.index["b_1"] == 2
    space = table.space()
    np.testing.assert_array_equal(space.low, [0, -1, -1, -1])
    v = table.vector(E())
    np.testing.assert_array_equal(v, np.array([0.5, 1.0, -1.0, 0.25], np.float32))
    assert v.dtype == np.float32 and space.contains(v)
    assert [r[0] for r in table.describe()] == list(table.names)
    with pytest.raises(ValueError, match="declared twice"):
        FeatureTable([Feature("a", 0, 1, lambda e: 0), Feature("a", 0, 1, lambda e: 0)])
    with pytest.raises(ValueError, match="low < high"):
        FeatureTable([Feature("a", 1, 0, lambda e: 0)])


def test_termination_rules():
    rules = TerminationRules(force_abort=15.0, contact_loss_s=0.1)
    assert rules.check(16.0, True, 1 / 30) == "force_abort"
    assert [rules.check(1.0, False, 1 / 30) for _ in range(4)] == [None, None, None, "contact_lost"]
    rules.reset()
    assert rules.check(1.0, False, 1 / 30) is None
    # a task that lifts the probe between patches: contact loss never ends the episode
    lifts = TerminationRules(contact_loss_s=None)
    assert all(lifts.check(0.0, False, 1.0) is None for _ in range(100))
    assert lifts.check(20.0, False, 1.0) == "force_abort"
    with pytest.raises(ValueError, match="force_abort"):
        TerminationRules(force_abort=0.0)
    with pytest.raises(ValueError, match="contact_loss_s"):
        TerminationRules(contact_loss_s=-1.0)


def test_plan_cache_memory_disk_and_damaged_files(tmp_path, monkeypatch):
    from rus_gym.envs import plans

    monkeypatch.setenv("RUS_GYM_CACHE", str(tmp_path))
    monkeypatch.setattr(plans, "_MEMO", {})
    calls = []

    def plan():
        calls.append(1)
        return [_line(3, 0.01), _line(4, 0.02)]

    a = cached_paths("test", 7, "k1", plan)
    b = cached_paths("test", 7, "k1", plan)
    assert len(calls) == 1 and a is b
    monkeypatch.setattr(plans, "_MEMO", {})
    c = cached_paths("test", 7, "k1", plan)  # from disk
    assert len(calls) == 1 and all(np.array_equal(x, y) for x, y in zip(a, c))
    f = next((tmp_path / "plans").glob("test_7_k1.npz"))
    f.write_bytes(b"damaged")
    monkeypatch.setattr(plans, "_MEMO", {})
    cached_paths("test", 7, "k1", plan)  # planned again
    assert len(calls) == 2
    cached_paths("test", 7, "k2", plan)  # another key: another plan
    assert len(calls) == 3


def test_composite_frame_layout():
    bmode = np.full((128, 128), 100, np.uint8)
    scene = np.zeros((240, 320, 3), np.uint8)
    img = composite_frame(bmode, scene, [Trace(np.linspace(0, 10, 50), 0.0, 10.0, 90, 84, (255, 0, 0))],
                          [Label("F 5.0 N", 4, (0, 0, 0))])
    assert img.shape == (256 + 96, 256 + 341, 3) and img.dtype == np.uint8
    assert (img[:256, :256] == 100).all()
    strip = img[256:]
    assert (strip[..., 0] > 200).any() and (strip[..., 1] < 50).any()  # the red trace is drawn


def _label_noise_reference(classes, visible, n_classes, rng):
    """The label-noise model in numpy (RusMuscle-v0's first implementation), for the compiled one."""
    pred = np.where(visible, classes, 0).astype(np.uint8)
    draw = rng.integers(0, 3, n_classes)
    draw[0] = 0
    erode, dilate = draw == 1, draw == 2
    p = np.pad(pred, 1, mode="edge")
    nbrs = (p[:-2, 1:-1], p[2:, 1:-1], p[1:-1, :-2], p[1:-1, 2:])
    out = pred.copy()
    if erode.any():
        edge = (nbrs[0] != pred) | (nbrs[1] != pred) | (nbrs[2] != pred) | (nbrs[3] != pred)
        out[edge & np.take(erode, pred)] = 0
        before = np.bincount(pred.ravel(), minlength=n_classes)
        keep = erode & (2 * np.bincount(out.ravel(), minlength=n_classes) < before)
        if keep.any():
            erode = erode & ~keep
            out = np.where(np.take(keep, pred), pred, out)
    if dilate.any():
        free = (out == 0) | np.take(erode, out)
        for nb in nbrs:
            take = free & np.take(dilate, nb) & (nb != out)
            out = np.where(take, nb, out)
            free &= ~take
    counts = np.bincount(out.ravel(), minlength=n_classes)
    small = (counts < 4) & (counts > 0)
    small[0] = False
    out[np.take(small, out)] = 0
    return out


def test_muscle_compiled_frame_kernels_equal_the_numpy_model():
    """RusMuscle-v0's per-frame kernels: the noise model's labels, and the per-class confidence sums (top
    probability of the 5 × 5 box-smoothed one-hot), counts and confusion of label_noise_segmentation's output."""
    from rus_gym.envs.muscle import _frame_stats, label_noise_labels, label_noise_segmentation

    g = np.random.default_rng(1)
    for t in range(40):
        C = int(g.integers(2, 7))
        cls = np.kron(g.integers(0, C, (16, 16)).astype(np.uint8), np.ones((8, 8), np.uint8))
        cls[g.integers(0, 128, 5), :] = g.integers(0, C)  # thin rows (erosion keeps them)
        cls[g.integers(0, 128, 20), g.integers(0, 128, 20)] = g.integers(0, C, 20)  # specks (dropped)
        vis = g.random((128, 128)) > 0.05
        ref = _label_noise_reference(cls, vis, C, np.random.default_rng(t))
        lab = label_noise_labels(cls, vis, C, np.random.default_rng(t))
        np.testing.assert_array_equal(lab, ref)
        lab2, prob = label_noise_segmentation(cls, vis, C, np.random.default_rng(t))
        np.testing.assert_array_equal(lab2, ref)
        counts, sums, confusion = _frame_stats(lab, cls, C)
        np.testing.assert_array_equal(counts, np.bincount(ref.ravel(), minlength=C))
        np.testing.assert_allclose(sums, np.bincount(ref.ravel(), weights=prob.reshape(C, -1).max(0), minlength=C),
                                   atol=1e-4)
        np.testing.assert_array_equal(confusion, np.bincount(ref.ravel().astype(int) * C + cls.ravel(),
                                                             minlength=C * C).reshape(C, C))


def test_muscle_frame_voxels_equal_eq3_with_class_outlines():
    """RusMuscle-v0's compiled Eq. 3 pass: outline points (class_outlines with the invalid mask), the grid voxels
    of every segmented pixel, and the target voxels segmented correctly for the first time."""
    from rus_gym.envs.muscle import VOXEL, _frame_voxels
    from rus_gym.pipeline.muscle_metrics import class_outlines

    g = np.random.default_rng(0)
    shape = (60, 70, 80)
    origin = np.array([-0.03, -0.03, -0.04])
    px = 3e-4
    inside = []
    for _ in range(10):
        lab = np.kron(g.integers(0, 4, (16, 16)).astype(np.uint8), np.ones((8, 8), np.uint8))
        truth = np.where(g.random(lab.shape) < 0.1, 0, lab).astype(np.uint8)
        invalid = g.random(lab.shape) < 0.02
        T = transform(rotx(g.uniform(-1, 1)), g.uniform(-0.02, 0.02, 3))
        target = g.integers(0, 4, int(np.prod(shape))).astype(np.uint8)
        filled0 = g.random(target.shape) < 0.3
        r, c = np.nonzero(lab)
        cls = lab[r, c]
        p = (T[:3, 0] * (c * px)[:, None] + T[:3, 1] * (r * px)[:, None]) + T[:3, 3]
        idx = np.floor((p - origin) / VOXEL + 0.5).astype(np.int64)
        ok = np.all((idx >= 0) & (idx < np.array(shape)), axis=1)
        inside.append(ok.mean())
        flat = np.ravel_multi_index(tuple(idx[ok].T), shape)
        good = truth[r[ok], c[ok]] == cls[ok]
        fv = flat[good]
        new = np.unique(fv[(target[fv] == cls[ok][good]) & ~filled0[fv]])
        outline = class_outlines(lab, invalid)[r, c]
        filled = filled0.copy()
        pts, cls_pts, flat2, cls_ok, n_new = _frame_voxels(lab, truth, invalid, T, px, origin, np.array(shape),
                                                           target, filled)
        np.testing.assert_array_equal(pts, p[outline])
        np.testing.assert_array_equal(cls_pts, cls[outline])
        np.testing.assert_array_equal(flat2, flat)
        np.testing.assert_array_equal(cls_ok, cls[ok])
        assert n_new == new.size and np.flatnonzero(filled & ~filled0).tolist() == new.tolist()
    assert min(inside) < 1.0 and max(inside) > 0.0  # frames partly outside the grid, and inside it
