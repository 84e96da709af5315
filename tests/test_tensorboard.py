"""`--tensorboard`: the per-chunk metrics as event files, equal to metrics.csv's values.

The event files are read back from their protobuf records (`nddqn_jax.tensorboard.
read_scalars`, CRCs checked), not through TensorBoard. Scalars are float32 in the
event format, so they equal metrics.csv's values rounded to float32.
"""

from __future__ import annotations

import csv
import math
import sys

import jax
import numpy as np
import pytest
from shared_runs import quick_grid_run

from experiments import ablation, common, defaults, grid
from nddqn_jax import tensorboard

pytest.importorskip("tensorboardX")

LISTED = (
    "mean_return", "success_rate", "moving_success", "collision_rate", "timeout_rate",
    "loss", "mean_abs_td", "epsilon", "beta", "env_steps_per_s",
)  # fmt: skip


def _f32(text: str) -> float:
    return float(np.float32(float(text)))


def test_event_files_hold_the_metrics_csv_values(tmp_path_factory):
    run = quick_grid_run(tmp_path_factory)
    with (run / "metrics.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) >= 2
    written = tensorboard.read_run(run)
    assert sorted(written) == [0]  # one directory per seed: tensorboard/seed_0
    scalars = written[0]
    assert set(LISTED) <= set(scalars) and set(scalars) == set(tensorboard.scalar_fields())
    steps = [int(r["env_steps"]) for r in rows]
    for field in scalars:
        points = scalars[field]
        assert [step for step, _ in points] == steps, field
        for (_, value), row in zip(points, rows, strict=True):
            assert tensorboard.same_value(value, _f32(row[field])), (field, value, row[field])
    # Not all NaN: the quick run learns (loss) and finishes episodes (return).
    assert any(math.isfinite(v) for _, v in scalars["loss"])
    assert any(math.isfinite(v) for _, v in scalars["mean_return"])


def test_a_resumed_run_hides_the_steps_it_writes_again(tmp_path):
    rows = lambda steps, value: [  # noqa: E731
        {"chunk": k, "seed": 2, "env_steps": s, "loss": value + s} for k, s in enumerate(steps)
    ]
    with tensorboard.ChunkScalars(tmp_path, fields=("loss",)) as first:
        first(1, rows([10, 20, 30, 40], 0.0))
    # Interrupted after 40, resumed from a checkpoint at 20: chunks 30, 40 come again.
    with tensorboard.ChunkScalars(tmp_path, fields=("loss",)) as second:
        second(3, rows([30, 40, 50], 0.5))
    points = tensorboard.read_scalars(tensorboard.seed_dir(tmp_path, 2))["loss"]
    assert points == [(10, 10.0), (20, 20.0), (30, 30.5), (40, 40.5), (50, 50.5)]


def test_every_experiment_has_the_option():
    for parser in (
        common.build_parser(defaults.E1, ""),
        common.build_parser(defaults.grid_defaults(10), "", grid._add_options),
        ablation.build_parser(),
    ):
        assert parser.parse_args(["--tensorboard"]).tensorboard is True
        assert parser.parse_args([]).tensorboard is False


def test_without_tensorboardx_it_is_a_one_line_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "tensorboardX", None)  # import raises ImportError
    devices = ["--devices", str(jax.local_device_count())]
    for main, argv in (
        (grid.cli, ["--quick", "--no-progress", "--tensorboard", "--out", str(tmp_path / "g")]),
        (ablation.main, ["--env", "grid10", "--quick", "--configs", "nddqn", "--tensorboard",
                         "--no-progress", "--out", str(tmp_path / "a")]),
    ):  # fmt: skip
        assert main([*argv, *devices]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: --tensorboard needs the tensorboardX package")
        assert err.count("\n") == 1
    assert not (tmp_path / "g" / "metrics.csv").exists()
