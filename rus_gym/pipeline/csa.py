"""Configuration-space analysis (CSA) of MORUSS (002_0b90136ebd219552.txt, §II-B-2) and its look-up table.

For every base pose ``b = [x, y, θ]`` of the mobile platform on a floor grid around the atlas body (50 mm,
``n_orientations`` headings) the CSA computes

* the target coverage ``C_i(b)``: the fraction of the target volume ``O_i`` inside ``W(b)``, the union of the
  US windows of all skin points whose orthogonal probe pose the arm reaches from ``b``;
* the valid set ``B_valid = {b | C_i(b) ≥ γ · max_b C_i(b)}`` (γ = 0.95) and its largest connected component
  ``B̃_valid`` (6-connected in (x, y, θ), θ periodic);
* the manipulability ``M(b)``: the mean Yoshikawa index ``w = √det(J Jᵀ)`` (Yoshikawa 1985, the arm's six
  joints, probe frame) over the skin points of the scanning area (the ROI: skin points whose window meets
  the target), an unreachable point counting 0;
* the spatial robustness ``R_i(b)``: for ``b ∈ B̃_valid`` the Euclidean floor distance to the boundary of
  ``B̃_valid`` within b's heading slice — the boundary is the component's outermost layer of cells (cells with a
  4-neighbour outside it), so those cells have ``R = 0``;
* the pick ``b_i* = argmax_{B̃_valid} w_m M̂(b) + w_r R̂_i(b)`` with ``M̂ = M / max M`` and ``R̂ = R / max R``
  over ``B̃_valid``. The paper gives no weights; we take ``w_m = w_r = 0.5``.

Choices where the paper is silent (all arguments of :func:`csa`):

* **US window** of a skin point ``s`` with outward normal ``n``: the volume the convex abdominal probe
  (:func:`rus_gym.ultrasound.probes.convex_probe`: 50 mm radius, 60° sector, 15 cm depth, 3.5 MHz) images from
  ``s`` when it stands orthogonally on the skin, swept over its free rotation about the beam: the spherical
  sector shell with apex at the face's centre of curvature ``s + R n``, axis ``−n``, half-angle 30°, ranges
  ``[R, R + depth]`` from the apex, limited to target points the sound reaches through tissue (the segment
  from ``s`` stays under the skin's height field: no window across the air between the thighs or beside the
  flanks). Shadowing by bone or gas inside the body is not modelled (neither is it in the paper's ``C_i``).
* **Skin surface**: the atlas skin vertices thinned on a 10 mm voxel grid, normals from a local plane fit
  (open3d, 30 neighbours) turned upward.
* **Floor grid**: the atlas body's floor footprint ± ``margin`` (1 m) at ``grid``; headings ``2πk/n``. A pose is
  feasible when the platform (0.60 × 0.50 m, :data:`BASE_HALF_EXTENTS`, the box of ``rus_gym.world.build``)
  keeps ``couch_clearance`` from the couch, a rectangle over the body's footprint + 5 cm (at least 0.64 × 2.0 m,
  as the scene builds it). Arm collisions are not modelled.
* **Probe pose**: the probe frame (face centre, z along the beam) at ``s`` with z = ``−n``; its roll about the
  beam is free (the UR3's wrist-3 turns about the beam axis and so does not change reachability).

Speed: no IK per (base pose × skin point). A :class:`CapabilityMap` of the arm is built once in the arm's
base frame and cached on disk: because the UR's first joint turns the whole arm about the base z axis
(±2π), reachability depends only on the probe position in cylindrical coordinates ``(r, z)`` and on the
beam direction seen from the position's azimuth; the map is a 4-D table, ``(r, z)`` × the beam direction in an
equal-area projection centred on the downward beam (:class:`CapabilityMap`), filled by forward kinematics
(numba, the pinocchio model's joint placements) of a scrambled Sobol sample of the remaining joints
(shoulder lift, elbow, wrist 1, wrist 2), storing per cell the largest manipulability reached; then the
cells on the reachable set's boundary and their empty neighbours are decided by IK at the cell centre
(batched damped least squares in numba, seeded from the cell's or a neighbour's sample, 1 mm / 0.01 rad),
repeated while the set grows — so a cell is reachable iff its centre is. Each base pose then transforms the
ROI windows into the arm frame and looks them up (vectorised). :func:`ik_agreement` checks the map against
per-pose DLS IK (:func:`rus_gym.world.ik_dls`, pinocchio) — figures in the bench ``pipeline.moruss.csa_s``.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Protocol

import numba
import numpy as np
import open3d as o3d
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from rus_gym.anatomy.atlas import Atlas
from rus_gym.anatomy.cache import cache_dir
from rus_gym.errors import CorruptFileError, DegenerateInputError, check_choice, check_range
from rus_gym.files import write_atomic
from rus_gym.world._chain import revolute_column
from rus_gym.world.build import COUCH_HEIGHT
from rus_gym.world.probes import PROBE_SHAPES
from rus_gym.world.robots import ROBOTS, robot_urdf
from rus_gym.world.sensors import FT_SENSOR_THICKNESS

__all__ = [
    "BASE_HALF_EXTENTS",
    "CAPABILITY_VERSION",
    "CapabilityMap",
    "CsaResult",
    "SkinHeight",
    "UsWindow",
    "arm_frame_windows",
    "base_pose_in_world",
    "capability_map",
    "csa",
    "csa_lut",
    "ik_agreement",
    "load_lut",
    "reachable_coverage",
    "reachable_from_base",
    "save_lut",
    "skin_samples",
    "window_membership",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

CAPABILITY_VERSION: Final = "capmap-2"
"""Version key of the cached capability maps; bump it when the map's construction changes."""
LUT_FORMAT: Final = "rus_gym.moruss.lut"
LUT_VERSION: Final = 1
BASE_HALF_EXTENTS: Final = (0.30, 0.25)
"""Half length and half width (m) of the mobile platform's footprint (RB-Theron class, as built in the scene)."""
_MOBILE_JOINTS: Final = ("base_x", "base_y", "base_yaw")
_CAP_ROBOTS: Final = ("ur3_mobile", "ur5")


# --------------------------------------------------------------------------------------------------------
# vectorised forward kinematics of the arm (pinocchio's joint placements)
# --------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Chain:
    """The arm as a chain of revolute joints in its base frame (``base_link``), from the pinocchio model."""

    placements: FloatArray  # (n, 4, 4): joint i's frame in joint i-1's (joint 0: in the arm base frame)
    axes: tuple[int, ...]  # 0, 1, 2 = x, y, z of each joint's own frame
    M_probe: FloatArray  # probe frame in the last joint's frame
    lower: FloatArray
    upper: FloatArray
    T_platform_arm: FloatArray  # arm base frame in the mobile platform's frame (identity for fixed robots)


def _probe_offset(probe: str) -> FloatArray:
    """``T_flange_probe`` as :func:`rus_gym.world.build.build_scene` mounts ``probe`` (F/T sensor + housing)."""
    shape = PROBE_SHAPES[check_choice("probe", probe, PROBE_SHAPES)]
    T = np.eye(4)
    T[2, 3] = FT_SENSOR_THICKNESS + shape.length
    return T


def _chain(robot: str, probe: str) -> _Chain:
    check_choice("robot", robot, _CAP_ROBOTS)
    spec = ROBOTS[robot]
    model = pin.buildModelFromXML(robot_urdf(robot))
    arm = [j for j in range(1, model.njoints) if model.names[j] not in _MOBILE_JOINTS]
    base = model.frames[model.getFrameId("base_link")]
    if model.parents[arm[0]] != base.parentJoint:
        raise ValueError(f"robot={robot!r}: the first arm joint does not hang from base_link")
    M_base = base.placement.homogeneous
    pl = [np.linalg.inv(M_base) @ model.jointPlacements[arm[0]].homogeneous]
    pl += [model.jointPlacements[j].homogeneous for j in arm[1:]]
    axes = tuple("XYZ".index(model.joints[j].shortname()[-1]) for j in arm)
    flange = model.frames[model.getFrameId(spec.flange)]
    if flange.parentJoint != arm[-1]:
        raise ValueError(f"robot={robot!r}: the flange is not on the last arm joint")
    M_probe = flange.placement.homogeneous @ _probe_offset(probe)
    iq = [model.joints[j].idx_q for j in arm]
    return _Chain(
        placements=np.array(pl),
        axes=axes,
        M_probe=M_probe,
        lower=np.asarray(model.lowerPositionLimit)[iq],
        upper=np.asarray(model.upperPositionLimit)[iq],
        T_platform_arm=M_base if spec.mobile else np.eye(4),
    )


@numba.njit(cache=True, inline="always")
def _mul4(A: FloatArray, B: FloatArray, out: FloatArray) -> None:
    for r in range(4):
        for c in range(4):
            out[r, c] = A[r, 0] * B[0, c] + A[r, 1] * B[1, c] + A[r, 2] * B[2, c] + A[r, 3] * B[3, c]


@numba.njit(cache=True)
def _abs_det(M: FloatArray) -> float:
    """|det M| by Gaussian elimination with partial pivoting (M is overwritten)."""
    n = M.shape[0]
    d = 1.0
    for c in range(n):
        piv = c
        for r in range(c + 1, n):
            if abs(M[r, c]) > abs(M[piv, c]):
                piv = r
        if M[piv, c] == 0.0:
            return 0.0
        if piv != c:
            for k in range(n):
                M[c, k], M[piv, k] = M[piv, k], M[c, k]
        d *= M[c, c]
        for r in range(c + 1, n):
            f = M[r, c] / M[c, c]
            for k in range(c, n):
                M[r, k] -= f * M[c, k]
    return abs(d)


@numba.njit(cache=True, inline="always")
def _fk_chain(placements: FloatArray, axes: NDArray[np.int64], M_probe: FloatArray, q: FloatArray, T: FloatArray,
           U: FloatArray, R: FloatArray, origins: FloatArray, zs: FloatArray, J: FloatArray) -> None:
    """Forward kinematics of one joint vector ``q``: the probe's transform into ``U`` and its geometric
    Jacobian (position of the probe origin, then rotation) into ``J``; ``T``, ``R``, ``origins``, ``zs`` are
    scratch."""
    nj = q.shape[0]
    T[:, :] = placements[0]
    for i in range(nj):
        if i:
            _mul4(T, placements[i], U)
            T[:, :] = U
        ax = axes[i]
        for r in range(3):
            origins[i, r] = T[r, 3]
            zs[i, r] = T[r, ax]
        c, s = np.cos(q[i]), np.sin(q[i])
        R[:, :] = 0.0
        R[3, 3] = 1.0
        R[ax, ax] = 1.0
        ii, jj = (ax + 1) % 3, (ax + 2) % 3
        R[ii, ii] = c
        R[jj, jj] = c
        R[ii, jj] = -s
        R[jj, ii] = s
        _mul4(T, R, U)
        T[:, :] = U
    _mul4(T, M_probe, U)
    for i in range(nj):
        revolute_column(J, i, zs[i, 0], zs[i, 1], zs[i, 2], U[0, 3] - origins[i, 0], U[1, 3] - origins[i, 1],
                        U[2, 3] - origins[i, 2])


@numba.njit(cache=True, inline="always")
def _gram(J: FloatArray, JJ: FloatArray) -> None:
    """``JJ = J Jᵀ`` (6 × 6) without allocating."""
    nj = J.shape[1]
    for r in range(6):
        for c2 in range(6):
            acc = 0.0
            for i in range(nj):
                acc += J[r, i] * J[c2, i]
            JJ[r, c2] = acc


@numba.njit(cache=True)
def _fk_kernel(
    placements: FloatArray, axes: NDArray[np.int64], M_probe: FloatArray, q: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    n, nj = q.shape
    p_out = np.empty((n, 3))
    a_out = np.empty((n, 3))
    w_out = np.empty(n)
    origins = np.empty((nj, 3))
    zs = np.empty((nj, 3))
    J = np.empty((6, nj))
    JJ = np.empty((6, 6))
    R = np.zeros((4, 4))
    T = np.empty((4, 4))
    U = np.empty((4, 4))
    for k in range(n):
        _fk_chain(placements, axes, M_probe, q[k], T, U, R, origins, zs, J)
        for r in range(3):
            p_out[k, r] = U[r, 3]
            a_out[k, r] = U[r, 2]
        _gram(J, JJ)
        w_out[k] = np.sqrt(_abs_det(JJ))
    return p_out, a_out, w_out


def _fk(chain: _Chain, q: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Probe position (N,3), beam direction = probe z (N,3) and Yoshikawa manipulability (N,) of the arm at
    joints q (N, n_joints), all in the arm's base frame."""
    return _fk_kernel(np.ascontiguousarray(chain.placements), np.array(chain.axes, dtype=np.int64),
                      np.ascontiguousarray(chain.M_probe), np.ascontiguousarray(q, dtype=np.float64))


# --------------------------------------------------------------------------------------------------------
# capability map
# --------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CapabilityMap:
    """Reachability and manipulability of the probe pose (position × beam direction, free roll) in the arm's
    base frame, on a 4-D table ``w[r, z, X, Y]`` (see the module docstring); ``w < 0`` marks unreachable cells.

    ``r`` bins start at 0 with step ``position_step``; ``z`` bins at ``z0``; ``(X, Y)`` is the beam direction
    ``a`` — seen in the frame turned to the position's azimuth — in Lambert's azimuthal equal-area projection
    centred on the downward beam, ``(X, Y) = √(2 / (1 − a_z)) (a_x, a_y)`` (the disk of radius 2 holds the
    whole sphere), on ``n_dir × n_dir`` square bins over [−2, 2]²: cells of equal solid angle that are regular
    around the vertical beam, where most probe poses on a supine body point (equal-``cos`` bands there
    make one cap of ≈ 20°). ``T_platform_arm`` is the arm base in the mobile platform's frame (the frame the
    base joints x, y, yaw move).
    """

    robot: str
    probe: str
    position_step: float
    z0: float
    w: NDArray[np.float32]
    n_samples: int
    T_platform_arm: FloatArray
    version: str = CAPABILITY_VERSION

    @property
    def shape(self) -> tuple[int, int, int, int]:
        s = self.w.shape
        return (int(s[0]), int(s[1]), int(s[2]), int(s[3]))

    @property
    def reach(self) -> float:
        """Largest probe distance from the base z axis with any reachable cell, m."""
        r_any = np.flatnonzero((self.w >= 0).any(axis=(1, 2, 3)))
        return float((r_any.max() + 1) * self.position_step) if r_any.size else 0.0

    def cells(self, points: ArrayLike, directions: ArrayLike) -> tuple[NDArray[np.intp], BoolArray]:
        """Flat table index of each (point, direction) pair (…×3 each, arm frame) and whether it is in range."""
        p = np.asarray(points, dtype=np.float64)
        a = np.asarray(directions, dtype=np.float64)
        nr, nz, nd, _ = self.shape
        r = np.hypot(p[..., 0], p[..., 1])
        phi = np.arctan2(p[..., 1], p[..., 0])
        c, s = np.cos(phi), np.sin(phi)
        ax = c * a[..., 0] + s * a[..., 1]
        ay = -s * a[..., 0] + c * a[..., 1]
        norm = np.maximum(np.sqrt(ax * ax + ay * ay + a[..., 2] ** 2), 1e-12)
        k = np.sqrt(2.0 / np.maximum(1.0 - a[..., 2] / norm, 1e-12)) / norm
        ix = np.clip(np.floor((k * ax + 2.0) * nd / 4.0).astype(np.intp), 0, nd - 1)
        iy = np.clip(np.floor((k * ay + 2.0) * nd / 4.0).astype(np.intp), 0, nd - 1)
        ir = np.floor(r / self.position_step).astype(np.intp)
        iz = np.floor((p[..., 2] - self.z0) / self.position_step).astype(np.intp)
        ok = (ir < nr) & (iz >= 0) & (iz < nz)
        idx = ((np.clip(ir, 0, nr - 1) * nz + np.clip(iz, 0, nz - 1)) * nd + ix) * nd + iy
        return idx, ok

    def lookup(self, points: ArrayLike, directions: ArrayLike) -> tuple[BoolArray, NDArray[np.float32]]:
        """``(reachable, w)`` of probe poses at ``points`` with beam ``directions`` (arm base frame, …×3).

        ``w`` is the best Yoshikawa manipulability the table holds for that cell, 0 where unreachable.
        """
        idx, ok = self.cells(points, directions)
        w = self.w.reshape(-1)[idx]
        reach = ok & (w >= 0)
        return reach, np.where(reach, w, np.float32(0.0))

    def save(self, path: str | Path) -> Path:
        meta = json.dumps({"robot": self.robot, "probe": self.probe, "position_step": self.position_step,
                           "z0": self.z0, "n_samples": self.n_samples, "version": self.version})
        return write_atomic(path, lambda p: np.savez(p, w=self.w, T_platform_arm=self.T_platform_arm,
                                                      meta=np.array(meta)))

    @classmethod
    def load(cls, path: str | Path) -> CapabilityMap:
        p = Path(path)
        try:
            with np.load(p, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                return cls(robot=meta["robot"], probe=meta["probe"], position_step=float(meta["position_step"]),
                           z0=float(meta["z0"]), w=z["w"].astype(np.float32), n_samples=int(meta["n_samples"]),
                           T_platform_arm=z["T_platform_arm"], version=str(meta["version"]))
        except (OSError, ValueError, KeyError, json.JSONDecodeError) as e:
            raise CorruptFileError(f"capability map {str(p)!r} cannot be read: {e}") from e


def capability_map(
    robot: str = "ur3_mobile",
    *,
    probe: str = "convex",
    n_samples: int = 1 << 23,
    position_step: float = 0.015,
    n_dir: int = 40,
    cache: bool | str | Path | None = True,
    seed: int = 0,
    refine_passes: int = 4,
) -> CapabilityMap:
    """The arm's capability map (see :class:`CapabilityMap`), built once and cached under the rus_gym cache
    directory (``<cache>/capability/``, keyed by :data:`CAPABILITY_VERSION` and the arguments).

    ``n_samples`` scrambled-Sobol configurations of shoulder lift, elbow, wrist 1 and wrist 2 within their
    joint limits (first joint at 0, wrist 3 irrelevant: it turns about the beam); ``position_step`` (m) is the
    (r, z) cell size; ``n_dir × n_dir`` direction bins (:class:`CapabilityMap`; 40 gives 5.7° cells at the
    vertical beam). ``cache``: ``True``
    (default directory), a directory, or ``False``/``None`` (no disk cache).
    """
    check_choice("robot", robot, _CAP_ROBOTS)
    check_range("n_samples", n_samples, 1024, 1 << 28)
    check_range("position_step", position_step, 0.002, 0.1, "m")
    check_range("n_dir", n_dir, 2, 256)
    key = (f"{robot}-{probe}-{CAPABILITY_VERSION}-n{int(n_samples)}-s{position_step:.4f}-d{n_dir}"
           f"-r{seed}-f{refine_passes}")
    path: Path | None = None
    if cache:
        root = cache_dir(None if cache is True else Path(cache))
        path = root / "capability" / f"{key}.npz"
        if path.exists():
            try:
                m = CapabilityMap.load(path)
                if m.version == CAPABILITY_VERSION:
                    return m
            except CorruptFileError:
                pass  # rebuilt and overwritten below
    chain = _chain(robot, probe)
    reach = float(sum(np.linalg.norm(P[:3, 3]) for P in chain.placements[1:]) + np.linalg.norm(chain.M_probe[:3, 3]))
    z_j1 = float(chain.placements[0][2, 3])
    z0 = z_j1 - reach
    nr = math.ceil(reach / position_step) + 1
    nz = math.ceil(2 * reach / position_step) + 1
    w = np.full(nr * nz * n_dir * n_dir, -1.0, dtype=np.float32)
    table = CapabilityMap(robot, probe, float(position_step), z0, w.reshape(nr, nz, n_dir, n_dir),
                          int(n_samples), chain.T_platform_arm)
    from scipy.stats import qmc

    # 1. forward-kinematics sampling: per cell the best manipulability and its configuration (turned about
    #    the first joint so that the probe lies at azimuth 0, the plane the cell centres are taken in)
    nj = len(chain.axes)
    seeds = np.zeros((w.size, nj), dtype=np.float32)
    sob = qmc.Sobol(d=4, scramble=True, seed=seed)
    lo = np.maximum(chain.lower[1:5], -np.pi)
    hi = np.minimum(chain.upper[1:5], np.pi)
    done = 0
    chunk = 1 << 18
    while done < n_samples:
        k = min(chunk, n_samples - done)
        u = sob.random(k)
        q = np.zeros((k, nj))
        q[:, 1:5] = lo + u * (hi - lo)
        p, a, wq = _fk(chain, q)
        q[:, 0] = -np.arctan2(p[:, 1], p[:, 0])
        idx, ok = table.cells(p, a)
        idx, wq, q = idx[ok], wq[ok].astype(np.float32), q[ok]
        order = np.lexsort((-wq, idx))
        idx, wq, q = idx[order], wq[order], q[order]
        first = np.ones(len(idx), dtype=bool)
        first[1:] = idx[1:] != idx[:-1]
        sel, wsel, qsel = idx[first], wq[first], q[first]
        better = wsel > w[sel]
        w[sel[better]] = wsel[better]
        seeds[sel[better]] = qsel[better]
        done += k
    # 2. cell-centre verdicts by IK (numba DLS, 1 mm / 0.01 rad) on the reachable set's boundary: boundary
    #    cells from their own sample's configuration, empty neighbours from a reachable neighbour's, repeated
    #    while the set grows — so a cell is reachable iff its centre is (not: iff some sample fell in it)
    shape4 = (nr, nz, n_dir, n_dir)
    checked = np.zeros(w.size, dtype=bool)
    # direction cells whose centre lies outside the projection's disk hold no direction
    xc = -2.0 + (np.arange(n_dir) + 0.5) * 4.0 / n_dir
    in_disk = np.broadcast_to((xc[:, None] ** 2 + xc[None, :] ** 2 <= 4.0)[None, None], shape4).reshape(-1)
    for _ in range(refine_passes):
        filled = (w >= 0).reshape(shape4)
        grow = _dilate4(filled)
        boundary = (filled & _dilate4(~filled)).reshape(-1) & ~checked
        frontier = (grow & ~filled).reshape(-1) & ~checked & in_disk
        if not boundary.any() and not frontier.any():
            break
        # frontier cells take the configuration of their best reachable neighbour
        fidx = np.flatnonzero(frontier)
        nb_best = np.full(len(fidx), -1, dtype=np.intp)
        nb_w = np.full(len(fidx), -1.0, dtype=np.float32)
        sub = np.unravel_index(fidx, shape4)
        for axis in range(4):
            for step in (-1, 1):
                nsub = list(sub)
                nsub[axis] = sub[axis] + step
                okn = (nsub[axis] >= 0) & (nsub[axis] < shape4[axis])
                nsub[axis] = np.clip(nsub[axis], 0, shape4[axis] - 1)
                nflat = np.ravel_multi_index(tuple(nsub), shape4)
                wn = np.where(okn, w[nflat], -1.0)
                upd = wn > nb_w
                nb_w[upd] = wn[upd]
                nb_best[upd] = nflat[upd]
        bidx = np.flatnonzero(boundary)
        todo = np.concatenate([bidx, fidx[nb_best >= 0]])
        q0 = np.concatenate([seeds[bidx], seeds[nb_best[nb_best >= 0]]]).astype(np.float64)
        cp, ca = _cell_centres(table, todo)
        q, ok_ik, w_ik = _ik_kernel(np.ascontiguousarray(chain.placements), np.array(chain.axes, dtype=np.int64),
                                    np.ascontiguousarray(chain.M_probe), cp, ca, q0,
                                    chain.lower, chain.upper, 40, 1e-3, 1e-2)
        w[todo] = np.where(ok_ik, w_ik, -1.0).astype(np.float32)
        seeds[todo[ok_ik]] = q[ok_ik]
        checked[todo] = True
    if path is not None:
        table.save(path)
    return table


def _cell_centres(table: CapabilityMap, flat: NDArray[np.intp]) -> tuple[FloatArray, FloatArray]:
    """Probe position (at azimuth 0) and beam direction of the centres of cells ``flat`` (C, 3) each."""
    _, _, nd, _ = table.shape
    ir, iz, ix, iy = np.unravel_index(flat, table.shape)
    r = (ir + 0.5) * table.position_step
    z = table.z0 + (iz + 0.5) * table.position_step
    X = -2.0 + (ix + 0.5) * 4.0 / nd
    Y = -2.0 + (iy + 0.5) * 4.0 / nd
    rho2 = np.minimum(X * X + Y * Y, 4.0)
    f = np.sqrt(1.0 - rho2 / 4.0)
    return (np.stack([r, np.zeros(len(r)), z], axis=1),
            np.stack([X * f, Y * f, rho2 / 2.0 - 1.0], axis=1))


def _dilate4(mask: BoolArray) -> BoolArray:
    """Dilation of a 4-D mask by its 8 face neighbours."""
    out = mask.copy()
    for axis in range(4):
        sl_a = [slice(None)] * 4
        sl_b = [slice(None)] * 4
        sl_a[axis], sl_b[axis] = slice(1, None), slice(None, -1)
        out[tuple(sl_a)] |= mask[tuple(sl_b)]
        out[tuple(sl_b)] |= mask[tuple(sl_a)]
    return out


@numba.njit(cache=True)
def _ik_kernel(
    placements: FloatArray, axes: NDArray[np.int64], M_probe: FloatArray, p_t: FloatArray, a_t: FloatArray,
    q0: FloatArray, lower: FloatArray, upper: FloatArray, max_iter: int, tol_p: float, tol_a: float,
) -> tuple[FloatArray, NDArray[np.bool_], FloatArray]:
    """Damped least-squares IK (the law of :func:`rus_gym.world.ik_dls`) of probe position + beam direction
    (5-D task, roll free) for each target; returns joints, convergence and Yoshikawa manipulability."""
    n, nj = q0.shape
    q_out = q0.copy()
    ok = np.zeros(n, dtype=np.bool_)
    w_out = np.zeros(n)
    origins = np.empty((nj, 3))
    zs = np.empty((nj, 3))
    J = np.empty((6, nj))
    JJ = np.empty((6, 6))
    R = np.zeros((4, 4))
    T = np.empty((4, 4))
    U = np.empty((4, 4))
    e = np.empty(6)
    for k in range(n):
        q = q_out[k]
        for it in range(max_iter + 1):
            _fk_chain(placements, axes, M_probe, q, T, U, R, origins, zs, J)
            ax0, ay0, az0 = U[0, 2], U[1, 2], U[2, 2]
            e[0] = p_t[k, 0] - U[0, 3]
            e[1] = p_t[k, 1] - U[1, 3]
            e[2] = p_t[k, 2] - U[2, 3]
            # direction error as a rotation vector: a × a_t (|·| = sin of the angle)
            e[3] = ay0 * a_t[k, 2] - az0 * a_t[k, 1]
            e[4] = az0 * a_t[k, 0] - ax0 * a_t[k, 2]
            e[5] = ax0 * a_t[k, 1] - ay0 * a_t[k, 0]
            dot = ax0 * a_t[k, 0] + ay0 * a_t[k, 1] + az0 * a_t[k, 2]
            ep = np.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2)
            ea = np.sqrt(e[3] ** 2 + e[4] ** 2 + e[5] ** 2)
            if ep < tol_p and ea < tol_a and dot > 0.0:
                ok[k] = True
                _gram(J, JJ)
                w_out[k] = np.sqrt(_abs_det(JJ))
                break
            if it == max_iter:
                break
            if dot <= 0.0:  # beam more than 90° off: push along any perpendicular axis
                e[3] += 0.5 * (ay0 if abs(ax0) < 0.9 else az0)
                e[4] += 0.5 * (-ax0 if abs(ax0) < 0.9 else 0.0)
            _gram(J, JJ)
            for r in range(6):
                JJ[r, r] += 1e-4
            y = np.linalg.solve(JJ, e)
            mx = 0.0
            dq = np.zeros(nj)
            for i in range(nj):
                acc = 0.0
                for r in range(6):
                    acc += J[r, i] * y[r]
                dq[i] = acc
                mx = max(mx, abs(acc))
            scale = 0.4 / mx if mx > 0.4 else 1.0
            for i in range(nj):
                q[i] = min(max(q[i] + scale * dq[i], lower[i]), upper[i])
    return q_out, ok, w_out


def ik_agreement(
    cmap: CapabilityMap,
    points: ArrayLike,
    directions: ArrayLike,
    *,
    n_seeds: int = 6,
    seed: int = 0,
) -> dict[str, float]:
    """Compare the map's reachability verdicts with per-pose DLS IK (:func:`rus_gym.world.ik_dls`, pinocchio)
    for probe poses at ``points`` with beams ``directions`` (arm base frame, N×3): the arm's joints from
    ``n_seeds`` starts (home and random), tolerance 1 mm / 0.6°. Returns the fraction of equal verdicts and
    the counts of each disagreement."""
    from rus_gym.world.controllers import ik_dls
    from rus_gym.world.kinematics import RobotKinematics

    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    a = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    spec = ROBOTS[cmap.robot]
    kin = RobotKinematics(cmap.robot, T_flange_probe=_probe_offset(cmap.probe))
    nb = 3 if spec.mobile else 0
    q_home = np.array(spec.q_home)
    q_home[:nb] = 0.0
    active = np.ones(kin.nq, dtype=bool)
    active[:nb] = False
    T_root_arm = kin.fk(q_home, "base_link")
    rng = np.random.default_rng(seed)
    verdict_map, _ = cmap.lookup(p, a)
    verdict_ik = np.zeros(len(p), dtype=bool)
    for k in range(len(p)):
        z = a[k] / np.linalg.norm(a[k])
        x = np.cross([0.0, 1.0, 0.0], z) if abs(z[1]) < 0.9 else np.cross([1.0, 0.0, 0.0], z)
        x /= np.linalg.norm(x)
        T = np.eye(4)
        T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
        T[:3, 3] = p[k]
        Tw = T_root_arm @ T
        for s in range(n_seeds):
            q0 = q_home.copy()
            if s:
                q0[nb:] = rng.uniform(-np.pi, np.pi, kin.nq - nb)
            r = ik_dls(kin, Tw, q0, max_iter=150, tol_position=1e-3, tol_rotation=1e-2, active=active)
            if r.converged:
                verdict_ik[k] = True
                break
    same = verdict_map == verdict_ik
    return {"agreement": float(same.mean()), "n": float(len(p)),
            "map_only": float((verdict_map & ~verdict_ik).sum()),
            "ik_only": float((~verdict_map & verdict_ik).sum()),
            "reachable_ik": float(verdict_ik.mean())}


# --------------------------------------------------------------------------------------------------------
# skin, windows
# --------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class UsWindow:
    """The US window of the convex abdominal probe (module docstring): face radius, imaging depth, sector."""

    radius: float = 0.05
    depth: float = 0.15
    sector: float = float(np.deg2rad(60.0))

    @classmethod
    def convex(cls) -> UsWindow:
        from rus_gym.ultrasound.probes import convex_probe

        g = convex_probe()
        return cls(radius=float(g.radius), depth=float(g.depth), sector=float(g.sector))


def skin_samples(
    surface: ArrayLike, spacing: float = 0.01, *, min_height: float = 0.005
) -> tuple[FloatArray, FloatArray]:
    """Skin points thinned on a ``spacing`` voxel grid and their outward (upward-turned) unit normals.

    ``surface``: N×3 skin points with z up (atlas or body frame; the couch at z = 0, points below
    ``min_height`` are dropped as couch).
    """
    pts = np.asarray(surface, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"surface must be an N×3 array of skin points, got shape {pts.shape}")
    check_range("spacing", spacing, 1e-3, 0.2, "m")
    pts = pts[pts[:, 2] > min_height]
    if len(pts) < 10:
        raise DegenerateInputError(f"surface has {len(pts)} points above the couch; allowed: at least 10")
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(30))
    pc.orient_normals_to_align_with_direction(np.array([0.0, 0.0, 1.0]))
    down = pc.voxel_down_sample(spacing)
    n = np.asarray(down.normals, dtype=np.float64)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return np.asarray(down.points, dtype=np.float64), n


@dataclass(frozen=True)
class SkinHeight:
    """The body's upper surface as a height field over the couch (max skin height per ``cell``; 0 = no body):
    what a ray from the probe must stay under to stay in tissue."""

    x0: float
    y0: float
    cell: float
    z: FloatArray

    @classmethod
    def of(cls, surface: ArrayLike, cell: float = 0.008) -> SkinHeight:
        p = np.asarray(surface, dtype=np.float64)
        lo = p[:, :2].min(axis=0) - cell
        ij = np.floor((p[:, :2] - lo) / cell).astype(np.intp)
        z = np.zeros(tuple(int(v) for v in ij.max(axis=0) + 2))
        np.maximum.at(z, (ij[:, 0], ij[:, 1]), p[:, 2])
        return cls(float(lo[0]), float(lo[1]), float(cell), z)

    def height(self, x: ArrayLike, y: ArrayLike) -> FloatArray:
        i = np.floor((np.asarray(x) - self.x0) / self.cell).astype(np.intp)
        j = np.floor((np.asarray(y) - self.y0) / self.cell).astype(np.intp)
        ok = (i >= 0) & (i < self.z.shape[0]) & (j >= 0) & (j < self.z.shape[1])
        return np.where(ok, self.z[np.clip(i, 0, self.z.shape[0] - 1), np.clip(j, 0, self.z.shape[1] - 1)], 0.0)


def window_membership(
    skin: ArrayLike,
    normals: ArrayLike,
    targets: ArrayLike,
    window: UsWindow | None = None,
    *,
    surface: SkinHeight | None = None,
    tolerance: float = 0.005,
    n_ray_samples: int = 16,
) -> BoolArray:
    """``V[s, t]``: target point ``t`` lies in the US window of skin point ``s`` (S×T, module docstring).

    With ``surface`` the sound must also reach ``t`` through tissue: ``n_ray_samples`` points of the segment
    from ``s`` to ``t`` lie under the skin height field (+ ``tolerance``) — a window does not cross the air
    between the thighs or outside the flanks.
    """
    win = UsWindow.convex() if window is None else window
    s = np.asarray(skin, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    t = np.asarray(targets, dtype=np.float64)
    apex = s + win.radius * n
    cos_half = math.cos(win.sector / 2)
    out = np.zeros((len(s), len(t)), dtype=bool)
    step = max(1, int(2e7 // max(1, len(t) * 3)))
    for i in range(0, len(s), step):
        v = t[None, :, :] - apex[i : i + step, None, :]
        rho = np.linalg.norm(v, axis=2)
        along = -(v * n[i : i + step, None, :]).sum(axis=2)
        out[i : i + step] = (rho >= win.radius) & (rho <= win.radius + win.depth) & (along >= cos_half * rho)
    if surface is not None and out.any():
        si, ti = np.nonzero(out)
        keep = np.ones(len(si), dtype=bool)
        for f in (np.arange(n_ray_samples) + 1.0) / (n_ray_samples + 1.0):
            q = s[si] + f * (t[ti] - s[si])
            keep &= q[:, 2] <= surface.height(q[:, 0], q[:, 1]) + tolerance
        out[si[~keep], ti[~keep]] = False
    return out


# --------------------------------------------------------------------------------------------------------
# CSA
# --------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CsaResult:
    """Outcome of :func:`csa` (module docstring). Per-pose arrays are over ``base_poses`` (K = nx·ny·nθ, in
    ``meshgrid(xs, ys, thetas, indexing="ij")`` order, so ``a.reshape(grid_shape)`` gives the floor grid).

    ``base_poses``: (K, 3) platform poses ``[x, y, θ]`` in the atlas frame (m, m, rad); ``feasible``: the
    platform keeps clear of the couch; ``coverage``: ``C_i(b)`` in [0, 1]; ``valid``: ``C_i ≥ γ max C_i``;
    ``component``: the largest connected component of ``valid``; ``manipulability``: ``M(b)``;
    ``robustness``: ``R_i(b)`` (m, 0 outside the component); ``scores``: ``w_m M̂ + w_r R̂`` (−inf outside the
    component); ``b_star``: the pick and ``score`` its score.
    """

    target: str
    base_poses: FloatArray
    grid_shape: tuple[int, int, int]
    xs: FloatArray
    ys: FloatArray
    thetas: FloatArray
    feasible: BoolArray
    coverage: FloatArray
    valid: BoolArray
    component: BoolArray
    manipulability: FloatArray
    robustness: FloatArray
    scores: FloatArray
    b_star: FloatArray
    score: float
    gamma: float
    w_m: float
    w_r: float
    roi: FloatArray  # (S_roi, 3) skin points of the scanning area, atlas frame
    roi_normals: FloatArray  # (S_roi, 3) their outward unit normals
    seconds: float = 0.0
    info: dict[str, float] = field(default_factory=dict)

    @property
    def b_star_index(self) -> int:
        return int(np.argmax(self.scores))

    def floor_map(self) -> FloatArray:
        """``max_θ C_i(x, y, θ)`` as an (nx, ny) array (the paper's Fig. 4 heat map)."""
        return self.coverage.reshape(self.grid_shape).max(axis=2)


def _rect_overlap(centres: FloatArray, yaw: FloatArray, half: tuple[float, float],
                  lo: FloatArray, hi: FloatArray) -> BoolArray:
    """Separating-axis test: do the rotated rectangles (centre, yaw, half extents) overlap the axis-aligned
    box [lo, hi] (xy)?"""
    c, s = np.cos(yaw), np.sin(yaw)
    hx, hy = half
    # box axes
    ex = np.abs(c) * hx + np.abs(s) * hy
    ey = np.abs(s) * hx + np.abs(c) * hy
    bc = (lo + hi) / 2
    bh = (hi - lo) / 2
    d = centres - bc
    sep = (np.abs(d[:, 0]) > ex + bh[0]) | (np.abs(d[:, 1]) > ey + bh[1])
    # rectangle axes
    for ux, uy, h in ((c, s, hx), (-s, c, hy)):
        proj_box = np.abs(ux) * bh[0] + np.abs(uy) * bh[1]
        dist = np.abs(d[:, 0] * ux + d[:, 1] * uy)
        sep |= dist > proj_box + h
    return ~sep


def _largest_component(valid: BoolArray) -> BoolArray:
    """Largest 6-connected component of a (nx, ny, nθ) mask, θ periodic."""
    lab, n = ndimage.label(valid, structure=ndimage.generate_binary_structure(3, 1))
    if n == 0:
        return np.zeros_like(valid)
    parent = np.arange(n + 1)

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = int(parent[i])
        return i

    if valid.shape[2] > 2:
        a, b = lab[:, :, 0], lab[:, :, -1]
        for i, j in set(zip(a[(a > 0) & (b > 0)].tolist(), b[(a > 0) & (b > 0)].tolist())):
            ri, rj = find(i), find(j)
            if ri != rj:
                parent[max(ri, rj)] = min(ri, rj)
    roots = np.array([find(i) for i in range(n + 1)])
    merged = roots[lab]
    counts = np.bincount(merged[valid], minlength=n + 1)
    return merged == int(np.argmax(counts)) if counts.any() else np.zeros_like(valid)


def _robustness(component: BoolArray, grid: float) -> FloatArray:
    """Per heading slice: floor distance (m) from each component cell to the component's boundary layer."""
    out = np.zeros(component.shape)
    for k in range(component.shape[2]):
        sl = np.pad(component[:, :, k], 1, constant_values=False)
        if not sl.any():
            continue
        d = ndimage.distance_transform_edt(sl)[1:-1, 1:-1]
        out[:, :, k] = np.where(component[:, :, k], (d - 1.0) * grid, 0.0)
    return out


def _couch_box(surface: FloatArray) -> tuple[FloatArray, FloatArray]:
    lo = surface[:, :2].min(axis=0) - 0.05
    hi = surface[:, :2].max(axis=0) + 0.05
    c = (lo + hi) / 2
    half = np.maximum((hi - lo) / 2, [0.32, 1.0])
    return c - half, c + half


def csa(
    atlas: Atlas,
    target: str,
    *,
    robot: str = "ur3_mobile",
    grid: float = 0.05,
    n_orientations: int = 8,
    gamma: float = 0.95,
    w_m: float = 0.5,
    w_r: float = 0.5,
    skin_spacing: float = 0.01,
    max_target_points: int = 2000,
    window: UsWindow | None = None,
    margin: float = 1.0,
    couch_clearance: float = 0.03,
    couch_height: float = COUCH_HEIGHT,
    cmap: CapabilityMap | None = None,
) -> CsaResult:
    """The CSA of ``target`` on ``atlas`` (module docstring); ``cmap`` defaults to :func:`capability_map`."""
    t0 = time.perf_counter()
    check_choice("target", target, atlas.organs)
    check_range("grid", grid, 0.005, 0.5, "m")
    check_range("n_orientations", n_orientations, 1, 72)
    check_range("gamma", gamma, 1e-6, 1.0)
    check_range("w_m", w_m, 0.0, 1e6)
    check_range("w_r", w_r, 0.0, 1e6)
    if not ROBOTS[check_choice("robot", robot, ROBOTS)].mobile:
        raise ValueError(f"robot={robot!r} has no mobile base; allowed: 'ur3_mobile'")
    cm = capability_map(robot) if cmap is None else cmap
    if cm.robot != robot:
        raise ValueError(f"cmap is the capability map of robot {cm.robot!r}; allowed: a map of robot={robot!r}")
    win = UsWindow.convex() if window is None else window
    tgt = np.asarray(atlas.organs[target], dtype=np.float64)
    if len(tgt) == 0:
        raise DegenerateInputError(f"target={target!r} has no points in the atlas")
    if len(tgt) > max_target_points:
        tgt = tgt[np.linspace(0, len(tgt) - 1, max_target_points).round().astype(int)]
    skin, normals = skin_samples(atlas.surface, skin_spacing)
    # candidate windows: skin points within the window's reach of the target's bounding sphere
    centre = tgt.mean(axis=0)
    rad = float(np.linalg.norm(tgt - centre, axis=1).max())
    near = np.linalg.norm(skin - centre, axis=1) <= rad + win.radius + win.depth
    V = window_membership(skin[near], normals[near], tgt, win, surface=SkinHeight.of(atlas.surface))
    roi_rows = V.any(axis=1)
    if not roi_rows.any():
        raise DegenerateInputError(
            f"target={target!r}: no skin point's US window (depth {win.depth} m) reaches the target")
    roi, roi_n, V = skin[near][roi_rows], normals[near][roi_rows], V[roi_rows]

    # floor grid
    xy_lo = atlas.surface[:, :2].min(axis=0) - margin
    xy_hi = atlas.surface[:, :2].max(axis=0) + margin
    xs = np.arange(xy_lo[0], xy_hi[0] + 1e-9, grid)
    ys = np.arange(xy_lo[1], xy_hi[1] + 1e-9, grid)
    thetas = 2 * np.pi * np.arange(n_orientations) / n_orientations
    X, Y, TH = np.meshgrid(xs, ys, thetas, indexing="ij")
    poses = np.stack([X.ravel(), Y.ravel(), TH.ravel()], axis=1)
    shape = (len(xs), len(ys), len(thetas))
    clo, chi = _couch_box(atlas.surface)
    feasible = ~_rect_overlap(poses[:, :2], poses[:, 2], (BASE_HALF_EXTENTS[0] + couch_clearance,
                                                         BASE_HALF_EXTENTS[1] + couch_clearance), clo, chi)
    # arm base of every pose, in the atlas frame (the platform frame sits on the floor, z = −couch height)
    Tpa = cm.T_platform_arm
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    arm_xy = poses[:, :2] + np.stack([c * Tpa[0, 3] - s * Tpa[1, 3], s * Tpa[0, 3] + c * Tpa[1, 3]], axis=1)
    arm_z = Tpa[2, 3] - couch_height
    d_roi = np.min(np.linalg.norm(arm_xy[:, None, :] - roi[None, ::max(1, len(roi) // 200), :2], axis=2), axis=1)
    cand = np.flatnonzero(feasible & (d_roi <= cm.reach + 0.05))
    K = len(poses)
    coverage = np.zeros(K)
    manip = np.zeros(K)
    Vf = V.astype(np.float32)
    a_beam = -roi_n
    yaw_arm = np.arctan2(Tpa[1, 0], Tpa[0, 0])
    chunk = max(1, int(4e6 // max(1, len(roi))))
    for i in range(0, len(cand), chunk):
        ks = cand[i : i + chunk]
        yaw = poses[ks, 2] + yaw_arm
        cy, sy = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        dx = roi[None, :, 0] - arm_xy[ks, 0, None]
        dy = roi[None, :, 1] - arm_xy[ks, 1, None]
        p_arm = np.stack([cy * dx + sy * dy, -sy * dx + cy * dy,
                          np.broadcast_to(roi[None, :, 2] - arm_z, dx.shape)], axis=-1)
        a_arm = np.stack([cy * a_beam[None, :, 0] + sy * a_beam[None, :, 1],
                          -sy * a_beam[None, :, 0] + cy * a_beam[None, :, 1],
                          np.broadcast_to(a_beam[None, :, 2], dx.shape)], axis=-1)
        reach, w = cm.lookup(p_arm, a_arm)
        coverage[ks] = ((reach.astype(np.float32) @ Vf) > 0).mean(axis=1)
        manip[ks] = w.mean(axis=1)
    cmax = float(coverage.max())
    if cmax <= 0:
        raise DegenerateInputError(f"target={target!r}: no base pose on the grid reaches any US window")
    valid = coverage >= gamma * cmax
    comp = _largest_component(valid.reshape(shape)).reshape(-1)
    rob = _robustness(comp.reshape(shape), grid).reshape(-1)
    m_hat = manip / max(float(manip[comp].max()), 1e-12)
    r_max = float(rob[comp].max())
    r_hat = rob / r_max if r_max > 0 else np.zeros(K)
    scores = np.where(comp, w_m * m_hat + w_r * r_hat, -np.inf)
    best = int(np.argmax(scores))
    return CsaResult(
        target=target, base_poses=poses, grid_shape=shape, xs=xs, ys=ys, thetas=thetas, feasible=feasible,
        coverage=coverage, valid=valid, component=comp, manipulability=manip, robustness=rob, scores=scores,
        b_star=poses[best].copy(), score=float(scores[best]), gamma=float(gamma), w_m=float(w_m), w_r=float(w_r),
        roi=roi, roi_normals=roi_n, seconds=time.perf_counter() - t0,
        info={"max_coverage": cmax, "candidates": float(len(cand)), "roi_points": float(len(roi)),
              "target_points": float(len(tgt))},
    )


class _HasTransform(Protocol):
    @property
    def T_world_atlas(self) -> FloatArray: ...


def base_pose_in_world(b_star: ArrayLike, registration: _HasTransform) -> tuple[float, float, float]:
    """``world b* = T_world_atlas · atlas b*`` (§II-C-2) as a floor pose ``(x, y, yaw)`` in the world (m, m,
    rad, yaw about the world z): the position is the atlas point ``(x, y, 0)`` mapped and dropped to the
    floor, the heading the mapped direction ``(cos θ, sin θ, 0)``. ``registration``: anything with a
    ``T_world_atlas`` (:class:`rus_gym.pipeline.moruss.AtlasRegistration`). The scene's base joints move in
    the frame of the body on the floor; with the default ``T_world_body`` (no rotation) that is the world's
    x, y, yaw."""
    b = np.asarray(b_star, dtype=np.float64)
    if b.shape != (3,) or not np.all(np.isfinite(b)):
        raise ValueError(f"b_star must be 3 finite numbers [x, y, theta], got {b.tolist()}")
    T = registration.T_world_atlas
    p = T[:3, :3] @ np.array([b[0], b[1], 0.0]) + T[:3, 3]
    d = T[:3, :3] @ np.array([np.cos(b[2]), np.sin(b[2]), 0.0])
    return float(p[0]), float(p[1]), float(np.arctan2(d[1], d[0]))


# --------------------------------------------------------------------------------------------------------
# look-up table
# --------------------------------------------------------------------------------------------------------


def csa_lut(atlas: Atlas, targets: list[str] | tuple[str, ...] | None = None, **kwargs: Any) -> dict[str, FloatArray]:
    """``{target: b_i*}`` by :func:`csa` for each target (default: every structure of the atlas); store it
    with the atlas by :meth:`rus_gym.anatomy.atlas.Atlas.with_lut`."""
    names = list(atlas.organs) if targets is None else list(targets)
    for t in names:
        check_choice("targets", t, atlas.organs)
    return {t: csa(atlas, t, **kwargs).b_star for t in names}


def save_lut(path: str | Path, lut: dict[str, ArrayLike], *, meta: dict[str, Any] | None = None) -> Path:
    """Write a base-pose LUT as JSON: ``{"format", "version", "frame": "atlas", "units", "targets": {name:
    [x, y, theta]}, "meta"}`` (m, m, rad)."""
    targets: dict[str, list[float]] = {}
    for k, v in lut.items():
        b = np.asarray(v, dtype=np.float64)
        if b.shape != (3,) or not np.all(np.isfinite(b)):
            raise ValueError(f"lut[{k!r}]={np.asarray(v).tolist()}; allowed: 3 finite numbers [x, y, theta]")
        targets[str(k)] = [float(x) for x in b]
    doc = {"format": LUT_FORMAT, "version": LUT_VERSION, "frame": "atlas",
           "units": {"x": "m", "y": "m", "theta": "rad"}, "targets": targets, "meta": meta or {}}
    return write_atomic(path, json.dumps(doc, indent=1))


def load_lut(path: str | Path) -> dict[str, FloatArray]:
    """Read a LUT written by :func:`save_lut`; :class:`CorruptFileError` naming the problem otherwise."""
    from rus_gym.files import read_json

    p = Path(path)
    doc = read_json(p, "LUT file")
    if not isinstance(doc, dict) or doc.get("format") != LUT_FORMAT:
        raise CorruptFileError(f"LUT file {str(p)!r} is not a {LUT_FORMAT} file (no matching 'format' key)")
    if doc.get("version") != LUT_VERSION:
        raise CorruptFileError(f"LUT file {str(p)!r} has version {doc.get('version')!r}; allowed: {LUT_VERSION}")
    targets = doc.get("targets")
    if not isinstance(targets, dict):
        raise CorruptFileError(f"LUT file {str(p)!r} has no 'targets' object")
    out: dict[str, FloatArray] = {}
    for k, v in targets.items():
        try:
            b = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise CorruptFileError(f"LUT file {str(p)!r}: target {k!r} is {v!r}, not [x, y, theta]") from e
        if b.shape != (3,) or not np.all(np.isfinite(b)):
            raise CorruptFileError(f"LUT file {str(p)!r}: target {k!r} is {v!r}; allowed: 3 finite numbers")
        out[str(k)] = b
    return out


def arm_frame_windows(
    result: CsaResult, pose_index: ArrayLike, roi_index: ArrayLike, cmap: CapabilityMap,
    couch_height: float = COUCH_HEIGHT, roi_normals: ArrayLike | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Probe positions and beam directions (arm base frame) of ROI windows ``roi_index`` seen from base poses
    ``pose_index`` of ``result`` — the pairs :func:`csa` looks up, for checks against IK."""
    ks = np.asarray(pose_index, dtype=np.intp)
    js = np.asarray(roi_index, dtype=np.intp)
    n = result.roi_normals if roi_normals is None else np.asarray(roi_normals, dtype=np.float64)
    # the atlas frame has the couch top at z = 0: the platform's floor lies couch_height below it
    return _arm_frame(result.base_poses[ks], result.roi[js], -n[js], cmap.T_platform_arm, -couch_height)


def _arm_frame(poses: FloatArray, points: FloatArray, beams: FloatArray, T_platform_arm: FloatArray,
               floor_z: float) -> tuple[FloatArray, FloatArray]:
    """Probe positions and beam directions (N×3 each) in the arm's base frame, for platforms at floor poses
    ``poses`` (N×3 or 1×3: x, y, yaw) on the floor at height ``floor_z`` of the points' frame."""
    Tpa = T_platform_arm
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    arm = np.stack([poses[:, 0] + c * Tpa[0, 3] - s * Tpa[1, 3], poses[:, 1] + s * Tpa[0, 3] + c * Tpa[1, 3],
                    np.full(len(poses), floor_z + Tpa[2, 3])], axis=1)
    yaw = poses[:, 2] + np.arctan2(Tpa[1, 0], Tpa[0, 0])
    cy, sy = np.cos(yaw), np.sin(yaw)
    d = points - arm
    a = beams
    p_arm = np.stack([cy * d[:, 0] + sy * d[:, 1], -sy * d[:, 0] + cy * d[:, 1], d[:, 2]], axis=1)
    a_arm = np.stack([cy * a[:, 0] + sy * a[:, 1], -sy * a[:, 0] + cy * a[:, 1], a[:, 2]], axis=1)
    return p_arm, a_arm


def reachable_from_base(
    cmap: CapabilityMap, base_pose: ArrayLike, points: ArrayLike, beams: ArrayLike, *, floor_z: float = 0.0,
) -> tuple[BoolArray, NDArray[np.float32]]:
    """``(reachable, w)`` of probe poses at world ``points`` with beam ``beams`` (N×3 each) for the platform at
    world floor pose ``base_pose = (x, y, yaw)`` on the floor at height ``floor_z`` — the look-up :func:`csa`
    makes per base pose (:meth:`CapabilityMap.lookup` in the arm's base frame, ``cmap.T_platform_arm`` above
    the platform), for one base in the world frame of :mod:`rus_gym.world` (the floor at z = 0, the couch top
    at :data:`rus_gym.world.COUCH_HEIGHT`)."""
    b = np.asarray(base_pose, dtype=np.float64)
    if b.shape != (3,) or not np.all(np.isfinite(b)):
        raise ValueError(f"base_pose must be 3 finite numbers [x, y, yaw], got {np.asarray(base_pose).tolist()}")
    p = np.asarray(points, dtype=np.float64)
    a = np.asarray(beams, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or a.shape != p.shape:
        raise ValueError(f"points and beams must be N×3 arrays of one shape, got {p.shape} and {a.shape}")
    p_arm, a_arm = _arm_frame(b[None], p, a, cmap.T_platform_arm, floor_z)
    return cmap.lookup(p_arm, a_arm)


def reachable_coverage(
    cmap: CapabilityMap,
    base_pose: ArrayLike,
    skin: ArrayLike,
    normals: ArrayLike,
    target: ArrayLike,
    *,
    window: UsWindow | None = None,
    floor_z: float = 0.0,
    max_target_points: int = 2000,
    surface: ArrayLike | None = None,
) -> float:
    """MORUSS's reachable target coverage ``C_i(b)`` at one base pose, on any body: the fraction of the
    ``target`` points inside the union of the US windows (:func:`window_membership`, through tissue) of the
    ``skin`` points whose orthogonal probe pose the arm reaches from world floor pose ``base_pose`` (x, y, yaw;
    :func:`reachable_from_base`). All points are world (z up, the floor at ``floor_z``); ``normals`` point out
    of the body; ``surface`` is the body's skin cloud for the through-tissue test (default: ``skin``). This is
    :func:`csa`'s coverage for one base — what the paper's Table 3 reports per subject for
    the fixed bases and b* (the CSA itself runs on the atlas, this on the subject).

    Raises:
        ValueError: arrays of the wrong shape; DegenerateInputError: no target or skin points.
    """
    s = np.asarray(skin, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    t = np.asarray(target, dtype=np.float64)
    for name, a in (("skin", s), ("normals", n), ("target", t)):
        if a.ndim != 2 or a.shape[1] != 3 or not np.all(np.isfinite(a)):
            raise ValueError(f"{name} must be a finite N×3 array of world points, got shape {a.shape}")
    if n.shape != s.shape:
        raise ValueError(f"normals must have the shape of skin {s.shape}, got {n.shape}")
    if len(t) == 0 or len(s) == 0:
        raise DegenerateInputError(f"reachable_coverage needs target and skin points, got {len(t)} and {len(s)}")
    check_range("max_target_points", max_target_points, 1, 10**7)
    win = UsWindow.convex() if window is None else window
    if len(t) > max_target_points:
        t = t[np.linspace(0, len(t) - 1, max_target_points).round().astype(int)]
    centre = t.mean(axis=0)
    rad = float(np.linalg.norm(t - centre, axis=1).max())
    near = np.linalg.norm(s - centre, axis=1) <= rad + win.radius + win.depth
    if not near.any():
        return 0.0
    body = SkinHeight.of(s if surface is None else np.asarray(surface, dtype=np.float64))
    V = window_membership(s[near], n[near], t, win, surface=body)
    rows = V.any(axis=1)
    if not rows.any():
        return 0.0
    reach, _ = reachable_from_base(cmap, base_pose, s[near][rows], -n[near][rows], floor_z=floor_z)
    return float(V[rows][reach].any(axis=0).mean())
