"""Helpers of the world tests: a synthetic torso heightmap and cached scenes.

Imported by this unique name rather than kept in a conftest, which other areas' conftest modules could shadow.
"""

from __future__ import annotations

import functools

import numpy as np

from rus_gym.anatomy.volume import HeightMap


def torso_heightmap(dx: float = 0.005) -> HeightMap:
    """Half-superellipsoid torso on the couch: 0.34 m wide, 0.7 m long, 0.2 m high, sternal notch at y = 0."""
    x = np.arange(-0.30, 0.30 + 1e-9, dx)
    y = np.arange(-0.80, 0.10 + 1e-9, dx)
    X, Y = np.meshgrid(x, y)
    u = 1.0 - (np.abs(X / 0.17) ** 2.5 + np.abs((Y + 0.30) / 0.38) ** 4)
    Z = np.where(u > 0, 0.20 * np.clip(u, 0.0, 1.0) ** (1 / 2.5), 0.0)
    return HeightMap(z=Z, x0=float(x[0]), y0=float(y[0]), dx=dx, dy=dx)


@functools.lru_cache(maxsize=16)
def cached_scene(robot: str = "ur5", probe: str = "phased", camera: str = "eye_in_hand"):
    from rus_gym.world import build_scene

    return build_scene(torso_heightmap(), robot=robot, probe=probe, camera=camera)
