"""Pure geometry of an E1/E2 scene: the collision boxes read back from the model,
the robot's exact clearance, and E2's moving capsules.

Everything here is a function of arrays (jit- and vmap-friendly) apart from
``scene_geometry``, which reads the compiled ``mujoco.MjModel`` once on the host.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.mjx.mjcf import GROUP_OBSTACLE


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


def _fold(unfolded: jax.Array, length: jax.Array) -> tuple[jax.Array, jax.Array]:
    """A coordinate that runs on past a segment's ends, folded back onto ``[0, length]``:
    ``(s, sign)`` with ``sign = +1`` where ``s`` grows with the unfolded coordinate and
    ``-1`` where it shrinks (a triangle wave of period ``2 length``)."""
    m = jnp.mod(unfolded, 2 * length)
    forward = m <= length
    return jnp.where(forward, m, 2 * length - m), jnp.where(forward, 1.0, -1.0)


def patrol_start(phase: jax.Array, seg_a: jax.Array, seg_b: jax.Array, speed: float) -> MoverState:
    """Movers on their patrol segments at ``phase [M]`` in ``[0, 1)`` of the loop.

    Phase 0 is ``seg_a`` heading to ``seg_b``, 0.5 is ``seg_b`` heading back; the loop
    (``a -> b -> a``) is ``2 |b - a|`` long. ``seg_a``, ``seg_b``: ``[M, 2]`` f32.
    """
    length = jnp.linalg.norm(seg_b - seg_a, axis=-1)
    direction = (seg_b - seg_a) / length[:, None]
    s, sign = _fold(phase * 2 * length, length)
    pos = seg_a + s[:, None] * direction
    return MoverState(pos.astype(jnp.float32), (sign * speed)[:, None] * direction)


def patrol_movers(
    movers: MoverState, seg_a: jax.Array, seg_b: jax.Array, dt: float, num_steps: int
) -> tuple[jax.Array, MoverState]:
    """Advance patrolling capsules ``num_steps`` times by ``dt``: back and forth along
    their segments ``seg_a -> seg_b`` (``[M, 2]``), turning round at the ends.

    Exact at every sub-step (a fold of the distance along the segment, so a turn that
    falls inside a sub-step still leaves the capsule on the segment); the position and
    velocity (the speed along the segment and its sign) are the whole state. Same
    returns as ``move_movers``.
    """
    length = jnp.linalg.norm(seg_b - seg_a, axis=-1)
    direction = (seg_b - seg_a) / length[:, None]
    s0 = jnp.sum((movers.pos - seg_a) * direction, axis=-1)
    rate = jnp.sum(movers.vel * direction, axis=-1)  # signed speed along the segment
    times = dt * jnp.arange(1, num_steps + 1, dtype=jnp.float32)
    s, sign = _fold(s0[None] + rate[None] * times[:, None], length[None])  # [K, M]
    path = (seg_a[None] + s[..., None] * direction[None]).astype(jnp.float32)
    vel = (sign[-1] * rate)[:, None] * direction
    return (
        jnp.concatenate([movers.pos[None], path], axis=0),
        MoverState(path[-1], vel.astype(jnp.float32)),
    )
