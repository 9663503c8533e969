"""ARUS evaluation metrics (003_5c615332ef8e7054.txt, section II-I and III; Table I, Fig. 11–13).

Plain arrays in and out (a user can run them on a real scan):

* :func:`frame_points` — Eq. 3, ``p^O = O T_EE · EE T_I · T_s · p^I``: the pixels of each segmented class of a
  frame as 3-D points, given the pose of the image plane (``T_ref_image``, the product of the first two) and the
  pixel size (``T_s``); ``boundary=True`` keeps each region's outline only (its surface, what is compared
  with the true surface), leaving out outline pixels on the image's edge or next to pixels marked invalid;
* :func:`label_surface_points` — the true surface of a class in a label volume (the centres of its voxels
  with a 6-neighbour outside the class), the MRI of the paper;
* :func:`surface_distance_stats` — distances of reconstructed surface points to the true surface: RMSE, mean
  and standard deviation (the paper's 1.22 / 0.94 / 0.77 mm, Fig. 13; one-directional, reconstruction → truth,
  as a cloud-to-cloud comparison against MRI reports it);
* :func:`force_stats` — RMSE, mean, standard deviation and mean relative error ``MRE = mean(|f − f_d|) / f_d``
  of the force against ``f_d = 3 N`` (Fig. 12: 0.3561 N, 3.0120 N, 0.3559 N, 0.0894);
* :func:`tracking_rmse` — position tracking, RMSE of the distance between target and actual positions
  (Fig. 11: 5.67 mm);
* :func:`dice_per_class` — Dice of a segmentation against the true class image (Tables II–III);
* :func:`force_heat_map` — Fig. 12 (right): each frame drawn as a line of the probe's width across its position,
  coloured by its force, seen from above; a PNG written with matplotlib's Agg backend (headless).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rus_gym.errors import DegenerateInputError

__all__ = [
    "class_outlines",
    "dice_per_class",
    "force_heat_map",
    "force_stats",
    "frame_points",
    "label_surface_points",
    "surface_distance_stats",
    "tracking_rmse",
]

FloatArray = NDArray[np.float64]


def class_outlines(classes: ArrayLike, invalid: ArrayLike | None = None) -> NDArray[np.bool_]:
    """Pixels of the class-index image ``classes`` (H×W, 0 = background) whose class differs from one of their
    4-neighbours (the image's edge is not an outline), less those touching an ``invalid`` pixel (H×W bool)."""
    lab = np.asarray(classes)
    if lab.ndim != 2:
        raise ValueError(f"classes has shape {lab.shape}; allowed: a 2-D class-index image")
    p = np.pad(lab, 1, mode="edge")
    out = (lab > 0) & ((p[:-2, 1:-1] != lab) | (p[2:, 1:-1] != lab) | (p[1:-1, :-2] != lab) | (p[1:-1, 2:] != lab))
    if invalid is not None:
        inv = np.asarray(invalid, dtype=bool)
        if inv.shape != lab.shape:
            raise ValueError(f"invalid has shape {inv.shape}; allowed: {lab.shape} like classes")
        q = np.pad(inv, 1, constant_values=False)
        out &= ~(inv | q[:-2, 1:-1] | q[2:, 1:-1] | q[1:-1, :-2] | q[1:-1, 2:])
    return out


def frame_points(classes: ArrayLike, T_ref_image: ArrayLike, pixel: float | tuple[float, float],
                 n_classes: int, *, boundary: bool = False,
                 invalid: ArrayLike | None = None) -> dict[int, FloatArray]:
    """Eq. 3: the pixels of each foreground class ``1 … n_classes − 1`` of the class-index image ``classes``
    (H×W) as points (M×3) in the reference frame of ``T_ref_image`` (the pose of the image frame: x along the
    columns, y along the rows, pixel ``(v, u)`` at ``(s_x u, s_y v, 0)``).

    ``boundary``: only each region's outline (:func:`class_outlines`: pixels next to another class or the
    background); ``invalid`` (H×W bool): pixels that cannot show a surface (outside the field of view,
    uncoupled or shadowed) — outline pixels touching them are left out, as are those on the image's edge."""
    lab = np.asarray(classes)
    if lab.ndim != 2:
        raise ValueError(f"classes has shape {lab.shape}; allowed: a 2-D class-index image")
    T = np.asarray(T_ref_image, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"T_ref_image has shape {T.shape}; allowed: a finite 4×4 transform")
    sx, sy = (float(pixel), float(pixel)) if np.isscalar(pixel) else (float(pixel[0]), float(pixel[1]))  # type: ignore[index, arg-type]
    if not (sx > 0 and sy > 0):
        raise ValueError(f"pixel={pixel!r}; allowed: positive pixel size(s) in m")
    m = class_outlines(lab, invalid) if boundary else lab > 0
    r, col = np.nonzero(m)
    cls = lab[r, col]
    pts = (T[:3, 0] * (col * sx)[:, None] + T[:3, 1] * (r * sy)[:, None]) + T[:3, 3]
    return {c: pts[cls == c] for c in range(1, int(n_classes))}


def label_surface_points(mask: ArrayLike, origin: ArrayLike, spacing: float | ArrayLike) -> FloatArray:
    """Centres (M×3) of the voxels of the boolean volume ``mask`` (a class in a label volume) with a
    6-neighbour outside it: the class's true surface. ``origin``: centre of voxel (0, 0, 0); ``spacing`` (m)."""
    m = np.asarray(mask, dtype=bool)
    if m.ndim != 3:
        raise ValueError(f"mask has shape {m.shape}; allowed: a 3-D boolean volume")
    p = np.pad(m, 1, constant_values=False)
    inner = (p[1:-1, 1:-1, 1:-1] & p[:-2, 1:-1, 1:-1] & p[2:, 1:-1, 1:-1] & p[1:-1, :-2, 1:-1]
             & p[1:-1, 2:, 1:-1] & p[1:-1, 1:-1, :-2] & p[1:-1, 1:-1, 2:])
    idx = np.argwhere(m & ~inner).astype(np.float64)
    out: FloatArray = idx * np.broadcast_to(np.asarray(spacing, np.float64), (3,)) + np.asarray(origin, np.float64)
    return out


def surface_distance_stats(points: ArrayLike, surface: ArrayLike | None = None, *,
                           tree: Any = None) -> dict[str, float]:
    """``{"rmse", "mean", "sd", "n"}`` of the distances (m) from ``points`` (M×3, the reconstruction) to the
    nearest point of ``surface`` (K×3, the truth) — or to a prebuilt ``scipy.spatial.cKDTree`` ``tree`` of it.
    No points: NaN statistics and ``n = 0``."""
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if tree is None:
        if surface is None:
            raise ValueError("surface=None and tree=None; allowed: the true surface points or a cKDTree of them")
        s = np.asarray(surface, dtype=np.float64).reshape(-1, 3)
        if len(s) == 0:
            raise DegenerateInputError("surface has no points; allowed: a non-empty true surface")
        tree = cKDTree(s)
    if len(p) == 0:
        return {"rmse": float("nan"), "mean": float("nan"), "sd": float("nan"), "n": 0.0}
    d, _ = tree.query(p)
    d = np.asarray(d, dtype=np.float64)
    return {"rmse": float(np.sqrt(np.mean(d**2))), "mean": float(d.mean()), "sd": float(d.std()), "n": float(len(d))}


def force_stats(forces: ArrayLike, f_desired: float = 3.0) -> dict[str, float]:
    """``{"rmse", "mean", "sd", "mre"}`` of measured forces (N) against ``f_desired``:
    RMSE = √mean((f − f_d)²), MRE = mean(|f − f_d|) / f_d. No samples: NaN."""
    f = np.asarray(forces, dtype=np.float64).ravel()
    if not (np.isfinite(f_desired) and f_desired > 0):
        raise ValueError(f"f_desired={f_desired!r}; allowed: a positive force in N")
    if f.size and not np.all(np.isfinite(f)):
        raise ValueError("forces contains NaN or infinite values; allowed: finite forces in N")
    if f.size == 0:
        return {"rmse": float("nan"), "mean": float("nan"), "sd": float("nan"), "mre": float("nan")}
    e = f - f_desired
    return {"rmse": float(np.sqrt(np.mean(e**2))), "mean": float(f.mean()), "sd": float(f.std()),
            "mre": float(np.mean(np.abs(e)) / f_desired)}


def tracking_rmse(target: ArrayLike, actual: ArrayLike) -> float:
    """RMSE (m) of ``‖actual − target‖`` over paired positions (N×3 each)."""
    t = np.asarray(target, dtype=np.float64)
    a = np.asarray(actual, dtype=np.float64)
    if t.shape != a.shape or t.ndim != 2 or t.shape[1] != 3:
        raise ValueError(f"target has shape {t.shape} and actual {a.shape}; allowed: two (N, 3) arrays")
    if len(t) == 0:
        return float("nan")
    return float(np.sqrt(np.mean(np.sum((a - t) ** 2, axis=1))))


def dice_per_class(pred: ArrayLike, truth: ArrayLike, n_classes: int) -> FloatArray:
    """Dice ``2|P ∩ T| / (|P| + |T|)`` of each foreground class ``1 … n_classes − 1``; NaN where the class is in
    neither image."""
    p, t = np.asarray(pred), np.asarray(truth)
    if p.shape != t.shape:
        raise ValueError(f"pred has shape {p.shape} and truth {t.shape}; allowed: images of one shape")
    k = int(n_classes)
    # one bincount over the (pred, truth) pairs
    counts = np.bincount(p.ravel().astype(np.int64) * k + t.ravel().astype(np.int64), minlength=k * k)
    conf = counts[: k * k].reshape(k, k)
    tp = np.diag(conf)[1:].astype(np.float64)
    denom = conf.sum(axis=1)[1:] + conf.sum(axis=0)[1:]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(denom > 0, 2.0 * tp / np.maximum(denom, 1), np.nan)


def force_heat_map(positions: ArrayLike, array_directions: ArrayLike, forces: ArrayLike, probe_width: float,
                   out: str | Path, *, f_range: tuple[float, float] = (0.0, 6.0), title: str = "") -> Path:
    """Fig. 12 (right): a top view (x, y of ``positions``, N×3 in a frame with z up, e.g. the body frame) where
    each frame is a line of length ``probe_width`` along its ``array_directions`` (N×3) centred on its position,
    coloured by its force (N). Written to ``out`` (PNG); returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    p = np.asarray(positions, dtype=np.float64)
    d = np.asarray(array_directions, dtype=np.float64)
    f = np.asarray(forces, dtype=np.float64).ravel()
    if p.ndim != 2 or p.shape[1] != 3 or d.shape != p.shape or f.shape != (len(p),):
        raise ValueError(f"positions {p.shape}, array_directions {d.shape}, forces {f.shape}; allowed: (N, 3), "
                         "(N, 3) and (N,)")
    if len(p) == 0:
        raise DegenerateInputError("positions is empty; allowed: at least one frame")
    if not (np.isfinite(probe_width) and probe_width > 0):
        raise ValueError(f"probe_width={probe_width!r}; allowed: a positive width in m")
    dh = d[:, :2] / np.maximum(np.linalg.norm(d[:, :2], axis=1, keepdims=True), 1e-12)
    half = 0.5 * probe_width * dh
    segs = np.stack([p[:, :2] - half, p[:, :2] + half], axis=1) * 1e3
    fig, ax = plt.subplots(figsize=(4.5, 6.0), dpi=120)
    lc = LineCollection(list(segs), cmap="jet", linewidths=1.0)
    lc.set_array(f)
    lc.set_clim(*f_range)
    ax.add_collection(lc)
    ax.autoscale()
    ax.set_aspect("equal")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(title or "applied force")
    fig.colorbar(lc, ax=ax, label="force (N)")
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
