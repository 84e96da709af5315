"""`python -m experiments.encounters RUN_DIR --mix M,C[,X] [--mix ...]`: how often a
training distribution brings the robot near an obstacle of the movers' size.

For each `--mix M,C` (M bouncing movers and C standing ones, `--train-movers M
--train-clutter C` on the run's scene; `M` = `own` keeps the scene's own movers; a third
entry X is `--train-crossing X`, the share of episodes that start with one mover on a
crossing course, default 0) it runs
the run's greedy policy (one seed) on the training task (random start, 7 random goals,
auto-reset) in `--envs` envs for `--steps` steps and counts *encounters*: a mover of
either kind coming within `--radius` metres (centre to robot centre) after being
farther. It reports encounters per finished episode and per 100 steps, and the
episodes' outcomes, as a markdown table (`encounters.md` in `--out`, default the run
directory).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from experiments import cli as cli_tools


def build_parser() -> argparse.ArgumentParser:
    p = cli_tools.Parser(
        prog="python -m experiments.encounters", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("run_dir", help="a finished run (its policy drives)")
    p.add_argument("--mix", action="append", required=True, metavar="M,C[,X]",
                   help="bouncing movers (own: the scene's), standing ones and the share "
                   "of crossing starts (default 0)")  # fmt: skip
    p.add_argument("--envs", type=int, default=64, help="parallel envs (default 64)")
    p.add_argument("--steps", type=int, default=400, help="steps per env (default 400)")
    p.add_argument("--radius", type=float, default=1.5, help="encounter distance, m (1.5)")
    p.add_argument("--out", default=None, help="where encounters.md goes (default RUN_DIR)")
    return p


def parse_mix(text: str) -> tuple[int | None, int, float | None]:
    try:
        movers, clutter, *crossing = text.split(",")
        if len(crossing) > 1:
            raise ValueError(text)
        share = float(crossing[0]) if crossing else None
        return (None if movers.strip() == "own" else int(movers)), int(clutter), share
    except ValueError:
        raise ValueError(
            f"--mix takes M,C or M,C,X (e.g. 6,4 or own,0 or 6,0,0.5), got {text!r}"
        ) from None


def count_encounters(dist, done, radius: float):
    """`(encounters, episodes)` from `dist [T, N, M]` centre distances after each step
    and `done [T, N]`: entries into the `radius` disc, not counting the step an episode
    ends on (the next episode's movers are placed afresh)."""
    import numpy as np

    inside = np.asarray(dist) < radius
    entered = inside[1:] & ~inside[:-1] & ~(np.asarray(done[:-1]) > 0)[..., None]
    return int(entered.sum()), int((np.asarray(done) > 0).sum())


def measure(run_dir, mixes, num_envs: int, steps: int, radius: float) -> list[dict]:
    import jax
    import jax.numpy as jnp
    import numpy as np

    import envs
    from experiments import robot_options
    from experiments.export import load_agent, read_run, run_reward

    run_dir, config = read_run(run_dir)
    gamma = run_reward(config)
    base = {**gamma, **config.get("env_overrides", {}), **config.get("train_env_overrides", {})}
    rows = []
    for movers, clutter, crossing in mixes:
        args = argparse.Namespace(
            train_movers=movers, train_clutter=clutter, train_crossing=crossing
        )
        env = envs.make(config["env"], **base, **robot_options.train_overrides(args, config["env"]))
        agent, params, _, _ = load_agent(run_dir, config, env)
        params = jax.tree_util.tree_map(lambda x: x[0], params)

        def body(state, _, agent=agent, params=params, env=env):
            action = agent.greedy_action(params, state.obs)
            nxt = jax.vmap(env.step)(state, action)
            gap = jnp.linalg.norm(
                nxt.info["movers"].pos - nxt.info["robot"].pose[:, None, :2], axis=-1
            )
            return nxt, (gap, nxt.done, nxt.metrics["success"], nxt.metrics["collision"])

        state0 = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(1), num_envs))
        _, (dist, done, success, collision) = jax.jit(
            lambda s: jax.lax.scan(body, s, None, length=steps)
        )(state0)
        encounters, episodes = count_encounters(dist, done, radius)
        rows.append(
            {
                "movers": env.layout.num_movers - env.layout.num_static_movers,
                "standing": env.layout.num_static_movers,
                "crossing": env.config.crossing_share,
                "episodes": episodes,
                "encounters": encounters,
                "per_episode": encounters / max(episodes, 1),
                "per_100_steps": 100 * encounters / (num_envs * steps),
                "success": float(np.sum(success) / max(episodes, 1)),
                "collision": float(np.sum(collision) / max(episodes, 1)),
            }
        )
    return rows


def markdown(run_dir, rows, radius: float) -> str:
    lines = [
        f"# Encounters (a mover within {radius:g} m) under {run_dir}'s greedy policy",
        "",
        "| bouncing | standing | crossing starts | episodes | encounters / episode "
        "| / 100 steps | success | collision |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['movers']} | {r['standing']} | {r.get('crossing', 0.0):g} | "
            f"{r['episodes']} | {r['per_episode']:.2f} | "
            f"{r['per_100_steps']:.2f} | {r['success']:.2f} | {r['collision']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def body(_session) -> int:
        from nddqn_jax.runtime import enable_compilation_cache

        mixes = [parse_mix(text) for text in args.mix]
        if min(args.envs, args.steps) < 1 or args.radius <= 0:
            raise ValueError("--envs and --steps must be >= 1 and --radius > 0")
        enable_compilation_cache()
        rows = measure(args.run_dir, mixes, args.envs, args.steps, args.radius)
        out = Path(args.out or args.run_dir)
        out.mkdir(parents=True, exist_ok=True)
        text = markdown(args.run_dir, rows, args.radius)
        (out / "encounters.md").write_text(text)
        (out / "encounters.json").write_text(json.dumps(rows, indent=2))
        print(text)
        return 0

    return cli_tools.run_cli("experiments.encounters", body)


if __name__ == "__main__":
    sys.exit(main())
