"""`python -m experiments.generalise`: train on generated layouts, evaluate zero-shot.

Trains (NDDQN by default) on `scene-random` (or `--env scene-random-movers`): E1-like
arenas whose boxes change every episode, drawn from a pool of 512 certified layouts,
with E1's training task (a random start, 7 random goals) and E1's budget. Then the
greedy policy is evaluated on what it never trained on. eval.json's main section is
E1's tour from its start (as in `experiments.e1`, so the two compare key for key),
and it has one section each for
- `e1_tour`: E1's tour, 100 episodes per seed;
- `e2_tour`: E2's tour with its two moving cylinders, 100 episodes per seed;
- `held_out`: random start/goal pairs on the held-out pool (128 layouts no training
  pool holds), 200 episodes per seed, with SPL; `layouts` lists each episode's layout.

`--policy-from RUN_DIR` skips training and evaluates an existing run's newest
checkpoint (e.g. an `experiments.e1` run: trained on E1, tested on held-out layouts)
on the same three sections, with the run's robot; it writes eval.json and summary.md
into `--out`. A run whose network takes another observation size than these scenes
give (e.g. under `--rays`, `--range-frames`) is refused in one line.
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
from experiments.common import build_parser, main
from experiments.defaults import GENERALISE as DEFAULTS
from experiments.defaults import GENERALISE_ENVS, QUICK

# What `--policy-from` takes besides the run: where to write, how many episodes
# (--quick), the devices, and the evaluation robot's mode and options (the
# observation must keep the policy's size). Everything else is the run's own.
POLICY_OPTIONS = {"policy_from", "out", "quick", "devices", "no_progress", "mode",
                  *(o for o in robot_options.OPTIONS
                    if o not in ("mover_speed", "train_movers"))}  # fmt: skip


def _add_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--policy-from",
        default=None,
        metavar="RUN_DIR",
        help="skip training: evaluate this run's newest checkpoint (e.g. an experiments.e1 "
        "run) on the e1_tour, e2_tour and held_out sections",
    )


def _resolve(args: argparse.Namespace, given: set[str]):
    if args.env is not None and args.env not in GENERALISE_ENVS:
        raise ValueError(
            f"--env: experiments.generalise trains on {' or '.join(GENERALISE_ENVS)}, "
            f"got {args.env}"
        )
    return DEFAULTS


def cli(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(DEFAULTS, __doc__, _add_options)
    args = parser.parse_args(argv)
    if args.policy_from is None:
        return main(DEFAULTS, __doc__, argv, add_options=_add_options, resolve=_resolve)
    given = cli_tools.given_options(parser, argv)
    return cli_tools.run_cli(parser.prog, lambda session: evaluate_policy(session, args, given))


def _section_overrides(config: dict, args) -> dict:
    """The run's mode and robot fields (from its env_overrides), then the CLI's."""
    from envs.robot import RobotConfig

    robot_fields = {f.name for f in dataclasses.fields(RobotConfig)} | {"mode"}
    saved = config.get("env_overrides", {}).items()  # JSON lists back to tuples
    overrides = {k: tuple(v) if isinstance(v, list) else v for k, v in saved if k in robot_fields}
    if args.mode is not None:
        overrides["mode"] = args.mode
    overrides.update(robot_options.env_overrides(args, "e1"))
    return overrides


def evaluate_policy(session: cli_tools.Session, args, given: set[str]) -> int:
    """`--policy-from`: the run's greedy policy on DEFAULTS.sections; eval.json, summary.md."""
    import jax

    import envs
    from envs.registry import apply_overrides
    from experiments import pipeline, report
    from experiments.export import read_run, run_robot, run_seeds
    from nddqn_jax import checkpoint, train
    from nddqn_jax.agents import dqn, ppo
    from nddqn_jax.presets import canonical, label
    from nddqn_jax.runtime import enable_compilation_cache, set_host_device_count

    extra = sorted(given - POLICY_OPTIONS)
    if extra:
        raise ValueError(
            f"--policy-from evaluates the run's own policy: {cli_tools.option_name(extra[0])} "
            "does not apply (only --out, --quick, --mode, --devices and the robot options do)"
        )
    set_host_device_count(args.devices)
    enable_compilation_cache()
    run_dir, config = read_run(args.policy_from)
    path = checkpoint.latest(run_dir / "checkpoints")
    if path is None:
        raise FileNotFoundError(f"--policy-from: {run_dir} has no checkpoint yet")
    inputs = run_robot(config).observation_size  # what the run's network takes
    overrides = _section_overrides(config, args)
    train_env = config["env"] if config["env"] in GENERALISE_ENVS else DEFAULTS.env
    sections = tuple(
        dataclasses.replace(s, episodes=QUICK["eval_episodes"]) if args.quick else s
        for s in DEFAULTS.sections
    )
    for s in sections:  # cheap: the configs, before any MJX scene is built
        name = s.env or train_env
        size = apply_overrides(envs.default_config(name), overrides).robot.observation_size
        if size != inputs:
            raise ValueError(
                f"--policy-from: the policy of {run_dir} takes {inputs} observations but "
                f"{name} here gives {size}; evaluate it with the run's own robot options"
            )
    algo = canonical(str(config.get("algo", "nddqn")))
    fields = {k: tuple(v) if isinstance(v, list) else v for k, v in config["agent"].items()}
    agent_config = (ppo.PPOConfig if algo == "ppo" else dqn.DQNConfig)(**fields)
    gamma = {"reward": config.get("reward", "shaped"), "shaping_gamma": agent_config.gamma}
    envs_by_name = pipeline.section_envs(session, sections, train_env, {**gamma, **overrides})
    agent = (ppo if algo == "ppo" else dqn).make_train(agent_config, envs_by_name["e1_tour"][0])
    seeds = run_seeds(config)
    keys = train.seed_keys(seeds[0], len(seeds))
    like = jax.eval_shape(train.over_seeds(agent.init, len(seeds)), keys)
    state, meta = checkpoint.load(path, like=like)
    session.check("before the evaluation (nothing written yet)")
    evaluation = report.evaluate_sections(agent, state.params, envs_by_name, len(seeds))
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
    out = Path(args.out) if args.out else Path("runs/generalise") / time.strftime("%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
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
