"""experiments/bench/sweep.py: what it refuses before it trains anything."""

from __future__ import annotations

import pytest

from experiments.bench import SUBCOMMANDS
from experiments.bench import __main__ as bench_main


def test_sweep_bench_is_registered():
    assert SUBCOMMANDS["sweep"] == "experiments.bench.sweep"


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--sweep", "double=0,1"], "switch, shape or step count"),
        (["--sweep", "learning_rate"], "expected FIELD=V1,V2"),
        (["--seeds", "0"], "--seeds must be >= 1"),
        (["--env", "nowhere"], "nowhere"),
    ],
)
def test_sweep_bench_refuses_bad_options(argv, message, capsys):
    with pytest.raises(SystemExit) as err:
        bench_main.main(["sweep", *argv])
    assert message in str(err.value) + capsys.readouterr().err
