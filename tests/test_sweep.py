"""Sweeps in one compiled call (`nddqn_jax.sweep`, `--sweep` on the experiments' CLI).

- every combination of a sweep trains what a run of that value alone trains: the
  parameters after training and the metrics are compared with separate single runs;
- the untraced program is unchanged: `make_train(config, env)` and a config traced at
  its own values train the same;
- a field that cannot be swept, a γ sweep under the shaped reward and PPO are refused
  in one line;
- the CLI writes one sub-directory per combination and a sweep.csv whose rows are the
  sub-directories' own eval.json numbers.
"""

from __future__ import annotations

import csv
import json

import jax
import numpy as np
import pytest

import envs
from experiments import grid
from nddqn_jax import sweep, train
from nddqn_jax.agents import dqn

TINY = dict(
    hidden_sizes=(16, 16),
    capacity=256,
    batch_size=16,
    num_envs=4,
    iterations_per_chunk=20,
    learning_starts=32,
    epsilon_decay_steps=200,
    beta_steps=240,
)
RUN = dict(total_env_steps=240, stop_at_threshold=False)  # 3 chunks


def _cli(argv):
    """The grid CLI in-process, on the devices JAX already started with."""
    return grid.cli(["--devices", str(jax.local_device_count()), *argv])


def _leaves(tree):
    return {
        jax.tree_util.keystr(p): np.asarray(x)
        for p, x in jax.tree_util.tree_flatten_with_path(tree)[0]
    }


def _single(config, env, tmp_path, name, seeds=2, seed=0):
    agent = dqn.make_train(config, env)
    run = train.RunConfig(num_seeds=seeds, seed=seed, **RUN)
    return train.run(agent, run, tmp_path / name, progress=False)


def _metrics(history):
    drop = ("wall_s", "env_steps_per_s")
    return [{k: v for k, v in row.items() if k not in drop} for row in history]


def test_each_learning_rate_of_a_sweep_equals_its_single_run(tmp_path):
    """2 learning rates x 2 seeds in one call == two runs of 2 seeds at each rate.

    Bit for bit: the traced rate multiplies Adam's direction exactly as the constant
    does (-lr is exact either way), and XLA's CPU batched matmul computes each batch
    member as the unbatched one, so a vmapped axis of 4 rows gives what 2 rows give.
    Should a backend reorder the sums under vmap, this is the assertion to relax to a
    tight tolerance (and say so), never to drop.
    """
    base = dqn.preset("nddqn", **TINY)
    env = envs.make("grid10", shaping_gamma=base.gamma)
    combos = sweep.combinations({"learning_rate": (1e-3, 3e-3)})
    agent, inputs = sweep.make_sweep(base, env, combos, num_seeds=2, seed=0)
    joint = train.run(
        agent, train.RunConfig(num_seeds=4, **RUN), tmp_path / "sweep", progress=False,
        init_inputs=inputs,
    )  # fmt: skip
    for c, combo in enumerate(combos):
        single = _single(sweep.configs(base, [combo])[0], env, tmp_path, f"lr{c}")
        part = sweep.split(joint, c, 2, 0)
        mine, theirs = _leaves(part.state), _leaves(single.state)
        assert set(theirs) <= set(mine)
        for name, value in theirs.items():
            np.testing.assert_array_equal(mine[name], value, err_msg=f"{combo} {name}")
        assert _metrics(part.history) == _metrics(single.history)
    # The two rates did train differently (the test would pass vacuously otherwise).
    a, b = (_leaves(sweep.split(joint, c, 2, 0).state.params) for c in (0, 1))
    assert any(not np.array_equal(a[k], b[k]) for k in a)


def test_every_traced_field_at_its_own_value_trains_the_untraced_run(tmp_path):
    """All traceable fields traced (one combination at the config's own values) train
    exactly what the untraced program trains, so each traced read matches its constant
    (schedules, 1 - tau, gamma's powers, alpha, the clip norm)."""
    base = dqn.preset("nddqn", max_grad_norm=10.0, **TINY)
    env = envs.make("grid10", reward="paper")
    own = {name: getattr(base, name) for name in sweep.SWEEPABLE}
    agent, inputs = sweep.make_sweep(base, env, [own], num_seeds=2, seed=5)
    joint = train.run(
        agent, train.RunConfig(num_seeds=2, seed=5, **RUN), tmp_path / "sweep",
        progress=False, init_inputs=inputs,
    )  # fmt: skip
    single = _single(base, env, tmp_path, "single", seed=5)
    mine, theirs = _leaves(joint.state), _leaves(single.state)
    for name, value in theirs.items():
        np.testing.assert_array_equal(mine[name], value, err_msg=name)
    assert _metrics(joint.history) == _metrics(single.history)


@pytest.mark.parametrize(
    "spec, words",
    [
        ("batch_size=32,64", "--sweep batch_size: is a switch, shape or step count"),
        ("n_step=1,3", "--sweep n_step: is a switch"),
        ("double=0,1", "--sweep double: is a switch"),
        ("hidden_sizes=64", "--sweep hidden_sizes: is a switch"),
        ("learning_rat=1e-3", "--sweep learning_rat: is not a DQNConfig field"),
        ("learning_rate=fast", "'fast' is not a number"),
        ("learning_rate", "expected FIELD=V1,V2"),
        ("learning_rate=1e-3,1e-3", "repeated"),
        ("learning_rate=-1", "learning_rate"),
        ("gamma=0.9,0.99", "--sweep gamma is refused under --reward shaped"),
    ],
)
def test_refused_sweeps_are_one_line_errors(spec, words, capsys):
    code = _cli(["--size", "10", "--quick", "--no-progress", "--sweep", spec])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and err.startswith("error: ")
    assert words in err
    if "switch" in words:  # the refusal names every field that can be swept
        assert ", ".join(sweep.SWEEPABLE) in err


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--algo", "ppo"], "--sweep trains the DQN family"),
        (["--algo", "all"], "--sweep trains one algorithm"),
        (["--sweep", "tau=0.01", "--sweep", "tau=0.1"], "given twice"),
        (["--stop-when", "success=0.9", "--eval-every", "1"], "--stop-when"),
    ],
)
def test_refused_combinations_with_other_options(extra, words, capsys):
    argv = ["--size", "10", "--quick", "--no-progress", "--sweep", "learning_rate=1e-3", *extra]
    code = _cli(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("error: ") and words in err, err


def test_gamma_sweep_is_refused_under_the_shaped_reward_only():
    base = dqn.preset("nddqn", **TINY)
    combos = sweep.combinations({"gamma": (0.9, 0.99)})
    with pytest.raises(ValueError, match="refused under --reward shaped"):
        sweep.make_sweep(base, envs.make("grid10", shaping_gamma=base.gamma), combos, 1, 0)
    sweep.make_sweep(base, envs.make("grid10", reward="paper"), combos, 1, 0)  # no error


@pytest.mark.slow
def test_cli_sweep_writes_a_directory_per_combination_and_the_table(tmp_path, capsys):
    out = tmp_path / "sweep"
    argv = [
        "--size", "10", "--quick", "--no-progress", "--seeds", "2", "--out", str(out),
        "--sweep", "learning_rate=1e-3,3e-3", "--reward", "paper", "--sweep", "gamma=0.9",
    ]  # fmt: skip
    assert _cli(argv) == 0
    capsys.readouterr()
    names = ["learning_rate=0.001,gamma=0.9", "learning_rate=0.003,gamma=0.9"]
    with open(out / "sweep.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["combination"] for r in rows] == names
    text = (out / "sweep.md").read_text()
    for name, row in zip(names, rows, strict=True):
        sub = out / name
        config = json.loads((sub / "config.json").read_text())
        assert config["sweep"] == {"learning_rate": float(row["learning_rate"]), "gamma": 0.9}
        assert config["agent"]["learning_rate"] == float(row["learning_rate"])
        assert config["run"]["num_seeds"] == 2
        evaluation = json.loads((sub / "eval.json").read_text())
        rates = [m["success_rate"] for m in evaluation["per_seed"]]
        assert evaluation["seeds"] == [0, 1]
        assert float(row["eval_success_mean"]) == pytest.approx(np.mean(rates))
        assert int(row["seeds"]) == 2
        with open(sub / "metrics.csv") as f:
            metrics = list(csv.DictReader(f))
        assert {m["seed"] for m in metrics} == {"0", "1"}
        last = [m for m in metrics if int(m["chunk"]) == max(int(x["chunk"]) for x in metrics)]
        assert float(row["train_success_mean"]) == pytest.approx(
            np.nanmean([float(m["moving_success"]) for m in last])
        )
        assert name in text
        assert (sub / "summary.md").is_file() and (sub / "episodes.csv").is_file()

    # --resume continues the joint run from its last checkpoint (nothing left to train)
    # and rewrites the same table; a combination's directory alone is refused, and so
    # is a contradicting --sweep.
    before = (out / "sweep.csv").read_text()
    assert _cli(["--resume", "--out", str(out), "--no-progress"]) == 0
    assert "resumed from chunk" in capsys.readouterr().out
    assert (out / "sweep.csv").read_text() == before
    assert _cli(["--resume", "--out", str(out / names[0])]) == 2
    assert "part of the sweep in" in capsys.readouterr().err
    assert _cli(["--resume", "--out", str(out), "--sweep", "learning_rate=1e-2"]) == 2
    assert "--sweep" in capsys.readouterr().err


def test_the_help_lists_every_sweepable_field(capsys):
    with pytest.raises(SystemExit):
        grid.cli(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    for name in sweep.SWEEPABLE:
        assert name in text
