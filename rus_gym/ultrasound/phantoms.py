"""Small synthetic label volumes for the simulator's fidelity tests, benchmarks and demos.

Each builder returns a :class:`~rus_gym.anatomy.volume.LabelVolume` in the body frame whose top surface
is at ``z = 0`` (the probe looks down, −z) and which extends ``depth`` below it; x is the array direction of
a probe posed with :func:`looking_down`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from rus_gym.anatomy.tissues import label
from rus_gym.anatomy.volume import LabelVolume
from rus_gym.geometry import rotx, transform

__all__ = ["block", "bone_plate", "cyst_phantom", "looking_down", "point_target", "rib_phantom"]


def looking_down(x: float = 0.0, y: float = 0.0, z: float = 0.0, tilt: float = 0.0) -> NDArray[np.float64]:
    """``T_body_probe`` of a probe at (x, y, z) whose beam points down (−z body) with the array along +x body,
    tilted by ``tilt`` rad about the elevation axis (in-plane, positive turns the beam towards +x)."""
    from rus_gym.geometry import roty

    R = rotx(np.pi) @ roty(tilt)
    return transform(R, (x, y, z))


def _grid(
    width: float, length: float, depth: float, spacing: float
) -> tuple[NDArray[np.uint8], NDArray[np.float64]]:
    n = np.maximum(np.rint(np.array([width, length, depth]) / spacing).astype(int), 1) + 1
    origin = np.array([-width / 2, -length / 2, -depth])
    return np.zeros(tuple(n), np.uint8), origin


def _coords(
    lab: NDArray[np.uint8], origin: NDArray[np.float64], spacing: float
) -> tuple[NDArray[np.float64], ...]:
    ax = [origin[i] + np.arange(lab.shape[i]) * spacing for i in range(3)]
    return tuple(np.meshgrid(*ax, indexing="ij"))


def block(
    tissue: str = "liver",
    width: float = 0.08,
    length: float = 0.01,
    depth: float = 0.08,
    spacing: float = 5e-4,
) -> LabelVolume:
    """A homogeneous block of ``tissue`` (top face at z = 0)."""
    lab, org = _grid(width, length, depth, spacing)
    lab[:] = label(tissue)
    return LabelVolume(lab, np.full(3, spacing), org, name=f"block:{tissue}")


def bone_plate(
    tissue: str = "soft_tissue",
    plate_depth: float = 0.02,
    thickness: float = 0.01,
    x_min: float = 0.0,
    width: float = 0.08,
    length: float = 0.01,
    depth: float = 0.08,
    spacing: float = 5e-4,
) -> LabelVolume:
    """``tissue`` with a horizontal bone plate ``thickness`` thick at ``plate_depth`` for x ≥ ``x_min``."""
    lab, org = _grid(width, length, depth, spacing)
    lab[:] = label(tissue)
    x, _, z = _coords(lab, org, spacing)
    lab[(x >= x_min) & (z <= -plate_depth) & (z > -plate_depth - thickness)] = label("bone")
    return LabelVolume(lab, np.full(3, spacing), org, name="bone_plate")


def point_target(
    target_depth: float = 0.02,
    background: str = "water",
    target: str = "bone",
    width: float = 0.04,
    length: float = 0.004,
    depth: float = 0.04,
    spacing: float = 5e-5,
) -> LabelVolume:
    """A single-voxel reflector of ``target`` at (0, 0, −target_depth) in a non-scattering ``background``."""
    lab, org = _grid(width, length, depth, spacing)
    lab[:] = label(background)
    idx = np.rint((np.array([0.0, 0.0, -target_depth]) - org) / spacing).astype(int)
    lab[tuple(idx)] = label(target)
    return LabelVolume(lab, np.full(3, spacing), org, name="point_target")


def cyst_phantom(
    radius: float = 0.005,
    cyst_depth: float = 0.03,
    background: str = "liver",
    width: float = 0.05,
    length: float = 0.004,
    depth: float = 0.06,
    spacing: float = 2.5e-4,
) -> LabelVolume:
    """An anechoic cylindrical cyst (axis along y) of ``radius`` at depth ``cyst_depth`` in ``background``."""
    lab, org = _grid(width, length, depth, spacing)
    lab[:] = label(background)
    x, _, z = _coords(lab, org, spacing)
    lab[x**2 + (z + cyst_depth) ** 2 <= radius**2] = label("cyst")
    return LabelVolume(lab, np.full(3, spacing), org, name="cyst_phantom")


def rib_phantom(
    rib_x: float = 0.03,
    rib_depth: float = 0.015,
    rib_radius: float = 0.006,
    heart_depth: float = 0.09,
    heart_radius: float = 0.035,
    width: float = 0.3,
    length: float = 0.01,
    depth: float = 0.2,
    spacing: float = 1e-3,
) -> LabelVolume:
    """Skin, fat and muscle over soft tissue with a myocardium/blood 'heart' below and one rib (a bone
    cylinder along y) at lateral position ``rib_x``: the cardiac window of Tang et al. in miniature."""
    lab, org = _grid(width, length, depth, spacing)
    x, _, z = _coords(lab, org, spacing)
    lab[:] = label("soft_tissue")
    lab[z > -0.012] = label("muscle")
    lab[z > -0.006] = label("fat")
    lab[z > -0.002] = label("skin")
    rh = np.hypot(x, z + heart_depth)
    lab[rh <= heart_radius] = label("myocardium")
    lab[rh <= heart_radius * 0.6] = label("blood")
    lab[np.hypot(x - rib_x, z + rib_depth) <= rib_radius] = label("bone")
    return LabelVolume(lab, np.full(3, spacing), org, name="rib_phantom")
