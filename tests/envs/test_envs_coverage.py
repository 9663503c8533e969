"""The envs' per-frame coverage kernel (rus_gym.envs._coverage.mark_voxels) on a grid with a known answer."""

import numpy as np

from rus_gym.envs._coverage import mark_voxels


def test_mark_voxels_counts_each_target_voxel_once():
    target = np.zeros((10, 4, 10), bool)
    target[2:6, :, 3:8] = True  # a 4 × 4 × 5 block
    filled = np.zeros_like(target)
    pixels = np.ones((20, 20), bool)  # 20 × 20 pixels of 0.5 mm: 10 × 10 mm in the image plane
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]  # image u → grid x, v → grid z; the plane y = 1 mm
    T[:3, 3] = [0.0, 0.001, 0.0]
    n = mark_voxels(pixels, T, 0.0005, np.zeros(3), 0.001, target, filled)
    # pixels cover x, z in [0, 9.5] mm → voxels 0..10 (rounded), inside the grid 0..9; target x 2..5, z 3..7 at y = 1
    assert n == 4 * 5
    assert filled.sum() == 20 and filled[2:6, 1, 3:8].all()
    assert mark_voxels(pixels, T, 0.0005, np.zeros(3), 0.001, target, filled) == 0  # nothing new the second time
    T[1, 3] = 0.05  # the plane outside the grid: nothing marked, no error
    assert mark_voxels(pixels, T, 0.0005, np.zeros(3), 0.001, target, np.zeros_like(target)) == 0
    assert mark_voxels(np.zeros((20, 20), bool), np.eye(4), 0.0005, np.zeros(3), 0.001, target,
                       np.zeros_like(target)) == 0
