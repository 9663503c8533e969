"""Huang et al. (001_42faa4cbf2bf5233.txt) in simulation: ``python -m eval.paper huang --out DIR``.

**Table II, reconstruction time.** The paper reconstructs its four sweeps with the Bezier method in 8.7 s
(thyroid, 102 frames → 96 × 106 × 262 voxels), 5.3 s (breast, 71 → 96 × 106 × 141), 9.7 s (lumbar, 115 →
96 × 106 × 318) and 14.3 s (forearm, 159 → 96 × 106 × 518) on an Intel Core i5-3317U. Ours: the same frame
counts and voxel grids, tracked frames of a straight sweep through a known field
(:func:`rus_gym.pipeline.synthetic.synthetic_sweep`), :func:`rus_gym.pipeline.reconstruct.reconstruct_bezier`
on one core (median of 3).

**Fig. 12, force feedback and empty voxels.** The paper scans a forearm with and without the two-sensor force
feedback and finds a block of empty voxels without it. Ours: one RusSweep3D-v0 sweep of the subject's left
forearm with the baseline ``two_sensor`` (with) and ``rigid`` (without), each episode's tracked frames
reconstructed (pixel nearest-neighbour, 1 mm voxels, no hole filling, so that a gap stays a gap) and the
empty-voxel fraction taken inside the forearm muscles under the swept face (ground-truth labels); the row holds
when feedback leaves at least 1 % of that target fewer voxels empty (the paper shows a block, not a number).
Reported beside it: the mean scanline coupling with and without (how well the face fits the skin).
"""

from __future__ import annotations

import argparse
import time
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from eval.paper._common import Row, write_results

TABLE_II = {
    "thyroid": (102, (96, 106, 262), 8.7),
    "breast": (71, (96, 106, 141), 5.3),
    "lumbar": (115, (96, 106, 318), 9.7),
    "forearm": (159, (96, 106, 518), 14.3),
}
"""Experiment → (frames, voxels W × H × L, reconstruction time in s) of Table II."""


def add_arguments(ap: argparse.ArgumentParser) -> None:
    g = ap.add_argument_group("huang")
    g.add_argument("--huang-subject", type=int, default=1100, help="virtual subject of the forearm sweeps")
    g.add_argument("--huang-seed", type=int, default=0, help="env.reset seed of both forearm sweeps")


def reconstruction_rows() -> tuple[list[Row], dict[str, Any]]:
    """Table II's reconstruction times, ours beside the paper's."""
    from rus_gym.bench import median_time
    from rus_gym.pipeline.reconstruct import VoxelGrid, reconstruct_bezier
    from rus_gym.pipeline.synthetic import synthetic_sweep

    rows, diag = [], {}
    for name, (frames, (w, h, length), paper_s) in TABLE_II.items():
        voxel = 0.0002
        sweep = synthetic_sweep(lambda p: np.sin(60 * p[:, 0]) * np.cos(40 * p[:, 1]) + 50 * p[:, 2],
                                n_frames=frames, size=(h, w), spacing=voxel, length=(length - 1) * voxel)
        grid = VoxelGrid(np.zeros(3), voxel, (w, h, length))
        t = median_time(partial(reconstruct_bezier, sweep, grid), warmup=1, repeat=3)
        rows.append(Row(f"reconstruction time, {name} ({frames} frames -> {w}x{h}x{length} voxels)", t, paper_s,
                        "<=", "s"))
        diag[f"{name}_speedup_vs_paper"] = paper_s / t
    return rows, diag


def _sweep(policy: str, subject: int, seed: int) -> tuple[Any, dict[str, float]]:
    import rus_gym  # noqa: F401
    from policies.baselines import make_baseline, make_baseline_env

    env = make_baseline_env("RusSweep3D-v0", policy, subjects=[subject], obs_mode="dict")
    obs, _ = env.reset(seed=seed)
    law = make_baseline(policy, env)
    coupling, done = [], False
    while not done:
        action, _ = law.predict(obs)
        obs, _, term, trunc, info = env.step(action)
        coupling.append(info["image_quality"])
        done = term or trunc
    frames = env.unwrapped.tracked_frames()  # type: ignore[attr-defined]
    stats = {"coupling": float(np.mean(coupling)), "frames": float(len(frames)),
             "terminated": float(bool(term))}
    return (env, frames), stats


def empty_voxel_rows(subject: int, seed: int) -> tuple[list[Row], dict[str, Any]]:
    """Fig. 12: empty voxels inside the forearm muscles with and without force feedback."""
    from rus_gym.anatomy import make_subject
    from rus_gym.anatomy.tissues import label
    from rus_gym.envs.sweep3d import TARGET_TISSUES
    from rus_gym.pipeline.reconstruct import VoxelGrid, empty_fraction, reconstruct_pnn
    from rus_gym.ultrasound.metrics import target_lut

    runs = {p: _sweep(p, subject, seed) for p in ("two_sensor", "rigid")}
    (env, frames_with), _ = runs["two_sensor"]
    # one grid for both runs: around the sweep with force feedback, the target from the ground truth
    grid = VoxelGrid.around(frames_with, 0.001)
    sc = env.unwrapped.task.scene
    ax = [grid.origin[d] + grid.voxel * np.arange(grid.shape[d]) for d in range(3)]
    centres_w = np.stack(np.meshgrid(*ax, indexing="ij"), axis=-1).reshape(-1, 3)
    centres_b = centres_w @ sc.T_body_world[:3, :3].T + sc.T_body_world[:3, 3]
    forearm = make_subject(subject).windows["forearm"]
    lut = target_lut([label(n) for n in TARGET_TISSUES])
    target = lut[forearm.sample(centres_b)].reshape(grid.shape)
    # only the target under the swept face can be imaged by either run
    swept = ~np.isnan(reconstruct_pnn(frames_with, grid, fill_passes=1))
    mask = target & swept
    empty = {p: empty_fraction(reconstruct_pnn(run[0][1], grid, fill_passes=0), mask) for p, run in runs.items()}
    stats = {p: run[1] for p, run in runs.items()}
    for run in runs.values():
        run[0][0].close()
    rows = [
        # the paper shows a visible block of empty voxels without feedback; we ask for at least 1 % of the target
        Row("Fig. 12: empty voxels in the forearm muscles, with - without force feedback",
            empty["two_sensor"] - empty["rigid"], -0.01, "<=", "fraction"),
        Row("face fit: mean scanline coupling, with - without force feedback",
            stats["two_sensor"]["coupling"] - stats["rigid"]["coupling"], 0.0, ">=", "fraction"),
    ]
    diag = {"empty_with": empty["two_sensor"], "empty_without": empty["rigid"], "target_voxels": int(mask.sum()),
            "runs": stats}
    return rows, diag


def run(out_dir: str | Path, args: argparse.Namespace) -> Path:
    """Write ``results.json`` / ``results.md`` into ``out_dir``."""
    t0 = time.perf_counter()
    subject = int(getattr(args, "huang_subject", 1100))
    seed = int(getattr(args, "huang_seed", 0))
    rows, diag = reconstruction_rows()
    rows2, diag2 = empty_voxel_rows(subject, seed)
    notes = "\n\n".join([
        "Reconstruction: the paper's Bezier method on one core of this machine, synthetic sweeps with Table II's "
        "frame counts and voxel grids (the paper: Intel Core i5-3317U).",
        f"Force feedback: RusSweep3D-v0, virtual subject {subject}, reset seed {seed}, baselines `two_sensor` "
        "(with) and `rigid` (without); empty voxels of a pixel-nearest-neighbour reconstruction (1 mm, no hole "
        "filling) inside the forearm muscles under the swept face.",
        "Generated by `python -m eval.paper huang --out DIR`.",
    ])
    diag.update(diag2)
    diag["wall_time_s"] = time.perf_counter() - t0
    return write_results(Path(out_dir), "huang", [*rows, *rows2], notes,
                         {"setup": {"subject": subject, "seed": seed}, "diagnostics": diag})
