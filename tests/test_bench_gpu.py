"""experiments/bench/gpu.py: its rows, its budget and its skip reasons, at tiny sizes on CPU."""

from __future__ import annotations

import argparse

import pytest

from experiments.bench import SUBCOMMANDS, gpu


def _args(**overrides) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    gpu.add_arguments(parser)
    args = parser.parse_args([])
    tiny = dict(envs="grid10", num_envs="4,8", steps=5, repeats=1, train_env="grid10",
                train_num_envs="4", iterations=10, updates=1, stop_args="none")  # fmt: skip
    for name, value in {**tiny, **overrides}.items():
        setattr(args, name, value)
    return args


def test_registered():
    assert SUBCOMMANDS["gpu"] == "experiments.bench.gpu"


def test_rows_on_the_visible_device():
    result = gpu.run(_args())
    env_rows = [r for r in result["rows"] if r["kind"] == "env"]
    (train,) = [r for r in result["rows"] if r["kind"] == "train"]
    assert [(r["env"], r["num_envs"]) for r in env_rows] == [("grid10", 4), ("grid10", 8)]
    for r in env_rows:
        assert r["env_steps_per_s"] == pytest.approx(r["num_envs"] * 5 / r["median_s"])
    assert train["updates_per_s"] > 0 and train["num_envs"] == 4
    assert result["device"]["backend"] == "cpu" and result["skipped"] == []
    assert result["stop_rule"] is None


def test_an_empty_budget_runs_nothing_and_says_so():
    result = gpu.run(_args(budget_s=0.0, stop_args="--quick"))
    assert result["rows"] == [] and result["stop_rule"] is None
    assert {(s["kind"], s.get("num_envs"), s["why"]) for s in result["skipped"]} == {
        ("env", 4, "budget"), ("env", 8, "budget"), ("train", 4, "budget"),
        ("stop-rule", None, "budget"),
    }  # fmt: skip


def test_a_slow_call_stops_the_env_growing():
    skipped: list[dict] = []
    rows = gpu._env_rows(_args(max_call_s=0.0), gpu.Budget(1e9), skipped)
    assert [r["num_envs"] for r in rows] == [4]
    assert len(skipped) == 1 and skipped[0]["num_envs"] == 8 and "N=4" in skipped[0]["why"]


def test_the_stop_rule_row_reports_a_timeout():
    row = gpu.stop_rule_row("--quick", timeout_s=0.05)
    assert row["timed_out"] and row["kind"] == "stop-rule"


def test_bad_mode_is_refused():
    with pytest.raises(ValueError, match="kinematic or dynamic"):
        gpu._parse_envs("e1:fast")
