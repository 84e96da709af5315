"""Per-hit velocities from two scans (nddqn_jax/scan_motion.py) on scenes cast in closed
form: a wall, a disc, the robot moving by a known action between the scans."""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest

from nddqn_jax import scan_motion
from tests.shield_reference import cast_fan

ANGLES = np.linspace(-math.pi / 2, math.pi / 2, 17)
DIRS = np.stack([np.cos(ANGLES), np.sin(ANGLES)], axis=-1).astype(np.float32)
MAX_RANGE = 4.0
# Three actions: straight at 0.8 m/s, and turning either way at 0.5 rad/s.
SPEEDS, OMEGAS, INTERVAL = (0.8, 0.8, 0.8), (0.0, 0.5, -0.5), 1.0


def cast(pose, wall_x=None, disc=None):
    """Normalised ranges of the fan from world pose (x, y, θ) (`cast_fan`)."""
    return (cast_fan(ANGLES, MAX_RANGE, pose, wall_x, disc) / MAX_RANGE).astype(np.float32)


def after(pose, action):
    """The pose after holding `action` for one interval (the exact arc)."""
    x, y, th = pose
    v, w = SPEEDS[action], OMEGAS[action]
    if abs(w) < 1e-9:
        return (x + v * INTERVAL * math.cos(th), y + v * INTERVAL * math.sin(th), th)
    th2 = th + w * INTERVAL
    return (
        x + v / w * (math.sin(th2) - math.sin(th)),
        y - v / w * (math.cos(th2) - math.cos(th)),
        th2,
    )


def velocities(before, now, action, xp=np, gate=0.6, link=0.8):
    shift, turn = scan_motion.step_motion(SPEEDS, OMEGAS, INTERVAL)
    memory = scan_motion.ScanMemory(
        xp.asarray(before), xp.asarray(action, xp.int32), xp.asarray(True)
    )
    v, matched = scan_motion.hit_velocities(
        xp.asarray(now), memory, dirs=DIRS, max_range=MAX_RANGE, step_shift=shift,
        step_turn=turn, interval=INTERVAL, max_speed=0.6, gate=gate, link=link, xp=xp,
    )  # fmt: skip
    return np.asarray(v), np.asarray(matched)


def test_step_motion_is_the_arc():
    shift, turn = scan_motion.step_motion(SPEEDS, OMEGAS, INTERVAL)
    for a in range(3):
        x, y, th = after((0.0, 0.0, 0.0), a)
        np.testing.assert_allclose(shift[a], [x, y], atol=1e-6)
        assert turn[a] == pytest.approx(th, abs=1e-6)


@pytest.mark.parametrize("action", [0, 1, 2])
def test_a_standing_wall_reads_as_standing(action):
    start = (0.0, 0.3, 0.2)
    before = cast(start, wall_x=3.0)
    end = after(start, action)
    now = cast(end, wall_x=3.0)
    v, matched = velocities(before, now, action)
    seen = now < 1.0
    assert seen.sum() >= 5
    # Every hit but the fan's ends matches: those came into range with the step.
    assert matched[seen][1:-1].all() and not matched[~seen].any()
    seen = matched
    # Across the wall (its normal in the robot's frame) nothing moves: the part of the
    # motion that closes on the robot. Along it, the beams' samples slide.
    normal = np.array([math.cos(end[2]), -math.sin(end[2])])
    assert np.abs(v[seen] @ normal).max() < 0.02


@pytest.mark.parametrize("xp", [np, jnp], ids=["numpy", "jax"])
def test_a_disc_driving_at_the_robot_reads_as_closing(xp):
    start = (0.0, 0.0, 0.0)
    disc_then, disc_now = (3.2, 0.0, 0.25), (2.8, 0.0, 0.25)  # 0.4 m/s toward -x
    before = cast(start, disc=disc_then)
    end = after(start, 0)
    now = cast(end, disc=disc_now)
    v, matched = velocities(before, now, 0, xp)
    hit = now < 1.0
    assert hit.sum() >= 1 and matched[hit].all()
    # The beam on the disc's centre line sees it close at the full 0.4 m/s.
    centre = int(np.argmin(np.abs(ANGLES)))
    assert hit[centre]
    np.testing.assert_allclose(v[centre], [-0.4, 0.0], atol=0.02)


def test_unmatched_hits_have_no_velocity():
    start = (0.0, 0.0, 0.0)
    before = cast(start)  # nothing in view
    now = cast(after(start, 0), disc=(2.0, 0.0, 0.25))
    v, matched = velocities(before, now, 0)
    assert not matched.any()
    assert (v == 0).all()


def test_no_previous_scan_matches_nothing():
    now = cast((0.0, 0.0, 0.0), wall_x=2.0)
    memory = scan_motion.empty_memory((), 17)
    shift, turn = scan_motion.step_motion(SPEEDS, OMEGAS, INTERVAL)
    _, matched = scan_motion.hit_velocities(
        now, memory, dirs=DIRS, max_range=MAX_RANGE, step_shift=shift, step_turn=turn,
        interval=INTERVAL, max_speed=0.6, gate=0.6, link=0.8,
    )  # fmt: skip
    assert not matched.any()


def test_speeds_are_clipped_to_the_maximum():
    start = (0.0, 0.0, 0.0)
    before = cast(start, disc=(3.5, 0.0, 0.25))
    now = cast(after(start, 0), disc=(2.5, 0.0, 0.25))  # 1 m/s, above max_speed 0.6
    v, matched = velocities(before, now, 0, gate=1.2)
    centre = int(np.argmin(np.abs(ANGLES)))
    assert matched[centre]
    assert np.linalg.norm(v[centre]) == pytest.approx(0.6, abs=1e-5)
