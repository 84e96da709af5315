"""The sensor-only safety layer inside DQN training: shielded acting, a penalty when
the layer fires, and its choices as labels for DQfD's margin loss.

The layer is `nddqn_jax.shield`'s tracking layer at E2's evaluation setting
(`shield.tracking_config`, its speed cap ``shield_speed``). In training it sees what the
agent sees (the current rays, the previous scan and the action held since) and does
three things, each an option of `DQNConfig` (``shield_act``, ``shield_penalty``,
``shield_weight``):

* **acting**: the rollout's proposed action (epsilon-greedy) is executed when the
  layer allows it; otherwise the layer's choice (the greedy action among the allowed,
  or the action with the most clearance when none is) is executed and stored. The
  replay then holds what the robot did, so the n-step chain stays on-policy for the
  executed actions.
* **penalty**: a step whose proposal the layer replaced stores ``reward + penalty``.
  The states in which the layer has to step in become worse than the states before
  them, so the learner is taught to keep away from them (Alshiekh et al., "Safe
  Reinforcement Learning via Shielding", AAAI 2018, punish the unsafe choice the same
  way).
* **labels**: at the states where the layer's choice differs from the greedy action,
  ``(obs, layer's choice)`` is a demonstration for DQfD's large-margin loss
  (`nddqn_jax.teacher.margin_loss`), so the network itself learns what the layer would
  do, and the policy without the layer (evaluation's "learned only") inherits it.
  Unlike the privileged teacher, the label is a function of what the student senses.

Cost. The layer's clearance is computed only for the ``shield_envs`` envs whose nearest
range is the shortest each iteration (the others act on their proposal unchanged): with the
depth-3 tracking setting every env would cost about a third of the learner's work per
iteration, while the layer can only fire where a hit is near. The memory (previous
scan and action) is kept for every env and cleared where an episode ended.

Not built: masked bootstrap targets. The tracking layer's mask at an n-step target's
state needs the scan and action before it, which the replay does not store; the
memory-free layer that could be recomputed from ``next_obs`` changes almost no action
at a zero speed cap and blocks almost every action at E2's (docs/safety.md).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from nddqn_jax import scan_motion, shield
from nddqn_jax.teacher import Labels


class Step(NamedTuple):
    """One iteration of the layer over E envs: ``action [E]`` int32 to execute,
    ``fired [E]`` bool where it replaced the proposal, ``labels`` (`teacher.Labels`,
    ``count`` rows: the layer's choice where it differs from the greedy action)."""

    action: jax.Array
    fired: jax.Array
    labels: Labels


def threatened(obs: jax.Array, num_sensors: int, count: int) -> jax.Array:
    """``[count]`` int32 rows of ``obs [E, O]`` with the shortest nearest range (the
    first ``num_sensors`` entries), nearest first."""
    if not 1 <= count <= obs.shape[0]:
        raise ValueError(f"count must be in 1..{obs.shape[0]} envs, got {count}")
    _, rows = jax.lax.top_k(-jnp.min(obs[:, :num_sensors], axis=-1), count)
    return rows.astype(jnp.int32)


def step(
    q_values: jax.Array,
    obs: jax.Array,
    proposal: jax.Array,
    memory: scan_motion.ScanMemory,
    tables: shield.ShieldTables,
    count: int,
) -> Step:
    """The layer over a batch: ``q_values [E, A]``, ``obs [E, O]``, the proposed actions
    ``proposal [E]`` and each env's memory (module docstring)."""
    rows = threatened(obs, tables.num_sensors, count)
    near_memory = jax.tree.map(lambda x: x[rows], memory)
    clear = shield.clearance(obs[rows], tables, jnp, near_memory)  # [L, A]
    q_near = q_values[rows]
    choice, over_greedy = shield.select(q_near, clear, tables.margin, jnp)
    proposed = proposal[rows]
    allowed = jnp.take_along_axis(clear >= tables.margin, proposed[:, None], axis=-1)[:, 0]
    executed = jnp.where(allowed, proposed, choice)
    action = proposal.at[rows].set(executed)
    fired = jnp.zeros(proposal.shape, bool).at[rows].set(executed != proposed)
    return Step(action, fired, Labels(obs[rows], choice, over_greedy.astype(jnp.float32)))


def next_memory(obs: jax.Array, action: jax.Array, done: jax.Array, num_sensors: int):
    """The memory for the observation after acting ``action [E]`` on ``obs [E, O]``:
    none where the episode ended (``done [E]``: the next observation starts another)."""
    return scan_motion.ScanMemory(obs[:, :num_sensors], action.astype(jnp.int32), ~done)


def empty_memory(num_envs: int, num_sensors: int) -> scan_motion.ScanMemory:
    return scan_motion.empty_memory((num_envs,), num_sensors, jnp)
