"""Run bookkeeping between chunks: the host's counters, the CSV logs, checkpoints, progress.

`metrics.csv` gets one row per seed per chunk, `episodes.csv` one row per finished
episode; `HostBook` holds what a checkpoint needs to resume them exactly.
"""

from __future__ import annotations

import collections
import dataclasses
import json
import math
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

from envs.outcomes import NAMES as OUTCOMES
from envs.outcomes import Outcome
from nddqn_jax import checkpoint
from nddqn_jax.distributed import to_host
from nddqn_jax.greedy import GREEDY_FIELDS, Streaks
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


class NoLog:
    """Stands in for a CsvLog on processes other than 0: counts rows, writes nothing."""

    def __init__(self, rows: int | None):
        self.rows = rows or 0

    def write(self, rows) -> None:
        self.rows += len(list(rows))

    def close(self) -> None:
        pass


def load_for_resume(ckpt_dir: Path, state_shape, run_meta, to_numpy: bool):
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


class Logs(NamedTuple):
    """A run's open CSV logs (`NoLog`s on processes other than 0)."""

    metrics: CsvLog | NoLog
    episodes: CsvLog | NoLog
    greedy: CsvLog | NoLog | None  # None: no greedy evaluations (eval_every = 0)

    def close(self) -> None:
        self.metrics.close()
        self.episodes.close()
        if self.greedy is not None:
            self.greedy.close()


def open_logs(out_dir: Path, writer: bool, keep_rows, greedy_eval=None, rule=None) -> Logs:
    """metrics.csv, episodes.csv and, with a `greedy_eval` hook, greedy.csv under `out_dir`,
    cut back to `keep_rows` (`HostBook.rows`; None: new files). `writer`: this process
    writes files (process 0); the others count rows only."""
    open_log = CsvLog.open if writer else lambda _path, _fields, rows: NoLog(rows)
    metrics_log = open_log(
        out_dir / "metrics.csv", METRIC_FIELDS, keep_rows and keep_rows["metrics"]
    )
    episodes_log = open_log(
        out_dir / "episodes.csv", EPISODE_FIELDS, keep_rows and keep_rows["episodes"]
    )
    greedy_log = None
    if greedy_eval is not None:
        fields = getattr(greedy_eval, "fields", GREEDY_FIELDS)
        if rule is not None and rule.needs_goals and "goals_per_leg_success" not in fields:
            raise ValueError(
                "greedy_stop tests the training task's batch: make the greedy_eval hook "
                "with goals=(env, episodes, max_steps)"
            )
        greedy_log = open_log(out_dir / "greedy.csv", fields, keep_rows and keep_rows.get("greedy"))
    return Logs(metrics_log, episodes_log, greedy_log)


@dataclasses.dataclass
class Saver:
    """Checkpoints the state with the host's bookkeeping (process 0 writes it; with
    several processes all gather), keeping the newest `keep` in `ckpt_dir`."""

    ckpt_dir: Path
    run_meta: dict[str, Any]
    keep: int
    book: HostBook
    logs: Logs
    streaks: Streaks
    several: bool
    writer: bool
    replicate_fn: Any = None

    def __call__(self, state) -> Path:
        book, logs = self.book, self.logs
        path = checkpoint.step_path(self.ckpt_dir, book.chunk)
        if self.several:
            state = to_host(state, self.replicate_fn)
        if not self.writer:
            return path
        rows = {"metrics": logs.metrics.rows, "episodes": logs.episodes.rows}
        if logs.greedy is not None:
            rows["greedy"] = logs.greedy.rows
            book.streaks = list(self.streaks.counts)
        host = book.to_meta(rows)
        path = checkpoint.save(path, state, {"run_meta": self.run_meta, "host": host})
        checkpoint.prune(self.ckpt_dir, self.keep)
        return path


def progress_bar(total_chunks: int, steps_per_chunk: int, chunk: int):
    """A tqdm bar over the run's env steps, starting at `chunk`."""
    from tqdm.auto import tqdm

    return tqdm(
        total=total_chunks * steps_per_chunk,
        initial=chunk * steps_per_chunk,
        unit="step",
        unit_scale=True,
        dynamic_ncols=True,
    )


def show_progress(bar, rows: list[dict[str, Any]], steps_per_chunk: int) -> None:
    """Advance `bar` by one chunk, showing its rows' return, success rate and speed."""
    bar.update(steps_per_chunk)
    bar.set_postfix(
        ret=f"{np.mean([r['mean_return'] for r in rows]):.1f}",
        succ=f"{np.nanmean([r['moving_success'] for r in rows]):.2f}",
        sps=f"{rows[0]['env_steps_per_s']:.0f}",
        refresh=False,
    )
