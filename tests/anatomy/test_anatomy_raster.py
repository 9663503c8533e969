"""The column rasteriser against brute-force point-in-shape tests."""

from __future__ import annotations

import numpy as np
import pytest

from rus_gym.anatomy.raster import column_tops, rank_table, rasterise
from rus_gym.anatomy.shapes import Scene, masks
from rus_gym.anatomy.tissues import label
from rus_gym.geometry import rotx, roty, rotz


def _inside(row: np.ndarray, pts: np.ndarray) -> np.ndarray:
    R = row[6:15].reshape(3, 3)
    q = (pts - row[3:6]) @ R
    if row[0] == 0:
        return ((q / row[15:18]) ** 2).sum(-1) <= 1
    if row[0] == 2:
        return (np.abs(q / row[15:18]) ** row[18:21]).sum(-1) <= 1
    h, r = row[15], row[16]
    yy = np.clip(q[..., 1], -h, h)
    return q[..., 0] ** 2 + (q[..., 1] - yy) ** 2 + q[..., 2] ** 2 <= r * r


def _grid(n: int, sp: float, o: np.ndarray) -> np.ndarray:
    return o + np.stack(np.meshgrid(*[np.arange(n) * sp] * 3, indexing="ij"), -1)


def _reference(P: np.ndarray, g: np.ndarray) -> np.ndarray:
    ref = np.zeros(g.shape[:3], dtype=np.uint8)
    rk = rank_table()
    for row in P:
        ok = ((int(row[2]) >> rk[ref]) & 1).astype(bool)
        ref[_inside(row, g) & ok] = int(row[1])
    return ref


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_rotated_shapes_match_brute_force(seed):
    rng = np.random.default_rng(seed)
    sc = Scene()
    everything = masks(0, 1, 2, 3, 4, 5, 6)
    for k in range(6):
        R = rotz(rng.uniform(-3, 3)) @ roty(rng.uniform(-1, 1)) @ rotx(rng.uniform(-3, 3))
        c = rng.uniform(-0.02, 0.02, 3) + np.array([0.0, 0.0, 0.05])
        semi = tuple(rng.uniform(0.005, 0.03, 3))
        kind = k % 3
        tissue = ("liver", "bone", "kidney")[kind]
        if kind == 0:
            sc.ellipsoid(tissue, everything, c, semi, R)
        elif kind == 1:
            sc.superellipsoid(tissue, masks(0, 5), c, semi, tuple(rng.uniform(1.2, 9.0, 3)), R)
        else:
            d = R[:, 1] * 0.02
            sc.capsule(tissue, masks(0, 6), c - d, c + d, float(rng.uniform(0.003, 0.012)))
    P = sc.finalise(rotz(0.2))
    n, sp = 81, 0.00125
    o = np.array([-0.05, -0.05, 0.0])
    lab = np.zeros((n, n, n), np.uint8)
    rasterise(lab, o, np.full(3, sp), P, rank_table(), sc.profile)
    ref = _reference(P, _grid(n, sp, o))
    assert (ref > 0).sum() > 1000
    # voxels exactly on a boundary may go either way; allow a hair of them
    assert (ref != lab).sum() <= 2e-4 * (ref > 0).sum() + 2


def test_painter_masks_protect_ranks():
    sc = Scene()
    sc.ellipsoid("skin", masks(0), (0, 0, 0.03), (0.02, 0.02, 0.02))
    sc.ellipsoid("fat", masks(0, 1), (0, 0, 0.03), (0.018, 0.018, 0.018))
    sc.ellipsoid("liver", masks(4, 5), (0.0, 0, 0.03), (0.03, 0.01, 0.01))  # may not touch fat or air
    sc.ellipsoid("skin", masks(0), (0, 0, 0.03), (0.01, 0.01, 0.01))  # inner skin cannot overwrite fat
    P = sc.finalise()
    lab = np.zeros((41, 41, 41), np.uint8)
    rasterise(lab, np.array([-0.02, -0.02, 0.01]), np.full(3, 0.001), P, rank_table(), sc.profile)
    assert set(np.unique(lab)) == {0, 1, 2}


def test_trunk_cross_section_is_two_half_ellipses_on_the_couch():
    sc = Scene()
    sc.set_profile([-0.1, 0.1], [0.15, 0.15], [0.12, 0.12], [0.08, 0.08])
    sc.trunk("skin", masks(0), 0.0, -0.1, 0.1, surface=True)
    sc.trunk("fat", masks(0, 1), 0.01, -0.1, 0.1)
    P = sc.finalise()
    sp = 0.002
    lab = np.zeros((161, 3, 111), np.uint8)
    o = np.array([-0.16, -0.002, 0.001])
    rasterise(lab, o, np.full(3, sp), P, rank_table(), sc.profile)
    x = o[0] + np.arange(161) * sp
    z = o[2] + np.arange(111) * sp
    X, Z = np.meshgrid(x, z, indexing="ij")
    b = np.where(Z >= 0.08, 0.12, 0.08)
    skin_ref = (X / 0.15) ** 2 + ((Z - 0.08) / b) ** 2 <= 1
    bi = np.where(Z >= 0.08, 0.11, 0.07)
    fat_ref = (X / 0.14) ** 2 + ((Z - 0.08) / bi) ** 2 <= 1
    ref = np.where(fat_ref, 2, np.where(skin_ref, 1, 0))
    assert (ref != lab[:, 1, :]).sum() <= 4
    assert lab[80, 1, 0] > 0  # the back rests on the couch at z = 0


def test_superellipsoid_needs_convex_exponents():
    with pytest.raises(ValueError, match="exponents"):
        Scene().superellipsoid("liver", 1, (0, 0, 0), (0.1, 0.1, 0.1), (0.5, 2, 2))


def _two_layer_depth(roll: float, d: float, w: float, fat: float) -> tuple[np.ndarray, np.ndarray, Scene]:
    """(xs, vertical depth of the muscle layer under the surface at y = 0, scene) for a rolled trunk."""
    sc = Scene()
    sc.set_profile([-0.1, 0.1], [0.15, 0.15], [0.12, 0.12], [0.08, 0.08], medial_fat=[d, d])
    sc.trunk("fat", masks(0), 0.0, -0.1, 0.1, surface=True)
    sc.trunk("muscle", masks(0, 1, 2), 0.0, -0.1, 0.1, fat=fat, medial_width=w)
    ry = np.array([[np.cos(roll), 0, np.sin(roll)], [0, 1, 0], [-np.sin(roll), 0, np.cos(roll)]])
    P = sc.finalise(ry)
    xs = np.linspace(-0.12, 0.12, 241)
    top = column_tops(xs, np.array([0.0]), P, sc.profile)[0]
    P_m = P.copy()
    P_m[:, 21] = (np.arange(len(P)) == 1).astype(float)  # the muscle layer as the surface
    return xs, top - column_tops(xs, np.array([0.0]), P_m, sc.profile)[0], sc


@pytest.mark.parametrize("roll", [0.0, 0.12])
def test_trunk_medial_fat_thins_the_front_towards_the_midline_only(roll):
    """A layer with a medial width: its anterior inset's fat term is × (1 − d exp(−(x/w)²)). Checked
    against the closed form on vertical columns (roll 0) and, rolled, against the same trunk with d = 0:
    half the fat at the midline, nearly the whole of it 9 cm out and the whole on the back."""
    d, w, fat = 0.5, 0.05, 0.02
    xs, depth, sc = _two_layer_depth(roll, d, w, fat)
    _, whole, _ = _two_layer_depth(roll, 0.0, w, fat)
    if roll == 0.0:
        for i in (120, 150, 220):  # x = 0, 3 cm, 10 cm
            x = xs[i]
            ins = fat * (1 - d * np.exp(-((x / w) ** 2)))
            z_ref = 0.08 + (0.12 - ins) * np.sqrt(1 - (x / (0.15 - ins)) ** 2)
            z_top = 0.08 + 0.12 * np.sqrt(1 - (x / 0.15) ** 2)
            assert depth[i] == pytest.approx(z_top - z_ref, abs=2e-4), x
    ratio = depth[60:181] / whole[60:181]
    assert ratio.min() == pytest.approx(1 - d, abs=0.03)
    i_min = int(np.argmin(ratio)) + 60
    assert abs(depth[i_min + 90] / whole[i_min + 90] - 1) < 0.04
    assert abs(depth[i_min - 90] / whole[i_min - 90] - 1) < 0.04
    # the posterior half is untouched: the muscle's lowest point sits the whole fat above the couch
    lab = np.zeros((1, 1, 200), np.uint8)
    rasterise(lab, np.array([0.0, 0.0, 0.0005]), np.full(3, 0.001), sc.finalise(), rank_table(), sc.profile)
    assert np.nonzero(lab[0, 0] == label("muscle"))[0].min() * 0.001 + 0.0005 == pytest.approx(fat, abs=1.1e-3)


def test_profile_rejects_a_medial_fat_fraction_outside_0_1():
    with pytest.raises(ValueError, match="medial_fat"):
        Scene().set_profile([-0.1, 0.1], [0.15, 0.15], [0.12, 0.12], [0.08, 0.08], medial_fat=[0.0, 1.2])
