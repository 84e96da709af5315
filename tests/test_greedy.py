"""Greedy evaluation during training (greedy.csv) and the stop rule on it.

- `make_greedy_eval` on the scripted env of test_evaluate, with a policy whose
  episodes are known by hand, gives the hand-computed rates;
- greedy.csv rows of a tiny grid10 run equal a direct `make_evaluate` call on the
  checkpointed parameters and the fixed key, tabulated by `report.episode_metrics`;
- the stop rule, fed a scripted sequence by a fake hook, stops at the first chunk where
  every seed met it `consecutive` times in a row (a seed falling back starts again);
- a resumed run writes the same greedy.csv (rows after the checkpoint cut) and keeps the
  stop rule's streaks; `eval_every=0` writes no greedy.csv and trains exactly as a run
  with evaluations does (they draw nothing from training's keys).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from experiments import common, report
from experiments import config as experiment_config
from nddqn_jax import checkpoint, greedy, train
from nddqn_jax.agents import dqn
from nddqn_jax.evaluate import make_evaluate
from nddqn_jax.logs import read_csv
from tests.test_evaluate import FIRST, MAX_STEPS, ScriptedEvalEnv, action_for, policy
from tests.test_train import CHUNK_STEPS, SMALL  # the tiny agent of the loop tests

TIMING = {"wall_s", "eval_s", "env_steps_per_s"}
RATES = ("success_rate", "per_leg_success", "collision_rate", "timeout_rate")


@pytest.fixture(scope="module")
def grid():
    env = envs.make("grid10")
    return env, dqn.make_train(dqn.preset("nddqn", **SMALL), env)


def _config(chunks, **kwargs):
    fields = dict(
        total_env_steps=chunks * CHUNK_STEPS,
        num_seeds=2,
        checkpoint_every=2,
        keep_checkpoints=10,
        success_window=10,
        stop_at_threshold=False,
    )
    return train.RunConfig(**{**fields, **kwargs})


def _load(path, agent):
    """(state, metadata) of a 2-seed checkpoint of `agent`."""
    like = jax.eval_shape(train.over_seeds(agent.init, 2), train.seed_keys(0, 2))
    return checkpoint.load(path, like=like)


def _comparable(rows):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


# -- the hook on a known policy ------------------------------------------------------


def test_greedy_eval_counts_of_a_known_policy():
    class Scripted:  # the agent's one method the hook uses
        greedy_action = staticmethod(policy)

    # Seed 0: test_evaluate's FIRST episodes (success, collision, time-out, success, cut
    # at MAX_STEPS); seed 1: five one-step successes.
    params = jnp.asarray(
        [[action_for(*ep) for ep in FIRST], [action_for(1, 0)] * len(FIRST)], jnp.int32
    )
    hook = greedy.make_greedy_eval(Scripted(), ScriptedEvalEnv(), len(FIRST), MAX_STEPS)
    counts = jax.device_get(hook(params))
    rows = greedy.greedy_rows(counts, 3, 7, np.array([10, 10]), 1.0, 0.1)
    assert [r["seed"] for r in rows] == [7, 8] and rows[0]["chunk"] == 3
    assert rows[0]["episodes"] == 5
    assert rows[0]["success_rate"] == pytest.approx(2 / 5)
    assert rows[0]["collision_rate"] == pytest.approx(1 / 5)
    assert rows[0]["timeout_rate"] == pytest.approx(1 / 5)
    # A single target: 2 legs reached; every failed episode attempted one more: 2 of 5.
    assert rows[0]["per_leg_success"] == pytest.approx(2 / 5)
    # Reward of the step into phase p is p: 6, 6, 10, 1 and 1 + ... + 5 = 15.
    assert rows[0]["mean_return"] == pytest.approx((6 + 6 + 10 + 1 + 15) / 5)
    assert rows[1]["success_rate"] == 1.0 and rows[1]["per_leg_success"] == 1.0
    assert rows[1]["mean_return"] == pytest.approx(1.0)


# -- greedy.csv against a direct evaluation ------------------------------------------


def test_greedy_csv_equals_a_direct_evaluation_of_the_checkpoints(grid, tmp_path):
    env, agent = grid
    max_steps = report.episode_limit(env) + 1
    batch = 6
    hook = greedy.make_greedy_eval(agent, env, batch, max_steps)
    config = _config(3, eval_every=2, eval_batch=batch)
    result = train.run(agent, config, tmp_path, progress=False, greedy_eval=hook)
    rows = read_csv(tmp_path / "greedy.csv")
    assert [int(r["chunk"]) for r in rows] == [2, 2, 3, 3]  # every 2 chunks, and the last
    assert tuple(rows[0]) == greedy.GREEDY_FIELDS
    evaluate = jax.jit(make_evaluate(env, agent.greedy_action, batch, max_steps))
    key = jax.random.PRNGKey(greedy.GREEDY_KEY)
    for chunk in (2, 3):
        state, _ = _load(checkpoint.step_path(tmp_path / "checkpoints", chunk), agent)
        for k in range(2):
            params = jax.tree_util.tree_map(lambda x, k=k: jnp.asarray(x[k]), state.params)
            expected = report.episode_metrics(jax.device_get(evaluate(params, key)), None)
            row = next(r for r in rows if int(r["chunk"]) == chunk and int(r["seed"]) == k)
            for name in RATES:
                assert float(row[name]) == expected[name], (chunk, k, name)
            assert float(row["mean_return"]) == pytest.approx(expected["mean_return"], 1e-6)
            assert int(row["episodes"]) == batch
            assert int(row["env_steps"]) == chunk * CHUNK_STEPS
    assert len(result.greedy) == 4
    for kept, row in zip(result.greedy, rows, strict=True):
        assert [kept[k] for k in RATES] == [float(row[k]) for k in RATES]
    assert result.stopped["by"] == "budget" and result.stopped["chunk"] == 3


def test_greedy_eval_under_range_noise_is_the_final_evaluations_noise(grid):
    # The main batch under noise equals make_evaluate's own noise (the final evaluation's
    # robustness rows) on the same key; the training task's batch stays noiseless.
    env, _ = grid

    class Jumpy:  # an action that any change of the first range changes
        @staticmethod
        def greedy_action(params, obs):
            del params
            return (jnp.floor(obs[..., 0] * 997.0) % 5).astype(jnp.int32)

    agent = Jumpy()
    params = jnp.zeros((2,))  # two "seeds"
    batch, max_steps, std = 8, report.episode_limit(env) + 1, 0.05
    hook = greedy.make_greedy_eval(
        agent, env, batch, max_steps, goals=(env, batch, max_steps), noise_std=std
    )
    counts = jax.device_get(hook(params))
    evaluate = jax.jit(make_evaluate(env, agent.greedy_action, batch, max_steps))
    key = jax.random.PRNGKey(greedy.GREEDY_KEY)
    differs = False
    for k in range(2):
        noisy = report.episode_metrics(jax.device_get(evaluate(params[k], key, std)), None)
        clean = report.episode_metrics(jax.device_get(evaluate(params[k], key, 0.0)), None)
        row = greedy.rates(counts, k)
        for name in RATES:
            assert row[name] == noisy[name], (k, name)
        assert row["mean_return"] == pytest.approx(noisy["mean_return"], 1e-6)
        assert row["goals_success_rate"] == clean["success_rate"]
        assert row["goals_per_leg_success"] == clean["per_leg_success"]
        differs |= row["mean_return"] != pytest.approx(clean["mean_return"], 1e-6)
    assert differs  # the noise reached the policy
    for bad in (-0.1, float("nan")):
        with pytest.raises(ValueError, match="noise_std must be"):
            greedy.make_greedy_eval(agent, env, batch, max_steps, noise_std=bad)


def test_eval_noise_option_reaches_the_run_spec(tmp_path, capsys):
    from experiments import grid as grid_cli
    from experiments.defaults import grid_defaults

    parser = common.build_parser(grid_defaults(10), "", grid_cli._add_options)
    args = parser.parse_args(["--eval-every", "2", "--eval-noise", "0.05"])
    args = experiment_config.from_args(grid_defaults(10), args)
    spec = common.run_spec(grid_defaults(10), args)
    assert spec.greedy_noise == 0.05 and spec.config_json()["greedy_noise"] == 0.05
    assert spec.cli["eval_noise"] == 0.05  # read back by --resume
    args = parser.parse_args(["--eval-noise", "0.05", "--eval-every", "0"])
    args = experiment_config.from_args(grid_defaults(10), args)
    assert common.run_spec(grid_defaults(10), args).greedy_noise == 0.0  # no evaluations
    argv = ["--quick", "--no-progress", "--out", str(tmp_path / "run"), "--eval-every", "1",
            "--eval-noise", "-0.05", "--devices", str(jax.local_device_count())]  # fmt: skip
    assert grid_cli.cli(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "--eval-noise must be a finite number of metres >= 0" in err and "\n" not in err


# -- the stop rule, on scripted evaluations ------------------------------------------


def scripted_hook(successes, start=0, episodes=20):
    """A fake `greedy_eval`: call i returns the success rates `successes[i]` (one per
    seed) as counts over `episodes` episodes (failures are collisions), whatever the
    parameters. `start`: the index of the first call (a resumed run's)."""
    calls = {"n": start}

    def hook(params):
        del params
        rates = np.asarray(successes[min(calls["n"], len(successes) - 1)], float)
        calls["n"] += 1
        hits = np.round(rates * episodes).astype(np.int32)
        total = np.full_like(hits, episodes)
        return {
            "episodes": total,
            "successes": hits,
            "collisions": total - hits,
            "timeouts": np.zeros_like(hits),
            "legs_reached": hits,
            "legs_attempted": total,
            "return_sum": hits.astype(np.float32) * 100.0,
        }

    return hook, calls


# Seed 0 meets 0.9 at evaluations 1, 2, falls back at 3, meets again at 4, 5; seed 1
# meets from evaluation 2 on. With consecutive=2 both have two in a row first at
# evaluation 5 (at 4 seed 0 has only one since its fall). A rule that counted "ever had
# two in a row" would stop at evaluation 3 (seed 1's second).
SCRIPT = [(1.0, 0.5), (1.0, 1.0), (0.5, 1.0), (1.0, 0.95), (0.9, 0.9), (1.0, 1.0)]


@pytest.mark.parametrize("eval_every", [1, 2])
def test_stop_rule_stops_at_the_first_chunk_it_held_consecutive_times(grid, tmp_path, eval_every):
    _, agent = grid
    hook, calls = scripted_hook(SCRIPT)
    rule = greedy.GreedyStop(min_success=0.9, consecutive=2)
    config = _config(20, eval_every=eval_every, greedy_stop=rule)
    result = train.run(agent, config, tmp_path, progress=False, greedy_eval=hook)
    assert calls["n"] == 5
    assert result.chunks == 5 * eval_every
    assert result.stopped["by"] == "greedy_stop"
    assert result.stopped["chunk"] == 5 * eval_every
    assert result.stopped["env_steps"] == 5 * eval_every * CHUNK_STEPS
    assert len(read_csv(tmp_path / "metrics.csv")) == 5 * eval_every * 2
    rows = read_csv(tmp_path / "greedy.csv")
    assert [int(r["chunk"]) for r in rows[::2]] == [eval_every * i for i in range(1, 6)]
    assert [float(r["success_rate"]) for r in rows[::2]] == [s[0] for s in SCRIPT[:5]]
    # The final checkpoint records the stop: resuming trains nothing more.
    again = train.run(agent, config, tmp_path, resume=True, progress=False, greedy_eval=hook)
    assert again.chunks == 5 * eval_every and again.stopped["by"] == "greedy_stop"
    assert calls["n"] == 5


def test_stop_rule_per_leg_and_both_criteria():
    both = greedy.GreedyStop(min_success=0.5, min_per_leg=0.9, consecutive=1)
    assert both.met({"success_rate": 0.5, "per_leg_success": 0.9})
    assert not both.met({"success_rate": 0.49, "per_leg_success": 1.0})
    assert not both.met({"success_rate": 1.0, "per_leg_success": 0.89})
    assert not both.met({"success_rate": float("nan"), "per_leg_success": 1.0})
    legs = greedy.GreedyStop(min_per_leg=0.99)
    assert legs.met({"success_rate": 0.0, "per_leg_success": 0.995})
    streaks = greedy.Streaks(2)
    seq = [(1.0, 0.0), (1.0, 1.0), (0.0, 1.0), (1.0, 1.0), (1.0, 1.0)]
    stops = []
    for a, b in seq:
        rows = [{"success_rate": 0, "per_leg_success": leg} for leg in (a, b)]
        stops.append(streaks.update(legs, rows))
    assert stops == [False, False, False, False, True] and streaks.counts == [2, 4]
    with pytest.raises(ValueError, match="needs min_success, min_per_leg"):
        greedy.GreedyStop()
    with pytest.raises(ValueError, match="consecutive"):
        greedy.GreedyStop(min_success=0.5, consecutive=0)
    with pytest.raises(ValueError, match=r"\(0, 1\]"):
        greedy.GreedyStop(min_success=1.5)
    with pytest.raises(ValueError, match="needs eval_every"):
        train.RunConfig(greedy_stop=legs)
    with pytest.raises(ValueError, match="eval_every"):
        train.RunConfig(eval_every=-1)
    # config.json stores the rule as a dict; it reads back as the rule.
    config = train.RunConfig(eval_every=2, greedy_stop=both)
    stored = json.loads(json.dumps(dataclasses.asdict(config)))
    assert train.RunConfig(**stored) == config


def test_eval_every_needs_a_hook(grid, tmp_path):
    _, agent = grid
    with pytest.raises(ValueError, match="greedy_eval"):
        train.run(agent, _config(1, eval_every=1), tmp_path, progress=False)


# -- resume, and eval_every = 0 ------------------------------------------------------


def test_resume_writes_the_same_greedy_csv(grid, tmp_path):
    env, agent = grid
    hook = greedy.make_greedy_eval(agent, env, 4, report.episode_limit(env) + 1)
    config = _config(5, eval_every=2, eval_batch=4)
    whole = train.run(agent, config, tmp_path / "whole", progress=False, greedy_eval=hook)

    def interrupt(chunk, rows):
        if chunk == 3:
            os.kill(os.getpid(), signal.SIGINT)

    split = tmp_path / "split"
    with pytest.raises(train.TrainingInterrupted) as err:
        train.run(agent, config, split, progress=False, greedy_eval=hook, on_chunk=interrupt)
    assert err.value.stopped["by"] == "signal" and err.value.stopped["chunk"] == 3
    # A row written after the checkpoint (a crash between the log and the next
    # checkpoint) is cut on resume.
    with (split / "greedy.csv").open("a") as f:
        f.write("4,0,256,1.0,0.1,4,1.0,1.0,0.0,0.0,100.0\n")
    resumed = train.run(agent, config, split, resume=True, progress=False, greedy_eval=hook)
    assert _comparable(read_csv(split / "greedy.csv")) == _comparable(
        read_csv(tmp_path / "whole" / "greedy.csv")
    )
    assert [int(r["chunk"]) for r in read_csv(split / "greedy.csv")] == [2, 2, 4, 4, 5, 5]
    assert _comparable(resumed.greedy) == _comparable(whole.greedy)


def test_resume_keeps_the_stop_rules_streaks(grid, tmp_path):
    _, agent = grid
    rule = greedy.GreedyStop(min_success=0.9, consecutive=3)
    config = _config(10, eval_every=1, greedy_stop=rule)
    ones = [(1.0, 1.0)] * 10
    whole, _ = scripted_hook(ones)
    result = train.run(agent, config, tmp_path / "whole", progress=False, greedy_eval=whole)
    assert result.stopped["chunk"] == 3

    def interrupt(chunk, rows):
        if chunk == 2:
            os.kill(os.getpid(), signal.SIGINT)

    first, _ = scripted_hook(ones)
    split = tmp_path / "split"
    with pytest.raises(train.TrainingInterrupted):
        train.run(agent, config, split, progress=False, greedy_eval=first, on_chunk=interrupt)
    rest, _ = scripted_hook(ones, start=2)
    resumed = train.run(agent, config, split, resume=True, progress=False, greedy_eval=rest)
    # Without the two saved streaks it would need three more evaluations (chunk 5).
    assert resumed.stopped == {**resumed.stopped, "by": "greedy_stop", "chunk": 3}
    assert _comparable(read_csv(split / "greedy.csv")) == _comparable(
        read_csv(tmp_path / "whole" / "greedy.csv")
    )


def test_eval_every_zero_trains_as_with_evaluations_and_writes_no_greedy_csv(grid, tmp_path):
    env, agent = grid
    plain = train.run(agent, _config(3), tmp_path / "plain", progress=False)
    assert not (tmp_path / "plain" / "greedy.csv").exists()
    assert plain.greedy is None and plain.stopped["by"] == "budget"
    _, meta = _load(checkpoint.latest(tmp_path / "plain" / "checkpoints"), agent)
    assert set(meta["host"]) == {"chunk", "wall_s", "totals", "windows", "rows", "history"}
    assert set(meta["host"]["rows"]) == {"metrics", "episodes"}
    hook = greedy.make_greedy_eval(agent, env, 4, report.episode_limit(env) + 1)
    evaluated = train.run(
        agent, _config(3, eval_every=1), tmp_path / "eval", progress=False, greedy_eval=hook
    )
    # The evaluations draw nothing from training: the same metrics, episodes, params.
    skip = {"wall_s", "env_steps_per_s"}
    strip = lambda rows: [{k: v for k, v in r.items() if k not in skip} for r in rows]  # noqa: E731
    assert strip(read_csv(tmp_path / "plain" / "metrics.csv")) == strip(
        read_csv(tmp_path / "eval" / "metrics.csv")
    )
    assert read_csv(tmp_path / "plain" / "episodes.csv") == read_csv(
        tmp_path / "eval" / "episodes.csv"
    )
    for a, b in zip(
        jax.tree_util.tree_leaves(plain.state.params),
        jax.tree_util.tree_leaves(evaluated.state.params),
        strict=True,
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


# -- the CLI options -----------------------------------------------------------------


def _options(**values):
    return argparse.Namespace(**{"eval_every": 0, "eval_batch": None, "stop_when": None, **values})


def test_greedy_eval_with_the_training_tasks_batch():
    class Scripted:
        greedy_action = staticmethod(policy)

    params = jnp.asarray([[action_for(*ep) for ep in FIRST]], jnp.int32)
    # The second batch: the same episodes cut at 2 steps, so only FIRST's one-step
    # success finishes; the other four end unfinished (failures, neither collision nor
    # time-out).
    hook = greedy.make_greedy_eval(
        Scripted(), ScriptedEvalEnv(), len(FIRST), MAX_STEPS,
        goals=(ScriptedEvalEnv(), len(FIRST), 2),
    )  # fmt: skip
    assert hook.fields == greedy.GREEDY_FIELDS + greedy.GOALS_FIELDS
    (row,) = greedy.greedy_rows(jax.device_get(hook(params)), 1, 0, np.array([10]), 1.0, 0.1)
    assert row["success_rate"] == pytest.approx(2 / 5)  # the main batch as before
    assert row["goals_episodes"] == 5
    assert row["goals_success_rate"] == pytest.approx(1 / 5)
    # 1 leg reached, 4 failed episodes each attempted one more: 1 / 5.
    assert row["goals_per_leg_success"] == pytest.approx(1 / 5)
    rule = greedy.GreedyStop(min_success=0.4, min_goals_per_leg=0.2, consecutive=1)
    assert rule.needs_goals and rule.met(row)
    assert not dataclasses.replace(rule, min_goals_per_leg=0.21).met(row)
    assert not dataclasses.replace(rule, min_goals_success=0.21).met(row)
    with pytest.raises(ValueError, match="needs goals_per_leg_success"):
        rule.met({"success_rate": 1.0, "per_leg_success": 1.0})
    assert common.greedy_run_config(
        _options(eval_every=2, stop_when="success=1,goals_per_leg=0.99")
    )["greedy_stop"] == greedy.GreedyStop(min_success=1.0, min_goals_per_leg=0.99)


def test_a_goals_rule_needs_a_hook_with_goals(grid, tmp_path):
    _, agent = grid
    hook, _ = scripted_hook(SCRIPT)
    config = _config(2, eval_every=1, greedy_stop=greedy.GreedyStop(min_goals_per_leg=0.9))
    with pytest.raises(ValueError, match="goals="):
        train.run(agent, config, tmp_path, progress=False, greedy_eval=hook)


@pytest.mark.slow
def test_a_grid_run_stops_on_the_training_tasks_batch(tmp_path):
    from experiments import grid as grid_cli

    out = tmp_path / "run"
    argv = ["--quick", "--no-progress", "--out", str(out), "--eval-every", "1",
            "--eval-batch", "4", "--stop-when", "goals_per_leg=0.01,consecutive=1",
            "--devices", str(jax.local_device_count())]  # fmt: skip
    assert grid_cli.cli(argv) == 0
    rows = read_csv(out / "greedy.csv")
    assert tuple(rows[0]) == greedy.GREEDY_FIELDS + greedy.GOALS_FIELDS
    assert int(rows[0]["goals_episodes"]) == 4
    evaluation = json.loads((out / "eval.json").read_text())
    per_leg = float(rows[-1]["goals_per_leg_success"])
    assert (evaluation["stopped_by"] == "greedy_stop") == (per_leg >= 0.01)


def test_cli_options_parse_to_the_run_config():
    assert common.greedy_run_config(_options()) == {"eval_every": 0}
    fields = common.greedy_run_config(
        _options(eval_every=5, eval_batch=8, stop_when="success=0.95,per_leg=0.99,consecutive=3")
    )
    assert fields == {
        "eval_every": 5,
        "eval_batch": 8,
        "greedy_stop": greedy.GreedyStop(min_success=0.95, min_per_leg=0.99, consecutive=3),
    }
    assert common.greedy_run_config(_options(eval_every=1, stop_when="per_leg=0.9"))[
        "greedy_stop"
    ] == greedy.GreedyStop(min_per_leg=0.9, consecutive=2)


@pytest.mark.parametrize(
    "values, message",
    [
        ({"eval_every": -1}, "--eval-every must be >= 0"),
        ({"eval_every": 1, "eval_batch": 0}, "--eval-batch must be >= 1"),
        ({"stop_when": "success=0.9"}, "--stop-when needs --eval-every"),
        ({"eval_every": 1, "stop_when": "succes=0.9"}, "is not one of success="),
        ({"eval_every": 1, "stop_when": "success"}, "is not one of success="),
        ({"eval_every": 1, "stop_when": "success=high"}, "success must be a number"),
        ({"eval_every": 1, "stop_when": "success=0.9,consecutive=1.5"}, "must be an int"),
        ({"eval_every": 1, "stop_when": "success=1.2"}, r"\(0, 1\]"),
        ({"eval_every": 1, "stop_when": "consecutive=2"}, "needs min_success, min_per_leg"),
        ({"eval_every": 1, "stop_when": "goals_per_leg=1.5"}, r"\(0, 1\]"),
        ({"eval_every": 1, "stop_when": "success=0.9,consecutive=0"}, "consecutive"),
    ],
)
def test_cli_bad_values_are_one_line_errors(values, message):
    with pytest.raises(ValueError, match=message) as err:
        common.greedy_run_config(_options(**values))
    assert len(str(err.value).splitlines()) == 1


def test_every_experiment_has_the_options():
    from experiments import ablation
    from experiments.defaults import E1

    for parser in (common.build_parser(E1, "e1"), ablation.build_parser()):
        args = parser.parse_args(["--eval-every", "3", "--eval-batch", "4", "--stop-when", "x"])
        assert (args.eval_every, args.eval_batch, args.stop_when) == (3, 4, "x")
    assert set(common.GREEDY_OPTIONS) <= set(common.RUN_OPTIONS)
    assert set(common.GREEDY_OPTIONS) <= set(ablation.STUDY_OPTIONS)


# -- where the rows and the stop go: TensorBoard, eval.json, the notebook helpers -----


def test_greedy_rows_go_to_tensorboard_as_greedy_scalars(grid, tmp_path):
    pytest.importorskip("tensorboardX")
    from nddqn_jax import tensorboard

    _, agent = grid
    hook, _ = scripted_hook([(1.0, 0.5), (0.5, 1.0)])
    with tensorboard.ChunkScalars(tmp_path) as logger:
        train.run(
            agent, _config(2, eval_every=1), tmp_path, progress=False,
            greedy_eval=hook, on_chunk=logger, on_greedy=logger.greedy,
        )  # fmt: skip
    rows = read_csv(tmp_path / "greedy.csv")
    for seed in (0, 1):
        scalars = tensorboard.read_scalars(tensorboard.seed_dir(tmp_path, seed))
        for field in greedy.RATE_FIELDS:
            expected = [
                (int(r["env_steps"]), float(np.float32(r[field])))
                for r in rows
                if int(r["seed"]) == seed
            ]
            assert scalars[f"greedy/{field}"] == expected, (seed, field)
        assert "loss" in scalars  # the per-chunk scalars are still there


def test_eval_json_section_and_greedy_curves(grid, tmp_path):
    from experiments import outputs

    _, agent = grid
    hook, _ = scripted_hook(SCRIPT)
    rule = greedy.GreedyStop(min_success=0.9)
    config = _config(20, eval_every=1, greedy_stop=rule)
    result = train.run(agent, config, tmp_path, progress=False, greedy_eval=hook)
    section = json.loads(json.dumps(report.stop_section(result, config)))
    assert section["stopped_by"] == "greedy_stop"
    assert section["stopped_at"]["chunk"] == 5
    assert section["stopped_at"]["env_steps"] == 5 * CHUNK_STEPS
    assert section["greedy_stop"] == {
        "min_success": 0.9, "min_per_leg": None, "consecutive": 2,
        "min_goals_success": None, "min_goals_per_leg": None,
    }  # fmt: skip
    plain = report.stop_section(result._replace(stopped=None), train.RunConfig())
    assert plain == {"stopped_by": "budget", "stopped_at": {}, "eval_every": 0}
    (tmp_path / "config.json").write_text(json.dumps({"algo": "nddqn", "env": "grid10"}))
    run = outputs.Run(tmp_path)
    x, success = outputs.greedy_curves(run, "success_rate")
    np.testing.assert_array_equal(x, CHUNK_STEPS * np.arange(1, 6))
    np.testing.assert_array_equal(success, np.array(SCRIPT[:5]).T)
    (tmp_path / "greedy.csv").unlink()
    assert outputs.greedy_curves(outputs.Run(tmp_path)) is None


def test_jittered_tours_need_an_mjx_scene(tmp_path, capsys):
    from experiments import grid as grid_cli

    argv = ["--quick", "--no-progress", "--out", str(tmp_path / "run"), "--eval-every", "1",
            "--eval-jitter", "--devices", str(jax.local_device_count())]  # fmt: skip
    assert grid_cli.cli(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "--eval-jitter needs an MJX scene" in err and "\n" not in err
