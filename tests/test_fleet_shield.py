"""A `MemoryPolicy` (the tracking safety layer) driving a fleet: experiments/fleet_eval.py
flattens the robots to rows, resets a robot's memory where its episode ended and counts
the layer's overrides over each robot's first episode; `python -m experiments.fleet
--shield` writes a shielded row beside the learned one.

The fleets are scripted by hand (two or three robots, a few steps), so each end step
and override count is known in advance; the CLI runs its `--quick` evaluation of a
fleet run made from random parameters (no training).
"""

from __future__ import annotations

import json
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State

from envs.outcomes import Outcome
from experiments import fleet, fleet_eval
from nddqn_jax.evaluate import MemoryPolicy
from tests.test_fleet_eval import END_0, END_1, ScriptedPair, _Legs, _Robot, _Task


def _state(obs, info, num: int) -> State:
    zero = jnp.zeros((num,), jnp.float32)
    metrics = {"success": zero, "collision": zero, "timeout": zero}
    return State(None, obs, zero, zero, metrics, info)


class Coin:
    """Three robots whose observations differ per robot and fleet episode and whose
    ends (success, collision with a robot or the scene, time-out) follow their actions,
    so a robot given another robot's action would end elsewhere."""

    observation_size = 4
    action_size = 3
    num_robots = 3
    TIMEOUT = 12

    def reset(self, key) -> State:
        obs = jax.random.uniform(key, (3, 4), jnp.float32)
        info = {
            "robot": _Robot(jnp.zeros((3, 3), jnp.float32)),
            "task": _Task(jnp.ones((3, 2), jnp.float32)),
            "legs": _Legs(jnp.zeros((3, 2), bool)),
            "t": jnp.zeros((), jnp.int32),
        }
        return _state(obs, info, 3)

    def robot_contacts(self, state: State, action) -> jax.Array:
        return (action == 1) & (state.obs[:, 2] > 0.5)

    def step(self, state: State, action) -> State:
        t = state.info["t"] + 1
        obs = state.obs
        success = (action == 0) & (obs[:, 0] > 0.8)
        collision = (action == 1) & (obs[:, 1] > 0.8) & ~success
        timeout = (t % self.TIMEOUT == 0) & ~success & ~collision
        done = (success | collision | timeout).astype(jnp.float32)
        act = action.astype(jnp.float32)
        shift = 0.21 * (act[:, None] + 1.0) + 0.05 * jnp.arange(4, dtype=jnp.float32)
        new_obs = jnp.mod(obs * 1.37 + shift, 1.0)
        pose = state.info["robot"].pose.at[:, 0].add(0.1 * (action == 2).astype(jnp.float32))
        reached = jnp.zeros((3, 2), bool).at[:, 0].set(success)
        info = {**state.info, "robot": _Robot(pose), "legs": _Legs(reached), "t": t}
        metrics = {
            "success": success.astype(jnp.float32),
            "collision": collision.astype(jnp.float32),
            "timeout": timeout.astype(jnp.float32),
        }
        reward = metrics["success"] - metrics["collision"]
        return state.replace(obs=new_obs, reward=reward, done=done, metrics=metrics, info=info)


def _greedy(params, obs):
    return jnp.argmax(obs @ params, axis=-1).astype(jnp.int32)


def test_a_memory_policy_that_ignores_its_memory_drives_as_the_plain_policy():
    env = Coin()
    params = jax.random.normal(jax.random.key(4), (4, 3), jnp.float32)

    def act(params, obs, memory):
        assert obs.shape == (5 * 3, 4)  # the robots as rows
        return _greedy(params, obs), jnp.zeros(obs.shape[:1], bool), memory + 1

    memory_policy = MemoryPolicy(lambda n: jnp.zeros((n,), jnp.int32), act)
    key = jax.random.key(8)
    plain = jax.jit(fleet_eval.make_fleet_evaluate(env, _greedy, 5, 30, 4))(params, key)
    layered = jax.jit(fleet_eval.make_fleet_evaluate(env, memory_policy, 5, 30, 4))(params, key)
    assert plain.overrides is None and plain.steps is None
    for name in fleet_eval.FleetEpisodes._fields[:6]:
        np.testing.assert_array_equal(getattr(layered, name), getattr(plain, name), name)
    # The script is not trivial: the robots end differently, at different steps.
    assert len(set(np.asarray(plain.outcome).ravel().tolist())) >= 3
    assert len(set(np.asarray(plain.end_step).ravel().tolist())) >= 4
    assert 0 < int(np.sum(plain.robot_collision)) < int(np.sum(plain.outcome == Outcome.COLLISION))
    np.testing.assert_array_equal(layered.overrides, 0)
    ended = np.asarray(plain.outcome) != Outcome.UNFINISHED
    np.testing.assert_array_equal(
        np.asarray(layered.steps)[ended], np.asarray(plain.end_step)[ended]
    )
    assert "override_share" not in fleet_eval.summarize(plain, 1.0)
    assert fleet_eval.summarize(layered, 1.0)["override_share"]["overridden"] == 0


FIRE = 4  # the relay's policy acts 1 when its memory's count reaches this


class Relay:
    """Three robots: robot 0's episode ends at step `end0` (2 or 3, drawn per fleet
    episode); robot 1's ends when robot 0 acts 1, robot 2's when robot 1 does."""

    observation_size = 2
    action_size = 2
    num_robots = 3

    def reset(self, key) -> State:
        info = {
            "robot": _Robot(jnp.zeros((3, 3), jnp.float32)),
            "task": _Task(jnp.ones((3, 2), jnp.float32)),
            "legs": _Legs(jnp.zeros((3, 1), bool)),
            "t": jnp.zeros((), jnp.int32),
            "end0": jax.random.randint(key, (), 2, 4),
        }
        return _state(jnp.zeros((3, 2), jnp.float32), info, 3)

    def robot_contacts(self, state: State, action) -> jax.Array:
        return jnp.zeros((3,), bool)

    def step(self, state: State, action) -> State:
        t = state.info["t"] + 1
        ends = jnp.stack([t == state.info["end0"], action[0] == 1, action[1] == 1])
        done = ends.astype(jnp.float32)
        zero = jnp.zeros((3,), jnp.float32)
        metrics = {"success": done, "collision": zero, "timeout": zero}
        info = {**state.info, "legs": _Legs(ends[:, None]), "t": t}
        return state.replace(reward=done, done=done, metrics=metrics, info=info)


def test_a_robots_memory_starts_afresh_where_its_episode_ended():
    """Each row's memory counts its steps from `init`'s 1 (a count and a scan-like
    `[R, 2]` leaf); the policy acts 1 when the scan's count reaches `FIRE`. Robot 0's
    memory restarts after its end at `end0`, so it fires at `end0 + FIRE` (ending robot
    1's episode there; never restarted, or restarted at 0, it would fire at FIRE or
    `end0 + FIRE + 1`); robot 1's memory is not touched by robot 0's end, so it fires at
    step FIRE (ending robot 2's)."""

    def init(n):
        return {"count": jnp.ones((n,), jnp.int32), "scan": jnp.ones((n, 2), jnp.float32)}

    def act(params, obs, memory):
        action = (memory["scan"][:, 1] == FIRE).astype(jnp.int32)
        step = {"count": memory["count"] + 1, "scan": memory["scan"] + 1.0}
        return action, jnp.zeros(action.shape, bool), step

    num = 6
    evaluate = fleet_eval.make_fleet_evaluate(Relay(), MemoryPolicy(init, act), num, 20, 50)
    ep = jax.jit(evaluate)(None, jax.random.key(1))
    end0 = np.asarray(ep.end_step[:, 0])
    assert set(end0.tolist()) == {2, 3}  # both kinds of fleet episode occur
    np.testing.assert_array_equal(ep.end_step[:, 1], end0 + FIRE)
    np.testing.assert_array_equal(ep.end_step[:, 2], np.full(num, FIRE))
    np.testing.assert_array_equal(ep.outcome, Outcome.SUCCESS)


def test_overrides_are_counted_over_each_robots_first_episode():
    """On the scripted pair (robot 0 ends at step 5, robot 1 at step 7) a layer that
    overrides when its step count since the episode began is even (0, 2, 4, ...)
    overrides robot 0 at steps 1, 3, 5 (and 6, after its reset: not counted) and robot
    1 at steps 1, 3, 5, 7."""
    assert (END_0, END_1) == (5, 7)

    def act(params, obs, count):
        return jnp.zeros(count.shape, jnp.int32), count % 2 == 0, count + 1

    policy = MemoryPolicy(lambda n: jnp.zeros((n,), jnp.int32), act)
    ep = jax.jit(fleet_eval.make_fleet_evaluate(ScriptedPair(True), policy, 3, 20, 3))(
        None, jax.random.key(0)
    )
    np.testing.assert_array_equal(ep.overrides, [[3, 4]] * 3)
    np.testing.assert_array_equal(ep.steps, [[END_0, END_1]] * 3)
    share = fleet_eval.summarize(ep, 1.0)["override_share"]
    assert share == {"share": pytest.approx(21 / 36), "overridden": 21, "steps": 36}
    pooled = fleet_eval.pooled([ep._asdict(), ep._asdict()])
    assert fleet_eval.summarize(pooled, 1.0)["override_share"]["steps"] == 72
    plain = fleet_eval.pooled([{**ep._asdict(), "overrides": None, "steps": None}])
    assert "override_share" not in fleet_eval.summarize(plain, 1.0)


def _random_fleet_run(path, robots: int):
    """A fleet run directory (config.json as `experiments.fleet` writes it, a checkpoint
    of random parameters) for a `--baseline` evaluation without training."""
    import dataclasses

    import envs
    from experiments.robot_options import sensor_angles
    from nddqn_jax import checkpoint, train
    from nddqn_jax.agents import dqn

    overrides = {"num_robots": robots, "sensor_angles": list(sensor_angles(fleet.RAYS))}
    env = envs.make(fleet.ENV, **overrides, task="tour")
    config = dqn.DQNConfig(num_envs=robots, capacity=64, batch_size=8, hidden_sizes=(16,))
    agent = dqn.make_train(config, env)
    like = jax.eval_shape(train.over_seeds(agent.init, 1), train.seed_keys(0, 1)).params
    leaves, treedef = jax.tree.flatten(like)
    keys = jax.random.split(jax.random.key(5), len(leaves))
    params = treedef.unflatten(
        [0.3 * jax.random.normal(k, x.shape, x.dtype) for k, x in zip(keys, leaves, strict=True)]
    )

    class TrainState(NamedTuple):  # the checkpoint's `.params` entries
        params: object

    checkpoint.save(checkpoint.step_path(path / "checkpoints", 1), TrainState(params))
    record = {
        "experiment": "fleet",
        "env": fleet.ENV,
        "env_overrides": {**overrides, "reward": "shaped"},
        "eval_env_overrides": {"task": "tour"},
        "algo": "nddqn",
        "reward": "shaped",
        "agent": config.to_dict(),
        "run": dataclasses.asdict(train.RunConfig(total_env_steps=16, num_seeds=1)),
    }
    (path / "config.json").write_text(json.dumps(record))


def test_quick_cli_writes_a_shielded_row_of_the_same_fleet_episodes(tmp_path):
    run, out = tmp_path / "run", tmp_path / "out"
    _random_fleet_run(run, 2)
    argv = ["--quick", "--robots", "2", "--total-steps", "0", "--baseline", str(run)]
    argv += ["--shield", "--shield-speed", "0.8", "--out", str(out), "--no-progress"]
    assert fleet.cli_main(argv) == 0
    data = json.loads((out / "eval.json").read_text())
    learned, shielded = data["policies"]  # in this order
    assert learned.startswith("baseline ") and shielded == f"shielded {learned}"
    record = data["policies"][shielded]
    want = {"depth": 3, "horizon": 1.0, "margin": 0.05, "track": True, "track_spread": 0.1}
    want |= {"obstacle_speed": 0.8, "num_points": 8}  # E2's setting, the CLI's speed cap
    assert {k: record["shield"][k] for k in want} == want
    assert data["protocol"]["shield"] == record["shield"]
    plain = data["policies"][learned]["per_seed"][0]
    layer = record["per_seed"][0]
    assert "override_share" not in plain and "shield" not in data["policies"][learned]
    n = 2 * fleet.QUICK["eval_episodes"]
    assert plain["success"]["n"] == layer["success"]["n"] == n
    share = layer["override_share"]
    assert share["steps"] >= n and 0 <= share["overridden"] <= share["steps"]
    assert share["share"] == pytest.approx(share["overridden"] / share["steps"])
    text = (out / "summary.md").read_text()
    assert f"| {shielded}, seed 0 (" in text and "% of steps overridden) |" in text
    assert "estimated speeds capped at 0.8 m/s" in text


def test_shield_options_are_checked(capsys):
    assert fleet.cli_main(["--total-steps", "0", "--baseline", "x", "--shield-speed", "1"]) == 2
    assert "--shield-speed needs --shield" in capsys.readouterr().err
    argv = ["--total-steps", "0", "--baseline", "x", "--shield", "--shield-speed", "-1"]
    assert fleet.cli_main(argv) == 2
    assert "--shield-speed: obstacle_speed must be >= 0" in capsys.readouterr().err
