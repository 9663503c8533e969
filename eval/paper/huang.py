"""Huang et al. (001_42faa4cbf2bf5233.txt) in simulation: ``python -m eval.paper huang --out DIR``.

**Table II** (frames, scan time, voxels W × H × L, reconstruction time) for the paper's four objects: the
thyroid (102 frames, 82 s, 96 × 106 × 262, 8.7 s), breast (71, 56 s, 96 × 106 × 141, 5.3 s) and lumbar
(115, 81 s, 96 × 106 × 318, 9.7 s) phantoms and a forearm (159, 115 s, 96 × 106 × 518, 14.3 s). Ours: one
RusSweep3D-v0 sweep of each (``cirs_thyroid_074``, ``cirs_breast_073``, ``cirs_lumbar_034``, the left forearm
of virtual subject ``--huang-subject``) with the paper's rule (baseline ``two_sensor``), the tracked frames in
the paper's Sonix frame (488 × 356, :func:`rus_gym.pipeline.huang.sonix_resample`) kept at the paper's frame
spacing, reconstructed with the paper's Bezier method on one core. Readings of Table II where the paper is
silent:

* the voxel: 38 mm / 96 = 0.396 mm (W spans the array; H = 106 voxels is then 42 mm, the 40 mm depth with a
  margin) — so the paper's sweeps were 262, 141, 318 and 518 voxels = 104, 56, 126 and 205 mm long;
* the frame spacing: that length over the frames (1.02, 0.79, 1.09, 1.29 mm), the speed: that length over the
  scan time (1.27, 1.00, 1.55, 1.78 mm/s; the arm stops at each scan point for a frame, Fig. 13);
* our grid: axis-aligned with the sweep (x across the array, y into the depth, z along the sweep from the
  first frame to the last), spanning the array's 38 mm and the 40 mm depth; our scan time: our sweep's length
  at the paper's speed for that object.

Frames, scan time and L are "about" the paper's (within 50 %): they differ where our phantom's planned sweep is
longer or shorter than the paper's — a property of the phantom models and of the single-sweep rule's shortened
ends, reported as it comes out. The reconstruction time holds when ours is at most the paper's; beside it, the
Bezier method at Table II's exact sizes on synthetic tracked frames (:func:`rus_gym.pipeline.synthetic.
synthetic_sweep`, median of 3), a like-for-like timing.

**Fig. 12, force feedback and empty voxels (forearm).** The paper finds a block of empty voxels without the
force feedback. Ours: the forearm sweep with (``two_sensor``) and without (``rigid``) the feedback, each in
the Sonix frame at the paper's spacing, pixels of uncoupled scanlines carrying no data (black on a scanner),
reconstructed with the Bezier method into the same 0.396 mm grid; the empty-voxel fraction inside the forearm
muscles under the swept field of view (ground-truth labels). The row holds when the feedback leaves at least
1 % of that target fewer voxels empty (the paper shows a block, not a number). Beside it the env's own
end-of-episode metric (``final_empty_fraction``: 1 mm grid, every frame) and the mean scanline coupling with
and without (how well the face fits the skin).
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
    "thyroid": (102, 82.0, (96, 106, 262), 8.7),
    "breast": (71, 56.0, (96, 106, 141), 5.3),
    "lumbar": (115, 81.0, (96, 106, 318), 9.7),
    "forearm": (159, 115.0, (96, 106, 518), 14.3),
}
"""Experiment → (frames, scan time in s, voxels W × H × L, reconstruction time in s) of Table II."""
OBJECTS = {"thyroid": "cirs_thyroid_074", "breast": "cirs_breast_073", "lumbar": "cirs_lumbar_034",
           "forearm": None}
"""Experiment → the phantom's name (None: a virtual subject's forearm)."""
ARRAY_WIDTH = 0.038
DEPTH = 0.04
VOXEL = ARRAY_WIDTH / 96
"""The paper's voxel as read from Table II (module docstring), m."""


def add_arguments(ap: argparse.ArgumentParser) -> None:
    g = ap.add_argument_group("huang")
    g.add_argument("--huang-subject", type=int, default=1100, help="virtual subject of the forearm sweeps")
    g.add_argument("--huang-seed", type=int, default=0, help="env.reset seed of every sweep")
    g.add_argument("--huang-objects", default=",".join(TABLE_II),
                   help="Table II's objects to sweep, comma-separated (thyroid,breast,lumbar,forearm); Fig. 12 "
                        "needs forearm")
    g.add_argument("--huang-scan-speed", type=float, default=0.005,
                   help="the env's probe speed (m/s) of the simulated sweeps (faster: fewer control steps)")
    g.add_argument("--huang-repeat", type=int, default=3, help="timing repeats (median)")


def _paper_spacing(name: str) -> tuple[float, float]:
    """(frame spacing m, speed m/s) of Table II's sweep of ``name`` (module docstring)."""
    frames, scan_s, (_, _, length), _ = TABLE_II[name]
    return length * VOXEL / frames, length * VOXEL / scan_s


def _episode(name: str, policy: str, subject: int, seed: int, speed: float) -> dict[str, Any]:
    """One sweep of ``name`` with ``policy``: its env (kept open), tracked frames and step statistics."""
    import rus_gym  # noqa: F401
    from policies.baselines import make_baseline, make_baseline_env

    phantom = OBJECTS[name]
    # the baseline's own env kwargs (Baseline.env_kwargs), if it declares any, over these
    env = make_baseline_env("RusSweep3D-v0", policy, subjects=phantom if phantom else [subject],
                            obs_mode="features", scan_speed=speed)
    obs, _ = env.reset(seed=seed)
    law = make_baseline(policy, env)
    coupling: list[float] = []
    done = False
    info: dict[str, Any] = {}
    while not done:
        action, _ = law.predict(obs)
        obs, _, term, trunc, info = env.step(action)
        coupling.append(info["coupling"])
        done = term or trunc
    return {"env": env, "coupling": float(np.mean(coupling)), "terminated": bool(term), "steps": len(coupling),
            "final": {k: float(v) for k, v in info.items() if k.startswith("final_") or k == "n_frames"}}


def _sonix(run: dict[str, Any], spacing: float, mask_uncoupled: bool = True) -> tuple[Any, float]:
    """The run's tracked frames in the Sonix frame at ``spacing`` and the length of its sweep (m)."""
    base = run["env"].unwrapped
    frames = base.tracked_frames(frame="sonix", spacing=spacing, mask_uncoupled=mask_uncoupled)
    p = np.stack(base._poses)[:, :3, 3]
    return frames, float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def _sweep_frame(frames: Any) -> np.ndarray:
    """World pose of the sweep-aligned frame: z along the sweep (first frame's origin to the last's), y the
    frames' mean image y (into the depth) made orthogonal to z, x = y × z (across the array); origin at the first
    frame's image origin."""
    T = frames.T_ref_image
    z = T[-1, :3, 3] - T[0, :3, 3]
    z /= np.linalg.norm(z)
    y = T[:, :3, 1].mean(axis=0)
    y -= (y @ z) * z
    y /= np.linalg.norm(y)
    out = np.eye(4)
    out[:3, :3] = np.stack([np.cross(y, z), y, z], axis=1)
    out[:3, 3] = T[0, :3, 3]
    return out


def _in_frame(frames: Any, T_world_ref: np.ndarray) -> Any:
    from rus_gym.pipeline.reconstruct import TrackedFrames

    return TrackedFrames(frames.images, np.linalg.inv(T_world_ref) @ frames.T_ref_image, frames.spacing)


def _grid(frames_ref: Any) -> Any:
    """The sweep-aligned grid of :data:`VOXEL` over the array's width, the depth and the sweep's length."""
    from rus_gym.pipeline.huang import SONIX_FRAME, SONIX_SPACING
    from rus_gym.pipeline.reconstruct import VoxelGrid

    w = SONIX_FRAME[0]
    sx = SONIX_SPACING[0]
    u = np.array([0.5 * (w - 1) - 0.5 * ARRAY_WIDTH / sx, 0.5 * (w - 1) + 0.5 * ARRAY_WIDTH / sx])
    v = np.array([0.0, DEPTH / SONIX_SPACING[1]])
    uu, vv = np.meshgrid(u * sx, v * SONIX_SPACING[1])
    corners = np.c_[uu.ravel(), vv.ravel(), np.zeros(4), np.ones(4)]
    pts = np.einsum("nij,kj->nki", frames_ref.T_ref_image, corners)[..., :3].reshape(-1, 3)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    shape = tuple(int(np.floor((h - l) / VOXEL)) + 1 for l, h in zip(lo, hi))
    return VoxelGrid(lo, VOXEL, shape)  # type: ignore[arg-type]


def table_ii_rows(runs: dict[str, dict[str, Any]], repeat: int) -> tuple[list[Row], dict[str, Any]]:
    """Table II for the swept objects, ours beside the paper's."""
    from rus_gym.bench import median_time
    from rus_gym.pipeline.reconstruct import reconstruct_bezier

    rows, diag = [], {}
    for name, run in runs.items():
        frames_p, tf_p, (w_p, h_p, l_p), rec_p = TABLE_II[name]
        spacing, speed = _paper_spacing(name)
        frames, length = _sonix(run, spacing)
        T_ref = _sweep_frame(frames)
        fr = _in_frame(frames, T_ref)
        grid = _grid(fr)
        t = median_time(partial(reconstruct_bezier, fr, grid), warmup=1, repeat=repeat)
        W, H, L = grid.shape
        rows += [
            Row(f"Table II {name}: frames (paper's spacing {spacing * 1e3:.2f} mm)", float(len(fr)), float(frames_p),
                "~", ""),
            Row(f"Table II {name}: scan time at the paper's speed ({speed * 1e3:.2f} mm/s)", length / speed, tf_p,
                "~", "s"),
            Row(f"Table II {name}: voxels W", float(W), float(w_p), "~", "voxels"),
            Row(f"Table II {name}: voxels H", float(H), float(h_p), "~", "voxels"),
            Row(f"Table II {name}: voxels L", float(L), float(l_p), "~", "voxels"),
            Row(f"Table II {name}: reconstruction time (Bezier, {len(fr)} frames -> {W}x{H}x{L})", t, rec_p,
                "<=", "s"),
        ]
        diag[name] = {"sweep_length_mm": length * 1e3, "paper_length_mm": l_p * VOXEL * 1e3, "grid": [W, H, L],
                      "frames_all": run["final"].get("n_frames"), "reconstruction_s": t, "steps": run["steps"],
                      "terminated": run["terminated"], "env_final": run["final"]}
        run["paper_frames"], run["T_ref"], run["grid"] = fr, T_ref, grid
    return rows, diag


def paper_size_rows(objects: list[str], repeat: int) -> tuple[list[Row], dict[str, Any]]:
    """The Bezier method at Table II's exact frame counts and grids for ``objects`` (synthetic tracked
    frames)."""
    from rus_gym.bench import median_time
    from rus_gym.pipeline.reconstruct import VoxelGrid, reconstruct_bezier
    from rus_gym.pipeline.synthetic import synthetic_sweep

    rows, diag = [], {}
    for name in objects:
        frames, _, (w, h, length), paper_s = TABLE_II[name]
        voxel = 0.0002
        sweep = synthetic_sweep(lambda p: np.sin(60 * p[:, 0]) * np.cos(40 * p[:, 1]) + 50 * p[:, 2],
                                n_frames=frames, size=(h, w), spacing=voxel, length=(length - 1) * voxel)
        grid = VoxelGrid(np.zeros(3), voxel, (w, h, length))
        t = median_time(partial(reconstruct_bezier, sweep, grid), warmup=1, repeat=repeat)
        rows.append(Row(f"reconstruction time at Table II's size, {name} ({frames} frames -> {w}x{h}x{length}, "
                        "synthetic)", t, paper_s, "<=", "s"))
        diag[f"{name}_speedup_vs_paper"] = paper_s / t
    return rows, diag


def empty_voxel_rows(runs: dict[str, dict[str, Any]], subject: int) -> tuple[list[Row], dict[str, Any]]:
    """Fig. 12: empty voxels inside the forearm muscles with and without force feedback (module docstring)."""
    from rus_gym.anatomy import make_subject
    from rus_gym.anatomy.tissues import label
    from rus_gym.envs.sweep3d import TARGETS
    from rus_gym.pipeline.reconstruct import empty_fraction, reconstruct_bezier
    from rus_gym.ultrasound.metrics import target_lut

    with_, without = runs["two_sensor"], runs["rigid"]
    spacing, _ = _paper_spacing("forearm")
    T_ref, grid = with_["T_ref"], with_["grid"]
    sc = with_["env"].unwrapped.task.scene
    ax = [grid.origin[d] + grid.voxel * np.arange(grid.shape[d]) for d in range(3)]
    c_ref = np.stack(np.meshgrid(*ax, indexing="ij"), axis=-1).reshape(-1, 3)
    c_world = c_ref @ T_ref[:3, :3].T + T_ref[:3, 3]
    c_body = c_world @ sc.T_body_world[:3, :3].T + sc.T_body_world[:3, 3]
    lut = target_lut([label(n) for n in TARGETS["forearm"]])
    target = lut[make_subject(subject).windows["forearm"].sample(c_body)].reshape(grid.shape)
    # the swept field of view: the sweep with feedback, every field-of-view pixel taken as data
    full, _ = _sonix(with_, spacing, mask_uncoupled=False)
    swept = ~np.isnan(reconstruct_bezier(_in_frame(full, T_ref), grid))
    mask = target & swept
    empty = {}
    for key, run in (("with", with_), ("without", without)):
        frames, _ = _sonix(run, spacing)
        empty[key] = empty_fraction(reconstruct_bezier(_in_frame(frames, T_ref), grid), mask)
    env_with = with_["final"].get("final_empty_fraction", float("nan"))
    env_without = without["final"].get("final_empty_fraction", float("nan"))
    rows = [
        # the paper shows a visible block of empty voxels without feedback; we ask for at least 1 % of the target
        Row("Fig. 12: empty voxels in the forearm muscles, with - without force feedback (Sonix frames, Bezier, "
            "0.40 mm)", empty["with"] - empty["without"], -0.01, "<=", "fraction"),
        Row("Fig. 12 in the env's metric: final_empty_fraction, with - without force feedback (1 mm, every frame)",
            env_with - env_without, -0.01, "<=", "fraction"),
        Row("face fit: mean scanline coupling, with - without force feedback",
            with_["coupling"] - without["coupling"], 0.0, ">=", "fraction"),
    ]
    diag = {"empty_with": empty["with"], "empty_without": empty["without"], "target_voxels": int(mask.sum()),
            "env_empty_with": env_with, "env_empty_without": env_without,
            "runs": {k: {"coupling": r["coupling"], "steps": r["steps"], "terminated": r["terminated"],
                         "final": r["final"]} for k, r in (("two_sensor", with_), ("rigid", without))}}
    return rows, diag


def run(out_dir: str | Path, args: argparse.Namespace) -> Path:
    """Write ``results.json`` / ``results.md`` into ``out_dir``."""
    from rus_gym.errors import check_choice

    t0 = time.perf_counter()
    subject = int(getattr(args, "huang_subject", 1100))
    seed = int(getattr(args, "huang_seed", 0))
    speed = float(getattr(args, "huang_scan_speed", 0.005))
    repeat = int(getattr(args, "huang_repeat", 3))
    objects = [o.strip() for o in str(getattr(args, "huang_objects", ",".join(TABLE_II))).split(",") if o.strip()]
    for o in objects:
        check_choice("huang-objects", o, TABLE_II)
    if not (np.isfinite(speed) and speed > 0):
        raise ValueError(f"--huang-scan-speed={speed!r}; allowed: a positive speed in m/s")
    if repeat < 1:
        raise ValueError(f"--huang-repeat={repeat!r}; allowed: an integer >= 1")
    runs = {o: _episode(o, "two_sensor", subject, seed, speed) for o in objects}
    rows, diag = table_ii_rows(runs, repeat)
    rows2, diag2 = paper_size_rows(objects, repeat)
    rows3: list[Row] = []
    if "forearm" in runs:
        rigid = _episode("forearm", "rigid", subject, seed, speed)
        rows3, diag["fig12"] = empty_voxel_rows({"two_sensor": runs["forearm"], "rigid": rigid}, subject)
        rigid["env"].close()
    for r in runs.values():
        r["env"].close()
    diag.update(diag2)
    notes = "\n\n".join([
        "Table II: one RusSweep3D-v0 sweep per object with the paper's two-sensor rule (`two_sensor`): the CIRS "
        f"phantoms `cirs_thyroid_074`, `cirs_breast_073`, `cirs_lumbar_034` and virtual subject {subject}'s left "
        f"forearm; reset seed {seed}, probe speed {speed * 1e3:.1f} mm/s in the env. Frames in the paper's Sonix "
        "frame (488 x 356) kept at the paper's frame spacing; voxel 38 mm / 96 = 0.396 mm; scan time = our sweep "
        "length at the paper's speed for that object; reconstruction by the paper's Bezier method on one core "
        "of this machine (the paper: Intel Core i5-3317U).",
        "Fig. 12: the forearm with `two_sensor` (with feedback) and `rigid` (without); pixels of uncoupled "
        "scanlines carry no data; empty voxels inside the forearm muscles under the swept field of view.",
        "Generated by `python -m eval.paper huang --out DIR`.",
    ])
    diag["wall_time_s"] = time.perf_counter() - t0
    return write_results(Path(out_dir), "huang", [*rows, *rows2, *rows3], notes,
                         {"setup": {"subject": subject, "seed": seed, "objects": objects, "scan_speed": speed,
                                    "voxel_m": VOXEL},
                          "diagnostics": diag})
