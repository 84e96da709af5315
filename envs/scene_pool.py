"""Generated E1-like layouts for ``scene-random``: the generator, its certificate, the pools.

Host-side numpy (plus scipy for the geodesic fields): a pool of layouts is made and
certified once, when the env is built, and cached on disk like the grid pools
(``envs/maps``); the env then draws one layout per episode on the device.

A layout: the 12 m x 12 m arena, ``n`` axis-aligned boxes (``n`` uniform in
``[min_boxes, max_boxes]``), sides uniform in ``[min_side, max_side]`` (0.05 m steps),
centres uniform in the arena. A box whose gap to a wall is below ``clearance`` is
pushed against that wall (a wall-side cabinet, gap 0); a box that comes within
``clearance`` of a box already placed is redrawn (2000 candidates per box; a layout
whose boxes do not all fit is started again with the same ``n``, so high counts come
with smaller boxes more often than low counts do; after 50 failed starts the layout
gets one box fewer). Unused box slots are parked outside the arena.

**The passage rule** (``passage_problems``): for every two boxes, and for every box
and each of the four walls, the gap (the Euclidean distance between the two closed
rectangles; for a wall, the distance from the box's side to the wall) is either 0
(touching or overlapping: no passage between them) or at least ``clearance``. So no
passage anywhere is narrower than ``clearance`` (1.8 m, E1's).

**Reachability**: the robot's disc fits where the clearance is at least its radius
(``planning.scene_distance_field``'s lattice, 0.1 m); the 4-connected component of
that lattice holding the most candidate points is the layout's free region. Starts,
goals and mover positions are drawn only from lattice points (0.25 m,
``SceneLayout.free_points``) that keep ``goal_clearance`` (``mover_clearance``) from
every obstacle and lie in that region, so every start can reach every goal.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from typing import NamedTuple

import numpy as np

from envs import maps, planning
from envs.layouts import SceneLayout

# Bump when the generator or the certificate changes, to invalidate cached pools.
GENERATOR_VERSION = 1
# Unused box slots: far outside the arena (behind the south-west corner), 0.1 m a side,
# so every layout has the same number of box geoms; no ray or robot reaches them.
PARKED_BOX = (-3.0, -3.0, 0.1, 0.1)
# Independent random streams: training pools and held-out pools never share a seed.
STREAM_TRAIN, STREAM_HELD_OUT, STREAM_PAIRS = 7_130_001, 7_130_002, 7_130_003
MIN_POINTS = 16  # a layout with fewer candidate points in its free region is redrawn
TOLERANCE = 1e-6


@dataclasses.dataclass(frozen=True)
class GeneratorSpec:
    """What a pool's layouts are drawn from (``RandomSceneConfig`` carries the same)."""

    arena_size: float = 12.0
    min_boxes: int = 8
    max_boxes: int = 16
    min_side: float = 0.5
    max_side: float = 2.5
    clearance: float = 1.8
    robot_radius: float = 0.2
    goal_clearance: float = 1.0
    mover_clearance: float = 0.6


class ScenePool(NamedTuple):
    """``N`` certified layouts, padded to ``B = max_boxes`` boxes (``PARKED_BOX``).

    boxes ``[N, B, 4]`` f32 ``(cx, cy, sx, sy)``; num_boxes ``[N]`` i32 (real boxes
    first); goal_points ``[N, P, 2]`` f32 with goal_count ``[N]`` i32 valid rows
    (padding repeats the first point); mover_points / mover_count likewise;
    seeds ``[N, 3]`` i64: ``(stream, layout_seed, k)`` of each layout's generator.
    """

    boxes: np.ndarray
    num_boxes: np.ndarray
    goal_points: np.ndarray
    goal_count: np.ndarray
    mover_points: np.ndarray
    mover_count: np.ndarray
    seeds: np.ndarray


def rect_gap(a, b) -> float:
    """Euclidean distance between two closed axis-aligned rectangles ``(cx, cy, sx, sy)``."""
    dx = max(0.0, abs(a[0] - b[0]) - (a[2] + b[2]) / 2)
    dy = max(0.0, abs(a[1] - b[1]) - (a[3] + b[3]) / 2)
    return math.hypot(dx, dy)


def wall_gaps(box, arena_size: float) -> tuple[float, float, float, float]:
    """Gaps from a box to the west, east, south and north walls (negative: sticks out)."""
    cx, cy, sx, sy = box
    return (cx - sx / 2, arena_size - cx - sx / 2, cy - sy / 2, arena_size - cy - sy / 2)


def passage_problems(boxes, arena_size: float, clearance: float) -> list[str]:
    """The passage rule (module docstring) on ``boxes [n, 4]``; empty when it holds."""
    problems = []
    boxes = [tuple(map(float, b)) for b in boxes]
    for i, box in enumerate(boxes):
        for side, gap in zip(
            ("west", "east", "south", "north"), wall_gaps(box, arena_size), strict=True
        ):
            if gap < -TOLERANCE:
                problems.append(f"box {i} sticks out of the {side} wall")
            elif TOLERANCE < gap < clearance - TOLERANCE:
                problems.append(f"box {i} leaves a {gap:.3f} m passage to the {side} wall")
        for j in range(i):
            gap = rect_gap(box, boxes[j])
            if TOLERANCE < gap < clearance - TOLERANCE:
                problems.append(f"boxes {j} and {i} leave a {gap:.3f} m passage")
    return problems


def _draw_boxes(rng: np.random.Generator, spec: GeneratorSpec, count: int) -> np.ndarray:
    """``count`` candidate boxes ``[count, 4]`` (module docstring: sizes, centres, snap)."""
    step = 0.05
    size = spec.arena_size
    sides = np.clip(
        np.round(rng.uniform(spec.min_side, spec.max_side, (count, 2)) / step) * step,
        spec.min_side,
        spec.max_side,
    )
    centres = np.round(rng.uniform(sides / 2, size - sides / 2) / step) * step
    low = centres - sides / 2
    high = size - centres - sides / 2
    # Within `clearance` of a wall (or sticking out after rounding): against the wall.
    centres = np.where(
        low < spec.clearance, sides / 2, np.where(high < spec.clearance, size - sides / 2, centres)
    )
    return np.concatenate([centres, sides], axis=1)


def _gaps(candidates: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """``[C, 4] x [n, 4] -> [C, n]``: ``rect_gap`` of every candidate and box."""
    d = (
        np.abs(candidates[:, None, :2] - boxes[None, :, :2])
        - (candidates[:, None, 2:] + boxes[None, :, 2:]) / 2
    )
    return np.hypot(*np.moveaxis(np.maximum(d, 0.0), -1, 0))


def generate_boxes(rng: np.random.Generator, spec: GeneratorSpec, tries: int = 2000) -> list:
    """One layout's boxes (module docstring): ``tries`` candidates per box, 50 restarts
    of the layout, then one box fewer (never below ``min_boxes``)."""
    count = int(rng.integers(spec.min_boxes, spec.max_boxes + 1))
    while True:
        for _ in range(50):
            boxes = np.zeros((0, 4))
            for _ in range(count):
                candidates = _draw_boxes(rng, spec, tries)
                ok = np.all(_gaps(candidates, boxes) >= spec.clearance, axis=1)
                if not ok.any():
                    break
                boxes = np.concatenate([boxes, candidates[np.argmax(ok)][None]])
            if len(boxes) == count:
                return [tuple(float(v) for v in b) for b in boxes]
        if count == spec.min_boxes:
            raise RuntimeError(f"could not place {count} boxes at clearance {spec.clearance} m")
        count -= 1


def layout_of(boxes, spec: GeneratorSpec, name: str = "scene-random") -> SceneLayout:
    """A ``SceneLayout`` of the real boxes (for clearance, fields and figures)."""
    return SceneLayout(
        name=name,
        arena_size=spec.arena_size,
        boxes=tuple(tuple(map(float, b)) for b in boxes),
        waypoints=((spec.arena_size / 2, spec.arena_size / 2),),
    )


def free_region(layout: SceneLayout, radius: float, resolution: float = planning.FIELD_RESOLUTION):
    """``(labels [NY, NX] i32, free [NY, NX] bool)``: 4-connected components of the
    lattice where the robot disc fits (``scene_distance_field``'s nodes)."""
    from scipy import ndimage

    n = int(round(layout.arena_size / resolution))
    ticks = (np.arange(n) + 0.5) * resolution
    grid = np.stack(np.meshgrid(ticks, ticks, indexing="xy"), axis=-1)
    free = layout.clearance(grid) >= radius
    labels, _ = ndimage.label(free)
    return labels, free


def node_of(points: np.ndarray, shape, resolution: float = planning.FIELD_RESOLUTION):
    """Lattice node ``(row, col)`` of points ``[..., 2]``."""
    points = np.asarray(points)
    col = np.clip(np.floor(points[..., 0] / resolution).astype(int), 0, shape[1] - 1)
    row = np.clip(np.floor(points[..., 1] / resolution).astype(int), 0, shape[0] - 1)
    return row, col


def certified_points(layout: SceneLayout, spec: GeneratorSpec):
    """``(goal points [P, 2], mover points [Q, 2])`` in the layout's free region, or
    None when that region has fewer than ``MIN_POINTS`` goal points."""
    labels, _ = free_region(layout, spec.robot_radius)
    goals = layout.free_points(spec.goal_clearance)
    goal_labels = labels[node_of(goals, labels.shape)]
    if not np.any(goal_labels > 0):
        return None
    region = np.bincount(goal_labels[goal_labels > 0]).argmax()
    goals = goals[goal_labels == region]
    if len(goals) < MIN_POINTS:
        return None
    movers = layout.free_points(spec.mover_clearance)
    movers = movers[labels[node_of(movers, labels.shape)] == region]
    return goals, movers


def _pad(rows: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    width = max(len(r) for r in rows)
    out = np.stack([np.concatenate([r, np.repeat(r[:1], width - len(r), axis=0)]) for r in rows])
    return out.astype(np.float32), np.asarray([len(r) for r in rows], np.int32)


def build_pool(num_layouts: int, layout_seed: int, held_out: bool, spec: GeneratorSpec):
    """``num_layouts`` certified layouts (no cache); layout k from its own stream."""
    stream = STREAM_HELD_OUT if held_out else STREAM_TRAIN
    boxes, counts, goals, movers, seeds = [], [], [], [], []
    for k in range(num_layouts):
        rng = np.random.default_rng([stream, layout_seed, k])
        while True:
            placed = generate_boxes(rng, spec)
            layout = layout_of(placed, spec)
            if passage_problems(placed, spec.arena_size, spec.clearance):
                continue  # cannot happen by construction; the certificate decides
            points = certified_points(layout, spec)
            if points is not None:
                break
        padded = placed + [PARKED_BOX] * (spec.max_boxes - len(placed))
        boxes.append(np.asarray(padded, np.float32))
        counts.append(len(placed))
        goals.append(points[0])
        movers.append(points[1])
        seeds.append((stream, layout_seed, k))
    goal_points, goal_count = _pad(goals)
    mover_points, mover_count = _pad(movers)
    return ScenePool(
        boxes=np.stack(boxes),
        num_boxes=np.asarray(counts, np.int32),
        goal_points=goal_points,
        goal_count=goal_count,
        mover_points=mover_points,
        mover_count=mover_count,
        seeds=np.asarray(seeds, np.int64),
    )


def _cached(kind: str, fingerprint, build, fields):
    """``build()`` cached as ``.npz`` under the maps cache (``envs.maps``); ``fields``:
    the NamedTuple (or tuple of names) to rebuild from the file."""
    digest = hashlib.sha256(json.dumps(fingerprint, sort_keys=True).encode()).hexdigest()[:16]
    cache = maps._cache_dir()
    path = cache / f"{kind}-{digest}.npz" if cache is not None else None
    if path is not None and path.is_file():
        try:
            with np.load(path) as data:
                return fields(**{name: data[name] for name in fields._fields})
        except (OSError, KeyError, ValueError):
            pass  # a damaged cache file is rebuilt below
    value = build()
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")
        np.savez(tmp, **value._asdict())
        os.replace(tmp, path)
    return value


def scene_pool(num_layouts: int, layout_seed: int, held_out: bool, spec: GeneratorSpec):
    """``build_pool``, cached on disk (the key hashes every argument and the version)."""
    fingerprint = [GENERATOR_VERSION, num_layouts, layout_seed, held_out, dataclasses.asdict(spec)]
    return _cached(
        "scene-random",
        fingerprint,
        lambda: build_pool(num_layouts, layout_seed, held_out, spec),
        ScenePool,
    )


class PairTable(NamedTuple):
    """Evaluation pairs, ``K`` per layout: starts ``[N, K, 3]`` poses heading down the
    geodesic field, targets ``[N, K, 2]``, shortest ``[N, K]`` geodesic lengths (m)."""

    starts: np.ndarray
    targets: np.ndarray
    shortest: np.ndarray


def field_at(field: np.ndarray, xy: np.ndarray, resolution: float = planning.FIELD_RESOLUTION):
    """``grid_geometry.field_lookup`` in numpy: bilinear ``field [NY, NX]`` at ``xy [..., 2]``."""
    ny, nx = field.shape
    u, v = xy[..., 0] / resolution - 0.5, xy[..., 1] / resolution - 0.5
    a0 = np.clip(np.floor(u), 0, nx - 2).astype(int)
    b0 = np.clip(np.floor(v), 0, ny - 2).astype(int)
    fu, fv = np.clip(u - a0, 0.0, 1.0), np.clip(v - b0, 0.0, 1.0)
    low = field[b0, a0] * (1 - fu) + field[b0, a0 + 1] * fu
    high = field[b0 + 1, a0] * (1 - fu) + field[b0 + 1, a0 + 1] * fu
    return low * (1 - fv) + high * fv


def _pairs_of_layout(layout, goals, count, rng, radius, min_distance):
    starts, targets, shortest = [], [], []
    angles = np.linspace(-np.pi, np.pi, 32, endpoint=False)
    for t in rng.permutation(len(goals)):
        if len(targets) == count:
            break
        target = goals[t]
        field = planning.scene_distance_field(layout, target, radius=radius)
        lengths = field_at(field, goals)
        ok = np.nonzero(lengths >= min_distance)[0]
        if ok.size == 0:
            continue
        s = int(rng.choice(ok))
        probes = goals[s] + 0.3 * np.stack([np.cos(angles), np.sin(angles)], -1)
        starts.append([*goals[s], angles[int(np.argmin(field_at(field, probes)))]])
        targets.append(target)
        shortest.append(lengths[s])
    if len(targets) < count:
        raise ValueError(f"{layout.name}: fewer than {count} pairs {min_distance} m apart")
    return starts, targets, shortest


def pair_table(pool: ScenePool, spec: GeneratorSpec, count: int, seed: int, min_distance: float):
    """``count`` start/goal pairs per layout of ``pool``, cached like the pool: goals
    and starts from the layout's certified points, a start at least ``min_distance``
    from its goal along the free space (``planning.scene_distance_field``)."""

    def build():
        rows = []
        for k in range(len(pool.boxes)):
            layout = layout_of(pool.boxes[k, : pool.num_boxes[k]], spec, f"layout {k}")
            goals = pool.goal_points[k, : pool.goal_count[k]]
            rng = np.random.default_rng([STREAM_PAIRS, seed, k])
            radius = spec.robot_radius
            rows.append(_pairs_of_layout(layout, goals, count, rng, radius, min_distance))
        return PairTable(*(np.asarray([r[i] for r in rows], np.float32) for i in range(3)))

    fingerprint = [GENERATOR_VERSION, "pairs", pool.seeds.tolist(), dataclasses.asdict(spec),
                   count, seed, min_distance]  # fmt: skip
    return _cached("scene-random-pairs", fingerprint, build, PairTable)
