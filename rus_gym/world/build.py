"""Building a scan scene in code with :class:`mujoco.MjSpec`: floor, couch, the subject's skin (heightfield for
sight, skin-plane proxies for contact), the robot from example-robot-data, the probe with its F/T and edge
sensors, and the RGB-D camera mount; compiled, calibrated (:func:`rus_gym.world.contact.calibrate_tissue`) and
wrapped in a runtime :class:`~rus_gym.world.scene.Scene`.
"""

from __future__ import annotations

from typing import Final

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from rus_gym.anatomy.volume import HeightMap
from rus_gym.errors import check_choice, check_range
from rus_gym.geometry import as_transform, invert, quat_from_matrix, rotx, rotz, transform
from rus_gym.world.contact import IMPEDANCE, calibrate_tissue
from rus_gym.world.controllers import ik_dls
from rus_gym.world.kinematics import RobotKinematics
from rus_gym.world.probes import EDGE_SENSOR_RANGE, PROBE_SHAPES, ProbeShape
from rus_gym.world.rendering import GROUP_BODY, GROUP_FACE, GROUP_PROXY, GROUP_SKIN, GROUP_VISUAL
from rus_gym.world.robots import ROBOTS, UR3_MOUNT_FORWARD, robot_urdf
from rus_gym.world.scene import CAMERA_MOUNTS, CONTROL_PERIOD, Scene, substeps_of
from rus_gym.world.sensors import FT_SENSOR_THICKNESS

__all__ = ["COUCH_HEIGHT", "FACE_BOX_HALF_HEIGHT", "build_scene"]

FloatArray = NDArray[np.float64]

COUCH_HEIGHT: Final = 0.74
"""Couch top above the floor, m (examination couches: 0.6–0.9 m)."""
FACE_BOX_HALF_HEIGHT: Final = 0.015
"""Half height of a flat face segment's contact box, m: only its four face corners touch the skin plane for
indentations below 30 mm (beyond any scan force: 1.5 N/mm × 30 mm = 45 N)."""
_SKIN_RGBA: Final = (0.87, 0.68, 0.56, 1.0)
_COUCH_RGBA: Final = (0.22, 0.42, 0.62, 1.0)
_FLOOR_RGBA: Final = (0.55, 0.55, 0.55, 1.0)
_ROBOT_RGBA: Final = (0.70, 0.72, 0.75, 1.0)
_PROBE_RGBA: Final = (0.15, 0.15, 0.17, 1.0)


def _mj_quat(R: FloatArray) -> FloatArray:
    x, y, z, w = quat_from_matrix(R)
    return np.array([w, x, y, z])



def _rot_z_to(n: FloatArray) -> FloatArray:
    """A rotation whose z axis is the unit vector ``n`` (x axis as close to world x as possible)."""
    z = n / np.linalg.norm(n)
    a = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = a - z * (a @ z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)



def _add_robot_visuals(spec: mujoco.MjSpec, root_body: str, radius: float) -> None:
    """Capsules from each link frame to its children's frames (visual only: contype = conaffinity = 0)."""

    def walk(body: mujoco.MjsBody) -> None:
        for child in body.bodies:
            p = np.asarray(child.pos, dtype=np.float64)
            if np.linalg.norm(p) > 1e-3 and child.name not in ("probe", "ft_sensor"):
                body.add_geom(
                    type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                    fromto=[0, 0, 0, *p.tolist()],
                    size=[radius, 0, 0],
                    contype=0,
                    conaffinity=0,
                    group=GROUP_VISUAL,
                    rgba=_ROBOT_RGBA,
                    density=0,
                )
            walk(child)

    walk(spec.body(root_body))



def _add_probe(spec: mujoco.MjSpec, flange: mujoco.MjsBody, probe: ProbeShape) -> FloatArray:
    """F/T sensor disk, probe body (housing + face segments), sensors. Returns T_flange_probe."""
    L = probe.length
    flange.add_geom(
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[0.032, FT_SENSOR_THICKNESS / 2, 0],
        pos=[0, 0, FT_SENSOR_THICKNESS / 2],
        contype=0,
        conaffinity=0,
        group=GROUP_VISUAL,
        rgba=(0.3, 0.3, 0.3, 1),
        density=0,
    )
    T_flange_probe = transform(t=[0.0, 0.0, FT_SENSOR_THICKNESS + L])
    body = flange.add_body(name="probe", pos=T_flange_probe[:3, 3].tolist())
    body.explicitinertial = True
    body.mass = probe.mass
    body.ipos = [0.0, 0.0, -0.55 * L]
    ax, el = probe.aperture, probe.elevation
    body.inertia = [
        probe.mass * (el**2 + L**2) / 12,
        probe.mass * (ax**2 + L**2) / 12,
        probe.mass * (ax**2 + el**2) / 12,
    ]
    body.gravcomp = 1.0
    # housing: a box tapering to the face, visual only
    body.add_geom(
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.016, 0.014, 0.35 * L],
        pos=[0, 0, -0.65 * L],
        contype=0,
        conaffinity=0,
        group=GROUP_VISUAL,
        rgba=_PROBE_RGBA,
    )
    body.add_geom(
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[ax / 2 + 0.002, el / 2 + 0.002, 0.15 * L],
        pos=[0, 0, -0.15 * L - probe.sag - 0.004],
        contype=0,
        conaffinity=0,
        group=GROUP_VISUAL,
        rgba=_PROBE_RGBA,
    )
    body.add_site(name="ft_site", pos=[0, 0, -L], size=[0.005, 0, 0], group=GROUP_VISUAL)
    face_rgba = (0.32, 0.32, 0.36, 1.0)
    for i, (a, b) in enumerate(probe.segments):
        if np.isfinite(probe.radius):
            # convex face: a cylinder across the array whose lowest line is the face centre
            geom_kw: dict[str, object] = dict(
                type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                size=[probe.radius, el / 2, 0],
                pos=[0, 0, -probe.radius],
                quat=[np.sqrt(0.5), np.sqrt(0.5), 0, 0],
            )
        else:
            geom_kw = dict(
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[(b - a) / 2, el / 2, FACE_BOX_HALF_HEIGHT],
                pos=[(a + b) / 2, 0, -FACE_BOX_HALF_HEIGHT],
            )
        parent = body
        if probe.edge_sensors and i != 1:
            # each sensor pad is its own (welded) body so its touch sensor counts only its own contacts
            side = "left" if i == 0 else "right"
            parent = body.add_body(name=f"edge_pad_{side}")
            parent.explicitinertial = True
            parent.mass = 1e-3
            parent.inertia = [1e-8, 1e-8, 1e-8]
            parent.gravcomp = 1.0
            parent.add_site(
                name=f"edge_site_{side}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[(b - a) / 2 + 1e-4, el / 2 + 1e-3, 0.008],
                pos=[(a + b) / 2, 0, 0],
                rgba=(0.9, 0.1, 0.1, 0.5),
                group=GROUP_VISUAL,
            )
        parent.add_geom(
            name=f"probe_face_{i}",
            contype=0,
            conaffinity=0,
            group=GROUP_FACE,
            rgba=face_rgba,
            density=0,
            **geom_kw,
        )
    spec.add_sensor(
        name="ft_force",
        type=mujoco.mjtSensor.mjSENS_FORCE,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname="ft_site",
    )
    spec.add_sensor(
        name="ft_torque",
        type=mujoco.mjtSensor.mjSENS_TORQUE,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname="ft_site",
    )
    if probe.edge_sensors:
        for side in ("left", "right"):
            spec.add_sensor(
                name=f"edge_force_{side}",
                type=mujoco.mjtSensor.mjSENS_TOUCH,
                objtype=mujoco.mjtObj.mjOBJ_SITE,
                objname=f"edge_site_{side}",
                cutoff=EDGE_SENSOR_RANGE,
            )
    return T_flange_probe



def build_scene(
    heightmap: HeightMap,
    robot: str = "ur5",
    probe: str = "phased",
    camera: str = "eye_in_hand",
    T_world_body: ArrayLike | None = None,
    keypoints: ArrayLike | None = None,
    *,
    tissue_stiffness: float = 1500.0,
    tissue_damping_ratio: float = 1.0,
    respiration_amplitude: float = 0.005,
    respiration_rate: float = 0.25,
    base_pose: tuple[float, float, float] | None = None,
    camera_resolution: tuple[int, int] = (640, 480),
) -> Scene:
    """Build and compile the scene of one scan.

    ``heightmap``: the subject's skin height above the couch (body frame). ``robot``: one of :data:`ROBOTS`;
    ``probe``: one of :data:`PROBE_SHAPES`; ``camera``: one of :data:`CAMERA_MOUNTS` — ``eye_in_hand`` on the
    flange beside the probe (Tang), ``bracket`` fixed 30 cm above the robot's home flange, looking down at the
    body (Huang), ``joint4`` on the fourth link (MORUSS). ``T_world_body``: pose of the body frame (default:
    on the couch top, :data:`COUCH_HEIGHT` above the world origin). ``keypoints``: optional (17, 3) COCO
    landmarks in the body frame, kept for the keypoint detector. ``tissue_stiffness``: whole-face normal
    stiffness, N/m, in [500, 3000] (0.5–3 N/mm). ``base_pose``: robot base (x, y, yaw) in the body frame,
    default per robot.
    """
    if not isinstance(heightmap, HeightMap):
        raise TypeError(
            f"heightmap must be a rus_gym.anatomy.volume.HeightMap, got {type(heightmap).__name__}"
        )
    rspec = ROBOTS[check_choice("robot", robot, ROBOTS)]
    pshape = PROBE_SHAPES[check_choice("probe", probe, PROBE_SHAPES)]
    check_choice("camera", camera, CAMERA_MOUNTS)
    k_tissue = check_range("tissue_stiffness", tissue_stiffness, 500.0, 3000.0, "N/m")
    zeta = check_range("tissue_damping_ratio", tissue_damping_ratio, 0.0, 10.0)
    check_range("respiration_amplitude", respiration_amplitude, 0.0, 0.03, "m")
    check_range("respiration_rate", respiration_rate, 0.0, 2.0, "Hz")
    Twb = (
        transform(t=[0.0, 0.0, COUCH_HEIGHT])
        if T_world_body is None
        else as_transform(T_world_body, "T_world_body")
    )
    kps = None
    if keypoints is not None:
        kps = np.asarray(keypoints, dtype=np.float64)
        if kps.shape != (17, 3):
            raise ValueError(
                f"keypoints must be a (17, 3) COCO array in the body frame (NaN rows for undefined "
                f"landmarks), got shape {kps.shape}"
            )
    bx, by, byaw = rspec.base_xy_yaw_body if base_pose is None else tuple(float(v) for v in base_pose)
    couch_z = float(Twb[2, 3])

    spec = mujoco.MjSpec.from_string(robot_urdf(robot))
    spec.modelname = f"rus_{robot}_{probe}"
    # 510 Hz for the position-servoed arms, 1020 Hz for the torque-controlled Panda (the Franka's 1 kHz loop)
    spec.option.timestep = CONTROL_PERIOD / substeps_of(rspec.actuation)
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    spec.compiler.autolimits = True
    spec.compiler.discardvisual = False
    spec.visual.global_.offwidth = max(1280, camera_resolution[0])
    spec.visual.global_.offheight = max(960, camera_resolution[1])
    spec.visual.quality.shadowsize = 2048

    # where the URDF root stands: fixed arms on a pedestal beside the couch; the mobile base's root on the
    # floor
    # under the body-frame origin (the base joints then carry it to (bx, by, byaw))
    if rspec.mobile:
        T_world_root = Twb @ transform(t=[0.0, 0.0, -couch_z])
    else:
        T_world_root = Twb @ transform(rotz(byaw), [bx, by, rspec.base_height - couch_z])
    root_body = spec.worldbody.first_body()
    R0 = np.asarray(root_body.quat, dtype=np.float64)
    Rr = _mj_quat(T_world_root[:3, :3])
    q_new = np.zeros(4)
    mujoco.mju_mulQuat(q_new, Rr, R0)
    root_body.pos = (T_world_root[:3, :3] @ np.asarray(root_body.pos) + T_world_root[:3, 3]).tolist()
    root_body.quat = q_new.tolist()
    if not rspec.mobile:
        spec.worldbody.add_geom(
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[0.09, rspec.base_height / 2, 0],
            pos=(T_world_root[:3, 3] - [0, 0, rspec.base_height / 2]).tolist(),
            contype=0,
            conaffinity=0,
            group=GROUP_VISUAL,
            rgba=(0.35, 0.35, 0.38, 1),
        )
    else:
        spec.body("mobile_base_link").add_geom(
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.3, 0.25, 0.17],
            pos=[0, 0, 0.17],
            contype=0,
            conaffinity=0,
            group=GROUP_VISUAL,
            rgba=(0.85, 0.45, 0.1, 1),
            density=0,
        )
        spec.body("mobile_base_link").add_geom(
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[0.07, (rspec.base_height - 0.34) / 2, 0],
            pos=[UR3_MOUNT_FORWARD, 0, 0.34 + (rspec.base_height - 0.34) / 2],
            contype=0,
            conaffinity=0,
            group=GROUP_VISUAL,
            rgba=(0.35, 0.35, 0.38, 1),
            density=0,
        )

    # joints: armature, damping; every robot body gravity-compensated
    joint_names = [j.name for j in spec.joints]
    for j, arm in zip(joint_names, rspec.armature):
        js = spec.joint(j)
        js.armature = arm
        if rspec.actuation == "torque":
            js.damping = [rspec.kv[joint_names.index(j)], 0.0, 0.0]
    for b in spec.bodies:
        if b.name != "world":
            b.gravcomp = 1.0
    flange = spec.body(rspec.flange)
    T_flange_probe = _add_probe(spec, flange, pshape)
    _add_robot_visuals(spec, root_body.name, 0.045 if robot == "ur5" else 0.035)

    # actuators
    for i, j in enumerate(joint_names):
        js = spec.joint(j)
        lo, hi = float(js.range[0]), float(js.range[1])
        if rspec.actuation == "position":
            kp, kv = rspec.kp[i], rspec.kv[i]
            spec.add_actuator(
                name=f"servo_{j}",
                trntype=mujoco.mjtTrn.mjTRN_JOINT,
                target=j,
                gaintype=mujoco.mjtGain.mjGAIN_FIXED,
                gainprm=[kp] + [0] * 9,
                biastype=mujoco.mjtBias.mjBIAS_AFFINE,
                biasprm=[0, -kp, -kv] + [0] * 7,
                ctrlrange=[lo, hi],
                ctrllimited=1,
            )
        else:
            effort = 87.0 if i < 4 else 12.0  # Panda joint torque limits (URDF effort)
            spec.add_actuator(
                name=f"motor_{j}",
                trntype=mujoco.mjtTrn.mjTRN_JOINT,
                target=j,
                gainprm=[1.0] + [0] * 9,
                ctrlrange=[-effort, effort],
                ctrllimited=1,
            )

    # room: floor, couch, skin heightfield
    wb = spec.worldbody
    wb.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[4, 4, 0.05],
        contype=0,
        conaffinity=0,
        rgba=_FLOOR_RGBA,
        group=GROUP_BODY,
    )
    hm = heightmap
    sx, sy = hm.size_xy
    T_couch = Twb @ transform(t=[hm.x0 + sx / 2, hm.y0 + sy / 2, -couch_z / 2])
    wb.add_geom(
        name="couch",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[max(0.32, sx / 2 + 0.03), max(1.0, sy / 2 + 0.05), couch_z / 2 - 1e-3],
        pos=T_couch[:3, 3].tolist(),
        quat=_mj_quat(T_couch[:3, :3]).tolist(),
        contype=0,
        conaffinity=0,
        rgba=_COUCH_RGBA,
        group=GROUP_BODY,
    )
    zmin, zmax = float(hm.z.min()), float(hm.z.max())
    elev = max(zmax - zmin, 1e-4)
    spec.add_hfield(
        name="skin",
        size=[sx / 2, sy / 2, elev, 0.01],
        nrow=hm.shape[0],
        ncol=hm.shape[1],
        userdata=((hm.z - zmin) / elev).ravel().tolist(),
    )
    T_hf = Twb @ transform(t=[hm.x0 + sx / 2, hm.y0 + sy / 2, zmin])
    wb.add_geom(
        name="skin",
        type=mujoco.mjtGeom.mjGEOM_HFIELD,
        hfieldname="skin",
        pos=T_hf[:3, 3].tolist(),
        quat=_mj_quat(T_hf[:3, :3]).tolist(),
        contype=0,
        conaffinity=0,
        rgba=_SKIN_RGBA,
        group=GROUP_SKIN,
    )
    wb.add_light(pos=(Twb @ np.array([0.0, -0.4, 2.0, 1.0]))[:3].tolist(), dir=[0, 0, -1], castshadow=False)

    # skin-plane proxies, one per face segment, and their contact pairs (stiffness set after compile)
    for i in range(len(pshape.segments)):
        pb = wb.add_body(name=f"skin_proxy_{i}", mocap=True)
        pb.add_geom(
            name=f"skin_proxy_{i}",
            type=mujoco.mjtGeom.mjGEOM_PLANE,
            size=[0.05, 0.05, 0.01],
            contype=0,
            conaffinity=0,
            group=GROUP_PROXY,
            rgba=(0, 0, 0, 0),
        )
        spec.add_pair(
            name=f"tissue_{i}",
            geomname1=f"skin_proxy_{i}",
            geomname2=f"probe_face_{i}",
            condim=1,
            solref=[-1000.0, -10.0],
            solimp=[IMPEDANCE, IMPEDANCE, 0.001, 0.5, 2.0],
            margin=0.0,
        )

    # camera mount
    T_mount_camera: FloatArray | None = None
    camera_body: str | None = None
    R_cv_to_mj = rotx(np.pi)  # MuJoCo cameras look along −z with y up; OpenCV: z forward, y down
    if camera == "eye_in_hand":
        camera_body = rspec.flange
        T_mount_camera = transform(t=[0.075, 0.0, 0.03])
    elif camera == "joint4":
        camera_body = "wrist_1_link" if robot != "panda" else "panda_link4"
    elif camera == "bracket":
        camera_body = "world"

    model = spec.compile()
    kin = RobotKinematics(robot, T_world_root, T_flange_probe)
    q_home = np.array(rspec.q_home, dtype=np.float64)
    if rspec.mobile:
        q_home[:3] = (bx, by, byaw)
    # home: probe 5 cm above the skin over the chest, pointing down (the robots' q_home seeds the solve)
    T_home = Twb @ transform(rotx(np.pi), [0.02, -0.2, float(hm.height_at(0.02, -0.2)) + 0.05])
    active = None
    if rspec.mobile:
        active = np.ones(kin.nq, dtype=bool)
        active[:3] = False
    res = ik_dls(kin, T_home, q_home, max_iter=300, active=active)
    if res.converged:
        q_home = res.q

    # cameras needing the home pose to be placed
    if camera in ("joint4", "bracket"):
        d0 = mujoco.MjData(model)
        qadr = [model.jnt_qposadr[model.joint(n).id] for n in kin.joint_names()]
        d0.qpos[qadr] = q_home
        mujoco.mj_forward(model, d0)
        target = Twb @ np.array([0.0, -0.3, 0.1, 1.0])
        if camera == "bracket":
            # Huang: the Kinect hangs from a bracket 30 cm above the arm; at least 0.9 m above the couch so
            # that
            # the whole torso is in view and beyond the Kinect's 0.5 m minimum range
            arm_top = float(d0.xpos[1:, 2].max())
            eye = np.array([target[0], target[1], max(arm_top + 0.30, couch_z + 0.9)])
        else:
            b = model.body(camera_body).id
            eye = d0.xpos[b] + np.array([0.0, 0.0, 0.08])
        fwd = target[:3] - eye
        fwd /= np.linalg.norm(fwd)
        R_cam = _rot_z_to(fwd)
        # image x along the body's x (left), y down in the image ≈ toward the feet
        T_world_cam = transform(R_cam, eye)
        if camera == "bracket":
            T_mount_camera = T_world_cam
        else:
            b = model.body(camera_body).id
            T_world_link = np.eye(4)
            T_world_link[:3, :3] = d0.xmat[b].reshape(3, 3)
            T_world_link[:3, 3] = d0.xpos[b]
            T_mount_camera = invert(T_world_link) @ T_world_cam
    if T_mount_camera is not None and camera_body is not None:
        Tm = T_mount_camera.copy()
        Tm[:3, :3] = Tm[:3, :3] @ R_cv_to_mj
        parent = spec.worldbody if camera_body == "world" else spec.body(camera_body)
        fovy = 2 * np.degrees(np.arctan(camera_resolution[1] / 2 / 525.0))
        parent.add_camera(name="rgbd", pos=Tm[:3, 3].tolist(), quat=_mj_quat(Tm[:3, :3]).tolist(), fovy=fovy)
        model = spec.compile()

    calibrate_tissue(model, pshape, k_tissue, zeta)
    return Scene(
        model=model,
        robot=rspec,
        probe=pshape,
        kin=kin,
        heightmap=hm,
        T_world_body=Twb,
        keypoints=kps,
        q_home=q_home,
        camera=camera,
        tissue_stiffness=k_tissue,
        respiration_amplitude=float(respiration_amplitude),
        respiration_rate=float(respiration_rate),
        T_flange_probe=T_flange_probe,
        T_mount_camera=T_mount_camera,
        camera_body=camera_body,
    )
