"""The robots of a fleet as obstacles to one another: pure, jittable geometry.

Every robot is a sphere of radius ``r`` whose centre is at the height the rays are
cast from, so in the rays' plane another robot is a disc of radius ``r``: a ray sees
it at the exact ray–circle distance (``ray_disc_distance``, the rule of MuJoCo's
``mj_ray`` for a sphere), and two robots touch when their centres are closer than
``2 r``. ``fleet_hits`` runs one action's sub-steps for all robots at once.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def ray_disc_distance(
    origin: jax.Array, direction: jax.Array, centre: jax.Array, radius
) -> jax.Array:
    """Distance along a ray to a disc, ``inf`` if it misses.

    The nearer crossing when it lies ahead, else the farther one (an origin inside the
    disc sees its exit point), as ``mj_ray`` reads a sphere.

    Args:
      origin, direction: ``[2]`` f32; ``direction`` a unit vector.
      centre: ``[2]`` f32; radius: ``[]``.
    Returns:
      ``[]`` f32 metres.
    """
    rel = origin - centre
    b = jnp.dot(direction, rel)
    c = jnp.dot(rel, rel) - radius * radius
    disc = b * b - c
    root = jnp.sqrt(jnp.maximum(disc, 0.0))
    near, far = -b - root, -b + root
    t = jnp.where(near >= 0, near, far)
    return jnp.where((disc >= 0) & (t >= 0), t, jnp.inf).astype(jnp.float32)


def disc_ranges(
    pose: jax.Array,
    offsets: jax.Array,
    centres: jax.Array,
    active: jax.Array,
    radius,
    max_range,
) -> jax.Array:
    """The ranges from ``pose`` to the other robots alone, capped at ``max_range``.

    Args:
      pose: ``[3]`` f32 the ray origin and heading; offsets: ``[S]`` f32 sensor angles
      relative to the heading; centres: ``[K, 2]`` f32 robot centres; active: ``[K]``
      bool, which of them the rays see (the robot itself is not one).
    Returns:
      ``[S]`` f32 metres, ``max_range`` where no other robot is in reach.
    """
    angles = pose[2] + offsets
    dirs = jnp.stack([jnp.cos(angles), jnp.sin(angles)], axis=-1)  # [S, 2]
    dist = jax.vmap(
        lambda d: jax.vmap(lambda c: ray_disc_distance(pose[:2], d, c, radius))(centres)
    )(dirs)  # [S, K]
    dist = jnp.min(jnp.where(active[None, :], dist, jnp.inf), axis=-1)
    return jnp.minimum(dist, max_range).astype(jnp.float32)


def contacts(centres: jax.Array, radius) -> jax.Array:
    """``[K, K]`` bool: robots ``i != j`` whose discs overlap (centres closer than ``2 r``)."""
    gap = jnp.linalg.norm(centres[:, None, :] - centres[None, :, :], axis=-1)
    others = ~jnp.eye(centres.shape[0], dtype=bool)
    return (gap < 2 * radius) & others


def fleet_hits(
    start: jax.Array, arcs: jax.Array, scene_hits: jax.Array, radius
) -> tuple[jax.Array, jax.Array]:
    """One action's sub-steps for every robot at once: where each one collides.

    At sub-step ``k`` every robot still moving stands at its arc pose ``arcs[:, k]``
    and every stopped robot where it stopped. A moving robot is hit at ``k`` when its
    arc pose collides with the scene (``scene_hits``) or overlaps any other robot
    there: two moving robots that meet are both hit, and a robot running into a
    stopped one is hit. A hit robot stops at its last free sub-step, as
    ``robot.robot_step`` stops it, and others meet it there from then on.

    Args:
      start: ``[K, 2]`` f32 centres before the action; arcs: ``[K, T, 2]`` f32 centres
      at the ``T`` sub-steps; scene_hits: ``[K, T]`` bool; radius: ``[]``.
    Returns:
      ``(hits [K, T] bool``: true at each robot's first colliding sub-step only (the
      ``collides_fn`` answer ``robot_step`` needs), ``final [K, 2]`` f32: where each
      robot ends the action).
    """

    def substep(carry, inputs):
        stopped, here = carry  # [K] bool, [K, 2] the last free centres
        planned, scene_hit = inputs  # [K, 2], [K]
        now = jnp.where(stopped[:, None], here, planned)
        touching = jnp.any(contacts(now, radius), axis=-1)
        hit = ~stopped & (scene_hit | touching)
        here = jnp.where((stopped | hit)[:, None], here, planned)
        return (stopped | hit, here), hit

    num = start.shape[0]
    init = (jnp.zeros((num,), bool), start)
    (_, final), hits = jax.lax.scan(
        substep, init, (jnp.swapaxes(arcs, 0, 1), jnp.swapaxes(scene_hits, 0, 1))
    )
    return jnp.swapaxes(hits, 0, 1), final
