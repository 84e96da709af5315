"""`bench train --peers`: our NDDQN beside the PyTorch peers, throughput and time to threshold.

`--peers sb3,tianshou` (needs `pip install -e ".[peers]"`) compares our NDDQN
with the PyTorch peers of `experiments/bench/peers.py` on each env of `--peer-envs`,
in this one process and side by side (the options are `experiments.bench.train`'s;
its `run` hands `--peers` runs to `run_peers` here):

- `--peer-mode throughput`: env-steps/s and updates/s at one gradient update per env
  step on one env (ours: `num_envs=1`, `updates_per_iteration=1`, one seed, chunks of
  `--peer-steps` iterations; peers: `train_freq=1`, `gradient_steps=1`), median and
  min-max over `--peer-repeats` timed segments after a warm-up past `learning_starts`.
- `--peer-mode threshold`: wall-clock until the moving success rate over the last 100
  training episodes reaches the experiment's threshold (`experiments.defaults`; grid:
  0.75, E1: 0.6), each side capped at `--peer-time-cap` seconds. Ours: the experiment's
  agent config with the experiment's own learner, as its command line trains it
  (`experiments.agent_options.agent_config` with `ExperimentDefaults.learner`: 16 envs, 2
  updates per iteration on E1 and grid30, 4 on grid10 and grid20;
  `--updates-per-iteration N` sets N instead), `nddqn_jax.train.run`; peers: the same
  hyperparameters on one env with the same update-to-data ratio (one update every
  num_envs / updates per iteration env steps: 8 at 2 updates, 4 at 4) and the same
  env-step budget (the experiment's `total_steps`), so a side can stop on its budget
  before the cap. A side that does not reach the threshold is reported as such, at
  the wall-clock it ran for, and the ratio as a lower bound.
- `--peer-mode both`: the two in turn.

`--peer-jobs N` (threshold runs only) runs the peers' (peer, seed) runs N at a time,
each in a fresh process pinned to a CPU core of its own (`os.sched_setaffinity`), after
our side has run alone on the whole machine. A peer with one torch thread is a
single-threaded Python loop, so on a machine with N idle cores this costs it little and
divides the peers' wall-clock by up to N; the result records each run's core and
`peer_jobs`, and the time it cost a peer is measured in BENCHMARKS.md.

`--torch-threads 1,2` gives one throughput row per peer and thread count (the
threshold runs use the first); on an oversubscribed machine torch's OpenMP threads
spin-wait, and 2 threads can be much slower than 1.
"""

from __future__ import annotations

import dataclasses
import os
import time

from experiments.bench.timing import print_table


def _experiment_defaults(env_name: str):
    """The `ExperimentDefaults` our experiments train `env_name` with; only the envs that
    have an experiment of their own (the peers compare against its settings)."""
    from experiments.defaults import GRID_BUDGETS as BUDGETS
    from experiments.defaults import experiment_defaults

    grid_size = env_name[4:] if env_name.startswith("grid") else ""
    if env_name in ("e1", "e2") or (grid_size.isdigit() and int(grid_size) in BUDGETS):
        return experiment_defaults(env_name)
    raise ValueError(f"--peer-envs: no experiment defaults for {env_name!r} (grid10/20/30, e1, e2)")


def _check_peer_args(args) -> tuple[tuple[str, ...], list[str]]:
    from experiments.bench import peers

    if args.updates_per_iteration is not None and args.updates_per_iteration < 1:
        raise SystemExit(
            f"error: --updates-per-iteration must be >= 1, got {args.updates_per_iteration}"
        )
    try:
        names = peers.parse_peers(args.peers)
        peers.require(names)
    except (ValueError, peers.PeersMissing) as err:
        raise SystemExit(f"error: {err}") from None
    env_names = [e.strip() for e in args.peer_envs.split(",") if e.strip()]
    for name, value in (("--peer-steps", args.peer_steps), ("--peer-repeats", args.peer_repeats),
                        ("--threshold-seeds", args.threshold_seeds)):  # fmt: skip
        if value < 1:
            raise SystemExit(f"error: {name} must be >= 1, got {value}")
    cores = len(os.sched_getaffinity(0))
    if not 1 <= args.peer_jobs <= cores:
        raise SystemExit(
            f"error: --peer-jobs must be between 1 and the {cores} core(s) this process may "
            f"use, got {args.peer_jobs}"
        )
    if not args.peer_time_cap > 0:
        raise SystemExit(f"error: --peer-time-cap must be > 0, got {args.peer_time_cap}")
    try:
        for env_name in env_names:
            _experiment_defaults(env_name)
    except ValueError as err:
        raise SystemExit(f"error: {err}") from None
    if not env_names:
        raise SystemExit("error: --peer-envs must name at least one env")
    return names, env_names


def _our_config(env_name: str, learner: dict | None = None, **fields):
    """Our experiment's NDDQN config for `env_name` with the learner options `learner`
    (`agent_config`'s), then `fields` replaced."""
    from experiments.common import agent_config

    defaults = _experiment_defaults(env_name)
    base = agent_config(defaults, "nddqn", defaults.total_steps, defaults.num_envs, learner=learner)
    return dataclasses.replace(base, **fields), defaults


def _threshold_config(env_name: str, updates_per_iteration: int | None):
    """The config the threshold runs time: the experiment's own learner
    (`ExperimentDefaults.learner`, as its command line applies it), then
    `updates_per_iteration` unless None."""
    learner = dict(_experiment_defaults(env_name).learner)
    if updates_per_iteration is not None:
        learner["updates_per_iteration"] = updates_per_iteration
    return _our_config(env_name, learner=learner)


def peer_train_freq(config) -> int:
    """The peers' env steps per gradient update: ours' update-to-data ratio
    (`updates_per_iteration` updates per `num_envs` env steps) on one env."""
    return max(1, round(config.num_envs / config.updates_per_iteration))


def _ours_throughput(env_name: str, steps: int, repeats: int) -> dict:
    """Our env-steps/s and updates/s at one env, one update per env step, one seed."""
    import jax

    import envs
    from experiments.bench import peers
    from nddqn_jax import train
    from nddqn_jax.agents import dqn

    config, defaults = _our_config(
        env_name, num_envs=1, updates_per_iteration=1, iterations_per_chunk=steps
    )
    env = envs.make(env_name, **dict(defaults.train_env_overrides))
    agent = dqn.make_train(config, env)
    chunk = jax.jit(train.over_seeds(agent.train_chunk, 1))
    state = jax.jit(train.over_seeds(agent.init, 1))(train.seed_keys(0, 1))
    start = time.perf_counter()
    state, metrics, _ = chunk(state)
    jax.block_until_ready(metrics)
    first_call_s = time.perf_counter() - start
    # Warm-up: every timed iteration must already train (buffer past learning_starts).
    for _ in range(config.learning_starts // steps):
        state, metrics, _ = chunk(state)
        jax.block_until_ready(metrics)
    seconds = []
    for _ in range(repeats):
        start = time.perf_counter()
        state, metrics, _ = chunk(state)
        jax.block_until_ready(metrics)
        seconds.append(time.perf_counter() - start)
    return peers.summarise(seconds, steps, [steps * config.updates_per_iteration] * repeats) | {
        "peer": "ours",
        "env": env_name,
        "steps_per_repeat": steps,
        "first_call_s": first_call_s,
        "train_freq": 1,
        "gradient_steps": config.updates_per_iteration,
    }


def _peer_throughput(name: str, env_name: str, steps: int, repeats: int, threads: int) -> dict:
    from experiments.bench import peers

    config, defaults = _our_config(env_name, num_envs=1, updates_per_iteration=1)
    settings = peers.settings_from_config(
        config, train_freq=1, gradient_steps=1, torch_threads=threads
    )
    return peers.throughput(
        name, env_name, settings, steps=steps, repeats=repeats,
        env_overrides=dict(defaults.train_env_overrides),
    ) | {"torch_threads": threads}  # fmt: skip


class _TimeCap(Exception):
    """Raised from `train.run`'s `on_chunk` when our side passed the time cap."""


def _ours_threshold(
    env_name: str, seed: int, time_cap_s: float, updates_per_iteration: int | None = None
) -> dict:
    """Our wall-clock to the experiment's threshold (experiment defaults, stop there)."""
    import tempfile

    import envs
    from nddqn_jax import train
    from nddqn_jax.agents import dqn

    config, defaults = _threshold_config(env_name, updates_per_iteration)
    env = envs.make(env_name, **dict(defaults.train_env_overrides))
    agent = dqn.make_train(config, env)
    run_config = train.RunConfig(
        total_env_steps=defaults.total_steps,
        seed=seed,
        success_threshold=defaults.threshold,
        stop_at_threshold=True,
        checkpoint_every=10**6,
    )
    rows: list[dict] = []

    def on_chunk(_chunk: int, chunk_rows: list[dict]) -> None:
        rows.extend(dict(r) for r in chunk_rows)
        if chunk_rows[-1]["wall_s"] >= time_cap_s:
            raise _TimeCap

    capped = False
    with tempfile.TemporaryDirectory(prefix="bench-peers-") as out:
        try:
            train.run(agent, run_config, out, progress=False, on_chunk=on_chunk)
        except _TimeCap:
            capped = True
    reached = train.converged_at(rows, seed, defaults.threshold)
    last = rows[-1]
    return {
        "peer": "ours",
        "env": env_name,
        "seed": seed,
        "threshold": defaults.threshold,
        "time_cap_s": time_cap_s,
        "reached": (
            None
            if reached is None
            else {
                "env_steps": reached["env_steps"],
                "episodes": reached["total_episodes"],
                "wall_s": reached["wall_s"],
            }
        ),  # fmt: skip
        "stopped_by": "threshold" if reached else ("cap" if capped else "budget"),
        "env_steps": last["env_steps"],
        "num_updates": last["num_updates"],
        "episodes": last["total_episodes"],
        "final_moving_success": last["moving_success"],
        "wall_s": last["wall_s"],
        "num_envs": config.num_envs,
        "updates_per_iteration": config.updates_per_iteration,
    }


def _peer_threshold(
    name: str, env_name: str, seed: int, time_cap_s: float, threads: int,
    updates_per_iteration: int | None = None,
) -> dict:  # fmt: skip
    from experiments.bench import peers

    config, defaults = _threshold_config(env_name, updates_per_iteration)
    settings = peers.settings_from_config(
        config, train_freq=peer_train_freq(config), gradient_steps=1, torch_threads=threads
    )
    return peers.time_to_threshold(
        name, env_name, settings, threshold=defaults.threshold, time_cap_s=time_cap_s,
        budget=defaults.total_steps, seed=seed, env_overrides=dict(defaults.train_env_overrides),
    ) | {"num_envs": 1, "torch_threads": threads}  # fmt: skip


def _pinned_call(core: int | None, fn, kwargs: dict) -> dict:
    if core is not None:
        os.sched_setaffinity(0, {core})
    return fn(**kwargs) | {"core": core}


def run_pinned(calls: list[tuple], jobs: int) -> list[dict]:
    """`fn(**kwargs) | {"core": c}` for each `(fn, kwargs)` of `calls`, in their order.

    `jobs == 1`: one after the other in this process (`core` None). Otherwise at most
    `jobs` at once, each in a fresh spawned process (nothing imported before it is
    pinned, so JAX's and torch's thread pools see one core) pinned to a core no other
    running call has; `fn` must be importable (module level).
    """
    if jobs == 1:
        return [_pinned_call(None, fn, kwargs) for fn, kwargs in calls]
    import concurrent.futures as cf
    import multiprocessing

    free = sorted(os.sched_getaffinity(0))
    if jobs > len(free):
        raise ValueError(f"{jobs} jobs but only {len(free)} core(s) to pin them to")
    free = free[:jobs]
    queue = list(enumerate(calls))
    results: list = [None] * len(calls)
    pending: dict = {}
    context = multiprocessing.get_context("spawn")
    with cf.ProcessPoolExecutor(jobs, mp_context=context, max_tasks_per_child=1) as pool:
        while queue or pending:
            while queue and free:
                index, (fn, kwargs) = queue.pop(0)
                core = free.pop(0)
                pending[pool.submit(_pinned_call, core, fn, kwargs)] = (index, core)
            done, _ = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
            for future in done:
                index, core = pending.pop(future)
                results[index] = future.result()
                free.append(core)
    return results


def _median(values: list[float]) -> float:
    import statistics

    return statistics.median(values)


def _threshold_summary(runs: list[dict]) -> dict:
    """Median (and min-max) wall-clock to threshold over seeds.

    A seed that did not reach the threshold counts at the wall-clock it ran for
    (`wall_s`): its time to the threshold is longer than that, whether the cap or the
    env-step budget stopped it. (Counting it at the cap would overstate the bound for a
    run that its budget stopped early.) `unreached_stopped_by` lists why the unreached
    seeds stopped.
    """
    times = [r["reached"]["wall_s"] if r["reached"] else None for r in runs]
    reached = [t for t in times if t is not None]
    return {
        "reached": f"{len(reached)}/{len(runs)}",
        "all_reached": len(reached) == len(runs),
        "median_wall_s": _median(
            [t if t is not None else r["wall_s"] for t, r in zip(times, runs, strict=True)]
        ),  # fmt: skip
        "unreached_stopped_by": sorted({r["stopped_by"] for r in runs if not r["reached"]}),
        "min_wall_s": min(reached) if reached else None,
        "max_wall_s": max(reached) if reached else None,
        "median_env_steps": _median(
            [r["reached"]["env_steps"] if r["reached"] else r["env_steps"] for r in runs]
        ),
    }


def run_peers(args) -> dict:
    names, env_names = _check_peer_args(args)
    try:
        thread_counts = [int(t) for t in args.torch_threads.split(",") if t.strip()]
    except ValueError:
        thread_counts = []
    if not thread_counts or min(thread_counts) < 1:
        raise SystemExit(f"error: --torch-threads must be ints >= 1, got {args.torch_threads!r}")
    modes = ("throughput", "threshold") if args.peer_mode == "both" else (args.peer_mode,)
    result: dict = {"peers": list(names), "modes": list(modes), "envs": env_names}
    if "throughput" in modes:
        rows = []
        for env_name in env_names:
            ours = _ours_throughput(env_name, args.peer_steps, args.peer_repeats)
            rows.append(ours)
            for name in names:
                for threads in thread_counts:
                    peer = _peer_throughput(
                        name, env_name, args.peer_steps, args.peer_repeats, threads
                    )
                    peer["ours_over_peer_updates"] = ours["updates_per_s"] / peer["updates_per_s"]
                    peer["ours_over_peer_env_steps"] = (
                        ours["env_steps_per_s"] / peer["env_steps_per_s"]
                    )
                    rows.append(peer)
        result["throughput"] = rows
        _print_throughput(rows, args)
    if "threshold" in modes:
        rows = []
        for env_name in env_names:
            updates = args.updates_per_iteration
            sides = {"ours": [_ours_threshold(env_name, s, args.peer_time_cap, updates)
                              for s in range(args.threshold_seeds)]}  # fmt: skip
            calls = [(_peer_threshold, {"name": name, "env_name": env_name, "seed": s,
                                        "time_cap_s": args.peer_time_cap,
                                        "threads": thread_counts[0],
                                        "updates_per_iteration": updates})
                     for name in names for s in range(args.threshold_seeds)]  # fmt: skip
            peer_runs = iter(run_pinned(calls, args.peer_jobs))
            for name in names:
                sides[name] = [next(peer_runs) for _ in range(args.threshold_seeds)]
            ours = _threshold_summary(sides["ours"])
            for side, runs in sides.items():
                row = {"env": env_name, "agent": side, **_threshold_summary(runs), "runs": runs}
                if side != "ours":
                    row.update(_threshold_ratio(ours, row))
                rows.append(row)
        result["threshold"] = rows
        result["peer_jobs"] = args.peer_jobs
        _print_threshold(rows, args)
    return result


def _threshold_ratio(ours: dict, peer: dict) -> dict:
    """peer time / our time, with how far it can be trusted."""
    ratio = peer["median_wall_s"] / ours["median_wall_s"]
    if not ours["all_reached"]:
        kind = "undefined (ours did not reach the threshold)"
        ratio = None
    elif not peer["all_reached"]:
        why = " and ".join(
            {"cap": "the time cap", "budget": "its env-step budget"}.get(w, w)
            for w in peer["unreached_stopped_by"]
        )
        kind = f"lower bound (peer did not reach the threshold before {why} stopped it)"
    else:
        kind = "measured"
    return {"peer_over_ours_wall": ratio, "ratio_kind": kind}


def _fmt_range(row: dict, key: str) -> str:
    return f"{row[key]:.4g} [{row[key + '_min']:.4g}-{row[key + '_max']:.4g}]"


def _print_throughput(rows: list[dict], args) -> None:
    print(
        f"one update per env step, 1 env, 1 seed: median [min-max] of {args.peer_repeats} "
        f"segments of {args.peer_steps} env steps"
    )
    print_table(
        ["env", "agent", "torch threads", "env-steps/s", "updates/s", "ours / agent (updates/s)"],
        [
            [r["env"], r["peer"], r.get("torch_threads", "-"), _fmt_range(r, "env_steps_per_s"),
             _fmt_range(r, "updates_per_s"), r.get("ours_over_peer_updates", 1.0)]
            for r in rows
        ],
    )  # fmt: skip


def _print_threshold(rows: list[dict], args) -> None:
    print(
        f"wall-clock to the training success threshold (moving rate over 100 episodes), "
        f"cap {args.peer_time_cap:g} s per side, {args.threshold_seeds} seed(s), "
        + (
            "peers one at a time"
            if args.peer_jobs == 1
            else f"peers {args.peer_jobs} at a time, one core each"
        )  # fmt: skip
    )

    def time_cell(row):
        if row["all_reached"]:
            return f"{row['median_wall_s']:.4g}"
        why = ", ".join(row["unreached_stopped_by"])
        return f">= {row['median_wall_s']:.4g} (reached {row['reached']}; stopped by {why})"

    def ratio_cell(row):
        if row["agent"] == "ours":
            return "1"
        if row["peer_over_ours_wall"] is None:
            return "n/a (ours not reached)"
        prefix = ">= " if row["ratio_kind"].startswith("lower") else ""
        return f"{prefix}{row['peer_over_ours_wall']:.3g}"

    print_table(
        ["env", "agent", "threshold", "reached", "wall s to threshold", "env steps",
         "agent / ours (wall)"],
        [
            [r["env"], r["agent"], r["runs"][0]["threshold"], r["reached"], time_cell(r),
             r["median_env_steps"], ratio_cell(r)]
            for r in rows
        ],
    )  # fmt: skip
