"""`python -m experiments.export RUN_DIR --format onnx|npz --out FILE [--seed K]`: a policy file.

Reads the run's `config.json` and its newest checkpoint (`checkpoints/ckpt_*.npz`, the
stacked training state, seed axis first), takes the greedy network of one seed (the
Q-network of the DQN family, PPO's actor) and writes it with its metadata: the
observation layout and scaling, the action table `(v, ω)` per action index, the robot
and where the policy came from. Run it with `nddqn_jax.export.load_policy` (numpy,
no JAX) or onnxruntime; docs/deployment.md shows how to feed it from a laser scan and
odometry. Errors (no such run, no checkpoint yet, unknown format, a seed the run does
not have) are one line `error: ...` and exit code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

import nddqn_jax
from experiments import cli
from nddqn_jax.export import OUTPUT_NAMES, Policy

FORMATS = ("onnx", "npz")
STUDY_FILES = ("study.json", "ablation.json")


# -- metadata -------------------------------------------------------------------------


def _beam_side(angle: float) -> str:
    if abs(angle) < 1e-9:
        return "ahead"
    return "left" if angle > 0 else "right"


def observation_spec(robot) -> dict[str, Any]:
    """The observation layout of `robot` (a `envs.robot.RobotConfig`), JSON-ready.

    Mirrors `envs.robot.observation` (docs/observation.md): what each index holds, its
    unit before scaling and the divisor that scales it.
    """
    angles = [float(a) for a in robot.sensor_angles]
    frames = int(getattr(robot, "range_frames", 1))
    speed_scale = float(robot.speed_scale)
    omega_scale = float(robot.max_abs_omega)
    fields = []
    for j in range(frames):
        when = "" if j == 0 else f", observed {j} step{'s' if j > 1 else ''} ago"
        for k, angle in enumerate(angles):
            deg = math.degrees(angle)
            fields.append(
                {
                    "index": j * len(angles) + k,
                    "name": f"range_{k}" if j == 0 else f"range_{k}_t-{j}",
                    "frame": j,
                    "angle_rad": angle,
                    "angle_deg": round(deg, 6),
                    "unit": "m",
                    "scale": float(robot.max_range),
                    "range": [0.0, 1.0],
                    "description": f"range of the beam at {deg:+.1f} deg ({_beam_side(angle)}) "
                    f"from the heading{when} / max_range, clipped to [0, 1]; no return reads "
                    "max_range",
                }
            )
    s = frames * len(angles)
    rates = int(getattr(robot, "num_rates", 0))
    for k, angle in enumerate(angles[:rates]):
        fields.append(
            {
                "index": s + k,
                "name": f"range_rate_{k}",
                "angle_rad": angle,
                "angle_deg": round(math.degrees(angle), 6),
                "unit": "m",
                "scale": float(robot.max_range),
                "range": [-1.0, 1.0],
                "description": f"range_{k} minus the range_{k} observed one step before "
                "(both / max_range and clipped; 0 at the first step)",
            }
        )
    s += rates
    fields += [
        {
            "index": s,
            "name": "target_distance",
            "unit": "m",
            "scale": float(robot.distance_scale),
            "description": "Euclidean distance from the robot's centre to the current target "
            "/ distance_scale",
        },
        {
            "index": s + 1,
            "name": "target_bearing_sin",
            "unit": "1",
            "scale": 1.0,
            "range": [-1.0, 1.0],
            "description": "sin(bearing), bearing = atan2(ty - y, tx - x) - heading "
            "(positive: the target is to the left)",
        },
        {
            "index": s + 2,
            "name": "target_bearing_cos",
            "unit": "1",
            "scale": 1.0,
            "range": [-1.0, 1.0],
            "description": "cos(bearing)",
        },
        {
            "index": s + 3,
            "name": "last_v",
            "unit": "m/s",
            "scale": speed_scale,
            "description": "the previous action's forward speed / the largest action speed "
            "(0 at the first step)",
        },
        {
            "index": s + 4,
            "name": "last_omega",
            "unit": "rad/s",
            "scale": omega_scale,
            "range": [-1.0, 1.0],
            "description": "the previous action's angular speed / max|omega| (0 at the first "
            "step; counter-clockwise positive)",
        },
    ]
    if getattr(robot, "observe_pose", False):
        scale = float(robot.distance_scale)
        pose = (
            ("pose_x", "m", scale, "the robot's x in the scene's frame / distance_scale"),
            ("pose_y", "m", scale, "the robot's y in the scene's frame / distance_scale"),
            ("heading_sin", "1", 1.0, "sin(heading), counter-clockwise from +x"),
            ("heading_cos", "1", 1.0, "cos(heading)"),
        )
        fields += [
            {"index": s + 5 + k, "name": name, "unit": unit, "scale": scale_k,
             "description": text}
            for k, (name, unit, scale_k, text) in enumerate(pose)
        ]  # fmt: skip
    return {
        "size": len(fields),
        "names": [f["name"] for f in fields],
        "fields": fields,
        "sensor_angles_rad": angles,
        "range_frames": frames,
        "num_ranges": frames * len(angles),
        "range_rate": bool(rates),
        "observe_pose": bool(getattr(robot, "observe_pose", False)),
        "max_range": float(robot.max_range),
        "range_noise_std": float(robot.range_noise_std),
        "distance_scale": float(robot.distance_scale),
        "speed_scale": speed_scale,
        "omega_scale": omega_scale,
        "normalisation": "none inside the network: each entry is divided by its 'scale' (and "
        "the ranges clipped to [0, 1]) when the observation is built, as envs/robot.py "
        "observation() does; feed the network the scaled vector",
        "dtype": "float32",
    }


def _action_names(omegas: Sequence[float], speeds: Sequence[float] | None = None) -> list[str]:
    """forward / left / right / quick left / quick right (docs/robot.md), by |ω| rank;
    with per-action `speeds`, ω = 0 is stop at v = 0 and slow forward below the fastest
    straight action."""
    speeds = [1.0] * len(omegas) if speeds is None else list(speeds)
    straight = max((v for v, w in zip(speeds, omegas, strict=True) if w == 0), default=0.0)
    names = []
    for omega, v in zip(omegas, speeds, strict=True):
        if omega == 0:
            names.append("stop" if v == 0 else "forward" if v == straight else "slow forward")
            continue
        side = "left" if omega > 0 else "right"
        same_side = sorted({abs(w) for w in omegas if w != 0 and (w > 0) == (omega > 0)})
        rank = same_side.index(abs(omega))
        names.append(side if rank == 0 else "quick " + side if rank == 1 else f"{side} {rank + 1}")
    return names


def action_spec(robot) -> list[dict[str, Any]]:
    """One entry per action index: its name, `(v, ω)` and wheel rim speeds, JSON-ready."""
    out = []
    half = float(robot.wheel_separation) / 2
    speeds = tuple(float(v) for v in robot.action_speeds)
    names = _action_names(robot.omegas, speeds)
    for index, (omega, v, name) in enumerate(zip(robot.omegas, speeds, names, strict=True)):
        omega = float(omega)
        out.append(
            {
                "index": index,
                "name": name,
                "v": v,
                "omega": omega,
                "v_left": v - omega * half,
                "v_right": v + omega * half,
                "turn_deg_per_action": math.degrees(omega * float(robot.action_duration)),
                "turning_radius_m": None if omega == 0 else abs(v / omega),
            }
        )
    return out


def robot_spec(robot) -> dict[str, Any]:
    fields = dataclasses.asdict(robot)
    return {k: list(v) if isinstance(v, tuple) else v for k, v in fields.items()}


def policy_metadata(robot, *, algo: str, source: dict[str, Any] | None = None) -> dict[str, Any]:
    """The metadata of an exported policy for `robot` (module docstring of nddqn_jax.export)."""
    from nddqn_jax.presets import canonical, label

    algo = canonical(algo)
    return {
        "output": OUTPUT_NAMES[1] if algo == "ppo" else OUTPUT_NAMES[0],
        "greedy": "argmax over the output, the first index on a tie",
        "observation": observation_spec(robot),
        "actions": action_spec(robot),
        "command": {
            "unit": "v m/s, omega rad/s (REP-103: counter-clockwise positive)",
            "hold_s": float(robot.action_duration),
            "twist": "geometry_msgs/Twist: linear.x = v, angular.z = omega",
        },
        "robot": robot_spec(robot),
        "source": {"algo": algo, "label": label(algo), **(source or {})},
    }


# -- parameters ---------------------------------------------------------------------


def _layers(params) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(np.asarray(layer.w, np.float32), np.asarray(layer.b, np.float32)) for layer in params]


def policy_from_params(
    params,
    *,
    algo: str,
    robot,
    activation: str | None = None,
    source: dict | None = None,
    dueling: bool = False,
) -> Policy:
    """A numpy `Policy` from one seed's parameters (no seed axis).

    `params`: the DQN family's `MLPParams` (a tuple of `Dense`) or PPO's `PPOParams`
    (its actor is exported). `activation`: default relu (DQN family) or tanh (PPO,
    `PPOConfig`'s default); pass the run's own. `dueling`: the DQN params have dueling
    heads (`DQNConfig.dueling`), folded into one plain output layer.
    """
    is_ppo = hasattr(params, "actor")
    layers = _layers(params.actor if is_ppo else params)
    if dueling and not is_ppo:
        from nddqn_jax.networks import fold_dueling

        layers = list(fold_dueling(layers))
    if activation is None:
        activation = "tanh" if is_ppo else "relu"
    meta = policy_metadata(robot, algo="ppo" if is_ppo else algo, source=source)
    return Policy(layers, activation, meta)


def _flat_layers(flat: dict[str, np.ndarray], prefix: str) -> list[tuple[np.ndarray, np.ndarray]]:
    layers = []
    while f"{prefix}[{len(layers)}].w" in flat:
        i = len(layers)
        layers.append((flat[f"{prefix}[{i}].w"], flat[f"{prefix}[{i}].b"]))
    return layers


# -- reading a run --------------------------------------------------------------------


def resolve_run_dir(run_dir: str | Path) -> Path:
    """`run_dir` itself if it is a run (holds config.json), else the newest run below it
    (`runs/e1` -> `runs/e1/<newest time>`); a study (study.json, ablation.json) must
    name one of its runs. FileNotFoundError with one line otherwise."""
    from experiments import outputs

    run = Path(run_dir)
    if not run.exists():
        raise FileNotFoundError(f"no run directory at {run}")
    if not run.is_dir():
        raise FileNotFoundError(f"{run} is not a directory (give the run directory)")
    if (run / "config.json").is_file():
        return run
    study = next((name for name in STUDY_FILES if (run / name).is_file()), None)
    subs = sorted(p.parent for p in run.glob("*/config.json"))
    if study:
        listed = ", ".join(str(s) for s in subs) if subs else "none finished yet"
        raise FileNotFoundError(
            f"{run} is a study ({study}), not a run: give one of its runs ({listed})"
        )
    try:
        newest = outputs.resolve_run(run)
    except outputs.RunNotFoundError:
        raise FileNotFoundError(
            f"{run} is not a run directory and holds none (no config.json at or below it)"
        ) from None
    return Path(os.path.relpath(newest)) if not run.is_absolute() else newest


def read_run(run_dir: str | Path) -> tuple[Path, dict[str, Any]]:
    """(run directory, its config.json), `run_dir` resolved by `resolve_run_dir`."""
    run = resolve_run_dir(run_dir)
    config_path = run / "config.json"
    try:
        return run, json.loads(config_path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{config_path} is not valid JSON ({err})") from None


def run_robot(config: dict[str, Any]):
    """The run's evaluation robot (`RobotConfig`), from config.json without building the env."""
    import envs
    from envs.registry import apply_overrides

    name = config.get("eval_env") or config["env"]
    if name not in envs.list_envs():
        raise ValueError(f"the run's env {name!r} is not registered here")
    overrides = {**config.get("env_overrides", {}), **config.get("eval_env_overrides", {})}
    env_config = apply_overrides(envs.default_config(name), overrides)
    robot = getattr(env_config, "robot", None)
    if robot is None:
        raise ValueError(f"env {name!r} has no robot config to describe the observation with")
    return robot


def run_reward(config: dict[str, Any]) -> dict[str, Any]:
    """The env overrides of a run's reward (`reward`, and the shaping's discount, the
    learner's own), from its config.json: what every env built to evaluate it takes."""
    return {"reward": config.get("reward", "shaped"), "shaping_gamma": config["agent"]["gamma"]}


def run_seeds(config: dict[str, Any]) -> list[int]:
    run = config.get("run", {})
    base = int(run.get("seed", 0))
    return [base + k for k in range(int(run.get("num_seeds", 1)))]


def load_params(path: str | Path, like: Any) -> tuple[Any, dict[str, Any]]:
    """(the `params` of the training state in checkpoint `path`, its metadata); `like`:
    the params' structure (e.g. `jax.eval_shape` of the agent's init, `.params`).

    Only the parameters are read, so the state's env part (which follows the run's
    training env, e.g. the random-pairs entries of a grid trained from random starts)
    need not match the env the policy is evaluated on. `checkpoint.CheckpointError`
    (a ValueError) in one line when a parameter is missing, extra or of another shape
    or dtype.
    """
    import jax
    import jax.numpy as jnp

    from nddqn_jax import checkpoint

    flat, meta = checkpoint.load(path)
    named, treedef = jax.tree_util.tree_flatten_with_path(like)
    names = [".params" + jax.tree_util.keystr(key_path) for key_path, _ in named]
    missing = [name for name in names if name not in flat]
    extra = sorted(set(n for n in flat if n.startswith(".params")) - set(names))
    if missing or extra:
        raise checkpoint.CheckpointError(
            f"{path}: the network does not match this agent's (parameters missing: "
            f"{missing[:3]}, not expected: {extra[:3]})"
        )
    leaves = []
    for name, (_, want) in zip(names, named, strict=True):
        value = flat[name]
        if value.shape != tuple(want.shape) or value.dtype != want.dtype:
            raise checkpoint.CheckpointError(
                f"{path}: parameter {name} is {value.dtype}{list(value.shape)} in the file, "
                f"{want.dtype}{list(want.shape)} for this agent"
            )
        leaves.append(jnp.asarray(value))
    return jax.tree_util.tree_unflatten(treedef, leaves), meta


def run_agent_config(config: dict[str, Any]):
    """(algorithm name, its `DQNConfig` or `PPOConfig`) as the run's config.json records."""
    from nddqn_jax.agents import dqn, ppo
    from nddqn_jax.presets import canonical

    algo = canonical(str(config.get("algo", "nddqn")))
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in config["agent"].items()}
    return algo, (ppo.PPOConfig if algo == "ppo" else dqn.DQNConfig)(**fields)


def load_agent(run_dir: Path, config: dict[str, Any], env):
    """(agent built for `env`, the params [S, ...] of every seed in the run's newest
    checkpoint, that checkpoint's path, its metadata). FileNotFoundError without one."""
    import jax

    from nddqn_jax import checkpoint, train
    from nddqn_jax.agents import dqn, ppo

    path = checkpoint.latest(run_dir / "checkpoints")
    if path is None:
        raise FileNotFoundError(f"{run_dir} has no checkpoint yet")
    algo, agent_config = run_agent_config(config)
    agent = (ppo if algo == "ppo" else dqn).make_train(agent_config, env)
    seeds = run_seeds(config)
    keys = train.seed_keys(seeds[0], len(seeds))
    like = jax.eval_shape(train.over_seeds(agent.init, len(seeds)), keys).params
    params, meta = load_params(path, like)  # the params only: the env state is the run's
    return agent, params, path, meta


def policy_from_run(run_dir: str | Path, seed: int | None = None) -> Policy:
    """The greedy policy of seed `seed` (default: the run's first) in its newest checkpoint."""
    from nddqn_jax import checkpoint
    from nddqn_jax.presets import canonical

    run, config = read_run(run_dir)
    seeds = run_seeds(config)
    if seed is None:
        seed = seeds[0]
    if seed not in seeds:
        raise ValueError(
            f"--seed {seed} is not a seed of {run} (its seeds: {', '.join(map(str, seeds))})"
        )
    path = checkpoint.latest(run / "checkpoints")
    if path is None:
        raise FileNotFoundError(
            f"{run} has no checkpoint in {run / 'checkpoints'} yet (the first is written after "
            "the first chunk of training)"
        )
    flat, meta = checkpoint.load(path)
    algo = canonical(str(config.get("algo", "nddqn")))
    agent = config.get("agent", {})
    if ".params.actor[0].w" in flat:
        layers, algo, activation = (
            _flat_layers(flat, ".params.actor"),
            "ppo",
            agent.get("activation", "tanh"),
        )
    else:
        layers, activation = _flat_layers(flat, ".params"), agent.get("activation", "relu")
        if layers and agent.get("dueling"):
            from nddqn_jax.networks import fold_dueling

            layers = list(fold_dueling(layers))  # one plain layer computes the same Q
    if not layers:
        raise ValueError(f"{path} holds no network parameters (.params[...])")
    num_seeds = int(layers[0][0].shape[0])
    k = seeds.index(seed)
    if k >= num_seeds:
        raise ValueError(f"{path} holds {num_seeds} seed(s), config.json lists {len(seeds)}")
    host = meta.get("host", {})
    env_steps = flat.get(".env_steps")
    source = {
        "run_dir": str(run),
        "experiment": config.get("experiment"),
        "env": config["env"],
        "env_overrides": {
            **config.get("env_overrides", {}),
            **config.get("eval_env_overrides", {}),
        },
        "seed": seed,
        "checkpoint": path.name,
        "chunk": host.get("chunk"),
        "env_steps": None if env_steps is None else int(np.asarray(env_steps).reshape(-1)[k]),
        "exported_at": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "nddqn_jax_version": nddqn_jax.__version__,
    }
    robot = run_robot(config)
    if robot.observation_size != layers[0][0].shape[1]:
        raise ValueError(
            f"the network takes {layers[0][0].shape[1]} inputs but the run's env observes "
            f"{robot.observation_size}"
        )
    meta_out = policy_metadata(robot, algo=algo, source=source)
    return Policy([(w[k], b[k]) for w, b in layers], activation, meta_out)


def write(policy: Policy, out: str | Path, fmt: str) -> Path:
    if fmt == "onnx":
        try:
            import onnx  # noqa: F401
        except ImportError:
            raise ValueError(
                "--format onnx needs the onnx package: pip install 'nddqn-jax[export]' "
                "(or use --format npz)"
            ) from None
        return policy.save_onnx(out)
    return policy.save_npz(out)


# -- CLI ----------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = cli.Parser(
        prog="python -m experiments.export",
        description="Write a run's greedy policy as an ONNX model or a numpy .npz, with its "
        "observation layout and action table (docs/deployment.md).",
    )
    p.add_argument(
        "run_dir",
        help="a run directory (holds config.json and checkpoints/), or a folder of runs "
        "such as runs/e1 (its newest run)",
    )
    p.add_argument(
        "--format",
        default=None,
        help="onnx or npz (default: from --out's suffix, else onnx)",
    )
    p.add_argument(
        "--out", default=None, help="the file to write (default RUN_DIR/policy.<format>)"
    )
    p.add_argument(
        "--seed", type=int, default=None, help="which of the run's seeds (default: its first)"
    )
    p.add_argument(
        "--shield",
        default=None,
        metavar="FIELD=V,...",
        help="export with the sensor-only safety layer (docs/safety.md): 'default' or "
        "ShieldConfig fields, e.g. depth=2,margin=0.05,obstacle_speed=0.2; numpy and ONNX "
        "then return the shielded action",
    )
    return p


def _switch(text: str) -> bool:
    """`1/on/true` -> True, `0/off/false` -> False; ValueError otherwise."""
    value = text.strip().lower()
    if value in ("1", "on", "true"):
        return True
    if value in ("0", "off", "false"):
        return False
    raise ValueError(text)


def shield_spec(text: str | None) -> dict[str, Any] | None:
    """`--shield`'s ShieldConfig fields (None without it); ValueError in one line."""
    from nddqn_jax.shield import ShieldConfig

    if text is None:
        return None
    fields: dict[str, Any] = {}
    if text.strip() != "default":
        names = {f.name: f.type for f in dataclasses.fields(ShieldConfig)}
        for part in filter(None, (piece.strip() for piece in text.split(","))):
            key, sep, value = part.partition("=")
            if not sep or key.strip() not in names:
                raise ValueError(
                    f"--shield: {part!r} is not one of {', '.join(f'{n}=' for n in names)}"
                )
            kind = int if key.strip() in ("depth", "num_points") else float
            if key.strip() == "track":
                kind = _switch
            try:
                fields[key.strip()] = kind(value)
            except ValueError:
                what = "0 or 1 (off or on)" if kind is _switch else "a number"
                raise ValueError(f"--shield: {key.strip()} must be {what}, got {value!r}") from None
    return ShieldConfig(**fields).to_dict()


def _format(args) -> str:
    fmt = args.format
    suffix = Path(args.out).suffix.lstrip(".").lower() if args.out else ""
    if fmt is None:
        fmt = suffix if suffix in FORMATS else "onnx"
    fmt = fmt.lower()
    if fmt not in FORMATS:
        raise ValueError(f"unknown format {args.format!r}; choose onnx or npz")
    return fmt


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        fmt = _format(args)
        run = resolve_run_dir(args.run_dir)
        if run != Path(args.run_dir):
            print(f"the newest run in {args.run_dir}: {run}")
        shield = shield_spec(args.shield)
        policy = policy_from_run(run, args.seed)
        if shield is not None:
            policy = Policy(policy.layers, policy.activation, {**policy.metadata, "shield": shield})
        out = Path(args.out) if args.out else run / f"policy.{fmt}"
        path = write(policy, out, fmt)
    except (ValueError, FileNotFoundError, OSError) as err:  # CheckpointError is a ValueError
        return cli.fail(str(err))
    src = policy.metadata["source"]
    size = path.stat().st_size
    print(
        f"wrote {path} ({fmt}, {size / 1024:.0f} KiB): {src['label']} seed {src['seed']} of "
        f"{src['run_dir']} ({src['checkpoint']}, {src['env_steps']} env steps); "
        f"obs [N, {policy.observation_size}] -> {policy.output_name} [N, {policy.num_actions}], "
        "action [N]" + (" (shielded)" if policy.shield_tables is not None else "")
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
