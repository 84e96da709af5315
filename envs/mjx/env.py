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
from envs.mjx.geometry import MoverState, scene_geometry
from envs.mjx.mjcf import (
    MOVER_GEOMGROUP,
    STATIC_GEOMGROUP,
    build_mj_model,
    nominal_mover_positions,
)
from envs.mjx.movers import SceneMovers
from envs.mjx.scene import PointTable, SceneArrays, SceneRays, _full_table, _mjx_promotion
from envs.mjx.tasks import LegMetrics, SceneTasks, TaskState, _leg_metrics, fresh_task
from envs.mjx.transitions import SceneTransitions, _min_contact_distance, transition_from_poses

__all__ = [
    "METRIC_NAMES",
    "LegMetrics",
    "MjxSceneEnv",
    "MoverState",
    "PointTable",
    "SceneArrays",
    "TaskState",
    "_full_table",
    "_leg_metrics",
    "_min_contact_distance",
    "_mjx_promotion",
    "fresh_task",
    "make_env",
    "transition_from_poses",
]


class MjxSceneEnv(SceneRays, SceneTasks, SceneMovers, SceneTransitions, episode.RobotEnv):
    """An E1/E2 path-planning env (module docstring) behind brax's ``Env`` contract.

    ``action_size`` is the number of discrete actions (an int action in
    ``[0, action_size)``); ``observation_size`` is ``O`` of ``envs/robot.py``.
    Introspection: ``mj_model`` (the ``mujoco.MjModel``), ``mjx_model``, ``geometry``
    (the built model's; a subclass's episodes may run on other ``SceneArrays``, see
    ``_scene``), ``layout``, ``ranges_at``, ``collides_at``, ``clearance_at``,
    ``tour_points``. Rays and range queries come from ``SceneRays``
    (``envs.mjx.scene``), targets and the task's progress from ``SceneTasks``
    (``envs.mjx.tasks``), the movers from ``SceneMovers`` (``envs.mjx.movers``) and both
    transitions from ``SceneTransitions`` (``envs.mjx.transitions``).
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

    def scene_drawing(self) -> dict:
        """Keyword arguments of ``envs.render.render_topdown`` that draw this scene."""
        return {
            **render.scene_drawing(self.config.layout),
            "goal_radius": self.config.robot.goal_radius,
        }

    # -- brax Env contract -----------------------------------------------------

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        return self.config.robot.action_duration

    # -- episode pieces ----------------------------------------------------------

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


def make_env(config: SceneConfig) -> MjxSceneEnv:
    """Registry factory: ``SceneConfig -> MjxSceneEnv``."""
    return MjxSceneEnv(config)
