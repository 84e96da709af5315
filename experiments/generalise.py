"""`python -m experiments.generalise`: train on generated layouts, evaluate zero-shot.

Two families of layouts, each with its defaults in `experiments.defaults`
(`generalise_defaults`):

Scenes (the default, `--env scene-random` or `scene-random-movers`): E1-like arenas
whose boxes change every episode, drawn from a pool of 512 certified layouts, with
E1's training task (a random start, 7 random goals) and E1's budget. eval.json's main
section is E1's tour from its start (as in `experiments.e1`, so the two compare key
for key), and it has one section each for
- `e1_tour`: E1's tour, 100 episodes per seed;
- `e2_tour`: E2's tour with its two moving cylinders, 100 episodes per seed;
- `held_out`: random start/goal pairs on the held-out pool (128 layouts no training
  pool holds), 200 episodes per seed, with SPL; `layouts` lists each episode's layout.

Grids (`--env grid10-random`, `grid20-random`, `grid30-random`): a pool of 64 random
N x N layouts, one drawn per episode, with the grid experiment's task and budget
(`experiments.grid --size N`: random starts heading along the shortest path to each
layout's target, 100k / 300k / 1.2M env steps per seed). No training layout is the
committed gridN. eval.json's main section is the committed gridN from its start to
its target, as `experiments.grid` evaluates it (50 episodes, SPL against its A*
shortest path), so the two compare key for key, and it has one section each for
- `fixed_map`: that same evaluation (gridN from its start, 50 episodes per seed, SPL);
- `held_out`: random start/goal pairs on the held-out pool of 64 layouts, which shares
  no layout with the training pool (nor with gridN), 200 episodes per seed, SPL
  against each pair's geodesic length; `layouts` lists each episode's layout.

Every run (training or `--policy-from`) also writes held_out_paths.png: the first seed's
greedy policy on the first 6 `held_out` episodes with distinct layouts, one panel each
(the layout, start, goal, driven path; outcome and SPL in the title), the episodes and
layouts it shows named in `held_out`'s `figure`.

`--policy-from RUN_DIR` skips training and evaluates an existing run's newest
checkpoint on the sections of its env's family, with the run's robot, and writes
eval.json and summary.md into `--out`: an `experiments.e1` run (trained on E1) on the
three scene sections, an `experiments.grid --size N` run (trained on the fixed gridN)
on the two grid sections of size N, which is the control "trained on one map, tested
on held-out maps". `--env` may name the family's training env; a mismatch (a grid20
policy on grid10's sections, a scene policy on a grid's, a `grid-file` policy) is
refused in one line, and so is a run whose network takes another observation size
than these envs give (e.g. under `--rays`, `--range-frames`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from experiments import cli as cli_tools
from experiments import robot_options
from experiments.common import main
from experiments.defaults import GENERALISE as DEFAULTS
from experiments.defaults import (
    GENERALISE_ENVS,
    GRID_BUDGETS,
    QUICK,
    generalise_defaults,
    generalise_family,
)
from experiments.options import build_parser

# What `--policy-from` takes besides the run: where to write, how many episodes
# (--quick), the devices, and the evaluation robot's mode and options (the
# observation must keep the policy's size). Everything else is the run's own.
POLICY_OPTIONS = {"policy_from", "out", "quick", "devices", "no_progress", "mode", "env",
                  *(o for o in robot_options.OPTIONS
                    if o not in ("mover_speed", *robot_options.TRAIN_ONLY))}  # fmt: skip
# The defaults the help shows for the options that follow --env.
HELP_DEFAULTS = {
    "env": f"default {DEFAULTS.env}; or {', '.join(f'grid{n}-random' for n in GRID_BUDGETS)}",
    "total_steps": f"default by --env: {DEFAULTS.total_steps} on the scenes, "
    + ", ".join(f"{steps} on grid{n}-random" for n, steps in GRID_BUDGETS.items()),
    "eval_episodes": f"default {DEFAULTS.eval_episodes} on the scenes, "
    f"{generalise_defaults('grid10-random').eval_episodes} on the grids",
    "threshold": f"default {DEFAULTS.threshold} on the scenes, "
    f"{generalise_defaults('grid10-random').threshold} on the grids",
}


def _add_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--policy-from",
        default=None,
        metavar="RUN_DIR",
        help="skip training: evaluate this run's newest checkpoint on the sections of its "
        "env's family: an experiments.e1 run on e1_tour, e2_tour and held_out; an "
        "experiments.grid --size N run on fixed_map and held_out of the N x N grids",
    )


def _resolve(args: argparse.Namespace, given: set[str]):
    return generalise_defaults(DEFAULTS.env if args.env is None else args.env)


def cli(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(DEFAULTS, __doc__, _add_options, HELP_DEFAULTS)
    args = parser.parse_args(argv)
    if args.policy_from is None:
        return main(
            DEFAULTS,
            __doc__,
            argv,
            add_options=_add_options,
            resolve=_resolve,
            help_defaults=HELP_DEFAULTS,
        )
    given = cli_tools.given_options(parser, argv)
    return cli_tools.run_cli(parser.prog, lambda session: evaluate_policy(session, args, given))


def policy_defaults(run_env: str, env: str | None):
    """The generalisation defaults whose sections test a policy trained on `run_env`
    (`--env`, when given, must name an env of the same family); ValueError in one line
    for a mismatch (a grid20 policy on grid10, a scene policy on a grid, a grid-file
    policy anywhere)."""
    family = generalise_family(run_env)
    if family is None:
        raise ValueError(
            f"--policy-from: a policy trained on {run_env} has no generalisation sections "
            f"(they exist for the scenes and for {', '.join(f'grid{n}' for n in GRID_BUDGETS)})"
        )
    if env is not None:
        defaults = generalise_defaults(env)  # one line for an env it does not train on
        if generalise_family(env) != family:
            own = "an MJX scene" if family == "scene" else f"the {family[4:]} x {family[4:]} grids"
            raise ValueError(
                f"--policy-from: the policy was trained on {run_env} ({own}); it cannot be "
                f"tested on {env}'s sections (leave --env out to use its own)"
            )
        return defaults
    if family == "scene":
        return generalise_defaults(run_env if run_env in GENERALISE_ENVS else DEFAULTS.env)
    return generalise_defaults(f"{family}-random")


def _section_overrides(config: dict, args, env_name: str) -> dict:
    """The run's mode and robot fields (from its env_overrides), then the CLI's, for the
    sections of `env_name`'s family (the grid maps have no mode: --mode is ignored)."""
    from envs.robot import RobotConfig

    scenes = not env_name.startswith("grid")
    robot_fields = {f.name for f in dataclasses.fields(RobotConfig)}
    robot_fields |= {"mode"} if scenes else set()
    saved = config.get("env_overrides", {}).items()  # JSON lists back to tuples
    overrides = {k: tuple(v) if isinstance(v, list) else v for k, v in saved if k in robot_fields}
    if args.mode is not None and scenes:
        overrides["mode"] = args.mode
    overrides.update(robot_options.env_overrides(args, env_name))
    return overrides


def evaluate_policy(session: cli_tools.Session, args, given: set[str]) -> int:
    """`--policy-from`: the run's greedy policy on the sections of its env's family
    (`policy_defaults`); eval.json, summary.md, held_out_paths.png."""
    import envs
    from envs.registry import apply_overrides
    from experiments import pipeline, report
    from experiments.export import load_agent, read_run, run_agent_config, run_robot, run_seeds
    from nddqn_jax import checkpoint
    from nddqn_jax.presets import label
    from nddqn_jax.runtime import enable_compilation_cache, set_host_device_count

    extra = sorted(given - POLICY_OPTIONS)
    if extra:
        raise ValueError(
            f"--policy-from evaluates the run's own policy: {cli_tools.option_name(extra[0])} "
            "does not apply (only --out, --quick, --env, --mode, --devices and the robot "
            "options do)"
        )
    set_host_device_count(args.devices)
    enable_compilation_cache()
    run_dir, config = read_run(args.policy_from)
    defaults = policy_defaults(config["env"], args.env)
    if checkpoint.latest(run_dir / "checkpoints") is None:
        raise FileNotFoundError(f"--policy-from: {run_dir} has no checkpoint yet")
    inputs = run_robot(config).observation_size  # what the run's network takes
    train_env = defaults.env
    sections = tuple(
        dataclasses.replace(s, episodes=QUICK["eval_episodes"]) if args.quick else s
        for s in defaults.sections
    )
    overrides = _section_overrides(config, args, sections[0].env or train_env)
    for s in sections:  # cheap: the configs, before any MJX scene is built
        name = s.env or train_env
        size = apply_overrides(envs.default_config(name), overrides).robot.observation_size
        if size != inputs:
            raise ValueError(
                f"--policy-from: the policy of {run_dir} takes {inputs} observations but "
                f"{name} here gives {size}; evaluate it with the run's own robot options"
            )
    algo, agent_config = run_agent_config(config)
    gamma = {"reward": config.get("reward", "shaped"), "shaping_gamma": agent_config.gamma}
    envs_by_name = pipeline.section_envs(session, sections, train_env, {**gamma, **overrides})
    main_env = envs_by_name[sections[0].name][0]
    agent, params, path, meta = load_agent(run_dir, config, main_env)
    seeds = run_seeds(config)
    session.check("before the evaluation (nothing written yet)")
    out = Path(args.out) if args.out else Path("runs/generalise") / time.strftime("%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    evaluation = report.evaluate_sections(agent, params, envs_by_name, len(seeds), out)
    main_section = evaluation[sections[0].name]
    evaluation = {
        "policy_from": {
            "run_dir": str(run_dir),
            "experiment": config.get("experiment"),
            "env": config["env"],
            "algo": algo,
            "checkpoint": path.name,
            "chunk": meta.get("host", {}).get("chunk"),
        },
        "seeds": seeds,
        "env_overrides": overrides,
        "main_section": sections[0].name,
        **{k: main_section[k] for k in ("episodes_per_seed", "per_seed", "aggregate", "pooled")},
        **evaluation,
    }
    (out / "eval.json").write_text(json.dumps(report._nan_to_none(evaluation), indent=2))
    lines = [
        f"# {label(algo)} trained on {config['env']} ({run_dir}), zero-shot",
        "",
        f"Seeds {seeds}, checkpoint {path.name}; no training here.",
        *report.sections_table(evaluation),
    ]
    text = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(text)
    print(text)
    print(f"outputs: {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(cli())
