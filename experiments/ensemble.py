"""`python -m experiments.ensemble RUN_DIR [RUN_DIR ...]`: the greedy policy on the mean
Q-values of several trained networks, on the runs' own evaluation bank.

The members are every seed of every run given (each run's newest checkpoint); the runs
must train the same DQN-family network on the same env and robot. The ensemble acts
`argmax_a mean_k Q_k(s, a)`, one policy, evaluated on:

- the main task from every member seed's evaluation key (`10 000 + seed`, as eval.json's
  tours), so it drives the very tours each member drove alone;
- with runs that train on random goals, the random 7-goal episodes from the fixed
  evaluation key (`experiments.eval_runs.EVAL_KEY`, as eval.json's `random_goals`),
  once: they are the same episodes for every member.

It answers whether the members fail on different episodes (then their mean does better
than each) or on the same ones (a bias the seeds share). Each row gives per-leg and
per-episode success with 95 % Wilson intervals and the failures split into
collisions (static / mover seen / mover unseen) and time-outs, beside the members'
own rates on the same episodes, pooled from their eval.json. Writes `ensemble.json`
and `ensemble.md` to `--out` and prints the table.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from experiments import cli as cli_tools

# What members must share: the same observation, actions and task, the same network.
SAME = ("env", "env_overrides", "eval_env_overrides", "train_env_overrides", "eval_env")
SAME_AGENT = ("hidden_sizes", "dueling")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m experiments.ensemble", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("run_dirs", nargs="+", help="finished runs (config.json, checkpoints/)")
    p.add_argument("--episodes", type=int, default=None, help="main-task episodes per member seed")
    p.add_argument("--out", required=True, help="where ensemble.json/.md go")
    return p


def check_members(configs: list[dict[str, Any]], names: list[str]) -> None:
    """ValueError in one line unless every run is a DQN-family run like the first."""
    for name, config in zip(names, configs, strict=True):
        if str(config.get("algo", "nddqn")) == "ppo":
            raise ValueError(f"{name} trains PPO: an ensemble averages Q-values (DQN family)")
    first = configs[0]
    for name, config in zip(names[1:], configs[1:], strict=True):
        differ = [k for k in SAME if config.get(k) != first.get(k)] + [
            f"agent.{k}" for k in SAME_AGENT
            if config["agent"].get(k) != first["agent"].get(k)
        ]  # fmt: skip
        if differ:
            raise ValueError(f"{name} differs from {names[0]} in {', '.join(differ)}")


def mean_q_policy(values_fn):
    """`act(members [K, ...], obs [N, O]) -> [N] i32`: the argmax of the members' mean
    `values_fn(params, obs) [N, A]`."""
    import jax
    import jax.numpy as jnp

    def act(members, obs):
        q = jax.vmap(lambda params: values_fn(params, obs))(members)  # [K, N, A]
        return jnp.argmax(jnp.mean(q, axis=0), axis=-1).astype(jnp.int32)

    return act


def _members_rate(runs: list[dict[str, Any]], task: str) -> dict[str, int]:
    """The members' own successes and legs on `task` ("main": eval.json's `pooled`;
    "random_goals"), summed over every member."""
    keys = ("successes", "episodes", "legs_reached", "legs_attempted")
    parts = [ev["pooled"] if task == "main" else ev[task]["pooled"] for ev in runs]
    return {k: sum(int(p[k]) for p in parts) for k in keys}


def evaluate_ensemble(run_dirs: list[str], episodes: int | None) -> dict[str, Any]:
    """`{"members": [...], "main": row, "random_goals": row}` (random goals only for runs
    that train on them); a row as `experiments.shielded.row`, plus the members' rates."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import envs
    from experiments import report
    from experiments.export import load_agent, read_run, run_reward, run_seeds
    from experiments.shielded import row
    from nddqn_jax.evaluate import make_evaluate

    read = [read_run(r) for r in run_dirs]
    check_members([c for _, c in read], [str(d) for d, _ in read])
    first_dir, config = read[0]
    gamma, overrides = run_reward(config), config.get("env_overrides", {})
    eval_env = envs.make(
        config.get("eval_env") or config["env"],
        **gamma,
        **overrides,
        **config.get("eval_env_overrides", {}),
    )
    loaded = [load_agent(d, c, eval_env) for d, c in read]
    agent = loaded[0][0]
    members = jax.tree_util.tree_map(lambda *x: jnp.concatenate(x), *(p for _, p, _, _ in loaded))
    seeds = [s for _, c in read for s in run_seeds(c)]
    policy = mean_q_policy(agent.action_values)
    evals = [json.loads((d / "eval.json").read_text()) for d, _ in read]
    tasks = {"main": (eval_env, episodes or int(config["eval_episodes"]), seeds)}
    if config.get("train_env_overrides", {}).get("task") == "random-goals":
        goals_env = envs.make(
            config["env"], **gamma, **overrides, **config.get("train_env_overrides", {})
        )
        tasks["random_goals"] = (goals_env, report.RANDOM_GOAL_EPISODES, None)
    out: dict[str, Any] = {"members": [f"{d} seed {s}" for d, c in read for s in run_seeds(c)]}
    for task, (env, count, bank_seeds) in tasks.items():
        if bank_seeds is None:  # one fixed bank, the same for every member
            keys = np.asarray(jax.random.PRNGKey(report.EVAL_KEY))[None]
        else:
            keys = np.stack([np.asarray(jax.random.PRNGKey(10_000 + s)) for s in bank_seeds])
        evaluate = make_evaluate(env, policy, count, report.episode_limit(env) + 1)
        results = jax.device_get(jax.jit(jax.vmap(evaluate, in_axes=(None, 0)))(members, keys))
        out[task] = {**row("ensemble", env, results, None), "members": _members_rate(evals, task)}
    return out


def _rate(k: int, n: int) -> str:
    from experiments.stats import wilson_interval

    low, high = wilson_interval(k, n)
    return f"{k / n:.3f} [{low:.3f}, {high:.3f}]"


def markdown(table: dict[str, Any]) -> str:
    lines = [f"# Mean-Q ensemble of {len(table['members'])} networks", ""]
    lines += [f"- {m}" for m in table["members"]] + [""]
    lines += [
        "| task | policy | per episode [95 %] | per leg [95 %] | static | mover seen "
        "| mover unseen | time-outs |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for task in ("main", "random_goals"):
        if task not in table:
            continue
        r, m = table[task], table[task]["members"]
        c = r["collisions"]
        lines.append(
            f"| {task} | ensemble | {_rate(r['successes'], r['episodes'])} | "
            f"{_rate(r['legs_reached'], r['legs_attempted'])} | {c.get('static', '')} | "
            f"{c.get('mover_seen', '')} | {c.get('mover_unseen', '')} | {r['timeouts']} |"
        )
        lines.append(
            f"| {task} | each member alone (pooled) | {_rate(m['successes'], m['episodes'])} "
            f"| {_rate(m['legs_reached'], m['legs_attempted'])} | | | | |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def body(_session) -> int:
        from nddqn_jax.runtime import enable_compilation_cache

        enable_compilation_cache()
        table = evaluate_ensemble(args.run_dirs, args.episodes)
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "ensemble.json").write_text(json.dumps(table, indent=2))
        text = markdown(table)
        (out / "ensemble.md").write_text(text)
        print(text)
        return 0

    return cli_tools.run_cli("experiments.ensemble", body)


if __name__ == "__main__":
    sys.exit(main())
