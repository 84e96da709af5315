"""`python -m experiments.grid_paths RUN_DIR [--seed K]`: a grid run's greedy path from
the map's start, step by step, beside the robot's own shortest plan.

It answers two questions about a grid map's main task: why a greedy path is longer
than it could be, and why one ends in a wall. For one seed of the run it replays the
greedy policy from the map's start and writes, for each step, the pose, the nearest
range, the network's value of every action (Q-values for the DQN family, logits for
PPO), the action taken and the reward's parts. It does the same along the map's
certified plan (the layout header's `plan`, a fewest-step plan: on the committed maps
its length is the robot's shortest drivable length), with the action the policy would
take at each of the plan's states and how far below the best its value puts the plan's
action. Beside each value of an action taken it puts the discounted return that
actually followed (shaping included, as the values learn it): a value far above it is
an overestimate, e.g. a high value for the step into a wall.

Both paths are scored by the learner's own objective: the discounted task return (the
reward without its potential-based shaping term, which adds the same to every episode
that ends; docs/reward.md) at the run's discount. A greedy path that scores below the
plan is one the learner's own objective ranks lower: the learning falls short. One that
scores above it is what the reward asks for.

Writes `grid_paths.md` and `grid_paths.json` in `--out` (default RUN_DIR).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from experiments import cli as cli_tools


def build_parser() -> argparse.ArgumentParser:
    p = cli_tools.Parser(
        prog="python -m experiments.grid_paths", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("run_dir", help="a finished grid run's directory (config.json, checkpoints/)")
    p.add_argument(
        "--seed", type=int, default=None, help="which of the run's seeds (default first)"
    )
    p.add_argument("--out", default=None, help="output directory (default RUN_DIR)")
    return p


def discounted(rewards, gamma: float) -> float:
    """`sum_t gamma^t r_t` of one episode's rewards."""
    return float(sum(gamma**t * float(r) for t, r in enumerate(rewards)))


def replay(env, values_fn, actions=None) -> list[dict[str, Any]]:
    """One episode of `env` from its reset, a row per step.

    `values_fn(obs [O]) -> [A]` is the policy's values; the action is their argmax,
    or `actions[t]` when a plan is given (the episode then ends with the plan or
    earlier). Each row: step, pose before the step, the nearest normalised range, the
    values, the policy's action, the action taken, the reward's parts after it, and
    whether it ended the episode (and how)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from experiments.eval_runs import episode_limit

    step = jax.jit(env.step)
    state = env.reset(jax.random.PRNGKey(0))
    num_rays = len(env.config.robot.sensor_angles)
    limit = episode_limit(env) if actions is None else len(actions)
    rows = []
    for t in range(limit):
        obs = np.asarray(state.obs)
        values = np.asarray(values_fn(obs), dtype=np.float64)
        greedy = int(np.argmax(values))
        action = greedy if actions is None else int(actions[t])
        pose = np.asarray(state.info["robot"].pose, dtype=np.float64)
        state = step(state, jnp.asarray(action, jnp.int32))
        metrics = {k: float(v) for k, v in state.metrics.items()}
        reward = float(state.reward)
        rows.append({
            "step": t, "pose": [round(float(v), 3) for v in pose], "obs": obs.tolist(),
            "nearest_range": round(float(obs[:num_rays].min()), 4),
            "values": [round(float(v), 3) for v in values], "greedy": greedy, "action": action,
            "reward": reward, "task_reward": reward - metrics.get("reward_shaping", 0.0),
            "band_entry": metrics.get("reward_safety", 0.0) < 0,
            "end": ("success" if metrics["success"] else "collision" if metrics["collision"]
                    else "timeout" if metrics["timeout"] else None),
        })  # fmt: skip
        if float(state.done):
            break
    return rows


def add_returns_to_go(rows: list[dict[str, Any]], gamma: float) -> None:
    """Each row's `return_to_go`: the discounted reward (shaping included, what the
    values learn) from that step to the episode's end; with the value of the action
    taken, what an overestimate is measured against (exact for an episode that ended
    in a success or a collision, a truncation for a time-out)."""
    g = 0.0
    for row in reversed(rows):
        g = row["reward"] + gamma * g
        row["return_to_go"] = round(g, 3)


def path_summary(rows: list[dict[str, Any]], gamma: float, step_length: float) -> dict[str, Any]:
    """Steps, how the episode ended, its length in whole steps, band entries and the
    discounted task return of one replayed path."""
    gaps = [r["values"][r["action"]] - r["return_to_go"] for r in rows]
    return {
        "steps": len(rows),
        "end": rows[-1]["end"] if rows else None,
        "value_minus_return_mean": round(sum(gaps) / len(gaps), 3) if gaps else None,
        "value_minus_return_last": round(gaps[-1], 3) if gaps else None,
        "length_m": round(len(rows) * step_length, 3),
        "band_entries": sum(r["band_entry"] for r in rows),
        "discounted_task_return": round(discounted([r["task_reward"] for r in rows], gamma), 3),
    }


def plan_agreement(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Along the plan: the steps where the policy's argmax is the plan's action, the
    first step where it is not, and the mean gap `max values - value of the plan's
    action` (0 where they agree)."""
    gaps = [max(r["values"]) - r["values"][r["action"]] for r in rows]
    disagree = [r["step"] for r in rows if r["greedy"] != r["action"]]
    return {
        "agrees": len(rows) - len(disagree),
        "of": len(rows),
        "first_disagreement": disagree[0] if disagree else None,
        "mean_gap": round(sum(gaps) / max(1, len(gaps)), 3),
        "max_gap": round(max(gaps, default=0.0), 3),
    }


def examine(args) -> tuple[Path, dict[str, Any]]:
    import jax
    import numpy as np

    import envs
    from experiments.export import action_spec, load_agent, read_run, run_reward, run_seeds

    run_dir, config = read_run(args.run_dir)
    if not str(config["env"]).startswith("grid"):
        raise ValueError(f"{run_dir} trained on {config['env']}, not a grid map")
    seeds = run_seeds(config)
    seed = seeds[0] if args.seed is None else args.seed
    if seed not in seeds:
        raise ValueError(f"--seed {seed} is not a seed of {run_dir} ({seeds})")
    reward = run_reward(config)
    env = envs.make(
        config["env"], **reward, **config.get("env_overrides", {}),
        **{**config.get("eval_env_overrides", {}), "task": "fixed"},
    )  # fmt: skip
    if env.num_maps != 1:
        raise ValueError(f"{config['env']} is a pool of maps; the tool reads one map's start")
    agent, params, path, _ = load_agent(run_dir, config, env)
    params = jax.tree_util.tree_map(lambda x: x[seeds.index(seed)], params)
    values_jit = jax.jit(agent.action_values)

    def values_fn(obs):
        return np.asarray(values_jit(params, obs))

    gamma = float(reward["shaping_gamma"])
    robot = env.config.robot
    step_length = float(max(robot.speeds or (robot.speed,)) * robot.action_duration)
    greedy = replay(env, values_fn)
    plan = tuple(getattr(env.layouts_info[0], "plan", ()) or ())
    planned = replay(env, values_fn, plan) if plan else []
    for rows in (greedy, planned):
        add_returns_to_go(rows, gamma)
    if config.get("algo") == "ppo":  # logits: also the probability of the action taken
        for row in (*greedy, *planned):
            z = np.asarray(row["values"]) - max(row["values"])
            row["probability"] = round(float(np.exp(z[row["action"]]) / np.exp(z).sum()), 3)
    summary = {
        "run_dir": str(run_dir), "seed": seed, "checkpoint": path.name, "gamma": gamma,
        "algo": config.get("algo"), "values": "logits" if config.get("algo") == "ppo" else "Q",
        "actions": [a["name"] for a in action_spec(robot)],
        "drivable_length_m": env.drivable_length, "shortest_length_m": env.shortest_length,
        "greedy": path_summary(greedy, gamma, step_length),
        "plan": path_summary(planned, gamma, step_length) if planned else None,
        "plan_agreement": plan_agreement(planned) if planned else None,
    }  # fmt: skip
    out = Path(args.out) if args.out else run_dir
    out.mkdir(parents=True, exist_ok=True)
    (out / "grid_paths.json").write_text(
        json.dumps({"summary": summary, "greedy": greedy, "plan": planned}, indent=1)
    )
    (out / "grid_paths.md").write_text(markdown(summary, greedy, planned))
    return out, summary


def _table(rows: list[dict[str, Any]], plan: bool) -> list[str]:
    probability = bool(rows) and "probability" in rows[0]
    head = "| step | pose (x, y, θ) | nearest range | values | policy's action | "
    head += "plan's action |" if plan else "end |"
    head += " return to go |"
    head += " probability of the action taken |" if probability else ""
    lines = [head, "|" + "---|" * (8 if probability else 7)]
    for r in rows:
        values = ", ".join(f"{v:.2f}" for v in r["values"])
        pose = ", ".join(f"{v:.2f}" for v in r["pose"])
        last = (
            f"{r['action']}{' ≠' if r['greedy'] != r['action'] else ''}"
            if plan
            else (r["end"] or "")
        )
        extra = f" {r['probability']:.3f} |" if probability else ""
        lines.append(
            f"| {r['step']} | {pose} | {r['nearest_range']:.3f} | {values} | {r['greedy']} "
            f"| {last} | {r['return_to_go']:.2f} |{extra}"
        )
    return lines


def _summary_row(name: str, p: dict[str, Any]) -> str:
    return (
        f"| {name} | {p['steps']} | {p['end']} | {p['length_m']:.1f} m | {p['band_entries']} "
        f"| {p['discounted_task_return']:.3f} | {p['value_minus_return_mean']:.2f} "
        f"({p['value_minus_return_last']:.2f}) |"
    )


def markdown(summary: dict[str, Any], greedy, planned) -> str:
    g, p, a = summary["greedy"], summary["plan"], summary["plan_agreement"]
    lines = [
        f"# Greedy path and the shortest plan: {summary['run_dir']} (seed {summary['seed']})",
        "",
        f"{summary['algo']}, {summary['checkpoint']}, γ = {summary['gamma']}; values are "
        f"{summary['values']}. A* {summary['shortest_length_m']:.2f} m, drivable "
        + (f"{summary['drivable_length_m']:.2f} m." if summary["drivable_length_m"] else "n/a.")
        + " Actions: "
        + ", ".join(f"{k} {n}" for k, n in enumerate(summary["actions"]))
        + ".",
        "",
        "| path | steps | end | length (whole steps) | band entries | discounted task return "
        "| value − return to go, mean (last step) |",
        "|---|---|---|---|---|---|---|",
        _summary_row("greedy", g),
    ]
    if p:
        lines.append(_summary_row("the map's plan", p))
        lines += [
            "",
            f"Along the plan the policy's argmax is the plan's action at {a['agrees']} of "
            f"{a['of']} steps (first disagreement: step {a['first_disagreement']}); the plan's "
            f"action is {a['mean_gap']:.3f} below the best value on average, {a['max_gap']:.3f} "
            "at most.",
        ]
    lines += ["", "## The greedy path", "", *_table(greedy, plan=False)]
    if planned:
        lines += ["", "## Along the plan", "", *_table(planned, plan=True)]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        out, summary = examine(args)
    except (ValueError, FileNotFoundError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    g, p = summary["greedy"], summary["plan"]
    print(f"greedy: {g['steps']} steps, {g['end']}, return {g['discounted_task_return']}")
    if p:
        print(f"plan: {p['steps']} steps, {p['end']}, return {p['discounted_task_return']}")
    print(f"wrote {out / 'grid_paths.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
