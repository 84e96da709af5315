"""End-to-end training throughput: env-steps/s and gradient updates/s of `train_chunk`.

Runs the experiments' default agent (acting + n-step + replay + learning, one jitted
`vmap(train_chunk)`) on `--env`, for each host device count in `--devices` and each
seed count in `--seeds`. The device count of XLA's CPU platform is fixed when JAX
starts, so every device count runs in its own subprocess (same script, `--worker`).
Compile time (first call, with the persistent cache as configured) is reported
separately from the timed chunks, which start from the state after a warm-up chunk
that already trains (the replay buffer is past `learning_starts`).
`--updates-per-iteration N` sets the learner (default: the experiments' 4; E1 and grid30
train with 2), `--batch-size B` its batch. `--teacher-weights 0,1` times the learner
without and with the privileged teacher (`nddqn_jax.teacher`; `--teacher-envs`,
`--teacher-horizon`) side by side in one worker: the teacher's label cost.
`--train-shields off,labels,act` times the learner without the training safety layer,
with its labels only (`--train-shield-weight 1`) and acting through it with the penalty
and labels (`--train-shield --train-shield-penalty -10 --train-shield-weight 1`;
`nddqn_jax.shield_training`) the same way: the layer's cost in training.
`--learning-rate-ends none,5e-5` times a constant Adam rate against one annealed to
5e-5 (`DQNConfig.learning_rate_end`) the same way: the anneal's cost. The
experiments' robot and mover options (`--rays 17 --train-movers 6`: E2's training env)
change the env.

`--peers sb3,tianshou` instead compares our NDDQN with the PyTorch peers, in
throughput or wall-clock to the success threshold (`experiments.bench.train_peers`,
which documents the `--peer-*` options).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import time

from experiments.bench.timing import print_table


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--env", default="e1", help="registered env name")
    parser.add_argument("--devices", default="1,2", help="host device counts, comma-separated")
    parser.add_argument("--seeds", default="1,10", help="seed counts, comma-separated")
    parser.add_argument("--num-envs", type=int, default=16, help="envs per seed")
    parser.add_argument("--chunks", type=int, default=3, help="timed chunks per setting")
    parser.add_argument("--iterations", type=int, default=100, help="iterations per chunk")
    parser.add_argument(
        "--seed-map",
        default="auto",
        help="how several seeds share a device, comma-separated: auto (the library's "
        "choice), loop (lax.map), vmap; each gives its own rows (nddqn_jax.train.over_seeds)",
    )
    parser.add_argument("--worker", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument(
        "--peers",
        default=None,
        help="compare with these PyTorch peers instead of the device sweep: sb3,tianshou "
        '(needs pip install -e ".[peers]")',
    )
    parser.add_argument(
        "--peer-mode",
        default="throughput",
        choices=("throughput", "threshold", "both"),
        help="what --peers measures: one-update-per-step throughput, wall-clock to the "
        "success threshold, or both",
    )
    parser.add_argument(
        "--peer-envs", default="grid30,e1", help="envs of the --peers comparison, comma-separated"
    )
    parser.add_argument(
        "--peer-steps", type=int, default=1000, help="env steps per timed throughput segment"
    )
    parser.add_argument("--peer-repeats", type=int, default=3, help="timed throughput segments")
    parser.add_argument(
        "--peer-time-cap",
        type=float,
        default=600.0,
        help="seconds of training per side in --peer-mode threshold",
    )
    parser.add_argument(
        "--torch-threads",
        default="2",
        help="torch.set_num_threads of the peers, comma-separated: each value is a throughput "
        "row; threshold runs use the first",
    )
    parser.add_argument(
        "--threshold-seeds", type=int, default=1, help="seeds (repetitions) per side, threshold"
    )
    parser.add_argument(
        "--updates-per-iteration",
        type=int,
        default=None,
        help="our updates per iteration of num_envs env steps (default: the experiments' 4 in "
        "the device sweep; in --peer-mode threshold the experiment's own learner, "
        "experiments.defaults), and so the peers' update-to-data ratio",
    )
    parser.add_argument("--batch-size", type=int, default=None, help="replay batch per update")
    parser.add_argument(
        "--teacher-weights",
        default="0",
        help="comma-separated teacher weights, each its own rows (0: no teacher)",
    )
    parser.add_argument(
        "--learning-rate-ends",
        default="none",
        help="comma-separated end rates of Adam's linear anneal, each its own rows "
        "(none: a constant rate)",
    )
    parser.add_argument(
        "--train-shields",
        default="off",
        help="comma-separated training safety layer modes, each its own rows: off, labels "
        "(its margin-loss labels), act (acting through it, penalty -10 and labels)",
    )
    parser.add_argument(
        "--train-shield-envs",
        type=int,
        default=16,
        help="envs the training safety layer runs on per iteration (at most --num-envs)",
    )
    parser.add_argument("--teacher-envs", type=int, default=4, help="envs labelled per iteration")
    parser.add_argument("--teacher-horizon", type=int, default=2, help="teacher's look-ahead")
    from experiments import robot_options

    robot_options.add_options(parser)
    parser.add_argument(
        "--peer-jobs",
        type=int,
        default=1,
        help="threshold: peer runs at once, each in its own process pinned to its own core "
        "(at most the cores this process may use); ours always runs alone first",
    )


def _worker(args) -> dict:

    import envs
    from experiments.bench.env import env_overrides
    from experiments.common import ExperimentDefaults, agent_config
    from nddqn_jax.agents import dqn

    env = envs.make(args.env, **env_overrides(args, args.env))
    defaults = ExperimentDefaults(name="bench", env=args.env, total_steps=1_000_000)
    base = agent_config(defaults, "nddqn", 1_000_000, args.num_envs)
    fields = dict(iterations_per_chunk=args.iterations, learning_starts=256)
    if args.updates_per_iteration is not None:
        fields["updates_per_iteration"] = args.updates_per_iteration
    if args.batch_size is not None:
        fields["batch_size"] = args.batch_size
    teacher = dict(teacher_envs=args.teacher_envs, teacher_horizon=args.teacher_horizon)
    results = []
    shields = train_shields(args.train_shields)
    for weight in [float(w) for w in str(args.teacher_weights).split(",") if w.strip()]:
        for end in learning_rate_ends(args.learning_rate_ends):
            for mode in shields:
                config = dataclasses.replace(
                    base, **fields, **teacher, teacher_weight=weight, learning_rate_end=end,
                    **SHIELD_MODES[mode],
                    shield_envs=min(args.train_shield_envs, args.num_envs),
                )  # fmt: skip
                rows = _time_agent(args, config, dqn.make_train(config, env))
                envs = config.shield_envs if mode != "off" else 0
                results += [{**row, "train_shield": mode, "shield_envs": envs} for row in rows]
    return {"rows": results}


# `--train-shields`: each mode's `DQNConfig.shield_*` fields.
SHIELD_MODES = {
    "off": {},
    "labels": {"shield_weight": 1.0},
    "act": {"shield_act": True, "shield_penalty": -10.0, "shield_weight": 1.0},
}


def train_shields(text: str) -> list[str]:
    """`--train-shields`: the modes named (ValueError in one line for another)."""
    modes = [part.strip() for part in str(text).split(",") if part.strip()]
    bad = [m for m in modes if m not in SHIELD_MODES]
    if bad or not modes:
        raise ValueError(
            f"--train-shields: {bad or text!r}; give some of {', '.join(SHIELD_MODES)}"
        )
    return modes


def learning_rate_ends(text: str) -> list[float | None]:
    """`--learning-rate-ends`: `none` -> None (a constant rate), numbers as floats;
    ValueError in one line for anything else."""
    out: list[float | None] = []
    for part in filter(None, (piece.strip() for piece in str(text).split(","))):
        if part.lower() == "none":
            out.append(None)
            continue
        try:
            out.append(float(part))
        except ValueError:
            raise ValueError(
                f"--learning-rate-ends: {part!r} is neither none nor a number"
            ) from None
    if not out:
        raise ValueError("--learning-rate-ends: give at least one value")
    return out


def _time_agent(args, config, agent) -> list[dict]:
    """The rows of one agent: each (seed count, seed map) of `args`, timed."""
    import jax

    from nddqn_jax import train

    results = []
    maps = [m.strip() for m in args.seed_map.split(",") if m.strip()]
    for m in maps:
        if m != "auto" and m not in train.SEED_MAPS:
            raise ValueError(f"--seed-map: {m!r} is not auto, loop or vmap")
    settings = [(int(s), m) for s in args.seeds.split(",") for m in maps]
    for num_seeds, seed_map in settings:
        how = None if seed_map == "auto" else seed_map
        keys = train.seed_keys(0, num_seeds)
        init = jax.jit(train.over_seeds(agent.init, num_seeds))
        state_shape = jax.eval_shape(train.over_seeds(agent.init, num_seeds), keys)
        shardings = train._shardings(state_shape, num_seeds)
        chunk = train.jit_over_seeds(agent.train_chunk, num_seeds, shardings, how=how)
        state = init(keys)
        if shardings is not None:
            state = jax.device_put(state, shardings)
        start = time.perf_counter()
        state, metrics, _ = chunk(state)
        jax.block_until_ready(metrics)
        compile_s = time.perf_counter() - start
        times = []
        for _ in range(args.chunks):
            start = time.perf_counter()
            state, metrics, _ = chunk(state)
            jax.block_until_ready(metrics)
            times.append(time.perf_counter() - start)
        times.sort()
        median = times[len(times) // 2]
        env_steps = num_seeds * config.num_envs * config.iterations_per_chunk
        updates = num_seeds * config.updates_per_iteration * config.iterations_per_chunk
        results.append(
            {
                "devices": jax.device_count(),
                "seeds": num_seeds,
                "seed_map": seed_map,
                "num_envs": config.num_envs,
                "updates_per_iteration": config.updates_per_iteration,
                "teacher_weight": config.teacher_weight,
                "learning_rate_end": config.learning_rate_end,
                "first_call_s": compile_s,
                "median_chunk_s": median,
                "spread_s": times[-1] - times[0],
                "env_steps_per_s": env_steps / median,
                "updates_per_s": updates / median,
            }
        )
    return results


def run(args) -> dict:
    if args.peers is not None:
        from experiments.bench.train_peers import run_peers

        return run_peers(args)
    if args.worker:
        result = _worker(args)
        print("RESULT " + json.dumps(result))
        return result
    rows = []
    for devices in [int(d) for d in args.devices.split(",")]:
        env = dict(os.environ)
        flags = [f for f in env.get("XLA_FLAGS", "").split() if "device_count" not in f]
        env["XLA_FLAGS"] = " ".join([*flags, f"--xla_force_host_platform_device_count={devices}"])
        cmd = [
            sys.executable, "-m", "experiments.bench", "train", "--worker", "1",
            "--env", args.env, "--seeds", args.seeds, "--num-envs", str(args.num_envs),
            "--chunks", str(args.chunks), "--iterations", str(args.iterations),
            "--seed-map", args.seed_map,
        ]  # fmt: skip
        if args.updates_per_iteration is not None:
            cmd += ["--updates-per-iteration", str(args.updates_per_iteration)]
        cmd += _passed_on(args)
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
        lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
        if proc.returncode != 0 or not lines:
            raise RuntimeError(f"bench worker ({devices} devices) failed:\n{proc.stderr[-2000:]}")
        rows.extend(json.loads(lines[-1][len("RESULT ") :])["rows"])
    from experiments.bench.env import env_overrides

    overrides = env_overrides(args, args.env)
    print(
        f"train_chunk on {args.env}{f' {overrides}' if overrides else ''}: NDDQN, paper "
        f"network, {args.iterations} iterations/chunk"
    )
    print_table(
        ["devices", "seeds", "seed map", "envs/seed", "updates/iter", "teacher", "lr end",
         "train shield", "first call s", "chunk s", "env-steps/s", "updates/s"],
        [
            [r["devices"], r["seeds"], r["seed_map"], r["num_envs"], r["updates_per_iteration"],
             r["teacher_weight"], r.get("learning_rate_end") or "constant",
             f"{r.get('train_shield', 'off')} ({r.get('shield_envs', 0)} envs)",
             r["first_call_s"],
             r["median_chunk_s"], r["env_steps_per_s"], r["updates_per_s"]]
            for r in rows
        ],
    )  # fmt: skip
    return {"env": args.env, "overrides": overrides, "rows": rows}


def _passed_on(args) -> list[str]:
    """The worker's copy of the batch, teacher and robot options given to this process."""
    from experiments import cli, robot_options

    out = ["--teacher-weights", str(args.teacher_weights), "--teacher-envs",
           str(args.teacher_envs), "--teacher-horizon", str(args.teacher_horizon),
           "--learning-rate-ends", str(args.learning_rate_ends),
           "--train-shields", str(args.train_shields),
           "--train-shield-envs", str(args.train_shield_envs)]  # fmt: skip
    if args.batch_size is not None:
        out += ["--batch-size", str(args.batch_size)]
    for name in robot_options.OPTIONS:
        value = getattr(args, name, None)
        if value is None:
            continue
        flag = cli.option_name(name)
        if isinstance(value, bool):
            out.append(flag if value else flag.replace("--", "--no-", 1))
        else:
            out += [flag, str(value)]
    return out
