"""The shape every agent's `make_train` returns: `Agent` and its per-chunk `ChunkMetrics`.

Both the DQN family (`nddqn_jax.agents.dqn`) and PPO (`nddqn_jax.agents.ppo`) return
an `Agent`, so the host loop (`nddqn_jax.train`), evaluation and export drive either
one the same way; `ChunkMetrics` are what one `train_chunk` call reduces its chunk to.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax

from nddqn_jax import networks
from nddqn_jax.episodes import EpisodeRecords

# One seed's training state, a pytree whose type is the agent's own
# (`dqn.TrainState`, `ppo.PPOTrainState`).
TrainState = Any


class ChunkMetrics(NamedTuple):
    """Per-chunk reductions (one seed); divide sums by counts on the host."""

    env_steps: jax.Array  # [] i32, cumulative at the end of the chunk
    num_updates: jax.Array  # [] i32, cumulative
    episodes: jax.Array  # [] i32, finished in this chunk
    return_sum: jax.Array  # [] f32, over episodes finished in this chunk
    length_sum: jax.Array  # [] i32
    successes: jax.Array  # [] i32
    collisions: jax.Array  # [] i32
    timeouts: jax.Array  # [] i32
    loss_sum: jax.Array  # [] f32, over gradient updates in this chunk
    abs_td_sum: jax.Array  # [] f32, mean |delta| of each update, summed
    updates: jax.Array  # [] i32, gradient updates in this chunk
    epsilon: jax.Array  # [] f32 at the end of the chunk (NaN for PPO: none)
    beta: jax.Array  # [] f32 at the end of the chunk (NaN for PPO: none)
    nonfinite: jax.Array  # [] bool, a loss, Q-value or priority was NaN/inf


class Agent(NamedTuple):
    """Bound pure functions of one configured agent on one env (DQN family and PPO).

    `action_values(params, obs [..., O]) -> [..., A]` f32 is what the greedy action is
    the argmax of: Q-values for the DQN family, the policy logits for PPO (which
    learns no Q-function). `output_name` says which: "q_values" or "logits", the names
    the exported policy uses (`nddqn_jax.export.OUTPUT_NAMES`). PPO's `ChunkMetrics`
    have NaN for `epsilon` and `beta` (it has neither schedule).
    """

    config: Any  # the agent's config: `DQNConfig` or `PPOConfig`
    init: Callable[[jax.Array], TrainState]
    train_chunk: Callable[[TrainState], tuple[TrainState, ChunkMetrics, EpisodeRecords]]
    greedy_action: Callable[[networks.MLPParams, jax.Array], jax.Array]
    action_values: Callable[[networks.MLPParams, jax.Array], jax.Array]
    output_name: str
    # DQN family only (None for PPO): `learn_only(state, K) -> (state, stats)`, K
    # gradient updates without acting (`make_train`), for benchmarking the learner.
    learn_only: Callable[[TrainState, int], tuple[TrainState, Any]] | None = None
