"""Robots from example-robot-data: one processed URDF text loaded by both MuJoCo and pinocchio.

Each entry of :data:`ROBOTS` names the URDF of the ``example-robot-data`` package, the flange frame the probe
mounts on, a home configuration with the probe pointing down at the couch, the servo gains and where the base
stands relative to the couch. :func:`robot_urdf` returns the URDF text after the same edits for both engines:

* visual and collision meshes are dropped (MuJoCo gets simple capsules added in code instead; the meshes are
  ``.dae``/``.stl`` files behind ``package://`` URIs neither engine needs for kinematics);
* Panda: the hand and fingers are removed, the probe mounts on the flange ``panda_link8`` (ARUS mounts its
  probe holder there);
* ``ur3_mobile``: the planar base of MORUSS (RB-Theron, 002_0b90136ebd219552.txt section II) is inserted as a
  prismatic ``base_x``, a prismatic ``base_y`` and a revolute ``base_yaw`` (±2π) joint between the world and
  the UR3's ``base_link``, which stands on a column of :data:`UR3_MOUNT_HEIGHT` above the floor.

Because both engines parse the identical text, their forward kinematics agree to numerical precision (tested
to 1e-6 m in ``tests/world/test_world_kinematics.py``).
"""

from __future__ import annotations

import functools
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

import numpy as np
from numpy.typing import NDArray

from rus_gym.errors import check_choice

__all__ = ["ROBOTS", "UR3_MOUNT_FORWARD", "UR3_MOUNT_HEIGHT", "RobotSpec", "robot_urdf", "urdf_directory"]

UR3_MOUNT_HEIGHT: Final = 0.85
"""Height (m) of the UR3 base above the floor on the mobile platform (RB-Theron deck plus a column)."""
UR3_MOUNT_FORWARD: Final = 0.20
"""Offset (m) of the UR3 base ahead of the platform centre, along the platform's x (its front edge)."""


@dataclass(frozen=True)
class RobotSpec:
    """What a scene needs to know about one robot.

    ``kp``/``kv`` are the joint servo gains (N·m/rad, N·m·s/rad; N/m for the prismatic base joints) of the
    position actuators, or — for ``torque`` robots — only the joint damping. ``armature`` is the reflected
    rotor inertia (kg·m²) that real harmonic drives add and that keeps the stiff servos stable at a 2 ms step.
    """

    name: str
    urdf: str  # path relative to the example-robot-data ``robots`` directory
    flange: str  # URDF link the probe mounts on
    q_home: tuple[float, ...]
    kp: tuple[float, ...]
    kv: tuple[float, ...]
    armature: tuple[float, ...]
    actuation: str  # "position" or "torque"
    # base pose in the body frame: (x, y, yaw) on the floor next to the couch; z from base_height
    base_xy_yaw_body: tuple[float, float, float]
    base_height: float  # height of the arm base above the floor, m (fixed robots); ignored for mobile
    mobile: bool = False
    drop_links: tuple[str, ...] = field(default_factory=tuple)

    @property
    def n_joints(self) -> int:
        return len(self.q_home)


ROBOTS: Final[dict[str, RobotSpec]] = {
    # UR5 beside the couch on a pedestal 20 cm above the couch top, so that it can both press on the flanks
    # and
    # lift the eye-in-hand camera to Tang's 670 mm above the chest (Tang 2024, Huang: 6-DoF arms).
    "ur5": RobotSpec(
        name="ur5",
        urdf="ur_description/urdf/ur5_robot.urdf",
        flange="tool0",
        q_home=(0.0, -1.9, 1.9, -1.571, -1.571, 0.0),
        kp=(6000.0, 6000.0, 4000.0, 1500.0, 1500.0, 1000.0),
        kv=(150.0, 150.0, 100.0, 30.0, 30.0, 20.0),
        armature=(0.4, 0.4, 0.3, 0.1, 0.1, 0.1),
        actuation="position",
        base_xy_yaw_body=(-0.50, -0.28, 0.0),
        base_height=0.94,
    ),
    # MORUSS: UR3 on a planar mobile base (x, y, yaw), 002_0b90136ebd219552.txt.
    "ur3_mobile": RobotSpec(
        name="ur3_mobile",
        urdf="ur_description/urdf/ur3_robot.urdf",
        flange="tool0",
        q_home=(0.0, 0.0, 0.0, 0.0, -1.9, 1.9, -1.571, -1.571, 0.0),
        kp=(20000.0, 20000.0, 4000.0, 2500.0, 2500.0, 1500.0, 600.0, 600.0, 400.0),
        kv=(4000.0, 4000.0, 800.0, 80.0, 80.0, 50.0, 15.0, 15.0, 10.0),
        armature=(0.0, 0.0, 0.0, 0.2, 0.2, 0.15, 0.05, 0.05, 0.05),
        actuation="position",
        base_xy_yaw_body=(-0.52, -0.25, 0.0),
        base_height=UR3_MOUNT_HEIGHT,
        mobile=True,
    ),
    # ARUS: Franka Panda with joint torque control (Cartesian impedance, 003_5c615332ef8e7054.txt II-E).
    "panda": RobotSpec(
        name="panda",
        urdf="panda_description/urdf/panda.urdf",
        flange="panda_link8",
        q_home=(0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785),
        kp=(0.0,) * 7,
        kv=(0.5,) * 7,
        armature=(0.1, 0.1, 0.1, 0.1, 0.05, 0.05, 0.05),
        actuation="torque",
        base_xy_yaw_body=(-0.50, -0.28, 0.0),
        base_height=0.74,
        drop_links=("panda_hand", "panda_hand_tcp", "panda_leftfinger", "panda_rightfinger"),
    ),
}
"""The robots a scene can be built with, by name."""


def urdf_directory() -> Path:
    """The ``robots`` directory of the installed example-robot-data package (inside the cmeel prefix)."""
    import cmeel  # installed with example-robot-data and pin

    candidates = [
        Path(p).parent / "cmeel.prefix" / "share" / "example-robot-data" / "robots" for p in cmeel.__path__
    ]
    candidates.append(
        Path(sys.prefix)
        / "lib"
        / f"python{sys.version_info[0]}.{sys.version_info[1]}"
        / "site-packages"
        / "cmeel.prefix"
        / "share"
        / "example-robot-data"
        / "robots"
    )
    for base in candidates:
        if (base / "ur_description" / "urdf" / "ur5_robot.urdf").exists():
            return base
    raise FileNotFoundError(f"example-robot-data robots directory not found; looked in {candidates}")


def _mobile_base_xml() -> str:
    # Prismatic x, prismatic y, revolute yaw: the planar base of MORUSS. Masses of the RB-Theron class
    # (≈ 50 kg platform); the intermediate links carry small masses so the chain is well conditioned.
    return f"""
<robot name="mobile_base">
  <link name="mobile_x_link"><inertial><mass value="20"/><origin xyz="0 0 0"/>
    <inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="mobile_y_link"><inertial><mass value="20"/><origin xyz="0 0 0"/>
    <inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="mobile_base_link"><inertial><mass value="50"/><origin xyz="0 0 0.25"/>
    <inertia ixx="2.5" iyy="2.5" izz="3" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="base_x" type="prismatic"><parent link="world"/><child link="mobile_x_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>
    <limit lower="-5" upper="5" effort="2000" velocity="1"/>
  </joint>
  <joint name="base_y" type="prismatic"><parent link="mobile_x_link"/><child link="mobile_y_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-5" upper="5" effort="2000" velocity="1"/>
  </joint>
  <joint name="base_yaw" type="revolute"><parent link="mobile_y_link"/><child link="mobile_base_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.283185" upper="6.283185" effort="500" velocity="1.5"/></joint>
  <joint name="mobile_base_to_arm" type="fixed"><parent link="mobile_base_link"/><child link="base_link"/>
    <origin xyz="{UR3_MOUNT_FORWARD} 0 {UR3_MOUNT_HEIGHT}" rpy="0 0 0"/></joint>
</robot>"""


@functools.lru_cache(maxsize=8)
def robot_urdf(robot: str) -> str:
    """The processed URDF text of ``robot`` that both MuJoCo and pinocchio load (see the module docstring).

    A ``<mujoco><compiler fusestatic="false"/></mujoco>`` element keeps every URDF link (``tool0``,
    ``panda_link8``) as its own MuJoCo body so the flange frames exist in both engines.
    """
    spec = ROBOTS[check_choice("robot", robot, ROBOTS)]
    path = urdf_directory() / spec.urdf
    root = ET.parse(path).getroot()
    for link in root.findall("link"):
        for tag in ("visual", "collision"):
            for e in link.findall(tag):
                link.remove(e)
    for tag in ("transmission", "gazebo"):
        for e in root.findall(tag):
            root.remove(e)
    drop = set(spec.drop_links)
    for link in list(root.findall("link")):
        if link.get("name") in drop:
            root.remove(link)
    for joint in list(root.findall("joint")):
        child = joint.find("child")
        if child is not None and child.get("link") in drop:
            root.remove(joint)
    names = {link.get("name") for link in root.findall("link")}
    if spec.mobile:
        for joint in list(root.findall("joint")):
            child = joint.find("child")
            parent = joint.find("parent")
            if child is not None and parent is not None and parent.get("link") == "world":
                root.remove(joint)
        extra = ET.fromstring(_mobile_base_xml())
        if "world" not in names:
            root.append(ET.Element("link", name="world"))
        for e in extra:
            root.append(e)
    mj = ET.SubElement(root, "mujoco")
    ET.SubElement(mj, "compiler", fusestatic="false", balanceinertia="true")
    return ET.tostring(root, encoding="unicode")


def q_home(robot: str) -> NDArray[np.float64]:
    """Home configuration of ``robot`` (probe pointing down over the couch)."""
    return np.array(ROBOTS[check_choice("robot", robot, ROBOTS)].q_home, dtype=np.float64)
