"""The robot's own shortest path: the shortest length it can drive to the target.

A grid map's A* length (``envs/planning.py``) ignores the turning radius, so the
robot, whose actions are constant-speed arcs held for ``action_duration``, cannot
always follow it; and A* runs to the target's centre while the env's goal test ends
an episode within ``goal_radius`` of it. The second reference is the *drivable
length*: the fewest metres, as the env's path metric counts them (``PathMetrics.
path_length``: each step's travelled arc), over plans of the robot's own actions from
the start pose until the env's goal test holds.

Why the fewest steps give it: every moving action drives the same speed ``v`` for the
same time ``T``, so every step but the last drives one full step ``s = v T``, and the
last drives ``s`` too unless the robot collides later in that same action (the
target, reached first, wins; the robot stops at its last free sub-step and the metric
counts only that far). A plan of ``n`` steps is therefore longer than ``(n - 1) s``
and at most ``n s``: no plan with more steps beats one with the fewest, and the
drivable length is the shortest of the fewest-step plans. A stop action (``v = ω =
0``) drives nothing and never shortens a plan; a robot whose moving actions differ in
speed, or that turns in place, is refused (steps would no longer order lengths).

The search is ``lattice_search.lattice_search`` with ``shortest_last`` (real
``robot_step`` expansions, so every plan it returns is drivable; poses pruned on an
``(x, y, θ)`` lattice, so it can miss shorter plans and its length is an upper bound).
``drivable_length`` refines it: starting from the certificate's lattice, the cell and
the heading bin are halved level by level until a level improves the best length by
less than ``tolerance`` (relative); the result is the best level's plan. Finer
lattices keep more poses but not a superset of the coarser one's, so a level may come
out longer than the one before: the best so far is what is reported and compared.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

from envs import lattice_search
from envs import robot as rb
from envs.validation import check, check_field_types


@dataclasses.dataclass(frozen=True)
class RefineConfig:
    """How ``drivable_length`` refines the lattice.

    cell, num_headings: the first level's lattice (metres; headings per turn), the
      certificate's by default; each level halves the cell and doubles the headings.
    tolerance: stop once a level improves the best length by less than this fraction.
    min_levels: levels searched at least (2: one refinement is always compared).
    max_levels: ValueError if not converged after this many levels.
    max_expanded: ValueError once all levels together expanded more poses than this.
    """

    cell: float = 0.25
    num_headings: int = 24
    tolerance: float = 0.01
    min_levels: int = 2
    max_levels: int = 4
    max_expanded: int = 40_000_000

    def __post_init__(self):
        check_field_types(self)
        check(self.cell > 0, f"RefineConfig.cell must be > 0 metres, got {self.cell}")
        check(
            self.num_headings >= 4,
            f"RefineConfig.num_headings must be >= 4, got {self.num_headings}",
        )
        check(
            0 < self.tolerance < 1,
            f"RefineConfig.tolerance must be in (0, 1), got {self.tolerance}",
        )
        check(self.min_levels >= 2, f"RefineConfig.min_levels must be >= 2, got {self.min_levels}")
        check(
            self.max_levels >= self.min_levels,
            f"RefineConfig.max_levels must be >= min_levels ({self.min_levels}), "
            f"got {self.max_levels}",
        )
        check(
            self.max_expanded >= 1,
            f"RefineConfig.max_expanded must be >= 1, got {self.max_expanded}",
        )


class Level(NamedTuple):
    """One level of the refinement: its lattice (``cell`` metres, ``num_headings``), the
    search's ``fewest_steps`` and ``length`` (metres; both None without a plan),
    ``actions`` and ``expanded`` poses."""

    cell: float
    num_headings: int
    fewest_steps: int | None
    length: float | None
    actions: tuple[int, ...]
    expanded: int


class DrivableLength(NamedTuple):
    """``length``: the shortest drivable length found, metres; ``fewest_steps`` and
    ``actions``: its plan; ``levels``: every level searched, coarsest first."""

    length: float
    fewest_steps: int
    actions: tuple[int, ...]
    levels: tuple[Level, ...]


def check_constant_speed(robot: rb.RobotConfig) -> float:
    """The one forward speed of ``robot``'s moving actions (m/s); ValueError if they
    differ or an action turns in place (then fewest steps do not give the shortest
    length, module docstring)."""
    speeds = np.asarray(robot.action_speeds, dtype=float)
    omegas = np.asarray(robot.omegas, dtype=float)
    moving = speeds > 0
    check(moving.any(), "the drivable length needs an action with a forward speed > 0")
    check(
        np.all(speeds[moving] == speeds[moving][0]),
        f"the drivable length needs one forward speed for every moving action, got "
        f"{robot.action_speeds}",
    )
    check(
        np.all(omegas[~moving] == 0),
        f"the drivable length needs every action with v = 0 to be a stop (ω = 0); "
        f"omegas {robot.omegas}, speeds {robot.action_speeds}",
    )
    return float(speeds[moving][0])


def drivable_length(
    occupancy: np.ndarray,
    start: np.ndarray,
    target: np.ndarray,
    robot: rb.RobotConfig,
    *,
    refine: RefineConfig | None = None,
    max_steps: int | None = None,
) -> DrivableLength:
    """The robot's shortest drivable length from ``start`` to the env's goal test.

    Args:
      occupancy: ``[H, W]`` bool grid map (row 0 at y = 0).
      start: ``[3]`` start pose; target: ``[2]`` target centre.
      robot: the robot (its motion, disc and goal radius; ``check_constant_speed``).
      refine: the refinement (default ``RefineConfig()``).
      max_steps: depth limit of each search (default ``robot.episode_step_limit``).
    Returns:
      ``DrivableLength``; replaying ``actions`` from ``start`` in the env ends in a
      success whose path length is ``length`` (up to float32 sums).
    Raises:
      ValueError: no plan on the first lattice, or no convergence within
        ``refine.max_levels`` levels or ``refine.max_expanded`` poses.
    """
    refine = RefineConfig() if refine is None else refine
    check_constant_speed(robot)
    levels: list[Level] = []
    best: Level | None = None
    expanded = 0
    for k in range(refine.max_levels):
        cell, headings = refine.cell / 2**k, refine.num_headings * 2**k
        result = lattice_search.lattice_search(
            occupancy,
            start,
            target,
            robot,
            cell=cell,
            num_headings=headings,
            max_steps=max_steps,
            shortest_last=True,
            max_expanded=refine.max_expanded - expanded,
        )
        expanded += result.expanded
        level = Level(cell, headings, result.fewest_steps, result.length, result.actions,
                      result.expanded)  # fmt: skip
        levels.append(level)
        if k == 0 and level.length is None:
            raise ValueError(
                f"no drivable plan to the target within {result.expanded} expansions "
                f"on a {cell:g} m x {headings}-heading lattice"
            )
        previous = best
        if level.length is not None and level.length < best_length(best):
            best = level
        if k + 1 >= refine.min_levels and previous is not None:
            if best_length(previous) - best_length(best) < refine.tolerance * best_length(previous):
                return DrivableLength(best.length, best.fewest_steps, best.actions, tuple(levels))
    lengths = ", ".join("none" if lv.length is None else f"{lv.length:.3f}" for lv in levels)
    raise ValueError(
        f"the drivable length did not converge to within {refine.tolerance:.1%} in "
        f"{refine.max_levels} levels (lengths {lengths} m)"
    )


def best_length(level: Level | None) -> float:
    """``level.length``, or infinity for no level or no plan (what any plan beats)."""
    return float("inf") if level is None or level.length is None else float(level.length)
