"""Greedy evaluation during training, `greedy.csv`, and the stop rule on it.

`make_greedy_eval(agent, env, num_episodes, max_steps)` binds a jitted, vmapped over
seeds greedy evaluation (`nddqn_jax.evaluate.make_evaluate`) of the current
parameters on one fixed batch of episodes: `num_episodes` envs of `env`, the first
episode of each, all reset from `PRNGKey(GREEDY_KEY)`. The key is the same for every
seed and every evaluation (and never drawn by training, whose keys are
`PRNGKey(seed + k)` and their splits), so successive evaluations are comparable. The
hook `evaluate(params [S, ...]) -> counts` returns, per seed, the episode, outcome and
leg counts and the summed task return, reduced on device; `rates(counts)` turns them
into the rates of a `greedy.csv` row on the host (as `experiments.report.episode_metrics`
defines them: per-leg success = legs reached / legs attempted, a failed episode having
attempted one more leg).

With `goals=(env, num_episodes, max_steps)` the hook also evaluates a second fixed
batch, the training task's (E1/E2: random start, 7 random goals), from the same key:
its counts come as `goals_<count>`, its rates as the `goals_*` columns of greedy.csv
(`hook.fields`), and `GreedyStop.min_goals_success` / `min_goals_per_leg` test them.
That is the stop rule of "a policy we can trust": the tour passes *and* the robot
reaches goals it was not shown the tour of.

`nddqn_jax.train.run(..., greedy_eval=hook)` calls the hook every
`RunConfig.eval_every` chunks and after the last one, writes `greedy.csv` and, with
`RunConfig.greedy_stop` (a `GreedyStop`), stops once every seed met the criteria in
`consecutive` evaluations in a row (`Streaks`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from envs.outcomes import Outcome
from nddqn_jax.evaluate import make_evaluate

# Never a training key (those are PRNGKey(seed + k) for small seeds, and their splits),
# nor the final evaluation's (experiments.report: 10_000 + seed, EVAL_KEY 20_261_215).
GREEDY_KEY = 27_182_818

GREEDY_FIELDS = (
    "chunk",
    "seed",
    "env_steps",
    "wall_s",
    "eval_s",
    "episodes",
    "success_rate",
    "per_leg_success",
    "collision_rate",
    "timeout_rate",
    "mean_return",
)
# The columns the second batch adds (`make_greedy_eval(..., goals=...)`).
GOALS_FIELDS = ("goals_episodes", "goals_success_rate", "goals_per_leg_success")
# The metrics a row carries (and TensorBoard shows as greedy/<name>).
RATE_FIELDS = ("success_rate", "per_leg_success", "collision_rate", "timeout_rate", "mean_return")
GOALS_RATE_FIELDS = GOALS_FIELDS[1:]
# The counts the hook returns, [S] each.
COUNT_FIELDS = (
    "episodes",
    "successes",
    "collisions",
    "timeouts",
    "legs_reached",
    "legs_attempted",
    "return_sum",
)


@dataclasses.dataclass(frozen=True)
class GreedyStop:
    """Stop training once every seed's greedy evaluation met these `consecutive` times
    in a row (a criterion left None is not checked; at least one must be set).

    Attributes:
      min_success: success rate at or above which an evaluation counts as met.
      min_per_leg: per-leg success at or above which it counts as met.
      min_goals_success, min_goals_per_leg: the same on the second batch, the training
        task's episodes (needs a hook made with `goals=...`).
      consecutive: evaluations in a row a seed must meet all of them.
    """

    min_success: float | None = None
    min_per_leg: float | None = None
    consecutive: int = 2
    min_goals_success: float | None = None
    min_goals_per_leg: float | None = None

    CRITERIA = (
        ("min_success", "success_rate"),
        ("min_per_leg", "per_leg_success"),
        ("min_goals_success", "goals_success_rate"),
        ("min_goals_per_leg", "goals_per_leg_success"),
    )

    @property
    def needs_goals(self) -> bool:
        """Whether a criterion reads the second batch (the training task's episodes)."""
        return self.min_goals_success is not None or self.min_goals_per_leg is not None

    def __post_init__(self):
        for name, _ in self.CRITERIA:
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"greedy_stop {name} must be a number, got {value!r}")
            if not (0 < value <= 1):
                raise ValueError(f"greedy_stop {name} must be in (0, 1], got {value}")
        if all(getattr(self, name) is None for name, _ in self.CRITERIA):
            raise ValueError(
                "greedy_stop needs min_success, min_per_leg, min_goals_success or min_goals_per_leg"
            )
        consecutive = self.consecutive
        if not isinstance(consecutive, int) or isinstance(consecutive, bool) or consecutive < 1:
            raise ValueError(f"greedy_stop consecutive must be an int >= 1, got {consecutive!r}")

    def met(self, row: Mapping[str, Any]) -> bool:
        """Whether one seed's evaluation (a greedy.csv row) meets the criteria; a NaN
        rate never does."""
        for name, key in self.CRITERIA:
            bound = getattr(self, name)
            if bound is None:
                continue
            if key not in row:
                raise ValueError(f"greedy_stop {name} needs {key} (a hook made with goals=...)")
            value = float(row[key])
            if math.isnan(value) or value < bound:
                return False
        return True

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> GreedyStop | None:
        """The inverse of `dataclasses.asdict` (config.json's `run.greedy_stop`)."""
        return None if data is None else cls(**data)


class Streaks:
    """Per seed, how many evaluations in a row met a `GreedyStop` (saved in checkpoints)."""

    def __init__(self, num_seeds: int, counts: list[int] | None = None):
        self.counts = [0] * num_seeds if counts is None else list(counts)
        if len(self.counts) != num_seeds:
            raise ValueError(f"{len(self.counts)} streak counts for {num_seeds} seeds")

    def update(self, rule: GreedyStop, rows: list[Mapping[str, Any]]) -> bool:
        """Count one evaluation (one row per seed, in seed order): a seed that met the
        criteria adds one, a seed that did not starts again at 0. True when every seed
        has now met them `rule.consecutive` times in a row."""
        if len(rows) != len(self.counts):
            raise ValueError(f"{len(rows)} rows for {len(self.counts)} seeds")
        self.counts = [c + 1 if rule.met(r) else 0 for c, r in zip(self.counts, rows, strict=True)]
        return all(c >= rule.consecutive for c in self.counts)


def counts_of(result) -> dict[str, jax.Array]:
    """The counts of one seed's `EvalResult` ([N] leaves), on device."""
    outcome = result.outcome
    success = outcome == Outcome.SUCCESS
    legs = result.legs_reached
    if legs is None:  # one target: reached iff the episode succeeded
        legs = success.astype(jnp.int32)
    legs = legs.astype(jnp.int32)
    count = lambda mask: jnp.sum(mask.astype(jnp.int32))  # noqa: E731
    return {
        "episodes": jnp.asarray(outcome.shape[0], jnp.int32),
        "successes": count(success),
        "collisions": count(outcome == Outcome.COLLISION),
        "timeouts": count(outcome == Outcome.TIMEOUT),
        "legs_reached": jnp.sum(legs),
        "legs_attempted": jnp.sum(legs) + count(~success),
        "return_sum": jnp.sum(result.episode_return.astype(jnp.float32)),
    }


def rates(counts: Mapping[str, Any], k: int) -> dict[str, float]:
    """Seed `k`'s greedy.csv metrics from the hook's counts (host numbers), and the
    second batch's `goals_*` when the counts have them."""
    out = _rates(counts, k)
    if "goals_episodes" in counts:
        goals = _rates({name: counts[f"goals_{name}"] for name in COUNT_FIELDS}, k)
        out.update(
            goals_episodes=goals["episodes"],
            goals_success_rate=goals["success_rate"],
            goals_per_leg_success=goals["per_leg_success"],
        )
    return out


def _rates(counts: Mapping[str, Any], k: int) -> dict[str, float]:
    episodes = int(counts["episodes"][k])
    per = lambda name: int(counts[name][k]) / episodes if episodes else math.nan  # noqa: E731
    attempted = int(counts["legs_attempted"][k])
    return {
        "episodes": episodes,
        "success_rate": per("successes"),
        "per_leg_success": int(counts["legs_reached"][k]) / max(attempted, 1),
        "collision_rate": per("collisions"),
        "timeout_rate": per("timeouts"),
        "mean_return": float(counts["return_sum"][k]) / episodes if episodes else math.nan,
    }


def greedy_key() -> jax.Array:
    return jax.random.PRNGKey(GREEDY_KEY)


def make_greedy_eval(
    agent,
    env,
    num_episodes: int,
    max_steps: int,
    key: jax.Array | None = None,
    goals: tuple[Any, int, int] | None = None,
    reset_fn: Callable[[jax.Array], Any] | None = None,
    noise_std: float = 0.0,
) -> Callable[[Any], dict[str, jax.Array]]:
    """`evaluate(params [S, ...]) -> {name: [S]}` (`COUNT_FIELDS`): the greedy policy of
    `agent` on `num_episodes` envs of `env` from the fixed `key` (default
    `PRNGKey(GREEDY_KEY)`), at most `max_steps` steps, jitted once, vmapped over seeds.
    `goals=(env, num_episodes, max_steps)` adds a second batch (module docstring), its
    counts as `goals_<name>`. `reset_fn(key) -> State` starts the main batch's episodes
    (`make_evaluate`'s; e.g. the tour from a jittered start pose). `noise_std` (metres,
    >= 0) adds Gaussian range noise to what the policy sees in the main batch, as the
    final evaluation's robustness rows do (`make_evaluate`'s `range_noise_std`), so
    that the episodes of a deterministic start differ. `hook.fields` is the header of
    its greedy.csv.

    The arrays stay on device; `train.run` gathers them to the host."""
    if not (math.isfinite(noise_std) and noise_std >= 0):
        raise ValueError(f"noise_std must be a finite number >= 0 (metres), got {noise_std}")
    if noise_std > 0 and getattr(getattr(env, "config", None), "robot", None) is None:
        raise ValueError("noise_std needs an env with range sensors (config.robot)")
    main = make_evaluate(env, agent.greedy_action, num_episodes, max_steps, reset_fn=reset_fn)
    batches = [("", main, noise_std)]
    if goals is not None:
        goals_env, goals_episodes, goals_steps = goals
        goals_eval = make_evaluate(goals_env, agent.greedy_action, goals_episodes, goals_steps)
        batches.append(("goals_", goals_eval, 0.0))
    key = greedy_key() if key is None else key

    def one_seed(params, key):
        out = {}
        for prefix, evaluate, noise in batches:
            counts = counts_of(evaluate(params, key, np.float32(noise)))
            out.update({prefix + k: v for k, v in counts.items()})
        return out

    def over_seeds(params, key):
        # One seed runs unbatched, as `train.over_seeds` does (vmap over a size-1 axis
        # makes XLA's CPU matmuls batched dots, which run slower than plain matmuls).
        if jax.tree_util.tree_leaves(params)[0].shape[0] == 1:
            out = one_seed(jax.tree_util.tree_map(lambda x: x[0], params), key)
            return jax.tree_util.tree_map(lambda x: jnp.expand_dims(x, 0), out)
        return jax.vmap(one_seed, in_axes=(0, None))(params, key)

    batched = jax.jit(over_seeds)

    def hook(params):
        return batched(params, key)

    hook.fields = GREEDY_FIELDS + (GOALS_FIELDS if goals is not None else ())
    return hook


def greedy_rows(counts, chunk: int, seed0: int, env_steps, wall_s: float, eval_s: float):
    """The greedy.csv rows of one evaluation: one per seed (host numbers)."""
    rows = []
    for k in range(len(np.asarray(counts["episodes"]))):
        rows.append(
            {
                "chunk": chunk,
                "seed": seed0 + k,
                "env_steps": int(env_steps[k]),
                "wall_s": round(wall_s, 3),
                "eval_s": round(eval_s, 3),
                **rates(counts, k),
            }
        )
    return rows


STOP_REASONS = ("budget", "greedy_stop", "threshold", "signal")


def stop_record(by: str, chunk: int, env_steps, wall_s: float) -> dict[str, Any]:
    """Where training ended and why (`STOP_REASONS`; env steps: the most of any seed):
    `train.RunResult.stopped`, eval.json's `stopped_by` and `stopped_at`."""
    if by not in STOP_REASONS:
        raise ValueError(f"stopped_by must be one of {STOP_REASONS}, got {by!r}")
    return {
        "by": by,
        "chunk": int(chunk),
        "env_steps": int(np.max(np.asarray(env_steps))),
        "wall_s": round(float(wall_s), 3),
    }
