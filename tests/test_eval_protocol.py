"""The evaluation protocol beyond one task: per-leg success, pooled Wilson intervals,
range noise and start jitter (experiments/report.py, nddqn_jax/evaluate.py).

Every expected value is computed by hand or by an independent formula in the test.
"""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import robot as rb
from envs.outcomes import Outcome
from experiments import eval_runs, report, stats
from nddqn_jax.evaluate import make_evaluate, noisy_observation
from tests.test_evaluate import ScriptedEvalEnv, action_for


def _result(outcomes, legs, lengths=None):
    n = len(outcomes)
    path = SimpleNamespace(
        num_steps=np.full(n, 10),
        path_length=np.asarray(lengths if lengths is not None else [8.0] * n),
        num_turns=np.zeros(n),
        curvature_sum=np.zeros(n),
    )
    return SimpleNamespace(
        outcome=np.asarray(outcomes, np.int8),
        episode_return=np.zeros(n, np.float32),
        path=path,
        legs_reached=np.asarray(legs, np.int32),
    )


def test_per_leg_success_counts_the_leg_a_failed_episode_was_on():
    # A tour of 7 legs done; a crash on leg 4 (3 done); a time-out on leg 1 (0 done):
    # 10 legs reached of 7 + 4 + 1 = 12 attempted.
    result = _result([Outcome.SUCCESS, Outcome.COLLISION, Outcome.TIMEOUT], [7, 3, 0])
    metrics = report.episode_metrics(result, None)
    assert metrics["per_leg_success"] == pytest.approx(10 / 12)
    assert (metrics["legs_reached"], metrics["legs_attempted"]) == (10, 12)
    assert metrics["success_rate"] == pytest.approx(1 / 3)
    pooled = report.pooled(result)
    assert (pooled["episodes"], pooled["successes"]) == (3, 1)
    assert (pooled["legs_reached"], pooled["legs_attempted"]) == (10, 12)
    # Wilson score interval, written out: (p + z²/2n ± z √(p(1-p)/n + z²/4n²)) / (1 + z²/n)
    z, p, n = 1.959963984540054, 10 / 12, 12
    centre, half = p + z * z / (2 * n), z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    low, high = (centre - half) / (1 + z * z / n), (centre + half) / (1 + z * z / n)
    assert pooled["per_leg_wilson95"] == pytest.approx([low, high])
    assert pooled["success_wilson95"] == pytest.approx(list(stats.wilson_interval(1, 3)))


def test_a_single_target_has_one_leg():
    result = _result([Outcome.SUCCESS, Outcome.COLLISION], [1, 0])
    assert report.episode_metrics(result, None)["per_leg_success"] == 0.5


def test_noisy_observation_is_the_envs_own_range_noise():
    robot = rb.RobotConfig()
    num_ranges, max_range = len(robot.sensor_angles), robot.max_range
    true_ranges = jnp.asarray([0.3, 1.0, 4.0, 2.5, 0.05], jnp.float32)
    obs = jnp.concatenate([true_ranges / max_range, jnp.asarray([0.5, 0.0, 1.0, 0.8, 0.0])])
    key = jax.random.PRNGKey(4)
    for std in (0.01, 0.05, 0.08, 1.0):
        noisy_env = rb.noisy_ranges(rb.RobotConfig(range_noise_std=std), true_ranges, key)
        ours = noisy_observation(obs, key, std, num_ranges, max_range)
        np.testing.assert_allclose(ours[:num_ranges], noisy_env / max_range, atol=1e-6)
        np.testing.assert_array_equal(ours[num_ranges:], obs[num_ranges:])
        assert np.all((ours >= 0) & (ours <= 1))
    np.testing.assert_array_equal(noisy_observation(obs, key, 0.0, num_ranges, max_range), obs)


class _PoseEnv:
    """reset() at a fixed start; reset_at(rng, pose) records the pose it was given."""

    START = jnp.asarray([1.0, 2.0, 0.5], jnp.float32)

    def reset(self, key):
        return SimpleNamespace(info={"robot": SimpleNamespace(pose=self.START)})

    def reset_at(self, rng, pose=None, movers=None):
        return pose


def test_start_jitter_stays_within_its_radius_and_angle():
    reset = report.jittered_reset(_PoseEnv(), 0.3, 0.5)
    poses = np.asarray(jax.vmap(reset)(jax.random.split(jax.random.PRNGKey(0), 2000)))
    offset = poses - np.asarray(_PoseEnv.START)
    distance = np.hypot(offset[:, 0], offset[:, 1])
    assert distance.max() <= 0.3 + 1e-6 and np.abs(offset[:, 2]).max() <= 0.5 + 1e-6
    # Uniform over the disc: a quarter of the draws within half the radius.
    assert abs(np.mean(distance < 0.15) - 0.25) < 0.04
    assert np.abs(offset[:, 2]).max() > 0.45 and distance.max() > 0.28
    # Envs that cannot start at a given pose (the grid maps) get no jitter.
    assert report.jittered_reset(SimpleNamespace(reset=None), 0.3, 0.5) is None


class _Movers(NamedTuple):
    pos: jax.Array  # [M, 2]
    vel: jax.Array


class _MoverEnv(ScriptedEvalEnv):
    """The scripted env of tests/test_evaluate.py with two movers at (p, -p) and
    (10 + p, 0) after p steps of an episode; an auto-reset puts them back at p = 0."""

    @staticmethod
    def _movers(phase):
        p = phase.astype(jnp.float32)
        pos = jnp.stack([jnp.stack([p, -p]), jnp.stack([10.0 + p, 0.0 * p])])
        return _Movers(pos, jnp.zeros_like(pos))

    def reset(self, rng):
        state = super().reset(rng)
        return state.replace(info={**state.info, "movers": self._movers(state.info["phase"])})

    def step(self, state, action):
        state = super().step(state, action)
        return state.replace(info={**state.info, "movers": self._movers(state.info["phase"])})


def test_evaluation_records_the_movers_as_the_poses():
    evaluate = make_evaluate(_MoverEnv(), lambda params, obs: jnp.full(obs.shape[:1], params), 2, 6)
    # A 3-step collision episode in both envs (action 3 * 2 + 1).
    result = jax.jit(evaluate)(jnp.int32(action_for(3, 1)), jax.random.PRNGKey(0))
    movers = np.asarray(result.movers)  # [T + 1, N, M, 2]
    assert movers.shape == (7, 2, 2, 2)
    for t in range(3):  # the start, then after steps 1 and 2
        np.testing.assert_array_equal(movers[t, :, 0], [[t, -t]] * 2)
        np.testing.assert_array_equal(movers[t, :, 1], [[10 + t, 0]] * 2)
    # After the last step the env has reset them: the frame repeats the step before.
    np.testing.assert_array_equal(movers[3], movers[2])
    assert np.all(np.isnan(movers[4:]))
    # An env without movers records none.
    assert make_evaluate(ScriptedEvalEnv(), lambda p, o: jnp.zeros(o.shape[:1], jnp.int32),
                         1, 3)(None, jax.random.PRNGKey(0)).movers is None  # fmt: skip


def test_evaluate_and_write_adds_the_robustness_sections(tmp_path):
    import envs
    from nddqn_jax import train
    from nddqn_jax.agents import dqn

    env = envs.make("grid10")
    agent = dqn.make_train(dqn.preset("nddqn", num_envs=2, hidden_sizes=(8,)), env)
    state = jax.vmap(agent.init)(jax.random.split(jax.random.PRNGKey(0), 2))
    result = SimpleNamespace(state=state, converged_at=[None, None], wall_s=1.0)
    run = train.RunConfig(total_env_steps=10, num_seeds=2)
    pairs_env = envs.make("grid10", task="random-pairs")
    evaluation = report.evaluate_and_write(
        tmp_path, agent, env, result, 3, run, random_pairs_env=pairs_env
    )
    pairs = evaluation["random_pairs"]
    assert pairs["pooled"]["episodes"] == 2 * report.RANDOM_PAIR_EPISODES
    assert all("spl" in seed for seed in pairs["per_seed"])
    robustness = evaluation["robustness"]
    assert [k for k in robustness if k.startswith("noise_0")] == ["noise_0.01", "noise_0.05",
                                                                  "noise_0.08"]  # fmt: skip
    assert "start_jitter" not in robustness  # a grid map cannot start at a given pose
    for key in ("noise_0.01", "noise_0.08"):
        section = robustness[key]
        assert section["pooled"]["episodes"] == 6 and len(section["per_seed"]) == 2
    # The main evaluation is a separate set of episodes, with the per-leg counts.
    assert evaluation["pooled"]["episodes"] == 6
    assert "per_leg_success" in evaluation["per_seed"][0]
    assert (tmp_path / "eval.json").is_file()
    text = "\n".join(report._sections_markdown(evaluation))
    assert "range noise σ = 0.05 m" in text and "main task" in text
    assert "random start/goal pairs" in text


class WallAtFive:
    """A stub scene for `classify_collisions`: one wall at x = 5 m, movers of 0.25 m."""

    def __init__(self):
        self.config = SimpleNamespace(
            robot=rb.RobotConfig(), layout=SimpleNamespace(mover_radius=0.25)
        )

    def clearance_at(self, xy, mover_xy):
        del mover_xy  # called with the movers far away: the static scene alone
        return 5.0 - np.asarray(xy)[..., 0] - self.config.robot.radius


def test_collision_classes_by_hand():
    """Five episodes, poses [T + 1 = 5] each, one mover; the robot heads along +x.
    0: stops 0.05 m from the wall, the mover far away -> static.
    1: the mover 0.6 m ahead at the end -> mover_seen.
    2: the mover 0.6 m behind for the whole episode -> mover_unseen (behind the fan).
    3: a success -> not a collision.
    4: the mover ahead 4 steps before the end only, behind in the last 3 -> unseen.
    5: the mover 0.6 m to the left (bearing +90 deg, the fan's edge) -> seen."""
    robot = rb.RobotConfig()
    steps = 5
    poses = np.zeros((1, steps, 6, 3), np.float32)
    movers = np.zeros((1, steps, 6, 1, 2), np.float32)
    poses[0, :, :, :2] = (1.0, 1.0)
    movers[0, :, :, 0] = (-50.0, -50.0)
    poses[0, :, 0, 0] = 5.0 - robot.radius - 0.05
    movers[0, :, 1, 0] = (1.6, 1.0)
    movers[0, :, 2, 0] = (0.4, 1.0)
    movers[0, :, 4, 0] = (0.4, 1.0)
    movers[0, 0, 4, 0] = (1.6, 1.0)  # t = 0: in front; the episode ends at t = 4
    movers[0, :, 5, 0] = (1.0, 1.6)
    outcome = np.asarray([[1, 1, 1, 0, 1, 1]], np.int8)
    length = np.asarray([[4, 4, 4, 4, 4, 4]], np.int32)
    results = SimpleNamespace(poses=poses, movers=movers, outcome=outcome, length=length)
    classes = report.classify_collisions(WallAtFive(), results)
    assert classes["collisions"] == 5
    assert (classes["static"], classes["mover_seen"], classes["mover_unseen"]) == (1, 2, 2)
    assert classes["shares"]["mover_seen"] == pytest.approx(0.4)
    # Out of range: the same mover ahead at 4.5 m only (max range 4 m) is unseen.
    far = results.movers.copy()
    far[0, :4, 1, 0] = (1.0 + 4.5 + 0.25, 1.0)
    far[0, 4, 1, 0] = (0.4, 1.0)  # it reaches the robot from behind at the end
    classes = report.classify_collisions(
        WallAtFive(), SimpleNamespace(**{**vars(results), "movers": far})
    )
    assert (classes["mover_seen"], classes["mover_unseen"]) == (1, 3)
    assert report.classify_collisions(WallAtFive(), SimpleNamespace(movers=None)) is None


@pytest.mark.slow
def test_a_grid_run_writes_every_evaluation_section(tmp_path):
    """The grid experiment on its defaults (trained on random starts, evaluated on the
    fixed task) adds the random-pairs, noise sections: the path `--quick` skips."""
    import json

    from experiments import grid

    out = tmp_path / "run"
    argv = ["--total-steps", "256", "--num-envs", "4", "--eval-episodes", "2",
            "--no-progress", "--devices", "1", "--out", str(out)]  # fmt: skip
    assert grid.cli(argv) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["train_env_overrides"] == {"task": "random-starts"}
    evaluation = json.loads((out / "eval.json").read_text())
    assert evaluation["random_pairs"]["pooled"]["episodes"] == report.RANDOM_PAIR_EPISODES
    assert "noise_0.05" in evaluation["robustness"]


def test_scene_random_pairs_get_the_planners_lengths(tmp_path, monkeypatch):
    """E1 one random goal at a time: every episode's shortest length is the static
    layout's geodesic distance, at least the straight line from its start to its goal."""
    import envs
    from nddqn_jax import train
    from nddqn_jax.agents import dqn

    env = envs.make("e1")
    pairs_env = envs.make("e1", task="random-goals", num_goals=1)
    agent = dqn.make_train(dqn.preset("nddqn", num_envs=2, hidden_sizes=(8,)), env)
    state = jax.vmap(agent.init)(jax.random.split(jax.random.PRNGKey(0), 2))
    result = SimpleNamespace(state=state, converged_at=[None, None], wall_s=1.0)
    run = train.RunConfig(total_env_steps=10, num_seeds=2)
    monkeypatch.setattr(eval_runs, "RANDOM_PAIR_EPISODES", 8)  # a small batch: the test's time
    evaluation = report.evaluate_and_write(
        tmp_path, agent, env, result, 1, run, random_pairs_env=pairs_env, robustness=False
    )
    assert all(seed["spl"] is not None for seed in evaluation["random_pairs"]["per_seed"])
    results = report._evaluator(agent, pairs_env, 8)(state.params, np.zeros((2, 2), np.uint32))
    filled = report.scene_shortest(pairs_env, results)
    start = np.asarray(results.poses)[:, 0, :, :2]
    straight = np.linalg.norm(np.asarray(results.target) - start, axis=-1)
    assert np.all(filled.shortest >= straight - 0.05)
    assert np.all(filled.shortest <= 3.0 * straight + 1.0)  # a detour, not a wrong field


def test_noisy_observation_stays_in_the_sensors_range():
    """Ranges at 0 and at max_range under noise as large as the range: every noisy
    reading is clipped into [0, 1] (obs units), as the env's own noise clips into
    [0, max_range], and both bounds are reached (the clip is doing the work)."""
    robot = rb.RobotConfig()
    num_ranges, max_range = len(robot.sensor_angles), robot.max_range
    true_ranges = jnp.asarray([0.0, 0.01, max_range / 2, max_range - 0.01, max_range])
    obs = jnp.concatenate([true_ranges / max_range, jnp.asarray([0.5, 0.0, 1.0, 0.8, 0.0])])
    keys = jax.random.split(jax.random.PRNGKey(0), 256)
    noisy = jax.vmap(lambda key: noisy_observation(obs, key, max_range, num_ranges, max_range))
    ranges = np.asarray(noisy(keys))[:, :num_ranges]
    assert ranges.min() == 0.0 and ranges.max() == 1.0
    assert np.all((ranges >= 0.0) & (ranges <= 1.0))
    env_noise = rb.RobotConfig(range_noise_std=max_range)
    env = jax.vmap(lambda key: rb.noisy_ranges(env_noise, true_ranges, key))(keys)
    np.testing.assert_allclose(ranges, np.asarray(env) / max_range, atol=1e-6)
