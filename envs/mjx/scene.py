"""The scene an episode runs on (`SceneArrays`, its `PointTable`s) and the range rays:
`mjx.ray` casts, the movers placed in the geom frame, the batched range and clearance
queries of `MjxSceneEnv` (`SceneRays`, a mixin over its attributes)."""

from __future__ import annotations

from envs import _quiet  # noqa: F401  (before mujoco.mjx: keeps its chatter off stdout)

# isort: split
import math
from functools import cached_property
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from envs.mjx.geometry import SceneGeometry, robot_clearance
from envs.mjx.mjcf import RAY_GEOMGROUP


def _mjx_promotion():
    """MJX 3.17 mixes bools and Python floats (``math.safe_div``), which strict dtype
    promotion rejects; its calls trace under standard promotion, ours stay strict."""
    return jax.numpy_dtype_promotion("standard")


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


def _full_table(points: np.ndarray) -> PointTable:
    """A ``PointTable`` of all of ``points [P, 2]``."""
    return PointTable(jnp.asarray(points), jnp.asarray(points.shape[0], jnp.int32))


class SceneRays:
    """`MjxSceneEnv`'s ranges and clearance on a scene (needs its `config`,
    `num_movers`, `mover_geoms`, `robot_body`, `_sensor_offsets`, `_ray_data`,
    `_nominal_movers` and `_scene`)."""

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
