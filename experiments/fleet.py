"""`python -m experiments.fleet`: train one shared policy for every robot of a fleet, evaluate it.

Trains NDDQN (or `--algo`) on `e1-fleet` with `--robots K` robots per env: every robot
is a row of the learner (`nddqn_jax.fleet_rows`), `--num-envs` fleet envs give
`num_envs x K` rows, one set of parameters acts for all of them, and the step budget
(`--total-steps`) counts robot steps (transitions) per seed. Training drives E1's
training task (random goals for each robot); the evaluation drives every robot's tour
(`experiments.fleet_eval`: per robot success with 95 % Wilson intervals, robot–robot
and static collisions, the time until every tour is done, deadlocks). The robot is
E1's experiment robot (17 front rays), so that an E1 policy reads the same observation
layout per robot.

`--baseline RUN_DIR`: also evaluate the policy of a single-robot run (e.g. `python -m
experiments.e1`) on the same fleet episodes, each robot driven by it; its fleet is
built with the run's own robot and reward options (refused when its observation size
differs from that fleet's). `--baseline` with `--total-steps 0` evaluates the baseline
alone; with a fleet run's directory as `RUN_DIR` it evaluates that run's policy without
training it again.

`--shield`: also evaluate every policy under the sensor-only tracking safety layer
(`nddqn_jax.shield`, E2's setting: `nddqn_jax.shield.TRACKING`) on the same fleet
episodes, one more row each; `--shield-speed V` caps the hits' estimated speeds (default
0.4 m/s, E2's movers; a teammate robot drives at 0.8).

Writes `config.json`, the training logs and checkpoints (`nddqn_jax.train.run`),
`eval.json` and `summary.md` under `--out`, and the paths of the first fleet episodes
of one policy (the fleet-trained one, else the baseline; not the shielded rows):
`fleet_paths.npz` (`experiments.fleet_paths`) and their figure `fleet_paths.png`
(`experiments.fleet_figures`), which `python -m experiments.replay DIR` animates.
`--resume --out DIR` continues a stopped run from its newest checkpoint with the
options config.json recorded.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path
from typing import Any

from experiments import cli, fleet_paths

ENV = "e1-fleet"
ROBOTS = 4
NUM_ENVS = 4  # fleet envs: 16 rows with 4 robots, as E1's 16 envs
# Robot steps per seed: 7.5 times E1's 400 000 env steps. An estimate, not a timed run:
# the default learner (4 robots x 4 envs) measured 5 059 robot steps per CPU second, so
# on a free core 3 000 000 robot steps train in about 10 minutes, about 12 with
# compilation and the evaluations (docs/fleet.md, "The command").
TOTAL_STEPS = 3_000_000
EVAL_EPISODES = 50  # fleet episodes per seed
RAYS = 17  # E1's experiment robot (experiments.defaults.SCENE_ROBOT)
# --quick: a smoke run (the learner of `agent_options.agent_config(quick=True)`).
QUICK = {"total_steps": 2_048, "num_envs": 2, "eval_episodes": 4}


def parser() -> cli.Parser:
    from experiments.options import add_learner_options

    p = cli.Parser(
        prog="python -m experiments.fleet",
        description=__doc__.split("\n\n")[0],
        formatter_class=cli.HelpFormatter,
    )
    p.add_argument("--robots", type=int, default=ROBOTS, help="robots per fleet env (1..16)")
    p.add_argument("--algo", default="nddqn", help="nddqn, an ablation preset, dqn or ppo")
    p.add_argument("--total-steps", type=int, default=TOTAL_STEPS, help="robot steps per seed")
    p.add_argument("--num-envs", type=int, default=NUM_ENVS, help="fleet envs (rows: x robots)")
    p.add_argument("--seed", type=int, default=0, help="first seed")
    p.add_argument("--seeds", type=int, default=1, help="seeds trained together")
    p.add_argument("--eval-episodes", type=int, default=EVAL_EPISODES, help="fleet episodes")
    p.add_argument(
        "--deadlock-steps",
        type=int,
        default=30,
        help="steps without progress to the target that count as a deadlock",
    )
    p.add_argument(
        "--no-jitter",
        action="store_true",
        help="start every fleet episode from the tour's own starts (default: each robot's "
        "start moved up to 0.3 m and turned up to 0.5 rad)",
    )
    p.add_argument("--baseline", default=None, help="a single-robot run dir to evaluate too")
    p.add_argument(
        "--shield",
        action="store_true",
        help="also evaluate each policy under the tracking safety layer (docs/fleet.md)",
    )
    p.add_argument(
        "--shield-speed",
        type=float,
        default=None,
        metavar="V",
        help="with --shield: m/s cap on the hits' estimated speeds (default 0.4)",
    )
    p.add_argument("--out", default=None, help="output dir (default runs/fleet/<time>)")
    p.add_argument("--quick", action="store_true", help="a smoke run: tiny budget and eval")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out from its newest checkpoint, with its own options",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    # The DQN family's learner (E1's unless told: 2 updates of 64 per iteration, a
    # 50 000-transition replay); e.g. E2's scaled learner for the robots as movers.
    add_learner_options(p, {"updates_per_iteration": "default 2, E1's"})
    return p


def cli_main(argv: list[str] | None = None) -> int:
    p = parser()
    args = p.parse_args(argv)
    return cli.run_cli(p.prog, lambda session: run(session, args))


def _check(args) -> None:
    from envs.mjx.fleet_config import MAX_ROBOTS

    if not 1 <= args.robots <= MAX_ROBOTS:
        raise ValueError(f"--robots must be from 1 to {MAX_ROBOTS}, got {args.robots}")
    for name in ("num_envs", "seeds", "eval_episodes", "deadlock_steps"):
        if getattr(args, name) < 1:
            raise ValueError(f"{cli.option_name(name)} must be >= 1, got {getattr(args, name)}")
    if args.total_steps < 0 or (args.total_steps == 0 and args.baseline is None):
        raise ValueError(
            f"--total-steps must be >= 1 (0 only with --baseline), got {args.total_steps}"
        )
    if args.shield_speed is not None and not args.shield:
        raise ValueError("--shield-speed needs --shield")


def _shield_config(args):
    """The tracking layer's `ShieldConfig` of `--shield` (None without it)."""
    from experiments import fleet_eval

    if not args.shield:
        return None
    speed = args.shield_speed
    try:
        return fleet_eval.shield_config(speed)
    except ValueError as err:
        raise ValueError(f"--shield-speed: {err}") from None


# Options that --resume takes from the command line; every other one is the run's own
# (the evaluation's safety layer too is this command's, not the training's).
_RESUME_OWN = ("resume", "out", "no_progress", "shield", "shield_speed")


def _resumed_args(args):
    """With `--resume`: the options saved in `--out`'s config.json (its `cli` entry),
    with `_RESUME_OWN` from this command line; options the run predates take their
    defaults."""
    if not args.resume:
        return args
    if args.out is None:
        raise ValueError("--resume needs --out, the run directory to continue")
    path = Path(args.out) / "config.json"
    if not path.is_file():
        raise FileNotFoundError(f"--resume: {path} is missing (no fleet run there)")
    saved = json.loads(path.read_text()).get("cli")
    if saved is None:
        raise ValueError(f"--resume: {path} records no experiments.fleet options")
    own = {name: getattr(args, name) for name in _RESUME_OWN}
    defaults = vars(parser().parse_args([]))
    return argparse.Namespace(**{**defaults, **saved, **own})


def run(session: cli.Session, args) -> int:
    import jax
    import numpy as np

    from experiments import fleet_eval
    from experiments.eval_runs import EVAL_KEY, JITTER
    from nddqn_jax.runtime import enable_compilation_cache

    args = _resumed_args(args)
    _check(args)
    shield = _shield_config(args)
    enable_compilation_cache()
    sizes = {
        "total_steps": args.total_steps,
        "num_envs": args.num_envs,
        "eval_episodes": args.eval_episodes,
    }
    if args.quick:
        sizes.update(QUICK)
        if not args.total_steps:  # the baseline alone stays so
            sizes["total_steps"] = 0
    out = Path(args.out) if args.out else Path("runs/fleet") / time.strftime("%Y%m%d-%H%M%S")
    evaluation: dict[str, Any] = {
        "env": ENV,
        "robots": args.robots,
        "protocol": {
            "task": "tour",
            "fleet_episodes_per_seed": sizes["eval_episodes"],
            "deadlock_steps": args.deadlock_steps,
            "progress_m": fleet_eval.PROGRESS_M,
            "intervals": "95 % Wilson",
            "eval_key": EVAL_KEY,
            "start_jitter": None
            if args.no_jitter
            else {"radius_m": JITTER[0], "angle_rad": JITTER[1]},
        },
    }
    if shield is not None:
        evaluation["protocol"]["shield"] = shield.to_dict()
    policies = []  # (name, agent, params [S, ...], fleet env, seeds)
    session.check("before training (nothing trained yet)")
    if sizes["total_steps"]:
        policy, evaluation["training"] = _train(session, args, sizes, out)
        policies.append(policy)
        session.check(f"after training {args.algo}, before its evaluation (checkpoint kept)")
    if args.baseline is not None:
        policies.append(_baseline(session, args.baseline, args.robots))
    out.mkdir(parents=True, exist_ok=True)
    key = np.asarray(jax.random.PRNGKey(EVAL_KEY))  # the same fleet episodes for all
    title = f"# {args.robots} robots on {ENV}: each policy drives every robot"
    lines = [title, "", *fleet_eval.TABLE_HEADER]
    rows = []  # (name, policy_fn, params, env, seeds, shield)
    recorded = None  # the first plain row's recorded episodes (fleet_paths.npz)
    for name, agent, params, env, seeds in policies:
        rows.append((name, agent.greedy_action, params, env, seeds, None))
        if shield is not None:
            layer = fleet_eval.tracking_policy(agent.action_values, env, shield)
            rows.append((f"shielded {name}", layer, params, env, seeds, shield))
    for name, policy_fn, params, env, seeds, layer in rows:
        keep = 0 if recorded is not None or layer is not None else fleet_paths.RECORDED
        record, paths = _evaluate(
            policy_fn, params, env, seeds, sizes["eval_episodes"], args, key, keep
        )
        if paths is not None:
            recorded = (name, env, seeds, paths)
        if layer is not None:
            record = {"shield": layer.to_dict(), **record}
        evaluation.setdefault("policies", {})[name] = record
        for seed, summary in zip(record["seeds"], record["per_seed"], strict=True):
            lines.append(fleet_eval.table_row(_row_name(name, f"seed {seed}", summary), summary))
        if len(record["seeds"]) > 1:
            pooled = record["pooled"]
            lines.append(fleet_eval.table_row(_row_name(name, "seeds pooled", pooled), pooled))
        session.check("between the evaluations")
    lines += ["", _protocol_text(evaluation["protocol"])]
    if "training" in evaluation:
        lines += ["", _training_text(evaluation["training"])]
    lines.append("")
    (out / "eval.json").write_text(json.dumps(_nan_to_none(evaluation), indent=2))
    if recorded is not None:
        _write_paths(session, out, *recorded)
    text = "\n".join(lines)
    (out / "summary.md").write_text(text)
    print(text)
    print(f"outputs: {out}")
    return 0


def _train(session: cli.Session, args, sizes: dict[str, int], out: Path):
    """Train the shared policy in `out` (continuing its newest checkpoint with
    `--resume`): ((name, agent, params [S, ...], tour fleet env, seeds), training record)."""
    from experiments.robot_options import sensor_angles
    from nddqn_jax import checkpoint, train

    rows = sizes["num_envs"] * args.robots
    agent_config = fleet_agent_config(args, sizes["total_steps"], rows)
    reward = {"reward": "shaped", "shaping_gamma": agent_config.gamma}
    overrides = {"num_robots": args.robots, "sensor_angles": list(sensor_angles(RAYS))}
    train_env = _make(session, {**overrides, **reward, "task": "random-goals"})
    eval_env = _make(session, {**overrides, **reward, "task": "tour"})
    run_config = train.RunConfig(
        total_env_steps=sizes["total_steps"], num_seeds=args.seeds, seed=args.seed
    )
    out.mkdir(parents=True, exist_ok=True)
    config = {
        "experiment": "fleet",
        "env": ENV,
        "env_overrides": {**overrides, "reward": "shaped"},
        "train_env_overrides": {"task": "random-goals"},
        "eval_env_overrides": {"task": "tour"},
        "algo": args.algo,
        "reward": "shaped",
        "agent": agent_config.to_dict(),
        "run": dataclasses.asdict(run_config),
        "eval_episodes": sizes["eval_episodes"],
        "quick": args.quick,
        "fleet_envs": sizes["num_envs"],
        "cli": {k: v for k, v in vars(args).items() if k not in _RESUME_OWN},
    }
    (out / "config.json").write_text(json.dumps(config, indent=2))
    session.out = out  # a stop signal from here on names --resume --out
    resume = bool(args.resume) and checkpoint.latest(out / "checkpoints") is not None
    print(
        f"fleet: training {args.algo} on {ENV} with {args.robots} robots x "
        f"{sizes['num_envs']} envs = {rows} rows ({args.seeds} seed(s), budget "
        f"{sizes['total_steps']} robot steps/seed); outputs in {out}",
        flush=True,
    )
    agent = _make_agent(args.algo, agent_config, train_env)
    result = train.run(
        agent,
        run_config,
        out,
        resume=resume,
        progress=not args.no_progress,
        metadata={"algo": args.algo},
    )
    seeds = [args.seed + k for k in range(args.seeds)]
    name = f"shared {args.algo} (fleet-trained)"
    return (name, agent, result.state.params, eval_env, seeds), _training_record(result, rows)


def fleet_agent_config(args, total_steps: int, rows: int):
    """The learner of a fleet run: E1's for the DQN family (2 updates per iteration)
    under the learner options given, over `rows` = fleet envs x robots; PPO keeps its
    own and refuses them (ValueError)."""
    from experiments import agent_options
    from experiments.defaults import E1

    given = agent_options.learner_options(args)
    learner = given if args.algo == "ppo" else {**dict(E1.learner), **given}
    return agent_options.agent_config(E1, args.algo, total_steps, rows, args.quick, learner)


def _make(session: cli.Session, overrides: dict[str, Any]):
    import envs

    key = json.dumps(overrides, sort_keys=True, default=str)
    if key not in session.envs:
        session.envs[key] = envs.make(ENV, **overrides)
    return session.envs[key]


def _make_agent(algo: str, agent_config, env):
    from nddqn_jax.agents import dqn, ppo

    return (ppo if algo == "ppo" else dqn).make_train(agent_config, env)


def _training_record(result, rows: int) -> dict[str, Any]:
    """Robot steps trained, wall time and robot steps/s (the whole run, compilation
    included, and the last chunk's, which excludes it)."""
    history = result.history
    steps = int(max(r["env_steps"] for r in history)) if history else 0
    return {
        "rows": rows,
        "robot_steps": steps,
        "wall_s": float(result.wall_s),
        "robot_steps_per_s": steps / result.wall_s if result.wall_s > 0 else float("nan"),
        "last_chunk_robot_steps_per_s": (
            float(history[-1]["env_steps_per_s"]) if history else float("nan")
        ),
        "chunks": int(result.chunks),
    }


def _baseline(session: cli.Session, run_dir: str, robots: int):
    """(name, agent, params [S, ...], fleet env, seeds) of a single-robot run's policy
    on a fleet with the run's robot and reward options."""
    import jax

    from experiments import export
    from nddqn_jax import checkpoint, train

    run, config = export.read_run(run_dir)
    if str(config.get("env", "")).startswith("grid"):
        raise ValueError(f"--baseline: {run} trained on a grid map, not an MJX scene")
    path = checkpoint.latest(run / "checkpoints")
    if path is None:
        raise FileNotFoundError(f"--baseline: {run} has no checkpoint yet")
    inputs = export.run_robot(config).observation_size  # what the run's network takes
    overrides = {
        k: v
        for k, v in config.get("env_overrides", {}).items()
        if k not in ("mode", "num_robots", "task")
    }
    env = _make(
        session, {**overrides, **export.run_reward(config), "num_robots": robots, "task": "tour"}
    )
    if env.observation_size != inputs:
        raise ValueError(
            f"--baseline: the policy of {run} takes {inputs} observations, its fleet gives "
            f"{env.observation_size}"
        )
    algo, agent_config = export.run_agent_config(config)
    # One fleet env to build the network on; only the parameters are read, so a run
    # trained with the teacher (refused on a fleet) loads without it.
    fields = {"num_envs": robots}
    if getattr(agent_config, "teacher_weight", 0.0) > 0:
        fields["teacher_weight"] = 0.0
    agent_config = dataclasses.replace(agent_config, **fields)
    agent = _make_agent(algo, agent_config, env)
    seeds = export.run_seeds(config)
    like = jax.eval_shape(
        train.over_seeds(agent.init, len(seeds)), train.seed_keys(seeds[0], len(seeds))
    ).params
    params, _ = export.load_params(path, like)
    return f"baseline {algo} trained on {config['env']} ({run})", agent, params, env, seeds


def _row_name(name: str, which: str, summary: dict[str, Any]) -> str:
    """A table row's policy cell; a safety layer's row names its overridden steps."""
    share = summary.get("override_share")
    if share is None:
        return f"{name}, {which}"
    return f"{name}, {which} ({100 * share['share']:.1f} % of steps overridden)"


def _evaluate(policy_fn, params, env, seeds, episodes: int, args, key, record: int = 0):
    """Every seed's policy on the same fleet episodes: (per seed and pooled summaries,
    each seed's episodes with the poses of the first `record` of them, or None when
    `record` is 0). `policy_fn`: the greedy action, or a safety layer's `MemoryPolicy`."""
    import jax
    import numpy as np

    from experiments import fleet_eval
    from experiments.eval_runs import JITTER, episode_limit

    reset = None if args.no_jitter else fleet_eval.jittered_fleet_reset(env, *JITTER)
    evaluate = jax.jit(
        fleet_eval.make_fleet_evaluate(
            env,
            policy_fn,
            episodes,
            episode_limit(env) + 1,
            args.deadlock_steps,
            reset,
            record=min(record, episodes),
        )
    )
    num_seeds = jax.tree.leaves(params)[0].shape[0]
    per_seed = []
    for s in range(num_seeds):
        one = jax.tree.map(lambda x, s=s: x[s], params)
        episodes_of = evaluate(one, key)._asdict().items()
        per_seed.append({k: np.asarray(v) for k, v in episodes_of if v is not None})
    duration = env.config.robot.action_duration
    summaries = {
        "seeds": list(seeds),
        "per_seed": [fleet_eval.summarize(ep, duration) for ep in per_seed],
        "pooled": fleet_eval.summarize(fleet_eval.pooled(per_seed), duration),
    }
    return summaries, (per_seed if record else None)


def _write_paths(session: cli.Session, out: Path, name: str, env, seeds, episodes) -> None:
    """fleet_paths.npz and fleet_paths.png of one policy's recorded fleet episodes."""
    from experiments import fleet_figures

    # `_make` built every evaluated fleet and keyed it by its overrides.
    (overrides,) = [json.loads(k) for k, made in session.envs.items() if made is env]
    fleet_paths.write(out, episodes, list(seeds), name, ENV, overrides)
    fleet_figures.write_paths_figure(out / fleet_paths.FIGURE, env, fleet_paths.read(out))


def _protocol_text(protocol: dict[str, Any]) -> str:
    jitter = protocol["start_jitter"]
    starts = (
        "from the tour's own starts"
        if jitter is None
        else f"from starts moved up to {jitter['radius_m']} m and turned up to "
        f"{jitter['angle_rad']} rad"
    )
    return (
        f"Each fleet episode: every robot drives its own tour of E1's points once, {starts} "
        f"(greedy; {protocol['fleet_episodes_per_seed']} fleet episodes per seed, the same "
        f"for every policy); rates count robots' first episodes, with "
        f"{protocol['intervals']} intervals; a deadlock is {protocol['deadlock_steps']} "
        f"steps without getting {protocol['progress_m']} m closer to the current target; "
        f"the time to all tours is over the fleet episodes in which every robot completed "
        f"its tour (docs/fleet.md)." + _shield_text(protocol.get("shield"))
    )


def _shield_text(shield: dict[str, Any] | None) -> str:
    if shield is None:
        return ""
    return (
        f" A shielded row drives the same fleet episodes with the tracking safety layer "
        f"over that policy's network (depth {shield['depth']}, {shield['horizon']} s per "
        f"action, margin {shield['margin']} m, estimated speeds capped at "
        f"{shield['obstacle_speed']} m/s, allowance growing at {shield['track_spread']} "
        f"m/s); its overridden steps are counted over the robots' first episodes."
    )


def _training_text(training: dict[str, Any]) -> str:
    return (
        f"Training: {training['robot_steps']} robot steps per seed over {training['rows']} "
        f"rows in {training['wall_s']:.0f} s, {training['robot_steps_per_s']:.0f} robot "
        f"steps/s with compilation, {training['last_chunk_robot_steps_per_s']:.0f} in the "
        f"last chunk."
    )


def _nan_to_none(tree):
    from experiments.eval_metrics import _nan_to_none as convert

    return convert(tree)


if __name__ == "__main__":
    raise SystemExit(cli_main())
