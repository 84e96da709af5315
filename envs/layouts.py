"""The E1/E2 scene layouts as data: arena, boxes, start, waypoints and moving obstacles.

The paper gives no coordinates for its Gazebo scenes (§4.1, §4.4), so this table is
ours, built to the paper's description: a 12 m x 12 m inner arena (lower-left inner
corner at the origin, x east, y north), 13 static axis-aligned boxes 0.5-2.5 m on a
side, a start ``S`` near the lower-left corner and six waypoints ``P1..P6`` in free
space. The MJCF scene, the figures and the tests all read this one source.

Why the layout meets these constraints by construction, not only along one route:
every two boxes, and every box and the wall it does not touch, are at least 1.8 m apart
(``check_layout``), so every passage anywhere in the arena is at least 1.8 m wide;
the robot (radius 0.2 m, turning radius 0.8 m at ω = 1 rad/s) can turn around in any
of them. Boxes either stand free or touch a wall (a wall-side cabinet), never leave a
slot narrower than that. Waypoints keep 1 m from every obstacle.

E2 is E1 plus ``num_movers`` vertical capsules (radius 0.25 m) that start at random
free positions each episode and bounce off walls and boxes at ``mover_speed``. Its
variants: ``e2-static`` (the same capsules standing still, ``mover_speed = 0``) and
``e2-patrol`` (``mover_motion = "patrol"``: each capsule goes back and forth along a
fixed segment through its ``mover_starts`` point at 0.2 m/s, ``E2_PATROLS``).
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np

Box = tuple[float, float, float, float]  # (centre x, centre y, size x, size y), metres
Point = tuple[float, float]
Segment = tuple[Point, Point]

MOVER_MOTIONS = ("bounce", "patrol")

ARENA_SIZE = 12.0

# Nine free-standing boxes on a loose 3 m lattice, then four against the walls.
E1_BOXES: tuple[Box, ...] = (
    (2.9, 3.0, 1.2, 1.2),
    (6.0, 2.8, 1.3, 0.8),
    (9.2, 3.1, 0.8, 1.4),
    (2.85, 6.2, 0.8, 1.3),
    (6.1, 6.0, 1.3, 1.3),
    (9.1, 6.3, 1.0, 0.8),
    (3.0, 9.3, 1.4, 0.8),
    (6.0, 9.3, 0.6, 1.0),
    (9.3, 9.3, 1.0, 1.0),
    (11.5, 0.5, 1.0, 1.0),  # bottom-right corner
    (0.5, 11.6, 1.0, 0.8),  # top-left corner
    (0.3, 6.2, 0.6, 2.5),  # left wall
    (7.6, 11.7, 0.6, 0.6),  # top wall
)
E1_START: Point = (1.2, 1.2)
E1_START_HEADING = 0.0  # facing +x, towards P1
E1_WAYPOINTS: tuple[Point, ...] = (
    (7.6, 1.2),
    (10.8, 4.6),
    (7.6, 7.7),
    (10.8, 10.8),
    (4.5, 10.8),
    (4.45, 4.45),
)


@dataclasses.dataclass(frozen=True)
class SceneLayout:
    """One scene's geometry (host-side data; the MJX scene is generated from it). The
    grid maps' layouts are ``envs.maps.GridLayout``.

    Attributes:
      name: scene name ("e1", "e2").
      arena_size: side of the square inner arena in metres.
      boxes: static obstacles ``(cx, cy, sx, sy)``: centre and full side lengths.
      start: ``S`` (x, y); start_heading: initial θ in radians (tour task).
      waypoints: ``P1..P6``; the tour is ``S -> P1 -> ... -> P6 -> S``.
      num_movers: moving capsules (0 for E1, 2 for E2).
      mover_starts: their positions in the MJCF and for ``ranges_at`` (episodes draw
        fresh ones); one per mover.
      num_static_movers: how many of the movers (the last ones) stand still wherever an
        episode draws them: clutter of the movers' size at unmapped places (0..num_movers;
        ``"bounce"`` only).
      mover_radius: their radius in metres; mover_speed: their speed in m/s.
      mover_motion: ``"bounce"`` (random start and direction each episode, bouncing
        off walls and boxes) or ``"patrol"`` (back and forth along ``mover_patrols``).
      mover_patrols: ``"patrol"`` only: one segment ``((x0, y0), (x1, y1))`` per mover,
        passing through its ``mover_starts`` point; empty for ``"bounce"``.
      wall_thickness, obstacle_height: for the MJCF only, metres.
    """

    name: str
    arena_size: float = ARENA_SIZE
    boxes: tuple[Box, ...] = E1_BOXES
    start: Point = E1_START
    start_heading: float = E1_START_HEADING
    waypoints: tuple[Point, ...] = E1_WAYPOINTS
    num_movers: int = 0
    mover_starts: tuple[Point, ...] = ()
    num_static_movers: int = 0
    mover_radius: float = 0.25
    mover_speed: float = 0.4
    mover_motion: str = "bounce"
    mover_patrols: tuple[Segment, ...] = ()
    wall_thickness: float = 0.2
    obstacle_height: float = 0.5

    def __post_init__(self):
        object.__setattr__(self, "boxes", tuple(tuple(float(v) for v in b) for b in self.boxes))
        object.__setattr__(self, "waypoints", tuple(tuple(map(float, p)) for p in self.waypoints))
        object.__setattr__(self, "start", tuple(map(float, self.start)))
        if self.arena_size <= 0:
            raise ValueError(f"arena_size must be > 0, got {self.arena_size}")
        for i, box in enumerate(self.boxes):
            if len(box) != 4 or box[2] <= 0 or box[3] <= 0:
                raise ValueError(f"box {i} must be (cx, cy, sx, sy) with sizes > 0, got {box}")
        if len(self.waypoints) < 1:
            raise ValueError("a layout needs at least one waypoint")
        if self.num_movers < 0:
            raise ValueError(f"num_movers must be >= 0, got {self.num_movers}")
        object.__setattr__(
            self, "mover_starts", tuple(tuple(map(float, p)) for p in self.mover_starts)
        )
        if len(self.mover_starts) != self.num_movers:
            raise ValueError(
                f"mover_starts must give one point per mover ({self.num_movers}), "
                f"got {len(self.mover_starts)}"
            )
        if not (isinstance(self.num_static_movers, int) and 0 <= self.num_static_movers):
            raise ValueError(
                f"num_static_movers must be an int >= 0, got {self.num_static_movers!r}"
            )
        if self.num_static_movers > self.num_movers:
            raise ValueError(
                f"num_static_movers ({self.num_static_movers}) must be <= num_movers "
                f"({self.num_movers})"
            )
        if self.num_static_movers and self.mover_motion != "bounce":
            raise ValueError(
                "num_static_movers needs mover_motion 'bounce' (movers drawn at random)"
            )
        if self.mover_radius <= 0:
            raise ValueError(f"mover_radius must be > 0, got {self.mover_radius}")
        if not (isinstance(self.mover_speed, int | float) and math.isfinite(self.mover_speed)):
            raise ValueError(f"mover_speed must be a finite number, got {self.mover_speed!r}")
        if self.mover_speed < 0:
            raise ValueError(f"mover_speed must be >= 0, got {self.mover_speed}")
        self._check_patrols()
        if self.wall_thickness <= 0 or self.obstacle_height <= 0:
            raise ValueError("wall_thickness and obstacle_height must be > 0")

    def _check_patrols(self) -> None:
        if self.mover_motion not in MOVER_MOTIONS:
            raise ValueError(
                f"mover_motion must be one of {MOVER_MOTIONS}, got {self.mover_motion!r}"
            )
        patrols = tuple(tuple(tuple(map(float, p)) for p in seg) for seg in self.mover_patrols)
        object.__setattr__(self, "mover_patrols", patrols)
        if self.mover_motion == "bounce":
            if patrols:
                raise ValueError('mover_patrols are for mover_motion="patrol" only')
            return
        if len(patrols) != self.num_movers:
            raise ValueError(
                f"mover_patrols must give one segment per mover ({self.num_movers}), "
                f"got {len(patrols)}"
            )
        for k, (seg, point) in enumerate(zip(patrols, self.mover_starts, strict=True)):
            if len(seg) != 2 or math.dist(*seg) <= 0:
                raise ValueError(f"mover_patrols[{k}] must be two distinct points, got {seg}")
            if segment_distance(np.asarray(point), seg) > 1e-6:
                raise ValueError(
                    f"mover_patrols[{k}] {seg} must pass through mover {k}'s point {point}"
                )

    @property
    def tour(self) -> tuple[Point, ...]:
        """The targets of the tour task in order: ``P1, ..., P6, S``."""
        return (*self.waypoints, self.start)

    @property
    def box_array(self) -> np.ndarray:
        """``[B, 4]`` f32: the boxes as an array."""
        return np.asarray(self.boxes, dtype=np.float32).reshape(-1, 4)

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """``[..., 2] -> [...]``: distance from each point to the nearest box or wall."""
        points = np.asarray(points, dtype=np.float64)
        x, y = points[..., 0], points[..., 1]
        wall = np.minimum(np.minimum(x, self.arena_size - x), np.minimum(y, self.arena_size - y))
        if not self.boxes:
            return wall
        b = np.asarray(self.boxes, dtype=np.float64)
        dx = np.maximum(np.abs(x[..., None] - b[:, 0]) - b[:, 2] / 2, 0.0)
        dy = np.maximum(np.abs(y[..., None] - b[:, 1]) - b[:, 3] / 2, 0.0)
        inside = (np.abs(x[..., None] - b[:, 0]) < b[:, 2] / 2) & (
            np.abs(y[..., None] - b[:, 1]) < b[:, 3] / 2
        )
        box = np.where(inside, 0.0, np.hypot(dx, dy)).min(axis=-1)
        return np.minimum(wall, box)

    def free_points(self, clearance: float, spacing: float = 0.25) -> np.ndarray:
        """``[P, 2]`` f32: a lattice of points at least ``clearance`` from every obstacle.

        Random starts, goals and mover positions are drawn from this table (plus a
        sub-lattice jitter), which keeps sampling jittable and rejection-free.
        """
        ticks = np.arange(spacing / 2, self.arena_size, spacing)
        grid = np.stack(np.meshgrid(ticks, ticks, indexing="xy"), axis=-1).reshape(-1, 2)
        keep = self.clearance(grid) >= clearance
        if not keep.any():
            raise ValueError(f"no free point with clearance {clearance} m in layout {self.name}")
        return grid[keep].astype(np.float32)


def segment_distance(points: np.ndarray, segment: Segment) -> np.ndarray:
    """``[..., 2] -> [...]``: distance from each point to the segment ``(a, b)``."""
    points = np.asarray(points, dtype=np.float64)
    a, b = (np.asarray(p, dtype=np.float64) for p in segment)
    along = np.clip(np.sum((points - a) * (b - a), axis=-1) / np.sum((b - a) ** 2), 0.0, 1.0)
    return np.linalg.norm(points - (a + along[..., None] * (b - a)), axis=-1)


def patrol_points(segment: Segment, spacing: float = 0.01) -> np.ndarray:
    """``[K, 2]``: points along a patrol segment, at most ``spacing`` apart, ends included."""
    count = max(2, math.ceil(math.dist(*segment) / spacing) + 1)
    return np.linspace(segment[0], segment[1], count)


def _rect_gap(a: Box, b: Box) -> float:
    dx = max(0.0, abs(a[0] - b[0]) - (a[2] + b[2]) / 2)
    dy = max(0.0, abs(a[1] - b[1]) - (a[3] + b[3]) / 2)
    return math.hypot(dx, dy)


def check_layout(
    layout: SceneLayout,
    *,
    num_boxes: int | None = 13,
    min_side: float = 0.5,
    max_side: float = 2.5,
    min_passage: float = 1.8,
    min_point_clearance: float = 1.0,
    min_patrol_clearance: float = 0.6,
    tolerance: float = 1e-6,
) -> list[str]:
    """The scene constraints above on a layout; returns the violations (empty when it passes).

    A passage is the gap between two boxes or between a box and a wall; a gap of 0
    (touching) closes it and is allowed, anything in ``(0, min_passage)`` is not.
    A patrol segment keeps ``min_patrol_clearance`` (centre) from every obstacle along
    its whole length, and ``min_point_clearance + mover_radius`` from ``S`` and every
    waypoint.
    """
    problems = []
    size = layout.arena_size
    if num_boxes is not None and len(layout.boxes) != num_boxes:
        problems.append(f"{len(layout.boxes)} boxes, expected {num_boxes}")
    for i, (cx, cy, sx, sy) in enumerate(layout.boxes):
        if min(sx, sy) < min_side - tolerance or max(sx, sy) > max_side + tolerance:
            problems.append(f"box {i} sides {sx} x {sy} outside [{min_side}, {max_side}] m")
        gaps = (cx - sx / 2, size - cx - sx / 2, cy - sy / 2, size - cy - sy / 2)
        if min(gaps) < -tolerance:
            problems.append(f"box {i} sticks out of the arena")
        for gap in gaps:
            if tolerance < gap < min_passage - tolerance:
                problems.append(f"box {i} leaves a {gap:.3f} m passage to a wall")
    for i, j in itertools.combinations(range(len(layout.boxes)), 2):
        gap = _rect_gap(layout.boxes[i], layout.boxes[j])
        if gap < min_passage - tolerance:
            problems.append(f"boxes {i} and {j} are {gap:.3f} m apart")
    points = {"S": layout.start, **{f"P{k + 1}": p for k, p in enumerate(layout.waypoints)}}
    points.update({f"mover{k}": p for k, p in enumerate(layout.mover_starts)})
    for label, point in points.items():
        clear = float(layout.clearance(np.asarray(point)))
        if clear < min_point_clearance - tolerance:
            problems.append(f"{label} {point} is {clear:.3f} m from an obstacle")
    for k, seg in enumerate(layout.mover_patrols):
        clear = float(layout.clearance(patrol_points(seg)).min())
        if clear < min_patrol_clearance - tolerance:
            problems.append(f"patrol {k} {seg} comes {clear:.3f} m from an obstacle")
        for label, point in points.items():
            gap = float(segment_distance(np.asarray(point), seg))
            if not label.startswith("mover") and gap < (
                min_point_clearance + layout.mover_radius - tolerance
            ):
                problems.append(f"patrol {k} {seg} passes {gap:.3f} m from {label}")
    corner = min(
        math.hypot(layout.start[0] - cx, layout.start[1] - cy)
        for cx in (0, size)
        for cy in (0, size)
    )
    if corner > 0.25 * size:
        problems.append(f"S is {corner:.2f} m from the nearest corner")
    return problems


E1 = SceneLayout(name="e1")
E2 = dataclasses.replace(E1, name="e2", num_movers=2, mover_starts=((7.6, 4.5), (4.5, 7.6)))
# e2-static: E2's capsules at their random places, standing still.
E2_STATIC = dataclasses.replace(E2, name="e2-static", mover_speed=0.0)
# e2-patrol: each capsule back and forth along a 3 m segment centred on its point, one
# vertical in the corridor x = 7.6 between the boxes, one horizontal at y = 7.6 (the
# two mirror each other about the diagonal); >= 0.75 m from every box, >= 1.6 m from
# every waypoint (check_layout).
E2_PATROLS: tuple[Segment, ...] = (((7.6, 3.0), (7.6, 6.0)), ((3.0, 7.6), (6.0, 7.6)))
E2_PATROL = dataclasses.replace(
    E2, name="e2-patrol", mover_motion="patrol", mover_speed=0.2, mover_patrols=E2_PATROLS
)
LAYOUTS: dict[str, SceneLayout] = {
    "e1": E1,
    "e2": E2,
    "e2-static": E2_STATIC,
    "e2-patrol": E2_PATROL,
}
# The scenes with E2's moving obstacles (the option --mover-speed applies to them).
E2_FAMILY = ("e2", "e2-static", "e2-patrol")


def get_layout(name: str) -> SceneLayout:
    """The layout called ``name``; raises ValueError listing the choices."""
    try:
        return LAYOUTS[name]
    except KeyError:
        raise ValueError(f"unknown layout {name!r}; choose from {sorted(LAYOUTS)}") from None
