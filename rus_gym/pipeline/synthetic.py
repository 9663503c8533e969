"""Synthetic RGB-D captures of a torso on a couch, to try the pipeline and CLI without a robot.

The torso is a superellipse prism with a chest bulge, lying supine in the body frame of
:mod:`rus_gym.anatomy.volume` (x to the subject's left, y to the head, z up, origin on the couch top at the
sternal notch). A capture samples the visible skin, the couch plane around it and some clutter (cables,
a bottle: small dense blobs, and sparse flying pixels), with depth noise along the viewing ray — the raw
material of Tang et al.'s Fig. 6A. Used by the tests, the bench and as a CLI demo; the evaluation of
:mod:`eval.paper.tang2024` uses the anatomy subjects instead.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rus_gym.geometry import rotation_about, transform

__all__ = ["SyntheticTorso", "synthetic_sweep", "synthetic_views"]


@dataclass(frozen=True)
class SyntheticTorso:
    """Shape parameters of the torso (metres)."""

    half_width: float = 0.20
    height: float = 0.20
    exponent: float = 2.6
    y_top: float = 0.03
    y_bottom: float = -0.75
    chest_bulge: float = 0.03

    def surface_z(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.float64]:
        """Skin height above the couch (0 outside the torso)."""
        ax = np.clip(np.abs(x) / self.half_width, 0.0, 1.0)
        prof = np.clip(1.0 - ax**self.exponent, 0.0, 1.0) ** (1.0 / self.exponent)
        bulge = self.chest_bulge * np.exp(-(((y + 0.18) / 0.12) ** 2)) * (1 - ax**2)
        inside = (y <= self.y_top) & (y >= self.y_bottom) & (np.abs(x) < self.half_width)
        return np.where(inside, self.height * prof + bulge, 0.0)

    def keypoints(self) -> NDArray[np.float64]:
        """A (left shoulder), B (right shoulder), C (left hip), D (right hip) on the skin, 4×3."""
        xy = np.array([[0.165, -0.03], [-0.165, -0.03], [0.13, -0.60], [-0.13, -0.60]])
        z = self.surface_z(xy[:, 0], xy[:, 1])
        return np.column_stack([xy, z])


def synthetic_views(
    rng: np.random.Generator,
    n_views: int = 3,
    points_per_view: int = 300_000,
    noise: float = 0.001,
    misalignment: tuple[float, float] = (0.005, float(np.deg2rad(1.0))),
    torso: SyntheticTorso | None = None,
) -> tuple[list[NDArray[np.float64]], NDArray[np.float64], list[NDArray[np.float64]]]:
    """``(views, keypoints, T_true)``: ``n_views`` raw clouds (N×3) in the body frame, each perturbed by a
    small rigid calibration error (``misalignment`` = translation m, rotation rad; view 0 is exact) whose
    inverse is ``T_true[k]`` (maps view k onto the body frame), and the 4 keypoints in the body frame."""
    if not (isinstance(n_views, int) and n_views >= 1):
        raise ValueError(f"n_views={n_views!r} is not allowed; allowed: an integer >= 1")
    if not (isinstance(points_per_view, int) and points_per_view >= 1000):
        raise ValueError(f"points_per_view={points_per_view!r} is not allowed; allowed: an integer >= 1000")
    if not (np.isfinite(noise) and noise >= 0):
        raise ValueError(f"noise={noise!r} is not allowed; allowed: a depth noise >= 0 (m)")
    t = torso or SyntheticTorso()
    views: list[NDArray[np.float64]] = []
    truths: list[NDArray[np.float64]] = []
    n_skin = int(0.55 * points_per_view)
    n_couch = int(0.38 * points_per_view)
    n_blob = int(0.05 * points_per_view)
    n_fly = points_per_view - n_skin - n_couch - n_blob
    for k in range(n_views):
        # each camera sees the torso from a different side: bias the lateral coverage
        side = 0.0 if k == 0 else (0.08 if k % 2 else -0.08)
        x = rng.uniform(-t.half_width, t.half_width, 3 * n_skin)
        keep = rng.random(x.size) < np.clip(0.75 + side * x / t.half_width * 6, 0.05, 1.0)
        x = x[keep][:n_skin]
        y = rng.uniform(t.y_bottom, t.y_top, x.size)
        skin = np.column_stack([x, y, t.surface_z(x, y)])
        cx = rng.uniform(-0.45, 0.45, 2 * n_couch)
        cy = rng.uniform(-1.0, 0.35, 2 * n_couch)
        couch = np.column_stack([cx, cy, np.zeros(cx.size)])
        couch = couch[t.surface_z(cx, cy) <= 0.0][: n_couch + n_skin - x.size]
        centres = np.array([[0.33, -0.3, 0.05], [-0.36, 0.1, 0.08], [0.3, 0.2, 0.12]])
        blob = centres[rng.integers(0, 3, n_blob)] + rng.normal(0, 0.012, (n_blob, 3))
        fly = np.column_stack(
            [rng.uniform(-0.5, 0.5, n_fly), rng.uniform(-1.0, 0.4, n_fly), rng.uniform(0.0, 0.6, n_fly)]
        )
        pts = np.concatenate([skin, couch, blob, fly])
        cam = np.array([0.25 * side / 0.08, -0.3, 0.9])
        ray = pts - cam
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        pts = pts + ray * rng.normal(0.0, noise, (pts.shape[0], 1))
        if k == 0:
            T_err = np.eye(4)
        else:
            axis = rng.normal(size=3)
            T_err = transform(
                rotation_about(axis, misalignment[1]), rng.normal(size=3) / np.sqrt(3) * misalignment[0]
            )
        pts = pts @ T_err[:3, :3].T + T_err[:3, 3]
        views.append(pts[rng.permutation(pts.shape[0])])
        Ti = np.eye(4)
        Ti[:3, :3] = T_err[:3, :3].T
        Ti[:3, 3] = -T_err[:3, :3].T @ T_err[:3, 3]
        truths.append(Ti)
    return views, t.keypoints(), truths


def synthetic_sweep(
    field: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    n_frames: int = 102,
    size: tuple[int, int] = (106, 96),
    spacing: float = 0.0004,
    length: float = 0.0262,
    tilt: float = 0.0,
) -> Any:
    """Tracked frames of a straight sweep through a known 3-D ``field`` (reference-frame points N×3 → values):
    ``n_frames`` images of ``size`` (rows, cols) pixels of ``spacing`` in planes normal to z, spread over
    ``length``, each tilted by ``tilt`` (rad) about its image x axis. Exact samples of the field: a
    reconstruction of them can be checked against the field itself (tests, ``pipeline.huang.reconstruct_s``)."""
    from rus_gym.geometry import rotx
    from rus_gym.pipeline.reconstruct import TrackedFrames

    h, w = size
    u, v = np.meshgrid(np.arange(w) * spacing, np.arange(h) * spacing)
    local = np.stack([u.ravel(), v.ravel(), np.zeros(u.size), np.ones(u.size)], axis=1)
    poses, images = [], []
    for z in np.linspace(0.0, length, n_frames):
        T = transform(rotx(tilt), [0.0, 0.0, z])
        poses.append(T)
        images.append(field((local @ T.T)[:, :3]).reshape(h, w))
    return TrackedFrames(np.array(images, np.float32), np.array(poses), (spacing, spacing))
