"""Independent references for the safety layer's tests (test_shield.py,
test_shield_tracking.py, test_scan_motion.py): range fans cast in closed form and the
layer's clearance by plain world-frame loops, the robot moved by `envs.robot`'s own arc
integration (another code path than the layer's precomputed arcs)."""

from __future__ import annotations

import itertools
import math

import jax.numpy as jnp
import numpy as np

from envs import robot as rb
from nddqn_jax import shield


def observation(robot, ranges):
    """An observation whose range block is `ranges` (metres); the rest arbitrary."""
    rest = np.asarray([0.5, 0.0, 1.0, 1.0, 0.0], np.float32)
    scaled = np.clip(np.asarray(ranges, np.float32) / robot.max_range, 0.0, 1.0)
    return np.concatenate([np.tile(scaled, robot.range_frames), rest]).astype(np.float32)


def cast_fan(angles, max_range, pose, wall_x=None, disc=None):
    """Ranges (metres) of beams at `angles` from world pose (x, y, θ): the nearest of a
    wall x = wall_x and a disc (cx, cy, r), by closed-form line and circle crossings."""
    x, y, th = pose
    out = []
    for a in angles:
        d = np.array([math.cos(th + a), math.sin(th + a)])
        best = max_range
        if wall_x is not None and d[0] > 1e-9:
            best = min(best, (wall_x - x) / d[0])
        if disc is not None:
            cx, cy, r = disc
            f = np.array([x - cx, y - cy])
            b, c = f @ d, f @ f - r * r
            if b * b - c >= 0 and -b - math.sqrt(b * b - c) > 0:
                best = min(best, -b - math.sqrt(b * b - c))
        out.append(best)
    return np.asarray(out)


def brute_clearance(robot, config, pose, world_hits, world_velocity=None):
    """Per first action: the best, over every sequence of `config.depth` actions that
    starts with it, of the smallest distance to a hit minus `radius` and an allowance
    over the sample times. Without `world_velocity`: `|robot - hit| - radius -
    obstacle_speed t` (the one-scan layer). With it (one velocity per hit, the tracking
    layer): `min(|robot - (hit + v t)|, |robot - hit|) - radius - track_spread t`."""
    step_times = [config.horizon * k / config.num_points for k in range(1, config.num_points + 1)]
    actions = list(zip(robot.action_speeds, robot.omegas, strict=True))
    velocity = world_velocity if world_velocity is not None else [None] * len(world_hits)
    speed = config.obstacle_speed if world_velocity is None else config.track_spread
    best = [-np.inf] * len(actions)
    for sequence in itertools.product(range(len(actions)), repeat=config.depth):
        start, worst = jnp.asarray(pose, jnp.float32), shield.NO_HIT
        for step, a in enumerate(sequence):
            v, w = actions[a]
            for t in step_times:
                p = np.asarray(rb.integrate_arc(start, jnp.float32(v), jnp.float32(w), t))
                elapsed = step * config.horizon + t
                for h, u in zip(world_hits, velocity, strict=True):
                    d = math.hypot(p[0] - h[0], p[1] - h[1])
                    if u is not None:
                        moved = (h[0] + u[0] * elapsed, h[1] + u[1] * elapsed)
                        d = min(d, math.hypot(p[0] - moved[0], p[1] - moved[1]))
                    worst = min(worst, d - robot.radius - speed * elapsed)
            start = rb.integrate_arc(start, jnp.float32(v), jnp.float32(w), config.horizon)
        best[sequence[0]] = max(best[sequence[0]], worst)
    return np.asarray(best)
