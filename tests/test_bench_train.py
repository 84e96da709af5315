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


def test_teacher_rows_and_options_reach_the_worker():
    """`--teacher-weights 0,1` gives rows without and with the teacher from one worker;
    the batch, teacher and robot options are passed on to the worker's command line."""
    args = _args(
        ["--env", "e1", "--seeds", "1", "--num-envs", "4", "--iterations", "2", "--chunks",
         "1", "--teacher-weights", "0,1", "--teacher-envs", "1", "--teacher-horizon", "1",
         "--batch-size", "16", "--rays", "7", "--range-rate"]
    )  # fmt: skip
    rows = bench_train._worker(args)["rows"]
    assert [r["teacher_weight"] for r in rows] == [0.0, 1.0]
    passed = bench_train._passed_on(args)
    for flag in ("--teacher-weights", "0,1", "--teacher-horizon", "1", "--batch-size", "16"):
        assert flag in passed
    assert passed[passed.index("--rays") + 1] == "7" and "--range-rate" in passed
    assert bench_train._passed_on(_args(["--no-range-rate"]))[-1] == "--no-range-rate"


def test_learning_rate_end_rows_and_their_option():
    """`--learning-rate-ends none,1e-5` gives a constant-rate row and an annealed one from
    one worker, and reaches the worker's command line; a bad value is refused."""
    args = _args(
        ["--env", "grid10", "--seeds", "1", "--num-envs", "2", "--iterations", "2",
         "--chunks", "1", "--learning-rate-ends", "none,1e-5"]
    )  # fmt: skip
    rows = bench_train._worker(args)["rows"]
    assert [r["learning_rate_end"] for r in rows] == [None, 1e-5]
    passed = bench_train._passed_on(args)
    assert passed[passed.index("--learning-rate-ends") + 1] == "none,1e-5"
    for bad in ("fast", ""):
        with pytest.raises(ValueError, match="learning-rate-ends"):
            bench_train.learning_rate_ends(bad)


def test_train_shield_rows_and_their_option():
    """`--train-shields off,act` gives a row without the training safety layer and one
    acting through it from one worker, and reaches the worker; a bad mode is refused."""
    args = _args(
        ["--env", "e1", "--seeds", "1", "--num-envs", "4", "--iterations", "2",
         "--chunks", "1", "--train-shields", "off,act"]
    )  # fmt: skip
    rows = bench_train._worker(args)["rows"]
    assert [r["train_shield"] for r in rows] == ["off", "act"]
    passed = bench_train._passed_on(args)
    assert passed[passed.index("--train-shields") + 1] == "off,act"
    for bad in ("on", ""):
        with pytest.raises(ValueError, match="train-shields"):
            bench_train.train_shields(bad)
