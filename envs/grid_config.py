"""``GridConfig``, the grid-map env's validated config, its tasks and the registry's
defaults (``grid{size}``, ``-random``); the env itself is ``envs.grid``."""

from __future__ import annotations

import dataclasses
import math
import os

from envs import maps
from envs import robot as rb
from envs.reward import RewardConfig


def _default_robot(size: int) -> rb.RobotConfig:
    return rb.RobotConfig(distance_scale=float(size))


@dataclasses.dataclass(frozen=True)
class GridConfig:
    """A grid-map env.

    Attributes:
      size: map side in cells, border walls included (10, 20, 30 are committed).
      random_maps: draw a layout from a generated pool at every reset instead of
        using the committed ``grid{size}`` layout.
      num_maps: pool size in random mode.
      map_seed: seed of the random pool (another seed gives another pool).
      held_out: random mode only: the held-out pool of these settings (``size``,
        ``num_maps``, ``map_seed``, ``density``, the robot's motion), drawn from its own
        seed stream and sharing no layout with the training pool
        (``envs.maps.random_pool``).
      density: fraction of interior cells made obstacles in random layouts.
      robot, reward: the shared robot and reward configs (``envs/robot.py``,
        ``envs/reward.py``).
      auto_reset: start a fresh episode inside ``step`` when one ends (module
        docstring); turn off to compose brax's wrappers instead.
      map_path: a text or PNG map file to use instead of the committed layout
        (``envs/map_files.py``; ``size`` is then ignored); env ``grid-file``.
      map_start, map_target: ``(i, j)`` cells replacing the file's start/target marks.
      task: ``"fixed"`` (the map's start and target) or ``"random-pairs"``: every
        episode starts at a random free cell centre, heading along its shortest path
        to the target within ``pair_heading_jitter`` radians (a random heading would
        often face a wall too close to turn away from), and drives to
        one of ``num_pair_targets`` targets drawn with ``pair_seed`` when the env is
        built, at least ``min_pair_distance`` metres away along the free space
        (``planning.random_pairs``); ``info["shortest"]`` is the pair's geodesic
        length, for SPL. ``"random-starts"``: the same random starts, to the map's own
        target (exploring starts for training; evaluate on ``"fixed"``). In random
        mode each layout has its own ``num_pair_targets`` targets and starts, drawn
        when the env is built; an episode draws its layout, then its pair. Each target
        has a distance field on the device (``[M * T, NY, NX]`` f32: 64 layouts of
        grid30 with 4 targets each are about 90 MB).
      map_start_fraction: in the ``random-starts`` task, the probability that an
        episode starts at the map's own start pose instead of a random cell (0: never).
      plan_start_fraction: in the ``random-starts`` task, the probability that an
        episode starts at a pose of the map's certified plan (the layout header's
        ``plan``, a fewest-step plan replayed from the map's start; one of its poses
        before the last action, uniformly) instead of a random cell: exploring starts
        along the robot's own shortest route, so that its values are learned there
        (0: never). One committed layout under the default robot's motion, for which
        the plan was certified. With ``map_start_fraction`` the two shares are drawn
        from one number and must sum to at most 1.
    """

    size: int = 10
    random_maps: bool = False
    num_maps: int = 64
    map_seed: int = 0
    held_out: bool = False
    density: float = 0.2
    robot: rb.RobotConfig = dataclasses.field(default_factory=lambda: _default_robot(10))
    reward: RewardConfig = dataclasses.field(default_factory=RewardConfig)
    auto_reset: bool = True
    map_path: str | None = None
    map_start: tuple[int, int] | None = None
    map_target: tuple[int, int] | None = None
    task: str = "fixed"
    num_pair_targets: int = 32
    pair_seed: int = 0
    min_pair_distance: float = 2.0
    pair_heading_jitter: float = math.pi / 6
    map_start_fraction: float = 0.0
    plan_start_fraction: float = 0.0

    def __post_init__(self):
        if not (isinstance(self.size, int) and self.size >= 5):
            raise ValueError(f"size must be an int >= 5, got {self.size!r}")
        if not (isinstance(self.num_maps, int) and self.num_maps >= 1):
            raise ValueError(f"num_maps must be an int >= 1, got {self.num_maps!r}")
        if not isinstance(self.map_seed, int):
            raise ValueError(f"map_seed must be an int, got {self.map_seed!r}")
        if not isinstance(self.held_out, bool):
            raise ValueError(f"held_out must be a bool, got {self.held_out!r}")
        if self.held_out and not self.random_maps:
            raise ValueError("held_out=True needs random_maps=True (a pool to hold out)")
        if not 0.0 <= self.density < 0.6:
            raise ValueError(f"density must be in [0, 0.6), got {self.density}")
        if not isinstance(self.robot, rb.RobotConfig):
            raise ValueError(f"robot must be a RobotConfig, got {type(self.robot).__name__}")
        if not isinstance(self.reward, RewardConfig):
            raise ValueError(f"reward must be a RewardConfig, got {type(self.reward).__name__}")
        if self.robot.radius >= 0.5:
            raise ValueError(
                f"robot.radius must be < 0.5 m to fit a 1 m grid cell, got {self.robot.radius}"
            )
        if self.map_path is not None:
            if not isinstance(self.map_path, str | os.PathLike) or not str(self.map_path):
                raise ValueError(f"map_path must be a file path, got {self.map_path!r}")
            if self.random_maps:
                raise ValueError("map_path and random_maps=True cannot be combined")
        elif not self.random_maps:
            if f"grid{self.size}" not in maps.committed_names():
                raise ValueError(
                    f"no committed layout grid{self.size}; committed: "
                    f"{', '.join(maps.committed_names())} (or set random_maps=True)"
                )
        for name in ("map_start", "map_target"):
            cell = getattr(self, name)
            if cell is not None and not (
                isinstance(cell, tuple)
                and len(cell) == 2
                and all(isinstance(v, int) and not isinstance(v, bool) for v in cell)
            ):
                raise ValueError(f"{name} must be None or a pair of ints (i, j), got {cell!r}")
            if cell is not None and self.map_path is None:
                raise ValueError(f"{name} needs map_path (it moves a file map's mark)")
        if self.task not in GRID_TASKS:
            raise ValueError(f"task must be one of {GRID_TASKS}, got {self.task!r}")
        if not (isinstance(self.num_pair_targets, int) and self.num_pair_targets >= 1):
            raise ValueError(f"num_pair_targets must be an int >= 1, got {self.num_pair_targets!r}")
        if not isinstance(self.pair_seed, int):
            raise ValueError(f"pair_seed must be an int, got {self.pair_seed!r}")
        if not 0.0 <= self.pair_heading_jitter <= math.pi:
            raise ValueError(
                f"pair_heading_jitter must be in [0, pi], got {self.pair_heading_jitter}"
            )
        if not self.min_pair_distance >= 0.0:
            raise ValueError(f"min_pair_distance must be >= 0, got {self.min_pair_distance}")
        if not 0.0 <= self.map_start_fraction <= 1.0:
            raise ValueError(
                f"map_start_fraction must be in [0, 1], got {self.map_start_fraction!r}"
            )
        if self.map_start_fraction > 0 and self.task != "random-starts":
            raise ValueError(
                f"map_start_fraction needs task='random-starts' (got task={self.task!r}): "
                "the other tasks start at the map's start always or never"
            )
        if not 0.0 <= self.plan_start_fraction <= 1.0:
            raise ValueError(
                f"plan_start_fraction must be in [0, 1], got {self.plan_start_fraction!r}"
            )
        if self.plan_start_fraction > 0 and self.task != "random-starts":
            raise ValueError(
                f"plan_start_fraction needs task='random-starts' (got task={self.task!r}): "
                "it replaces some of that task's random starts"
            )
        if self.plan_start_fraction > 0 and (self.random_maps or self.map_path is not None):
            raise ValueError(
                "plan_start_fraction needs one committed layout (gridN): a pool or a map "
                "file has no certified plan of the map's start"
            )
        if self.map_start_fraction + self.plan_start_fraction > 1.0:
            raise ValueError(
                f"map_start_fraction + plan_start_fraction must be <= 1, got "
                f"{self.map_start_fraction} + {self.plan_start_fraction}"
            )

    def follow_overrides(self, before: GridConfig, given: frozenset[str]) -> GridConfig:
        """This config (``before`` plus the overrides ``given``, by key) with the
        robot's ``distance_scale`` following a changed ``size``, as in ``default_config``
        (``envs.registry.apply_overrides`` calls it).

        Kept as it is when the caller gave ``robot`` or ``distance_scale``, when
        ``before``'s scale did not follow its own size (a robot of the caller's), or for
        a map file (``size`` is ignored there).
        """
        follows = (
            self.size != before.size
            and self.map_path is None
            and not given & {"robot", "distance_scale"}
            and before.robot.distance_scale == float(before.size)
        )
        if not follows:
            return self
        return dataclasses.replace(
            self, robot=dataclasses.replace(self.robot, distance_scale=float(self.size))
        )


GRID_TASKS = ("fixed", "random-pairs", "random-starts")


def default_config(size: int = 10, random_maps: bool = False) -> GridConfig:
    """The defaults of ``grid{size}`` (``-random`` when ``random_maps``)."""
    return GridConfig(size=size, random_maps=random_maps, robot=_default_robot(size))


def default_config_fn(size: int, random_maps: bool):
    """A zero-argument ``default_config`` for the registry."""
    return lambda: default_config(size, random_maps)
