"""`python -m experiments.failures RUN_DIR [--env e2|e2-static] [--count 20]`: what a run's
greedy policy saw and did before its collisions, beside the privileged planner's view.

It replays the run's policy (one seed, `--seed`) on the tour of `--env` (default the
run's own evaluation scene, with the run's robot), from the run's evaluation key, for
`--episodes` tours, keeping every step's full state. For the first `--count` tours
that end in a collision it looks at the last `--steps` steps before it and writes, per
step: the nearest beam's range and angle, the nearest mover's distance and bearing
(and whether it stood inside the sensor fan within range), the network's Q-values, the
action taken, and the look-ahead planner's (`envs.lookahead`, horizon `--horizon`,
which knows the movers) best action and the set of first actions that still had a
collision-free continuation ("escapes"). `failures.md` holds those tables and a
summary of what the failures share; `failures.json` the same numbers; `--gifs`
also animates each failure's last steps with its range beams
(`experiments.replay.animate`).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from experiments import cli as cli_tools


def build_parser() -> argparse.ArgumentParser:
    p = cli_tools.Parser(
        prog="python -m experiments.failures", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("run_dir", help="a finished run's directory (config.json, checkpoints/)")
    p.add_argument("--env", default=None, help="tour scene (default: the run's evaluation env)")
    p.add_argument(
        "--seed", type=int, default=None, help="which of the run's seeds (default first)"
    )
    p.add_argument("--episodes", type=int, default=100, help="tours replayed (default 100)")
    p.add_argument("--count", type=int, default=20, help="collisions examined (default 20)")
    p.add_argument("--steps", type=int, default=8, help="steps before each collision (default 8)")
    p.add_argument("--horizon", type=int, default=3, help="the planner's look-ahead (default 3)")
    p.add_argument("--gifs", action="store_true", help="animate each failure's last steps")
    p.add_argument("--out", default=None, help="output directory (default RUN_DIR/failures)")
    return p


def rollout(env, act_fn, params, key, episodes: int, limit: int):
    """`(states [T+1] stacked, actions [T, N], q [T, N, A])` of the greedy policy over
    `limit` steps of `episodes` tours (the env's auto-reset is harmless: each tour is
    cut at its first end on the host)."""
    import jax

    reset = jax.vmap(env.reset)
    step = jax.vmap(env.step)

    def body(state, _):
        q, action = act_fn(params, state.obs)
        nxt = step(state, action)
        return nxt, (state, action, q, nxt.done, nxt.metrics["collision"])

    state0 = reset(jax.random.split(key, episodes))
    _, (states, actions, q, done, collision) = jax.jit(
        lambda s: jax.lax.scan(body, s, None, length=limit)
    )(state0)
    return states, actions, q, done, collision


def first_end(done, collision):
    """Per episode: the step index of its first end and whether it was a collision."""
    import numpy as np

    done = np.asarray(done) > 0  # [T, N]
    ended = done.any(axis=0)
    end = np.where(ended, done.argmax(axis=0), -1)
    coll = np.asarray(collision) > 0
    crashed = ended & coll[np.maximum(end, 0), np.arange(done.shape[1])]
    return end, crashed


def describe_step(env, state, q, action, scores, horizon: int) -> dict[str, Any]:
    """One step of a failure, JSON-ready (`state`: one env state; numpy leaves)."""
    import numpy as np

    from envs.lookahead import is_safe_score

    robot = env.config.robot
    pose = np.asarray(state.info["robot"].pose, float)
    ranges = np.asarray(state.obs[: robot.num_sensors], float) * robot.max_range
    beam = int(np.argmin(ranges))
    movers = np.asarray(state.info["movers"].pos, float)
    low, high = min(robot.sensor_angles), max(robot.sensor_angles)
    mover = None
    if movers.shape[0]:
        offset = movers - pose[None, :2]
        dist = np.linalg.norm(offset, axis=-1)
        k = int(np.argmin(dist))
        bearing = math.atan2(offset[k, 1], offset[k, 0]) - pose[2]
        bearing = (bearing + math.pi) % (2 * math.pi) - math.pi
        radius = float(env.config.layout.mover_radius)
        half = math.asin(min(1.0, radius / max(dist[k], 1e-9)))
        mover = {
            "surface_m": float(dist[k] - radius - robot.radius),
            "bearing_deg": math.degrees(bearing),
            "in_fan": bool(
                low - half <= bearing <= high + half and dist[k] - radius <= robot.max_range
            ),
        }
    safe = [int(a) for a in np.flatnonzero(is_safe_score(np.asarray(scores), horizon))]
    return {
        "nearest_beam_m": float(ranges[beam]),
        "nearest_beam_deg": math.degrees(robot.sensor_angles[beam]),
        "mover": mover,
        "q": [float(v) for v in np.asarray(q)],
        "action": int(action),
        "turn": int(np.sign(robot.omegas[int(action)])),
        "planner": int(np.argmax(np.asarray(scores))),
        "escapes": safe,
    }


def summarise(failures: list[dict]) -> dict[str, Any]:
    """What the failures share (shares over failures)."""
    count = len(failures)
    if not count:
        return {"failures": 0}

    def share(pred) -> float:
        return sum(1 for f in failures if pred(f)) / count

    def last(f, k):
        return f["steps"][-k:]

    return {
        "failures": count,
        "mover_nearest_at_crash": share(
            lambda f: (
                f["steps"][-1]["mover"] is not None
                and f["steps"][-1]["mover"]["surface_m"] < f["steps"][-1]["nearest_beam_m"] - 0.2
            )
        ),
        "mover_in_fan_last_3": share(
            lambda f: any(s["mover"] and s["mover"]["in_fan"] for s in last(f, 3))
        ),
        "turned_in_last_3": share(lambda f: any(s["action"] != 0 for s in last(f, 3))),
        "turned_toward_mover_last_3": share(
            lambda f: any(
                s["mover"]
                and s["mover"]["in_fan"]
                and s.get("turn", 0) != 0
                and s["turn"] == (1 if s["mover"]["bearing_deg"] > 0 else -1)
                for s in last(f, 3)
            )
        ),
        "escape_at_last_step": share(lambda f: bool(f["steps"][-1]["escapes"])),
        "escape_2_steps_before": share(
            lambda f: len(f["steps"]) >= 2 and bool(f["steps"][-2]["escapes"])
        ),
        "escape_3_steps_before": share(
            lambda f: len(f["steps"]) >= 3 and bool(f["steps"][-3]["escapes"])
        ),
        "took_unsafe_with_escape_last_3": share(
            lambda f: any(s["escapes"] and s["action"] not in s["escapes"] for s in last(f, 3))
        ),
        "planner_differs_last_3": share(
            lambda f: any(s["planner"] != s["action"] for s in last(f, 3))
        ),
    }


def markdown(title: str, summary: dict, failures: list[dict], action_names) -> str:
    lines = [f"# {title}", "", "| what the failures share | share |", "|---|---|"]
    lines += [
        f"| {k} | {v:.2f} |" if isinstance(v, float) else f"| {k} | {v} |"
        for k, v in summary.items()
        if k != "failures"
    ]
    lines += ["", f"{summary['failures']} failures examined.", ""]
    for f in failures:
        lines += [
            f"## episode {f['episode']}, leg {f['leg'] + 1}, collision at step {f['end'] + 1}",
            "",
            "| t | nearest beam m @ deg | nearest mover m @ deg (in fan) | Q-values | action "
            "| planner | escapes |",
            "|---|---|---|---|---|---|---|",
        ]
        for t, s in zip(f["times"], f["steps"], strict=True):
            m = s["mover"]
            mover = "" if m is None else (
                f"{m['surface_m']:.2f} @ {m['bearing_deg']:+.0f} ({'yes' if m['in_fan'] else 'no'})"
            )  # fmt: skip
            q = " ".join(f"{v:.1f}" for v in s["q"])
            escapes = ", ".join(action_names[a] for a in s["escapes"]) or "none"
            lines.append(
                f"| {t} | {s['nearest_beam_m']:.2f} @ {s['nearest_beam_deg']:+.0f} | {mover} | "
                f"{q} | {action_names[s['action']]} | {action_names[s['planner']]} | {escapes} |"
            )
        lines.append("")
    return "\n".join(lines)


def examine(args) -> tuple[Path, dict]:
    import jax
    import jax.numpy as jnp
    import numpy as np

    import envs
    from envs import lookahead
    from experiments import report
    from experiments.export import action_spec, load_agent, read_run, run_reward, run_seeds

    run_dir, config = read_run(args.run_dir)
    seeds = run_seeds(config)
    seed = seeds[0] if args.seed is None else args.seed
    if seed not in seeds:
        raise ValueError(f"--seed {seed} is not a seed of {run_dir} ({seeds})")
    if min(args.episodes, args.count, args.steps, args.horizon) < 1:
        raise ValueError("--episodes, --count, --steps and --horizon must be >= 1")
    name = args.env or config.get("eval_env") or config["env"]
    gamma = run_reward(config)
    env = envs.make(name, **gamma, **config.get("env_overrides", {}), task="tour")
    agent, params, _, _ = load_agent(run_dir, config, env)
    params = jax.tree_util.tree_map(lambda x: x[seeds.index(seed)], params)

    def act_fn(p, obs):
        q = agent.action_values(p, obs)
        return q, jnp.argmax(q, axis=-1).astype(jnp.int32)

    limit = report.episode_limit(env)
    key = jax.random.PRNGKey(10_000 + seed)  # the run's evaluation key of this seed
    states, actions, q, done, collision = rollout(env, act_fn, params, key, args.episodes, limit)
    end, crashed = first_end(done, collision)
    picked = [int(n) for n in np.flatnonzero(crashed)[: args.count]]
    planner = lookahead.make_lookahead(env, args.horizon)
    scores_fn = jax.jit(jax.vmap(planner.first_action_scores))
    failures = []
    for n in picked:
        times = list(range(max(0, end[n] - args.steps + 1), end[n] + 1))
        sub = jax.tree_util.tree_map(lambda x, n=n, times=times: x[np.asarray(times), n], states)
        scores = np.asarray(scores_fn(sub))
        steps = [
            describe_step(
                env,
                jax.tree_util.tree_map(lambda x, i=i: np.asarray(x[i]), sub),
                np.asarray(q[t, n]),
                int(actions[t, n]),
                scores[i],
                args.horizon,
            )
            for i, t in enumerate(times)
        ]
        leg = int(np.asarray(states.info["task"].leg[end[n], n]))
        failures.append({"episode": n, "leg": leg, "end": int(end[n]), "times": times,
                         "steps": steps, "poses": np.asarray(sub.info["robot"].pose).tolist(),
                         "movers": np.asarray(sub.info["movers"].pos).tolist()})  # fmt: skip
    summary = {
        "episodes": args.episodes,
        "collided": int(np.sum(crashed)),
        **summarise(failures),
    }
    out = Path(args.out) if args.out else run_dir / "failures"
    out.mkdir(parents=True, exist_ok=True)
    names = [a["name"] for a in action_spec(env.config.robot)]
    title = f"Failures of {run_dir} (seed {seed}) on {name}'s tour"
    (out / f"failures_{name}.md").write_text(markdown(title, summary, failures, names))
    (out / f"failures_{name}.json").write_text(
        json.dumps({"summary": summary, "failures": failures})
    )
    if args.gifs:
        from experiments.replay import animate, beam_ranges

        for f in failures:
            poses = np.asarray(f["poses"])
            animate(
                out / f"failure_{name}_ep{f['episode']}.gif",
                env,
                poses,
                title=f"{name} episode {f['episode']}: the last {len(poses)} steps",
                ranges=beam_ranges(env, poses),
                movers=np.asarray(f["movers"]),
            )
    return out, summary


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def body(_session) -> int:
        from nddqn_jax.runtime import enable_compilation_cache

        enable_compilation_cache()
        out, summary = examine(args)
        print(json.dumps(summary, indent=2))
        print(f"outputs: {out}")
        return 0

    return cli_tools.run_cli("experiments.failures", body)


if __name__ == "__main__":
    sys.exit(main())
