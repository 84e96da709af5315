"""The shared differential-drive robot: kinematics, sensors, observation, path metrics.

The configuration lives in ``envs/robot_config.py``, the pure arc geometry in
``envs/kinematics.py`` and the path metrics in ``envs/path_metrics.py``; this module
re-exports their names, so ``envs.robot`` stays the one API of the robot.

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

Observation layout (``O = R + M + 5 + P`` float32 with ``R = k S`` range entries, ``k =
range_frames``, 1 by default, ``M = S`` range rates with ``range_rate``, else 0, and
``P = 4`` pose entries with ``observe_pose``, else 0; this is the one place it is
defined):

====================  ========================================================
index                 content
====================  ========================================================
``0 .. R-1``          ranges / ``max_range``, in [0, 1] (noisy if noise > 0):
                      frame ``j`` (``j = 0..k-1``, entries ``jS .. jS+S-1``)
                      holds the ranges observed ``j`` steps ago (frame 0 the
                      current ones); after a reset every frame is the first
``R .. R+M-1``        range rates: ray ``i``'s frame-0 entry minus the entry
                      it had one step before, in [-1, 1] (the change in
                      metres over ``max_range``; 0 after a reset)
``R+M``               distance to the target / ``distance_scale`` (eq. 17)
``R+M+1``, ``+2``     ``sin θ'``, ``cos θ'``: bearing of the target relative to
                      the heading, ``atan2``-based (eq. 18 without its bug)
``R+M+3``, ``+4``     previous action's ``v / max v``, ``ω / max|ω|`` (zeros
                      after a reset): the robot's "current speed"
``R+M+5 .. +8``       with ``observe_pose``: ``x / distance_scale``,
                      ``y / distance_scale``, ``sin θ``, ``cos θ`` of the pose
====================  ========================================================

The robot keeps ``RobotConfig.past_frames`` past scans (``k - 1``, at least one with
the range rate) in ``RobotState.frames``; the rate is computed from the scaled,
clipped entries, so it is exactly what a reader of two consecutive observations' first
frames would compute.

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

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from envs.kinematics import (  # noqa: F401  (re-exported: envs.robot is the robot's API)
    arc_min_distance,
    body_to_wheel,
    integrate_arc,
    wheel_to_body,
    wrap_angle,
)
from envs.path_metrics import (  # noqa: F401  (re-exported)
    OUTCOME_COLLISION,
    OUTCOME_NAMES,
    OUTCOME_RUNNING,
    OUTCOME_SUCCESS,
    OUTCOME_TIMEOUT,
    PathMetrics,
    average_curvature,
    elapsed_time,
    update_path_metrics,
)
from envs.reward import RewardConfig, RewardParts, potential, reward_parts
from envs.robot_config import DEFAULT_MAX_EPISODE_STEPS, RobotConfig, action_set  # noqa: F401
from envs.validation import check

RangesFn = Callable[[jax.Array], jax.Array]
CollidesFn = Callable[[jax.Array], jax.Array]
DistanceFn = Callable[[jax.Array], jax.Array]


# ---------------------------------------------------------------------------
# Kinematics
# ---------------------------------------------------------------------------


def action_table(config: RobotConfig) -> jax.Array:
    """``[A, 2]`` f32: ``(v, ω)`` of each discrete action."""
    pairs = zip(config.action_speeds, config.omegas, strict=True)
    return jnp.asarray([(v, w) for v, w in pairs], dtype=jnp.float32)


def action_velocity(config: RobotConfig, action: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``action: [...]`` int -> ``(v, ω)``, each ``[...]`` f32. Out-of-range actions clip."""
    table = action_table(config)
    vw = table[jnp.clip(action, 0, config.num_actions - 1)]
    return vw[..., 0], vw[..., 1]


def substep_times(config: RobotConfig) -> jax.Array:
    """``[K]`` f32: ``t_k = k * duration / K``, ``k = 1..K`` (the last is the end pose)."""
    k = jnp.arange(1, config.num_substeps + 1, dtype=jnp.float32)
    return k * (config.action_duration / config.num_substeps)


def arc_poses(config: RobotConfig, pose: jax.Array, v: jax.Array, omega: jax.Array) -> jax.Array:
    """``[K, 3]`` f32 poses along one action's arc at ``substep_times(config)``.

    ``pose: [3]``, ``v, omega: []`` f32.
    """
    return integrate_arc(pose[None, :], v, omega, substep_times(config))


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
      pose: ``[3]`` f32; target: ``[2]`` f32; ranges: ``[(P + 1) S]`` f32 metres (as
      seen, i.e. noisy): the current scan and the ``P = past_frames`` kept ones, newest
      first (``range_stack``; the ``[S]`` current ranges when ``P = 0``);
      last_velocity: ``[2]`` f32 previous action's ``(v, ω)``.
    Returns:
      ``[O]`` f32 with ``O = R + M + 5``, and 4 more with ``observe_pose``.
    """
    bearing = target_bearing(pose, target)
    speed_scale = jnp.asarray([config.speed_scale, config.max_abs_omega], jnp.float32)
    scaled = jnp.clip(ranges / config.max_range, 0.0, 1.0)
    s = config.num_sensors
    rates = scaled[:s] - scaled[s : 2 * s] if config.range_rate else scaled[:0]
    return jnp.concatenate(
        [
            scaled[: config.num_ranges],
            rates,
            (target_distance(pose, target) / config.distance_scale)[None],
            jnp.sin(bearing)[None],
            jnp.cos(bearing)[None],
            last_velocity / speed_scale,
            own_pose(config, pose),
        ]
    ).astype(jnp.float32)


def own_pose(config: RobotConfig, pose: jax.Array) -> jax.Array:
    """The observation's last entries: ``[4]`` ``(x / d, y / d, sin θ, cos θ)`` with
    ``d = distance_scale`` when ``observe_pose``, else ``[0]``."""
    if not config.observe_pose:
        return jnp.zeros((0,), jnp.float32)
    xy = pose[:2] / config.distance_scale
    return jnp.concatenate([xy, jnp.sin(pose[2])[None], jnp.cos(pose[2])[None]])


def range_stack(ranges: jax.Array, frames: jax.Array | None) -> jax.Array:
    """The kept scans ``[(P + 1) S]``: the current ``ranges [S]``, then the past
    ``frames [P, S]`` (``RobotState.frames``, newest first; None when ``P = 0``)."""
    return ranges if frames is None else jnp.concatenate([ranges, frames.reshape(-1)])


def is_safe(config: RobotConfig, ranges: jax.Array) -> jax.Array:
    """Safe state S: smallest range minus the body radius >= safe distance. ``[S] -> []`` bool."""
    return jnp.min(ranges, axis=-1) - config.radius >= config.safe_distance


# ---------------------------------------------------------------------------
# One transition, geometry supplied by the scene
# ---------------------------------------------------------------------------


class RobotState(NamedTuple):
    """What the robot carries between steps.

    pose: ``[3]`` f32; velocity: ``[2]`` f32 ``(v, ω)`` of the previous action (zeros
    after a reset); distance: ``[]`` f32 to the current target, the ``d`` of the
    progress and shaping terms (geodesic or Euclidean, as the scene's ``distance_fn``
    gives it); safe: ``[]`` bool safe state at ``pose``; metrics: ``PathMetrics`` of
    the episode so far; frames: ``[P, S]`` f32 the observed (noisy) ranges of the
    last ``P = past_frames`` steps, newest first, for the next observation's range
    frames and rates; None when ``P = 0`` (no leaf, so the state's pytree is the
    one-frame robot's).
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
    reached: ``[]`` bool; ranges: ``[(P + 1) S]`` f32 the kept scans in metres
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
    past = config.past_frames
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
    past = config.past_frames
    check((past > 0) == (state.frames is not None), f"RobotState.frames: {past} frames needed")
    stack = range_stack(seen, state.frames)
    # The next step's past frames: the first P scans of this one's stack.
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
