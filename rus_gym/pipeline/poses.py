"""Initial probe poses of Tang et al. 2024, section 2.3.2 (Fig. 7C, D, F; Eq. 3, 4, 9, 10).

For each path point a KD-tree gives its ``k`` nearest cloud points; their centred covariance's smallest
eigenvector is the normal minimising Eq. 9 ``Σ ((P_i − C)ᵀ Z)²``; it is flipped so that Eq. 10
``Z · (v_p − P) > 0`` holds (towards the viewpoint, i.e. out of the body). The tangent ``Y′ = P_{i+1} − P_i``
(the last point uses the previous difference) is generally not perpendicular to Z, so
``X = Y′ × Z / ‖·‖`` and ``Y = Z × X``; ``R_B^probe = (X, Y, Z)`` and Eq. 3 gives ``(rx, ry, rz)``, Eq. 4 the
pose ``(x, y, z, rx, ry, rz)``.

Two frames are returned, because the paper's probe frame differs from rus_gym's:

* Tang's ``(X, Y, Z)``: Y along the path (the probe's broadside), Z out of the skin, X normal to the image
  plane (Eq. 16 steers about it);
* the rus_gym probe frame (``shared/DESIGN.md``: z along the beam into the body, x along the array):
  ``(x, y, z) = (Y, X, −Z)`` — the same physical pose, the image plane x–z containing the path tangent.

Neighbourhood size ``k = 100`` (our choice; at the 1–2 mm point spacing of a 300k-point RGB-D view a patch
of ~1 cm radius, about the probe's contact footprint; with ``k = 30`` 1 mm depth noise tilted single normals
by up to 15°).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from rus_gym.errors import DegenerateInputError
from rus_gym.geometry import euler_zyx_from_matrix
from rus_gym.pipeline._checks import points3

__all__ = ["ProbePoses", "probe_poses", "surface_normals"]


def surface_normals(
    query_points: ArrayLike,
    cloud_points: ArrayLike,
    viewpoint: ArrayLike,
    k: int = 100,
    tree: cKDTree | None = None,
) -> NDArray[np.float64]:
    """Eq. 9–10: PCA normals of the ``k`` nearest cloud points around each query point, oriented towards
    ``viewpoint``."""
    q = points3(query_points, "query_points", 1)
    c = points3(cloud_points, "cloud_points", 3)
    vp = np.asarray(viewpoint, dtype=np.float64).reshape(-1)
    if vp.shape != (3,) or not np.all(np.isfinite(vp)):
        raise ValueError(f"viewpoint must be 3 finite coordinates, got {vp.tolist()}")
    kk = int(min(k, c.shape[0]))
    if kk < 3:
        raise ValueError(f"k={k!r} is not allowed; allowed: an integer >= 3")
    t = tree if tree is not None else cKDTree(c)
    _, idx = t.query(q, k=kk)
    nb = c[idx]  # (N, k, 3)
    centred = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", centred, centred)
    w, v = np.linalg.eigh(cov)
    if np.any(w[:, 1] < 1e-14):
        raise DegenerateInputError("a neighbourhood is collinear; the surface normal is undefined there")
    n = v[:, :, 0]
    flip = np.einsum("ni,ni->n", n, vp - q) < 0
    n[flip] *= -1.0
    return n


@dataclass(frozen=True)
class ProbePoses:
    """Probe poses along one path, in the frame of the input points."""

    positions: NDArray[np.float64]
    """Path points P (N×3), metres."""
    R_tang: NDArray[np.float64]
    """Tang's ``R_B^probe = (X, Y, Z)`` (N×3×3)."""
    pose6: NDArray[np.float64]
    """Eq. 4 ``(x, y, z, rx, ry, rz)`` of Tang's frame (N×6), metres and radians (Eq. 3, ZYX)."""
    T_ref_probe: NDArray[np.float64]
    """The same poses in the rus_gym probe frame (z into the body, x along the array), N×4×4."""


def probe_poses(
    path_points: ArrayLike,
    cloud_points: ArrayLike,
    viewpoint: ArrayLike,
    k: int = 100,
    tree: cKDTree | None = None,
) -> ProbePoses:
    """Tang 2.3.2: probe poses at ordered path points (N×3, N ≥ 2) from the surface cloud's normals."""
    p = points3(path_points, "path_points", 2)
    z = surface_normals(p, cloud_points, viewpoint, k, tree)
    y_raw = np.empty_like(p)
    y_raw[:-1] = p[1:] - p[:-1]
    y_raw[-1] = y_raw[-2]
    x = np.cross(y_raw, z)
    nx = np.linalg.norm(x, axis=1, keepdims=True)
    if np.any(nx < 1e-12):
        raise DegenerateInputError(
            "a path tangent is parallel to the surface normal (or two path points coincide)"
        )
    x /= nx
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=2)  # columns X, Y, Z
    pose6 = np.empty((p.shape[0], 6))
    pose6[:, :3] = p
    for i in range(p.shape[0]):
        pose6[i, 3:] = euler_zyx_from_matrix(R[i])
    T = np.tile(np.eye(4), (p.shape[0], 1, 1))
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2] = y, x, -z
    T[:, :3, 3] = p
    return ProbePoses(positions=p, R_tang=R, pose6=pose6, T_ref_probe=T)
