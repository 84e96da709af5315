"""The notebooks and `experiments.outputs`: every notebook executes on quick runs' outputs.

Two `--quick` grid runs (NDDQN with two seeds, DQN with one) are trained in
subprocesses once per module; each notebook then runs in a fresh Jupyter kernel
(nbclient) with `NDDQN_RUN_DIR` pointing at them and must finish without a cell
error and write its figures. The reading helpers are tested on hand-written files.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from experiments import figures, outputs

REPO = Path(__file__).resolve().parents[1]

METRIC_FIELDS = ("chunk", "seed", "env_steps", "mean_return", "moving_success")


def _write_run(
    path: Path, algo: str, returns: dict[int, list[float]], outcomes=("success",)
) -> Path:
    """A minimal run directory: config.json, metrics.csv, episodes.csv, eval.json."""
    path.mkdir(parents=True)
    (path / "config.json").write_text(
        json.dumps({"experiment": "test", "env": "grid10", "algo": algo, "run": {}})
    )
    lines = [",".join(METRIC_FIELDS)]
    for seed, values in returns.items():
        for chunk, value in enumerate(values, start=1):
            lines.append(f"{chunk},{seed},{100 * chunk},{value},")
    (path / "metrics.csv").write_text("\n".join(lines) + "\n")
    episodes = ["seed,episode,env_steps,return,length,outcome"]
    for seed in returns:
        for k, outcome in enumerate(outcomes, start=1):
            episodes.append(f"{seed},{k},{10 * k},{float(k)},5,{outcome}")
    (path / "episodes.csv").write_text("\n".join(episodes) + "\n")
    per_seed = [{"success_rate": 0.5, "mean_return": 1.0, "time_s": None} for _ in returns]
    (path / "eval.json").write_text(json.dumps({"per_seed": per_seed, "converged_at": [None]}))
    return path


# -- the reading helpers ------------------------------------------------------------


def test_read_csv_numbers_strings_and_empty_cells(tmp_path):
    path = tmp_path / "x.csv"
    path.write_text("a,b,c\n1,2.5,collision\n3,,success\n")
    columns = outputs.read_csv(path)
    np.testing.assert_array_equal(columns["a"], [1.0, 3.0])
    assert columns["a"].dtype == np.float64
    assert columns["b"][0] == 2.5 and math.isnan(columns["b"][1])
    assert list(columns["c"]) == ["collision", "success"]


def test_moving_average_hand_computed():
    np.testing.assert_allclose(outputs.moving_average([1, 2, 3, 4], 2), [1, 1.5, 2.5, 3.5])
    np.testing.assert_allclose(outputs.moving_average([2, 4], 5), [2, 3])
    with pytest.raises(ValueError, match="window"):
        outputs.moving_average([1.0], 0)


def test_find_runs_parent_glob_and_newest(tmp_path):
    first = _write_run(tmp_path / "grid" / "a", "nddqn", {0: [1.0]})
    second = _write_run(tmp_path / "grid" / "b", "dqn", {0: [1.0]})
    os.utime(first / "config.json", (1, 1))  # a is the older run
    (second / "checkpoints").mkdir()
    assert outputs.find_runs(tmp_path) == [first.resolve(), second.resolve()]
    assert outputs.find_runs(str(tmp_path / "grid" / "*")) == [first.resolve(), second.resolve()]
    assert outputs.find_runs(first) == [first.resolve()]
    assert outputs.resolve_run(tmp_path) == second.resolve()
    assert [r.algo for r in outputs.load_runs([first, second])] == ["nddqn", "dqn"]


def test_empty_or_missing_directory_raises_a_clear_error(tmp_path, monkeypatch):
    empty = tmp_path / "empty"
    empty.mkdir()
    for spec in (empty, tmp_path / "missing", str(tmp_path / "nothing*")):
        with pytest.raises(outputs.RunNotFoundError, match="no run found in .*experiments.grid"):
            outputs.find_runs(spec)
    monkeypatch.setenv(outputs.ENV_VAR, str(empty))
    with pytest.raises(FileNotFoundError, match="no run found"):
        outputs.select_runs()
    with pytest.raises(outputs.RunNotFoundError, match="not a run directory"):
        outputs.Run(empty)


def test_select_runs_env_var_and_ablation_default(tmp_path, monkeypatch):
    run = _write_run(tmp_path / "x", "nddqn", {0: [1.0]})
    monkeypatch.setenv(outputs.ENV_VAR, str(run))
    assert [r.path for r in outputs.select_runs()] == [run.resolve()]
    monkeypatch.delenv(outputs.ENV_VAR)
    old = _write_run(tmp_path / "ablation" / "t0" / "nddqn", "nddqn", {0: [1.0]})
    new_a = _write_run(tmp_path / "ablation" / "t1" / "nddqn", "nddqn", {0: [1.0]})
    new_b = _write_run(tmp_path / "ablation" / "t1" / "dqn", "dqn", {0: [1.0]})
    os.utime(old.parent, (1, 1))
    chosen = outputs.select_runs(default=tmp_path / "ablation")
    assert sorted(r.path for r in chosen) == sorted([new_a.resolve(), new_b.resolve()])


def test_seed_curves_band_and_steps_to_threshold(tmp_path):
    # seed 0 reaches 5 at chunk 2 but falls back, stays from chunk 4; seed 1 stops
    # early (one chunk fewer) and never gets there.
    run = outputs.Run(_write_run(tmp_path / "r", "nddqn", {0: [1, 5, 2, 6], 1: [0, 1, 2]}))
    x, values = outputs.seed_curves(run)
    np.testing.assert_array_equal(x, [100, 200, 300, 400])
    assert values.shape == (2, 4) and math.isnan(values[1, 3])
    stats = outputs.band(values)
    np.testing.assert_allclose(stats["mean"], [0.5, 3.0, 2.0, 6.0])
    np.testing.assert_allclose(stats["std"], [0.5, 2.0, 0.0, 0.0])
    np.testing.assert_array_equal(stats["n"], [2, 2, 2, 1])
    steps = outputs.steps_to_threshold(run, 5.0)
    assert steps[0] == 400 and math.isnan(steps[1])
    assert outputs.final_values(run) == [6.0, 2.0]
    row = outputs.summary_row([run], 5.0)
    assert row["seeds"] == 2 and row["reached"] == 1
    assert row["final_return"] == (4.0, pytest.approx(math.sqrt(8)), 2)
    table = outputs.markdown_table({"NDDQN": row}, 5.0)
    assert "| NDDQN | 2 | 4 ± 2.83 |" in table and "| 400 | 1/2 |" in table


def test_study_threshold_comes_from_the_ablation_json(tmp_path):
    study = tmp_path / "study"
    runs = [
        outputs.Run(_write_run(study / name, name, {0: [1.0]})) for name in ("nddqn", "dqn")
    ]
    (study / "ablation.json").write_text(json.dumps({"return_threshold": 350.0}))
    assert outputs.study_threshold(runs) == 350.0
    # No ablation.json: the runner's default for the env (grid: 100).
    lone = outputs.Run(_write_run(tmp_path / "lone" / "nddqn", "nddqn", {0: [1.0]}))
    assert lone.env_name.startswith("grid")
    assert outputs.study_threshold([lone]) == 100.0
    with pytest.raises(ValueError, match="different return thresholds"):
        outputs.study_threshold([*runs, lone])


def test_episode_curves_success_moving_average(tmp_path):
    outcomes = ("collision", "success", "success", "timeout")
    run = outputs.Run(_write_run(tmp_path / "r", "dqn", {3: [0.0]}, outcomes))
    episode, success = outputs.episode_curves(run, "success", window=2)
    np.testing.assert_array_equal(episode, [1, 2, 3, 4])
    np.testing.assert_allclose(success[0], [0.0, 0.5, 1.0, 0.5])
    assert math.isnan(outputs.eval_values(run, "time_s")[0])


# -- the notebooks on real quick runs -------------------------------------------------


@pytest.fixture(scope="module")
def quick_runs(tmp_path_factory):
    """runs/grid/{nddqn,dqn}: two quick grid10 runs trained side by side."""
    root = tmp_path_factory.mktemp("nb") / "runs"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    jobs = {
        "nddqn": ["--seeds", "2"],
        "dqn": ["--algo", "dqn"],
    }
    procs = {
        name: subprocess.Popen(
            [sys.executable, "-m", "experiments.grid", "--quick", "--no-progress"]
            + extra
            + ["--out", str(root / "grid" / name)],
            cwd=REPO,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for name, extra in jobs.items()
    }
    for name, proc in procs.items():
        out, _ = proc.communicate(timeout=300)
        assert proc.returncode == 0, f"quick {name} run failed:\n{out[-3000:]}"
    return root


def _execute(name: str, run_dir: Path, fig_dir: Path):
    for module in ("nbformat", "nbclient", "ipykernel"):
        pytest.importorskip(module)
    return figures.execute(name, run_dir, fig_dir)


EXPECTED = {
    "reward_curves": ["reward_curves_grid10.png", "episode_curves_grid10.png"],
    "paths": ["paths_grid10.png", "paths_nddqn_grid10_nddqn.png", "paths_dqn_grid10_dqn.png"],
    "ablation": ["ablation_table.md", "ablation_curves.png", "ablation_final.png"],
}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_notebook_executes_on_quick_runs(name, quick_runs, tmp_path, monkeypatch):
    notebook = _execute(name, quick_runs, tmp_path / "figures")
    for filename in EXPECTED[name]:
        path = tmp_path / "figures" / filename
        assert path.is_file() and path.stat().st_size > 0, f"{name} did not write {filename}"
    texts = [
        str(out.get("text", "")) + json.dumps(out.get("data", {}))
        for cell in notebook.cells
        if cell.cell_type == "code"
        for out in cell.get("outputs", [])
    ]
    assert any("nddqn" in t and "dqn" in t for t in texts), "the run table was not shown"
    if name == "ablation":
        table = (tmp_path / "figures" / "ablation_table.md").read_text()
        assert "| NDDQN | 2 |" in table and "| DQN | 1 |" in table


def test_notebook_on_empty_directory_fails_clearly(tmp_path, monkeypatch):
    nbclient = pytest.importorskip("nbclient")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(nbclient.exceptions.CellExecutionError) as info:
        _execute("reward_curves", empty, tmp_path / "figures")
    message = str(info.value)
    assert "RunNotFoundError" in message and f"no run found in {empty}" in message
