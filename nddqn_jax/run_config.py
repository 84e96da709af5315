"""What a training run is asked (`RunConfig`, validated) and what it returns (`RunResult`)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, NamedTuple

from nddqn_jax.greedy import GreedyStop


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """How long to train and what to write; validated.

    Attributes:
      total_env_steps: budget per seed, summed over its envs.
      num_seeds: seeds trained together in one compiled call (`over_seeds`).
      seed: base seed; seed k uses `PRNGKey(seed + k)`.
      success_threshold: the moving success rate that counts as converged.
      success_window: episodes in the moving success rate.
      stop_at_threshold: stop once every seed's moving rate is at the threshold.
      checkpoint_every: chunks between checkpoints (and one at the end).
      keep_checkpoints: how many recent checkpoints to keep.
      eval_every: chunks between greedy evaluations during training (and one after
        the last chunk), written to greedy.csv; 0 (the default) evaluates nothing and
        leaves the run as it was without them. Needs `run(..., greedy_eval=hook)`.
      eval_batch: episodes of each of those evaluations (what the hook is built with,
        `nddqn_jax.greedy.make_greedy_eval`; recorded here for config.json).
      greedy_stop: None, or a `nddqn_jax.greedy.GreedyStop`: stop once every seed's
        greedy evaluation met its criteria that many times in a row (needs
        `eval_every` >= 1); the budget is then a cap.
    """

    total_env_steps: int = 200_000
    num_seeds: int = 1
    seed: int = 0
    success_threshold: float = 0.9
    success_window: int = 100
    stop_at_threshold: bool = True
    checkpoint_every: int = 20
    keep_checkpoints: int = 3
    eval_every: int = 0
    eval_batch: int = 16
    greedy_stop: GreedyStop | None = None

    def __post_init__(self):
        threshold = self.success_threshold
        if isinstance(threshold, bool) or not isinstance(threshold, int | float):
            raise ValueError(f"success_threshold must be a number, got {threshold!r}")
        if not isinstance(self.stop_at_threshold, bool):
            raise ValueError(f"stop_at_threshold must be a bool, got {self.stop_at_threshold!r}")
        for name in ("total_env_steps", "num_seeds", "success_window", "checkpoint_every"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {self.seed!r}")
        if not (0 < self.success_threshold <= 1):
            raise ValueError(f"success_threshold must be in (0, 1], got {self.success_threshold}")
        if not isinstance(self.keep_checkpoints, int) or self.keep_checkpoints < 1:
            raise ValueError(f"keep_checkpoints must be an int >= 1, got {self.keep_checkpoints}")
        every = self.eval_every
        if not isinstance(every, int) or isinstance(every, bool) or every < 0:
            raise ValueError(f"eval_every must be an int >= 0 (chunks; 0: off), got {every!r}")
        batch = self.eval_batch
        if not isinstance(batch, int) or isinstance(batch, bool) or batch < 1:
            raise ValueError(f"eval_batch must be an int >= 1, got {batch!r}")
        if isinstance(self.greedy_stop, dict):  # as config.json stores it
            object.__setattr__(self, "greedy_stop", GreedyStop.from_dict(self.greedy_stop))
        if self.greedy_stop is not None:
            if not isinstance(self.greedy_stop, GreedyStop):
                raise ValueError(f"greedy_stop must be a GreedyStop, got {self.greedy_stop!r}")
            if every == 0:
                raise ValueError("greedy_stop needs eval_every >= 1 (greedy evaluations)")


class NonFiniteError(RuntimeError):
    """Raised when a loss, Q-value or priority became NaN/inf; nothing was checkpointed."""


class RunResult(NamedTuple):
    state: Any  # the stacked TrainState, [S, ...] leaves (numpy on every process if several)
    history: list[dict[str, Any]]  # metrics.csv rows
    converged_at: list[dict[str, Any] | None]  # per seed: env_steps, episodes, wall_s
    wall_s: float
    chunks: int
    out_dir: Path
    # Where and why training ended: {"by": "budget" | "greedy_stop" | "threshold",
    # "chunk", "env_steps" (the most of any seed), "wall_s"} (`stop_record`).
    stopped: dict[str, Any] | None = None
    greedy: list[dict[str, Any]] | None = None  # greedy.csv rows (None: eval_every = 0)
