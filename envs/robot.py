"""The shared differential-drive robot: kinematics, sensors, observation, path metrics.

Everything here is a pure, jittable function of arrays and knows nothing about the
world's geometry. A scene (the grid maps, the MJX arenas) supplies two callables,

- ``ranges_fn(pose [3] f32) -> [S] f32``: true sensor ranges in metres from the robot
  centre along the ``S`` sensor directions, capped at ``RobotConfig.max_range``;
- ``collides_fn(poses [K, 3] f32) -> [K] bool``: whether the robot disc overlaps an
  obstacle at each of the ``K`` sub-step poses of one action (the poses at times
  ``substep_times(config)``, i.e. ``t_k = k * duration / K`` for ``k = 1..K``);

and, optionally, ``distance_fn(pose [3] f32) -> [] f32``, the distance to the current
target that the reward's progress and shaping terms use (a grid map's geodesic
distance field; the straight line when it is not given). ``robot_step`` does the rest
(motion, reward, termination, path metrics). Units: metres, seconds, radians; pose
``(x, y, θ)`` with θ counter-clockwise from +x (REP-103: a left turn is +ω).

Conventions of one step (one action held for ``action_duration`` seconds):

- The pose follows the exact arc of the paper's eq. (3) with the turning radius
  ``v/ω``, which corrects the paper's eq. (2).
- Collisions are checked at ``num_substeps`` poses along the arc, so the robot cannot
  jump through a thin obstacle. On a collision the robot stops at the last sub-step
  pose found free (the start pose if the first one collides).
- The target counts as reached if the arc, up to that stopping time, comes within
  ``goal_radius`` of it (exact closest point of an arc, not only the end pose). A
  target reached before the first colliding sub-step wins: the step is a success and
  no collision penalty is paid.
- The safe state (the paper's S, eq. (19)) is judged on the true ranges at the new
  pose: ``min(ranges) - radius >= safe_distance``. The agent sees the noisy ranges.
- The reward is ``RewardConfig``'s, computed by ``reward_parts``: both are in
  ``envs/reward.py``, with every reward term (``RewardConfig``'s docstring gives the
  default and why). The observation's distance feature is always the straight line; a
  geodesic ``distance_fn`` only changes the reward's potential.

Observation layout (``O = R + 5`` float32 with ``R = k S`` range entries, ``k =
range_frames``, 1 by default; this is the one place it is defined):

====================  ========================================================
index                 content
====================  ========================================================
``0 .. R-1``          ranges / ``max_range``, in [0, 1] (noisy if noise > 0):
                      frame ``j`` (``j = 0..k-1``, entries ``jS .. jS+S-1``)
                      holds the ranges observed ``j`` steps ago (frame 0 the
                      current ones); after a reset every frame is the first
``R``                 distance to the target / ``distance_scale`` (eq. 17)
``R+1``, ``R+2``      ``sin θ'``, ``cos θ'``: bearing of the target relative to
                      the heading, ``atan2``-based (eq. 18 without its bug)
``R+3``, ``R+4``      previous action's ``v / max v``, ``ω / max|ω|`` (zeros
                      after a reset): the robot's "current speed"
====================  ========================================================

Path metrics (those of the paper's tables), accumulated per episode in ``PathMetrics``:

- *time* is steps × ``action_duration`` seconds (the time-out comes after
  ``RobotConfig.episode_step_limit`` steps);
- *path length* is the sum of the arc lengths actually travelled (a collision stops
  the robot at its last free sub-step);
- a *turn* is a maximal run of consecutive steps with ω ≠ 0 (left then right without
  a straight step in between is one turn);
- *average curvature* is the mean over steps of ``|ω| / v`` (rad/m; 0 when v = 0);
- *outcome* is running, success, collision or time-out.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from envs import validation
from envs.reward import RewardConfig, RewardParts, potential, reward_parts
from envs.validation import check, check_field_types

# Outcome codes of PathMetrics.outcome.
OUTCOME_RUNNING = 0
OUTCOME_SUCCESS = 1
OUTCOME_COLLISION = 2
OUTCOME_TIMEOUT = 3
OUTCOME_NAMES = ("running", "success", "collision", "timeout")

# RobotConfig.max_episode_steps' default; with max_episode_time set it may stay so.
DEFAULT_MAX_EPISODE_STEPS = 800

# Below this |ω| the arc formulas switch to their straight-line limit.
_OMEGA_EPS = 1e-6

RangesFn = Callable[[jax.Array], jax.Array]
CollidesFn = Callable[[jax.Array], jax.Array]
DistanceFn = Callable[[jax.Array], jax.Array]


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
        current one and the ``k - 1`` before it, module docstring).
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
    def observation_size(self) -> int:
        return self.num_ranges + 5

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


# ---------------------------------------------------------------------------
# Kinematics
# ---------------------------------------------------------------------------


def wheel_to_body(
    v_left: jax.Array, v_right: jax.Array, wheel_separation: float
) -> tuple[jax.Array, jax.Array]:
    """Wheel rim speeds -> body ``(v, ω)``: ``v = (v_r + v_l)/2``, ``ω = (v_r - v_l)/W_p``.

    (The paper's eq. (1) drops ``W_p``.) Any matching shapes, f32.
    """
    return (v_right + v_left) / 2, (v_right - v_left) / wheel_separation


def body_to_wheel(
    v: jax.Array, omega: jax.Array, wheel_separation: float
) -> tuple[jax.Array, jax.Array]:
    """Body ``(v, ω)`` -> wheel rim speeds ``(v_l, v_r) = (v - ω W_p/2, v + ω W_p/2)``."""
    half = omega * (wheel_separation / 2)
    return v - half, v + half


def action_table(config: RobotConfig) -> jax.Array:
    """``[A, 2]`` f32: ``(v, ω)`` of each discrete action."""
    pairs = zip(config.action_speeds, config.omegas, strict=True)
    return jnp.asarray([(v, w) for v, w in pairs], dtype=jnp.float32)


def action_velocity(config: RobotConfig, action: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``action: [...]`` int -> ``(v, ω)``, each ``[...]`` f32. Out-of-range actions clip."""
    table = action_table(config)
    vw = table[jnp.clip(action, 0, config.num_actions - 1)]
    return vw[..., 0], vw[..., 1]


def wrap_angle(angle: jax.Array) -> jax.Array:
    """Angle into [-π, π)."""
    return (angle + jnp.pi) % (2 * jnp.pi) - jnp.pi


def integrate_arc(pose: jax.Array, v: jax.Array, omega: jax.Array, duration) -> jax.Array:
    """Exact pose after holding ``(v, ω)`` for ``duration`` seconds (paper eq. (3)).

    The robot moves along a circle of radius ``v/ω``; the displacement is the chord,
    of length ``v t sinc(ω t / 2)`` along ``θ + ω t / 2``, which stays finite and exact
    as ``ω -> 0`` (a straight line), so no branch is needed.

    Args:
      pose: ``[..., 3]`` f32 ``(x, y, θ)``.
      v, omega: ``[...]`` f32 (broadcast against ``pose[..., 0]``).
      duration: ``[...]`` f32 or a Python float, seconds.
    Returns:
      ``[..., 3]`` f32, θ wrapped to [-π, π).
    """
    x, y, theta = pose[..., 0], pose[..., 1], pose[..., 2]
    turn = omega * duration
    # jnp.sinc is the normalised sinc, sin(πx)/(πx).
    chord = v * duration * jnp.sinc(turn / (2 * jnp.pi))
    mid = theta + turn / 2
    return jnp.stack(
        [x + chord * jnp.cos(mid), y + chord * jnp.sin(mid), wrap_angle(theta + turn)], axis=-1
    )


def substep_times(config: RobotConfig) -> jax.Array:
    """``[K]`` f32: ``t_k = k * duration / K``, ``k = 1..K`` (the last is the end pose)."""
    k = jnp.arange(1, config.num_substeps + 1, dtype=jnp.float32)
    return k * (config.action_duration / config.num_substeps)


def arc_poses(config: RobotConfig, pose: jax.Array, v: jax.Array, omega: jax.Array) -> jax.Array:
    """``[K, 3]`` f32 poses along one action's arc at ``substep_times(config)``.

    ``pose: [3]``, ``v, omega: []`` f32.
    """
    return integrate_arc(pose[None, :], v, omega, substep_times(config))


def arc_min_distance(
    pose: jax.Array, v: jax.Array, omega: jax.Array, duration: jax.Array, point: jax.Array
) -> jax.Array:
    """Exact smallest distance from ``point`` to the arc travelled in ``[0, duration]``.

    On a circle arc of centre ``c`` and radius ``|v/ω|`` the closest point to ``p`` is
    the one in the direction of ``p - c`` if the arc sweeps that direction, else an
    end point; the straight-line case (``|ω|`` tiny) is a point-segment distance.

    Args:
      pose: ``[3]`` f32 start pose; v, omega, duration: ``[]`` f32; point: ``[2]`` f32.
    Returns:
      ``[]`` f32 distance in metres.
    """
    start = pose[:2]
    end = integrate_arc(pose, v, omega, duration)[:2]
    end_dist = jnp.minimum(jnp.linalg.norm(point - start), jnp.linalg.norm(point - end))

    # Straight segment.
    seg = end - start
    seg_len2 = jnp.dot(seg, seg)
    along = jnp.clip(jnp.dot(point - start, seg) / jnp.maximum(seg_len2, 1e-12), 0.0, 1.0)
    line_dist = jnp.linalg.norm(point - (start + along * seg))

    # Circle arc; a safe ω keeps the unused branch finite under jnp.where.
    theta = pose[2]
    turning = jnp.abs(omega) > _OMEGA_EPS
    safe_omega = jnp.where(turning, omega, 1.0)
    rho = v / safe_omega  # signed radius; centre is to the left for rho > 0
    centre = start + rho * jnp.stack([-jnp.sin(theta), jnp.cos(theta)])
    offset = point - centre
    sign = jnp.sign(safe_omega)
    # Angle of the robot seen from the centre at t = 0, and how far it sweeps.
    angle0 = theta - sign * (jnp.pi / 2)
    angle_p = jnp.arctan2(offset[1], offset[0])
    swept = (sign * (angle_p - angle0)) % (2 * jnp.pi)
    inside = swept <= jnp.abs(safe_omega) * duration
    circle_dist = jnp.abs(jnp.linalg.norm(offset) - jnp.abs(rho))
    arc_dist = jnp.where(inside, jnp.minimum(circle_dist, end_dist), end_dist)
    return jnp.where(turning, arc_dist, line_dist)


# ---------------------------------------------------------------------------
# Sensors and observation
# ---------------------------------------------------------------------------


def sensor_world_angles(config: RobotConfig, pose: jax.Array) -> jax.Array:
    """``pose: [..., 3]`` -> ``[..., S]`` f32 world angles of the sensor rays."""
    offsets = jnp.asarray(config.sensor_angles, dtype=jnp.float32)
    return pose[..., 2:3] + offsets


def noisy_ranges(config: RobotConfig, ranges: jax.Array, key: jax.Array) -> jax.Array:
    """``ranges: [S]`` f32 -> observed ranges: plus N(0, std²), clipped to [0, max_range]."""
    if config.range_noise_std == 0.0:
        return ranges
    noise = config.range_noise_std * jax.random.normal(key, ranges.shape, dtype=ranges.dtype)
    return jnp.clip(ranges + noise, 0.0, config.max_range)


def target_distance(pose: jax.Array, target: jax.Array) -> jax.Array:
    """Eq. (17): ``pose: [..., 3]``, ``target: [..., 2]`` -> ``[...]`` f32 metres."""
    return jnp.linalg.norm(target - pose[..., :2], axis=-1)


def target_bearing(pose: jax.Array, target: jax.Array) -> jax.Array:
    """Eq. (18) done right: target direction minus heading, ``[...]`` f32 in [-π, π)."""
    delta = target - pose[..., :2]
    return wrap_angle(jnp.arctan2(delta[..., 1], delta[..., 0]) - pose[..., 2])


def observation(
    config: RobotConfig,
    pose: jax.Array,
    target: jax.Array,
    ranges: jax.Array,
    last_velocity: jax.Array,
) -> jax.Array:
    """The agent's observation; the layout is in this module's docstring.

    Args:
      pose: ``[3]`` f32; target: ``[2]`` f32; ranges: ``[R]`` f32 metres (as seen,
      i.e. noisy), ``R = k S``: the ``k = range_frames`` frames newest first
      (``range_stack``; the ``[S]`` current ranges when ``k = 1``); last_velocity:
      ``[2]`` f32 previous action's ``(v, ω)``.
    Returns:
      ``[O]`` f32 with ``O = R + 5``.
    """
    bearing = target_bearing(pose, target)
    speed_scale = jnp.asarray([config.speed_scale, config.max_abs_omega], jnp.float32)
    return jnp.concatenate(
        [
            jnp.clip(ranges / config.max_range, 0.0, 1.0),
            (target_distance(pose, target) / config.distance_scale)[None],
            jnp.sin(bearing)[None],
            jnp.cos(bearing)[None],
            last_velocity / speed_scale,
        ]
    ).astype(jnp.float32)


def range_stack(ranges: jax.Array, frames: jax.Array | None) -> jax.Array:
    """The observation's range block ``[k S]``: the current ``ranges [S]``, then the
    past ``frames [k-1, S]`` (``RobotState.frames``, newest first; None when ``k = 1``)."""
    return ranges if frames is None else jnp.concatenate([ranges, frames.reshape(-1)])


def is_safe(config: RobotConfig, ranges: jax.Array) -> jax.Array:
    """Safe state S: smallest range minus the body radius >= safe distance. ``[S] -> []`` bool."""
    return jnp.min(ranges, axis=-1) - config.radius >= config.safe_distance


# ---------------------------------------------------------------------------
# Path metrics
# ---------------------------------------------------------------------------


class PathMetrics(NamedTuple):
    """Per-episode path metrics; definitions in the module docstring.

    num_steps: ``[]`` i32; path_length: ``[]`` f32 metres; num_turns: ``[]`` i32;
    curvature_sum: ``[]`` f32 sum of ``|ω|/v``; outcome: ``[]`` i32 (``OUTCOME_*``).
    """

    num_steps: jax.Array
    path_length: jax.Array
    num_turns: jax.Array
    curvature_sum: jax.Array
    outcome: jax.Array

    @classmethod
    def zeros(cls) -> PathMetrics:
        i0, f0 = jnp.zeros((), jnp.int32), jnp.zeros((), jnp.float32)
        return cls(i0, f0, i0, f0, jnp.full((), OUTCOME_RUNNING, jnp.int32))


def update_path_metrics(
    metrics: PathMetrics,
    *,
    v: jax.Array,
    omega: jax.Array,
    omega_tm1: jax.Array,
    travelled: jax.Array,
    outcome: jax.Array,
) -> PathMetrics:
    """Add one step: ``v, omega, omega_tm1, travelled`` ``[]`` f32; ``outcome`` ``[]`` i32.

    A turn is counted when a run of ω ≠ 0 starts (ω_tm1 = 0 at an episode's start).
    """
    turning = omega != 0
    starts_turn = turning & (omega_tm1 == 0)
    curvature = jnp.where(v > 0, jnp.abs(omega) / jnp.where(v > 0, v, 1.0), 0.0)
    return PathMetrics(
        num_steps=metrics.num_steps + 1,
        path_length=metrics.path_length + travelled,
        num_turns=metrics.num_turns + starts_turn.astype(jnp.int32),
        curvature_sum=metrics.curvature_sum + curvature,
        outcome=outcome.astype(jnp.int32),
    )


def elapsed_time(config: RobotConfig, metrics: PathMetrics) -> jax.Array:
    """Episode time in seconds: steps × action duration. ``[...]`` f32."""
    return metrics.num_steps.astype(jnp.float32) * config.action_duration


def average_curvature(metrics: PathMetrics) -> jax.Array:
    """Mean ``|ω| / v`` over the steps (rad/m), 0 for an empty episode. ``[...]`` f32."""
    steps = metrics.num_steps.astype(jnp.float32)
    return jnp.where(steps > 0, metrics.curvature_sum / jnp.maximum(steps, 1.0), 0.0)


# ---------------------------------------------------------------------------
# One transition, geometry supplied by the scene
# ---------------------------------------------------------------------------


class RobotState(NamedTuple):
    """What the robot carries between steps.

    pose: ``[3]`` f32; velocity: ``[2]`` f32 ``(v, ω)`` of the previous action (zeros
    after a reset); distance: ``[]`` f32 to the current target, the ``d`` of the
    progress and shaping terms (geodesic or Euclidean, as the scene's ``distance_fn``
    gives it); safe: ``[]`` bool safe state at ``pose``; metrics: ``PathMetrics`` of
    the episode so far; frames: ``[k-1, S]`` f32 the observed (noisy) ranges of the
    last ``k - 1`` steps, newest first, for the next observation's range frames
    (``k = range_frames``); None when ``k = 1`` (no leaf, so the state's pytree is
    the one-frame robot's).
    """

    pose: jax.Array
    velocity: jax.Array
    distance: jax.Array
    safe: jax.Array
    metrics: PathMetrics
    frames: jax.Array | None = None


class StepResult(NamedTuple):
    """Output of ``robot_step``; every field is for one robot (vmap for batches).

    state: the new ``RobotState``; obs: ``[O]`` f32; reward: ``[]`` f32; parts:
    ``RewardParts``; terminated: ``[]`` bool (collision or success: no bootstrap);
    truncated: ``[]`` bool (time-out without termination: bootstrap); collided,
    reached: ``[]`` bool; ranges: ``[R]`` f32 the observation's range frames in metres
    (``range_stack``: the observed, noisy ranges at the new pose, then the past
    frames), so a scene that switches targets can rebuild the observation.
    """

    state: RobotState
    obs: jax.Array
    reward: jax.Array
    parts: RewardParts
    terminated: jax.Array
    truncated: jax.Array
    collided: jax.Array
    reached: jax.Array
    ranges: jax.Array


def _distance(distance_fn: DistanceFn | None, pose: jax.Array, target: jax.Array) -> jax.Array:
    if distance_fn is None:
        return target_distance(pose, target)
    return jnp.asarray(distance_fn(pose), jnp.float32)


def robot_reset(
    config: RobotConfig,
    pose: jax.Array,
    target: jax.Array,
    key: jax.Array,
    ranges_fn: RangesFn,
    distance_fn: DistanceFn | None = None,
) -> tuple[RobotState, jax.Array]:
    """Start an episode at ``pose [3]`` with ``target [2]``; returns the state and ``[O]`` obs.

    ``distance_fn(pose [3]) -> []``: the reward's distance to ``target`` (default the
    Euclidean one); see ``robot_step``.
    """
    pose = pose.astype(jnp.float32)
    target = target.astype(jnp.float32)
    ranges = ranges_fn(pose)
    velocity = jnp.zeros((2,), jnp.float32)
    seen = noisy_ranges(config, ranges, key)
    past = config.range_frames - 1
    # Every past frame is the first one.
    frames = None if past == 0 else jnp.broadcast_to(seen, (past, seen.shape[-1]))
    state = RobotState(
        pose=pose,
        velocity=velocity,
        distance=_distance(distance_fn, pose, target),
        safe=is_safe(config, ranges),
        metrics=PathMetrics.zeros(),
        frames=frames,
    )
    obs = observation(config, pose, target, range_stack(seen, frames), velocity)
    return state, obs


def retarget(
    state: RobotState, target: jax.Array, distance_fn: DistanceFn | None = None
) -> RobotState:
    """Point the distance terms at a new target (after a waypoint of a tour is reached).

    ``distance_fn``: the new target's distance function (default Euclidean).
    """
    return state._replace(distance=_distance(distance_fn, state.pose, target))


def continue_after_waypoint(
    reward: RewardConfig, out: StepResult, new_distance: jax.Array, switched: jax.Array
) -> StepResult:
    """``out`` of a step that reached a target which, where ``switched``, was a waypoint.

    ``robot_step`` ends the episode on a reached target, so its shaping term used
    ``Φ(s') = 0``. Where the task goes on to a new target instead, ``s'`` is a live
    state whose potential is the new target's: this adds ``γ Φ_new(s')`` to the
    shaping term (so ``F = γ Φ_new(s') - Φ_old(s)``; no spike on the next step,
    whose ``Φ(s)`` is the same ``Φ_new(s')``) and stores ``new_distance`` (``[]`` f32,
    ``s'`` to the new target) in the state.
    """
    bonus = jnp.where(switched, reward.shaping_gamma * potential(reward, new_distance), 0.0)
    parts = out.parts._replace(shaping=(out.parts.shaping + bonus).astype(jnp.float32))
    state = out.state._replace(
        distance=jnp.where(switched, new_distance, out.state.distance).astype(jnp.float32)
    )
    return out._replace(state=state, parts=parts, reward=parts.total())


def robot_step(
    config: RobotConfig,
    reward: RewardConfig,
    state: RobotState,
    action: jax.Array,
    target: jax.Array,
    key: jax.Array,
    ranges_fn: RangesFn,
    collides_fn: CollidesFn,
    distance_fn: DistanceFn | None = None,
) -> StepResult:
    """One action of one robot; conventions in the module docstring.

    Args:
      config, reward: static configs.
      state: ``RobotState`` before the action.
      action: ``[]`` int index into ``config.omegas``.
      target: ``[2]`` f32 current target.
      key: PRNG key for the range noise.
      ranges_fn: ``pose [3] -> [S]`` true ranges in metres.
      collides_fn: ``poses [K, 3] -> [K] bool``, ``K = config.num_substeps``.
      distance_fn: ``pose [3] -> []`` f32, the distance to ``target`` that the
        progress and shaping terms use (a scene's geodesic field); default Euclidean.
    Returns:
      ``StepResult``. Its ``state.metrics.outcome`` is set once the episode ends.
    """
    v, omega = action_velocity(config, action)
    poses = arc_poses(config, state.pose, v, omega)  # [K, 3]
    hits = collides_fn(poses)  # [K] bool
    collided_any = jnp.any(hits)
    first_hit = jnp.argmax(hits)  # index of the first colliding sub-step
    times = substep_times(config)
    # Time of the last sub-step found free (0 if the first collides).
    stop_time = jnp.where(
        collided_any, jnp.where(first_hit > 0, times[jnp.maximum(first_hit - 1, 0)], 0.0), times[-1]
    )
    stop_pose = jnp.where(
        collided_any,
        jnp.where(first_hit > 0, poses[jnp.maximum(first_hit - 1, 0)], state.pose),
        poses[-1],
    )
    target = target.astype(jnp.float32)
    reached = arc_min_distance(state.pose, v, omega, stop_time, target) <= config.goal_radius
    return finish_step(
        config,
        reward,
        state,
        v=v,
        omega=omega,
        stop_pose=stop_pose,
        collided_any=collided_any,
        reached=reached,
        travelled=jnp.abs(v) * stop_time,
        target=target,
        key=key,
        ranges_fn=ranges_fn,
        distance_fn=distance_fn,
    )


def finish_step(
    config: RobotConfig,
    reward: RewardConfig,
    state: RobotState,
    *,
    v: jax.Array,
    omega: jax.Array,
    stop_pose: jax.Array,
    collided_any: jax.Array,
    reached: jax.Array,
    travelled: jax.Array,
    target: jax.Array,
    key: jax.Array,
    ranges_fn: RangesFn,
    distance_fn: DistanceFn | None = None,
) -> StepResult:
    """The rules shared by every way of moving the robot, once the motion is known.

    A scene computes where the action left the robot (``stop_pose`` [3], the last
    collision-free sub-step), whether any sub-step collided (``collided_any`` []),
    whether the target was reached along the way (``reached`` []; it wins over a later
    collision) and the distance ``travelled`` []; this applies the reward, safe state,
    termination, time-out, path metrics and observation. ``robot_step`` uses it for
    the exact arc, the MJX dynamic mode for physics poses; ``distance_fn`` is
    ``robot_step``'s. Everything after ``state`` is keyword-only.
    """
    collided = collided_any & ~reached

    true_ranges = ranges_fn(stop_pose)
    safe_t = is_safe(config, true_ranges)
    distance_t = _distance(distance_fn, stop_pose, target)
    parts = reward_parts(
        reward,
        collided=collided,
        reached=reached,
        safe_tm1=state.safe,
        safe_t=safe_t,
        distance_tm1=state.distance,
        distance_t=distance_t,
    )

    terminated = collided | reached
    steps_t = state.metrics.num_steps + 1
    truncated = (steps_t >= config.episode_step_limit) & ~terminated
    outcome = jnp.select(
        [reached, collided, truncated],
        [OUTCOME_SUCCESS, OUTCOME_COLLISION, OUTCOME_TIMEOUT],
        OUTCOME_RUNNING,
    ).astype(jnp.int32)
    metrics = update_path_metrics(
        state.metrics,
        v=v,
        omega=omega,
        omega_tm1=state.velocity[1],
        travelled=travelled,
        outcome=outcome,
    )
    velocity = jnp.stack([v, omega]).astype(jnp.float32)
    seen = noisy_ranges(config, true_ranges, key)
    past = config.range_frames - 1
    check((past > 0) == (state.frames is not None), f"RobotState.frames: {past} frames needed")
    stack = range_stack(seen, state.frames)
    # The next step's past frames: this one's first k - 1.
    frames = None if past == 0 else stack[: past * seen.shape[-1]].reshape(past, -1)
    new_state = RobotState(stop_pose, velocity, distance_t, safe_t, metrics, frames)
    return StepResult(
        state=new_state,
        obs=observation(config, stop_pose, target, stack, velocity),
        reward=parts.total(),
        parts=parts,
        terminated=terminated,
        truncated=truncated,
        collided=collided,
        reached=reached,
        ranges=stack,
    )


def where_done(done: jax.Array, reset_tree, step_tree):
    """Per-leaf ``where(done, reset, step)``: the auto-reset select, for ``[]`` bool ``done``.

    Works for one env; vmap it (or pass a broadcastable ``done``) for batches.
    """
    return jax.tree.map(
        lambda r, s: jnp.where(jnp.reshape(done, done.shape + (1,) * (s.ndim - done.ndim)), r, s),
        reset_tree,
        step_tree,
    )
