"""`python -m experiments.ablation`: the paper's Table 5 ablation, and comparison tables.

Trains NDDQN, `no-nstep`, `no-per`, `no-double` and baseline DQN (`presets.PRESETS`;
the paper's NDDQN, −N-step, −PER, −DQL and DQN, as the tables label them) with
identical hyperparameters (`experiments.agent_options.agent_config` with each preset) and
the same env-step budget; the seeds of one configuration are trained together in one
compiled call (`nddqn_jax.train.run`). Every configuration trains the whole budget (no
early stop), then each seed is evaluated greedily (`experiments.report`), in a
sub-directory per configuration. Default env `e1`: training on random goals,
evaluation on the fixed tour, as `experiments.e1` does; `--env grid10` etc. work too.

Outputs in the run directory: `ablation.md` (the table, with the definitions),
`ablation.csv` (one row per configuration), `ablation_seeds.csv` (one row per seed)
and `<config>/` with each configuration's usual run outputs (its own `config.json`; the
study's settings are in `ablation.json`).

`--resume --out DIR` continues an interrupted study with the options it was started
with (read from its `ablation.json`; only `--return-threshold` may be changed, to
re-tabulate): a configuration whose training finished is reloaded from its final
checkpoint (not retrained), the interrupted one continues from its last checkpoint,
and the others train from scratch. Ctrl-C at any moment keeps the checkpoints and
prints that command (`experiments.cli`).

Reported per configuration, each as mean ± 95 % CI over seeds (`experiments.stats`):
- *final return*: the episode-weighted mean training return over the last 10 % of
  chunks (at least the last chunk) of each seed;
- *steps to the return threshold*: env steps per seed at the first chunk where the
  moving mean episode return (episode-weighted over the last 5 chunks) is at or above
  the threshold; seeds that never get there are counted as "not reached", and the
  mean ± CI is over the seeds that did;
- *greedy success rate*: evaluation episodes that complete the task, per seed.

`--algo all` of the other experiments writes its `comparison.md` with
`experiments.report.write_comparison`.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from experiments import cli, resume, stats
from experiments.agent_options import (
    GREEDY_OPTIONS,
    agent_config,
    greedy_run_config,
    greedy_spec_options,
)
from experiments.defaults import (  # noqa: F401  (re-exported: older imports)
    DEFAULT_RETURN_THRESHOLDS,
    QUICK,
    ExperimentDefaults,
    default_return_threshold,
    experiment_defaults,
)
from experiments.options import add_greedy_options
from nddqn_jax.presets import canonical, label

training_exit = cli.training_exit
FINAL_FRACTION = stats.FINAL_FRACTION
MOVING_WINDOW_CHUNKS = stats.MOVING_WINDOW_CHUNKS
FINAL_DEFINITION = stats.FINAL_DEFINITION
# The options that shape a study: what `--resume` reads back from its ablation.json.
STUDY_OPTIONS = (
    "env", "seeds", "seed", "total_steps", "num_envs", "return_threshold",
    "eval_episodes", "configs", "mode", "quick", "reward",
)  # fmt: skip
STUDY_OPTIONS += GREEDY_OPTIONS  # --eval-every, --eval-batch, --stop-when


@dataclasses.dataclass(frozen=True)
class ConfigResult:
    """What the table needs of one configuration's training and evaluation."""

    name: str
    seeds: tuple[int, ...]
    final_returns: tuple[float, ...]
    steps_to_threshold: tuple[int | None, ...]
    success_rates: tuple[float, ...]
    env_steps: int
    wall_s: float


def summarize_run(name: str, result, evaluation: dict[str, Any], threshold: float):
    """`ConfigResult` of one trained configuration (`train.run` result, eval dict)."""
    seeds = tuple(evaluation["seeds"])
    return ConfigResult(
        name=name,
        seeds=seeds,
        final_returns=tuple(stats.final_return(result.history, s, FINAL_FRACTION) for s in seeds),
        steps_to_threshold=tuple(
            stats.steps_to_threshold(result.history, s, threshold, MOVING_WINDOW_CHUNKS)
            for s in seeds
        ),
        success_rates=tuple(float(m["success_rate"]) for m in evaluation["per_seed"]),
        env_steps=int(evaluation["train_env_steps"]),
        wall_s=float(result.wall_s),
    )


CSV_FIELDS = (
    "config",
    "seeds",
    "env_steps",
    "wall_s",
    "final_return_mean",
    "final_return_ci95",
    "final_return_n",
    "steps_to_threshold_mean",
    "steps_to_threshold_ci95",
    "reached",
    "not_reached",
    "success_rate_mean",
    "success_rate_ci95",
    "success_rate_n",
)


def _number(value: float) -> str:
    return "" if not math.isfinite(value) else f"{value:.6g}"


def write_tables(
    out: Path, results: list[ConfigResult], env_name: str, threshold: float, eval_episodes: int
) -> str:
    """Writes ablation.md, ablation.csv and ablation_seeds.csv; returns the markdown."""
    with open(out / "ablation.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, CSV_FIELDS)
        writer.writeheader()
        for r in results:
            final = stats.mean_ci(r.final_returns)
            steps = stats.summarize_steps(r.steps_to_threshold)
            success = stats.mean_ci(r.success_rates)
            writer.writerow(
                {
                    "config": r.name,
                    "seeds": len(r.seeds),
                    "env_steps": r.env_steps,
                    "wall_s": f"{r.wall_s:.1f}",
                    "final_return_mean": _number(final[0]),
                    "final_return_ci95": _number(final[1]),
                    "final_return_n": final[2],
                    "steps_to_threshold_mean": _number(steps.mean),
                    "steps_to_threshold_ci95": _number(steps.half_width),
                    "reached": steps.num_reached,
                    "not_reached": steps.num_not_reached,
                    "success_rate_mean": _number(success[0]),
                    "success_rate_ci95": _number(success[1]),
                    "success_rate_n": success[2],
                }
            )
    with open(out / "ablation_seeds.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["config", "seed", "final_return", "steps_to_threshold", "success_rate"])
        for r in results:
            for seed, final, steps, success in zip(
                r.seeds, r.final_returns, r.steps_to_threshold, r.success_rates, strict=True
            ):
                writer.writerow(
                    [r.name, seed, _number(final), "" if steps is None else steps, success]
                )

    num_seeds = sorted({len(r.seeds) for r in results})
    lines = [
        f"# Ablation on {env_name}",
        "",
        f"Seeds per configuration: {'/'.join(map(str, num_seeds))}, trained together in one "
        "compiled call; "
        f"the same hyperparameters and the same budget of {results[0].env_steps} env steps "
        f"per seed for every configuration; greedy evaluation over {eval_episodes} episodes "
        "per seed. Values are mean ± 95 % confidence interval over seeds (Student t, n - 1 "
        "degrees of freedom).",
        "",
        "| config | final return | steps to return ≥ "
        f"{threshold:g} | greedy success rate | wall-clock (s) |",
        "|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {label(r.name)} | {stats.format_values(r.final_returns)} | "
            f"{stats.summarize_steps(r.steps_to_threshold).text()} | "
            f"{stats.format_values(r.success_rates, decimals=2)} | {r.wall_s:.1f} |"
        )
    lines += [
        "",
        "Definitions:",
        f"- *final return*: {FINAL_DEFINITION}.",
        f"- *steps to return ≥ {threshold:g}*: {stats.steps_definition(threshold)}; the mean "
        "± CI is over the seeds that reached it, and the seeds that never did are counted as not "
        "reached (never replaced by the budget).",
        "- *greedy success rate*: the fraction of greedy evaluation episodes that complete "
        "the task, per seed.",
        "- *wall-clock*: training time of all seeds of the configuration together "
        "(compilation included).",
        "- A single seed has no confidence interval (shown as `n=1, no CI`).",
    ]
    text = "\n".join(lines) + "\n"
    (out / "ablation.md").write_text(text)
    return text


def build_parser() -> argparse.ArgumentParser:
    from nddqn_jax.presets import PRESETS

    p = cli.Parser(
        prog="python -m experiments.ablation",
        description=__doc__.split("\n\n")[0],
        formatter_class=cli.HelpFormatter,
    )
    p.add_argument("--env", default="e1", help="registered env name (e1, e2, grid10, ...)")
    p.add_argument(
        "--seeds",
        type=int,
        default=10,
        help="seeds per configuration (trained in one compiled call)",
    )
    p.add_argument("--seed", type=int, default=0, help="base seed (seed k uses seed + k)")
    p.add_argument(
        "--total-steps",
        type=int,
        default=None,
        help="env-step budget per seed (default: the env's experiment budget; "
        f"{QUICK['total_steps']} with --quick)",
    )
    p.add_argument("--num-envs", type=int, default=None, help="parallel envs per seed")
    p.add_argument(
        "--return-threshold",
        "--threshold",
        dest="return_threshold",
        type=float,
        default=None,
        help=(
            "moving mean episode task return (shaping excluded) to reach (default per "
            f"reward and env: {DEFAULT_RETURN_THRESHOLDS})"
        ),
    )
    p.add_argument("--eval-episodes", type=int, default=None, help="greedy episodes per seed")
    p.add_argument(
        "--configs",
        nargs="+",
        default=list(PRESETS),
        choices=list(PRESETS),
        help="configurations to train (the paper's NDDQN, -N-step, -PER, -DQL, DQN)",
    )
    p.add_argument("--mode", default=None, choices=("kinematic", "dynamic"), help="MJX fidelity")
    p.add_argument(
        "--reward",
        default="shaped",
        choices=("shaped", "paper", "progress"),
        help="reward preset (docs/reward.md)",
    )
    p.add_argument("--out", default=None, help="run directory (default runs/ablation/<time>)")
    p.add_argument("--quick", action="store_true", help="a tiny budget for smoke runs")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the study in --out with its own options: reload finished "
        "configurations, continue the interrupted one from its last checkpoint",
    )
    p.add_argument("--devices", type=int, default=None, help="host CPU devices to shard over")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--tensorboard",
        action="store_true",
        help="also write each configuration's per-chunk metrics as TensorBoard event files "
        "in <out>/<configuration>/tensorboard/ (needs tensorboardX)",
    )
    add_greedy_options(p)
    return p


def saved_options(saved: dict[str, Any]) -> dict[str, Any]:
    """The STUDY_OPTIONS a study was started with, from its ablation.json.

    Studies written before ablation.json had a "cli" entry are read from its other fields.
    """
    if "cli" in saved:
        return dict(saved["cli"])
    agents = saved.get("agents", {})
    run = saved.get("run", {})
    return {
        "env": saved["env"],
        "seeds": run["num_seeds"],
        "seed": run["seed"],
        "total_steps": run["total_env_steps"],
        "num_envs": next(iter(agents.values()))["num_envs"] if agents else None,
        "return_threshold": saved.get("return_threshold"),
        "eval_episodes": saved.get("eval_episodes"),
        "configs": [canonical(name) for name in agents],
        "mode": saved.get("env_overrides", {}).get("mode"),
        "quick": bool(saved.get("quick", False)),
        # Studies written before --reward trained with what is now the "progress" preset.
        "reward": saved.get("reward", "progress"),
    }


def run_ablation(args, session: cli.Session | None = None, given: set[str] = frozenset()) -> str:
    """Trains and evaluates every configuration of `args`; writes the tables."""
    import envs
    from experiments import pipeline
    from nddqn_jax import tensorboard, train

    session = session or cli.Session("python -m experiments.ablation")
    if args.resume:
        if args.out is None:
            raise FileNotFoundError(
                "--resume needs the --out directory of an earlier study (with its ablation.json)"
            )
        _, saved = resume.read_saved_options(Path(args.out), ("ablation.json",))
        args = resume.resume_options(
            args, given, saved_options(saved), Path(args.out), may_change=("return_threshold",)
        )
    if args.env not in envs.list_envs():
        raise ValueError(f"unknown env {args.env!r}; registered: {', '.join(envs.list_envs())}")
    defaults = experiment_defaults(args.env)
    quick = args.quick

    def size(given_value: int | None, name: str) -> int:
        # An explicit option wins over --quick, which wins over the experiment default.
        if given_value is not None:
            return given_value
        return QUICK[name] if quick else getattr(defaults, name)

    total = size(args.total_steps, "total_steps")
    num_envs = size(args.num_envs, "num_envs")
    eval_episodes = size(args.eval_episodes, "eval_episodes")
    threshold = (
        default_return_threshold(args.env, args.reward)
        if args.return_threshold is None
        else args.return_threshold
    )
    for name, value in (
        ("--seeds", args.seeds),
        ("--total-steps", total),
        ("--num-envs", num_envs),
        ("--eval-episodes", eval_episodes),
    ):
        if value < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")

    # Every configuration trains the whole budget: final returns compare equal steps.
    run_config = train.RunConfig(
        total_env_steps=total,
        num_seeds=args.seeds,
        seed=args.seed,
        success_threshold=defaults.threshold,
        stop_at_threshold=False,
        **greedy_run_config(args),
    )
    greedy_options = greedy_spec_options(args)  # start jitter and noise, as a single run's
    configs = {name: agent_config(defaults, name, total, num_envs, quick) for name in args.configs}
    use_tensorboard = bool(getattr(args, "tensorboard", False))
    if use_tensorboard:
        tensorboard.require()  # one line, before the envs are built
    # The configs validate before the envs are built (an MJX scene takes a while).
    env_overrides = {}
    if args.mode is not None and not args.env.startswith("grid"):
        env_overrides["mode"] = args.mode
    session.check("before training (nothing trained yet)")
    out = Path(args.out) if args.out else Path("runs") / "ablation" / time.strftime("%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    common = {
        "experiment": "ablation",
        "env": args.env,
        "env_overrides": env_overrides,
        "train_env_overrides": dict(defaults.train_env_overrides),
        "eval_env_overrides": dict(defaults.eval_env_overrides),
    }
    # ablation.json describes the whole study; each configuration's sub-directory gets
    # the config.json of an ordinary run, so that `experiments.outputs` (and the
    # ablation notebook) reads one run per configuration.
    (out / "ablation.json").write_text(
        json.dumps(
            {
                **common,
                "return_threshold": threshold,
                "reward": args.reward,
                "final_return": FINAL_DEFINITION,
                "moving_window_chunks": MOVING_WINDOW_CHUNKS,
                "run": dataclasses.asdict(run_config),
                "eval_episodes": eval_episodes,
                "quick": quick,
                "agents": {name: config.to_dict() for name, config in configs.items()},
                "cli": {
                    **{name: getattr(args, name) for name in STUDY_OPTIONS},
                    "total_steps": total,
                    "num_envs": num_envs,
                    "eval_episodes": eval_episodes,
                    "return_threshold": threshold,
                },
            },
            indent=2,
        )
    )
    session.out = out
    print(
        f"ablation on {args.env}: {[label(name) for name in configs]}, {args.seeds} seed(s) "
        f"each, {num_envs} envs, budget {total} steps/seed; outputs in {out}"
    )
    results = []
    for name, config in configs.items():
        session.check(f"before {name} (the configurations before it are complete)")
        print(f"== {label(name)} ({name})", flush=True)
        spec = pipeline.RunSpec(
            experiment="ablation",
            env=args.env,
            env_overrides=env_overrides,
            train_env_overrides=dict(defaults.train_env_overrides),
            eval_env_overrides=dict(defaults.eval_env_overrides),
            algo=name,
            agent=config,
            run=run_config,
            eval_episodes=eval_episodes,
            quick=quick,
            reward=args.reward,
            extra_evaluations=not quick,
            **greedy_options,
        )
        result, evaluation = pipeline.train_and_evaluate(
            session,
            spec,
            out / name,
            resume=bool(args.resume),
            progress=not args.no_progress,
            tensorboard=use_tensorboard,
            report=False,
        )
        results.append(summarize_run(name, result, evaluation, threshold))
    text = write_tables(out, results, args.env, threshold, eval_episodes)
    session.check("while writing the tables (every configuration is complete)")
    return text


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    given = cli.given_options(parser, argv)

    def body(session: cli.Session) -> int:
        from nddqn_jax.runtime import enable_compilation_cache, set_host_device_count

        try:
            set_host_device_count(args.devices)
        except (ValueError, RuntimeError) as err:
            return cli.fail(str(err))
        enable_compilation_cache()
        print(run_ablation(args, session, given))
        return 0

    return cli.run_cli(parser.prog, body)


if __name__ == "__main__":
    raise SystemExit(main())
