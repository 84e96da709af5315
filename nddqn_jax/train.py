"""The host training loop: seeds in one compiled call, chunks by jit, logs, checkpoints, interrupts.

`run(agent, run_config, out_dir)` trains `num_seeds` seeds of one agent together:
`jit(vmap(agent.init))` once, then `jit(vmap(agent.train_chunk))` repeatedly. Between
chunks (and only there) the host writes `metrics.csv` (one row per seed per chunk),
`episodes.csv` (one row per finished episode), draws the progress bar, checkpoints
the whole training state every `checkpoint_every` chunks, and checks for non-finite
values. Seed k of a run started with `seed=s` uses `PRNGKey(s + k)`, so it equals a
single-seed run with `seed=s + k`.

SIGINT / SIGTERM finish the current chunk, write a checkpoint and the logs, and raise
`TrainingInterrupted` carrying the resume hint; `run(..., resume=True)` continues
from the newest checkpoint in `out_dir/checkpoints` and produces the same metrics
and parameters as an uninterrupted run.

Devices: the seed axis is sharded over `jax.devices()` when the number of seeds is a
multiple of the device count; otherwise the run uses the default device. The same
code runs on a GPU, on several, or across processes (one per host) after
`jax.distributed.initialize()` (`nddqn_jax.runtime.init_distributed`): `jax.devices()`
then lists every process's devices, the seed count must be a multiple of their number,
and each process holds only its own seeds' shards. Every process runs the same
chunks and keeps the same host-side state (metrics are gathered to all of them after
each chunk, and a stop signal on any process stops all at the same chunk); only
process 0 writes files (logs, checkpoints) and draws the progress bar. On resume,
process 0 reads the checkpoint and sends it to the others, so hosts need no shared
filesystem.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import functools
import json
import math
import pickle
import signal
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils

from envs.outcomes import NAMES as OUTCOMES
from envs.outcomes import Outcome
from nddqn_jax import checkpoint
from nddqn_jax.agents.dqn import Agent
from nddqn_jax.greedy import GREEDY_FIELDS, GreedyStop, Streaks, greedy_rows, stop_record
from nddqn_jax.logs import CsvLog

METRIC_FIELDS = (
    "chunk",
    "seed",
    "env_steps",
    "num_updates",
    "episodes",
    "total_episodes",
    "mean_return",
    "mean_length",
    "success_rate",
    "collision_rate",
    "timeout_rate",
    "moving_success",
    "loss",
    "mean_abs_td",
    "epsilon",
    "beta",
    "wall_s",
    "env_steps_per_s",
)
EPISODE_FIELDS = ("seed", "episode", "env_steps", "return", "length", "outcome")


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """How long to train and what to write; validated.

    Attributes:
      total_env_steps: budget per seed, summed over its envs.
      num_seeds: seeds trained together in one compiled call (`over_seeds`).
      seed: base seed; seed k uses `PRNGKey(seed + k)`.
      success_threshold: the moving success rate that counts as converged.
      success_window: episodes in the moving success rate.
      stop_at_threshold: stop once every seed's moving rate is at the threshold.
      checkpoint_every: chunks between checkpoints (and one at the end).
      keep_checkpoints: how many recent checkpoints to keep.
      eval_every: chunks between greedy evaluations during training (and one after
        the last chunk), written to greedy.csv; 0 (the default) evaluates nothing and
        leaves the run as it was without them. Needs `run(..., greedy_eval=hook)`.
      eval_batch: episodes of each of those evaluations (what the hook is built with,
        `nddqn_jax.greedy.make_greedy_eval`; recorded here for config.json).
      greedy_stop: None, or a `nddqn_jax.greedy.GreedyStop`: stop once every seed's
        greedy evaluation met its criteria that many times in a row (needs
        `eval_every` >= 1); the budget is then a cap.
    """

    total_env_steps: int = 200_000
    num_seeds: int = 1
    seed: int = 0
    success_threshold: float = 0.9
    success_window: int = 100
    stop_at_threshold: bool = True
    checkpoint_every: int = 20
    keep_checkpoints: int = 3
    eval_every: int = 0
    eval_batch: int = 16
    greedy_stop: GreedyStop | None = None

    def __post_init__(self):
        threshold = self.success_threshold
        if isinstance(threshold, bool) or not isinstance(threshold, int | float):
            raise ValueError(f"success_threshold must be a number, got {threshold!r}")
        if not isinstance(self.stop_at_threshold, bool):
            raise ValueError(f"stop_at_threshold must be a bool, got {self.stop_at_threshold!r}")
        for name in ("total_env_steps", "num_seeds", "success_window", "checkpoint_every"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {self.seed!r}")
        if not (0 < self.success_threshold <= 1):
            raise ValueError(f"success_threshold must be in (0, 1], got {self.success_threshold}")
        if not isinstance(self.keep_checkpoints, int) or self.keep_checkpoints < 1:
            raise ValueError(f"keep_checkpoints must be an int >= 1, got {self.keep_checkpoints}")
        every = self.eval_every
        if not isinstance(every, int) or isinstance(every, bool) or every < 0:
            raise ValueError(f"eval_every must be an int >= 0 (chunks; 0: off), got {every!r}")
        batch = self.eval_batch
        if not isinstance(batch, int) or isinstance(batch, bool) or batch < 1:
            raise ValueError(f"eval_batch must be an int >= 1, got {batch!r}")
        if isinstance(self.greedy_stop, dict):  # as config.json stores it
            object.__setattr__(self, "greedy_stop", GreedyStop.from_dict(self.greedy_stop))
        if self.greedy_stop is not None:
            if not isinstance(self.greedy_stop, GreedyStop):
                raise ValueError(f"greedy_stop must be a GreedyStop, got {self.greedy_stop!r}")
            if every == 0:
                raise ValueError("greedy_stop needs eval_every >= 1 (greedy evaluations)")


class TrainingInterrupted(RuntimeError):
    """Raised after SIGINT/SIGTERM once the checkpoint and logs are written.

    `where` says what was interrupted (e.g. "after chunk 3 of 40; checkpoint ..."),
    without the resume hint, so that a CLI can name its own resume command.
    """

    def __init__(self, message: str, where: str | None = None):
        super().__init__(message)
        self.where = message if where is None else where


class NonFiniteError(RuntimeError):
    """Raised when a loss, Q-value or priority became NaN/inf; nothing was checkpointed."""


class RunResult(NamedTuple):
    state: Any  # the stacked TrainState, [S, ...] leaves (numpy on every process if several)
    history: list[dict[str, Any]]  # metrics.csv rows
    converged_at: list[dict[str, Any] | None]  # per seed: env_steps, episodes, wall_s
    wall_s: float
    chunks: int
    out_dir: Path
    # Where and why training ended: {"by": "budget" | "greedy_stop" | "threshold",
    # "chunk", "env_steps" (the most of any seed), "wall_s"} (`stop_record`).
    stopped: dict[str, Any] | None = None
    greedy: list[dict[str, Any]] | None = None  # greedy.csv rows (None: eval_every = 0)


def seed_keys(seed: int, num_seeds: int) -> jax.Array:
    """[S, 2] u32: seed k uses PRNGKey(seed + k)."""
    return jnp.stack([jax.random.PRNGKey(seed + k) for k in range(num_seeds)])


SEED_MAPS = ("loop", "vmap")


def over_seeds(fn: Callable, num_seeds: int, how: str | None = None) -> Callable:
    """`fn` mapped over a leading seed axis, each seed computed as if it ran alone.

    - One seed: `fn` unbatched between a squeeze and an expand of the axis. With a seed
      axis of size 1, vmap turns every matmul into a batched dot with batch size 1,
      which XLA's CPU backend runs slower than the plain matmul (BENCHMARKS.md,
      "Profiling the learner, and what was tried").
    - Several seeds on the CPU: `lax.map`, a loop over the seeds inside the one compiled
      call, for the same reason: vmap makes the learner's matmuls batched dots, and a
      CPU core gains nothing from batching seeds (`experiments.bench train --seed-map
      loop,vmap`; BENCHMARKS.md, "Several seeds: a loop over seeds against vmap").
    - Several seeds on an accelerator: `jax.vmap`, which runs them in parallel.

    `how` ("loop" or "vmap") forces one of the two for several seeds (the benchmark
    compares them); None picks by backend as above.
    """
    if how is not None and how not in SEED_MAPS:
        raise ValueError(f"how must be one of {SEED_MAPS} or None, got {how!r}")
    if num_seeds == 1:

        def single(*args):
            out = fn(*jax.tree.map(lambda x: x[0], args))
            return jax.tree.map(lambda x: jnp.expand_dims(x, 0), out)

        return single
    if how is None:
        how = "loop" if jax.default_backend() == "cpu" else "vmap"
    if how == "loop":
        return lambda *args: jax.lax.map(lambda each: fn(*each), args)
    return jax.vmap(fn)


# XLA compile options of the training programs (`jit_over_seeds`) on the CPU backend.
# Copy insertion with region analysis: without it, XLA copies loop-carried buffers at
# the top of every gradient update before reading them (six of the eight online
# parameter leaves and the 87 463-float sum tree of a 50 000-slot replay), with it they
# are updated in place, which makes the learner and E1's training chunks faster on the
# CPU (`experiments.bench learner`; BENCHMARKS.md, "The learner at its ceiling"). Buffers
# only, so every value is the same (tests/test_train.py).
CPU_COMPILER_OPTIONS = {"xla_cpu_copy_insertion_use_region_analysis": True}


@functools.cache
def compiler_options() -> dict[str, Any]:
    """`CPU_COMPILER_OPTIONS` on the CPU backend, if this jaxlib accepts them (a probe
    compilation, once per process); else {} (other backends, or options unknown)."""
    if jax.default_backend() != "cpu":
        return {}
    try:
        jax.jit(lambda x: x + 1).lower(np.float32(0)).compile(CPU_COMPILER_OPTIONS)
    except Exception as err:  # an option this jaxlib does not know
        message = f"XLA refused {CPU_COMPILER_OPTIONS} ({err}); compiling without them"
        warnings.warn(message, stacklevel=2)
        return {}
    return dict(CPU_COMPILER_OPTIONS)


def jit_over_seeds(
    fn: Callable, num_seeds: int, shardings=None, donate: bool = False, how: str | None = None
):
    """`jax.jit(over_seeds(fn, num_seeds))` for one argument, the stacked state, with
    the training programs' `compiler_options()`.

    `shardings` (from `_shardings`; None: one device) splits the seed axis over the
    devices; then each device maps over its own seeds (`jax.shard_map`), because a
    `lax.map` over a sharded axis would gather every seed onto every device. Every
    output keeps the seed axis, sharded the same way. `donate`: donate the state.
    """
    donate_argnums = (0,) if donate else ()
    options = compiler_options()
    if shardings is None:
        return jax.jit(
            over_seeds(fn, num_seeds, how), donate_argnums=donate_argnums, compiler_options=options
        )
    sharding = jax.tree_util.tree_leaves(shardings)[0]
    mesh = sharding.mesh
    local = over_seeds(fn, num_seeds // mesh.size, how)
    spec = jax.sharding.PartitionSpec("d")
    # check_vma=False: the scans inside `fn` carry values that do not vary over "d"
    # next to ones that do, which the check would refuse; every seed is independent.
    mapped = jax.shard_map(local, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)
    # No in_shardings: XLA may hand back a zero-size leaf (E1's empty mover arrays)
    # replicated rather than split, and a fixed input sharding would then refuse the
    # next chunk's state; shard_map lays every input out by `spec` itself.
    return jax.jit(mapped, donate_argnums=donate_argnums, compiler_options=options)


def _shardings(state_shape, num_seeds: int):
    """Per-leaf shardings of the stacked state: the seed axis over all devices.

    None (one device, no sharding) when there is one device or the seed count is
    not a multiple of the device count (an error with several processes, whose
    devices cannot be used otherwise). Seeds are the unit of parallelism: sharding
    the env axis of a single seed is slower than one device on the CPU, because the
    learner, not the env, dominates and the replay add gathers across devices
    (`experiments.bench train`).
    """
    devices = jax.devices()
    if jax.process_count() > 1 and num_seeds % len(devices) != 0:
        raise ValueError(
            f"num_seeds must be a multiple of the {len(devices)} devices of the "
            f"{jax.process_count()} processes, got {num_seeds}"
        )
    if len(devices) == 1:
        return None
    if num_seeds == 1:  # nothing to split: one seed always runs on one device
        return None
    if num_seeds % len(devices) != 0:
        warnings.warn(
            f"{num_seeds} seed(s) do not split over {len(devices)} devices; training on one "
            f"device (use a multiple of {len(devices)} seeds to use them all)",
            stacklevel=2,
        )
        return None
    mesh = jax.sharding.Mesh(np.array(devices), ("d",))
    by_seed = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("d"))
    return jax.tree_util.tree_map(lambda _: by_seed, state_shape)


def _replicate_fn():
    """A jitted identity whose outputs are whole on every device of every process."""
    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("d",))
    whole = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
    return jax.jit(lambda tree: tree, out_shardings=whole)


def _to_host(tree, replicate_fn=None):
    """Numpy copies of a pytree of device arrays, on every process.

    One process: `jax.device_get`. Several: `replicate_fn` all-gathers the shards
    across processes (a collective: every process must call it at the same point).
    """
    if replicate_fn is None:
        return jax.device_get(tree)
    whole = replicate_fn(tree)
    return jax.tree_util.tree_map(lambda x: np.asarray(x.addressable_data(0)), whole)


def _from_host(tree, shardings):
    """Global arrays from host numpy copies held by every process (its own shards only)."""
    return jax.tree_util.tree_map(
        lambda x, sharding: jax.make_array_from_callback(x.shape, sharding, lambda i: x[i]),
        tree,
        shardings,
    )


def _from_main_process(fn: Callable[[], Any]) -> Any:
    """`fn()` run on process 0 only; its result, or its exception, on every process.

    The result goes to the other processes as pickled bytes (these are our own
    processes, and pickling keeps every array bit-exact); a collective.
    """
    if jax.process_count() == 1:
        return fn()
    data = None
    if jax.process_index() == 0:
        try:
            outcome = (True, fn())
        except Exception as err:  # re-raised on every process below
            outcome = (False, err)
        data = np.frombuffer(pickle.dumps(outcome), np.uint8)
    size = multihost_utils.broadcast_one_to_all(np.int32(0 if data is None else data.size))
    if data is None:
        data = np.zeros(int(size), np.uint8)
    data = multihost_utils.broadcast_one_to_all(data)
    ok, value = pickle.loads(np.asarray(data).tobytes())
    if not ok:
        raise value
    return value


def _agreed_signal(signal_name: str | None) -> str | None:
    """The stop signal of any process, so that all stop after the same chunk."""
    if jax.process_count() == 1:
        return signal_name
    got = multihost_utils.process_allgather(np.array([signal_name is not None]))
    if signal_name is None and np.any(got):
        return "a signal to another process"
    return signal_name


class _NoLog:
    """Stands in for a CsvLog on processes other than 0: counts rows, writes nothing."""

    def __init__(self, rows: int | None):
        self.rows = rows or 0

    def write(self, rows) -> None:
        self.rows += len(list(rows))

    def close(self) -> None:
        pass


class StopSignals:
    """Turns SIGINT/SIGTERM into a flag that the host checks at safe points.

    Used as a context manager. `train.run` checks the flag after each chunk; a CLI
    that installs one around its whole run (`with StopSignals():`) also checks it
    between its phases (training, evaluation, figures, configurations), so that a
    signal at any moment leaves the newest checkpoint and a resume hint, never a
    traceback. While one is active, `train.run` uses it instead of installing its
    own, so a signal that arrives in a run's last chunk is not lost when the run
    returns. A second signal stops at once (`KeyboardInterrupt`).
    """

    _active: StopSignals | None = None

    def __init__(self):
        self.signal_name: str | None = None
        self._previous = {}
        self._outer: StopSignals | None = None

    @classmethod
    def active(cls) -> StopSignals | None:
        """The innermost stopper that is installed, if any."""
        return cls._active

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._previous[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread: leave signals alone
                pass
        self._outer, StopSignals._active = StopSignals._active, self
        return self

    def _handle(self, signum, _frame):
        if self.signal_name is not None:  # a second Ctrl-C: stop now
            raise KeyboardInterrupt
        self.signal_name = signal.Signals(signum).name

    def __exit__(self, *exc):
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        StopSignals._active = self._outer
        return False


@dataclasses.dataclass
class HostBook:
    """What the host keeps between chunks (and saves in every checkpoint to resume).

    Attributes:
      chunk: chunks trained so far.
      wall_s: wall-clock seconds of training so far (over resumes).
      totals: per seed, episodes finished so far.
      windows: per seed, the outcomes (1 success, 0 not) of the last `success_window`
        episodes: the moving success rate.
      history: the metrics.csv rows so far.
      rows: rows of metrics.csv / episodes.csv (/ greedy.csv) at the last save (a
        resumed run cuts its logs back to them); None for a fresh run.
      greedy: the greedy.csv rows so far.
      streaks: per seed, greedy evaluations in a row that met `RunConfig.greedy_stop`.
      stopped_by: "greedy_stop" once that rule ended the run (a resume trains no more).
    """

    chunk: int
    wall_s: float
    totals: list[int]
    windows: list[collections.deque]
    history: list[dict[str, Any]]
    rows: dict[str, int] | None = None
    greedy: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    streaks: list[int] | None = None
    stopped_by: str | None = None

    @classmethod
    def fresh(cls, num_seeds: int, window: int) -> HostBook:
        windows = [collections.deque(maxlen=window) for _ in range(num_seeds)]
        return cls(chunk=0, wall_s=0.0, totals=[0] * num_seeds, windows=windows, history=[])

    @classmethod
    def from_meta(cls, host: dict[str, Any], window: int) -> HostBook:
        """The bookkeeping of a checkpoint's `host` metadata (the format of `to_meta`)."""
        windows = [collections.deque(saved, maxlen=window) for saved in host["windows"]]
        return cls(
            chunk=host["chunk"],
            wall_s=host["wall_s"],
            totals=list(host["totals"]),
            windows=windows,
            history=host["history"],
            rows=host["rows"],
            greedy=list(host.get("greedy", [])),
            streaks=host.get("streaks"),
            stopped_by=host.get("stopped_by"),
        )

    def to_meta(self, rows: dict[str, int]) -> dict[str, Any]:
        """JSON-able metadata for a checkpoint; `rows`: the logs' row counts now."""
        meta = {
            "chunk": self.chunk,
            "wall_s": self.wall_s,
            "totals": self.totals,
            "windows": [list(w) for w in self.windows],
            "rows": rows,
            "history": self.history,
        }
        if self.greedy or self.streaks is not None:  # only runs with greedy evaluations
            meta.update(greedy=self.greedy, streaks=self.streaks, stopped_by=self.stopped_by)
        return meta

    def converged(self, threshold: float) -> bool:
        """Every seed's window is full and its moving success rate >= threshold."""
        return all(len(w) == w.maxlen and np.mean(w) >= threshold for w in self.windows)

    def log_chunk(self, metrics, records, seed0: int, sps: float, episodes_log) -> list[dict]:
        """Per-seed metrics rows of the chunk just trained (`self.chunk`, `self.wall_s`);
        writes its finished episodes to `episodes_log` and updates totals and windows."""
        rows = []
        nan = float("nan")
        for k in range(len(self.totals)):
            seed = seed0 + k
            done = records.done[k]  # [C, E]
            steps_end = int(metrics.env_steps[k])
            num_iter, num_envs = done.shape
            episode_rows = []
            for t, e in zip(*np.nonzero(done), strict=True):
                self.totals[k] += 1
                outcome = int(records.outcome[k, t, e])
                self.windows[k].append(1.0 if outcome == Outcome.SUCCESS else 0.0)
                episode_rows.append(
                    {
                        "seed": seed,
                        "episode": self.totals[k],
                        "env_steps": steps_end - (num_iter - 1 - int(t)) * num_envs,
                        "return": f"{float(records.episode_return[k, t, e]):.6g}",
                        "length": int(records.length[k, t, e]),
                        "outcome": OUTCOMES[outcome],
                    }
                )
            episodes_log.write(episode_rows)
            episodes = int(metrics.episodes[k])
            updates = int(metrics.updates[k])

            def per_episode(total, episodes=episodes):
                return total / episodes if episodes else nan

            window = self.windows[k]
            rows.append(
                {
                    "chunk": self.chunk,
                    "seed": seed,
                    "env_steps": steps_end,
                    "num_updates": int(metrics.num_updates[k]),
                    "episodes": episodes,
                    "total_episodes": self.totals[k],
                    "mean_return": per_episode(float(metrics.return_sum[k])),
                    "mean_length": per_episode(int(metrics.length_sum[k])),
                    "success_rate": per_episode(int(metrics.successes[k])),
                    "collision_rate": per_episode(int(metrics.collisions[k])),
                    "timeout_rate": per_episode(int(metrics.timeouts[k])),
                    "moving_success": float(np.mean(window)) if window else nan,
                    "loss": float(metrics.loss_sum[k]) / updates if updates else nan,
                    "mean_abs_td": float(metrics.abs_td_sum[k]) / updates if updates else nan,
                    "epsilon": float(metrics.epsilon[k]),
                    "beta": float(metrics.beta[k]),
                    "wall_s": round(self.wall_s, 3),
                    "env_steps_per_s": round(sps * 1.0, 1),
                }
            )
        self.history.extend(rows)
        return rows


def converged_at(history: list[dict[str, Any]], seed: int, threshold: float):
    """First chunk after which the seed's moving success rate stays >= threshold.

    Returns that chunk's row (env_steps, total_episodes, wall_s) or None.
    """
    rows = [r for r in history if r["seed"] == seed]
    found = None
    for row in rows:
        rate = row["moving_success"]
        if (
            rate is not None
            and not (isinstance(rate, float) and math.isnan(rate))
            and (rate >= threshold)
        ):
            if found is None:
                found = row
        else:
            found = None
    if found is None:
        return None
    return {k: found[k] for k in ("env_steps", "total_episodes", "wall_s", "chunk")}


def run(
    agent: Agent,
    run_config: RunConfig,
    out_dir: str | Path,
    *,
    resume: bool = False,
    progress: bool = True,
    metadata: dict[str, Any] | None = None,
    on_chunk: Callable[[int, list[dict[str, Any]]], None] | None = None,
    greedy_eval: Callable[[Any], Any] | None = None,
    on_greedy: Callable[[int, list[dict[str, Any]]], None] | None = None,
    init_inputs: Any = None,
) -> RunResult:
    """Train; see the module docstring. Writes under `out_dir`.

    `on_chunk(chunk, rows)` is called on the host after each chunk's rows are logged
    (for custom logging or monitoring); it must not modify the rows.

    `greedy_eval(params [S, ...]) -> {count: [S]}` (`nddqn_jax.greedy.make_greedy_eval`)
    is called every `run_config.eval_every` chunks and after the last chunk, before
    that chunk's checkpoint; its rows go to `greedy.csv` and to `on_greedy(chunk,
    rows)`, and `run_config.greedy_stop` is tested on them. Required when
    `eval_every` >= 1, ignored when it is 0.

    `init_inputs`: what `agent.init` is mapped over, every leaf with a leading
    `num_seeds` axis; default the seed keys (`seed_keys`). A sweep
    (`nddqn_jax.sweep`) passes its keys with the traced hyper-parameters of each row.
    """
    out_dir = Path(out_dir)
    ckpt_dir = out_dir / "checkpoints"
    config = agent.config
    num_seeds = run_config.num_seeds
    steps_per_chunk = config.steps_per_chunk
    total_chunks = max(1, math.ceil(run_config.total_env_steps / steps_per_chunk))
    run_meta = {
        "agent": config.to_dict(),
        "run": dataclasses.asdict(run_config),
        **(metadata or {}),
    }

    init_fn = over_seeds(agent.init, num_seeds)
    keys = np.asarray(seed_keys(run_config.seed, num_seeds)) if init_inputs is None else init_inputs
    state_shape = jax.eval_shape(init_fn, keys)
    shardings = _shardings(state_shape, num_seeds)
    several = jax.process_count() > 1
    writer = jax.process_index() == 0
    replicate_fn = _replicate_fn() if several else None
    chunk_fn = jit_over_seeds(agent.train_chunk, num_seeds, shardings, donate=True)

    eval_every = run_config.eval_every
    rule = run_config.greedy_stop
    if eval_every and greedy_eval is None:
        raise ValueError("eval_every >= 1 needs a greedy_eval hook (nddqn_jax.greedy)")
    window = run_config.success_window
    book = HostBook.fresh(num_seeds, window)
    if resume:
        latest, state, host = _from_main_process(
            lambda: _load_for_resume(ckpt_dir, state_shape, run_meta, several)
        )
        book = HostBook.from_meta(host, window)
        if several:
            state = _from_host(state, shardings)
    else:
        # Each process materialises only its own shards of the initial state.
        state = jax.jit(init_fn, out_shardings=shardings)(keys)
    if shardings is not None and not several:
        state = jax.device_put(state, shardings)
    keep_rows = book.rows
    open_log = CsvLog.open if writer else lambda _path, _fields, rows: _NoLog(rows)
    metrics_log = open_log(
        out_dir / "metrics.csv", METRIC_FIELDS, keep_rows and keep_rows["metrics"]
    )
    episodes_log = open_log(
        out_dir / "episodes.csv", EPISODE_FIELDS, keep_rows and keep_rows["episodes"]
    )
    greedy_log = None
    if eval_every:
        fields = getattr(greedy_eval, "fields", GREEDY_FIELDS)
        if rule is not None and rule.needs_goals and "goals_per_leg_success" not in fields:
            raise ValueError(
                "greedy_stop tests the training task's batch: make the greedy_eval hook "
                "with goals=(env, episodes, max_steps)"
            )
        greedy_log = open_log(out_dir / "greedy.csv", fields, keep_rows and keep_rows.get("greedy"))
        book.greedy = book.greedy[: greedy_log.rows]  # what the log kept
    streaks = Streaks(num_seeds, book.streaks)

    def save(state):
        """Checkpoint (process 0 writes it; with several processes all gather)."""
        path = checkpoint.step_path(ckpt_dir, book.chunk)
        if several:
            state = _to_host(state, replicate_fn)
        if not writer:
            return path
        rows = {"metrics": metrics_log.rows, "episodes": episodes_log.rows}
        if greedy_log is not None:
            rows["greedy"] = greedy_log.rows
            book.streaks = list(streaks.counts)
        host = book.to_meta(rows)
        path = checkpoint.save(path, state, {"run_meta": run_meta, "host": host})
        checkpoint.prune(ckpt_dir, run_config.keep_checkpoints)
        return path

    bar = None
    if progress and writer:
        from tqdm.auto import tqdm

        bar = tqdm(
            total=total_chunks * steps_per_chunk,
            initial=book.chunk * steps_per_chunk,
            unit="step",
            unit_scale=True,
            dynamic_ncols=True,
        )
    start = time.perf_counter() - book.wall_s
    last_ckpt = latest if resume else None
    if resume and writer:
        print(f"resumed from chunk {book.chunk} of {total_chunks} ({latest})", flush=True)
    outer = StopSignals.active()
    stopped_by = book.stopped_by or "budget"
    try:
        with contextlib.nullcontext(outer) if outer is not None else StopSignals() as stopper:
            while book.chunk < total_chunks and book.stopped_by is None:
                tick = time.perf_counter()
                state, metrics, records = chunk_fn(state)
                metrics, records = _to_host((metrics, records), replicate_fn)
                book.chunk += 1
                book.wall_s = time.perf_counter() - start
                chunk = book.chunk
                chunk_s = time.perf_counter() - tick
                if np.any(metrics.nonfinite):
                    bad = [k for k in range(num_seeds) if metrics.nonfinite[k]]
                    raise NonFiniteError(
                        f"non-finite loss, Q-value or priority in chunk {chunk} "
                        f"(env steps {int(metrics.env_steps[bad[0]])}) of seed(s) "
                        f"{[run_config.seed + k for k in bad]}; last good checkpoint: "
                        f"{last_ckpt or 'none'}"
                    )
                sps = steps_per_chunk / max(chunk_s, 1e-9)
                rows = book.log_chunk(metrics, records, run_config.seed, sps, episodes_log)
                metrics_log.write(rows)
                if on_chunk is not None:
                    on_chunk(chunk, rows)
                if bar is not None:
                    bar.update(steps_per_chunk)
                    bar.set_postfix(
                        ret=f"{np.mean([r['mean_return'] for r in rows]):.1f}",
                        succ=f"{np.nanmean([r['moving_success'] for r in rows]):.2f}",
                        sps=f"{rows[0]['env_steps_per_s']:.0f}",
                        refresh=False,
                    )
                done = chunk >= total_chunks
                stopped_by = "budget"
                if run_config.stop_at_threshold and book.converged(run_config.success_threshold):
                    done, stopped_by = True, "threshold"
                if eval_every and (done or chunk % eval_every == 0):
                    eval_tick = time.perf_counter()
                    counts = _to_host(greedy_eval(state.params), replicate_fn)
                    eval_s = time.perf_counter() - eval_tick
                    greedy = greedy_rows(
                        counts, chunk, run_config.seed, metrics.env_steps,
                        time.perf_counter() - start, eval_s,
                    )  # fmt: skip
                    book.greedy.extend(greedy)
                    greedy_log.write(greedy)
                    if on_greedy is not None:
                        on_greedy(chunk, greedy)
                    if rule is not None and streaks.update(rule, greedy):
                        done, stopped_by = True, "greedy_stop"
                        book.stopped_by = stopped_by
                signal_name = _agreed_signal(stopper.signal_name)
                if done or chunk % run_config.checkpoint_every == 0 or signal_name:
                    last_ckpt = save(state)
                if signal_name:
                    # Also after the last chunk: the signal asked to stop, so whatever
                    # would come next (evaluation, the next configuration) must not run.
                    # Resuming from the final checkpoint trains nothing more.
                    where = (
                        f"stopped by {signal_name} after chunk {chunk} of {total_chunks}; "
                        f"checkpoint {last_ckpt}"
                    )
                    err = TrainingInterrupted(
                        f"{where}; continue with --resume --out {out_dir}", where
                    )
                    err.stopped = stop_record("signal", chunk, metrics.env_steps, book.wall_s)
                    raise err
                if done:
                    break
    finally:
        if bar is not None:
            bar.close()
        metrics_log.close()
        episodes_log.close()
        if greedy_log is not None:
            greedy_log.close()
    wall_s = time.perf_counter() - start
    if several:
        state = _to_host(state, replicate_fn)
    conv = [
        converged_at(book.history, run_config.seed + k, run_config.success_threshold)
        for k in range(num_seeds)
    ]
    if book.chunk > 0 and book.history:
        steps = [r["env_steps"] for r in book.history if r["chunk"] == book.chunk]
    else:
        steps = [0]
    stopped = stop_record(stopped_by, book.chunk, steps, wall_s)
    greedy = list(book.greedy) if eval_every else None
    return RunResult(state, book.history, conv, wall_s, book.chunk, out_dir, stopped, greedy)


def _load_for_resume(ckpt_dir: Path, state_shape, run_meta, to_numpy: bool):
    """(path, state, host bookkeeping) of the newest checkpoint, checked against the run."""
    latest = checkpoint.latest(ckpt_dir)
    if latest is None:
        raise FileNotFoundError(f"--resume: no checkpoint in {ckpt_dir}")
    state, meta = checkpoint.load(latest, like=state_shape)
    saved = meta.get("run_meta", {})
    expected = json.loads(json.dumps(run_meta))  # as metadata comes back (lists)
    # The budget may grow on resume; the agent, the seeds and the logging may not.
    fixed = ("num_seeds", "seed", "success_window")
    if saved.get("agent") != expected["agent"] or any(
        saved.get("run", {}).get(k) != expected["run"][k] for k in fixed
    ):
        raise checkpoint.CheckpointError(
            f"{latest} was written by a different config; resume with the same "
            "--algo/--seeds/--num-envs and agent settings, or start a new --out"
        )
    if to_numpy:
        state = jax.device_get(state)
    return latest, state, meta["host"]
