"""Scaling: env-steps/s against the number of envs and host devices; compile time.

Three measurements, each device count and each cache state in its own subprocess
(XLA's CPU device count is fixed when JAX starts, and a cold compile needs a process
that has never compiled the function):

- *env*: `vmap(env.step)` under random actions in one jitted scan (the rollout of
  `experiments.bench env`), for every N in `--num-envs` and every device count in
  `--devices`, the env batch sharded over the devices (N not divisible: one device).
- *train*: NDDQN's whole `train_chunk` (acting, n-step, replay, `--updates` gradient
  updates per iteration of N env steps), one seed, for every N, on one device: the
  seed axis is the unit of parallelism (`nddqn_jax.train`), so one seed does not
  use a second device.
- *compile*: the first call of the jitted training chunk on `--env` with the
  experiments' default agent, with an empty persistent cache (cold) and again in a
  fresh process that finds the cache filled by the first (warm). The cache lives in a
  temporary directory, so the user's cache is neither used nor changed.

`--plot PATH` writes the env-steps/s curves as a PNG.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

from experiments.bench.timing import print_table, summarize, time_call

DEFAULT_SIZES = "1,4,16,64,256,1024,4096,16384"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--env", default="grid30", help="registered env name")
    parser.add_argument("--num-envs", default=DEFAULT_SIZES, help="comma-separated env counts N")
    parser.add_argument("--devices", default="1,2", help="host device counts for the env rows")
    parser.add_argument("--steps", type=int, default=100, help="env steps per timed env call")
    parser.add_argument(
        "--train-num-envs",
        default="1,16,256,4096",
        help="comma-separated env counts for the train rows (empty: skip them)",
    )
    parser.add_argument("--iterations", type=int, default=50, help="iterations per train chunk")
    parser.add_argument("--updates", type=int, default=4, help="gradient updates per iteration")
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per setting")
    parser.add_argument(
        "--compile-env", default="e1", help="env of the compile-time rows (empty: skip them)"
    )
    parser.add_argument("--plot", default=None, help="write the scaling plot to this PNG")
    parser.add_argument("--worker", default="", help=argparse.SUPPRESS)


def _sizes(text: str) -> list[int]:
    sizes = [int(n) for n in str(text).split(",") if n.strip()]
    if any(n < 1 for n in sizes):
        raise ValueError(f"env counts must be >= 1, got {text!r}")
    return sizes


def env_row(env, num_envs: int, steps: int, repeats: int) -> dict:
    """One env row: `vmap(env.step)` over `num_envs` envs for `steps` random-action steps
    in one jitted scan (sharded over every device when N divides by their count),
    timed `repeats` times after one warm-up call; `first_call_s` includes compilation."""
    import jax

    from experiments.bench.env import _rollout_fn

    devices = jax.devices() if num_envs % jax.device_count() == 0 else jax.devices()[:1]
    rollout, shard = _rollout_fn(env, num_envs, steps, devices)
    keys = jax.random.split(jax.random.key(0), num_envs)
    box = [shard(jax.jit(jax.vmap(env.reset))(keys))]
    key = jax.random.key(1)

    def call(rollout=rollout, box=box, key=key):
        box[0], total = rollout(box[0], key)
        jax.block_until_ready(total)

    start = time.perf_counter()
    call()
    first_call_s = time.perf_counter() - start
    timing = time_call(call, warmup=0, repeats=repeats)
    return {
        "kind": "env",
        "num_envs": num_envs,
        "host_devices": jax.device_count(),
        "devices": len(devices),  # used: N not divisible by the count runs on one
        "first_call_s": first_call_s,
        "env_steps_per_s": num_envs * steps / timing["median_s"],
        **timing,
    }


def _env_rows(args) -> list[dict]:
    import envs

    env = envs.make(args.env)
    return [env_row(env, n, args.steps, args.repeats) for n in _sizes(args.num_envs)]


def _train_agent(env_name: str, num_envs: int, iterations: int, updates: int):
    import envs
    from experiments.common import ExperimentDefaults, agent_config
    from nddqn_jax.agents import dqn

    defaults = ExperimentDefaults(name="bench", env=env_name, total_steps=1_000_000)
    base = agent_config(defaults, "nddqn", 1_000_000, num_envs)
    config = dataclasses.replace(
        base,
        iterations_per_chunk=iterations,
        updates_per_iteration=updates,
        learning_starts=min(256, base.capacity),
        capacity=max(base.capacity, num_envs),
    )
    return dqn.make_train(config, envs.make(env_name))


def train_row(env_name: str, num_envs: int, iterations: int, updates: int, repeats: int) -> dict:
    """One train row: NDDQN's jitted `train_chunk` (one seed, `num_envs` envs,
    `iterations` iterations of `updates` gradient updates), timed `repeats` times from
    a state whose replay buffer is already past `learning_starts`."""
    import jax

    from nddqn_jax import train

    agent = _train_agent(env_name, num_envs, iterations, updates)
    chunk = jax.jit(agent.train_chunk, donate_argnums=0)
    state = jax.jit(agent.init)(train.seed_keys(0, 1)[0])
    # Warm-up: compile, then enough chunks to fill the buffer past learning_starts
    # (so that every timed chunk does its full share of gradient updates).
    steps_per_chunk = num_envs * iterations
    start = time.perf_counter()
    for _ in range(2 + -(-agent.config.learning_starts // steps_per_chunk)):
        state, metrics, _ = chunk(state)
    jax.block_until_ready(metrics)
    warmup_s = time.perf_counter() - start
    samples, updates_done = [], []
    for _ in range(repeats):
        done_before = int(metrics.num_updates)
        start = time.perf_counter()
        state, metrics, _ = chunk(state)
        jax.block_until_ready(metrics)
        samples.append(time.perf_counter() - start)
        updates_done.append(int(metrics.num_updates) - done_before)
    timing = summarize(samples)
    return {
        "kind": "train",
        "num_envs": num_envs,
        "devices": 1,
        "updates_per_iteration": updates,
        "warmup_s": warmup_s,
        "env_steps_per_s": steps_per_chunk / timing["median_s"],
        # Counted from the chunk metrics, not assumed from the config.
        "updates_per_s": statistics.median(updates_done) / timing["median_s"],
        **timing,
    }


def _train_rows(args) -> list[dict]:
    return [
        train_row(args.env, n, args.iterations, args.updates, args.repeats)
        for n in _sizes(args.train_num_envs)
    ]


def _compile_row(args) -> list[dict]:
    """First-call seconds of the experiments' jitted, vmapped training chunk."""
    from nddqn_jax.runtime import enable_compilation_cache

    cache = enable_compilation_cache()  # NDDQN_JAX_CACHE_DIR, set by the parent
    import jax

    import envs
    from experiments.common import ExperimentDefaults, agent_config
    from nddqn_jax import train
    from nddqn_jax.agents import dqn

    start = time.perf_counter()
    env = envs.make(args.compile_env)
    defaults = ExperimentDefaults(name="bench", env=args.compile_env, total_steps=400_000)
    agent = dqn.make_train(agent_config(defaults, "nddqn", 400_000, 16), env)
    keys = train.seed_keys(0, 1)
    state = jax.jit(train.over_seeds(agent.init, 1))(keys)
    jax.block_until_ready(state)
    setup_s = time.perf_counter() - start
    chunk = jax.jit(train.over_seeds(agent.train_chunk, 1))
    start = time.perf_counter()
    lowered = chunk.lower(state)  # tracing the Python code and lowering to XLA
    trace_s = time.perf_counter() - start
    start = time.perf_counter()
    compiled = lowered.compile()  # XLA compilation, or a persistent-cache hit
    compile_s = time.perf_counter() - start
    start = time.perf_counter()
    state, metrics, _ = compiled(state)
    jax.block_until_ready(metrics)
    chunk_s = time.perf_counter() - start
    return [
        {
            "kind": "compile",
            "env": args.compile_env,
            "cache_dir": str(cache),
            "setup_s": setup_s,
            "trace_s": trace_s,
            "compile_s": compile_s,
            "time_to_first_chunk_s": trace_s + compile_s,
            "chunk_s": chunk_s,
        }
    ]


WORKERS = {"env": _env_rows, "train": _train_rows, "compile": _compile_row}


def _subprocess(args, worker: str, devices: int, extra_env: dict[str, str] | None = None):
    env = dict(os.environ)
    flags = [f for f in env.get("XLA_FLAGS", "").split() if "device_count" not in f]
    env["XLA_FLAGS"] = " ".join([*flags, f"--xla_force_host_platform_device_count={devices}"])
    env.update(extra_env or {})
    cmd = [
        sys.executable, "-m", "experiments.bench", "scale", "--worker", worker,
        "--env", args.env, "--num-envs", args.num_envs, "--steps", str(args.steps),
        "--train-num-envs", args.train_num_envs, "--iterations", str(args.iterations),
        "--updates", str(args.updates), "--repeats", str(args.repeats),
        "--compile-env", args.compile_env,
    ]  # fmt: skip
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"scale worker {worker!r} failed:\n{proc.stderr[-2000:]}")
    return json.loads(lines[-1][len("RESULT ") :])


def plot(rows: list[dict], env_name: str, path: str) -> None:
    """env-steps/s against N (log-log): one line per device count, plus training."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    series = {}
    for r in rows:
        if r["kind"] == "env":
            host = r.get("host_devices", r["devices"])
            series.setdefault(f"env step, {host} host device(s)", []).append(r)
        elif r["kind"] == "train":
            label = f"NDDQN training, {r['updates_per_iteration']} updates / iteration"
            series.setdefault(label, []).append(r)
    for label, points in series.items():
        points = sorted(points, key=lambda r: r["num_envs"])
        xs = [p["num_envs"] for p in points]
        ax.plot(xs, [p["env_steps_per_s"] for p in points], marker="o", label=label)
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("parallel envs N")
    ax.set_ylabel("env-steps/s")
    ax.set_title(f"{env_name}: throughput against batch size")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    print(f"wrote {path}")


def run(args) -> dict:
    if args.worker:
        rows = WORKERS[args.worker](args)
        print("RESULT " + json.dumps(rows))
        return {"rows": rows}
    rows = []
    for devices in _sizes(args.devices):
        rows.extend(_subprocess(args, "env", devices))
    if args.train_num_envs:
        rows.extend(_subprocess(args, "train", 1))
    compile_rows = []
    if args.compile_env:
        with tempfile.TemporaryDirectory() as cache:
            for state in ("cold", "warm"):
                (row,) = _subprocess(args, "compile", 1, {"NDDQN_JAX_CACHE_DIR": cache})
                compile_rows.append({**row, "cache": state})
    print(f"scale on {args.env}: env-steps/s per N (median of {args.repeats} calls)")
    print_table(
        ["kind", "N", "devices", "median s", "env-steps/s", "updates/s"],
        [
            [r["kind"], r["num_envs"], r["devices"], r["median_s"], r["env_steps_per_s"],
             r.get("updates_per_s", float("nan"))]
            for r in rows
        ],
    )  # fmt: skip
    if compile_rows:
        print(f"compile time of the jitted training chunk on {args.compile_env} (1 seed, 16 envs)")
        print_table(
            ["cache", "trace + lower s", "XLA compile s", "total s", "one chunk s"],
            [[r["cache"], r["trace_s"], r["compile_s"], r["time_to_first_chunk_s"], r["chunk_s"]]
             for r in compile_rows],
        )  # fmt: skip
    if args.plot:
        plot(rows, args.env, args.plot)
    return {"env": args.env, "rows": rows, "compile": compile_rows}
