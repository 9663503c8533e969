"""3-D reconstruction from tracked B-scans (Huang IV): Bezier and pixel-nearest-neighbour, against known
fields, the numpy reference, bad input and the CLI."""

from __future__ import annotations

import numpy as np
import pytest

from rus_gym.errors import CorruptFileError, DegenerateInputError
from rus_gym.pipeline.reconstruct import (
    TrackedFrames,
    VoxelGrid,
    empty_fraction,
    reconstruct,
    reconstruct_bezier,
    reconstruct_bezier_numpy,
    reconstruct_pnn,
    save_nifti,
)
from rus_gym.pipeline.synthetic import synthetic_sweep


def _linear(p):
    return 10.0 + 200.0 * p[:, 0] - 100.0 * p[:, 1] + 400.0 * p[:, 2]


def _smooth(p):
    return np.sin(120 * p[:, 0]) * np.cos(80 * p[:, 1]) + np.sin(150 * p[:, 2])


def _inner_grid(frames, voxel):
    """Voxels strictly inside the swept block (away from its faces)."""
    g = VoxelGrid.around(frames, voxel)
    lo = g.origin + 2 * voxel
    shape = tuple(s - 4 for s in g.shape)
    return VoxelGrid(lo, voxel, shape)


def _centres(g):
    ax = [g.origin[d] + g.voxel * np.arange(g.shape[d]) for d in range(3)]
    return np.stack(np.meshgrid(*ax, indexing="ij"), axis=-1).reshape(-1, 3)


def test_bezier_reproduces_a_linear_field_exactly():
    """Equally spaced control values on a line make the cubic Bezier curve that line: a linear field comes
    back to float32 precision between the frames."""
    fr = synthetic_sweep(_linear, n_frames=12, size=(20, 16), spacing=0.001, length=0.011)
    g = _inner_grid(fr, 0.0007)
    vol = reconstruct_bezier(fr, g)
    assert not np.isnan(vol).any()
    np.testing.assert_allclose(vol.ravel(), _linear(_centres(g)), atol=2e-4)


def test_bezier_and_pnn_on_a_smooth_field_within_stated_bounds():
    """Frames 1 mm apart through a field with 4 cm wavelengths: Bezier within 0.02 (of a ±2 range), pixel
    nearest neighbour, which snaps to the nearest pixel and voxel, within 0.15."""
    fr = synthetic_sweep(_smooth, n_frames=21, size=(30, 30), spacing=0.001, length=0.020)
    g = _inner_grid(fr, 0.001)
    truth = _smooth(_centres(g)).reshape(g.shape)
    bez = reconstruct_bezier(fr, g)
    pnn = reconstruct_pnn(fr, g)
    assert np.nanmax(np.abs(bez - truth)) < 0.02
    assert np.nanmax(np.abs(pnn - truth)) < 0.15
    assert empty_fraction(bez) == 0.0 and empty_fraction(pnn) == 0.0


def test_compiled_bezier_equals_the_numpy_reference_also_for_tilted_frames():
    fr = synthetic_sweep(_smooth, n_frames=15, size=(25, 20), spacing=0.001, length=0.014, tilt=0.2)
    g = VoxelGrid.around(fr, 0.0012, margin=0.002)
    a = reconstruct_bezier(fr, g)
    b = reconstruct_bezier_numpy(fr, g, chunk=5000)
    assert np.array_equal(np.isnan(a), np.isnan(b)) and 0.05 < np.isnan(a).mean() < 0.95
    np.testing.assert_allclose(a[~np.isnan(a)], b[~np.isnan(b)], atol=1e-5)


def test_pnn_hole_filling_and_empty_voxels_outside_the_sweep():
    fr = synthetic_sweep(_linear, n_frames=6, size=(10, 10), spacing=0.001, length=0.010)  # 2 mm gaps
    g = VoxelGrid.around(fr, 0.0005)
    raw = reconstruct_pnn(fr, g, fill_passes=0)
    filled = reconstruct_pnn(fr, g, fill_passes=2)
    assert empty_fraction(filled) < empty_fraction(raw)
    known = ~np.isnan(raw)
    np.testing.assert_array_equal(filled[known], raw[known])  # filling never changes a binned voxel
    with pytest.raises(ValueError, match="fill_passes"):
        reconstruct_pnn(fr, g, fill_passes=-1)
    # the Bezier method leaves voxels beyond the sweep empty
    wide = VoxelGrid.around(fr, 0.001, margin=0.005)
    assert 0.2 < empty_fraction(reconstruct_bezier(fr, wide)) < 1.0
    mask = np.zeros(wide.shape, bool)
    mask[:2] = True
    assert empty_fraction(reconstruct_bezier(fr, wide), mask) == 1.0


def test_bad_frames_are_named():
    imgs = np.zeros((3, 4, 5), np.float32)
    T = np.stack([np.eye(4)] * 3)
    with pytest.raises(ValueError, match="N×4×4 with N = 3"):
        TrackedFrames(imgs, T[:2], (0.001, 0.001))
    bad = T.copy()
    bad[1, 0, 3] = np.nan
    with pytest.raises(ValueError, match=r"T_ref_image\[1\] is not finite"):
        TrackedFrames(imgs, bad, (0.001, 0.001))
    skew = T.copy()
    skew[2, 0, 0] = 2.0
    with pytest.raises(ValueError, match=r"T_ref_image\[2\] is not a rigid transform"):
        TrackedFrames(imgs, skew, (0.001, 0.001))
    with pytest.raises(ValueError, match="spacing"):
        TrackedFrames(imgs, T, (0.0, 0.001))
    with pytest.raises(ValueError, match="N×H×W"):
        TrackedFrames(np.zeros((4, 5)), T, (0.001, 0.001))
    with pytest.raises(DegenerateInputError, match="at least 2 frames"):
        reconstruct_bezier(TrackedFrames(imgs[:1], T[:1], (0.001, 0.001)), VoxelGrid(np.zeros(3), 0.001, (2, 2, 2)))
    with pytest.raises(ValueError, match="voxel"):
        VoxelGrid(np.zeros(3), -1.0, (2, 2, 2))


def test_frames_file_round_trip_corrupt_files_and_the_cli(tmp_path, capsys):
    import nibabel as nib

    from rus_gym.pipeline.cli import main

    fr = synthetic_sweep(_linear, n_frames=8, size=(12, 10), spacing=0.001, length=0.007)
    path = fr.save(tmp_path / "frames.npz")
    back = TrackedFrames.load(path)
    np.testing.assert_array_equal(back.images, fr.images)
    assert back.spacing == fr.spacing
    out = tmp_path / "vol.nii.gz"
    assert main(["reconstruct", str(path), "--out", str(out), "--voxel-mm", "0.5"]) == 0
    assert "8 frames" in capsys.readouterr().out
    img = nib.load(str(out))
    vol, grid = reconstruct(fr, 0.0005)
    np.testing.assert_allclose(img.affine, grid.affine())
    assert img.header.get_zooms() == pytest.approx((0.5, 0.5, 0.5))
    np.testing.assert_allclose(np.asarray(img.dataobj), np.nan_to_num(vol), atol=1e-6)
    # corrupt and mismatched input: one line, status 2, nothing written
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(CorruptFileError, match="cannot be read"):
        TrackedFrames.load(junk)
    np.savez(tmp_path / "half.npz", images=fr.images)
    assert main(["reconstruct", str(tmp_path / "half.npz"), "--out", str(tmp_path / "x.nii.gz")]) == 2
    assert "lacks ['T_ref_image', 'spacing']" in capsys.readouterr().err
    np.savez(tmp_path / "mism.npz", images=fr.images, T_ref_image=fr.T_ref_image[:3], spacing=np.array([1e-3, 1e-3]))
    assert main(["reconstruct", str(tmp_path / "mism.npz"), "--out", str(tmp_path / "y.nii.gz")]) == 2
    assert "one pose per image" in capsys.readouterr().err
    assert not (tmp_path / "x.nii.gz").exists() and not (tmp_path / "y.nii.gz").exists()
    with pytest.raises(ValueError, match=r"a \.nii or \.nii\.gz path"):
        save_nifti(tmp_path / "v.npy", vol, grid)


def test_volume_metrics():
    from rus_gym.pipeline.reconstruct import dice, intensity_rmse

    a = np.zeros((4, 4, 4), bool)
    b = np.zeros((4, 4, 4), bool)
    a[:2] = True
    b[1:3] = True
    assert dice(a, b) == pytest.approx(0.5) and dice(a, a) == 1.0 and dice(a & False, b & False) == 1.0
    v = np.full((4, 4, 4), 2.0)
    ref = np.full((4, 4, 4), 1.0)
    v[0] = np.nan
    assert intensity_rmse(v, ref) == pytest.approx(1.0)
    assert np.isnan(intensity_rmse(v, ref, mask=np.zeros((4, 4, 4), bool)))
    with pytest.raises(ValueError, match="same shape"):
        dice(a, b[:2])
    # a Bezier reconstruction of a smooth field against the field itself (the noise-free reference)
    fr = synthetic_sweep(_smooth, n_frames=21, size=(30, 30), spacing=0.001, length=0.020)
    g = _inner_grid(fr, 0.001)
    truth = _smooth(_centres(g)).reshape(g.shape)
    assert intensity_rmse(reconstruct_bezier(fr, g), truth) < 0.01
    assert dice(reconstruct_bezier(fr, g) > 0.5, truth > 0.5) > 0.95


def test_pnn_in_chunks_equals_pnn_at_once_and_nan_pixels_carry_no_data():
    from rus_gym.pipeline.reconstruct import TrackedFrames, pnn_accumulate, pnn_volume

    frames = synthetic_sweep(_smooth, n_frames=20, size=(30, 24), spacing=0.0005, length=0.01)
    grid = VoxelGrid.around(frames, 0.001)
    whole = reconstruct_pnn(frames, grid, fill_passes=0)
    acc, cnt = pnn_accumulate(TrackedFrames(frames.images[:7], frames.T_ref_image[:7], frames.spacing), grid)
    acc, cnt = pnn_accumulate(TrackedFrames(frames.images[7:], frames.T_ref_image[7:], frames.spacing), grid, acc,
                              cnt)
    np.testing.assert_allclose(pnn_volume(acc, cnt, fill_passes=0), whole, rtol=1e-6)
    # the right half of every frame without data (NaN): only voxels the left halves reach are filled
    img = frames.images.copy()
    img[:, :, 12:] = np.nan
    half = reconstruct_pnn(TrackedFrames(img, frames.T_ref_image, frames.spacing), grid, fill_passes=0)
    left = reconstruct_pnn(TrackedFrames(frames.images[:, :, :12], frames.T_ref_image, frames.spacing), grid,
                           fill_passes=0)
    np.testing.assert_array_equal(np.isnan(half), np.isnan(left))
    np.testing.assert_allclose(half[~np.isnan(half)], left[~np.isnan(left)], rtol=1e-6)
    assert np.isnan(half).sum() > np.isnan(whole).sum()
    with pytest.raises(ValueError, match="grid's shape"):
        pnn_accumulate(frames, grid, acc[:-1], cnt[:-1])
