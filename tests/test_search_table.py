"""The shared columns of RESULTS.md's configuration-search tables, on hand-made files."""

from __future__ import annotations

import json

from experiments import search_table


def _write(folder, stem, *, stopped_by, steps, train_s, wall_s, successes):
    evaluation = {
        "stopped_by": stopped_by,
        "train_env_steps": steps,
        "train_wall_s": train_s,
        "noise": {"pooled": {"successes": successes, "episodes": 50}},
    }
    config = {"agent": {"updates_per_iteration": 2, "batch_size": 64, "num_envs": 16}}
    (folder / f"{stem}_eval.json").write_text(json.dumps(evaluation))
    (folder / f"{stem}_config.json").write_text(json.dumps(config))
    (folder / f"{stem}_time.txt").write_text(f"{wall_s}\n")


def test_common_cells_of_two_runs_by_hand(tmp_path):
    _write(tmp_path, "u2_s0", stopped_by="greedy_stop", steps=800_000, train_s=100.0,
           wall_s=10.0, successes=45)  # fmt: skip
    _write(tmp_path, "u2_s1", stopped_by="budget", steps=1_200_000, train_s=140.0,
           wall_s=20.0, successes=50)  # fmt: skip
    # Another configuration, whose name starts the same: not read.
    _write(tmp_path, "u2b_s0", stopped_by="budget", steps=1, train_s=1.0, wall_s=1.0,
           successes=0)  # fmt: skip
    runs = search_table.read_runs(tmp_path, "u2")
    assert runs.times == [10.0, 20.0]
    # 2 x 64 / 16 = 8 samples per env step; 1 of 2 stopped; mean 1.0M steps and 120 s;
    # end to end 15 s, half width t(0.975, 1) = 12.706 x 7.071 / 1.414 = 63.5.
    assert search_table.common_cells(runs) == ["8", "1/2", "1000k", "120", "15 ± 64"]
    assert search_table.pooled_success(e["noise"] for e in runs.evals) == "0.950"
    assert search_table.read_runs(tmp_path, "none").evals == []
