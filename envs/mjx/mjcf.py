"""The MJCF text of an E1/E2 scene and its compiled ``mujoco.MjModel``.

The scene is generated from ``envs/layouts.py``: a floor, four wall boxes around the
12 m x 12 m arena, the 13 static boxes, sites for ``S`` and ``P1..P6``, E2's moving
capsules as mocap bodies, and the robot: a body on planar joints (slide x, slide y,
hinge yaw) whose collision geom is a frictionless sphere of the robot radius (MJX has
no cylinder-box collision), with a cylinder-and-wheels visual.

``mjx.ray`` needs a ``<material>`` in the model (every geom here has one);
contype/conaffinity pair the robot with obstacles only (mocap capsules never pair
with the static boxes); the geom groups below let the sensors see obstacles and
movers, never the floor or the robot.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from envs.layouts import SceneLayout
from envs.mjx.config import SceneConfig

# Geom groups: the sensors see static obstacles and movers, never the floor or the
# robot. Movers have their own group so that a reset can cast rays at them alone.
GROUP_OBSTACLE = 0
GROUP_ROBOT = 1
GROUP_FLOOR = 2
GROUP_VISUAL = 3
GROUP_MOVER = 4


def _groups(*groups: int) -> tuple[bool, ...]:
    return tuple(g in groups for g in range(mujoco.mjNGROUP))


RAY_GEOMGROUP = _groups(GROUP_OBSTACLE, GROUP_MOVER)
STATIC_GEOMGROUP = _groups(GROUP_OBSTACLE)
MOVER_GEOMGROUP = _groups(GROUP_MOVER)
# contype/conaffinity bits: robot (1) pairs with obstacles (2) and nothing pairs
# with itself, so MJX never builds obstacle-obstacle or mocap-box pairs.
_ROBOT_BITS = 'contype="1" conaffinity="2"'
_OBSTACLE_BITS = 'contype="2" conaffinity="1"'
_NO_COLLISION = 'contype="0" conaffinity="0"'

ROBOT_MASS = 10.0  # kg; any value works, the servo gains scale with it
ROBOT_YAW_INERTIA = 0.2  # kg m^2
MOVER_HALF_LENGTH = 0.5  # capsule half-length: its straight part spans z in [0, 1] m


def _f(*values: float) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def scene_xml(config: SceneConfig) -> str:
    """The MJCF text of the scene described by ``config.layout`` and ``config.robot``."""
    layout = config.layout
    half = layout.arena_size / 2
    dt = config.physics_timestep
    kv_lin = config.servo_gain * ROBOT_MASS / dt
    kv_yaw = config.servo_gain * ROBOT_YAW_INERTIA / dt
    lines = [*_static_geoms(layout), *_marker_sites(config), *_mover_bodies(layout)]
    lines.append(_robot_body(config))
    worldbody = "\n    ".join(lines)
    sx, sy = layout.start
    return f"""<mujoco model="{layout.name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{_f(dt)}" integrator="implicitfast" gravity="0 0 0"
          iterations="{config.solver_iterations}" ls_iterations="{config.solver_ls_iterations}"/>
  <size memory="1M"/>
  <custom><numeric name="max_geom_pairs" data="{config.max_geom_pairs}"/></custom>
  <visual><global offwidth="640" offheight="480"/></visual>
  <asset>
    <material name="floor" rgba="0.85 0.85 0.82 1"/>
    <material name="wall" rgba="0.45 0.45 0.5 1"/>
    <material name="obstacle" rgba="0.95 0.95 0.95 1"/>
    <material name="mover" rgba="0.2 0.4 0.9 1"/>
    <material name="robot" rgba="0.15 0.15 0.15 1"/>
    <material name="robot_shell" rgba="0.9 0.5 0.1 0.3"/>
    <material name="wheel" rgba="0.05 0.05 0.05 1"/>
    <material name="heading" rgba="0.9 0.1 0.1 1"/>
    <material name="start" rgba="0.1 0.7 0.2 0.5"/>
    <material name="waypoint" rgba="0.9 0.6 0.1 0.5"/>
  </asset>
  <worldbody>
    <light pos="{_f(half, half, 10)}" dir="0 0 -1" directional="true"/>
    {worldbody}
  </worldbody>
  <actuator>
    <velocity name="vx" joint="x" kv="{_f(kv_lin)}"/>
    <velocity name="vy" joint="y" kv="{_f(kv_lin)}"/>
    <velocity name="wz" joint="yaw" kv="{_f(kv_yaw)}"/>
  </actuator>
  <keyframe>
    <key name="start" qpos="{_f(sx, sy, layout.start_heading)}"/>
  </keyframe>
</mujoco>
"""


def _static_geoms(layout: SceneLayout) -> list[str]:
    """The floor, the four walls and the layout's boxes, one geom each."""
    size, height, wall = layout.arena_size, layout.obstacle_height, layout.wall_thickness
    half = size / 2
    obstacle = f'group="{GROUP_OBSTACLE}" {_OBSTACLE_BITS} condim="1"'
    lines = [
        f'<geom name="floor" type="plane" pos="{_f(half, half, 0)}" '
        f'size="{_f(half + wall, half + wall, 0.1)}" material="floor" group="{GROUP_FLOOR}" '
        f"{_NO_COLLISION}/>"
    ]
    walls = (
        ("wall_south", half, -wall / 2, half + wall, wall / 2),
        ("wall_north", half, size + wall / 2, half + wall, wall / 2),
        ("wall_west", -wall / 2, half, wall / 2, half),
        ("wall_east", size + wall / 2, half, wall / 2, half),
    )
    for name, x, y, hx, hy in walls:
        lines.append(
            f'<geom name="{name}" type="box" pos="{_f(x, y, height / 2)}" '
            f'size="{_f(hx, hy, height / 2)}" material="wall" {obstacle}/>'
        )
    for i, (cx, cy, sx, sy) in enumerate(layout.boxes):
        lines.append(
            f'<geom name="box{i}" type="box" pos="{_f(cx, cy, height / 2)}" '
            f'size="{_f(sx / 2, sy / 2, height / 2)}" material="obstacle" {obstacle}/>'
        )
    return lines


def _marker_sites(config: SceneConfig) -> list[str]:
    """Sites (no collision) at the start and the tour's waypoints, of the goal radius."""
    layout, robot = config.layout, config.robot
    points = {"S": layout.start, **{f"P{k + 1}": p for k, p in enumerate(layout.waypoints)}}
    return [
        f'<site name="{name}" pos="{_f(px, py, 0.01)}" size="{_f(robot.goal_radius, 0.005)}" '
        f'type="cylinder" material="{"start" if name == "S" else "waypoint"}"/>'
        for name, (px, py) in points.items()
    ]


def _mover_bodies(layout: SceneLayout) -> list[str]:
    """One mocap body with a capsule geom per mover, at its nominal position."""
    mover = f'group="{GROUP_MOVER}" {_OBSTACLE_BITS} condim="1"'
    return [
        f'<body name="mover{i}" mocap="true" pos="{_f(mx, my, MOVER_HALF_LENGTH)}">'
        f'<geom name="mover{i}" type="capsule" '
        f'size="{_f(layout.mover_radius, MOVER_HALF_LENGTH)}" material="mover" {mover}/>'
        "</body>"
        for i, (mx, my) in enumerate(nominal_mover_positions(layout))
    ]


def _robot_body(config: SceneConfig) -> str:
    """The robot: planar joints, the collision sphere and the visual chassis and wheels."""
    robot = config.robot
    z_robot = robot.radius  # the sphere rests on the floor; sensors sit at its centre
    visual = f'group="{GROUP_VISUAL}" {_NO_COLLISION} mass="0"'
    wheel_y = robot.wheel_separation / 2
    return (
        f'<body name="robot" pos="0 0 {_f(z_robot)}">'
        f'<inertial pos="0 0 0" mass="{_f(ROBOT_MASS)}" '
        f'diaginertia="{_f(ROBOT_YAW_INERTIA, ROBOT_YAW_INERTIA, ROBOT_YAW_INERTIA)}"/>'
        '<joint name="x" type="slide" axis="1 0 0"/>'
        '<joint name="y" type="slide" axis="0 1 0"/>'
        '<joint name="yaw" type="hinge" axis="0 0 1"/>'
        f'<geom name="robot" type="sphere" size="{_f(robot.radius)}" material="robot_shell" '
        f'group="{GROUP_ROBOT}" {_ROBOT_BITS} condim="1" mass="0"/>'
        f'<geom name="chassis" type="cylinder" size="{_f(robot.radius, 0.06)}" '
        f'material="robot" {visual}/>'
        f'<geom name="wheel_left" type="cylinder" pos="{_f(0, wheel_y, -0.1)}" '
        f'euler="{_f(math.pi / 2, 0, 0)}" size="0.1 0.02" material="wheel" {visual}/>'
        f'<geom name="wheel_right" type="cylinder" pos="{_f(0, -wheel_y, -0.1)}" '
        f'euler="{_f(math.pi / 2, 0, 0)}" size="0.1 0.02" material="wheel" {visual}/>'
        f'<geom name="heading" type="box" pos="{_f(robot.radius * 0.6, 0, 0.07)}" '
        f'size="{_f(robot.radius * 0.4, 0.02, 0.01)}" material="heading" {visual}/>'
        "</body>"
    )


def nominal_mover_positions(layout: SceneLayout) -> np.ndarray:
    """``[M, 2]`` f32: the movers' positions in the MJCF (``layout.mover_starts``)."""
    return np.asarray(layout.mover_starts, np.float32).reshape(-1, 2)


def build_mj_model(config: SceneConfig) -> mujoco.MjModel:
    """Compile ``scene_xml(config)`` with MuJoCo."""
    return mujoco.MjModel.from_xml_string(scene_xml(config))
