"""One experiment run's options: the frozen, validated `ExperimentConfig`.

An experiment command (`python -m experiments.e1`, `e2`, `grid`, `generalise`) parses
its command line once (`experiments.options.build_parser`) and turns it into one
`ExperimentConfig` with `from_command_line`: the options given, the run's own on
`--resume` (`experiments.resume.saved_run_options`, the one reader of a run's saved
options), and the experiment's defaults (`experiments.defaults.ExperimentDefaults`)
for what is left out. Every field's `help` metadata is its `--help` text (with the
experiment's "default ..." filled in by `experiments.options`), and `__post_init__`
checks the values with one-line ValueErrors, so a bad option fails before anything is
built or written. The robot options (`experiments.robot_options.OPTIONS`) live in
the `robot` mapping and read as attributes like the other fields, so that
`robot_options` keeps its own flags and checks. The pipeline
(`experiments.pipeline.run_spec`) turns a config into a run.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable, Mapping
from pathlib import Path
from types import MappingProxyType
from typing import Any

from experiments import agent_options, cli, robot_options
from experiments.agent_options import GREEDY_OPTIONS, LEARNER_OPTIONS
from experiments.defaults import COMPARED_ALGOS, ExperimentDefaults, same_experiment_env
from experiments.resume import saved_run_options

# The options that shape a run, in the order config.json's `cli` entry records them:
# what `--resume` reads back.
RUN_OPTIONS = (
    "algo", "env", "seeds", "seed", "num_envs", "total_steps", "threshold",
    "eval_episodes", "map", "mode", "quick", "reward", *robot_options.OPTIONS,
    *LEARNER_OPTIONS, *GREEDY_OPTIONS,
)  # fmt: skip
# The fields whose value comes from the experiment when the command line leaves them out.
SIZES = ("env", "num_envs", "total_steps", "eval_episodes", "threshold")


def _option(help: str, **kwargs: Any) -> Any:
    """A field with its `--help` text; `{name}` in it is the experiment's "default ..."."""
    return dataclasses.field(metadata={"help": help}, **kwargs)


@dataclasses.dataclass(frozen=True, kw_only=True)
class ExperimentConfig:
    """Every option of one experiment run, filled in and checked (module docstring)."""

    # -- the run: agent, seeds, budget, env ---------------------------------------------
    algo: str = _option(
        "agent: NDDQN, one of its ablations (no-nstep, no-per, no-double: the paper's "
        "-N-step, -PER, -DQL), baseline DQN, or PPO; 'all' trains "
        f"{', '.join(COMPARED_ALGOS)} in turn (a sub-directory each) and writes comparison.md",
        default="nddqn",
    )
    seeds: int = _option("seeds trained together in one compiled call", default=1)
    seed: int = _option("base seed (seed k uses seed + k)", default=0)
    num_envs: int = _option("parallel environments per seed ({num_envs})")
    total_steps: int = _option("env-step budget per seed ({total_steps})")
    threshold: float = _option(
        "moving success rate (last 100 episodes) that counts as converged "
        "({threshold}; training {at_threshold})"
    )
    eval_episodes: int = _option("greedy evaluation episodes after training ({eval_episodes})")
    env: str = _option("registered env name ({env})")
    map: str | None = _option(
        "a text or PNG grid map file to train on (envs/map_files.py; grid envs only)",
        default=None,
    )
    mode: str | None = _option(
        "fidelity of the MJX scenes (ignored by the grid maps)", default=None
    )
    reward: str = _option(
        "reward preset (docs/reward.md): potential-based shaping without per-step "
        "bonus; the paper's eq. (19)-(20); or the previous default (paper + progress term)",
        default="shaped",
    )
    robot: Mapping[str, Any] = _option(
        "the robot and mover options (experiments.robot_options.OPTIONS; None: the env's "
        "own), their help in experiments.robot_options",
        default_factory=dict,
    )
    # -- where and how it runs ----------------------------------------------------------
    out: str | None = _option("run directory (default runs/{name}/<time>)", default=None)
    resume: bool = _option(
        "continue the run in --out with the options it was started with", default=False
    )
    quick: bool = _option(
        "a tiny budget for smoke runs (overrides the sizes above; the main "
        "evaluation only, without random goals, noise and jitter)",
        default=False,
    )
    devices: int | None = _option(
        "host CPU devices to shard over (default: the number of cores)", default=None
    )
    coordinator: str | None = _option(
        "HOST:PORT of process 0 for a multi-process run (one process per host), or "
        "'auto' to detect SLURM/Open MPI; default $NDDQN_COORDINATOR",
        default=None,
    )
    num_processes: int | None = _option("processes in a multi-process run", default=None)
    process_id: int | None = _option("this process, 0 .. num-processes - 1", default=None)
    no_progress: bool = _option("no progress bar", default=False)
    tensorboard: bool = _option(
        "also write the per-chunk metrics as TensorBoard event files in "
        "<run dir>/tensorboard/ (needs tensorboardX; metrics.csv is written either way)",
        default=False,
    )
    # -- greedy evaluations during training and their stop rule (nddqn_jax.greedy) ------
    eval_every: int = _option(
        "greedy evaluation of the current policy every N chunks (and after the last), "
        "written to greedy.csv; 0: none ({eval_every})",
        default=0,
    )
    eval_batch: int | None = _option(
        "episodes of each of those evaluations (one fixed batch; {eval_batch})", default=None
    )
    eval_jitter: bool | None = _option(
        "start those evaluations' tours from a pose jittered by up to 0.3 m and 0.5 rad "
        "(the final evaluation's start jitter; MJX scenes; {eval_jitter})",
        default=None,
    )
    eval_noise: float | None = _option(
        "add Gaussian range noise of STD metres to what the policy sees in those "
        "evaluations' main batch (as the final evaluation's noise rows; {eval_noise})",
        default=None,
    )
    stop_when: str | None = _option(
        "'none': train the whole budget; or stop training once every seed's greedy "
        "evaluation had success >= S and/or "
        "per-leg success >= L in K evaluations in a row (K default 2; needs --eval-every); "
        "goals_success=, goals_per_leg= test a second batch of the training task's episodes "
        "(E1/E2: 7 random goals each); the budget becomes a cap ({stop_when})",
        default=None,
    )
    # -- the DQN family's learner (None: `agent_options.agent_config`'s) ----------------
    learning_rate: float | None = _option(
        "Adam's learning rate of the DQN family ({learning_rate})", default=None
    )
    learning_rate_end: float | None = _option(
        "anneal Adam's rate linearly from --learning-rate to this over the step budget, "
        "DQN family ({learning_rate_end})",
        default=None,
    )
    gamma: float | None = _option(
        "the DQN family's discount; the shaped reward's potential follows it "
        "(docs/reward.md; {gamma})",
        default=None,
    )
    batch_size: int | None = _option(
        "replay batch of each gradient update, DQN family ({batch_size})", default=None
    )
    updates_per_iteration: int | None = _option(
        "gradient updates per iteration of --num-envs env steps, DQN family "
        "({updates_per_iteration})",
        default=None,
    )
    capacity: int | None = _option(
        "transitions the replay holds, DQN family ({capacity})", default=None
    )
    n_step: int | None = _option(
        "steps of the n-step return, DQN family ({n_step}; 1 is the one-step target)",
        default=None,
    )
    dueling: bool | None = _option(
        "dueling heads: Q = V + A - mean(A) on the last hidden layer, DQN family "
        "({dueling}; docs/training.md)",
        default=None,
    )
    teacher_weight: float | None = _option(
        "weight of the privileged teacher's margin loss (DQfD) on its labels of the "
        "student's most threatened states, DQN family on the MJX scenes ({teacher_weight}; "
        "docs/training.md)",
        default=None,
    )
    teacher_envs: int | None = _option(
        "envs the teacher labels per iteration, those with the nearest obstacle ({teacher_envs})",
        default=None,
    )
    teacher_horizon: int | None = _option(
        "actions the teacher looks ahead ({teacher_horizon})", default=None
    )
    shield_act: bool | None = _option(
        "act through the sensor-only tracking safety layer while training: where it blocks "
        "the proposed action its choice is executed and stored, DQN family "
        "({shield_act}; docs/safety.md)",
        default=None,
    )
    shield_penalty: float | None = _option(
        "reward added to a training step whose action the layer replaced, <= 0, with "
        "--train-shield ({shield_penalty})",
        default=None,
    )
    shield_weight: float | None = _option(
        "weight of DQfD's margin loss on the training layer's choices where they differ "
        "from the greedy action ({shield_weight}; not with --teacher-weight)",
        default=None,
    )
    shield_speed: float | None = _option(
        "m/s cap on the training layer's estimated hit speeds ({shield_speed})", default=None
    )
    shield_envs: int | None = _option(
        "envs the training layer runs on per iteration, those with the nearest obstacle "
        "({shield_envs})",
        default=None,
    )
    # -- a sweep instead of one run (experiments.sweeps) --------------------------------
    sweep: list[str] | None = _option(
        "train every combination of these values x every seed in one compiled call "
        "(repeat for more fields; DQN family; fields: learning_rate, gamma, tau, "
        "epsilon_start, epsilon_end, alpha, beta0, beta_final, max_grad_norm; gamma not "
        "under --reward shaped); one sub-directory per combination, sweep.md and sweep.csv",
        default=None,
    )

    def __post_init__(self) -> None:
        """The checks of the options, in the order a run meets them (module docstring)."""
        import envs

        # Read-only like the other fields.
        object.__setattr__(self, "robot", MappingProxyType(dict(self.robot)))
        unknown = set(self.robot) - set(robot_options.OPTIONS)
        if unknown:
            raise ValueError(f"unknown robot options {sorted(unknown)}")
        if self.env not in envs.list_envs():
            raise ValueError(f"unknown env {self.env!r}; registered: {', '.join(envs.list_envs())}")
        if hasattr(envs.default_config(self.env), "num_robots"):
            raise ValueError(
                f"env {self.env!r} is a fleet, which these experiments do not train; train "
                f"and evaluate it with python -m experiments.fleet (docs/fleet.md)"
            )
        agent_options.learner_options(self)
        if self.sweep:
            sweep_grid(self)
        # Explicit sizes are checked before --quick replaces them (`pipeline.run_spec`).
        for name in ("total_steps", "num_envs", "eval_episodes", "seeds"):
            if getattr(self, name) < 1:
                raise ValueError(f"{cli.option_name(name)} must be >= 1, got {getattr(self, name)}")
        if self.seed < 0:
            raise ValueError(f"--seed must be >= 0, got {self.seed}")
        if not 0 < self.threshold <= 1:
            raise ValueError(f"--threshold must be in (0, 1], got {self.threshold}")
        learner = self.learner()
        if self.algo == "ppo" and learner:
            raise ValueError(agent_options.learner_refusal(learner))
        agent_options.greedy_run_config(self)
        agent_options.greedy_spec_options(self)

    def __getattr__(self, name: str) -> Any:
        # Only called for names that are not fields: the robot options.
        if name in robot_options.OPTIONS:
            return self.__dict__.get("robot", {}).get(name)
        raise AttributeError(f"{type(self).__name__} has no option {name!r}")

    def learner(self) -> dict[str, Any]:
        """The learner options that are set (`LEARNER_OPTIONS` -> value)."""
        values = {name: getattr(self, name) for name in LEARNER_OPTIONS}
        return {name: value for name, value in values.items() if value is not None}

    def run_options(self) -> dict[str, Any]:
        """config.json's `cli` entry: the `RUN_OPTIONS` of this run, what `--resume` reads."""
        return {name: getattr(self, name) for name in RUN_OPTIONS}

    def replace(self, **changes: Any) -> ExperimentConfig:
        """A checked copy with `changes` (robot options by their own names too)."""
        robot = {name: changes.pop(name) for name in list(changes) if name in robot_options.OPTIONS}
        if robot:
            changes["robot"] = {**self.robot, **robot}
        return dataclasses.replace(self, **changes)


def help_text(name: str, shown: Mapping[str, str]) -> str:
    """The `--help` text of field `name`, with the "default ..." texts `shown` in it."""
    text = ExperimentConfig.__dataclass_fields__[name].metadata["help"]
    return text.format_map(dict(shown)) if "{" in text else text


def field_default(name: str) -> Any:
    """The default of field `name` (the command line's default where it has one)."""
    return ExperimentConfig.__dataclass_fields__[name].default


def sweep_grid(options) -> dict[str, tuple[float, ...]]:
    """The sweep's grid from `options.sweep`; ValueError (one line) on what cannot be
    swept (`experiments.sweeps` says why each is refused)."""
    from nddqn_jax import sweep

    if options.algo == "all":
        raise ValueError("--sweep trains one algorithm at a time; --algo all cannot be swept")
    if options.algo == "ppo":
        raise ValueError("--sweep trains the DQN family (nddqn, its ablations, dqn), not PPO")
    if getattr(options, "stop_when", None) is not None:
        raise ValueError(
            "--stop-when is refused with --sweep: it would stop every combination at once"
        )
    if getattr(options, "tensorboard", False):
        raise ValueError("--tensorboard is not supported with --sweep (metrics.csv is written)")
    grid = sweep.parse(options.sweep)
    if "learning_rate" in grid and getattr(options, "learning_rate", None) is not None:
        raise ValueError(
            "--learning-rate and --sweep learning_rate=... both set the learning rate; "
            "give one of them"
        )
    if {"learning_rate", "max_grad_norm"} & set(grid) and getattr(
        options, "learning_rate_end", None
    ) is not None:
        raise ValueError(
            "--learning-rate-end is refused with --sweep over learning_rate or "
            "max_grad_norm: a swept rate stays constant"
        )
    if "gamma" in grid and getattr(options, "gamma", None) is not None:
        raise ValueError("--gamma and --sweep gamma=... both set the discount; give one of them")
    if "gamma" in grid and options.reward == "shaped":
        raise ValueError(sweep.gamma_refusal())
    return grid


def from_command_line(
    defaults: ExperimentDefaults,
    args: argparse.Namespace,
    given: set[str],
    resolve: Callable[[argparse.Namespace, set[str]], ExperimentDefaults] | None = None,
) -> tuple[ExperimentDefaults, ExperimentConfig]:
    """The experiment's defaults and the run's config from the parsed command line.

    On `--resume` the run's own options replace the parsed ones first
    (`saved_run_options`). `--map` is made absolute and picks the grid-file env;
    `resolve(args, given)` picks the defaults after that (the grid's `--size`, E2's
    `--preset`); `from_args` fills in the rest."""
    if args.resume:
        args = saved_run_options(args, given, defaults.name)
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
    return defaults, from_args(defaults, args)


def from_args(defaults: ExperimentDefaults, args) -> ExperimentConfig:
    """The config of `args` (an argparse namespace of the experiment's options, None
    where left out) with what it leaves out taken from `defaults`: the env, the sizes,
    the threshold, and on the experiment's scenes only (`same_experiment_env`; another
    `--env` keeps its env's robot and trains the whole budget) its robot options
    (`ExperimentDefaults.robot_options`: 17 rays), its greedy evaluation and stop rule
    (`ExperimentDefaults.greedy`: E1's) and, for the DQN family, its learner options
    (`ExperimentDefaults.learner`: E1's; `--algo all` per algorithm, `with_learner`).
    `--eval-every 0` or `--stop-when none` turn the default rule off, and a sweep or a
    `--quick` run never gets it. A resumed run keeps what it was started with: its
    options were read back from its cli entry, where None means the env's robot and no
    evaluations. Filled values go into config.json's `cli` (and the robot's into
    `env_overrides`) like given ones."""
    names = {field.name for field in dataclasses.fields(ExperimentConfig)} - {"robot"}
    values = {name: getattr(args, name) for name in names if hasattr(args, name)}
    robot = {name: getattr(args, name, None) for name in robot_options.OPTIONS}
    for name in SIZES:
        if values.get(name) is None:
            values[name] = getattr(defaults, name)
    own = not values.get("resume") and same_experiment_env(values["env"], defaults.env)
    # A sweep (which refuses a stop rule) trains every combination's whole budget, and
    # --quick (a smoke run: the main evaluation only) evaluates nothing during training.
    plain = not (values.get("sweep") or values.get("quick"))
    greedy = dict(defaults.greedy) if own and plain else {}
    if values.get("eval_every") == 0:  # no evaluations asked for: no default rule
        greedy.pop("stop_when", None)
    for name in GREEDY_OPTIONS:
        if values.get(name) is None and name in greedy:
            values[name] = greedy[name]
    if values.get("eval_every") is None:
        values["eval_every"] = 0
    if own:
        for name, value in defaults.robot_options:
            # A training-only option of the experiment applies to the scenes that take it
            # (E2's training movers not on e2-patrol, whose movers follow fixed segments).
            if values["env"] in robot_options.TRAIN_ONLY.get(name, (values["env"],)):
                if robot.get(name) is None:
                    robot[name] = value
        if values.get("algo", field_default("algo")) not in ("ppo", "all"):
            values.update(learner_defaults(defaults, values))
    return ExperimentConfig(**values, robot=robot)


def learner_defaults(defaults: ExperimentDefaults, options) -> dict[str, Any]:
    """The experiment's learner options (`ExperimentDefaults.learner`: E1's 2 updates
    per iteration, E2's replay and batch) that `options` (a mapping) leaves out; for the
    DQN family only. A `--quick` run keeps its own small replay (`agent_config`)."""
    return {
        name: value
        for name, value in defaults.learner
        if not (name == "capacity" and options.get("quick")) and options.get(name) is None
    }


def with_learner(defaults: ExperimentDefaults, config: ExperimentConfig) -> ExperimentConfig:
    """`config` with the experiment's learner options where it leaves them out."""
    options = {"quick": config.quick, **{name: getattr(config, name) for name in LEARNER_OPTIONS}}
    return config.replace(**learner_defaults(defaults, options))
