"""Env throughput: env-steps/s of `envs.make(--env)` under random actions, per batch size.

Each timed call is one jitted `lax.scan` of `--steps` steps of `vmap(env.step)` over N
envs (auto-reset on), with uniformly random actions drawn inside the scan, so the
number counts everything an agent's rollout pays for except the agent. With
`--devices D > 1` the env batch is sharded over D forced XLA host devices (XLA runs
one computation on about one core, so D devices use D cores); N must then be a multiple of D
(N = 1 runs on one device). "per CPU-s" is env-steps per CPU-second of this process,
a figure that other load on a shared machine disturbs less than wall-clock time.

For the MJX scenes (`--env e1|e2`) every `--mode` is measured, and in the same run
the same scene stepped by MuJoCo's C library (`experiments/bench/mjx_peer.py`:
`mujoco.rollout` on 2 threads plus `mj_multiRay` for dynamic mode; C collision and
ray calls for kinematic mode) as the peer, with the ratio ours / peer.

`--env e1,scene-random` measures several envs in one call, back to back at every
(mode, N), and prints each one's rate as a ratio to the first's (the generated layouts
against E1, say): a side-by-side figure that a drift of the machine's load touches
less than two separate calls.

The experiments' robot and mover options (`--rays 17 --train-movers 6`, say: E2's
training env; `experiments/robot_options.py`) change the env measured; the C peer and
the gymnasium adapter are then skipped (they build the scene's own robot).

A fleet (`--env e1,e1-fleet --num-robots 8`, say; `envs/mjx/fleet.py`) steps K robots
per env step, so every row also reports robot-steps/s (env-steps/s times the robots
per env, 1 for a single robot's env): beside E1's row, the cost of the extra robots.
The fleet has no C peer and no gymnasium adapter, so both are skipped for it.

Last, every env (and mode) is stepped through the gymnasium adapter (`envs.gym`), one
env at a time from a Python loop: the cost of a Gazebo-style loop with our env, and
the factor the batched, jitted rollout gains over it.
"""

from __future__ import annotations

import argparse
import time


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--env",
        default="grid30",
        help="registered env name (envs.list_envs()); a comma-separated list measures each "
        "in turn at every N and prints each one's rate over the first's",
    )
    parser.add_argument(
        "--num-envs",
        default="1,64,1024,16384",
        help="comma-separated batch sizes N (default: 1,64,1024,16384)",
    )
    parser.add_argument("--steps", type=int, default=200, help="env steps per timed call")
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per N")
    parser.add_argument(
        "--devices",
        type=int,
        default=0,
        help="force this many XLA host devices and shard envs over them (0: leave as is)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--mode",
        default="kinematic,dynamic",
        help="MJX scenes only: comma-separated fidelity modes (ignored by the grid maps)",
    )
    parser.add_argument(
        "--gym-steps",
        type=int,
        default=300,
        help="steps of the gymnasium adapter, one env in a Python loop (0: skip)",
    )
    parser.add_argument(
        "--no-peer",
        action="store_true",
        help="MJX scenes only: skip the MuJoCo C peer (experiments/bench/mjx_peer.py)",
    )
    parser.add_argument(
        "--num-robots",
        type=int,
        default=0,
        help="fleet envs only (e1-fleet): robots per env (0: the env's default)",
    )
    from experiments import robot_options

    robot_options.add_options(parser)


def is_fleet(env_name: str) -> bool:
    """Whether `env_name` is a fleet (its config has `num_robots`)."""
    import envs

    return hasattr(envs.default_config(env_name), "num_robots")


def env_overrides(args, env_name: str) -> dict:
    """The `envs.make` overrides of the robot and mover options in `args` (the
    training env's, `--train-movers` included); empty without any."""
    from experiments import robot_options

    return {
        **robot_options.env_overrides(args, env_name),
        **robot_options.train_overrides(args, env_name),
    }


def _rollout_fn(env, num_envs: int, num_steps: int, devices):
    import jax
    import jax.numpy as jnp

    step = jax.vmap(env.step)
    # A fleet takes one action per robot: [N, K].
    shape = (num_envs, *((env.num_robots,) if hasattr(env, "num_robots") else ()))

    def rollout(states, key):
        def body(carry, t):
            states = carry
            actions = jax.random.randint(
                jax.random.fold_in(key, t), shape, 0, env.action_size, dtype=jnp.int32
            )
            states = step(states, actions)
            # Reduce inside the scan: per-step outputs would grow with steps x envs.
            return states, jnp.sum(states.reward)

        states, rewards = jax.lax.scan(body, states, jnp.arange(num_steps, dtype=jnp.int32))
        return states, jnp.sum(rewards)

    if len(devices) > 1:
        from jax.sharding import Mesh, NamedSharding, PartitionSpec

        mesh = Mesh(devices, ("envs",))
        batch = NamedSharding(mesh, PartitionSpec("envs"))
        replicated = NamedSharding(mesh, PartitionSpec())

        def shard_states(states):
            return jax.tree.map(lambda x: jax.device_put(x, batch), states)

        jitted = jax.jit(rollout, out_shardings=(batch, replicated), donate_argnums=0)
        return jitted, shard_states
    return jax.jit(rollout, donate_argnums=0), lambda s: s


def gym_steps_per_second(name: str, mode: str | None, num_steps: int, seed: int = 0) -> float:
    """env-steps/s of `envs.gym.make(name)` stepped one env at a time from Python.

    This is what a Gazebo-style loop (one robot, one step per call) costs with our
    env: every step crosses from Python into a jitted single-env step and back.
    """
    import numpy as np

    from envs import gym as gym_adapter

    env = gym_adapter.make(name, **({"mode": mode} if mode else {}))
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    for _ in range(20):  # warm-up: compiles step and reset
        _, _, terminated, truncated, _ = env.step(int(rng.integers(env.action_space.n)))
        if terminated or truncated:
            env.reset()
    start = time.perf_counter()
    for _ in range(num_steps):
        _, _, terminated, truncated, _ = env.step(int(rng.integers(env.action_space.n)))
        if terminated or truncated:
            env.reset()
    return num_steps / (time.perf_counter() - start)


def _measure(env_name: str, mode, num_envs: int, args, all_devices) -> dict:
    """One row: env-steps/s of `env_name` (in `mode`) at N = `num_envs`, and its C peer."""
    import jax

    import envs
    from experiments.bench.timing import time_call

    overrides = env_overrides(args, env_name)
    fleet = is_fleet(env_name)
    num_robots = getattr(args, "num_robots", 0)
    sized = {"num_robots": num_robots} if fleet and num_robots else {}
    env = envs.make(env_name, **({"mode": mode} if mode else {}), **overrides, **sized)
    robots = env.num_robots if fleet else 1
    devices = all_devices if num_envs % len(all_devices) == 0 else all_devices[:1]
    rollout, shard = _rollout_fn(env, num_envs, args.steps, devices)
    keys = jax.random.split(jax.random.key(args.seed), num_envs)
    state_box = [shard(jax.jit(jax.vmap(env.reset))(keys))]
    key = jax.random.key(args.seed + 1)

    start = time.perf_counter()
    state_box[0], total = rollout(state_box[0], key)
    jax.block_until_ready(total)
    compile_s = time.perf_counter() - start

    def call(rollout=rollout, state_box=state_box, key=key):
        state_box[0], total = rollout(state_box[0], key)
        jax.block_until_ready(total)

    timing = time_call(call, warmup=1, repeats=args.repeats)
    # CPU seconds of this process for one call: on a shared machine, steps per
    # CPU-second says what the code costs independently of the other load.
    cpu_start = time.process_time()
    call()
    cpu_s = time.process_time() - cpu_start
    peer = None
    if not env_name.startswith("grid") and not args.no_peer and not overrides and not fleet:
        from experiments.bench.mjx_peer import peer_steps_per_second

        peer = peer_steps_per_second(env_name, mode, num_envs, num_steps=10, threads=2)
    return {
        "env": env_name,
        "mode": mode,
        "num_envs": num_envs,
        "peer": peer,
        "devices": len(devices),
        "steps_per_call": args.steps,
        "first_call_s": compile_s,
        "env_steps_per_s": num_envs * args.steps / timing["median_s"],
        "robots": robots,
        "robot_steps_per_s": robots * num_envs * args.steps / timing["median_s"],
        "cpu_s_per_call": cpu_s,
        "env_steps_per_cpu_s": num_envs * args.steps / cpu_s,
        "robot_steps_per_cpu_s": robots * num_envs * args.steps / cpu_s,
        **timing,
    }


def run(args) -> dict:
    """The rows of `--env` (module docstring). With `--env A,B,...` every (mode, N) is
    measured for each env in turn, back to back, and a table of each env's rate over the
    first's is printed; the result is then `{"envs": [one result per env], "ratios": ...}`."""
    from nddqn_jax.runtime import set_host_device_count

    if args.devices:
        set_host_device_count(args.devices)
    import jax

    from experiments.bench.timing import print_table

    names = [name.strip() for name in str(args.env).split(",") if name.strip()]
    if not names:
        raise ValueError("--env needs at least one env name")
    kinds = {name.startswith("grid") for name in names}
    if len(kinds) > 1:
        raise ValueError(f"--env {args.env}: compare grids with grids and scenes with scenes")
    sizes = [int(n) for n in str(args.num_envs).split(",") if n.strip()]
    is_scene = not names[0].startswith("grid")
    modes = [m for m in args.mode.split(",") if m] if is_scene else [None]
    all_devices = jax.devices()
    results: dict[str, list[dict]] = {name: [] for name in names}
    for mode, num_envs in [(m, n) for m in modes for n in sizes]:
        for name in names:  # interleaved, so that a change of load hits every env alike
            results[name].append(_measure(name, mode, num_envs, args, all_devices))
    out = [_report(name, results[name], modes, args) for name in names]
    if len(names) == 1:
        return out[0]
    ratios = []
    for k, base in enumerate(results[names[0]]):
        for name in names[1:]:
            row = results[name][k]
            ratios.append(
                {
                    "env": name,
                    "against": names[0],
                    "mode": base["mode"],
                    "num_envs": base["num_envs"],
                    "env_steps_per_s": row["env_steps_per_s"] / base["env_steps_per_s"],
                    "robot_steps_per_s": row["robot_steps_per_s"] / base["robot_steps_per_s"],
                    "env_steps_per_cpu_s": row["env_steps_per_cpu_s"] / base["env_steps_per_cpu_s"],
                    "robot_steps_per_cpu_s": (
                        row["robot_steps_per_cpu_s"] / base["robot_steps_per_cpu_s"]
                    ),
                }
            )
    print(f"ratio to {names[0]}, measured back to back in this call")
    print_table(
        [
            "env",
            "mode",
            "N",
            "env-steps/s ratio",
            "robot-steps/s ratio",
            "per CPU-s ratio",
            "robot-steps per CPU-s ratio",
        ],
        [
            [
                r["env"],
                r["mode"] or "-",
                r["num_envs"],
                r["env_steps_per_s"],
                r["robot_steps_per_s"],
                r["env_steps_per_cpu_s"],
                r["robot_steps_per_cpu_s"],
            ]
            for r in ratios
        ],
    )
    return {"envs": out, "ratios": ratios}


def _report(name: str, results: list[dict], modes, args) -> dict:
    """Print one env's table (and its gymnasium-adapter rows); its JSON result."""
    from experiments.bench.timing import print_table

    overrides = env_overrides(args, name)
    rows = []
    for r in results:
        peer_sps = r["peer"]["env_steps_per_s"] if r["peer"] else float("nan")
        rows.append(
            [
                r["mode"] or "-",
                r["num_envs"],
                r["devices"],
                r["steps_per_call"],
                r["median_s"],
                r["first_call_s"],
                r["env_steps_per_s"],
                r["robots"],
                r["robot_steps_per_s"],
                r["env_steps_per_cpu_s"],
                peer_sps,
                r["env_steps_per_s"] / peer_sps if r["peer"] else float("nan"),
            ]
        )
    gym_rows = []
    if args.gym_steps > 0 and not overrides and not is_fleet(name):
        for mode in modes:
            sps = gym_steps_per_second(name, mode, args.gym_steps, args.seed)
            best = max(r["env_steps_per_s"] for r in results if r["mode"] == mode)
            gym_rows.append(
                {"mode": mode, "env_steps_per_s": sps, "ours_best_over_gym": best / sps}
            )
    print(f"env: {name}" + (f" {overrides}" if overrides else ""))
    print_table(
        [
            "mode",
            "N",
            "devices",
            "steps/call",
            "median s",
            "first call s",
            "env-steps/s",
            "robots",
            "robot-steps/s",
            "per CPU-s",
            "C peer steps/s",
            "ours / peer",
        ],
        rows,
    )
    if gym_rows:
        print("gymnasium adapter, one env stepped from a Python loop (a Gazebo-style loop)")
        print_table(
            ["mode", "env-steps/s", "best batched / this"],
            [[r["mode"] or "-", r["env_steps_per_s"], r["ours_best_over_gym"]] for r in gym_rows],
        )
    for r in results:
        del r["env"]
    return {
        "env": name,
        "overrides": overrides,
        "results": results,
        "gym_adapter": gym_rows,
    }
