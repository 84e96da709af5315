"""`python -m experiments.bench train`'s device sweep: its rows, `--dw-layout` and
`--updates-per-iteration` (the `--peers` mode is tested in test_bench_peers.py)."""

from __future__ import annotations

import argparse
import contextlib

import pytest

from experiments.bench import learner
from experiments.bench import train as bench_train
from nddqn_jax import networks


def _args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    bench_train.add_arguments(parser)
    return parser.parse_args(argv)


@pytest.mark.parametrize(
    "text, message",
    [
        ("copied,bogus", "is not one of"),
        ("autodiff,autodiff", "at most once"),
        (",", "one or both"),
    ],
)
def test_bad_dw_layout_is_refused_by_the_parser(text, message, capsys):
    with pytest.raises(SystemExit):
        _args(["--dw-layout", text])
    assert message in capsys.readouterr().err


def test_rows_per_layout_with_the_autodiff_agent_traced_under_autodiff_dw(monkeypatch):
    # A spy in place of autodiff_dw counts the layers traced while it is active: the
    # autodiff agent must be compiled inside it (else it would silently time the
    # library's backward twice), the copied agent outside it.
    traced = {"inside": 0}

    @contextlib.contextmanager
    def spy():
        own = networks._matmul

        def counting(x, w):
            traced["inside"] += 1
            return x @ w

        networks._matmul = counting
        try:
            yield
        finally:
            networks._matmul = own

    monkeypatch.setattr(learner, "autodiff_dw", spy)
    args = _args(
        ["--env", "grid10", "--seeds", "1", "--num-envs", "2", "--iterations", "4",
         "--chunks", "2", "--updates-per-iteration", "3", "--dw-layout", "copied,autodiff"]
    )  # fmt: skip
    rows = bench_train._worker(args)["rows"]
    assert [r["dw_layout"] for r in rows] == ["copied", "autodiff"]
    # Every layer of the autodiff agent's forward passes went through the spy.
    assert traced["inside"] > 0
    for row in rows:
        assert row["updates_per_iteration"] == 3 and row["num_envs"] == 2
        assert row["updates_per_s"] == pytest.approx(3 * 4 / row["median_chunk_s"])
        assert row["env_steps_per_s"] == pytest.approx(2 * 4 / row["median_chunk_s"])
