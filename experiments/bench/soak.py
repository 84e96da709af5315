"""Soak test: a long NDDQN run on grid30 that watches memory and throughput per chunk.

Trains `--total-steps` env steps (default 10^7) through `nddqn_jax.train.run`, the
same host loop the experiments use (logs, checkpoints every 20 chunks), with many
envs per seed and few updates per iteration so that the budget is mostly env steps.
After every chunk it records the resident set size (RSS, MiB, from
`/proc/self/statm`; peak RSS from `getrusage` where `/proc` is missing) and the
chunk's end-to-end throughput (env steps / wall time between chunk callbacks,
logging and checkpoints included).

At the end it compares the chunks after `--warmup-chunks` (compilation, the
replay buffer filling up):

- memory growth: median RSS of the last `--window` chunks minus that of the first
  `--window`, and the slope of a least-squares line through all of them (MiB per
  chunk). Passes when both the growth and slope × chunks stay within
  `--memory-tolerance-mib` (allocator noise; a leak grows without bound).
- throughput drift: median env-steps/s of the last `--window` chunks against the
  first `--window`, in %. Passes when the slowdown is at most `--max-slowdown-pct`
  (a faster end is not a failure; background load on a shared machine moves it).
  The same drift of env steps per second of this process's CPU time is reported
  beside it (``throughput_cpu``) as a diagnostic less moved by other processes.

Run: `python -m experiments.bench soak [--total-steps 10000000] [--json soak.json]`.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import resource
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from experiments.bench.timing import print_table


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--env", default="grid30", help="registered env name")
    parser.add_argument(
        "--total-steps", type=int, default=10_000_000, help="env steps per seed, in total"
    )
    parser.add_argument("--num-envs", type=int, default=1024, help="envs per seed")
    parser.add_argument(
        "--seeds", type=int, default=1, help="seeds trained together in one compiled call"
    )
    parser.add_argument("--iterations", type=int, default=50, help="iterations per chunk")
    parser.add_argument(
        "--updates-per-iteration", type=int, default=1, help="gradient updates per iteration"
    )
    parser.add_argument(
        "--hidden-sizes", default="256,256,128", help="Q-network widths (default: the paper's)"
    )
    parser.add_argument(
        "--warmup-chunks", type=int, default=3, help="chunks left out of the comparison"
    )
    parser.add_argument("--window", type=int, default=10, help="chunks in the first/last medians")
    parser.add_argument(
        "--memory-tolerance-mib", type=float, default=32.0, help="allowed RSS growth, MiB"
    )
    parser.add_argument(
        "--max-slowdown-pct", type=float, default=10.0, help="allowed throughput drop, %%"
    )
    parser.add_argument("--out", default=None, help="run directory (default: a temporary one)")


def rss_mib() -> float:
    """Current resident set size of this process in MiB (peak RSS without `/proc`)."""
    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
        return pages * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return peak / 2**20 if sys.platform == "darwin" else peak / 2**10


def peak_rss_mib() -> float:
    """Peak resident set size of this process in MiB."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 2**10


def analyze(
    rss: list[float],
    steps_per_s: list[float],
    *,
    warmup_chunks: int = 3,
    window: int = 10,
    memory_tolerance_mib: float = 32.0,
    max_slowdown_pct: float = 10.0,
) -> dict[str, Any]:
    """Memory growth and throughput drift of per-chunk series (module docstring).

    Args:
      rss: ``[C]`` MiB per chunk; steps_per_s: ``[C]`` env-steps/s per chunk.
      warmup_chunks: leading chunks dropped (at most all but two are dropped).
      window: chunks in the first and last medians (at most a third of those kept).
    Returns:
      a dict with ``memory`` and ``throughput`` results, each with ``pass``.
    """
    if len(rss) != len(steps_per_s):
        raise ValueError(f"rss and steps_per_s differ in length: {len(rss)} vs {len(steps_per_s)}")
    if len(rss) < 2:
        raise ValueError(f"need at least 2 chunks to compare, got {len(rss)}")
    skip = min(max(warmup_chunks, 0), len(rss) - 2)
    kept_rss = np.asarray(rss[skip:], dtype=np.float64)
    kept_sps = np.asarray(steps_per_s[skip:], dtype=np.float64)
    count = len(kept_rss)
    k = max(1, min(window, count // 3 if count >= 3 else 1))
    first_rss, last_rss = float(np.median(kept_rss[:k])), float(np.median(kept_rss[-k:]))
    slope = float(np.polyfit(np.arange(count), kept_rss, 1)[0])
    half = kept_rss[count // 2 :]
    late_slope = float(np.polyfit(np.arange(len(half)), half, 1)[0]) if len(half) >= 2 else 0.0
    growth = last_rss - first_rss
    fitted = slope * (count - 1)
    return {
        "chunks_compared": count,
        "warmup_chunks": skip,
        "window": k,
        "memory": {
            "first_mib": first_rss,
            "last_mib": last_rss,
            "growth_mib": growth,
            "slope_mib_per_chunk": slope,
            "late_slope_mib_per_chunk": late_slope,  # second half only: a leak keeps it up
            "fitted_growth_mib": fitted,
            "tolerance_mib": memory_tolerance_mib,
            "pass": bool(growth <= memory_tolerance_mib and fitted <= memory_tolerance_mib),
        },
        "throughput": drift(kept_sps, k, max_slowdown_pct),
    }


def drift(steps_per_s, window: int, max_slowdown_pct: float = 10.0) -> dict[str, Any]:
    """Median of the last ``window`` values against the first ``window``, in %."""
    values = np.asarray(steps_per_s, dtype=np.float64)
    first, last = float(np.median(values[:window])), float(np.median(values[-window:]))
    change = 100.0 * (last - first) / first
    return {
        "first_steps_per_s": first,
        "last_steps_per_s": last,
        "drift_pct": change,
        "max_slowdown_pct": max_slowdown_pct,
        "pass": bool(change >= -max_slowdown_pct),
    }


def _agent(args):
    import envs
    from experiments.common import ExperimentDefaults, agent_config
    from nddqn_jax.agents import dqn

    env = envs.make(args.env)
    defaults = ExperimentDefaults(name="soak", env=args.env, total_steps=args.total_steps)
    base = agent_config(defaults, "nddqn", args.total_steps, args.num_envs)
    config = dataclasses.replace(
        base,
        iterations_per_chunk=args.iterations,
        updates_per_iteration=args.updates_per_iteration,
        capacity=max(base.capacity, 2 * args.num_envs),
        hidden_sizes=tuple(int(w) for w in args.hidden_sizes.split(",")),
    )
    return dqn.make_train(config, env), config


def run(args) -> dict:
    from nddqn_jax import train

    for name in ("total_steps", "num_envs", "seeds", "iterations", "window"):
        if getattr(args, name) < 1:
            raise SystemExit(f"error: --{name.replace('_', '-')} must be >= 1")
    agent, config = _agent(args)
    run_config = train.RunConfig(
        total_env_steps=args.total_steps, num_seeds=args.seeds, stop_at_threshold=False
    )
    chunks: list[dict[str, Any]] = []
    tick = [time.perf_counter(), time.process_time()]

    def on_chunk(chunk: int, rows: list[dict[str, Any]]) -> None:
        now, cpu = time.perf_counter(), time.process_time()
        steps = config.steps_per_chunk * args.seeds
        chunks.append(
            {
                "chunk": chunk,
                "rss_mib": rss_mib(),
                "env_steps_per_s": steps / max(now - tick[0], 1e-9),
                "env_steps_per_cpu_s": steps / max(cpu - tick[1], 1e-9),
                "train_steps_per_s": float(rows[0]["env_steps_per_s"]) * args.seeds,
                "mean_return": float(np.mean([r["mean_return"] for r in rows])),
            }
        )
        tick[:] = [now, cpu]

    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="nddqn-soak-") as tmp:
        out = Path(args.out) if args.out else Path(tmp)
        tick[:] = [time.perf_counter(), time.process_time()]
        result = train.run(agent, run_config, out, progress=False, on_chunk=on_chunk)
    wall_s = time.perf_counter() - start
    summary = analyze(
        [c["rss_mib"] for c in chunks],
        [c["env_steps_per_s"] for c in chunks],
        warmup_chunks=args.warmup_chunks,
        window=args.window,
        memory_tolerance_mib=args.memory_tolerance_mib,
        max_slowdown_pct=args.max_slowdown_pct,
    )
    # Steps per second of this process's CPU time: less moved by other processes'
    # load than wall-clock throughput; reported beside it, not judged.
    cpu_series = [c["env_steps_per_cpu_s"] for c in chunks][summary["warmup_chunks"] :]
    summary["throughput_cpu"] = drift(cpu_series, summary["window"], args.max_slowdown_pct)
    print(
        f"soak on {args.env}: {result.chunks} chunks of {config.steps_per_chunk} env steps "
        f"({args.seeds} seed(s) x {config.num_envs} envs, {config.updates_per_iteration} "
        f"update(s)/iteration, network {config.hidden_sizes}), {wall_s:.0f} s"
    )
    step = max(1, len(chunks) // 20)
    shown = chunks[::step] + ([chunks[-1]] if (len(chunks) - 1) % step else [])
    print_table(
        ["chunk", "RSS MiB", "env-steps/s", "train env-steps/s", "env-steps/CPU-s",
         "mean return"],
        [
            [c["chunk"], c["rss_mib"], c["env_steps_per_s"], c["train_steps_per_s"],
             c["env_steps_per_cpu_s"], c["mean_return"]]
            for c in shown
        ],
    )  # fmt: skip
    memory, speed = summary["memory"], summary["throughput"]
    print(
        f"memory: {memory['first_mib']:.1f} -> {memory['last_mib']:.1f} MiB "
        f"(growth {memory['growth_mib']:+.1f} MiB, slope {memory['slope_mib_per_chunk']:+.3f} "
        f"MiB/chunk, second half {memory['late_slope_mib_per_chunk']:+.3f}): "
        f"{'pass' if memory['pass'] else 'FAIL'}"
    )
    print(
        f"throughput: {speed['first_steps_per_s']:.0f} -> {speed['last_steps_per_s']:.0f} "
        f"env-steps/s (drift {speed['drift_pct']:+.1f} %): {'pass' if speed['pass'] else 'FAIL'}"
    )
    cpu = summary["throughput_cpu"]
    print(
        f"per CPU-second (diagnostic): {cpu['first_steps_per_s']:.0f} -> "
        f"{cpu['last_steps_per_s']:.0f} env-steps/CPU-s (drift {cpu['drift_pct']:+.1f} %)"
    )
    return {
        "env": args.env,
        "total_steps": args.total_steps,
        "seeds": args.seeds,
        "num_envs": config.num_envs,
        "iterations_per_chunk": config.iterations_per_chunk,
        "updates_per_iteration": config.updates_per_iteration,
        "hidden_sizes": list(config.hidden_sizes),
        "steps_per_chunk": config.steps_per_chunk,
        "chunks": result.chunks,
        "wall_s": wall_s,
        "peak_rss_mib": peak_rss_mib(),
        "per_chunk": chunks,
        **summary,
        "pass": bool(memory["pass"] and speed["pass"]),
    }
