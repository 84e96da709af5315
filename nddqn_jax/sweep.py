"""Hyper-parameter sweeps of the DQN family in one compiled training call.

A sweep is a grid of values of some `dqn.TRACEABLE_FIELDS` (learning_rate, gamma, tau,
the ε and β schedules' ends, alpha, max_grad_norm). Every combination × every seed is
one row of a single leading axis: row `c * S + k` is combination `c`, seed `k`, with
the seed's own key (`PRNGKey(seed + k)`, as in a run of that combination alone) and
the combination's values in `TrainState.hparams`. `nddqn_jax.train.run` then trains
all rows as it trains seeds: one jitted `train_chunk` over the rows per chunk, the row axis
sharded over the devices when it is a multiple of their count. The values are read
from the state instead of compiled in (`dqn.make_train(..., traced=fields)`), so all
combinations share one program; switches and shapes (double, n_step, prioritized,
hidden_sizes, batch_size, num_envs, capacity, step counts...) cannot differ between
rows and are refused.

`split(result, c, num_seeds)` is combination `c`'s part of the joint result, shaped
as a run of that combination alone (seeds renumbered from the run's base seed).
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from nddqn_jax import train
from nddqn_jax.agents import dqn
from nddqn_jax.agents.agent import Agent

SWEEPABLE = dqn.TRACEABLE_FIELDS


def refused_message(name: str) -> str:
    """The one line that refuses sweeping `name`."""
    fields = {f.name for f in dataclasses.fields(dqn.DQNConfig)}
    what = (
        "is a switch, shape or step count, fixed when the training call is compiled"
        if name in fields
        else "is not a DQNConfig field"
    )
    return f"--sweep {name}: {what}; the fields that can be swept: {', '.join(SWEEPABLE)}"


def parse(specs: Iterable[str]) -> dict[str, tuple[float, ...]]:
    """{field: values} of `--sweep field=v1,v2,...` options, in the order given.

    ValueError (one line) for a field that cannot be swept, a repeated field, a value
    that is not a number, or a repeated value.
    """
    grid: dict[str, tuple[float, ...]] = {}
    for spec in specs:
        name, sep, text = str(spec).partition("=")
        name = name.strip().replace("-", "_")
        if not sep or not name or not text.strip():
            raise ValueError(
                f"--sweep {spec!r}: expected FIELD=V1,V2,... (e.g. learning_rate=1e-4,5e-4)"
            )
        if name not in SWEEPABLE:
            raise ValueError(refused_message(name))
        if name in grid:
            raise ValueError(f"--sweep {name} is given twice; list all its values in one option")
        values = []
        for part in text.split(","):
            try:
                values.append(float(part))
            except ValueError:
                raise ValueError(f"--sweep {name}: {part.strip()!r} is not a number") from None
        if len(set(values)) != len(values):
            raise ValueError(f"--sweep {name}: a value is repeated in {text}")
        grid[name] = tuple(values)
    return grid


def combinations(grid: Mapping[str, Sequence[float]]) -> list[dict[str, float]]:
    """Every combination of the grid's values, the first field varying slowest."""
    names = list(grid)
    return [dict(zip(names, values, strict=True)) for values in itertools.product(*grid.values())]


def combination_name(combination: Mapping[str, float]) -> str:
    """The sub-directory of a combination: "learning_rate=0.0001,gamma=0.95"."""
    return ",".join(f"{name}={value:g}" for name, value in combination.items())


def configs(base: dqn.DQNConfig, combos: Sequence[Mapping[str, float]]) -> list[dqn.DQNConfig]:
    """`base` with each combination's values, validated (ValueError naming the value)."""
    if not isinstance(base, dqn.DQNConfig):
        raise ValueError("--sweep trains the DQN family (nddqn, its ablations, dqn), not PPO")
    out = []
    for combo in combos:
        try:
            out.append(dataclasses.replace(base, **combo))
        except ValueError as err:
            raise ValueError(f"--sweep {combination_name(combo)}: {err}") from None
    return out


def check_gamma(env, combos: Sequence[Mapping[str, float]]) -> None:
    """ValueError when the env's reward needs a discount the sweep does not give it.

    The shaped reward's potential term uses the env's `shaping_gamma`, a constant of
    the env (compiled into its step, one value per training call); potential-based
    shaping keeps the optimal policy only with the learner's own γ, so a γ sweep is
    refused under it. The paper and progress rewards do not depend on γ.
    """
    check = getattr(env, "check_gamma", None)
    if check is None:
        return
    for combo in combos:
        if "gamma" not in combo:
            continue
        try:
            check(combo["gamma"])
        except ValueError:
            raise ValueError(gamma_refusal()) from None


def gamma_refusal() -> str:
    return (
        "--sweep gamma is refused under --reward shaped: the shaped reward's potential term "
        "uses the env's own discount (shaping_gamma), compiled into the env once per "
        "training call, and the shaping keeps the optimal policy only when it equals the "
        "learner's gamma; sweep gamma under --reward paper or progress, or run one --gamma "
        "per command"
    )


def make_sweep(
    base: dqn.DQNConfig,
    env,
    combos: Sequence[Mapping[str, float]],
    num_seeds: int,
    seed: int,
) -> tuple[Agent, Any]:
    """(agent, init_inputs) that train every combination × seed in one call.

    `train.run(agent, RunConfig(num_seeds=len(combos) * num_seeds, seed=seed, ...),
    out, init_inputs=init_inputs)`; row `c * num_seeds + k` is combination `c`, seed
    `seed + k`. The agent's `init` takes `(key, hparams)`.
    """
    fields = sorted({name for combo in combos for name in combo})
    if not combos or not fields:
        raise ValueError("a sweep needs at least one field with at least one value")
    cfgs = configs(base, combos)
    check_gamma(env, combos)
    agent = dqn.make_train(base, env, traced=fields)
    keys = np.asarray(train.seed_keys(seed, num_seeds))
    rows = [dqn.traced_values(cfg, fields) for cfg in cfgs for _ in range(num_seeds)]
    hparams = {name: np.stack([row[name] for row in rows]) for name in rows[0]}
    inputs = (np.tile(keys, (len(combos), 1)), hparams)
    sweep_agent = agent._replace(init=lambda args: agent.init(*args))
    return sweep_agent, inputs


def rows_of(c: int, num_seeds: int) -> slice:
    return slice(c * num_seeds, (c + 1) * num_seeds)


def split(result: train.RunResult, c: int, num_seeds: int, seed: int, out_dir=None):
    """Combination `c`'s part of a sweep's joint `RunResult`, as a run of it alone.

    State leaves are sliced to its rows; metrics and greedy rows are its seeds,
    renumbered `seed + k`; `wall_s` and `stopped` are the joint run's (one call trained
    all combinations). `stopped["env_steps"]` is this combination's.
    """
    import jax

    flat = rows_of(c, num_seeds)
    first = seed + c * num_seeds

    def mine(rows):
        out = []
        for row in rows:
            k = row["seed"] - first
            if 0 <= k < num_seeds:
                out.append({**row, "seed": seed + k})
        return out

    history = mine(result.history)
    state = jax.tree.map(lambda x: np.asarray(x)[flat], result.state)
    stopped = result.stopped
    if stopped is not None and history:
        last = max(row["chunk"] for row in history)
        steps = [row["env_steps"] for row in history if row["chunk"] == last]
        stopped = {**stopped, "env_steps": int(max(steps))}
    return result._replace(
        state=state,
        history=history,
        converged_at=list(result.converged_at[flat]),
        out_dir=result.out_dir if out_dir is None else out_dir,
        stopped=stopped,
        greedy=None if result.greedy is None else mine(result.greedy),
    )


def split_rows(rows: Iterable[Mapping[str, Any]], c: int, num_seeds: int, seed: int):
    """The CSV rows (with a `seed` column, as read back: str or int) of combination `c`,
    seeds renumbered `seed + k`."""
    first = seed + c * num_seeds
    out = []
    for row in rows:
        k = int(row["seed"]) - first
        if 0 <= k < num_seeds:
            out.append({**row, "seed": seed + k})
    return out
