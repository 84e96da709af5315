"""A fleet: K robots on one MJX scene, each a moving obstacle to the others.

``FleetEnv`` is ``MjxSceneEnv`` (``envs.mjx.env``) with a leading robot axis: one
``step`` takes ``action [K]`` and moves every robot at once; ``obs [K, O]``,
``reward [K]``, ``done [K]``, every ``state.metrics`` entry ``[K]`` and every
``state.info`` leaf has the robot axis first (``info["key"]`` is one PRNG key per
robot). Each robot runs the single robot's pieces, vmapped over the robot axis: the
motion, reward and observation of ``envs.robot``, the scene's ``mjx.ray`` ranges, the
exact scene clearance and the task's leg switches (``envs.mjx.tasks``).

The other robots: each is a sphere of the robot radius at the rays' height, so in the
rays' plane a disc (``envs.mjx.fleet_geometry``). A robot's ranges are the scene's
``mjx.ray`` ranges and the exact ray–disc distances to the other K−1 robots, the
nearer of the two. Collisions are simultaneous (``fleet_hits``): at every sub-step
each moving robot stands on its arc and each stopped one where it stopped; a robot
collides when it meets the scene or another robot there (centres closer than two
radii), both robots of a meeting collide, and a collided robot stops at its last free
sub-step, as a single robot does. The ranges after a step see the others where the
step left them.

Episodes are per robot: a robot whose episode ends (success, collision or time-out)
starts a fresh one inside the same ``step`` while the others carry on; its fresh
observation sees the others where they are, and the others see it at its new start
from the next step on. ``info["last_obs"]``, ``last_pose``, ``path`` and ``legs`` are
each robot's finished episode's, as in the single robot's env.

Starts are certified: every start is a point kept ``goal_clearance`` from the scene
(the tour's points or the free-point table) and ``start_gap`` from every other robot
(the robots placed before it, in robot order, and those that carry on); should none
of the candidate points keep that gap, the one farthest from the others is taken
(a start that can touch another robot, which then collides at once). Tasks per
robot: in ``tour``, robot ``k`` tours the layout's points in the cyclic order that
begins one after ``k`` (robot 0: ``P1 .. P6, S``; robot 1: ``P2 .. S, P1``; ...) and
starts at the point before its first target, facing that target; robots beyond the
tour's length start at free points. In ``random-goals`` each robot draws its own
start, heading and targets, as the single robot's task does.
"""

from __future__ import annotations

from functools import cached_property

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State

from envs import episode
from envs import robot as rb
from envs.mjx.env import METRIC_NAMES, MjxSceneEnv
from envs.mjx.fleet_config import FleetConfig
from envs.mjx.fleet_geometry import disc_ranges, fleet_hits
from envs.mjx.geometry import MoverState, robot_clearance
from envs.mjx.scene import SceneArrays
from envs.mjx.tasks import _leg_metrics, fresh_task

# Free points tried for a start that its preferred point cannot take: with 16 robots
# most of a scene's free-point table is still open, so a miss of all of them is rare.
_CANDIDATES = 32


class FleetEnv(MjxSceneEnv):
    """K robots on an MJX scene behind brax's ``Env`` contract (module docstring).

    ``observation_size`` and ``action_size`` are one robot's (``O`` and ``A``); the
    observation is ``[K, O]`` and the action ``[K]`` ints. Introspection beyond
    ``MjxSceneEnv``'s: ``num_robots`` (K), ``robot_tours`` (``[K, L, 2]`` each robot's
    tour order), ``fleet_ranges_at`` (the ranges of K robots at given poses).
    """

    def __init__(self, config: FleetConfig):
        if not isinstance(config, FleetConfig):
            raise ValueError(f"FleetEnv needs a FleetConfig, got {type(config).__name__}")
        super().__init__(config)
        num = config.num_robots
        self.num_robots = num
        tour = self.tour_points  # [L, 2]
        length = len(tour)
        order = (np.arange(num)[:, None] + np.arange(length)[None, :]) % length
        self.robot_tours = tour[order]  # [K, L, 2]
        self._tours = jnp.asarray(self.robot_tours)
        self._tour_starts = jnp.asarray(tour[(np.arange(num) - 1) % length])  # [K, 2]
        own_start = (np.arange(num) < length) & (config.task == "tour")
        self._has_tour_start = jnp.asarray(own_start)
        self._no_movers = jnp.zeros((0, 2), jnp.float32)
        self._empty_movers = MoverState(self._no_movers, self._no_movers)

    # -- the other robots in the ranges and the motion ------------------------------

    def _fleet_ranges(
        self, scene: SceneArrays, pose: jax.Array, centres: jax.Array, active: jax.Array
    ) -> jax.Array:
        """Ranges ``[S]`` from ``pose [3]``: the scene's ``mjx.ray`` ones and the robots
        at ``centres [K, 2]`` where ``active [K]``, the nearer of the two."""
        robot = self.config.robot
        static = self._ranges(scene, pose, self._no_movers)
        others = disc_ranges(
            pose, self._sensor_offsets, centres, active, robot.radius, robot.max_range
        )
        return jnp.minimum(static, others)

    def _motion(self, scene: SceneArrays, poses: jax.Array, action: jax.Array):
        """Every robot's sub-step collisions for ``action [K]`` from ``poses [K, 3]``:
        ``fleet_hits``'s ``(hits [K, T], final centres [K, 2])`` and the scene's own
        ``scene_hits [K, T]``."""
        robot = self.config.robot
        geometry = scene.geometry
        v, omega = rb.action_velocity(robot, action)
        arcs = jax.vmap(lambda p, s, w: rb.arc_poses(robot, p, s, w))(poses, v, omega)
        scene_hits = jax.vmap(
            jax.vmap(lambda p: robot_clearance(geometry, p[:2], self._no_movers) < 0)
        )(arcs)
        hits, final = fleet_hits(poses[:, :2], arcs[..., :2], scene_hits, robot.radius)
        return hits, final, scene_hits

    def robot_contacts(self, state: State, action: jax.Array) -> jax.Array:
        """``[K]`` bool: whether ``step(state, action)`` stops each robot by touching
        another robot, i.e. its first colliding sub-step meets a robot and not the scene
        (a sub-step that meets both counts as the scene's). False for a robot that does
        not collide. Whether the step is a collision at all is ``metrics["collision"]``
        of that step (a target reached before the contact makes it a success)."""
        action = jnp.asarray(action).astype(jnp.int32).reshape(self.num_robots)
        hits, _, scene_hits = self._motion(self._scene(), state.info["robot"].pose, action)
        return jnp.any(hits & ~scene_hits, axis=-1)

    @cached_property
    def _batched_fleet_ranges(self):
        index = jnp.arange(self.num_robots)

        def fleet(poses):  # [K, 3] -> [K, S]
            return jax.vmap(
                lambda k, p: self._fleet_ranges(self._scene(), p, poses[:, :2], index != k)
            )(index, poses)

        return jax.jit(jax.vmap(fleet))

    def fleet_ranges_at(self, poses: jax.Array) -> jax.Array:
        """True ranges (metres) of K robots at ``poses [..., K, 3]``, each seeing the
        scene and the other K−1 robots -> ``[..., K, S]`` f32."""
        poses = jnp.asarray(poses, jnp.float32)
        batch = poses.shape[:-2]
        out = self._batched_fleet_ranges(poses.reshape(-1, self.num_robots, 3))
        return out.reshape(batch + (self.num_robots, self.config.robot.num_sensors))

    # -- starts --------------------------------------------------------------------

    def _start_point(self, scene, key, k, centres, placed) -> jax.Array:
        """Robot ``k``'s start centre ``[2]``: its tour start if it has one and that keeps
        ``start_gap`` from the ``placed [K]`` robots at ``centres [K, 2]``, else the first
        of ``_CANDIDATES`` free points that does (the farthest if none does)."""
        table = scene.goal_table
        idx = jax.random.randint(key, (_CANDIDATES,), 0, table.count)
        cand = jnp.concatenate([self._tour_starts[k][None], table.points[idx]], axis=0)
        dist = jnp.linalg.norm(cand[:, None, :] - centres[None, :, :], axis=-1)
        gap = jnp.min(jnp.where(placed[None, :], dist, jnp.inf), axis=-1) - self.config.start_gap
        gap = gap.at[0].set(jnp.where(self._has_tour_start[k], gap[0], -jnp.inf))
        ok = gap >= 0
        return cand[jnp.where(jnp.any(ok), jnp.argmax(ok), jnp.argmax(gap))]

    def _place(self, scene, keys: jax.Array, centres: jax.Array, fresh: jax.Array) -> jax.Array:
        """Centres ``[K, 2]`` with a new start for each ``fresh [K]`` robot, in robot
        order, each clear of the robots that carry on and those placed before it."""

        def one(carry, k):
            centres, placed = carry
            xy = self._start_point(scene, keys[k], k, centres, placed.at[k].set(False))
            centres = centres.at[k].set(jnp.where(fresh[k], xy, centres[k]))
            return (centres, placed.at[k].set(True)), None

        init = (centres, ~fresh)
        (centres, _), _ = jax.lax.scan(one, init, jnp.arange(self.num_robots))
        return centres

    def _robot_start_pose(self, key: jax.Array, xy: jax.Array, tour: jax.Array) -> jax.Array:
        """A start pose ``[3]`` at ``xy [2]``: facing the tour's first target, or a
        uniform heading in ``random-goals``."""
        if self.config.task == "tour":
            delta = tour[0] - xy
            heading = jnp.arctan2(delta[1], delta[0])
        else:
            heading = jax.random.uniform(key, (), jnp.float32, -jnp.pi, jnp.pi)
        return jnp.concatenate([xy, heading[None]]).astype(jnp.float32)

    def _fresh_fleet(self, scene, keys, centres, fresh, poses=None):
        """Fresh episodes for every robot: ``(RobotState, obs [K, O], TaskState)``, each
        with a leading ``K`` axis; only the ``fresh [K]`` robots' are meant to be used.

        ``keys [K]``: one episode key per robot (split as the single robot's
        ``_new_episode`` splits its key); ``centres [K, 2]``: where the robots stand
        now; ``poses [K, 3]`` given: start there instead of placing.
        """
        split = jax.vmap(lambda k: jax.random.split(k, 5))(keys)  # [K, 5]
        if poses is None:
            centres = self._place(scene, split[:, 0], centres, fresh)
            poses = jax.vmap(self._robot_start_pose)(split[:, 1], centres, self._tours)
        poses = jnp.asarray(poses, jnp.float32).reshape(self.num_robots, 3)
        index = jnp.arange(self.num_robots)
        config = self.config

        def one(k, ks, pose, tour):
            target = self._first_target(scene, ks[2], pose, tour)
            state, obs = rb.robot_reset(
                config.robot,
                pose,
                target,
                ks[4],
                lambda p: self._fleet_ranges(scene, p, poses[:, :2], index != k),
            )
            return state, obs, fresh_task(target, config.num_legs)

        return jax.vmap(one)(index, split, poses, self._tours)

    # -- brax Env contract -----------------------------------------------------------

    def reset(self, rng: jax.Array) -> State:
        """Start every robot's episode. ``rng``: a PRNG key. Returns a ``State`` with
        ``obs [K, O]`` f32."""
        return self.reset_at(rng)

    def reset_at(self, rng: jax.Array, poses: jax.Array | None = None) -> State:
        """``reset``, optionally with the robots at ``poses [K, 3]`` (the caller keeps
        them apart); later auto-resets place their starts as usual."""
        num = self.num_robots
        episode_key, carry_key = jax.random.split(rng)
        keys = jax.random.split(episode_key, num)
        everyone = jnp.ones((num,), bool)
        robot_state, obs, task = self._fresh_fleet(
            self._scene(), keys, jnp.zeros((num, 2), jnp.float32), everyone, poses
        )
        zero = jnp.zeros((num,), jnp.float32)
        info = episode.episode_info(
            {},
            robot=robot_state,
            key=jax.random.split(carry_key, num),
            truncated=zero,
            last_obs=obs,
            last_pose=robot_state.pose,
            path=robot_state.metrics,
            task=task,
            legs=jax.vmap(_leg_metrics)(task),
        )
        return State(
            pipeline_state=None,
            obs=obs,
            reward=zero,
            done=zero,
            metrics={name: zero for name in METRIC_NAMES},
            info=info,
        )

    def step(self, state: State, action: jax.Array) -> State:
        """One action per robot, ``action [K]`` ints; see the module docstring."""
        scene, config = self._scene(), self.config
        info = state.info
        split = jax.vmap(lambda k: jax.random.split(k, 4))(info["key"])  # [K, 4]
        action = jnp.asarray(action).astype(jnp.int32).reshape(self.num_robots)
        robots, tasks = info["robot"], info["task"]
        hits, final, _ = self._motion(scene, robots.pose, action)
        index = jnp.arange(self.num_robots)

        def one(k, robot, task, act, hit, keys, tour):
            out = rb.robot_step(
                config.robot,
                config.reward,
                robot,
                act,
                task.target,
                keys[1],
                lambda p: self._fleet_ranges(scene, p, final, index != k),
                lambda _: hit,  # the fleet's simultaneous sub-steps decided it
            )
            length_tm1 = robot.metrics.path_length
            return self._advance_task(
                scene, out, task, keys[2], length_tm1, self._empty_movers, tour=tour
            )

        out, robot_state, obs, task, legs, success, advance, terminated, truncated = jax.vmap(one)(
            index, robots, tasks, action, hits, split, self._tours
        )
        done = terminated | truncated
        metrics = episode.step_metrics(
            out.parts, success=success, collision=out.collided, timeout=truncated, waypoint=advance
        )
        last_obs, last_pose, path = obs, robot_state.pose, robot_state.metrics
        if config.auto_reset:
            fresh = self._fresh_fleet(scene, split[:, 3], robot_state.pose[:, :2], done)
            robot_state, obs, task = rb.where_done(done, fresh, (robot_state, obs, task))
        new_info = episode.episode_info(
            info,
            robot=robot_state,
            key=split[:, 0],
            truncated=truncated,
            last_obs=last_obs,
            last_pose=last_pose,
            path=path,
            task=task,
            legs=legs,
        )
        return state.replace(
            pipeline_state=None,
            obs=obs,
            reward=out.reward,
            done=done.astype(jnp.float32),
            metrics=metrics,
            info=new_info,
        )


def make_env(config: FleetConfig) -> FleetEnv:
    """Registry factory: ``FleetConfig -> FleetEnv``."""
    return FleetEnv(config)
