"""Cell geometry of the occupancy-grid maps (pure functions, no maps, no planners).

Conventions: 1 m square cells, ``occupancy[j, i]`` is the cell spanning
``[i, i+1] × [j, j+1]`` (row 0 at y = 0, origin at the lower-left corner); an
``H × W`` map includes its border walls, so the robot moves in the ``(H-2) × (W-2)``
interior. The robot starts at the centre of the lower-left interior cell ``(1, 1)``,
heading at the target, the centre of the upper-right interior cell ``(W-2, H-2)``.

Ranges come from an exact ray-cell traversal (Amanatides & Woo, 1987): the ray visits
the cells it crosses in order, so the range is the exact distance to the first
occupied cell's boundary, with a fixed, small number of steps (no ray marching).
Collisions test the robot disc (radius < 0.5 m) against the four cells around the
grid vertex nearest its centre, the only ones it can overlap. Outside the map counts
as occupied. ``field_lookup`` reads a distance field (``envs/planning.py``) by
bilinear interpolation.

The bottom of the grid modules' imports: ``grid_geometry <- planning, lattice_search <-
maps, map_files <- grid`` (the env).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from envs import robot as rb

# ---------------------------------------------------------------------------
# Cell geometry (pure functions)
# ---------------------------------------------------------------------------


def _as_layouts(occupancy: jax.Array) -> jax.Array:
    """``[H, W]`` or ``[M, H, W]`` -> ``[M, H, W]``."""
    occupancy = jnp.asarray(occupancy)
    return occupancy[None] if occupancy.ndim == 2 else occupancy


def _cell_lookup(layouts: jax.Array, map_index: jax.Array | int):
    """``occupied(i, j)`` for cells of layout ``map_index``; outside the map is occupied.

    One gather from the layouts padded with a ring of occupied cells: clipping an
    index into the ring replaces a bounds test.
    """
    _, height, width = layouts.shape
    flat = jnp.pad(layouts, ((0, 0), (1, 1), (1, 1)), constant_values=True).reshape(-1)
    base = map_index * ((height + 2) * (width + 2))

    def occupied(i: jax.Array, j: jax.Array) -> jax.Array:
        row = jnp.clip(j, -1, height) + 1
        col = jnp.clip(i, -1, width) + 1
        return flat[base + row * (width + 2) + col]

    return occupied


def ray_ranges(
    occupancy: jax.Array,
    origin: jax.Array,
    angles: jax.Array,
    max_range: float,
    map_index: jax.Array | int = 0,
) -> jax.Array:
    """Distance along each ray to the first occupied cell, capped at ``max_range``.

    Amanatides-Woo traversal: ``t_max_*`` is the ray parameter (= distance, the
    direction is a unit vector) where the ray next crosses a vertical / horizontal
    cell boundary; each step moves to whichever comes first. A ray of length ``L``
    crosses at most ``floor(L |cos|) + floor(L |sin|) + 2`` boundaries, so
    ``floor(L √2) + 3`` cell visits always suffice; the loop is unrolled.

    Args:
      occupancy: ``[H, W]`` or ``[M, H, W]`` bool.
      origin: ``[2]`` f32 ray start ``(x, y)`` in metres.
      angles: ``[S]`` f32 world angles of the rays.
      max_range: Python float cap.
      map_index: ``[]`` i32 layout index when ``occupancy`` is ``[M, H, W]``.
    Returns:
      ``[S]`` f32 ranges in metres (0 if ``origin`` is inside an occupied cell).
    """
    occupied_fn = _cell_lookup(_as_layouts(occupancy), map_index)
    x, y = origin[0], origin[1]
    dx, dy = jnp.cos(angles), jnp.sin(angles)
    i = jnp.floor(x).astype(jnp.int32) + jnp.zeros_like(angles, dtype=jnp.int32)
    j = jnp.floor(y).astype(jnp.int32) + jnp.zeros_like(angles, dtype=jnp.int32)
    step_i = jnp.where(dx > 0, 1, -1).astype(jnp.int32)
    step_j = jnp.where(dy > 0, 1, -1).astype(jnp.int32)
    big = jnp.float32(1e30)
    # An axis-parallel ray never crosses the other family of boundaries.
    flat_x = jnp.abs(dx) < 1e-12
    flat_y = jnp.abs(dy) < 1e-12
    delta_x = jnp.where(flat_x, big, 1.0 / jnp.where(flat_x, 1.0, jnp.abs(dx)))
    delta_y = jnp.where(flat_y, big, 1.0 / jnp.where(flat_y, 1.0, jnp.abs(dy)))
    frac_x = jnp.where(dx > 0, jnp.floor(x) + 1.0 - x, x - jnp.floor(x))
    frac_y = jnp.where(dy > 0, jnp.floor(y) + 1.0 - y, y - jnp.floor(y))
    t_max_x = jnp.where(flat_x, big, frac_x * delta_x)
    t_max_y = jnp.where(flat_y, big, frac_y * delta_y)
    t_entry = jnp.zeros_like(angles)
    hit = jnp.full_like(angles, max_range)
    found = jnp.zeros(angles.shape, dtype=bool)
    for _ in range(int(math.floor(max_range * math.sqrt(2.0))) + 3):
        occupied = occupied_fn(i, j)
        hit = jnp.where(occupied & ~found, t_entry, hit)
        found = found | occupied
        go_x = t_max_x < t_max_y
        t_entry = jnp.where(go_x, t_max_x, t_max_y)
        i = jnp.where(go_x, i + step_i, i)
        j = jnp.where(go_x, j, j + step_j)
        t_max_x = jnp.where(go_x, t_max_x + delta_x, t_max_x)
        t_max_y = jnp.where(go_x, t_max_y, t_max_y + delta_y)
    return jnp.minimum(hit, max_range)


def vertex_codes(occupancy: jax.Array) -> jax.Array:
    """``[M, H+1, W+1]`` u8: for each grid vertex, a 4-bit code of the cells around it.

    Bit 0: cell ``(i-1, j-1)`` (below-left), bit 1: ``(i, j-1)``, bit 2: ``(i-1, j)``,
    bit 3: ``(i, j)``; outside the map counts as occupied. A disc of radius < 0.5 can
    only overlap the four cells around the vertex nearest its centre, so one lookup
    per pose replaces four.
    """
    layouts = _as_layouts(occupancy)
    padded = jnp.pad(layouts, ((0, 0), (1, 1), (1, 1)), constant_values=True).astype(jnp.uint8)
    return (
        padded[:, :-1, :-1]
        | (padded[:, :-1, 1:] << 1)
        | (padded[:, 1:, :-1] << 2)
        | (padded[:, 1:, 1:] << 3)
    )


def disc_collides_codes(
    codes: jax.Array, xy: jax.Array, radius: float, map_index: jax.Array | int = 0
) -> jax.Array:
    """``disc_collides`` from precomputed ``vertex_codes [M, H+1, W+1]``; radius < 0.5."""
    if not 0 < radius < 0.5:
        raise ValueError(f"radius must be in (0, 0.5) for a 1 m grid, got {radius}")
    _, rows, cols = codes.shape
    x, y = xy[..., 0], xy[..., 1]
    vi = jnp.floor(x + 0.5)
    vj = jnp.floor(y + 0.5)
    code = codes[
        map_index,
        jnp.clip(vj.astype(jnp.int32), 0, rows - 1),
        jnp.clip(vi.astype(jnp.int32), 0, cols - 1),
    ]
    # Far outside the map the clipped vertex is a corner of occupied padding; treat
    # any centre beyond the outer edge as colliding.
    outside = (x < 0) | (y < 0) | (x > cols - 1) | (y > rows - 1)
    dx, dy = x - vi, y - vj  # in [-0.5, 0.5)
    # Gap from the centre to the left/right column and lower/upper row of cells.
    gap_left, gap_right = jnp.maximum(dx, 0.0), jnp.maximum(-dx, 0.0)
    gap_low, gap_up = jnp.maximum(dy, 0.0), jnp.maximum(-dy, 0.0)
    r2 = radius * radius
    hit = outside
    for bit, gx, gy in (
        (0, gap_left, gap_low),
        (1, gap_right, gap_low),
        (2, gap_left, gap_up),
        (3, gap_right, gap_up),
    ):
        occupied = (code >> bit) & 1
        hit = hit | ((occupied == 1) & (gx * gx + gy * gy < r2))
    return hit


def disc_collides(
    occupancy: jax.Array, xy: jax.Array, radius: float, map_index: jax.Array | int = 0
) -> jax.Array:
    """Whether a disc of ``radius`` (< 0.5 m) at each ``xy`` overlaps an occupied cell.

    The disc can only overlap the four cells around the grid vertex nearest its
    centre; for each occupied one, the closest point of the cell square to the centre
    decides (touching is not a hit).

    Args:
      occupancy: ``[H, W]`` or ``[M, H, W]`` bool.
      xy: ``[..., 2]`` f32 centres; radius: Python float metres.
      map_index: ``[]`` i32 layout index.
    Returns:
      ``[...]`` bool.
    """
    return disc_collides_codes(vertex_codes(occupancy), xy, radius, map_index)


def pose_ranges(
    occupancy: jax.Array, config: rb.RobotConfig, pose: jax.Array, map_index: jax.Array | int = 0
) -> jax.Array:
    """The robot's ``S`` true ranges at ``pose [3]``: ``[S]`` f32 metres."""
    return ray_ranges(
        occupancy, pose[:2], rb.sensor_world_angles(config, pose), config.max_range, map_index
    )


def field_lookup(
    fields: jax.Array, xy: jax.Array, resolution: float, map_index: jax.Array | int = 0
) -> jax.Array:
    """Bilinear interpolation of a distance field at ``xy [..., 2]``: ``[...]`` f32.

    ``fields``: ``[NY, NX]`` or ``[M, NY, NX]`` (layout ``map_index``), nodes at
    ``((a + ½) res, (b + ½) res)``; positions beyond the outer nodes read the edge.
    Four gathers, so it is cheap inside a jitted step.
    """
    fields = fields[None] if fields.ndim == 2 else fields
    _, ny, nx = fields.shape
    u = xy[..., 0] / resolution - 0.5
    v = xy[..., 1] / resolution - 0.5
    a0 = jnp.clip(jnp.floor(u), 0, nx - 2).astype(jnp.int32)
    b0 = jnp.clip(jnp.floor(v), 0, ny - 2).astype(jnp.int32)
    fu = jnp.clip(u - a0.astype(u.dtype), 0.0, 1.0)
    fv = jnp.clip(v - b0.astype(v.dtype), 0.0, 1.0)
    at = lambda b, a: fields[map_index, b, a]
    low = at(b0, a0) * (1 - fu) + at(b0, a0 + 1) * fu
    high = at(b0 + 1, a0) * (1 - fu) + at(b0 + 1, a0 + 1) * fu
    return (low * (1 - fv) + high * fv).astype(jnp.float32)


# ---------------------------------------------------------------------------
# Map cells of the task
# ---------------------------------------------------------------------------


def start_cell(shape: tuple[int, int]) -> tuple[int, int]:
    """``(i, j)`` of the start: the lower-left interior cell."""
    return (1, 1)


def target_cell(shape: tuple[int, int]) -> tuple[int, int]:
    """``(i, j)`` of the target: the upper-right interior cell."""
    height, width = shape
    return (width - 2, height - 2)


def start_pose(shape: tuple[int, int]) -> np.ndarray:
    """``[3]`` f32: centre of the start cell, heading at the target's centre."""
    si, sj = start_cell(shape)
    ti, tj = target_cell(shape)
    heading = math.atan2(tj - sj, ti - si)
    return np.asarray([si + 0.5, sj + 0.5, heading], dtype=np.float32)


def target_point(shape: tuple[int, int]) -> np.ndarray:
    """``[2]`` f32 centre of the target cell."""
    ti, tj = target_cell(shape)
    return np.asarray([ti + 0.5, tj + 0.5], dtype=np.float32)
