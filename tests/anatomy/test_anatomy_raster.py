"""The column rasteriser against brute-force point-in-shape tests."""

from __future__ import annotations

import numpy as np
import pytest

from rus_gym.anatomy.raster import rank_table, rasterise
from rus_gym.anatomy.shapes import Scene, masks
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
