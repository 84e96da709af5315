"""A privileged teacher for the DQN family: labels of the student's own states and
DQfD's large-margin loss on them.

The student only sees its sensors. The teacher is `envs.lookahead`'s planner with
Euclidean progress: it sees the true scene (the movers' positions and velocities) and
tries every sequence of `horizon` actions with the env's own `step`. Labelling every
state would cost `A ** horizon * horizon` env steps each, so each iteration labels only
the `num_labelled` envs whose nearest range is the shortest (the states where a
collision is closest), DAgger-style: the states are the student's own, visited under
its own (epsilon-greedy) actions, and the teacher's action only labels them.

A label is kept (`mask`) where the choice matters: at least one first action has a
collision-free continuation over the horizon and at least one has none. There the
teacher's action `a_E` is its best-scoring first action. The labels go to a ring
buffer of their own (`replay` in uniform mode), and every gradient update adds

    lambda * mean_over_kept [ max_a ( Q(s, a) + margin * [a != a_E] ) - Q(s, a_E) ]

to the TD loss: the supervised large-margin loss of DQfD (Hester et al., "Deep
Q-learning from Demonstrations", AAAI 2018), which is 0 once `Q(s, a_E)` exceeds every
other action's value by the margin and pushes the other values down otherwise. It
needs a deterministic env of the MJX scenes (`envs.lookahead`'s conditions).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from nddqn_jax import replay


class Labels(NamedTuple):
    """One batch of teacher labels: obs ``[L, O]`` f32, action ``[L]`` i32 (the
    teacher's), mask ``[L]`` f32 (1 where the label is kept, module docstring)."""

    obs: jax.Array
    action: jax.Array
    mask: jax.Array


def margin_loss(q: jax.Array, action: jax.Array, mask: jax.Array, margin: float) -> jax.Array:
    """DQfD's large-margin loss, averaged over the kept labels (0 when none is kept).

    Args:
      q: ``[B, A]`` f32 online Q-values of the labelled observations.
      action: ``[B]`` i32 the teacher's actions.
      mask: ``[B]`` f32, 1 for a kept label, 0 for one to ignore.
      margin: ``>= 0``, the margin the teacher's action must win by.
    Returns:
      ``[]`` f32.
    """
    if q.ndim != 2 or action.shape != q.shape[:1] or mask.shape != q.shape[:1]:
        raise ValueError(
            f"q must be [B, A] with action and mask [B], got {q.shape}, {action.shape}, "
            f"{mask.shape}"
        )
    if margin < 0:
        raise ValueError(f"margin must be >= 0, got {margin}")
    others = margin * (1.0 - jax.nn.one_hot(action, q.shape[-1], dtype=q.dtype))
    q_teacher = jnp.take_along_axis(q, action[:, None].astype(jnp.int32), axis=-1)[:, 0]
    per_label = jnp.max(q + others, axis=-1) - q_teacher
    return jnp.sum(per_label * mask) / jnp.maximum(jnp.sum(mask), 1.0)


def make_labeller(env, num_labelled: int, horizon: int):
    """`label(env_state, obs) -> Labels` of the `num_labelled` envs of a batch
    (``env_state`` and ``obs [E, O]``) whose nearest range (the first range frame of
    `obs`) is the shortest; module docstring."""
    from envs import lookahead

    num_sensors = env.config.robot.num_sensors
    scores_fn = lookahead.make_lookahead(env, horizon, progress="euclidean").first_action_scores

    def label(env_state, obs: jax.Array) -> Labels:
        if num_labelled > obs.shape[0]:
            raise ValueError(f"num_labelled ({num_labelled}) is more than the {obs.shape[0]} envs")
        nearest = jnp.min(obs[:, :num_sensors], axis=-1)
        _, chosen = jax.lax.top_k(-nearest, num_labelled)
        states = jax.tree.map(lambda x: x[chosen], env_state)
        scores = jax.vmap(scores_fn)(states)  # [L, A]
        safe = lookahead.is_safe_score(scores, horizon)
        matters = jnp.any(safe, axis=-1) & ~jnp.all(safe, axis=-1)
        action = jnp.argmax(scores, axis=-1).astype(jnp.int32)
        return Labels(obs[chosen], action, matters.astype(jnp.float32))

    return label


def init_buffer(capacity: int, batch_size: int, obs_size: int) -> replay.ReplayState:
    """An empty uniform ring buffer of `Labels`."""
    example = Labels(
        jnp.zeros((obs_size,), jnp.float32), jnp.zeros((), jnp.int32), jnp.zeros((), jnp.float32)
    )
    config = replay.ReplayConfig(capacity=capacity, batch_size=batch_size, prioritized=False)
    return replay.init(config, example)


def sample(buffer: replay.ReplayState, key: jax.Array, batch_size: int) -> Labels:
    """`batch_size` labels drawn uniformly; all masked out while the buffer holds
    fewer than `batch_size`."""
    labels, _, _ = replay.sample(buffer, key, batch_size, 1.0)
    ready = (buffer.size >= batch_size).astype(jnp.float32)
    return labels._replace(mask=labels.mask * ready)
