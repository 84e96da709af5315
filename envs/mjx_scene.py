"""E1/E2 as MuJoCo MJX scenes: MJCF from the layout table, ray-cast ranges, the brax env.

The scene is generated from ``envs/layouts.py``: a floor, four wall boxes
around the 12 m x 12 m arena, the 13 static boxes, sites for ``S`` and ``P1..P6``,
E2's moving capsules as mocap bodies, and the robot: a body on planar joints
(slide x, slide y, hinge yaw) whose collision geom is a frictionless sphere of the
robot radius (MJX has no cylinder-box collision), with a cylinder-and-wheels visual.

Two fidelity modes behind one env (``SceneConfig.mode``):

- ``kinematic`` (default; the paper's constant-speed premise): the pose follows the
  exact arc of ``envs/robot.py`` and collisions are an exact geometric test of the
  robot sphere against the model's own box and capsule geoms at every sub-step (no
  ``mjx.step``: the obstacles are static or mocap, so nothing else moves).
- ``dynamic``: ``mjx.step`` physics, ``physics_substeps`` steps per 1 s action, the
  robot driven by velocity servos on its base joints (body-velocity commands turned
  into world-frame joint velocities at every physics step); collisions are MJX
  contacts with negative distance.

Ranges in both modes are five ``mjx.ray`` casts from the robot centre, the robot's
body excluded and the floor excluded by geom group; no hit or a hit beyond
``max_range`` reads ``max_range``.

Tasks (``SceneConfig.task``): ``tour`` is the evaluation task ``S -> P1 -> ... -> P6
-> S``: reaching a waypoint pays the goal reward and makes the next one the target
(the observation and the reward's potential always describe the current target);
reaching ``S`` again ends the episode with success. ``random-goals`` (training)
starts at a random free pose and draws each next target from free space,
``num_goals`` targets per episode.

Episodes, auto-reset, ``state.metrics`` and ``state.info`` follow ``envs/grid.py``:
``done`` ends an episode, ``info["truncation"]`` marks a time-out, ``obs`` is already
the first observation of the next episode, ``info["last_obs"]`` the true last one,
``info["last_pose"]`` its final pose, ``info["path"]`` its ``PathMetrics`` and
``info["legs"]`` its per-leg ``LegMetrics`` (all before any auto-reset).
``info["robot"]``, ``info["task"]`` (``TaskState``) and ``info["movers"]``
(``MoverState``) are the running episode's.
``state.metrics`` adds ``waypoint`` (an intermediate target reached) to the grid's
names; ``success`` is the whole task done. ``state.pipeline_state`` is the
``mjx.Data`` in dynamic mode and ``None`` in kinematic mode.

Known MJX 3.17 pitfalls handled here: ``mjx.ray`` needs a ``<material>`` in the model,
skips alpha-0 geoms and wants a static ``geomgroup`` tuple; after ``mjx.step`` the
geom poses are those before the step, so ``mjx.kinematics`` runs before casting;
contacts are read from ``d._impl.contact``; contype/conaffinity pair the robot with
obstacles only (mocap capsules never pair with the static boxes).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from functools import cached_property
from typing import NamedTuple

from envs import _quiet  # noqa: F401  (before mujoco.mjx: keeps its chatter off stdout)

# isort: split
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, State
from mujoco import mjx

from envs import robot as rb
from envs.layouts import Layout, get_layout

MODES = ("kinematic", "dynamic")
TASKS = ("tour", "random-goals")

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


def _mjx_promotion():
    """MJX 3.17 mixes bools and Python floats (``math.safe_div``), which strict dtype
    promotion rejects; its calls trace under standard promotion, ours stay strict."""
    return jax.numpy_dtype_promotion("standard")


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise ValueError(message)


def _default_robot() -> rb.RobotConfig:
    return rb.RobotConfig(distance_scale=12.0)


def _default_reward() -> rb.RewardConfig:
    """``RewardConfig``'s default with the Euclidean distance (see ``SceneConfig``)."""
    return rb.RewardConfig(distance="euclidean")


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """An E1/E2 env.

    Attributes:
      layout: the scene geometry (``envs.layouts.E1`` / ``E2``).
      mode: ``"kinematic"`` (exact arcs, geometric collisions) or ``"dynamic"``
        (``mjx.step`` physics with velocity servos).
      task: ``"tour"`` (S -> P1..P6 -> S) or ``"random-goals"``.
      robot, reward: the shared robot and reward configs (``envs/robot.py``). The
        reward's distance must be Euclidean here: ``random-goals`` (training) draws
        each goal from 329 candidate points (E1/E2 at ``goal_clearance = 1``), so a
        geodesic field per goal would cost about 19 MB and several seconds at every
        env build; E2's movers would not be in a static field anyway; and the 13
        boxes are convex and at least 1.8 m apart, so the straight line is a fair
        guide. The shaping stays exactly potential-based (policy-invariant); only its
        potential is less informed than on the grid maps.
      physics_substeps: ``mjx.step`` calls per action in dynamic mode (timestep =
        ``action_duration / physics_substeps``).
      servo_gain: velocity-servo stiffness as ``kv * timestep / mass``; the implicit
        integrator keeps any value stable and the tracking lag is ``1/(1+gain)`` of a
        speed change per physics step.
      solver_iterations, solver_ls_iterations: MJX constraint-solver limits (contacts
        only matter on the step that ends an episode).
      max_geom_pairs: MJX broad phase: per geom-type pair group, only this many
        candidate pairs nearest by bounding sphere reach the narrow phase (-1: all).
        A 12 m wall's bounding sphere covers half the arena, so the four walls can
        take four slots; the robot touches at most one box at a time (passages are
        >= 1.8 m) and a touched geom's bounding sphere always overlaps the robot, so
        7 leaves room for it and the two next nearest. Halves the collision cost.
      num_goals: targets per episode in ``random-goals``.
      min_goal_distance: a random target is drawn at least this far from the robot.
      goal_clearance: random starts and targets keep this distance from obstacles.
      mover_clearance: E2 capsules start at least this far (centre) from obstacles.
      mover_start_distance: ... and at least this far from the robot's start.
      auto_reset: start a fresh episode inside ``step`` when one ends.
    """

    layout: Layout = dataclasses.field(default_factory=lambda: get_layout("e1"))
    mode: str = "kinematic"
    task: str = "tour"
    robot: rb.RobotConfig = dataclasses.field(default_factory=_default_robot)
    reward: rb.RewardConfig = dataclasses.field(default_factory=_default_reward)
    physics_substeps: int = 8
    servo_gain: float = 50.0
    solver_iterations: int = 2
    solver_ls_iterations: int = 4
    max_geom_pairs: int = 7
    num_goals: int = 7
    min_goal_distance: float = 2.0
    goal_clearance: float = 1.0
    mover_clearance: float = 0.6
    mover_start_distance: float = 2.0
    auto_reset: bool = True

    def __post_init__(self):
        _check(isinstance(self.layout, Layout), f"layout must be a Layout, got {self.layout!r}")
        _check(self.mode in MODES, f"mode must be one of {MODES}, got {self.mode!r}")
        _check(self.task in TASKS, f"task must be one of {TASKS}, got {self.task!r}")
        _check(
            isinstance(self.robot, rb.RobotConfig),
            f"robot must be a RobotConfig, got {type(self.robot).__name__}",
        )
        _check(
            isinstance(self.reward, rb.RewardConfig),
            f"reward must be a RewardConfig, got {type(self.reward).__name__}",
        )
        _check(
            not (self.reward.uses_distance and self.reward.distance == "geodesic"),
            "the MJX scenes have no geodesic distance field (random goals, moving "
            "obstacles); use the reward's distance='euclidean'",
        )
        _check(
            isinstance(self.physics_substeps, int) and self.physics_substeps >= 1,
            f"physics_substeps must be an int >= 1, got {self.physics_substeps!r}",
        )
        _check(self.servo_gain > 0, f"servo_gain must be > 0, got {self.servo_gain}")
        _check(
            isinstance(self.solver_iterations, int) and self.solver_iterations >= 1,
            f"solver_iterations must be an int >= 1, got {self.solver_iterations!r}",
        )
        _check(
            isinstance(self.solver_ls_iterations, int) and self.solver_ls_iterations >= 1,
            f"solver_ls_iterations must be an int >= 1, got {self.solver_ls_iterations!r}",
        )
        _check(
            isinstance(self.max_geom_pairs, int)
            and (self.max_geom_pairs == -1 or self.max_geom_pairs >= 1),
            f"max_geom_pairs must be -1 or an int >= 1, got {self.max_geom_pairs!r}",
        )
        _check(
            isinstance(self.num_goals, int) and self.num_goals >= 1,
            f"num_goals must be an int >= 1, got {self.num_goals!r}",
        )
        _check(
            self.min_goal_distance >= 0,
            f"min_goal_distance must be >= 0, got {self.min_goal_distance}",
        )
        _check(
            self.goal_clearance > self.robot.radius,
            f"goal_clearance must exceed the robot radius {self.robot.radius}, "
            f"got {self.goal_clearance}",
        )
        _check(
            self.mover_clearance >= self.layout.mover_radius * math.sqrt(2),
            f"mover_clearance must be >= mover_radius * sqrt(2) "
            f"({self.layout.mover_radius * math.sqrt(2):.3f}), got {self.mover_clearance}",
        )
        _check(
            self.mover_start_distance >= 0,
            f"mover_start_distance must be >= 0, got {self.mover_start_distance}",
        )
        _check(
            self.robot.radius < 0.9,
            f"robot.radius must be < 0.9 m to fit the 1.8 m passages, got {self.robot.radius}",
        )

    @property
    def physics_timestep(self) -> float:
        return self.robot.action_duration / self.physics_substeps

    @property
    def num_legs(self) -> int:
        """Targets per episode: the tour's ``P1..P6, S`` or ``num_goals``."""
        return len(self.layout.tour) if self.task == "tour" else self.num_goals


def default_config(name: str = "e1") -> SceneConfig:
    """The defaults of scene ``name`` ("e1" or "e2")."""
    return SceneConfig(layout=get_layout(name))


def default_e1_config() -> SceneConfig:
    return default_config("e1")


def default_e2_config() -> SceneConfig:
    return default_config("e2")


# ---------------------------------------------------------------------------
# MJCF generation
# ---------------------------------------------------------------------------


def _f(*values: float) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def scene_xml(config: SceneConfig) -> str:
    """The MJCF text of the scene described by ``config.layout`` and ``config.robot``."""
    layout, robot = config.layout, config.robot
    size, height, wall = layout.arena_size, layout.obstacle_height, layout.wall_thickness
    half = size / 2
    z_robot = robot.radius  # the sphere rests on the floor; sensors sit at its centre
    dt = config.physics_timestep
    kv_lin = config.servo_gain * ROBOT_MASS / dt
    kv_yaw = config.servo_gain * ROBOT_YAW_INERTIA / dt
    obstacle = f'group="{GROUP_OBSTACLE}" {_OBSTACLE_BITS} condim="1"'
    mover = f'group="{GROUP_MOVER}" {_OBSTACLE_BITS} condim="1"'
    visual = f'group="{GROUP_VISUAL}" {_NO_COLLISION} mass="0"'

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
    points = {"S": layout.start, **{f"P{k + 1}": p for k, p in enumerate(layout.waypoints)}}
    for name, (px, py) in points.items():
        lines.append(
            f'<site name="{name}" pos="{_f(px, py, 0.01)}" size="{_f(robot.goal_radius, 0.005)}" '
            f'type="cylinder" material="{"start" if name == "S" else "waypoint"}"/>'
        )
    for i, (mx, my) in enumerate(nominal_mover_positions(layout)):
        lines.append(
            f'<body name="mover{i}" mocap="true" pos="{_f(mx, my, MOVER_HALF_LENGTH)}">'
            f'<geom name="mover{i}" type="capsule" '
            f'size="{_f(layout.mover_radius, MOVER_HALF_LENGTH)}" material="mover" {mover}/>'
            "</body>"
        )
    wheel_y = robot.wheel_separation / 2
    sx, sy = layout.start
    lines.append(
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
    worldbody = "\n    ".join(lines)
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


def nominal_mover_positions(layout: Layout) -> np.ndarray:
    """``[M, 2]`` f32: the movers' positions in the MJCF (``layout.mover_starts``)."""
    return np.asarray(layout.mover_starts, np.float32).reshape(-1, 2)


def build_mj_model(config: SceneConfig) -> mujoco.MjModel:
    """Compile ``scene_xml(config)`` with MuJoCo."""
    return mujoco.MjModel.from_xml_string(scene_xml(config))


# ---------------------------------------------------------------------------
# Pure geometry: clearance, movers
# ---------------------------------------------------------------------------


class SceneGeometry(NamedTuple):
    """Collision geometry read back from the compiled model (all f32 device arrays).

    box_pos: ``[B, 3]`` centres; box_rot: ``[B, 3, 3]`` world-from-box rotations;
    box_half: ``[B, 3]`` half sizes (walls and static boxes). mover_z: ``[]`` centre
    height of the capsules; mover_half_length, mover_radius: ``[]``; robot_z: ``[]``
    height of the robot centre; robot_radius: ``[]``.
    """

    box_pos: jax.Array
    box_rot: jax.Array
    box_half: jax.Array
    mover_z: jax.Array
    mover_half_length: jax.Array
    mover_radius: jax.Array
    robot_z: jax.Array
    robot_radius: jax.Array


def scene_geometry(mj_model: mujoco.MjModel, num_movers: int) -> SceneGeometry:
    """Collect the static boxes and the capsule sizes from ``mj_model`` (host side)."""
    data = mujoco.MjData(mj_model)
    mujoco.mj_kinematics(mj_model, data)
    boxes = [
        i
        for i in range(mj_model.ngeom)
        if mj_model.geom_type[i] == mujoco.mjtGeom.mjGEOM_BOX
        and mj_model.geom_group[i] == GROUP_OBSTACLE
        and mj_model.body_mocapid[mj_model.geom_bodyid[i]] < 0
    ]
    robot_geom = mj_model.geom("robot").id
    if num_movers:
        capsule = mj_model.geom("mover0").id
        mover_z = data.geom_xpos[capsule, 2]
        mover_size = mj_model.geom_size[capsule]
    else:
        mover_z, mover_size = 0.0, np.array([0.0, 0.0, 0.0])
    f32 = lambda a: jnp.asarray(np.asarray(a), dtype=jnp.float32)
    return SceneGeometry(
        box_pos=f32(data.geom_xpos[boxes]),
        box_rot=f32(data.geom_xmat[boxes].reshape(-1, 3, 3)),
        box_half=f32(mj_model.geom_size[boxes]),
        mover_z=f32(mover_z),
        mover_half_length=f32(mover_size[1]),
        mover_radius=f32(mover_size[0]),
        robot_z=f32(data.geom_xpos[robot_geom, 2]),
        robot_radius=f32(mj_model.geom_size[robot_geom, 0]),
    )


def robot_clearance(geometry: SceneGeometry, xy: jax.Array, mover_xy: jax.Array) -> jax.Array:
    """Signed surface distance of the robot sphere to the nearest box or capsule, metres.

    Exact 3-D sphere-box (in each box's frame) and sphere-capsule (point-segment)
    distances; negative means overlap.

    Args:
      geometry: the scene's ``SceneGeometry``.
      xy: ``[2]`` f32 robot centre; mover_xy: ``[M, 2]`` f32 capsule centres.
    Returns:
      ``[]`` f32.
    """
    centre = jnp.concatenate([xy, geometry.robot_z[None]])
    local = jnp.einsum("bji,bj->bi", geometry.box_rot, centre[None, :] - geometry.box_pos)
    excess = jnp.abs(local) - geometry.box_half  # [B, 3]
    outside = jnp.linalg.norm(jnp.maximum(excess, 0.0), axis=-1)
    inside = jnp.minimum(jnp.max(excess, axis=-1), 0.0)
    box_dist = jnp.min(outside + inside) - geometry.robot_radius
    if mover_xy.shape[0] == 0:
        return box_dist
    # Vertical capsules: the closest point of the axis is the robot height clipped.
    dz = jnp.maximum(jnp.abs(geometry.robot_z - geometry.mover_z) - geometry.mover_half_length, 0.0)
    planar = jnp.linalg.norm(mover_xy - xy[None, :], axis=-1)
    mover_dist = jnp.sqrt(planar**2 + dz**2) - geometry.mover_radius - geometry.robot_radius
    return jnp.minimum(box_dist, jnp.min(mover_dist))


class MoverState(NamedTuple):
    """E2's moving capsules: ``pos [M, 2]`` f32 centres, ``vel [M, 2]`` f32 m/s."""

    pos: jax.Array
    vel: jax.Array


def move_movers(
    movers: MoverState,
    box_lo: jax.Array,
    box_hi: jax.Array,
    arena_size: float,
    radius: float,
    dt: float,
    num_steps: int,
) -> tuple[jax.Array, MoverState]:
    """Advance the capsules ``num_steps`` times by ``dt``, bouncing off walls and boxes.

    A capsule that would enter a box (grown by its radius, square corners, so it never
    touches the real box) stays put for that sub-step and reverses the velocity
    component(s) along which it approached; at a wall it reflects. Speed is constant.

    Args:
      movers: ``MoverState`` with ``[M, 2]`` arrays.
      box_lo, box_hi: ``[B, 2]`` f32 corners of the static boxes.
    Returns:
      ``(trajectory [num_steps + 1, M, 2] f32`` positions at ``t = 0, dt, ...``, the new
      ``MoverState``).
    """
    lo_wall, hi_wall = radius, arena_size - radius
    grown_lo, grown_hi = box_lo - radius, box_hi + radius

    def substep(state: MoverState, _):
        pos, vel = state
        new = pos + vel * dt
        # Reflect at the walls.
        below, above = new < lo_wall, new > hi_wall
        new = jnp.where(below, 2 * lo_wall - new, jnp.where(above, 2 * hi_wall - new, new))
        vel = jnp.where(below | above, -vel, vel)
        # Bounce off boxes: [M, B, 2] tests.
        inside = jnp.all((new[:, None] > grown_lo) & (new[:, None] < grown_hi), axis=-1)
        was_out = (pos[:, None] <= grown_lo) | (pos[:, None] >= grown_hi)
        flip = jnp.any(inside[..., None] & was_out, axis=1)  # [M, 2]
        hit = jnp.any(inside, axis=1)  # [M]
        flip = flip | (hit[:, None] & ~jnp.any(flip, axis=-1, keepdims=True))
        vel = jnp.where(flip, -vel, vel)
        new = jnp.where(hit[:, None], pos, new)
        return MoverState(new, vel), new

    final, path = jax.lax.scan(substep, movers, None, length=num_steps)
    return jnp.concatenate([movers.pos[None], path], axis=0), final


# ---------------------------------------------------------------------------
# Task bookkeeping
# ---------------------------------------------------------------------------


class TaskState(NamedTuple):
    """The running task: target ``[2]`` f32, leg ``[]`` i32 (index of the current
    target), leg_steps ``[L]`` i32 and leg_length ``[L]`` f32 (metres) so far."""

    target: jax.Array
    leg: jax.Array
    leg_steps: jax.Array
    leg_length: jax.Array


class LegMetrics(NamedTuple):
    """Per-leg metrics of an episode: ``steps [L]`` i32, ``length [L]`` f32 metres,
    ``reached [L]`` bool (leg ``k`` ends at the k-th target of the task)."""

    steps: jax.Array
    length: jax.Array
    reached: jax.Array


# ---------------------------------------------------------------------------
# The env
# ---------------------------------------------------------------------------


class MjxSceneEnv(Env):
    """An E1/E2 path-planning env (module docstring) behind brax's ``Env`` contract.

    ``action_size`` is the number of discrete actions (an int action in
    ``[0, action_size)``); ``observation_size`` is ``O`` of ``envs/robot.py``.
    Introspection: ``mj_model`` (the ``mujoco.MjModel``), ``mjx_model``, ``layout``,
    ``ranges_at``, ``collides_at``, ``clearance_at``, ``tour_points``.
    """

    def __init__(self, config: SceneConfig):
        self.config = config
        layout = config.layout
        self.layout = layout
        self.mj_model = build_mj_model(config)
        self.mjx_model = mjx.put_model(self.mj_model)
        self.robot_body = int(self.mj_model.body("robot").id)
        self.num_movers = layout.num_movers
        self.mover_geoms = np.asarray(
            [self.mj_model.geom(f"mover{i}").id for i in range(layout.num_movers)], np.int32
        )
        self.mover_mocap = np.asarray(
            [
                self.mj_model.body_mocapid[self.mj_model.body(f"mover{i}").id]
                for i in range(layout.num_movers)
            ],
            np.int32,
        )
        self.geometry = scene_geometry(self.mj_model, layout.num_movers)
        boxes = layout.box_array
        self._box_lo = jnp.asarray(boxes[:, :2] - boxes[:, 2:] / 2)
        self._box_hi = jnp.asarray(boxes[:, :2] + boxes[:, 2:] / 2)
        self.tour_points = np.asarray(layout.tour, np.float32)  # [L, 2]
        self._tour = jnp.asarray(self.tour_points)
        self._goal_table = jnp.asarray(layout.free_points(config.goal_clearance))
        self._mover_table = jnp.asarray(layout.free_points(config.mover_clearance))
        self.nominal_movers = nominal_mover_positions(layout)
        self._nominal_movers = jnp.asarray(self.nominal_movers)
        self._sensor_offsets = jnp.asarray(config.robot.sensor_angles, jnp.float32)
        # Geom poses at the model's rest state: the static part of every ray cast.
        data = mujoco.MjData(self.mj_model)
        mujoco.mj_kinematics(self.mj_model, data)
        template = mjx.make_data(self.mjx_model)
        self._ray_data = template.replace(
            geom_xpos=jnp.asarray(data.geom_xpos, jnp.float32),
            geom_xmat=jnp.asarray(data.geom_xmat.reshape(-1, 3, 3), jnp.float32),
        )
        self._data_template = template if config.mode == "dynamic" else None
        # The tour always starts at S: its static ranges are a constant, and a reset
        # only casts at the movers (half the cost of a step under auto-reset).
        start = jnp.asarray([*layout.start, layout.start_heading], jnp.float32)
        self._start_pose = start
        self._start_static_ranges = jax.jit(
            lambda p: self._cast(self._ray_data, p, STATIC_GEOMGROUP)
        )(start)

    # -- geometry ------------------------------------------------------------

    def _frame_with_movers(self, data: mjx.Data, mover_xy: jax.Array) -> mjx.Data:
        """``data`` with the capsule geoms moved to ``mover_xy [M, 2]``."""
        if self.num_movers == 0:
            return data
        z = jnp.broadcast_to(self.geometry.mover_z, (self.num_movers, 1))
        xpos = data.geom_xpos.at[self.mover_geoms].set(jnp.concatenate([mover_xy, z], axis=-1))
        return data.replace(geom_xpos=xpos)

    def _cast(
        self, data: mjx.Data, pose: jax.Array, geomgroup: tuple[bool, ...] = RAY_GEOMGROUP
    ) -> jax.Array:
        """Five ``mjx.ray`` casts from ``pose [3]`` in the geom frame of ``data`` -> ``[S]``."""
        max_range = self.config.robot.max_range
        angles = pose[2] + self._sensor_offsets
        origin = jnp.stack([pose[0], pose[1], self.geometry.robot_z])
        dirs = jnp.stack([jnp.cos(angles), jnp.sin(angles), jnp.zeros_like(angles)], axis=-1)

        def one(direction):
            with _mjx_promotion():
                dist, _ = mjx.ray(
                    self.mjx_model,
                    data,
                    origin,
                    direction,
                    geomgroup,
                    True,
                    self.robot_body,
                )
            return dist

        dist = jax.vmap(one)(dirs)
        return jnp.where((dist < 0) | (dist > max_range), max_range, dist).astype(jnp.float32)

    def _ranges(self, pose: jax.Array, mover_xy: jax.Array) -> jax.Array:
        return self._cast(self._frame_with_movers(self._ray_data, mover_xy), pose)

    def _movers_for(self, mover_xy, batch_shape) -> jax.Array:
        """``mover_xy`` ``[M, 2]`` or ``[..., M, 2]`` (default nominal) -> ``[P, M, 2]``."""
        movers = self._nominal_movers if mover_xy is None else jnp.asarray(mover_xy, jnp.float32)
        movers = jnp.broadcast_to(movers, (*batch_shape, self.num_movers, 2))
        return movers.reshape(math.prod(batch_shape), self.num_movers, 2)

    @cached_property
    def _batched_ranges(self):
        return jax.jit(jax.vmap(self._ranges))

    @cached_property
    def _batched_clearance(self):
        return jax.jit(jax.vmap(lambda xy, m: robot_clearance(self.geometry, xy, m)))

    def scene_drawing(self) -> dict:
        """Keyword arguments of ``envs.render.render_topdown`` that draw this scene."""
        return {**scene_drawing(self.config.layout), "goal_radius": self.config.robot.goal_radius}

    def ranges_at(self, pose: jax.Array, mover_xy: jax.Array | None = None) -> jax.Array:
        """True ranges (metres) for poses ``[..., 3]`` -> ``[..., S]`` f32.

        Movers stand at ``mover_xy`` (``[M, 2]`` or ``[..., M, 2]`` matching the poses;
        default: their positions in the MJCF).
        """
        pose = jnp.asarray(pose, jnp.float32)
        batch = pose.shape[:-1]
        out = self._batched_ranges(pose.reshape(-1, 3), self._movers_for(mover_xy, batch))
        return out.reshape(batch + (self.config.robot.num_sensors,))

    def clearance_at(self, xy: jax.Array, mover_xy: jax.Array | None = None) -> jax.Array:
        """Signed robot-surface clearance (metres) at positions ``[..., 2]`` (or poses
        ``[..., 3]``) -> ``[...]`` f32; movers as in ``ranges_at``."""
        xy = jnp.asarray(xy, jnp.float32)[..., :2]
        batch = xy.shape[:-1]
        out = self._batched_clearance(xy.reshape(-1, 2), self._movers_for(mover_xy, batch))
        return out.reshape(batch)

    def collides_at(self, xy: jax.Array, mover_xy: jax.Array | None = None) -> jax.Array:
        """Whether the robot at positions ``[..., 2]`` (or poses) overlaps an obstacle."""
        return self.clearance_at(xy, mover_xy) < 0

    def check_gamma(self, gamma: float) -> None:
        """ValueError when the reward is shaped with another discount than the learner's
        ``gamma`` (the agents' ``make_train`` calls this)."""
        rb.check_learner_gamma(self.config.reward, gamma)

    # -- brax Env contract -----------------------------------------------------

    @property
    def observation_size(self) -> int:
        return self._observation_size

    @cached_property
    def _observation_size(self) -> int:
        return int(jax.eval_shape(self.reset, jax.random.key(0)).obs.shape[-1])

    @property
    def action_size(self) -> int:
        return self.config.robot.num_actions

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        return self.config.robot.action_duration

    # -- episode pieces ----------------------------------------------------------

    def _draw_point(self, key: jax.Array, table: jax.Array, away_from: jax.Array, min_dist):
        """A point of ``table [P, 2]`` at least ``min_dist`` from ``away_from [2]``.

        Sixteen candidates; the first far enough wins, else the farthest (so the draw
        never loops and never fails).
        """
        idx = jax.random.randint(key, (16,), 0, table.shape[0])
        cand = table[idx]
        dist = jnp.linalg.norm(cand - away_from[None, :], axis=-1)
        ok = dist >= min_dist
        pick = jnp.where(jnp.any(ok), jnp.argmax(ok), jnp.argmax(dist))
        return cand[pick]

    def _new_movers(self, key: jax.Array, robot_xy: jax.Array) -> MoverState:
        if self.num_movers == 0:
            empty = jnp.zeros((0, 2), jnp.float32)
            return MoverState(empty, empty)
        pos_key, dir_key = jax.random.split(key)
        keys = jax.random.split(pos_key, self.num_movers)
        pos = jax.vmap(
            lambda k: self._draw_point(
                k, self._mover_table, robot_xy, self.config.mover_start_distance
            )
        )(keys)
        heading = jax.random.uniform(dir_key, (self.num_movers,), jnp.float32, -jnp.pi, jnp.pi)
        speed = self.layout.mover_speed
        vel = speed * jnp.stack([jnp.cos(heading), jnp.sin(heading)], axis=-1)
        return MoverState(pos.astype(jnp.float32), vel.astype(jnp.float32))

    def _first_target(self, key: jax.Array, pose: jax.Array) -> jax.Array:
        if self.config.task == "tour":
            return self._tour[0]
        return self._draw_point(key, self._goal_table, pose[:2], self.config.min_goal_distance)

    def _next_target(self, key: jax.Array, task: TaskState, pose: jax.Array) -> jax.Array:
        if self.config.task == "tour":
            return self._tour[jnp.minimum(task.leg + 1, self._tour.shape[0] - 1)]
        return self._draw_point(key, self._goal_table, pose[:2], self.config.min_goal_distance)

    def _physics_data(self, pose: jax.Array, movers: MoverState) -> mjx.Data:
        data = self._data_template
        qpos = data.qpos.at[:3].set(pose)
        mocap = data.mocap_pos
        if self.num_movers:
            z = jnp.broadcast_to(self.geometry.mover_z, (self.num_movers, 1))
            mocap = mocap.at[self.mover_mocap].set(jnp.concatenate([movers.pos, z], axis=-1))
        return data.replace(qpos=qpos, qvel=jnp.zeros_like(data.qvel), mocap_pos=mocap)

    def _reset_physics(
        self, data: mjx.Data, done: jax.Array, pose: jax.Array, movers: MoverState
    ) -> mjx.Data:
        """Where ``done``, put ``data`` back to rest at ``pose`` with the movers placed.

        Only the state that ``mjx.step`` reads is reset; every other field of
        ``mjx.Data`` is recomputed from it by the next step (a select over the whole
        pytree would cost as much as a physics step at large batch sizes).
        """
        fresh = self._physics_data(pose, movers)
        return data.replace(
            qpos=jnp.where(done, fresh.qpos, data.qpos),
            qvel=jnp.where(done, fresh.qvel, data.qvel),
            act=jnp.where(done, fresh.act, data.act),
            qacc_warmstart=jnp.where(done, fresh.qacc_warmstart, data.qacc_warmstart),
            mocap_pos=jnp.where(done, fresh.mocap_pos, data.mocap_pos),
            time=jnp.where(done, fresh.time, data.time),
        )

    def _new_episode(
        self, key: jax.Array, pose: jax.Array | None = None, movers: MoverState | None = None
    ):
        """A fresh episode: (robot state, obs, task, movers, physics data or None).

        ``pose`` / ``movers`` given: start there instead of drawing them.
        """
        pose_key, heading_key, target_key, mover_key, noise_key = jax.random.split(key, 5)
        config = self.config
        at_start = pose is None and config.task == "tour"
        if pose is not None:
            pose = jnp.asarray(pose, jnp.float32)
        elif at_start:
            pose = self._start_pose
        else:
            xy = self._goal_table[jax.random.randint(pose_key, (), 0, self._goal_table.shape[0])]
            heading = jax.random.uniform(heading_key, (), jnp.float32, -jnp.pi, jnp.pi)
            pose = jnp.concatenate([xy, heading[None]])
        target = self._first_target(target_key, pose)
        if movers is None:
            movers = self._new_movers(mover_key, pose[:2])
        else:
            movers = MoverState(
                jnp.asarray(movers.pos, jnp.float32).reshape(self.num_movers, 2),
                jnp.asarray(movers.vel, jnp.float32).reshape(self.num_movers, 2),
            )
        if at_start:
            ranges = self._start_static_ranges
            if self.num_movers:
                frame = self._frame_with_movers(self._ray_data, movers.pos)
                ranges = jnp.minimum(ranges, self._cast(frame, pose, MOVER_GEOMGROUP))
        else:
            ranges = self._ranges(pose, movers.pos)
        robot_state, obs = rb.robot_reset(config.robot, pose, target, noise_key, lambda _: ranges)
        legs = config.num_legs
        task = TaskState(
            target=target,
            leg=jnp.zeros((), jnp.int32),
            leg_steps=jnp.zeros((legs,), jnp.int32),
            leg_length=jnp.zeros((legs,), jnp.float32),
        )
        data = self._physics_data(pose, movers) if config.mode == "dynamic" else None
        return robot_state, obs, task, movers, data

    def reset(self, rng: jax.Array) -> State:
        """Start an episode. ``rng``: a PRNG key. Returns a ``State`` with ``obs [O]`` f32."""
        return self.reset_at(rng)

    def reset_at(
        self, rng: jax.Array, pose: jax.Array | None = None, movers: MoverState | None = None
    ) -> State:
        """``reset``, optionally from a given ``pose [3]`` and/or ``MoverState`` ``[M, 2]``.

        The task's first target is still the task's (``P1`` for the tour, a random
        one otherwise); later auto-resets draw fresh episodes as usual.
        """
        episode_key, carry_key = jax.random.split(rng)
        robot_state, obs, task, movers, data = self._new_episode(episode_key, pose, movers)
        zero = jnp.zeros((), jnp.float32)
        info = {
            "robot": robot_state,
            "task": task,
            "movers": movers,
            "key": carry_key,
            "truncation": zero,
            "last_obs": obs,
            "last_pose": robot_state.pose,
            "path": robot_state.metrics,
            "legs": _leg_metrics(task),
        }
        metrics = {name: zero for name in METRIC_NAMES}
        return State(
            pipeline_state=data, obs=obs, reward=zero, done=zero, metrics=metrics, info=info
        )

    # -- transitions -----------------------------------------------------------

    def _kinematic_transition(self, robot_state, action, target, mover_path, key):
        """``robot_step`` with the exact clearance test; ``mover_path [K + 1, M, 2]``."""
        geometry = self.geometry

        def collides_fn(poses):  # [K, 3] at t_1..t_K, movers at the same times
            return jax.vmap(lambda p, m: robot_clearance(geometry, p[:2], m) < 0)(
                poses, mover_path[1:]
            )

        return rb.robot_step(
            self.config.robot,
            self.config.reward,
            robot_state,
            action,
            target,
            key,
            lambda p: self._ranges(p, mover_path[-1]),
            collides_fn,
        )

    def _dynamic_transition(self, data, robot_state, action, target, mover_path, key):
        """``physics_substeps`` ``mjx.step`` calls, then the shared reward/metrics logic."""
        config, model = self.config, self.mjx_model
        dt = config.physics_timestep
        v, omega = rb.action_velocity(config.robot, action)
        # Chord speed of one physics step along its mid heading: a servo that tracks
        # it exactly reproduces the arc of envs/robot.py at the step ends.
        chord = v * jnp.sinc(omega * dt / (2 * jnp.pi))
        z = jnp.broadcast_to(self.geometry.mover_z, (self.num_movers, 1))

        def physics_step(d, mover_xy):
            heading = d.qpos[2] + omega * (dt / 2)
            ctrl = jnp.stack([chord * jnp.cos(heading), chord * jnp.sin(heading), omega])
            if self.num_movers:
                mocap = d.mocap_pos.at[self.mover_mocap].set(jnp.concatenate([mover_xy, z], -1))
                d = d.replace(mocap_pos=mocap)
            with _mjx_promotion():
                d = mjx.step(model, d.replace(ctrl=ctrl.astype(d.ctrl.dtype)))
            # mjx.step collides the pose it starts from (t_{k-1}).
            return d, (d.qpos[:3], _min_contact_distance(d) < 0)

        data, (poses, hits_before) = jax.lax.scan(physics_step, data, mover_path[:-1])
        # The end pose: mocap at t_K, fresh geom poses, one more collision pass.
        if self.num_movers:
            mocap = data.mocap_pos.at[self.mover_mocap].set(
                jnp.concatenate([mover_path[-1], z], -1)
            )
            data = data.replace(mocap_pos=mocap)
        with _mjx_promotion():
            data = mjx.collision(model, mjx.kinematics(model, data))
        hits = jnp.concatenate([hits_before[1:], (_min_contact_distance(data) < 0)[None]])
        poses = poses.at[:, 2].set(rb.wrap_angle(poses[:, 2]))
        out = transition_from_poses(
            config.robot,
            config.reward,
            robot_state,
            v,
            omega,
            poses,
            hits,
            target,
            key,
            lambda p: self._cast(data, p),
        )
        # Keep the physics state on the env's pose: yaw wrapped (a hinge has no limit,
        # so float32 would lose precision over long episodes) and, after a collision,
        # the robot back at its last free sub-step, at rest, as robot_step leaves it.
        qpos = data.qpos.at[2].set(rb.wrap_angle(data.qpos[2]))
        qpos = jnp.where(out.collided, qpos.at[:3].set(out.state.pose), qpos)
        qvel = jnp.where(out.collided, jnp.zeros_like(data.qvel), data.qvel)
        return out, data.replace(qpos=qpos, qvel=qvel)

    def _advance_task(
        self, out: rb.StepResult, task: TaskState, key: jax.Array, length_tm1: jax.Array
    ):
        """Turn ``robot_step``'s "target reached" into the task's leg switch or success.

        ``length_tm1``: ``[]`` f32 path length before the step (for the leg's length).
        At a switch the shaping term's ``Φ(s')`` becomes the new target's
        (``robot.continue_after_waypoint``); the returned ``out`` carries it.
        """
        config = self.config
        last_leg = config.num_legs - 1
        is_last = task.leg >= last_leg
        success = out.reached & is_last
        advance = out.reached & ~is_last
        terminated = out.collided | success
        metrics = out.state.metrics
        truncated = (metrics.num_steps >= config.robot.max_episode_steps) & ~terminated
        outcome = jnp.select(
            [success, out.collided, truncated],
            [rb.OUTCOME_SUCCESS, rb.OUTCOME_COLLISION, rb.OUTCOME_TIMEOUT],
            rb.OUTCOME_RUNNING,
        ).astype(jnp.int32)
        metrics = metrics._replace(outcome=outcome)
        pose = out.state.pose
        next_target = self._next_target(key, task, pose)
        target = jnp.where(advance, next_target, task.target)
        out = rb.continue_after_waypoint(
            config.reward, out, rb.target_distance(pose, target), advance
        )
        robot_state = out.state._replace(metrics=metrics)
        obs = jnp.where(
            advance,
            rb.observation(config.robot, pose, target, out.ranges, robot_state.velocity),
            out.obs,
        )
        travelled = metrics.path_length - length_tm1
        leg = task.leg
        new_task = TaskState(
            target=target,
            leg=jnp.where(advance, leg + 1, leg),
            leg_steps=task.leg_steps.at[leg].add(1),
            leg_length=task.leg_length.at[leg].add(travelled),
        )
        legs = LegMetrics(
            steps=new_task.leg_steps,
            length=new_task.leg_length,
            reached=jnp.arange(config.num_legs) < leg + out.reached.astype(jnp.int32),
        )
        return out, robot_state, obs, new_task, legs, success, advance, terminated, truncated

    def step(self, state: State, action: jax.Array) -> State:
        """One action for one env; see the module docstring for auto-reset and info."""
        config = self.config
        info = state.info
        key, noise_key, task_key, reset_key = jax.random.split(info["key"], 4)
        action = jnp.asarray(action).astype(jnp.int32)
        robot_state, task, movers = info["robot"], info["task"], info["movers"]
        dynamic = config.mode == "dynamic"
        num_sub = config.physics_substeps if dynamic else config.robot.num_substeps
        if self.num_movers:
            mover_path, movers = move_movers(
                movers,
                self._box_lo,
                self._box_hi,
                self.layout.arena_size,
                self.layout.mover_radius,
                config.robot.action_duration / num_sub,
                num_sub,
            )
        else:
            mover_path = jnp.zeros((num_sub + 1, 0, 2), jnp.float32)
        if dynamic:
            out, data = self._dynamic_transition(
                state.pipeline_state, robot_state, action, task.target, mover_path, noise_key
            )
        else:
            out = self._kinematic_transition(
                robot_state, action, task.target, mover_path, noise_key
            )
            data = None
        out, robot_state, obs, task, legs, success, advance, terminated, truncated = (
            self._advance_task(out, task, task_key, robot_state.metrics.path_length)
        )
        done = terminated | truncated
        f32 = lambda b: b.astype(jnp.float32)
        metrics = {
            "reward_collision": out.parts.collision,
            "reward_goal": out.parts.goal,
            "reward_safety": out.parts.safety,
            "reward_progress": out.parts.progress,
            "reward_shaping": out.parts.shaping,
            "success": f32(success),
            "collision": f32(out.collided),
            "timeout": f32(truncated),
            "waypoint": f32(advance),
        }
        last_obs, last_pose, path = obs, robot_state.pose, robot_state.metrics
        if config.auto_reset:
            fresh_robot, fresh_obs, fresh_task, fresh_movers, _ = self._new_episode(reset_key)
            robot_state, obs, task, movers = rb.where_done(
                done,
                (fresh_robot, fresh_obs, fresh_task, fresh_movers),
                (robot_state, obs, task, movers),
            )
            if dynamic:
                data = self._reset_physics(data, done, robot_state.pose, movers)
        # Keep keys that wrappers added (brax's EpisodeWrapper adds "steps", ...).
        new_info = {
            **info,
            "robot": robot_state,
            "task": task,
            "movers": movers,
            "key": key,
            "truncation": f32(truncated),
            "last_obs": last_obs,
            "last_pose": last_pose,
            "path": path,
            "legs": legs,
        }
        return state.replace(
            pipeline_state=data,
            obs=obs,
            reward=out.reward,
            done=f32(done),
            metrics=metrics,
            info=new_info,
        )


METRIC_NAMES = (
    "reward_collision",
    "reward_goal",
    "reward_safety",
    "reward_progress",
    "reward_shaping",
    "success",
    "collision",
    "timeout",
    "waypoint",
)


def _leg_metrics(task: TaskState) -> LegMetrics:
    return LegMetrics(task.leg_steps, task.leg_length, jnp.zeros_like(task.leg_steps, bool))


def transition_from_poses(
    config: rb.RobotConfig,
    reward: rb.RewardConfig,
    state: rb.RobotState,
    v: jax.Array,
    omega: jax.Array,
    poses: jax.Array,
    hits: jax.Array,
    target: jax.Array,
    key: jax.Array,
    ranges_fn: rb.RangesFn,
) -> rb.StepResult:
    """``robot.robot_step``'s rules for sub-step poses that come from physics.

    Same conventions as ``robot_step`` (stop at the last free sub-step, a target
    reached before the first collision wins, safe state on the true ranges), except
    that the path is the polyline through the physics poses: the goal test is the
    exact closest point of that polyline, and its length is the travelled distance.

    Args:
      config, reward: static configs; state: ``RobotState`` before the action.
      v, omega: ``[]`` f32 commanded speeds; poses: ``[K, 3]`` f32 physics poses at the
      ends of the K physics steps; hits: ``[K]`` bool, collision at each of them.
      target: ``[2]`` f32; key: range-noise key; ranges_fn: ``pose [3] -> [S]``.
    Returns:
      ``robot.StepResult``.
    """
    num = poses.shape[0]
    collided_any = jnp.any(hits)
    num_free = jnp.where(collided_any, jnp.argmax(hits), num)  # free sub-steps
    stop_pose = jnp.where(num_free > 0, poses[jnp.maximum(num_free - 1, 0)], state.pose)
    points = jnp.concatenate([state.pose[None, :2], poses[:, :2]], axis=0)
    start, end = points[:-1], points[1:]
    seg = end - start
    seg_len2 = jnp.sum(seg * seg, axis=-1)
    along = jnp.clip(
        jnp.sum((target[None, :] - start) * seg, axis=-1) / jnp.maximum(seg_len2, 1e-12), 0.0, 1.0
    )
    seg_dist = jnp.linalg.norm(target[None, :] - (start + along[:, None] * seg), axis=-1)
    valid = jnp.arange(num) < num_free
    closest = jnp.minimum(
        jnp.min(jnp.where(valid, seg_dist, jnp.inf)), jnp.linalg.norm(target - state.pose[:2])
    )
    reached = closest <= config.goal_radius
    travelled = jnp.sum(jnp.where(valid, jnp.sqrt(seg_len2), 0.0))
    return rb.finish_step(
        config, reward, state, v, omega, stop_pose, collided_any, reached, travelled,
        target, key, ranges_fn,
    )  # fmt: skip


def _min_contact_distance(data: mjx.Data) -> jax.Array:
    """Smallest signed distance over the model's contact candidates, ``[]`` f32."""
    contact = data._impl.contact
    if contact.dist.shape[0] == 0:
        return jnp.asarray(jnp.inf, jnp.float32)
    return jnp.min(contact.dist)


def make_env(config: SceneConfig) -> MjxSceneEnv:
    """Registry factory: ``SceneConfig -> MjxSceneEnv``."""
    return MjxSceneEnv(config)


# ---------------------------------------------------------------------------
# Pictures (host side)
# ---------------------------------------------------------------------------


def render_scene(
    path,
    layout: Layout,
    *,
    trajectories=None,
    mover_paths: np.ndarray | None = None,
    goal_radius: float | None = 0.5,
    title: str | None = None,
    **kwargs,
):
    """Top-down PNG of E1/E2 (the paper's Figs. 10-11) through ``envs.render``.

    Args:
      path: output ``.png``.
      layout: the scene's ``Layout``.
      trajectories: label -> ``[T, 2+]`` robot positions.
      mover_paths: ``[T, M, 2]`` capsule centres over time (E2): drawn as thin lines
        with the capsule at its last position.
      goal_radius, title, kwargs: passed on to ``envs.render.render_topdown``.
    Returns:
      the ``Path`` written.
    """
    from envs import render

    scene = scene_drawing(layout)
    boxes, circles = scene.pop("boxes"), []
    trajectories = dict(trajectories or {})
    if mover_paths is not None and np.asarray(mover_paths).size:
        movers = np.asarray(mover_paths, dtype=float)
        for k in range(movers.shape[1]):
            trajectories[f"D{k + 1}"] = movers[:, k]
            x, y = movers[-1, k]
            circles.append(render.Circle(float(x), float(y), layout.mover_radius))
    scene["goal_radius"] = goal_radius
    return render.render_topdown(
        path,
        boxes=boxes,
        circles=circles,
        trajectories=trajectories,
        title=title or layout.name.upper(),
        **scene,
        **kwargs,
    )


def scene_drawing(layout: Layout) -> dict:
    """Keyword arguments of ``envs.render.render_topdown`` that draw the static scene:
    boxes (obstacles and walls), the start ``S``, the waypoints ``P1..P6``, the extent."""
    from envs import render

    size, wall = layout.arena_size, layout.wall_thickness
    boxes = [render.Box(cx, cy, sx, sy) for cx, cy, sx, sy in layout.boxes]
    boxes += [
        render.Box(size / 2, -wall / 2, size + 2 * wall, wall),
        render.Box(size / 2, size + wall / 2, size + 2 * wall, wall),
        render.Box(-wall / 2, size / 2, wall, size),
        render.Box(size + wall / 2, size / 2, wall, size),
    ]
    return {
        "boxes": boxes,
        "start": layout.start,
        "targets": {f"P{k + 1}": p for k, p in enumerate(layout.waypoints)},
        "extent": (-wall - 0.2, size + wall + 0.2, -wall - 0.2, size + wall + 0.2),
        "goal_radius": 0.5,
    }


def rollout_html(
    env: MjxSceneEnv, poses: np.ndarray, mover_xy: np.ndarray | None = None, height: int = 480
) -> str:
    """brax's HTML viewer page of a rollout: ``poses [T, 3]``, ``mover_xy [T, M, 2]``.

    Body poses come from MuJoCo's own ``mj_kinematics`` on ``env.mj_model``, so a
    kinematic-mode rollout (which has no ``mjx.Data``) renders the same way as a
    dynamic one.
    """
    import brax.base
    from brax.io import html, mjcf

    model = env.mj_model
    data = mujoco.MjData(model)
    poses = np.asarray(poses, dtype=float).reshape(-1, 3)
    movers = None if mover_xy is None else np.asarray(mover_xy, dtype=float)
    states = []
    for t, pose in enumerate(poses):
        data.qpos[:3] = pose
        if movers is not None and env.num_movers:
            data.mocap_pos[env.mover_mocap, :2] = movers[t]
            data.mocap_pos[env.mover_mocap, 2] = float(env.geometry.mover_z)
        mujoco.mj_kinematics(model, data)
        x = brax.base.Transform(pos=data.xpos[1:].copy(), rot=data.xquat[1:].copy())
        states.append(_ViewerState(x))
    with warnings.catch_warnings():
        # brax warns that its own System is unmaintained; the viewer still works.
        warnings.simplefilter("ignore", UserWarning)
        system = mjcf.load_model(model)
    return html.render(system, states, height=height)


class _ViewerState(NamedTuple):
    """The one field brax's HTML viewer reads from a state."""

    x: object
