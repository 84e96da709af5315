"""Tests for experiments/fleet_eval.py and the `python -m experiments.fleet` CLI.

The evaluator runs on a scripted two-robot fleet whose motions, ends and contacts are
fixed by hand, so each recorded outcome, end step, contact kind and deadlock is known
in advance; the summary is checked against counts done by hand and Wilson intervals
from the closed form. The CLI's `--quick` run trains and evaluates on `e1-fleet`, and
its run directory then serves as the `--baseline` of a baseline-only run with another
number of robots.
"""

from __future__ import annotations

import json
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.base import State

from envs.outcomes import Outcome
from experiments import fleet, fleet_eval, fleet_paths, replay


class _Robot(NamedTuple):
    pose: jax.Array


class _Task(NamedTuple):
    target: jax.Array


class _Legs(NamedTuple):
    reached: jax.Array


END_0 = 5  # robot 0 reaches its target (the tour's last) at step 5
END_1 = 7  # robot 1, standing still, is hit at step 7
DEADLOCK = 3


class ScriptedPair:
    """Two robots: robot 0 drives 0.2 m a step straight at its target, 1 m away, and
    succeeds at step `END_0`; robot 1 stands still (no progress) until a collision at
    step `END_1`, a contact with the other robot when `contact`, else with the scene.
    Afterwards both carry on without ending again."""

    observation_size = 2
    action_size = 2
    num_robots = 2

    def __init__(self, contact: bool):
        self.contact = contact

    def reset(self, key) -> State:
        del key
        pose = jnp.asarray([[0.0, 0.0, 0.0], [3.0, 3.0, 0.0]], jnp.float32)
        target = jnp.asarray([[1.0, 0.0], [3.0, 5.0]], jnp.float32)
        zero = jnp.zeros((2,), jnp.float32)
        info = {
            "robot": _Robot(pose),
            "task": _Task(target),
            "legs": _Legs(jnp.zeros((2, 3), bool)),
            "t": jnp.zeros((), jnp.int32),
        }
        metrics = {"success": zero, "collision": zero, "timeout": zero}
        return State(None, jnp.zeros((2, 2), jnp.float32), zero, zero, metrics, info)

    def robot_contacts(self, state: State, action) -> jax.Array:
        del action
        hit_next = state.info["t"] + 1 == END_1
        return jnp.asarray([False, self.contact]) & hit_next

    def step(self, state: State, action) -> State:
        del action
        t = state.info["t"] + 1
        pose = state.info["robot"].pose
        moving = t <= END_0
        pose = pose.at[0, 0].add(jnp.where(moving, 0.2, 0.0))
        success = jnp.asarray([t == END_0, False]).astype(jnp.float32)
        collision = jnp.asarray([False, t == END_1]).astype(jnp.float32)
        done = jnp.maximum(success, collision)
        reached = jnp.zeros((2, 3), bool).at[0].set(t == END_0)
        info = {**state.info, "robot": _Robot(pose), "legs": _Legs(reached), "t": t}
        metrics = {"success": success, "collision": collision, "timeout": 0.0 * done}
        return state.replace(reward=done, done=done, metrics=metrics, info=info)


@pytest.mark.parametrize("contact", [True, False])
def test_evaluator_records_what_the_script_did(contact):
    env = ScriptedPair(contact)
    evaluate = fleet_eval.make_fleet_evaluate(
        env, lambda params, obs: jnp.zeros(obs.shape[:-1], jnp.int32), 3, 20, DEADLOCK
    )
    ep = jax.jit(evaluate)(None, jax.random.key(0))
    assert ep.outcome.shape == (3, 2)
    np.testing.assert_array_equal(ep.outcome[0], [Outcome.SUCCESS, Outcome.COLLISION])
    np.testing.assert_array_equal(ep.end_step[0], [END_0, END_1])
    np.testing.assert_array_equal(ep.robot_collision[0], [False, contact])
    # Robot 0 gets 0.2 m closer every step: no deadlock. Robot 1 makes no progress for
    # END_1 - 1 >= DEADLOCK steps before its collision.
    np.testing.assert_array_equal(ep.deadlock[0], [False, True])
    np.testing.assert_array_equal(ep.legs[0], [3, 0])
    np.testing.assert_allclose(ep.episode_return[0], [1.0, 1.0])
    summary = fleet_eval.summarize(ep, action_duration=0.5)
    assert summary["success"]["count"] == 3 and summary["success"]["n"] == 6
    assert summary["robot_collision"]["count"] == (3 if contact else 0)
    assert summary["static_collision"]["count"] == (0 if contact else 3)
    assert summary["episodes_with_robot_collision"]["count"] == (3 if contact else 0)
    assert summary["all_tours_completed"]["count"] == 0
    assert summary["time_all_tours_s"]["n"] == 0


def _wilson(k: int, n: int, z: float = 1.959963984540054):
    """Wilson's score interval, written out from its formula."""
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return centre - half, centre + half


def test_summary_counts_and_intervals():
    s, c, t, u = Outcome.SUCCESS, Outcome.COLLISION, Outcome.TIMEOUT, Outcome.UNFINISHED
    episodes = {
        "outcome": np.array([[s, s, s], [s, c, c], [t, s, u], [s, s, s]], np.int8),
        "end_step": np.array([[10, 40, 30], [12, 5, 5], [800, 50, 0], [20, 25, 60]]),
        "robot_collision": np.array([[0, 0, 0], [0, 1, 0], [0, 0, 0], [0, 0, 0]], bool),
        "legs": np.array([[7, 7, 7], [7, 2, 1], [4, 7, 3], [7, 7, 7]]),
        "deadlock": np.array([[0, 0, 0], [0, 0, 0], [1, 0, 1], [0, 0, 0]], bool),
        "episode_return": np.zeros((4, 3), np.float32),
    }
    summary = fleet_eval.summarize(episodes, action_duration=0.5)
    assert summary["success"]["count"] == 8 and summary["success"]["n"] == 12
    low, high = _wilson(8, 12)
    assert summary["success"]["low"] == pytest.approx(low)
    assert summary["success"]["high"] == pytest.approx(high)
    assert [r["count"] for r in summary["success_per_robot"]] == [3, 3, 2]
    assert summary["all_tours_completed"]["count"] == 2
    assert summary["robot_collision"]["count"] == 1
    assert summary["static_collision"]["count"] == 1
    assert summary["episodes_with_robot_collision"]["count"] == 1
    assert summary["timeout"]["count"] == 1 and summary["unfinished"]["count"] == 1
    assert summary["deadlock"]["count"] == 2 and summary["episodes_with_deadlock"]["count"] == 1
    # Episodes 0 and 3 completed every tour, at steps 40 and 60: 20 s and 30 s.
    assert summary["time_all_tours_s"] == {"mean": 25.0, "max": 30.0, "n": 2}
    pooled = fleet_eval.pooled([episodes, episodes])
    assert fleet_eval.summarize(pooled, 0.5)["success"]["n"] == 24


@pytest.mark.slow  # a CLI's quick runs (pyproject's slow marker)
def test_quick_run_and_a_baseline_with_other_robots(tmp_path, capsys):
    out = tmp_path / "fleet"
    assert fleet.cli_main(["--quick", "--robots", "2", "--out", str(out), "--no-progress"]) == 0
    data = json.loads((out / "eval.json").read_text())
    assert data["robots"] == 2 and data["training"]["rows"] == 2 * fleet.QUICK["num_envs"]
    assert data["training"]["robot_steps"] == fleet.QUICK["total_steps"]
    (record,) = data["policies"].values()
    summary = record["per_seed"][0]
    assert summary["fleet_episodes"] == fleet.QUICK["eval_episodes"]
    n = summary["success"]["n"]
    assert n == 2 * fleet.QUICK["eval_episodes"]
    ends = ("success", "robot_collision", "static_collision", "timeout", "unfinished")
    assert sum(summary[name]["count"] for name in ends) == n
    assert len(summary["success_per_robot"]) == 2
    assert "| policy |" in (out / "summary.md").read_text()
    # The trained policy's first fleet episodes, recorded, drawn and replayable.
    paths = fleet_paths.read(out)
    assert paths["poses"].shape[2:] == (min(fleet_paths.RECORDED, summary["fleet_episodes"]), 2, 3)
    assert paths["env_overrides"]["num_robots"] == 2
    assert (out / fleet_paths.FIGURE).read_bytes()[:4] == b"\x89PNG"
    argv = [str(out), "--episodes", "1", "--stride", "20", "--out", str(tmp_path / "replays")]
    assert replay.main(argv) == 0
    assert (tmp_path / "replays" / f"replay_seed{int(paths['seeds'][0])}_ep1.gif").is_file()
    config = json.loads((out / "config.json").read_text())
    assert config["env_overrides"]["num_robots"] == 2 and config["agent"]["num_envs"] == 4
    # --resume takes the run's own options; its budget is spent, so it only evaluates.
    chunks = (out / "metrics.csv").read_text().count("\n")
    capsys.readouterr()
    assert fleet.cli_main(["--resume", "--out", str(out), "--no-progress"]) == 0
    assert "resumed from chunk" in capsys.readouterr().out
    assert (out / "metrics.csv").read_text().count("\n") == chunks
    assert json.loads((out / "eval.json").read_text())["robots"] == 2
    # The run's policy as a baseline on a fleet of 3, with no training.
    base_out = tmp_path / "baseline"
    argv = ["--quick", "--robots", "3", "--total-steps", "0", "--baseline", str(out)]
    assert fleet.cli_main([*argv, "--out", str(base_out), "--no-progress"]) == 0
    data = json.loads((base_out / "eval.json").read_text())
    (name,) = data["policies"]
    assert name.startswith("baseline") and "training" not in data
    assert data["policies"][name]["per_seed"][0]["success"]["n"] == 3 * fleet.QUICK["eval_episodes"]


@pytest.mark.slow  # a CLI's quick runs (pyproject's slow marker)
def test_a_single_robot_e1_run_as_the_baseline(tmp_path, capsys):
    """A run trained on `e1` itself (one robot, E1's 17 rays) drives every robot."""
    import dataclasses

    import envs
    from experiments.robot_options import sensor_angles
    from nddqn_jax import train
    from nddqn_jax.agents import dqn

    overrides = {"sensor_angles": list(sensor_angles(17))}
    env = envs.make("e1", task="random-goals", **overrides)
    config = dqn.DQNConfig(
        num_envs=2, iterations_per_chunk=8, capacity=256, batch_size=8, learning_starts=8,
        hidden_sizes=(16,),
    )  # fmt: skip
    run_config = train.RunConfig(total_env_steps=16, num_seeds=1)
    run = tmp_path / "e1"
    train.run(dqn.make_train(config, env), run_config, run, progress=False)
    record = {
        "experiment": "e1",
        "env": "e1",
        "env_overrides": overrides,
        "eval_env_overrides": {"task": "tour"},
        "algo": "nddqn",
        "reward": "shaped",
        # Recorded as trained with the teacher, which a fleet refuses: the baseline
        # reads the parameters alone, so it loads them without it.
        "agent": {**config.to_dict(), "teacher_weight": 1.0, "teacher_envs": 2},
        "run": dataclasses.asdict(run_config),
    }
    (run / "config.json").write_text(json.dumps(record))
    out = tmp_path / "fleet"
    argv = ["--quick", "--robots", "2", "--total-steps", "0", "--baseline", str(run)]
    assert fleet.cli_main([*argv, "--out", str(out), "--no-progress"]) == 0
    data = json.loads((out / "eval.json").read_text())
    (name,) = data["policies"]
    assert "trained on e1" in name
    assert data["policies"][name]["pooled"]["success"]["n"] == 2 * fleet.QUICK["eval_episodes"]
    # A grid run cannot drive an MJX scene.
    grid = tmp_path / "grid"
    grid.mkdir()
    (grid / "config.json").write_text(json.dumps({**record, "env": "grid10"}))
    capsys.readouterr()
    assert fleet.cli_main(["--total-steps", "0", "--baseline", str(grid), "--out", str(out)]) == 2
    assert "trained on a grid map" in capsys.readouterr().err


def test_e1_and_a_one_robot_fleet_observe_alike_with_the_baseline_robot():
    """The baseline's premise with E1's experiment robot (17 rays), not only the default
    one of tests/test_fleet.py: a one-robot fleet observes what `e1` observes."""
    import envs
    from experiments.robot_options import sensor_angles

    robot = {"sensor_angles": list(sensor_angles(fleet.RAYS)), "task": "tour"}
    single, one = envs.make("e1", **robot), envs.make("e1-fleet", num_robots=1, **robot)
    assert one.observation_size == single.observation_size == 22
    key = jax.random.key(11)
    s1, sk = jax.jit(single.reset)(key), jax.jit(one.reset)(key)
    step1, stepk = jax.jit(single.step), jax.jit(one.step)
    for action in (0, 1, 0, 2, 0):
        np.testing.assert_allclose(np.asarray(sk.obs[0]), np.asarray(s1.obs), atol=1e-5)
        s1 = step1(s1, jnp.asarray(action, jnp.int32))
        sk = stepk(sk, jnp.asarray([action], jnp.int32))


def test_jittered_fleet_starts_stay_within_the_jitter():
    import envs

    env = envs.make("e1-fleet", num_robots=3)  # tour: fixed starts at tour points
    keys = jax.random.split(jax.random.key(4), 6)
    plain = np.asarray(jax.jit(jax.vmap(env.reset))(keys).info["robot"].pose)
    reset = jax.vmap(fleet_eval.jittered_fleet_reset(env, 0.3, 0.5))
    state = jax.jit(reset)(keys)
    moved = np.asarray(state.info["robot"].pose)
    shift = np.linalg.norm(moved[..., :2] - plain[..., :2], axis=-1)
    turn = np.angle(np.exp(1j * (moved[..., 2] - plain[..., 2])))
    assert np.all(shift <= 0.3 + 1e-5) and np.all(np.abs(turn) <= 0.5 + 1e-5)
    assert np.all(shift > 0) and len({round(float(x), 6) for x in shift.ravel()}) == shift.size
    assert state.obs.shape == (6, 3, env.observation_size)
