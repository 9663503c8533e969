"""MORUSS planning (#16): exploration, atlas registration, ASSD, capability map, CSA and its LUT."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rus_gym.anatomy.atlas import atlas
from rus_gym.errors import CorruptFileError, DegenerateInputError
from rus_gym.geometry import rotz
from rus_gym.pipeline import csa as C
from rus_gym.pipeline import moruss as M
from rus_gym.pipeline.cli import main


@pytest.fixture(scope="module")
def coarse_map():
    # a coarse map for tests: 256 k samples, 4 cm cells
    return C.capability_map(n_samples=1 << 18, position_step=0.04)  # cached: the CLI test reuses it


@pytest.fixture(scope="module")
def mean_atlas():
    return atlas()


def _couch(rng, n=6000, z=0.74, half=(0.35, 1.0), tilt=0.0):
    uv = rng.uniform(-1, 1, (n, 2)) * half
    zz = z + np.tan(tilt) * uv[:, 0]
    return np.column_stack([uv, zz])


# --- exploration ---------------------------------------------------------------------------------------


def test_couch_plane_recovered_with_noise():
    rng = np.random.default_rng(0)
    tilt = np.deg2rad(2.0)
    couch = _couch(rng, tilt=tilt)
    floor = np.column_stack([rng.uniform(-2, 2, (8000, 2)), np.zeros(8000)])
    # a body: the upper half of an ellipsoid lying on the couch (torso-like), head end at +y heavier
    t = rng.uniform(0, 2 * np.pi, 20000)
    s = rng.uniform(0, np.pi / 2, 20000)
    body = np.column_stack([0.2 * np.cos(t) * np.cos(s), 0.8 * np.sin(t) * np.cos(s), 0.18 * np.sin(s)])
    body[:, 2] *= np.where(body[:, 1] > 0, 1.0, 0.6)  # the torso end is thicker
    body[:, 2] += 0.74 + np.tan(tilt) * body[:, 0] + 0.002
    pts = np.concatenate([couch, floor, body]) + rng.normal(0, 0.002, (34000, 3))
    ex = M.segment_body(pts)
    n = ex.couch_plane[:3]
    n_true = np.array([-np.sin(tilt), 0.0, np.cos(tilt)])
    assert np.degrees(np.arccos(n @ n_true)) < 0.5
    assert abs(-ex.couch_plane[3] - 0.74 * np.cos(tilt)) < 0.004
    assert len(ex.body_points) > 1000 and ex.body_points[:, 2].min() > 0.74 - 0.02
    # body frame: y along the long axis toward the thicker end, z up, origin near the body's centre
    T = ex.T_world_body
    assert T[:3, 1] @ [0, 1, 0] > 0.99 and T[:3, 2] @ n_true > 0.999
    assert np.linalg.norm(T[:2, 3]) < 0.05


def _wide_body_on_noisy_couch(seed):
    """Test subject 1101's failure mode (#16): a body covering all but 2 cm of the couch's width and Azure
    Kinect-like noise — σ 4.5 mm on the couch (0.45 of the 1 cm RANSAC threshold: the couch inliers' RMS
    exceeds the old flatness limit of 0.4 threshold) and 7 mm on the far floor (peeled as a stack of slices)."""
    rng = np.random.default_rng(seed)
    uv = rng.uniform(-1, 1, (12000, 2)) * (0.4, 1.0)
    free = (uv[:, 0] / 0.38) ** 2 + (uv[:, 1] / 0.85) ** 2 >= 1
    couch = np.column_stack([uv[free], 0.74 + rng.normal(0, 0.0045, int(free.sum()))])
    floor = np.column_stack([rng.uniform(-2, 2, (20000, 2)), rng.normal(0, 0.007, 20000)])
    t = rng.uniform(0, 2 * np.pi, 30000)
    s = rng.uniform(0, np.pi / 2, 30000)
    body = np.column_stack([0.38 * np.cos(t) * np.cos(s), 0.85 * np.sin(t) * np.cos(s), 0.22 * np.sin(s)])
    body[:, 2] *= np.where(body[:, 1] > 0, 1.0, 0.6)  # the torso end is thicker
    body[:, 2] += 0.74
    return np.concatenate([couch, floor, body + rng.normal(0, 0.003, body.shape)])


@pytest.mark.parametrize("seed", [0, 1])
def test_couch_found_under_a_wide_body_with_sensor_noise(seed):
    ex = M.segment_body(_wide_body_on_noisy_couch(seed))
    # the couch, not the floor nor a RANSAC slab through the body's top (z ≈ 0.86, which the support test
    # rejects: the body goes on below it)
    assert abs(-ex.couch_plane[3] - 0.74) < 0.003 and ex.couch_plane[2] > 0.9999
    assert len(ex.body_points) > 20000 and ex.body_points[:, 2].min() > 0.745
    assert ex.T_world_body[:3, 1] @ [0, 1, 0] > 0.99 and np.linalg.norm(ex.T_world_body[:2, 3]) < 0.02


def test_support_test_rejects_a_slab_through_the_body():
    pts = _wide_body_on_noisy_couch(0)
    # a slab tangent-ish to the legs' flat top: inliers within 1 cm, the body continuing below it
    slab = np.array([0.0, 0.0, 1.0, -0.864])
    fine = pts[pts[:, 2] > 0.5]
    inl = fine[np.abs(fine @ slab[:3] + slab[3]) <= 0.01]
    e = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    assert M._support_ratio(fine, slab, inl, 0.01, e) > M.SUPPORT_RATIO
    couch = np.array([0.0, 0.0, 1.0, -0.74])
    inl = fine[np.abs(fine @ couch[:3] + couch[3]) <= 0.01]
    assert M._support_ratio(fine, couch, inl, 0.01, e) < 0.5 * M.SUPPORT_RATIO
    assert M._cell_flatness(couch, inl, 0.01, e) < M.FLATNESS


def test_flatness_of_a_sparse_couch_and_a_tilted_slab():
    # (the atlas-skin slab 5 cm above the couch that the support test alone lets through is in
    # test_registration_recovers_a_known_similarity)
    rng = np.random.default_rng(3)
    e = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    # a sparse couch (2 cm spacing: 5 cm cells hold ~6 points) is still flat
    g = np.stack(np.meshgrid(np.arange(-0.4, 0.4, 0.02), np.arange(-1.0, 1.0, 0.02)), -1).reshape(-1, 2)
    sparse = np.column_stack([g, 0.74 + rng.normal(0, 0.003, len(g))])
    couch = np.array([0.0, 0.0, 1.0, -0.74])
    assert M._cell_flatness(couch, sparse, 0.01, e) < 0.5 * M.FLATNESS
    # the same points under a plane tilted by 1.5°: the cells' medians run across the ±1 cm band
    tilt = np.array([np.sin(np.deg2rad(1.5)), 0.0, np.cos(np.deg2rad(1.5)), -0.74])
    inl = sparse[np.abs(sparse @ tilt[:3] + tilt[3]) <= 0.01]
    assert M._cell_flatness(tilt, inl, 0.01, e) > M.FLATNESS


def test_degenerate_clouds_raise():
    rng = np.random.default_rng(1)
    with pytest.raises(DegenerateInputError, match="points"):
        M.segment_body(np.zeros((0, 3)))
    with pytest.raises(DegenerateInputError, match="carries no body"):
        M.segment_body(_couch(rng) + rng.normal(0, 0.001, (6000, 3)))
    with pytest.raises(DegenerateInputError, match="no horizontal plane"):
        M.segment_body(rng.normal(0, 0.3, (5000, 3)))
    with pytest.raises(ValueError, match="N×3"):
        M.segment_body(np.zeros((10, 2)))


def test_explore_body_on_a_scene(mean_atlas):
    from rus_gym.anatomy.subject import make_subject
    from rus_gym.world import build_scene

    s = make_subject(1100)
    scene = build_scene(s.heightmap, robot="ur3_mobile", probe="convex", camera="none")
    ex = M.explore_body(scene, n_views=4, seed=3)
    assert abs(-ex.couch_plane[3] / ex.couch_plane[2] - 0.74) < 0.005
    T = ex.T_world_body
    assert T[:3, 1] @ [0, 1, 0] > 0.99  # head toward +y, as the subject lies
    # the body's middle: the heightmap's footprint centre (couch on the body frame's x = 0)
    assert abs(T[0, 3]) < 0.03
    reg = M.register_atlas(mean_atlas, ex)
    assert 0.85 < reg.scale < 1.15 and reg.fitness > 0.8 and reg.inlier_rmse < 0.01
    liver = reg.structure("liver")
    assert liver[:, 0].mean() < T[0, 3]  # the liver on the body's right (−x)


# --- registration, ASSD, world base pose ---------------------------------------------------------------


def test_registration_recovers_a_known_similarity(mean_atlas):
    rng = np.random.default_rng(2)
    s_true = 1.07
    R = rotz(np.deg2rad(25.0))
    t = np.array([0.4, -0.3, 0.74])
    T_true = np.eye(4)
    T_true[:3, :3] = s_true * R
    T_true[:3, 3] = t
    skin = mean_atlas.surface[mean_atlas.surface[:, 2] > 0.005]
    body = skin @ T_true[:3, :3].T + t + rng.normal(0, 0.001, skin.shape)
    couch_local = _couch(rng, n=8000, z=0.0, half=(0.4, 1.2))
    couch_local[:, 1] -= 0.6
    couch = couch_local @ R.T + t
    ex = M.segment_body(np.concatenate([body, couch]))
    reg = M.register_atlas(mean_atlas, ex)
    assert abs(reg.scale - s_true) < 0.01
    T = reg.T_world_atlas
    R_est = T[:3, :3] / reg.scale
    assert np.degrees(np.arccos(np.clip((np.trace(R_est.T @ R) - 1) / 2, -1, 1))) < 1.0
    probe_pts = mean_atlas.organs["liver"]
    err = np.linalg.norm(reg.structure("liver") - (probe_pts @ T_true[:3, :3].T + t), axis=1)
    assert err.mean() < 0.006
    assert M.assd(reg.structure("kidney_left"), probe_pts @ T_true[:3, :3].T + t) > 0.0
    # the base pose follows the similarity: position through T, heading turned by 25°
    b = M.base_pose_in_world([-0.8, -0.2, 0.0], reg)
    p_true = T_true[:3, :3] @ [-0.8, -0.2, 0.0] + t
    assert np.hypot(b[0] - p_true[0], b[1] - p_true[1]) < 0.02
    assert abs(b[2] - np.deg2rad(25.0)) < np.deg2rad(1.0)
    with pytest.raises(ValueError, match="b_star"):
        M.base_pose_in_world([1.0, 2.0], reg)


def test_assd_known_values():
    g = np.stack(np.meshgrid(*[np.arange(10) * 0.003] * 3, indexing="ij"), -1).reshape(-1, 3)
    assert M.assd(g, g) == 0.0
    a = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    b = np.array([[0.0, 0.1, 0.0]])
    # a→B: 0.1, √1.01; b→A: 0.1 → (0.1 + √1.01 + 0.1) / 3
    assert M.assd(a, b) == pytest.approx((0.2 + np.sqrt(1.01)) / 3)
    shell = M.surface_shell(g, 0.003)
    assert len(shell) == 1000 - 8**3  # a 10³ cube minus its 8³ interior
    # a thinned voxel cloud (every 11th voxel, as the atlas keeps them: < 1 per 6 mm cell) has the same outer
    # surface at 6 mm
    g2 = np.stack(np.meshgrid(*[np.arange(20) * 0.003] * 3, indexing="ij"), -1).reshape(-1, 3) + 0.0015
    full, thin = M.surface_shell(g2, 0.006), M.surface_shell(g2[::11], 0.006)
    assert len(full) == 1000 - 8**3 and len(thin) == pytest.approx(len(full), rel=0.01)  # corners may miss
    assert M.assd(g2[::11], g2, surface_spacing=0.006) < 0.0005
    far = M.assd(g, g + np.array([0.009, 0, 0]), surface_spacing=0.003)
    assert far > M.assd(g, g + np.array([0.003, 0, 0]), surface_spacing=0.003) > 0
    with pytest.raises(DegenerateInputError):
        M.assd(np.zeros((0, 3)), g)


# --- capability map ------------------------------------------------------------------------------------


def test_vectorised_fk_matches_pinocchio():
    from rus_gym.world.controllers import manipulability
    from rus_gym.world.kinematics import RobotKinematics

    ch = C._chain("ur3_mobile", "convex")
    kin = RobotKinematics("ur3_mobile", T_flange_probe=C._probe_offset("convex"))
    q = np.random.default_rng(0).uniform(-3, 3, (4, 6))
    p, a, w = C._fk(ch, q)
    for i in range(4):
        qq = np.r_[0.3, -0.2, 0.7, q[i]]
        T, J = kin.fk_jacobian(qq)
        Tl = np.linalg.inv(kin.fk(qq, "base_link")) @ T
        assert np.allclose(Tl[:3, 3], p[i], atol=1e-9) and np.allclose(Tl[:3, 2], a[i], atol=1e-9)
        assert w[i] == pytest.approx(manipulability(J[:, 3:]), rel=1e-6)


def test_capability_map_verdicts(coarse_map, tmp_path):
    m = coarse_map
    assert 0.6 < m.reach < 0.8  # UR3 (≈ 0.5 m) plus the 155 mm probe
    down = np.array([0.0, 0.0, -1.0])
    reach, w = m.lookup(np.array([[0.3, 0.1, -0.1], [1.2, 0.0, 0.0], [0.0, 0.0, 2.0]]), np.tile(down, (3, 1)))
    assert reach.tolist() == [True, False, False] and w[0] > 0 and w[1] == 0
    # the verdict does not depend on the azimuth (the first joint's symmetry)
    pts = np.array([[0.3 * np.cos(a), 0.3 * np.sin(a), -0.1] for a in np.linspace(0, 2 * np.pi, 7)])
    # (the same local direction (0.5, 0.13, −0.8) turned with the position; away from the bin edges)
    dirs = np.array([[0.5 * np.cos(a) - 0.13 * np.sin(a), 0.5 * np.sin(a) + 0.13 * np.cos(a), -0.8]
                     for a in np.linspace(0, 2 * np.pi, 7)])
    r2, w2 = m.lookup(pts, dirs)
    assert r2.all() and np.allclose(w2, w2[0], rtol=0.2)
    res = C.ik_agreement(m, np.array([[0.3, 0.1, -0.1], [1.2, 0.0, 0.0]]), np.tile(down, (2, 1)), n_seeds=3)
    assert res["agreement"] == 1.0
    p = m.save(tmp_path / "m.npz")
    m2 = C.CapabilityMap.load(p)
    assert np.array_equal(m2.w, m.w) and m2.position_step == m.position_step
    (tmp_path / "bad.npz").write_bytes(b"not a map")
    with pytest.raises(CorruptFileError, match="capability map"):
        C.CapabilityMap.load(tmp_path / "bad.npz")


# --- CSA steps on a synthetic map with a known answer ----------------------------------------------------


def test_largest_component_and_robustness_known_answer():
    v = np.zeros((9, 7, 4), dtype=bool)
    v[1:6, 1:6, 0] = True  # a 5×5 block at θ0 …
    v[1:6, 1:6, 3] = True  # … continued across the θ wrap (θ3 ↔ θ0)
    v[7:9, 0:2, 1] = True  # a small separate blob
    comp = C._largest_component(v)
    assert comp.sum() == 50 and not comp[7:9, 0:2, 1].any()
    R = C._robustness(comp, 0.05)
    sl = R[:, :, 0]
    # boundary layer 0, next ring 1 cell (5 cm), centre 2 cells (10 cm)
    assert sl[1, 3] == 0 and sl[3, 1] == 0 and sl[5, 5] == 0
    assert sl[2, 3] == pytest.approx(0.05) and sl[3, 3] == pytest.approx(0.10)
    assert (R[~comp] == 0).all()


def test_csa_on_the_atlas(coarse_map, mean_atlas):
    res = {t: C.csa(mean_atlas, t, cmap=coarse_map) for t in ("liver", "kidney_left")}
    clo, chi = C._couch_box(mean_atlas.surface)
    for _t, r in res.items():
        k = r.b_star_index
        assert r.component[k] and r.valid[k] and r.feasible[k]
        # valid set honours γ, the component lies inside it, R is 0 on its boundary
        assert np.array_equal(r.valid, r.coverage >= r.gamma * r.coverage.max())
        assert not (r.component & ~r.valid).any()
        comp = r.component.reshape(r.grid_shape)
        Rg = r.robustness.reshape(r.grid_shape)
        inner = comp.copy()
        inner[1:-1, 1:-1] &= comp[:-2, 1:-1] & comp[2:, 1:-1] & comp[1:-1, :-2] & comp[1:-1, 2:]
        inner[[0, -1]] = False
        inner[:, [0, -1]] = False
        assert (Rg[comp & ~inner] == 0).all() and (Rg[inner] > 0).all()
        assert r.coverage[k] >= 0.95 * r.coverage.max() and r.coverage.max() > 0.8
        assert r.score == pytest.approx(r.scores[k]) and r.floor_map().shape == r.grid_shape[:2]
        assert r.seconds < 30
    # the base stands on the target's side of the couch: liver (right, −x), left kidney (left, +x)
    assert res["liver"].b_star[0] < clo[0] and res["kidney_left"].b_star[0] > chi[0]
    # the paper's stationary bases (the couch's longitudinal midpoint, facing it): the contralateral one
    # covers less of the left kidney than b*, the ipsilateral one no more
    kl = res["kidney_left"]
    P = kl.base_poses
    mid = 0.5 * (clo[1] + chi[1])

    def nearest(x: float, th: float) -> int:
        return int(np.argmin(np.hypot(P[:, 0] - x, P[:, 1] - mid) + np.abs(np.angle(np.exp(1j * (P[:, 2] - th))))))

    fixed_right = nearest(clo[0] - 0.38, 0.0)
    fixed_left = nearest(chi[0] + 0.38, np.pi)
    assert kl.coverage[fixed_right] < 0.8 * kl.coverage[kl.b_star_index]
    assert kl.coverage[fixed_left] <= kl.coverage[kl.b_star_index] + 1e-9
    with pytest.raises(KeyError, match="target"):
        C.csa(mean_atlas, "spleen", cmap=coarse_map)
    with pytest.raises(ValueError, match="gamma"):
        C.csa(mean_atlas, "liver", cmap=coarse_map, gamma=1.5)


def test_reachable_coverage_at_one_base_is_the_csas_coverage_there(coarse_map, mean_atlas):
    """C_i(b) of one base on a body (the paper's Table 3 measure) against the CSA's map on the atlas: at b* and at
    the paper's two fixed bases the one-base function gives the map's value (the atlas frame has the couch top at
    z = 0, so the floor is a couch height below)."""
    r = C.csa(mean_atlas, "kidney_left", cmap=coarse_map)
    skin, normals = C.skin_samples(mean_atlas.surface, 0.01)
    clo, chi = C._couch_box(mean_atlas.surface)
    mid = 0.5 * (clo[1] + chi[1])
    P = r.base_poses
    picks = [r.b_star_index]
    for x, th in ((clo[0] - 0.38, 0.0), (chi[0] + 0.38, np.pi)):
        picks.append(int(np.argmin(np.hypot(P[:, 0] - x, P[:, 1] - mid)
                                   + np.abs(np.angle(np.exp(1j * (P[:, 2] - th)))))))
    got = [C.reachable_coverage(coarse_map, P[k], skin, normals, mean_atlas.organs["kidney_left"],
                                surface=mean_atlas.surface, floor_z=-C.COUCH_HEIGHT) for k in picks]
    np.testing.assert_allclose(got, r.coverage[picks], atol=2e-3)
    assert got[0] > 0.9 and got[1] < 0.5 * got[0]  # b* covers it, the contralateral (right) base does not
    with pytest.raises(ValueError, match="normals must have the shape"):
        C.reachable_coverage(coarse_map, P[picks[0]], skin, normals[:5], mean_atlas.organs["kidney_left"])
    with pytest.raises(DegenerateInputError, match="target and skin points"):
        C.reachable_coverage(coarse_map, P[picks[0]], skin, normals, np.zeros((0, 3)))


# --- LUT -------------------------------------------------------------------------------------------------


def test_lut_round_trip_and_corrupt_files(tmp_path, mean_atlas):
    lut = {"liver": np.array([-0.8, -0.2, 0.0]), "kidney_left": np.array([0.8, -0.4, np.pi])}
    p = C.save_lut(tmp_path / "lut.json", lut, meta={"robot": "ur3_mobile"})
    back = C.load_lut(p)
    assert set(back) == set(lut) and all(np.allclose(back[k], lut[k]) for k in lut)
    a2 = mean_atlas.with_lut(back)
    assert np.allclose(a2.base_pose_lut["kidney_left"], lut["kidney_left"]) and mean_atlas.base_pose_lut == {}
    bad = tmp_path / "bad.json"
    for text, msg in (("{not json", "not valid JSON"), ('{"format": "x"}', "format"),
                      (json.dumps({"format": "rus_gym.moruss.lut", "version": 1, "targets": {"liver": [1, 2]}}),
                       "liver")):
        bad.write_text(text)
        with pytest.raises(CorruptFileError, match=msg):
            C.load_lut(bad)
    with pytest.raises(FileNotFoundError):
        C.load_lut(tmp_path / "missing.json")
    with pytest.raises(ValueError, match="lut"):
        C.save_lut(tmp_path / "x.json", {"liver": [1.0, np.nan, 0.0]})


def test_cli_csa_and_explore(tmp_path, capsys, mean_atlas):
    out = tmp_path / "lut.json"
    assert main(["csa", "--targets", "kidney_right", "--out", str(out), "--map-samples", str(1 << 18),
                 "--map-step-mm", "40", "--grid-mm", "100", "--n-orientations", "4"]) == 0
    lut = C.load_lut(out)
    assert list(lut) == ["kidney_right"] and lut["kidney_right"][0] < 0
    assert "kidney_right: b*" in capsys.readouterr().out
    assert main(["csa", "--targets", "spleen", "--out", str(out), "--map-samples", str(1 << 18),
                 "--map-step-mm", "40"]) == 2
    rng = np.random.default_rng(4)
    skin = mean_atlas.surface[mean_atlas.surface[:, 2] > 0.005]
    couch = _couch(rng, half=(0.35, 1.1))
    couch[:, 1] -= 0.55
    pts = np.concatenate([couch, skin + np.array([0.0, 0.0, 0.74])])
    np.save(tmp_path / "cloud.npy", pts)
    assert main(["explore", "--cloud", str(tmp_path / "cloud.npy"), "--targets", "liver",
                 "--out", str(tmp_path / "ex.json")]) == 0
    doc = json.loads((tmp_path / "ex.json").read_text())
    assert abs(doc["couch_plane"][3] + 0.74) < 0.005 and "liver" in doc["structures"]


def test_boustrophedon_skips_a_corner_slice_with_too_few_points():
    # test subject 1125's liver (#16): the ROI's last slice holds 3 skin points; that line is left out, the
    # others are kept and numbered 0 … n_lines − 1 (before: the whole plan failed)
    from rus_gym.pipeline.boustrophedon import Roi, boustrophedon_path

    g = np.stack(np.meshgrid(np.arange(0.0, 0.2, 0.004), np.arange(0.0, 0.08, 0.004)), -1).reshape(-1, 2)
    corner = np.array([[0.10, 0.116], [0.104, 0.116], [0.108, 0.116]])  # the last line's slice: 3 points
    uv = np.concatenate([g, corner])
    pts = np.column_stack([uv, np.full(len(uv), 0.9)])
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    ones = np.ones(len(pts), bool)
    roi = Roi(points=pts, normals=nrm, visible=ones, inside=ones, d_scan=np.array([1.0, 0.0, 0.0]),
              d_across=np.array([0.0, 1.0, 0.0]), up=np.array([0.0, 0.0, 1.0]), lo=uv.min(axis=0),
              hi=uv.max(axis=0))
    path = boustrophedon_path(roi, 0.045)
    assert path.n_lines == 3  # ceil(0.116 / 0.036) = 4 slices, the corner one dropped
    assert sorted(set(path.line[path.line >= 0].tolist())) == [0, 1, 2]
    assert path.poses[path.line >= 0, 1, 3].max() < 0.1
    with pytest.raises(DegenerateInputError, match="distinct skin points"):
        boustrophedon_path(Roi(points=pts[-3:], normals=nrm[-3:], visible=ones[-3:], inside=ones[-3:],
                               d_scan=roi.d_scan, d_across=roi.d_across, up=roi.up, lo=uv[-3:].min(axis=0),
                               hi=uv[-3:].max(axis=0)), 0.045)
