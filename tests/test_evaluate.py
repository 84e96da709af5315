"""Greedy evaluation and the metrics of docs/metrics.md, on hand-computed cases.

`make_evaluate` runs a scripted env whose episodes (length, outcome, path) are set
by the action, so every field of `EvalResult` is known by hand, including that only
the first episode of each env counts and that an episode cut by `max_steps` is
"unfinished". `experiments.report.episode_metrics` is checked on hand-made results:
rates over all episodes, path metrics over successes only, the length ratio and SPL
= success x shortest / max(path, shortest).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State

from envs.outcomes import Outcome
from envs.robot import PathMetrics
from experiments.report import aggregate, episode_metrics
from nddqn_jax.evaluate import EvalResult, make_evaluate


class Robot(NamedTuple):
    pose: jax.Array  # [3] f32


def action_for(length: int, outcome: int) -> int:
    """The scripted env's action for an episode of `length` steps ending in `outcome`
    (0 success, 1 collision, 2 time-out)."""
    return 3 * (length - 1) + outcome


class ScriptedEvalEnv:
    """Each step's action sets how the episode ends: after `a // 3 + 1` steps, with
    outcome `a % 3`. Reward of the step into phase p is p. The path after p steps:
    p steps, 0.75 p metres, p // 2 turns, curvature sum 0.1 p. The robot's pose is
    (p, episode, 0); obs = (p, episode)."""

    observation_size = 2
    action_size = 30

    @staticmethod
    def _path(phase):
        f = phase.astype(jnp.float32)
        return PathMetrics(phase, 0.75 * f, phase // 2, 0.1 * f, jnp.zeros((), jnp.int32))

    @staticmethod
    def _pose(phase, episode):
        return jnp.stack([phase, episode, jnp.zeros_like(phase)]).astype(jnp.float32)

    def reset(self, rng):
        del rng
        zero = jnp.zeros((), jnp.float32)
        phase = episode = jnp.zeros((), jnp.int32)
        info = {
            "phase": phase,
            "episode": episode,
            "robot": Robot(self._pose(phase, episode)),
            "last_pose": self._pose(phase, episode),
            "path": self._path(phase),
            "truncation": zero,
        }
        metrics = {"success": zero, "collision": zero, "timeout": zero}
        obs = jnp.stack([phase, episode]).astype(jnp.float32)
        return State(None, obs, zero, zero, metrics, info)

    def step(self, state, action):
        phase = state.info["phase"] + 1
        episode = state.info["episode"]
        length, outcome = action // 3 + 1, action % 3
        ends = phase >= length
        f32 = lambda b: b.astype(jnp.float32)
        next_phase = jnp.where(ends, 0, phase)
        next_episode = episode + ends.astype(jnp.int32)
        info = {
            "phase": next_phase,
            "episode": next_episode,
            "robot": Robot(self._pose(next_phase, next_episode)),
            "last_pose": self._pose(phase, episode),
            "path": self._path(phase),
            "truncation": f32(ends & (outcome == 2)),
        }
        metrics = {
            "success": f32(ends & (outcome == 0)),
            "collision": f32(ends & (outcome == 1)),
            "timeout": f32(ends & (outcome == 2)),
        }
        return state.replace(
            obs=jnp.stack([next_phase, next_episode]).astype(jnp.float32),
            reward=f32(phase),
            done=f32(ends),
            metrics=metrics,
            info=info,
        )


# First episodes: (length, outcome); the last one outlasts max_steps.
FIRST = [(3, 0), (3, 1), (4, 2), (1, 0), (7, 0)]
MAX_STEPS = 5
# Every later episode is a one-step collision: counted, it would change everything.
LATER = action_for(1, 1)


def policy(params, obs):
    """params [N] i32: each env's first-episode action; LATER once obs says episode > 0."""
    return jnp.where(obs[:, 1] > 0, LATER, params).astype(jnp.int32)


@pytest.fixture(scope="module")
def evaluated():
    evaluate = jax.jit(make_evaluate(ScriptedEvalEnv(), policy, len(FIRST), MAX_STEPS))
    params = jnp.asarray([action_for(*ep) for ep in FIRST], jnp.int32)
    return jax.device_get(evaluate(params, jax.random.PRNGKey(0)))


def test_evaluate_reports_each_envs_first_episode(evaluated):
    # Hand-computed: returns 1 + ... + L, the fifth cut at MAX_STEPS (unfinished, 3).
    np.testing.assert_allclose(evaluated.episode_return, [6.0, 6.0, 10.0, 1.0, 15.0])
    np.testing.assert_array_equal(evaluated.length, [3, 3, 4, 1, 5])
    np.testing.assert_array_equal(evaluated.outcome, [0, 1, 2, 0, 3])
    assert evaluated.outcome.dtype == np.int8
    # The path as the env reported it at the end of the first episode (zeros if none).
    np.testing.assert_array_equal(evaluated.path.num_steps, [3, 3, 4, 1, 0])
    np.testing.assert_allclose(evaluated.path.path_length, [2.25, 2.25, 3.0, 0.75, 0.0])
    np.testing.assert_array_equal(evaluated.path.num_turns, [1, 1, 2, 0, 0])
    np.testing.assert_allclose(evaluated.path.curvature_sum, [0.3, 0.3, 0.4, 0.1, 0.0], rtol=1e-6)


def test_evaluate_poses_start_follow_and_stop_at_the_end(evaluated):
    poses = evaluated.poses
    assert poses.shape == (MAX_STEPS + 1, len(FIRST), 3)
    np.testing.assert_array_equal(poses[0], 0.0)  # the reset pose
    for i, (length, _) in enumerate(FIRST):
        steps = min(length, MAX_STEPS)
        # After step t the pose is (t, 0, 0): the step's end pose, also on the last
        # step, where the env has already reset the robot for the next episode.
        expected = np.stack([np.arange(1, steps + 1), np.zeros(steps), np.zeros(steps)], 1)
        np.testing.assert_array_equal(poses[1 : steps + 1, i], expected)
        assert np.all(np.isnan(poses[steps + 1 :, i]))


def test_make_evaluate_rejects_bad_sizes():
    with pytest.raises(ValueError, match="num_episodes"):
        make_evaluate(ScriptedEvalEnv(), policy, 0, 5)
    with pytest.raises(ValueError, match="max_steps"):
        make_evaluate(ScriptedEvalEnv(), policy, 2, 0)


def test_episode_metrics_of_the_scripted_evaluation(evaluated):
    metrics = episode_metrics(evaluated, shortest_length=2.0)
    # Successes: episodes 0 (3 steps, 2.25 m, 1 turn) and 3 (1 step, 0.75 m, 0 turns);
    # over all five episodes the mean path would be 1.65 m, not 1.5 m.
    expected = {
        "episodes": 5,
        "success_rate": 0.4,
        "collision_rate": 0.2,
        "timeout_rate": 0.2,
        "mean_return": 38.0 / 5,
        "time_s": 2.0,
        "path_length_m": 1.5,
        "turns": 0.5,
        "average_curvature": 0.1,
        "length_ratio": (2.25 / 2.0 + 0.75 / 2.0) / 2,
        # 2 / max(2.25, 2) and 2 / max(0.75, 2) = 1 (a path under the A* length, which
        # the continuous robot can take, never scores above 1); 0 for failures.
        "spl": (2.0 / 2.25 + 1.0) / 5,
        # One target per episode (no "legs" info): a leg reached per success, and every
        # failed episode failed its one leg.
        "legs_reached": 2,
        "legs_attempted": 5,
        "per_leg_success": 0.4,
    }
    assert metrics.keys() == expected.keys()
    for key, value in expected.items():
        np.testing.assert_allclose(metrics[key], value, rtol=1e-6, err_msg=key)


def _result(outcome, path_length, num_steps, num_turns=None, curvature=None, returns=None):
    n = len(outcome)
    f = lambda x, default: np.asarray(default if x is None else x, np.float32)
    path = PathMetrics(
        num_steps=np.asarray(num_steps, np.int32),
        path_length=np.asarray(path_length, np.float32),
        num_turns=np.asarray(np.zeros(n) if num_turns is None else num_turns, np.int32),
        curvature_sum=f(curvature, np.zeros(n)),
        outcome=np.zeros(n, np.int32),
    )
    return EvalResult(
        f(returns, np.zeros(n)),
        np.asarray(num_steps, np.int32),
        np.asarray(outcome, np.int8),
        path,
        np.zeros((1, n, 3), np.float32),
    )


def test_spl_and_length_ratio_hand_cases():
    # shortest 10 m. Success at 12.5 m: SPL 0.8, ratio 1.25. Success at 8 m (shorter
    # than the A* estimate): SPL 1, not 1.25; ratio 0.8. A collision at 2 m and a
    # time-out at 30 m: SPL 0 each and no part in the length ratio or path length.
    result = _result(
        outcome=[0, 0, 1, 2],
        path_length=[12.5, 8.0, 2.0, 30.0],
        num_steps=[20, 10, 3, 40],
        num_turns=[4, 2, 0, 9],
        curvature=[2.0, 0.5, 3.0, 40.0],
        returns=[100.0, 120.0, -100.0, 5.0],
    )
    metrics = episode_metrics(result, 10.0, action_duration=0.5)
    np.testing.assert_allclose(metrics["spl"], (0.8 + 1.0 + 0.0 + 0.0) / 4)
    np.testing.assert_allclose(metrics["length_ratio"], (1.25 + 0.8) / 2)
    np.testing.assert_allclose(metrics["path_length_m"], (12.5 + 8.0) / 2)
    np.testing.assert_allclose(metrics["time_s"], 0.5 * (20 + 10) / 2)
    np.testing.assert_allclose(metrics["turns"], 3.0)
    np.testing.assert_allclose(metrics["average_curvature"], (2.0 / 20 + 0.5 / 10) / 2)
    np.testing.assert_allclose(metrics["mean_return"], 125.0 / 4)
    assert (metrics["success_rate"], metrics["collision_rate"], metrics["timeout_rate"]) == (
        0.5,
        0.25,
        0.25,
    )


def test_metrics_without_successes_or_shortest_length():
    result = _result(outcome=[1, 2, 3], path_length=[1.0, 5.0, 0.0], num_steps=[2, 9, 0])
    metrics = episode_metrics(result, 4.0)
    assert metrics["success_rate"] == 0.0 and metrics["spl"] == 0.0
    for key in ("time_s", "path_length_m", "turns", "average_curvature", "length_ratio"):
        assert math.isnan(metrics[key]), key
    # Grid maps have a shortest length; scenes without one get no ratio and no SPL.
    no_shortest = episode_metrics(result, None)
    assert "spl" not in no_shortest and "length_ratio" not in no_shortest


def test_aggregate_is_mean_and_sample_std_over_finite_seeds():
    per_seed = [{"spl": 0.2, "turns": float("nan")}, {"spl": 0.6, "turns": 3.0}]
    agg = aggregate(per_seed)
    np.testing.assert_allclose(agg["spl"]["mean"], 0.4)
    np.testing.assert_allclose(agg["spl"]["std"], math.sqrt(0.08))  # ddof = 1
    assert agg["spl"]["n"] == 2
    assert agg["turns"] == {"mean": 3.0, "std": 0.0, "n": 1}


class StepCountObservation:
    """An env whose observation also carries the steps taken so far (from its path
    metrics), so a policy can replay a fixed action sequence."""

    def __init__(self, env):
        self.env, self.config = env, env.config
        self.observation_size, self.action_size = env.observation_size + 1, env.action_size

    def _with_count(self, state):
        count = state.info["path"].num_steps.astype(jnp.float32)
        return state.replace(obs=jnp.append(state.obs, count))

    def reset(self, rng):
        return self._with_count(self.env.reset(rng))

    def step(self, state, action):
        inner = state.replace(obs=state.obs[:-1])
        return self._with_count(self.env.step(inner, action))


def test_evaluated_return_is_the_task_return_without_the_shaping():
    """grid10 under `shaped`, the planner's plan replayed: the evaluated return is +100
    for the target less 1 per entry into the unsafe band, the entries counted here
    from the true ranges at the recorded poses (numpy, not the reward code); the full
    reward, with its shaping, is far from it."""
    import envs

    env = envs.make("grid10", auto_reset=False)
    plan = jnp.asarray(env.layouts_info[0].plan, jnp.int32)
    robot = env.config.robot

    def replay(params, obs):
        del params
        step = obs[:, -1].astype(jnp.int32)
        return plan[jnp.minimum(step, plan.shape[0] - 1)]

    wrapped = StepCountObservation(env)
    evaluate = jax.jit(make_evaluate(wrapped, replay, 1, robot.max_episode_steps + 1))
    result = jax.device_get(evaluate(None, jax.random.PRNGKey(0)))
    assert int(result.outcome[0]) == 0  # the plan reaches the target
    steps = int(result.length[0])
    poses = np.asarray(result.poses[: steps + 1, 0])
    ranges = np.asarray(env.ranges_at(jnp.asarray(poses)))
    safe = ranges.min(axis=1) - robot.radius >= robot.safe_distance
    entries = int(np.sum(safe[:-1] & ~safe[1:]))
    assert float(result.episode_return[0]) == pytest.approx(100.0 - entries, abs=1e-3)

    state, full = env.reset(jax.random.PRNGKey(0)), 0.0
    for a in np.asarray(plan[:steps]):
        state = env.step(state, jnp.asarray(a))
        full += float(state.reward)
    d0 = float(env.distance_at(jnp.asarray(env.start_pose)))
    assert full - float(result.episode_return[0]) > 0.5 * env.config.reward.shaping_gain * d0


def test_task_reward_drops_only_the_shaping_term():
    from nddqn_jax.episodes import task_reward

    reward = jnp.asarray([101.5, -3.0])
    metrics = {"reward_shaping": jnp.asarray([1.5, -2.0]), "reward_goal": jnp.asarray([100.0, 0])}
    np.testing.assert_allclose(task_reward(reward, metrics), [100.0, -1.0])
    np.testing.assert_allclose(task_reward(reward, {"success": jnp.zeros(2)}), [101.5, -3.0])


def test_evaluation_stops_once_every_first_episode_has_ended():
    # The same episodes with room for 1 000 steps: every one ends by step 7 (the longest
    # of FIRST), so the env steps 7 times, not 1 000, and the results are those of a
    # budget just long enough (max_steps = 7), poses NaN from row 8 on. Two seeds under
    # vmap: the loop runs as long as the longer seed needs (7), the other's rows stay NaN.
    calls = []

    class Counted(ScriptedEvalEnv):
        def step(self, state, action):
            jax.debug.callback(lambda: calls.append(1))
            return super().step(state, action)

    params = jnp.asarray([action_for(*ep) for ep in FIRST], jnp.int32)
    long_budget = jax.jit(make_evaluate(Counted(), policy, len(FIRST), 1_000))
    result = jax.device_get(long_budget(params, jax.random.PRNGKey(0)))
    assert len(calls) == 7
    exact = jax.device_get(
        jax.jit(make_evaluate(ScriptedEvalEnv(), policy, len(FIRST), 7))(
            params, jax.random.PRNGKey(0)
        )
    )
    np.testing.assert_array_equal(result.length, [3, 3, 4, 1, 7])
    np.testing.assert_array_equal(result.outcome, exact.outcome)
    np.testing.assert_array_equal(result.episode_return, exact.episode_return)
    assert result.poses.shape == (1_001, len(FIRST), 3)
    np.testing.assert_array_equal(result.poses[:8], exact.poses)
    assert np.all(np.isnan(result.poses[8:]))
    # The baseline that steps the whole budget: 1 000 steps, the same results.
    calls.clear()
    every = jax.jit(make_evaluate(Counted(), policy, len(FIRST), 1_000, stop_early=False))
    full = jax.device_get(every(params, jax.random.PRNGKey(0)))
    assert len(calls) == 1_000
    for got, want in zip(full, result, strict=True):
        if got is not None:
            jax.tree_util.tree_map(np.testing.assert_array_equal, got, want)

    calls.clear()
    short = jnp.asarray([action_for(2, 0)] * len(FIRST), jnp.int32)
    both = jax.jit(jax.vmap(make_evaluate(Counted(), policy, len(FIRST), 1_000), (0, 0)))
    two = jax.device_get(both(jnp.stack([params, short]), jax.random.split(jax.random.PRNGKey(0))))
    assert len(calls) == 7
    np.testing.assert_array_equal(two.length, [[3, 3, 4, 1, 7], [2] * 5])
    assert np.all(np.isnan(two.poses[1, 3:])) and not np.any(np.isnan(two.poses[1, :3]))


def test_an_alternate_start_shares_the_evaluation_and_changes_only_the_start():
    # `alt_reset_fn` starts every env in its 5th episode (so the policy plays LATER:
    # one-step collisions); `alt_reset` picks it inside one compiled evaluation. Each
    # start gives what an evaluation built with that start alone gives, to the bit.
    def later_start(key):
        state = ScriptedEvalEnv().reset(key)
        episode = jnp.asarray(5, jnp.int32)
        pose = ScriptedEvalEnv._pose(jnp.zeros((), jnp.int32), episode)
        info = {**state.info, "episode": episode, "robot": Robot(pose), "last_pose": pose}
        return state.replace(obs=jnp.asarray([0.0, 5.0]), info=info)

    params = jnp.asarray([action_for(*ep) for ep in FIRST], jnp.int32)
    key = jax.random.PRNGKey(3)
    both = make_evaluate(ScriptedEvalEnv(), policy, len(FIRST), MAX_STEPS, alt_reset_fn=later_start)
    # As the final evaluation runs it: vmapped over seeds, the choice not batched.
    batched = jax.jit(jax.vmap(both, in_axes=(0, 0, None, None)))
    run = lambda alt: jax.device_get(batched(params[None], key[None], 0.0, alt))  # noqa: E731
    plain = jax.device_get(
        make_evaluate(ScriptedEvalEnv(), policy, len(FIRST), MAX_STEPS)(params, key)
    )
    alone = jax.device_get(
        make_evaluate(ScriptedEvalEnv(), policy, len(FIRST), MAX_STEPS, reset_fn=later_start)(
            params, key
        )
    )
    for alt, want in ((False, plain), (True, alone)):
        got = run(alt)
        for field, value in zip(got, want, strict=True):
            if value is not None:
                jax.tree_util.tree_map(
                    lambda g, w: np.testing.assert_array_equal(g[0], w), field, value
                )
    np.testing.assert_array_equal(run(True).length[0], [1] * len(FIRST))
    np.testing.assert_array_equal(run(True).outcome[0], [Outcome.COLLISION] * len(FIRST))
    np.testing.assert_array_equal(run(False).length[0], [3, 3, 4, 1, 5])
