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

from experiments import curves, figures, outputs

REPO = Path(__file__).resolve().parents[1]

# metrics.csv's columns as nddqn_jax.train.METRIC_FIELDS writes them (not imported: JAX).
METRIC_FIELDS = (
    "chunk", "seed", "env_steps", "num_updates", "episodes", "total_episodes", "mean_return",
    "mean_length", "success_rate", "collision_rate", "timeout_rate", "moving_success", "loss",
    "mean_abs_td", "epsilon", "beta", "wall_s", "env_steps_per_s",
)  # fmt: skip


def _write_run(
    path: Path,
    algo: str,
    returns: dict[int, list[float]],
    outcomes=("success",),
    *,
    env: str = "grid10",
    budget: int | None = None,
    quick: bool | None = None,
    success: dict[int, list[float]] | None = None,
    paths: bool = False,
) -> Path:
    """A run directory as experiments.common writes one: config.json, metrics.csv,
    episodes.csv, eval.json and (`paths=True`) eval_paths.npz.

    `returns` / `success`: per seed, the chunk mean return / moving success rate;
    `budget` is config.json's run.total_env_steps (left out if None), `quick` its
    "quick" flag (left out if None).
    """
    path.mkdir(parents=True)
    # As the experiments write it: the reward preset recorded beside the overrides.
    config = {"experiment": "test", "env": env, "env_overrides": {}, "algo": algo,
              "reward": "shaped", "run": {}}  # fmt: skip
    if budget is not None:
        config["run"] = {"total_env_steps": budget, "success_threshold": 0.9}
    if quick is not None:
        config["quick"] = quick
    (path / "config.json").write_text(json.dumps(config))
    lines = [",".join(METRIC_FIELDS)]
    for seed, values in returns.items():
        rates = (success or {}).get(seed, [""] * len(values))
        for chunk, (value, rate) in enumerate(zip(values, rates, strict=True), start=1):
            row = dict.fromkeys(METRIC_FIELDS, "")
            row.update(chunk=chunk, seed=seed, env_steps=100 * chunk, episodes=3)
            row.update(mean_return=value, moving_success=rate)
            lines.append(",".join(str(row[f]) for f in METRIC_FIELDS))
    (path / "metrics.csv").write_text("\n".join(lines) + "\n")
    episodes = ["seed,episode,env_steps,return,length,outcome"]
    for seed in returns:
        for k, outcome in enumerate(outcomes, start=1):
            episodes.append(f"{seed},{k},{10 * k},{float(k)},5,{outcome}")
    (path / "episodes.csv").write_text("\n".join(episodes) + "\n")
    per_seed = [{"success_rate": 0.5, "mean_return": 1.0, "time_s": None} for _ in returns]
    converged = [None] * len(returns)
    (path / "eval.json").write_text(json.dumps({"per_seed": per_seed, "converged_at": converged}))
    if paths:  # two greedy episodes per seed along row y = 1.5 of the map: a success, a crash
        steps = np.linspace(1.5, 6.5, 6)
        poses = np.full((len(returns), 8, 2, 3), np.nan)
        poses[:, :6, :, 0] = steps[None, :, None]
        poses[:, :6, :, 1:] = [1.5, 0.0]
        outcome = np.tile([0, 1], (len(returns), 1))
        np.savez_compressed(path / "eval_paths.npz", poses=poses, outcome=outcome)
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
    np.testing.assert_allclose(curves.moving_average([1, 2, 3, 4], 2), [1, 1.5, 2.5, 3.5])
    np.testing.assert_allclose(curves.moving_average([2, 4], 5), [2, 3])
    with pytest.raises(ValueError, match="window"):
        curves.moving_average([1.0], 0)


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
    stats = curves.band(values)
    np.testing.assert_allclose(stats["mean"], [0.5, 3.0, 2.0, 6.0])
    np.testing.assert_allclose(stats["std"], [0.5, 2.0, 0.0, 0.0])
    np.testing.assert_array_equal(stats["n"], [2, 2, 2, 1])
    # The ablation runner's definitions (experiments.stats), hand-computed: the 5-chunk
    # moving mean return of seed 0 is 1, 3, 8/3, 3.5 (reaches 3 at chunk 2, env step
    # 200); seed 1's is 0, 0.5, 1 (never). Final return: the last 10 % of 4 (3) chunks,
    # at least one, so the last chunk.
    steps = outputs.steps_to_threshold(run, 3.0)
    assert steps[0] == 200 and math.isnan(steps[1])
    assert outputs.final_returns(run) == [6.0, 2.0]
    assert outputs.final_values(run) == [6.0, 2.0]
    row = outputs.summary_row([run], 3.0)
    assert row["seeds"] == 2 and row["reached"] == 1
    assert row["final_return"] == [6.0, 2.0]
    table = outputs.markdown_table({"NDDQN": row}, 3.0)
    # mean ± 95 % t-interval: 4 ± 12.71 * sqrt(8) / sqrt(2)
    assert "| NDDQN | 2 | 4 ± 25 |" in table, table
    assert "(1/2 reached, 1 not reached)" in table, table


def test_study_threshold_comes_from_the_ablation_json(tmp_path):
    study = tmp_path / "study"
    runs = [outputs.Run(_write_run(study / name, name, {0: [1.0]})) for name in ("nddqn", "dqn")]
    (study / "ablation.json").write_text(json.dumps({"return_threshold": 350.0}))
    assert outputs.study_threshold(runs) == 350.0
    # No ablation.json: the runner's default for the env and reward (grid, shaped: 50).
    lone = outputs.Run(_write_run(tmp_path / "lone" / "nddqn", "nddqn", {0: [1.0]}))
    assert lone.env_name.startswith("grid") and lone.reward == "shaped"
    assert outputs.study_threshold([lone]) == 50.0
    with pytest.raises(ValueError, match="different return thresholds"):
        outputs.study_threshold([*runs, lone])


def test_episode_curves_success_moving_average(tmp_path):
    outcomes = ("collision", "success", "success", "timeout")
    run = outputs.Run(_write_run(tmp_path / "r", "dqn", {3: [0.0]}, outcomes))
    episode, success = outputs.episode_curves(run, "success", window=2)
    np.testing.assert_array_equal(episode, [1, 2, 3, 4])
    np.testing.assert_allclose(success[0], [0.0, 0.5, 1.0, 0.5])
    assert math.isnan(outputs.eval_values(run, "time_s")[0])


def test_display_names_and_colours_follow_the_presets_and_legacy_names():
    for algo, label in (("nddqn", "NDDQN"), ("no-nstep", "\u2212N-step"), ("no-per", "\u2212PER"),
                        ("no-double", "\u2212DQL"), ("dqn", "DQN"), ("ppo", "PPO")):  # fmt: skip
        assert outputs.display_name(algo) == label
        assert outputs.colour_of(label) is not None and outputs.colour_of(algo) is not None
    # Runs written before the rename keep their label and colour.
    for legacy, algo in (("-N-step", "no-nstep"), ("-PER", "no-per"), ("-DQL", "no-double")):
        assert outputs.display_name(legacy) == outputs.display_name(algo)
        assert outputs.colour_of(legacy) == outputs.colour_of(algo)
    assert len(set(outputs.COLOURS.values())) == len(outputs.COLOURS)
    assert outputs.display_name("my-algo") == "my-algo" and outputs.colour_of("my-algo") is None


def _mixed_runs(root: Path) -> dict[str, outputs.Run]:
    """grid10 NDDQN at 300k (two run directories), a quick grid10 NDDQN, a grid20 NDDQN,
    a grid10 DQN, and -PER under its legacy and its new name."""
    specs = {
        "a": ("nddqn", "grid10", 300_000, False),
        "b": ("nddqn", "grid10", 300_000, False),
        "smoke": ("nddqn", "grid10", 4096, True),
        "big": ("nddqn", "grid20", 300_000, False),
        "dqn": ("dqn", "grid10", 300_000, False),
        "per_old": ("-PER", "grid10", 300_000, False),
        "per_new": ("no-per", "grid10", 300_000, False),
    }
    return {
        name: outputs.Run(
            _write_run(root / name, algo, {0: [1.0, 2.0]}, env=env, budget=budget, quick=quick)
        )
        for name, (algo, env, budget, quick) in specs.items()
    }


def test_runs_of_different_env_algo_budget_or_quick_are_never_pooled(tmp_path):
    runs = _mixed_runs(tmp_path)
    groups = outputs.group_runs(runs.values())
    by_label = {g.label: sorted(r.path.name for r in g.runs) for g in groups}
    assert by_label == {
        "NDDQN · grid10 · 300k steps": ["a", "b"],  # same key: pooled
        "NDDQN · grid10 · 4096 steps · quick": ["smoke"],
        "NDDQN · grid20 · 300k steps": ["big"],
        "\u2212PER · grid10 · 300k steps": ["per_new", "per_old"],  # legacy name = new name
        "DQN · grid10 · 300k steps": ["dqn"],
    }
    # Preset order (NDDQN, its ablations, DQN), first appearance within an algorithm.
    assert [g.key.algo for g in groups] == ["nddqn", "nddqn", "nddqn", "no-per", "dqn"]
    nddqn = [g for g in groups if g.key.algo == "nddqn"]
    assert len({g.linestyle for g in nddqn}) == 3 and {g.colour for g in nddqn} == {"tab:blue"}
    assert [g.seeds for g in groups] == [2, 1, 1, 2, 1]
    for group in groups:
        assert len({outputs.pool_key(run) for run in group.runs}) == 1
    # Only what differs is named: one env and budget, so the label is the algorithm.
    same = outputs.group_runs([runs["a"], runs["b"], runs["dqn"]])
    assert [g.label for g in same] == ["NDDQN", "DQN"]
    quick = outputs.group_runs([runs["a"], runs["smoke"]])
    assert [g.label for g in quick] == ["NDDQN · 300k steps", "NDDQN · 4096 steps · quick"]
    assert [g.key.algo for g in outputs.group_runs(runs.values(), order=["dqn"])][0] == "dqn"
    table = outputs.describe_groups(groups)
    assert "| NDDQN · grid10 · 4096 steps · quick | grid10 | nddqn | 4096 | True | 1 | 1 |" in table
    assert outputs.steps_text(1_500_000) == "1.5M steps" and outputs.steps_text(None) == "? steps"


def test_runs_on_different_maps_are_not_pooled(tmp_path):
    plain = outputs.Run(_write_run(tmp_path / "plain", "nddqn", {0: [1.0]}, budget=1000))
    custom = _write_run(tmp_path / "custom", "nddqn", {0: [1.0]}, budget=1000)
    config = json.loads((custom / "config.json").read_text())
    config["env_overrides"] = {"map_path": "/somewhere/maze.txt"}
    (custom / "config.json").write_text(json.dumps(config))
    labels = [g.label for g in outputs.group_runs([plain, outputs.Run(custom)])]
    assert labels == ["NDDQN · default env", "NDDQN · map maze.txt"]


# -- the notebooks on real quick runs -------------------------------------------------


@pytest.fixture(scope="module")
def quick_runs(tmp_path_factory):
    """runs/grid/{nddqn,dqn}: two quick grid10 runs trained side by side, beside two
    hand-written full-budget runs the notebooks must not pool with them:
    runs/grid/full (NDDQN on grid10, 300k steps, 2 seeds) and runs/grid20/nddqn (1 seed)."""
    root = tmp_path_factory.mktemp("nb") / "runs"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    jobs = {
        "nddqn": ["--seeds", "2", "--eval-every", "2", "--eval-batch", "2"],  # greedy.csv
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
    learned = {0: [-50.0, 4000.0, 350.0], 1: [-60.0, 3000.0, 400.0]}  # a circling phase
    rates = {0: [0.0, 0.2, 0.95], 1: [0.0, 0.1, 1.0]}
    outcomes = ("collision", "success", "success")
    full = dict(budget=300_000, quick=False, success=rates, paths=True)
    _write_run(root / "grid" / "full", "nddqn", learned, outcomes, **full)
    _write_run(root / "grid20" / "nddqn", "nddqn", {0: learned[0]}, outcomes, env="grid20", **full)
    return root


def _execute(name: str, run_dir: Path, fig_dir: Path):
    for module in ("nbformat", "nbclient", "ipykernel"):
        pytest.importorskip(module)
    return figures.execute(name, run_dir, fig_dir)


EXPECTED = {
    "reward_curves": [
        "reward_curves_grid10.png", "episode_curves_grid10.png",
        "reward_curves_grid20.png", "episode_curves_grid20.png",
        "greedy_curves_grid10.png",  # the quick NDDQN run's greedy.csv (none on grid20)
    ],
    "paths": [
        "paths_grid10.png", "paths_nddqn_grid10_nddqn.png", "paths_dqn_grid10_dqn.png",
        "paths_nddqn_grid10_full.png", "paths_grid20.png", "paths_nddqn_grid20_nddqn.png",
    ],
    "ablation": ["ablation_table.md", "ablation_curves.png", "ablation_final.png"],
}  # fmt: skip
# The groups each notebook shows (describe_groups rows: label, env, algo, budget, quick,
# runs, seeds): the quick and the full-budget NDDQN runs on grid10 stay apart.
GROUP_ROWS = (
    "| NDDQN · 4096 steps · quick | grid10 | nddqn | 4096 | True | 1 | 2 |",
    "| DQN · 4096 steps · quick | grid10 | dqn | 4096 | True | 1 | 1 |",
    "| NDDQN · 300k steps | grid10 | nddqn | 300000 | False | 1 | 2 |",
    "| NDDQN | grid20 | nddqn | 300000 | False | 1 | 1 |",
)


@pytest.mark.parametrize("name", sorted(EXPECTED))
@pytest.mark.slow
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
    shown = "\n".join(
        str(out.get("data", {}).get("text/markdown", ""))
        for cell in notebook.cells
        if cell.cell_type == "code"
        for out in cell.get("outputs", [])
    )
    if name == "ablation":  # one table row per group, env named (the rows mix envs)
        table = (tmp_path / "figures" / "ablation_table.md").read_text()
        for row in (
            "| NDDQN · grid10 · 4096 steps · quick | 2 |",
            "| DQN · grid10 · 4096 steps · quick | 1 |",
            "| NDDQN · grid10 · 300k steps | 2 |",
            "| NDDQN · grid20 · 300k steps | 1 |",
        ):
            assert row in table, table
        assert table.count("| NDDQN") == 3, table
    else:
        for row in GROUP_ROWS:
            assert row in shown, f"{name} did not show the group {row}"


@pytest.mark.slow
def test_quick_run_with_eval_every_writes_greedy_csv_and_stopped_by(quick_runs):
    run = quick_runs / "grid" / "nddqn"
    greedy = outputs.read_csv(run / "greedy.csv")
    assert sorted(set(greedy["chunk"])) == [2.0, 4.0, 6.0, 8.0]  # 8 quick chunks, every 2
    assert sorted(set(greedy["seed"])) == [0.0, 1.0] and set(greedy["episodes"]) == {2.0}
    evaluation = json.loads((run / "eval.json").read_text())
    assert evaluation["stopped_by"] == "budget" and evaluation["stopped_at"]["chunk"] == 8
    assert evaluation["eval_every"] == 2 and evaluation["greedy_stop"] is None
    assert not (quick_runs / "grid" / "dqn" / "greedy.csv").exists()


def test_notebook_on_empty_directory_fails_clearly(tmp_path, monkeypatch):
    nbclient = pytest.importorskip("nbclient")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(nbclient.exceptions.CellExecutionError) as info:
        _execute("reward_curves", empty, tmp_path / "figures")
    message = str(info.value)
    assert "RunNotFoundError" in message and f"no run found in {empty}" in message


def test_runs_of_different_rewards_are_not_pooled(tmp_path):
    shaped = outputs.Run(_write_run(tmp_path / "shaped", "nddqn", {0: [1.0]}, budget=1000))
    old = _write_run(tmp_path / "old", "nddqn", {0: [1.0]}, budget=1000)
    config = json.loads((old / "config.json").read_text())
    del config["reward"]  # written before the reward was recorded: the "progress" preset
    (old / "config.json").write_text(json.dumps(config))
    labels = sorted(g.label for g in outputs.group_runs([shaped, outputs.Run(old)]))
    assert len(labels) == 2 and any("reward=progress" in label for label in labels), labels
