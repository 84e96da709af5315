"""envs/robot.py, envs/reward.py: kinematics vs closed forms, observation, rewards, path metrics."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import robot as rb
from envs.reward import REWARD_PRESETS, RewardConfig, safety_reward

CFG = rb.RobotConfig()
# The hand-computed cases below were written for the previous default, kept as the
# "progress" preset (the paper's terms plus 5 (d_prev - d)); tests/test_reward.py
# covers today's default.
REWARD = RewardConfig.progress()
F32 = jnp.float32


def f32(x):
    return jnp.asarray(x, dtype=F32)


# ---------------------------------------------------------------------------
# Kinematics
# ---------------------------------------------------------------------------


def test_action_table_matches_spec():
    table = np.asarray(rb.action_table(CFG))
    np.testing.assert_allclose(table[:, 0], 0.8)
    # REP-103: left (+), right (-), quick left (+1), quick right (-1).
    np.testing.assert_allclose(table[:, 1], [0.0, 0.5, -0.5, 1.0, -1.0])
    v, w = rb.action_velocity(CFG, jnp.asarray([3, 4], jnp.int32))
    np.testing.assert_allclose(np.asarray(w), [1.0, -1.0])


def test_wheel_body_closed_forms_and_round_trip():
    # Equal wheels: straight; opposite wheels: turn on the spot at 2 v_r / W.
    v, w = rb.wheel_to_body(f32(0.3), f32(0.3), 0.4)
    assert float(v) == pytest.approx(0.3) and float(w) == 0.0
    v, w = rb.wheel_to_body(f32(-0.2), f32(0.2), 0.4)
    assert float(v) == 0.0 and float(w) == pytest.approx(1.0)
    rng = np.random.default_rng(0)
    vs, ws = f32(rng.normal(size=100)), f32(rng.normal(size=100))
    vl, vr = rb.body_to_wheel(vs, ws, 0.4)
    v2, w2 = rb.wheel_to_body(vl, vr, 0.4)
    np.testing.assert_allclose(np.asarray(v2), np.asarray(vs), atol=1e-6)
    np.testing.assert_allclose(np.asarray(w2), np.asarray(ws), atol=1e-5)
    # Right wheel faster means a left (+) turn.
    assert float(rb.wheel_to_body(f32(0.1), f32(0.5), 0.4)[1]) > 0


def test_straight_line():
    pose = f32([1.0, 2.0, 0.7])
    out = np.asarray(rb.integrate_arc(pose, f32(0.8), f32(0.0), 2.5))
    np.testing.assert_allclose(
        out, [1 + 2.0 * math.cos(0.7), 2 + 2.0 * math.sin(0.7), 0.7], atol=1e-6
    )


def test_full_circle_radius_v_over_omega():
    pose = f32([0.5, -1.0, 0.3])
    v, w = 0.8, 0.5
    radius = v / w
    centre = np.array([0.5 - radius * math.sin(0.3), -1.0 + radius * math.cos(0.3)])
    times = f32(np.linspace(0.0, 2 * math.pi / w, 50))
    poses = np.asarray(rb.integrate_arc(pose[None], f32(v), f32(w), times))
    np.testing.assert_allclose(np.linalg.norm(poses[:, :2] - centre, axis=1), radius, atol=1e-5)
    np.testing.assert_allclose(poses[-1, :2], [0.5, -1.0], atol=1e-5)
    assert abs(math.remainder(float(poses[-1, 2]) - 0.3, 2 * math.pi)) < 1e-5


def test_left_turn_increases_heading_and_goes_left():
    pose = f32([0.0, 0.0, 0.0])
    left = np.asarray(rb.integrate_arc(pose, f32(0.8), f32(0.5), 1.0))
    right = np.asarray(rb.integrate_arc(pose, f32(0.8), f32(-0.5), 1.0))
    assert left[2] == pytest.approx(0.5) and left[1] > 0
    assert right[2] == pytest.approx(-0.5) and right[1] < 0


def test_arc_matches_numerical_integration():
    rng = np.random.default_rng(1)
    for _ in range(20):
        x, y, th = rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(-math.pi, math.pi)
        v, w, t = rng.uniform(0, 1), rng.choice([0.0, rng.uniform(-2, 2), 1e-7]), rng.uniform(0, 2)
        # RK4 on (x', y', θ') = (v cos θ, v sin θ, ω): independent of the closed form.
        state = np.array([x, y, th])
        n = 400
        h = t / n
        f = lambda s, v=v, w=w: np.array([v * math.cos(s[2]), v * math.sin(s[2]), w])
        for _ in range(n):
            k1 = f(state)
            k2 = f(state + h / 2 * k1)
            k3 = f(state + h / 2 * k2)
            k4 = f(state + h * k3)
            state = state + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out = np.asarray(rb.integrate_arc(f32([x, y, th]), f32(v), f32(w), float(t)))
        np.testing.assert_allclose(out[:2], state[:2], atol=1e-4)
        assert abs(math.remainder(out[2] - state[2], 2 * math.pi)) < 1e-4


def test_arc_poses_are_substeps():
    poses = np.asarray(rb.arc_poses(CFG, f32([0, 0, 0]), f32(0.8), f32(0.0)))
    assert poses.shape == (CFG.num_substeps, 3)
    np.testing.assert_allclose(poses[:, 0], 0.1 * np.arange(1, 9), atol=1e-6)


def test_arc_min_distance_vs_dense_sampling():
    rng = np.random.default_rng(2)
    fn = jax.jit(rb.arc_min_distance)
    for _ in range(60):
        pose = f32([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-math.pi, math.pi)])
        v = f32(rng.choice([0.8, 0.0, rng.uniform(0.1, 1)]))
        w = f32(rng.choice([0.0, 0.5, -0.5, 1.0, -1.0, rng.uniform(-3, 3)]))
        t = f32(rng.uniform(0.0, 3.0))
        point = f32(rng.uniform(-2, 2, size=2))
        times = f32(np.linspace(0, float(t), 20001))
        samples = np.asarray(rb.integrate_arc(pose[None], v, w, times))[:, :2]
        expected = np.min(np.linalg.norm(samples - np.asarray(point), axis=1))
        assert float(fn(pose, v, w, t, point)) == pytest.approx(expected, abs=2e-4)


# ---------------------------------------------------------------------------
# Observation
# ---------------------------------------------------------------------------


def test_observation_layout():
    cfg = dataclasses.replace(CFG, distance_scale=20.0)
    pose = f32([1.0, 1.0, 0.0])
    ranges = f32([4.0, 2.0, 1.0, 8.0, 0.0])
    # Target straight to the left of a robot heading +x: bearing +90°.
    obs = np.asarray(rb.observation(cfg, pose, f32([1.0, 4.0]), ranges, f32([0.8, -0.5])))
    assert obs.shape == (cfg.observation_size,) == (10,) and obs.dtype == np.float32
    np.testing.assert_allclose(obs[:5], [1.0, 0.5, 0.25, 1.0, 0.0])
    assert obs[5] == pytest.approx(3.0 / 20.0)
    np.testing.assert_allclose(obs[6:8], [1.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(obs[8:], [1.0, -0.5])
    # Target behind-right: eq. (18)'s quadrant bug would get this one wrong.
    obs = np.asarray(rb.observation(cfg, pose, f32([0.0, 0.0]), ranges, f32([0, 0])))
    np.testing.assert_allclose(
        obs[6:8], [math.sin(-3 * math.pi / 4), math.cos(-3 * math.pi / 4)], atol=1e-6
    )


# ---------------------------------------------------------------------------
# Reward
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "safe_tm1, safe_t, expected",
    [(True, True, 5.0), (True, False, -5.0), (False, True, 10.0), (False, False, 0.0)],
)
def test_safety_table(safe_tm1, safe_t, expected):
    assert float(safety_reward(REWARD, jnp.asarray(safe_tm1), jnp.asarray(safe_t))) == expected


def test_is_safe_threshold_from_surface():
    # Nearest obstacle 0.7 m from the centre = 0.5 m from the surface: just safe.
    assert bool(rb.is_safe(CFG, f32([4, 4, 0.7, 4, 4])))
    assert not bool(rb.is_safe(CFG, f32([4, 4, 0.69, 4, 4])))


def test_reward_presets_and_validation():
    paper = RewardConfig.paper()
    assert (paper.collision, paper.goal, paper.progress_gain, paper.shaping_gain) == (
        -100.0,
        100.0,
        0.0,
        0.0,
    )
    assert (paper.safe_to_safe, paper.safe_to_unsafe, paper.unsafe_to_safe) == (5.0, -5.0, 10.0)
    assert paper.unsafe_to_unsafe == 0.0
    assert REWARD == dataclasses.replace(paper, progress_gain=5.0)
    assert REWARD.distance == "euclidean" and not REWARD.shaped
    for name in REWARD_PRESETS:
        assert isinstance(RewardConfig.from_preset(name), RewardConfig)
    assert RewardConfig.from_preset("shaped") == RewardConfig()
    with pytest.raises(ValueError, match="preset"):
        RewardConfig.from_preset("nope")
    with pytest.raises(ValueError, match="goal"):
        RewardConfig(goal=float("nan"))
    for bad, field in (
        ({"shaping_gamma": 0.0}, "shaping_gamma"),
        ({"shaping_gamma": 1.5}, "shaping_gamma"),
        ({"shaping_gain": -1.0}, "shaping_gain"),
        ({"distance": "manhattan"}, "distance"),
        ({"distance": 3}, "distance"),
        ({"collision": True}, "collision"),
    ):
        with pytest.raises(ValueError, match=field):
            RewardConfig(**bad)


def test_robot_config_validation():
    for bad in (
        {"wheel_separation": 0.0},
        {"radius": -1.0},
        {"num_substeps": 0},
        {"max_range": 0.0},
        {"max_episode_steps": 0},
        {"omegas": ()},
        {"range_noise_std": -0.1},
    ):
        with pytest.raises(ValueError):
            rb.RobotConfig(**bad)


# ---------------------------------------------------------------------------
# robot_step with hand-made geometry
# ---------------------------------------------------------------------------

WALL_X = 1.5  # a wall filling x >= 1.5


def wall_collides(poses):
    return poses[:, 0] + CFG.radius > WALL_X


def wall_ranges(pose):
    # Forward sensor sees the wall, the others see nothing (4 m).
    return jnp.stack([f32(4.0), f32(4.0), WALL_X - pose[0], f32(4.0), f32(4.0)])


def reset(target, ranges_fn=wall_ranges, cfg=CFG, pose=(0.0, 0.0, 0.0)):
    return rb.robot_reset(cfg, f32(pose), f32(target), jax.random.key(0), ranges_fn)


# Jitted once per (config, geometry) so the tests do not pay eager op-by-op dispatch.
_jit_robot_step = jax.jit(
    rb.robot_step, static_argnames=("config", "reward", "ranges_fn", "collides_fn")
)


def step(
    state, action, target, cfg=CFG, reward=REWARD, ranges_fn=wall_ranges, collides_fn=wall_collides
):
    return _jit_robot_step(
        config=cfg,
        reward=reward,
        state=state,
        action=jnp.asarray(action, jnp.int32),
        target=f32(target),
        key=jax.random.key(1),
        ranges_fn=ranges_fn,
        collides_fn=collides_fn,
    )


def test_collision_stops_at_last_free_substep_and_pays_r1():
    target = (0.0, 3.0)
    state, _ = reset(target)
    out1 = step(state, 0, target)  # to x = 0.8: free (disc reaches 1.0)
    assert not bool(out1.terminated)
    out2 = step(out1.state, 0, target)  # sub-steps 0.9 .. 1.6: first hit at x = 1.4
    assert bool(out2.collided) and bool(out2.terminated) and not bool(out2.truncated)
    assert float(out2.state.pose[0]) == pytest.approx(1.3, abs=1e-5)
    # Hand-computed parts: safety from the forward range (1.5 - x) - 0.2 vs 0.5.
    # x=0.8 -> 0.5 safe; x=1.3 -> 0.0 unsafe: S -> NS = -5.
    d1, d2 = math.hypot(0.8, 3.0), math.hypot(1.3, 3.0)
    assert float(out2.parts.collision) == -100.0
    assert float(out2.parts.goal) == 0.0
    assert float(out2.parts.safety) == -5.0
    assert float(out2.parts.progress) == pytest.approx(5.0 * (d1 - d2), abs=1e-4)
    assert float(out2.parts.shaping) == 0.0
    assert float(out2.reward) == pytest.approx(-105.0 + 5.0 * (d1 - d2), abs=1e-4)
    assert int(out2.state.metrics.outcome) == rb.OUTCOME_COLLISION
    assert float(out2.state.metrics.path_length) == pytest.approx(0.8 + 0.5, abs=1e-5)


def test_first_substep_collision_keeps_start_pose():
    target = (0.0, 3.0)
    state, _ = reset(target, pose=(1.25, 0.0, 0.0))  # disc edge at 1.45: free
    out = step(state, 0, target)
    assert bool(out.collided)
    np.testing.assert_allclose(np.asarray(out.state.pose), [1.25, 0.0, 0.0], atol=1e-6)
    assert float(out.state.metrics.path_length) == 0.0


def test_goal_reached_along_segment_not_only_at_end():
    # The arc passes 0.45 m from the target at x = 0.4; its end is 0.60 m away.
    target = (0.4, 0.45)
    state, _ = reset(target)
    out = step(state, 0, target)
    end = np.asarray(out.state.pose[:2])
    assert np.linalg.norm(end - np.asarray(target)) > CFG.goal_radius
    assert bool(out.reached) and bool(out.terminated)
    assert float(out.parts.goal) == 100.0 and float(out.parts.collision) == 0.0
    assert int(out.state.metrics.outcome) == rb.OUTCOME_SUCCESS


def test_goal_before_collision_wins_goal_after_collision_does_not():
    # Target near x = 1.1 (before the first colliding sub-step at x = 1.4): success.
    state, _ = reset((1.1, 0.3), pose=(0.6, 0.0, 0.0))
    out = step(state, 0, (1.1, 0.3))
    assert bool(jnp.any(wall_collides(rb.arc_poses(CFG, state.pose, f32(0.8), f32(0.0)))))
    assert bool(out.reached) and not bool(out.collided)
    assert float(out.parts.collision) == 0.0 and float(out.parts.goal) == 100.0
    # Target 0.56 m past the stop point x = 1.3 (reachable only by going on): collision.
    state, _ = reset((1.85, 0.1), pose=(0.6, 0.0, 0.0))
    out = step(state, 0, (1.85, 0.1))
    assert bool(out.collided) and not bool(out.reached)
    assert float(out.state.pose[0]) == pytest.approx(1.3, abs=1e-5)


def open_ranges(pose):
    return jnp.full((5,), 4.0, F32) + 0.0 * pose[0]


def no_collision(poses):
    return jnp.zeros(poses.shape[:1], bool)


def test_truncation_not_termination_and_path_metrics():
    cfg = dataclasses.replace(CFG, max_episode_steps=7)
    target = (100.0, 100.0)
    state, _ = reset(target, ranges_fn=open_ranges, cfg=cfg)
    actions = [0, 1, 1, 0, 2, 4, 0]
    stepped = jax.jit(
        lambda s, a: rb.robot_step(
            cfg, REWARD, s, a, f32(target), jax.random.key(0), open_ranges, no_collision
        )
    )
    for k, a in enumerate(actions):
        out = stepped(state, jnp.asarray(a, jnp.int32))
        state = out.state
        last = k == len(actions) - 1
        assert bool(out.truncated) == last and not bool(out.terminated)
        assert float(out.parts.safety) == 5.0  # open space: S -> S every step
    m = state.metrics
    assert int(m.outcome) == rb.OUTCOME_TIMEOUT
    assert int(m.num_steps) == 7 and float(rb.elapsed_time(cfg, m)) == 7.0
    assert int(m.num_turns) == 2  # runs [1, 1] and [2, 4]
    assert float(m.path_length) == pytest.approx(7 * 0.8, abs=1e-5)
    expected_curv = (0.5 + 0.5 + 0.5 + 1.0) / 0.8 / 7
    assert float(rb.average_curvature(m)) == pytest.approx(expected_curv, abs=1e-6)


def test_progress_term_and_unsafe_to_safe():
    # Starts unsafe (an obstacle 0.3 m ahead of the surface), leaves it behind: NS -> S.
    def ranges(pose):
        return jnp.stack([f32(4.0), f32(4.0), f32(0.5) + 0.0 * pose[0], f32(4.0), f32(4.0)])

    def ranges_after(pose):
        return jnp.full((5,), 4.0, F32) + 0.0 * pose[0]

    state, _ = reset((5.0, 0.0), ranges_fn=ranges)
    assert not bool(state.safe)
    out = step(state, 0, (5.0, 0.0), ranges_fn=ranges_after, collides_fn=no_collision)
    assert float(out.parts.safety) == 10.0
    assert float(out.parts.progress) == pytest.approx(5.0 * 0.8, abs=1e-5)
    paper = step(
        state,
        0,
        (5.0, 0.0),
        reward=RewardConfig.paper(),
        ranges_fn=ranges_after,
        collides_fn=no_collision,
    )
    assert float(paper.reward) == 10.0


def test_noise_changes_observation_not_safety():
    cfg = dataclasses.replace(CFG, range_noise_std=0.5)
    state, _ = reset((5.0, 0.0), ranges_fn=open_ranges, cfg=cfg)
    out = rb.robot_step(
        cfg,
        REWARD,
        state,
        jnp.asarray(0, jnp.int32),
        f32([5.0, 0.0]),
        jax.random.key(3),
        open_ranges,
        no_collision,
    )
    assert not np.allclose(np.asarray(out.ranges), 4.0)
    assert np.all(np.asarray(out.ranges) >= 0) and np.all(np.asarray(out.ranges) <= 4.0)
    assert bool(out.state.safe)


def test_jit_matches_eager():
    target = (0.0, 3.0)
    state, _ = reset(target)
    eager = rb.robot_step(
        CFG,
        REWARD,
        state,
        jnp.asarray(3, jnp.int32),
        f32(target),
        jax.random.key(1),
        wall_ranges,
        wall_collides,
    )
    jitted = step(state, 3, target)
    for a, b in zip(jax.tree.leaves(eager), jax.tree.leaves(jitted), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-6)


def test_where_done_selects_per_env():
    done = jnp.asarray([True, False])
    reset_tree = {"a": jnp.zeros((2, 3)), "b": jnp.zeros((2,))}
    step_tree = {"a": jnp.ones((2, 3)), "b": jnp.ones((2,))}
    out = rb.where_done(done, reset_tree, step_tree)
    np.testing.assert_array_equal(np.asarray(out["a"]), [[0, 0, 0], [1, 1, 1]])
    np.testing.assert_array_equal(np.asarray(out["b"]), [0, 1])
