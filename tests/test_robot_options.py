"""RobotConfig's optional robot: range frames, per-action speeds, the time-out in seconds.

Each option defaults to the paper's robot (tests/test_robot.py, test_grid.py and
test_mjx_scene.py check that one). Here: the observation's range frames against the
one-frame env's observations of the same rollout (frame ``j`` of step ``t`` is the
one-frame ranges of step ``t - j``, the first frame repeated at an episode's start),
a stop action that leaves the pose as it is, the time-out after
``round(max_episode_time / action_duration)`` steps, and everything that knows the
observation layout or the action table (gym space, export spec, validation).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs import gym as eg
from envs import maps
from envs import robot as rb
from experiments import export as export_cli
from experiments import report
from nddqn_jax.export import Policy, PolicyError

S = 5  # the default sensors
STOP = 5  # the stop action of action_set("paper-stop")
PAPER_STOP = rb.action_set("paper-stop")


def _rollout(env, num_envs: int, num_steps: int, seed: int = 3):
    """Fixed-key rollout with forward-biased random actions: obs [T + 1, N, O], done
    [T, N], reward [T, N], poses [T, N, 3]."""
    reset = jax.jit(jax.vmap(env.reset))
    step = jax.jit(jax.vmap(env.step))
    state = reset(jax.random.split(jax.random.key(seed), num_envs))
    key = jax.random.key(11)
    obs, done, reward, pose = [np.asarray(state.obs)], [], [], []
    for t in range(num_steps):
        a = jax.random.randint(jax.random.fold_in(key, t), (num_envs,), 0, env.action_size)
        forward = jax.random.uniform(jax.random.fold_in(key, 10_000 + t), (num_envs,)) < 0.5
        state = step(state, jnp.where(forward, 0, a))
        obs.append(np.asarray(state.obs))
        done.append(np.asarray(state.done))
        reward.append(np.asarray(state.reward))
        pose.append(np.asarray(state.info["last_pose"]))
    return np.stack(obs), np.stack(done), np.stack(reward), np.stack(pose)


def _expected_stack(obs1: np.ndarray, done: np.ndarray, k: int) -> np.ndarray:
    """From the one-frame env's obs [T + 1, N, S + 5] and done [T, N]: the k-frame
    range block [T + 1, N, k S] (frame j of step t: the ranges of step max(t - j, the
    step its episode began at))."""
    steps, num_envs = obs1.shape[:2]
    out = np.zeros((steps, num_envs, k * S), obs1.dtype)
    for n in range(num_envs):
        start = 0
        for t in range(steps):
            if t > 0 and done[t - 1, n]:
                start = t  # obs t is the first of a new episode (auto-reset)
            for j in range(k):
                out[t, n, j * S : (j + 1) * S] = obs1[max(t - j, start), n, :S]
    return out


@pytest.mark.parametrize("noise", [0.0, 0.05])
def test_range_frames_shift_one_frame_per_step_on_the_grid(noise, full_optimisation):
    # Bit for bit between the two programs as a run compiles them (full optimisation).
    k = 3
    one = envs.make("grid10", range_noise_std=noise)
    three = envs.make("grid10", range_noise_std=noise, range_frames=k)
    assert three.observation_size == k * S + 5 == three.config.robot.observation_size
    obs1, done1, reward1, pose1 = _rollout(one, 4, 40)
    obs3, done3, reward3, pose3 = _rollout(three, 4, 40)
    assert done1.sum() >= 4  # several episodes end, so the reset rule is exercised
    np.testing.assert_array_equal(done3, done1)
    np.testing.assert_array_equal(reward3, reward1)
    np.testing.assert_array_equal(pose3, pose1)
    np.testing.assert_array_equal(obs3[..., k * S :], obs1[..., S:])
    np.testing.assert_array_equal(obs3[..., : k * S], _expected_stack(obs1, done1, k))
    if noise:  # the stored frames are the noisy ones the agent saw
        assert not np.all(np.isin(obs3[..., :S], [0.0, 1.0]))


def test_range_frames_survive_the_tours_waypoint_switch():
    """E1 (MJX, kinematic): a step that reaches the first waypoint rebuilds the
    observation for the next target; it must keep the range frames."""
    k = 2
    one, two = envs.make("e1"), envs.make("e1", range_frames=k)
    p1 = np.asarray(one.tour_points[0], np.float32)
    # 0.7 m before P1, heading at it, where the robot stands free.
    for angle in np.linspace(-np.pi, np.pi, 16, endpoint=False):
        xy = p1 - 0.7 * np.array([np.cos(angle), np.sin(angle)], np.float32)
        if float(one.clearance_at(jnp.asarray(xy))) > 0.3:
            break
    else:
        raise AssertionError("no free pose near P1")
    pose = jnp.asarray([*xy, angle], jnp.float32)
    actions = jnp.asarray([0, 1, 2], jnp.int32)  # forward reaches P1 (0.8 m of 0.7 + 0.5)

    def run(env):
        def body(state, action):
            state = env.step(state, action)
            return state, (state.obs, state.metrics["waypoint"], state.done)

        state = env.reset_at(jax.random.key(0), pose)
        _, (obs, waypoint, done) = jax.jit(lambda s: jax.lax.scan(body, s, actions))(state)
        return np.concatenate([np.asarray(state.obs)[None], np.asarray(obs)]), waypoint, done

    obs1, waypoint1, done1 = run(one)
    obs2, waypoint2, done2 = run(two)
    assert float(waypoint1[0]) == 1.0 and not np.any(np.asarray(done1))
    np.testing.assert_array_equal(waypoint2, waypoint1)
    # The switch step's observation already describes P2, not P1 (within 0.5 m) ...
    assert obs1[1, S] * one.config.robot.distance_scale > 1.0
    np.testing.assert_array_equal(obs2[:, k * S :], obs1[:, S:])
    # ... and frame 1 is the previous step's ranges, frame 0 the current ones.
    np.testing.assert_array_equal(obs2[:, :S], obs1[:, :S])
    np.testing.assert_array_equal(obs2[1:, S : 2 * S], obs1[:-1, :S])
    np.testing.assert_array_equal(obs2[0, S : 2 * S], obs1[0, :S])
    # The range rates too (envs.robot's layout: after the frames), across the switch.
    obs3, waypoint3, _ = run(envs.make("e1", range_rate=True))
    np.testing.assert_array_equal(waypoint3, waypoint1)
    np.testing.assert_array_equal(obs3[:, 2 * S :], obs1[:, S:])
    np.testing.assert_allclose(obs3[1:, S : 2 * S], obs1[1:, :S] - obs1[:-1, :S], atol=1e-6)
    np.testing.assert_array_equal(obs3[0, S : 2 * S], 0.0)


def test_one_frame_state_is_unchanged():
    """k = 1 adds no leaf to the robot state (checkpoints and speed stay as they were)."""
    state = envs.make("grid10").reset(jax.random.key(0))
    assert state.info["robot"].frames is None
    assert len(jax.tree.leaves(state.info["robot"])) == 4 + len(rb.PathMetrics._fields)
    frames = envs.make("grid10", range_frames=4).reset(jax.random.key(0)).info["robot"].frames
    assert frames.shape == (3, S)


def test_range_frames_gym_space_and_export_spec():
    k = 2
    env = envs.make("grid10", range_frames=k)
    space = eg.observation_space(env)
    assert space.shape == (k * S + 5,)
    np.testing.assert_array_equal(space.low[: k * S], 0.0)
    np.testing.assert_array_equal(space.high[: k * S], 1.0)
    np.testing.assert_array_equal(space.low[k * S :], [0.0, -1.0, -1.0, 0.0, -1.0])
    obs = np.asarray(env.reset(jax.random.key(1)).obs)
    assert space.contains(obs)

    robot = env.config.robot
    spec = export_cli.observation_spec(robot)
    assert spec["size"] == k * S + 5 == len(spec["names"]) == len(spec["fields"])
    assert spec["range_frames"] == k and spec["num_ranges"] == k * S
    assert spec["names"][:S] == [f"range_{i}" for i in range(S)]
    assert spec["names"][S : 2 * S] == [f"range_{i}_t-1" for i in range(S)]
    assert spec["names"][k * S :] == [
        "target_distance",
        "target_bearing_sin",
        "target_bearing_cos",
        "last_v",
        "last_omega",
    ]
    assert [f["index"] for f in spec["fields"]] == list(range(k * S + 5))
    # The default robot's spec keeps its names.
    assert export_cli.observation_spec(rb.RobotConfig())["names"][:S] == [
        f"range_{i}" for i in range(S)
    ]

    # Policy.observation takes [k, S] ranges, newest first, as the env builds them.
    meta = export_cli.policy_metadata(robot, algo="nddqn")
    rng = np.random.default_rng(0)
    a = robot.num_actions
    layers = [(rng.normal(size=(k * S + 5, a)).astype(np.float32), np.zeros(a, np.float32))]
    policy = Policy(layers, "relu", meta)
    ranges = rng.uniform(0, 5, (k, S))
    pose, target, last = np.array([1.0, 2.0, 0.3]), np.array([4.0, 1.0]), np.array([0.8, -0.5])
    want = rb.observation(
        robot, *(jnp.asarray(x, jnp.float32) for x in (pose, target, ranges.reshape(-1), last))
    )
    delta = target - pose[:2]
    got = policy.observation(
        ranges, np.hypot(*delta), np.arctan2(delta[1], delta[0]) - pose[2], *last
    )
    np.testing.assert_allclose(got, np.asarray(want), atol=2e-6)
    with pytest.raises(PolicyError, match="expected 10 ranges"):
        policy.observation(ranges[0], 1.0, 0.0)


@pytest.mark.parametrize("value", [0, -1, 2.0, True, None])
def test_range_frames_validation(value):
    with pytest.raises(ValueError, match="range_frames"):
        rb.RobotConfig(range_frames=value)


# -- per-action speeds ------------------------------------------------------------------


def test_action_table_and_speed_feature_with_speeds():
    cfg = rb.RobotConfig(**PAPER_STOP)
    np.testing.assert_allclose(
        np.asarray(rb.action_table(cfg)),
        [(0.8, 0.0), (0.8, 0.5), (0.8, -0.5), (0.8, 1.0), (0.8, -1.0), (0.0, 0.0)],
    )
    assert cfg.num_actions == 6 and cfg.speed_scale == 0.8
    # v / max(speeds): a slow action reads below 1.
    slow = rb.RobotConfig(omegas=(0.0, 0.5, 0.0), speeds=(0.4, 0.8, 0.0))
    assert slow.action_speeds == (0.4, 0.8, 0.0) and slow.speed_scale == 0.8
    obs = rb.observation(
        slow, jnp.zeros(3), jnp.ones(2), jnp.ones(S), jnp.asarray([0.4, 0.0], jnp.float32)
    )
    assert float(obs[S + 3]) == pytest.approx(0.5)
    # Without speeds, every action drives at `speed`.
    assert rb.RobotConfig(speed=0.6).action_speeds == (0.6,) * 5
    assert rb.action_set("paper") == {"omegas": rb.RobotConfig().omegas, "speeds": None}
    with pytest.raises(ValueError, match="action set"):
        rb.action_set("reverse")


def _stop_then_forward(env):
    state = env.reset(jax.random.key(0))
    step = jax.jit(env.step)
    start = np.asarray(state.info["robot"].pose)
    for _ in range(3):
        state = step(state, STOP)
        assert float(state.done) == 0.0 and float(state.metrics["collision"]) == 0.0
        np.testing.assert_allclose(np.asarray(state.info["robot"].pose), start, atol=1e-6)
        assert float(state.obs[S + 3]) == 0.0 and float(state.obs[S + 4]) == 0.0
    assert float(state.info["path"].path_length) == 0.0
    assert int(state.info["path"].num_turns) == 0
    state = step(state, 0)
    moved = np.linalg.norm(np.asarray(state.info["robot"].pose)[:2] - start[:2])
    assert moved == pytest.approx(0.8, abs=1e-5)
    assert float(state.obs[S + 3]) == pytest.approx(1.0)


def test_stop_action_leaves_the_pose_on_the_grid():
    _stop_then_forward(envs.make("grid10", **PAPER_STOP))


def test_stop_action_leaves_the_pose_in_mjx_kinematic():
    env = envs.make("e1", **PAPER_STOP)
    assert env.config.mode == "kinematic" and env.action_size == 6
    _stop_then_forward(env)


def test_speeds_export_spec():
    robot = rb.RobotConfig(omegas=(0.0, 0.5, -0.5, 0.0, 0.0), speeds=(0.8, 0.8, 0.8, 0.3, 0.0))
    actions = export_cli.action_spec(robot)
    assert [a["name"] for a in actions] == ["forward", "left", "right", "slow forward", "stop"]
    assert [a["v"] for a in actions] == [0.8, 0.8, 0.8, 0.3, 0.0]
    assert actions[4]["v_left"] == actions[4]["v_right"] == 0.0
    assert actions[4]["turning_radius_m"] is None
    assert actions[1]["turning_radius_m"] == pytest.approx(1.6)
    assert export_cli.observation_spec(robot)["speed_scale"] == 0.8
    stop = export_cli.action_spec(rb.RobotConfig(**PAPER_STOP))
    assert [a["name"] for a in stop][-1] == "stop"
    # The paper's robot keeps its table.
    assert [a["name"] for a in export_cli.action_spec(rb.RobotConfig())] == [
        "forward",
        "left",
        "right",
        "quick left",
        "quick right",
    ]


@pytest.mark.parametrize(
    ("speeds", "match"),
    [
        ((0.8, 0.8), "one speed per entry of omegas"),
        ((0.8,) * 6, "one speed per entry of omegas"),
        ((0.8, 0.8, -0.1, 0.8, 0.8), ">= 0"),
        ((0.0,) * 5, "at least one > 0"),
        ((0.8, 0.8, float("nan"), 0.8, 0.8), "speeds must be a sequence of finite numbers"),
        ("fast", "speeds must be a sequence of finite numbers"),
    ],
)
def test_speeds_validation(speeds, match):
    with pytest.raises(ValueError, match=match):
        rb.RobotConfig(speeds=speeds)


def test_map_pools_keep_their_fingerprint():
    """A robot that leaves the new fields at their defaults keeps its pool's cache name;
    speeds move the robot, so they count for solvability."""
    fields = maps._fingerprint_fields(maps.motion_robot(rb.RobotConfig()))
    assert "speeds" not in fields and "range_frames" not in fields
    assert "max_episode_time" not in fields
    moved = maps.motion_robot(rb.RobotConfig(**PAPER_STOP))
    assert moved.speeds == PAPER_STOP["speeds"]
    assert maps._fingerprint_fields(moved)["speeds"] == PAPER_STOP["speeds"]


# -- the time-out in seconds ------------------------------------------------------------


def test_episode_step_limit():
    assert rb.RobotConfig().episode_step_limit == 800
    assert rb.RobotConfig(max_episode_steps=50).episode_step_limit == 50
    assert rb.RobotConfig(action_duration=0.5, max_episode_time=400.0).episode_step_limit == 800
    assert rb.RobotConfig(max_episode_time=400.0).episode_step_limit == 400
    # max_episode_steps left at its default, or agreeing, is fine.
    agree = rb.RobotConfig(action_duration=0.25, max_episode_time=30.0, max_episode_steps=120)
    assert agree.episode_step_limit == 120
    with pytest.raises(ValueError, match="disagrees with max_episode_time"):
        rb.RobotConfig(action_duration=0.5, max_episode_time=400.0, max_episode_steps=400)
    with pytest.raises(ValueError, match="max_episode_time"):
        rb.RobotConfig(max_episode_time=0.0)
    with pytest.raises(ValueError, match="under one action"):
        rb.RobotConfig(max_episode_time=0.4)
    with pytest.raises(ValueError, match="max_episode_time must be a finite number"):
        rb.RobotConfig(max_episode_time="400")


@pytest.mark.parametrize("name", ["grid10", "e1"])
def test_time_out_in_seconds_follows_the_action_duration(name):
    """At 0.5 s an action, 3 s is 6 steps (as 400 s is 800): stopping in place, the
    episode times out on exactly the sixth step."""
    env = envs.make(name, action_duration=0.5, max_episode_time=3.0, **PAPER_STOP)
    assert env.config.robot.episode_step_limit == 6 == report._episode_limit(env)
    state = env.reset(jax.random.key(0))
    step = jax.jit(env.step)
    for t in range(1, 8):
        state = step(state, STOP)
        ended = t == 6
        assert float(state.done) == float(ended), t
        assert float(state.info["truncation"]) == float(ended), t


def test_report_reads_the_step_limit():
    env = envs.make("grid10", max_episode_time=25.0)
    assert report._episode_limit(env) == 25
    robot = dataclasses.replace(env.config.robot, max_episode_time=None)
    assert robot.episode_step_limit == 800
