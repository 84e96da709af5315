"""`python -m experiments.oracle`: the privileged look-ahead planner's tour on E1/E2.

What is achievable with the paper's robot and actions when the movers' states and
their future are known (`envs.lookahead`): the planner tries every sequence of
`--horizon` actions with the env's own step at every decision. It writes eval.json
(the tour's success, per-leg success, collision rate and, on E2, the collision
classes of `experiments.report.classify_collisions`) and summary.md, over
`--episodes` tours whose mover starts come from the evaluation's fixed key
(`experiments.report.EVAL_KEY`), the same tours the learners' robustness sections use.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from experiments import cli


def _parser() -> argparse.ArgumentParser:
    p = cli.Parser(
        prog="python -m experiments.oracle",
        description=__doc__.split("\n\n")[0],
        formatter_class=cli.HelpFormatter,
    )
    p.add_argument(
        "--env", default="e2", choices=("e1", "e2", "e2-static", "e2-patrol"), help="scene"
    )
    p.add_argument("--episodes", type=int, default=100, help="tours to run")
    p.add_argument("--horizon", type=int, default=3, help="actions looked ahead (5^H sequences)")
    p.add_argument("--mode", default=None, choices=("kinematic", "dynamic"), help="MJX fidelity")
    p.add_argument("--out", default=None, help="output directory (default runs/oracle/<time>)")
    p.add_argument("--quick", action="store_true", help="a smoke run: 4 tours, horizon 1")
    return p


def run(session: cli.Session, args: argparse.Namespace) -> int:
    import jax
    import numpy as np

    from envs import lookahead
    from experiments import report
    from nddqn_jax.evaluate import make_evaluate

    episodes, horizon = (4, 1) if args.quick else (args.episodes, args.horizon)
    if episodes < 1 or horizon < 1:
        raise ValueError("--episodes and --horizon must be >= 1")
    overrides = {"task": "tour", **({} if args.mode is None else {"mode": args.mode})}
    env = session.envs.get((args.env, tuple(sorted(overrides.items()))))
    if env is None:
        import envs

        env = envs.make(args.env, **overrides)
    out = Path(args.out or f"runs/oracle/{time.strftime('%Y%m%d-%H%M%S')}")
    out.mkdir(parents=True, exist_ok=True)
    act = lookahead.make_lookahead(env, horizon)
    policy = lambda params, states: jax.vmap(act)(states)  # noqa: E731
    limit = env.config.robot.episode_step_limit + 1
    evaluate = jax.jit(make_evaluate(env, policy, episodes, limit, sees_state=True))
    start = time.time()
    results = jax.device_get(evaluate(None, jax.random.PRNGKey(report.EVAL_KEY)))
    wall = time.time() - start
    session.check("after the planner's tours")
    batched = jax.tree_util.tree_map(lambda x: None if x is None else np.asarray(x)[None], results)
    metrics = report.episode_metrics(results, None, report._action_duration(env))
    evaluation = {
        "env": args.env,
        "horizon": horizon,
        "episodes": episodes,
        "wall_s": wall,
        "metrics": metrics,
        "pooled": report.pooled(batched),
        **report._collision_section(env, batched),
    }
    (out / "eval.json").write_text(json.dumps(report._nan_to_none(evaluation), indent=2))
    pool = evaluation["pooled"]
    lines = [
        f"# Look-ahead planner (horizon {horizon}, privileged movers) on {args.env}",
        "",
        f"{episodes} tours in {wall:.0f} s. Tour success {pool['successes'] / episodes:.3f} "
        f"{report._wilson_text(pool['success_wilson95'])}; per-leg success "
        f"{pool['legs_reached'] / max(pool['legs_attempted'], 1):.3f} "
        f"{report._wilson_text(pool['per_leg_wilson95'])}; collision rate "
        f"{metrics['collision_rate']:.3f}.",
    ]
    classes = evaluation.get("collision_classes")
    if classes and classes["collisions"]:
        shares = ", ".join(
            f"{k.replace('_', ' ')} {classes['shares'][k]:.0%}" for k in report.COLLISION_CLASSES
        )
        lines.append(f"Collisions ({classes['collisions']}): {shares}.")
    text = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(text)
    print(text + f"outputs: {out}")
    return 0


def cli_main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    return cli.run_cli("python -m experiments.oracle", lambda session: run(session, args))


if __name__ == "__main__":
    raise SystemExit(cli_main())
