"""Shared wiring of the experiments: CLI options, env + agent + training, outputs.

Each experiment module (`e1`, `e2`, `grid`) names its entry of `experiments.defaults`
and calls `main`. Outputs go to `runs/<experiment>/<timestamp>/` (or `--out`):
`config.json`, `metrics.csv`, `episodes.csv`, `checkpoints/`, `eval.json`,
`eval_paths.npz`, `reward_curve.png`, `paths.png` and `summary.md`; `--algo all`
writes one such directory per algorithm, `study.json` and `comparison.md`.
Signals, exit codes and `--resume` are handled by `experiments.cli`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from experiments import cli, robot_options
from experiments.defaults import (
    COMPARED_ALGOS,
    PPO_GAMMA,
    QUICK,
    ExperimentDefaults,
    same_experiment_env,
)

# Re-exported for older imports (`experiments.common.ExperimentDefaults` etc.).
__all__ = ["COMPARED_ALGOS", "QUICK", "ExperimentDefaults", "agent_config", "main"]
training_exit = cli.training_exit

# The options that shape a run: what `--resume` reads back from the run's config.json.
RUN_OPTIONS = (
    "algo", "env", "seeds", "seed", "num_envs", "total_steps", "threshold",
    "eval_episodes", "map", "mode", "quick", "reward", *robot_options.OPTIONS,
)  # fmt: skip
# The DQN family's learner options (argparse dests, named as `DQNConfig`'s fields): None
# keeps `agent_config`'s value. PPO trains with `PPOConfig`'s own and refuses them;
# `--algo all` gives them to its DQN-family algorithms only.
LEARNER_OPTIONS = ("learning_rate", "batch_size", "updates_per_iteration", "capacity")
# The experiments' gradient updates per iteration (`agent_config`), unless the
# experiment's own learner (`ExperimentDefaults.learner`) says otherwise.
UPDATES_PER_ITERATION = 4
# What the learner options are when an experiment leaves them alone (the help's "else").
LEARNER_DEFAULTS = {
    "learning_rate": "5e-4, the paper's",
    "batch_size": "64, the paper's",
    "updates_per_iteration": UPDATES_PER_ITERATION,
    "capacity": "50000, the paper's",
}
RUN_OPTIONS += LEARNER_OPTIONS


def agent_config(
    defaults: ExperimentDefaults,
    algo: str,
    total_steps: int,
    num_envs: int,
    quick: bool = False,
    learner: dict[str, Any] | None = None,
):
    """The experiments' agent: the paper's NDDQN (or `algo`) with run-length schedules.

    Departures from `DQNConfig`'s paper defaults: epsilon decays over the first 40 % of
    the budget and ends at 0.01, because a random action in a 1 m corridor crashes, so a
    larger final epsilon holds the training success rate far below what the greedy
    policy reaches (docs/training.md, "DQN-family defaults"); beta anneals over the
    whole budget; `UPDATES_PER_ITERATION` gradient updates per iteration of `num_envs`
    env steps. `algo="ppo"` gives `PPOConfig`'s documented defaults with chunks of about
    512 steps per env, except gamma = 0.99 (PPO's usual discount; the env's shaping
    follows it): with GAE advantages normalised per minibatch, a goal worth
    `100 gamma^T` barely stands out from a time-out when the path is 40+ steps long and
    gamma = 0.95 (docs/reward.md, "Why the grid maps train from random starts").

    `learner` (`LEARNER_OPTIONS` -> value; None entries ignored) overrides the DQN
    family's learning rate, batch size and updates per iteration last; PPO refuses it.
    """
    from nddqn_jax.agents import dqn, ppo

    learner = {k: v for k, v in (learner or {}).items() if v is not None}
    if algo == "ppo" and learner:
        raise ValueError(learner_refusal(learner))
    if algo == "ppo":
        rollout = ppo.PPOConfig.rollout_length
        per_chunk = (QUICK["iterations_per_chunk"] if quick else 512) // rollout
        return ppo.PPOConfig(
            gamma=PPO_GAMMA,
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
        "updates_per_iteration": UPDATES_PER_ITERATION,
        "learning_starts": 500,
        **dict(defaults.agent_overrides),
    }
    if quick:
        fields.update(learning_starts=256, capacity=4_096, hidden_sizes=(64, 64))
    fields.update(learner)
    return dqn.preset(algo, **fields)


def learner_refusal(learner: dict[str, Any]) -> str:
    """The one-line refusal of learner options for a run that trains PPO."""
    names = " ".join(cli.option_name(name) for name in learner)
    return (
        f"{names}: the DQN family's learner options; PPO trains with PPOConfig's own "
        "(docs/training.md; --algo all gives them to NDDQN and DQN only)"
    )


def learner_options(args) -> dict[str, Any]:
    """The learner options given on the command line (`LEARNER_OPTIONS`), checked."""
    given = {name: getattr(args, name, None) for name in LEARNER_OPTIONS}
    given = {name: value for name, value in given.items() if value is not None}
    for name, low in (("batch_size", 1), ("updates_per_iteration", 0), ("capacity", 1)):
        if name in given and given[name] < low:
            raise ValueError(f"{cli.option_name(name)} must be >= {low}, got {given[name]}")
    rate = given.get("learning_rate")
    if rate is not None and not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"--learning-rate must be a finite number > 0, got {rate}")
    return given


# -- greedy evaluation during training, and its stop rule (nddqn_jax.greedy) ----------
GREEDY_OPTIONS = ("eval_every", "eval_batch", "stop_when", "eval_jitter", "eval_noise")
RUN_OPTIONS += GREEDY_OPTIONS  # read back by --resume like the others
STOP_NONE = "none"  # --stop-when none: no stop rule (the whole budget)
STOP_KEYS = {
    "success": "min_success",
    "per_leg": "min_per_leg",
    "goals_success": "min_goals_success",
    "goals_per_leg": "min_goals_per_leg",
    "consecutive": "consecutive",
}


def experiment_help(defaults: ExperimentDefaults) -> dict[str, str]:
    """The "default ..." text of the greedy and learner options, as `defaults` fills them.

    An experiment's own greedy rule and learner (`ExperimentDefaults.greedy`, `.learner`)
    apply on its own scenes only, and the rule not under --quick or --sweep
    (`fill_defaults`), so the text names where, and what applies elsewhere."""
    from nddqn_jax.train import RunConfig

    greedy, learner = dict(defaults.greedy), dict(defaults.learner)
    where = f"on {defaults.env}"
    rule_off = "with --quick, --sweep or another --env"
    text = {
        "eval_every": "default 0: none",
        "eval_batch": f"default {RunConfig.eval_batch}",
        "eval_jitter": "default --no-eval-jitter",
        "eval_noise": "default 0",
        "stop_when": "default none",
        "updates_per_iteration": f"default {UPDATES_PER_ITERATION}",
    }
    shown = {
        "eval_every": lambda v: f"default {v} {where}, 0 {rule_off}",
        "eval_batch": lambda v: f"default {v} {where}, else {RunConfig.eval_batch}",
        "eval_jitter": lambda v: f"default --{'' if v else 'no-'}eval-jitter {where}",
        "eval_noise": lambda v: f"default {v} {where}, else 0",
        "stop_when": lambda v: f"default {v} {where}, none {rule_off}",
    }
    for name, value in greedy.items():
        text[name] = shown[name](value)
    for name, value in learner.items():
        generic = LEARNER_DEFAULTS[name]
        if str(value) == str(generic).split(",")[0]:  # the experiment keeps the generic one
            text[name] = f"default {generic}"
        else:
            text[name] = f"default {value} {where}, else {generic}"
    return text


def add_greedy_options(p: argparse.ArgumentParser, shown: dict[str, str] | None = None) -> None:
    """--eval-every, --eval-batch, --eval-jitter, --eval-noise, --stop-when; `shown`
    (dest -> "default ...") says what the experiment fills in (`experiment_help`)."""
    shown = {
        "eval_every": "default: the experiment's, docs/training.md",
        "eval_batch": "default 16",
        "eval_jitter": "default: the experiment's",
        "eval_noise": "default: the experiment's, else 0",
        "stop_when": "default: the experiment's",
        **(shown or {}),
    }
    p.add_argument(
        "--eval-every",
        type=int,
        default=None,
        help="greedy evaluation of the current policy every N chunks (and after the last), "
        f"written to greedy.csv; 0: none ({shown['eval_every']})",
    )
    p.add_argument(
        "--eval-batch",
        type=int,
        default=None,
        help=f"episodes of each of those evaluations (one fixed batch; {shown['eval_batch']})",
    )
    p.add_argument(
        "--eval-jitter",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="start those evaluations' tours from a pose jittered by up to 0.3 m and 0.5 rad "
        f"(the final evaluation's start jitter; MJX scenes; {shown['eval_jitter']})",
    )
    p.add_argument(
        "--eval-noise",
        type=float,
        default=None,
        metavar="STD",
        help="add Gaussian range noise of STD metres to what the policy sees in those "
        f"evaluations' main batch (as the final evaluation's noise rows; {shown['eval_noise']})",
    )
    p.add_argument(
        "--stop-when",
        default=None,
        metavar="success=S,per_leg=L,goals_per_leg=G,consecutive=K",
        help="'none': train the whole budget; or stop training once every seed's greedy "
        "evaluation had success >= S and/or "
        "per-leg success >= L in K evaluations in a row (K default 2; needs --eval-every); "
        "goals_success=, goals_per_leg= test a second batch of the training task's episodes "
        f"(E1/E2: 7 random goals each); the budget becomes a cap ({shown['stop_when']})",
    )


def greedy_run_config(args) -> dict[str, Any]:
    """The RunConfig fields of the options above; ValueError (one line) on bad values."""
    from nddqn_jax.greedy import GreedyStop

    every = getattr(args, "eval_every", 0) or 0
    batch = getattr(args, "eval_batch", None)
    text = getattr(args, "stop_when", None)
    if every < 0:
        raise ValueError(f"--eval-every must be >= 0 (chunks; 0: off), got {every}")
    if batch is not None and batch < 1:
        raise ValueError(f"--eval-batch must be >= 1, got {batch}")
    fields: dict[str, Any] = {"eval_every": every}
    if batch is not None:
        fields["eval_batch"] = batch
    if text is None or text.strip().lower() == STOP_NONE:
        return fields
    if every == 0:
        raise ValueError("--stop-when needs --eval-every N >= 1 (greedy evaluations to stop on)")
    criteria: dict[str, Any] = {}
    for part in filter(None, (piece.strip() for piece in text.split(","))):
        key, sep, value = part.partition("=")
        key = key.strip()
        if not sep or key not in STOP_KEYS:
            raise ValueError(
                f"--stop-when: {part!r} is not one of "
                + ", ".join(f"{name}=" for name in STOP_KEYS)
            )
        try:
            criteria[STOP_KEYS[key]] = int(value) if key == "consecutive" else float(value)
        except ValueError:
            kind = "an int" if key == "consecutive" else "a number"
            raise ValueError(f"--stop-when: {key} must be {kind}, got {value!r}") from None
    try:
        fields["greedy_stop"] = GreedyStop(**criteria)
    except ValueError as err:
        raise ValueError(f"--stop-when {text}: {err}") from None
    return fields


def greedy_spec_options(args) -> dict[str, Any]:
    """The RunSpec fields of --eval-jitter and --eval-noise (`greedy_jitter`, and
    `greedy_noise` in metres; off without greedy evaluations); ValueError on a bad noise."""
    noise = getattr(args, "eval_noise", None)
    if noise is not None and not (math.isfinite(noise) and noise >= 0):
        raise ValueError(f"--eval-noise must be a finite number of metres >= 0, got {noise}")
    evaluating = bool(getattr(args, "eval_every", 0))
    return {
        "greedy_jitter": bool(getattr(args, "eval_jitter", None)) and evaluating,
        "greedy_noise": float(noise) if noise is not None and evaluating else 0.0,
    }


def build_parser(
    defaults: ExperimentDefaults,
    description: str,
    add_options: Callable[[argparse.ArgumentParser], None] | None = None,
    help_defaults: dict[str, str] | None = None,
) -> argparse.ArgumentParser:
    """The options every experiment takes; `add_options` adds the experiment's own.

    `help_defaults` replaces the "default X" of an option's help (the grid's budget and
    env follow --size)."""
    shown = {
        "num_envs": f"default {defaults.num_envs}",
        "total_steps": f"default {defaults.total_steps}",
        "eval_episodes": f"default {defaults.eval_episodes}",
        "env": f"default {defaults.env}",
        "threshold": f"default {defaults.threshold}",
        **(help_defaults or {}),
    }
    from nddqn_jax.presets import PRESETS

    p = cli.Parser(
        prog=f"python -m experiments.{defaults.name}",
        description=description,
        formatter_class=cli.HelpFormatter,
    )
    if add_options is not None:
        add_options(p)
    p.add_argument(
        "--algo",
        default="nddqn",
        choices=[*PRESETS, "ppo", "all"],
        help="agent: NDDQN, one of its ablations (no-nstep, no-per, no-double: the paper's "
        "-N-step, -PER, -DQL), baseline DQN, or PPO; 'all' trains "
        f"{', '.join(COMPARED_ALGOS)} in turn (a sub-directory each) and writes comparison.md",
    )
    p.add_argument(
        "--seeds", type=int, default=1, help="seeds trained together in one compiled call"
    )
    p.add_argument("--seed", type=int, default=0, help="base seed (seed k uses seed + k)")
    p.add_argument(
        "--num-envs",
        type=int,
        default=None,
        help=f"parallel environments per seed ({shown['num_envs']})",
    )
    p.add_argument(
        "--total-steps",
        type=int,
        default=None,
        help=f"env-step budget per seed ({shown['total_steps']})",
    )
    p.add_argument(
        "--threshold",
        type=float,
        default=None,
        help="moving success rate (last 100 episodes) that counts as converged "
        f"({shown['threshold']}"
        + ("; training stops there)" if defaults.stop_at_threshold else "; training goes on)"),
    )
    p.add_argument(
        "--eval-episodes",
        type=int,
        default=None,
        help=f"greedy evaluation episodes after training ({shown['eval_episodes']})",
    )
    p.add_argument("--env", default=None, help=f"registered env name ({shown['env']})")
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
    p.add_argument(
        "--reward",
        default="shaped",
        choices=("shaped", "paper", "progress"),
        help="reward preset (docs/reward.md): potential-based shaping without per-step "
        "bonus; the paper's eq. (19)-(20); or the previous default (paper + progress term)",
    )
    robot_options.add_options(p, dict(defaults.robot_options))
    p.add_argument(
        "--out", default=None, help=f"run directory (default runs/{defaults.name}/<time>)"
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out with the options it was started with",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="a tiny budget for smoke runs (overrides the sizes above; the main "
        "evaluation only, without random goals, noise and jitter)",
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
    p.add_argument(
        "--tensorboard",
        action="store_true",
        help="also write the per-chunk metrics as TensorBoard event files in "
        "<run dir>/tensorboard/ (needs tensorboardX; metrics.csv is written either way)",
    )
    own = {**experiment_help(defaults), **(help_defaults or {})}
    add_greedy_options(p, own)
    add_learner_options(p, own)
    p.add_argument(
        "--sweep",
        action="append",
        default=None,
        metavar="FIELD=V1,V2",
        help="train every combination of these values x every seed in one compiled call "
        "(repeat for more fields; DQN family; fields: learning_rate, gamma, tau, "
        "epsilon_start, epsilon_end, alpha, beta0, beta_final, max_grad_norm; gamma not "
        "under --reward shaped); one sub-directory per combination, sweep.md and sweep.csv",
    )
    return p


def add_learner_options(p: argparse.ArgumentParser, shown: dict[str, str] | None = None) -> None:
    """--learning-rate, --batch-size, --updates-per-iteration, --replay-capacity (DQN
    family); `shown` as in `add_greedy_options`."""
    shown = {name: f"default {value}" for name, value in LEARNER_DEFAULTS.items()} | (shown or {})
    p.add_argument(
        "--learning-rate",
        type=float,
        default=None,
        help=f"Adam's learning rate of the DQN family ({shown['learning_rate']})",
    )
    p.add_argument(
        "--batch-size",
        type=int,
        default=None,
        help=f"replay batch of each gradient update, DQN family ({shown['batch_size']})",
    )
    p.add_argument(
        "--updates-per-iteration",
        type=int,
        default=None,
        help="gradient updates per iteration of --num-envs env steps, DQN family "
        f"({shown['updates_per_iteration']})",
    )
    p.add_argument(
        "--replay-capacity",
        dest="capacity",
        type=int,
        default=None,
        metavar="N",
        help=f"transitions the replay holds, DQN family ({shown['capacity']})",
    )


def main(
    defaults: ExperimentDefaults,
    description: str,
    argv: list[str] | None = None,
    *,
    add_options: Callable[[argparse.ArgumentParser], None] | None = None,
    resolve: Callable[[argparse.Namespace, set[str]], ExperimentDefaults] | None = None,
    help_defaults: dict[str, str] | None = None,
) -> int:
    """Parse `argv` and run the experiment; returns the exit code.

    `resolve(args, given)` picks the defaults after parsing (the grid's `--size`).
    """
    parser = build_parser(defaults, description, add_options, help_defaults)
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    given = cli.given_options(parser, argv)
    return cli.run_cli(parser.prog, lambda session: _main(session, defaults, args, given, resolve))


def saved_options(saved: dict[str, Any]) -> dict[str, Any]:
    """The RUN_OPTIONS a run was started with, from its config.json.

    Runs written before config.json had a "cli" entry are read from their other fields.
    """
    from nddqn_jax.presets import canonical

    if "cli" in saved:
        # Runs written before the robot options trained with the env's own robot; runs
        # written before the learner options keep the learner their config.json records.
        return {
            **dict.fromkeys(robot_options.OPTIONS),
            **saved_learner(saved),
            **saved["cli"],
        }
    run, agent = saved.get("run", {}), saved.get("agent", {})
    overrides = saved.get("env_overrides", {})
    return {
        "algo": canonical(saved["algo"]),
        "env": saved["env"],
        "seeds": run["num_seeds"],
        "seed": run["seed"],
        "num_envs": agent["num_envs"],
        "total_steps": run["total_env_steps"],
        "threshold": run["success_threshold"],
        "eval_episodes": saved["eval_episodes"],
        "map": overrides.get("map_path"),
        "mode": overrides.get("mode"),
        "quick": bool(saved.get("quick", False)),
        # Runs written before --reward trained with what is now the "progress" preset.
        "reward": saved.get("reward", "progress"),
        **dict.fromkeys(robot_options.OPTIONS),
        **saved_learner(saved),
    }


def saved_learner(saved: dict[str, Any]) -> dict[str, Any]:
    """The learner options of a DQN-family run's config.json (its "agent"); None for PPO
    and for the files that record no agent (study.json, sweep.json)."""
    agent = saved.get("agent", {})
    if saved.get("algo") == "ppo" or "updates_per_iteration" not in agent:
        return dict.fromkeys(LEARNER_OPTIONS)
    # Runs written before --replay-capacity trained with the capacity their agent records.
    return {name: agent.get(name) for name in LEARNER_OPTIONS}


def _main(session: cli.Session, defaults, args, given: set[str], resolve) -> int:
    import envs
    from nddqn_jax.runtime import enable_compilation_cache, init_distributed, set_host_device_count

    try:
        set_host_device_count(args.devices)
        init_distributed(args.coordinator, args.num_processes, args.process_id)
    except (ValueError, RuntimeError) as err:
        return cli.fail(str(err))
    enable_compilation_cache()
    if args.resume:
        if not args.out:
            raise ValueError("--resume needs --out <run directory>")
        where, saved = cli.read_saved_options(
            Path(args.out), ("sweep.json", "study.json", "config.json")
        )
        if where.name == "config.json" and "sweep" in saved:
            raise ValueError(
                f"--resume: {args.out} is part of the sweep in {Path(args.out).parent}; "
                f"resume the whole sweep with --resume --out {Path(args.out).parent}"
            )
        experiment = saved.get("experiment")
        if experiment not in (None, defaults.name):
            raise ValueError(
                f"--resume: {where} was written by python -m experiments.{experiment}; "
                "resume it with that command"
            )
        args = cli.resume_options(args, given, saved_options(saved), Path(args.out))
    if args.map is not None:
        # Absolute, so that a resume or a notebook started elsewhere finds the same file.
        args.map = str(Path(args.map).expanduser().resolve())
        if args.env is None and not defaults.env.startswith("grid"):
            # Not the grid-file env by default: that would train a grid map in this
            # experiment's run directory, with none of its scene, tasks or evaluation.
            raise ValueError(
                f"--map needs a grid env; experiments.{defaults.name} trains on "
                f"{defaults.env} (a map of your own: python -m experiments.grid --map FILE)"
            )
        if args.env is None:
            args.env = "grid-file"
    if resolve is not None:
        defaults = resolve(args, given)
    fill_defaults(defaults, args)
    if args.env not in envs.list_envs():
        raise ValueError(f"unknown env {args.env!r}; registered: {', '.join(envs.list_envs())}")
    # Checked before `--algo all` writes its study.json (PPO's refusal: `agent_config`).
    learner_options(args)
    if getattr(args, "sweep", None):
        from experiments import sweeps

        return sweeps.run(session, defaults, args)
    if args.algo == "all":
        return _run_all(session, defaults, args)
    return _run(session, defaults, args)


def fill_defaults(defaults: ExperimentDefaults, args) -> None:
    """Fill what `args` leaves out (None) from `defaults`: the env, the sizes, the
    threshold, and on the experiment's scenes only (`same_experiment_env`; another `--env`
    keeps its env's robot and trains the whole budget) its robot options
    (`ExperimentDefaults.robot_options`: 17 rays) and its greedy evaluation and stop rule
    (`ExperimentDefaults.greedy`: E1's) and, for the DQN family, its learner options
    (`ExperimentDefaults.learner`: E1's). `--eval-every 0` or `--stop-when none` turn the
    default rule off, and a sweep or a `--quick` run never gets it. A resumed run keeps
    what it was started with: its options were read back from its cli entry, where None
    means the env's robot and no evaluations. Filled values go into config.json's `cli`
    (and the robot's into `env_overrides`) like given ones."""
    for name in ("env", "num_envs", "total_steps", "eval_episodes", "threshold"):
        if getattr(args, name) is None:
            setattr(args, name, getattr(defaults, name))
    own = not getattr(args, "resume", False) and same_experiment_env(args.env, defaults.env)
    # A sweep (which refuses a stop rule) trains every combination's whole budget, and
    # --quick (a smoke run: the main evaluation only) evaluates nothing during training.
    plain = not (getattr(args, "sweep", None) or getattr(args, "quick", False))
    greedy = dict(defaults.greedy) if own and plain else {}
    if getattr(args, "eval_every", None) == 0:  # no evaluations asked for: no default rule
        greedy.pop("stop_when", None)
    for name in GREEDY_OPTIONS:
        if getattr(args, name, None) is None and name in greedy:
            setattr(args, name, greedy[name])
    if getattr(args, "eval_every", None) is None:
        args.eval_every = 0
    if not own:
        return
    for name, value in defaults.robot_options:
        # A training-only option of the experiment applies to the scenes that take it
        # (E2's training movers not on e2-patrol, whose movers follow fixed segments).
        if args.env not in robot_options.TRAIN_ONLY.get(name, (args.env,)):
            continue
        if getattr(args, name, None) is None:
            setattr(args, name, value)
    if args.algo not in ("ppo", "all"):  # --algo all: per algorithm (`_run_all`)
        fill_learner(defaults, args)


def fill_learner(defaults: ExperimentDefaults, args) -> None:
    """The experiment's learner options (`ExperimentDefaults.learner`: E1's 2 updates
    per iteration, E2's replay and batch) where `args` leaves them out; for the DQN
    family only. A `--quick` run keeps its own small replay (`agent_config`)."""
    for name, value in defaults.learner:
        if name == "capacity" and getattr(args, "quick", False):
            continue
        if getattr(args, name, None) is None:
            setattr(args, name, value)


def _run_options(args) -> dict[str, Any]:
    return {name: getattr(args, name) for name in RUN_OPTIONS}


def _default_out(defaults: ExperimentDefaults) -> Path:
    return Path("runs") / defaults.name / time.strftime("%Y%m%d-%H%M%S")


def _run_all(session: cli.Session, defaults: ExperimentDefaults, args) -> int:
    """`--algo all`: each of COMPARED_ALGOS in `<out>/<algo>/`, then comparison.md.

    Early stopping is off so that every algorithm trains the same env-step budget.
    `study.json` in `<out>` records the options, so that `--resume --out <out>` reloads
    the algorithms that finished, continues the interrupted one and trains the rest.
    """
    from experiments.report import write_comparison
    from nddqn_jax.runtime import is_main_process

    out = Path(args.out) if args.out else _default_out(defaults)
    if is_main_process():
        out.mkdir(parents=True, exist_ok=True)
        if not args.resume:
            study = {"experiment": defaults.name, "algos": list(COMPARED_ALGOS)}
            (out / "study.json").write_text(
                json.dumps({**study, "cli": _run_options(args)}, indent=2)
            )
    session.out = out
    equal_budget = dataclasses.replace(defaults, stop_at_threshold=False)
    for algo in COMPARED_ALGOS:
        sub = out / algo
        sub_args = argparse.Namespace(
            **{**vars(args), "algo": algo, "out": str(sub), "resume": args.resume}
        )
        saved = sub / "config.json"
        if algo == "ppo":  # the learner options are the DQN family's; PPO keeps its own
            vars(sub_args).update(dict.fromkeys(LEARNER_OPTIONS))
        elif args.resume and saved.is_file():  # what the algorithm was started with
            vars(sub_args).update(saved_learner(json.loads(saved.read_text())))
        elif same_experiment_env(args.env, defaults.env):
            fill_learner(defaults, sub_args)
        code = _run(session, equal_budget, sub_args)
        if code != 0:
            return code
    if not is_main_process():
        return 0
    print(write_comparison(out, list(COMPARED_ALGOS), args.env))
    print(f"comparison: {out / 'comparison.md'}")
    return 0


def _run(session: cli.Session, defaults: ExperimentDefaults, args) -> int:
    """One algorithm's run of the experiment: `args` to a `RunSpec`, then the pipeline."""
    from experiments import pipeline

    spec = run_spec(defaults, args)
    out = Path(args.out) if args.out else _default_out(defaults)
    pipeline.train_and_evaluate(
        session,
        spec,
        out,
        resume=bool(args.resume),
        progress=not args.no_progress,
        tensorboard=bool(getattr(args, "tensorboard", False)),
    )
    return 0


def run_spec(defaults: ExperimentDefaults, args):
    """The `pipeline.RunSpec` of one algorithm's run; ValueError (one line) on bad options."""
    from experiments import pipeline
    from nddqn_jax import train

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
    env_overrides = {}
    if args.mode is not None and not args.env.startswith("grid"):
        env_overrides["mode"] = args.mode
    if args.map is not None:
        if not args.env.startswith("grid"):
            raise ValueError(f"--map needs a grid env, got --env {args.env}")
        env_overrides["map_path"] = args.map
    env_overrides.update(robot_options.env_overrides(args, args.env))
    # The scene-specific task overrides apply (E2's variants count as E2).
    same_env = same_experiment_env(args.env, defaults.env)
    spec = pipeline.RunSpec(
        experiment=defaults.name,
        env=args.env,
        env_overrides=env_overrides,
        train_env_overrides=dict(defaults.train_env_overrides) if same_env else {},
        eval_env_overrides=dict(defaults.eval_env_overrides) if same_env else {},
        algo=args.algo,
        agent=agent_config(
            defaults, args.algo, total, sizes["num_envs"], args.quick, learner_options(args)
        ),
        run=train.RunConfig(
            total_env_steps=total,
            num_seeds=args.seeds,
            seed=args.seed,
            success_threshold=args.threshold,
            stop_at_threshold=defaults.stop_at_threshold,
            **greedy_run_config(args),
        ),
        eval_episodes=sizes["eval_episodes"],
        quick=args.quick,
        cli=_run_options(args),
        label=args.env + (f" ({Path(args.map).name})" if args.map is not None else ""),
        reward=args.reward,
        extra_evaluations=not args.quick,
        eval_env=defaults.eval_env,
        # --quick evaluates each section on the quick main evaluation's episode count.
        sections=tuple(
            dataclasses.replace(s, episodes=QUICK["eval_episodes"]) if args.quick else s
            for s in defaults.sections
        ),
        train_only_overrides=robot_options.train_overrides(args, args.env),
        **greedy_spec_options(args),
    )
    return spec
