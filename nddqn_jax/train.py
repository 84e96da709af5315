"""The host training loop: seeds in one compiled call, chunks by jit, logs, checkpoints, interrupts.

`run(agent, run_config, out_dir)` trains `num_seeds` seeds of one agent together:
`jit(over_seeds(agent.init))` once, then `jit(over_seeds(agent.train_chunk))` repeatedly
(`nddqn_jax.distributed`: seed keys, sharding over devices and processes). Between
chunks (and only there) the host logs, draws the progress bar, checkpoints the whole
training state every `checkpoint_every` chunks (`nddqn_jax.bookkeeping`), and checks
for non-finite values. SIGINT / SIGTERM (`nddqn_jax.signals`) finish the current chunk,
write a checkpoint and the logs, and raise `TrainingInterrupted` carrying the resume
hint; `run(..., resume=True)` continues from the newest checkpoint in
`out_dir/checkpoints` and produces the same metrics and parameters as an uninterrupted
run. With several processes every process runs the same chunks and keeps the same
host-side state; only process 0 writes files and draws the progress bar.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

from nddqn_jax import bookkeeping
from nddqn_jax.agents.agent import Agent
from nddqn_jax.bookkeeping import EPISODE_FIELDS, METRIC_FIELDS, HostBook, converged_at
from nddqn_jax.distributed import (
    CPU_COMPILER_OPTIONS,
    SEED_MAPS,
    compiler_options,
    from_host,
    from_main_process,
    jit_over_seeds,
    make_replicate_fn,
    over_seeds,
    seed_keys,
    to_host,
)
from nddqn_jax.distributed import seed_shardings as _shardings
from nddqn_jax.greedy import Streaks, greedy_rows, stop_record
from nddqn_jax.run_config import NonFiniteError, RunConfig, RunResult
from nddqn_jax.signals import StopSignals, TrainingInterrupted, agreed_signal

__all__ = [
    "CPU_COMPILER_OPTIONS",
    "EPISODE_FIELDS",
    "METRIC_FIELDS",
    "SEED_MAPS",
    "HostBook",
    "NonFiniteError",
    "RunConfig",
    "RunResult",
    "StopSignals",
    "TrainingInterrupted",
    "compiler_options",
    "converged_at",
    "jit_over_seeds",
    "over_seeds",
    "run",
    "seed_keys",
]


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
    num_seeds = run_config.num_seeds
    run_meta = {
        "agent": agent.config.to_dict(),
        "run": dataclasses.asdict(run_config),
        **(metadata or {}),
    }
    init_fn = over_seeds(agent.init, num_seeds)
    keys = np.asarray(seed_keys(run_config.seed, num_seeds)) if init_inputs is None else init_inputs
    state_shape = jax.eval_shape(init_fn, keys)
    shardings = _shardings(state_shape, num_seeds)
    several = jax.process_count() > 1
    writer = jax.process_index() == 0
    replicate_fn = make_replicate_fn() if several else None
    chunk_fn = jit_over_seeds(agent.train_chunk, num_seeds, shardings, donate=True)
    if run_config.eval_every and greedy_eval is None:
        raise ValueError("eval_every >= 1 needs a greedy_eval hook (nddqn_jax.greedy)")
    ckpt_dir = out_dir / "checkpoints"
    if resume:
        latest, state, book = _resumed(ckpt_dir, state_shape, shardings, run_meta, run_config)
    else:
        latest, book = None, HostBook.fresh(num_seeds, run_config.success_window)
        # Each process materialises only its own shards of the initial state.
        state = jax.jit(init_fn, out_shardings=shardings)(keys)
    if shardings is not None and not several:
        state = jax.device_put(state, shardings)
    hook = greedy_eval if run_config.eval_every else None
    logs = bookkeeping.open_logs(out_dir, writer, book.rows, hook, run_config.greedy_stop)
    if logs.greedy is not None:
        book.greedy = book.greedy[: logs.greedy.rows]  # what the log kept
    streaks = Streaks(num_seeds, book.streaks)
    save = bookkeeping.Saver(
        ckpt_dir, run_meta, run_config.keep_checkpoints, book, logs, streaks, several, writer,
        replicate_fn,
    )  # fmt: skip
    steps_per_chunk = agent.config.steps_per_chunk
    total_chunks = max(1, math.ceil(run_config.total_env_steps / steps_per_chunk))
    bar = None
    if progress and writer:
        bar = bookkeeping.progress_bar(total_chunks, steps_per_chunk, book.chunk)
    loop = _Loop(run_config, out_dir, total_chunks, steps_per_chunk, chunk_fn, replicate_fn,
                 book, logs, save, streaks, bar, time.perf_counter() - book.wall_s, latest,
                 on_chunk, greedy_eval, on_greedy)  # fmt: skip
    if resume and writer:
        print(f"resumed from chunk {book.chunk} of {total_chunks} ({latest})", flush=True)
    state, stopped_by = loop.train(state)
    return loop.result(state, stopped_by, several)


def _resumed(ckpt_dir: Path, state_shape, shardings, run_meta, run_config: RunConfig):
    """(checkpoint path, state, HostBook) of the newest checkpoint; process 0 reads it and
    sends it to the others, so hosts need no shared filesystem."""
    several = jax.process_count() > 1
    latest, state, host = from_main_process(
        lambda: bookkeeping.load_for_resume(ckpt_dir, state_shape, run_meta, several)
    )
    book = HostBook.from_meta(host, run_config.success_window)
    if several:
        state = from_host(state, shardings)
    return latest, state, book


@dataclasses.dataclass
class _Loop:
    """One run's pieces between chunks: `train` runs the chunks, `result` sums them up."""

    run_config: RunConfig
    out_dir: Path
    total_chunks: int
    steps_per_chunk: int
    chunk_fn: Callable
    replicate_fn: Callable | None
    book: HostBook
    logs: bookkeeping.Logs
    save: bookkeeping.Saver
    streaks: Streaks
    bar: Any
    start: float  # perf_counter at the run's start (earlier by the wall_s of a resume)
    last_ckpt: Path | None
    on_chunk: Callable | None
    greedy_eval: Callable | None
    on_greedy: Callable | None

    def train(self, state):
        """Chunks until the budget, a stop rule or a signal; (state, stopped_by)."""
        book = self.book
        outer = StopSignals.active()
        stopped_by = book.stopped_by or "budget"
        try:
            with contextlib.nullcontext(outer) if outer is not None else StopSignals() as stopper:
                while book.chunk < self.total_chunks and book.stopped_by is None:
                    state, metrics, done, stopped_by = self.step(state)
                    signal_name = agreed_signal(stopper.signal_name)
                    every = self.run_config.checkpoint_every
                    if done or book.chunk % every == 0 or signal_name:
                        self.last_ckpt = self.save(state)
                    if signal_name:
                        raise self.interrupted(signal_name, metrics)
                    if done:
                        break
        finally:
            if self.bar is not None:
                self.bar.close()
            self.logs.close()
        return state, stopped_by

    def step(self, state):
        """One chunk trained, checked, logged and maybe evaluated: (state, metrics, done,
        stopped_by)."""
        config, book = self.run_config, self.book
        tick = time.perf_counter()
        state, metrics, records = self.chunk_fn(state)
        metrics, records = to_host((metrics, records), self.replicate_fn)
        book.chunk += 1
        book.wall_s = time.perf_counter() - self.start
        chunk = book.chunk
        chunk_s = time.perf_counter() - tick
        if np.any(metrics.nonfinite):
            raise self.nonfinite(metrics)
        sps = self.steps_per_chunk / max(chunk_s, 1e-9)
        rows = book.log_chunk(metrics, records, config.seed, sps, self.logs.episodes)
        self.logs.metrics.write(rows)
        if self.on_chunk is not None:
            self.on_chunk(chunk, rows)
        if self.bar is not None:
            bookkeeping.show_progress(self.bar, rows, self.steps_per_chunk)
        done = chunk >= self.total_chunks
        stopped_by = "budget"
        if config.stop_at_threshold and book.converged(config.success_threshold):
            done, stopped_by = True, "threshold"
        if config.eval_every and (done or chunk % config.eval_every == 0):
            if self.evaluate(state, metrics):
                done, stopped_by = True, "greedy_stop"
                book.stopped_by = stopped_by
        return state, metrics, done, stopped_by

    def evaluate(self, state, metrics) -> bool:
        """Greedy evaluation of this chunk's parameters into greedy.csv; True when
        `run_config.greedy_stop` says to stop."""
        config, chunk = self.run_config, self.book.chunk
        eval_tick = time.perf_counter()
        counts = to_host(self.greedy_eval(state.params), self.replicate_fn)
        eval_s = time.perf_counter() - eval_tick
        greedy = greedy_rows(
            counts, chunk, config.seed, metrics.env_steps, time.perf_counter() - self.start, eval_s
        )
        self.book.greedy.extend(greedy)
        self.logs.greedy.write(greedy)
        if self.on_greedy is not None:
            self.on_greedy(chunk, greedy)
        rule = config.greedy_stop
        return rule is not None and self.streaks.update(rule, greedy)

    def nonfinite(self, metrics) -> NonFiniteError:
        bad = [k for k in range(self.run_config.num_seeds) if metrics.nonfinite[k]]
        return NonFiniteError(
            f"non-finite loss, Q-value or priority in chunk {self.book.chunk} "
            f"(env steps {int(metrics.env_steps[bad[0]])}) of seed(s) "
            f"{[self.run_config.seed + k for k in bad]}; last good checkpoint: "
            f"{self.last_ckpt or 'none'}"
        )

    def interrupted(self, signal_name: str, metrics) -> TrainingInterrupted:
        # Also after the last chunk: the signal asked to stop, so whatever would come
        # next (evaluation, the next configuration) must not run. Resuming from the
        # final checkpoint trains nothing more.
        chunk = self.book.chunk
        where = (
            f"stopped by {signal_name} after chunk {chunk} of {self.total_chunks}; "
            f"checkpoint {self.last_ckpt}"
        )
        err = TrainingInterrupted(f"{where}; continue with --resume --out {self.out_dir}", where)
        err.stopped = stop_record("signal", chunk, metrics.env_steps, self.book.wall_s)
        return err

    def result(self, state, stopped_by: str, several: bool) -> RunResult:
        """The run's `RunResult` (the state gathered to every process if `several`)."""
        book, config = self.book, self.run_config
        wall_s = time.perf_counter() - self.start
        if several:
            state = to_host(state, self.replicate_fn)
        conv = [
            converged_at(book.history, config.seed + k, config.success_threshold)
            for k in range(config.num_seeds)
        ]
        if book.chunk > 0 and book.history:
            steps = [r["env_steps"] for r in book.history if r["chunk"] == book.chunk]
        else:
            steps = [0]
        stopped = stop_record(stopped_by, book.chunk, steps, wall_s)
        greedy = list(book.greedy) if config.eval_every else None
        return RunResult(
            state, book.history, conv, wall_s, book.chunk, self.out_dir, stopped, greedy
        )
