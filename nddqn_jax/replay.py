"""Uniform and prioritised experience replay over fixed-capacity arrays.

Transitions are any pytree of arrays (a dict, a NamedTuple, ...); the buffer keeps one
array of shape [N, ...] per field and writes E transitions per `add` (one per
environment) into a ring: when full, the oldest items are overwritten first.

Prioritised mode follows Schaul et al. 2016 (proportional variant, paper eq. 13):
- priorities p = (|delta| + eps)**alpha, stored in a `sum_tree.SumTree`;
- new items get the running maximum priority (1.0 before any update), a float that is
  never truncated (flashbax 0.1.3 truncated it to an integer, their issue #58);
- sampling is stratified, P(j) = p_j / sum_k p_k;
- importance weights w_j = (N * P(j))**-beta / max_i w_i, with N the number of valid
  items and the max taken over the sampled batch (as Dopamine does; OpenAI Baselines
  divides by the max over the whole buffer instead), so the largest weight in every
  batch is exactly 1. N cancels in that ratio: w_j = (p_min / p_j)**beta with p_min
  the smallest sampled priority, which is how it is computed (no overflow for tiny P).
- non-finite TD errors never reach the tree: their priority becomes the current
  running max (so the item stays likely to be replayed and re-scored). The training
  loop is expected to stop a run on NaN separately; this only keeps the buffer sane.

Uniform mode has no tree (`ReplayState.tree is None`, fixed at `init`), draws indices
uniformly from the written slots and returns unit weights; `update_priorities` is a
no-op there. The mode is part of the state's pytree structure, hence static under jit.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from nddqn_jax import sum_tree
from nddqn_jax.sum_tree import SumTree


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


@dataclasses.dataclass(frozen=True)
class ReplayConfig:
    """Replay buffer settings. Defaults: the paper's capacity and batch, PER per Schaul.

    The importance-sampling exponent beta is an argument of `sample`; its schedule
    belongs to the learner (`nddqn_jax.agents.dqn.beta_schedule`, in env steps).
    """

    capacity: int = 50_000
    batch_size: int = 64
    prioritized: bool = True
    alpha: float = 0.6
    priority_eps: float = 1e-6

    def __post_init__(self) -> None:
        if not _is_int(self.capacity) or not 1 <= self.capacity <= sum_tree.MAX_CAPACITY:
            raise ValueError(
                f"capacity must be an int in [1, {sum_tree.MAX_CAPACITY}], got {self.capacity!r}"
            )
        if not _is_int(self.batch_size) or not 1 <= self.batch_size <= self.capacity:
            raise ValueError(
                f"batch_size must be an int in [1, capacity={self.capacity}], "
                f"got {self.batch_size!r}"
            )
        if not isinstance(self.prioritized, bool):
            raise ValueError(f"prioritized must be a bool, got {self.prioritized!r}")
        if not _is_number(self.alpha) or not 0.0 <= self.alpha <= 1.0:
            raise ValueError(f"alpha must be a number in [0, 1], got {self.alpha!r}")
        eps = self.priority_eps
        # eps > 0 keeps every written item sampleable even when its TD error is 0.
        if not _is_number(eps) or not 0.0 < eps < float("inf"):
            raise ValueError(f"priority_eps must be a finite number > 0, got {eps!r}")


class ReplayState(NamedTuple):
    """The buffer: storage, ring position, fill level and (PER only) the priority tree.

    storage: pytree like the example transition, each leaf [N, ...].
    position: [] i32, the slot the next added transition goes to.
    size: [] i32, the number of valid (written) items, min(total added, N).
    tree: SumTree over the N slots in prioritised mode, None in uniform mode.
    max_priority: [] f32, the running max priority given to new items (starts at 1).
    alpha: [] f32 and priority_eps: [] f32, the priority exponent and offset.
    """

    storage: Any
    position: jax.Array
    size: jax.Array
    tree: SumTree | None
    max_priority: jax.Array
    alpha: jax.Array
    priority_eps: jax.Array


def init(config_or_capacity: ReplayConfig | int, example_transition: Any) -> ReplayState:
    """An empty buffer shaped after one (unbatched) example transition.

    `config_or_capacity`: a ReplayConfig, or a capacity for the default (prioritised)
    config with that capacity. The example's values are ignored; its structure, shapes
    and dtypes define the storage.
    """
    if isinstance(config_or_capacity, ReplayConfig):
        config = config_or_capacity
    elif _is_int(config_or_capacity):
        capacity = config_or_capacity
        config = ReplayConfig(capacity=capacity, batch_size=max(1, min(64, capacity)))
    else:
        raise ValueError(
            f"init takes a ReplayConfig or an int capacity, got {config_or_capacity!r}"
        )
    capacity = config.capacity
    storage = jax.tree.map(
        lambda x: jnp.zeros((capacity, *jnp.shape(x)), jnp.asarray(x).dtype), example_transition
    )
    return ReplayState(
        storage=storage,
        position=jnp.zeros((), jnp.int32),
        size=jnp.zeros((), jnp.int32),
        tree=sum_tree.init(capacity) if config.prioritized else None,
        max_priority=jnp.ones((), jnp.float32),
        alpha=jnp.asarray(config.alpha, jnp.float32),
        priority_eps=jnp.asarray(config.priority_eps, jnp.float32),
    )


def capacity_of(state: ReplayState) -> int:
    """N, the number of slots (static: read from the storage's leading axis)."""
    return jax.tree.leaves(state.storage)[0].shape[0]


def _check_transitions(storage: Any, transitions: Any) -> int:
    """Static shape/dtype check of a batch [E, ...] against the storage; returns E."""
    storage_leaves, storage_def = jax.tree_util.tree_flatten_with_path(storage)
    batch_leaves, batch_def = jax.tree.flatten(transitions)
    if batch_def != storage_def:
        raise ValueError(f"transitions have structure {batch_def}, the buffer stores {storage_def}")
    capacity = storage_leaves[0][1].shape[0]
    num_envs = None
    for (path, stored), given in zip(storage_leaves, batch_leaves, strict=True):
        name = jax.tree_util.keystr(path) or "transition"
        shape = jnp.shape(given)
        if len(shape) != stored.ndim or shape[1:] != stored.shape[1:]:
            raise ValueError(
                f"field {name}: expected shape [E, {', '.join(map(str, stored.shape[1:]))}]"
                f" (E transitions), got {list(shape)}"
            )
        if num_envs is None:
            num_envs = shape[0]
        elif shape[0] != num_envs:
            raise ValueError(f"field {name}: leading axis {shape[0]}, other fields have {num_envs}")
        if jnp.asarray(given).dtype != stored.dtype:
            raise ValueError(
                f"field {name}: dtype {jnp.asarray(given).dtype}, the buffer stores {stored.dtype}"
            )
    if not 1 <= num_envs <= capacity:
        raise ValueError(f"can add 1 to capacity={capacity} transitions at once, got {num_envs}")
    return num_envs


def add(state: ReplayState, transitions: Any) -> ReplayState:
    """Write E transitions (each leaf [E, ...]) at the ring position; E <= N, static.

    In prioritised mode the new items get the running max priority.
    """
    num_envs = _check_transitions(state.storage, transitions)
    capacity = capacity_of(state)
    slots = (state.position + jnp.arange(num_envs, dtype=jnp.int32)) % capacity
    # E <= N consecutive ring slots are distinct, so the writes are order-free.
    storage = jax.tree.map(
        lambda stored, new: stored.at[slots].set(new, unique_indices=True),
        state.storage,
        transitions,
    )
    tree = state.tree
    if tree is not None:
        tree = sum_tree.update(tree, slots, jnp.broadcast_to(state.max_priority, (num_envs,)))
    return state._replace(
        storage=storage,
        position=(state.position + num_envs) % capacity,
        size=jnp.minimum(state.size + num_envs, capacity),
        tree=tree,
    )


def sample(
    state: ReplayState, key: jax.Array, batch_size: int, beta: jax.Array | float
) -> tuple[Any, jax.Array, jax.Array]:
    """Draw B transitions: `(batch (leaves [B, ...]), indices [B] i32, weights [B] f32)`.

    Uniform mode: indices uniform over the written slots [0, size), weights 1.
    Prioritised mode: stratified by priority, weights (N P(j))**-beta / max over the
    batch, in (0, 1] with the max exactly 1 (`beta` [] f32 in [0, 1]).
    The buffer must hold at least one item; an empty one returns slot 0 (zeros) with
    weight 1.
    """
    if not _is_int(batch_size) or batch_size < 1:
        raise ValueError(f"batch_size must be an int >= 1, got {batch_size!r}")
    if state.tree is None:
        indices = jax.random.randint(
            key, (batch_size,), 0, jnp.maximum(state.size, 1), dtype=jnp.int32
        )
        weights = jnp.ones((batch_size,), jnp.float32)
    else:
        indices, _ = sum_tree.sample(state.tree, key, batch_size)
        # Leaf priorities, not P(j): the ratio is the same and cannot underflow to 0/0.
        priorities = sum_tree.get(state.tree, indices)
        smallest = jnp.min(priorities)
        ratio = jnp.where(
            priorities > 0, smallest / jnp.where(priorities > 0, priorities, 1.0), 1.0
        )
        weights = jnp.power(ratio, jnp.asarray(beta, jnp.float32))
    batch = jax.tree.map(
        lambda stored: stored.at[indices].get(mode="promise_in_bounds"), state.storage
    )
    return batch, indices, weights


def update_priorities(state: ReplayState, indices: jax.Array, td_errors: jax.Array) -> ReplayState:
    """Set priorities (|delta| + eps)**alpha for `indices` [B] i32 from `td_errors` [B].

    A non-finite TD error gets the current running max priority instead; indices
    outside the written slots [0, size) are ignored; for a duplicated index the last
    one wins. The running max grows with the priorities actually written. No-op in
    uniform mode.
    """
    if state.tree is None:
        return state
    indices = jnp.asarray(indices, jnp.int32)
    td_errors = jnp.asarray(td_errors, jnp.float32)
    if indices.ndim != 1 or td_errors.shape != indices.shape:
        raise ValueError(
            f"indices and td_errors must both be [B], got {indices.shape} and {td_errors.shape}"
        )
    priorities = jnp.power(jnp.abs(td_errors) + state.priority_eps, state.alpha)
    priorities = jnp.where(jnp.isfinite(priorities), priorities, state.max_priority)
    valid = (indices >= 0) & (indices < state.size)
    tree = sum_tree.update(state.tree, jnp.where(valid, indices, -1), priorities)
    written = jnp.where(valid, sum_tree.get(tree, indices), 0.0)  # the duplicates' winners
    return state._replace(tree=tree, max_priority=jnp.maximum(state.max_priority, written.max()))
