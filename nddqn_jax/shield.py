"""A sensor-only safety layer over a discrete policy: mask the actions after which every
continuation runs into what the range sensors see.

The layer reads nothing but the current observation's ranges (the first ``S`` entries,
``ranges / max_range``; docs/observation.md) and the robot's own description (sensor
angles, body radius, each action's ``(v, ω)``). It predicts, in the robot's frame, every
sequence of ``depth`` actions, each held for ``horizon`` seconds, sampled at
``num_points`` times per action, and measures each sequence's clearance to every
observed hit point ``p_j = r_j (cos φ_j, sin φ_j)`` (a beam that reads ``max_range``
saw nothing and is ignored):

    clearance(sequence) = min_{k, j} ( |q_k - p_j| - radius - obstacle_speed * t_k )

over its sample positions ``q_k`` at times ``t_k`` from now. The ``obstacle_speed * t_k``
term allows for the hit point moving straight at the robot at up to ``obstacle_speed``
m/s (a moving obstacle the sensors cannot tell from a wall). An action's clearance is
the best clearance of the sequences that start with it: with the paper's actions the
robot never stops, so an action is only as safe as the best way on after it. An action
is *allowed* when its clearance is at least ``margin``; the layer acts greedily among the
allowed actions (the first index on a tie, as ``argmax``) and, when none is allowed,
takes the action with the most clearance. With no hit point at all every action is
allowed and the policy's own choice stands.

The same arithmetic runs in JAX (training and evaluation, ``clearance(..., xp=jnp)``),
in numpy (``nddqn_jax.export.Policy``, no JAX) and as ONNX nodes (``onnx_nodes``), so an
exported policy takes the same actions as the evaluated one (tests/test_shield.py).
This module imports numpy only; the caller passes ``jax.numpy`` as ``xp``.

**Tracking** (``ShieldConfig.track``). From one scan a wall and a capsule look alike,
so the worst case above must be assumed of every hit, walls included. With ``track``
the layer keeps the previous scan and the action held since (``scan_motion.ScanMemory``)
and estimates each hit's velocity from the two scans (`nddqn_jax.scan_motion`; at most
``obstacle_speed``). Each hit counts both where it is and where its velocity takes it,
``p_j + v_j t_k``, with an allowance that grows at ``track_spread`` m/s for the
estimate's error. A hit with no match (it came into view, or the episode's first step)
has no velocity: it is taken as standing until the next scan measures it. The
memory makes the layer stateful: `make_tracking_policy` for jitted evaluation,
``nddqn_jax.export.Policy`` keeps it per call sequence in numpy. ONNX graphs hold no
memory, so a tracking layer is not exported to ONNX.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import numpy as np

from nddqn_jax import scan_motion

# Clearance of an action when no beam returned anything (metres): larger than any
# clearance a hit could give, so the policy's own choice stands.
NO_HIT = 1.0e3
# A normalised range at or above this is a beam that saw nothing.
NO_RETURN = 1.0 - 1.0e-6


@dataclasses.dataclass(frozen=True)
class ShieldConfig:
    """The safety layer's prediction (module docstring).

    Attributes:
      horizon: seconds each action of a predicted sequence is held.
      num_points: sample times along each action's arc.
      margin: metres of clearance an action must keep to be allowed.
      obstacle_speed: m/s at which a hit point may approach the robot.
      depth: actions per predicted sequence (1: the action alone).
      track: estimate each hit's velocity from the previous scan (module docstring).
      track_gate: metres beyond ``obstacle_speed * interval`` within which a hit
        matches the previous scan.
      track_link: neighbouring hits closer than this (metres) are one surface.
      track_spread: m/s at which every hit's allowance grows in tracking mode (the
        velocity estimate's error), in place of ``obstacle_speed``.
    """

    horizon: float = 1.0
    num_points: int = 8
    margin: float = 0.05
    obstacle_speed: float = 0.4
    depth: int = 1
    track: bool = False
    track_gate: float = 0.2
    track_link: float = 0.8
    track_spread: float = 0.1

    def __post_init__(self):
        checks = (
            (
                math.isfinite(self.horizon) and self.horizon > 0,
                f"horizon must be > 0 s, got {self.horizon}",
            ),
            (
                isinstance(self.num_points, int) and self.num_points >= 1,
                f"num_points must be an int >= 1, got {self.num_points!r}",
            ),
            (
                math.isfinite(self.margin),
                f"margin must be a finite number of metres, got {self.margin}",
            ),
            (
                math.isfinite(self.obstacle_speed) and self.obstacle_speed >= 0,
                f"obstacle_speed must be >= 0 m/s, got {self.obstacle_speed}",
            ),
            (
                isinstance(self.depth, int) and 1 <= self.depth <= 4,
                f"depth must be an int in 1..4, got {self.depth!r}",
            ),
            (isinstance(self.track, bool), f"track must be a bool, got {self.track!r}"),
            (
                math.isfinite(self.track_gate) and self.track_gate >= 0,
                f"track_gate must be >= 0 m, got {self.track_gate}",
            ),
            (
                math.isfinite(self.track_link) and self.track_link > 0,
                f"track_link must be > 0 m, got {self.track_link}",
            ),
            (
                math.isfinite(self.track_spread) and self.track_spread >= 0,
                f"track_spread must be >= 0 m/s, got {self.track_spread}",
            ),
        )
        for ok, message in checks:
            if not ok:
                raise ValueError(message)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


# The tracking layer's setting that E2's evaluation chose on its validation bank
# (docs/safety.md): depth-3 sequences of 1 s actions, a 5 cm margin, hits tracked between
# scans with a 0.1 m/s allowance, and the hits' speed capped at E2's movers' 0.4 m/s.
TRACKING = {"depth": 3, "horizon": 1.0, "margin": 0.05, "track": True, "track_spread": 0.1}
TRACKING_SPEED = 0.4


def tracking_config(obstacle_speed: float = TRACKING_SPEED) -> ShieldConfig:
    """`TRACKING` as a `ShieldConfig` (default ``num_points``) with the speed cap
    ``obstacle_speed`` (ValueError when negative)."""
    return ShieldConfig(**TRACKING, obstacle_speed=float(obstacle_speed))


class ShieldTables(NamedTuple):
    """What the layer precomputes for one robot (float32 numpy arrays).

    dirs: ``[S, 2]`` unit vectors of the beams in the robot frame; arc: ``[Q, D K, 2]``
    the predicted positions of each of the ``Q = A^D`` action sequences (first action
    slowest: sequence ``q`` starts with action ``q // A^(D-1)``); allowance: ``[D K]``
    ``radius + obstacle_speed * t_k``; max_range: metres; margin: metres; num_actions:
    ``A``. The tracking mode's fields: times ``[D K]`` ``t_k``; radius; obstacle_speed;
    interval (the robot's action duration, s); step_shift ``[A, 2]`` and step_turn
    ``[A]`` (one interval's motion, `scan_motion.step_motion`); track; gate (metres, the
    whole match distance); link; spread.
    """

    dirs: np.ndarray
    arc: np.ndarray
    allowance: np.ndarray
    max_range: float
    margin: float
    num_actions: int
    times: np.ndarray | None = None
    radius: float = 0.0
    obstacle_speed: float = 0.0
    interval: float = 1.0
    step_shift: np.ndarray | None = None
    step_turn: np.ndarray | None = None
    track: bool = False
    gate: float = 0.0
    link: float = 0.0
    spread: float = 0.0

    @property
    def num_sensors(self) -> int:
        return int(self.dirs.shape[0])

    @property
    def num_sequences(self) -> int:
        return int(self.arc.shape[0])


def arc_points(speeds, omegas, times) -> np.ndarray:
    """``[A, K, 2]`` float64 positions in the robot frame (x ahead, y left) after holding
    action ``a`` = ``(speeds[a], omegas[a])`` for each of ``times [K]`` seconds from
    the origin: the exact arc ``(v/ω sin ωt, v/ω (1 - cos ωt))``, a line when ω = 0."""
    v = np.asarray(speeds, np.float64)[:, None]
    w = np.asarray(omegas, np.float64)[:, None]
    t = np.asarray(times, np.float64)[None, :]
    turning = np.abs(w) > 1e-9
    safe_w = np.where(turning, w, 1.0)
    x = np.where(turning, v / safe_w * np.sin(safe_w * t), v * t)
    y = np.where(turning, v / safe_w * (1.0 - np.cos(safe_w * t)), 0.0)
    return np.stack([x, y], axis=-1)


def sequence_points(speeds, omegas, horizon: float, num_points: int, depth: int):
    """``(points [A^D, D K, 2], times [D K])`` float64: the robot-frame positions along
    every sequence of ``depth`` actions (each held ``horizon`` s, sampled at ``num_points``
    times), the first action slowest, and the time from now of each sample."""
    step_times = horizon * np.arange(1, num_points + 1) / num_points
    arcs = arc_points(speeds, omegas, step_times)  # [A, K, 2] from the origin
    ends = arc_points(speeds, omegas, [horizon])[:, 0]  # [A, 2]
    turns = np.asarray(omegas, np.float64) * horizon  # heading change per action
    num_actions = len(omegas)
    points = []
    for sequence in np.ndindex(*(num_actions,) * depth):
        xy, heading, track = np.zeros(2), 0.0, []
        for action in sequence:
            rot = np.asarray([[math.cos(heading), -math.sin(heading)],
                              [math.sin(heading), math.cos(heading)]])  # fmt: skip
            track.append(xy + arcs[action] @ rot.T)
            xy = xy + rot @ ends[action]
            heading += turns[action]
        points.append(np.concatenate(track, axis=0))
    times = np.concatenate([step * horizon + step_times for step in range(depth)])
    return np.stack(points), times


def make_tables(robot, config: ShieldConfig) -> ShieldTables:
    """The tables of ``robot`` (anything with ``sensor_angles``, ``max_range``,
    ``radius``, ``action_speeds``, ``omegas`` and ``action_duration``: an
    ``envs.robot.RobotConfig``, or the same fields from an exported policy's metadata)
    under ``config``."""
    angles = np.asarray(robot.sensor_angles, np.float64)
    points, times = sequence_points(
        robot.action_speeds, robot.omegas, config.horizon, config.num_points, config.depth
    )
    interval = float(robot.action_duration)
    shift, turn = scan_motion.step_motion(robot.action_speeds, robot.omegas, interval)
    return ShieldTables(
        dirs=np.stack([np.cos(angles), np.sin(angles)], axis=-1).astype(np.float32),
        arc=points.astype(np.float32),
        allowance=(robot.radius + config.obstacle_speed * times).astype(np.float32),
        max_range=float(robot.max_range),
        margin=float(config.margin),
        num_actions=len(robot.omegas),
        times=times.astype(np.float32),
        radius=float(robot.radius),
        obstacle_speed=float(config.obstacle_speed),
        interval=interval,
        step_shift=shift,
        step_turn=turn,
        track=bool(config.track),
        gate=float(config.obstacle_speed * interval + config.track_gate),
        link=float(config.track_link),
        spread=float(config.track_spread),
    )


def hit_motion(obs, memory: scan_motion.ScanMemory, tables: ShieldTables, xp=np):
    """``(velocity [..., S, 2], matched [..., S])`` of the current hits, from the scan
    and action in ``memory`` (`scan_motion.hit_velocities`)."""
    return scan_motion.hit_velocities(
        obs[..., : tables.num_sensors],
        memory,
        dirs=tables.dirs,
        max_range=tables.max_range,
        step_shift=tables.step_shift,
        step_turn=tables.step_turn,
        interval=tables.interval,
        max_speed=tables.obstacle_speed,
        gate=tables.gate,
        link=tables.link,
        xp=xp,
    )


def clearance(obs, tables: ShieldTables, xp=np, memory: scan_motion.ScanMemory | None = None):
    """``obs [..., O]`` -> ``[..., A]`` float32 predicted clearance of each action: the
    best over the sequences it starts (metres; ``NO_HIT`` where no beam returned).
    With ``memory`` (a tracking layer) each matched hit moves along its estimated
    velocity (module docstring)."""
    ranges = obs[..., : tables.num_sensors]  # [..., S] in [0, 1]
    hits = (ranges * tables.max_range)[..., :, None] * xp.asarray(tables.dirs)  # [..., S, 2]
    if memory is None:
        diff = xp.asarray(tables.arc)[:, :, None, :] - hits[..., None, None, :, :]
        dist = xp.sqrt(xp.sum(diff * diff, axis=-1)) - xp.asarray(tables.allowance)[:, None]
    else:
        # An unmatched hit has zero velocity: it is taken as standing.
        velocity, _ = hit_motion(obs, memory, tables, xp)
        times = xp.asarray(tables.times)  # [T]
        moved = hits[..., None, :, :] + velocity[..., None, :, :] * times[:, None, None]
        arc = xp.asarray(tables.arc)[:, :, None, :]
        diff = arc - moved[..., None, :, :, :]
        # Each hit also counts where it stands now: an estimate that has it moving away
        # (a wall's samples sliding, a noisy match) never makes an action look safer.
        still = arc - hits[..., None, None, :, :]
        allowance = tables.radius + tables.spread * times  # [T]
        nearest = xp.minimum(
            xp.sqrt(xp.sum(diff * diff, axis=-1)), xp.sqrt(xp.sum(still * still, axis=-1))
        )
        dist = nearest - allowance[:, None]
    seen = (ranges < NO_RETURN)[..., None, None, :]
    dist = xp.where(seen, dist, xp.asarray(NO_HIT, dist.dtype))
    per_sequence = xp.min(dist, axis=(-2, -1))  # [..., Q]
    grouped = xp.reshape(per_sequence, (*per_sequence.shape[:-1], tables.num_actions, -1))
    return xp.max(grouped, axis=-1).astype(xp.float32)


def select(q_values, clear, margin: float, xp=np):
    """``(action [...] int32, overridden [...] bool)``: the greedy action among those
    with ``clear >= margin`` (first index on a tie), the most-clearance action when
    none is; overridden where that differs from the plain argmax of ``q_values``."""
    allowed = clear >= margin
    masked = xp.where(allowed, q_values, xp.asarray(-np.inf, q_values.dtype))
    action = xp.where(
        xp.any(allowed, axis=-1), xp.argmax(masked, axis=-1), xp.argmax(clear, axis=-1)
    ).astype(xp.int32)
    return action, action != xp.argmax(q_values, axis=-1).astype(xp.int32)


def shielded_action(q_values, obs, tables: ShieldTables, xp=np, memory=None):
    """``select(q_values, clearance(obs))``: ``(action, overridden)``."""
    return select(q_values, clearance(obs, tables, xp, memory), tables.margin, xp)


def remember(obs, action, tables: ShieldTables, xp=np) -> scan_motion.ScanMemory:
    """The memory after acting ``action [...]`` on ``obs [..., O]``."""
    action = xp.asarray(action).astype(xp.int32)
    valid = xp.ones(action.shape, bool)
    return scan_motion.ScanMemory(obs[..., : tables.num_sensors], action, valid)


def make_policy_fns(values_fn, tables: ShieldTables):
    """``(act, overridden)`` for jitted JAX code: ``act(params, obs [..., O]) -> [...]``
    int32, the shielded greedy action over ``values_fn(params, obs) [..., A]``, and
    ``overridden(params, obs) -> [...]`` bool, whether it differs from the argmax."""
    import jax.numpy as jnp

    def act(params, obs):
        return shielded_action(values_fn(params, obs), obs, tables, jnp)[0]

    def overridden(params, obs):
        return shielded_action(values_fn(params, obs), obs, tables, jnp)[1]

    return act, overridden


def make_tracking_policy(values_fn, tables: ShieldTables):
    """The tracking layer over ``values_fn(params, obs) [..., A]`` as an
    `nddqn_jax.evaluate.MemoryPolicy` (its memory: `scan_motion.ScanMemory`)."""
    import jax.numpy as jnp

    from nddqn_jax.evaluate import MemoryPolicy

    def init(num: int):
        return scan_motion.empty_memory((num,), tables.num_sensors, jnp)

    def act(params, obs, memory):
        action, overridden = shielded_action(values_fn(params, obs), obs, tables, jnp, memory)
        return action, overridden, remember(obs, action, tables, jnp)

    return MemoryPolicy(init, act)


class RobotDescription(NamedTuple):
    """The robot fields ``make_tables`` reads, rebuilt from an exported policy's
    metadata (``description_from_metadata``)."""

    sensor_angles: tuple[float, ...]
    max_range: float
    radius: float
    action_speeds: tuple[float, ...]
    omegas: tuple[float, ...]
    action_duration: float = 1.0


def description_from_metadata(metadata: dict[str, Any]) -> RobotDescription:
    """The robot of an exported policy (``nddqn_jax.export`` metadata)."""
    obs, actions, robot = metadata["observation"], metadata["actions"], metadata["robot"]
    return RobotDescription(
        sensor_angles=tuple(float(a) for a in obs["sensor_angles_rad"]),
        max_range=float(obs["max_range"]),
        radius=float(robot["radius"]),
        action_speeds=tuple(float(a["v"]) for a in actions),
        omegas=tuple(float(a["omega"]) for a in actions),
        action_duration=float(metadata.get("command", {}).get("hold_s", 1.0)),
    )


def onnx_nodes(tables: ShieldTables, obs: str, q_values: str, action: str):
    """``(nodes, initializers)`` that compute ``shielded_action`` in an ONNX graph
    (opset 17) from tensors ``obs [N, O]`` and ``q_values [N, A]`` into ``action [N]``
    int64. ValueError for a tracking layer: a graph keeps no previous scan."""
    from onnx import helper, numpy_helper

    if tables.track:
        raise ValueError(
            "a tracking safety layer (track=True) needs the previous scan, which an ONNX "
            "graph does not keep; export it to numpy (.npz) instead"
        )

    def const(name, value, dtype=np.float32):
        return numpy_helper.from_array(np.asarray(value, dtype), f"shield_{name}")

    s = tables.num_sensors
    inits = [
        const("starts", [0], np.int64),
        const("ends", [s], np.int64),
        const("axes", [1], np.int64),
        const("max_range", tables.max_range),
        const("dirs", tables.dirs),
        const("arc", tables.arc[:, :, None, :]),  # [Q, T, 1, 2]
        const("allowance", tables.allowance[:, None]),  # [T, 1]
        const("no_return", NO_RETURN),
        const("no_hit", NO_HIT),
        const("margin", tables.margin),
        const("neg_inf", -np.inf),
        const("sum_axes", [-1], np.int64),
        const("hit_shape", [-1, 1, 1, s, 2], np.int64),
        const("seen_axes", [1, 2], np.int64),
        const(
            "group_shape",
            [-1, tables.num_actions, tables.num_sequences // tables.num_actions],
            np.int64,
        ),
    ]
    n = "shield_"
    nodes = [
        helper.make_node("Slice", [obs, n + "starts", n + "ends", n + "axes"], [n + "ranges"]),
        helper.make_node("Mul", [n + "ranges", n + "max_range"], [n + "metres"]),
        helper.make_node("Unsqueeze", [n + "metres", n + "sum_axes"], [n + "metres_col"]),
        helper.make_node("Mul", [n + "metres_col", n + "dirs"], [n + "hits"]),  # [N, S, 2]
        helper.make_node("Reshape", [n + "hits", n + "hit_shape"], [n + "hits5"]),
        helper.make_node("Sub", [n + "arc", n + "hits5"], [n + "diff"]),  # [N, Q, T, S, 2]
        helper.make_node("Mul", [n + "diff", n + "diff"], [n + "sq"]),
        helper.make_node("ReduceSum", [n + "sq", n + "sum_axes"], [n + "sq_sum"], keepdims=0),
        helper.make_node("Sqrt", [n + "sq_sum"], [n + "norm"]),
        helper.make_node("Sub", [n + "norm", n + "allowance"], [n + "dist"]),  # [N, Q, T, S]
        helper.make_node("Less", [n + "ranges", n + "no_return"], [n + "seen"]),  # [N, S]
        helper.make_node("Unsqueeze", [n + "seen", n + "seen_axes"], [n + "seen4"]),
        helper.make_node("Where", [n + "seen4", n + "dist", n + "no_hit"], [n + "dist_seen"]),
        helper.make_node(
            "ReduceMin", [n + "dist_seen"], [n + "per_sequence"], axes=[2, 3], keepdims=0
        ),
        helper.make_node("Reshape", [n + "per_sequence", n + "group_shape"], [n + "grouped"]),
        helper.make_node("ReduceMax", [n + "grouped"], [n + "clear"], axes=[2], keepdims=0),
        helper.make_node("Less", [n + "clear", n + "margin"], [n + "blocked"]),
        helper.make_node("Not", [n + "blocked"], [n + "allowed"]),
        helper.make_node("Where", [n + "allowed", q_values, n + "neg_inf"], [n + "masked"]),
        helper.make_node("ArgMax", [n + "masked"], [n + "greedy"], axis=1, keepdims=0),
        helper.make_node("ArgMax", [n + "clear"], [n + "clearest"], axis=1, keepdims=0),
        helper.make_node("Cast", [n + "allowed"], [n + "allowed_f"], to=1),
        helper.make_node("ReduceMax", [n + "allowed_f"], [n + "any_f"], axes=[1], keepdims=0),
        helper.make_node("Cast", [n + "any_f"], [n + "any"], to=9),
        helper.make_node("Where", [n + "any", n + "greedy", n + "clearest"], [action]),
    ]
    return nodes, inits
