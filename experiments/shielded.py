"""`python -m experiments.shielded RUN_DIR`: a finished run's policy with and without the
sensor-only safety layer (`nddqn_jax.shield`), on the run's own evaluation bank.

For every seed of the run (its newest checkpoint) it evaluates the greedy policy
learned-only and under each safety-layer setting asked for (`--margin`, `--horizon`,
`--obstacle-speed`, `--points`; several values of one option give one row each):

- the main task on the same episodes as the run's eval.json (the tour for E1/E2, from
  each seed's evaluation key);
- the random 7-goal episodes of the run's training task with the scene's own movers,
  from the fixed evaluation key (as eval.json's `random_goals`), for runs that train
  on random goals.

Each row gives per-leg and per-episode success with 95 % Wilson intervals, the
failures split into collisions (static / mover seen / mover unseen) and time-outs,
and the share of steps on which the layer overrode the network. Writes `shield.json`
and `shield.md` to `--out` (default: the run directory) and prints the table.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path
from typing import Any

from experiments import cli as cli_tools


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m experiments.shielded",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("run_dir", help="a finished run's directory (its config.json, checkpoints/)")
    p.add_argument("--margin", type=float, nargs="+", default=[0.05], metavar="M",
                   help="metres of clearance an action must keep (default 0.05)")  # fmt: skip
    p.add_argument("--horizon", type=float, nargs="+", default=[1.0], metavar="S",
                   help="seconds each action's arc is predicted for (default 1)")  # fmt: skip
    p.add_argument("--obstacle-speed", type=float, nargs="+", default=[0.4], metavar="V",
                   help="m/s at which an observed point may approach (default 0.4)")  # fmt: skip
    p.add_argument("--depth", type=int, nargs="+", default=[1], metavar="D",
                   help="actions per predicted sequence (default 1)")  # fmt: skip
    p.add_argument("--track", nargs="+", choices=("off", "on"), default=["off"],
                   help="estimate each hit's velocity from the previous scan "
                   "(docs/safety.md; 'off on' gives a row of each; default off)")  # fmt: skip
    p.add_argument("--track-spread", type=float, nargs="+", default=[0.1], metavar="V",
                   help="tracking: m/s of each hit's allowance growth (default 0.1)")  # fmt: skip
    p.add_argument("--points", type=int, default=8, help="samples along each arc (default 8)")
    p.add_argument("--episodes", type=int, default=None,
                   help="main-task episodes per seed (default: the run's own)")  # fmt: skip
    p.add_argument("--validation", action="store_true",
                   help="a bank of other episodes (other keys), to choose settings on "
                   "before reporting them on the run's own bank")  # fmt: skip
    p.add_argument("--no-random-goals", action="store_true",
                   help="evaluate the main task only")  # fmt: skip
    p.add_argument("--out", default=None, help="where shield.json/.md go (default RUN_DIR)")
    p.add_argument("--devices", type=int, default=None, help=argparse.SUPPRESS)
    return p


def shield_configs(args) -> list:
    """One `ShieldConfig` per combination of the given values (checked)."""
    from nddqn_jax.shield import ShieldConfig

    combos = [
        (track, spread, *rest)
        for track in args.track
        # The spread is a tracking field: an untracked row is not repeated per value.
        for spread in (args.track_spread if track == "on" else args.track_spread[:1])
        for rest in itertools.product(args.depth, args.horizon, args.margin, args.obstacle_speed)
    ]
    return [
        ShieldConfig(
            horizon=h,
            num_points=args.points,
            margin=m,
            obstacle_speed=v,
            depth=d,
            track=track == "on",
            track_spread=spread,
        )
        for track, spread, d, h, m, v in combos
    ]


def row(name: str, env, results, shield: dict | None) -> dict[str, Any]:
    """One table row of an evaluation's batched `EvalResult`."""
    import numpy as np

    from envs.outcomes import Outcome
    from experiments import report

    pooled = report.pooled(results)
    outcome = np.asarray(results.outcome)
    collisions = report.classify_collisions(env, results) or {"collisions": int(
        np.sum(outcome == Outcome.COLLISION))}  # fmt: skip
    overrides = None
    if results.overrides is not None:
        overrides = float(np.sum(results.overrides) / max(int(np.sum(results.length)), 1))
    return {
        "name": name,
        "shield": shield,
        **pooled,
        "timeouts": int(np.sum(outcome == Outcome.TIMEOUT)),
        "collisions": collisions,
        "override_share": overrides,
    }


# Key offsets of the validation bank (`--validation`): other tours and random goals.
VALIDATION_MAIN_KEY = 50_000
VALIDATION_GOALS_OFFSET = 1


def evaluate_run(
    run_dir: Path, configs, episodes: int | None, random_goals: bool, validation: bool = False
):
    """`{"main": [rows], "random_goals": [rows]}`: learned-only, then each of `configs`;
    on the run's own evaluation bank, or with `validation` on another one."""
    import jax
    import numpy as np

    import envs
    from experiments import report
    from experiments.export import load_agent, read_run, run_reward, run_robot, run_seeds
    from nddqn_jax import shield as shield_layer
    from nddqn_jax.evaluate import make_evaluate

    run_dir, config = read_run(run_dir)
    gamma = run_reward(config)
    overrides = config.get("env_overrides", {})
    eval_env = envs.make(
        config.get("eval_env") or config["env"],
        **gamma,
        **overrides,
        **config.get("eval_env_overrides", {}),
    )
    agent, params, _, _ = load_agent(run_dir, config, eval_env)
    seeds = run_seeds(config)
    robot = run_robot(config)
    main_key = (VALIDATION_MAIN_KEY if validation else 10_000) + seeds[0]
    goals_key = report.EVAL_KEY + (VALIDATION_GOALS_OFFSET if validation else 0)
    tasks = {"main": (eval_env, episodes or int(config["eval_episodes"]), main_key)}
    if random_goals and config.get("train_env_overrides", {}).get("task") == "random-goals":
        goals_env = envs.make(
            config["env"], **gamma, **overrides, **config.get("train_env_overrides", {})
        )
        tasks["random_goals"] = (goals_env, report.RANDOM_GOAL_EPISODES, None)
    out: dict[str, list] = {}
    for task, (env, count, base) in tasks.items():
        if base is None:
            keys = np.stack([np.asarray(jax.random.PRNGKey(goals_key))] * len(seeds))
        else:
            keys = report._seed_keys(base, len(seeds))
        limit = report.episode_limit(env) + 1
        rows = []
        for cfg in [None, *configs]:
            if cfg is None:
                evaluate = make_evaluate(env, agent.greedy_action, count, limit)
            elif cfg.track:
                tables = shield_layer.make_tables(robot, cfg)
                policy = shield_layer.make_tracking_policy(agent.action_values, tables)
                evaluate = make_evaluate(env, policy, count, limit)
            else:
                tables = shield_layer.make_tables(robot, cfg)
                act, overridden = shield_layer.make_policy_fns(agent.action_values, tables)
                evaluate = make_evaluate(env, act, count, limit, override_fn=overridden)
            batched = jax.jit(jax.vmap(evaluate, in_axes=(0, 0)))
            results = jax.device_get(batched(params, keys))
            name = "learned only" if cfg is None else "shielded"
            rows.append(row(name, env, results, None if cfg is None else cfg.to_dict()))
        out[task] = rows
    return run_dir, config, out


def _track(shield: dict) -> str:
    if not shield:
        return ""
    return f"on ({shield.get('track_spread')})" if shield.get("track") else "off"


def _interval(low_high) -> str:
    return f"[{low_high[0]:.3f}, {low_high[1]:.3f}]"


def markdown(run_dir: Path, tables: dict[str, list]) -> str:
    lines = [f"# Safety layer on {run_dir}", ""]
    for task, rows in tables.items():
        lines += [
            f"## {task}",
            "",
            "| policy | track (spread m/s) | depth | horizon s | margin m | obstacle m/s "
            "| per episode [95 %] | per leg [95 %] | static | mover seen | mover unseen "
            "| time-outs | overridden steps |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in rows:
            s = r["shield"] or {}
            c = r["collisions"]
            share = "" if r["override_share"] is None else f"{r['override_share']:.3f}"
            lines.append(
                f"| {r['name']} | {_track(s)} | {s.get('depth', '')} | {s.get('horizon', '')} | "
                f"{s.get('margin', '')} | "
                f"{s.get('obstacle_speed', '')} | "
                f"{r['successes'] / r['episodes']:.3f} {_interval(r['success_wilson95'])} | "
                f"{r['legs_reached'] / r['legs_attempted']:.3f} "
                f"{_interval(r['per_leg_wilson95'])} | "
                f"{c.get('static', '')} | {c.get('mover_seen', '')} | {c.get('mover_unseen', '')} "
                f"| {r['timeouts']} | {share} |"
            )
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def body(_session) -> int:
        from nddqn_jax.runtime import enable_compilation_cache

        enable_compilation_cache()
        configs = shield_configs(args)
        run_dir, _, tables = evaluate_run(
            Path(args.run_dir), configs, args.episodes, not args.no_random_goals, args.validation
        )
        out = Path(args.out) if args.out else run_dir
        out.mkdir(parents=True, exist_ok=True)
        name = "shield_validation" if args.validation else "shield"
        (out / f"{name}.json").write_text(json.dumps(tables, indent=2))
        text = markdown(run_dir, tables)
        (out / f"{name}.md").write_text(text)
        print(text)
        return 0

    return cli_tools.run_cli("experiments.shielded", body)


if __name__ == "__main__":
    sys.exit(main())
