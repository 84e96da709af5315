"""The experiments' entry point: parse once, build the config, dispatch the run.

Each experiment module (`e1`, `e2`, `grid`, `generalise`) names its entry of
`experiments.defaults` and calls `main`, which parses the command line
(`experiments.options.build_parser`), builds the run's one
`experiments.config.ExperimentConfig` (`config.from_command_line`: defaults, the
command line and, on `--resume`, the run's own options) and hands it to one of
- `experiments.sweeps.run` for `--sweep`,
- `run_all` for `--algo all`: each of `COMPARED_ALGOS` in `<out>/<algo>/`, then
  `study.json` and `comparison.md`,
- `experiments.pipeline.run` otherwise: env -> agent -> train -> evaluate -> write.
Outputs go to `runs/<experiment>/<timestamp>/` (or `--out`): `config.json`,
`metrics.csv`, `episodes.csv`, `checkpoints/`, `eval.json`, `eval_paths.npz`,
`reward_curve.png`, `paths.png` and `summary.md`. Signals and exit codes are
`experiments.cli`'s. The data flows one way: options -> config -> pipeline; the
sweeps and this module depend on the pipeline, never the other way round.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Callable
from pathlib import Path

from experiments import cli, config, pipeline, sweeps

# Older imports of these names from here keep working; new code imports them from
# their own modules.
from experiments.agent_options import (  # noqa: F401
    GREEDY_OPTIONS,
    LEARNER_DEFAULTS,
    LEARNER_OPTIONS,
    STOP_KEYS,
    STOP_NONE,
    UPDATES_PER_ITERATION,
    agent_config,
    greedy_run_config,
    greedy_spec_options,
    learner_options,
    learner_refusal,
)
from experiments.config import RUN_OPTIONS, ExperimentConfig, from_args  # noqa: F401
from experiments.defaults import COMPARED_ALGOS, QUICK, ExperimentDefaults, same_experiment_env
from experiments.options import (  # noqa: F401
    add_greedy_options,
    add_learner_options,
    build_parser,
    experiment_help,
)
from experiments.pipeline import run_spec  # noqa: F401
from experiments.resume import saved_learner, saved_options  # noqa: F401

__all__ = ["COMPARED_ALGOS", "QUICK", "ExperimentDefaults", "agent_config", "main"]
training_exit = cli.training_exit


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


def _main(session: cli.Session, defaults, args, given: set[str], resolve) -> int:
    from nddqn_jax.runtime import enable_compilation_cache, init_distributed, set_host_device_count

    try:
        set_host_device_count(args.devices)
        init_distributed(args.coordinator, args.num_processes, args.process_id)
    except (ValueError, RuntimeError) as err:
        return cli.fail(str(err))
    enable_compilation_cache()
    defaults, options = config.from_command_line(defaults, args, given, resolve)
    if options.sweep:
        return sweeps.run(session, defaults, options)
    if options.algo == "all":
        return run_all(session, defaults, options)
    return _run(session, defaults, options)


def run_all(session: cli.Session, defaults: ExperimentDefaults, options: ExperimentConfig) -> int:
    """`--algo all`: each of COMPARED_ALGOS in `<out>/<algo>/`, then comparison.md.

    Early stopping is off so that every algorithm trains the same env-step budget.
    `study.json` in `<out>` records the options, so that `--resume --out <out>` reloads
    the algorithms that finished, continues the interrupted one and trains the rest.
    The learner options are the DQN family's: PPO trains with its own, and a resumed
    algorithm with those its config.json records.
    """
    from experiments.report import write_comparison
    from nddqn_jax.runtime import is_main_process

    out = Path(options.out) if options.out else pipeline.default_out(defaults)
    if is_main_process():
        out.mkdir(parents=True, exist_ok=True)
        if not options.resume:
            study = {"experiment": defaults.name, "algos": list(COMPARED_ALGOS)}
            (out / "study.json").write_text(
                json.dumps({**study, "cli": options.run_options()}, indent=2)
            )
    session.out = out
    equal_budget = dataclasses.replace(defaults, stop_at_threshold=False)
    for algo in COMPARED_ALGOS:
        sub = out / algo
        saved = sub / "config.json"
        # PPO without the learner options in the same step: its config refuses them.
        learner = dict.fromkeys(LEARNER_OPTIONS) if algo == "ppo" else {}
        sub_options = options.replace(algo=algo, out=str(sub), **learner)
        if algo != "ppo" and options.resume and saved.is_file():
            sub_options = sub_options.replace(**saved_learner(json.loads(saved.read_text())))
        elif algo != "ppo" and same_experiment_env(options.env, defaults.env):
            sub_options = config.with_learner(defaults, sub_options)
        code = _run(session, equal_budget, sub_options)
        if code != 0:
            return code
    if not is_main_process():
        return 0
    print(write_comparison(out, list(COMPARED_ALGOS), options.env))
    print(f"comparison: {out / 'comparison.md'}")
    return 0


def _run(session: cli.Session, defaults: ExperimentDefaults, options: ExperimentConfig) -> int:
    """One algorithm's run (`experiments.pipeline.run`; a name the tests replace)."""
    return pipeline.run(session, defaults, options)
