"""Geodesic references on the inflated free space: an 8-connected A*, distance fields, random pairs.

All run on the host (numpy, scipy) when a map or a pool is made; none moves the robot
(the robot's own action search is ``envs/lattice_search.py``).

- ``shortest_path_length``: A* over the nodes of a fine grid (default 0.2 m, so the
  1 m cell centres are nodes) that the robot disc fits on (the map inflated by the
  robot radius), 8-connected with no corner cutting, octile heuristic. It is the
  geometric reference of the path-length metric ("length relative to the shortest
  path"); it ignores the turning radius, and 8-connected paths overestimate the true
  shortest (any-angle) length by at most ~8 %.
- ``distance_field``: the geodesic distance from every node of a fine lattice
  (default 0.1 m) to the target over the same inflated free space, by Dijkstra
  (scipy), for the reward's potential (``envs/reward.py`` ``RewardConfig``); the grid
  env reads it at the robot's position by bilinear interpolation.
  ``scene_distance_field(s)`` is the same over an E1/E2 ``SceneLayout``.
- ``random_pairs``: the start/goal pairs of a grid map's random-pairs task, with their
  geodesic lengths read from those fields.
"""

from __future__ import annotations

import heapq
import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from envs import grid_geometry as geometry


def free_nodes(
    occupancy: np.ndarray, radius: float, resolution: float = 0.2
) -> tuple[np.ndarray, np.ndarray]:
    """Fine-grid nodes where the robot disc fits: ``([NY, NX] bool, [NX] x-centres)``.

    Node ``(a, b)`` sits at ``((a + ½) res, (b + ½) res)``; y-centres equal x-centres
    for square maps and are ``(b + ½) res`` in general.
    """
    height, width = occupancy.shape
    nx, ny = int(round(width / resolution)), int(round(height / resolution))
    xs = (np.arange(nx) + 0.5) * resolution
    ys = (np.arange(ny) + 0.5) * resolution
    gx, gy = np.meshgrid(xs, ys)
    points = jnp.asarray(np.stack([gx, gy], axis=-1), dtype=jnp.float32)
    blocked = np.asarray(geometry.disc_collides(jnp.asarray(occupancy, dtype=bool), points, radius))
    return ~blocked, xs


def shortest_path_length(
    occupancy: np.ndarray,
    start: np.ndarray,
    target: np.ndarray,
    *,
    radius: float,
    resolution: float = 0.2,
) -> float:
    """Length in metres of the shortest 8-connected path between the nodes nearest
    ``start [2]`` and ``target [2]`` on the inflated fine grid; ``inf`` if none.

    A diagonal move needs both orthogonal neighbours free (no corner cutting).
    """
    free, _ = free_nodes(occupancy, radius, resolution)
    ny, nx = free.shape

    def node(point) -> tuple[int, int]:
        return (int(point[1] // resolution), int(point[0] // resolution))

    source, goal = node(start), node(target)
    if not (free[source] and free[goal]):
        return math.inf
    diag = math.sqrt(2.0)

    def heuristic(b: int, a: int) -> float:
        # Octile distance: exact on an empty 8-connected grid, hence admissible.
        db, da = abs(b - goal[0]), abs(a - goal[1])
        return (max(da, db) + (diag - 1.0) * min(da, db)) * resolution

    best = np.full((ny, nx), np.inf)
    best[source] = 0.0
    heap = [(heuristic(*source), 0.0, source)]
    steps = [(db, da) for db in (-1, 0, 1) for da in (-1, 0, 1) if (db, da) != (0, 0)]
    while heap:
        _, cost, (b, a) = heapq.heappop(heap)
        if (b, a) == goal:
            return cost
        if cost > best[b, a]:
            continue
        for db, da in steps:
            nb, na = b + db, a + da
            if not (0 <= nb < ny and 0 <= na < nx) or not free[nb, na]:
                continue
            if db and da and not (free[b, na] and free[nb, a]):
                continue
            new_cost = cost + (diag if db and da else 1.0) * resolution
            if new_cost < best[nb, na]:
                best[nb, na] = new_cost
                heapq.heappush(heap, (new_cost + heuristic(nb, na), new_cost, (nb, na)))
    return math.inf


FIELD_RESOLUTION = 0.1  # metres between the nodes of the reward's distance field


def inflated_free(occupancy: np.ndarray, radius: float, resolution: float) -> np.ndarray:
    """``[NY, NX]`` bool: lattice nodes ``((a + ½) res, (b + ½) res)`` where the robot disc
    fits; numpy twin of ``grid_geometry.disc_collides`` (same rule: the four cells around the
    nearest grid vertex, touching is not a hit, outside the map is occupied)."""
    if not 0 < radius < 0.5:
        raise ValueError(f"radius must be in (0, 0.5) for a 1 m grid, got {radius}")
    height, width = occupancy.shape
    nx, ny = int(round(width / resolution)), int(round(height / resolution))
    x = ((np.arange(nx) + 0.5) * resolution)[None, :]
    y = ((np.arange(ny) + 0.5) * resolution)[:, None]
    padded = np.pad(
        np.asarray(occupancy, bool), 1, constant_values=True
    )  # cell (i, j) at [j+1, i+1]
    vi, vj = np.floor(x + 0.5), np.floor(y + 0.5)
    dx, dy = x - vi, y - vj
    vi, vj = vi.astype(np.int64), vj.astype(np.int64)
    r2 = radius * radius
    hit = np.zeros((ny, nx), bool)
    for ci, cj, gx, gy in (
        (vi - 1, vj - 1, np.maximum(dx, 0.0), np.maximum(dy, 0.0)),
        (vi, vj - 1, np.maximum(-dx, 0.0), np.maximum(dy, 0.0)),
        (vi - 1, vj, np.maximum(dx, 0.0), np.maximum(-dy, 0.0)),
        (vi, vj, np.maximum(-dx, 0.0), np.maximum(-dy, 0.0)),
    ):
        occupied = padded[np.clip(cj + 1, 0, height + 1), np.clip(ci + 1, 0, width + 1)]
        hit |= occupied & (gx * gx + gy * gy < r2)
    return ~hit


_NEIGHBOURS = tuple((db, da) for db in (-1, 0, 1) for da in (-1, 0, 1) if db or da)


def distance_field(
    occupancy: np.ndarray,
    target: np.ndarray,
    *,
    radius: float,
    resolution: float = FIELD_RESOLUTION,
) -> np.ndarray:
    """Geodesic distance in metres from every lattice node to ``target [2]``: ``[NY, NX]`` f32.

    The graph is ``shortest_path_length``'s on a finer lattice: free nodes
    (``inflated_free``), 8-connected, a diagonal step needing both orthogonal
    neighbours free. Free nodes within two spacings of the target start at their
    straight-line distance to it (so the field is exact near the target), then
    Dijkstra. Blocked nodes next to a free one get the free neighbour's value plus
    the step, so that an interpolation at any free position reads finite values;
    nodes the target cannot reach (inside obstacles, closed pockets) get the
    largest finite value.
    """
    return free_distance_field(inflated_free(occupancy, radius, resolution), target, resolution)


def scene_distance_field(
    layout, target: np.ndarray, *, radius: float, resolution: float = FIELD_RESOLUTION
) -> np.ndarray:
    """``distance_field`` of an E1/E2 ``SceneLayout`` (boxes and the arena's walls):
    the geodesic distance to ``target [2]`` over the lattice nodes where the robot
    disc of ``radius`` fits (``layout.clearance >= radius``), ``[NY, NX]`` f32 with
    nodes at ``((a + ½) res, (b + ½) res)``. The movers are not in it."""
    return scene_distance_fields(layout, np.asarray(target)[None], radius=radius,
                                 resolution=resolution)[0]  # fmt: skip


def scene_distance_fields(
    layout, targets: np.ndarray, *, radius: float, resolution: float = FIELD_RESOLUTION
) -> np.ndarray:
    """``scene_distance_field`` to each of ``targets [U, 2]``: ``[U, NY, NX]`` f32, the
    free lattice and its graph built once for all of them."""
    n = int(round(layout.arena_size / resolution))
    ticks = (np.arange(n) + 0.5) * resolution
    grid = np.stack(np.meshgrid(ticks, ticks, indexing="xy"), axis=-1)  # [NY, NX, 2]
    free = layout.clearance(grid) >= radius
    return free_distance_fields(free, targets, resolution)


def free_distance_field(free: np.ndarray, target: np.ndarray, resolution: float) -> np.ndarray:
    """The Dijkstra of ``distance_field`` over a given ``free [NY, NX]`` lattice mask."""
    return free_distance_fields(free, np.asarray(target)[None], resolution)[0]


def free_distance_fields(free: np.ndarray, targets: np.ndarray, resolution: float) -> np.ndarray:
    """``free_distance_field`` to each of ``targets [U, 2]``: ``[U, NY, NX]`` f32.

    One graph: the lattice's edges, and one virtual source node per target (indices
    ``count + u``, nothing leads into them) linked to that target's seed nodes; one
    Dijkstra from each source. A source reaches only its own seeds, so each field is
    the one a graph with that target alone gives."""
    targets = np.asarray(targets, dtype=float).reshape(-1, 2)
    ny, nx = free.shape
    count = ny * nx
    index = np.arange(count).reshape(ny, nx)
    rows, cols, weights = [], [], []
    for db, da in _NEIGHBOURS:
        b0, b1 = max(0, -db), ny - max(0, db)
        a0, a1 = max(0, -da), nx - max(0, da)
        here = free[b0:b1, a0:a1]
        there = free[b0 + db : b1 + db, a0 + da : a1 + da]
        step = here & there
        if db and da:
            step &= free[b0 + db : b1 + db, a0:a1] & free[b0:b1, a0 + da : a1 + da]
        # Free -> blocked edges fill the ring of blocked nodes (nothing leaves them).
        edge = step | (here & ~there)
        rows.append(index[b0:b1, a0:a1][edge])
        cols.append(index[b0 + db : b1 + db, a0 + da : a1 + da][edge])
        weights.append(np.full(int(edge.sum()), resolution * math.hypot(db, da)))
    xs = (np.arange(nx) + 0.5) * resolution
    ys = (np.arange(ny) + 0.5) * resolution
    for u, target in enumerate(targets):
        straight = np.hypot(xs[None, :] - float(target[0]), ys[:, None] - float(target[1]))
        seeds = free & (straight <= 2 * resolution + 1e-9)
        if not seeds.any():  # a target off the lattice's free nodes: its nearest free node
            masked = np.where(free, straight, np.inf)
            if not np.isfinite(masked).any():
                raise ValueError("distance_field: the map has no free node for the robot")
            seeds = masked == masked.min()
        # The target's virtual source node (index `count + u`) linked to its seeds.
        rows.append(np.full(int(seeds.sum()), count + u))
        cols.append(index[seeds])
        weights.append(np.maximum(straight[seeds], 1e-12))  # csgraph drops explicit zeros
    size = count + len(targets)
    graph = csr_matrix(
        (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
        shape=(size, size),
    )
    sources = count + np.arange(len(targets))
    dist = dijkstra(graph, directed=True, indices=sources)[:, :count].reshape(-1, ny, nx)
    finite = np.isfinite(dist)
    fields = np.empty(dist.shape, np.float32)
    for u in range(len(targets)):  # unreachable nodes: each field's own largest value
        cap = dist[u][finite[u]].max() if finite[u].any() else 0.0
        fields[u] = np.where(finite[u], dist[u], cap)
    return fields


def field_at(field: np.ndarray, xy: np.ndarray, resolution: float = FIELD_RESOLUTION):
    """``grid_geometry.field_lookup`` on the host: bilinear ``field [NY, NX]`` at
    ``xy [..., 2]``, ``[...]`` f32, by the f32 operations XLA runs for it outside a jit
    (which divides by the constant ``resolution`` as a multiplication by its f32
    reciprocal), so the values are the same to the bit."""
    field = np.asarray(field, np.float32)
    xy = np.asarray(xy, np.float32)
    ny, nx = field.shape
    scale = np.float32(1.0) / np.float32(resolution)
    u = xy[..., 0] * scale - np.float32(0.5)
    v = xy[..., 1] * scale - np.float32(0.5)
    a0 = np.clip(np.floor(u), 0, nx - 2).astype(np.int32)
    b0 = np.clip(np.floor(v), 0, ny - 2).astype(np.int32)
    fu = np.clip(u - a0.astype(np.float32), np.float32(0.0), np.float32(1.0))
    fv = np.clip(v - b0.astype(np.float32), np.float32(0.0), np.float32(1.0))
    one = np.float32(1.0)
    low = field[b0, a0] * (one - fu) + field[b0, a0 + 1] * fu
    high = field[b0 + 1, a0] * (one - fu) + field[b0 + 1, a0 + 1] * fu
    return (low * (one - fv) + high * fv).astype(np.float32)


class PairTable(NamedTuple):
    """Random start/goal pairs of a grid map (``random_pairs``); ``T`` targets, ``C`` starts.

    targets ``[T, 2]`` and starts ``[C, 2]``: cell centres (metres) where the robot disc
    fits, all in the free region of the map's own start; fields ``[T, NY, NX]``:
    ``distance_field`` of each target; shortest ``[T, C]``: the geodesic start-to-target
    length read from that field (metres); valid ``[T, C]``: the start is at least
    ``min_distance`` from the target along the free space; headings ``[T, C]``: the
    direction (radians) in which the field falls fastest from the start, i.e. along
    its shortest path (the best of 32 directions, probed 0.3 m away).
    """

    targets: np.ndarray
    starts: np.ndarray
    fields: np.ndarray
    shortest: np.ndarray
    valid: np.ndarray
    headings: np.ndarray


def random_pairs(
    occupancy: np.ndarray,
    start: np.ndarray,
    *,
    radius: float,
    num_targets: int,
    seed: int,
    min_distance: float,
    resolution: float = FIELD_RESOLUTION,
    targets: np.ndarray | None = None,
    fields: np.ndarray | None = None,
) -> PairTable:
    """Start/goal pairs for the random-pairs task of a grid map (``GridConfig.task``).

    Candidates are the centres of the free cells where the robot disc fits and that the
    free space connects to ``start [2]`` (4-connected components of ``inflated_free``,
    which is the connectivity of ``distance_field``'s graph); ``num_targets`` of them
    (all if fewer) are drawn with ``seed`` as targets. A pair is valid when its geodesic
    length is at least ``min_distance``. ``targets [T, 2]``, when given, replaces the
    drawn ones (the random-starts task: the map's own target), and ``fields [T, NY, NX]``
    their ``distance_field``s when the caller has them already. The lookups run on the
    host (``field_at``, the same f32 arithmetic as ``grid_geometry.field_lookup``), so a
    pool of maps costs no compilation per map. Raises ValueError when no pair is.
    """
    from scipy import ndimage

    occupancy = np.asarray(occupancy, bool)
    free = inflated_free(occupancy, radius, resolution)
    labels, _ = ndimage.label(free)

    def node(xy):
        a = np.clip(np.floor(np.asarray(xy)[..., 0] / resolution).astype(int), 0, free.shape[1] - 1)
        b = np.clip(np.floor(np.asarray(xy)[..., 1] / resolution).astype(int), 0, free.shape[0] - 1)
        return b, a

    region = labels[node(start)]
    if region == 0:
        raise ValueError("random_pairs: the map's start is not free for the robot disc")
    j, i = np.nonzero(~occupancy)
    centres = np.stack([i + 0.5, j + 0.5], axis=1).astype(np.float32)
    b, a = node(centres)
    starts = centres[free[b, a] & (labels[b, a] == region)]
    if targets is None:
        rng = np.random.default_rng(seed)
        pick = rng.choice(len(starts), size=min(num_targets, len(starts)), replace=False)
        targets = starts[np.sort(pick)]
    targets = np.asarray(targets, np.float32).reshape(-1, 2)
    if fields is None:
        fields = np.stack([distance_field(occupancy, t, radius=radius, resolution=resolution)
                           for t in targets])  # fmt: skip
    fields = np.asarray(fields, np.float32).reshape(len(targets), *free.shape)
    shortest = np.stack([field_at(f, starts, resolution) for f in fields])  # [T, C], bilinear
    valid = shortest >= min_distance
    if not valid.any():
        raise ValueError(f"random_pairs: no start is {min_distance} m from any target")
    angles = np.linspace(-np.pi, np.pi, 32, endpoint=False)
    probes = starts[:, None, :] + 0.3 * np.stack([np.cos(angles), np.sin(angles)], -1)  # [C, 32, 2]
    probes = probes.astype(np.float32)
    probed = np.stack([field_at(f, probes, resolution) for f in fields])  # [T, C, 32]
    headings = angles[np.argmin(probed, axis=-1)].astype(np.float32)
    return PairTable(targets, starts, fields.astype(np.float32), shortest, valid, headings)
