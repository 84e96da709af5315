"""The movers of an MJX scene: where an episode's start (random, patrolling or given)
and how they move over a step (`SceneMovers`, a mixin over `MjxSceneEnv`'s attributes)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from envs.mjx.geometry import MoverState, move_movers, patrol_movers, patrol_start
from envs.mjx.scene import SceneArrays


class SceneMovers:
    """`MjxSceneEnv`'s movers (needs its `config`, `layout`, `num_movers`, `patrol`,
    `_patrol_a`, `_patrol_b`, `_tour` and `_draw_point`)."""

    def _static_movers(self, movers: MoverState) -> jax.Array:
        """``[C, 2]`` centres of the movers that stand still (``num_static_movers``)."""
        return movers.pos[self.num_movers - self.layout.num_static_movers :]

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
        pos, vel = pos.astype(jnp.float32), vel.astype(jnp.float32)
        if self.config.crossing_share > 0:
            cross_key, course_key = jax.random.split(jax.random.fold_in(key, 1))
            start, heading_to = self._crossing_mover(scene, course_key, robot_xy, target)
            crossing = jax.random.uniform(cross_key) < self.config.crossing_share
            crossing &= jnp.linalg.norm(start - robot_xy) >= start_distance
            pos = pos.at[0].set(jnp.where(crossing, start, pos[0]))
            vel = vel.at[0].set(jnp.where(crossing, self.layout.mover_speed * heading_to, vel[0]))
        return MoverState(pos, vel)

    def _crossing_mover(
        self, scene: SceneArrays, key: jax.Array, robot_xy: jax.Array, target: jax.Array
    ) -> tuple[jax.Array, jax.Array]:
        """A start ``[2]`` and unit heading ``[2]`` for a mover that crosses the segment
        from ``robot_xy`` to ``target`` when the robot, driving straight at its top
        speed, would get there: a crossing point ``c`` a share ``u ~ U(0.3, 0.7)`` of
        the way along, and the start ``mover_speed * t`` from ``c`` at right angles to
        the segment (either side), ``t`` the robot's time to ``c``; then moved to the
        nearest of the movers' free start points (``mover_table``) and aimed at ``c``
        from there. ``u`` is raised where the ideal start would be nearer the robot than
        ``mover_start_distance`` (never past the target); the caller keeps a random
        start when the chosen one is still that near."""
        share_key, side_key = jax.random.split(key)
        side = jnp.where(jax.random.bernoulli(side_key), 1.0, -1.0)
        line = target - robot_xy
        length = jnp.maximum(jnp.linalg.norm(line), 1e-6)
        along = line / length
        normal = side * jnp.stack([-along[1], along[0]])
        ratio = self.layout.mover_speed / self.config.robot.speed_scale
        # The ideal start is u * length * sqrt(1 + ratio^2) from the robot.
        need = self.config.mover_start_distance / math.sqrt(1 + ratio**2) + 0.05
        low = jnp.clip(jnp.maximum(0.3, need / length), 0.0, 1.0)
        u = jax.random.uniform(share_key, (), jnp.float32, low, jnp.maximum(low, 0.7))
        cross_at = robot_xy + u * line
        ideal = cross_at + normal * ratio * u * length
        table = scene.mover_table
        gap = jnp.linalg.norm(table.points - ideal, axis=-1)
        gap = jnp.where(jnp.arange(gap.shape[0]) < table.count, gap, jnp.inf)
        start = table.points[jnp.argmin(gap)]
        toward = cross_at - start
        heading = toward / jnp.maximum(jnp.linalg.norm(toward), 1e-6)
        # A start on the crossing point itself (a mover speed of 0): any heading.
        heading = jnp.where(jnp.linalg.norm(toward) > 1e-6, heading, normal)
        return start, heading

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
