"""The safety layer's tracking mode (ShieldConfig.track): clearances against a
brute-force world-frame loop, hand-made walls and capsules cast in closed form, and its
numpy (exported) and JAX (evaluated) forms against each other."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import robot as rb
from experiments.export import policy_metadata
from experiments.robot_options import sensor_angles
from nddqn_jax import scan_motion, shield
from nddqn_jax.export import Policy, PolicyError, to_onnx
from tests.shield_reference import brute_clearance, cast_fan, observation

ROBOT17 = rb.RobotConfig(sensor_angles=sensor_angles(17), distance_scale=12.0)


def cast(robot, pose, wall_x=None, disc=None):
    return cast_fan(robot.sensor_angles, robot.max_range, pose, wall_x, disc)


def memory_of(robot, ranges, action):
    """The layer's memory after `action` on a scan of `ranges` metres."""
    scaled = np.clip(np.asarray(ranges, np.float32) / robot.max_range, 0.0, 1.0)
    return scan_motion.ScanMemory(scaled, np.int32(action), np.bool_(True))


@pytest.mark.parametrize("seed", range(3))
def test_tracked_clearance_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    robot = ROBOT17
    config = shield.ShieldConfig(
        horizon=1.0, num_points=int(rng.integers(2, 5)), margin=0.05, obstacle_speed=0.4,
        depth=1 + seed % 2, track=True, track_spread=float(rng.uniform(0.0, 0.2)),
    )  # fmt: skip
    tables = shield.make_tables(robot, config)
    pose = np.asarray([rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-0.5, 0.5)])  # facing +x
    action = int(rng.integers(0, robot.num_actions))
    # A disc moving at 0.3 m/s beside a wall; the robot held `action` between the scans.
    disc0 = (pose[0] + 2.6 * math.cos(pose[2]), pose[1] + 2.6 * math.sin(pose[2]), 0.25)
    disc1 = (
        disc0[0] - 0.3 * math.cos(pose[2] + 0.4),
        disc0[1] - 0.3 * math.sin(pose[2] + 0.4),
        0.25,
    )
    wall = pose[0] + 3.0
    then = pose
    now_pose = np.asarray(rb.integrate_arc(jnp.asarray(then, jnp.float32),
                                           jnp.float32(robot.action_speeds[action]),
                                           jnp.float32(robot.omegas[action]),
                                           robot.action_duration))  # fmt: skip
    before = cast(robot, then, wall_x=wall, disc=disc0)
    now = cast(robot, now_pose, wall_x=wall, disc=disc1)
    obs = observation(robot, now)
    memory = memory_of(robot, before, action)
    velocity, matched = shield.hit_motion(obs, memory, tables)
    got = shield.clearance(obs, tables, np, memory)
    # The reference in the world frame, from the layer's own velocity estimates (their
    # own tests are tests/test_scan_motion.py): the clearance arithmetic is checked.
    c, s = math.cos(now_pose[2]), math.sin(now_pose[2])
    hits, vels, marks = [], [], []
    for j, (r, a) in enumerate(zip(now, robot.sensor_angles, strict=True)):
        if r >= robot.max_range:
            continue
        hits.append((now_pose[0] + r * math.cos(now_pose[2] + a),
                     now_pose[1] + r * math.sin(now_pose[2] + a)))  # fmt: skip
        vx, vy = velocity[j]
        vels.append((c * vx - s * vy, s * vx + c * vy))
        marks.append(bool(matched[j]))
    assert any(marks) and len(hits) > 3
    assert max(math.hypot(*u) for u in vels) > 0.1  # the disc's hits move
    want = brute_clearance(robot, config, now_pose, hits, vels)
    np.testing.assert_allclose(got, want, atol=3e-4)
    got_jax = shield.clearance(jnp.asarray(obs), tables, jnp,
                               jax.tree_util.tree_map(jnp.asarray, memory))  # fmt: skip
    np.testing.assert_allclose(np.asarray(got_jax), got, atol=1e-4)


def _straight_after(robot, pose):
    v, w = jnp.float32(robot.action_speeds[0]), jnp.float32(robot.omegas[0])
    start = jnp.asarray(pose, jnp.float32)
    return np.asarray(rb.integrate_arc(start, v, w, robot.action_duration))


def test_a_standing_wall_is_no_false_alarm_when_tracked():
    robot = ROBOT17
    start = (0.0, 0.0, 0.0)
    # Far enough that the straight arc clears the wall itself, near enough that a
    # wall moving at 0.4 m/s would not be cleared.
    wall = 0.8 + 0.8 + robot.radius + 0.3
    before = cast(robot, start, wall_x=wall)
    now = cast(robot, _straight_after(robot, start), wall_x=wall)
    obs = observation(robot, now)
    blind = shield.make_tables(robot, shield.ShieldConfig(obstacle_speed=0.4))
    tracked = shield.make_tables(robot, shield.ShieldConfig(obstacle_speed=0.4, track=True))
    assert shield.clearance(obs, blind)[0] < 0.05  # straight on masked: a false alarm
    clear = shield.clearance(obs, tracked, np, memory_of(robot, before, 0))
    assert clear[0] >= 0.05  # the wall stood still: straight on is allowed


def test_a_closing_capsule_masks_what_a_standing_one_does_not():
    robot = ROBOT17
    start = (0.0, 0.0, 0.0)
    end = _straight_after(robot, start)
    tables = shield.make_tables(robot, shield.ShieldConfig(obstacle_speed=0.4, track=True))
    disc_now = (end[0] + robot.radius + 1.1 + 0.25, 0.0, 0.25)  # its front 1.1 m + radius
    now = observation(robot, cast(robot, end, disc=disc_now))
    standing = cast(robot, start, disc=disc_now)
    closing = cast(robot, start, disc=(disc_now[0] + 0.4, 0.0, 0.25))  # 0.4 m/s at the robot
    clear_standing = shield.clearance(now, tables, np, memory_of(robot, standing, 0))
    clear_closing = shield.clearance(now, tables, np, memory_of(robot, closing, 0))
    assert clear_standing[0] >= 0.05 > clear_closing[0]


def _policy(robot, config, seed=0):
    rng = np.random.default_rng(seed)
    sizes = [robot.observation_size, 32, robot.num_actions]
    layers = [
        (rng.normal(0, 0.5, (i, o)).astype(np.float32), rng.normal(0, 0.1, o).astype(np.float32))
        for i, o in zip(sizes[:-1], sizes[1:], strict=True)
    ]
    meta = policy_metadata(robot, algo="nddqn")
    meta["shield"] = config.to_dict()
    return Policy(layers, "relu", meta)


def test_numpy_and_jax_take_the_same_actions_over_an_episode():
    config = shield.ShieldConfig(margin=0.1, obstacle_speed=0.4, depth=2, track=True)
    policy = _policy(ROBOT17, config)
    tables = shield.make_tables(ROBOT17, config)
    rng = np.random.default_rng(3)
    steps = []
    base = rng.uniform(0.5, ROBOT17.max_range, (64, 17))
    for _ in range(4):  # a drifting scene: each scan a small change of the last
        base = np.clip(base + rng.normal(0, 0.15, base.shape), 0.3, ROBOT17.max_range)
        steps.append(np.stack([observation(ROBOT17, r) for r in base]))
    values = lambda params, o: jnp.asarray(policy.q_values(np.asarray(o)))  # noqa: E731
    tracking = shield.make_tracking_policy(values, tables)
    memory = tracking.init(64)
    policy.reset()
    overrode = 0
    for obs in steps:
        numpy_action = policy.act(obs)
        jax_action, overridden, memory = tracking.act(None, jnp.asarray(obs), memory)
        np.testing.assert_array_equal(np.asarray(jax_action), numpy_action)
        overrode += int(np.sum(np.asarray(overridden)))
    assert overrode > 0  # the layer acted on these scans


def test_the_first_step_takes_the_world_as_standing():
    # With no previous scan every hit is unmatched, so standing: the untracked layer's
    # clearances with an allowance growing at the spread.
    config = shield.ShieldConfig(obstacle_speed=0.3, depth=2, track=True, track_spread=0.15)
    tables = shield.make_tables(ROBOT17, config)
    blind = shield.make_tables(ROBOT17, shield.ShieldConfig(obstacle_speed=0.15, depth=2))
    ranges = np.random.default_rng(5).uniform(0.5, ROBOT17.max_range, (16, 17))
    obs = np.stack([observation(ROBOT17, r) for r in ranges])
    memory = scan_motion.empty_memory((16,), 17)
    np.testing.assert_allclose(
        shield.clearance(obs, tables, np, memory), shield.clearance(obs, blind), atol=1e-5
    )


def test_onnx_export_refuses_a_tracking_layer():
    policy = _policy(ROBOT17, shield.ShieldConfig(track=True))
    with pytest.raises(PolicyError, match="ONNX"):
        to_onnx(policy)


def test_config_and_export_option_check_the_tracking_fields():
    from experiments.export import shield_spec

    for bad in ({"track": 1}, {"track_gate": -1}, {"track_link": 0}, {"track_spread": math.inf}):
        with pytest.raises(ValueError):
            shield.ShieldConfig(**bad)
    assert shield_spec("track=on,depth=2")["track"] is True
    assert shield_spec("track=0")["track"] is False
    with pytest.raises(ValueError, match="0 or 1"):
        shield_spec("track=maybe")


@pytest.mark.slow  # compiles E2's evaluation: in .ci/run's slow pass
def test_evaluate_carries_the_memory_and_counts_overrides():
    import envs
    from nddqn_jax.evaluate import make_evaluate

    env = envs.make("e2", sensor_angles=sensor_angles(17))
    robot = env.config.robot
    tables = shield.make_tables(robot, shield.ShieldConfig(obstacle_speed=0.4, track=True))
    straight = lambda params, obs: jnp.tile(jnp.asarray([5.0, 1, 1, 0, 0]), (*obs.shape[:-1], 1))  # noqa: E731
    tracking = shield.make_tracking_policy(straight, tables)
    with pytest.raises(ValueError, match="override_fn"):
        make_evaluate(env, tracking, 2, 5, override_fn=lambda p, o: o[..., 0] > 0)
    evaluate = make_evaluate(env, tracking, 4, 40)
    result = jax.jit(evaluate)(None, jax.random.PRNGKey(0))
    # Driving straight on into E2's arena, the layer turns the robot at some point.
    assert int(np.sum(result.overrides)) > 0
    assert result.overrides.shape == (4,)


def test_shielded_cli_combines_tracking_options():
    from experiments import shielded

    args = shielded.build_parser().parse_args(
        ["RUN", "--track", "off", "on", "--track-spread", "0.05", "0.2", "--depth", "2", "3"]
    )
    configs = shielded.shield_configs(args)
    # Untracked rows once per depth; tracked rows per depth and spread.
    off = [(c.depth, c.track_spread) for c in configs if not c.track]
    on = [(c.depth, c.track_spread) for c in configs if c.track]
    assert off == [(2, 0.05), (3, 0.05)]
    assert on == [(2, 0.05), (3, 0.05), (2, 0.2), (3, 0.2)]
    assert "on (0.2)" in shielded._track(configs[-1].to_dict())
