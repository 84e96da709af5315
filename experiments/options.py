"""The experiments' command line: the argparse parser of `ExperimentConfig`'s options.

`build_parser(defaults, description)` gives every experiment's options, each with the
help text of its `experiments.config.ExperimentConfig` field and the experiment's
"default ..." in it (`experiment_help`). Options the experiment fills in default to
None here, so that `experiments.config.from_args` can tell them from given ones;
`add_greedy_options` and `add_learner_options` are shared with the ablation.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Mapping

from experiments import cli, robot_options
from experiments.agent_options import LEARNER_DEFAULTS, UPDATES_PER_ITERATION
from experiments.config import field_default, help_text
from experiments.defaults import ExperimentDefaults


def experiment_help(defaults: ExperimentDefaults) -> dict[str, str]:
    """The "default ..." text of the greedy and learner options, as `defaults` fills them.

    An experiment's own greedy rule and learner (`ExperimentDefaults.greedy`, `.learner`)
    apply on its own scenes only, and the rule not under --quick or --sweep
    (`experiments.config.from_args`), so the text names where, and what applies elsewhere."""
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
    p.add_argument("--eval-every", type=int, default=None, help=help_text("eval_every", shown))
    p.add_argument("--eval-batch", type=int, default=None, help=help_text("eval_batch", shown))
    p.add_argument(
        "--eval-jitter",
        action=argparse.BooleanOptionalAction,
        default=None,
        help=help_text("eval_jitter", shown),
    )
    p.add_argument(
        "--eval-noise", type=float, default=None, metavar="STD", help=help_text("eval_noise", shown)
    )
    p.add_argument(
        "--stop-when",
        default=None,
        metavar="success=S,per_leg=L,goals_per_leg=G,consecutive=K",
        help=help_text("stop_when", shown),
    )


def add_learner_options(p: argparse.ArgumentParser, shown: dict[str, str] | None = None) -> None:
    """--learning-rate, --learning-rate-end, --gamma, --batch-size, --updates-per-iteration,
    --n-step, --dueling, --replay-capacity, the teacher's --teacher-weight, --teacher-envs,
    --teacher-horizon and the training safety layer's --train-shield, --train-shield-penalty,
    --train-shield-weight, --train-shield-speed, --train-shield-envs (DQN family); `shown`
    as in `add_greedy_options`."""
    shown = {name: f"default {value}" for name, value in LEARNER_DEFAULTS.items()} | (shown or {})
    for name, kind in (
        ("learning_rate", float),
        ("learning_rate_end", float),
        ("gamma", float),
        ("batch_size", int),
        ("updates_per_iteration", int),
        ("n_step", int),
        ("teacher_weight", float),
        ("teacher_envs", int),
        ("teacher_horizon", int),
        ("shield_penalty", float),
        ("shield_weight", float),
        ("shield_speed", float),
        ("shield_envs", int),
    ):
        p.add_argument(
            cli.option_name(name), dest=name, type=kind, default=None, help=help_text(name, shown)
        )
    p.add_argument(
        cli.option_name("shield_act"),
        dest="shield_act",
        action="store_true",
        default=None,
        help=help_text("shield_act", shown),
    )
    p.add_argument(
        cli.option_name("dueling"),
        action="store_true",
        default=None,
        help=help_text("dueling", shown),
    )
    p.add_argument(
        cli.option_name("capacity"),
        dest="capacity",
        type=int,
        default=None,
        metavar="N",
        help=help_text("capacity", shown),
    )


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
        "at_threshold": "stops there" if defaults.stop_at_threshold else "goes on",
        "name": defaults.name,
        **(help_defaults or {}),
    }
    p = cli.Parser(
        prog=f"python -m experiments.{defaults.name}",
        description=description,
        formatter_class=cli.HelpFormatter,
    )
    if add_options is not None:
        add_options(p)
    _add_run_options(p, shown)
    robot_options.add_options(p, dict(defaults.robot_options))
    _add_session_options(p, shown)
    own = {**experiment_help(defaults), **(help_defaults or {})}
    add_greedy_options(p, own)
    add_learner_options(p, own)
    p.add_argument(
        "--sweep", action="append", default=None, metavar="FIELD=V1,V2", help=help_text("sweep", {})
    )
    return p


def _add_run_options(p: argparse.ArgumentParser, shown: Mapping[str, str]) -> None:
    """What the run trains: --algo, the seeds and sizes, the env, its map, mode and reward."""
    from nddqn_jax.presets import PRESETS

    p.add_argument(
        "--algo",
        default=field_default("algo"),
        choices=[*PRESETS, "ppo", "all"],
        help=help_text("algo", shown),
    )
    for name in ("seeds", "seed"):
        p.add_argument(
            cli.option_name(name),
            type=int,
            default=field_default(name),
            help=help_text(name, shown),
        )
    for name, kind in (
        ("num_envs", int),
        ("total_steps", int),
        ("threshold", float),
        ("eval_episodes", int),
    ):
        p.add_argument(cli.option_name(name), type=kind, default=None, help=help_text(name, shown))
    for name, choices in (
        ("env", None),
        ("map", None),
        ("mode", ("kinematic", "dynamic")),
        ("reward", ("shaped", "paper", "progress")),
    ):
        p.add_argument(
            cli.option_name(name),
            default=field_default(name) if name == "reward" else None,
            choices=choices,
            help=help_text(name, shown),
        )


def _add_session_options(p: argparse.ArgumentParser, shown: Mapping[str, str]) -> None:
    """Where and how the command runs: --out, --resume, --quick, the devices and
    processes, the progress bar, TensorBoard."""
    p.add_argument("--out", default=None, help=help_text("out", shown))
    for name in ("resume", "quick"):
        p.add_argument(cli.option_name(name), action="store_true", help=help_text(name, shown))
    p.add_argument("--devices", type=int, default=None, help=help_text("devices", shown))
    p.add_argument("--coordinator", default=None, help=help_text("coordinator", shown))
    for name in ("num_processes", "process_id"):
        p.add_argument(cli.option_name(name), type=int, default=None, help=help_text(name, shown))
    for name in ("no_progress", "tensorboard"):
        p.add_argument(cli.option_name(name), action="store_true", help=help_text(name, shown))
