"""Per-hit velocities from two consecutive range scans, for the safety layer's tracking
mode (`nddqn_jax.shield`, ``ShieldConfig.track``).

The robot knows the action it held over the last interval, so it knows how it moved:
action ``a`` shifts it by ``step_shift[a]`` (metres, in the previous robot frame) and
turns it by ``step_turn[a]`` (radians), the exact arc of `shield.arc_points` over one
``interval``. The previous scan's hit points, moved into the current robot frame by
that motion, are where the surfaces were one interval ago. A standing surface returns
(up to the beams sampling it at other places) to where it was; a moving one has moved.

Each current hit point is matched to the nearest point of the previous scan, read as
a polyline: two neighbouring beams that both returned and whose hit points lie within
``link`` metres of each other are taken to see one surface, and the segment between
them counts. A wall then matches itself (its points slide along it as the robot moves,
and stay on the segment), while a capsule's points match the capsule's old points, one
interval's motion away. The displacement to the match, over the interval, is the hit's
velocity estimate, clipped to ``max_speed``. What lies along a surface is lost (the
aperture problem): the estimate is the motion across the surface, the part that
closes on the robot.

A hit with no match within ``gate`` metres (a surface that came into view, or a first
scan) is *unmatched*: the caller treats it as possibly moving at the worst case.

Written once over an array module ``xp`` (numpy or ``jax.numpy``), as `shield` is.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

# A normalised range at or above this is a beam that saw nothing (as `shield.NO_RETURN`).
NO_RETURN = 1.0 - 1.0e-6
# Squared distance standing in for "no candidate" (metres²).
FAR = 1.0e12


class ScanMemory(NamedTuple):
    """What the tracking layer keeps between steps, per robot (leading axes ``[...]``).

    ranges: ``[..., S]`` the previous scan (normalised, as in the observation);
    action: ``[...]`` int32 the action held since; valid: ``[...]`` bool, False before
    the first step of an episode (nothing to compare with)."""

    ranges: object
    action: object
    valid: object


def empty_memory(shape: tuple[int, ...], num_sensors: int, xp=np) -> ScanMemory:
    """A memory with no previous scan, for robots of leading shape ``shape``."""
    return ScanMemory(
        ranges=xp.ones((*shape, num_sensors), xp.float32),
        action=xp.zeros(shape, xp.int32),
        valid=xp.zeros(shape, bool),
    )


def step_motion(speeds, omegas, interval: float) -> tuple[np.ndarray, np.ndarray]:
    """``(shift [A, 2], turn [A])`` float32: where each action takes the robot in one
    ``interval`` (in its frame at the start) and how far it turns."""
    v = np.asarray(speeds, np.float64)
    w = np.asarray(omegas, np.float64)
    t = float(interval)
    turning = np.abs(w) > 1e-9
    safe_w = np.where(turning, w, 1.0)
    x = np.where(turning, v / safe_w * np.sin(safe_w * t), v * t)
    y = np.where(turning, v / safe_w * (1.0 - np.cos(safe_w * t)), 0.0)
    return np.stack([x, y], axis=-1).astype(np.float32), (w * t).astype(np.float32)


def hit_points(ranges, dirs, max_range: float, xp=np):
    """``(points [..., S, 2] metres in the robot frame, seen [..., S] bool)``."""
    points = (ranges * max_range)[..., :, None] * xp.asarray(dirs)
    return points, ranges < NO_RETURN


def previous_in_current_frame(points, action, step_shift, step_turn, xp=np):
    """``points [..., S, 2]`` of the previous robot frame, seen from the robot's frame
    after it held ``action [...]`` for one interval: ``R(-turn) (p - shift)``."""
    shift = xp.asarray(step_shift)[action]  # [..., 2]
    turn = xp.asarray(step_turn)[action]  # [...]
    c, s = xp.cos(turn)[..., None], xp.sin(turn)[..., None]
    rel = points - shift[..., None, :]
    x, y = rel[..., 0], rel[..., 1]
    return xp.stack([c * x + s * y, -s * x + c * y], axis=-1)


def nearest_on_scan(current, previous, previous_seen, link: float, xp=np):
    """``(nearest [..., S, 2], distance [..., S])``: for each current point, the nearest
    point of the previous scan read as a polyline (module docstring); ``distance`` is
    ``sqrt(FAR)`` where the previous scan has nothing."""
    p = current[..., :, None, :]  # [..., S, 1, 2]
    # Segments between neighbouring beams that see one surface.
    a, b = previous[..., :-1, :], previous[..., 1:, :]
    ab = b - a
    length2 = xp.sum(ab * ab, axis=-1)  # [..., S - 1]
    linked = previous_seen[..., :-1] & previous_seen[..., 1:] & (length2 <= link * link)
    t = xp.sum((p - a[..., None, :, :]) * ab[..., None, :, :], axis=-1)
    t = xp.clip(t / xp.maximum(length2, 1e-12)[..., None, :], 0.0, 1.0)  # [..., S, S - 1]
    on_segment = a[..., None, :, :] + t[..., None] * ab[..., None, :, :]
    d2_segment = xp.sum((p - on_segment) ** 2, axis=-1)
    d2_segment = xp.where(linked[..., None, :], d2_segment, FAR)
    # The points themselves (an isolated hit belongs to no segment).
    on_point = xp.broadcast_to(
        previous[..., None, :, :], on_segment.shape[:-2] + previous.shape[-2:]
    )
    d2_point = xp.sum((p - on_point) ** 2, axis=-1)
    d2_point = xp.where(previous_seen[..., None, :], d2_point, FAR)
    candidates = xp.concatenate([on_segment, on_point], axis=-2)  # [..., S, 2S - 1, 2]
    d2 = xp.concatenate([d2_segment, d2_point], axis=-1)  # [..., S, 2S - 1]
    best = xp.argmin(d2, axis=-1)
    nearest = xp.take_along_axis(candidates, best[..., None, None], axis=-2)[..., 0, :]
    distance = xp.sqrt(xp.take_along_axis(d2, best[..., None], axis=-1)[..., 0])
    return nearest, distance


def hit_velocities(
    ranges,
    memory: ScanMemory,
    *,
    dirs,
    max_range: float,
    step_shift,
    step_turn,
    interval: float,
    max_speed: float,
    gate: float,
    link: float,
    xp=np,
):
    """``(velocity [..., S, 2] m/s in the robot frame, matched [..., S] bool)`` of each
    current hit point (module docstring); zero velocity where unmatched."""
    current, seen = hit_points(ranges, dirs, max_range, xp)
    before, before_seen = hit_points(memory.ranges, dirs, max_range, xp)
    before = previous_in_current_frame(before, memory.action, step_shift, step_turn, xp)
    nearest, distance = nearest_on_scan(current, before, before_seen, link, xp)
    matched = seen & memory.valid[..., None] & (distance <= gate)
    velocity = (current - nearest) / interval
    speed = xp.sqrt(xp.sum(velocity * velocity, axis=-1))
    scale = xp.minimum(1.0, max_speed / xp.maximum(speed, 1e-9))
    velocity = xp.where(matched[..., None], velocity * scale[..., None], 0.0)
    return velocity.astype(xp.float32), matched
