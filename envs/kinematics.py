"""Differential-drive kinematics on plain arrays: wheel <-> body speeds and exact arcs.

Pure jittable functions of poses ``(x, y, θ)`` (metres, radians, θ counter-clockwise
from +x) and speeds ``(v, ω)``; they know nothing of ``RobotConfig``. ``envs/robot.py``
builds the per-action helpers on them and re-exports them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

# Below this |ω| the arc formulas switch to their straight-line limit.
_OMEGA_EPS = 1e-6


def wheel_to_body(
    v_left: jax.Array, v_right: jax.Array, wheel_separation: float
) -> tuple[jax.Array, jax.Array]:
    """Wheel rim speeds -> body ``(v, ω)``: ``v = (v_r + v_l)/2``, ``ω = (v_r - v_l)/W_p``.

    (The paper's eq. (1) drops ``W_p``.) Any matching shapes, f32.
    """
    return (v_right + v_left) / 2, (v_right - v_left) / wheel_separation


def body_to_wheel(
    v: jax.Array, omega: jax.Array, wheel_separation: float
) -> tuple[jax.Array, jax.Array]:
    """Body ``(v, ω)`` -> wheel rim speeds ``(v_l, v_r) = (v - ω W_p/2, v + ω W_p/2)``."""
    half = omega * (wheel_separation / 2)
    return v - half, v + half


def wrap_angle(angle: jax.Array) -> jax.Array:
    """Angle into [-π, π)."""
    return (angle + jnp.pi) % (2 * jnp.pi) - jnp.pi


def integrate_arc(pose: jax.Array, v: jax.Array, omega: jax.Array, duration) -> jax.Array:
    """Exact pose after holding ``(v, ω)`` for ``duration`` seconds (paper eq. (3)).

    The robot moves along a circle of radius ``v/ω``; the displacement is the chord,
    of length ``v t sinc(ω t / 2)`` along ``θ + ω t / 2``, which stays finite and exact
    as ``ω -> 0`` (a straight line), so no branch is needed.

    Args:
      pose: ``[..., 3]`` f32 ``(x, y, θ)``.
      v, omega: ``[...]`` f32 (broadcast against ``pose[..., 0]``).
      duration: ``[...]`` f32 or a Python float, seconds.
    Returns:
      ``[..., 3]`` f32, θ wrapped to [-π, π).
    """
    x, y, theta = pose[..., 0], pose[..., 1], pose[..., 2]
    turn = omega * duration
    # jnp.sinc is the normalised sinc, sin(πx)/(πx).
    chord = v * duration * jnp.sinc(turn / (2 * jnp.pi))
    mid = theta + turn / 2
    return jnp.stack(
        [x + chord * jnp.cos(mid), y + chord * jnp.sin(mid), wrap_angle(theta + turn)], axis=-1
    )


def arc_min_distance(
    pose: jax.Array, v: jax.Array, omega: jax.Array, duration: jax.Array, point: jax.Array
) -> jax.Array:
    """Exact smallest distance from ``point`` to the arc travelled in ``[0, duration]``.

    On a circle arc of centre ``c`` and radius ``|v/ω|`` the closest point to ``p`` is
    the one in the direction of ``p - c`` if the arc sweeps that direction, else an
    end point; the straight-line case (``|ω|`` tiny) is a point-segment distance.

    Args:
      pose: ``[3]`` f32 start pose; v, omega, duration: ``[]`` f32; point: ``[2]`` f32.
    Returns:
      ``[]`` f32 distance in metres.
    """
    start = pose[:2]
    end = integrate_arc(pose, v, omega, duration)[:2]
    end_dist = jnp.minimum(jnp.linalg.norm(point - start), jnp.linalg.norm(point - end))

    # Straight segment.
    seg = end - start
    seg_len2 = jnp.dot(seg, seg)
    along = jnp.clip(jnp.dot(point - start, seg) / jnp.maximum(seg_len2, 1e-12), 0.0, 1.0)
    line_dist = jnp.linalg.norm(point - (start + along * seg))

    # Circle arc; a safe ω keeps the unused branch finite under jnp.where.
    theta = pose[2]
    turning = jnp.abs(omega) > _OMEGA_EPS
    safe_omega = jnp.where(turning, omega, 1.0)
    rho = v / safe_omega  # signed radius; centre is to the left for rho > 0
    centre = start + rho * jnp.stack([-jnp.sin(theta), jnp.cos(theta)])
    offset = point - centre
    sign = jnp.sign(safe_omega)
    # Angle of the robot seen from the centre at t = 0, and how far it sweeps.
    angle0 = theta - sign * (jnp.pi / 2)
    angle_p = jnp.arctan2(offset[1], offset[0])
    swept = (sign * (angle_p - angle0)) % (2 * jnp.pi)
    inside = swept <= jnp.abs(safe_omega) * duration
    circle_dist = jnp.abs(jnp.linalg.norm(offset) - jnp.abs(rho))
    arc_dist = jnp.where(inside, jnp.minimum(circle_dist, end_dist), end_dist)
    return jnp.where(turning, arc_dist, line_dist)
