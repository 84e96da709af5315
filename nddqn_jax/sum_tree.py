"""Array-based SumTree: batched leaf updates and stratified proportional sampling.

The tree backs proportional prioritised replay (Schaul et al. 2016, paper eq. 13): a
leaf holds an item's priority and every internal node the sum of its children, so the
root is the total mass, and a descent from the root finds the leaf under any point of
the cumulative mass in O(log N).

Layout. The tree is K-ary with K = `ARITY` = 8: a binary tree needs three times as many
levels, and on CPU each level costs one dependent round of gathers (and, with XLA's
intra-op threading, a thread hand-off), so eight-way nodes halve the time of `sample`
plus `update` at 2**20 leaves. For capacity N the depth D is the smallest D with
K**D >= N. Everything lives in one flat float32 array `nodes`:
- level k (k = 0 is the root, k = D the leaves) occupies positions
  [level_start(k), level_start(k) + K**k), level_start(k) = (K - 1) + (K**k - 1) / (K - 1);
  the root is at position K - 1 and leaf i at `level_start(D) + i`;
- the children of the node at position q are the K consecutive positions starting at
  K * (q - K + 2), a multiple of K, so a family is one aligned K-element slice;
- positions [0, K - 1) are unused, and K - 1 padding slots follow the last leaf so that
  the last family can be read as a full slice even when K does not divide N.
Unused, padding and missing (past N) slots are never written and stay 0. The length
is level_start(D) + N + K - 1, from which N and D are recovered statically.

Guarantees.
- Consistency: `update` recomputes each ancestor of a touched leaf as the float32 sum
  of its current children, added left to right, never by adding deltas, so after any
  number of updates every node equals a tree rebuilt from the leaves, bit for bit, and
  the root stays within summation error of the exact leaf sum: no drift.
- Duplicates: when an index appears more than once in one `update` batch, its last
  occurrence wins. This is decided explicitly, not left to XLA's scatter order.
- Out of range: indices outside [0, N) are dropped (`update` ignores them, `get`
  returns 0); they never touch a node.
- Bad priorities: NaN, +-inf and negative priorities are stored as 0, so such a leaf is
  never sampled and the tree never holds a value that would poison the total. This is a
  safety net; callers (see `replay.py`) are expected not to pass them.
- Cost: `update` and `sample` do O(B K log_K N) work: one loop step per level, each
  with B slice gathers (and B scatters). Inside a `lax.scan` or with buffer donation
  nothing is O(N); a plain jitted call copies its non-donated input once, as any
  functional update of an array does.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

ARITY = 8  # K, children per internal node (see the module docstring)

# Up to this batch size duplicates are found by comparing all pairs, O(B^2) but a single
# cheap fused op; above it by one integer sort, O(B log B).
_PAIRWISE_DEDUP_MAX_BATCH = 128

# Keeps every node position, and K times it, well inside int32.
MAX_CAPACITY = 2**27


def level_start(level: int) -> int:
    """Position in `nodes` of the first node of depth `level` (root: level 0)."""
    return (ARITY - 1) + (ARITY**level - 1) // (ARITY - 1)


def _depth_for(capacity: int) -> int:
    depth = 0
    while ARITY**depth < capacity:
        depth += 1
    return depth


class SumTree(NamedTuple):
    """Priorities and their partial sums in one K-ary heap array.

    nodes: [level_start(D) + N + K - 1] f32, with N the capacity (module docstring).
    """

    nodes: jax.Array

    @property
    def depth(self) -> int:
        """D, the number of edges from the root to a leaf (static)."""
        length = self.nodes.shape[-1]
        depth = 0
        while True:
            capacity = length - (ARITY - 1) - level_start(depth)
            if capacity < 1:
                raise ValueError(f"{length} is not the length of a SumTree's nodes")
            if _depth_for(capacity) == depth:
                return depth
            depth += 1

    @property
    def first_leaf(self) -> int:
        """Position of leaf 0 in `nodes` (static)."""
        return level_start(self.depth)

    @property
    def capacity(self) -> int:
        """N, the number of leaves (static)."""
        return self.nodes.shape[-1] - (ARITY - 1) - self.first_leaf


def init(capacity: int) -> SumTree:
    """An empty tree (all priorities 0) with `capacity` leaves."""
    if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 1:
        raise ValueError(f"capacity must be an int >= 1, got {capacity!r}")
    if capacity > MAX_CAPACITY:
        raise ValueError(f"capacity must be <= {MAX_CAPACITY}, got {capacity}")
    length = level_start(_depth_for(capacity)) + capacity + ARITY - 1
    return SumTree(nodes=jnp.zeros((length,), jnp.float32))


def total(tree: SumTree) -> jax.Array:
    """The sum of all priorities, [] f32 (the root); [S] for S stacked trees."""
    return tree.nodes[..., ARITY - 1]


def get(tree: SumTree, indices: jax.Array) -> jax.Array:
    """Priorities of `indices` [B] i32 -> [B] f32; 0 for indices outside [0, N)."""
    indices = jnp.asarray(indices, jnp.int32)
    valid = (indices >= 0) & (indices < tree.capacity)
    position = tree.first_leaf + jnp.where(valid, indices, 0)
    values = tree.nodes.at[position].get(mode="promise_in_bounds", wrap_negative_indices=False)
    return jnp.where(valid, values, 0.0)


def _first_child(position: jax.Array) -> jax.Array:
    return ARITY * (position - (ARITY - 2))


def _parent(position: jax.Array) -> jax.Array:
    return (position + ARITY * (ARITY - 2)) // ARITY


def _children(nodes: jax.Array, first_child: jax.Array) -> list[jax.Array]:
    """The K children starting at `first_child` [B] i32 -> K arrays [B] f32, left to right.

    One gather of K-element slices (a family is contiguous and aligned) rather than K
    element gathers: one memory round trip per level and much faster on CPU.
    """
    families = jax.vmap(lambda start: jax.lax.dynamic_slice(nodes, (start,), (ARITY,)))(first_child)
    return [families[:, j] for j in range(ARITY)]


def _last_occurrence(indices: jax.Array, capacity: int) -> jax.Array:
    """[B] bool: True where no later batch entry has the same index.

    `indices` [B] i32 must already lie in [0, capacity] (invalid ones mapped to capacity).
    """
    batch = indices.shape[0]
    position = jnp.arange(batch, dtype=jnp.int32)
    if batch <= _PAIRWISE_DEDUP_MAX_BATCH:
        same = indices[:, None] == indices[None, :]
        last = jnp.max(jnp.where(same, position[None, :], -1), axis=1)
        return last == position
    if (capacity + 1) * batch < 2**31:
        # Sorting the single int32 key index * B + position groups equal indices in
        # batch order, and a one-key sort is several times faster than an argsort.
        keys = jnp.sort(indices * batch + position)
        sorted_indices = keys // batch
        order = keys % batch
    else:
        order = jnp.argsort(indices, stable=True)  # the key would overflow int32
        sorted_indices = indices[order]
    last_in_run = jnp.concatenate([sorted_indices[1:] != sorted_indices[:-1], jnp.ones(1, bool)])
    return jnp.zeros(batch, bool).at[order].set(last_in_run, unique_indices=True)


def update(tree: SumTree, indices: jax.Array, priorities: jax.Array) -> SumTree:
    """Set leaves `indices` [B] i32 to `priorities` [B] f32 and refresh their ancestors.

    The last occurrence of a duplicated index wins; indices outside [0, N) are dropped;
    non-finite or negative priorities are stored as 0 (see the module docstring).
    """
    indices = jnp.asarray(indices, jnp.int32)
    priorities = jnp.asarray(priorities, jnp.float32)
    if indices.ndim != 1 or priorities.shape != indices.shape:
        raise ValueError(
            f"indices and priorities must both be [B], got {indices.shape} and {priorities.shape}"
        )
    capacity, first_leaf, batch = tree.capacity, tree.first_leaf, indices.shape[0]
    priorities = jnp.where(jnp.isfinite(priorities) & (priorities > 0), priorities, 0.0)
    valid = (indices >= 0) & (indices < capacity)

    # Only the winning write of each leaf lands. Losers and invalid entries get distinct
    # positions past the end, which the scatter drops, so its indices are truly unique.
    winner = valid & _last_occurrence(jnp.where(valid, indices, capacity), capacity)
    beyond_end = tree.nodes.shape[-1] + jnp.arange(batch, dtype=jnp.int32)
    target = jnp.where(winner, first_leaf + indices, beyond_end)
    nodes = tree.nodes.at[target].set(
        priorities, mode="drop", unique_indices=True, wrap_negative_indices=False
    )

    # Recompute ancestors level by level from their children. Invalid entries walk up
    # from leaf 0 instead: recomputing an untouched node from its children rewrites the
    # value it already has, so they need no mask. Entries that share a parent all write
    # the same freshly computed sum, so the scatter order does not matter there.
    def refresh_parents(_, carry):
        nodes, position = carry
        position = _parent(position)
        children = _children(nodes, _first_child(position))
        family_sum = children[0]
        for child in children[1:]:
            family_sum = family_sum + child  # left to right, the order `sample` uses
        nodes = nodes.at[position].set(family_sum, mode="clip", wrap_negative_indices=False)
        return nodes, position

    position = first_leaf + jnp.where(valid, indices, 0)
    # A loop, not an unrolled Python for: XLA fuses unrolled levels into each other and
    # recomputes the chain of positions level after level, which is slower.
    nodes, _ = jax.lax.fori_loop(0, tree.depth, refresh_parents, (nodes, position))
    return SumTree(nodes=nodes)


def sample(tree: SumTree, key: jax.Array, batch_size: int) -> tuple[jax.Array, jax.Array]:
    """Stratified proportional sampling: one uniform draw in each of B equal mass strata.

    Returns `(indices [B] i32, probabilities [B] f32)`, probability = leaf / total.
    Never returns a zero-priority or out-of-range leaf while the total is positive; on
    an empty tree (total 0) it returns index 0 with probability 0. Indices come out in
    non-decreasing order (stratum by stratum).
    """
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ValueError(f"batch_size must be an int >= 1, got {batch_size!r}")
    nodes = tree.nodes
    mass = total(tree)
    strata = jnp.arange(batch_size, dtype=jnp.float32)
    offsets = jax.random.uniform(key, (batch_size,), jnp.float32)
    # Rounding can lift the top of the last stratum to the total; keep it below.
    target = jnp.minimum((strata + offsets) * (mass / batch_size), jnp.nextafter(mass, 0.0))

    def descend(_, carry):
        position, target, _ = carry
        first_child = _first_child(position)
        children = _children(nodes, first_child)
        # Inclusive prefix sums s_j, added left to right. The child to enter is the
        # first j with target < s_j; it always has mass, since s_j > s_(j-1) needs
        # c_j > 0. If rounding put the target at or past the whole family (stratum
        # edges, the top of the last stratum), enter the last child with mass instead.
        # So the current node always has mass, and the descent never enters a
        # zero-mass or missing node, down to the leaf.
        prefix = children[0]
        num_below = jnp.zeros(target.shape, jnp.int32)
        last_with_mass = jnp.zeros(target.shape, jnp.int32)
        for j, child in enumerate(children):
            if j:
                prefix = prefix + child
            num_below = num_below + (prefix <= target).astype(jnp.int32)
            last_with_mass = jnp.where(child > 0, j, last_with_mass)
        chosen = jnp.where(num_below < ARITY, num_below, last_with_mass)
        # Mass to the left of the chosen child: the same left-to-right sum, so it
        # equals s_(chosen - 1) exactly (adding 0.0 changes nothing).
        left_mass = jnp.zeros(target.shape, jnp.float32)
        chosen_mass = children[0]
        for j, child in enumerate(children):
            if j < ARITY - 1:
                left_mass = left_mass + jnp.where(j < chosen, child, 0.0)
            chosen_mass = jnp.where(j == chosen, child, chosen_mass)
        return first_child + chosen, target - left_mass, chosen_mass

    root = jnp.full((batch_size,), ARITY - 1, jnp.int32)
    # The chosen node's mass rides along, so the leaf needs no extra gather at the end.
    position, _, leaf = jax.lax.fori_loop(
        0, tree.depth, descend, (root, target, jnp.broadcast_to(mass, (batch_size,)))
    )
    probabilities = jnp.where(mass > 0, leaf / jnp.where(mass > 0, mass, 1.0), 0.0)
    return position - tree.first_leaf, probabilities
