"""The robot's configuration: body, actions, sensors and episode limits (``RobotConfig``).

``envs/robot.py`` holds what the robot does with it (kinematics, observation, one
transition) and re-exports these names, so ``envs.robot.RobotConfig`` is this class.
"""

from __future__ import annotations

import dataclasses
import math

from envs import validation
from envs.validation import check, check_field_types

# RobotConfig.max_episode_steps' default; with max_episode_time set it may stay so.
DEFAULT_MAX_EPISODE_STEPS = 800


@dataclasses.dataclass(frozen=True)
class RobotConfig:
    """The robot, its actions and sensors, and the episode limits (the paper's Table 2).

    Attributes:
      wheel_separation: ``W_p`` in metres, for wheel <-> body speed conversions.
      radius: body (a disc seen from above) radius in metres.
      speed: forward speed ``v`` of every action, m/s (unused when ``speeds`` is set).
      omegas: angular speed ``ω`` of each action, rad/s, REP-103 sign (left is +):
        forward, left, right, quick left, quick right.
      speeds: None (every action drives at ``speed``) or one forward speed per entry
        of ``omegas``, m/s, each >= 0 and at least one > 0 (a 0 is a stop, or a turn
        on the spot). ``action_set("paper-stop")`` gives the paper's five plus a stop.
      action_duration: seconds each action is held.
      num_substeps: collision checks along each action's arc (the last one is the end
        pose); 8 puts them 0.1 m apart at 0.8 m/s, so a 0.2 m disc can clip an
        obstacle corner by at most ~6 mm unseen.
      sensor_angles: range sensor directions relative to the heading, radians.
      max_range: sensor range cap in metres.
      range_noise_std: std of Gaussian noise added to the observed ranges, metres.
      goal_radius: the target is reached within this distance of its centre, metres.
      safe_distance: surface-to-obstacle clearance of the safe state, metres.
      max_episode_steps: time-out (truncation) after this many steps.
      distance_scale: the observed target distance is divided by this (metres); scenes
        set it to their size so the feature stays near [0, 1].
      range_frames: ``k >= 1``, how many range frames the observation holds (the
        current one and the ``k - 1`` before it, ``envs/robot.py``'s docstring).
      range_rate: whether the observation also holds each ray's range rate, the
        change of its (clipped, observed) range since the previous step over the
        largest change one step can show (``max_range``), in [-1, 1]: motion seen
        in one observation, which stacked frames only give implicitly.
      observe_pose: whether the observation also ends with the robot's own pose,
        ``(x / distance_scale, y / distance_scale, sin θ, cos θ)`` in the scene's frame:
        a localised robot (odometry or a map localiser), which the paper's is not.
      max_episode_time: None, or the time-out in seconds: the episode is truncated
        after ``round(max_episode_time / action_duration)`` steps. ``max_episode_steps``
        must then be left at its default (800) or equal that count.
        ``episode_step_limit`` is the step limit in force either way.
    """

    wheel_separation: float = 0.4
    radius: float = 0.2
    speed: float = 0.8
    omegas: tuple[float, ...] = (0.0, 0.5, -0.5, 1.0, -1.0)
    action_duration: float = 1.0
    num_substeps: int = 8
    sensor_angles: tuple[float, ...] = (-math.pi / 2, -math.pi / 4, 0.0, math.pi / 4, math.pi / 2)
    max_range: float = 4.0
    range_noise_std: float = 0.0
    goal_radius: float = 0.5
    safe_distance: float = 0.5
    max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS
    distance_scale: float = 10.0
    speeds: tuple[float, ...] | None = None
    range_frames: int = 1
    max_episode_time: float | None = None
    range_rate: bool = False
    observe_pose: bool = False

    def __post_init__(self):
        check_field_types(self)
        # Tuples keep the config hashable (it is a static argument of jitted code).
        object.__setattr__(self, "omegas", tuple(float(w) for w in self.omegas))
        object.__setattr__(self, "sensor_angles", tuple(float(a) for a in self.sensor_angles))
        if self.speeds is not None:
            object.__setattr__(self, "speeds", tuple(float(v) for v in self.speeds))
        check(
            self.wheel_separation > 0, f"wheel_separation must be > 0, got {self.wheel_separation}"
        )
        check(self.radius > 0, f"radius must be > 0, got {self.radius}")
        check(self.speed >= 0, f"speed must be >= 0, got {self.speed}")
        check(len(self.omegas) >= 1, "omegas must name at least one action")
        check(
            all(math.isfinite(w) for w in self.omegas), f"omegas must be finite, got {self.omegas}"
        )
        check(self.action_duration > 0, f"action_duration must be > 0, got {self.action_duration}")
        check(
            isinstance(self.num_substeps, int) and self.num_substeps >= 1,
            f"num_substeps must be an int >= 1, got {self.num_substeps!r}",
        )
        check(len(self.sensor_angles) >= 1, "sensor_angles must name at least one sensor")
        check(self.max_range > 0, f"max_range must be > 0, got {self.max_range}")
        check(
            self.range_noise_std >= 0, f"range_noise_std must be >= 0, got {self.range_noise_std}"
        )
        check(self.goal_radius > 0, f"goal_radius must be > 0, got {self.goal_radius}")
        check(self.safe_distance >= 0, f"safe_distance must be >= 0, got {self.safe_distance}")
        check(
            isinstance(self.max_episode_steps, int) and self.max_episode_steps >= 1,
            f"max_episode_steps must be an int >= 1, got {self.max_episode_steps!r}",
        )
        check(self.distance_scale > 0, f"distance_scale must be > 0, got {self.distance_scale}")
        validation.check_action_speeds(self)
        validation.int_at_least(self, "range_frames", 1)
        validation.boolean(self, "range_rate")
        validation.boolean(self, "observe_pose")
        validation.check_episode_time(self, DEFAULT_MAX_EPISODE_STEPS)

    @property
    def num_actions(self) -> int:
        return len(self.omegas)

    @property
    def num_sensors(self) -> int:
        return len(self.sensor_angles)

    @property
    def num_ranges(self) -> int:
        """``R = range_frames * S``: the range entries at the start of the observation."""
        return self.range_frames * self.num_sensors

    @property
    def num_rates(self) -> int:
        """``M``: the range-rate entries after the range frames (``S`` or 0)."""
        return self.num_sensors if self.range_rate else 0

    @property
    def past_frames(self) -> int:
        """Past scans the robot keeps between steps: ``k - 1``, and at least one for
        the range rate."""
        return max(self.range_frames - 1, 1 if self.range_rate else 0)

    @property
    def observation_size(self) -> int:
        return self.num_ranges + self.num_rates + 5 + (4 if self.observe_pose else 0)

    @property
    def action_speeds(self) -> tuple[float, ...]:
        """The forward speed ``v`` of each action, m/s (``speeds``, else ``speed`` each)."""
        return self.speeds if self.speeds is not None else (self.speed,) * self.num_actions

    @property
    def speed_scale(self) -> float:
        """The divisor of the observed previous ``v``: the largest action speed."""
        return max(max(self.action_speeds), 1e-12)

    @property
    def episode_step_limit(self) -> int:
        """The time-out in steps: ``max_episode_time`` in steps when set, else
        ``max_episode_steps``."""
        if self.max_episode_time is None:
            return self.max_episode_steps
        return validation.episode_time_steps(self.max_episode_time, self.action_duration)

    @property
    def max_abs_omega(self) -> float:
        return max(max(abs(w) for w in self.omegas), 1e-12)


def action_set(name: str, speed: float = 0.8) -> dict[str, tuple[float, ...] | None]:
    """``omegas`` and ``speeds`` of a named action set, as ``RobotConfig`` keywords:
    ``paper`` (the default five at ``speed``) or ``paper-stop`` (those and a stop)."""
    paper = (0.0, 0.5, -0.5, 1.0, -1.0)
    sets = {"paper": (paper, None), "paper-stop": ((*paper, 0.0), (speed,) * 5 + (0.0,))}
    check(name in sets, f"action set must be one of {sorted(sets)}, got {name!r}")
    return dict(zip(("omegas", "speeds"), sets[name], strict=True))
