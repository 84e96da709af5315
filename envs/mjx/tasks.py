"""The tasks of an MJX scene: the running `TaskState`, per-leg metrics, the draw of
random starts and targets, and the leg switch or success after a step (`SceneTasks`,
a mixin over `MjxSceneEnv`'s attributes)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from envs import robot as rb
from envs.mjx.geometry import MoverState
from envs.mjx.scene import PointTable, SceneArrays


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


def _leg_metrics(task: TaskState) -> LegMetrics:
    return LegMetrics(task.leg_steps, task.leg_length, jnp.zeros_like(task.leg_steps, bool))


class SceneTasks:
    """`MjxSceneEnv`'s targets and task progress (needs its `config`, `layout`, `_tour`
    and `_static_movers`)."""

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

    def _random_pose(self, scene: SceneArrays, xy_key: jax.Array, heading_key: jax.Array):
        """A random start pose ``[3]``: a point of the goal table, a uniform heading."""
        table = scene.goal_table
        xy = table.points[jax.random.randint(xy_key, (), 0, table.count)]
        heading = jax.random.uniform(heading_key, (), jnp.float32, -jnp.pi, jnp.pi)
        return jnp.concatenate([xy, heading[None]])

    def _first_target(
        self,
        scene: SceneArrays,
        key: jax.Array,
        pose: jax.Array,
        tour: jax.Array | None = None,
    ) -> jax.Array:
        """The task's first target ``[2]``: the tour's first point (``tour [L, 2]``, the
        robot's own order; default the layout's), else one drawn away from ``pose``."""
        if self.config.task == "tour":
            return (self._tour if tour is None else tour)[0]
        return self._draw_point(key, scene.goal_table, pose[:2], self.config.min_goal_distance)

    def _next_target(
        self,
        scene: SceneArrays,
        key: jax.Array,
        task: TaskState,
        pose: jax.Array,
        standing: jax.Array | None = None,
        tour: jax.Array | None = None,
    ) -> jax.Array:
        """The target after ``task``'s current one; a random one keeps ``clutter_gap``
        from the ``standing [C, 2]`` movers; ``tour`` as in ``_first_target``."""
        if self.config.task == "tour":
            tour = self._tour if tour is None else tour
            return tour[jnp.minimum(task.leg + 1, tour.shape[0] - 1)]
        return self._draw_point(
            key, scene.goal_table, pose[:2], self.config.min_goal_distance, standing
        )

    def _advance_task(
        self,
        scene: SceneArrays,
        out: rb.StepResult,
        task: TaskState,
        key: jax.Array,
        length_tm1: jax.Array,
        movers: MoverState,
        tour: jax.Array | None = None,
    ):
        """Turn ``robot_step``'s "target reached" into the task's leg switch or success.

        ``length_tm1``: ``[]`` f32 path length before the step (for the leg's length);
        ``movers``: where they are now (a next target keeps clear of the standing ones);
        ``tour``: the robot's own tour order ``[L, 2]`` (a fleet's; default the layout's).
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
        next_target = self._next_target(
            scene, key, task, pose, self._static_movers(movers), tour=tour
        )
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
