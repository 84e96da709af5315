"""`python -m experiments.bench train`'s device sweep: its rows and `--updates-per-iteration`
(the `--peers` mode is tested in test_bench_peers.py)."""

from __future__ import annotations

import argparse

import pytest

from experiments.bench import train as bench_train


def _args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    bench_train.add_arguments(parser)
    return parser.parse_args(argv)


def test_rows_count_the_chunk_at_the_given_learner():
    # 2 envs x 4 iterations per chunk, 3 updates per iteration: the rates are those
    # counts over the median chunk's wall-clock, one row per seed count.
    args = _args(
        ["--env", "grid10", "--seeds", "1,2", "--num-envs", "2", "--iterations", "4",
         "--chunks", "3", "--updates-per-iteration", "3"]
    )  # fmt: skip
    rows = bench_train._worker(args)["rows"]
    assert [r["seeds"] for r in rows] == [1, 2]
    for row in rows:
        seeds = row["seeds"]
        assert row["updates_per_iteration"] == 3 and row["num_envs"] == 2
        assert row["updates_per_s"] == pytest.approx(seeds * 3 * 4 / row["median_chunk_s"])
        assert row["env_steps_per_s"] == pytest.approx(seeds * 2 * 4 / row["median_chunk_s"])
        assert row["spread_s"] >= 0 and row["first_call_s"] > 0
