"""E2's variants (envs/layouts.py, envs/mjx/): e2-static, e2-patrol, the mover-speed override.

References are independent of the code under test: the boxes' distances computed
here from the layout table, a patrol simulated on the host by small steps that turn
round at the segment's ends, and speed x action_duration by hand.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.layouts import E2, E2_PATROL, E2_STATIC, SceneLayout, check_layout
from envs.mjx.geometry import MoverState

BATCH = 8


def _box_distance(point, box) -> float:
    """Distance from a point to an axis-aligned box (cx, cy, sx, sy), by hand."""
    cx, cy, sx, sy = box
    dx = max(abs(point[0] - cx) - sx / 2, 0.0)
    dy = max(abs(point[1] - cy) - sy / 2, 0.0)
    return math.hypot(dx, dy)


@functools.cache
def _jitted(env):
    """``env``'s batched ``reset``, ``reset_at`` and ``step`` under jit, built once per
    env so that repeated rollouts on it reuse one compilation."""
    return tuple(jax.jit(jax.vmap(f)) for f in (env.reset, env.reset_at, env.step))


@pytest.fixture(scope="module", autouse=True)
def _release_jitted():
    """Drop ``_jitted``'s envs and compilations when this module's tests are done."""
    yield
    _jitted.cache_clear()


def _rollout(env, steps: int, seed: int = 0, pose=None, movers=None):
    """``BATCH`` episodes of the action quick-left (a 0.8 m circle), from ``pose`` (and
    ``movers``) when given: the movers' positions and velocities ``[T + 1, B, M, 2]``
    and the steps' ``done [T, B]``."""
    reset_drawn, reset_at, step = _jitted(env)
    reset = reset_at if pose is not None else reset_drawn
    keys = jax.random.split(jax.random.key(seed), BATCH)
    if pose is None:
        state = reset(keys)
    else:
        state = reset(keys, jnp.broadcast_to(jnp.asarray(pose, jnp.float32), (BATCH, 3)), movers)
    pos, vel, done = [state.info["movers"].pos], [state.info["movers"].vel], []
    for _ in range(steps):
        state = step(state, jnp.full((BATCH,), 3, jnp.int32))  # quick left: a tight circle
        pos.append(state.info["movers"].pos)
        vel.append(state.info["movers"].vel)
        done.append(state.done)
    return np.stack(pos), np.stack(vel), np.stack(done)


# S: quick-left from here circles (radius 0.8 m about (1.2, 2.0)) >= 0.17 m clear of
# the walls and box 0, far from the patrols and the movers placed by hand below.
CIRCLING = (1.2, 1.2, 0.0)


def test_variants_are_registered_with_their_layouts():
    for name, layout in (("e2-static", E2_STATIC), ("e2-patrol", E2_PATROL)):
        assert name in envs.list_envs()
        config = envs.default_config(name)
        assert config.layout == layout and config.layout.name == name
        assert check_layout(layout) == []
    assert E2_STATIC.mover_speed == 0.0 and E2_STATIC.mover_motion == "bounce"
    assert E2_PATROL.mover_motion == "patrol" and E2_PATROL.mover_speed == pytest.approx(0.2)
    # Everything but the movers' motion is E2's.
    for layout in (E2_STATIC, E2_PATROL):
        assert layout.boxes == E2.boxes and layout.waypoints == E2.waypoints
        assert layout.mover_starts == E2.mover_starts and layout.num_movers == 2


def test_patrol_segments_clear_the_boxes_walls_and_waypoints():
    r = E2_PATROL.mover_radius
    for (a, b), point in zip(E2_PATROL.mover_patrols, E2_PATROL.mover_starts, strict=True):
        # Through the mover's own point (here: its midpoint).
        np.testing.assert_allclose(np.add(a, b) / 2, point)
        for t in np.linspace(0.0, 1.0, 301):
            p = (a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))
            nearest_box = min(_box_distance(p, box) for box in E2.boxes)
            wall = min(p[0], p[1], 12.0 - p[0], 12.0 - p[1])
            assert nearest_box >= 0.75 - 1e-9 and wall >= 3.0 - 1e-9
            assert nearest_box - r > 0.45  # the robot (0.4 m across) passes between
            for waypoint in (*E2.waypoints, E2.start):
                assert math.dist(p, waypoint) >= 1.6 - 1e-9


def test_layout_rejects_bad_patrols():
    with pytest.raises(ValueError, match="mover_motion"):
        dataclasses.replace(E2, mover_motion="orbit")
    with pytest.raises(ValueError, match="one segment per mover"):
        dataclasses.replace(E2_PATROL, mover_patrols=E2_PATROL.mover_patrols[:1])
    with pytest.raises(ValueError, match="must pass through"):
        dataclasses.replace(E2_PATROL, mover_patrols=(((7.0, 3.0), (7.0, 6.0)),) * 2)
    with pytest.raises(ValueError, match="patrol"):
        dataclasses.replace(E2, mover_patrols=E2_PATROL.mover_patrols)
    with pytest.raises(ValueError, match="mover_speed"):
        dataclasses.replace(E2, mover_speed=-0.1)
    # check_layout finds a segment that runs into a box (box 4 spans x 5.45..6.75).
    into_box = dataclasses.replace(
        E2_PATROL,
        mover_starts=((7.6, 4.5), (5.0, 7.6)),
        mover_patrols=(E2_PATROL.mover_patrols[0], ((5.0, 7.6), (5.0, 6.0))),
    )
    assert isinstance(into_box, SceneLayout)
    assert any("patrol 1" in problem for problem in check_layout(into_box))


@pytest.mark.parametrize("mode", ["kinematic", "dynamic"])
def test_static_movers_stand_still_at_random_places(mode):
    env = envs.make("e2-static", mode=mode)
    pos, vel, done = _rollout(env, 3)
    np.testing.assert_array_equal(vel, 0.0)
    # No step moves them (an episode that ends places them anew: compare within one).
    same = np.all(pos[1:] == pos[:-1], axis=(-1, -2))  # [T, B]
    assert np.all(same | (done > 0)) and np.mean(done) < 0.5
    # Random places: the 8 episodes' movers differ, all in free space.
    flat = pos[0].reshape(-1, 2)
    assert len({tuple(np.round(p, 3)) for p in flat}) == flat.shape[0]
    assert np.all(E2.clearance(flat) >= 0.6 - 1e-5)


def _host_patrol(start, direction_sign, segment, speed, dt, steps, substeps=1000):
    """Positions after each of `steps` steps of `dt`: small moves, turning at the ends."""
    (a, b) = np.asarray(segment, float)
    length = np.linalg.norm(b - a)
    unit = (b - a) / length
    s = float(np.dot(np.asarray(start, float) - a, unit))
    sign = direction_sign
    out = []
    h = dt / substeps
    for _ in range(steps):
        for _ in range(substeps):
            s += sign * speed * h
            if s > length:
                s, sign = 2 * length - s, -sign
            elif s < 0:
                s, sign = -s, -sign
        out.append(a + s * unit)
    return np.asarray(out)


@pytest.mark.parametrize("mode", ["kinematic", "dynamic"])
def test_patrol_follows_its_segments(mode):
    env = envs.make("e2-patrol", mode=mode)
    steps = 34  # over one loop: 2 x 3 m at 0.2 m/s is 30 s
    pos, vel, done = _rollout(env, steps, pose=CIRCLING)
    assert not np.any(done)  # the circling robot stays clear: one episode throughout
    pos, vel = np.asarray(pos, float), np.asarray(vel, float)
    np.testing.assert_allclose(np.linalg.norm(vel, axis=-1), 0.2, rtol=1e-5)
    for m, segment in enumerate(E2_PATROL.mover_patrols):
        a, b = np.asarray(segment)
        unit = (b - a) / np.linalg.norm(b - a)
        for n in range(BATCH):
            sign = 1.0 if np.dot(vel[0, n, m], unit) > 0 else -1.0
            want = _host_patrol(pos[0, n, m], sign, segment, 0.2, 1.0, steps)
            np.testing.assert_allclose(pos[1:, n, m], want, atol=2e-4)
    # On the segments, clear of the boxes, both ends reached (a whole loop).
    flat = pos.reshape(-1, 2, 2)
    r = E2.mover_radius
    np.testing.assert_allclose(flat[:, 0, 0], 7.6, atol=1e-5)
    np.testing.assert_allclose(flat[:, 1, 1], 7.6, atol=1e-5)
    assert flat[:, 0, 1].min() < 3.0 + 0.2 and flat[:, 0, 1].max() > 6.0 - 0.2
    assert np.all(flat[:, 0, 1] >= 3.0 - 1e-5) and np.all(flat[:, 0, 1] <= 6.0 + 1e-5)
    assert np.all(E2.clearance(flat.reshape(-1, 2)) - r >= 0.5 - 1e-4)


def test_patrol_start_phase_is_random_and_away_from_the_robot():
    env = envs.make("e2-patrol", task="random-goals")
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(3), 64))
    pos = np.asarray(state.info["movers"].pos)  # [64, 2, 2]
    robot = np.asarray(state.info["robot"].pose)[:, None, :2]
    assert len(np.unique(np.round(pos[:, 0, 1], 4))) > 40  # phases differ per episode
    gap = np.linalg.norm(pos - robot, axis=-1)
    # 16 candidate phases, the first >= 2 m away; a 3 m segment keeps its far end
    # >= 1.5 m from any robot start, so the farthest candidate is never a touch.
    assert np.mean(np.min(gap, axis=-1) >= 2.0) > 0.9
    assert np.all(gap > E2.mover_radius + 0.2 + 0.5)


@pytest.mark.parametrize("speed, duration", [(0.1, 1.0), (0.2, 1.0), (0.4, 0.5)])
def test_mover_speed_override_sets_the_displacement_per_step(speed, duration):
    env = envs.make("e2", mover_speed=speed, action_duration=duration)
    assert env.layout.mover_speed == speed
    # Movers in the open middle of the arena's free cross (>= 1 m from every box and
    # wall), heading along +-x or at 45 degrees; one step keeps them there.
    start = np.asarray([[7.6, 4.5], [4.5, 7.6]], np.float32)
    pos, vel = [], []
    for heading in (0.0, math.pi / 4, math.pi, -3 * math.pi / 4):
        v = speed * np.asarray([math.cos(heading), math.sin(heading)], np.float32)
        movers = MoverState(
            jnp.broadcast_to(jnp.asarray(start), (BATCH, 2, 2)),
            jnp.broadcast_to(jnp.asarray(np.stack([v, -v])), (BATCH, 2, 2)),
        )
        p, w, done = _rollout(env, 2, pose=CIRCLING, movers=movers)
        assert not np.any(done)
        pos.append(p)
        vel.append(w)
    step = np.linalg.norm(np.diff(np.stack(pos), axis=1), axis=-1)  # [H, T, B, M]
    np.testing.assert_allclose(step, speed * duration, rtol=1e-4)
    # Drawn movers (a plain reset) move at the overridden speed too.
    state = _jitted(env)[0](jax.random.split(jax.random.key(1), BATCH))
    np.testing.assert_allclose(
        np.linalg.norm(np.asarray(state.info["movers"].vel), axis=-1), speed, rtol=1e-5
    )
