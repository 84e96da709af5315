"""The robot's own lattice search: fewest actions to the target, on grid maps and E1/E2 layouts.

Runs on the host (numpy + a jitted batch of robot steps) when a layout is made; its
result is stored with the layout (``envs/maps``, ``envs/map_files.py``) and, with the
A* length of ``envs/planning.py``, certifies it solvable.

- ``lattice_search``: breadth-first search over the robot's action set from the
  start pose. Every expansion is a real ``robot.robot_step`` on the map (same arc,
  sub-step collision check and along-the-segment goal test as the env), so a plan it
  returns is feasible by construction; poses are de-duplicated on an
  ``(x, y, θ)`` lattice (a "hybrid-state" search: the lattice only prunes, the poses
  stay exact; per bin and depth the pose nearest the target is kept). Its step
  count is therefore an upper bound on the true fewest steps, tight up to the
  pruning; a layout with no plan found is rejected. It also returns the plan's
  length as the env's path metric counts it (``envs/drivable_length.py`` refines
  that into the robot's own shortest drivable length).
- ``layout_lattice_search``: ``lattice_search`` on an E1/E2 ``SceneLayout`` (boxes and
  walls instead of cells), and ``layout_tour_plan``, the tour leg by leg, e.g. to
  script it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from envs import grid_geometry as geometry
from envs import robot as rb
from envs.reward import RewardConfig


class SearchResult(NamedTuple):
    """``fewest_steps``: None if no plan; ``actions``: the plan; ``expanded``: poses
    expanded; ``length``: metres the plan drives as the env's path metric counts them
    (the sum of each step's travelled arc), None if no plan."""

    fewest_steps: int | None
    actions: tuple[int, ...]
    expanded: int
    length: float | None = None


def _bare_state(robot: rb.RobotConfig, pose: jax.Array) -> rb.RobotState:
    past = robot.past_frames  # the ranges do not move the robot: any frames do
    return rb.RobotState(
        pose=pose,
        velocity=jnp.zeros((2,), jnp.float32),
        distance=jnp.zeros((), jnp.float32),
        safe=jnp.ones((), bool),
        metrics=rb.PathMetrics.zeros(),
        frames=jnp.zeros((past, robot.num_sensors), jnp.float32) if past else None,
    )


@functools.lru_cache(maxsize=16)
def _expand_fn(robot: rb.RobotConfig):
    """Jitted ``(occ [H, W], poses [N, 3], target [2]) -> (poses [N, A, 3], collided [N, A],
    reached [N, A], travelled [N, A])``, travelled in metres as the env's path metric."""
    reward = RewardConfig.paper()
    actions = jnp.arange(robot.num_actions, dtype=jnp.int32)

    def one(occupancy, pose, action, target):
        out = rb.robot_step(
            robot,
            reward,
            _bare_state(robot, pose),
            action,
            target,
            jax.random.key(0),
            lambda p: geometry.pose_ranges(occupancy, robot, p),
            lambda ps: geometry.disc_collides(occupancy, ps[:, :2], robot.radius),
        )
        return out.state.pose, out.collided, out.reached, out.state.metrics.path_length

    per_action = jax.vmap(one, in_axes=(None, None, 0, None))
    per_pose = jax.vmap(per_action, in_axes=(None, 0, None, None))
    return jax.jit(lambda occ, poses, target: per_pose(occ, poses, actions, target))


def lattice_search(
    occupancy: np.ndarray,
    start: np.ndarray,
    target: np.ndarray,
    robot: rb.RobotConfig,
    *,
    cell: float = 0.25,
    num_headings: int = 24,
    max_steps: int | None = None,
    shortest_last: bool = False,
    max_expanded: int | None = None,
) -> SearchResult:
    """Fewest actions from ``start`` until the target is reached, by breadth-first search.

    Args:
      occupancy: ``[H, W]`` bool.
      start: ``[3]`` start pose; target: ``[2]`` target centre.
      robot: the robot (noise is ignored: the search sees true geometry).
      cell, num_headings: lattice used to merge poses (metres, headings per turn).
      max_steps: depth limit (default ``robot.episode_step_limit``).
      shortest_last: among the plans that reach the target at the fewest steps found,
        return the one with the shortest ``length`` (the default keeps the first
        found, the certificate's choice stored in the committed layouts).
      max_expanded: ValueError once the search has expanded more poses (None: no cap).
    Returns:
      ``SearchResult``; replaying ``actions`` from ``start`` in the env reaches the
      target on the last action (a collision later in that same action does not
      count, as in the env), every earlier action collision-free.
    """
    if robot.range_noise_std:
        robot = dataclasses.replace(robot, range_noise_std=0.0)
    expand = _expand_fn(robot)
    occ = jnp.asarray(occupancy, dtype=bool)
    target_j = jnp.asarray(np.asarray(target, dtype=np.float32))
    height, width = occupancy.shape
    return _breadth_first(
        lambda batch: expand(occ, batch, target_j),
        (float(width), float(height)),
        start,
        target,
        robot.episode_step_limit if max_steps is None else max_steps,
        cell,
        num_headings,
        shortest_last=shortest_last,
        max_expanded=max_expanded,
    )


_CHUNK = 256  # poses per call of a search's jitted expansion


def _expand_all(expand, frontier: np.ndarray) -> tuple[np.ndarray, ...]:
    """``expand`` over every pose of ``frontier [N, 3]``, in fixed-size chunks (one
    shape, so ``expand`` compiles once per search set-up): its four ``[N, A, ...]``."""
    count = frontier.shape[0]
    padded = -(-count // _CHUNK) * _CHUNK
    batch = np.zeros((padded, 3), np.float32)
    batch[:count] = frontier
    chunks = [expand(batch[i : i + _CHUNK]) for i in range(0, padded, _CHUNK)]
    return tuple(np.concatenate([np.asarray(c[j]) for c in chunks])[:count] for j in range(4))


def _backtrack(parents, moves, parent: int, action: int) -> tuple[int, ...]:
    """The plan ending with ``action`` from frontier pose ``parent`` of the last depth."""
    plan = [int(action)]
    for back in range(len(parents) - 1, -1, -1):
        plan.append(int(moves[back][parent]))
        parent = parents[back][parent]
    return tuple(reversed(plan))


def _breadth_first(
    expand,
    extent,
    start,
    target,
    max_steps: int,
    cell: float,
    num_headings: int,
    *,
    shortest_last: bool = False,
    max_expanded: int | None = None,
) -> SearchResult:
    """The search of ``lattice_search`` for any ``expand(poses [N, 3]) -> (poses [N, A, 3],
    collided [N, A], reached [N, A], travelled [N, A])`` over the rectangle
    ``[0, extent[0]] x [0, extent[1]]``."""
    target = np.asarray(target, dtype=np.float32)
    nx, ny = int(math.ceil(extent[0] / cell)), int(math.ceil(extent[1] / cell))
    visited = np.zeros(nx * ny * num_headings, dtype=bool)

    def bins(poses: np.ndarray) -> np.ndarray:
        bx = np.clip((poses[:, 0] / cell).astype(np.int64), 0, nx - 1)
        by = np.clip((poses[:, 1] / cell).astype(np.int64), 0, ny - 1)
        frac = ((poses[:, 2] + math.pi) / (2 * math.pi)) % 1.0
        bt = np.minimum((frac * num_headings).astype(np.int64), num_headings - 1)
        return (bx * ny + by) * num_headings + bt

    frontier = np.asarray(start, dtype=np.float32)[None, :]
    driven = np.zeros(1)  # metres from the start to each frontier pose, in float64
    visited[bins(frontier)] = True
    # Per depth: index of each frontier pose's parent in the previous frontier, and action.
    parents: list[np.ndarray] = []
    moves: list[np.ndarray] = []
    expanded = 0
    for depth in range(1, max_steps + 1):
        poses, collided, reached, travelled = _expand_all(expand, frontier)
        expanded += frontier.shape[0]
        if max_expanded is not None and expanded > max_expanded:
            raise ValueError(
                f"the lattice search expanded {expanded} poses (more than max_expanded = "
                f"{max_expanded}) by depth {depth} on a {cell:g} m x {num_headings}-heading lattice"
            )
        total = driven[:, None] + travelled.astype(np.float64)  # [N, A]
        if reached.any():
            hits = np.argwhere(reached)  # row-major: the first found comes first
            pick = int(np.argmin(total[reached])) if shortest_last else 0
            parent, action = hits[pick]
            length = float(total[parent, action])
            return SearchResult(depth, _backtrack(parents, moves, parent, action), expanded, length)
        parent_idx, action_idx = np.nonzero(~collided)
        candidates = poses[parent_idx, action_idx]
        # Each lattice bin keeps its candidate nearest the target (not an arbitrary
        # one), so the pruning rarely discards the pose a short plan goes through.
        order = np.argsort(np.linalg.norm(candidates[:, :2] - target, axis=1), kind="stable")
        parent_idx, action_idx, candidates = parent_idx[order], action_idx[order], candidates[order]
        keys, first = np.unique(bins(candidates), return_index=True)
        fresh = ~visited[keys]
        keys, first = keys[fresh], first[fresh]
        if keys.size == 0:
            break
        visited[keys] = True
        frontier = candidates[first]
        driven = total[parent_idx[first], action_idx[first]]
        parents.append(parent_idx[first])
        moves.append(action_idx[first])
    return SearchResult(None, (), expanded)


# ---------------------------------------------------------------------------
# E1/E2 layouts (boxes and walls)
# ---------------------------------------------------------------------------


def _layout_clearance(boxes: jax.Array, arena_size: float, xy: jax.Array) -> jax.Array:
    """``layouts.SceneLayout.clearance`` in JAX: ``xy [..., 2]`` -> ``[...]`` metres."""
    x, y = xy[..., 0], xy[..., 1]
    wall = jnp.minimum(jnp.minimum(x, arena_size - x), jnp.minimum(y, arena_size - y))
    if boxes.shape[0] == 0:
        return wall
    dx = jnp.maximum(jnp.abs(x[..., None] - boxes[:, 0]) - boxes[:, 2] / 2, 0.0)
    dy = jnp.maximum(jnp.abs(y[..., None] - boxes[:, 1]) - boxes[:, 3] / 2, 0.0)
    return jnp.minimum(wall, jnp.min(jnp.hypot(dx, dy), axis=-1))


@functools.lru_cache(maxsize=8)
def _layout_expand_fn(robot: rb.RobotConfig, boxes: tuple, arena_size: float, margin: float):
    """Jitted ``(poses [N, 3], target [2]) -> (poses, collided, reached, travelled)`` on a layout.

    A pose collides when the robot disc comes within ``margin`` of a box or wall (a
    margin > 0 keeps the plan valid under the scenes' own, 3-D, collision test).
    """
    reward = RewardConfig.paper()
    actions = jnp.arange(robot.num_actions, dtype=jnp.int32)
    box_array = jnp.asarray(np.asarray(boxes, np.float32).reshape(-1, 4))
    reach = robot.radius + margin

    def collides(poses):
        return _layout_clearance(box_array, arena_size, poses[:, :2]) < reach

    def one(pose, action, target):
        out = rb.robot_step(
            robot,
            reward,
            _bare_state(robot, pose),
            action,
            target,
            jax.random.key(0),
            lambda p: jnp.full((robot.num_sensors,), robot.max_range, jnp.float32),
            collides,
        )
        return out.state.pose, out.collided, out.reached, out.state.metrics.path_length

    per_action = jax.vmap(one, in_axes=(None, 0, None))
    per_pose = jax.vmap(per_action, in_axes=(0, None, None))
    return jax.jit(lambda poses, target: per_pose(poses, actions, target))


def layout_lattice_search(
    layout,
    start: np.ndarray,
    target: np.ndarray,
    robot: rb.RobotConfig,
    *,
    margin: float = 0.05,
    cell: float = 0.25,
    num_headings: int = 24,
    max_steps: int | None = None,
) -> tuple[SearchResult, np.ndarray]:
    """``lattice_search`` on an E1/E2 ``envs.layouts.SceneLayout`` (static boxes and walls).

    Returns the ``SearchResult`` and the ``[3]`` pose the plan ends at (where the
    next leg of a tour starts); ``margin``: see ``_layout_expand_fn``.
    """
    if robot.range_noise_std:
        robot = dataclasses.replace(robot, range_noise_std=0.0)
    expand = _layout_expand_fn(robot, tuple(layout.boxes), float(layout.arena_size), margin)
    target_j = jnp.asarray(np.asarray(target, dtype=np.float32))
    result = _breadth_first(
        lambda batch: expand(batch, target_j),
        (float(layout.arena_size), float(layout.arena_size)),
        start,
        target,
        robot.episode_step_limit if max_steps is None else max_steps,
        cell,
        num_headings,
    )
    pose = np.asarray(start, np.float32)
    for action in result.actions:
        poses = expand(pose[None], target_j)[0]
        pose = np.asarray(poses)[0, action]
    return result, pose


def layout_tour_plan(layout, robot: rb.RobotConfig, *, margin: float = 0.05) -> tuple[int, ...]:
    """Actions that drive the tour ``S -> P1 -> ... -> P6 -> S`` of ``layout``, leg by
    leg (each leg a ``layout_lattice_search`` from where the last one ended); movers
    are ignored. ValueError if a leg has no plan."""
    pose = np.asarray([*layout.start, layout.start_heading], np.float32)
    plan: list[int] = []
    for k, point in enumerate(layout.tour):
        result, pose = layout_lattice_search(layout, pose, np.asarray(point), robot, margin=margin)
        if result.fewest_steps is None:
            raise ValueError(f"no plan for leg {k + 1} of the {layout.name} tour")
        plan.extend(result.actions)
    return tuple(plan)
