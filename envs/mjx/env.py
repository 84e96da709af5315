"""The E1/E2 brax env on a MuJoCo MJX scene: ray-cast ranges, two modes, the tasks.

The scene is the MJCF of ``envs.mjx.mjcf`` (generated from ``envs/layouts.py``):
walls, the static boxes, E2's moving capsules as mocap bodies, and the robot, a body
on planar joints whose collision geom is a frictionless sphere of the robot radius.
The config is ``envs.mjx.config.SceneConfig``; the exact clearance and the capsules'
motion are in ``envs.mjx.geometry``.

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

The arrays that describe the scene an episode runs on (collision geometry, the
``mjx.Model``, the movers' bounce boxes, the tables of free points) travel as one
explicit ``SceneArrays`` value: ``MjxSceneEnv._scene`` returns it, and a step or a
reset passes it down to every helper that reads the scene. E1 and E2 have one scene,
so theirs is a constant; ``envs.scene_random`` gathers the episode's layout from a
pool instead, and reuses this step and reset unchanged.

Known MJX 3.17 pitfalls handled here: ``mjx.ray`` needs a ``<material>`` in the model,
skips alpha-0 geoms and wants a static ``geomgroup`` tuple; after ``mjx.step`` the
geom poses are those before the step, so ``mjx.kinematics`` runs before casting;
contacts are read from ``d._impl.contact``; contype/conaffinity pair the robot with
obstacles only (mocap capsules never pair with the static boxes); the model-side
ones (material, contype/conaffinity, geom groups) are set in ``envs.mjx.mjcf``.
"""

from __future__ import annotations

import math
from functools import cached_property
from typing import NamedTuple

from envs import _quiet  # noqa: F401  (before mujoco.mjx: keeps its chatter off stdout)

# isort: split
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import State
from mujoco import mjx

from envs import episode, render
from envs import robot as rb
from envs.mjx.config import SceneConfig
from envs.mjx.geometry import (
    MoverState,
    SceneGeometry,
    move_movers,
    patrol_movers,
    patrol_start,
    robot_clearance,
    scene_geometry,
)
from envs.mjx.mjcf import (
    MOVER_GEOMGROUP,
    RAY_GEOMGROUP,
    STATIC_GEOMGROUP,
    build_mj_model,
    nominal_mover_positions,
)
from envs.reward import RewardConfig


def _mjx_promotion():
    """MJX 3.17 mixes bools and Python floats (``math.safe_div``), which strict dtype
    promotion rejects; its calls trace under standard promotion, ours stay strict."""
    return jax.numpy_dtype_promotion("standard")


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


def fresh_task(target: jax.Array, num_legs: int) -> TaskState:
    """A task at its first leg toward ``target``, nothing travelled yet."""
    return TaskState(
        target=target,
        leg=jnp.zeros((), jnp.int32),
        leg_steps=jnp.zeros((num_legs,), jnp.int32),
        leg_length=jnp.zeros((num_legs,), jnp.float32),
    )


class LegMetrics(NamedTuple):
    """Per-leg metrics of an episode: ``steps [L]`` i32, ``length [L]`` f32 metres,
    ``reached [L]`` bool (leg ``k`` ends at the k-th target of the task)."""

    steps: jax.Array
    length: jax.Array
    reached: jax.Array


class PointTable(NamedTuple):
    """Points of free space to draw from: the first ``count`` rows of ``points``
    (``[P, 2]`` f32; ``count`` ``[]`` i32). A pooled scene pads every layout's table
    to one length ``P``, so ``count`` may be less than ``P``; a fixed scene's table
    is full."""

    points: jax.Array
    count: jax.Array


class SceneArrays(NamedTuple):
    """The arrays of the scene an episode runs on: everything a step or a reset reads
    that may differ from one episode's scene to another's.

    geometry: the exact clearance's ``SceneGeometry``; mjx_model: the ``mjx.Model``
    that ``mjx.step`` and ``mjx.ray`` run on; box_lo, box_hi: ``[B, 2]`` corners of
    the boxes the movers bounce off; goal_table: ``PointTable`` of random starts and
    targets; mover_table: ``PointTable`` of the movers' starts.
    """

    geometry: SceneGeometry
    mjx_model: mjx.Model
    box_lo: jax.Array
    box_hi: jax.Array
    goal_table: PointTable
    mover_table: PointTable


# ---------------------------------------------------------------------------
# The env
# ---------------------------------------------------------------------------


class MjxSceneEnv(episode.RobotEnv):
    """An E1/E2 path-planning env (module docstring) behind brax's ``Env`` contract.

    ``action_size`` is the number of discrete actions (an int action in
    ``[0, action_size)``); ``observation_size`` is ``O`` of ``envs/robot.py``.
    Introspection: ``mj_model`` (the ``mujoco.MjModel``), ``mjx_model``, ``geometry``
    (the built model's; a subclass's episodes may run on other ``SceneArrays``, see
    ``_scene``), ``layout``, ``ranges_at``, ``collides_at``, ``clearance_at``,
    ``tour_points``.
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
        # The scene of the model as built: E1/E2's only scene (``_scene``), and the
        # template whose box slots a pooled scene overwrites with each layout's.
        self._base_scene = SceneArrays(
            geometry=self.geometry,
            mjx_model=self.mjx_model,
            box_lo=jnp.asarray(boxes[:, :2] - boxes[:, 2:] / 2),
            box_hi=jnp.asarray(boxes[:, :2] + boxes[:, 2:] / 2),
            goal_table=_full_table(layout.free_points(config.goal_clearance)),
            mover_table=_full_table(layout.free_points(config.mover_clearance)),
        )
        self.tour_points = np.asarray(layout.tour, np.float32)  # [L, 2]
        self._tour = jnp.asarray(self.tour_points)
        self.patrol = layout.mover_motion == "patrol"
        if self.patrol:
            segments = np.asarray(layout.mover_patrols, np.float32).reshape(-1, 2, 2)
            self._patrol_a, self._patrol_b = (
                jnp.asarray(segments[:, 0]),
                jnp.asarray(segments[:, 1]),
            )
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
            lambda p: self._cast(self._base_scene, self._ray_data, p, STATIC_GEOMGROUP)
        )(start)

    # -- geometry ------------------------------------------------------------

    def _scene(self, layout: jax.Array | None = None) -> SceneArrays:
        """The ``SceneArrays`` of an episode on layout ``layout``.

        E1/E2 have a single layout, so this is the constant base scene whatever
        ``layout`` is. A pooled scene (``envs.scene_random``) overrides it to gather
        layout ``layout`` (``[]`` i32, the episode's ``info["layout"]``) from its pool.
        """
        return self._base_scene

    def _frame_with_movers(
        self, scene: SceneArrays, data: mjx.Data, mover_xy: jax.Array
    ) -> mjx.Data:
        """``data`` with the capsule geoms moved to ``mover_xy [M, 2]``."""
        if self.num_movers == 0:
            return data
        z = jnp.broadcast_to(scene.geometry.mover_z, (self.num_movers, 1))
        xpos = data.geom_xpos.at[self.mover_geoms].set(jnp.concatenate([mover_xy, z], axis=-1))
        return data.replace(geom_xpos=xpos)

    def _cast(
        self,
        scene: SceneArrays,
        data: mjx.Data,
        pose: jax.Array,
        geomgroup: tuple[bool, ...] = RAY_GEOMGROUP,
    ) -> jax.Array:
        """Five ``mjx.ray`` casts on ``scene``'s model from ``pose [3]`` in the geom
        frame of ``data`` -> ``[S]``."""
        max_range = self.config.robot.max_range
        angles = pose[2] + self._sensor_offsets
        origin = jnp.stack([pose[0], pose[1], scene.geometry.robot_z])
        dirs = jnp.stack([jnp.cos(angles), jnp.sin(angles), jnp.zeros_like(angles)], axis=-1)

        def one(direction):
            with _mjx_promotion():
                dist, _ = mjx.ray(
                    scene.mjx_model,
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

    def _ranges(self, scene: SceneArrays, pose: jax.Array, mover_xy: jax.Array) -> jax.Array:
        """True ranges ``[S]`` from ``pose [3]`` with the movers at ``mover_xy [M, 2]``:
        ``mjx.ray`` on the base scene's rest-state geom frame (a pooled scene, whose
        boxes differ per layout, overrides this)."""
        return self._cast(scene, self._frame_with_movers(scene, self._ray_data, mover_xy), pose)

    def _movers_for(self, mover_xy, batch_shape) -> jax.Array:
        """``mover_xy`` ``[M, 2]`` or ``[..., M, 2]`` (default nominal) -> ``[P, M, 2]``."""
        movers = self._nominal_movers if mover_xy is None else jnp.asarray(mover_xy, jnp.float32)
        movers = jnp.broadcast_to(movers, (*batch_shape, self.num_movers, 2))
        return movers.reshape(math.prod(batch_shape), self.num_movers, 2)

    @cached_property
    def _batched_ranges(self):
        return jax.jit(jax.vmap(lambda pose, m: self._ranges(self._scene(), pose, m)))

    @cached_property
    def _batched_clearance(self):
        return jax.jit(jax.vmap(lambda xy, m: robot_clearance(self._scene().geometry, xy, m)))

    def scene_drawing(self) -> dict:
        """Keyword arguments of ``envs.render.render_topdown`` that draw this scene."""
        return {
            **render.scene_drawing(self.config.layout),
            "goal_radius": self.config.robot.goal_radius,
        }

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

    # -- brax Env contract -----------------------------------------------------

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        return self.config.robot.action_duration

    # -- episode pieces ----------------------------------------------------------

    def _draw_point(
        self,
        key: jax.Array,
        table: PointTable,
        away_from: jax.Array,
        min_dist,
        avoid: jax.Array | None = None,
    ):
        """A point of ``table`` at least ``min_dist`` from ``away_from [2]`` and, when
        ``avoid [P, 2]`` is given, at least ``clutter_gap`` from each of its points.

        Sixteen candidates; the first that keeps both distances wins, else the one
        that keeps them best (so the draw never loops and never fails).
        """
        idx = jax.random.randint(key, (16,), 0, table.count)
        cand = table.points[idx]
        gap = jnp.linalg.norm(cand - away_from[None, :], axis=-1) - min_dist
        if avoid is not None and avoid.shape[0]:
            near = jnp.linalg.norm(cand[:, None, :] - avoid[None, :, :], axis=-1)
            gap = jnp.minimum(gap, jnp.min(near, axis=-1) - self.clutter_gap)
        ok = gap >= 0
        pick = jnp.where(jnp.any(ok), jnp.argmax(ok), jnp.argmax(gap))
        return cand[pick]

    @property
    def clutter_gap(self) -> float:
        """Centre distance kept between a standing mover and a target: the target's
        clearance from obstacles (``goal_clearance``) plus the mover's radius."""
        return self.config.goal_clearance + self.layout.mover_radius

    def _static_movers(self, movers: MoverState) -> jax.Array:
        """``[C, 2]`` centres of the movers that stand still (``num_static_movers``)."""
        return movers.pos[self.num_movers - self.layout.num_static_movers :]

    def _random_pose(self, scene: SceneArrays, xy_key: jax.Array, heading_key: jax.Array):
        """A random start pose ``[3]``: a point of the goal table, a uniform heading."""
        table = scene.goal_table
        xy = table.points[jax.random.randint(xy_key, (), 0, table.count)]
        heading = jax.random.uniform(heading_key, (), jnp.float32, -jnp.pi, jnp.pi)
        return jnp.concatenate([xy, heading[None]])

    def _new_movers(
        self, scene: SceneArrays, key: jax.Array, robot_xy: jax.Array, target: jax.Array
    ) -> MoverState:
        """Movers at random free places at least ``mover_start_distance`` from the robot;
        those that stand still (``num_static_movers``) also ``clutter_gap`` from the
        first ``target [2]`` and, on the tour, from every tour point."""
        if self.num_movers == 0:
            empty = jnp.zeros((0, 2), jnp.float32)
            return MoverState(empty, empty)
        if self.patrol:
            return self._new_patrol(key, robot_xy)
        pos_key, dir_key = jax.random.split(key)
        keys = jax.random.split(pos_key, self.num_movers)
        num_static = self.layout.num_static_movers
        num_moving = self.num_movers - num_static
        start_distance = self.config.mover_start_distance
        pos = jax.vmap(lambda k: self._draw_point(k, scene.mover_table, robot_xy, start_distance))(
            keys[:num_moving]
        )
        if num_static:
            keep_clear = target[None, :]
            if self.config.task == "tour":
                keep_clear = jnp.concatenate([keep_clear, self._tour], axis=0)
            standing = jax.vmap(
                lambda k: self._draw_point(
                    k, scene.mover_table, robot_xy, start_distance, keep_clear
                )
            )(keys[num_moving:])
            pos = jnp.concatenate([pos, standing], axis=0)
        heading = jax.random.uniform(dir_key, (self.num_movers,), jnp.float32, -jnp.pi, jnp.pi)
        speed = jnp.where(jnp.arange(self.num_movers) < num_moving, self.layout.mover_speed, 0.0)
        vel = speed[:, None] * jnp.stack([jnp.cos(heading), jnp.sin(heading)], axis=-1)
        return MoverState(pos.astype(jnp.float32), vel.astype(jnp.float32))

    def _episode_movers(
        self, scene: SceneArrays, key: jax.Array, pose: jax.Array, target: jax.Array, movers=None
    ) -> MoverState:
        """The movers an episode starts with: ``movers`` as f32 ``[M, 2]`` arrays when
        given, else fresh ones drawn from ``key`` away from ``pose`` (and the standing
        ones from the first ``target``)."""
        if movers is None:
            return self._new_movers(scene, key, pose[:2], target)
        return MoverState(
            jnp.asarray(movers.pos, jnp.float32).reshape(self.num_movers, 2),
            jnp.asarray(movers.vel, jnp.float32).reshape(self.num_movers, 2),
        )

    def _new_patrol(self, key: jax.Array, robot_xy: jax.Array) -> MoverState:
        """Patrolling movers at a random phase of their loops: of 16 candidate phases
        (each mover its own), the first that puts every mover at least
        ``mover_start_distance`` from the robot, else the one farthest from it."""
        phases = jax.random.uniform(key, (16, self.num_movers), jnp.float32)
        speed = self.layout.mover_speed
        cand = jax.vmap(lambda p: patrol_start(p, self._patrol_a, self._patrol_b, speed))(phases)
        dist = jnp.min(jnp.linalg.norm(cand.pos - robot_xy, axis=-1), axis=-1)  # [16]
        ok = dist >= self.config.mover_start_distance
        pick = jnp.where(jnp.any(ok), jnp.argmax(ok), jnp.argmax(dist))
        return jax.tree_util.tree_map(lambda a: a[pick], cand)

    def move_movers(self, scene: SceneArrays, movers: MoverState, dt: float, num_steps: int):
        """The movers' motion over ``num_steps`` sub-steps of ``dt`` on ``scene``:
        ``(trajectory [num_steps + 1, M, 2], new MoverState)`` (bounce or patrol, the
        layout's)."""
        if self.patrol:
            return patrol_movers(movers, self._patrol_a, self._patrol_b, dt, num_steps)
        layout = self.layout
        return move_movers(
            movers,
            scene.box_lo,
            scene.box_hi,
            layout.arena_size,
            layout.mover_radius,
            dt,
            num_steps,
        )

    def _first_target(self, scene: SceneArrays, key: jax.Array, pose: jax.Array) -> jax.Array:
        if self.config.task == "tour":
            return self._tour[0]
        return self._draw_point(key, scene.goal_table, pose[:2], self.config.min_goal_distance)

    def _next_target(
        self,
        scene: SceneArrays,
        key: jax.Array,
        task: TaskState,
        pose: jax.Array,
        standing: jax.Array | None = None,
    ) -> jax.Array:
        """The target after ``task``'s current one; a random one keeps ``clutter_gap``
        from the ``standing [C, 2]`` movers."""
        if self.config.task == "tour":
            return self._tour[jnp.minimum(task.leg + 1, self._tour.shape[0] - 1)]
        return self._draw_point(
            key, scene.goal_table, pose[:2], self.config.min_goal_distance, standing
        )

    def _physics_data(self, scene: SceneArrays, pose: jax.Array, movers: MoverState) -> mjx.Data:
        data = self._data_template
        qpos = data.qpos.at[:3].set(pose)
        mocap = data.mocap_pos
        if self.num_movers:
            z = jnp.broadcast_to(scene.geometry.mover_z, (self.num_movers, 1))
            mocap = mocap.at[self.mover_mocap].set(jnp.concatenate([movers.pos, z], axis=-1))
        return data.replace(qpos=qpos, qvel=jnp.zeros_like(data.qvel), mocap_pos=mocap)

    def _reset_physics(
        self,
        scene: SceneArrays,
        data: mjx.Data,
        done: jax.Array,
        pose: jax.Array,
        movers: MoverState,
    ) -> mjx.Data:
        """Where ``done``, put ``data`` back to rest at ``pose`` with the movers placed.

        Only the state that ``mjx.step`` reads is reset; every other field of
        ``mjx.Data`` is recomputed from it by the next step (a select over the whole
        pytree would cost as much as a physics step at large batch sizes).
        """
        fresh = self._physics_data(scene, pose, movers)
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

        ``pose`` / ``movers`` given: start there instead of drawing them. The episode
        picks its own scene (``_scene``), so an auto-reset inside ``step`` may start
        on another scene than the step ran on.
        """
        pose_key, heading_key, target_key, mover_key, noise_key = jax.random.split(key, 5)
        config = self.config
        scene = self._scene()
        at_start = pose is None and config.task == "tour"
        if pose is not None:
            pose = jnp.asarray(pose, jnp.float32)
        elif at_start:
            pose = self._start_pose
        else:
            pose = self._random_pose(scene, pose_key, heading_key)
        target = self._first_target(scene, target_key, pose)
        movers = self._episode_movers(scene, mover_key, pose, target, movers)
        if at_start:
            ranges = self._start_static_ranges
            if self.num_movers:
                frame = self._frame_with_movers(scene, self._ray_data, movers.pos)
                ranges = jnp.minimum(ranges, self._cast(scene, frame, pose, MOVER_GEOMGROUP))
        else:
            ranges = self._ranges(scene, pose, movers.pos)
        robot_state, obs = rb.robot_reset(config.robot, pose, target, noise_key, lambda _: ranges)
        task = fresh_task(target, config.num_legs)
        data = self._physics_data(scene, pose, movers) if config.mode == "dynamic" else None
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
        return self._first_state(self._new_episode(episode_key, pose, movers), carry_key)

    def _first_state(self, fresh, carry_key: jax.Array, **extra) -> State:
        """The ``State`` that starts an episode from ``_new_episode``'s ``fresh`` (robot
        state, obs, task, movers, physics data); ``extra`` adds info entries."""
        robot_state, obs, task, movers, data = fresh
        zero = jnp.zeros((), jnp.float32)
        info = episode.episode_info(
            {},
            robot=robot_state,
            key=carry_key,
            truncated=zero,
            last_obs=obs,
            last_pose=robot_state.pose,
            path=robot_state.metrics,
            task=task,
            movers=movers,
            legs=_leg_metrics(task),
            **extra,
        )
        return State(
            pipeline_state=data,
            obs=obs,
            reward=zero,
            done=zero,
            metrics=episode.zero_metrics(METRIC_NAMES),
            info=info,
        )

    # -- transitions -----------------------------------------------------------

    def _kinematic_transition(self, scene, robot_state, action, target, mover_path, key):
        """``robot_step`` with ``scene``'s exact clearance test; ``mover_path [K + 1, M, 2]``."""
        geometry = scene.geometry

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
            lambda p: self._ranges(scene, p, mover_path[-1]),
            collides_fn,
        )

    def _dynamic_transition(self, scene, data, robot_state, action, target, mover_path, key):
        """``physics_substeps`` ``mjx.step`` calls on ``scene``'s model, then the shared
        reward/metrics logic."""
        config, model = self.config, scene.mjx_model
        dt = config.physics_timestep
        v, omega = rb.action_velocity(config.robot, action)
        # Chord speed of one physics step along its mid heading: a servo that tracks
        # it exactly reproduces the arc of envs/robot.py at the step ends.
        chord = v * jnp.sinc(omega * dt / (2 * jnp.pi))
        z = jnp.broadcast_to(scene.geometry.mover_z, (self.num_movers, 1))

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
            lambda p: self._cast(scene, data, p),
        )
        # Keep the physics state on the env's pose: yaw wrapped (a hinge has no limit,
        # so float32 would lose precision over long episodes) and, after a collision,
        # the robot back at its last free sub-step, at rest, as robot_step leaves it.
        qpos = data.qpos.at[2].set(rb.wrap_angle(data.qpos[2]))
        qpos = jnp.where(out.collided, qpos.at[:3].set(out.state.pose), qpos)
        qvel = jnp.where(out.collided, jnp.zeros_like(data.qvel), data.qvel)
        return out, data.replace(qpos=qpos, qvel=qvel)

    def _advance_task(
        self,
        scene: SceneArrays,
        out: rb.StepResult,
        task: TaskState,
        key: jax.Array,
        length_tm1: jax.Array,
        movers: MoverState,
    ):
        """Turn ``robot_step``'s "target reached" into the task's leg switch or success.

        ``length_tm1``: ``[]`` f32 path length before the step (for the leg's length);
        ``movers``: where they are now (a next target keeps clear of the standing ones).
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
        truncated = (metrics.num_steps >= config.robot.episode_step_limit) & ~terminated
        outcome = jnp.select(
            [success, out.collided, truncated],
            [rb.OUTCOME_SUCCESS, rb.OUTCOME_COLLISION, rb.OUTCOME_TIMEOUT],
            rb.OUTCOME_RUNNING,
        ).astype(jnp.int32)
        metrics = metrics._replace(outcome=outcome)
        pose = out.state.pose
        next_target = self._next_target(scene, key, task, pose, self._static_movers(movers))
        target = jnp.where(advance, next_target, task.target)
        out = rb.continue_after_waypoint(
            config.reward, out, rb.target_distance(pose, target), advance
        )
        robot_state = out.state._replace(metrics=metrics)
        # out.ranges holds every range frame, so the rebuilt observation keeps the stack.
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
        return self._step_on(self._scene(), state, action)

    def _step_on(self, scene: SceneArrays, state: State, action: jax.Array) -> State:
        """``step`` with the running episode on ``scene``; an auto-reset's fresh episode
        picks its own scene (``_new_episode``)."""
        config = self.config
        info = state.info
        key, noise_key, task_key, reset_key = jax.random.split(info["key"], 4)
        action = jnp.asarray(action).astype(jnp.int32)
        robot_state, task, movers = info["robot"], info["task"], info["movers"]
        dynamic = config.mode == "dynamic"
        num_sub = config.physics_substeps if dynamic else config.robot.num_substeps
        if self.num_movers:
            mover_path, movers = self.move_movers(
                scene, movers, config.robot.action_duration / num_sub, num_sub
            )
        else:
            mover_path = jnp.zeros((num_sub + 1, 0, 2), jnp.float32)
        if dynamic:
            out, data = self._dynamic_transition(
                scene,
                state.pipeline_state,
                robot_state,
                action,
                task.target,
                mover_path,
                noise_key,
            )
        else:
            out = self._kinematic_transition(
                scene, robot_state, action, task.target, mover_path, noise_key
            )
            data = None
        out, robot_state, obs, task, legs, success, advance, terminated, truncated = (
            self._advance_task(scene, out, task, task_key, robot_state.metrics.path_length, movers)
        )
        done = terminated | truncated
        metrics = episode.step_metrics(
            out.parts, success=success, collision=out.collided, timeout=truncated, waypoint=advance
        )
        last_obs, last_pose, path = obs, robot_state.pose, robot_state.metrics
        if config.auto_reset:
            fresh_robot, fresh_obs, fresh_task, fresh_movers, _ = self._new_episode(reset_key)
            robot_state, obs, task, movers = rb.where_done(
                done,
                (fresh_robot, fresh_obs, fresh_task, fresh_movers),
                (robot_state, obs, task, movers),
            )
            if dynamic:
                data = self._reset_physics(scene, data, done, robot_state.pose, movers)
        new_info = episode.episode_info(
            info,
            robot=robot_state,
            key=key,
            truncated=truncated,
            last_obs=last_obs,
            last_pose=last_pose,
            path=path,
            task=task,
            movers=movers,
            legs=legs,
        )
        return state.replace(
            pipeline_state=data,
            obs=obs,
            reward=out.reward,
            done=done.astype(jnp.float32),
            metrics=metrics,
            info=new_info,
        )


# ``state.metrics``: the shared ones, then whether the step reached a tour's waypoint.
METRIC_NAMES = (*episode.METRIC_NAMES, "waypoint")


def _full_table(points: np.ndarray) -> PointTable:
    """A ``PointTable`` of all of ``points [P, 2]``."""
    return PointTable(jnp.asarray(points), jnp.asarray(points.shape[0], jnp.int32))


def _leg_metrics(task: TaskState) -> LegMetrics:
    return LegMetrics(task.leg_steps, task.leg_length, jnp.zeros_like(task.leg_steps, bool))


def transition_from_poses(
    config: rb.RobotConfig,
    reward: RewardConfig,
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
        config,
        reward,
        state,
        v=v,
        omega=omega,
        stop_pose=stop_pose,
        collided_any=collided_any,
        reached=reached,
        travelled=travelled,
        target=target,
        key=key,
        ranges_fn=ranges_fn,
    )


def _min_contact_distance(data: mjx.Data) -> jax.Array:
    """Smallest signed distance over the model's contact candidates, ``[]`` f32."""
    contact = data._impl.contact
    if contact.dist.shape[0] == 0:
        return jnp.asarray(jnp.inf, jnp.float32)
    return jnp.min(contact.dist)


def make_env(config: SceneConfig) -> MjxSceneEnv:
    """Registry factory: ``SceneConfig -> MjxSceneEnv``."""
    return MjxSceneEnv(config)
