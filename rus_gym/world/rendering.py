"""Pictures of the scene: an overview of couch, body and robot (or the view of the mounted camera), headless
through ``MUJOCO_GL`` (egl by default), with an optional scan path drawn on the skin. Geom groups say what a
picture shows: the skin heightfield yes, the invisible contact proxies no."""

from __future__ import annotations

from typing import TYPE_CHECKING, Final

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from rus_gym.errors import check_choice, check_range

if TYPE_CHECKING:
    from rus_gym.world.scene import Scene

__all__ = ["GROUP_BODY", "GROUP_FACE", "GROUP_PROXY", "GROUP_SKIN", "GROUP_VISUAL", "SceneRenderer"]

GROUP_BODY: Final = 0  # room: floor, couch
GROUP_VISUAL: Final = 1  # robot links, probe housing
GROUP_FACE: Final = 2  # probe face
GROUP_SKIN: Final = 3  # the subject's heightfield
GROUP_PROXY: Final = 5  # invisible skin-plane proxies


class SceneRenderer:
    """Offscreen renderers of one scene, one per picture size, created on first use."""

    def __init__(self, model: mujoco.MjModel):
        self.model = model
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}

    def render(
        self, scene: Scene, width: int = 640, height: int = 480, camera: str | None = None,
        path: ArrayLike | None = None,
    ) -> NDArray[np.uint8]:
        """An RGB picture of ``scene`` (uint8 H×W×3).

        ``camera``: None for an overview of couch, body and robot, or the name of the mounted camera.
        ``path``: optional (n, 3) world points (a scan path) drawn as a thin green polyline.
        """
        check_range("width", width, 16, 4096)
        check_range("height", height, 16, 4096)
        key = (int(width), int(height))
        if key not in self._renderers:
            if width > self.model.vis.global_.offwidth or height > self.model.vis.global_.offheight:
                raise ValueError(
                    f"width×height={width}×{height} exceeds the offscreen buffer "
                    f"{self.model.vis.global_.offwidth}×{self.model.vis.global_.offheight}"
                )
            self._renderers[key] = mujoco.Renderer(self.model, height=key[1], width=key[0])
        r = self._renderers[key]
        opt = mujoco.MjvOption()
        opt.geomgroup[GROUP_PROXY] = 0
        opt.geomgroup[GROUP_SKIN] = 1
        if camera is None:
            # overview: between the probe and the body centre, from the foot end on the robot's side
            cam = mujoco.MjvCamera()
            c = scene.T_world_body @ np.array([0.0, -0.35, 0.1, 1.0])
            cam.lookat[:] = 0.5 * (c[:3] + scene.T_world_probe()[:3, 3])
            cam.distance = 1.5
            cam.azimuth = 215.0
            cam.elevation = -35.0
            r.update_scene(scene.data, camera=cam, scene_option=opt)
        else:
            check_choice("camera", camera, ["rgbd"])
            r.update_scene(scene.data, camera="rgbd", scene_option=opt)
        if path is not None:
            pts = np.asarray(path, dtype=np.float64).reshape(-1, 3)
            scn = r.scene
            green = np.array([0.1, 0.9, 0.2, 1.0], dtype=np.float32)
            # the path as a polyline of thin capsules, lifted 5 mm so it shows above the skin
            lift = scene.T_world_body[:3, 2] * 0.005
            for a, b in zip(pts[:-1] + lift, pts[1:] + lift):
                if scn.ngeom >= scn.maxgeom:
                    break
                g = scn.geoms[scn.ngeom]
                mujoco.mjv_initGeom(
                    g, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.eye(3).ravel(), green
                )
                mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_CAPSULE, 0.003, a, b)
                scn.ngeom += 1
            if len(pts) == 1 and scn.ngeom < scn.maxgeom:
                mujoco.mjv_initGeom(
                    scn.geoms[scn.ngeom],
                    mujoco.mjtGeom.mjGEOM_SPHERE,
                    np.array([0.004, 0, 0]),
                    pts[0] + lift,
                    np.eye(3).ravel(),
                    green,
                )
                scn.ngeom += 1
        return r.render().copy()

    def close(self) -> None:
        """Free the renderers' GL resources."""
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()
