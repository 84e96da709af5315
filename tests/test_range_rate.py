"""The range-rate observation option (`RobotConfig.range_rate`).

Checked against closed-form ranges (a robot driving straight at a wall, whose ranges
are computed here in numpy), against two consecutive observations of a real rollout
with frames, and through everything that reads the observation layout: the gym
space, the export spec and `Policy.observation`, the evaluation's range noise and the
experiments' `--range-rate` option.
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import gym as eg
from envs import robot as rb
from envs.reward import RewardConfig
from experiments import export as export_cli
from experiments import robot_options
from nddqn_jax.evaluate import noisy_observation
from nddqn_jax.export import Policy, PolicyError

WALL_X = 5.0  # a wall along x = 5, facing the robot at the origin


def _wall_ranges_np(config: rb.RobotConfig, pose: np.ndarray) -> np.ndarray:
    """Closed-form ranges to the wall x = WALL_X, capped at max_range (numpy)."""
    angles = pose[2] + np.asarray(config.sensor_angles)
    cos = np.cos(angles)
    with np.errstate(divide="ignore"):
        dist = np.where(cos > 1e-9, (WALL_X - pose[0]) / cos, np.inf)
    return np.minimum(dist, config.max_range)


def _wall_ranges_jax(config: rb.RobotConfig):
    angles = jnp.asarray(config.sensor_angles, jnp.float32)

    def ranges(pose):
        cos = jnp.cos(pose[2] + angles)
        dist = jnp.where(cos > 1e-9, (WALL_X - pose[0]) / jnp.where(cos > 1e-9, cos, 1.0), 1e9)
        return jnp.minimum(dist, config.max_range).astype(jnp.float32)

    return ranges


def _never_collides(poses):
    return jnp.zeros(poses.shape[:-1], bool)


@pytest.mark.parametrize("frames", [1, 3])
def test_rates_are_the_closed_form_change_of_each_ray(frames):
    """Driving straight at a wall for three steps: every observation's rate block is the
    numpy closed form's (scaled, clipped) range change; 0 after the reset."""
    config = rb.RobotConfig(
        range_rate=True,
        range_frames=frames,
        sensor_angles=tuple(np.linspace(-1.2, 1.2, 7)),
        max_range=4.0,
    )
    s = config.num_sensors
    assert config.num_rates == s and config.past_frames == max(frames - 1, 1)
    assert config.observation_size == frames * s + s + 5
    ranges_fn = _wall_ranges_jax(config)
    target = jnp.asarray([WALL_X - 1.0, 3.0], jnp.float32)
    pose0 = np.array([0.5, 0.0, 0.1])
    state, obs = rb.robot_reset(config, jnp.asarray(pose0, jnp.float32), target, None, ranges_fn)
    np.testing.assert_array_equal(np.asarray(obs[frames * s : frames * s + s]), 0.0)
    scaled = [np.clip(_wall_ranges_np(config, pose0) / config.max_range, 0, 1)]
    pose = pose0
    for _ in range(3):
        out = rb.robot_step(
            config, RewardConfig(), state, jnp.int32(0), target, None, ranges_fn, _never_collides
        )
        # Straight ahead (ω = 0) for action_duration at speed: x grows by v t cos θ.
        step = config.speed * config.action_duration
        pose = pose + np.array([step * math.cos(pose[2]), step * math.sin(pose[2]), 0.0])
        np.testing.assert_allclose(np.asarray(out.state.pose), pose, atol=1e-5)
        scaled.append(np.clip(_wall_ranges_np(config, pose) / config.max_range, 0, 1))
        rates = np.asarray(out.obs[frames * s : frames * s + s])
        np.testing.assert_allclose(rates, scaled[-1] - scaled[-2], atol=1e-5)
        # The ranges block is still the frames, newest first.
        for j in range(frames):
            want = scaled[max(len(scaled) - 1 - j, 0)]
            np.testing.assert_allclose(np.asarray(out.obs[j * s : (j + 1) * s]), want, atol=1e-5)
        state = out.state
    # Approaching the wall: every rate of the last step is <= 0 and some clearly so.
    assert np.all(rates <= 1e-6) and np.min(rates) < -0.1


def test_rates_follow_consecutive_observations_on_e2():
    """On E2 (movers, tour switches): rate_t = frame0_t - frame0_{t-1} within an
    episode, 0 at each episode's first observation (the waypoint switch: in
    tests/test_robot_options.py)."""
    env = envs.make("e2", range_rate=True)
    s = env.config.robot.num_sensors
    reset = jax.jit(jax.vmap(env.reset))
    step = jax.jit(jax.vmap(env.step))
    state = reset(jax.random.split(jax.random.key(0), 4))
    prev = np.asarray(state.obs)
    np.testing.assert_array_equal(prev[:, s : 2 * s], 0.0)
    key = jax.random.key(5)
    for t in range(60):
        actions = jax.random.randint(jax.random.fold_in(key, t), (4,), 0, env.action_size)
        state = step(state, jnp.where(t % 3 == 0, actions, 0))
        obs, done = np.asarray(state.obs), np.asarray(state.done).astype(bool)
        live = ~done
        np.testing.assert_allclose(obs[live, s : 2 * s], obs[live, :s] - prev[live, :s], atol=1e-6)
        np.testing.assert_array_equal(obs[done, s : 2 * s], 0.0)
        prev = obs
    assert env.observation_size == 2 * s + 5


def test_gym_space_export_spec_and_policy_observation():
    env = envs.make("grid10", range_rate=True, range_frames=2)
    robot = env.config.robot
    s, k = robot.num_sensors, 2
    space = eg.observation_space(env)
    assert space.shape == (k * s + s + 5,)
    np.testing.assert_array_equal(space.low[k * s : k * s + s], -1.0)
    np.testing.assert_array_equal(space.high[k * s : k * s + s], 1.0)
    state = env.reset(jax.random.key(1))
    for a in (0, 1, 0):
        state = env.step(state, jnp.int32(a))
        assert space.contains(np.asarray(state.obs))

    spec = export_cli.observation_spec(robot)
    assert spec["size"] == k * s + s + 5 == len(spec["names"]) == len(spec["fields"])
    assert spec["range_rate"] is True and spec["num_ranges"] == k * s
    assert spec["names"][k * s : k * s + s] == [f"range_rate_{i}" for i in range(s)]
    assert spec["names"][k * s + s] == "target_distance"
    assert [f["index"] for f in spec["fields"]] == list(range(spec["size"]))
    assert export_cli.observation_spec(rb.RobotConfig())["range_rate"] is False

    meta = export_cli.policy_metadata(robot, algo="nddqn")
    rng = np.random.default_rng(0)
    a = robot.num_actions
    layers = [(rng.normal(size=(spec["size"], a)).astype(np.float32), np.zeros(a, np.float32))]
    policy = Policy(layers, "relu", meta)
    scans = rng.uniform(0, 5, (3, s))  # newest first: now, one step ago, two steps ago
    pose, target, last = np.array([1.0, 2.0, 0.3]), np.array([4.0, 1.0]), np.array([0.8, -0.5])
    want = rb.observation(
        robot, *(jnp.asarray(x, jnp.float32) for x in (pose, target, scans[:2].reshape(-1), last))
    )
    delta = target - pose[:2]
    bearing = np.arctan2(delta[1], delta[0]) - pose[2]
    got = policy.observation(scans[:2], np.hypot(*delta), bearing, *last, previous_ranges=scans[1])
    np.testing.assert_allclose(got, np.asarray(want), atol=2e-6)
    with pytest.raises(PolicyError, match="previous_ranges"):
        policy.observation(scans[:2], 1.0, 0.0)
    plain = Policy(
        [(np.zeros((k * s + 5, a), np.float32), np.zeros(a, np.float32))],
        "relu",
        export_cli.policy_metadata(dataclasses.replace(robot, range_rate=False), algo="nddqn"),
    )
    with pytest.raises(PolicyError, match="no range rates"):
        plain.observation(scans[:2], 1.0, 0.0, previous_ranges=scans[1])


def test_evaluation_noise_recomputes_the_rates_from_two_noisy_scans():
    """Range noise at evaluation: the rates are the noisy current scan minus a noisy
    previous scan (fresh noise), so away from the clip their std is sqrt(2) sigma."""
    robot = rb.RobotConfig(range_rate=True)
    s = robot.num_sensors
    rng = np.random.default_rng(3)
    current = rng.uniform(0.3, 0.7, s)
    previous = current - rng.uniform(-0.1, 0.1, s)
    tail = rng.uniform(-1, 1, 5)
    obs = jnp.asarray(np.concatenate([current, current - previous, tail]), jnp.float32)
    std = 0.04
    keys = jax.random.split(jax.random.key(0), 20_000)
    noisy = np.asarray(
        jax.vmap(lambda k: noisy_observation(obs, k, std, s, robot.max_range, s))(keys)
    )
    np.testing.assert_array_equal(
        noisy[:, 2 * s :], np.broadcast_to(np.asarray(obs)[2 * s :], noisy[:, 2 * s :].shape)
    )
    noise_now = noisy[:, :s] - current
    noise_prev = (noisy[:, :s] - noisy[:, s : 2 * s]) - previous
    np.testing.assert_allclose(noise_now.std(0), std / robot.max_range, rtol=0.05)
    np.testing.assert_allclose(noise_prev.std(0), std / robot.max_range, rtol=0.05)
    assert abs(np.corrcoef(noise_now[:, 0], noise_prev[:, 0])[0, 1]) < 0.05
    np.testing.assert_allclose(
        noisy[:, s : 2 * s].std(0), math.sqrt(2) * std / robot.max_range, rtol=0.05
    )
    # No noise, no change; and without rates the old behaviour (same draw of the key).
    np.testing.assert_array_equal(
        np.asarray(noisy_observation(obs, keys[0], 0.0, s, robot.max_range, s)), np.asarray(obs)
    )
    plain = noisy_observation(obs[s:], keys[0], std, s, robot.max_range)
    np.testing.assert_array_equal(np.asarray(plain[s:]), np.asarray(obs[2 * s :]))


def test_cli_option_and_validation():
    parser = argparse.ArgumentParser()
    robot_options.add_options(parser)
    on = robot_options.env_overrides(parser.parse_args(["--range-rate"]), "e2")
    off = robot_options.env_overrides(parser.parse_args(["--no-range-rate"]), "e2")
    assert on == {"range_rate": True} and off == {"range_rate": False}
    assert robot_options.env_overrides(parser.parse_args([]), "e2") == {}
    assert envs.make("e1", **on).observation_size == 2 * 5 + 5
    for bad in ("yes", 1, None):
        with pytest.raises(ValueError, match="range_rate"):
            rb.RobotConfig(range_rate=bad)


def test_observe_pose_ends_the_observation_with_the_pose_in_env_gym_and_export():
    env = envs.make("grid10", observe_pose=True)
    robot = env.config.robot
    assert robot.observation_size == robot.num_sensors + 5 + 4
    state = env.reset(jax.random.key(2))
    space = eg.observation_space(env)
    for a in (0, 1, 3, 0):
        state = env.step(state, jnp.int32(a))
        x, y, heading = np.asarray(state.info["robot"].pose, np.float64)
        want = [
            x / robot.distance_scale,
            y / robot.distance_scale,
            np.sin(heading),
            np.cos(heading),
        ]
        np.testing.assert_allclose(np.asarray(state.obs[-4:]), want, atol=1e-6)
        assert space.contains(np.asarray(state.obs))
    spec = export_cli.observation_spec(robot)
    assert spec["observe_pose"] is True and spec["size"] == robot.observation_size
    assert spec["names"][-4:] == ["pose_x", "pose_y", "heading_sin", "heading_cos"]
    assert [f["index"] for f in spec["fields"]] == list(range(spec["size"]))
    # The exported policy builds the same vector from the pose.
    rng = np.random.default_rng(1)
    a = robot.num_actions
    layers = [(rng.normal(size=(spec["size"], a)).astype(np.float32), np.zeros(a, np.float32))]
    policy = Policy(layers, "relu", export_cli.policy_metadata(robot, algo="nddqn"))
    scan = rng.uniform(0, 5, robot.num_sensors)
    pose, target, last = np.array([3.0, 2.0, -0.4]), np.array([8.0, 7.0]), np.array([0.8, 0.5])
    want = rb.observation(robot, *(jnp.asarray(v, jnp.float32) for v in (pose, target, scan, last)))
    delta = target - pose[:2]
    bearing = np.arctan2(delta[1], delta[0]) - pose[2]
    got = policy.observation(scan, np.hypot(*delta), bearing, *last, pose=pose)
    np.testing.assert_allclose(got, np.asarray(want), atol=2e-6)
    with pytest.raises(PolicyError, match="observes its own pose"):
        policy.observation(scan, 1.0, 0.0)
    plain_spec = export_cli.policy_metadata(rb.RobotConfig(), algo="nddqn")
    plain = Policy([(np.zeros((10, a), np.float32), np.zeros(a, np.float32))], "relu", plain_spec)
    with pytest.raises(PolicyError, match="does not observe its pose"):
        plain.observation(scan, 1.0, 0.0, pose=pose)
