"""Benchmarks of the world: ``python -m rus_gym.bench --only world``.

* ``world.control_period_ms`` — one 30 Hz control period of the UR5 scene with the phased probe in contact
  with the skin (RusCardiac-v0's inner loop): warm-started DLS IK to a new probe target on a sweep, then 17
  physics steps at 510 Hz with the tissue contact and respiration. Target ≤ 0.5 ms (issue 5).
* ``world.control_period_linear_ms`` — the same with the linear probe (three contact segments, edge sensors).
* ``world.control_period_panda_ms`` — the Panda (ARUS) scene: the impedance law runs at every physics step.
* ``world.panda_torque_period_ms`` — one 30 Hz period of the Panda with the torque law: 34 steps at 1020 Hz, the
  law compiled (:mod:`rus_gym.world.torque`), against the law in Python per step in the same run (issue #17).
* ``world.rgbd_capture_s`` — one 640 × 480 Kinect capture (depth + colour, noise) of the scene.
"""

from __future__ import annotations

import time

import numpy as np

from rus_gym.anatomy.volume import HeightMap
from rus_gym.bench import Result, median_time, register
from rus_gym.geometry import transform
from rus_gym.world.build import build_scene
from rus_gym.world.camera import RGBDCamera
from rus_gym.world.scene import Scene


def _heightmap() -> tuple[HeightMap, str]:
    try:
        from rus_gym.anatomy import make_subject

        return make_subject(0).heightmap, "subject 0"
    except Exception:  # anatomy not usable: a synthetic torso of the same size
        x = np.arange(-0.30, 0.30 + 1e-9, 0.002)
        y = np.arange(-0.80, 0.10 + 1e-9, 0.002)
        X, Y = np.meshgrid(x, y)
        u = 1.0 - (np.abs(X / 0.17) ** 2.5 + np.abs((Y + 0.30) / 0.38) ** 4)
        z = np.where(u > 0, 0.20 * np.clip(u, 0.0, 1.0) ** (1 / 2.5), 0.0)
        return HeightMap(z=z, x0=float(x[0]), y0=float(y[0]), dx=0.002, dy=0.002), "synthetic torso"


def _sweep(scene: Scene, n: int = 120) -> list[np.ndarray]:
    """Probe targets 3 mm inside the skin along a 6 cm transverse sweep over the chest, normal to the skin."""
    out = []
    for t in np.linspace(0.0, 1.0, n):
        x, y = -0.03 + 0.06 * t, -0.2
        p, nrm = scene.skin_surface(x, y)
        z = -nrm
        xa = np.array([1.0, 0.0, 0.0]) - z * z[0]
        xa /= np.linalg.norm(xa)
        R = np.stack([xa, np.cross(z, xa), z], axis=1)
        out.append(scene.T_world_body @ transform(R, p - 0.003 * nrm))
    return out


def _control_period(probe: str, robot: str = "ur5") -> Result:
    hm, source = _heightmap()
    scene = build_scene(hm, robot=robot, probe=probe)
    targets = _sweep(scene)
    for _ in range(40):  # settle into contact at the start of the sweep
        scene.set_probe_target(targets[0])
        scene.step_control_period()
    state = {"k": 0, "dir": 1}

    def period() -> None:
        k = state["k"]
        scene.set_probe_target(targets[k])
        scene.step_control_period()
        if not 0 < k + state["dir"] < len(targets) - 1:
            state["dir"] = -state["dir"]
        state["k"] = k + state["dir"]

    t = median_time(period, warmup=50, repeat=9, number=100)
    # CPU time of the process per period: what a period costs when the cores are not shared
    c0 = time.process_time()
    for _ in range(300):
        period()
    cpu_ms = (time.process_time() - c0) / 300 * 1e3
    return Result(
        t * 1e3,
        extra={
            "cpu_ms": round(cpu_ms, 4),
            "subject": source,
            "robot": robot,
            "probe": probe,
            "contact_force_N": round(scene.contact_force_normal(), 2),
            "substeps": scene.n_substeps,
        },
    )


@register("world.control_period_ms", unit="ms")
def control_period_ms() -> Result:
    """One 30 Hz control period (IK + 17 physics steps) of the UR5 + phased probe scene in skin contact."""
    return _control_period("phased")


@register("world.control_period_linear_ms", unit="ms")
def control_period_linear_ms() -> Result:
    """One 30 Hz control period of the UR5 + linear probe (edge sensors) scene in skin contact."""
    return _control_period("linear")


@register("world.control_period_panda_ms", unit="ms")
def control_period_panda_ms() -> Result:
    """One 30 Hz control period of the Panda scene: Cartesian impedance torques at every 510 Hz step."""
    return _control_period("linear", robot="panda")


@register("world.rgbd_capture_s", unit="s")
def rgbd_capture_s() -> Result:
    """One 640×480 Kinect RGB-D capture of the scene from the bracket camera (depth, colour, noise)."""
    hm, source = _heightmap()
    scene = build_scene(hm, robot="ur5", camera="bracket")
    cam = RGBDCamera("kinect")
    rng = np.random.default_rng(0)
    t = median_time(lambda: cam.capture(scene, None, rng), warmup=1, repeat=3)
    return Result(t, extra={"subject": source, "pixels": cam.K.width * cam.K.height})


def _python_torque_period(scene: Scene) -> None:
    """Reference for ``world.panda_torque_period_ms``: the same period with the law in Python, as the world ran
    it before the compiled loop (pinocchio FK/Jacobian/Coriolis and numpy per physics step, then ``mj_step``)."""
    import mujoco

    scene._update_surface()
    m, d = scene.model, scene.data
    ctrl = scene._impedance
    assert ctrl is not None and scene._T_target is not None
    lim = m.actuator_ctrlrange
    qadr, vadr = scene._qadr, scene._vadr
    for _ in range(scene.n_substeps):
        tau = ctrl.torque(d.qpos[qadr], d.qvel[vadr], scene._T_target)
        d.ctrl[:] = np.clip(tau, lim[:, 0], lim[:, 1])
        mujoco.mj_step(m, d)


@register("world.panda_torque_period_ms", unit="ms")
def panda_torque_period_ms() -> Result:
    """One 30 Hz control period of the Panda with the torque law (ARUS II-E): the probe's impedance set-point on
    a sweep in skin contact (no IK), 34 MuJoCo steps at 1020 Hz with the law at every step in compiled code
    (:mod:`rus_gym.world.torque`). Reference: the same period with the law in Python at every step."""
    from rus_gym.bench import Reference

    hm, source = _heightmap()
    scene = build_scene(hm, robot="panda", probe="linear", respiration_amplitude=0.0)
    targets = _sweep(scene)
    for _ in range(40):
        scene.set_probe_target(targets[0])
        scene.step_control_period()
    state = {"k": 0, "dir": 1}

    def target() -> np.ndarray:
        k = state["k"]
        if not 0 < k + state["dir"] < len(targets) - 1:
            state["dir"] = -state["dir"]
        state["k"] = k + state["dir"]
        return targets[k]

    def compiled() -> None:
        scene.set_probe_target(target())
        scene.step_control_period()

    def python() -> None:
        scene.set_probe_target(target())
        _python_torque_period(scene)

    t = median_time(compiled, warmup=50, repeat=9, number=100)
    force = scene.contact_force_normal()
    c0 = time.process_time()
    for _ in range(300):
        compiled()
    cpu_ms = (time.process_time() - c0) / 300 * 1e3
    t_py = median_time(python, warmup=5, repeat=5, number=20)
    return Result(
        t * 1e3,
        reference=Reference("law in Python per step (pinocchio + numpy)", t_py * 1e3, "ms"),
        extra={
            "cpu_ms": round(cpu_ms, 4),
            "subject": source,
            "substeps": scene.n_substeps,
            "physics_hz": round(1.0 / scene.model.opt.timestep, 1),
            "contact_force_N": round(force, 2),
        },
    )
