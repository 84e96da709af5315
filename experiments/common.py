"""Shared wiring of the experiments: CLI options, env + agent + training, outputs.

Each experiment module (`e1`, `e2`, `grid`) only names its env and defaults and
calls `main`. Outputs go to `runs/<experiment>/<timestamp>/` (or `--out`):
`config.json`, `metrics.csv`, `episodes.csv`, `checkpoints/`, `eval.json`,
`eval_paths.npz`, `reward_curve.png`, `paths.png` and `summary.md`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

# `--algo all`: the algorithms of the paper's Tables 3-4, trained in turn.
COMPARED_ALGOS = ("nddqn", "dqn", "ppo")
QUICK = {"total_steps": 4_096, "num_envs": 8, "iterations_per_chunk": 64, "eval_episodes": 8}


@dataclasses.dataclass(frozen=True)
class ExperimentDefaults:
    """What an experiment module fixes: its env and its default budget."""

    name: str
    env: str
    total_steps: int
    num_envs: int = 16
    eval_episodes: int = 50
    threshold: float = 0.9
    stop_at_threshold: bool = True
    agent_overrides: tuple[tuple[str, Any], ...] = ()
    train_env_overrides: tuple[tuple[str, Any], ...] = ()
    eval_env_overrides: tuple[tuple[str, Any], ...] = ()


def agent_config(
    defaults: ExperimentDefaults, algo: str, total_steps: int, num_envs: int, quick: bool = False
):
    """The experiments' agent: the paper's NDDQN (or `algo`) with run-length schedules.

    Departures from `DQNConfig`'s paper defaults, all measured on grid10: epsilon
    decays over the first 40 % of the budget and ends at 0.01, because at 0.05 a random
    action in a 1 m corridor crashes so often that the training success rate stalls
    near 60 % even when the greedy policy is perfect; beta anneals over the whole
    budget; 4 gradient updates per iteration of `num_envs` env steps. `algo="ppo"`
    gives `PPOConfig`'s documented defaults with chunks of about 512 steps per env.
    """
    from nddqn_jax.agents import dqn, ppo

    if algo == "ppo":
        rollout = ppo.PPOConfig.rollout_length
        per_chunk = (QUICK["iterations_per_chunk"] if quick else 512) // rollout
        return ppo.PPOConfig(
            num_envs=num_envs,
            iterations_per_chunk=max(1, min(per_chunk, total_steps // (num_envs * rollout))),
            hidden_sizes=(64, 64) if quick else ppo.PPOConfig.hidden_sizes,
        )
    fields = {
        "num_envs": num_envs,
        "iterations_per_chunk": min(
            QUICK["iterations_per_chunk"] if quick else 250, max(1, total_steps // num_envs)
        ),
        "epsilon_decay_steps": max(1, int(0.4 * total_steps)),
        "epsilon_end": 0.01,
        "beta_steps": total_steps,
        "updates_per_iteration": 4,
        "learning_starts": 500,
        **dict(defaults.agent_overrides),
    }
    if quick:
        fields.update(learning_starts=256, capacity=4_096, hidden_sizes=(64, 64))
    return dqn.preset(algo, **fields)


def build_parser(defaults: ExperimentDefaults, description: str) -> argparse.ArgumentParser:
    from nddqn_jax.agents.dqn import PRESETS

    p = argparse.ArgumentParser(
        prog=f"python -m experiments.{defaults.name}",
        description=description,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "--algo",
        default="nddqn",
        choices=[*sorted(PRESETS), "ppo", "all"],
        help="agent: NDDQN, one of its ablations, baseline DQN, or PPO; 'all' trains "
        f"{', '.join(COMPARED_ALGOS)} in turn (a sub-directory each) and writes comparison.md",
    )
    p.add_argument("--seeds", type=int, default=1, help="seeds trained together by vmap")
    p.add_argument("--seed", type=int, default=0, help="base seed (seed k uses seed + k)")
    p.add_argument(
        "--num-envs", type=int, default=defaults.num_envs, help="parallel environments per seed"
    )
    p.add_argument(
        "--total-steps", type=int, default=defaults.total_steps, help="env-step budget per seed"
    )
    p.add_argument(
        "--threshold",
        type=float,
        default=defaults.threshold,
        help="moving success rate (last 100 episodes) that counts as converged and stops training",
    )
    p.add_argument(
        "--eval-episodes",
        type=int,
        default=defaults.eval_episodes,
        help="greedy evaluation episodes after training",
    )
    p.add_argument("--env", default=defaults.env, help="registered env name")
    p.add_argument(
        "--map",
        default=None,
        help="a text or PNG grid map file to train on (envs/map_files.py; grid envs only)",
    )
    p.add_argument(
        "--mode",
        default=None,
        choices=("kinematic", "dynamic"),
        help="fidelity of the MJX scenes (ignored by the grid maps)",
    )
    p.add_argument("--out", default=None, help="run directory (default runs/<exp>/<time>)")
    p.add_argument(
        "--resume", action="store_true", help="continue the run in --out from its newest checkpoint"
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="a tiny budget for smoke runs (overrides the sizes above)",
    )
    p.add_argument(
        "--devices",
        type=int,
        default=None,
        help="host CPU devices to shard over (default: the number of cores)",
    )
    p.add_argument(
        "--coordinator",
        default=None,
        help="HOST:PORT of process 0 for a multi-process run (one process per host), or "
        "'auto' to detect SLURM/Open MPI; default $NDDQN_COORDINATOR",
    )
    p.add_argument(
        "--num-processes", type=int, default=None, help="processes in a multi-process run"
    )
    p.add_argument(
        "--process-id", type=int, default=None, help="this process, 0 .. num-processes - 1"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def training_exit(err: Exception) -> int:
    """Print a stopped training's message; its exit code (130 interrupted, 3 non-finite)."""
    from nddqn_jax import train

    if isinstance(err, train.TrainingInterrupted):
        print(f"interrupted: {err}", file=sys.stderr)
        return 130
    print(f"error: {err}", file=sys.stderr)
    return 3


def main(defaults: ExperimentDefaults, description: str, argv: list[str] | None = None) -> int:
    args = build_parser(defaults, description).parse_args(argv)
    from nddqn_jax.runtime import (
        enable_compilation_cache,
        init_distributed,
        set_host_device_count,
    )

    try:
        set_host_device_count(args.devices)
        init_distributed(args.coordinator, args.num_processes, args.process_id)
    except (ValueError, RuntimeError) as err:
        return _fail(str(err))
    enable_compilation_cache()
    try:
        if args.algo == "all":
            return _run_all(defaults, args)
        return _run(defaults, args)
    except (ValueError, FileNotFoundError) as err:
        return _fail(str(err).splitlines()[0])


def _run_all(defaults: ExperimentDefaults, args) -> int:
    """`--algo all`: each of COMPARED_ALGOS in `<out>/<algo>/`, then comparison.md.

    Early stopping is off so that every algorithm trains the same env-step budget.
    """
    from experiments.ablation import write_comparison
    from nddqn_jax.runtime import is_main_process

    out = (
        Path(args.out)
        if args.out
        else Path("runs") / defaults.name / time.strftime("%Y%m%d-%H%M%S")
    )
    equal_budget = dataclasses.replace(defaults, stop_at_threshold=False)
    for algo in COMPARED_ALGOS:
        sub_args = argparse.Namespace(**{**vars(args), "algo": algo, "out": str(out / algo)})
        code = _run(equal_budget, sub_args)
        if code != 0:
            return code
    if not is_main_process():
        return 0
    print(write_comparison(out, list(COMPARED_ALGOS), args.env))
    print(f"comparison: {out / 'comparison.md'}")
    return 0


def _run(defaults: ExperimentDefaults, args) -> int:
    import envs
    from nddqn_jax import checkpoint, train
    from nddqn_jax.agents import dqn, ppo
    from nddqn_jax.runtime import is_main_process

    if args.resume and not args.out:
        raise ValueError("--resume needs --out <run directory>")
    if args.resume and checkpoint.latest(Path(args.out) / "checkpoints") is None:
        raise ValueError(f"--resume: no checkpoint in {Path(args.out) / 'checkpoints'}")
    # Explicit sizes are checked before --quick replaces them.
    for name in ("total_steps", "num_envs", "eval_episodes", "seeds"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.seed < 0:
        raise ValueError(f"--seed must be >= 0, got {args.seed}")
    if not 0 < args.threshold <= 1:
        raise ValueError(f"--threshold must be in (0, 1], got {args.threshold}")
    sizes = dict(
        total_steps=args.total_steps, num_envs=args.num_envs, eval_episodes=args.eval_episodes
    )
    if args.quick:
        sizes.update({k: v for k, v in QUICK.items() if k in sizes})

    # Everything that validates cheaply comes before building the envs (MJX: slow).
    total = sizes["total_steps"]
    config = agent_config(defaults, args.algo, total, sizes["num_envs"], args.quick)
    run_config = train.RunConfig(
        total_env_steps=total,
        num_seeds=args.seeds,
        seed=args.seed,
        success_threshold=args.threshold,
        stop_at_threshold=defaults.stop_at_threshold,
    )
    env_overrides = {}
    if args.mode is not None and not args.env.startswith("grid"):
        env_overrides["mode"] = args.mode
    if args.map is not None:
        if not args.env.startswith("grid"):
            raise ValueError(f"--map needs a grid env, got --env {args.env}")
        env_overrides["map_path"] = args.map
    same_env = args.env == defaults.env  # the scene-specific task overrides apply
    train_overrides = dict(defaults.train_env_overrides) if same_env else {}
    eval_overrides = dict(defaults.eval_env_overrides) if same_env else {}
    env = envs.make(args.env, **env_overrides, **train_overrides)
    eval_env = envs.make(args.env, **env_overrides, **eval_overrides)
    agent = (ppo if args.algo == "ppo" else dqn).make_train(config, env)
    out = (
        Path(args.out)
        if args.out
        else Path("runs") / defaults.name / time.strftime("%Y%m%d-%H%M%S")
    )
    main_process = is_main_process()  # only process 0 of a multi-process run writes
    if main_process:
        out.mkdir(parents=True, exist_ok=True)
    if main_process and not args.resume:
        (out / "config.json").write_text(
            json.dumps(
                {
                    "experiment": defaults.name,
                    "env": args.env,
                    "env_overrides": env_overrides,
                    "train_env_overrides": train_overrides,
                    "eval_env_overrides": eval_overrides,
                    "algo": args.algo,
                    "agent": config.to_dict(),
                    "run": dataclasses.asdict(run_config),
                    "eval_episodes": sizes["eval_episodes"],
                    "quick": args.quick,
                },
                indent=2,
            )
        )
    if main_process:
        print(
            f"{defaults.name}: training {args.algo} on {args.env} ({args.seeds} seed(s), "
            f"{sizes['num_envs']} envs, budget {total} steps/seed); outputs in {out}"
        )
    try:
        result = train.run(
            agent, run_config, out, resume=args.resume, progress=not args.no_progress
        )
    except (train.TrainingInterrupted, train.NonFiniteError) as err:
        return training_exit(err)
    except checkpoint.CheckpointError as err:
        return _fail(str(err))
    if not main_process:
        return 0

    from experiments import report

    evaluation = report.evaluate_and_write(
        out, agent, eval_env, result, sizes["eval_episodes"], run_config
    )
    report.write_figures(out, eval_env, result, evaluation, args.algo)
    summary = report.write_summary(out, args, result, evaluation, run_config)
    print(summary)
    print(f"outputs: {out}")
    return 0
