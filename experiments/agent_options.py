"""A run's agent and training-loop options: what the learner and greedy options become.

`agent_config` is the experiments' agent (the paper's NDDQN, an ablation preset, DQN or
PPO) with run-length schedules and the DQN family's learner options on top;
`greedy_run_config` and `greedy_spec_options` turn the greedy-evaluation options
(`--eval-every`, `--eval-batch`, `--stop-when`, `--eval-jitter`, `--eval-noise`) into
`nddqn_jax.train.RunConfig` and `experiments.pipeline.RunSpec` fields. They read their
options as attributes, so an `experiments.config.ExperimentConfig` and the ablation's
argparse namespace both work; each raises a one-line ValueError on a bad value.
"""

from __future__ import annotations

import math
from typing import Any

from experiments import cli
from experiments.defaults import PPO_GAMMA, QUICK, ExperimentDefaults

# The DQN family's learner options (argparse dests, named as `DQNConfig`'s fields): None
# keeps `agent_config`'s value. PPO trains with `PPOConfig`'s own and refuses them;
# `--algo all` gives them to its DQN-family algorithms only.
LEARNER_OPTIONS = (
    "learning_rate", "learning_rate_end", "gamma", "batch_size", "updates_per_iteration",
    "capacity", "n_step", "dueling", "teacher_weight", "teacher_envs", "teacher_horizon",
    "shield_act", "shield_penalty", "shield_weight", "shield_speed", "shield_envs",
)  # fmt: skip
# The experiments' gradient updates per iteration (`agent_config`), unless the
# experiment's own learner (`ExperimentDefaults.learner`) says otherwise.
UPDATES_PER_ITERATION = 4
# What the learner options are when an experiment leaves them alone (the help's "else").
LEARNER_DEFAULTS = {
    "learning_rate": "5e-4, the paper's",
    "learning_rate_end": "none, a constant rate",
    "gamma": "0.95, the paper's",
    "batch_size": "64, the paper's",
    "updates_per_iteration": UPDATES_PER_ITERATION,
    "capacity": "50000, the paper's",
    "n_step": "3, the paper's",
    "dueling": "off, the paper's single head",
    "teacher_weight": "0, no teacher",
    "teacher_envs": 4,
    "teacher_horizon": 2,
    "shield_act": "off",
    "shield_penalty": "0",
    "shield_weight": "0, no labels",
    "shield_speed": "0.4 m/s, E2's movers'",
    "shield_envs": 16,
}


def agent_config(
    defaults: ExperimentDefaults,
    algo: str,
    total_steps: int,
    num_envs: int,
    quick: bool = False,
    learner: dict[str, Any] | None = None,
):
    """The experiments' agent: the paper's NDDQN (or `algo`) with run-length schedules.

    Departures from `DQNConfig`'s paper defaults: epsilon decays over the first 40 % of
    the budget and ends at 0.01, because a random action in a 1 m corridor crashes, so a
    larger final epsilon holds the training success rate far below what the greedy
    policy reaches (docs/training.md, "DQN-family defaults"); beta anneals over the
    whole budget; `UPDATES_PER_ITERATION` gradient updates per iteration of `num_envs`
    env steps. `algo="ppo"` gives `PPOConfig`'s documented defaults with chunks of about
    512 steps per env, except gamma = 0.99 (PPO's usual discount; the env's shaping
    follows it): with GAE advantages normalised per minibatch, a goal worth
    `100 gamma^T` barely stands out from a time-out when the path is 40+ steps long and
    gamma = 0.95 (docs/reward.md, "Why the grid maps train from random starts").

    `learner` (`LEARNER_OPTIONS` -> value; None entries ignored) overrides the DQN
    family's learning rate, batch size and updates per iteration last; PPO refuses it.
    """
    from nddqn_jax.agents import dqn, ppo

    learner = {k: v for k, v in (learner or {}).items() if v is not None}
    if algo == "ppo" and learner:
        raise ValueError(learner_refusal(learner))
    if algo == "ppo":
        rollout = ppo.PPOConfig.rollout_length
        per_chunk = (QUICK["iterations_per_chunk"] if quick else 512) // rollout
        return ppo.PPOConfig(
            gamma=PPO_GAMMA,
            num_envs=num_envs,
            iterations_per_chunk=max(1, min(per_chunk, total_steps // (num_envs * rollout))),
            hidden_sizes=(64, 64) if quick else ppo.PPOConfig.hidden_sizes,
        )
    fields = {
        "num_envs": num_envs,
        "iterations_per_chunk": min(
            QUICK["iterations_per_chunk"] if quick else 250, max(1, total_steps // num_envs)
        ),
        "epsilon_decay_steps": max(1, int(0.4 * total_steps)),
        "epsilon_end": 0.01,
        "beta_steps": total_steps,
        "learning_rate_decay_steps": max(1, total_steps),
        "updates_per_iteration": UPDATES_PER_ITERATION,
        "learning_starts": 500,
        # The training safety layer's envs per iteration, at most the envs there are.
        "shield_envs": min(dqn.DQNConfig.shield_envs, num_envs),
        **dict(defaults.agent_overrides),
    }
    if quick:
        fields.update(learning_starts=256, capacity=4_096, hidden_sizes=(64, 64))
    fields.update(learner)
    return dqn.preset(algo, **fields)


def learner_refusal(learner: dict[str, Any]) -> str:
    """The one-line refusal of learner options for a run that trains PPO."""
    names = " ".join(cli.option_name(name) for name in learner)
    return (
        f"{names}: the DQN family's learner options; PPO trains with PPOConfig's own "
        "(docs/training.md; --algo all gives them to NDDQN and DQN only)"
    )


def learner_options(args) -> dict[str, Any]:
    """The learner options given on the command line (`LEARNER_OPTIONS`), checked."""
    given = {name: getattr(args, name, None) for name in LEARNER_OPTIONS}
    given = {name: value for name, value in given.items() if value is not None}
    lows = (
        ("batch_size", 1), ("updates_per_iteration", 0), ("capacity", 1), ("n_step", 1),
        ("teacher_envs", 1), ("teacher_horizon", 1), ("shield_envs", 1),
    )  # fmt: skip
    for name, low in lows:
        if name in given and given[name] < low:
            raise ValueError(f"{cli.option_name(name)} must be >= {low}, got {given[name]}")
    weight = given.get("teacher_weight")
    if weight is not None and not (math.isfinite(weight) and weight >= 0):
        raise ValueError(f"--teacher-weight must be a finite number >= 0, got {weight}")
    checks = (
        ("shield_weight", lambda x: x >= 0, ">= 0"),
        ("shield_speed", lambda x: x >= 0, ">= 0 m/s"),
        ("shield_penalty", lambda x: x <= 0, "<= 0"),
    )
    for name, ok, want in checks:
        value = given.get(name)
        if value is not None and not (math.isfinite(value) and ok(value)):
            raise ValueError(f"{cli.option_name(name)} must be a finite number {want}, got {value}")
    gamma = given.get("gamma")
    if gamma is not None and not (0 < gamma < 1):
        raise ValueError(f"--gamma must be in (0, 1), got {gamma}")
    for name in ("learning_rate", "learning_rate_end"):
        rate = given.get(name)
        if rate is not None and not (math.isfinite(rate) and rate > 0):
            raise ValueError(f"{cli.option_name(name)} must be a finite number > 0, got {rate}")
    return given


# -- greedy evaluation during training, and its stop rule (nddqn_jax.greedy) ----------
GREEDY_OPTIONS = ("eval_every", "eval_batch", "stop_when", "eval_jitter", "eval_noise")
STOP_NONE = "none"  # --stop-when none: no stop rule (the whole budget)
STOP_KEYS = {
    "success": "min_success",
    "per_leg": "min_per_leg",
    "goals_success": "min_goals_success",
    "goals_per_leg": "min_goals_per_leg",
    "consecutive": "consecutive",
}


def greedy_run_config(args) -> dict[str, Any]:
    """The RunConfig fields of the options above; ValueError (one line) on bad values."""
    from nddqn_jax.greedy import GreedyStop

    every = getattr(args, "eval_every", 0) or 0
    batch = getattr(args, "eval_batch", None)
    text = getattr(args, "stop_when", None)
    if every < 0:
        raise ValueError(f"--eval-every must be >= 0 (chunks; 0: off), got {every}")
    if batch is not None and batch < 1:
        raise ValueError(f"--eval-batch must be >= 1, got {batch}")
    fields: dict[str, Any] = {"eval_every": every}
    if batch is not None:
        fields["eval_batch"] = batch
    if text is None or text.strip().lower() == STOP_NONE:
        return fields
    if every == 0:
        raise ValueError("--stop-when needs --eval-every N >= 1 (greedy evaluations to stop on)")
    criteria: dict[str, Any] = {}
    for part in filter(None, (piece.strip() for piece in text.split(","))):
        key, sep, value = part.partition("=")
        key = key.strip()
        if not sep or key not in STOP_KEYS:
            raise ValueError(
                f"--stop-when: {part!r} is not one of "
                + ", ".join(f"{name}=" for name in STOP_KEYS)
            )
        try:
            criteria[STOP_KEYS[key]] = int(value) if key == "consecutive" else float(value)
        except ValueError:
            kind = "an int" if key == "consecutive" else "a number"
            raise ValueError(f"--stop-when: {key} must be {kind}, got {value!r}") from None
    try:
        fields["greedy_stop"] = GreedyStop(**criteria)
    except ValueError as err:
        raise ValueError(f"--stop-when {text}: {err}") from None
    return fields


def greedy_spec_options(args) -> dict[str, Any]:
    """The RunSpec fields of --eval-jitter and --eval-noise (`greedy_jitter`, and
    `greedy_noise` in metres; off without greedy evaluations); ValueError on a bad noise."""
    noise = getattr(args, "eval_noise", None)
    if noise is not None and not (math.isfinite(noise) and noise >= 0):
        raise ValueError(f"--eval-noise must be a finite number of metres >= 0, got {noise}")
    evaluating = bool(getattr(args, "eval_every", 0))
    return {
        "greedy_jitter": bool(getattr(args, "eval_jitter", None)) and evaluating,
        "greedy_noise": float(noise) if noise is not None and evaluating else 0.0,
    }
