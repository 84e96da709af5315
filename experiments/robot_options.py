"""The experiments' robot and mover options: their CLI flags and the env overrides they give.

`add_options(parser)` adds `--range-frames`, `--range-rate`, `--observe-pose`,
`--action-duration`, `--rays`, `--fan`,
`--action-set`, `--mover-speed`, `--train-movers`, `--train-clutter`, `--train-crossing`
and the grid maps' `--train-task` and `--plan-starts` to an experiment's parser
(`experiments.options`); `env_overrides(args, env_name)` checks them and returns the
`envs.make` overrides they stand for (fields of the env's `RobotConfig`, and of an E2
scene's layout for `--mover-speed`). Those overrides apply to the training env and
every evaluation env, and are recorded in config.json's `env_overrides` (what the
export and the replay read back); the options themselves are in its `cli` entry (what
`--resume` reads). `train_overrides(args, env_name)` gives the options that change
the training env only, `--train-movers` (more bouncing movers while training, the
scene's own in every evaluation), `--train-clutter`, `--train-crossing` and a grid
map's `--train-task`,
recorded as config.json's `train_only_overrides`.
An option left out keeps the env's own default. docs/robot.md describes the robot.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

# The options of this module, as `argparse` dests (all default to None: the env's own).
OPTIONS = (
    "range_frames", "action_duration", "rays", "fan", "action_set", "mover_speed",
    "train_movers", "train_clutter", "range_rate", "train_task", "plan_starts",
    "observe_pose", "train_crossing",
)  # fmt: skip
# The options that change the training env only (config.json's train_only_overrides),
# and the scenes each applies to (whose movers are drawn at random places).
TRAIN_ONLY = {
    "train_movers": ("e2", "e2-static"),
    "train_clutter": ("e1", "e2", "e2-static"),
    "train_crossing": ("e2", "e2-static"),
    "train_task": ("grid*",),  # every grid env (its name starts with "grid")
    "plan_starts": ("grid10", "grid20", "grid30"),
}
# The grid maps' training tasks (`GridConfig.task`): random starts to the map's own
# target (the grid experiments' default), or random start/target pairs.
TRAIN_TASKS = ("random-starts", "random-pairs")
# The train-only overrides that make a grid map's training task itself (`train_task`'s),
# which the training task's greedy batch keeps, unlike the mover options.
TASK_OVERRIDES = ("task", "plan_start_fraction")
FANS = ("front", "360")
ACTION_SETS = ("paper", "paper-stop")


def add_options(parser: argparse.ArgumentParser, own: dict[str, Any] | None = None) -> None:
    """The robot and mover options (module docstring) on `parser`; `own` names the
    experiment's defaults that differ from the env's (`ExperimentDefaults.robot_options`),
    shown in the help."""
    rays = (own or {}).get("rays")
    rays_default = (
        "default 5"
        if rays is None
        else f"default {rays} on this experiment's scenes, 5 elsewhere; 5: the paper's robot"
    )
    parser.add_argument(
        "--range-frames",
        type=int,
        default=None,
        metavar="K",
        help="range frames in the observation: the current ranges and the K - 1 before "
        "them (default 1; docs/observation.md)",
    )
    parser.add_argument(
        "--range-rate",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="each ray's range rate in the observation: its change since the previous "
        "step (default off; docs/observation.md)",
    )
    parser.add_argument(
        "--observe-pose",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="the robot's own pose (x, y, heading) at the end of the observation: a "
        "localised robot, which the paper's is not (default off; docs/observation.md)",
    )
    parser.add_argument(
        "--action-duration",
        type=float,
        default=None,
        metavar="SECONDS",
        help="seconds each action is held (default 1); the episode's time-out stays the "
        "scene's in seconds (800 s: 1600 steps at 0.5 s)",
    )
    parser.add_argument(
        "--rays",
        type=int,
        default=None,
        metavar="N",
        help=f"range sensors ({rays_default}): a front fan evenly from -90 to +90 degrees, "
        "or with --fan 360 evenly round the circle",
    )
    parser.add_argument(
        "--fan",
        default=None,
        choices=FANS,
        help="where the --rays point: 'front' (-90 to +90 degrees, the paper's) or "
        "'360' (360/N degrees apart, one straight ahead)",
    )
    parser.add_argument(
        "--action-set",
        default=None,
        choices=ACTION_SETS,
        help="the discrete actions: the paper's five, or those and a stop (paper-stop)",
    )
    parser.add_argument(
        "--mover-speed",
        type=float,
        default=None,
        metavar="M_PER_S",
        help="speed of E2's moving cylinders (e2: 0.4 bouncing, e2-patrol: 0.2 along "
        "its segments; E2 scenes only)",
    )
    parser.add_argument(
        "--train-movers",
        type=int,
        default=None,
        metavar="M",
        help="train among M bouncing cylinders instead of the scene's own (e2, e2-static); "
        "every evaluation keeps the scene's (E2: 2)",
    )
    parser.add_argument(
        "--train-clutter",
        type=int,
        default=None,
        metavar="C",
        help="train with C more cylinders of the movers' size standing still at random "
        "places each episode, clear of the robot and its targets (e1, e2, e2-static); "
        "every evaluation keeps the scene's own obstacles",
    )
    parser.add_argument(
        "--train-crossing",
        type=float,
        default=None,
        metavar="SHARE",
        help="start this share of the training episodes with one mover on a course that "
        "crosses the robot's straight line to its first target about when the robot "
        "gets there (e2, e2-static; default 0; every evaluation keeps the scene's own "
        "random starts)",
    )
    parser.add_argument(
        "--train-task",
        default=None,
        choices=TRAIN_TASKS,
        help="what a grid map trains on: random starts to the map's own target "
        "(default), or random start/target pairs among the map's random-pair targets "
        "(the random-pairs evaluation's); the main evaluation stays the map's start "
        "and target (grid envs only; docs/scenes.md)",
    )
    parser.add_argument(
        "--plan-starts",
        type=float,
        default=None,
        metavar="FRACTION",
        help="start this share of the random-start training episodes at a pose of the "
        "map's certified shortest plan (exploring starts along the robot's own shortest "
        "route; grid10, grid20, grid30 with random starts; default 0; docs/scenes.md)",
    )


def sensor_angles(rays: int, fan: str = "front") -> tuple[float, ...]:
    """The directions of `rays` range sensors relative to the heading, radians, right
    to left (ascending). `front`: evenly from -π/2 to +π/2 (one ray: straight ahead);
    `360`: 2π/N apart, one straight ahead, each wrapped into [-π, π)."""
    if fan == "front":
        if rays == 1:
            return (0.0,)
        return tuple(-math.pi / 2 + math.pi * k / (rays - 1) for k in range(rays))
    wrapped = ((2 * math.pi * k / rays + math.pi) % (2 * math.pi) - math.pi for k in range(rays))
    return tuple(sorted(wrapped))


def env_overrides(args: argparse.Namespace, env_name: str) -> dict[str, Any]:
    """The `envs.make` overrides of the options in `args` for env `env_name`.

    Raises ValueError, naming the option, for a value out of range or `--mover-speed`
    on a scene without E2's bouncing or patrolling movers.
    """
    import envs
    from envs import robot as rb
    from envs.layouts import E2_FAMILY

    given = {name: getattr(args, name, None) for name in OPTIONS if name not in TRAIN_ONLY}
    overrides: dict[str, Any] = {}
    if all(value is None for value in given.values()):
        return overrides
    robot = getattr(envs.default_config(env_name), "robot", None)
    if robot is None:
        raise ValueError(f"env {env_name!r} has no robot config for the robot options")
    frames = given["range_frames"]
    if frames is not None:
        if frames < 1:
            raise ValueError(f"--range-frames must be >= 1, got {frames}")
        overrides["range_frames"] = frames
    if given["range_rate"] is not None:
        overrides["range_rate"] = bool(given["range_rate"])
    if given["observe_pose"] is not None:
        overrides["observe_pose"] = bool(given["observe_pose"])
    duration = given["action_duration"]
    if duration is not None:
        if not (math.isfinite(duration) and duration > 0):
            raise ValueError(f"--action-duration must be a number of seconds > 0, got {duration}")
        limit_s = robot.episode_step_limit * robot.action_duration
        if duration > limit_s:
            raise ValueError(
                f"--action-duration {duration} s is longer than the episode's {limit_s:g} s"
            )
        overrides.update(action_duration=duration, max_episode_time=limit_s)
    rays, fan = given["rays"], given["fan"]
    if rays is not None and rays < 1:
        raise ValueError(f"--rays must be >= 1, got {rays}")
    if rays is not None or fan is not None:
        count = robot.num_sensors if rays is None else rays
        overrides["sensor_angles"] = list(sensor_angles(count, fan or "front"))
    if given["action_set"] is not None:
        chosen = rb.action_set(given["action_set"], robot.speed)
        overrides["omegas"] = list(chosen["omegas"])
        overrides["speeds"] = None if chosen["speeds"] is None else list(chosen["speeds"])
    speed = given["mover_speed"]
    if speed is not None:
        if env_name not in E2_FAMILY or env_name == "e2-static":
            moving = ", ".join(name for name in E2_FAMILY if name != "e2-static")
            raise ValueError(
                f"--mover-speed needs a scene with moving obstacles ({moving}), got --env "
                f"{env_name}" + ("; e2-static's stand still" if env_name == "e2-static" else "")
            )
        if not (math.isfinite(speed) and speed >= 0):
            raise ValueError(f"--mover-speed must be a speed >= 0 in m/s, got {speed}")
        overrides["mover_speed"] = speed
    return overrides


def train_overrides(args: argparse.Namespace, env_name: str) -> dict[str, Any]:
    """The training env's own overrides: `--train-movers M` gives the scene's layout M
    bouncing movers and `--train-clutter C` C more that stand still
    (`num_movers`, `num_static_movers`, and one start point per mover spread over its
    free space: every episode draws fresh positions, these only place the MJCF's
    capsules). Empty without either.

    Raises ValueError for M < 1, C < 0 or a scene whose movers are not drawn at random."""
    count = getattr(args, "train_movers", None)
    clutter = getattr(args, "train_clutter", None)
    task = {**train_task(args, env_name), **train_crossing(args, env_name)}
    if count is None and not clutter:
        return task
    from envs.layouts import get_layout

    if count is not None and env_name not in TRAIN_ONLY["train_movers"]:
        raise ValueError(
            f"--train-movers needs e2 or e2-static (movers drawn at random places), got --env "
            f"{env_name}"
            + ("; e2-patrol's movers follow fixed segments" if env_name == "e2-patrol" else "")
        )
    if count is not None and count < 1:
        raise ValueError(f"--train-movers must be >= 1, got {count}")
    if clutter is not None and clutter < 0:
        raise ValueError(f"--train-clutter must be >= 0, got {clutter}")
    if clutter and env_name not in TRAIN_ONLY["train_clutter"]:
        raise ValueError(
            f"--train-clutter needs e1, e2 or e2-static (a scene whose movers are drawn at "
            f"random places), got --env {env_name}"
        )
    layout = get_layout(env_name)
    total = (layout.num_movers if count is None else count) + (clutter or 0)
    points = layout.free_points(1.0)
    picks = [points[(k * len(points)) // total] for k in range(total)]
    out = {"num_movers": total, "mover_starts": tuple(tuple(map(float, p)) for p in picks)}
    if clutter:
        out["num_static_movers"] = clutter
    return {**out, **task}


def train_crossing(args: argparse.Namespace, env_name: str) -> dict[str, Any]:
    """`--train-crossing SHARE` as the training scene's `crossing_share` (empty when left
    out). Raises ValueError for a share outside [0, 1] or a scene without E2's movers
    drawn at random."""
    share = getattr(args, "train_crossing", None)
    if share is None:
        return {}
    needs = "e2 or e2-static (movers drawn at random places)"
    _check_share("--train-crossing", share, env_name, "train_crossing", needs)
    return {"crossing_share": float(share)}


def _check_share(flag: str, share: float, env_name: str, key: str, needs: str) -> None:
    """ValueError for a `flag` share outside [0, 1] or on an env not in TRAIN_ONLY[key]."""
    if not (math.isfinite(share) and 0 <= share <= 1):
        raise ValueError(f"{flag} must be a share in [0, 1], got {share}")
    if env_name not in TRAIN_ONLY[key]:
        raise ValueError(f"{flag} needs {needs}, got --env {env_name}")


def train_task(args: argparse.Namespace, env_name: str) -> dict[str, Any]:
    """A grid map's training-task overrides: `--train-task` (`{"task": ...}`) and
    `--plan-starts` (`{"plan_start_fraction": ...}`); empty when both are left out.

    Raises ValueError off the grid maps (the scenes train on random goals), for an
    unknown task, or for a share outside [0, 1]."""
    task = getattr(args, "train_task", None)
    share = getattr(args, "plan_starts", None)
    out: dict[str, Any] = {}
    if share is not None:
        needs = "grid10, grid20 or grid30 (a committed map with a certified plan)"
        _check_share("--plan-starts", share, env_name, "plan_starts", needs)
        if task == "random-pairs":
            raise ValueError(
                "--plan-starts replaces random starts; --train-task random-pairs has none"
            )
        out["plan_start_fraction"] = float(share)
    if task is None:
        return out
    if task not in TRAIN_TASKS:
        raise ValueError(f"--train-task must be one of {', '.join(TRAIN_TASKS)}, got {task!r}")
    if not env_name.startswith("grid"):
        raise ValueError(
            f"--train-task needs a grid env (grid10, grid20, grid30, grid-file, "
            f"gridN-random), got --env {env_name}: the MJX scenes train on random goals"
        )
    return {**out, "task": task}
