"""``FleetConfig``: an MJX scene with K robots in it (``envs.mjx.fleet``), validated.

A ``SceneConfig`` plus the number of robots and the gap kept between their starts, so
every scene option (``task``, ``robot``, ``reward``, ...) applies to each robot alike
and ``envs.make("e1-fleet", num_robots=8, max_range=3.0)`` overrides either kind.
"""

from __future__ import annotations

import dataclasses

from envs import validation
from envs.layouts import get_layout
from envs.mjx.config import SceneConfig

MAX_ROBOTS = 16

_check = validation.check


@dataclasses.dataclass(frozen=True)
class FleetConfig(SceneConfig):
    """K robots on one MJX scene; every other field is ``SceneConfig``'s.

    Attributes:
      num_robots: K, the robots in the scene, 1 to ``MAX_ROBOTS``.
      start_gap: centre distance a robot's start keeps from every other robot (at a
        reset of the fleet and at each robot's own auto-reset); more than the two
        radii, so no start touches another robot.

    The fleet runs in kinematic mode only (the dynamic mode's physics model has one
    robot body) and on layouts without movers: the other robots are its moving
    obstacles.
    """

    num_robots: int = 4
    start_gap: float = 1.0

    def __post_init__(self):
        super().__post_init__()
        _check(
            isinstance(self.num_robots, int)
            and not isinstance(self.num_robots, bool)
            and 1 <= self.num_robots <= MAX_ROBOTS,
            f"num_robots must be an int from 1 to {MAX_ROBOTS}, got {self.num_robots!r}",
        )
        _check(
            validation.is_number(self.start_gap) and self.start_gap > 2 * self.robot.radius,
            f"start_gap must exceed two robot radii ({2 * self.robot.radius:g} m), "
            f"got {self.start_gap!r}",
        )
        _check(
            self.mode == "kinematic",
            f"a fleet runs in kinematic mode only (the physics model has one robot), "
            f"got mode={self.mode!r}",
        )
        _check(
            self.layout.num_movers == 0,
            f"a fleet runs on layouts without movers (the other robots are the moving "
            f"obstacles), got {self.layout.name!r} with {self.layout.num_movers}",
        )


def default_e1_fleet_config() -> FleetConfig:
    """E1 with ``FleetConfig``'s default number of robots."""
    return FleetConfig(layout=get_layout("e1"))
