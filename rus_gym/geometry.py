"""Rigid-body geometry used everywhere in rus_gym: one module, one set of conventions.

Conventions (see ``shared/DESIGN.md``):

* ``T_a_b`` is the 4×4 homogeneous pose of frame *b* expressed in frame *a*; it maps b-coordinates to
  a-coordinates: ``p_a = T_a_b @ p_b``. Composition reads left to right: ``T_a_c = T_a_b @ T_b_c``.
* Frames: ``world``, ``base`` (robot), ``flange``, ``probe`` (z along the beam, x along the array),
  ``camera``, ``body`` (x transversal, y longitudinal, z sagittal; MORUSS II-C-1) and ``image`` (pixel).
* Rotations are proper 3×3 orthonormal matrices with determinant +1.
* Euler angles, ZYX as in Eq. 3 of Tang et al. 2024 (000_53a12383734bd41e.txt):
  ``R = Rz(rz) @ Ry(ry) @ Rx(rx)`` and, with 1-based indices as in the paper,
  ``rz = atan2(R21, R11)``, ``ry = -asin(R31)``, ``rx = atan2(R32, R33)``.
* Quaternions are ``(x, y, z, w)``, the order of the N×7 trajectory rows ``(x, y, z, qx, qy, qz, qw)``
  of ARUS (003_5c615332ef8e7054.txt). They are returned with ``w >= 0``.
* ``(U, V, W)`` of Huang et al. (001_42faa4cbf2bf5233.txt, Eq. 1): rotate first about the fixed X axis of
  the robot frame by W, then about its Y axis by V, then about its Z axis by U. Fixed-axis X-Y-Z equals
  ``Rz(U) @ Ry(V) @ Rx(W)``, i.e. the ZYX matrix above with ``U = rz, V = ry, W = rx``. (The paper's text
  says "about Z by angle V" for the last step, an evident typo for U.)

Angles are in radians; ``_deg`` helpers exist only for the edges (CLI, reports).
"""

from __future__ import annotations

from typing import Final

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "FRAMES",
    "GIMBAL_EPS",
    "apply",
    "as_rotation",
    "as_transform",
    "euler_zyx_from_matrix",
    "interpolate_transform",
    "invert",
    "matrix_from_euler_zyx",
    "matrix_from_quat",
    "matrix_from_uvw",
    "pose6_from_transform",
    "pose7_from_transform",
    "quat_from_matrix",
    "rotation_about",
    "rotx",
    "roty",
    "rotz",
    "transform",
    "transform_from_pose6",
    "transform_from_pose7",
    "uvw_from_matrix",
]

FloatArray = NDArray[np.float64]

FRAMES: Final = ("world", "base", "flange", "probe", "camera", "body", "image")
"""Frame names used in ``T_a_b`` identifiers across the code base."""

GIMBAL_EPS: Final = 1e-9
"""|cos(ry)| below which ZYX Euler angles are at gimbal lock; then rx is set to 0 and rz takes the rest."""


def _vec3(v: ArrayLike, name: str) -> FloatArray:
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return a


def as_rotation(R: ArrayLike, name: str = "R", atol: float = 1e-6) -> FloatArray:
    """Validate and return a 3×3 rotation matrix (orthonormal, det +1) as float64."""
    m = np.asarray(R, dtype=np.float64)
    if m.shape != (3, 3):
        raise ValueError(f"{name} must have shape (3, 3), got {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"{name} must be finite")
    err = np.abs(m @ m.T - np.eye(3)).max()
    if err > atol or np.linalg.det(m) < 0:
        raise ValueError(
            f"{name} is not a proper rotation (|R Rᵀ − I|max = {err:.2e}, det = {np.linalg.det(m):.3f}); "
            "allowed: orthonormal 3×3 with det +1"
        )
    return m


def as_transform(T: ArrayLike, name: str = "T", atol: float = 1e-6) -> FloatArray:
    """Validate and return a 4×4 homogeneous rigid transform as float64."""
    m = np.asarray(T, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"{name} must have shape (4, 4), got {m.shape}")
    if not np.allclose(m[3], (0.0, 0.0, 0.0, 1.0), atol=atol):
        raise ValueError(f"{name} last row must be (0, 0, 0, 1), got {m[3].tolist()}")
    as_rotation(m[:3, :3], f"{name}[:3, :3]", atol)
    if not np.all(np.isfinite(m[:3, 3])):
        raise ValueError(f"{name} translation must be finite")
    return m


def rotx(a: float) -> FloatArray:
    """Rotation about x by ``a`` radians."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def roty(a: float) -> FloatArray:
    """Rotation about y by ``a`` radians."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotz(a: float) -> FloatArray:
    """Rotation about z by ``a`` radians."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_about(axis: ArrayLike, angle: float) -> FloatArray:
    """Rodrigues' formula: rotation by ``angle`` about the (normalised) ``axis``."""
    k = _vec3(axis, "axis")
    n = np.linalg.norm(k)
    if n < 1e-12:
        raise ValueError(f"axis must be non-zero, got {k.tolist()}")
    k = k / n
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def transform(R: ArrayLike | None = None, t: ArrayLike | None = None) -> FloatArray:
    """Build ``T`` from a rotation ``R`` (default identity) and a translation ``t`` (default zero)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = as_rotation(R)
    if t is not None:
        T[:3, 3] = _vec3(t, "t")
    return T


def invert(T: ArrayLike) -> FloatArray:
    """Inverse of a rigid transform: ``T_b_a`` from ``T_a_b`` (uses Rᵀ, not a general inverse)."""
    m = np.asarray(T, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"T must have shape (4, 4), got {m.shape}")
    Ri = m[:3, :3].T
    out = np.eye(4)
    out[:3, :3] = Ri
    out[:3, 3] = -Ri @ m[:3, 3]
    return out


def apply(T: ArrayLike, points: ArrayLike) -> FloatArray:
    """Map points (N×3 or 3,) from frame b to frame a with ``T_a_b``."""
    m = np.asarray(T, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"T must have shape (4, 4), got {m.shape}")
    if p.shape[-1] != 3:
        raise ValueError(f"points must have a last dimension of 3, got shape {p.shape}")
    return p @ m[:3, :3].T + m[:3, 3]


# --- ZYX Euler (Tang Eq. 3) ---------------------------------------------------------------------------


def matrix_from_euler_zyx(rx: float, ry: float, rz: float) -> FloatArray:
    """``R = Rz(rz) @ Ry(ry) @ Rx(rx)`` — the rotation whose ZYX angles Eq. 3 of Tang et al. extracts."""
    return rotz(rz) @ roty(ry) @ rotx(rx)


def euler_zyx_from_matrix(R: ArrayLike) -> tuple[float, float, float]:
    """Eq. 3 of Tang et al. 2024: ``(rx, ry, rz)`` of a rotation, each in radians.

    ``rz = atan2(R21, R11)``, ``ry = −asin(R31)``, ``rx = atan2(R32, R33)`` (1-based indices). Ranges:
    rx, rz ∈ (−π, π], ry ∈ [−π/2, π/2]. At gimbal lock (|cos ry| < ``GIMBAL_EPS``) the split between rx
    and rz is not unique; we return rx = 0 and put the whole rotation about the vertical into rz, which
    still reproduces ``R`` exactly.
    """
    m = as_rotation(R)
    s = float(np.clip(-m[2, 0], -1.0, 1.0))
    ry = float(np.arcsin(s))
    cy = np.hypot(m[0, 0], m[1, 0])
    if cy < GIMBAL_EPS:
        # R = Rz(rz) Ry(±π/2) Rx(rx) depends on rz ∓ rx only; fix rx = 0.
        rx = 0.0
        rz = float(np.arctan2(-m[0, 1], m[1, 1]))
    else:
        rz = float(np.arctan2(m[1, 0], m[0, 0]))
        rx = float(np.arctan2(m[2, 1], m[2, 2]))
    return rx, ry, rz


# --- Huang's (U, V, W) ----------------------------------------------------------------------------------


def matrix_from_uvw(u: float, v: float, w: float) -> FloatArray:
    """Huang et al. Eq. 1 pose angles: about fixed X by W, then fixed Y by V, then fixed Z by U."""
    return matrix_from_euler_zyx(rx=w, ry=v, rz=u)


def uvw_from_matrix(R: ArrayLike) -> tuple[float, float, float]:
    """Inverse of :func:`matrix_from_uvw`: ``(U, V, W)`` in radians."""
    rx, ry, rz = euler_zyx_from_matrix(R)
    return rz, ry, rx


# --- quaternions (x, y, z, w) ---------------------------------------------------------------------------


def matrix_from_quat(q: ArrayLike) -> FloatArray:
    """Rotation from a quaternion in ``(x, y, z, w)`` order; the quaternion is normalised first."""
    a = np.asarray(q, dtype=np.float64)
    if a.shape != (4,):
        raise ValueError(f"q must have shape (4,) in (x, y, z, w) order, got {a.shape}")
    n = np.linalg.norm(a)
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"q must be a finite non-zero quaternion, got {a.tolist()}")
    x, y, z, w = a / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_from_matrix(R: ArrayLike) -> FloatArray:
    """Quaternion ``(x, y, z, w)`` with ``w ≥ 0`` of a rotation (Shepperd's method, stable everywhere)."""
    return quat_from_rotation_unchecked(as_rotation(R))


def quat_from_rotation_unchecked(m: FloatArray) -> FloatArray:
    """:func:`quat_from_matrix` of a float64 3×3 already known to be a rotation (e.g. a validated plan's poses,
    read every control period), without the orthonormality check."""
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s])
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


# --- pose vectors ----------------------------------------------------------------------------------------


def transform_from_pose6(pose: ArrayLike) -> FloatArray:
    """``(x, y, z, rx, ry, rz)`` of Tang Eq. 4 (metres, radians, ZYX) → 4×4 transform."""
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (6,) or not np.all(np.isfinite(p)):
        raise ValueError(f"pose must be 6 finite numbers (x, y, z, rx, ry, rz), got {p.tolist()}")
    return transform(matrix_from_euler_zyx(p[3], p[4], p[5]), p[:3])


def pose6_from_transform(T: ArrayLike) -> FloatArray:
    """4×4 transform → ``(x, y, z, rx, ry, rz)`` of Tang Eq. 4 (metres, radians, ZYX)."""
    m = as_transform(T)
    return np.array([*m[:3, 3], *euler_zyx_from_matrix(m[:3, :3])])


def transform_from_pose7(pose: ArrayLike) -> FloatArray:
    """ARUS trajectory row ``(x, y, z, qx, qy, qz, qw)`` → 4×4 transform."""
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (7,) or not np.all(np.isfinite(p)):
        raise ValueError(f"pose must be 7 finite numbers (x, y, z, qx, qy, qz, qw), got {p.tolist()}")
    return transform(matrix_from_quat(p[3:]), p[:3])


def pose7_from_transform(T: ArrayLike) -> FloatArray:
    """4×4 transform → ARUS trajectory row ``(x, y, z, qx, qy, qz, qw)``."""
    m = as_transform(T)
    return np.concatenate([m[:3, 3], quat_from_matrix(m[:3, :3])])


def interpolate_transform(
    T0: ArrayLike, T1: ArrayLike, u: float, *, q0: FloatArray | None = None, q1: FloatArray | None = None
) -> FloatArray:
    """Pose between ``T0`` (u = 0) and ``T1`` (u = 1): linear in position, spherical-linear (slerp) in rotation
    along the shorter arc, so the orientation changes at a constant rate without jumps.

    ``q0``, ``q1``: the rotations' :func:`quat_from_matrix`, if the caller has them already (a path sampled
    many times per segment); they are not modified.
    """
    a = np.asarray(T0, dtype=np.float64)
    b = np.asarray(T1, dtype=np.float64)
    if q0 is None:
        q0 = quat_from_matrix(a[:3, :3])
    if q1 is None:
        q1 = quat_from_matrix(b[:3, :3])
    d = float(q0 @ q1)
    if d < 0.0:
        q1, d = -q1, -d
    if d > 0.9995:  # nearly parallel: normalised lerp is exact to rounding
        q = q0 + u * (q1 - q0)
    else:
        th = np.arccos(d)
        q = (np.sin((1 - u) * th) * q0 + np.sin(u * th) * q1) / np.sin(th)
    out = np.eye(4)
    out[:3, :3] = matrix_from_quat(q)
    out[:3, 3] = (1 - u) * a[:3, 3] + u * b[:3, 3]
    return out
