"""One run from its config to its outputs: build the envs, train, evaluate, write the report.

`run(session, defaults, config)` is one experiment run: `run_spec` turns the
experiment's defaults and its `experiments.config.ExperimentConfig` into a `RunSpec`,
and `train_and_evaluate(session, spec, out)` is the one training pipeline: a single
experiment run, each algorithm of `--algo all` (`experiments.common`), each
combination of a sweep (`experiments.sweeps`, which trains them jointly and evaluates
each with `evaluate_and_report`) and each configuration of the ablation
(`experiments.ablation`) are a `RunSpec` passed to it.
It writes `config.json` (what `--resume` reads back), trains with `nddqn_jax.train.run`
(continuing from the newest checkpoint when resuming), evaluates greedily and writes
`eval.json`, `eval_paths.npz` and, unless `report=False`, the figures and
`summary.md`. Between the phases it checks the CLI's stop signal
(`experiments.cli.Session.check`). Envs are built once per command for each
(name, overrides) (`make_env`, cached on the session): an MJX scene takes seconds to
build, and an ablation trains five configurations on the same envs.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

from experiments import agent_options, cli, robot_options
from experiments.config import ExperimentConfig
from experiments.defaults import QUICK, ExperimentDefaults, same_experiment_env


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """Everything that makes one run (one algorithm, its seeds) and what it records.

    Attributes:
      experiment: the experiment that wrote it (`e1`, `grid`, `ablation`, ...).
      env: registered env name; `env_overrides` apply to training and evaluation,
        `train_env_overrides` / `eval_env_overrides` to one of them (e.g. the task);
        `train_only_overrides` change the training env alone, never an evaluation's
        (`--train-movers`: the random-goal evaluation then gets the scene's own).
      algo: `nddqn`, an ablation preset, `dqn` or `ppo`; `agent` its validated config.
      run: the `nddqn_jax.train.RunConfig`.
      eval_episodes: greedy evaluation episodes per seed.
      quick: whether this is a `--quick` smoke run (recorded for the readers).
      cli: the command-line options to record for `--resume` (None: none).
      label: how the env is named in messages (e.g. with the map file's name).
      reward: the reward preset (`envs.reward.REWARD_PRESETS`; "shaped" is each env's
        default), recorded as config.json's `reward`.
      extra_evaluations: also evaluate on random goals and under noise and start
        jitter (`experiments.report.evaluate_and_write`); off for `--quick` runs, whose
        untrained policies these would only time.
      eval_env: the main evaluation's env name when it is not `env` (None: `env`).
      sections: named evaluations beyond the main one (`experiments.defaults.Section`),
        one eval.json section each, run even by `--quick` runs.
    """

    experiment: str
    env: str
    env_overrides: dict[str, Any]
    train_env_overrides: dict[str, Any]
    eval_env_overrides: dict[str, Any]
    algo: str
    agent: Any
    run: Any
    eval_episodes: int
    quick: bool = False
    cli: dict[str, Any] | None = None
    label: str | None = None
    reward: str = "shaped"
    extra_evaluations: bool = True
    eval_env: str | None = None
    sections: tuple[Any, ...] = ()
    train_only_overrides: dict[str, Any] = dataclasses.field(default_factory=dict)
    # The greedy evaluations during training start the main batch's episodes from a
    # jittered pose (`experiments.report.JITTER`; the MJX scenes only).
    greedy_jitter: bool = False
    # ... and add range noise of this standard deviation (metres) to what the policy
    # sees in them (`nddqn_jax.greedy.make_greedy_eval`'s `noise_std`).
    greedy_noise: float = 0.0

    @property
    def eval_env_name(self) -> str:
        return self.eval_env or self.env

    def config_json(self) -> dict[str, Any]:
        """config.json of the run (what `experiments.outputs` and `--resume` read)."""
        config = {
            "experiment": self.experiment,
            "env": self.env,
            "env_overrides": self.env_overrides,
            "train_env_overrides": self.train_env_overrides,
            "train_only_overrides": self.train_only_overrides,
            "eval_env_overrides": self.eval_env_overrides,
            "algo": self.algo,
            "reward": self.reward,
            "agent": self.agent.to_dict(),
            "run": dataclasses.asdict(self.run),
            "eval_episodes": self.eval_episodes,
            "quick": self.quick,
            "greedy_jitter": self.greedy_jitter,
            "greedy_noise": self.greedy_noise,
        }
        if self.eval_env is not None:
            config["eval_env"] = self.eval_env
        if self.sections:
            config["sections"] = [dataclasses.asdict(section) for section in self.sections]
        if self.cli is not None:
            config["cli"] = self.cli
        return config


def default_out(defaults: ExperimentDefaults) -> Path:
    """Where a run goes without --out: runs/<experiment>/<time>."""
    return Path("runs") / defaults.name / time.strftime("%Y%m%d-%H%M%S")


def run(session: cli.Session, defaults: ExperimentDefaults, config: ExperimentConfig) -> int:
    """One algorithm's run of the experiment: `config` to a `RunSpec`, then the pipeline."""
    spec = run_spec(defaults, config)
    out = Path(config.out) if config.out else default_out(defaults)
    train_and_evaluate(
        session,
        spec,
        out,
        resume=bool(config.resume),
        progress=not config.no_progress,
        tensorboard=bool(config.tensorboard),
    )
    return 0


def run_spec(defaults: ExperimentDefaults, config: ExperimentConfig) -> RunSpec:
    """The `RunSpec` of one algorithm's run; ValueError (one line) on robot options or a
    map the env cannot take (the other options were checked by `ExperimentConfig`)."""
    from nddqn_jax import train

    sizes = dict(
        total_steps=config.total_steps,
        num_envs=config.num_envs,
        eval_episodes=config.eval_episodes,
    )
    if config.quick:
        sizes.update({k: v for k, v in QUICK.items() if k in sizes})
    # Everything that validates cheaply comes before building the envs (MJX: slow).
    total = sizes["total_steps"]
    env_overrides = {}
    if config.mode is not None and not config.env.startswith("grid"):
        env_overrides["mode"] = config.mode
    if config.map is not None:
        if not config.env.startswith("grid"):
            raise ValueError(f"--map needs a grid env, got --env {config.env}")
        env_overrides["map_path"] = config.map
    env_overrides.update(robot_options.env_overrides(config, config.env))
    # The scene-specific task overrides apply (E2's variants count as E2).
    same_env = same_experiment_env(config.env, defaults.env)
    agent = agent_options.agent_config(
        defaults, config.algo, total, sizes["num_envs"], config.quick, config.learner()
    )
    return RunSpec(
        experiment=defaults.name,
        env=config.env,
        env_overrides=env_overrides,
        train_env_overrides=dict(defaults.train_env_overrides) if same_env else {},
        eval_env_overrides=dict(defaults.eval_env_overrides) if same_env else {},
        algo=config.algo,
        agent=agent,
        run=train.RunConfig(
            total_env_steps=total,
            num_seeds=config.seeds,
            seed=config.seed,
            success_threshold=config.threshold,
            stop_at_threshold=defaults.stop_at_threshold,
            **agent_options.greedy_run_config(config),
        ),
        eval_episodes=sizes["eval_episodes"],
        quick=config.quick,
        cli=config.run_options(),
        label=config.env + (f" ({Path(config.map).name})" if config.map is not None else ""),
        reward=config.reward,
        extra_evaluations=not config.quick,
        eval_env=defaults.eval_env,
        # --quick evaluates each section on the quick main evaluation's episode count.
        sections=tuple(
            dataclasses.replace(s, episodes=QUICK["eval_episodes"]) if config.quick else s
            for s in defaults.sections
        ),
        train_only_overrides=robot_options.train_overrides(config, config.env),
        **agent_options.greedy_spec_options(config),
    )


def make_env(session: cli.Session, name: str, **overrides: Any):
    """`envs.make(name, **overrides)`, built once per command for the same arguments."""
    import envs

    key = json.dumps([name, overrides], sort_keys=True, default=str)
    if key not in session.envs:
        session.envs[key] = envs.make(name, **overrides)
    return session.envs[key]


def make_agent(spec: RunSpec, env):
    from nddqn_jax.agents import dqn, ppo

    return (ppo if spec.algo == "ppo" else dqn).make_train(spec.agent, env)


def train_and_evaluate(
    session: cli.Session,
    spec: RunSpec,
    out: Path,
    *,
    resume: bool = False,
    progress: bool = True,
    tensorboard: bool = False,
    report: bool = True,
):
    """Train and evaluate `spec` in `out`; returns `(train.RunResult, evaluation dict)`.

    `resume`: continue from the newest checkpoint in `out/checkpoints` (training from
    the start when there is none yet) and keep `out/config.json` if there is one.
    On a multi-process run only process 0 evaluates; the others return
    `(result, None)`. A stop signal raises `train.TrainingInterrupted` naming `spec.algo`.
    """
    from nddqn_jax import checkpoint, train
    from nddqn_jax import tensorboard as tb
    from nddqn_jax.runtime import is_main_process

    out = Path(out)
    ckpt_dir = out / "checkpoints"
    from_checkpoint = resume and checkpoint.latest(ckpt_dir) is not None
    if tensorboard:
        tb.require()  # one line, before the envs are built
    session.check("before training (nothing trained yet)")
    # The shaped reward's discount is the learner's own (make_train checks it).
    gamma = {"reward": spec.reward, "shaping_gamma": spec.agent.gamma}
    env = training_env(session, spec)
    eval_env = make_env(
        session, spec.eval_env_name, **gamma, **spec.env_overrides, **spec.eval_env_overrides
    )
    agent = make_agent(spec, env)
    main_process = is_main_process()  # only process 0 of a multi-process run writes
    if main_process:
        out.mkdir(parents=True, exist_ok=True)
        if not (resume and (out / "config.json").is_file()):
            (out / "config.json").write_text(json.dumps(spec.config_json(), indent=2))
    if session.out is None:
        session.out = out
    if main_process:
        _announce(spec, out, fresh_resume=resume and not from_checkpoint)
    session.check("before training (nothing trained yet)")
    try:
        with tb.chunk_logger(out, tensorboard and main_process) as on_chunk:
            hooks = {} if on_chunk is None else {"on_chunk": on_chunk}
            if spec.run.eval_every:  # greedy evaluations during training (greedy.csv)
                hooks["greedy_eval"] = greedy_hook(session, spec, agent, env, eval_env)
                if on_chunk is not None:
                    hooks["on_greedy"] = on_chunk.greedy
            result = train.run(
                agent,
                spec.run,
                out,
                resume=from_checkpoint,
                progress=progress,
                metadata={"algo": spec.algo},
                **hooks,
            )
    except train.TrainingInterrupted as err:
        where = f"{spec.algo} {err.where}"
        stopped = train.TrainingInterrupted(where, where)
        stopped.stopped = getattr(err, "stopped", None)
        raise stopped from None
    session.check(f"after training {spec.algo}, before its evaluation (checkpoint kept)")
    if not main_process:
        return result, None
    return result, evaluate_and_report(session, spec, out, agent, env, eval_env, result, report)


def _announce(spec: RunSpec, out: Path, fresh_resume: bool) -> None:
    """The line that says what trains where (and that a resume finds no checkpoint yet)."""
    run = spec.run
    print(
        f"{spec.experiment}: training {spec.algo} on {spec.label or spec.env} "
        f"({run.num_seeds} seed(s), {spec.agent.num_envs} envs, budget "
        f"{run.total_env_steps} steps/seed); outputs in {out}",
        flush=True,
    )
    if fresh_resume:
        print(f"no checkpoint in {out / 'checkpoints'} yet: training from the start", flush=True)


def greedy_hook(session: cli.Session, spec: RunSpec, agent, env, eval_env):
    """The greedy evaluation during training of `spec` (`nddqn_jax.greedy.make_greedy_eval`):
    `spec.run.eval_batch` episodes of `eval_env`, from jittered starts with
    `spec.greedy_jitter` and under range noise `spec.greedy_noise`, and the training
    task's batch when the stop rule reads it. ValueError (one line) when the eval env
    cannot do what was asked."""
    from experiments import report as reports
    from nddqn_jax import greedy

    max_steps = reports.episode_limit(eval_env) + 1  # as the final evaluation
    goals = None
    rule = spec.run.greedy_stop
    if rule is not None and rule.needs_goals:
        # The training task's episodes (E1/E2: 7 random goals), with the scene's own
        # movers, as the final evaluation's random goals.
        goals_env = training_task_env(session, spec, env)
        goals = (goals_env, spec.run.eval_batch, reports.episode_limit(goals_env) + 1)
    reset_fn = None
    if spec.greedy_jitter:
        reset_fn = reports.jittered_reset(eval_env, *reports.JITTER)
        if reset_fn is None:
            raise ValueError(
                f"--eval-jitter needs an MJX scene (a start pose to move), got {spec.eval_env_name}"
            )
    return greedy.make_greedy_eval(
        agent, eval_env, spec.run.eval_batch, max_steps, goals=goals, reset_fn=reset_fn,
        noise_std=spec.greedy_noise,
    )  # fmt: skip


def training_env(session: cli.Session, spec: RunSpec):
    """The env `spec`'s agent trains in: the scene with its training task and the
    training-only options (`--train-movers`, `--train-clutter`, `--train-crossing`,
    `--train-task`) on top."""
    gamma = {"reward": spec.reward, "shaping_gamma": spec.agent.gamma}
    overrides = {**spec.train_env_overrides, **spec.train_only_overrides}
    return make_env(session, spec.env, **gamma, **spec.env_overrides, **overrides)


def training_task_env(session: cli.Session, spec: RunSpec, env):
    """The training task evaluated with the scene's own movers: the training env `env`
    itself, or rebuilt without `spec.train_only_overrides` (`--train-movers`,
    `--train-clutter`, `--train-crossing`) but with a grid map's `--train-task`."""
    if not spec.train_only_overrides:
        return env
    # A grid map's --train-task and --plan-starts are the training task itself: they stay.
    task = {k: v for k, v in spec.train_only_overrides.items() if k in robot_options.TASK_OVERRIDES}
    if task == spec.train_only_overrides:
        return env
    gamma = {"reward": spec.reward, "shaping_gamma": spec.agent.gamma}
    overrides = {**spec.train_env_overrides, **task}
    return make_env(session, spec.env, **gamma, **spec.env_overrides, **overrides)


def evaluate_and_report(
    session: cli.Session, spec: RunSpec, out: Path, agent, env, eval_env, result, report=True
):
    """After training: the greedy evaluations (eval.json, eval_paths.npz) and, unless
    `report=False`, the figures and summary.md of `spec`'s run in `out`; returns the
    evaluation dict. `env`/`eval_env`: the training and evaluation envs of the run."""
    from experiments import report as reports

    gamma = {"reward": spec.reward, "shaping_gamma": spec.agent.gamma}
    # A tour evaluated on its own, and on random goals like those it trained on.
    tour_from_random_goals = (
        spec.train_env_overrides.get("task") == "random-goals"
        and spec.eval_env_overrides.get("task") == "tour"
    )
    # A single grid map, and a scene, are also evaluated on random start/goal pairs
    # (SPL per pair): the grid's random-pairs task, a scene's random goals one at a time.
    random_pairs_env = None
    eval_config = getattr(eval_env, "config", None)
    pairs_task = None
    if getattr(eval_config, "task", None) == "fixed" and getattr(eval_env, "num_maps", 0) == 1:
        pairs_task = {"task": "random-pairs"}
    elif tour_from_random_goals:
        pairs_task = {"task": "random-goals", "num_goals": 1}
    if spec.extra_evaluations and pairs_task is not None:
        pairs_overrides = {**spec.env_overrides, **spec.eval_env_overrides, **pairs_task}
        random_pairs_env = make_env(session, spec.eval_env_name, **gamma, **pairs_overrides)
    random_goals_env = None
    if tour_from_random_goals and spec.extra_evaluations:
        random_goals_env = training_task_env(session, spec, env)
    evaluation = reports.evaluate_and_write(
        out,
        agent,
        eval_env,
        result,
        spec.eval_episodes,
        spec.run,
        random_goals_env=random_goals_env,
        random_pairs_env=random_pairs_env,
        robustness=spec.extra_evaluations,
        sections=section_envs(session, spec.sections, spec.env, {**gamma, **spec.env_overrides}),
    )
    session.check(f"during the evaluation of {spec.algo} (its training is complete)")
    if report:
        reports.write_figures(out, eval_env, result, evaluation, spec.algo)
        summary = reports.write_summary(out, spec.algo, spec.env, result, evaluation, spec.run)
        session.check(f"while writing the figures of {spec.algo} (its training is complete)")
        print(summary)
        print(f"outputs: {out}")
    return evaluation


def section_envs(session: cli.Session, sections, train_env: str, overrides: dict[str, Any]):
    """`{name: (env, episodes)}` of `sections` (`experiments.defaults.Section`s), each
    env built with the run's `overrides` (reward, mode, robot) under the section's own;
    a section without an env uses `train_env`."""
    return {
        s.name: (
            make_env(session, s.env or train_env, **overrides, **dict(s.overrides)),
            s.episodes,
        )
        for s in sections
    }
