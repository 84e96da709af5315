"""E1/E2 scene configuration: ``SceneConfig``, its validation and the defaults.

The first layer of ``envs.mjx`` (``config <- mjcf, geometry <- env``): plain data,
no MuJoCo. ``envs.mjx.mjcf`` turns a config into the MJCF scene and
``envs.mjx.env`` into the brax env.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

from envs import robot as rb
from envs import validation
from envs.layouts import SceneLayout, get_layout
from envs.reward import RewardConfig

MODES = ("kinematic", "dynamic")
TASKS = ("tour", "random-goals")


_check = validation.check


def _default_robot() -> rb.RobotConfig:
    return rb.RobotConfig(distance_scale=12.0)


def _default_reward() -> RewardConfig:
    """``RewardConfig``'s default with the Euclidean distance (see ``SceneConfig``)."""
    return RewardConfig(distance="euclidean")


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """An E1/E2 env.

    Attributes:
      layout: the scene geometry (``envs.layouts.E1`` / ``E2``).
      mode: ``"kinematic"`` (exact arcs, geometric collisions) or ``"dynamic"``
        (``mjx.step`` physics with velocity servos).
      task: ``"tour"`` (S -> P1..P6 -> S) or ``"random-goals"``.
      robot, reward: the shared robot and reward configs (``envs/robot.py``,
        ``envs/reward.py``). The reward's distance must be Euclidean here:
        ``random-goals`` (training) draws each goal from 329 candidate points (E1/E2
        at ``goal_clearance = 1``), so a geodesic field per goal would cost about
        19 MB and several seconds at every env build; E2's movers would not be in a
        static field anyway; and the 13 boxes are convex and at least 1.8 m apart, so
        the straight line is a fair guide. The shaping stays exactly potential-based
        (policy-invariant); only its potential is less informed than on the grid maps.
      physics_substeps: ``mjx.step`` calls per action in dynamic mode (timestep =
        ``action_duration / physics_substeps``).
      servo_gain: velocity-servo stiffness as ``kv * timestep / mass``; the implicit
        integrator keeps any value stable and the tracking lag is ``1/(1+gain)`` of a
        speed change per physics step.
      solver_iterations, solver_ls_iterations: MJX constraint-solver limits (contacts
        only matter on the step that ends an episode).
      max_geom_pairs: MJX broad phase: per geom-type pair group, only this many
        candidate pairs nearest by bounding sphere reach the narrow phase (-1: all).
        A 12 m wall's bounding sphere covers half the arena, so the four walls can
        take four slots; the robot touches at most one box at a time (passages are
        >= 1.8 m) and a touched geom's bounding sphere always overlaps the robot, so
        7 leaves room for it and the two next nearest. Halves the collision cost.
      num_goals: targets per episode in ``random-goals``.
      min_goal_distance: a random target is drawn at least this far from the robot.
      goal_clearance: random starts and targets keep this distance from obstacles.
      mover_clearance: E2 capsules start at least this far (centre) from obstacles.
      mover_start_distance: ... and at least this far from the robot's start.
      crossing_share: the share of episodes (0..1) in which the first bouncing mover
        starts on a course that crosses the robot's straight line to its first target
        about when the robot would get there (``SceneMovers._crossing_mover``), instead
        of at a random place; a training distribution that makes encounters with a
        mover on a collision course common. 0: every mover at random (the scenes').
      auto_reset: start a fresh episode inside ``step`` when one ends.
    """

    layout: SceneLayout = dataclasses.field(default_factory=lambda: get_layout("e1"))
    mode: str = "kinematic"
    task: str = "tour"
    robot: rb.RobotConfig = dataclasses.field(default_factory=_default_robot)
    reward: RewardConfig = dataclasses.field(default_factory=_default_reward)
    physics_substeps: int = 8
    servo_gain: float = 50.0
    solver_iterations: int = 2
    solver_ls_iterations: int = 4
    max_geom_pairs: int = 7
    num_goals: int = 7
    min_goal_distance: float = 2.0
    goal_clearance: float = 1.0
    mover_clearance: float = 0.6
    mover_start_distance: float = 2.0
    crossing_share: float = 0.0
    auto_reset: bool = True
    # The tasks this config accepts (a subclass, e.g. envs.scene_random's, has others).
    tasks: ClassVar[tuple[str, ...]] = TASKS

    def __post_init__(self):
        _check(
            isinstance(self.layout, SceneLayout),
            f"layout must be a SceneLayout, got {self.layout!r}",
        )
        _check(self.mode in MODES, f"mode must be one of {MODES}, got {self.mode!r}")
        _check(self.task in self.tasks, f"task must be one of {self.tasks}, got {self.task!r}")
        _check(
            isinstance(self.robot, rb.RobotConfig),
            f"robot must be a RobotConfig, got {type(self.robot).__name__}",
        )
        _check(
            isinstance(self.reward, RewardConfig),
            f"reward must be a RewardConfig, got {type(self.reward).__name__}",
        )
        _check(
            not (self.reward.uses_distance and self.reward.distance == "geodesic"),
            "the MJX scenes have no geodesic distance field (random goals, moving "
            "obstacles); use the reward's distance='euclidean'",
        )
        _check(
            isinstance(self.physics_substeps, int) and self.physics_substeps >= 1,
            f"physics_substeps must be an int >= 1, got {self.physics_substeps!r}",
        )
        _check(self.servo_gain > 0, f"servo_gain must be > 0, got {self.servo_gain}")
        _check(
            isinstance(self.solver_iterations, int) and self.solver_iterations >= 1,
            f"solver_iterations must be an int >= 1, got {self.solver_iterations!r}",
        )
        _check(
            isinstance(self.solver_ls_iterations, int) and self.solver_ls_iterations >= 1,
            f"solver_ls_iterations must be an int >= 1, got {self.solver_ls_iterations!r}",
        )
        _check(
            isinstance(self.max_geom_pairs, int)
            and (self.max_geom_pairs == -1 or self.max_geom_pairs >= 1),
            f"max_geom_pairs must be -1 or an int >= 1, got {self.max_geom_pairs!r}",
        )
        _check(
            isinstance(self.num_goals, int) and self.num_goals >= 1,
            f"num_goals must be an int >= 1, got {self.num_goals!r}",
        )
        _check(
            self.min_goal_distance >= 0,
            f"min_goal_distance must be >= 0, got {self.min_goal_distance}",
        )
        _check(
            self.goal_clearance > self.robot.radius,
            f"goal_clearance must exceed the robot radius {self.robot.radius}, "
            f"got {self.goal_clearance}",
        )
        _check(
            self.mover_clearance >= self.layout.mover_radius * math.sqrt(2),
            f"mover_clearance must be >= mover_radius * sqrt(2) "
            f"({self.layout.mover_radius * math.sqrt(2):.3f}), got {self.mover_clearance}",
        )
        _check(
            self.mover_start_distance >= 0,
            f"mover_start_distance must be >= 0, got {self.mover_start_distance}",
        )
        _check(
            isinstance(self.crossing_share, int | float) and 0 <= self.crossing_share <= 1,
            f"crossing_share must be a share in [0, 1], got {self.crossing_share!r}",
        )
        _check(
            not self.crossing_share
            or (
                self.layout.mover_motion == "bounce"
                and self.layout.num_movers > self.layout.num_static_movers
            ),
            "crossing_share needs a bouncing mover drawn at random (e2's movers; not "
            "e2-patrol's segments, not a scene whose movers all stand still)",
        )
        _check(
            self.robot.radius < 0.9,
            f"robot.radius must be < 0.9 m to fit the 1.8 m passages, got {self.robot.radius}",
        )

    @property
    def physics_timestep(self) -> float:
        return self.robot.action_duration / self.physics_substeps

    @property
    def num_legs(self) -> int:
        """Targets per episode: the tour's ``P1..P6, S`` or ``num_goals``."""
        return len(self.layout.tour) if self.task == "tour" else self.num_goals


def default_config(name: str = "e1") -> SceneConfig:
    """The defaults of scene ``name`` ("e1", "e2", "e2-static" or "e2-patrol")."""
    return SceneConfig(layout=get_layout(name))


def default_e1_config() -> SceneConfig:
    return default_config("e1")


def default_e2_config() -> SceneConfig:
    return default_config("e2")


def default_e2_static_config() -> SceneConfig:
    return default_config("e2-static")


def default_e2_patrol_config() -> SceneConfig:
    return default_config("e2-patrol")
