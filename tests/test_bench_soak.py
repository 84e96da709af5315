"""experiments/bench/soak.py: the growth/drift judgement and a tiny end-to-end soak."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from experiments.bench import SUBCOMMANDS, soak


def test_growing_memory_is_flagged():
    # 100 MiB + 2 MiB per chunk over 30 chunks: medians of 5 chunks at k = 2 and k = 27.
    rss = [100.0 + 2.0 * k for k in range(30)]
    result = soak.analyze(rss, [1000.0] * 30, warmup_chunks=0, window=5)
    memory = result["memory"]
    assert memory["first_mib"] == pytest.approx(104.0)
    assert memory["last_mib"] == pytest.approx(154.0)
    assert memory["growth_mib"] == pytest.approx(50.0)
    assert memory["slope_mib_per_chunk"] == pytest.approx(2.0)
    assert memory["late_slope_mib_per_chunk"] == pytest.approx(2.0)
    assert memory["fitted_growth_mib"] == pytest.approx(58.0)
    assert not memory["pass"]
    assert result["throughput"]["pass"] and result["throughput"]["drift_pct"] == 0.0


def test_slow_leak_under_noise_is_flagged():
    # 0.5 MiB per chunk under +-3 MiB noise: the last/first medians may look small
    # per chunk, but 200 chunks add ~100 MiB.
    rng = np.random.default_rng(0)
    rss = list(800.0 + 0.5 * np.arange(200) + rng.uniform(-3, 3, 200))
    result = soak.analyze(rss, [1.0] * 200)
    assert result["memory"]["slope_mib_per_chunk"] == pytest.approx(0.5, abs=0.02)
    assert not result["memory"]["pass"]


def test_flat_memory_and_steady_throughput_pass():
    rng = np.random.default_rng(1)
    rss = list(900.0 + rng.uniform(-2, 2, 100))
    speed = list(1e5 * (1 + rng.uniform(-0.05, 0.05, 100)))
    result = soak.analyze(rss, speed, warmup_chunks=3, window=10)
    assert result["memory"]["pass"] and result["throughput"]["pass"]
    assert result["chunks_compared"] == 97 and result["window"] == 10


def test_warmup_is_dropped_and_slowdown_is_flagged():
    # A slow first (compiling) chunk must not count; then 100 -> 85 steps/s is -15 %.
    speed = [1.0] + [100.0] * 10 + [85.0] * 10
    result = soak.analyze([500.0] * 21, speed, warmup_chunks=1, window=5)
    assert result["throughput"]["first_steps_per_s"] == 100.0
    assert result["throughput"]["drift_pct"] == pytest.approx(-15.0)
    assert not result["throughput"]["pass"]
    faster = soak.analyze([500.0] * 21, [1.0] + [100.0] * 10 + [130.0] * 10, warmup_chunks=1)
    assert faster["throughput"]["pass"]  # speeding up is not a degradation


def test_analyze_refuses_bad_series():
    with pytest.raises(ValueError, match="differ in length"):
        soak.analyze([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="at least 2 chunks"):
        soak.analyze([1.0], [1.0])


def test_rss_is_plausible():
    # An independent reading: this process holds numpy and JAX, so tens of MiB at least.
    assert 10.0 < soak.rss_mib() <= soak.peak_rss_mib() + 1.0


def test_tiny_soak_reports_every_field(tmp_path, capsys):
    assert SUBCOMMANDS["soak"] == "experiments.bench.soak"
    parser = argparse.ArgumentParser()
    soak.add_arguments(parser)
    args = parser.parse_args(
        ["--env", "grid10", "--total-steps", "2048", "--num-envs", "16", "--iterations", "16",
         "--hidden-sizes", "32,32", "--warmup-chunks", "1", "--window", "2",
         "--out", str(tmp_path)]
    )  # fmt: skip
    result = soak.run(args)
    assert result["chunks"] == 8 and len(result["per_chunk"]) == 8
    assert result["steps_per_chunk"] == 256 and result["hidden_sizes"] == [32, 32]
    for row in result["per_chunk"]:
        assert row["rss_mib"] > 0 and row["env_steps_per_s"] > 0
    assert result["chunks_compared"] == 7 and result["window"] == 2
    for key in ("growth_mib", "slope_mib_per_chunk", "pass"):
        assert key in result["memory"]
    for key in ("drift_pct", "first_steps_per_s", "last_steps_per_s", "pass"):
        assert key in result["throughput"]
    assert "drift_pct" in result["throughput_cpu"]
    assert result["pass"] == (result["memory"]["pass"] and result["throughput"]["pass"])
    assert (tmp_path / "metrics.csv").is_file()
    out = capsys.readouterr().out
    assert "memory:" in out and "throughput:" in out
